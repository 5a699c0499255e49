"""The safety limiter (washout.limiter) and the input sanitizer (washout.sanitize)."""

from __future__ import annotations

import math
import time
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cdpr.dynamics import required_wrench
from cdpr.gate import WRENCH
from cdpr.gate import problem as gate_problem
from cdpr.kinematics import inverse_kinematics_rotation
from cdpr.robot import ROBOTS_DIR, Robot, load, parse
from cdpr.rotation import (
    angular_rates_from_rpy_rates,
    matrix_from_rpy,
    quaternion_from_matrix,
    rpy_rates_from_angular_rates,
)
from cdpr.tension import is_feasible
from washout.limiter import (
    DT_MAX,
    DT_MIN,
    SafetyLimiter,
    integrate,
    neutral_target,
    soft_saturate,
    stop_distance,
)
from washout.messages import PlatformTarget, VehicleState
from washout.sanitize import InputSanitizer

VRMS8 = load("vrms8")
WS = VRMS8.workspace
TOL = 1e-9


def admissible(robot: Robot, out) -> bool:
    """Independent check of an output target: exact feasibility test on IK + wrench, within
    the planning bounds (the robot file's [tension] margin inside the limits)."""
    R = matrix_from_rpy(out.rpy)
    A = inverse_kinematics_rotation(robot, out.position, R).structure_matrix
    w = required_wrench(robot, R, out.acceleration, out.angular_velocity,
                        out.angular_acceleration)
    return is_feasible(A, w, robot.planning_tension_min, robot.planning_tension_max)


def target(pose, vel=None, acc=None, t=0.0):
    from washout.messages import PlatformTarget

    pose = np.asarray(pose, dtype=float)
    z = np.zeros(3)
    return PlatformTarget(t=t, position=pose[:3].copy(), rpy=pose[3:].copy(),
                          quaternion=np.array([0.0, 0.0, 0.0, 1.0]),
                          velocity=z if vel is None else np.asarray(vel[:3], dtype=float),
                          angular_velocity=z if vel is None else np.asarray(vel[3:], float),
                          acceleration=z if acc is None else np.asarray(acc[:3], float),
                          angular_acceleration=z if acc is None else np.asarray(acc[3:], float))


# --------------------------------------------------------------------------- pieces


def test_soft_saturation_is_c1_and_inside() -> None:
    lo, hi, m = np.array([-1.0]), np.array([1.0]), np.array([0.2])
    knee = 0.8
    h = 1e-7
    for x0 in (knee, -knee):
        left, dl, _ = soft_saturate([x0 - h], lo, hi, m)
        right, dr, _ = soft_saturate([x0 + h], lo, hi, m)
        mid, _, _ = soft_saturate([x0], lo, hi, m)
        # value and slope continuous at the knee
        assert abs(right[0] - left[0] - 2 * h) < 1e-12
        assert abs(dl[0] - 1.0) < 1e-6 and abs(dr[0] - 1.0) < 1e-6
        # numerical derivative on both sides of the knee agrees with 1 (no corner)
        assert abs((mid[0] - left[0]) / h - (right[0] - mid[0]) / h) < 1e-5
    xs = np.linspace(-1e6, 1e6, 20001)
    y, _, _ = soft_saturate(xs, np.full_like(xs, -1.0), np.full_like(xs, 1.0),
                             np.full_like(xs, 0.2))
    assert np.all(y <= 1.0) and np.all(y >= -1.0)
    assert np.all(np.diff(y) >= 0.0)  # monotone
    inside = np.abs(xs) <= knee
    assert np.array_equal(y[inside], xs[inside])  # identity inside
    # the analytic derivative matches a central difference beyond the knee
    x = np.array([0.9, 1.3, -0.95])
    ones = np.ones(3)
    _, d, d2 = soft_saturate(x, -ones, ones, 0.2 * ones)
    yp, dp, _ = soft_saturate(x + 1e-6, -ones, ones, 0.2 * ones)
    ym, dmn, _ = soft_saturate(x - 1e-6, -ones, ones, 0.2 * ones)
    assert np.allclose((yp - ym) / 2e-6, d, atol=1e-6)
    assert np.allclose((dp - dmn) / 2e-6, d2, atol=1e-4)


def test_stop_distance_matches_simulation() -> None:
    A, J = 7.0, 50.0
    for v, a in [(0.76, 0.0), (0.5, 7.0), (0.2, -7.0), (0.0, 3.0), (-0.1, 6.0), (1.0, -2.0)]:
        x, vv, aa, peak = 0.0, v, a, 0.0
        dt = 1e-5
        for _ in range(200000):
            if vv <= 0.0 and aa <= 0.0:
                break
            x, vv, aa = integrate(x, vv, aa, -J, dt, A)
            peak = max(peak, x)
        assert stop_distance(v, a, A, J) == pytest.approx(peak, abs=1e-6)
    assert stop_distance(0.76, 0.0, A, 1e9) == pytest.approx(0.76**2 / 14.0, rel=1e-4)


def test_euler_rates_roundtrip_and_gate_wrench_is_required_wrench() -> None:
    rng = np.random.default_rng(1)
    lim = SafetyLimiter(VRMS8)
    for _ in range(50):
        rpy = rng.uniform(-0.7, 0.7, 3)
        r, q = rng.normal(size=3), rng.normal(size=3)
        w, al = angular_rates_from_rpy_rates(rpy, r, q)
        r2, q2 = rpy_rates_from_angular_rates(rpy, w, al)
        assert np.allclose(r2, r) and np.allclose(q2, q)
        # omega against a finite difference of R: [w]x = Rdot R^T
        h = 1e-6
        Rd = (matrix_from_rpy(rpy + h * r) - matrix_from_rpy(rpy - h * r)) / (2 * h)
        W = Rd @ matrix_from_rpy(rpy).T
        assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], w, atol=1e-6)
        x = [*rng.uniform(-0.5, 0.5, 2), 1.0, *rpy]
        acc = [*rng.normal(size=3), *q]
        # the gate's wiring: tracker state (pose, rpy rates) -> R, omega, alpha -> wrench
        W = lim._gate.W.copy()
        assert gate_problem(lim._gate.G, np.array([*x, 0, 0, 0, *r, *acc]), W) == 1
        w_gate = W[WRENCH:WRENCH + 6]
        R = matrix_from_rpy(rpy)
        assert np.allclose(w_gate, required_wrench(VRMS8, R, acc[:3], w, al), atol=1e-9)


# --------------------------------------------------------------------------- limiter


def _check_output(out, robot: Robot) -> None:
    ws = robot.workspace
    pose = out.pose
    assert np.all(np.isfinite(pose))
    assert np.all(pose >= ws.lower) and np.all(pose <= ws.upper), pose
    assert np.all(np.abs(out.velocity) <= ws.max_velocity + TOL)
    assert np.all(np.abs(out.acceleration) <= ws.max_acceleration + TOL)
    assert np.allclose(out.quaternion, quaternion_from_matrix(matrix_from_rpy(out.rpy)))


finite_or_bad = st.one_of(
    st.floats(-2.0, 2.0),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300]),
)
vec6 = st.lists(finite_or_bad, min_size=6, max_size=6)
dts = st.one_of(st.sampled_from([0.0, -1.0, 1e-3, 1e9, math.nan, math.inf, 0.05]),
                st.floats(-1.0, 10.0))


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(vec6, vec6, vec6, dts, st.integers(1, 15)), min_size=1,
                max_size=4))
def test_any_input_gives_safe_admissible_output(seq) -> None:
    lim = SafetyLimiter(VRMS8)
    x_prev = lim.state[0]
    for pose, vel, acc, dt, repeat in seq:
        tgt = target(pose, vel, acc)
        for _ in range(repeat):
            out = lim.apply(tgt, dt)
            _check_output(out, VRMS8)
            x, v, _ = lim.state
            assert np.all(np.abs(v) <= WS.max_velocity + TOL)  # rpy rates too
            dt_used = min(max(dt, DT_MIN), DT_MAX) if math.isfinite(dt) else 1e-3
            # average speed over the tick (what the rig sees) is within the limit
            assert np.all(np.abs(x - x_prev) <= WS.max_velocity * dt_used * (1 + 1e-6) + 1e-9)
            x_prev = x
            assert admissible(VRMS8, out)
    assert lim.hard_clamps == 0


def test_step_to_far_corner_is_smooth_and_converges() -> None:
    lim = SafetyLimiter(VRMS8)
    dt = 1e-3
    far = np.array([3.0, -3.0, 3.0, 1.5, -1.5, 1.0])
    tgt = target(far)
    a_prev = np.zeros(6)
    j_lim = lim.j_max * (1 + 1e-9)
    names: set[str] = set()
    for _ in range(4000):
        out = lim.apply(tgt, dt)
        names.update(out.limited)
        x, v, a = lim.state
        assert np.all(x <= WS.upper) and np.all(x >= WS.lower)
        assert np.all(np.abs(v) <= lim.v_max + TOL)
        assert np.all(np.abs(a) <= lim.a_max + TOL)
        assert np.all(np.abs(a - a_prev) / dt <= j_lim)  # jerk from successive accelerations
        a_prev = a
    # converged into the box, near the saturated target (a few mm / mrad of the bound)
    sat, _, _ = soft_saturate(far, WS.lower, WS.upper, lim.margin)
    assert np.all(np.abs(x - sat) < 0.01)
    assert np.all(np.abs(v) < 0.05)
    assert {"box", "velocity"} <= names
    assert "feasibility" not in names and lim.hard_clamps == 0


def test_garbage_dt_and_nan_are_named() -> None:
    lim = SafetyLimiter(VRMS8)
    out = lim.apply(target([math.nan, 0, 1, 0, 0, 0]), 0.0)
    assert "dt" in out.limited and "nan" in out.limited
    assert np.allclose(out.position, VRMS8.home_position)
    out = lim.apply(neutral_target(VRMS8, 1.0), 1e-3)
    assert out.limited == ()
    assert out.t == 1.0


@pytest.fixture(scope="module")
def wide_robot() -> Robot:
    """vrms8 with its safe box widened beyond the wrench-feasible region."""
    data = tomllib.loads((ROBOTS_DIR / "vrms8.toml").read_text())
    data["workspace"]["x"] = [-2.5, 2.5]
    data["workspace"]["y"] = [-2.5, 2.5]
    data["workspace"]["z"] = [0.3, 2.9]
    return parse(data, source="vrms8-wide")


def test_feasibility_gate_backs_off(wide_robot: Robot) -> None:
    # the box's own motion limits: scaled to the cables over this huge box, the platform
    # would take longer than the test's 2.5 s to reach the gate's boundary
    lim = SafetyLimiter(wide_robot, cable_limits=False)
    tgt = target([2.4, 2.4, 2.8, 0.0, 0.0, 0.0])
    names: set[str] = set()
    n_gate = 0
    t0 = time.perf_counter()
    for k in range(2500):
        out = lim.apply(tgt, 1e-3)
        names.update(out.limited)
        if "feasibility" in out.limited:
            n_gate += 1
        if "feasibility" in out.limited or k % 10 == 0:
            assert admissible(wide_robot, out)
        if k == 1999:
            p_2s = out.position.copy()
    print(f"gate acted on {n_gate} ticks; {(time.perf_counter() - t0) / 2500 * 1e6:.0f} us/tick")
    assert "feasibility" in names and lim.hard_clamps == 0
    # it stopped short of the (infeasible) target and stays there, admissible
    assert np.linalg.norm(out.position - tgt.position) > 0.3
    assert admissible(wide_robot, out)
    # hovering at the boundary: slow (the gate brakes whenever the nominal step fails)
    assert np.all(np.abs(out.velocity) < 0.2)
    assert np.linalg.norm(out.position - p_2s) < 0.03
    # the target itself is not even statically feasible
    R = np.eye(3)
    A = inverse_kinematics_rotation(wide_robot, tgt.position, R).structure_matrix
    assert not is_feasible(A, required_wrench(wide_robot, R), wide_robot.tension_min,
                           wide_robot.tension_max)


def test_feasibility_gate_huge_acceleration_target(wide_robot: Robot) -> None:
    start = [0.8, 0.8, 1.5, 0.0, 0.0, 0.0]
    lim = SafetyLimiter(wide_robot)
    lim.reset(start)
    assert lim.start_admissible
    acc = [1e3, 1e3, 1e3, 1e3, -1e3, 1e3]
    names: set[str] = set()
    for _ in range(200):
        out = lim.apply(target(start, acc=acc), 1e-3)
        names.update(out.limited)
        assert admissible(wide_robot, out)
    assert {"acceleration", "feasibility"} <= names


def test_common_path_cost() -> None:
    """One gate check per tick on the common path; the cost is printed, not asserted."""
    lim = SafetyLimiter(VRMS8)
    n = 300
    checks0 = lim.gate_checks
    t0 = time.perf_counter()
    for k in range(n):
        pose = [0.1 * math.sin(0.01 * k), 0, 1.0, 0.05 * math.sin(0.02 * k), 0, 0]
        lim.apply(target(pose), 1e-3)
    per_tick = (time.perf_counter() - t0) / n
    assert lim.gate_checks - checks0 == n
    print(f"SafetyLimiter.apply common path: {per_tick * 1e6:.0f} us/tick")


# --------------------------------------------------------------------------- sanitizer


def state(t, f=(0.0, 0.0, 9.81), w=(0.0, 0.0, 0.0), rpy=None) -> VehicleState:
    return VehicleState(t_recv=t, specific_force=np.array(f, dtype=float),
                        angular_velocity=np.array(w, dtype=float),
                        rpy=None if rpy is None else np.array(rpy, dtype=float))


def test_sanitizer_nan_holds_last_value() -> None:
    san = InputSanitizer()
    out, names = san.clean(state(0.0, f=(1.0, 2.0, 9.0)), 0.0)
    assert names == ()
    out, names = san.clean(state(0.01, f=(math.nan, math.inf, 9.5), w=(math.nan, 0, 0)), 0.01)
    assert "nan" in names
    assert np.all(np.isfinite(out.specific_force)) and np.all(np.isfinite(out.angular_velocity))
    assert np.allclose(out.specific_force, [1.0, 2.0, 9.5])
    assert out.angular_velocity[0] == 0.0


_ODD_KINDS = ("array", "list", "float32", "read_only", "strided", "column", "short", "none")


def _as_kind(values: list[float], kind: str) -> object:
    a = np.array(values, dtype=float)
    if kind == "list":
        return values
    if kind == "float32":
        return a.astype(np.float32)
    if kind == "read_only":
        a.setflags(write=False)
        return a
    if kind == "strided":
        return np.repeat(a, 2)[::2]
    if kind == "column":
        return a.reshape(3, 1)
    if kind == "short":
        return a[:2]
    return None if kind == "none" else a


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.lists(st.floats(-100, 100), min_size=3, max_size=3),
                          st.sampled_from(_ODD_KINDS), st.sampled_from(_ODD_KINDS)),
                min_size=1, max_size=12))
def test_sanitizer_takes_any_array_kind_as_its_float64_values(samples) -> None:
    """Lists, float32, read-only, strided, (3, 1) or too short arrays (the kernel's
    dispatch refuses all but float64 (3,) C arrays) give exactly what the same values as
    float64 arrays give: NaN (held) where they cannot be read as three numbers."""
    odd, plain = InputSanitizer(), InputSanitizer()
    for k, (values, kind_f, kind_rpy) in enumerate(samples):
        t = k / 60.0

        def readable(kind: str, values: list[float] = values) -> np.ndarray:
            if kind in ("short", "none"):
                return np.full(3, math.nan)
            return np.array(_as_kind(values, kind), dtype=float).reshape(3)  # float32 rounding

        a, names_a = odd.clean(VehicleState(
            t_recv=t, seq=k, specific_force=_as_kind(values, kind_f),
            angular_velocity=_as_kind(values, kind_rpy), rpy=_as_kind(values, kind_rpy),
            velocity=np.array(values)), t)
        b, names_b = plain.clean(VehicleState(
            t_recv=t, seq=k, specific_force=readable(kind_f),
            angular_velocity=readable(kind_rpy),
            rpy=None if kind_rpy == "none" else readable(kind_rpy),
            velocity=np.array(values)), t)
        assert names_a == names_b
        for name in ("specific_force", "angular_velocity", "rpy", "velocity"):
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None) == (y is None), name
            if x is not None:
                assert np.array_equal(x, y) and np.all(np.isfinite(x)), name


def test_sanitizer_clamps() -> None:
    san = InputSanitizer()
    san.clean(state(0.0), 0.0)
    out, names = san.clean(state(0.01, f=(0.0, 0.0, 9.81), w=(1e6, 0, 0)), 0.01)
    assert "clamp" in names
    assert np.all(np.abs(out.angular_velocity) <= 10.0)


def test_single_sample_spike_removed() -> None:
    san = InputSanitizer()
    dt = 1.0 / 60.0
    outs = []
    for k in range(30):
        fx = 5 * 9.81 if k == 10 else 0.5
        out, _ = san.clean(state(k * dt, f=(fx, 0.0, 9.81)), k * dt)
        outs.append(out.specific_force[0])
    assert max(abs(o - 0.5) for o in outs) < 0.5


def test_single_sample_spike_moves_cabin_less_than_5mm() -> None:
    """Downstream: sanitized f_x fed (as an acceleration target) through the limiter."""
    san = InputSanitizer()
    lim = SafetyLimiter(VRMS8)
    dt = 1e-3
    x0 = lim.state[0][0]
    dev = 0.0
    for k in range(500):
        fx = 5 * 9.81 if k == 100 else 0.0
        out, _ = san.clean(state(k * dt, f=(fx, 0.0, 9.81)), k * dt)
        # a crude cueing stand-in: the cabin position follows f_x / 10 m per m/s^2
        tgt = target([x0 + 0.1 * out.specific_force[0], 0, 1.0, 0, 0, 0])
        res = lim.apply(tgt, dt)
        dev = max(dev, abs(res.position[0] - x0))
    assert dev < 0.005


def test_sustained_step_passes_after_one_sample() -> None:
    san = InputSanitizer()
    dt = 1.0 / 60.0
    outs = []
    for k in range(10):
        fx = 30.0 if k >= 5 else 0.0
        out, _ = san.clean(state(k * dt, f=(fx, 0.0, 9.81)), k * dt)
        outs.append(out.specific_force[0])
    assert outs[5] == 0.0  # held for confirmation
    assert outs[6:] == [30.0] * 4  # confirmed by the next sample


def test_stale_input_fades_smoothly_to_neutral() -> None:
    san = InputSanitizer(stale_after_s=0.5, fade_s=2.0)
    s0 = state(0.0, f=(8.0, -4.0, 12.0), w=(0.5, 0.2, -0.3))
    dt = 1e-3
    prev = None
    max_step = 0.0
    t = 0.0
    names_seen: set[str] = set()
    while t < 3.0:
        out, names = san.clean(s0, t)  # the same sample, again and again
        names_seen.update(names)
        if prev is not None:
            max_step = max(max_step, float(np.abs(out.specific_force - prev).max()))
        prev = out.specific_force
        t += dt
    assert "stale" in names_seen
    assert np.allclose(out.specific_force, [0.0, 0.0, 9.81])
    assert np.allclose(out.angular_velocity, 0.0)
    # smoothstep over 2 s: max slope 1.5 / 2 s x 8 m/s^2 -> 6e-3 m/s^2 per 1 ms tick
    assert max_step < 0.01
    # and None behaves like no new sample
    san2 = InputSanitizer()
    san2.clean(s0, 0.0)
    for k in range(1, 2600):
        out, _ = san2.clean(None, k * dt)
    assert np.allclose(out.specific_force, [0.0, 0.0, 9.81])


def test_yaw_unwrap() -> None:
    san = InputSanitizer()
    yaws = np.linspace(3.0, 3.4, 9)
    wrapped = (yaws + np.pi) % (2 * np.pi) - np.pi
    out_yaw = []
    for k, y in enumerate(wrapped):
        out, _ = san.clean(state(k * 0.01, rpy=(0.0, 0.0, y)), k * 0.01)
        out_yaw.append(out.rpy[2])
    assert np.allclose(out_yaw, yaws)


def test_read_only_and_strided_input_arrays_give_the_same_output() -> None:
    """Arrays the compiled tick was not built for (read-only, strided views) are copied,
    never compiled for in a tick; the output is the one of ordinary arrays."""
    plain, odd = SafetyLimiter(VRMS8), SafetyLimiter(VRMS8)
    for k in range(50):
        pose = [0.2 * math.sin(0.05 * k), 0.0, 1.0, 0.1 * math.sin(0.03 * k), 0.0, 0.0]
        vel = [0.1, 0.0, 0.0, 0.0, 0.05, 0.0]
        a = plain.apply(target(pose, vel), 1e-3)
        tgt = target(pose, vel)
        tgt.position.setflags(write=False)
        object.__setattr__(tgt, "velocity", np.repeat(tgt.velocity, 2)[::2])  # strided
        b = odd.apply(tgt, 1e-3)
        assert a.limited == b.limited
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.velocity, b.velocity)
        np.testing.assert_array_equal(a.angular_acceleration, b.angular_acceleration)
    assert plain.last_gate is not None and odd.last_gate is not None
    np.testing.assert_array_equal(plain.last_gate[1].tensions, odd.last_gate[1].tensions)


def test_last_gate_is_the_emitted_states_solution_also_after_a_reset() -> None:
    """last_gate is built from the gate's result rows when first read; a reset (whose
    start check solves another state) in between does not change what it is."""
    lim = SafetyLimiter(VRMS8)
    pose = [0.05, -0.03, 1.0, 0.02, 0.0, 0.1]
    for _ in range(200):
        out = lim.apply(target(pose, [0.05, 0, 0, 0, 0, 0]), 1e-3)
    rows = lim.last_rows
    assert rows is not None and not rows.flags.writeable
    lim.reset()
    geo, sol = lim.last_gate
    np.testing.assert_array_equal(sol.tensions, rows[10])
    np.testing.assert_array_equal(geo.lengths, rows[0])
    A = geo.structure_matrix
    w = required_wrench(VRMS8, matrix_from_rpy(out.rpy), out.acceleration,
                        out.angular_velocity, out.angular_acceleration)
    np.testing.assert_allclose(A @ sol.tensions, w, atol=1e-6 * max(1.0, np.abs(w).max()))
    np.testing.assert_allclose(geo.lengths, inverse_kinematics_rotation(
        VRMS8, out.position, matrix_from_rpy(out.rpy)).lengths, atol=1e-12)


def test_planar_robot_gate_checks_its_reduced_wrench(planar4) -> None:
    # the planar robot's structure matrix has the rows fx, fy, mz: the gate must pass the
    # same rows of the wrench (it passed all six and refused every state)
    lim = SafetyLimiter(planar4)
    assert lim.start_admissible
    home = neutral_target(planar4, 0.0)
    out = lim.apply(home, 1e-3)
    assert "feasibility" not in out.limited
    geo, sol = lim.last_gate
    assert sol.feasible and geo.structure_matrix.shape == (3, planar4.n_cables)
    assert np.all(sol.tensions >= planar4.tension_min)
    assert np.all(sol.tensions <= planar4.tension_max)
    # a small displacement is reached, not refused
    moved = PlatformTarget.from_pose(0.0, planar4.home_pose + np.array([0.01, 0, 0, 0, 0, 0]))
    for _ in range(2000):
        out = lim.apply(moved, 1e-3)
    assert out.position[0] == pytest.approx(planar4.home_pose[0] + 0.01, abs=1e-4)
    assert "feasibility" not in out.limited


@pytest.mark.parametrize("mass", [60.0, 110.0, 150.0])
def test_a_heavier_payload_lowers_the_translational_jerk_limits(mass: float) -> None:
    """At a payload above the nominal 110 kg the translational jerk limits become
    J (110 / m)^PAYLOAD_JERK, and the tracker keeps to them (they bind on a step to a far
    target); rotations and lighter payloads keep the file's limits."""
    from washout.limiter import PAYLOAD_JERK

    lim = SafetyLimiter(VRMS8)
    file_jerk = lim.j_max.copy()
    lim.robot = VRMS8.with_payload(mass, (0.02, 0.05, 0.55))
    scale = (VRMS8.mass / mass) ** PAYLOAD_JERK if mass > VRMS8.mass else 1.0
    np.testing.assert_allclose(lim.j_max[:3], file_jerk[:3] * scale, rtol=1e-12)
    np.testing.assert_array_equal(lim.j_max[3:], file_jerk[3:])
    assert lim.robot.mass == mass
    dt = 1e-3
    tgt = target([0.25, -0.25, 1.1, 0.0, 0.0, 0.0])
    a_prev = np.zeros(6)
    jerk = np.zeros(6)
    for _ in range(1500):
        lim.apply(tgt, dt)
        _, _, a = lim.state
        jerk = np.maximum(jerk, np.abs(a - a_prev) / dt)
        a_prev = a
    assert np.all(jerk[:3] <= lim.j_max[:3] * (1 + 1e-9)), (jerk, lim.j_max)
    assert jerk[0] >= 0.99 * lim.j_max[0] and jerk[1] >= 0.99 * lim.j_max[1]  # it binds
    assert lim.hard_clamps == 0


def test_the_ease_lowers_the_acceleration_and_keeps_the_velocity() -> None:
    """When the candidate is refused, the ease (accelerations to zero at the jerk limit,
    the velocity kept) is tried before the brake to rest: one tick of it from a moving,
    accelerating state takes every acceleration one jerk step towards zero and changes
    the velocity by no more than that acceleration's integral."""
    lim = SafetyLimiter(VRMS8)
    dt = 1e-3
    for _ in range(60):  # moving and accelerating towards a far target
        lim.apply(target([0.4, 0.3, 1.2, 0.1, -0.1, 0.05]), dt)
    _, v0, a0 = lim.state
    assert np.all(np.abs(v0) > 0.02) and np.all(np.abs(a0) > 1.0), (v0, a0)
    lim._gate.relax(dt)
    found = lim._ease(1, dt)
    assert found >= 0
    S = lim._S
    cand = S[found:found + 18]
    v1, a1 = cand[6:12], cand[12:18]
    # far from zero (|a| > J tau_j), the full jerk step towards it on every axis
    np.testing.assert_allclose(np.abs(a0) - np.abs(a1), lim.j_max * dt, rtol=1e-9)
    assert np.all(np.abs(v1 - v0) <= np.abs(a0) * dt + 1e-12)
