"""Tests of cdpr.tension.polygon: the exact n + 2 QP kernel against DAQP and hostile input.

Margin band: ``margin`` = the largest ``t`` such that some ``tau`` with ``A tau = w`` has
``lo + t <= tau <= hi - t`` (an LP). When ``|margin| <= BAND`` (1e-6 of the tension scale)
the admissible set is empty or of zero width up to round-off, and the kernel and DAQP
may answer either way; outside the band their feasibility must agree, and the tensions
within 1e-6 N.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.optimize import linprog

from cdpr.dynamics import required_wrench
from cdpr.kinematics import inverse_kinematics_rotation
from cdpr.robot import Robot, load
from cdpr.rotation import matrix_from_rpy
from cdpr.tension.polygon import project_tensions
from cdpr.tension.qp import _solve_daqp
from cdpr.tension.solution import FEASIBILITY_RTOL

FloatArray = NDArray[np.float64]
ROBOTS = {name: load(name) for name in ("vrms8", "hir8")}
AGREE_N = 1e-6


def band(lo: FloatArray, hi: FloatArray) -> float:
    return 1e-6 * max(1.0, float(np.abs(lo).max()), float(np.abs(hi).max()))


def margin(A: FloatArray, w: FloatArray, lo: FloatArray, hi: FloatArray) -> float:
    """max t s.t. A tau = w, lo + t <= tau <= hi - t (HiGHS)."""
    n, m = A.shape
    c = np.zeros(m + 1)
    c[-1] = -1.0
    eye = np.eye(m)
    ones = np.ones((m, 1))
    A_ub = np.block([[-eye, ones], [eye, ones]])
    b_ub = np.concatenate((-lo, hi))
    A_eq = np.hstack((A, np.zeros((n, 1))))
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=w,
                  bounds=[(None, None)] * m + [(None, float(hi.max() - lo.min()))],
                  method="highs")
    assert res.status == 0
    return float(res.x[-1])


def problem(robot: Robot, frac: FloatArray, acc: FloatArray, alpha: FloatArray,
            omega: FloatArray) -> tuple[FloatArray, FloatArray]:
    ws = robot.workspace
    pose = ws.lower + frac * (ws.upper - ws.lower)
    R = matrix_from_rpy(pose[3:])
    geo = inverse_kinematics_rotation(robot, pose[:3], R)
    A = np.ascontiguousarray(geo.structure_matrix)
    w = required_wrench(robot, R, acc, omega, alpha)
    return A, w


def check_against_daqp(A: FloatArray, w: FloatArray, lo: FloatArray, hi: FloatArray,
                       target: FloatArray) -> int:
    out = np.full(A.shape[1], np.nan)
    status = project_tensions(A, w, lo, hi, target, out)
    x = _solve_daqp(A, w, lo, hi, target)
    assert status in (0, 1)
    if status == 1:
        assert np.all(out >= lo) and np.all(out <= hi)
        res = float(np.linalg.norm(A @ out - w))
        assert res <= FEASIBILITY_RTOL * max(1.0, float(np.linalg.norm(w)))
    if (status == 1) != (x is not None):
        assert abs(margin(A, w, lo, hi)) <= band(lo, hi)
    elif status == 1:
        assert x is not None
        np.testing.assert_allclose(out, np.clip(x, lo, hi), rtol=0.0, atol=AGREE_N)
    return status


vec3 = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)
fracs = st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6).map(np.array)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(ROBOTS)), frac=fracs, acc=vec3, alpha=vec3, omega=vec3,
       acc_scale=st.sampled_from([0.0, 3.0, 10.0, 40.0]),
       pull=st.floats(0.0, 1.0), towards=st.lists(st.floats(0.0, 1.0), min_size=8,
                                                  max_size=8).map(np.array))
def test_kernel_agrees_with_daqp(name: str, frac: FloatArray, acc: FloatArray,
                                 alpha: FloatArray, omega: FloatArray, acc_scale: float,
                                 pull: float, towards: FloatArray) -> None:
    """Random poses of the real robots, dynamics wrenches from gentle to far beyond the
    limits, targets from mid-range to anywhere in the box (continuity blends)."""
    robot = ROBOTS[name]
    A, w = problem(robot, frac, acc * acc_scale, alpha * acc_scale, omega * 2.0)
    lo, hi = robot.tension_min.astype(float), robot.tension_max.astype(float)
    mid = 0.5 * (lo + hi)
    target = (1.0 - pull) * mid + pull * (lo + towards * (hi - lo))
    check_against_daqp(A, w, lo, hi, target)


def test_kernel_feasible_and_infeasible_cases_both_occur() -> None:
    rng = np.random.default_rng(7)
    robot = ROBOTS["vrms8"]
    lo, hi = robot.tension_min.astype(float), robot.tension_max.astype(float)
    seen = set()
    for scale in (0.0, 5.0, 60.0):
        for _ in range(40):
            A, w = problem(robot, rng.uniform(size=6), rng.normal(size=3) * scale,
                           rng.normal(size=3) * scale, rng.normal(size=3))
            seen.add(check_against_daqp(A, w, lo, hi, 0.5 * (lo + hi)))
    assert seen == {0, 1}


def _hover_problem() -> tuple[np.ndarray, ...]:
    """vrms8 hovering at a fixed pose: A, w, the bounds and their mid-range."""
    robot = ROBOTS["vrms8"]
    A, w = problem(robot, np.full(6, 0.5), np.zeros(3), np.zeros(3), np.zeros(3))
    lo, hi = robot.tension_min.astype(float), robot.tension_max.astype(float)
    return A, w, lo, hi, 0.5 * (lo + hi)


def test_kernel_at_hover_is_the_projection_of_mid() -> None:
    """Inside case: lambda = 0, tau = mid + A^T (A A^T)^-1 (w - A mid)."""
    A, w, lo, hi, mid = _hover_problem()
    out = np.empty(8)
    assert project_tensions(A, w, lo, hi, mid, out) == 1
    expect = mid + A.T @ np.linalg.solve(A @ A.T, w - A @ mid)
    np.testing.assert_allclose(out, expect, atol=1e-9)


def test_zero_width_bounds_and_fixed_tension() -> None:
    robot = ROBOTS["hir8"]
    A, w = problem(robot, np.full(6, 0.5), np.zeros(3), np.zeros(3), np.zeros(3))
    lo, hi = robot.tension_min.astype(float), robot.tension_max.astype(float)
    mid = 0.5 * (lo + hi)
    free = mid + A.T @ np.linalg.solve(A @ A.T, w - A @ mid)
    lo2, hi2 = lo.copy(), hi.copy()
    lo2[3] = hi2[3] = free[3] + 5.0  # one cable pinned near where it would be
    check_against_daqp(A, w, lo2, hi2, mid)
    # A cable whose tension the wrench fixes (N_i = 0): row 0 sees only cable 0
    rng = np.random.default_rng(3)
    B = rng.normal(size=(6, 8))
    B[0] = 0.0
    B[0, 0] = 1.0
    B[1:, 0] = 0.0
    lo3, hi3 = np.full(8, 10.0), np.full(8, 500.0)
    for fixed in (200.0, 5.0, 600.0):
        tau = rng.uniform(100.0, 300.0, size=8)
        tau[0] = fixed
        wb = B @ tau
        out = np.empty(8)
        status = project_tensions(B, wb, lo3, hi3, np.full(8, 255.0), out)
        assert status == (1 if 10.0 <= fixed <= 500.0 else 0)
        if status:
            assert out[0] == pytest.approx(fixed, abs=1e-9)
        check_against_daqp(B, wb, lo3, hi3, np.full(8, 255.0))


def test_hostile_input_gives_minus_one() -> None:
    A, w, lo, hi, mid = _hover_problem()
    out = np.empty(8)
    for bad in (math.nan, math.inf, -math.inf):
        for which in range(5):
            args = [A.copy(), w.copy(), lo.copy(), hi.copy(), mid.copy()]
            args[which].flat[which] = bad
            assert project_tensions(*args, out) == -1
    rank5 = A.copy()
    rank5[5] = rank5[4]
    zero = np.zeros_like(A)
    rank_one = np.ones_like(A)
    for M in (rank5, zero, rank_one):
        assert project_tensions(M, w, lo, hi, mid, out) == -1
    # parallel attachments: all cables radial about z, no torque about z
    parallel = A.copy()
    parallel[5] = 0.0
    assert project_tensions(parallel, w, lo, hi, mid, out) == -1
    # shapes other than n x (n + 2)
    assert project_tensions(A[:, :7].copy(), w, lo[:7], hi[:7], mid[:7], out[:7]) == -1
    assert project_tensions(A[:5].copy(), w[:5], lo, hi, mid, out) == -1
    assert project_tensions(A, w[:5], lo, hi, mid, out) == -1


def test_kernel_runs_as_python_too(monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernel's Python form (``NUMBA_DISABLE_JIT=1``) gives the compiled answer."""
    from cdpr.tension import polygon

    robot = ROBOTS["hir8"]
    A, w = problem(robot, np.full(6, 0.3), np.array([3.0, -2.0, 1.0]), np.ones(3),
                   np.zeros(3))
    lo, hi = robot.tension_min.astype(float), robot.tension_max.astype(float)
    target = lo.copy()  # far from the answer: the polygon path
    out_jit, out_py = np.empty(8), np.empty(8)
    status = project_tensions(A, w, lo, hi, target, out_jit)
    monkeypatch.setattr(polygon, "_clip", polygon._clip.py_func)
    monkeypatch.setattr(polygon, "_nearest_point", polygon._nearest_point.py_func)
    monkeypatch.setattr(polygon, "project", polygon.project.py_func)
    assert polygon.project_tensions.py_func(A, w, lo, hi, target, out_py) == status == 1
    np.testing.assert_allclose(out_py, out_jit, atol=1e-9)


def test_at_the_feasibility_boundary() -> None:
    """Wrenches bisected onto the edge of the wrench-feasible set: inside the margin band
    either answer is allowed, just outside it the kernel must agree with DAQP."""
    rng = np.random.default_rng(5)
    for robot in ROBOTS.values():
        lo, hi = robot.tension_min.astype(float), robot.tension_max.astype(float)
        mid = 0.5 * (lo + hi)
        for _ in range(4):
            A, w0 = problem(robot, rng.uniform(size=6), np.zeros(3), np.zeros(3), np.zeros(3))
            dw = rng.normal(size=6) * 200.0
            a, b = 0.0, 1.0
            while margin(A, w0 + b * dw, lo, hi) > 0.0:
                b *= 2.0
            for _ in range(60):
                c = 0.5 * (a + b)
                a, b = (c, b) if margin(A, w0 + c * dw, lo, hi) > 0.0 else (a, c)
            for s in (a, b, a * (1 - 1e-3), b * (1 + 1e-3)):
                check_against_daqp(A, w0 + s * dw, lo, hi, mid)
