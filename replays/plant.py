"""A pybullet plant that stands in for the rig: rigid platform, elastic cables, winch drives.

Model
-----
Platform: one rigid body in pybullet (DIRECT mode, its own physics client) with the robot
file's mass m, centre of mass c (F_p) and inertia I_G about c. pybullet keeps a body's
state in its *inertial* frame (origin at the com, axes along the principal axes), so the
platform frame F_p is converted explicitly::

    p_com = p + R c,    R_inertial = R Q,    I_G = Q diag(I_1, I_2, I_3) Q^T,

Q being the eigenvectors of I_G (identity when I_G is diagonal). The attachments are
stored in the inertial frame (Q^T (b_i - c)), so a step needs R_inertial only.

Cables (unilateral spring-dampers, one per cable, between anchor a_i and attachment
B_i = p + R b_i, recomputed every physics step since pybullet forgets external forces)::

    L_i = |a_i - B_i|,   u_i = (a_i - B_i) / L_i,
    T_i = max(0, k_i (L_i - L0_i) + c_i (dL_i/dt - dL0_i/dt)),  T_i = 0 if L_i <= L0_i,
    k_i = EA_i / L0_i,   c_i = 2 zeta_c sqrt(k_i m / n_cables).

Their sum is applied as one world-frame force at the com and one torque
sum (B_i - p_com) x T_i u_i (two pybullet calls instead of one per cable).
With k_i = EA_i / L0_i the static tension is T = EA (L / L0 - 1), the inverse of the
elastic compensation L0 = L / (1 + T / EA) of the setpoints (seed 001 paper 3 Eqs.
(26)-(28); :mod:`cdpr.setpoint`), so a compensated setpoint holds the pose it was computed
for with exactly its feed-forward tensions. The damper acts on the strain rate (internal
damping of the rope), zeta_c being the damping ratio of the platform-on-one-cable's-share
mode. Slack cables (L < L0) push nothing: T >= 0 always.

Drives (``drive=``, :mod:`replays.winch` for the first two):

* ``"servo"`` (default): the rest length follows the command through the normalised
  speed-loop channel of seed 000 Eq. (36) with a velocity lead. Synthetic demo drive
  (20 s, vrms8): tracking RMS 0.48 mm / 0.008 deg; ~35 us a step.
* ``"double-loop"``: DC motor + ball screw of seed 000 Sect. 5 (Table 2) under the speed
  and position loops, Eqs. (37)-(39), loaded by the cable tension (Eq. (30)). Demo drive:
  0.78 mm / 0.013 deg (its speed loop lags ~8 ms, the paper's "phase lag time"); ~46 us
  a step. Not the default because it tracks worse and costs more.
* ``"robust-pid"``: the cables are tension-controlled by the task-space robust PID with
  internal forces of seed 002 Eqs. (26)-(31) (:mod:`cdpr.control`), each winch an ideal
  tension source (the inner tension loop of seed 002 Fig. 7 taken as perfect): T_i is the
  controller's tension, the rest length paid out is L_i / (1 + T_i / EA_i). Feedback: the
  true pose and twist from pybullet at every control step (a stand-in for a pose sensor;
  forward kinematics at 1 kHz is too dear). Desired pose: the ``target`` passed to
  :meth:`CablePlant.step` (any object with position, rpy, velocity, angular_velocity, e.g.
  ``washout.messages.PlatformTarget``); without one, forward kinematics of the commanded
  lengths stretched by the feed-forward tensions, L = L0 (1 + T / EA) (which inverts the
  compensation exactly), and the twist by least squares from the cable velocities
  (~0.55 ms a step: pass the target). Feed-forward: the setpoint's tensions, through the
  structure matrix at the measured pose; the internal forces aim at them as well. Demo
  drive (with the target): 0.32 mm / 0.004 deg, ~0.27 ms a step.

Sensors (:meth:`CablePlant.state`): encoder lengths = the rest lengths L0 paid out;
tensions = the simulated cable tensions (load cells); ``true_position``/``true_rpy`` from
pybullet; ``position``/``rpy`` = the pose a real rig's estimator gives: forward kinematics
(:func:`cdpr.forward.forward_kinematics`) of the stretch-corrected lengths L0 (1 + T / EA),
warm-started, every ``estimate_every`` control steps (default 10 -> 100 Hz at 1 kHz;
0 = never, then position/rpy are the true pose). Between estimates the latest estimate is
reported. An estimate is a few Gauss-Newton steps from the previous one (~30 us), with
:func:`cdpr.forward.forward_kinematics` (~0.3 ms) as the fallback.

Cost: one control step with one substep is a few pybullet calls (stepSimulation 2.7 us,
the two state reads 4.5 us, two force calls 3 us) plus the cable loop in plain Python
floats (numpy's per-call cost, 1-3 us, exceeds the arithmetic on 8 cables): ~35 us with
the servo drive, against 226 us for the numpy version with one force call per cable
(same trajectory to 1e-15 m; measured in one run on the idle dev box).
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import get_lapack_funcs

from bridge.rigs.base import RigState
from cdpr.control import RobustPID, rotation_error
from cdpr.dynamics import static_wrench
from cdpr.errors import ForwardKinematicsError
from cdpr.forward import forward_kinematics
from cdpr.kinematics import PoseKinematics, inverse_kinematics_rotation
from cdpr.robot import Robot
from cdpr.rotation import (
    matrix_from_rotation_vector,
    matrix_from_rpy,
    quaternion_from_matrix,
    rpy_from_matrix,
)
from cdpr.setpoint import CableSetpoint
from cdpr.tension import distribute
from replays.winch import (
    DRIVES,
    WINCH_DAMPING,
    WINCH_NATURAL_FREQUENCY,
    DoubleLoopWinch,
    DriveUnit,
    ServoWinch,
    WinchModel,
    check_drive_carries,
    make_drive,
)

__all__ = [
    "DEFAULT_DRIVE",
    "DRIVES",
    "WINCH_DAMPING",
    "WINCH_NATURAL_FREQUENCY",
    "CablePlant",
    "PybulletRig",
    "WinchModel",
    "static_tensions",
]

FloatArray = NDArray[np.float64]

_posv = get_lapack_funcs("posv", (np.empty((1, 1)),))

DEFAULT_DRIVE = "servo"
"""The plant's default drive (best tracking on the demo drive; see the module docstring)."""
RIGID_STIFFNESS = 2e6
"""EA (N) used for cables the robot file declares rigid (stiffness = inf)."""
DEFAULT_SIZE = (0.2, 0.2, 0.2)
"""Box (m) drawn for robots without a cabin ``size``."""
DEFAULT_ESTIMATE_EVERY = 10
"""Control steps between forward-kinematics pose estimates (100 Hz at 1 kHz)."""


class Target(Protocol):
    """What the robust PID needs of a desired platform state (m, rad, m/s, rad/s)."""

    position: ArrayLike
    rpy: ArrayLike
    velocity: ArrayLike
    angular_velocity: ArrayLike


def static_tensions(robot: Robot, pose: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Cable lengths L (m) and QP tensions T (N) that hold the platform still at ``pose``."""
    pose = np.asarray(pose, dtype=float)
    R = matrix_from_rpy(pose[3:])
    geo = inverse_kinematics_rotation(robot, pose[:3], R)
    sol = distribute(geo.structure_matrix, static_wrench(robot, R), robot.tension_min,
                     robot.tension_max, "qp")
    return geo.lengths, np.asarray(sol.tensions, dtype=float)


def _matrix_from_quaternion(x: float, y: float, z: float, w: float
                            ) -> tuple[float, float, float, float, float, float, float,
                                       float, float]:
    """Row-major rotation matrix of the unit quaternion (x, y, z, w), as 9 floats."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, xw, yw, zw = x * y, x * z, y * z, x * w, y * w, z * w
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - zw), 2.0 * (xz + yw),
            2.0 * (xy + zw), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - xw),
            2.0 * (xz - yw), 2.0 * (yz + xw), 1.0 - 2.0 * (xx + yy))


class CablePlant:
    """The simulated rig: pybullet rigid platform, spring-damper cables, winch drives.

    Parameters
    ----------
    robot : Robot
        A spatial (dof = 6) robot without swivel pulleys.
    dt : float
        Control period, s (one :meth:`step`).
    substeps : int
        Physics steps per control period (cable forces and winches recomputed each).
    damping_ratio : float
        zeta_c of the cable damping (0.1-0.3 sensible).
    gui : bool
        Open the pybullet GUI instead of DIRECT.
    drive : str
        ``"servo"``, ``"double-loop"`` or ``"robust-pid"`` (module docstring).
    estimate_every : int
        Control steps between FK pose estimates (0: never; module docstring).
    controller : RobustPID, optional
        The robust-pid drive's controller (seed 002 gains and the robot's tension limits
        by default).
    """

    def __init__(self, robot: Robot, dt: float = 1e-3, substeps: int = 1,
                 damping_ratio: float = 0.2, gui: bool = False, drive: str = DEFAULT_DRIVE,
                 estimate_every: int = DEFAULT_ESTIMATE_EVERY,
                 controller: RobustPID | None = None) -> None:
        if robot.dof != 6:
            raise ValueError(f"the pybullet plant needs a 6-dof robot, {robot.name} has "
                             f"dof = {robot.dof}")
        if robot.has_pulleys:
            raise ValueError("the pybullet plant models straight cables (no swivel pulleys)")
        if drive not in DRIVES:
            raise ValueError(f"drive: unknown drive {drive!r} (expected one of "
                             f"{', '.join(DRIVES)})")
        if drive == "double-loop":
            check_drive_carries(DriveUnit(), robot.name, float(np.max(robot.cable_max_speed)),
                                float(np.max(robot.tension_max)))
        if not (dt > 0.0 and math.isfinite(dt)) or int(substeps) < 1:
            raise ValueError(f"dt, substeps: need dt > 0 and substeps >= 1, got {dt}, "
                             f"{substeps}")
        if int(estimate_every) < 0:
            raise ValueError(f"estimate_every: must be >= 0, got {estimate_every}")
        self.robot = robot
        self.drive = drive
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.h = self.dt / self.substeps
        self.estimate_every = int(estimate_every)
        self.ea = np.where(np.isfinite(robot.stiffness), robot.stiffness, RIGID_STIFFNESS)
        self.damping_ratio = float(damping_ratio)
        self.controller = controller if controller is not None else RobustPID(
            robot.tension_min, robot.tension_max)
        self._client = pb.connect(pb.GUI if gui else pb.DIRECT)
        cid = self._client
        pb.setGravity(*robot.gravity.tolist(), physicsClientId=cid)
        pb.setTimeStep(self.h, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSubSteps=0, physicsClientId=cid)
        # inertial frame: com and principal axes Q (I_G = Q diag(I) Q^T)
        evals, evecs = np.linalg.eigh(robot.inertia)
        if np.allclose(robot.inertia, np.diag(np.diag(robot.inertia))):
            evals, evecs = np.diag(robot.inertia).copy(), np.eye(3)
        elif np.linalg.det(evecs) < 0.0:
            evecs[:, 0] *= -1.0
        self._q = evecs
        half = 0.5 * np.asarray(robot.size if robot.size is not None else DEFAULT_SIZE)
        box_center = [0.0, 0.0, float(half[2])] if robot.size is not None else [0.0] * 3
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half.tolist(),
                                      collisionFramePosition=box_center, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half.tolist(),
                                   visualFramePosition=box_center,
                                   rgbaColor=[0.3, 0.5, 0.8, 1.0], physicsClientId=cid)
        self._body = pb.createMultiBody(
            baseMass=robot.mass, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
            basePosition=robot.home_position.tolist(),
            baseInertialFramePosition=robot.com.tolist(),
            baseInertialFrameOrientation=quaternion_from_matrix(evecs).tolist(),
            physicsClientId=cid)
        pb.changeDynamics(self._body, -1, localInertiaDiagonal=evals.tolist(),
                          linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        pb.setCollisionFilterGroupMask(self._body, -1, 0, 0, physicsClientId=cid)
        # per-cable constants as Python floats (the hot loop avoids numpy)
        n = robot.n_cables
        self._n = n
        self._anchors = [tuple(map(float, a)) for a in robot.anchors]
        self._arms_in = [tuple(map(float, evecs.T @ (b - robot.com)))
                         for b in robot.attachments]  # Q^T (b_i - c)
        self._com_in = tuple(map(float, evecs.T @ robot.com))  # Q^T c
        self._qt = tuple(map(float, evecs.T.ravel()))  # Q^T, row-major
        self._ik = PoseKinematics(robot)  # the pose estimate's Gauss-Newton steps
        self._ea = [float(e) for e in self.ea]
        self._inv_ea = [1.0 / e for e in self._ea]
        self._cfac = [2.0 * self.damping_ratio * math.sqrt(e * robot.mass / n)
                      for e in self._ea]  # c_i = cfac_i / sqrt(L0_i)
        self.t = 0.0
        self._steps = 0
        self._tensions = [0.0] * n
        self._lengths = [0.0] * n  # geometric L_i of the last physics step
        self._rest = [0.0] * n  # robust-pid: L_i / (1 + T_i / EA_i)
        self._tension_cmd = [0.0] * n  # robust-pid: the controller's tensions
        self._winch: ServoWinch | DoubleLoopWinch | None = None
        self._cmd_lengths: list[float] = [0.0] * n
        self._cmd_velocities: list[float] = [0.0] * n
        self._ff_tensions = np.zeros(n)
        self._target_pose = robot.home_pose.copy()
        self._target_twist = np.zeros(6)
        self._target_rotation = np.eye(3)
        self._estimate = robot.home_pose.copy()
        self._estimate_rotation = np.eye(3)
        self.estimate_failures = 0
        self.rejected_setpoints = 0
        self.reset()

    # ------------------------------------------------------------------ pose helpers

    def _set_pose(self, pose: FloatArray) -> None:
        R = matrix_from_rpy(pose[3:])
        com = pose[:3] + R @ self.robot.com
        quat = quaternion_from_matrix(R @ self._q)
        cid = self._client
        pb.resetBasePositionAndOrientation(self._body, com.tolist(), quat.tolist(),
                                           physicsClientId=cid)
        pb.resetBaseVelocity(self._body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                             physicsClientId=cid)

    def _body_state(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Reference point p, rotation R (F_p), com velocity and angular velocity (world)."""
        cid = self._client
        com, quat = pb.getBasePositionAndOrientation(self._body, physicsClientId=cid)
        vel, omega = pb.getBaseVelocity(self._body, physicsClientId=cid)
        R = np.reshape(pb.getMatrixFromQuaternion(quat, physicsClientId=cid), (3, 3))
        R = R @ self._q.T
        p = np.asarray(com) - R @ self.robot.com
        return p, R, np.asarray(vel), np.asarray(omega)

    def true_pose(self) -> FloatArray:
        """The platform pose from pybullet: x, y, z, roll, pitch, yaw (m, rad).

        In floats (once per tick in the loop): R = R_in Q^T, p = p_com - R_in (Q^T c),
        roll = atan2(R21, R22), pitch = asin(-R20), yaw = atan2(R10, R00) (DESIGN.md)."""
        (cx, cy, cz), (qx, qy, qz, qw) = pb.getBasePositionAndOrientation(
            self._body, physicsClientId=self._client)
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = _matrix_from_quaternion(qx, qy, qz, qw)
        kx, ky, kz = self._com_in
        px = cx - (m00 * kx + m01 * ky + m02 * kz)
        py = cy - (m10 * kx + m11 * ky + m12 * kz)
        pz = cz - (m20 * kx + m21 * ky + m22 * kz)
        q00, q01, q02, q10, q11, q12, q20, q21, q22 = self._qt
        r00 = m00 * q00 + m01 * q10 + m02 * q20
        r10 = m10 * q00 + m11 * q10 + m12 * q20
        r20 = m20 * q00 + m21 * q10 + m22 * q20
        r21 = m20 * q01 + m21 * q11 + m22 * q21
        r22 = m20 * q02 + m21 * q12 + m22 * q22
        return np.array([px, py, pz, math.atan2(r21, r22),
                         math.asin(min(1.0, max(-1.0, -r20))), math.atan2(r10, r00)])

    # ------------------------------------------------------------------ simulation

    def reset(self, pose: ArrayLike | None = None) -> None:
        """Place the platform at rest at ``pose`` (home by default) with the winches holding
        it: L0 = L / (1 + T / EA), T the QP static tensions (no jump at the start)."""
        pose = self.robot.home_pose if pose is None else np.asarray(pose, dtype=float)
        lengths, tensions = static_tensions(self.robot, pose)
        rest = lengths / (1.0 + tensions / self.ea)
        self._set_pose(pose)
        self._winch = (None if self.drive == "robust-pid"
                       else make_drive(self.drive, rest.tolist(), self.h, tensions.tolist()))
        self._cmd_lengths = rest.tolist()
        self._cmd_velocities = [0.0] * self._n
        self._tensions = tensions.tolist()
        self._tension_cmd = tensions.tolist()
        self._lengths = lengths.tolist()
        self._rest = rest.tolist()
        self._ff_tensions = tensions.copy()
        self._target_pose = pose.copy()
        self._target_rotation = matrix_from_rpy(pose[3:])
        self._target_twist = np.zeros(6)
        self.controller.reset()
        self._estimate = pose.copy()
        self._estimate_rotation = matrix_from_rpy(pose[3:])
        self.t = 0.0
        self._steps = 0

    def _physics_step(self, rest: list[float] | None, rates: list[float] | None) -> None:
        """Cable forces for rest lengths ``rest`` and rates ``rates`` (spring-dampers), or
        the commanded tensions (``rest`` None: robust-pid), then one pybullet step."""
        cid, body = self._client, self._body
        (cx, cy, cz), (qx, qy, qz, qw) = pb.getBasePositionAndOrientation(
            body, physicsClientId=cid)
        (vx, vy, vz), (wx, wy, wz) = pb.getBaseVelocity(body, physicsClientId=cid)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _matrix_from_quaternion(qx, qy, qz, qw)
        fx = fy = fz = tx = ty = tz = 0.0
        sqrt = math.sqrt
        tensions: list[float] = []
        lengths: list[float] = []
        keep_t, keep_l = tensions.append, lengths.append
        if rest is None:  # robust-pid: the commanded tensions (never negative)
            springs = zip(self._tension_cmd, self._tension_cmd, self._tension_cmd,
                          self._tension_cmd, strict=True)
        else:
            springs = zip(rest, rates, self._ea, self._cfac, strict=True)  # type: ignore[arg-type]
        for (bx, by, bz), (ax, ay, az), (r0, r0_rate, ea, cfac) in zip(
                self._arms_in, self._anchors, springs, strict=True):
            rx = r00 * bx + r01 * by + r02 * bz  # B_i - p_com, world
            ry = r10 * bx + r11 * by + r12 * bz
            rz = r20 * bx + r21 * by + r22 * bz
            dx, dy, dz = ax - cx - rx, ay - cy - ry, az - cz - rz
            length = sqrt(dx * dx + dy * dy + dz * dz)
            keep_l(length)
            if rest is None:
                tension = r0
            elif length <= r0:
                keep_t(0.0)  # slack: pushes nothing, damping included
                continue
            else:
                # dL/dt = -u . v_B, v_B = v + w x r
                l_rate = -(dx * (vx + wy * rz - wz * ry) + dy * (vy + wz * rx - wx * rz)
                           + dz * (vz + wx * ry - wy * rx)) / length
                tension = ea * (length - r0) / r0 + cfac / sqrt(r0) * (l_rate - r0_rate)
                if tension <= 0.0:
                    keep_t(0.0)
                    continue
            keep_t(tension)
            s = tension / length
            gx, gy, gz = s * dx, s * dy, s * dz
            fx += gx
            fy += gy
            fz += gz
            tx += ry * gz - rz * gy
            ty += rz * gx - rx * gz
            tz += rx * gy - ry * gx
        self._tensions, self._lengths = tensions, lengths
        pb.applyExternalForce(body, -1, (fx, fy, fz), (cx, cy, cz), pb.WORLD_FRAME,
                              physicsClientId=cid)
        pb.applyExternalTorque(body, -1, (tx, ty, tz), pb.WORLD_FRAME, physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)

    def step(self, setpoint: CableSetpoint | None = None, target: Target | None = None
             ) -> None:
        """Advance one control period dt; ``None`` holds the last command. ``target``
        (desired pose and twist) is used by the robust-pid drive only. A setpoint with
        non-finite or missing entries is not applied (the last command holds) and is
        counted in ``rejected_setpoints``: the loop never sees an exception from here."""
        if setpoint is not None:
            lengths = np.asarray(setpoint.lengths, dtype=float).tolist()
            velocities = np.asarray(setpoint.velocities, dtype=float).tolist()
            check = sum(lengths) + sum(velocities)
            pid = self.drive == "robust-pid"
            if pid:
                tensions = np.asarray(setpoint.tensions, dtype=float)
                check += float(tensions.sum()) if tensions.shape == (self._n,) else math.nan
            if len(lengths) != self._n or len(velocities) != self._n or not math.isfinite(check):
                self.rejected_setpoints += 1
            else:
                self._cmd_lengths, self._cmd_velocities = lengths, velocities
                if pid:
                    self._ff_tensions = tensions
                    self._set_target(setpoint, target)
        winch = self._winch
        if winch is None:
            self._control_tensions()
            for _ in range(self.substeps):
                self._physics_step(None, None)
            t, inv_ea = self._tensions, self._inv_ea
            self._rest = [self._lengths[i] / (1.0 + t[i] * inv_ea[i]) for i in range(self._n)]
        else:
            for _ in range(self.substeps):
                winch.step(self._cmd_lengths, self._cmd_velocities, self._tensions)
                self._physics_step(winch.lengths, winch.rates)
        self.t += self.dt
        self._steps += 1
        if self.estimate_every and self._steps % self.estimate_every == 0:
            self.estimated_pose()

    # ------------------------------------------------------------------ robust PID

    def _set_target(self, setpoint: CableSetpoint, target: Target | None) -> None:
        """Desired pose/twist: ``target`` if given, else FK of the commanded lengths."""
        if target is not None:
            pose = np.concatenate([np.asarray(target.position, dtype=float),
                                   np.asarray(target.rpy, dtype=float)])
            twist = np.concatenate([np.asarray(target.velocity, dtype=float),
                                    np.asarray(target.angular_velocity, dtype=float)])
            if pose.shape != (6,) or twist.shape != (6,) or not math.isfinite(
                    float(pose.sum() + twist.sum())):
                self.rejected_setpoints += 1  # keep the previous target
                return
            self._target_pose, self._target_twist = pose, twist
            self._target_rotation = matrix_from_rpy(pose[3:])
            return
        lengths = np.asarray(setpoint.lengths) * (1.0 + self._ff_tensions / self.ea)
        try:
            sol = forward_kinematics(self.robot, lengths, guess=self._target_pose,
                                     residual_tol=1e-3)
        except ForwardKinematicsError:
            return  # keep the previous target
        self._target_pose = np.concatenate([sol.position, sol.rpy])
        self._target_rotation = sol.rotation
        A = inverse_kinematics_rotation(self.robot, sol.position, sol.rotation).structure_matrix
        # l_dot = -A^T twist  ->  least-squares twist
        self._target_twist = np.linalg.lstsq(-A.T, np.asarray(setpoint.velocities),
                                             rcond=None)[0]

    def _control_tensions(self) -> None:
        """Seed 002 Eqs. (26)-(31) at the measured pose -> the commanded tensions.

        The structure matrix at the measured pose is built here in scalars (A[:, i] =
        [u_i; (B_i - p) x u_i], :mod:`cdpr.kinematics`), cheaper than the general IK."""
        cid, body = self._client, self._body
        (cx, cy, cz), quat = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        (vx, vy, vz), omega = pb.getBaseVelocity(body, physicsClientId=cid)
        wx, wy, wz = omega
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _matrix_from_quaternion(*quat)
        gx, gy, gz = self._com_in
        ox = r00 * gx + r01 * gy + r02 * gz  # p_com - p, world
        oy = r10 * gx + r11 * gy + r12 * gz
        oz = r20 * gx + r21 * gy + r22 * gz
        rows: list[list[float]] = [[], [], [], [], [], []]
        for (bx, by, bz), (ax, ay, az) in zip(self._arms_in, self._anchors, strict=True):
            rx = r00 * bx + r01 * by + r02 * bz
            ry = r10 * bx + r11 * by + r12 * bz
            rz = r20 * bx + r21 * by + r22 * bz
            dx, dy, dz = ax - cx - rx, ay - cy - ry, az - cz - rz
            inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
            ux, uy, uz = dx * inv, dy * inv, dz * inv
            qx, qy, qz = rx + ox, ry + oy, rz + oz  # B_i - p
            rows[0].append(ux)
            rows[1].append(uy)
            rows[2].append(uz)
            rows[3].append(qy * uz - qz * uy)
            rows[4].append(qz * ux - qx * uz)
            rows[5].append(qx * uy - qy * ux)
        A = np.array(rows)
        R = np.array([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]) @ self._q.T
        pose_d, twist_d = self._target_pose, self._target_twist
        error = np.empty(6)
        error[0], error[1], error[2] = (pose_d[0] - cx + ox, pose_d[1] - cy + oy,
                                        pose_d[2] - cz + oz)
        error[3:] = rotation_error(self._target_rotation, R)
        rate = np.empty(6)  # v_P = v_com - w x (p_com - p)
        rate[0] = twist_d[0] - vx + (wy * oz - wz * oy)
        rate[1] = twist_d[1] - vy + (wz * ox - wx * oz)
        rate[2] = twist_d[2] - vz + (wx * oy - wy * ox)
        rate[3], rate[4], rate[5] = twist_d[3] - wx, twist_d[4] - wy, twist_d[5] - wz
        ff = A.dot(self._ff_tensions)
        tau = self.controller.update(A, error, rate, self.dt, feed_forward=ff,
                                     reference=self._ff_tensions)
        self._tension_cmd = [t if t > 0.0 else 0.0 for t in tau.tolist()]

    # ------------------------------------------------------------------ outputs

    def run(self, seconds: float) -> float:
        """Hold the last command for ``seconds``; returns the real-time factor (sim s / wall s)."""
        n = round(seconds / self.dt)
        start = time.perf_counter()
        for _ in range(n):
            self.step(None)
        wall = time.perf_counter() - start
        return n * self.dt / wall if wall > 0.0 else float("inf")

    @property
    def tensions(self) -> FloatArray:
        """Cable tensions of the last physics step (load cells), N."""
        return np.array(self._tensions)

    @property
    def encoder_lengths(self) -> FloatArray:
        """Rest lengths L0 paid out by the winches, m."""
        return np.array(self._rest if self._winch is None else self._winch.lengths)

    def state(self) -> RigState:
        """Encoder lengths L0, tensions, the pose estimate (position/rpy: the latest FK
        estimate, or the true pose when ``estimate_every`` is 0) and the true pose."""
        pose = self.true_pose()
        est = self._estimate if self.estimate_every else pose
        return RigState(self.t, self.encoder_lengths, self.tensions, est[:3].copy(),
                        est[3:].copy(), true_position=pose[:3].copy(),
                        true_rpy=pose[3:].copy())

    def estimated_pose(self, residual_tol: float = 1e-3) -> FloatArray:
        """Pose by forward kinematics of the stretch-corrected encoder lengths L0 (1 + T/EA),
        warm-started from the previous estimate (x, y, z, roll, pitch, yaw).

        The measured tensions include the damper force, so while moving the corrected
        lengths are slightly inconsistent (no pose realises them exactly, residuals ~1e-7 m);
        the estimate is their least-squares pose, accepted up to a length residual
        ``residual_tol`` (m). First a few Gauss-Newton steps from the previous estimate
        (:meth:`_track`, ~30 us: between estimates the platform moves millimetres, where
        Gauss-Newton converges quadratically); if they do not converge,
        :func:`cdpr.forward.forward_kinematics` (Levenberg-Marquardt, ~0.3 ms). If that
        fails too (counted in ``estimate_failures``) the previous estimate stands.
        """
        rest = self._rest if self._winch is None else self._winch.lengths
        measured = [r * (1.0 + t * k) for r, t, k in
                    zip(rest, self._tensions, self._inv_ea, strict=True)]
        if self._track(measured, residual_tol):
            return self._estimate.copy()
        lengths = np.array(measured)
        try:
            sol = forward_kinematics(self.robot, lengths, guess=self._estimate,
                                     residual_tol=residual_tol)
        except ForwardKinematicsError:
            self.estimate_failures += 1
            return self._estimate.copy()
        self._estimate = np.concatenate([sol.position, sol.rpy])
        self._estimate_rotation = sol.rotation
        return self._estimate.copy()

    def _track(self, lengths: list[float], residual_tol: float, iterations: int = 4,
               tol: float = 1e-10) -> bool:
        """Gauss-Newton on l(x) = ``lengths`` from the last estimate (seed 000 Eqs.
        (12)-(14): dl/dx = -A^T, so A A^T dx = A (l(x) - l_measured), the rotation updated
        as R <- exp([dphi]x) R as in :mod:`cdpr.forward`). True when the update fell below
        ``tol`` (m, rad) with a residual below ``residual_tol``; the estimate is then set."""
        px, py, pz = (float(v) for v in self._estimate[:3])
        R = self._estimate_rotation
        measured = np.asarray(lengths)
        for _ in range(iterations):
            geo = self._ik.geometry((px, py, pz), R.tolist())  # cdpr's single-pose IK
            A = geo.structure_matrix
            resid = geo.lengths - measured
            worst = float(np.abs(resid).max())
            _, delta, info = _posv(A.dot(A.T), A.dot(resid))
            d = delta.tolist()
            size = max(abs(v) for v in d)
            if info != 0 or not math.isfinite(size):
                return False
            px, py, pz = px + d[0], py + d[1], pz + d[2]
            if size >= tol:
                R = matrix_from_rotation_vector(delta[3:]) @ R
            elif worst < residual_tol:  # below tol the update is round-off: skip it
                self._estimate = np.array([px, py, pz, *rpy_from_matrix(R)])
                self._estimate_rotation = R
                return True
        return False

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self._client is not None and self._client >= 0:
            pb.disconnect(physicsClientId=self._client)
        self._client = -1


class PybulletRig:
    """The ``pybullet`` rig driver (:class:`bridge.rigs.base.RigDriver`): each setpoint
    advances the plant by the time it stands for.

    A replay's ticks are exactly one loop period apart, and each advances the plant one
    ``dt``. A live loop's ticks are not: a tick that starts late (a loaded machine, a
    deadline miss that skipped ahead) stands for more time. With ``follow_clock`` the
    plant is advanced by the setpoints' own time stamps, ``n = round((t_k - t_{k-1}) /
    dt)`` periods (at least 1, at most ``max_catch_up_s / dt``; the setpoint holds over
    them), so the simulated rig moves in real time instead of seeing the motion faster
    than it happened when ticks are missed.

    Parameters
    ----------
    robot : Robot
    follow_clock : bool
        Advance by the setpoints' time stamps (live) rather than one ``dt`` per setpoint.
    max_catch_up_s : float
        At most this much plant time per setpoint, s (a stalled loop does not make the
        plant race through a backlog).
    **kwargs : passed to :class:`CablePlant` (dt, substeps, damping_ratio, gui, drive,
        estimate_every).
    """

    url = "pybullet"

    def __init__(self, robot: Robot, follow_clock: bool = False, max_catch_up_s: float = 0.02,
                 **kwargs: float | int | bool | str) -> None:
        self.plant = CablePlant(robot, **kwargs)  # type: ignore[arg-type]
        self.follow_clock = bool(follow_clock)
        self._max_steps = max(1, round(float(max_catch_up_s) / self.plant.dt))
        self._last_t: float | None = None
        self._latest: RigState | None = None
        self.catch_up_steps = 0
        """Plant periods stepped beyond one per setpoint (late ticks caught up)."""

    @property
    def takes_target(self) -> bool:
        """The robust-pid drive servos on the pose: the loop then sends the target too."""
        return self.plant.drive == "robust-pid"

    def _periods(self, t: float) -> int:
        last, self._last_t = self._last_t, t
        if not self.follow_clock or last is None or not math.isfinite(t - last):
            return 1
        n = round((t - last) / self.plant.dt)
        return min(max(n, 1), self._max_steps)

    def send(self, setpoint: CableSetpoint, target: Target | None = None) -> None:
        """Step the plant with ``setpoint`` (and the desired platform state ``target``,
        used by the robust-pid drive) for the time it stands for (see the class)."""
        n = self._periods(float(setpoint.t))
        self.plant.step(setpoint, target)
        for _ in range(n - 1):
            self.plant.step(None)
        self.catch_up_steps += n - 1
        self._latest = self.plant.state()

    def feedback(self) -> RigState | None:
        """The state after the last :meth:`send` (None before the first, and once read)."""
        latest, self._latest = self._latest, None
        return latest

    def close(self) -> None:
        """Disconnect the plant."""
        self.plant.close()
