"""The pybullet plant (replays/plant.py): statics, slack cables, drives, tracking, RigState."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from bridge.rigs.base import RigState
from cdpr.robot import Robot, load
from cdpr.rotation import matrix_from_rpy, rpy_from_matrix
from cdpr.setpoint import CableSetpoint, SetpointGenerator
from replays.plant import (
    DEFAULT_DRIVE,
    WINCH_DAMPING,
    WINCH_NATURAL_FREQUENCY,
    CablePlant,
    PybulletRig,
    WinchModel,
    static_tensions,
)

DRIVES = ("servo", "double-loop", "robust-pid")


def robot_for(drive: str) -> Robot:
    """The robot a drive is tested on: double-loop is seed 000's motor and ball screw,
    refused on vrms8 (too slow for its cables: test_double_loop_is_refused_on_vrms8), so
    it runs on hir8, the robot it was built for."""
    return load("hir8") if drive == "double-loop" else load("vrms8")


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load("vrms8")


@pytest.fixture()
def plant(robot: Robot) -> Iterator[CablePlant]:
    sim = CablePlant(robot, drive="servo")
    yield sim
    sim.close()


@dataclass
class Target:
    """A desired platform state (what washout.messages.PlatformTarget carries)."""

    position: np.ndarray
    rpy: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _home_setpoint(robot: Robot) -> CableSetpoint:
    z3 = np.zeros(3)
    return SetpointGenerator(robot).compute(0.0, robot.home_position, robot.home_rpy, z3, z3,
                                            z3, z3)


@pytest.mark.parametrize("drive", DRIVES)
def test_statics_hold_home_with_qp_tensions(drive: str) -> None:
    robot = robot_for(drive)
    plant = CablePlant(robot, drive=drive, estimate_every=0)
    sp = _home_setpoint(robot)
    _, qp_tensions = static_tensions(robot, robot.home_pose)
    # the setpoint generator and the plant's initialisation agree on L0 = L / (1 + T / EA)
    np.testing.assert_allclose(plant.encoder_lengths, sp.lengths, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sp.tensions, qp_tensions, rtol=1e-6)
    for _ in range(2000):
        plant.step(sp)
    state = plant.state()
    drift = np.linalg.norm(state.position - robot.home_position)
    tilt = np.degrees(np.abs(state.rpy - robot.home_rpy).max())
    rel = np.abs(state.tensions / qp_tensions - 1.0).max()
    print(f"\n{drive} statics after 2 s: drift {drift * 1e3:.3g} mm, {tilt:.3g} deg, "
          f"tension error {rel * 100:.3g} %")
    assert drift < 1e-3
    assert tilt < 0.1
    assert rel < 0.01
    est = plant.estimated_pose()
    plant.close()
    np.testing.assert_allclose(est, robot.home_pose, atol=1e-6)


def test_holds_rotated_pose_with_non_diagonal_inertia(robot: Robot) -> None:
    # principal axes rotated away from F_p: exercises the inertial-frame bookkeeping
    Q = matrix_from_rpy([0.3, -0.2, 0.5])
    tilted = replace(robot, inertia=Q @ np.diag([18.5, 19.0, 9.7]) @ Q.T,
                     com=np.array([0.05, -0.04, 0.5]))
    pose = np.array([0.2, -0.1, 1.1, 0.3, -0.2, 0.1])
    sim = CablePlant(tilted)
    try:
        sim.reset(pose)
        assert np.abs(sim.true_pose() - pose).max() < 1e-12
        sim.run(0.5)
        assert np.abs(sim.true_pose() - pose).max() < 1e-6
        # the float pose equals the matrix bookkeeping of the body state
        p, R, _, _ = sim._body_state()
        np.testing.assert_allclose(sim.true_pose(), np.concatenate([p, rpy_from_matrix(R)]),
                                   atol=1e-13)
    finally:
        sim.close()


def test_slack_cable_carries_no_tension(robot: Robot, plant: CablePlant) -> None:
    sp = _home_setpoint(robot)
    lengths = sp.lengths.copy()
    lengths[0] += 0.2
    slack = replace(sp, lengths=lengths)
    seen_min = np.inf
    for _ in range(1000):
        plant.step(slack)
        seen_min = min(seen_min, float(plant.tensions.min()))
        if plant.t > 0.1:  # the winch has paid out the extra 0.2 m
            assert plant.tensions[0] == 0.0
    assert seen_min >= 0.0
    assert np.all(np.isfinite(plant.true_pose()))


@pytest.mark.parametrize("drive", ["servo", "double-loop"])
def test_winch_step_response(drive: str) -> None:
    robot = robot_for(drive)
    # one cable stepped 10 mm in the plant: the drive under the cable's real load
    plant = CablePlant(robot, drive=drive, estimate_every=0)
    sp = _home_setpoint(robot)
    start = plant.encoder_lengths[0]
    lengths = sp.lengths.copy()
    lengths[0] += 0.010
    stepped = replace(sp, lengths=lengths)
    trace = []
    for _ in range(400):
        plant.step(stepped)
        trace.append(plant.encoder_lengths[0] - start)
    plant.close()
    y = np.asarray(trace) / 0.010
    t = plant.dt * np.arange(1, len(y) + 1)
    overshoot = y.max() - 1.0
    outside = np.nonzero(np.abs(y - 1.0) > 0.02)[0]
    settling = t[outside[-1] + 1] if outside.size else 0.0
    zeta = WINCH_DAMPING
    paper = np.exp(-np.pi * zeta / np.sqrt(1.0 - zeta**2))
    print(f"\n{drive} winch step: overshoot {overshoot * 100:.3g} % "
          f"(2nd order {paper * 100:.3g} %), "
          f"2 % settling {settling * 1e3:.3g} ms; wn {WINCH_NATURAL_FREQUENCY:.4g} rad/s")
    assert settling < 0.3
    assert overshoot <= paper + 1e-6
    assert abs(zeta - 0.795) < 1e-3


def test_winch_velocity_feed_forward_tracks_ramp() -> None:
    winch = WinchModel(np.zeros(1), 1e-3)
    v = np.array([0.2])
    for k in range(1, 501):
        winch.step(v * k * 1e-3, v)
    # no ramp lag (without the feed-forward it would be v 2 zeta / w_n = 5 mm); what is left
    # is the half-sample lead of the zero-order hold on a command sampled at the period end
    assert abs(winch.lengths[0] - 0.2 * 0.5) <= 0.2 * 1e-3


def test_tracking_heave_sinusoid(robot: Robot, plant: CablePlant) -> None:
    gen = SetpointGenerator(robot)
    w, amp = 2.0 * np.pi * 0.5, 0.05
    z3 = np.zeros(3)
    errors, est_errors = [], []
    for k in range(1, 3001):
        t = k * plant.dt
        target = robot.home_position + np.array([0.0, 0.0, amp * np.sin(w * t)])
        vel = np.array([0.0, 0.0, amp * w * np.cos(w * t)])
        acc = np.array([0.0, 0.0, -amp * w * w * np.sin(w * t)])
        plant.step(gen.compute(t, target, z3, vel, z3, acc, z3))
        true = plant.true_pose()
        errors.append(true[:3] - target)
        if k % 10 == 0:
            est_errors.append(plant.estimated_pose() - true)
    err = np.asarray(errors)
    est = np.asarray(est_errors)
    rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    est_max = float(np.abs(est[:, :3]).max())
    print(f"\ntracking 0.5 Hz 5 cm heave: RMS {rms * 1e3:.3g} mm, max "
          f"{np.abs(err).max() * 1e3:.3g} mm; estimate vs true max {est_max * 1e3:.3g} mm, "
          f"{np.degrees(np.abs(est[:, 3:]).max()):.3g} deg")
    assert rms < 5e-3
    assert est_max < 2e-3


def test_pybullet_rig_driver(robot: Robot) -> None:
    rig = PybulletRig(robot)
    try:
        assert rig.url == "pybullet"
        assert rig.feedback() is None
        sp = _home_setpoint(robot)
        rig.send(sp)
        state = rig.feedback()
        assert isinstance(state, RigState)
        assert state.t == pytest.approx(1e-3)
        assert state.lengths.shape == (robot.n_cables,)
        np.testing.assert_allclose(state.position, robot.home_position, atol=1e-6)
        assert state.true_position is not None
        assert rig.feedback() is None
    finally:
        rig.close()
    rig = PybulletRig(robot, drive="robust-pid", estimate_every=1)
    try:
        assert rig.plant.drive == "robust-pid"
        rig.send(_home_setpoint(robot), Target(robot.home_position, robot.home_rpy))
        state = rig.feedback()
        assert state is not None and state.true_rpy is not None
        np.testing.assert_allclose(state.position, state.true_position, atol=1e-6)
    finally:
        rig.close()


def test_pybullet_rig_follows_the_setpoint_clock(robot: Robot) -> None:
    """Live ticks 1, 3 and 40 ms apart advance the plant 1, 3 and (capped) 20 periods."""
    rig = PybulletRig(robot, follow_clock=True, max_catch_up_s=0.02)
    try:
        sp = _home_setpoint(robot)
        elapsed = []
        for t in (10.0, 10.001, 10.004, 10.044):
            before = rig.plant.t
            rig.send(replace(sp, t=t))
            elapsed.append(rig.plant.t - before)
        np.testing.assert_allclose(elapsed, [1e-3, 1e-3, 3e-3, 20e-3], atol=1e-12)
        assert rig.catch_up_steps == 2 + 19
        state = rig.feedback()
        assert state is not None
        np.testing.assert_allclose(state.true_position, robot.home_position, atol=1e-6)
    finally:
        rig.close()
    rig = PybulletRig(robot)  # a replay's ticks: one period per setpoint, whatever t says
    try:
        for t in (0.0, 0.5, 0.9):
            rig.send(replace(_home_setpoint(robot), t=t))
        assert rig.plant.t == pytest.approx(3e-3) and rig.catch_up_steps == 0
    finally:
        rig.close()


def test_rejects_planar_robot() -> None:
    with pytest.raises(ValueError, match="6-dof"):
        CablePlant(load("planar4"))


def test_displaced_platform_returns_home_damped(robot: Robot, plant: CablePlant) -> None:
    plant.reset(robot.home_pose + np.array([0.01, -0.01, 0.01, 0.02, 0.0, -0.02]))
    sp = _home_setpoint(robot)
    for _ in range(2000):
        plant.step(sp)
    assert np.abs(plant.true_pose() - robot.home_pose).max() < 5e-5


@pytest.mark.parametrize("drive", DRIVES)
def test_home_drift_over_10_s(drive: str) -> None:
    robot = robot_for(drive)
    # from a slightly disturbed start (1 mm, 0.05 deg off home), 10 s holding home
    sim = CablePlant(robot, drive=drive, estimate_every=0)
    try:
        sim.reset(robot.home_pose + np.array([1e-3, -1e-3, 5e-4, 1e-3, 0.0, -1e-3]))
        sp = _home_setpoint(robot)
        target = Target(robot.home_position, robot.home_rpy)
        worst = 0.0
        for _ in range(10000):
            sim.step(sp, target)
            worst = max(worst, float(sim.tensions.max()))
        err = sim.true_pose() - robot.home_pose
        drift = float(np.linalg.norm(err[:3]))
        print(f"\n{drive}: after 10 s {drift * 1e3:.3g} mm, "
              f"{np.degrees(np.abs(err[3:]).max()):.3g} deg from home")
        assert drift < 1e-3
        assert np.degrees(np.abs(err[3:]).max()) < 0.05
        assert worst <= robot.tension_max.max() * 1.05
    finally:
        sim.close()


def test_robust_pid_tracks_small_step(robot: Robot) -> None:
    z3 = np.zeros(3)
    goal = robot.home_position + np.array([0.01, 0.0, 0.0])
    sp = SetpointGenerator(robot).compute(0.0, goal, robot.home_rpy, z3, z3, z3, z3)
    sim = CablePlant(robot, drive="robust-pid", estimate_every=0)
    try:
        x = []
        for _ in range(3000):
            sim.step(sp, Target(goal, robot.home_rpy))
            x.append(sim.true_pose()[0] - robot.home_position[0])
            assert np.all(sim.tensions >= robot.tension_min - 1e-6)
            assert np.all(sim.tensions <= robot.tension_max + 1e-6)
        y = np.asarray(x) / 0.01
        rest = np.abs(sim.true_pose()[1:] - np.concatenate([goal[1:], robot.home_rpy])).max()
        print(f"\nrobust PID 1 cm step: y(0.5 s) {y[499]:.3f}, overshoot "
              f"{(y.max() - 1.0) * 100:.2f} %, error after 3 s {(y[-1] - 1.0) * 10:.3f} mm")
        assert y[499] > 0.8  # rises
        assert y.max() - 1.0 < 0.05
        assert abs(y[-1] - 1.0) < 0.03  # the slow K_I / K_P = 0.1 1/s integral mode
        assert rest < 1e-4
    finally:
        sim.close()


def test_robust_pid_target_from_forward_kinematics(robot: Robot) -> None:
    # without a target the plant recovers the commanded pose from the commanded lengths
    z3 = np.zeros(3)
    goal = robot.home_position + np.array([0.0, 0.005, -0.005])
    sp = SetpointGenerator(robot).compute(0.0, goal, robot.home_rpy, z3, z3, z3, z3)
    sim = CablePlant(robot, drive="robust-pid", estimate_every=0)
    try:
        for _ in range(1500):
            sim.step(sp)
        err = np.abs(sim.true_pose()[:3] - goal).max()
        assert err < 0.2 * 0.005
    finally:
        sim.close()


@pytest.mark.parametrize("drive", ["double-loop", "robust-pid"])
def test_tracking_heave_each_drive(drive: str) -> None:
    robot = robot_for(drive)
    gen = SetpointGenerator(robot)
    sim = CablePlant(robot, drive=drive, estimate_every=0)
    w, amp = 2.0 * np.pi * 0.5, 0.05
    z3 = np.zeros(3)
    errors = []
    try:
        for k in range(1, 2001):
            t = k * sim.dt
            pos = robot.home_position + np.array([0.0, 0.0, amp * np.sin(w * t)])
            vel = np.array([0.0, 0.0, amp * w * np.cos(w * t)])
            acc = np.array([0.0, 0.0, -amp * w * w * np.sin(w * t)])
            sim.step(gen.compute(t, pos, z3, vel, z3, acc, z3), Target(pos, z3, vel))
            errors.append(sim.true_pose()[:3] - pos)
            assert sim.tensions.min() > 0.0
    finally:
        sim.close()
    rms = float(np.sqrt(np.mean(np.sum(np.asarray(errors) ** 2, axis=1))))
    print(f"\n{drive} 0.5 Hz 5 cm heave: RMS {rms * 1e3:.3g} mm")
    assert rms < 5e-3


def test_double_loop_is_refused_on_vrms8(robot: Robot) -> None:
    # seed 000's drive reaches 0.71 m/s of cable speed; vrms8's stream allows 2 m/s
    with pytest.raises(ValueError, match=r"double-loop: .*0\.71 m/s.*vrms8.*2 m/s"):
        CablePlant(robot, drive="double-loop")


def test_double_loop_slack_cable_pushes_nothing() -> None:
    robot = load("hir8")
    sim = CablePlant(robot, drive="double-loop")
    try:
        sp = _home_setpoint(robot)
        lengths = sp.lengths.copy()
        lengths[2] += 0.1
        for k in range(800):
            sim.step(replace(sp, lengths=lengths))
            assert sim.tensions.min() >= 0.0
            if k > 500:  # the light hir8 platform moves off: other cables slacken
                assert int(np.sum(sim.tensions == 0.0)) >= 1  # exactly 0, never pushing
                assert sim.encoder_lengths[2] > sp.lengths[2] + 0.09
    finally:
        sim.close()


def test_rig_state_reports_estimate_and_truth(robot: Robot) -> None:
    sim = CablePlant(robot, estimate_every=10)
    try:
        sim.reset(robot.home_pose + np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]))
        sp = _home_setpoint(robot)
        seen = []
        for _ in range(30):
            sim.step(sp)
            seen.append(sim.state())
        st = seen[-1]
        assert st.true_position is not None and st.true_rpy is not None
        np.testing.assert_allclose(np.concatenate([st.true_position, st.true_rpy]),
                                   sim.true_pose(), atol=1e-12)
        # position/rpy: the FK estimate of step 30, close to (not equal to) the truth; while
        # the platform swings back from its 1 cm offset the load cells include the damper
        # force, so the stretch correction is off by a fraction of a millimetre
        gap = np.abs(st.position - st.true_position).max()
        assert 0.0 < gap < 5e-4
        assert st.lengths.shape == st.tensions.shape == (robot.n_cables,)
        np.testing.assert_allclose(st.lengths, sim.encoder_lengths)
        # the estimate changes every 10 steps only: steps 20..29 report step 20's estimate
        for a, b in itertools.pairwise(seen[19:29]):
            np.testing.assert_array_equal(a.position, b.position)
        assert not np.array_equal(seen[18].position, seen[19].position)
    finally:
        sim.close()
    truth = CablePlant(robot, estimate_every=0)
    try:
        truth.step(_home_setpoint(robot))
        st = truth.state()
        np.testing.assert_array_equal(st.position, st.true_position)
    finally:
        truth.close()


def test_rejects_bad_options(robot: Robot) -> None:
    with pytest.raises(ValueError, match="drive"):
        CablePlant(robot, drive="hydraulic")
    with pytest.raises(ValueError, match="estimate_every"):
        CablePlant(robot, estimate_every=-1)
    assert DEFAULT_DRIVE in DRIVES


def test_estimate_matches_forward_kinematics_while_moving(robot: Robot) -> None:
    from cdpr.forward import forward_kinematics

    sim = CablePlant(robot, estimate_every=5)
    try:
        sim.reset(robot.home_pose + np.array([0.005, -0.003, 0.003, 0.005, -0.003, 0.005]))
        sp = _home_setpoint(robot)
        worst = 0.0
        for k in range(1, 301):
            sim.step(sp)
            if k % 5 == 0:
                lengths = sim.encoder_lengths * (1.0 + sim.tensions / sim.ea)
                ref = forward_kinematics(robot, lengths, guess=sim.true_pose(),
                                         residual_tol=1e-3)
                worst = max(worst, float(np.abs(sim.state().position - ref.position).max()))
        assert worst < 1e-8
        assert sim.estimate_failures == 0
    finally:
        sim.close()


@pytest.mark.parametrize("drive", DRIVES)
def test_bad_setpoint_is_held_not_applied(drive: str) -> None:
    robot = robot_for(drive)
    sim = CablePlant(robot, drive=drive, substeps=2, estimate_every=0)
    try:
        sp = _home_setpoint(robot)
        bad = replace(sp, lengths=np.full(robot.n_cables, np.nan))
        short = replace(sp, velocities=np.zeros(3))
        target = Target(robot.home_position, robot.home_rpy)
        for k in range(300):
            sim.step(bad if k % 3 == 0 else short if k % 3 == 1 else sp,
                     Target(np.full(3, np.inf), robot.home_rpy) if k % 2 else target)
        assert sim.rejected_setpoints >= 200
        assert sim.h == pytest.approx(5e-4)
        assert np.abs(sim.true_pose() - robot.home_pose).max() < 1e-6
        assert np.all(np.isfinite(sim.tensions))
    finally:
        sim.close()


def test_pose_estimate_tracker_matches_forward_kinematics_while_moving(robot: Robot) -> None:
    """The warm Gauss-Newton tracker (cdpr's single-pose IK) and the full LM forward
    kinematics give the same pose for the same stretch-corrected encoder lengths."""
    from cdpr.forward import forward_kinematics

    sim = CablePlant(robot, estimate_every=0)
    gen = SetpointGenerator(robot)
    z3 = np.zeros(3)
    try:
        pose = np.array([0.1, -0.05, 1.05, 0.1, -0.05, 0.02])
        sim.reset(pose)
        sim.estimated_pose()
        for k in range(60):  # a 2 cm/s heave ramp, estimated every 10 ms
            z = pose[2] + 0.02 * k * sim.dt
            sim.step(gen.compute(k * sim.dt, np.array([pose[0], pose[1], z]), pose[3:],
                                 np.array([0.0, 0.0, 0.02]), z3, z3, z3))
            if k % 10 == 9:
                lengths = sim.encoder_lengths * (1.0 + sim.tensions / sim.ea)
                full = forward_kinematics(robot, lengths, guess=sim._estimate,
                                          residual_tol=1e-3)
                assert sim._track(1e-3)  # on these lengths, converged: no LM fallback
                est = sim._estimate
                np.testing.assert_allclose(est, full.pose(robot), atol=1e-8)
                assert abs(est[2] - sim.true_pose()[2]) < 5e-4
        assert sim.estimate_failures == 0
    finally:
        sim.close()
