"""Robust PID with internal forces (cdpr/control.py, seed 002 Eqs. (26)-(31))."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpr.control import (
    RobustPID,
    internal_force_tensions,
    pid_wrench,
    pose_error,
    rotation_error,
)
from cdpr.dynamics import static_wrench
from cdpr.kinematics import inverse_kinematics_rotation
from cdpr.robot import Robot, load
from cdpr.rotation import matrix_from_rotation_vector, matrix_from_rpy


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load("vrms8")


@settings(max_examples=60)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_rotation_error_is_the_rotation_vector(phi: list[float], rpy: list[float]) -> None:
    phi_v = np.asarray(phi) * 2.5  # |phi| up to ~4.3 rad: wrap beyond pi
    R = matrix_from_rpy(rpy)
    R_d = matrix_from_rotation_vector(phi_v) @ R
    err = rotation_error(R_d, R)
    # exp([err]x) R = R_d, and err == phi while |phi| < pi
    np.testing.assert_allclose(matrix_from_rotation_vector(err) @ R, R_d, atol=1e-7)
    if np.linalg.norm(phi_v) < 3.0:
        np.testing.assert_allclose(err, phi_v, atol=1e-7)


def test_small_rotation_error_and_pose_error() -> None:
    R = matrix_from_rpy([0.1, -0.2, 0.3])
    e = pose_error([1.0, 2.0, 3.0], matrix_from_rotation_vector([1e-9, 0.0, -2e-9]) @ R,
                   [0.5, 2.5, 3.0], R)
    np.testing.assert_allclose(e, [0.5, -0.5, 0.0, 1e-9, 0.0, -2e-9], atol=1e-15)


def test_pid_wrench_eq26() -> None:
    f = pid_wrench(np.full(6, 2.0), np.full(6, 3.0), np.full(6, 5.0), np.full(6, 10.0),
                   np.full(6, 7.0), np.full(6, 11.0))
    np.testing.assert_allclose(f, 11.0 * 5.0 + 10.0 * 2.0 + 7.0 * 3.0)


def test_internal_forces_in_null_space_and_bounds(robot: Robot) -> None:
    R = matrix_from_rpy([0.05, -0.03, 0.1])
    A = inverse_kinematics_rotation(robot, robot.home_position + np.array([0.05, 0.0, 0.02]),
                                    R).structure_matrix
    w = static_wrench(robot, R) + np.array([30.0, -20.0, 50.0, 5.0, -4.0, 3.0])
    lo, hi = robot.tension_min, robot.tension_max
    tau, ok = internal_force_tensions(A, w, lo, hi, robot.tension_mid)
    assert ok
    np.testing.assert_allclose(A @ tau, w, atol=1e-8)
    assert np.all(tau >= lo - 1e-9) and np.all(tau <= hi + 1e-9)
    # tau - A^+ w = Q lies in the null space of A (Eq. (30)) and equals (I - A^+ A) tau_mid
    pinv = np.linalg.pinv(A)
    Q = tau - pinv @ w
    np.testing.assert_allclose(A @ Q, 0.0, atol=1e-8)
    np.testing.assert_allclose(Q, (np.eye(robot.n_cables) - pinv @ A) @ robot.tension_mid,
                               atol=1e-8)


def test_internal_forces_fall_back_to_box_distribution(robot: Robot) -> None:
    R = np.eye(3)
    A = inverse_kinematics_rotation(robot, robot.home_position, R).structure_matrix
    w = static_wrench(robot, R)
    lo, hi = robot.tension_min, robot.tension_max
    far = np.full(robot.n_cables, 5.0 * hi.max())  # reference far outside the box
    tau, ok = internal_force_tensions(A, w, lo, hi, far)
    assert ok
    np.testing.assert_allclose(A @ tau, w, atol=1e-6 * np.abs(w).max())
    assert np.all(tau >= lo - 1e-9) and np.all(tau <= hi + 1e-9)
    # a wrench no tension in the box exerts: nearest admissible, flagged infeasible
    tau, ok = internal_force_tensions(A, 100.0 * w, lo, hi, robot.tension_mid)
    assert not ok
    assert np.all(tau >= lo - 1e-9) and np.all(tau <= hi + 1e-9)


def test_robust_pid_zero_error_returns_reference(robot: Robot) -> None:
    A = inverse_kinematics_rotation(robot, robot.home_position, np.eye(3)).structure_matrix
    ref = np.linspace(100.0, 500.0, robot.n_cables)
    pid = RobustPID(robot.tension_min, robot.tension_max)
    tau = pid.update(A, np.zeros(6), np.zeros(6), 1e-3, feed_forward=A @ ref, reference=ref)
    np.testing.assert_allclose(tau, ref, atol=1e-9)
    assert pid.feasible


def test_robust_pid_integral_clamped_and_reset(robot: Robot) -> None:
    A = inverse_kinematics_rotation(robot, robot.home_position, np.eye(3)).structure_matrix
    pid = RobustPID(robot.tension_min, robot.tension_max, integral_limit=0.01)
    err = np.array([0.1, -0.1, 0.0, 0.0, 0.0, 0.05])
    for _ in range(1000):
        pid.update(A, err, np.zeros(6), 1e-3, feed_forward=A @ robot.tension_mid)
    np.testing.assert_allclose(pid.integral, [0.01, -0.01, 0.0, 0.0, 0.0, 0.01])
    pid.reset()
    assert not pid.integral.any()
    with pytest.raises(ValueError, match="tension_min"):
        RobustPID(robot.tension_max, robot.tension_min)
