"""The dynamics wrench (seed 001 paper 3 Eqs. (10)-(16)) against first principles."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr.dynamics import (
    coriolis_wrench,
    gravity_wrench,
    required_wrench,
    spatial_inertia,
    static_wrench,
)
from cdpr.robot import parse
from cdpr.rotation import matrix_from_rotation_vector, matrix_from_rpy


def _offset_robot():
    """hir8 with its centre of mass moved off the reference point and a full inertia."""
    import tomllib

    from cdpr.robot import ROBOTS_DIR

    data = tomllib.loads((ROBOTS_DIR / "hir8.toml").read_text())
    data["platform"]["com"] = [0.05, -0.03, 0.12]
    data["platform"]["inertia"] = [[1.6, 0.1, -0.05], [0.1, 1.4, 0.02], [-0.05, 0.02, 2.1]]
    return parse(data, source="offset")


def test_static_wrench_holds_weight_and_com_moment() -> None:
    robot = _offset_robot()
    R = matrix_from_rpy([0.2, -0.1, 0.3])
    w = static_wrench(robot, R)
    m, g = robot.mass, 9.81
    assert np.allclose(w[:3], [0.0, 0.0, m * g])
    c = R @ robot.com
    assert np.allclose(w[3:], -np.cross(c, [0.0, 0.0, -m * g]))


def test_translation_only() -> None:
    robot = _offset_robot()
    a = np.array([1.0, -2.0, 3.0])
    w = required_wrench(robot, np.eye(3), acceleration=a)
    m = robot.mass
    assert np.allclose(w[:3], m * (a - robot.gravity))
    assert np.allclose(w[3:], np.cross(robot.com, m * (a - robot.gravity)))


def _kinetic_energy(robot, v_p, omega, R) -> float:
    c = R @ robot.com
    v_g = v_p + np.cross(omega, c)
    I_G = R @ robot.inertia @ R.T
    return 0.5 * robot.mass * v_g @ v_g + 0.5 * omega @ I_G @ omega


def test_power_balance_checks_inertia_and_coriolis_terms() -> None:
    """Without gravity the cable wrench's power equals dKE/dt for any motion."""
    robot = _offset_robot()
    rng = np.random.default_rng(7)
    for _ in range(20):
        R = matrix_from_rpy(rng.uniform(-0.6, 0.6, 3))
        v, w = rng.normal(size=3), rng.normal(size=3)
        a, alpha = rng.normal(size=3), rng.normal(size=3)
        wrench = required_wrench(robot, R, a, w, alpha)
        wrench_no_g = wrench + np.concatenate(
            [robot.mass * robot.gravity, np.cross(R @ robot.com, robot.mass * robot.gravity)])
        dt = 1e-5

        def ke(s: float, R=R, v=v, w=w, a=a, alpha=alpha) -> float:
            Rs = matrix_from_rotation_vector(w * s + 0.5 * alpha * s * s) @ R
            return _kinetic_energy(robot, v + a * s, w + alpha * s, Rs)

        dke = (ke(dt) - ke(-dt)) / (2 * dt)
        assert wrench_no_g @ np.concatenate([v, w]) == pytest.approx(dke, rel=1e-6, abs=1e-6)


def test_written_out_form_equals_equation_19() -> None:
    """required_wrench = H [a; alpha] + C xd - w_g (seed 001 paper 3 Eqs. (11)-(16), (19))."""
    robot = _offset_robot()
    rng = np.random.default_rng(8)
    for _ in range(20):
        R = matrix_from_rpy(rng.uniform(-0.7, 0.7, 3))
        a, w, alpha = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        mass = rng.uniform(10.0, 30.0)
        scale = mass / robot.mass
        c, I_G = R @ robot.com, R @ robot.inertia @ R.T * scale
        expected = (spatial_inertia(mass, c, I_G) @ np.concatenate([a, alpha])
                    + coriolis_wrench(mass, c, I_G, w) - gravity_wrench(mass, c, robot.gravity))
        got = required_wrench(robot, R, a, w, alpha, mass=mass)
        assert np.allclose(got, expected, rtol=1e-12, atol=1e-10)


def test_spatial_inertia_is_symmetric_positive_definite() -> None:
    robot = _offset_robot()
    R = matrix_from_rpy([0.3, 0.2, -0.4])
    H = spatial_inertia(robot.mass, R @ robot.com, R @ robot.inertia @ R.T)
    assert np.allclose(H, H.T)
    assert np.min(np.linalg.eigvalsh(H)) > 0.0


def test_gyroscopic_term_vanishes_about_a_principal_axis() -> None:
    robot = _offset_robot()
    c = np.zeros(3)
    inertia = np.diag([1.0, 2.0, 3.0])
    assert np.allclose(coriolis_wrench(robot.mass, c, inertia, [0.0, 0.0, 5.0]), 0.0)
    assert not np.allclose(coriolis_wrench(robot.mass, c, inertia, [1.0, 0.0, 5.0]), 0.0)


def test_planar_rows(planar4) -> None:
    w = required_wrench(planar4, np.eye(3), acceleration=[1.0, 2.0, 0.0],
                        angular_acceleration=[0.0, 0.0, 3.0])
    assert w.shape == (3,)
    assert np.allclose(w, [2.5 * 1.0, 2.5 * (2.0 + 9.8), 0.1 * 3.0])


def test_wrench_model_is_required_wrench_of_the_robot_and_mass() -> None:
    """WrenchModel.wrench (floats, the loop's path) equals the matrix form of Eqs. (11)-(16)
    H [a; alpha] + C xd - w_g, for the robot's mass and a payload mass."""
    from cdpr.dynamics import WrenchModel

    robot = _offset_robot()  # com off P and a full inertia: every term of Eq. (19) acts
    rng = np.random.default_rng(5)
    for mass in (None, 1.7 * robot.mass):
        model = WrenchModel(robot, mass)
        m = robot.mass if mass is None else mass
        for _ in range(20):
            R = matrix_from_rpy(rng.uniform(-0.5, 0.5, 3))
            a, w, al = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
            c = R @ robot.com
            inertia = R @ (robot.inertia * (m / robot.mass)) @ R.T
            ref = (spatial_inertia(m, c, inertia) @ np.concatenate([a, al])
                   + coriolis_wrench(m, c, inertia, w) - gravity_wrench(m, c, robot.gravity))
            got = model.wrench(tuple(map(tuple, R.tolist())), a.tolist(), w.tolist(),
                               al.tolist())
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9)
