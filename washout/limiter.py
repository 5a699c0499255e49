"""The safety limiter: the always-on last stage between the cueing and the robot.

Whatever the cueing emits (NaN, inf, huge values, teleports) and whatever ``dt`` the loop
passes (0, negative, NaN, huge), :meth:`SafetyLimiter.apply` returns a
:class:`~washout.messages.PlatformTarget` that

1. lies inside the robot's safe box ``robot.workspace`` on every axis
   (x, y, z in m; roll, pitch, yaw in rad), exactly;
2. moves with bounded velocity, acceleration and jerk on every axis (translation:
   ``max_velocity``, ``max_acceleration``, ``max_jerk``; rotation, on the roll/pitch/yaw
   rates: ``max_velocity`` read as rad/s, ``max_angular_acceleration`` and
   ``angular_jerk``, by default ``max_jerk`` read as rad/s^3);
3. is wrench-feasible: its pose, acceleration, angular velocity and angular acceleration
   have an admissible cable-tension distribution (IK -> required wrench -> tension
   distribution, DESIGN.md "The robot model").

Stages, per tick (names reported in ``PlatformTarget.limited``):

* ``"dt"``: a non-finite ``dt`` becomes ``DT_NOMINAL``; others are clamped to
  ``[DT_MIN, DT_MAX]``.
* ``"nan"``: a non-finite pose entry holds the last good value of that axis; a
  non-finite rate (feed-forward) entry is taken as 0.
* ``"box"``: smooth saturation :func:`soft_saturate` (C1, identity inside, asymptotic to
  the bound); also reported when the tracker brakes for the box.
* ``"velocity"``, ``"acceleration"``, ``"jerk"``: the per-axis tracking filter
  :meth:`SafetyLimiter._track_axis` (a jerk-limited triple integrator following the
  saturated target) clipped one of them.
* ``"feasibility"``: the gate backed off along the tracker's path (bisection in time).
* ``"clamp"``: the final hard clamp into the box changed the pose (should never happen;
  counted in :attr:`SafetyLimiter.hard_clamps`).

Never overshooting the box (the tracker's invariant): with the brake manoeuvre
"jerk -J until a = -A, hold -A until v = 0" the largest excursion from a state
(v, a) towards the upper bound is :func:`stop_distance`; every tick's jerk is chosen so
that after the step ``x + D_up(v, a) <= upper`` and ``x - D_down(v, a) >= lower`` (and the
velocity peaks ``v +- a^2 / (2 J) `` stay within ``+-v_max``). The brake manoeuvre itself
keeps these invariants (it is the manoeuvre the distance was computed for, integrated
exactly, including the instant mid-step where ``|a|`` reaches ``A``), so a jerk that keeps
them always exists. This is the discrete form of the braking condition
``v^2 / (2 a_max) <= distance to the bound``, with the jerk-limited ramp-up of the
deceleration included.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from time import perf_counter

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.dynamics import WrenchModel
from cdpr.kinematics import CableGeometry, PoseKinematics
from cdpr.robot import Robot
from cdpr.rotation import _rates_from_rpy_rates, quaternion_from_rpy
from cdpr.tension import TensionDistributor, TensionSolution
from washout.messages import PlatformTarget

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)  # compared by identity in the hot path (5x cheaper than ==)

DT_MIN = 1e-4
"""Smallest step the limiter integrates, s (a dt of 0 or below is clamped to this)."""
DT_MAX = 0.1
"""Largest step the limiter integrates, s (a stalled loop does not teleport the rig)."""
DT_SUB = 2e-3
"""Longest sub-step of the tracker, s: a longer dt is integrated in equal sub-steps of at
most this (the brake invariant is exact per sub-step; what happens after the velocity
crosses zero inside one sub-step is bounded by A DT_SUB)."""
DT_NOMINAL = 1e-3
"""Step used when dt is NaN or inf, s (the 1 kHz loop)."""
RAW_RATE_LIMIT = 1e3
"""Input rates (feed-forward velocity, acceleration) are clipped to this first, so that
products such as ``sigma''(x) v^2`` stay finite."""

_NAMES_ORDER = ("dt", "nan", "box", "velocity", "acceleration", "jerk", "feasibility", "clamp")


# --------------------------------------------------------------------------- saturation


def soft_saturate(x: ArrayLike, lower: ArrayLike, upper: ArrayLike,
                  margin: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Smooth (C1) saturation into ``[lower, upper]``, with its first two derivatives.

    Identity on ``[lower + margin, upper - margin]``; beyond the upper knee
    ``k = upper - margin``

        y = upper - margin exp(-(x - k) / margin),
        y' = exp(-(x - k) / margin),   y'' = -exp(-(x - k) / margin) / margin,

    (mirrored at the lower knee), so that value and slope are continuous at the knee
    (y = k, y' = 1 on both sides), y approaches the bound asymptotically and never passes
    it (for huge x the exponential underflows to 0 and y equals the bound). The second
    derivative jumps at the knee (0 inside, -1/margin outside): C1, not C2.

    Parameters
    ----------
    x : array_like, shape (n,)
        Values (m or rad), finite.
    lower, upper : array_like, shape (n,)
        Bounds, ``upper - lower >= 2 margin``.
    margin : array_like, shape (n,)
        Width of the soft zone, > 0, same units.

    Returns
    -------
    y, dy, d2y : ndarray, shape (n,)
        Saturated value, dy/dx and d2y/dx2 (the latter for the feed-forward acceleration
        ``y'' v^2 + y' a``).
    """
    x = np.asarray(x, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    margin = np.asarray(margin, dtype=float)
    hi_knee = upper - margin
    lo_knee = lower + margin
    y = x.copy()
    dy = np.ones_like(x)
    d2y = np.zeros_like(x)
    hi = x > hi_knee
    if hi.any():
        e = np.exp(-(x[hi] - hi_knee[hi]) / margin[hi])
        y[hi] = np.minimum(upper[hi] - margin[hi] * e, upper[hi])
        dy[hi] = e
        d2y[hi] = -e / margin[hi]
    lo = x < lo_knee
    if lo.any():
        e = np.exp((x[lo] - lo_knee[lo]) / margin[lo])
        y[lo] = np.maximum(lower[lo] + margin[lo] * e, lower[lo])
        dy[lo] = e
        d2y[lo] = e / margin[lo]
    return y, dy, d2y


# --------------------------------------------------------------------------- one axis


def stop_distance(v: float, a: float, a_max: float, j_max: float) -> float:
    """Largest excursion in +x of the brake manoeuvre from velocity v and acceleration a.

    Brake manoeuvre: jerk ``-J`` until ``a = -A``, then ``a = -A`` until the velocity is 0
    (the time-optimal stop of a jerk-limited triple integrator; with ``J -> inf`` the
    distance is the classical ``v^2 / (2 A)``). Phase 1 lasts ``t1 = (a + A) / J`` and
    ``v(t) = v + a t - J t^2 / 2`` returns to zero at ``t* = (a + sqrt(a^2 + 2 J v)) / J``;
    if ``t* <= t1`` the distance is ``v t* + a t*^2 / 2 - J t*^3 / 6``, else
    ``x(t1) + v(t1)^2 / (2 A)``.

    Parameters
    ----------
    v : float, velocity (m/s or rad/s).
    a : float, acceleration, ``|a| <= A``.
    a_max, j_max : float, A and J, > 0.

    Returns
    -------
    float
        Distance >= 0 (0 when the state does not move in +x at all).
    """
    if v <= 0.0 and a <= 0.0:
        return 0.0
    disc = a * a + 2.0 * j_max * v
    if disc < 0.0:  # v < 0 and a too small to ever make it positive
        return 0.0
    t_star = (a + math.sqrt(disc)) / j_max
    t1 = (a + a_max) / j_max
    if t_star <= t1:
        d = v * t_star + 0.5 * a * t_star * t_star - j_max * t_star ** 3 / 6.0
        return max(d, 0.0)
    v1 = v + a * t1 - 0.5 * j_max * t1 * t1
    if v1 <= 0.0:  # v still negative when the deceleration is full: never moves up
        return 0.0
    x1 = v * t1 + 0.5 * a * t1 * t1 - j_max * t1 ** 3 / 6.0
    return max(x1 + v1 * v1 / (2.0 * a_max), 0.0)


def integrate(x: float, v: float, a: float, j: float, dt: float,
              a_max: float) -> tuple[float, float, float]:
    """Exact step of the triple integrator with constant jerk and ``|a| <= A``.

    ``x' = v, v' = a, a' = j``; when ``a`` reaches ``+-A`` inside the step the jerk is 0
    from that instant (so the brake manoeuvre of :func:`stop_distance` is reproduced
    exactly, whatever dt).

    Returns
    -------
    x, v, a after ``dt``.
    """
    a_end = a + j * dt
    if j != 0.0 and abs(a_end) > a_max:
        bound = a_max if j > 0.0 else -a_max
        ts = min(max((bound - a) / j, 0.0), dt)
        x1 = x + v * ts + 0.5 * a * ts * ts + j * ts ** 3 / 6.0
        v1 = v + a * ts + 0.5 * j * ts * ts
        rest = dt - ts
        return x1 + v1 * rest + 0.5 * bound * rest * rest, v1 + bound * rest, bound
    return (x + v * dt + 0.5 * a * dt * dt + j * dt ** 3 / 6.0,
            v + a * dt + 0.5 * j * dt * dt, a_end)


def _violation(x: float, v: float, a: float, lo: float, hi: float, v_max: float,
               a_max: float, j_max: float) -> tuple[float, float, float, float]:
    """Violations of the tracker invariants, each <= 0 when kept.

    Returns (box_up, velocity_up, box_down, velocity_down): ``x + D_up - upper``,
    ``v + max(a, 0)^2 / (2 J) - v_max`` and their mirror images.
    """
    ap = max(a, 0.0)
    an = max(-a, 0.0)
    return (x + stop_distance(v, a, a_max, j_max) - hi,
            v + ap * ap / (2.0 * j_max) - v_max,
            lo - x + stop_distance(-v, -a, a_max, j_max),
            -v_max - v + an * an / (2.0 * j_max))


def _shape(e: float, gain_rate: float, tau: float) -> float:
    """sign(e) (sqrt((b tau)^2 + 2 b |e|) - b tau): slope 1/tau at 0, sqrt(2 b |e|) far."""
    bt = gain_rate * tau
    return math.copysign(math.sqrt(bt * bt + 2.0 * gain_rate * abs(e)) - bt, e)


# --------------------------------------------------------------------------- the limiter


def neutral_target(robot: Robot, t: float) -> PlatformTarget:
    """The robot's home pose with zero rates at time ``t`` (s)."""
    return PlatformTarget.from_pose(t, robot.home_pose)


def _sat_scalar(x: float, lo: float, hi: float, m: float) -> tuple[float, float, float]:
    """Scalar :func:`soft_saturate` (the per-tick path); a zero-width axis is pinned."""
    if m <= 0.0:
        return lo, 0.0, 0.0
    if x > hi - m:
        e = math.exp(-(x - (hi - m)) / m)
        return min(hi - m * e, hi), e, -e / m
    if x < lo + m:
        e = math.exp((x - (lo + m)) / m)
        return max(lo + m * e, lo), e, e / m
    return x, 1.0, 0.0


class SafetyLimiter:
    """Keep every target inside the safe box, within the motion limits, wrench-feasible.

    Parameters
    ----------
    robot : Robot
        Box and limits from ``robot.workspace``; tension bounds for the gate.
    feasibility_method : str
        Tension-distribution method of the gate (``cdpr.tension.METHODS``; ``"qp"``,
        ~60 us per check).
    bisection_steps : int
        Bisection steps when the candidate is not admissible (resolution ``2^-n`` of a
        tick).
    soft_margin : float
        Width of the soft saturation zone as a fraction of each axis' box width,
        in (0, 0.5].
    angular_jerk : float, optional
        Jerk limit of the roll/pitch/yaw rates, rad/s^3 (default: ``max_jerk``).
    bandwidth : float
        Natural frequency omega of the linear tracking loop, rad/s (a triple pole at
        ``-omega``: time constants ``3/omega`` on position, ``1/omega`` on velocity,
        ``1/(3 omega)`` on acceleration, the last at least ``dt``).
    brake_fraction : float
        Fraction of A and J the nominal law plans with (the rest is the margin before the
        brake invariant takes over), in (0, 1].
    tension_margin : float
        The gate checks with the tension bounds shrunk by this much, N, so that its
        certificate (a residual within 1e-6 ||w||) holds with exact arithmetic too.

    Attributes
    ----------
    hard_clamps : int
        Ticks where the final hard clamp changed the pose (expected 0).
    gate_checks : int
        Feasibility checks made (one per tick on the common path).
    """

    def __init__(self, robot: Robot, *, feasibility_method: str = "qp",
                 bisection_steps: int = 8, soft_margin: float = 0.1,
                 angular_jerk: float | None = None, bandwidth: float = 30.0,
                 brake_fraction: float = 0.5, tension_margin: float = 1.0) -> None:
        if not 0.0 < soft_margin <= 0.5:
            raise ValueError(f"soft_margin must be in (0, 0.5], got {soft_margin}")
        if bisection_steps < 0:
            raise ValueError(f"bisection_steps must be >= 0, got {bisection_steps}")
        if not bandwidth > 0.0 or not 0.0 < brake_fraction <= 1.0:
            raise ValueError("bandwidth must be > 0 and brake_fraction in (0, 1]")
        ws = robot.workspace
        self.robot = robot
        self.lower = np.array(ws.lower, dtype=float)
        self.upper = np.array(ws.upper, dtype=float)
        self.margin = soft_margin * (self.upper - self.lower)
        self._margin = self.margin.tolist()
        j_rot = float(ws.max_jerk if angular_jerk is None else angular_jerk)
        self.v_max = np.array([ws.max_velocity] * 6, dtype=float)
        self.a_max = np.array([ws.max_acceleration] * 3 + [ws.max_angular_acceleration] * 3)
        self.j_max = np.array([ws.max_jerk] * 3 + [j_rot] * 3)
        self.bisection_steps = int(bisection_steps)
        self.bandwidth = float(bandwidth)
        self.brake_fraction = float(brake_fraction)
        lo_t = np.asarray(robot.tension_min, dtype=float) + tension_margin
        hi_t = np.asarray(robot.tension_max, dtype=float) - tension_margin
        self._dist = TensionDistributor(lo_t, hi_t, method=feasibility_method)
        self._ik = PoseKinematics(robot)
        self._wm = WrenchModel(robot)
        self.kinematics_s = 0.0  # time spent in the gate's IK + wrench (s, accumulated)
        self.tensions_s = 0.0  # time spent in the gate's tension solves (s, accumulated)
        self._cache: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self._geometry: CableGeometry | None = None
        self._gate_result: tuple[CableGeometry, TensionSolution] | None = None
        self.last_gate: tuple[CableGeometry, TensionSolution] | None = None
        self._lo = self.lower.tolist()
        self._hi = self.upper.tolist()
        self._vm = self.v_max.tolist()
        self._am = self.a_max.tolist()
        self._jm = self.j_max.tolist()
        bf = self.brake_fraction
        self._axes = tuple((self._lo[i], self._hi[i], self._vm[i], self._am[i], self._jm[i],
                            bf * self._am[i], bf * self._jm[i]) for i in range(6))
        self._tau_dt = math.nan
        self._taus = (0.0, 0.0, 0.0)
        self.hard_clamps = 0
        self.gate_checks = 0
        self.reset()

    # ----------------------------------------------------------------- state

    def reset(self, pose: ArrayLike | None = None) -> None:
        """Restart at rest at ``pose`` (x, y, z, roll, pitch, yaw; default home).

        A pose outside the box (or non-finite) is clipped into it; the start state is
        checked by the gate (it is the fallback of the first tick).
        """
        p = np.array(self.robot.home_pose if pose is None else pose, dtype=float).reshape(6)
        p = np.where(np.isfinite(p), p, self.robot.home_pose)
        p = np.minimum(np.maximum(p, self.lower), self.upper)
        self._x = p.tolist()
        self._v = [0.0] * 6
        self._a = [0.0] * 6
        self._held = p.tolist()  # last good raw target pose
        self._t = 0.0
        self._dist.reset()
        self.start_admissible = self._admissible(self._x, self._v, self._a)

    @property
    def state(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The tracker's pose, rates and accelerations (per axis; rpy rates for rotation)."""
        return np.array(self._x), np.array(self._v), np.array(self._a)

    # ----------------------------------------------------------------- gate

    def _wrench_problem(self, x: Sequence[float], v: Sequence[float],
                        a: Sequence[float]) -> tuple[FloatArray, FloatArray]:
        """Structure matrix A and required wrench w of a tracker state (and caches omega,
        alpha of that state for :meth:`_emit`).

        The wrench is :func:`cdpr.dynamics.required_wrench` (seed 001 paper 3 Eq. (19),
        :class:`cdpr.dynamics.WrenchModel`) for the robot file's mass; omega and alpha
        follow from the tracker's roll/pitch/yaw rates
        (:func:`cdpr.rotation.angular_rates_from_rpy_rates`).
        """
        A, w = self._problem(x, v, a)
        return A, np.array(w)

    def _problem(self, x: Sequence[float], v: Sequence[float], a: Sequence[float],
                 ) -> tuple[FloatArray, tuple[float, ...]]:
        """:meth:`_wrench_problem` with the wrench as floats (the gate's hot path)."""
        roll, pitch, yaw = x[3], x[4], x[5]
        R = _rotation(roll, pitch, yaw)
        omega, alpha = _rates_from_rpy_rates(pitch, yaw, v[3:], a[3:])
        self._cache = (omega, alpha)
        self._cache_state = (list(x), list(v), list(a))
        self._gate_result = None
        self._geometry = self._ik.geometry((x[0], x[1], x[2]), R)
        return self._geometry.structure_matrix, self._wm.wrench(R, a[:3], omega, alpha)

    def _admissible(self, x: Sequence[float], v: Sequence[float],
                    a: Sequence[float]) -> bool:
        """The gate: is (x, v, a) wrench-feasible (one tension solve)?"""
        self.gate_checks += 1
        t0 = perf_counter()
        try:
            A, w = self._problem(x, v, a)
            # a sum is finite iff every (bounded) entry is: one call instead of isfinite.all
            if not (math.isfinite(A.sum()) and math.isfinite(sum(w))):
                return False
            t1 = perf_counter()
            self.kinematics_s += t1 - t0
            try:
                solution = self._dist.solve_prepared(A, w)
            finally:
                self.tensions_s += perf_counter() - t1
            self._gate_result = (self._geometry, solution)
            return bool(solution.feasible)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            return False

    # ----------------------------------------------------------------- tracker

    def _track_axis(self, i: int, r: float, v_ff: float, a_ff: float, dt: float,
                    names: set[str]) -> tuple[float, float, float, float]:
        """One tracker step of axis i towards target r; returns (j, x, v, a) after dt.

        Nominal law (feed-forward plus a cascade, all shaped so that a far target is
        approached with ``sqrt(2 b e)`` profiles)::

            v_ref = clip(v_ff + shape(r - x; b_a, tau), +-v_max)
            a_ref = clip(a_ff + shape'(r - x) (v_ff - v) + shape(v_ref - v; b_j, tau_a), +-A)
            j     = clip((a_ref - a) / tau_j, +-J, (+-A - a) / dt)

        with ``shape(e; b, tau) = sign(e) (sqrt((b tau)^2 + 2 b |e|) - b tau)`` (slope
        1/tau at 0; far away ``sqrt(2 b e)``, the braking curve of deceleration b, and with
        tau >= b / (2 J) also the stopping distance of a jerk-limited stop), the middle term
        the feed-forward d(v_ref)/dt (0 while v_ref is clipped),
        ``b_a = brake_fraction A``, ``b_j = brake_fraction J``,
        ``tau_j = max(1 / (3 omega), dt)``, ``tau_a = 3 tau_j``, ``tau = 9 tau_j`` (a triple
        pole near the target). Then the invariant check (module docstring): if the nominal
        jerk breaks it, the largest step from the nominal towards the brake jerk that keeps
        it (bisection), or the brake jerk, or the least-violating candidate.
        """
        x, v, a = self._x[i], self._v[i], self._a[i]
        lo, hi, vm, am, jm, b, bj = self._axes[i]
        if dt != self._tau_dt:  # the time constants of this step (constant per dt)
            tau_j = max(1.0 / (3.0 * self.bandwidth), dt)
            self._tau_dt, self._taus = dt, (tau_j, 3.0 * tau_j, 9.0 * tau_j)
        tau_j, tau_a, tau = self._taus
        e = r - x
        bt = b * tau
        root = math.sqrt(bt * bt + 2.0 * b * abs(e))
        v_ref = v_ff + math.copysign(root - bt, e)
        # d(v_ref)/dt along the motion (the inner loop's feed-forward): shape'(e) de/dt.
        dv_ref = b / root * (v_ff - v)
        if abs(v_ref) > vm:
            v_ref = math.copysign(vm, v_ref)
            dv_ref = 0.0
            names.add("velocity")
        ev = v_ref - v  # _shape(ev, b_j, tau_a), written out
        bt = bj * tau_a
        a_ref = a_ff + dv_ref + math.copysign(math.sqrt(bt * bt + 2.0 * bj * abs(ev)) - bt, ev)
        if abs(a_ref) > am:
            a_ref = math.copysign(am, a_ref)
            names.add("acceleration")
        j = (a_ref - a) / tau_j
        if abs(j) > jm:
            j = math.copysign(jm, j)
            names.add("jerk")
        j_lo = (-am - a) / dt  # min(max(j, j_lo), j_hi) without the builtin calls
        if j_lo > j:
            j = j_lo
        j_hi = (am - a) / dt
        if j_hi < j:
            j = j_hi

        xn, vn, an = integrate(x, v, a, j, dt, am)
        # _violation(...) <= 0 written out, cheapest terms first (the common path)
        ap = an if an > 0.0 else 0.0  # max(an, 0) and max(-an, 0): squared below
        am_ = -an if an < 0.0 else 0.0
        if (vn + ap * ap / (2.0 * jm) - vm <= 0.0 and -vm - vn + am_ * am_ / (2.0 * jm) <= 0.0
                and xn + stop_distance(vn, an, am, jm) - hi <= 0.0
                and lo - xn + stop_distance(-vn, -an, am, jm) <= 0.0):
            return j, xn, vn, an
        bu, vu, bd, vd = _violation(xn, vn, an, lo, hi, vm, am, jm)
        # The nominal jerk breaks the invariant: brake against the worse side.
        j_brake = -jm if max(bu, vu) >= max(bd, vd) else jm
        names.add("box" if max(bu, bd) > 0.0 else "velocity")
        best: tuple[float, float, float, float] | None = None
        best_violation = math.inf
        for jc in (j_brake, -j_brake):
            xc, vc, ac = integrate(x, v, a, jc, dt, am)
            worst = max(_violation(xc, vc, ac, lo, hi, vm, am, jm))
            if worst <= 0.0:
                # Bisection towards the nominal jerk: the smoothest jerk that is still safe.
                lo_s, hi_s = 0.0, 1.0  # fraction of the way from jc to the nominal j
                for _ in range(4):
                    mid = 0.5 * (lo_s + hi_s)
                    j_mid = jc + mid * (j - jc)
                    xm, v_mid, a_mid = integrate(x, v, a, j_mid, dt, am)
                    if max(_violation(xm, v_mid, a_mid, lo, hi, vm, am, jm)) <= 0.0:
                        lo_s = mid
                        xc, vc, ac = xm, v_mid, a_mid
                    else:
                        hi_s = mid
                return jc + lo_s * (j - jc), xc, vc, ac
            if worst < best_violation:
                best_violation = worst
                best = (jc, xc, vc, ac)
        assert best is not None
        return best

    # ----------------------------------------------------------------- main entry

    def apply(self, target: PlatformTarget, dt: float) -> PlatformTarget:
        """Limit one target; ``dt`` is the time since the previous call, s.

        Parameters
        ----------
        target : PlatformTarget
            Anything: non-finite, huge or malformed fields are handled (see the module
            docstring for what each stage does and how it is named).
        dt : float
            Step, s; clamped into ``[DT_MIN, DT_MAX]`` (non-finite: ``DT_NOMINAL``).

        Returns
        -------
        PlatformTarget
            Inside the box, within the motion limits, wrench-feasible; ``limited`` holds
            the input's names plus every limit that acted this tick.
        """
        names: set[str] = set()
        try:
            dt_f = float(dt)
        except (TypeError, ValueError):
            dt_f = math.nan
        if not math.isfinite(dt_f):
            dt_f = DT_NOMINAL
            names.add("dt")
        elif not DT_MIN <= dt_f <= DT_MAX:
            dt_f = min(max(dt_f, DT_MIN), DT_MAX)
            names.add("dt")

        raw, vel_raw, acc_raw = self._read_target(target, names)
        x0, v0, a0 = self._x, self._v, self._a
        n_sub = max(1, math.ceil(dt_f / DT_SUB - 1e-9))
        h = dt_f / n_sub
        refs = []
        margin = self._margin
        for i in range(6):
            r, dr, d2r = _sat_scalar(raw[i], self._lo[i], self._hi[i], margin[i])
            if dr != 1.0 and margin[i] > 0.0:
                names.add("box")
            v_ff = dr * vel_raw[i]
            a_ff = dr * acc_raw[i] + d2r * vel_raw[i] * vel_raw[i]
            vm, am = self._vm[i], self._am[i]
            if abs(v_ff) > vm:
                v_ff = math.copysign(vm, v_ff)
                names.add("velocity")
            if abs(a_ff) > am:
                a_ff = math.copysign(am, a_ff)
                names.add("acceleration")
            refs.append((r, v_ff, a_ff))
        path, xc, vc, ac = self._run(refs, n_sub, h, names)
        if not self._admissible(xc, vc, ac):
            names.add("feasibility")
            # 1. brake: track the current pose at rest (jerk-limited, consistent).
            hold = [(x0[i], 0.0, 0.0) for i in range(6)]
            _, xh, vh, ah = self._run(hold, n_sub, h, set())
            if self._admissible(xh, vh, ah):
                xc, vc, ac = xh, vh, ah
            else:  # 2. back off along the nominal path, 3. the fallbacks
                xc, vc, ac = self._back_off(x0, v0, a0, path, h)

        # Last guard (never expected to act): the hard clamp into the box.
        clamped = False
        for i in range(6):
            if xc[i] > self._hi[i] or xc[i] < self._lo[i]:
                xc[i] = min(max(xc[i], self._lo[i]), self._hi[i])
                clamped = True
        if clamped:
            self.hard_clamps += 1
            names.add("clamp")

        self._x, self._v, self._a = xc, vc, ac
        t = float(target.t) if _is_finite_scalar(getattr(target, "t", None)) else math.nan
        self._t = t if math.isfinite(t) else self._t + dt_f
        return self._emit(self._t, names, target)

    def _run(self, refs: list[tuple[float, float, float]], n_sub: int, h: float,
             names: set[str]) -> tuple[list[list[float]], list[float], list[float],
                                       list[float]]:
        """Run the six axis trackers n_sub sub-steps of h towards refs (r, v_ff, a_ff).

        Returns the jerks per sub-step and the final state; the tracker state itself is
        left unchanged.
        """
        x0, v0, a0 = self._x, self._v, self._a
        path: list[list[float]] = []
        xc, vc, ac = x0, v0, a0
        for _ in range(n_sub):
            jerks = [0.0] * 6
            xc, vc, ac = [0.0] * 6, [0.0] * 6, [0.0] * 6
            for i in range(6):
                r, v_ff, a_ff = refs[i]
                jerks[i], xc[i], vc[i], ac[i] = self._track_axis(i, r, v_ff, a_ff, h, names)
            path.append(jerks)
            self._x, self._v, self._a = xc, vc, ac
        self._x, self._v, self._a = x0, v0, a0
        return path, xc, vc, ac

    def _along(self, x0: list[float], v0: list[float], a0: list[float],
               path: list[list[float]], h: float,
               t: float) -> tuple[list[float], list[float], list[float]]:
        """The tracker state a time t (<= len(path) h) into this tick's jerk path."""
        xs, vs, as_ = list(x0), list(v0), list(a0)
        for jerks in path:
            step = min(h, t)
            if step <= 0.0:
                break
            for i in range(6):
                xs[i], vs[i], as_[i] = integrate(xs[i], vs[i], as_[i], jerks[i], step,
                                                 self._am[i])
            t -= step
        return xs, vs, as_

    def _back_off(self, x0: list[float], v0: list[float], a0: list[float],
                  path: list[list[float]],
                  h: float) -> tuple[list[float], list[float], list[float]]:
        """Bisection along the tracker's path: advance only ``s dt`` of the tick.

        ``s = 0`` is the last emitted (admissible) state; the largest admissible ``s`` found
        in ``bisection_steps`` halvings is taken (an exact state of the same jerk-limited
        trajectory, so velocity, acceleration and jerk stay consistent and within the
        limits). When none is found (the last state sits on the boundary of the
        wrench-feasible set and the trajectory leaves it): the last pose and velocity with
        zero acceleration, if admissible and within the box invariant; else the last pose
        at rest, if statically admissible; else the last emitted state itself (admissible by
        construction). These fallbacks trade the acceleration/jerk limits for
        admissibility: an acceleration step in that tick.
        """
        lo_s, hi_s = 0.0, 1.0
        best: tuple[list[float], list[float], list[float]] | None = None
        total = h * len(path)
        for _ in range(self.bisection_steps):
            mid = 0.5 * (lo_s + hi_s)
            xs, vs, as_ = self._along(x0, v0, a0, path, h, mid * total)
            if self._admissible(xs, vs, as_):
                lo_s = mid
                best = (xs, vs, as_)
            else:
                hi_s = mid
        if best is not None:
            return best
        rest = [0.0] * 6
        keeps_box = all(
            max(_violation(x0[i], v0[i], 0.0, self._lo[i], self._hi[i], self._vm[i],
                           self._am[i], self._jm[i])) <= 0.0 for i in range(6))
        if keeps_box and self._admissible(x0, v0, rest):
            return list(x0), list(v0), rest
        if self._admissible(x0, rest, rest):
            return list(x0), rest, list(rest)
        return list(x0), list(v0), list(a0)

    def _read_target(self, target: PlatformTarget,
                     names: set[str]) -> tuple[list[float], list[float], list[float]]:
        """Raw pose (non-finite entries held), rates as rpy rates (non-finite -> 0)."""
        raw = _vec(getattr(target, "position", None), 3) + _vec(getattr(target, "rpy", None), 3)
        held = self._held
        if not math.isfinite(sum(raw)):  # a finite sum: every entry finite (fast path)
            for i in range(6):
                if not math.isfinite(raw[i]):
                    names.add("nan")
                    raw[i] = held[i]
        self._held = raw
        vel = _vec(getattr(target, "velocity", None), 3) + _vec(
            getattr(target, "angular_velocity", None), 3)
        acc = _vec(getattr(target, "acceleration", None), 3) + _vec(
            getattr(target, "angular_acceleration", None), 3)
        for arr in (vel, acc):
            if (math.isfinite(sum(arr)) and max(arr) <= RAW_RATE_LIMIT
                    and min(arr) >= -RAW_RATE_LIMIT):
                continue  # all finite and within the clip: nothing to do (fast path)
            for i in range(6):
                value = arr[i]
                if not math.isfinite(value):
                    names.add("nan")
                    value = 0.0
                arr[i] = min(max(value, -RAW_RATE_LIMIT), RAW_RATE_LIMIT)
        # omega, alpha (base frame) -> rpy rates at the clipped orientation (|pitch| < 90 deg).
        lo, hi = self._lo, self._hi
        rates, accels = _rpy_rates(min(max(raw[4], lo[4]), hi[4]),
                                   min(max(raw[5], lo[5]), hi[5]), vel[3:], acc[3:])
        return raw, vel[:3] + rates, acc[:3] + accels

    def _emit(self, t: float, names: set[str], target: PlatformTarget) -> PlatformTarget:
        """The output message from the tracker state (R, omega, alpha from the gate)."""
        x, v, a = self._x, self._v, self._a
        cache = self._cache
        if cache is None or self._cache_state != (x, v, a):
            self._problem(x, v, a)
            cache = self._cache
        # the gate's IK and tensions of exactly this output (None when it was not solved):
        # the setpoint stage reuses them instead of solving the same problem again
        self.last_gate = self._gate_result
        assert cache is not None
        omega, alpha = cache
        incoming = getattr(target, "limited", ())
        if type(incoming) is tuple and not names:
            ordered = incoming if all(type(n) is str for n in incoming) else \
                tuple(str(n) for n in incoming)
        else:
            try:
                ordered_l = [str(n) for n in incoming]
            except TypeError:
                ordered_l = []
            ordered_l += [n for n in _NAMES_ORDER if n in names and n not in ordered_l]
            ordered = tuple(ordered_l)
        return PlatformTarget(t, np.array(x[:3]), np.array(x[3:]),
                              quaternion_from_rpy(x[3], x[4], x[5]), np.array(v[:3]),
                              np.array(omega), np.array(a[:3]), np.array(alpha), ordered)


def _rotation(roll: float, pitch: float, yaw: float) -> tuple[tuple[float, float, float], ...]:
    """R = Rz(yaw) Ry(pitch) Rx(roll) as 3 rows of floats (the scalar path of
    :func:`cdpr.rotation.matrix_from_rpy`, seed 001 paper 3 Eq. (4))."""
    ca, cb, cg = math.cos(roll), math.cos(pitch), math.cos(yaw)
    sa, sb, sg = math.sin(roll), math.sin(pitch), math.sin(yaw)
    return ((cb * cg, sa * sb * cg - ca * sg, ca * sb * cg + sa * sg),
            (cb * sg, sa * sb * sg + ca * cg, ca * sb * sg - sa * cg),
            (-sb, sa * cb, ca * cb))


def _rpy_rates(pitch: float, yaw: float, omega: Sequence[float],
               alpha: Sequence[float]) -> tuple[list[float], list[float]]:
    """:func:`cdpr.rotation.rpy_rates_from_angular_rates` as floats: ``r = E^-1 omega``,
    ``r_dot = E^-1 (alpha - E_dot r)`` (``|pitch| < pi/2``)."""
    cb, sb, cg, sg = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    ra = (cg * omega[0] + sg * omega[1]) / cb
    rb = -sg * omega[0] + cg * omega[1]
    rg = omega[2] + sb * ra
    r = (ra, rb, rg)
    # E_dot r (the alpha of _rates_from_rpy_rates with zero angle accelerations)
    wx = alpha[0] - ((-cg * sb * rb - sg * cb * rg) * ra - cg * rg * rb)
    wy = alpha[1] - ((-sg * sb * rb + cg * cb * rg) * ra - sg * rg * rb)
    wz = alpha[2] - (-cb * rb * ra)
    qa = (cg * wx + sg * wy) / cb
    return list(r), [qa, -sg * wx + cg * wy, wz + sb * qa]


def _is_finite_scalar(value: object) -> bool:
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def _vec(value: object, n: int) -> list[float]:
    """``value`` as n floats; anything malformed becomes NaN (held or zeroed downstream)."""
    if type(value) is np.ndarray and value.shape == (n,) and value.dtype is _F64:
        return value.tolist()
    try:
        return np.asarray(value, dtype=float).reshape(n).tolist()
    except (TypeError, ValueError, OverflowError):
        return [math.nan] * n
