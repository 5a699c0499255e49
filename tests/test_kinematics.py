"""Inverse kinematics, structure matrix, swivel pulleys and forward kinematics."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpr.errors import ForwardKinematicsError
from cdpr.forward import forward_kinematics
from cdpr.kinematics import (
    cable_velocities,
    inverse_kinematics,
    inverse_kinematics_rotation,
    pulley_cables,
    straight_cables,
)
from cdpr.robot import Robot, load, parse
from cdpr.rotation import (
    matrix_from_rotation_vector,
    matrix_from_rpy,
    quaternion_from_matrix,
    rpy_from_matrix,
)

ROBOTS = ["vrms8", "hir8", "planar4"]


def _box_pose(robot: Robot, fractions: np.ndarray) -> np.ndarray:
    """A pose of robot.dof at fractions in [0, 1] of the safe box."""
    rows = list(robot.wrench_rows)
    lo, hi = robot.workspace.lower[rows], robot.workspace.upper[rows]
    return lo + fractions * (hi - lo)


def poses_in_box(robot: Robot) -> st.SearchStrategy[np.ndarray]:
    return st.lists(st.floats(0.0, 1.0), min_size=robot.dof, max_size=robot.dof).map(
        lambda f: _box_pose(robot, np.array(f)))


# --------------------------------------------------------------------------- rotations


@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_rpy_matrix_round_trip(rpy: list[float]) -> None:
    rpy_arr = np.array(rpy)
    rpy_arr[1] = np.clip(rpy_arr[1], -1.5, 1.5)
    R = matrix_from_rpy(rpy_arr)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(matrix_from_rpy(rpy_from_matrix(R)), R, atol=1e-12)


def test_rotation_convention_is_rz_ry_rx() -> None:
    a, b, g = 0.3, -0.2, 0.1
    Rx = matrix_from_rotation_vector([a, 0, 0])
    Ry = matrix_from_rotation_vector([0, b, 0])
    Rz = matrix_from_rotation_vector([0, 0, g])
    assert np.allclose(matrix_from_rpy([a, b, g]), Rz @ Ry @ Rx, atol=1e-14)
    # positive pitch turns the nose (x axis) down: f_x = -g sin(pitch) at rest
    R = matrix_from_rpy([0.0, 0.1, 0.0])
    felt = R.T @ np.array([0.0, 0.0, 9.81])
    assert felt[0] == pytest.approx(-9.81 * np.sin(0.1))


def test_conversions_agree_with_scipy_rotation() -> None:
    """Our loop-speed conversions against scipy's Rotation (the reference implementation)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(11)
    rpy = rng.uniform(-1.4, 1.4, (200, 3))
    reference = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_matrix()
    assert np.allclose(matrix_from_rpy(rpy), reference, atol=1e-14)  # batch path
    for k in range(20):
        assert np.allclose(matrix_from_rpy(rpy[k]), reference[k], atol=1e-14)  # single path
        vec = rng.normal(size=3) * 10.0 ** rng.uniform(-9, 0.5)
        assert np.allclose(matrix_from_rotation_vector(vec),
                           Rotation.from_rotvec(vec).as_matrix(), atol=1e-15)
        q = Rotation.from_matrix(reference[k]).as_quat()
        assert np.allclose(quaternion_from_matrix(reference[k]), q * np.sign(q[3]), atol=1e-12)


def test_quaternion_matches_matrix() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = matrix_from_rpy(rng.uniform(-1.2, 1.2, 3))
        x, y, z, w = quaternion_from_matrix(R)
        Rq = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        assert np.allclose(Rq, R, atol=1e-12)


# --------------------------------------------------------------------------- inverse kinematics


@pytest.mark.parametrize("name", ROBOTS)
def test_batch_equals_single(name: str) -> None:
    robot = load(name)
    rng = np.random.default_rng(2)
    poses = np.array([_box_pose(robot, rng.uniform(0, 1, robot.dof)) for _ in range(20)])
    batch = inverse_kinematics(robot, poses)
    for k, pose in enumerate(poses):
        one = inverse_kinematics(robot, pose)
        assert np.allclose(batch.lengths[k], one.lengths, rtol=0, atol=1e-13)
        assert np.allclose(batch.structure_matrix[k], one.structure_matrix, atol=1e-13)


@pytest.mark.parametrize("name", ROBOTS)
def test_structure_matrix_is_minus_length_jacobian(name: str) -> None:
    """dl/dx = -A^T (seed 000 Eq. (10)), checked by central differences on the twist."""
    robot = load(name)
    rng = np.random.default_rng(3)
    rows = list(robot.wrench_rows)
    for _ in range(10):
        pose6 = robot.pose6(_box_pose(robot, rng.uniform(0, 1, robot.dof)))
        p, R = pose6[:3], matrix_from_rpy(pose6[3:])
        A = inverse_kinematics_rotation(robot, p, R).structure_matrix
        h = 1e-6
        J = np.zeros((robot.n_cables, robot.dof))
        for j, row in enumerate(rows):
            twist = np.zeros(6)
            twist[row] = h
            plus = inverse_kinematics_rotation(
                robot, p + twist[:3], matrix_from_rotation_vector(twist[3:]) @ R).lengths
            minus = inverse_kinematics_rotation(
                robot, p - twist[:3], matrix_from_rotation_vector(-twist[3:]) @ R).lengths
            J[:, j] = (plus - minus) / (2 * h)
        assert np.allclose(J, -A.T, atol=1e-8)


def test_unit_vectors_point_to_the_frame(hir8) -> None:
    geo = inverse_kinematics(hir8, hir8.home_pose)
    attach = hir8.home_position + geo.arms
    assert np.allclose(attach + geo.lengths[:, None] * geo.unit_vectors, hir8.anchors)
    assert np.allclose(np.linalg.norm(geo.unit_vectors, axis=1), 1.0)


def test_cable_velocities_match_length_derivative(hir8) -> None:
    pose = hir8.home_pose + np.array([0.05, -0.02, 0.1, 0.1, -0.05, 0.2])
    p, R = pose[:3], matrix_from_rpy(pose[3:])
    v, w = np.array([0.3, -0.2, 0.1]), np.array([0.2, 0.1, -0.3])
    dt = 1e-6
    A = inverse_kinematics_rotation(hir8, p, R).structure_matrix
    later = inverse_kinematics_rotation(hir8, p + v * dt, matrix_from_rotation_vector(w * dt) @ R)
    earlier = inverse_kinematics_rotation(hir8, p - v * dt,
                                          matrix_from_rotation_vector(-w * dt) @ R)
    numeric = (later.lengths - earlier.lengths) / (2 * dt)
    assert np.allclose(cable_velocities(A, np.concatenate([v, w])), numeric, atol=1e-8)


# --------------------------------------------------------------------------- swivel pulleys


def test_pulley_half_wrap_case() -> None:
    """Cable arriving upwards at a, over the pulley top, straight down to B: zeta = pi."""
    r, h = 0.05, 1.3
    anchors = np.zeros((1, 3))
    axes = np.array([[0.0, 0.0, 1.0]])
    attach = np.array([[2 * r, 0.0, -h]])
    lengths, unit, exits, wrap = pulley_cables(anchors, axes, np.array([r]), attach)
    assert wrap[0] == pytest.approx(np.pi, abs=1e-12)
    assert lengths[0] == pytest.approx(h + np.pi * r, abs=1e-12)
    assert np.allclose(exits[0], [2 * r, 0.0, 0.0], atol=1e-12)
    assert np.allclose(unit[0], [0.0, 0.0, 1.0], atol=1e-12)


def test_pulley_quarter_wrap_case() -> None:
    """Cable arriving upwards, leaving horizontally at the pulley top: zeta = pi/2."""
    r, d = 0.04, 2.0
    anchors = np.zeros((1, 3))
    axes = np.array([[0.0, 0.0, 1.0]])
    attach = np.array([[r + d, 0.0, r]])
    lengths, unit, _, wrap = pulley_cables(anchors, axes, np.array([r]), attach)
    assert wrap[0] == pytest.approx(np.pi / 2, abs=1e-12)
    assert lengths[0] == pytest.approx(d + np.pi / 2 * r, abs=1e-12)
    assert np.allclose(unit[0], [-1.0, 0.0, 0.0], atol=1e-12)


def test_pulley_radius_zero_is_straight_line() -> None:
    rng = np.random.default_rng(4)
    anchors = rng.uniform(-3, 3, (8, 3))
    axes = rng.normal(size=(8, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    attach = rng.uniform(-0.5, 0.5, (8, 3))
    lp, up, _, _ = pulley_cables(anchors, axes, np.zeros(8), attach)
    ls, us = straight_cables(anchors, attach)
    assert np.allclose(lp, ls, atol=1e-13) and np.allclose(up, us, atol=1e-13)


def test_pulley_robot_round_trip_and_jacobian(vrms8) -> None:
    """A robot with swivel pulleys: FK inverts IK and dl/dx = -A^T still holds."""
    data = _vrms8_data()
    data["cable_defaults"]["pulley_radius"] = 0.06
    data["cable_defaults"]["pulley_axis"] = [0.0, 0.0, 1.0]
    robot = parse(data, source="vrms8-pulleys")
    pose = vrms8.home_pose + np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.1])
    geo = inverse_kinematics(robot, pose)
    straight = inverse_kinematics(vrms8, pose)
    assert np.all(geo.wrap_angles > 0) and np.all(geo.wrap_angles < np.pi)
    assert np.all(np.abs(geo.lengths - straight.lengths) < 0.06 * np.pi + 0.01)
    sol = forward_kinematics(robot, geo.lengths)
    assert np.allclose(np.concatenate([sol.position, sol.rpy]), pose, atol=1e-9)


def _vrms8_data() -> dict:
    import tomllib

    from cdpr.robot import ROBOTS_DIR

    data = tomllib.loads((ROBOTS_DIR / "vrms8.toml").read_text())
    data.setdefault("cable_defaults", {})
    return data


# --------------------------------------------------------------------------- forward kinematics


def test_seed000_trajectory_round_trip(hir8) -> None:
    """Seed 000 Eq. (15) (x = 100 sin t, y = 100 cos t, z = 100 sin t cos 2t, mm) about home:
    IK then warm-started FK recovers the pose to < 1e-9 m (the paper reports 1e-13)."""
    t = np.linspace(0.0, 2 * np.pi, 400)
    path = np.zeros((t.size, 6))
    path[:, 0] = 0.1 * np.sin(t)
    path[:, 1] = 0.1 * np.cos(t)
    path[:, 2] = 0.1 * np.sin(t) * np.cos(2 * t)
    path += hir8.home_pose
    lengths = inverse_kinematics(hir8, path).lengths
    guess = path[0]
    worst = 0.0
    for pose, cable in zip(path, lengths, strict=True):
        sol = forward_kinematics(hir8, cable, guess=guess)
        guess = sol.pose(hir8)
        worst = max(worst, float(np.max(np.abs(sol.position - pose[:3]))))
        assert np.max(np.abs(sol.rpy - pose[3:])) < 1e-9
    assert worst < 1e-9


@pytest.mark.parametrize("name", ROBOTS)
def test_fk_converges_from_home_at_every_box_corner(name: str) -> None:
    robot = load(name)
    rows = list(robot.wrench_rows)
    lo, hi = robot.workspace.lower[rows], robot.workspace.upper[rows]
    for corner in itertools.product([0, 1], repeat=robot.dof):
        pose = np.where(np.array(corner) == 1, hi, lo)
        sol = forward_kinematics(robot, inverse_kinematics(robot, pose).lengths)
        assert np.max(np.abs(sol.pose(robot) - pose)) < 1e-9, (corner, sol)
        assert sol.residual < 1e-9


@pytest.mark.parametrize("name", ["vrms8", "planar4"])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_fk_inverts_ik_anywhere_in_the_box(name: str, data: st.DataObject) -> None:
    robot = load(name)
    pose = data.draw(poses_in_box(robot))
    sol = forward_kinematics(robot, inverse_kinematics(robot, pose).lengths)
    assert np.max(np.abs(sol.pose(robot) - pose)) < 1e-9


def test_fk_warm_start_is_quick(vrms8) -> None:
    pose = vrms8.home_pose + np.array([0.1, 0.2, -0.1, 0.2, 0.1, -0.05])
    lengths = inverse_kinematics(vrms8, pose).lengths
    near = pose + np.array([1e-3, -1e-3, 1e-3, 1e-3, 1e-3, -1e-3])
    sol = forward_kinematics(vrms8, lengths, guess=near)
    assert sol.iterations <= 4
    assert np.max(np.abs(sol.pose(vrms8) - pose)) < 1e-9


@pytest.mark.parametrize("bad", [np.full(8, 100.0), np.full(8, -1.0), np.full(8, np.nan),
                                 np.ones(5)])
def test_fk_raises_clear_error_for_impossible_lengths(vrms8, bad: np.ndarray) -> None:
    with pytest.raises(ForwardKinematicsError) as info:
        forward_kinematics(vrms8, bad)
    assert "cable lengths" in str(info.value) or "converge" in str(info.value)


def test_fk_returns_the_least_squares_pose_of_slightly_inconsistent_lengths(vrms8) -> None:
    """Measured lengths (noise ~1e-6 m) match no pose exactly: within residual_tol FK
    returns their least-squares pose; with the strict default it raises."""
    pose = vrms8.home_pose + np.array([0.1, -0.05, 0.1, 0.1, 0.05, -0.02])
    rng = np.random.default_rng(9)
    noisy = inverse_kinematics(vrms8, pose).lengths + rng.normal(0.0, 1e-6, 8)
    sol = forward_kinematics(vrms8, noisy, guess=pose, residual_tol=1e-4)
    assert sol.residual < 1e-5
    assert np.max(np.abs(sol.pose(vrms8) - pose)) < 1e-4
    with pytest.raises(ForwardKinematicsError):
        forward_kinematics(vrms8, noisy, guess=pose)


# --------------------------------------------------------------------------- single-pose fast path


@pytest.mark.parametrize("name", ["vrms8", "hir8", "planar4"])
def test_pose_kinematics_equals_inverse_kinematics_rotation(name: str) -> None:
    """The loop's one-matmul IK (PoseKinematics) gives the reference geometry to round-off
    (planar robots take the reference path itself)."""
    from cdpr.kinematics import PoseKinematics

    robot = load(name)
    ik = PoseKinematics(robot)
    rng = np.random.default_rng(3)
    for _ in range(50):
        pose = robot.home_pose + rng.uniform(-0.2, 0.2, 6) * (1.0 if robot.dof == 6 else 0.0)
        R = matrix_from_rpy(pose[3:])
        fast = ik.geometry(tuple(pose[:3].tolist()), tuple(map(tuple, R.tolist())))
        ref = inverse_kinematics_rotation(robot, pose[:3], R)
        for field in ("lengths", "unit_vectors", "arms", "structure_matrix", "wrap_angles"):
            np.testing.assert_allclose(getattr(fast, field), getattr(ref, field), rtol=0,
                                       atol=1e-12, err_msg=f"{name} {field}")
