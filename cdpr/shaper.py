"""The final per-cable shaper: the last stage before the rig (DESIGN.md "The setpoint
stream (the rig's contract)").

Per cable i, consecutive commanded lengths l_k (the compensated lengths the rig is sent)
keep to the rig's rate limits at the loop's step h (the nominal period on the fixed-rate
loop)::

    |l_k - l_{k-1}| <= v_max,i h                      (speed)
    |(l_k - l_{k-1}) / h - v_{k-1}| <= a_max,i h      (acceleration; with h constant:
                                                       |l_k - 2 l_{k-1} + l_{k-2}| <= a_max h^2)

with ``v_{k-1} = (l_{k-1} - l_{k-2}) / h`` the previous backward difference. A setpoint
that keeps them passes untouched (its velocities clipped to ``+-v_max`` only); the
limiter plans within them, so that is almost every tick. Otherwise the cable's step
follows the target with the time-optimal braking curve of the discrete double integrator
(step change ``q = a_max h^2`` per tick): beyond the target's own step ``f`` (its rate
``l_dot h``, clipped), the relative step towards the remaining error ``r`` is at most
``s(r) = (sqrt(q^2 + 8 q |r|) - q) / 2``, the largest step from which the ticks
``s, s - q, s - 2q, ...`` stop within ``|r|`` (no overshoot of a held target); the step is
then clipped into the speed and acceleration bands (never empty: ``|v_{k-1}| <= v_max``
by induction). A shaped cable's velocity is its step / h and its motor angle is
recomputed from the shaped length (paper 9 Eq. (6), as :mod:`cdpr.setpoint`). A
non-finite length holds the cable (decelerating within the band); before any setpoint,
it is the home length.

Shaping is per cable: a shaped stream is no longer the exact IK of one pose (the cables
pull against each other), which is why the limiter keeps the platform within what these
limits allow (:func:`washout.limiter.cable_rate_scale`) and the shaper is the guarantee,
not the planner. A stall of the loop is a hold: the shaper's state is the last sent
setpoint, and the next one starts from it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cdpr.cable import length_per_motor_radian
from cdpr.jit import kernel
from cdpr.kinematics import inverse_kinematics_rotation
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy

FloatArray = NDArray[np.float64]

V_MAX, A_MAX, HOME, KC = range(4)
"""Rows of the shaper's parameters (4, m): max speed [m/s], max acceleration [m/s^2],
home lengths [m], k_c [m/rad] (motor angle q = (l0 - l_h) / k_c)."""
NAME = "cable-rate"
"""The shaper's name in a target's ``limited`` when it acted."""


@kernel
def shape_kernel(lengths: FloatArray, velocities: FloatArray, angles: FloatArray,
                 state: FloatArray, params: FloatArray, h: float) -> int:
    """Shape one setpoint's rows in place (module docstring); returns the number of
    cables changed.

    Parameters
    ----------
    lengths, velocities, angles : ndarray (m,), the setpoint's commanded lengths (m),
        rates (m/s) and motor angles (rad); written where shaped.
    state : ndarray (2 m + 1,), the shaper's memory: the last sent lengths (m), their
        backward-difference velocities (m/s), and 1.0 once primed (0.0: the next setpoint
        is taken as it is, at rest).
    params : ndarray (4, m), rows :data:`V_MAX`, :data:`A_MAX`, :data:`HOME`, :data:`KC`.
    h : float, the step since the last setpoint, s (> 0).
    """
    m = lengths.shape[0]
    acted = 0
    primed = state[2 * m] > 0.0
    for i in range(m):
        vm = params[V_MAX, i]
        vel = velocities[i]
        if not primed:  # the first setpoint is taken as it is, at rest
            if not math.isfinite(lengths[i]):  # the home length
                lengths[i] = params[HOME, i]
                angles[i] = 0.0
                acted += 1
            state[i] = lengths[i]
            state[m + i] = 0.0
            if not abs(vel) <= vm:
                velocities[i] = 0.0 if vel != vel else math.copysign(vm, vel)
                acted += 1
            continue
        l1 = state[i]
        v1 = state[m + i]
        d_max = vm * h
        q = params[A_MAX, i] * h * h
        d1 = v1 * h
        lo = d1 - q
        if lo < -d_max:
            lo = -d_max
        hi = d1 + q
        if hi > d_max:
            hi = d_max
        e = lengths[i] - l1
        if lo <= e <= hi:  # NaN fails: shaped below
            state[i] = lengths[i]
            state[m + i] = e / h
            if not abs(vel) <= vm:
                velocities[i] = 0.0 if vel != vel else math.copysign(vm, vel)
                acted += 1
            continue
        if not (math.isfinite(e) and math.isfinite(vel)):  # hold the cable
            e = 0.0
            vel = 0.0
        ff = (vel if abs(vel) <= vm else math.copysign(vm, vel)) * h
        r = e - ff
        s = abs(r)
        if math.isfinite(q):
            s_brake = 0.5 * (math.sqrt(q * q + 8.0 * q * abs(r)) - q)
            if s_brake < s:
                s = s_brake
        d = ff + math.copysign(s, r)
        if d < lo:
            d = lo
        if d > hi:
            d = hi
        length = l1 + d
        lengths[i] = length
        velocities[i] = d / h
        angles[i] = (length - params[HOME, i]) / params[KC, i]
        state[i] = length
        state[m + i] = d / h
        acted += 1
    state[2 * m] = 1.0
    return acted


class CableShaper:
    """The shaper's limits and memory for one robot at one loop period; see the module
    docstring. :meth:`apply` shapes a :class:`~cdpr.setpoint.CableSetpoint` (the object
    path); :attr:`kernel_arrays` are what a caller's compiled tick passes to
    :func:`shape_kernel` (:mod:`bridge.fastpath`).

    Parameters
    ----------
    robot : Robot
        ``cable_max_speed``, ``cable_max_acceleration`` (robot file ``max_speed``,
        ``max_acceleration``), the drums (motor angles) and the home pose.
    period : float
        The loop's nominal period, s: the step of every setpoint unless told otherwise.

    Attributes
    ----------
    actions : int
        Setpoints changed so far (one count per setpoint, whatever the cables).
    """

    def __init__(self, robot: Robot, period: float) -> None:
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"the shaper's period must be > 0 s, got {period}")
        self.robot = robot
        self.period = float(period)
        m = robot.n_cables
        P = self.params = np.zeros((4, m))
        P[V_MAX] = robot.cable_max_speed
        P[A_MAX] = robot.cable_max_acceleration
        P[HOME] = inverse_kinematics_rotation(robot, robot.home_position,
                                              matrix_from_rpy(robot.home_rpy)).lengths
        P[KC] = length_per_motor_radian(robot.drum_radius, robot.groove_pitch,
                                        robot.gear_ratio)
        self.state = np.zeros(2 * m + 1)
        self.actions = 0
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load) :func:`shape_kernel` now, on copies, for the rows of a
        setpoint and of a rig message (both C-contiguous float64 rows); then no tick
        compiles it."""
        rows = np.tile(self.params[HOME], (4, 1))
        state = self.state.copy()
        for _ in range(2):
            shape_kernel(rows[0], rows[1], rows[3], state, self.params, self.period)
        if getattr(shape_kernel, "signatures", None):
            shape_kernel.disable_compile()

    @property
    def kernel_arrays(self) -> tuple[FloatArray, FloatArray]:
        """``(state, params)`` of :func:`shape_kernel`."""
        return self.state, self.params

    @property
    def primed(self) -> bool:
        """Whether a setpoint was sent (the next one is shaped against it)."""
        return bool(self.state[-1] > 0.0)

    @property
    def last_lengths(self) -> FloatArray:
        """The last sent lengths, m (a copy)."""
        return self.state[:self.robot.n_cables].copy()

    def reset(self) -> None:
        """Forget the last setpoint: the next is taken as it is (the rig's start)."""
        self.state[:] = 0.0

    def apply(self, lengths: FloatArray, velocities: FloatArray, angles: FloatArray,
              h: float | None = None) -> bool:
        """Shape a setpoint's rows in place (writeable C-contiguous float64 (m,) arrays);
        ``h`` the step since the last one, s (default :attr:`period`). True when it
        changed anything (counted in :attr:`actions`)."""
        acted = shape_kernel(lengths, velocities, angles, self.state, self.params,
                             self.period if h is None else float(h)) > 0
        self.actions += acted
        return acted


_GEOMETRY: dict[tuple[bytes, int], tuple[FloatArray, ...]] = {}
_GEOMETRY_SIZE = 8


def _box_geometry(robot: Robot, points: int) -> tuple[FloatArray, ...]:
    """The rate-independent part of :func:`cable_rate_bounds` on the ``points``-per-axis
    grid of the box: ``|u|``, ``|E^T (Rb x u)|``, ``|E|``, the lengths, ``|Rb|`` and
    ``|Rb x u|`` per pose and cable. Cached by the geometry's bytes (box, anchors,
    attachments, dof): the safety limiter asks for three bounds of the same robot, and a
    grid of 5^6 poses costs ~50 ms to build. The arrays are shared: read only."""
    lo, hi = robot.workspace.lower, robot.workspace.upper
    key = (b"".join(np.ascontiguousarray(x, float).tobytes() for x in
                    (lo, hi, robot.anchors, robot.attachments)) + bytes([robot.dof]), points)
    got = _GEOMETRY.get(key)
    if got is not None:
        return got
    axes = [np.linspace(lo[k], hi[k], points) if hi[k] > lo[k] else np.array([lo[k]])
            for k in range(6)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 6)
    R = matrix_from_rpy(grid[:, 3:])
    arms = np.einsum("njk,ik->nij", R, robot.attachments)  # (n, m, 3)
    to_anchor = robot.anchors[None, :, :] - (grid[:, None, :3] + arms)
    lengths = np.linalg.norm(to_anchor, axis=-1)
    u = to_anchor / lengths[..., None]
    moment = np.cross(arms, u)  # Rb x u
    b, g = grid[:, 4], grid[:, 5]
    cb, sb, cg, sg = np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    E = np.zeros((grid.shape[0], 3, 3))
    E[:, 0, 0], E[:, 0, 1] = cg * cb, -sg
    E[:, 1, 0], E[:, 1, 1] = sg * cb, cg
    E[:, 2, 0], E[:, 2, 2] = -sb, 1.0
    if robot.dof != 6:  # planar: rotation about z only, its rate is omega_z
        E = np.zeros_like(E)
        E[:, 2, 2] = 1.0
    rot = np.abs(np.einsum("nji,nmj->nmi", E, moment))  # |E^T (Rb x u)|, (n, m, 3)
    arm = np.linalg.norm(arms, axis=-1)
    got = (np.abs(u), rot, np.abs(E), lengths, arm, np.linalg.norm(moment, axis=-1))
    for x in got:
        x.flags.writeable = False
    if len(_GEOMETRY) >= _GEOMETRY_SIZE:
        del _GEOMETRY[next(iter(_GEOMETRY))]
    _GEOMETRY[key] = got
    return got


def cable_rate_bounds(robot: Robot, velocity: FloatArray, acceleration: FloatArray,
                      points: int = 5) -> tuple[FloatArray, FloatArray]:
    """Upper bounds of every cable's speed (m/s) and acceleration (m/s^2) over the safe
    box, for platform motions whose axes keep independently to ``velocity`` and
    ``acceleration`` (6 each: x, y, z in m/s, m/s^2; roll, pitch, yaw rates in rad/s,
    rad/s^2: the safety limiter's per-axis limits).

    Per pose of a ``points``-per-axis grid of the box (every corner included), with
    ``u_i`` the unit cable direction, ``Rb_i`` the arm and ``E`` the map of rpy rates to
    the angular velocity (``omega = E r``, :func:`cdpr.rotation.angular_rates_from_rpy_rates`):

    * speed, ``l_dot_i = -u_i . v - (Rb_i x u_i) . E r`` (seed 000 Eq. (10)):
      ``sum_k |u_ik| v_k + sum_k |(E^T (Rb_i x u_i))_k| w_k``, exact for the box of rates;
    * acceleration, ``l_ddot_i = -u_i . a_B + (|v_B|^2 - (u_i . v_B)^2) / l_i`` with
      ``a_B = a + alpha x Rb + omega x (omega x Rb)``, ``alpha = E r_dot + E_dot r``,
      ``v_B = v + omega x Rb``: the same sums for ``a`` and ``E r_dot``, plus the
      triangle bounds ``|Rb x u| |E_dot r| + |omega|^2 |Rb| + |v_B|^2 / l``.

    The maxima over the grid poses, per cable (a grid, as ``cablesim workspace``; between
    grid points the bound is not proven, the caller keeps a margin).
    """
    abs_u, rot, abs_e, lengths, arm, moment_norm = _box_geometry(robot, points)
    v, w = np.asarray(velocity[:3], float), np.asarray(velocity[3:], float)
    a, al = np.asarray(acceleration[:3], float), np.asarray(acceleration[3:], float)
    speed = abs_u @ v + rot @ w
    omega = np.linalg.norm(abs_e @ w, axis=-1)[:, None]  # |omega| <= |E| w per axis
    wa, wb, wg = w
    e1 = wa * wb + wa * wg + wg * wb
    e_dot = math.sqrt(2.0 * e1 * e1 + (wa * wb) ** 2) if robot.dof == 6 else 0.0
    v_b = np.linalg.norm(v) + omega * arm
    accel = (abs_u @ a + rot @ al + moment_norm * e_dot
             + omega * omega * arm + v_b * v_b / lengths)
    return speed.max(axis=0), accel.max(axis=0)
