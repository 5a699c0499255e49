"""Classical washout (Reid & Nahon structure): high-pass translation, tilt coordination,
high-pass rotation.

Reid, L. D. & Nahon, M. A. (1985), *Flight simulation motion-base drive algorithms: Part 1
- Developing and testing the equations*, UTIAS Report 296: the specific force and the
angular velocity of the vehicle are scaled and limited, the high frequencies of both are
reproduced by platform motion that returns to centre, and the sustained specific force is
reproduced by tilting the platform under gravity, slowly enough to go unnoticed.

Per step (vehicle frame ISO 8855 = platform axes at the neutral pose; SI units):

1. Head point. The specific force is taken where the player's vestibular system is, at
   the offset r (F_p) from the platform reference point P (rigid-body transfer):
   ``f_h = f + w' x r + w x (w x r)``, with w the vehicle angular velocity (body frame) and
   w' its filtered derivative ``s / (tau_d s + 1) w`` (no per-sample differencing: a held
   or stepped input gives a bounded w').
2. Gravity out, scale, soft limit per axis: ``a = L tanh(k (f_h - (0, 0, g)) / L)``. A
   vehicle at rest on flat ground gives a = 0 exactly, hence zero filter input and no
   motion at all. The angular velocity likewise: ``w_s = L_w tanh(k_w w / L_w)``.
3. Translational channel, per axis, the third-order washout
   ``W(s) = s^2 / (s^2 + 2 zeta omega_n s + omega_n^2) * s / (s + omega_b)``
   (optionally times ``1 / (tau s + 1)``), integrated twice: position
   ``X = W / s^2 A``, velocity ``W / s A``, acceleration ``W A``, three outputs of one
   state-space model. A sustained acceleration returns the cabin to centre: X(s) for a
   step of a0 is ``a0 / ((s^2 + 2 zeta omega_n s + omega_n^2)(s + omega_b))`` -> 0.
4. Tilt coordination: ``f_lp = omega^2 / (s^2 + 2 zeta omega s + omega^2) a`` for x and y;
   target angles (DESIGN.md sign sense, ``f_x = -g sin(pitch)``, ``f_y = +g sin(roll)``)
   ``pitch* = asin(-f_lp,x / g)``, ``roll* = asin(f_lp,y / g)``, clipped to the max tilt;
   braking (f_x < 0) pitches nose-down (positive pitch), a left turn (f_y > 0) rolls the
   right side down (positive roll), a forward surge pitches nose-up (negative pitch).
   The platform follows the target under a rate limit (default 3 deg/s, the tilt
   perception threshold of Groen & Bles 2004) and an acceleration limit, see
   :func:`track_tilt`.
5. Rotational channel, per axis, ``s^2 / (s^2 + 2 zeta omega_n s + omega_n^2)`` times
   ``1 / (tau_r s + 1)`` on w_s, integrated once to an angle (outputs angle, rate and
   angular acceleration of one model); yaw is washed out hard (the rig has +-10 deg).
6. Cue angles = tilt + rotational (roll, pitch; yaw rotational only), the small-angle sum
   of Reid & Nahon; the Euler-rate transformation T_s of the original is omitted (vehicle
   angles are not needed and the cue angles stay small); specific force is used in body
   axes (no rotation into the inertial frame), also a small-angle simplification.

All linear parts (translational, tilt low-pass, rotational: 22 outputs) form one model
stepped with exact first-order hold (:mod:`washout.filters`), so the motion is the same at
60, 250 or 1000 Hz. Filter start: the high-pass channels start in the steady state of the
first sample (a game joined mid-corner gives no translational kick), the tilt low-pass
starts at rest (tilt builds up under the rate limit).
"""

from __future__ import annotations

import math

import numpy as np

from cdpr.jit import kernel
from cdpr.robot import Robot
from washout.cueing import (
    ACCELERATION,
    ANGULAR_ACCELERATION,
    ANGULAR_VELOCITY,
    MIN_DT,
    POSITION,
    QUATERNION,
    ROTATION_LIMIT,
    RPY,
    RPY_ACCELERATION,
    RPY_RATE,
    SCALE_LIMIT,
    SOFT_LIMIT_KNEE,
    TARGET_SIZE,
    TILT_ACCELERATION,
    TILT_CLIP,
    TILT_RATE,
    VELOCITY,
    TargetBuilder,
    compose_level,
    new_target,
    soft_limit,
)
from washout.filters import (
    DT_RESOLUTION,
    FloatArray,
    LtiFilter,
    first_order_high_pass,
    first_order_low_pass,
    foh_step,
    second_order_high_pass,
    second_order_low_pass,
    series,
    substeps,
)
from washout.messages import GRAVITY, PlatformTarget, VehicleState
from washout.profile import Profile

TILT_SUBSTEP = 1e-3
"""Longest integration sub-step of the (non-linear) tilt tracker, s."""

TILT_RATE_LOOP = 40.0
"""Bandwidth of the tilt tracker's inner rate loop, rad/s (chosen here: 25 ms, fast
against the 3 deg/s ramps it shapes; 0.04 per 1 ms sub-step keeps Euler accurate)."""

TILT_BRAKING_FRACTION = 0.8
"""Share of the acceleration limit the tracker plans to brake with (margin for the inner
loop's lag, so that it stops at the target without overshoot)."""

_S = np.array([1.0, 0.0])  # s
_S2 = np.array([1.0, 0.0, 0.0])  # s^2
_S3 = np.array([1.0, 0.0, 0.0, 0.0])  # s^3


def translational_filter(omega_n: float, zeta: float, omega_b: float,
                         tau: float = 0.0) -> LtiFilter:
    """One axis of the translational channel: outputs position, velocity, acceleration.

    ``W(s) = s^3 / ((s^2 + 2 zeta omega_n s + omega_n^2)(s + omega_b)(tau s + 1))`` on the
    specific force (m/s^2); position ``W / s^2`` (m), velocity ``W / s`` (m/s),
    acceleration ``W`` (m/s^2).
    """
    _, den = series(second_order_high_pass(omega_n, zeta), first_order_high_pass(omega_b),
                    first_order_low_pass(tau))
    return LtiFilter.from_transfer_functions([_S, _S2, _S3], den)


def tilt_low_pass(omega_n: float, zeta: float) -> LtiFilter:
    """``omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)``: outputs value and derivative."""
    num, den = second_order_low_pass(omega_n, zeta)
    return LtiFilter.from_transfer_functions([num, np.polymul(num, _S)], den)


def rotational_filter(omega_n: float, zeta: float, tau: float) -> LtiFilter:
    """One rotational axis: ``s^2 / (s^2 + 2 zeta omega_n s + omega_n^2) / (tau s + 1)`` on
    the angular velocity; outputs angle (rad, ``/ s``), rate (rad/s), acceleration (``* s``).
    """
    _, den = series(second_order_high_pass(omega_n, zeta), first_order_low_pass(tau))
    return LtiFilter.from_transfer_functions([_S, _S2, _S3], den)


# The kernels' array of a ClassicalWashout (float64): parameters, then the tracker's state.
_R = 0  # [0:3] head offset r, m
_LIMIT = 3  # [3:21] soft limit of the six inputs (soft_limit's k, L, knee)
_TILT_ON = 21  # 1.0: tilt coordination enabled
_SIN_MAX = 22  # sin of the max tilt
_TILT_MAX = 23  # max tilt, rad
_RATE_MAX = 24  # tilt rate limit, rad/s
_ACC_MAX = 25  # tilt acceleration limit, rad/s^2
_BRAKE2 = 26  # 2 b = 2 TILT_BRAKING_FRACTION a_max, rad/s^2
_GAIN = 27  # tracking gain k, 1/s
_SUBSTEP = 28  # TILT_SUBSTEP, s
_RATE_LOOP = 29  # TILT_RATE_LOOP, rad/s
_G = 30  # GRAVITY, m/s^2
_HOME = 31  # [31:34] home position, m (zeros for a tilted home: TargetBuilder composes)
_TRACKER = 34  # [34:44] angle, rate, acceleration, target, feed-forward; (roll, pitch) each
_WORK_SIZE = 44

_LIMIT_NAMES = (SCALE_LIMIT, ROTATION_LIMIT, TILT_CLIP, TILT_RATE, TILT_ACCELERATION)
_LIMITED = tuple(tuple(name for i, name in enumerate(_LIMIT_NAMES) if bits >> i & 1)
                 for bits in range(1 << len(_LIMIT_NAMES)))
"""``limited`` for each value of :func:`classical_step`'s bits."""
# the target block's fields (washout.cueing's offsets), as slices
_P = slice(POSITION, POSITION + 3)
_RPY = slice(RPY, RPY + 3)
_Q = slice(QUATERNION, QUATERNION + 4)
_V = slice(VELOCITY, VELOCITY + 3)
_W = slice(ANGULAR_VELOCITY, ANGULAR_VELOCITY + 3)
_A = slice(ACCELERATION, ACCELERATION + 3)
_AL = slice(ANGULAR_ACCELERATION, ANGULAR_ACCELERATION + 3)
_RPY_RATE = slice(RPY_RATE, RPY_RATE + 3)
_RPY_ACC = slice(RPY_ACCELERATION, RPY_ACCELERATION + 3)


@kernel
def head_inputs(work: FloatArray, f: FloatArray, w: FloatArray, wd: FloatArray,
                u: FloatArray) -> int:
    """The six soft-limited inputs of the linear model (module notes, steps 1-2).

    ``f_h = f + w' x r + w x (w x r) - (0, 0, g)`` (m/s^2) and w (rad/s), components
    written out, then :func:`~washout.cueing.soft_limit` per axis.

    Parameters
    ----------
    work : ndarray
        The washout's kernel array (r, soft-limit parameters, g).
    f, w, wd : ndarray, shape (3,)
        Specific force (m/s^2), angular velocity (rad/s) and its filtered derivative
        (rad/s^2), body frame.
    u : ndarray, shape (6,)
        Output.

    Returns
    -------
    int
        The soft limit's bits (0-2 specific force, 3-5 angular velocity).
    """
    wx, wy, wz = w[0], w[1], w[2]
    ax, ay, az = wd[0], wd[1], wd[2]
    rx, ry, rz = work[_R], work[_R + 1], work[_R + 2]
    cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx  # w x r
    u[0] = f[0] + (ay * rz - az * ry) + (wy * cz - wz * cy)
    u[1] = f[1] + (az * rx - ax * rz) + (wz * cx - wx * cz)
    u[2] = f[2] - work[_G] + (ax * ry - ay * rx) + (wx * cy - wy * cx)
    u[3], u[4], u[5] = wx, wy, wz
    return soft_limit(work[_LIMIT:_LIMIT + 18], u, u)


@kernel
def _clip(x: float, limit: float) -> tuple[float, bool]:
    """x clipped to [-limit, limit], and whether it was outside (NaN passes, not outside)."""
    if x > limit:
        return limit, True
    if x < -limit:
        return -limit, True
    return x, False


@kernel
def track_tilt(work: FloatArray, dt: float, s_roll: float, ds_roll: float, s_pitch: float,
               ds_pitch: float) -> int:
    """Move the tilt angles towards ``asin(s)`` under rate and acceleration limits.

    Parameters
    ----------
    work : ndarray
        The washout's kernel array: limits, gains and the tracker's state (updated).
    dt : float
        Step, s; integrated in equal sub-steps h <= :data:`TILT_SUBSTEP` with the
        target interpolated linearly across the step.
    s_roll, ds_roll, s_pitch, ds_pitch : float
        ``sin`` of the target angles (``f_lp,y / g``, ``-f_lp,x / g``) and their rates
        (1/s), from the low-pass states.

    Returns
    -------
    int
        Bits: 1 clipped, 2 rate limited, 4 acceleration limited.

    Notes
    -----
    Per axis, with target theta* (``asin(s)`` clipped to +-max tilt) and its rate
    ``theta*' = s' / sqrt(1 - s^2)`` (feed-forward, 0 when clipped), error
    ``e = theta* - theta``::

        v_des  = clip(theta*' + sign(e) min(k |e|, sqrt(2 b |e|)), +-r_max)
        theta'' = clip(omega_c (v_des - theta'), +-a_max)
        theta' <- clip(theta' + h theta'', +-r_max);  theta <- theta + h theta'

    ``k`` the tracking gain, ``b = 0.8 a_max`` the planned braking (the sqrt term is the
    speed from which the tracker can still stop at the target), ``omega_c`` =
    :data:`TILT_RATE_LOOP`. The tilt rate can never exceed r_max nor the angular
    acceleration a_max; without limits active the tilt follows theta* exactly. A NaN
    input makes the tracker's state NaN and sets no bit.
    """
    bits = 0
    n = substeps(dt, work[_SUBSTEP])
    h = dt / n
    rmax, amax, k, b2 = work[_RATE_MAX], work[_ACC_MAX], work[_GAIN], work[_BRAKE2]
    smax, tmax, loop = work[_SIN_MAX], work[_TILT_MAX], work[_RATE_LOOP]
    for axis in range(2):
        s = s_roll if axis == 0 else s_pitch
        ds = ds_roll if axis == 0 else ds_pitch
        if s >= smax or s <= -smax:
            tgt, ff = math.copysign(tmax, s), 0.0
            bits |= 1
        else:
            tgt = math.asin(s)
            ff = ds / math.sqrt(1.0 - s * s)
        tg0, ff0 = work[_TRACKER + 6 + axis], work[_TRACKER + 8 + axis]
        th, om, al = work[_TRACKER + axis], work[_TRACKER + 2 + axis], 0.0
        for i in range(1, n + 1):
            frac = i / n
            e = tg0 + (tgt - tg0) * frac - th
            ae = e if e >= 0.0 else -e
            mag = k * ae
            if mag * mag > b2 * ae:  # min(k |e|, sqrt(2 b |e|)) with one sqrt at most
                mag = math.sqrt(b2 * ae)
            v_des = ff0 + (ff - ff0) * frac + (mag if e >= 0.0 else -mag)
            v_des, hit = _clip(v_des, rmax)
            if hit:
                bits |= 2
            al, hit = _clip(loop * (v_des - om), amax)
            if hit:
                bits |= 4
            om = _clip(om + h * al, rmax)[0]
            th += h * om
        work[_TRACKER + axis], work[_TRACKER + 2 + axis] = th, om
        work[_TRACKER + 4 + axis] = al
        work[_TRACKER + 6 + axis], work[_TRACKER + 8 + axis] = tgt, ff
    return bits


@kernel
def classical_step(m_deriv: FloatArray, m_lin: FloatArray, state: FloatArray, f: FloatArray,
                   w: FloatArray, dt: float, out: FloatArray) -> int:
    """One step of the classical washout (module notes, steps 1-6), state in place.

    Parameters
    ----------
    m_deriv, m_lin : ndarray
        Step matrices M(dt) (:meth:`LtiFilter.step_matrix`) of the derivative filter
        ``s / (tau_d s + 1)`` (3 inputs, 3 outputs) and of the 22-output linear model (6
        inputs).
    state : ndarray
        The washout's state array: the kernel array (parameters; the tilt tracker's state,
        updated), then the two filters' buffers (:meth:`LtiFilter.use_buffer`, rows of
        ``len(M)`` each).
    f, w : ndarray, shape (3,)
        Specific force (m/s^2) and angular velocity (rad/s), body frame.
    dt : float
        Step, s (the matrices are those of this dt).
    out : ndarray, shape (TARGET_SIZE,)
        The target block of :func:`~washout.cueing.compose_level`: the cue, and the target
        for a level home.

    Returns
    -------
    int
        Bits of the limits that acted, in the order of ``_LIMIT_NAMES``.
    """
    work = state[:_WORK_SIZE]
    size_d, size_l = m_deriv.shape[0], m_lin.shape[0]
    b_deriv = state[_WORK_SIZE:_WORK_SIZE + 2 * size_d].reshape((2, size_d))
    b_lin = state[_WORK_SIZE + 2 * size_d:_WORK_SIZE + 2 * (size_d + size_l)].reshape(
        (2, size_l))
    n_deriv = m_deriv.shape[1] - 6  # states; then u[k] (3), u[k+1] (3), y (3)
    for i in range(3):
        b_deriv[0, n_deriv + 3 + i] = w[i]
    foh_step(m_deriv, b_deriv)
    n_lin = m_lin.shape[1] - 12  # states; then u[k] (6), u[k+1] (6), y (22)
    bits = head_inputs(work, f, w, b_deriv[0, n_deriv + 6:n_deriv + 9],
                       b_lin[0, n_lin + 6:n_lin + 12])
    foh_step(m_lin, b_lin)
    y = b_lin[0, n_lin + 12:]
    flags = (1 if bits & 7 else 0) | (2 if bits & 56 else 0)
    # outputs: trans x, y, z (p, v, a) 0..8 | tilt lp x, y (f, f') 9..12 | rot 13..21
    roll_t = pitch_t = droll_t = dpitch_t = aroll_t = apitch_t = 0.0
    if work[_TILT_ON] != 0.0:
        g = work[_G]
        flags |= track_tilt(work, dt, y[11] / g, y[12] / g, -y[9] / g, -y[10] / g) << 2
        roll_t, pitch_t = work[_TRACKER], work[_TRACKER + 1]
        droll_t, dpitch_t = work[_TRACKER + 2], work[_TRACKER + 3]
        aroll_t, apitch_t = work[_TRACKER + 4], work[_TRACKER + 5]
    for i in range(3):
        out[POSITION + i] = y[3 * i]
        out[VELOCITY + i] = y[3 * i + 1]
        out[ACCELERATION + i] = y[3 * i + 2]
    out[RPY], out[RPY + 1], out[RPY + 2] = roll_t + y[13], pitch_t + y[16], y[19]
    out[RPY_RATE], out[RPY_RATE + 1], out[RPY_RATE + 2] = droll_t + y[14], dpitch_t + y[17], y[20]
    out[RPY_ACCELERATION] = aroll_t + y[15]
    out[RPY_ACCELERATION + 1] = apitch_t + y[18]
    out[RPY_ACCELERATION + 2] = y[21]
    compose_level(work[_HOME:_HOME + 3], out)
    return flags


class ClassicalWashout:
    """Classical washout of Reid & Nahon (1985); see the module notes for the equations.

    Parameters
    ----------
    robot : Robot
        Its home pose is the neutral platform pose.
    profile : Profile
        ``head``, ``translational``, ``tilt`` and ``rotational`` tables are used.

    Notes
    -----
    A step is one call of the compiled :func:`classical_step` with the two filters' step
    matrices for its dt (their LRU caches) and one array of parameters and state (the
    filters' buffers are rows of it); the target's fields are views of one fresh array per
    step.
    """

    name = "classical"

    def __init__(self, robot: Robot, profile: Profile) -> None:
        self.robot = robot
        self.profile = profile
        self._builder = TargetBuilder(robot)
        self._level = self._builder.level
        h, tr, ti, ro = profile.head, profile.translational, profile.tilt, profile.rotational
        self._deriv = LtiFilter.parallel(
            [(LtiFilter.from_transfer_functions([_S], [h.derivative_time_constant, 1.0]), [i])
             for i in range(3)], 3)
        parts: list[tuple[LtiFilter, list[int]]] = []
        for i in range(3):
            parts.append((translational_filter(tr.omega_n[i], tr.zeta[i], tr.omega_b[i],
                                               tr.smoothing_time_constant), [i]))
        n_trans = sum(f.n_states for f, _ in parts)
        parts += [(tilt_low_pass(ti.omega_n, ti.zeta), [i]) for i in range(2)]
        n_tilt = sum(f.n_states for f, _ in parts) - n_trans
        for j in range(3):
            parts.append((rotational_filter(ro.omega_n[j], ro.zeta[j],
                                            ro.smoothing_time_constant), [3 + j]))
        self._lin = LtiFilter.parallel(parts, 6)
        self._tilt_states = slice(n_trans, n_trans + n_tilt)
        scale = [float(k) for k in (*tr.scale, *ro.scale)]
        limit = [float(L) for L in (*tr.limit, *ro.limit)]
        size_d, size_l = self._deriv._buf.shape[1], self._lin._buf.shape[1]
        state = np.zeros(_WORK_SIZE + 2 * (size_d + size_l))  # classical_step's state
        work = state[:_WORK_SIZE]
        work[_R:_R + 3] = [float(c) for c in h.offset]
        work[_LIMIT:_LIMIT + 18] = scale + limit + [SOFT_LIMIT_KNEE * L for L in limit]
        work[_TILT_ON] = 1.0 if ti.enabled else 0.0
        work[_SIN_MAX] = math.sin(ti.max_angle)
        work[_TILT_MAX] = ti.max_angle
        work[_RATE_MAX] = ti.rate_limit
        work[_ACC_MAX] = ti.acceleration_limit
        work[_BRAKE2] = 2.0 * (TILT_BRAKING_FRACTION * ti.acceleration_limit)
        work[_GAIN] = ti.tracking_gain
        work[_SUBSTEP] = TILT_SUBSTEP
        work[_RATE_LOOP] = TILT_RATE_LOOP
        work[_G] = GRAVITY
        if self._level:
            work[_HOME:_HOME + 3] = self._builder.home_position
        self._deriv.use_buffer(state[_WORK_SIZE:_WORK_SIZE + 2 * size_d].reshape(2, size_d))
        self._lin.use_buffer(state[_WORK_SIZE + 2 * size_d:].reshape(2, size_l))
        self._state = state
        self._work = work
        self._tracker = work[_TRACKER:]  # the tilt tracker's state (a view)
        self._key = 0  # the dt key (filters.DT_RESOLUTION) of the last step's matrices
        self._matrices: tuple[FloatArray, FloatArray] = (state, state)
        self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Compile (or load) the kernels now, on throw-away copies: no live tick pays."""
        def matrix(filt: LtiFilter) -> FloatArray:
            size = filt._buf.shape[1]
            return np.zeros((size, size - filt.n_outputs), order="F")

        state = self._state.copy()
        zero = np.zeros(3)
        head_inputs(state[:_WORK_SIZE], zero, zero, zero, np.empty(6))
        classical_step(matrix(self._deriv), matrix(self._lin), state, zero.copy(),
                       zero.copy(), 1e-3, np.empty(TARGET_SIZE))

    def reset(self) -> None:
        """Forget all history; the next step initialises the filters from its sample."""
        self._started = False
        self._t = 0.0
        self._last: PlatformTarget | None = None
        self._tracker[:] = 0.0
        self._deriv.reset()
        self._lin.reset()

    def _start(self, state: VehicleState, dt: float) -> None:
        """Filter start (module notes): the high-pass channels in the steady state of the
        first sample, the tilt low-pass at rest."""
        w = state.angular_velocity
        self._deriv.initialize(w, steady=True)
        u0 = np.empty(6)
        head_inputs(self._work, state.specific_force, w, np.zeros(3), u0)
        self._lin.initialize(u0, steady=True)
        self._lin.set_states(self._tilt_states, 0.0)
        self._t = float(state.t_recv) - dt
        self._started = True

    def step(self, state: VehicleState, dt: float) -> PlatformTarget:
        """Advance by dt (s) to ``state``; the unlimited platform target.

        Parameters
        ----------
        state : VehicleState
            Specific force and angular velocity are used (body frame, SI, float64).
        dt : float
            Time since the previous step, s. Below 1 us (or NaN) the last target is held.
        """
        if not dt >= MIN_DT:
            return self._builder.hold(self._last, self._t)
        if not self._started:
            self._start(state, dt)
        m_deriv, m_lin = self.step_matrices(dt)
        out = np.empty(TARGET_SIZE)
        flags = classical_step(m_deriv, m_lin, self._state, state.specific_force,
                               state.angular_velocity, dt, out)
        return self.finish(dt, out, flags)

    def steps_in_kernel(self, dt: float) -> bool:
        """Whether a step of ``dt`` (s) is one :func:`classical_step` on :attr:`state`
        and :meth:`finish`, as the compiled tick (:mod:`bridge.fastpath`) runs it: a
        started washout with a level home and ``dt >= MIN_DT`` (else :meth:`step`)."""
        return dt >= MIN_DT and self._started and self._level

    @property
    def state(self) -> FloatArray:
        """The kernel's state array (parameters, tilt tracker, filter buffers)."""
        return self._state

    @property
    def t(self) -> float:
        """The washout's clock, s: the time of its last target (:meth:`finish` adds dt)."""
        return self._t

    def step_matrices(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """The two filters' step matrices for ``dt`` (s), from their LRU caches (the same
        pair again while dt keeps its :data:`~washout.filters.DT_RESOLUTION` key)."""
        key = round(dt / DT_RESOLUTION)
        if key != self._key:  # a new dt: the filters' LRU caches (else the same matrices)
            self._matrices = (self._deriv.step_matrix(dt), self._lin.step_matrix(dt))
            self._key = key
        return self._matrices

    def finish(self, dt: float, out: FloatArray, flags: int) -> PlatformTarget:
        """The target of a step of ``dt`` whose kernel wrote ``out`` with ``flags`` (its
        fields are views of ``out``); the washout's clock advances by dt."""
        self._t = t = self._t + dt
        if self._level:
            target = new_target(t, out[_P], out[_RPY], out[_Q], out[_V], out[_W], out[_A],
                                out[_AL], _LIMITED[flags])
        else:
            target = self._builder.build(t, out[_P], out[_V], out[_A],
                                         tuple(out[_RPY].tolist()),
                                         tuple(out[_RPY_RATE].tolist()),
                                         tuple(out[_RPY_ACC].tolist()), _LIMITED[flags])
        self._last = target
        return target
