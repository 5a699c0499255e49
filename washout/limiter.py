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
   distribution, DESIGN.md "The robot model");
4. is interference-free: no cable closer to the cabin envelope or to another cable than
   the robot file's ``[interference]`` clearances (:mod:`cdpr.interference`).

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
* ``"feasibility"``: the candidate was not admissible (or had no tensions the brake band
  inside the bounds): the limiter eased (accelerations to zero, velocity kept), braked,
  or backed off along the tracker's path (bisection in time).
* ``"interference"``: the same, because the candidate's cables came closer to the cabin or
  to each other than the robot file's ``[interference]`` clearances
  (:mod:`cdpr.interference`; the gate rejects such a pose before any tension solve).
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

Compiled path (issue 6): the per-tick maths are :mod:`cdpr.jit` kernels on float64 state
vectors owned by the limiter (``S``: the tracker state ``[x, r, r_dot]`` of 18, the held
raw pose, the references, the candidate, the jerk paths; ``P``: the per-axis box and
limits). A common tick is one kernel call, :func:`_tick`: :func:`_advance` (input
sanitation, the saturation, the six trackers over all sub-steps), the gate
:func:`cdpr.gate.gate` (IK, wrench and tension projection of the candidate) and on success
:func:`_commit` (the hard clamp and the output vector). The brake, back-off and fallback
paths stay Python calling the same kernels. Stage times: ``kinematics_s`` (IK + wrench)
and ``tensions_s`` (tension solve) are fixed shares of the one timed compiled call,
measured when the limiter is built: the gate's share of :func:`_tick` (``_gate_share``),
split by :attr:`cdpr.gate.Gate.kinematics_share`; the slow tension path after a failed
projection is timed itself. Robots without the compiled gate (pulleys, dof != 6, a method
other than "qp") time each part as before.
"""

from __future__ import annotations

import math
from time import perf_counter
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.gate import Gate, gate, motion, open_tick
from cdpr.jit import kernel
from cdpr.kinematics import CableGeometry
from cdpr.robot import Robot
from cdpr.shaper import cable_rate_bounds
from cdpr.tension import TensionSolution
from washout.cueing import new_target
from washout.messages import PlatformTarget

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)  # compared by identity in the hot path (5x cheaper than ==)
_SHAPE3 = (3,)
_FIELDS = ("position", "rpy", "velocity", "angular_velocity", "acceleration",
           "angular_acceleration")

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

_NAMES_ORDER = ("dt", "nan", "box", "velocity", "acceleration", "jerk", "feasibility", "clamp",
                "interference")
# bit k of the kernels' flags is _NAMES_ORDER[k]
_DT, _NAN, _BOX, _VEL, _ACC, _JERK, _FEAS, _CLAMP, _INTERF = (1 << k for k in range(9))
_NAMES_MASK = (1 << len(_NAMES_ORDER)) - 1
_SAME = 1 << 9  # _commit: the emitted state is the gate's last checked state
_NAME_TUPLES: set[tuple[str, ...]] = {()}
"""Tuples of names (str only) seen as a target's ``limited``: a set lookup (~0.1 us)
instead of checking every element again (~1-3 us) on the next tick."""


def _known_names(names: tuple[Any, ...]) -> bool:
    """``names`` is in :data:`_NAME_TUPLES` (False for an unhashable tuple)."""
    try:
        return names in _NAME_TUPLES
    except TypeError:
        return False


_FROM_ROWS: Any = object()
"""SafetyLimiter._last_gate: build it from the gate's last solved rows when it is read."""
_FLAG_NAMES = tuple(tuple(n for k, n in enumerate(_NAMES_ORDER) if f >> k & 1)
                    for f in range(_NAMES_MASK + 1))

_NSUB_MAX = math.ceil(DT_MAX / DT_SUB) + 1
# S, the limiter's state vector: offsets of its blocks
_X0 = 0  # the tracker state [x, r, r_dot] (18): the last emitted state
_HELD = 18  # last good raw target pose (6)
_REFS = 24  # references r, v_ff, a_ff (18)
_CAND = 42  # the tracker's candidate state (18)
_HREFS = 60  # the brake manoeuvre's references (18)
_HCAND = 78  # its candidate (18)
_ALONG = 96  # a state along the path (18)
_BEST = 114  # the best back-off state (18)
_FALL = 132  # a fallback state (18)
_SCRATCH = 150  # cdpr.gate.motion's output for the emitted state (33)
_PATH = 183  # the jerks of the nominal path (_NSUB_MAX x 6)
_HPATH = _PATH + 6 * _NSUB_MAX  # the brake manoeuvre's jerks
_S_LEN = _HPATH + 6 * _NSUB_MAX
_OUT_LEN = 22  # position, rpy, quaternion (x, y, z, w), velocity, omega, acceleration, alpha
_AXIS = 8  # P: lo, hi, v_max, A, J, brake_fraction A, brake_fraction J, margin per axis
_BANDWIDTH = 6 * _AXIS


# --------------------------------------------------------------------------- scalar helpers


@kernel
def _max2(a: float, b: float) -> float:
    """Python's ``max(a, b)`` (the first unless the second is larger)."""
    return b if b > a else a


@kernel
def _min2(a: float, b: float) -> float:
    """Python's ``min(a, b)`` (the first unless the second is smaller)."""
    return b if b < a else a


@kernel
def _sat_scalar(x: float, lo: float, hi: float, m: float) -> tuple[float, float, float]:
    """:func:`soft_saturate` of one value (the per-tick path); a zero-width axis is pinned."""
    if m <= 0.0:
        return lo, 0.0, 0.0
    if x > hi - m:
        e = math.exp(-(x - (hi - m)) / m)
        return _min2(hi - m * e, hi), e, -e / m
    if x < lo + m:
        e = math.exp((x - (lo + m)) / m)
        return _max2(lo + m * e, lo), e, e / m
    return x, 1.0, 0.0


@kernel
def _saturate_into(x: FloatArray, lower: FloatArray, upper: FloatArray, margin: FloatArray,
                   y: FloatArray, dy: FloatArray, d2y: FloatArray) -> None:
    for i in range(x.shape[0]):
        y[i], dy[i], d2y[i] = _sat_scalar(x[i], lower[i], upper[i], margin[i])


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
        Width of the soft zone, > 0, same units (an entry <= 0 pins that axis at lower).

    Returns
    -------
    y, dy, d2y : ndarray, shape (n,)
        Saturated value, dy/dx and d2y/dx2 (the latter for the feed-forward acceleration
        ``y'' v^2 + y' a``).
    """
    x = np.array(x, dtype=np.float64, ndmin=1)
    n = x.shape
    lower, upper, margin = (np.ascontiguousarray(np.broadcast_to(b, n), dtype=np.float64)
                            for b in (lower, upper, margin))
    x = x.reshape(-1)
    y, dy, d2y = np.empty_like(x), np.empty_like(x), np.empty_like(x)
    _saturate_into(x, lower.reshape(-1), upper.reshape(-1), margin.reshape(-1), y, dy, d2y)
    return y.reshape(n), dy.reshape(n), d2y.reshape(n)


# --------------------------------------------------------------------------- one axis


@kernel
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
        d = v * t_star + 0.5 * a * t_star * t_star - j_max * t_star ** 3.0 / 6.0
        return _max2(d, 0.0)
    v1 = v + a * t1 - 0.5 * j_max * t1 * t1
    if v1 <= 0.0:  # v still negative when the deceleration is full: never moves up
        return 0.0
    x1 = v * t1 + 0.5 * a * t1 * t1 - j_max * t1 ** 3.0 / 6.0
    return _max2(x1 + v1 * v1 / (2.0 * a_max), 0.0)


@kernel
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
        ts = _min2(_max2((bound - a) / j, 0.0), dt)
        x1 = x + v * ts + 0.5 * a * ts * ts + j * ts ** 3.0 / 6.0
        v1 = v + a * ts + 0.5 * j * ts * ts
        rest = dt - ts
        return x1 + v1 * rest + 0.5 * bound * rest * rest, v1 + bound * rest, bound
    return (x + v * dt + 0.5 * a * dt * dt + j * dt ** 3.0 / 6.0,
            v + a * dt + 0.5 * j * dt * dt, a_end)


@kernel
def _violation(x: float, v: float, a: float, lo: float, hi: float, v_max: float,
               a_max: float, j_max: float) -> tuple[float, float, float, float]:
    """Violations of the tracker invariants, each <= 0 when kept.

    Returns (box_up, velocity_up, box_down, velocity_down): ``x + D_up - upper``,
    ``v + max(a, 0)^2 / (2 J) - v_max`` and their mirror images.
    """
    ap = _max2(a, 0.0)
    an = _max2(-a, 0.0)
    return (x + stop_distance(v, a, a_max, j_max) - hi,
            v + ap * ap / (2.0 * j_max) - v_max,
            lo - x + stop_distance(-v, -a, a_max, j_max),
            -v_max - v + an * an / (2.0 * j_max))


@kernel
def _worst(x: float, v: float, a: float, lo: float, hi: float, v_max: float, a_max: float,
           j_max: float) -> float:
    """The largest of :func:`_violation` (Python's ``max`` of the four)."""
    bu, vu, bd, vd = _violation(x, v, a, lo, hi, v_max, a_max, j_max)
    return _max2(_max2(_max2(bu, vu), bd), vd)


@kernel
def _track_axis(P: FloatArray, i: int, x: float, v: float, a: float, r: float, v_ff: float,
                a_ff: float, dt: float) -> tuple[float, float, float, float, int]:
    """One tracker step of axis i from (x, v, a) towards target r; returns (j, x, v, a)
    after dt and the flags of the limits that acted.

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
    o = _AXIS * i
    lo, hi, vm, am, jm, b, bj = P[o], P[o + 1], P[o + 2], P[o + 3], P[o + 4], P[o + 5], P[o + 6]
    tau_j = _max2(1.0 / (3.0 * P[_BANDWIDTH]), dt)
    tau_a, tau = 3.0 * tau_j, 9.0 * tau_j
    flags = 0
    e = r - x
    bt = b * tau
    root = math.sqrt(bt * bt + 2.0 * b * abs(e))
    v_ref = v_ff + math.copysign(root - bt, e)
    # d(v_ref)/dt along the motion (the inner loop's feed-forward): shape'(e) de/dt.
    dv_ref = b / root * (v_ff - v)
    if abs(v_ref) > vm:
        v_ref = math.copysign(vm, v_ref)
        dv_ref = 0.0
        flags |= _VEL
    ev = v_ref - v
    bt = bj * tau_a
    a_ref = a_ff + dv_ref + math.copysign(math.sqrt(bt * bt + 2.0 * bj * abs(ev)) - bt, ev)
    if abs(a_ref) > am:
        a_ref = math.copysign(am, a_ref)
        flags |= _ACC
    j = (a_ref - a) / tau_j
    if abs(j) > jm:
        j = math.copysign(jm, j)
        flags |= _JERK
    j_lo = (-am - a) / dt
    if j_lo > j:
        j = j_lo
    j_hi = (am - a) / dt
    if j_hi < j:
        j = j_hi

    xn, vn, an = integrate(x, v, a, j, dt, am)
    ap = an if an > 0.0 else 0.0
    am_ = -an if an < 0.0 else 0.0
    if (vn + ap * ap / (2.0 * jm) - vm <= 0.0 and -vm - vn + am_ * am_ / (2.0 * jm) <= 0.0
            and xn + stop_distance(vn, an, am, jm) - hi <= 0.0
            and lo - xn + stop_distance(-vn, -an, am, jm) <= 0.0):
        return j, xn, vn, an, flags
    bu, vu, bd, vd = _violation(xn, vn, an, lo, hi, vm, am, jm)
    # The nominal jerk breaks the invariant: brake against the worse side.
    j_brake = -jm if _max2(bu, vu) >= _max2(bd, vd) else jm
    flags |= _BOX if _max2(bu, bd) > 0.0 else _VEL
    best_j, best_x, best_v, best_a = 0.0, 0.0, 0.0, 0.0
    first_x, first_v, first_a = 0.0, 0.0, 0.0
    best_violation = math.inf
    found = False
    for side in range(2):
        jc = j_brake if side == 0 else -j_brake
        xc, vc, ac = integrate(x, v, a, jc, dt, am)
        if side == 0:
            first_x, first_v, first_a = xc, vc, ac
        worst = _worst(xc, vc, ac, lo, hi, vm, am, jm)
        if worst <= 0.0:
            # Bisection towards the nominal jerk: the smoothest jerk that is still safe.
            lo_s, hi_s = 0.0, 1.0  # fraction of the way from jc to the nominal j
            for _ in range(4):
                mid = 0.5 * (lo_s + hi_s)
                j_mid = jc + mid * (j - jc)
                xm, v_mid, a_mid = integrate(x, v, a, j_mid, dt, am)
                if _worst(xm, v_mid, a_mid, lo, hi, vm, am, jm) <= 0.0:
                    lo_s = mid
                    xc, vc, ac = xm, v_mid, a_mid
                else:
                    hi_s = mid
            return jc + lo_s * (j - jc), xc, vc, ac, flags
        if worst < best_violation:
            best_violation = worst
            best_j, best_x, best_v, best_a = jc, xc, vc, ac
            found = True
    if not found:  # every violation NaN (non-finite limits): the brake jerk
        return j_brake, first_x, first_v, first_a, flags
    return best_j, best_x, best_v, best_a, flags


# --------------------------------------------------------------------------- a tick's kernels


@kernel
def _run(P: FloatArray, S: FloatArray, refs: int, path: int, out: int, n_sub: int,
         h: float) -> int:
    """The six axis trackers, n_sub sub-steps of h from S's state towards the references
    ``S[refs:refs + 18]`` (r, v_ff, a_ff per axis): the jerks per sub-step into
    ``S[path:]`` (row-major, 6 per sub-step), the final state into ``S[out:out + 18]``.
    Returns the flags of the limits that acted."""
    flags = 0
    for k in range(18):
        S[out + k] = S[_X0 + k]
    for step in range(n_sub):
        for i in range(6):
            j, xn, vn, an, f = _track_axis(P, i, S[out + i], S[out + 6 + i], S[out + 12 + i],
                                           S[refs + i], S[refs + 6 + i], S[refs + 12 + i], h)
            flags |= f
            S[path + 6 * step + i] = j
            S[out + i], S[out + 6 + i], S[out + 12 + i] = xn, vn, an
    return flags


@kernel
def _advance(P: FloatArray, S: FloatArray, position: FloatArray, rpy: FloatArray,
             velocity: FloatArray, angular_velocity: FloatArray, acceleration: FloatArray,
             angular_acceleration: FloatArray, n_sub: int, h: float) -> int:
    """A tick up to the gate: the target's sanitation, saturation and the trackers.

    Raw pose: a non-finite entry holds the last good value of that axis ("nan"). Rates:
    non-finite -> 0 ("nan"), clipped to ``+-RAW_RATE_LIMIT``; omega, alpha (base frame)
    become roll/pitch/yaw rates at the box-clipped orientation, ``r = E^-1 omega``,
    ``r_dot = E^-1 (alpha - E_dot r)`` (:func:`cdpr.rotation.rpy_rates_from_angular_rates`
    written inline, ``|pitch| < pi/2``). Each axis: :func:`_sat_scalar` ("box"), the
    feed-forward ``v_ff = y' v``, ``a_ff = y' a + y'' v^2`` clipped to the limits
    ("velocity", "acceleration"); then :func:`_run` into the candidate. Returns the flags.
    """
    flags = 0
    raw = S[_HELD:_HELD + 6]  # held values are replaced by this tick's good ones
    rates = S[_REFS + 6:_REFS + 12]  # raw rates, then the feed-forward in place
    accs = S[_REFS + 12:_REFS + 18]
    for i in range(6):
        value = position[i] if i < 3 else rpy[i - 3]
        if math.isfinite(value):
            raw[i] = value
        else:
            flags |= _NAN
        w = velocity[i] if i < 3 else angular_velocity[i - 3]
        al = acceleration[i] if i < 3 else angular_acceleration[i - 3]
        if not math.isfinite(w):
            flags |= _NAN
            w = 0.0
        if not math.isfinite(al):
            flags |= _NAN
            al = 0.0
        rates[i] = _min2(_max2(w, -RAW_RATE_LIMIT), RAW_RATE_LIMIT)
        accs[i] = _min2(_max2(al, -RAW_RATE_LIMIT), RAW_RATE_LIMIT)
    pitch = _min2(_max2(raw[4], P[4 * _AXIS]), P[4 * _AXIS + 1])
    yaw = _min2(_max2(raw[5], P[5 * _AXIS]), P[5 * _AXIS + 1])
    cb, sb, cg, sg = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    w0, w1, w2 = rates[3], rates[4], rates[5]
    ra = (cg * w0 + sg * w1) / cb
    rb = -sg * w0 + cg * w1
    rg = w2 + sb * ra
    # E_dot r (the alpha of angular_rates_from_rpy_rates with zero angle accelerations)
    wx = accs[3] - ((-cg * sb * rb - sg * cb * rg) * ra - cg * rg * rb)
    wy = accs[4] - ((-sg * sb * rb + cg * cb * rg) * ra - sg * rg * rb)
    wz = accs[5] - (-cb * rb * ra)
    qa = (cg * wx + sg * wy) / cb
    rates[3], rates[4], rates[5] = ra, rb, rg
    accs[3], accs[4], accs[5] = qa, -sg * wx + cg * wy, wz + sb * qa
    for i in range(6):
        o = _AXIS * i
        margin = P[o + 7]
        r, dr, d2r = _sat_scalar(raw[i], P[o], P[o + 1], margin)
        if dr != 1.0 and margin > 0.0:
            flags |= _BOX
        vel = rates[i]
        v_ff = dr * vel
        a_ff = dr * accs[i] + d2r * vel * vel
        vm, am = P[o + 2], P[o + 3]
        if abs(v_ff) > vm:
            v_ff = math.copysign(vm, v_ff)
            flags |= _VEL
        if abs(a_ff) > am:
            a_ff = math.copysign(am, a_ff)
            flags |= _ACC
        S[_REFS + i], S[_REFS + 6 + i], S[_REFS + 12 + i] = r, v_ff, a_ff
    return flags | _run(P, S, _REFS, _PATH, _CAND, n_sub, h)


@kernel
def _along(P: FloatArray, S: FloatArray, n_sub: int, h: float, t: float) -> None:
    """The tracker state a time t (<= n_sub h) into this tick's nominal jerk path, from
    S's state, into ``S[_ALONG:_ALONG + 18]``."""
    for k in range(18):
        S[_ALONG + k] = S[_X0 + k]
    for step in range(n_sub):
        dt = _min2(h, t)
        if dt <= 0.0:
            break
        for i in range(6):
            S[_ALONG + i], S[_ALONG + 6 + i], S[_ALONG + 12 + i] = integrate(
                S[_ALONG + i], S[_ALONG + 6 + i], S[_ALONG + 12 + i], S[_PATH + 6 * step + i],
                dt, P[_AXIS * i + 3])
        t -= dt


@kernel
def _keeps_box(P: FloatArray, S: FloatArray) -> bool:
    """S's pose and velocity at zero acceleration keep the tracker invariant on every axis."""
    for i in range(6):
        o = _AXIS * i
        if not _worst(S[_X0 + i], S[_X0 + 6 + i], 0.0, P[o], P[o + 1], P[o + 2], P[o + 3],
                      P[o + 4]) <= 0.0:
            return False
    return True


@kernel
def _commit(P: FloatArray, S: FloatArray, src: int, W: FloatArray, out: FloatArray) -> int:
    """Make ``S[src:src + 18]`` the tracker state, hard-clamped into the box ("clamp"), and
    write the output vector (position, rpy, quaternion, velocity, omega, acceleration,
    alpha). Returns the flags, with ``_SAME`` when the state is the one the gate checked
    last (``W[:18]``)."""
    flags = _SAME
    for k in range(18):
        value = S[src + k]
        if k < 6:
            lo, hi = P[_AXIS * k], P[_AXIS * k + 1]
            if value > hi or value < lo:
                value = _min2(_max2(value, lo), hi)
                flags |= _CLAMP
        S[_X0 + k] = value
        if value != W[k]:
            flags &= ~_SAME
    X = S[_X0:_X0 + 18]
    M = S[_SCRATCH:_SCRATCH + 33]
    motion(X, M)
    for k in range(3):
        out[k] = X[k]
        out[3 + k] = X[3 + k]
        out[10 + k] = X[6 + k]
        out[13 + k] = M[27 + k]
        out[16 + k] = X[12 + k]
        out[19 + k] = M[30 + k]
    # quaternion (x, y, z, w), w >= 0: cdpr.rotation.quaternion_from_rpy written inline
    cr, sr = math.cos(0.5 * X[3]), math.sin(0.5 * X[3])
    cp, sp = math.cos(0.5 * X[4]), math.sin(0.5 * X[4])
    cy, sy = math.cos(0.5 * X[5]), math.sin(0.5 * X[5])
    qw = cr * cp * cy + sr * sp * sy
    qx = sr * cp * cy - cr * sp * sy
    qy = cr * sp * cy + sr * cp * sy
    qz = cr * cp * sy - sr * sp * cy
    if qw < 0.0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    out[6], out[7], out[8], out[9] = qx, qy, qz, qw
    return flags


@kernel
def _tick(P: FloatArray, S: FloatArray, G: FloatArray, W: FloatArray, out: FloatArray,
          position: FloatArray, rpy: FloatArray, velocity: FloatArray,
          angular_velocity: FloatArray, acceleration: FloatArray,
          angular_acceleration: FloatArray, n_sub: int, h: float) -> int:
    """The common tick in one call: :func:`_advance`, :func:`cdpr.gate.gate` of the
    candidate and, when it is feasible, :func:`_commit` of it. Returns the flags in the
    low 16 bits and ``status + 2`` of the gate above them."""
    open_tick(G, W, n_sub * h, G[G.shape[0] - 2])
    flags = _advance(P, S, position, rpy, velocity, angular_velocity, acceleration,
                     angular_acceleration, n_sub, h)
    status = gate(G, S[_CAND:_CAND + 18], W)
    if status == 1:
        flags |= _commit(P, S, _CAND, W, out)
    return flags | (status + 2) << 16


def substeps(dt: object) -> tuple[float, int, float, int]:
    """The limiter's step for a ``dt`` (s) since the previous call: ``(dt_f, n_sub, h,
    flags)``, dt clamped into ``[DT_MIN, DT_MAX]`` (non-finite: :data:`DT_NOMINAL`; flags
    then ``_DT``), cut into ``n_sub`` substeps of ``h`` s of at most :data:`DT_SUB`."""
    flags = 0
    dt_f = dt if type(dt) is float else _as_float(dt)
    if not DT_MIN <= dt_f <= DT_MAX:  # NaN too
        dt_f = min(max(dt_f, DT_MIN), DT_MAX) if math.isfinite(dt_f) else DT_NOMINAL
        flags = _DT
    n_sub = 1 if dt_f <= DT_SUB else max(1, math.ceil(dt_f / DT_SUB - 1e-9))
    return dt_f, n_sub, dt_f / n_sub, flags


# --------------------------------------------------------------------------- the limiter


PAYLOAD_JERK = 3.0
"""Exponent of the jerk limits' payload scaling, ``J (m0 / m)^PAYLOAD_JERK`` above the
robot file's nominal mass m0 (:attr:`SafetyLimiter.robot`; measured, class docstring)."""

CABLE_MARGIN = 0.95
"""The limiter plans to this fraction of the cable rate limits (the bounds of
:func:`cdpr.shaper.cable_rate_bounds` hold on a grid of the box; the compensated lengths
also change with the tensions, a few mm/s)."""


def cable_rate_scale(robot: Robot, v_max: FloatArray, a_max: FloatArray,
                     margin: float = CABLE_MARGIN) -> tuple[float, float]:
    """Factors (velocity, acceleration) in (0, 1] for the per-axis limits ``v_max``,
    ``a_max`` (6 each) such that no platform motion within the scaled limits asks any
    cable for more than ``margin`` of its ``max_speed`` / ``max_acceleration``
    (:func:`cdpr.shaper.cable_rate_bounds`, all six axes at their limits at once: a
    guarantee, not a typical case).

    Velocity first: ``f_v = min_i margin v_max,i / speed_i`` (the speed bound is linear in
    the rates). Then acceleration: the bound is ``f_a lin_i + quad_i`` (the accelerations'
    part is linear, the velocity terms stay), so ``f_a = min_i (margin a_max,i - quad_i) /
    lin_i``, at least 0.05."""
    speed_cap, accel_cap = robot.cable_max_speed, robot.cable_max_acceleration
    if not (np.all(np.isinf(speed_cap)) and np.all(np.isinf(accel_cap))):
        speed, _ = cable_rate_bounds(robot, v_max, a_max)
        f_v = float(min(1.0, np.min(margin * speed_cap / np.maximum(speed, 1e-12))))
        v = v_max * f_v
        _, quad = cable_rate_bounds(robot, v, np.zeros(6))
        _, total = cable_rate_bounds(robot, v, a_max)
        lin = np.maximum(total - quad, 1e-12)
        f_a = float(min(1.0, max(0.05, np.min((margin * accel_cap - quad) / lin))))
        return f_v, f_a
    return 1.0, 1.0


def neutral_target(robot: Robot, t: float) -> PlatformTarget:
    """The robot's home pose with zero rates at time ``t`` (s)."""
    return PlatformTarget.from_pose(t, robot.home_pose)


class SafetyLimiter:
    """Keep every target inside the safe box, within the motion limits, wrench-feasible.

    Parameters
    ----------
    robot : Robot
        Box and limits from ``robot.workspace``; tension bounds for the gate.
    feasibility_method : str
        Tension-distribution method of the gate (``cdpr.tension.METHODS``; ``"qp"``: the
        compiled gate of :mod:`cdpr.gate` on 6-DOF robots without pulleys).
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
        certificate (a residual within 1e-6 ||w||) holds with exact arithmetic too; on
        top of the robot file's ``[tension] margin`` (:attr:`cdpr.robot.Robot.
        tension_margin`, the room the drives' tension error needs).
    cable_limits : bool
        Plan within the robot's cable rate limits (``max_speed``, ``max_acceleration``):
        the per-axis velocity and acceleration limits are scaled by
        :func:`cable_rate_scale` (:attr:`cable_scale`), so that the setpoint stream keeps
        them without the final shaper (:mod:`cdpr.shaper`) acting.
    tension_rate, brake_band : float, optional
        The gate's tension rate bound (N/s) and brake band (N) (:class:`cdpr.gate.Gate`;
        default the robot file's ``[tension] max_rate`` and ``brake_band``).
    ease : bool
        When the candidate is not admissible, first try the ease (:meth:`_ease`: the
        accelerations to zero at the jerk limit, the velocity kept) before the brake to
        rest. Where the feasible tension set gets thin because of the accelerations (a
        heavy payload: the static margin is still ~150 N), this is the manoeuvre that
        widens it (the largest margin is concave in the wrench, the static wrench has
        it), while stopping needs more acceleration, not less.
    payload_jerk : float, optional
        Exponent p (default :data:`PAYLOAD_JERK`) of the payload-aware jerk: when
        :attr:`robot` is given a platform heavier than the one the limiter was built with
        (m0; the payload estimate, :mod:`bridge.payload`), the translational jerk limits
        become ``J (m0 / m)^p`` (0: never). The plant's tension error is the platform
        ringing on its elastic cables and position-servoed winches at 6-15 Hz (the servo
        drive's w_n is 10 Hz), set off by the jerk-limited tracker's acceleration swings
        (the limit binds on the DiRT stage most of the time) and proportional to m times
        them: on the whole DiRT stage at 150 kg, com 5 cm off (servo), error RMS/p99
        with the estimate in use 18.8/52.8 N with J kept, 16.1/44.5 N with p = 1 on all
        axes (roll/pitch correlation 0.47/0.59 -> 0.43/0.54), 12.8/35.1 N with p = 2 on
        all axes (0.37/0.45); on the translations alone 14.4/40.1 N with p = 2 and 12.1/33.9 N
        with p = 3 (0.50/0.64: the tilt cues keep their rotational jerk), against
        14.2/39.4 N at the nominal 110 kg (main's roll/pitch 0.49/0.61). Lighter payloads
        keep the file's limits (their error is below the nominal one already). The new
        limits take effect at once: the payload changes while the cabin is parked at
        rest, where the tracker's invariants hold for any jerk limit.

    Attributes
    ----------
    hard_clamps : int
        Ticks where the final hard clamp changed the pose (expected 0).
    gate_checks : int
        Feasibility checks made (one per tick on the common path).
    kinematics_s, tensions_s : float
        Accumulated gate time, s (see the module docstring for the split).
    last_gate : tuple (CableGeometry, TensionSolution) or None
        The gate's IK and tensions of exactly the last emitted state (None when that
        state was not solved this tick): the setpoint stage reuses them. Built when first
        read after a tick of the common path (from :attr:`last_rows`).
    last_rows : ndarray (11, m) or None
        On the common path (the fast gate's state committed as it was checked): the
        gate's read-only result rows of the emitted state (lengths, A, arms, tensions:
        :meth:`cdpr.gate.Gate.solved`), which
        :meth:`cdpr.setpoint.SetpointGenerator.compute_rows` takes without building
        :attr:`last_gate`; None otherwise (then use :attr:`last_gate`).
    """

    def __init__(self, robot: Robot, *, feasibility_method: str = "qp",
                 bisection_steps: int = 8, soft_margin: float = 0.1,
                 angular_jerk: float | None = None, bandwidth: float = 30.0,
                 brake_fraction: float = 0.5, tension_margin: float = 1.0,
                 cable_limits: bool = True, tension_rate: float | None = None,
                 brake_band: float | None = None, ease: bool = True,
                 payload_jerk: float | None = None) -> None:
        if not 0.0 < soft_margin <= 0.5:
            raise ValueError(f"soft_margin must be in (0, 0.5], got {soft_margin}")
        if bisection_steps < 0:
            raise ValueError(f"bisection_steps must be >= 0, got {bisection_steps}")
        if not bandwidth > 0.0 or not 0.0 < brake_fraction <= 1.0:
            raise ValueError("bandwidth must be > 0 and brake_fraction in (0, 1]")
        ws = robot.workspace
        self._robot = robot
        self._nominal_mass = float(robot.mass)
        self.feasibility_method = feasibility_method
        self.lower = np.array(ws.lower, dtype=float)
        self.upper = np.array(ws.upper, dtype=float)
        self.margin = soft_margin * (self.upper - self.lower)
        j_rot = float(ws.max_jerk if angular_jerk is None else angular_jerk)
        self.v_max = np.array([ws.max_velocity] * 6, dtype=float)
        self.a_max = np.array([ws.max_acceleration] * 3 + [ws.max_angular_acceleration] * 3)
        self.cable_scale = (1.0, 1.0)
        if cable_limits:  # plan within the rig's cable rates: the final shaper stays idle
            self.cable_scale = cable_rate_scale(robot, self.v_max, self.a_max)
            self.v_max = self.v_max * self.cable_scale[0]
            self.a_max = self.a_max * self.cable_scale[1]
        self.j_max = np.array([ws.max_jerk] * 3 + [j_rot] * 3)
        self.bisection_steps = int(bisection_steps)
        self.bandwidth = float(bandwidth)
        self.brake_fraction = float(brake_fraction)
        bf = self.brake_fraction
        P = np.empty(_BANDWIDTH + 1)
        for i in range(6):
            P[_AXIS * i:_AXIS * (i + 1)] = (
                self.lower[i], self.upper[i], self.v_max[i], self.a_max[i], self.j_max[i],
                bf * self.a_max[i], bf * self.j_max[i], self.margin[i])
        P[_BANDWIDTH] = self.bandwidth
        self._P = P
        self._jerk = self.j_max.copy()  # the file's, at the nominal payload
        if payload_jerk is None:
            payload_jerk = PAYLOAD_JERK
        if not payload_jerk >= 0.0:
            raise ValueError(f"payload_jerk must be >= 0, got {payload_jerk}")
        self.payload_jerk = float(payload_jerk)
        self._S = np.zeros(_S_LEN)
        self._out = np.zeros(_OUT_LEN)
        self._X = self._S[_X0:_X0 + 18]  # views of S's states, passed to the gate
        self._views = {o: self._S[o:o + 18] for o in (_CAND, _HCAND, _ALONG, _FALL)}
        lo_t = np.asarray(robot.planning_tension_min, dtype=float) + tension_margin
        hi_t = np.asarray(robot.planning_tension_max, dtype=float) - tension_margin
        rate = robot.tension_max_rate if tension_rate is None else tension_rate
        band = robot.tension_brake_band if brake_band is None else brake_band
        self._gate = Gate(robot, lo_t, hi_t, method=feasibility_method, tension_rate=rate,
                          brake_band=band)
        self._last_gate: tuple[CableGeometry, TensionSolution] | None = None
        self.last_rows: FloatArray | None = None
        self._solved: tuple[FloatArray, float, float] = (np.zeros((11, 0)), 0.0, 0.0)
        self.kinematics_s = 0.0  # the gate's IK + wrench time, s (module docstring)
        self.tensions_s = 0.0  # the gate's tension-solve time, s
        self.hard_clamps = 0
        self.gate_checks = 0
        self._t = 0.0
        self._copy_inputs = False  # the target's arrays are copied before the kernel call
        self.ease = bool(ease)
        self._warm_up()
        self.reset()

    @property
    def robot(self) -> Robot:
        """The robot (with the payload in use)."""
        return self._robot

    @robot.setter
    def robot(self, robot: Robot) -> None:
        """Use ``robot``'s payload (:mod:`bridge.payload` rebinds it): above the file's
        nominal mass m0 the jerk limits become ``J (m0 / m)^payload_jerk`` (see the class
        docstring); the kernels read them from P, rewritten in place."""
        self._robot = robot
        mass = float(robot.mass)
        scale = 1.0
        if self.payload_jerk > 0.0 and mass > self._nominal_mass:
            scale = (self._nominal_mass / mass) ** self.payload_jerk
        self.j_max = self._jerk.copy()
        self.j_max[:3] *= scale
        P, bf = self._P, self.brake_fraction
        for i in range(6):
            P[_AXIS * i + 4] = self.j_max[i]
            P[_AXIS * i + 6] = bf * self.j_max[i]

    def _warm_up(self) -> None:
        """Call every kernel once on throw-away copies (compile, or load the cache), then
        stop :func:`_tick` and :func:`_advance` compiling for other argument types; measure
        the gate's share of :func:`_tick` (the fastest of 50 calls each)."""
        P, S, W, out = self._P, self._S.copy(), self._gate.W.copy(), self._out.copy()
        S[_X0:_X0 + 6] = S[_HELD:_HELD + 6] = np.clip(self.robot.home_pose, self.lower,
                                                       self.upper)
        z = np.zeros(3)
        _advance(P, S, z, z, z, z, z, z, 1, DT_NOMINAL)
        _run(P, S, _HREFS, _HPATH, _HCAND, 1, DT_NOMINAL)
        _along(P, S, 1, DT_NOMINAL, 0.5 * DT_NOMINAL)
        _keeps_box(P, S)
        _commit(P, S, _CAND, W, out)
        soft_saturate([0.0], [-1.0], [1.0], [0.5])
        self._gate_share = 1.0
        if self._gate.fast:
            G, X = self._gate.G, S[_X0:_X0 + 18].copy()
            t_tick = t_gate = math.inf
            for _ in range(50):
                S[_X0:_X0 + 18] = X
                t0 = perf_counter()
                _tick(P, S, G, W, out, z, z, z, z, z, z, 1, DT_NOMINAL)
                t1 = perf_counter()
                gate(G, X, W)
                t2 = perf_counter()
                t_tick, t_gate = min(t_tick, t1 - t0), min(t_gate, t2 - t1)
            self._gate_share = min(max(t_gate / t_tick, 0.5), 1.0) if t_tick > 0.0 else 1.0
        for k in (_tick, _advance):
            # a tick never compiles: other array types (read-only, strided) raise TypeError
            # and apply() passes copies instead
            if getattr(k, "signatures", None):
                k.disable_compile()

    # ----------------------------------------------------------------- state

    def reset(self, pose: ArrayLike | None = None) -> None:
        """Restart at rest at ``pose`` (x, y, z, roll, pitch, yaw; default home).

        A pose outside the box (or non-finite) is clipped into it; the start state is
        checked by the gate (it is the fallback of the first tick).
        """
        p = np.array(self.robot.home_pose if pose is None else pose, dtype=float).reshape(6)
        p = np.where(np.isfinite(p), p, self.robot.home_pose)
        p = np.minimum(np.maximum(p, self.lower), self.upper)
        S = self._S
        S[:] = 0.0
        S[_X0:_X0 + 6] = p
        S[_HELD:_HELD + 6] = p  # last good raw target pose
        self._t = 0.0
        self._gate.reset()
        self.start_admissible = self._admissible(self._X)
        self.kinematics_s, self.tensions_s = self._gate.kinematics_s, self._gate.tensions_s

    @property
    def state(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The tracker's pose, rates and accelerations (per axis; rpy rates for rotation)."""
        S = self._S
        return S[0:6].copy(), S[6:12].copy(), S[12:18].copy()

    # ----------------------------------------------------------------- gate

    def _admissible(self, X: FloatArray) -> bool:
        """The gate: is the state X (18: pose, rates, accelerations) wrench-feasible?"""
        self.gate_checks += 1
        return self._gate.check(X)

    # ----------------------------------------------------------------- main entry

    @property
    def last_gate(self) -> tuple[CableGeometry, TensionSolution] | None:
        """See the class docstring."""
        last = self._last_gate
        if last is _FROM_ROWS:  # from this limiter's own copy of the rows: whatever the
            # gate checked since (a reset's start state, say) does not change it
            last = self._last_gate = self._gate.build(self._solved)
        return last  # type: ignore[return-value]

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
        dt_f, n_sub, h, flags = substeps(dt)
        try:
            p, r, v, w = target.position, target.rpy, target.velocity, target.angular_velocity
            a, al = target.acceleration, target.angular_acceleration
        except AttributeError:
            p, r, v, w, a, al = (getattr(target, n, None) for n in _FIELDS)
        nd = np.ndarray  # six float64 (3,) arrays go to the kernel as they are
        if self._copy_inputs or not (
                type(p) is nd and type(r) is nd and type(v) is nd and type(w) is nd
                and type(a) is nd and type(al) is nd
                and p.dtype is r.dtype is v.dtype is w.dtype is a.dtype is al.dtype is _F64
                and p.shape == r.shape == v.shape == w.shape == a.shape == al.shape == _SHAPE3):
            p, r, v, w, a, al = (_vec3(x) for x in (p, r, v, w, a, al))
        P, S, gate_, out = self._P, self._S, self._gate, self._out
        if gate_.fast:
            t0 = perf_counter()
            try:
                code = _tick(P, S, gate_.G, gate_.W, out, p, r, v, w, a, al, n_sub, h)
            except TypeError:  # arrays the kernel was not built for (read-only, strided)
                self._copy_inputs = True  # from now on (a failed dispatch costs ~1 ms)
                p, r, v, w, a, al = (_vec3(x) for x in (p, r, v, w, a, al))
                t0 = perf_counter()
                code = _tick(P, S, gate_.G, gate_.W, out, p, r, v, w, a, al, n_sub, h)
            flags = self.after_tick(code, perf_counter() - t0, flags, n_sub, h)
        else:
            self.gate_checks += 1
            try:
                flags |= _advance(P, S, p, r, v, w, a, al, n_sub, h)
            except TypeError:  # arrays the kernel was not built for (read-only, strided)
                self._copy_inputs = True
                p, r, v, w, a, al = (_vec3(x) for x in (p, r, v, w, a, al))
                flags |= _advance(P, S, p, r, v, w, a, al, n_sub, h)
            flags |= self._rare(gate_.check(self._views[_CAND]), n_sub, h)
            self.last_rows = None
            self._last_gate = gate_.result() if flags & _SAME and gate_.checked else None
        return self.emit(getattr(target, "t", None), getattr(target, "limited", ()), dt_f,
                         flags)

    @property
    def tick_arrays(self) -> tuple[FloatArray, ...] | None:
        """``(P, S, G, W, out)`` of :func:`_tick`, the limiter's common tick, and the
        gate's result rows (:attr:`cdpr.gate.Gate.rows`), for a caller that runs it in
        its own kernel (:mod:`bridge.fastpath`) and then calls :meth:`after_tick` and
        :meth:`emit` as :meth:`apply` does; None when the gate is not the compiled one
        (:meth:`apply` then checks in Python)."""
        gate_ = self._gate
        if not gate_.fast:
            return None
        return self._P, self._S, gate_.G, gate_.W, self._out, gate_.rows

    def after_tick(self, code: int, elapsed: float, flags: int, n_sub: int,
                   h: float) -> int:
        """Finish a :func:`_tick` that returned ``code`` after ``elapsed`` s of wall time:
        the solved rows of the feasible common path (:attr:`last_rows`), else the rare
        paths (brake, back off, fall back) in Python. Returns the tick's flags."""
        self.gate_checks += 1
        gate_ = self._gate
        elapsed *= self._gate_share
        flags |= code & 0xFFFF
        status = (code >> 16) - 2
        if status == 1:  # the common path: feasible, committed
            if flags & _SAME:
                solved = self._solved = gate_.solved(elapsed)
                self.last_rows = solved[0]
                self._last_gate = _FROM_ROWS  # built from the rows when asked for
            else:
                gate_.solved(elapsed)
                self._last_gate = self.last_rows = None
        else:
            flags |= self._rare(gate_.status_result(status, elapsed), n_sub, h)
            self.last_rows = None
            self._last_gate = gate_.result() if flags & _SAME and gate_.checked else None
        return flags

    def next_t(self, t: object, dt_f: float) -> float:
        """The time of the target :meth:`emit` makes of an input at time ``t`` (s; the
        limiter's clock plus ``dt_f`` when it is not finite)."""
        if type(t) is not float:
            t = float(t) if _is_finite_scalar(t) else math.nan  # type: ignore[arg-type]
        return t if math.isfinite(t) else self._t + dt_f  # type: ignore[arg-type]

    def emit(self, t: object, incoming: object, dt_f: float, flags: int) -> PlatformTarget:
        """The target of the tick just committed (the output vector): at :meth:`next_t`,
        named by the input's names ``incoming`` and every limit of ``flags``."""
        if flags & _CLAMP:
            self.hard_clamps += 1
        gate_, out = self._gate, self._out
        self.kinematics_s, self.tensions_s = gate_.kinematics_s, gate_.tensions_s
        self._t = self.next_t(t, dt_f)
        names = flags & _NAMES_MASK
        if not names and type(incoming) is tuple and _known_names(incoming):
            ordered = incoming  # the cueing's own names, as they are
        elif type(incoming) is tuple and (not incoming
                                          or all(type(n) is str for n in incoming)):
            if not names:
                ordered = incoming
                if len(_NAME_TUPLES) < 256:
                    _NAME_TUPLES.add(incoming)
            elif not incoming:
                ordered = _FLAG_NAMES[names]
            else:
                ordered = incoming + tuple(n for n in _FLAG_NAMES[names] if n not in incoming)
        else:
            try:
                ordered_l = [str(n) for n in incoming]  # type: ignore[attr-defined]
            except TypeError:
                ordered_l = []
            ordered_l += [n for n in _FLAG_NAMES[names] if n not in ordered_l]
            ordered = tuple(ordered_l)
        o = out.copy()
        return new_target(self._t, o[0:3], o[3:6], o[6:10], o[10:13], o[13:16], o[16:19],
                          o[19:22], ordered)

    def _rare(self, admissible: bool, n_sub: int, h: float) -> int:
        """After the gate of the candidate (not committed): brake, back off, fall back;
        commits the chosen state and returns its flags.

        Order: the ease (:meth:`_ease`), the brake; with a tension rate bound
        (:func:`cdpr.gate.open_tick`) that neither can keep, the candidate and then the
        brake again with the tension
        box alone (:meth:`cdpr.gate.Gate.widen`: the bound smooths the tensions while the
        brake acts, it never makes the limiter back off in time, whose pose steps the
        cables cannot follow); then the back-off along the path and the fallbacks."""
        P, S = self._P, self._S
        src = _CAND
        flags = 0
        if not admissible:
            flags = _INTERF if self._gate.interfering else _FEAS
            gate_ = self._gate
            relaxed = gate_.relax(n_sub * h)  # inside the brake band: ease, brake
            found = self._ease(n_sub, h) if self.ease else -1
            if found < 0:
                found = self._brake(n_sub, h)
            if found < 0 and relaxed and self._admissible(self._views[_CAND]):
                found = _CAND
            if found < 0 and gate_.widen():
                found = _CAND if self._admissible(self._views[_CAND]) \
                    else self._brake(n_sub, h)
            if found < 0:
                found = self._back_off(n_sub, h)
            src = found if found >= 0 else self._fall_back()
        return flags | _commit(P, S, src, self._gate.W, self._out)

    def _ease(self, n_sub: int, h: float) -> int:
        """The ease: keep the current velocity and take every acceleration to zero at the
        jerk limit (references: the pose the velocity reaches at the tick's end, the
        velocity as feed-forward, no acceleration); its offset in S when admissible, else
        -1."""
        S = self._S
        T = n_sub * h
        S[_HREFS:_HREFS + 6] = S[_X0:_X0 + 6] + T * S[_X0 + 6:_X0 + 12]
        S[_HREFS + 6:_HREFS + 12] = S[_X0 + 6:_X0 + 12]
        S[_HREFS + 12:_HREFS + 18] = 0.0
        _run(self._P, S, _HREFS, _HPATH, _HCAND, n_sub, h)
        return _HCAND if self._admissible(self._views[_HCAND]) else -1

    def _brake(self, n_sub: int, h: float) -> int:
        """The brake: track the current pose at rest (jerk-limited, consistent); its
        offset in S when admissible, else -1."""
        S = self._S
        S[_HREFS:_HREFS + 6] = S[_X0:_X0 + 6]
        S[_HREFS + 6:_HREFS + 18] = 0.0
        _run(self._P, S, _HREFS, _HPATH, _HCAND, n_sub, h)
        return _HCAND if self._admissible(self._views[_HCAND]) else -1

    def _back_off(self, n_sub: int, h: float) -> int:
        """Bisection along the tracker's path: advance only ``s dt`` of the tick; returns
        the offset in S of the state to emit, -1 when none is admissible.

        ``s = 0`` is the last emitted (admissible) state; the largest admissible ``s`` found
        in ``bisection_steps`` halvings is taken (an exact state of the same jerk-limited
        trajectory, so velocity, acceleration and jerk stay consistent and within the
        limits)."""
        P, S = self._P, self._S
        lo_s, hi_s = 0.0, 1.0
        found = False
        total = h * n_sub
        for _ in range(self.bisection_steps):
            mid = 0.5 * (lo_s + hi_s)
            _along(P, S, n_sub, h, mid * total)
            if self._admissible(self._views[_ALONG]):
                lo_s = mid
                S[_BEST:_BEST + 18] = S[_ALONG:_ALONG + 18]
                found = True
            else:
                hi_s = mid
        return _BEST if found else -1

    def _fall_back(self) -> int:
        """When no state of the tick's path is admissible (the last state sits on the
        boundary of the wrench-feasible set and the trajectory leaves it): the last pose
        and velocity with zero acceleration, if admissible and within the box invariant;
        else the last pose at rest, if statically admissible; else the last emitted state
        itself (admissible by construction). These fallbacks trade the acceleration/jerk
        limits for admissibility: an acceleration step in that tick."""
        P, S = self._P, self._S
        fall = self._views[_FALL]
        fall[:12] = S[_X0:_X0 + 12]
        fall[12:] = 0.0
        if _keeps_box(P, S) and self._admissible(fall):
            return _FALL
        fall[6:12] = 0.0
        if self._admissible(fall):
            return _FALL
        return _X0


def _as_float(value: object) -> float:
    """``float(value)``, NaN for anything that is not a number."""
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _is_finite_scalar(value: object) -> bool:
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def _vec3(value: object) -> FloatArray:
    """``value`` as a C-contiguous float64 (3,) array; anything malformed becomes NaN (held
    or zeroed downstream)."""
    try:
        out = np.array(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError, OverflowError):
        return np.full(3, math.nan)
    return np.ascontiguousarray(out)
