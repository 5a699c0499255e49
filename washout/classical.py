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
   :meth:`ClassicalWashout._track`.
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

from cdpr.robot import Robot
from washout.cueing import (
    MIN_DT,
    ROTATION_LIMIT,
    SCALE_LIMIT,
    TILT_ACCELERATION,
    TILT_CLIP,
    TILT_RATE,
    SoftLimit,
    TargetBuilder,
)
from washout.filters import (
    LtiFilter,
    first_order_high_pass,
    first_order_low_pass,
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


class ClassicalWashout:
    """Classical washout of Reid & Nahon (1985); see the module notes for the equations.

    Parameters
    ----------
    robot : Robot
        Its home pose is the neutral platform pose.
    profile : Profile
        ``head``, ``translational``, ``tilt`` and ``rotational`` tables are used.
    """

    name = "classical"

    def __init__(self, robot: Robot, profile: Profile) -> None:
        self.robot = robot
        self.profile = profile
        self._builder = TargetBuilder(robot)
        h, tr, ti, ro = profile.head, profile.translational, profile.tilt, profile.rotational
        self._r = tuple(float(c) for c in h.offset)
        self._deriv = LtiFilter.parallel(
            [(LtiFilter.from_transfer_functions([_S], [h.derivative_time_constant, 1.0]), [i])
             for i in range(3)], 3)
        self._limit = SoftLimit(tr.scale + ro.scale, tr.limit + ro.limit)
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
        self._tilt_on = ti.enabled
        self._smax = math.sin(ti.max_angle)
        self._tmax = ti.max_angle
        self._rmax = ti.rate_limit
        self._amax = ti.acceleration_limit
        self._abrake = TILT_BRAKING_FRACTION * ti.acceleration_limit
        self._k = ti.tracking_gain
        self.reset()

    def reset(self) -> None:
        """Forget all history; the next step initialises the filters from its sample."""
        self._started = False
        self._t = 0.0
        self._last: PlatformTarget | None = None
        # tilt tracker per axis (0 = roll, 1 = pitch): angle, rate, accel, target, feed-forward
        self._th = [0.0, 0.0]
        self._om = [0.0, 0.0]
        self._al = [0.0, 0.0]
        self._tg = [0.0, 0.0]
        self._ff = [0.0, 0.0]
        self._deriv.reset()
        self._lin.reset()

    def _inputs(self, f: list[float], w: list[float], wd: list[float]) -> list[float]:
        """Head-point specific force minus gravity (3, m/s^2) and angular velocity (3, rad/s).

        ``f_h = f + w' x r + w x (w x r) - (0, 0, g)``, components written out (scalar
        maths: cheaper than numpy cross products for one vector).
        """
        wx, wy, wz = w
        ax, ay, az = wd
        rx, ry, rz = self._r
        cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx  # w x r
        return [f[0] + (ay * rz - az * ry) + (wy * cz - wz * cy),
                f[1] + (az * rx - ax * rz) + (wz * cx - wx * cz),
                f[2] - GRAVITY + (ax * ry - ay * rx) + (wx * cy - wy * cx),
                wx, wy, wz]

    def step(self, state: VehicleState, dt: float) -> PlatformTarget:
        """Advance by dt (s) to ``state``; the unlimited platform target.

        Parameters
        ----------
        state : VehicleState
            Specific force and angular velocity are used (body frame, SI).
        dt : float
            Time since the previous step, s. Below 1 us (or NaN) the last target is held.
        """
        if not dt >= MIN_DT:
            return self._builder.hold(self._last, self._t)
        f = state.specific_force.tolist()
        w = state.angular_velocity.tolist()
        if not self._started:
            self._deriv.initialize(w, steady=True)
            u0, _ = self._limit(self._inputs(f, w, [0.0, 0.0, 0.0]))
            self._lin.initialize(u0, steady=True)
            self._lin.set_states(self._tilt_states, 0.0)
            self._t = float(state.t_recv) - dt
            self._started = True
        wd = self._deriv.step(w, dt).tolist()
        u, acted = self._limit(self._inputs(f, w, wd))
        y = self._lin.step(u, dt).tolist()
        self._t += dt
        limited: list[str] = []
        if acted[0] or acted[1] or acted[2]:
            limited.append(SCALE_LIMIT)
        if acted[3] or acted[4] or acted[5]:
            limited.append(ROTATION_LIMIT)

        # outputs: trans x, y, z (p, v, a) 0..8 | tilt lp x, y (f, f') 9..12 | rot 13..21
        roll_t = pitch_t = 0.0
        droll_t = dpitch_t = aroll_t = apitch_t = 0.0
        if self._tilt_on:
            flags = self._track(dt, y[11] / GRAVITY, y[12] / GRAVITY,
                                -y[9] / GRAVITY, -y[10] / GRAVITY)
            if flags[0]:
                limited.append(TILT_CLIP)
            if flags[1]:
                limited.append(TILT_RATE)
            if flags[2]:
                limited.append(TILT_ACCELERATION)
            roll_t, pitch_t = self._th
            droll_t, dpitch_t = self._om
            aroll_t, apitch_t = self._al
        p = (y[0], y[3], y[6])
        v = np.array((y[1], y[4], y[7]))
        a = np.array((y[2], y[5], y[8]))
        rpy = (roll_t + y[13], pitch_t + y[16], y[19])
        rate = (droll_t + y[14], dpitch_t + y[17], y[20])
        acc = (aroll_t + y[15], apitch_t + y[18], y[21])
        target = self._builder.build(self._t, p, v, a, rpy, rate, acc, tuple(limited))
        self._last = target
        return target

    def _track(self, dt: float, s_roll: float, ds_roll: float, s_pitch: float,
               ds_pitch: float) -> tuple[bool, bool, bool]:
        """Move the tilt angles towards ``asin(s)`` under rate and acceleration limits.

        Parameters
        ----------
        dt : float
            Step, s; integrated in equal sub-steps h <= :data:`TILT_SUBSTEP` with the
            target interpolated linearly across the step.
        s_roll, ds_roll, s_pitch, ds_pitch : float
            ``sin`` of the target angles (``f_lp,y / g``, ``-f_lp,x / g``) and their rates
            (1/s), from the low-pass states.

        Returns
        -------
        (clipped, rate limited, acceleration limited) : bools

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
        acceleration a_max; without limits active the tilt follows theta* exactly.
        """
        clipped = rate_hit = acc_hit = False
        n = substeps(dt, TILT_SUBSTEP)
        h = dt / n
        rmax, amax, k, b2 = self._rmax, self._amax, self._k, 2.0 * self._abrake
        for axis, s, ds in ((0, s_roll, ds_roll), (1, s_pitch, ds_pitch)):
            if s >= self._smax or s <= -self._smax:
                tgt, ff = math.copysign(self._tmax, s), 0.0
                clipped = True
            else:
                tgt = math.asin(s)
                ff = ds / math.sqrt(1.0 - s * s)
            tg0, ff0 = self._tg[axis], self._ff[axis]
            th, om, al = self._th[axis], self._om[axis], 0.0
            for i in range(1, n + 1):
                frac = i / n
                e = tg0 + (tgt - tg0) * frac - th
                ae = e if e >= 0.0 else -e
                mag = k * ae
                if mag * mag > b2 * ae:  # min(k |e|, sqrt(2 b |e|)) without the sqrt call
                    mag = math.sqrt(b2 * ae)
                v_des = ff0 + (ff - ff0) * frac + (mag if e >= 0.0 else -mag)
                if v_des > rmax:
                    v_des, rate_hit = rmax, True
                elif v_des < -rmax:
                    v_des, rate_hit = -rmax, True
                al = TILT_RATE_LOOP * (v_des - om)
                if al > amax:
                    al, acc_hit = amax, True
                elif al < -amax:
                    al, acc_hit = -amax, True
                om += h * al
                if om > rmax:
                    om = rmax
                elif om < -rmax:
                    om = -rmax
                th += h * om
            self._th[axis], self._om[axis], self._al[axis] = th, om, al
            self._tg[axis], self._ff[axis] = tgt, ff
        return clipped, rate_hit, acc_hit
