"""The payload estimator (cdpr.payload) on synthetic load-cell tensions from cdpr.tension."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpr.dynamics import required_wrench, static_wrench
from cdpr.kinematics import inverse_kinematics_rotation
from cdpr.payload import estimate_payload, payload_problem
from cdpr.robot import load
from cdpr.rotation import matrix_from_rpy
from cdpr.tension import distribute

ROBOT = load("vrms8")


def synthetic(true, poses, noise, rng, motion=None, method="qp"):
    """Tensions solving A tau = w for the payload ``true`` at ``poses`` plus noise (N)."""
    positions, angles, tensions = [], [], []
    for k, pose in enumerate(poses):
        R = matrix_from_rpy(pose[3:])
        geo = inverse_kinematics_rotation(true, pose[:3], R)
        w = static_wrench(true, R) if motion is None else required_wrench(
            true, R, motion[0][k], motion[1][k], motion[2][k])
        sol = distribute(geo.structure_matrix, w, ROBOT.tension_min, ROBOT.tension_max,
                         method)
        assert sol.feasible
        positions.append(pose[:3])
        angles.append(pose[3:])
        tensions.append(sol.tensions + rng.normal(0.0, noise, ROBOT.n_cables))
    return np.array(positions), np.array(angles), np.array(tensions)


def home_poses(k):
    return [ROBOT.home_pose.copy() for _ in range(k)]


def test_static_level_recovers_mass_and_horizontal_com() -> None:
    true = ROBOT.with_payload(140.0, [0.02, -0.03, 0.55])
    rng = np.random.default_rng(3)
    est = estimate_payload(ROBOT, *synthetic(true, home_poses(50), 2.0, rng))
    assert abs(est.mass - 140.0) < 0.3
    assert np.allclose(est.com[:2], [0.02, -0.03], atol=2e-3)
    assert not est.z_observable and est.com[2] == ROBOT.com[2]  # level: z_g not in w
    assert 0.0 < est.mass_sigma < 0.3 and est.com_sigma[2] == 0.0


def test_noise_free_is_exact_with_any_distribution_method() -> None:
    true = ROBOT.with_payload(75.0, [-0.06, 0.04, 0.55])
    for method in ("qp", "closed-form", "lp"):
        data = synthetic(true, home_poses(3), 0.0, np.random.default_rng(0), method=method)
        est = estimate_payload(ROBOT, *data)
        assert abs(est.mass - 75.0) < 1e-6
        assert np.allclose(est.com, [-0.06, 0.04, 0.55], atol=1e-8)


def test_tilted_poses_make_z_observable() -> None:
    true = ROBOT.with_payload(100.0, [0.0, 0.01, 0.60])
    rng = np.random.default_rng(5)
    poses = []
    for roll, pitch in [(0, 0), (10, 0), (-10, 0), (0, 10), (0, -10), (8, 8)]:
        pose = ROBOT.home_pose.copy()
        pose[3:5] = np.radians([roll, pitch])
        poses += [pose] * 5
    est = estimate_payload(ROBOT, *synthetic(true, poses, 1.0, rng))
    assert est.z_observable
    assert abs(est.mass - 100.0) < 0.3
    assert np.allclose(est.com, [0.0, 0.01, 0.60], atol=5e-3)
    assert 0.0 < est.com_sigma[2] < 5e-3


def test_moving_platform_dynamic_terms_removed() -> None:
    true = ROBOT.with_payload(130.0, [-0.01, 0.02, 0.55])
    rng = np.random.default_rng(7)
    K = 40
    t = np.linspace(0.0, 2.0, K)
    poses, acc, om, al = [], [], [], []
    for tk in t:
        pose = ROBOT.home_pose.copy()
        pose[0] += 0.2 * math.sin(2 * tk)
        pose[3] += 0.1 * math.sin(3 * tk)
        poses.append(pose)
        acc.append([-0.8 * math.sin(2 * tk), 0.0, 0.0])
        om.append([0.3 * math.cos(3 * tk), 0.0, 0.0])
        al.append([-0.9 * math.sin(3 * tk), 0.0, 0.0])
    motion = (np.array(acc), np.array(om), np.array(al))
    data = synthetic(true, poses, 1.0, rng, motion=motion)
    est = estimate_payload(ROBOT, *data, *motion)
    assert abs(est.mass - 130.0) < 0.5
    assert np.allclose(est.com[:2], [-0.01, 0.02], atol=3e-3)
    static = estimate_payload(ROBOT, *data)  # the dynamic terms ignored: worse
    true_com = np.array([-0.01, 0.02, 0.55])
    assert np.abs(static.com - true_com).max() > 10 * np.abs(est.com - true_com).max()


def test_sigma_is_honest_and_grows_with_noise_and_fewer_poses() -> None:
    true = ROBOT.with_payload(90.0, [0.01, 0.01, 0.55])
    rng = np.random.default_rng(11)
    masses, sigmas = [], []
    for _ in range(40):
        est = estimate_payload(ROBOT, *synthetic(true, home_poses(10), 3.0, rng))
        masses.append(est.mass)
        sigmas.append(est.mass_sigma)
    spread, reported = float(np.std(masses)), float(np.mean(sigmas))
    assert 0.6 < reported / spread < 1.6  # the standard error matches the scatter
    few = estimate_payload(ROBOT, *synthetic(true, home_poses(3), 3.0, rng))
    many = estimate_payload(ROBOT, *synthetic(true, home_poses(100), 3.0, rng))
    noisy = estimate_payload(ROBOT, *synthetic(true, home_poses(100), 30.0, rng))
    assert many.mass_sigma < few.mass_sigma and many.mass_sigma < noisy.mass_sigma
    assert abs(noisy.mass - 90.0) < 5 * noisy.mass_sigma + 0.1  # degrades, not breaks
    assert abs(few.mass - 90.0) < 5 * few.mass_sigma + 0.1


@settings(max_examples=25, deadline=None)
@given(mass=st.floats(*ROBOT.mass_range), dx=st.floats(-0.05, 0.05),
       dy=st.floats(-0.05, 0.05), seed=st.integers(0, 2**16))
def test_hypothesis_payloads_in_range(mass: float, dx: float, dy: float, seed: int) -> None:
    com = ROBOT.com + np.array([dx, dy, 0.0])
    true = ROBOT.with_payload(mass, com)
    est = estimate_payload(ROBOT, *synthetic(true, home_poses(20), 2.0,
                                             np.random.default_rng(seed)))
    assert abs(est.mass - mass) < max(0.5, 6 * est.mass_sigma)
    assert np.all(np.abs(est.com[:2] - com[:2]) < np.maximum(1e-3, 5 * est.com_sigma[:2]))
    assert np.all(est.com_sigma[:2] < 3e-3)
    assert payload_problem(ROBOT, est) is None or abs(dx) > 0.048 or abs(dy) > 0.048 \
        or not ROBOT.mass_range[0] + 0.5 < mass < ROBOT.mass_range[1] - 0.5


def test_out_of_range_named() -> None:
    rng = np.random.default_rng(2)
    heavy = estimate_payload(ROBOT, *synthetic(ROBOT.with_payload(172.0), home_poses(5), 1.0,
                                               rng))
    assert payload_problem(ROBOT, heavy) == "payload out of range: 172 kg > 150 kg"
    off = estimate_payload(ROBOT, *synthetic(
        ROBOT.with_payload(100.0, ROBOT.com + np.array([0.0, 0.08, 0.0])), home_poses(5), 0.1, rng))
    assert "com y offset +8.0 cm" in payload_problem(ROBOT, off)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_bad_input_refused(bad: float) -> None:
    P, A, T = synthetic(ROBOT, home_poses(2), 0.0, np.random.default_rng(0))
    T[1, 3] = bad
    with pytest.raises(ValueError, match="finite"):
        estimate_payload(ROBOT, P, A, T)
    with pytest.raises(ValueError, match="shape"):
        estimate_payload(ROBOT, P, A, T[:, :5])
