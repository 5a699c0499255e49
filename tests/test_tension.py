"""Tests of cdpr.tension: tension distribution methods, fallback rule and feasibility test."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.optimize import linprog, lsq_linear

from cdpr.tension import (
    DEFAULT_METHOD,
    FEASIBILITY_RTOL,
    METHODS,
    TensionDistributor,
    TensionSolution,
    distribute,
    feasible_batch,
    is_feasible,
)
from cdpr.tension.closed_form import closed_form
from cdpr.tension.improved_closed_form import improved_closed_form
from cdpr.tension.lp import lp
from cdpr.tension.qp import qp

FloatArray = NDArray[np.float64]
G = 9.81
MASS = 80.0
W_HOVER = np.array([0.0, 0.0, MASS * G, 0.0, 0.0, 0.0])  # cables hold the weight up
LO, HI = 40.0, 800.0
BOUND_TOL = 1e-9

# --- test robots ---------------------------------------------------------------------------

# Spatial 8-cable robot: anchors at the corners of a 6 x 6 x 3 m box, attachments at the
# corners of a 0.5 m cube. Attaching every cable "same corner to same side" makes all
# cables radial about z at the centre (A loses rank: no torque about z), so the lower four
# cables are crossed in x (the usual IPAnema-style fix); the parallel layout is kept as
# a rank-deficient hostile case.
_SIGNS = np.array([(sx, sy) for _ in (0, 1) for sx in (-1, 1) for sy in (-1, 1)], float)
_Z_ANCHOR = np.repeat([0.0, 3.0], 4)
ANCHORS = np.column_stack((3.0 * _SIGNS, _Z_ANCHOR))
_Z_ATT = np.repeat([-0.25, 0.25], 4)
ATTACH_CROSSED = np.column_stack((0.25 * _SIGNS * np.array([[-1, 1]] * 4 + [[1, 1]] * 4),
                                  _Z_ATT))
ATTACH_PARALLEL = np.column_stack((0.25 * _SIGNS, _Z_ATT))


def rotation(rotvec: FloatArray) -> FloatArray:
    """Rodrigues rotation matrix of a rotation vector (3,) [rad]."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.eye(3)
    k = rotvec / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def spatial_matrix(p: FloatArray, rotvec: FloatArray,
                   attach: FloatArray = ATTACH_CROSSED) -> FloatArray:
    """Structure matrix (6, 8): column i = [u_i; (R b_i) x u_i], u_i platform -> anchor."""
    Rb = attach @ rotation(np.asarray(rotvec, float)).T
    u = ANCHORS - (np.asarray(p, float) + Rb)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.vstack((u.T, np.cross(Rb, u).T))


PL_ANCHORS = np.array([[-1.12, 1.05], [1.12, 1.05], [-1.12, -1.05], [1.12, -1.05]])
PL_ATTACH = np.array([[-0.155, 0.0], [0.155, 0.0], [-0.155, 0.0], [0.155, 0.0]])
PL_W = np.array([0.0, 2.5 * 9.8, 0.0])  # 2.5 kg, gravity -9.8 along y


def planar_matrix(p: FloatArray, phi: float) -> FloatArray:
    """Planar structure matrix (3, 4): column i = [u_x, u_y, (R b_i x u_i)_z]."""
    c, s = np.cos(phi), np.sin(phi)
    Rb = PL_ATTACH @ np.array([[c, -s], [s, c]]).T
    u = PL_ANCHORS - (np.asarray(p, float) + Rb)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.vstack((u.T, Rb[:, 0] * u[:, 1] - Rb[:, 1] * u[:, 0]))


def lp_feasible(A: FloatArray, w: FloatArray, lo: object, hi: object) -> bool:
    lo_a = np.broadcast_to(np.asarray(lo, float), (A.shape[1],))
    hi_a = np.broadcast_to(np.asarray(hi, float), (A.shape[1],))
    res = linprog(np.zeros(A.shape[1]), A_eq=A, b_eq=w, bounds=np.column_stack((lo_a, hi_a)),
                  method="highs")
    return bool(res.status == 0)


def check_solution(sol: TensionSolution, A: FloatArray, w: FloatArray, lo: object,
                   hi: object) -> None:
    """The invariants every result must satisfy."""
    m = A.shape[1]
    lo_a = np.broadcast_to(np.asarray(lo, float), (m,))
    hi_a = np.broadcast_to(np.asarray(hi, float), (m,))
    tau = sol.tensions
    assert tau.shape == (m,)
    assert np.all(np.isfinite(tau))
    assert np.all(tau >= lo_a - BOUND_TOL) and np.all(tau <= hi_a + BOUND_TOL)
    assert np.all(tau >= lo_a) and np.all(tau <= hi_a)  # exactly, in fact
    res = float(np.linalg.norm(A @ tau - w))
    assert sol.residual == pytest.approx(res, rel=1e-9, abs=1e-9)
    assert sol.status == ("feasible" if sol.feasible else "infeasible")
    assert sol.method in METHODS
    assert sol.solve_time_s >= 0.0
    if sol.feasible:
        assert sol.residual <= FEASIBILITY_RTOL * max(1.0, float(np.linalg.norm(w)))


RNG = np.random.default_rng(20240601)
POSES = [(np.array([0.0, 0.0, 1.5]), RNG.normal(size=3) * 0.02) for _ in range(20)]


# --- basics ----------------------------------------------------------------------------------

def test_api_constants() -> None:
    assert METHODS == ("closed-form", "improved-closed-form", "qp", "lp")
    assert DEFAULT_METHOD == "qp"


def test_unknown_method_lists_methods() -> None:
    A = spatial_matrix(POSES[0][0], POSES[0][1])
    with pytest.raises(ValueError, match="closed-form, improved-closed-form, qp, lp"):
        distribute(A, W_HOVER, LO, HI, method="simplex")
    with pytest.raises(ValueError, match="qp"):
        TensionDistributor(LO, HI, method="nope")


def test_bad_inputs_raise_value_error() -> None:
    A = spatial_matrix(POSES[0][0], POSES[0][1])
    with pytest.raises(ValueError, match="tau_min must be <= tau_max"):
        distribute(A, W_HOVER, 900.0, 800.0)
    with pytest.raises(ValueError, match=r"\(n, m\)"):
        distribute(A, W_HOVER[:3], LO, HI)
    with pytest.raises(ValueError):
        distribute(A, W_HOVER, np.full(7, LO), HI)
    bad = A.copy()
    bad[0, 0] = np.nan
    for method in METHODS:
        with pytest.raises(ValueError, match="finite"):
            distribute(bad, W_HOVER, LO, HI, method=method)
    with pytest.raises(ValueError, match="continuity"):
        qp(A, W_HOVER, LO, HI, previous=np.full(8, 400.0), continuity=-1.0)
    with pytest.raises(ValueError, match="previous"):
        qp(A, W_HOVER, LO, HI, previous=np.full(7, 400.0))


def test_solution_is_frozen_and_read_only() -> None:
    A = spatial_matrix(*POSES[0])
    sol = distribute(A, W_HOVER, LO, HI)
    assert isinstance(sol, TensionSolution)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.feasible = False  # type: ignore[misc]
    with pytest.raises(ValueError):
        sol.tensions[0] = 0.0


# --- every method on the test robots --------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_spatial_hover_all_methods_feasible(method: str) -> None:
    for p, rv in POSES:
        A = spatial_matrix(p, rv)
        sol = distribute(A, W_HOVER, LO, HI, method=method)
        check_solution(sol, A, W_HOVER, LO, HI)
        assert sol.feasible, (method, sol)
        assert sol.method == method
        assert sol.residual <= 1e-6 * np.linalg.norm(W_HOVER)
        # the upper four cables carry the weight
        assert sol.tensions[4:].sum() > sol.tensions[:4].sum()


@pytest.mark.parametrize("method", METHODS)
def test_planar_all_methods(method: str) -> None:
    A = planar_matrix(np.array([0.0, 0.0]), 0.05)
    sol = distribute(A, PL_W, 1.0, 50.0, method=method)
    check_solution(sol, A, PL_W, 1.0, 50.0)
    assert sol.feasible
    assert sol.residual <= 1e-6 * np.linalg.norm(PL_W)
    # near the top corner with tight bounds no distribution exists
    A = planar_matrix(np.array([0.9, 0.9]), 0.0)
    sol = distribute(A, PL_W, 10.0, 30.0, method=method)
    check_solution(sol, A, PL_W, 10.0, 30.0)
    assert not sol.feasible and sol.residual > 0.1


# --- closed form -----------------------------------------------------------------------------

def test_closed_form_hand_case() -> None:
    # one "wrench" row, two cables: tau = mid + A^T (A A^T)^-1 (w - A mid)
    A = np.array([[1.0, 1.0]])
    sol = closed_form(A, np.array([14.0]), 0.0, 10.0)
    np.testing.assert_allclose(sol.tensions, [7.0, 7.0], atol=1e-12)
    assert sol.feasible
    A = np.array([[1.0, 3.0]])  # A A^T = 10, tau = 5 + [1, 3] * (12 - 20) / 10
    sol = closed_form(A, np.array([12.0]), 0.0, 10.0)
    np.testing.assert_allclose(sol.tensions, [4.2, 2.6], atol=1e-12)


def test_closed_form_matches_pseudo_inverse_formula() -> None:
    lo = np.linspace(30.0, 60.0, 8)
    hi = np.linspace(700.0, 900.0, 8)
    for p, rv in POSES:
        A = spatial_matrix(p, rv)
        mid = 0.5 * (lo + hi)
        expected = mid + A.T @ np.linalg.inv(A @ A.T) @ (W_HOVER - A @ mid)  # Eqs. (22), (24)
        np.testing.assert_allclose(expected, mid + np.linalg.pinv(A) @ (W_HOVER - A @ mid),
                                   atol=1e-8)
        sol = closed_form(A, W_HOVER, lo, hi)
        assert sol.feasible
        np.testing.assert_allclose(sol.tensions, expected, rtol=1e-10, atol=1e-9)


def _find_cf_fails_but_feasible() -> tuple[FloatArray, FloatArray]:
    rng = np.random.default_rng(7)
    for _ in range(2000):
        p = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0.8, 2.2)])
        A = spatial_matrix(p, rng.normal(size=3) * 0.1)
        if (closed_form(A, W_HOVER, LO, HI).raw is not None and lp_feasible(A, W_HOVER, LO, HI)
                and improved_closed_form(A, W_HOVER, LO, HI).raw is None):
            return A, p
    raise AssertionError("no pose where only the improved closed form succeeds")


def test_improved_closed_form_succeeds_where_closed_form_leaves_bounds() -> None:
    A, _ = _find_cf_fails_but_feasible()
    cf = closed_form(A, W_HOVER, LO, HI)
    check_solution(cf, A, W_HOVER, LO, HI)
    # the formula left the bounds; the returned tensions are the nearest admissible ones,
    # which exert the wrench exactly here, so the answer itself is feasible
    assert cf.status == "feasible"
    assert cf.raw is not None
    assert cf.raw.min() < LO - 1e-6 or cf.raw.max() > HI + 1e-6
    # the raw answer is the unclamped formula, and it does satisfy the wrench
    np.testing.assert_allclose(A @ cf.raw, W_HOVER, atol=1e-8)
    icf = improved_closed_form(A, W_HOVER, LO, HI)
    check_solution(icf, A, W_HOVER, LO, HI)
    assert icf.feasible and icf.raw is None  # solved by the method itself, no fallback
    assert icf.residual <= 1e-6 * np.linalg.norm(W_HOVER)
    # at least one cable got fixed at a bound
    assert np.any(np.isclose(icf.tensions, LO) | np.isclose(icf.tensions, HI))


def test_improved_closed_form_equals_closed_form_when_inside() -> None:
    for p, rv in POSES:
        A = spatial_matrix(p, rv)
        np.testing.assert_allclose(improved_closed_form(A, W_HOVER, LO, HI).tensions,
                                   closed_form(A, W_HOVER, LO, HI).tensions, atol=1e-9)


def test_closed_form_rank_deficient_falls_back() -> None:
    A = spatial_matrix(np.array([0.0, 0.0, 1.5]), np.zeros(3), ATTACH_PARALLEL)
    assert np.linalg.matrix_rank(A) == 5
    for fn in (closed_form, improved_closed_form):
        sol = fn(A, W_HOVER, LO, HI)
        check_solution(sol, A, W_HOVER, LO, HI)
        # A A^T is singular so the formula cannot run, but the nearest admissible
        # tensions (the fallback) hold the weight exactly: the answer is feasible
        assert sol.feasible
        assert sol.residual < 1e-6


# --- qp / lp ---------------------------------------------------------------------------------

def _mid_distance(tau: FloatArray, lo: float = LO, hi: float = HI) -> float:
    return float(np.linalg.norm(tau - 0.5 * (lo + hi)))


def test_qp_closest_to_mid_and_lp_least_total() -> None:
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(60):
        p = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(1.0, 2.0)])
        A = spatial_matrix(p, rng.normal(size=3) * 0.05)
        w = W_HOVER + np.concatenate((rng.normal(size=3) * 10.0, rng.normal(size=3) * 1.0))
        sols = {m: distribute(A, w, LO, HI, method=m) for m in METHODS}
        for s in sols.values():
            check_solution(s, A, w, LO, HI)
        if not sols["lp"].feasible:
            assert not sols["qp"].feasible
            continue
        checked += 1
        assert sols["qp"].feasible
        d_qp = _mid_distance(sols["qp"].tensions)
        t_lp = sols["lp"].tensions.sum()
        for s in sols.values():
            if s.feasible:
                assert d_qp <= _mid_distance(s.tensions) + 1e-6
                assert t_lp <= s.tensions.sum() + 1e-6
        assert d_qp <= _mid_distance(sols["lp"].tensions) + 1e-6
    assert checked >= 20


def test_qp_continuity_smooth_path() -> None:
    # 2 m circle at z = 1.0 m in 400 steps (1.6 cm per step), slowly varying orientation
    steps = 400
    s = np.linspace(0.0, 2 * np.pi, steps)
    dist = TensionDistributor(LO, HI, method="qp", continuity=1.0)
    taus, taus_lp = [], []
    for k in range(steps):
        p = np.array([np.cos(s[k]), np.sin(s[k]), 1.0])
        rv = 0.05 * np.array([np.sin(2 * s[k]), np.cos(s[k]), 0.0])
        A = spatial_matrix(p, rv)
        w = W_HOVER + np.array([20.0 * np.cos(3 * s[k]), 0.0, 0.0, 0.0, 0.0, 2.0])
        sol = dist.solve(A, w)
        check_solution(sol, A, w, LO, HI)
        assert sol.feasible
        np.testing.assert_array_equal(dist.previous, sol.tensions)
        taus.append(sol.tensions)
        taus_lp.append(lp(A, w, LO, HI).tensions)
    jump = np.abs(np.diff(np.array(taus), axis=0)).max()
    jump_lp = np.abs(np.diff(np.array(taus_lp), axis=0)).max()
    assert jump < 15.0  # N per 1.6 cm step (measured 12.8 N; tensions span ~40-800 N)
    assert jump_lp > 10 * jump  # the LP optimum hops between vertices (measured ~255 N)
    dist.reset()
    assert dist.previous is None


def test_qp_continuity_pulls_towards_previous() -> None:
    A = spatial_matrix(*POSES[1])
    free = qp(A, W_HOVER, LO, HI)
    # a previous solution elsewhere in the admissible set (the LP vertex)
    prev = lp(A, W_HOVER, LO, HI).tensions
    pulled = qp(A, W_HOVER, LO, HI, previous=prev, continuity=1.0)
    check_solution(pulled, A, W_HOVER, LO, HI)
    assert pulled.feasible
    assert np.linalg.norm(pulled.tensions - prev) < np.linalg.norm(free.tensions - prev)
    # c = 0 ignores previous
    np.testing.assert_allclose(qp(A, W_HOVER, LO, HI, previous=prev, continuity=0.0).tensions,
                               free.tensions, atol=1e-6)


def test_distributor_keeps_only_feasible_previous() -> None:
    A = spatial_matrix(*POSES[0])
    dist = TensionDistributor(LO, HI)
    ok = dist.solve(A, W_HOVER)
    assert ok.feasible
    bad = dist.solve(A, 50 * W_HOVER)
    assert not bad.feasible
    np.testing.assert_array_equal(dist.previous, ok.tensions)
    for method in METHODS:
        sol = TensionDistributor(np.full(8, LO), np.full(8, HI), method=method).solve(A, W_HOVER)
        assert sol.feasible and sol.method == method


def test_distributor_adapts_to_cable_count() -> None:
    dist = TensionDistributor(1.0, 50.0)
    A = planar_matrix(np.zeros(2), 0.0)
    assert dist.solve(A, PL_W).feasible
    assert dist.solve(spatial_matrix(*POSES[0]), W_HOVER * 0.02).tensions.shape == (8,)


# --- infeasible problems ---------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_infeasible_returns_nearest_admissible(method: str) -> None:
    A = spatial_matrix(*POSES[2])
    w = 5.0 * W_HOVER  # 400 kg on 800 N cables: far too heavy
    assert not lp_feasible(A, w, LO, HI)
    sol = distribute(A, w, LO, HI, method=method)
    check_solution(sol, A, w, LO, HI)
    assert sol.status == "infeasible" and not sol.feasible
    ref = lsq_linear(A, w, bounds=(np.full(8, LO), np.full(8, HI)))
    ref_res = float(np.linalg.norm(A @ ref.x - w))
    assert sol.residual > 1.0
    assert sol.residual == pytest.approx(ref_res, rel=1e-6)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("scale", [1e160, 1e300])
def test_huge_wrench_is_infeasible_not_overflowed(scale: float) -> None:
    # ||w||^2 overflows to inf at these scales; the tolerance must not (it made every
    # nearest-admissible answer "feasible")
    A = spatial_matrix(*POSES[2])
    w = scale * W_HOVER / np.linalg.norm(W_HOVER)
    sol = distribute(A, w, LO, HI, method="qp")
    assert not sol.feasible and sol.status == "infeasible"
    assert np.all(sol.tensions >= LO) and np.all(sol.tensions <= HI)


def test_zero_width_bounds() -> None:
    A = spatial_matrix(*POSES[0])
    lo = np.full(8, LO)
    hi = np.full(8, HI)
    lo[0] = hi[0] = 120.0  # one cable held at a fixed tension
    for method in METHODS:
        sol = distribute(A, 4 * W_HOVER, lo, hi, method=method)
        check_solution(sol, A, 4 * W_HOVER, lo, hi)
        assert sol.tensions[0] == 120.0


# --- property tests --------------------------------------------------------------------------

@st.composite
def problems(draw: st.DrawFn) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["spatial", "planar", "random"]))
    if kind == "spatial":
        p = np.array([rng.uniform(-2.8, 2.8), rng.uniform(-2.8, 2.8), rng.uniform(0.3, 2.7)])
        A = spatial_matrix(p, rng.normal(size=3) * draw(st.sampled_from([0.0, 0.1, 1.0])))
        w = W_HOVER.copy()
    elif kind == "planar":
        A = planar_matrix(rng.uniform(-0.9, 0.9, size=2), rng.uniform(-0.5, 0.5))
        w = PL_W.copy()
    else:
        n = draw(st.sampled_from([3, 6]))
        m = n + draw(st.integers(1, 4))
        A = rng.normal(size=(n, m))
        w = rng.normal(size=n) * 100.0
    n, m = A.shape
    if draw(st.booleans()):  # hostile: zero columns
        A[:, rng.choice(m, size=draw(st.integers(1, m)), replace=False)] = 0.0
    scale = draw(st.sampled_from([0.0, 1e-3, 1.0, 10.0, 1e6, 1e12]))
    w = w * scale + rng.normal(size=n) * draw(st.sampled_from([0.0, 1.0, 100.0]))
    lo = rng.uniform(0.0, 100.0, size=m)
    hi = lo + rng.uniform(0.0, 1000.0, size=m) * draw(st.sampled_from([0.0, 1e-3, 1.0]))
    return A, w, lo, hi


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_property_never_raises_never_out_of_bounds(
    prob: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
) -> None:
    A, w, lo, hi = prob
    feasible = {}
    for method in METHODS:
        sol = distribute(A, w, lo, hi, method=method)
        check_solution(sol, A, w, lo, hi)
        feasible[method] = sol.feasible
    # the optimisation methods never miss a feasible problem the closed forms solved
    if feasible["closed-form"] or feasible["improved-closed-form"]:
        assert feasible["qp"] or feasible["lp"]


@settings(max_examples=60, deadline=None)
@given(problems(), st.integers(0, 2**32 - 1))
def test_property_qp_with_previous(prob: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
                                   seed: int) -> None:
    A, w, lo, hi = prob
    prev = np.random.default_rng(seed).uniform(lo, np.maximum(hi, lo))
    sol = qp(A, w, lo, hi, previous=prev, continuity=2.0)
    check_solution(sol, A, w, lo, hi)


# --- feasibility test ------------------------------------------------------------------------

def _max_step(A: FloatArray, w0: FloatArray, d: FloatArray, lo: FloatArray,
              hi: FloatArray) -> float | None:
    """Largest s >= 0 with A tau = w0 + s d feasible (LP in (tau, s)), or None."""
    m = A.shape[1]
    c = np.zeros(m + 1)
    c[-1] = -1.0
    res = linprog(c, A_eq=np.hstack((A, -d[:, None])), b_eq=w0,
                  bounds=[*zip(lo, hi, strict=True), (0.0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else None


def _feasibility_problems(n: int, m: int, count: int, seed: int) -> tuple[FloatArray, ...]:
    """Random problems; 3 in 4 within 1e-4 (relative) of the feasible-wrench boundary."""
    rng = np.random.default_rng(seed)
    As, ws, los, his = [], [], [], []
    while len(As) < count:
        k = len(As)
        if n == 6 and m == 8 and k % 2 == 0:
            p = np.array([rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5), rng.uniform(0.3, 2.7)])
            A = spatial_matrix(p, rng.normal(size=3) * 0.2)
        elif n == 3 and m == 4 and k % 2 == 0:
            A = planar_matrix(rng.uniform(-0.9, 0.9, size=2), rng.uniform(-0.3, 0.3))
        else:
            A = rng.normal(size=(n, m))
        lo = rng.uniform(10.0, 50.0, size=m)
        hi = lo + rng.uniform(100.0, 800.0, size=m)
        mode = k % 4
        if mode == 0:  # wrench of tensions partly outside the box
            w = A @ rng.uniform(lo - 300.0, hi + 300.0)
        else:  # from an admissible wrench w0 towards d, just inside / outside the boundary
            w0 = A @ rng.uniform(lo, hi)
            d = rng.normal(size=n)
            smax = _max_step(A, w0, d, lo, hi)
            if smax is None or smax <= 1e-6:
                continue
            w = w0 + d * smax * (1.0 + (1e-4 if mode == 1 else -1e-4))
        As.append(A)
        ws.append(w)
        los.append(lo)
        his.append(hi)
    return np.array(As), np.array(ws), np.array(los), np.array(his)


@pytest.mark.parametrize(("n", "m", "count"), [(6, 8, 500), (3, 4, 200), (6, 7, 150),
                                               (3, 5, 150), (6, 9, 30)])
def test_feasible_batch_agrees_with_linprog(n: int, m: int, count: int) -> None:
    A, w, lo, hi = _feasibility_problems(n, m, count, seed=n * 100 + m)
    got = feasible_batch(A, w, lo, hi)
    ref = np.array([lp_feasible(A[k], w[k], lo[k], hi[k]) for k in range(count)])
    assert got.dtype == bool and got.shape == (count,)
    np.testing.assert_array_equal(got, ref)
    assert 0.2 < ref.mean() < 0.8  # both outcomes well represented
    for k in range(0, count, 37):
        assert is_feasible(A[k], w[k], lo[k], hi[k]) == ref[k]


def test_feasible_batch_rank_deficient_and_scalar_bounds() -> None:
    A_def = spatial_matrix(np.array([0.0, 0.0, 1.5]), np.zeros(3), ATTACH_PARALLEL)  # rank 5
    A_ok = spatial_matrix(*POSES[0])
    A = np.stack((A_def, A_def, A_ok, A_ok, np.zeros((6, 8))))
    tilt = W_HOVER + np.array([0, 0, 0, 0, 0, 5.0])  # torque about z: impossible for A_def
    w = np.stack((W_HOVER, tilt, W_HOVER, 5 * W_HOVER, np.zeros(6)))
    got = feasible_batch(A, w, LO, HI)
    assert got.tolist() == [True, False, True, False, True]  # A = 0, w = 0: any tau
    assert got.tolist() == [lp_feasible(A[k], w[k], LO, HI) for k in range(5)]
    assert is_feasible(A_ok, W_HOVER, np.full(8, LO), np.full(8, HI))


def test_feasible_batch_consistent_with_methods() -> None:
    A, w, lo, hi = _feasibility_problems(6, 8, 80, seed=11)
    got = feasible_batch(A, w, lo, hi)
    for k in range(80):
        assert qp(A[k], w[k], lo[k], hi[k]).feasible == got[k]


# --- the loop's preallocated QP path -------------------------------------------------------


def test_solve_prepared_equals_solve_along_a_path_and_when_infeasible() -> None:
    """TensionDistributor.solve_prepared (QpWorkspace: buffers reused, linear term in two
    calls) gives the tensions and status of solve() within 1e-9 N, continuity included."""
    lo, hi = np.full(8, LO), np.full(8, HI)  # per-cable bounds: the workspace path
    ref, fast = TensionDistributor(lo, hi), TensionDistributor(lo, hi)
    rng = np.random.default_rng(11)
    for k in range(60):
        A = spatial_matrix(*POSES[k % len(POSES)])
        w = W_HOVER * (1.0 + 0.2 * rng.normal()) if k % 13 else 50 * W_HOVER  # some infeasible
        a, b = ref.solve(A, w), fast.solve_prepared(np.ascontiguousarray(A), tuple(w.tolist()))
        assert a.feasible == b.feasible and a.status == b.status
        np.testing.assert_allclose(b.tensions, a.tensions, rtol=0, atol=1e-9)
        assert abs(a.residual - b.residual) <= 1e-9 * max(1.0, float(np.linalg.norm(w)))
        assert np.all(b.tensions >= LO) and np.all(b.tensions <= HI)
        assert not b.tensions.flags.writeable
    assert fast._workspace is not None  # the preallocated path was the one exercised


# --- the compiled n + 2 path (cdpr.tension.polygon) ---------------------------------------

def test_n_plus_2_qp_is_the_kernel_and_agrees_with_daqp() -> None:
    """qp_prepared and QpWorkspace.solve solve 6 x 8 problems with the compiled projection:
    the DAQP minimiser within 1e-6 N, continuity included; method stays "qp"."""
    from cdpr.tension.qp import QpWorkspace, _solve_daqp, solve_kernel
    from cdpr.tension.solution import make_box

    box = make_box(LO, HI, 8)
    ws = QpWorkspace(box, 6)
    rng = np.random.default_rng(4)
    prev = None
    for k in range(40):
        A = spatial_matrix(*POSES[k % len(POSES)])
        w = W_HOVER + rng.normal(size=6) * 150.0
        target = box.mid if prev is None else (box.mid + 1.0 * prev) / 2.0
        x = _solve_daqp(A, w, box.lo, box.hi, target)
        sol = ws.solve(np.ascontiguousarray(A), w, prev, 1.0)
        assert sol.method == "qp" and sol.feasible == (x is not None)
        if x is not None:
            np.testing.assert_allclose(sol.tensions, np.clip(x, LO, HI), rtol=0, atol=1e-6)
            ref = qp(A, w, LO, HI, previous=prev)
            np.testing.assert_allclose(ref.tensions, sol.tensions, rtol=0, atol=1e-9)
            prev = sol.tensions
        check_solution(sol, A, w, LO, HI)
    assert len(solve_kernel.signatures) <= 2  # warm_up's types: no compile on a live tick


def test_n_plus_2_refused_problems_go_to_daqp() -> None:
    """The kernel refuses rank-deficient A (status -1): DAQP and the fallback answer, as
    before; 4 x 8 problems (m != n + 2) are DAQP's."""
    from cdpr.tension.qp import QpWorkspace
    from cdpr.tension.solution import make_box

    A = spatial_matrix(np.array([0.0, 0.0, 1.5]), np.zeros(3), ATTACH_PARALLEL)
    assert np.linalg.matrix_rank(A) < 6
    sol = qp(A, W_HOVER, LO, HI)
    check_solution(sol, A, W_HOVER, LO, HI)
    ws = QpWorkspace(make_box(LO, HI, 8), 6)
    fast = ws.solve(np.ascontiguousarray(A), W_HOVER)
    assert fast.feasible == sol.feasible
    np.testing.assert_allclose(fast.tensions, sol.tensions, atol=1e-6)
    A4 = spatial_matrix(*POSES[0])[:4].copy()
    w4 = W_HOVER[:4]
    sol4 = qp(A4, w4, LO, HI)
    check_solution(sol4, A4, w4, LO, HI)
    assert sol4.feasible
