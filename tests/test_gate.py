"""The compiled feasibility gate (cdpr.gate) against the reference IK, wrench and QP."""

from __future__ import annotations

import math

import numpy as np
import pytest
import qpsolvers
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cdpr.dynamics import coriolis_wrench, gravity_wrench, required_wrench, spatial_inertia
from cdpr.gate import (
    ALPHA,
    LENGTHS,
    OMEGA,
    ROT,
    WRENCH,
    Gate,
    gate,
    open_tick,
    problem,
    work_layout,
)
from cdpr.kinematics import (
    CableGeometry,
    inverse_kinematics_rotation,
    straight_cables,
    structure_matrix,
)
from cdpr.robot import load
from cdpr.rotation import angular_rates_from_rpy_rates, matrix_from_rpy
from cdpr.tension import TensionSolution
from cdpr.tension.solution import residual_tolerance

ROBOTS = {name: load(name) for name in ("vrms8", "hir8")}
TAU_MARGIN = 1.0  # the limiter's tension_margin

unit = st.floats(0.0, 1.0)
states = st.tuples(st.sampled_from(sorted(ROBOTS)), st.lists(unit, min_size=6, max_size=6),
                   st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6),
                   st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6))


def _gate_of(name: str) -> Gate:
    robot = ROBOTS[name]
    return Gate(robot, np.asarray(robot.tension_min) + TAU_MARGIN,
                np.asarray(robot.tension_max) - TAU_MARGIN)


GATES = {name: _gate_of(name) for name in ROBOTS}


def _state(name: str, u: list[float], rates: list[float], accels: list[float]) -> np.ndarray:
    ws = ROBOTS[name].workspace
    lo, hi = np.asarray(ws.lower, dtype=float), np.asarray(ws.upper, dtype=float)
    return np.array([*(lo + np.asarray(u) * (hi - lo)), *rates, *accels])


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(states)
def test_gate_problem_is_the_reference_ik_and_wrench(case) -> None:
    name, u, rates, accels = case
    robot, g = ROBOTS[name], GATES[name]
    X = _state(name, u, rates, accels)
    W = g.W.copy()
    assert problem(g.G, X, W) == 1
    m = robot.n_cables
    R = matrix_from_rpy(X[3:6])
    omega, alpha = angular_rates_from_rpy_rates(X[3:6], X[9:12], X[15:18])
    np.testing.assert_allclose(W[ROT:ROT + 9].reshape(3, 3), R, rtol=0, atol=1e-15)
    np.testing.assert_allclose(W[OMEGA:OMEGA + 3], omega, rtol=0, atol=1e-12)
    np.testing.assert_allclose(W[ALPHA:ALPHA + 3], alpha, rtol=0, atol=1e-12)
    ref = inverse_kinematics_rotation(robot, X[:3], R)
    block = W[LENGTHS:LENGTHS + 10 * m].reshape(10, m)
    np.testing.assert_allclose(block[0], ref.lengths, rtol=0, atol=1e-12)
    np.testing.assert_allclose(block[1:7], ref.structure_matrix, rtol=0, atol=1e-12)
    np.testing.assert_allclose(block[7:10].T, ref.arms, rtol=0, atol=1e-12)
    # the batch (numpy) IK of the same pose, an independent path
    lengths_b, unit_b = straight_cables(robot.anchors, X[:3] + ref.arms)
    np.testing.assert_allclose(block[0], lengths_b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(block[1:7], structure_matrix(unit_b, ref.arms), rtol=0,
                               atol=1e-12)
    w_ref = required_wrench(robot, R, X[12:15], omega, alpha)
    scale = max(1.0, float(np.abs(w_ref).max()))
    np.testing.assert_allclose(W[WRENCH:WRENCH + 6], w_ref, rtol=1e-12, atol=1e-12 * scale)
    # and the matrix form of seed 001 paper 3 Eqs. (11)-(16): H [a; alpha] + C xd - w_g
    c, inertia = R @ robot.com, R @ robot.inertia @ R.T
    w_matrix = (spatial_inertia(robot.mass, c, inertia) @ np.concatenate([X[12:15], alpha])
                + coriolis_wrench(robot.mass, c, inertia, omega)
                - gravity_wrench(robot.mass, c, robot.gravity))
    np.testing.assert_allclose(W[WRENCH:WRENCH + 6], w_matrix, rtol=1e-12, atol=1e-12 * scale)


def _daqp(A: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
          target: np.ndarray) -> np.ndarray | None:
    """The reference QP: min ||tau - target||^2 s.t. A tau = w, lo <= tau <= hi (DAQP)."""
    return qpsolvers.solve_qp(np.eye(A.shape[1]), -target, A=A, b=w, lb=lo, ub=hi,
                              solver="daqp")


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(states, st.booleans(), st.lists(unit, min_size=8, max_size=8))
def test_gate_tensions_are_the_qp_minimiser(case, with_previous, prev_u) -> None:
    """On states the QP solves, the gate is feasible with the QP's tensions (1e-6 N), with
    and without the continuity term towards previous tensions."""
    name, u, rates, accels = case
    robot, g = ROBOTS[name], GATES[name]
    X = _state(name, u, rates, accels)
    m = robot.n_cables
    tau_o, res_o, prev_o, flag_o, _, _ = work_layout(m)
    lo, hi = g._box.lo, g._box.hi
    W = g.W.copy()
    prev = lo + np.asarray(prev_u) * (hi - lo)
    W[prev_o:prev_o + m] = prev
    W[flag_o] = 1.0 if with_previous else 0.0
    status = gate(g.G, X, W)
    A = W[LENGTHS + m:LENGTHS + 7 * m].reshape(6, m).copy()
    w = W[WRENCH:WRENCH + 6].copy()
    target = 0.5 * (g._box.mid + prev) if with_previous else g._box.mid
    ref = _daqp(A, w, lo, hi, target)
    if ref is None or np.linalg.norm(A @ ref - w) > residual_tolerance(w):
        assert status != 1 or np.all(W[tau_o:tau_o + m] >= lo)  # boundary cases: no claim
        return
    assert status == 1
    tau = W[tau_o:tau_o + m]
    np.testing.assert_allclose(tau, ref, rtol=0, atol=1e-6)
    assert np.all(tau >= lo) and np.all(tau <= hi)
    assert W[res_o] == pytest.approx(np.linalg.norm(A @ tau - w), abs=1e-9)
    assert W[res_o] <= residual_tolerance(w)
    # the tensions became the previous ones of the next call
    np.testing.assert_array_equal(W[prev_o:prev_o + m], tau)
    assert W[flag_o] == 1.0


def test_most_random_states_of_the_safe_box_are_feasible() -> None:
    """The comparison above is not vacuous: the QP solves most gentle states of the box."""
    rng = np.random.default_rng(11)
    for name, g in GATES.items():
        feasible = 0
        for _ in range(100):
            X = _state(name, list(rng.uniform(0.0, 1.0, 6)), [0.0] * 6, [0.0] * 6)
            feasible += gate(g.G, X, g.W.copy()) == 1
        assert feasible >= 50, name


def test_gate_object_results_and_hostile_states() -> None:
    robot, g = ROBOTS["vrms8"], _gate_of("vrms8")
    X = np.zeros(18)
    X[:6] = robot.home_pose
    assert g.check(X)
    geo, sol = g.result()
    assert sol.feasible and sol.method == "qp" and sol.status == "feasible"
    assert sol == TensionSolution(sol.tensions, True, "feasible", sol.residual, "qp",
                                  sol.solve_time_s, None)  # built without __init__
    assert vars(geo) == vars(CableGeometry(**vars(geo)))
    assert not sol.tensions.flags.writeable and not geo.structure_matrix.flags.writeable
    ref = inverse_kinematics_rotation(robot, X[:3], matrix_from_rpy(X[3:6]))
    np.testing.assert_allclose(geo.structure_matrix, ref.structure_matrix, atol=1e-12)
    np.testing.assert_allclose(geo.unit_vectors, ref.unit_vectors, atol=1e-12)
    np.testing.assert_allclose(geo.lengths, ref.lengths, atol=1e-12)
    assert sol.residual <= residual_tolerance(required_wrench(robot, np.eye(3)))
    before = sol.tensions.copy()
    assert g.check(X)  # a second call returns fresh arrays
    np.testing.assert_array_equal(before, sol.tensions)
    assert g.result()[1].tensions is not sol.tensions
    for bad in (math.nan, math.inf, -math.inf):
        Y = X.copy()
        Y[14] = bad  # z acceleration
        assert not g.check(Y)
        assert g.result() is None
    assert g.kinematics_s > 0.0 and g.tensions_s > 0.0
    far = X.copy()
    far[:3] = (50.0, 50.0, -50.0)  # far outside the frame: the cables cross the cabin
    assert not g.check(far) and g.interfering and g.result() is None
    far = X.copy()
    far[14] = -200.0  # a 20 g fall: no admissible tensions (cables clear of the cabin)
    assert not g.check(far) and not g.interfering
    geo, sol = g.result()
    assert not sol.feasible and sol.method == "qp"  # the nearest admissible tensions
    assert np.all(sol.tensions >= g._box.lo) and np.all(sol.tensions <= g._box.hi)


def test_a_tick_keeps_the_tensions_within_the_rate_bound_and_the_band() -> None:
    """open_tick: every feasible check of a tick has tensions within rate dt of the
    previous tick's and brake_band inside the box; a state that needs a larger change is
    refused, and is feasible again once the gate widens to the box (Gate.widen)."""
    robot = ROBOTS["vrms8"]
    lo, hi = robot.planning_tension_min, robot.planning_tension_max
    rate, band, dt = 3000.0, 50.0, 1e-3
    g = Gate(robot, lo, hi, tension_rate=rate, brake_band=band)
    m = robot.n_cables
    prev_o = work_layout(m)[2]
    X = np.zeros(18)
    X[:6] = robot.home_pose
    open_tick(g.G, g.W, dt, band)  # no previous tensions: the banded box alone
    assert g.check(X)
    steps = []
    for k in range(1, 41):  # heave acceleration up 0.05 m/s^2 a tick: ~2 N per cable
        X[14] = 0.05 * k
        open_tick(g.G, g.W, dt, band)
        before = g.W[prev_o:prev_o + m].copy()
        assert g.check(X), k
        tau = g.W[prev_o:prev_o + m]
        steps.append(np.max(np.abs(tau - before)))
        assert np.all(tau >= lo + band - 1e-9) and np.all(tau <= hi - band + 1e-9)
    assert 1.0 < max(steps) <= rate * dt + 1e-9
    # +0.2 m/s^2 in one tick needs ~8 N a cable (pinv(A) of 22 N of heave): refused
    X[14] += 0.2
    before = g.W[prev_o:prev_o + m].copy()
    open_tick(g.G, g.W, dt, band)
    assert not g.check(X)
    assert g.widen() and g.check(X)  # the box alone: feasible, with the larger step
    assert not g.widen()  # already the box
    assert np.max(np.abs(g.W[prev_o:prev_o + m] - before)) > rate * dt
