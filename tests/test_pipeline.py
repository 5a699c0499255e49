"""The washout stage end to end: sanitize -> cueing -> limiter keeps every target safe."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpr.dynamics import required_wrench
from cdpr.kinematics import inverse_kinematics
from cdpr.robot import load
from cdpr.rotation import matrix_from_rpy
from cdpr.tension import is_feasible
from washout.messages import AT_REST_SPECIFIC_FORCE, PlatformTarget, VehicleState
from washout.pipeline import Washout

ROBOT = load("vrms8")
LO, HI = ROBOT.workspace.lower, ROBOT.workspace.upper


def admissible(target: PlatformTarget) -> bool:
    """Exact check, independent of the limiter's own gate."""
    R = matrix_from_rpy(target.rpy)
    A = inverse_kinematics(ROBOT, target.pose).structure_matrix
    w = required_wrench(ROBOT, R, target.acceleration, target.angular_velocity,
                        target.angular_acceleration)
    return is_feasible(A, w, ROBOT.tension_min, ROBOT.tension_max)


def state(t: float, f=(0.0, 0.0, 9.81), w=(0.0, 0.0, 0.0), seq: int = 0) -> VehicleState:
    return VehicleState(t_recv=t, specific_force=np.array(f, dtype=float),
                        angular_velocity=np.array(w, dtype=float), source="test", seq=seq)


def run(washout: Washout, states: list[VehicleState | None], rate_hz: float = 1000.0,
        ) -> list[PlatformTarget]:
    return [washout.step(s, k / rate_hz) for k, s in enumerate(states)]


def test_vehicle_at_rest_for_60_s_keeps_home() -> None:
    washout = Washout(ROBOT)
    rate = 100.0  # the limiter accepts any dt; 6000 ticks keep the test short
    worst = 0.0
    for k in range(int(60 * rate)):
        target = washout.step(state(k / rate, seq=k), k / rate)
        worst = max(worst, float(np.max(np.abs(target.pose - ROBOT.home_pose))))
    assert worst < 1e-6


def test_braking_pitches_nose_down_and_left_turn_rolls_right_down() -> None:
    for f, axis in (((-6.0, 0.0, 9.81), 4), ((0.0, 4.0, 9.81), 3)):
        washout = Washout(ROBOT)
        targets = [washout.step(state(k / 250, f=f, seq=k), k / 250) for k in range(250 * 6)]
        assert targets[-1].rpy[axis - 3] > np.radians(3.0)  # positive pitch / positive roll


def _stream(n_ticks: int, spike_at: int | None = None) -> list[VehicleState]:
    """A 60 Hz game (gentle weaving) held at 1 kHz, optionally with a 5 g one-sample spike."""
    out, current = [], None
    for k in range(n_ticks):
        t = k / 1000
        packet = int(t * 60)
        if current is None or current.seq != packet:
            fx = 2.0 * np.sin(2 * np.pi * 0.3 * packet / 60)
            if packet == spike_at:
                fx += 5 * 9.81
            current = state(packet / 60, f=(fx, 0.5, 9.81), seq=packet)
        out.append(current)
    return out


def test_single_sample_5g_spike_moves_the_cabin_less_than_5_mm() -> None:
    clean = run(Washout(ROBOT), _stream(3000))
    spiked = run(Washout(ROBOT), _stream(3000, spike_at=60))
    deviation = max(float(np.max(np.abs(a.position - b.position)))
                    for a, b in zip(clean, spiked, strict=True))
    assert deviation < 5e-3


def test_stale_input_parks_at_home() -> None:
    washout = Washout(ROBOT)
    live = [state(k / 1000, f=(3.0, 2.0, 9.81), w=(0.0, 0.0, 0.3), seq=k) for k in range(2000)]
    targets = run(washout, live)
    moved = float(np.max(np.abs(targets[-1].pose - ROBOT.home_pose)))
    assert moved > 0.01
    last = live[-1]
    tail = [washout.step(last, 2.0 + k / 1000) for k in range(12000)]  # no new packet
    assert any("stale" in t.limited for t in tail)
    # the input fades to neutral in 2 s, then the cueing's own return-to-zero (0.25 rad/s)
    # brings the cabin home: a few centimetres left after 12 s, and still shrinking
    away = [float(np.max(np.abs(t.pose - ROBOT.home_pose))) for t in tail]
    assert away[-1] < 0.03 and away[-1] < 0.5 * away[6000]
    steps = np.diff(np.array([t.pose for t in tail]), axis=0)
    assert np.max(np.abs(steps[:, :3])) <= ROBOT.workspace.max_velocity * 1e-3 + 1e-12


hostile = st.one_of(st.floats(-1e6, 1e6), st.just(float("nan")), st.just(float("inf")),
                    st.just(-float("inf")), st.floats(-80.0, 80.0))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.lists(hostile, min_size=3, max_size=3),
                          st.lists(hostile, min_size=3, max_size=3),
                          st.integers(1, 40)), min_size=1, max_size=6))
def test_any_input_sequence_stays_in_the_box_and_admissible(segments) -> None:
    """Finite, huge and non-finite game values, held for 1-40 ticks each: every target
    inside the safe box, within the velocity limit, and wrench-feasible."""
    washout = Washout(ROBOT)
    k = 0
    previous = None
    for f, w, hold in segments:
        s = VehicleState(t_recv=k / 1000, specific_force=np.array(f),
                         angular_velocity=np.array(w), source="fuzz", seq=k)
        for _ in range(hold):
            target = washout.step(s, k / 1000)
            pose = target.pose
            assert np.all(np.isfinite(pose))
            assert np.all(pose >= LO) and np.all(pose <= HI), pose
            if previous is not None:
                assert np.max(np.abs(pose[:3] - previous[:3])) \
                    <= ROBOT.workspace.max_velocity * 1e-3 + 1e-9
            previous = pose
            k += 1
        assert admissible(target)


@pytest.mark.parametrize("profile", ["default", "gentle", "sport"])
def test_every_profile_runs_a_drive_inside_the_box(profile: str) -> None:
    washout = Washout(ROBOT, profile=profile)
    rng = np.random.default_rng(3)
    f = np.array([0.0, 0.0, 9.81])
    for k in range(3000):
        if k % 16 == 0:  # a 60 Hz game with hard braking and cornering
            f = np.array([rng.uniform(-9.0, 5.0), rng.uniform(-8.0, 8.0),
                          9.81 + rng.normal(0, 1.0)])
        target = washout.step(state(k / 1000, f=f, w=(0.0, 0.0, f[1] / 20), seq=k // 16),
                              k / 1000)
        assert np.all(target.pose >= LO) and np.all(target.pose <= HI)
    assert admissible(target)


def test_pose_algorithm_through_the_pipeline() -> None:
    washout = Washout(ROBOT, algorithm="pose")
    targets = [washout.step(VehicleState(
        t_recv=k / 1000, specific_force=AT_REST_SPECIFIC_FORCE.copy(),
        angular_velocity=np.zeros(3), source="test", rpy=np.array([0.2, -0.1, 3.0]), seq=k),
        k / 1000) for k in range(3000)]
    assert washout.algorithm == "pose"
    assert targets[-1].rpy[0] > 0.05  # the game's roll shows on the platform
    assert all(np.all(t.pose >= LO) and np.all(t.pose <= HI) for t in targets)


def test_supervisor_gain_blends_towards_home() -> None:
    """gain 0 holds home whatever the game does; gain 1 follows the cue."""
    full, none = Washout(ROBOT), Washout(ROBOT)
    f = (-6.0, 3.0, 9.81)
    for k in range(2000):
        a = full.step(state(k / 1000, f=f, seq=k), k / 1000, gain=1.0)
        b = none.step(state(k / 1000, f=f, seq=k), k / 1000, gain=0.0)
        assert np.max(np.abs(b.pose - ROBOT.home_pose)) < 1e-12
    assert np.max(np.abs(a.pose - ROBOT.home_pose)) > 0.02


def test_stage_times_name_every_stage_and_add_up_to_the_step() -> None:
    """Washout.last_stage_s: one non-negative time per STAGE_NAMES entry, together no more
    than the step's own wall time (the split is measured inside it)."""
    import time

    washout = Washout(ROBOT)
    assert Washout.STAGE_NAMES == ("sanitize", "cueing", "limiter", "kinematics", "tensions")
    for k, s in enumerate(_stream(200)):
        start = time.perf_counter()
        washout.step(s, k / 1000)
        elapsed = time.perf_counter() - start
        parts = washout.last_stage_s
        assert len(parts) == len(Washout.STAGE_NAMES)
        assert all(p >= 0.0 for p in parts), parts
        assert sum(parts) <= elapsed
        assert parts[3] > 0.0 and parts[4] > 0.0  # the gate solved this tick


def test_held_sample_gives_the_same_cue_as_a_recomputed_one() -> None:
    """Ticks between packets reuse the sanitizer's last output: the targets equal those of a
    pipeline whose sanitizer recomputes its output on every tick (exactly)."""
    held, fresh = Washout(ROBOT), Washout(ROBOT)
    reused = 0
    for k, s in enumerate(_stream(400)):
        fresh.sanitizer._emitted = None  # forget the last output: recompute it
        before = held.sanitizer._emitted
        a, b = held.step(s, k / 1000), fresh.step(s, k / 1000)
        reused += before is not None and held.sanitizer._emitted is before
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.velocity, b.velocity)
        np.testing.assert_array_equal(a.acceleration, b.acceleration)
        assert a.limited == b.limited
    assert reused > 300  # 60 Hz held at 1 kHz: most ticks reuse the output


@pytest.mark.parametrize("algorithm", ["classical", "pose"])
def test_prepare_builds_the_filters_and_changes_no_output(algorithm: str) -> None:
    """prepare(dt) moves the filters' matrix exponentials out of the first ticks; a
    prepared washout gives exactly the outputs of an unprepared one."""
    from bridge.synthetic import synthetic_drive
    from washout.filters import LtiFilter

    robot = load("vrms8")
    drive = synthetic_drive(1.0)
    plain, prepared = Washout(robot, algorithm=algorithm), Washout(robot, algorithm=algorithm)
    prepared.prepare(5e-4)
    filters = [f for f in vars(prepared.cueing).values() if isinstance(f, LtiFilter)]
    assert filters and all(round(5e-4 / 1e-6) in f._cache for f in filters)
    for k in range(400):
        t = k * 5e-4
        state = drive[int(t * 60)] if k > 3 else None
        a, b = plain.step(state, t), prepared.step(state, t)
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.acceleration, b.acceleration)
