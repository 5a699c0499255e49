"""Model-predictive cueing (washout.mpc): QP against a second solver, warm = cold start,
fallback on a failed solve, the box under any input, rest = home, signs, profiles."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cdpr.robot import load
from washout.cueing import make_cueing
from washout.messages import GRAVITY, VehicleState
from washout.mpc import MPC_FALLBACK, DaqpSolver, MpcCueing, Preview
from washout.profile import ProfileError, load_profile, parse_profile, profile_data

ROBOT = load("vrms8")
PROFILE = load_profile("mpc-default")
HOME = np.concatenate([ROBOT.home_position, ROBOT.home_rpy])
LOWER, UPPER = ROBOT.workspace.lower, ROBOT.workspace.upper


def state(t: float, f: tuple[float, float, float] = (0.0, 0.0, GRAVITY),
          w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(t_recv=t, specific_force=np.array(f, dtype=float),
                        angular_velocity=np.array(w, dtype=float), source="test", t_game=t,
                        seq=0)


def run(cue: MpcCueing, forces: np.ndarray, dt: float = 0.01,
        rates: np.ndarray | None = None) -> list:
    out = []
    for k, f in enumerate(forces):
        w = (0.0, 0.0, 0.0) if rates is None else tuple(rates[k])
        out.append(cue.step(state(k * dt, tuple(f), w), dt))
    return out


def poses(targets: list) -> np.ndarray:
    return np.array([np.concatenate([t.position, t.rpy]) for t in targets])


def step_forces(n: int, axis: int, value: float, at: int) -> np.ndarray:
    f = np.tile([0.0, 0.0, GRAVITY], (n, 1))
    f[at:, axis] += value
    return f


def test_step_and_ramp_match_a_second_solver() -> None:
    """daqp (warm-started workspaces) and quadprog (through qpsolvers) solve the same QPs:
    the same plans, so the same targets, for a lateral step and a braking ramp."""
    n = 300
    forces = step_forces(n, 1, 4.0, 50)
    ramp = np.tile([0.0, 0.0, GRAVITY], (n, 1))
    ramp[50:, 0] = -np.minimum(np.arange(n - 50) * 0.05, 6.0)
    for f in (forces, ramp):
        a = poses(run(MpcCueing(ROBOT, PROFILE), f))
        b = poses(run(MpcCueing(ROBOT, PROFILE, solver="quadprog"), f))
        assert np.max(np.abs(a - b)) < 1e-6
        assert np.max(np.abs(a - HOME)) > 0.01  # it moved


def test_warm_start_equals_cold_start() -> None:
    n = 250
    f = step_forces(n, 1, 5.0, 20)
    f[120:, 0] -= 6.0
    warm = MpcCueing(ROBOT, PROFILE)
    cold = MpcCueing(ROBOT, PROFILE)
    cold.solve_fn = DaqpSolver(cold.qps, warm=False)
    a, b = poses(run(warm, f)), poses(run(cold, f))
    assert np.max(np.abs(a - b)) < 1e-5  # m, rad: the solvers' tolerances on an ill-conditioned QP


def test_signs_of_design_md() -> None:
    """Braking (f_x < 0): nose down = positive pitch; left turn (f_y > 0): positive roll;
    the perceived specific force has the vehicle's sign."""
    n = 200
    brake = poses(run(MpcCueing(ROBOT, PROFILE), step_forces(n, 0, -6.0, 10)))
    left = poses(run(MpcCueing(ROBOT, PROFILE), step_forces(n, 1, 6.0, 10)))
    assert brake[-1, 4] > math.radians(1.0) and abs(brake[-1, 3]) < 1e-9
    assert left[-1, 3] > math.radians(1.0) and abs(left[-1, 4]) < 1e-9
    # the onset: the cabin accelerates the vehicle's way (x back on braking, y left)
    cue = MpcCueing(ROBOT, PROFILE)
    tg = run(cue, step_forces(40, 0, -6.0, 10))
    assert min(t.acceleration[0] for t in tg) < -0.5


def test_rest_gives_home_after_the_transient() -> None:
    """3 s of cornering and braking, then 37 s at rest: back home within 1e-6 (the wash
    back below the perception thresholds decays with a ~2-3 s time constant)."""
    n = 2000
    f = np.tile([0.0, 0.0, GRAVITY], (n, 1))
    f[:150, 1] = 5.0
    f[50:150, 0] = -4.0
    w = np.zeros((n, 3))
    w[:150, 2] = 0.4
    tg = run(MpcCueing(ROBOT, PROFILE), f, dt=0.02, rates=w)
    p = poses(tg)
    assert np.max(np.abs(p[100] - HOME)) > 0.01
    assert np.max(np.abs(p[1850:] - HOME)) < 1e-6
    assert np.max(np.abs(tg[-1].velocity)) < 1e-6
    # and from the start at rest: exactly home, no motion at all
    still = poses(run(MpcCueing(ROBOT, PROFILE), np.tile([0.0, 0.0, GRAVITY], (200, 1))))
    assert np.max(np.abs(still - HOME)) < 1e-12


def test_fallback_on_injected_solver_failure() -> None:
    """Failed solves: the tick goes on along the previous plan (continuous, in the box),
    reports mpc-fallback, and takes new plans again when the solver recovers."""
    cue = MpcCueing(ROBOT, PROFILE)
    real = cue.solve_fn
    broken = {"on": False}

    def solve(c, qp, q, h, b):  # type: ignore[no-untyped-def]
        return None if broken["on"] else real(c, qp, q, h, b)

    cue.solve_fn = solve
    f = step_forces(600, 1, 5.0, 10)
    out = []
    for k in range(600):
        broken["on"] = 100 <= k < 400
        out.append(cue.step(state(k * 0.01, tuple(f[k])), 0.01))
    flags = np.array([MPC_FALLBACK in t.limited for t in out])
    assert not flags[:100].any()
    assert flags[110:400].all()
    assert not flags[430:].any()
    assert cue.fallbacks >= 140
    p = poses(out)
    assert np.all((p >= LOWER - 1e-9) & (p <= UPPER + 1e-9))
    # continuous: no step larger than the velocity limit allows
    vmax = ROBOT.workspace.max_velocity
    assert np.max(np.abs(np.diff(p, axis=0))) <= vmax * 0.01 + 1e-9
    # while falling back the plan runs to rest: velocity zero at the end of the horizon
    assert np.max(np.abs(out[399].velocity)) < 1e-6


def test_late_worker_falls_back_and_the_tick_does_not_wait() -> None:
    cue = MpcCueing(ROBOT, PROFILE, asynchronous=True)
    real = cue.solve_fn

    def slow(c, qp, q, h, b):  # type: ignore[no-untyped-def]
        time.sleep(0.05)
        return real(c, qp, q, h, b)

    cue.solve_fn = slow
    try:
        f = step_forces(40, 1, 5.0, 0)
        out = run(cue, f, dt=0.02)  # 0.8 s of ticks, run back to back
        assert any(MPC_FALLBACK in t.limited for t in out)
        assert cue.fallbacks >= 20
    finally:
        cue.close()


def test_asynchronous_takes_plans_from_the_worker() -> None:
    cue = MpcCueing(ROBOT, PROFILE, asynchronous=True)
    try:
        f = step_forces(120, 1, 5.0, 10)
        out = []
        for k in range(120):  # two ticks per MPC period
            out.append(cue.step(state(k * 0.01, tuple(f[k])), 0.01))
            if cue._pending is not None:
                cue._pending.result(timeout=5.0)  # on time, as a real-time worker would be
        assert cue.fallbacks == 0 and cue.solves == 61  # boundaries 0..60 (1.2 s)
        ref = poses(run(MpcCueing(ROBOT, PROFILE), f, dt=0.01))
        assert np.max(np.abs(poses(out) - ref)) < 1e-9
    finally:
        cue.close()


def test_preview_anticipates() -> None:
    """With the recorded future the platform starts before the vehicle's step."""
    n = 200
    f = step_forces(n, 1, 5.0, 150)
    t = np.arange(n) * 0.01
    cue = MpcCueing(ROBOT, PROFILE)
    cue.set_preview(Preview(t, f, np.zeros((n, 3))))
    p = poses(run(cue, f))
    causal = poses(run(MpcCueing(ROBOT, PROFILE), f))
    assert np.max(np.abs(causal[:150] - HOME)) < 1e-12
    assert np.max(np.abs(p[:150] - HOME)) > 1e-3


values = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-50.0, 50.0))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.tuples(values, values, values), st.tuples(values, values, values),
                          st.one_of(st.floats(-0.01, 0.08), st.just(math.nan))),
                min_size=1, max_size=40))
def test_any_stream_keeps_targets_in_the_box(stream: list) -> None:
    cue = MpcCueing(ROBOT, PROFILE)
    t = 0.0
    for f, w, dt in stream:
        t += dt if math.isfinite(dt) and dt > 0 else 0.0
        tg = cue.step(state(t, f, w), dt)
        pose = np.concatenate([tg.position, tg.rpy])
        assert np.all(np.isfinite(pose))
        assert np.all((pose >= LOWER - 1e-9) & (pose <= UPPER + 1e-9))
        assert np.all(np.isfinite(tg.velocity)) and np.all(np.isfinite(tg.acceleration))


def test_profiles_load_and_bad_keys_name_the_field() -> None:
    for name in ("mpc-default", "mpc-gentle", "mpc-sport"):
        p = load_profile(name)
        assert p.mpc is not None and p.head.offset[2] == pytest.approx(1.1)
    assert load_profile("mpc-gentle").mpc.max_tilt < PROFILE.mpc.max_tilt  # type: ignore[union-attr]
    assert load_profile("default").mpc is None
    cases = [("prediction", "guess", "mpc.prediction"), ("rate_hz", 500.0, "mpc.rate_hz"),
             ("weight_force", [1.0, -1.0, 1.0], "mpc.weight_force"),
             ("fine_steps", 2.5, "mpc.fine_steps"), ("bogus", 1.0, "mpc.bogus"),
             ("margin", 1.5, "mpc.margin")]
    for key, value, field in cases:
        data = profile_data("mpc-default")
        data["mpc"][key] = value
        with pytest.raises(ProfileError, match=field.replace(".", r"\.")):
            parse_profile(data, "x.toml")
    data = profile_data("mpc-default")
    del data["mpc"]["max_jerk"]
    with pytest.raises(ProfileError, match=r"mpc\.max_jerk: missing"):
        parse_profile(data, "x.toml")


def test_factory_and_twins() -> None:
    assert make_cueing("mpc", ROBOT, "sport").profile.name == "mpc-sport"
    assert make_cueing("mpc", ROBOT).profile.name == "mpc-default"
    assert make_cueing("classical", ROBOT, "mpc-default").name == "classical"


def test_same_motion_at_60_250_1000_hz() -> None:
    """The MPC runs at its own 50 Hz whatever the tick rate: the same drive at 60, 250 and
    1000 Hz ticks gives the same motion within 2 % of each axis' range."""
    def drive(rate: float) -> tuple[np.ndarray, np.ndarray]:
        cue = MpcCueing(ROBOT, PROFILE)
        dt = 1.0 / rate
        t = np.arange(round(12.0 * rate) + 1) * dt
        out = np.empty((len(t), 6))
        for k, tk in enumerate(t):
            f = (-3.0 * math.sin(0.7 * tk), 4.0 * math.sin(1.3 * tk), GRAVITY)
            w = (0.0, 0.0, 0.3 * math.sin(1.3 * tk))
            out[k] = cue.step(state(tk, f, w), dt).pose
        return t, out

    runs = {rate: drive(rate) for rate in (60.0, 250.0, 1000.0)}
    common = np.arange(0.0, 12.0 + 1e-9, 0.1)
    _, ref = runs[1000.0]
    span = np.ptp(ref, axis=0)
    moving = span > 1e-4
    assert moving.sum() >= 5
    for rate in (60.0, 250.0):
        _, poses = runs[rate]
        idx = np.rint(common * rate).astype(int)
        err = np.max(np.abs(poses[idx] - ref[np.rint(common * 1000.0).astype(int)]), axis=0)
        assert np.all(err[moving] <= 0.02 * span[moving]), (rate, err / np.maximum(span, 1e-12))


def test_the_pipeline_runs_mpc_on_the_object_path() -> None:
    """The compiled tick covers classical only: mpc takes the object path (as pose), and
    the whole washout stage (sanitizer, mpc, limiter) keeps its targets in the box."""
    from bridge.fastpath import CompiledTick
    from cdpr.setpoint import SetpointGenerator
    from washout.pipeline import Washout

    washout = Washout(ROBOT, "mpc-default", "mpc")
    assert CompiledTick.of(washout, SetpointGenerator(ROBOT)) is None
    assert washout.algorithm == "mpc"
    washout.prepare(1e-3)
    for k in range(600):
        f = (0.0, 6.0 if k > 50 else 0.0, GRAVITY)
        tg = washout.step(state(k * 1e-3 + 0.0005 * (k // 60), f), k * 1e-3)
        assert ROBOT.workspace.contains(tg.pose, 1e-9)
    assert tg.rpy[0] > 0.0


def test_profile_bases_name_their_errors(tmp_path) -> None:  # type: ignore[no-untyped-def]
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(f'name = "a"\ndescription = "d"\nbase = "{b}"\n')
    b.write_text(f'name = "b"\ndescription = "d"\nbase = "{a}"\n')
    with pytest.raises(ProfileError, match=r"base: circular bases"):
        load_profile(a)
    a.write_text('name = "a"\ndescription = "d"\nbase = "nope"\n')
    with pytest.raises(ProfileError, match=r"a\.toml: base: no profile 'nope'"):
        load_profile(a)
    a.write_text('name = "a"\ndescription = "d"\nbase = "mpc-default"\n[mpc]\nrate_hz = 100.0\n')
    p = load_profile(a)
    assert p.mpc is not None and p.mpc.rate_hz == 100.0
    assert p.mpc.force_scale == PROFILE.mpc.force_scale  # type: ignore[union-attr]
    assert p.translational == load_profile("default").translational
