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
  (20 s, vrms8): tracking RMS 0.48 mm / 0.008 deg.
* ``"double-loop"``: DC motor + ball screw of seed 000 Sect. 5 (Table 2) under the speed
  and position loops, Eqs. (37)-(39), loaded by the cable tension (Eq. (30)). Demo drive:
  0.78 mm / 0.013 deg (its speed loop lags ~8 ms, the paper's "phase lag time"). Not
  the default because it tracks worse.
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
  drive (with the target): 0.32 mm / 0.004 deg.

Sensors (:meth:`CablePlant.state`): encoder lengths = the rest lengths L0 paid out;
tensions = the simulated cable tensions (load cells); ``true_position``/``true_rpy`` from
pybullet; ``position``/``rpy`` = the pose a real rig's estimator gives: forward kinematics
(:func:`cdpr.forward.forward_kinematics`) of the stretch-corrected lengths L0 (1 + T / EA),
warm-started, every ``estimate_every`` control steps (default 10 -> 100 Hz at 1 kHz;
0 = never, then position/rpy are the true pose). Between estimates the latest estimate is
reported. An estimate is a few compiled Gauss-Newton steps from the previous one, with
:func:`cdpr.forward.forward_kinematics` (~0.3 ms) as the fallback.

Cost: the plant's state lives in a few float64 arrays (:mod:`replays.plant_kernel`); a
control step with one substep of a length-following drive is one compiled call (the
setpoint's arrays taken as they are, the drive's update and the cables' net wrench, summed
in cable order: :func:`~replays.plant_kernel.take_and_step`) and five pybullet calls
(positional arguments: the wrench as one force at the com and one torque,
stepSimulation, and the state read that the next step, the robust PID and :meth:`state`
share), plus one compiled call per state read; robust-pid takes the setpoint and its
target in one call and runs the control law in one more (the box QP only when the
internal-force solution leaves the box). A replay's statistics
(:class:`replays.plant_stats.StreamWatch`, :meth:`CablePlant.attach_watch`) are updated
inside those same calls. Measured in a replay of 10 s of the shared DiRT stage (servo,
no recording, main-thread CPU, same run): the rig stage 37-38 -> 28-31 us a tick.
Trajectories equal the interpreted plant's (main 460d222) to round-off: bit-identical for
servo and double-loop, 2e-13 N for robust-pid (``tests/test_plant_reference.py``).
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike, NDArray

from bridge.rigs.base import RigState
from cdpr.control import RobustPID
from cdpr.dynamics import static_wrench
from cdpr.errors import ForwardKinematicsError
from cdpr.fastinit import slot_filler
from cdpr.forward import forward_kinematics
from cdpr.kinematics import PoseKinematics, inverse_kinematics_rotation
from cdpr.robot import Robot
from cdpr.rotation import (
    matrix_from_rpy,
    quaternion_from_matrix,
)
from cdpr.setpoint import CableSetpoint
from cdpr.tension import distribute
from replays import plant_kernel as pk
from replays.plant_stats import StreamWatch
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

DEFAULT_DRIVE = "servo"
"""The plant's default drive (best tracking on the demo drive; see the module docstring)."""
RIGID_STIFFNESS = 2e6
"""EA (N) used for cables the robot file declares rigid (stiffness = inf)."""
DEFAULT_SIZE = (0.2, 0.2, 0.2)
"""Box (m) drawn for robots without a cabin ``size``."""
DEFAULT_ESTIMATE_EVERY = 10
"""Control steps between forward-kinematics pose estimates (100 Hz at 1 kHz)."""
_new_rig_state = slot_filler(RigState)
"""``RigState(...)`` without the frozen ``__init__`` (:mod:`cdpr.fastinit`; ~2.9 -> ~1 us)."""
_apply_force, _apply_torque = pb.applyExternalForce, pb.applyExternalTorque
_step_simulation = pb.stepSimulation
_base_pose, _base_velocity = pb.getBasePositionAndOrientation, pb.getBaseVelocity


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
        # the kernels' arrays (replays.plant_kernel): per-cable constants, drive state
        n = robot.n_cables
        self._n = n
        self._ik = PoseKinematics(robot)  # the pose estimate's Gauss-Newton steps
        self._points = self._ik.points
        geo = np.empty((n, 8))
        geo[:, pk.AX:pk.AZ + 1] = robot.anchors
        for i, b in enumerate(robot.attachments):
            geo[i, pk.BX:pk.BZ + 1] = evecs.T @ (b - robot.com)  # Q^T (b_i - c)
        geo[:, pk.EA] = self.ea
        geo[:, pk.CFAC] = [2.0 * self.damping_ratio * math.sqrt(float(e) * robot.mass / n)
                           for e in self.ea]  # c_i = cfac_i / sqrt(L0_i)
        self._geo = geo
        self._com_in = np.ascontiguousarray(evecs.T @ robot.com)  # Q^T c
        self._qt = np.ascontiguousarray(evecs.T).ravel()  # Q^T, row-major
        self._qc = np.ascontiguousarray(evecs)
        self._code = {"servo": pk.SERVO, "double-loop": pk.DOUBLE_LOOP,
                      "robust-pid": pk.TENSION_SOURCE}[drive]
        self._pid = drive == "robust-pid"
        self._ws = np.zeros((n, pk.WS_COLUMNS))
        self._par = np.zeros(pk.PAR_SIZE)
        self._cmd = np.zeros((3, n))  # staged command: lengths, velocities, tensions
        self._ff_tensions = np.zeros(n)
        self._gains = np.array([self.controller._kp, self.controller._ki,
                                self.controller._kv, self.controller._limit], dtype=float)
        self._pid_A = np.zeros((6, n))
        self._pid_wrench = np.zeros(6)
        self._target = np.zeros(12)  # desired pose (position, rpy) and twist
        self._staged_target = np.zeros((4, 3))
        self._target_rotation = np.eye(3)
        self._estimate = robot.home_pose.copy()
        self._estimate_rotation = np.eye(3).ravel()
        self._winch: ServoWinch | DoubleLoopWinch | None = None
        self._read: tuple[tuple[float, ...], ...] = ()
        self.t = 0.0
        self._steps = 0
        self.estimate_failures = 0
        self.rejected_setpoints = 0
        # the watch of the setpoints taken and the tensions read (attach_watch); unwatched:
        # throw-away arrays of the same kinds, so that one compiled call serves both
        self._watch: StreamWatch | None = None
        self._watch_sp: tuple[FloatArray, FloatArray, float] = (
            np.zeros(14), np.zeros((5, n)), 1.0)
        self._watch_pl: tuple[FloatArray, NDArray[np.int64], FloatArray, FloatArray,
                              FloatArray, float, float] = (
            np.zeros(14), np.zeros(1, dtype=np.int64), np.zeros(n), np.zeros(n), np.zeros(n),
            1.0, 1.0)
        self.reset()
        self._warm_up()

    def attach_watch(self, watch: StreamWatch) -> None:
        """Feed ``watch`` (:class:`replays.plant_stats.StreamWatch` of this robot's cables)
        from the plant's own kernels: each setpoint :meth:`step` is given is its
        ``setpoint``, each :meth:`state` read its ``plant`` (one state read per setpoint,
        as :class:`PybulletRig` reads it)."""
        if watch.setpoint_arrays[1].shape[1] != self._n:
            raise ValueError(f"the watch is for {watch.setpoint_arrays[1].shape[1]} cables, "
                             f"the plant has {self._n}")
        self._watch = watch
        self._watch_sp = watch.setpoint_arrays
        self._watch_pl = watch.plant_arrays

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

    def _read_body(self) -> None:
        """Read pybullet's body state (com, quaternion, com velocity, angular velocity,
        world) once after each change: the next step, the state read and the robust PID
        all use it."""
        cid, body = self._client, self._body
        com, quat = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        vel, omega = pb.getBaseVelocity(body, physicsClientId=cid)
        self._read = (com, quat, vel, omega)

    def _body_state(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Reference point p, rotation R (F_p), com velocity and angular velocity (world)."""
        com, quat, vel, omega = self._read
        R = np.reshape(pb.getMatrixFromQuaternion(quat, physicsClientId=self._client), (3, 3))
        R = R @ self._q.T
        p = np.asarray(com) - R @ self.robot.com
        return p, R, np.asarray(vel), np.asarray(omega)

    def true_pose(self) -> FloatArray:
        """The platform pose from pybullet: x, y, z, roll, pitch, yaw (m, rad):
        R = R_in Q^T, p = p_com - R_in (Q^T c), roll = atan2(R21, R22), pitch = asin(-R20),
        yaw = atan2(R10, R00) (DESIGN.md; :func:`replays.plant_kernel.read_state`)."""
        cables, pose = np.empty((2, self._n)), np.empty(12)
        com, quat, _, _ = self._read
        pk.read_state(self._geo, self._ws, self._com_in, self._qt, com, quat, cables, pose)
        return pose[6:]

    # ------------------------------------------------------------------ simulation

    def reset(self, pose: ArrayLike | None = None) -> None:
        """Place the platform at rest at ``pose`` (home by default) with the winches holding
        it: L0 = L / (1 + T / EA), T the QP static tensions (no jump at the start)."""
        pose = self.robot.home_pose if pose is None else np.asarray(pose, dtype=float)
        lengths, tensions = static_tensions(self.robot, pose)
        rest = lengths / (1.0 + tensions / self.ea)
        self._set_pose(pose)
        self._read_body()
        if self._pid:
            self._winch = None
            self._ws = np.zeros((self._n, pk.WS_COLUMNS))
            self._par = np.zeros(pk.PAR_SIZE)
        else:
            self._winch = make_drive(self.drive, rest.tolist(), self.h, tensions.tolist())
            self._ws, self._par = self._winch.ws, self._winch.par  # shared with the bank
        ws = self._ws
        ws[:, pk.X] = rest
        ws[:, pk.CMD_L] = rest
        ws[:, pk.CMD_V] = 0.0
        ws[:, pk.TENSION] = tensions
        ws[:, pk.TCMD] = tensions
        ws[:, pk.LENGTH] = lengths
        ws[:, pk.TMIN] = self.controller.tension_min
        ws[:, pk.TMAX] = self.controller.tension_max
        self._ff_tensions[:] = tensions
        self._target[:6] = pose
        self._target[6:] = 0.0
        self._target_rotation = matrix_from_rpy(pose[3:])
        self.controller.reset()
        self._estimate = pose.copy()
        self._estimate_rotation = matrix_from_rpy(pose[3:]).ravel()
        self.t = 0.0
        self._steps = 0

    @property
    def _target_pose(self) -> FloatArray:
        """The robust PID's desired pose (x, y, z, roll, pitch, yaw)."""
        return self._target[:6].copy()

    def _warm_up(self) -> None:
        """Call every kernel once on copies of the state, with the argument types a step
        passes (compiled or loaded from the cache now, never in a tick)."""
        com, quat, vel, omega = self._read
        ws = self._ws.copy()
        for code in (pk.SERVO, pk.DOUBLE_LOOP, pk.TENSION_SOURCE):
            pk.physics_step(code, self._geo, ws.copy(), self._par, com, quat, vel, omega)
        pk.take_command(ws, self._cmd, True)
        pk.pid_step(self._geo, ws, self._com_in, self._qc, com, quat, vel, omega,
                    self._target.copy(), self._target_rotation, self._ff_tensions,
                    self._gains, np.zeros(6), self.dt, np.zeros((6, self._n)), np.zeros(6))
        pk.read_state(self._geo, ws, self._com_in, self._qt, com, quat,
                      np.empty((2, self._n)), np.empty(12))
        pk.track(self._points, self._geo, ws, self._estimate.copy(),
                 self._estimate_rotation.copy(), 1e-3, 4, 1e-10)
        pk.set_target(self._target.copy(), np.eye(3), self._staged_target)
        x = np.zeros(self._n)
        acc, rows, inv = self._watch_sp
        for watch in (False, True):
            pk.take_setpoint(ws, x, x, x, True, x.copy(), watch, acc.copy(), rows.copy(), inv)
            pk.read_feedback(self._geo, ws, self._com_in, self._qt, com, quat,
                             np.empty((2, self._n)), np.empty(12), self._estimate, True,
                             watch, acc.copy(), np.zeros(4, dtype=np.int64), x, x, x, 1.0,
                             1.0)
        for code in (pk.SERVO, pk.DOUBLE_LOOP):
            pk.take_and_step(code, self._geo, ws.copy(), self._par, com, quat, vel, omega, x,
                             x, x, x.copy(), True, acc.copy(), rows.copy(), inv)
        v = np.zeros(3)
        pk.set_target_from(self._target.copy(), np.eye(3), self._staged_target, v, v, v, v)
        for fn in (pk.take_setpoint, pk.read_feedback, pk.set_target_from, pk.take_and_step):
            if getattr(fn, "signatures", None):
                # a step never compiles: arrays of other kinds (lists, float32, read-only,
                # strided) raise TypeError and take the checked Python way
                fn.disable_compile()

    def step(self, setpoint: CableSetpoint | None = None, target: Target | None = None,
             read: bool = False) -> RigState | None:
        """Advance one control period dt; ``None`` holds the last command. ``target``
        (desired pose and twist) is used by the robust-pid drive only. ``read``: return
        :meth:`state` after the step (a rig's send reads it every step), else None. A
        setpoint with non-finite or missing entries is not applied (the last command holds) and is
        counted in ``rejected_setpoints``: the loop never sees an exception from here.

        Per physics step one kernel call (:func:`replays.plant_kernel.physics_step`: the
        drive and the net cable wrench; a length-following drive's first one takes the
        setpoint too, :func:`replays.plant_kernel.take_and_step`) and five pybullet calls
        (the wrench at the com as one force and one torque, the step, the state read the
        next step uses)."""
        cid, body, code = self._client, self._body, self._code
        geo, ws, par = self._geo, self._ws, self._par
        world, physics_step = pb.WORLD_FRAME, pk.physics_step
        com, quat, vel, omega = self._read
        first = None
        if setpoint is not None:
            if self._pid:
                self._take(setpoint, target)
            else:  # _take_and_step, written out (~0.2 us a call less)
                try:
                    answer = pk.take_and_step(code, geo, ws, par, com, quat, vel, omega,
                                              setpoint.lengths, setpoint.velocities,
                                              setpoint.tensions, self._ff_tensions,
                                              self._watch is not None, *self._watch_sp)
                except TypeError:
                    self._take_checked(setpoint, None)
                else:
                    if not answer[0]:
                        self.rejected_setpoints += 1
                    first = answer[1:]
        if self._pid:
            self._control_tensions()
        for _ in range(self.substeps):  # pybullet's arguments positional: ~0.3 us each less
            if first is None:
                fx, fy, fz, tx, ty, tz = physics_step(code, geo, ws, par, com, quat, vel,
                                                      omega)
            else:
                fx, fy, fz, tx, ty, tz = first
                first = None
            _apply_force(body, -1, (fx, fy, fz), com, world, cid)
            _apply_torque(body, -1, (tx, ty, tz), world, cid)
            _step_simulation(cid)
            com, quat = _base_pose(body, cid)
            vel, omega = _base_velocity(body, cid)
        self._read = (com, quat, vel, omega)
        self.t += self.dt
        self._steps += 1
        if self.estimate_every and self._steps % self.estimate_every == 0:
            self.estimated_pose()
        return self.state() if read else None

    def _take(self, setpoint: CableSetpoint, target: Target | None) -> None:
        """Take the setpoint's command if complete and finite (robust-pid: with its
        tensions and the target), else count it rejected; the attached watch sees it.

        One :func:`replays.plant_kernel.take_setpoint` call on the setpoint's own arrays;
        arrays the kernel was not built for (lists, other dtypes or layouts) take
        :meth:`_take_checked`."""
        try:
            ok = pk.take_setpoint(self._ws, setpoint.lengths, setpoint.velocities,
                                  setpoint.tensions, self._pid, self._ff_tensions,
                                  self._watch is not None, *self._watch_sp)
        except TypeError:
            self._take_checked(setpoint, target)
            return
        if not ok:
            self.rejected_setpoints += 1
        elif self._pid:
            self._set_target(setpoint, target)

    def _take_checked(self, setpoint: CableSetpoint, target: Target | None) -> None:
        """:meth:`_take` of a setpoint whose fields are not float64 arrays: staged as
        arrays, checked, then taken by :func:`replays.plant_kernel.take_command`."""
        if self._watch is not None:
            self._watch.setpoint(setpoint.lengths, setpoint.tensions)
        cmd, shape = self._cmd, (self._n,)
        try:
            lengths = np.asarray(setpoint.lengths, dtype=float)
            velocities = np.asarray(setpoint.velocities, dtype=float)
            ok = lengths.shape == shape and velocities.shape == shape
            if ok:
                cmd[0] = lengths
                cmd[1] = velocities
            if ok and self._pid:
                tensions = np.asarray(setpoint.tensions, dtype=float)
                ok = tensions.shape == shape
                if ok:
                    cmd[2] = tensions
        except (TypeError, ValueError):
            ok = False
        if not (ok and pk.take_command(self._ws, cmd, self._pid)):
            self.rejected_setpoints += 1
            return
        if self._pid:
            self._ff_tensions[:] = cmd[2]
            self._set_target(setpoint, target)

    # ------------------------------------------------------------------ robust PID

    def _set_target(self, setpoint: CableSetpoint, target: Target | None) -> None:
        """Desired pose/twist: ``target`` if given, else FK of the commanded lengths."""
        if target is not None:
            staged = self._staged_target
            try:
                taken = pk.set_target_from(self._target, self._target_rotation, staged,
                                           target.position, target.rpy, target.velocity,
                                           target.angular_velocity)
            except (AttributeError, TypeError):  # not float64 arrays: the checked way
                taken = -1
            if taken >= 0:
                if not taken:
                    self.rejected_setpoints += 1  # keep the previous target
                return
            try:
                for k, name in enumerate(("position", "rpy", "velocity", "angular_velocity")):
                    value = np.asarray(getattr(target, name), dtype=float)
                    if value.shape != (3,):
                        raise ValueError(name)
                    staged[k] = value
                ok = True
            except (AttributeError, TypeError, ValueError):
                ok = False
            if not (ok and pk.set_target(self._target, self._target_rotation, staged)):
                self.rejected_setpoints += 1  # keep the previous target
            return
        ws = self._ws
        lengths = ws[:, pk.CMD_L] * (1.0 + self._ff_tensions / self.ea)
        try:
            sol = forward_kinematics(self.robot, lengths, guess=self._target[:6],
                                     residual_tol=1e-3)
        except ForwardKinematicsError:
            return  # keep the previous target
        self._target[:3] = sol.position
        self._target[3:6] = sol.rpy
        self._target_rotation = np.ascontiguousarray(sol.rotation, dtype=float)
        A = inverse_kinematics_rotation(self.robot, sol.position, sol.rotation).structure_matrix
        # l_dot = -A^T twist  ->  least-squares twist
        self._target[6:] = np.linalg.lstsq(-A.T, ws[:, pk.CMD_V].copy(), rcond=None)[0]

    def _control_tensions(self) -> None:
        """Seed 002 Eqs. (26)-(31) at the measured pose -> the commanded tensions: one
        :func:`replays.plant_kernel.pid_step` call; when the internal-force solution leaves
        the tension box, the box QP (:func:`cdpr.tension.distribute`) of the same wrench,
        as :meth:`cdpr.control.RobustPID.update` does."""
        com, quat, vel, omega = self._read
        ctl = self.controller
        integral = ctl.integral
        if not (integral.flags.writeable and integral.flags.c_contiguous):
            ctl.integral = integral = np.array(integral, dtype=float)
        A, wrench = self._pid_A, self._pid_wrench
        ok = pk.pid_step(self._geo, self._ws, self._com_in, self._qc, com, quat, vel, omega,
                         self._target, self._target_rotation, self._ff_tensions, self._gains,
                         integral, self.dt, A, wrench)
        ctl.feasible = True
        if not ok:
            sol = distribute(A, wrench, ctl.tension_min, ctl.tension_max, "qp",
                             previous=self._ff_tensions)
            ctl.feasible = bool(sol.feasible)
            tau = np.asarray(sol.tensions, dtype=float)
            self._ws[:, pk.TCMD] = np.where(tau > 0.0, tau, 0.0)  # never negative (nor NaN)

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
        return self._ws[:, pk.TENSION].copy()

    @property
    def encoder_lengths(self) -> FloatArray:
        """Rest lengths L0 paid out by the winches, m."""
        return self._ws[:, pk.X].copy()

    def state(self) -> RigState:
        """Encoder lengths L0, tensions, the pose estimate (position/rpy: the latest FK
        estimate, or the true pose when ``estimate_every`` is 0) and the true pose; the
        tensions also go to the attached watch (one
        :func:`replays.plant_kernel.read_feedback` call)."""
        cables, pose = np.empty((2, self._n)), np.empty(12)
        com, quat, _, _ = self._read
        pk.read_feedback(self._geo, self._ws, self._com_in, self._qt, com, quat, cables, pose,
                         self._estimate, self.estimate_every != 0, self._watch is not None,
                         *self._watch_pl)
        return _new_rig_state(self.t, cables[0], cables[1], pose[0:3], pose[3:6], pose[6:9],
                              pose[9:12])

    def estimated_pose(self, residual_tol: float = 1e-3) -> FloatArray:
        """Pose by forward kinematics of the stretch-corrected encoder lengths L0 (1 + T/EA),
        warm-started from the previous estimate (x, y, z, roll, pitch, yaw).

        The measured tensions include the damper force, so while moving the corrected
        lengths are slightly inconsistent (no pose realises them exactly, residuals ~1e-7 m);
        the estimate is their least-squares pose, accepted up to a length residual
        ``residual_tol`` (m). First a few Gauss-Newton steps from the previous estimate
        (:func:`replays.plant_kernel.track`: between estimates the platform moves
        millimetres, where Gauss-Newton converges quadratically); if they do not converge,
        :func:`cdpr.forward.forward_kinematics` (Levenberg-Marquardt, ~0.3 ms). If that
        fails too (counted in ``estimate_failures``) the previous estimate stands.
        """
        if self._track(residual_tol):
            return self._estimate.copy()
        ws = self._ws
        lengths = ws[:, pk.X] * (1.0 + ws[:, pk.TENSION] * (1.0 / self._geo[:, pk.EA]))
        try:
            sol = forward_kinematics(self.robot, lengths, guess=self._estimate,
                                     residual_tol=residual_tol)
        except ForwardKinematicsError:
            self.estimate_failures += 1
            return self._estimate.copy()
        self._estimate = np.concatenate([sol.position, sol.rpy])
        self._estimate_rotation = np.ascontiguousarray(sol.rotation, dtype=float).ravel()
        return self._estimate.copy()

    def _track(self, residual_tol: float, iterations: int = 4, tol: float = 1e-10) -> bool:
        """Gauss-Newton from the last estimate on the stretch-corrected encoder lengths
        (:func:`replays.plant_kernel.track`); True (the estimate set) when converged."""
        return bool(pk.track(self._points, self._geo, self._ws, self._estimate,
                             self._estimate_rotation, residual_tol, iterations, tol))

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

    def watch(self, watch: StreamWatch) -> None:
        """Feed ``watch`` with every setpoint sent and the state read after it, inside the
        plant's kernels (:meth:`CablePlant.attach_watch`; a replay's statistics)."""
        self.plant.attach_watch(watch)

    def send(self, setpoint: CableSetpoint, target: Target | None = None) -> None:
        """Step the plant with ``setpoint`` (and the desired platform state ``target``,
        used by the robust-pid drive) for the time it stands for (see the class)."""
        plant = self.plant
        n = self._periods(float(setpoint.t)) if self.follow_clock else 1
        if n == 1:  # one dt per setpoint: the step and the state read in one call
            self._latest = plant.step(setpoint, target, True)
            return
        plant.step(setpoint, target)
        for _ in range(n - 1):
            plant.step(None)
        self.catch_up_steps += n - 1
        self._latest = plant.state()

    def feedback(self) -> RigState | None:
        """The state after the last :meth:`send` (None before the first, and once read)."""
        latest, self._latest = self._latest, None
        return latest

    def close(self) -> None:
        """Disconnect the plant."""
        self.plant.close()
