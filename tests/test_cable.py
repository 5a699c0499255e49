"""Tests of cdpr.cable: elasticity (paper 3 Eqs. (26)-(31)), winch (paper 9 Eqs. (4)-(6),
paper 3 Eq. (25)) and the elastic catenary (Irvine; paper 1 Eqs. (33)-(36))."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from cdpr.cable import (
    catenary_endpoint,
    catenary_jacobian,
    compensated_lengths,
    elastic_elongation,
    length_per_motor_radian,
    lengths_from_motor_angles,
    measuring_device_elongation,
    motor_angles_from_lengths,
    sag_lengths,
    sagging_cable_length,
    solve_catenary,
    stretched_lengths,
    total_elongation,
)
from cdpr.errors import CableModelError

G = 9.81
STEEL_RHO = 0.064  # kg/m, 4 mm steel wire rope
STEEL_EA = 8.2e5  # N


def straight(H: float, V: float, L0: float, EA: float) -> tuple[float, float]:
    T = math.hypot(H, V)
    return H * L0 / EA + H * L0 / T, V * L0 / EA + V * L0 / T


def paper1_inextensible(H: float, V: float, L: float, w: float) -> tuple[float, float]:
    """Seed 001 paper 1 Eqs. (33)-(34), written literally."""
    x = abs(H) / w * (math.asinh(V / H) - math.asinh((V - w * L) / H))
    z = (math.hypot(H, V) - math.hypot(H, V - w * L)) / w
    return x, z


def irvine_direct(H: float, V: float, L0: float, w: float, EA: float) -> tuple[float, float]:
    """Irvine's elastic catenary with the naive differences (fine for w not small)."""
    VB = V - w * L0
    x = H * L0 / EA + H / w * (math.asinh(V / H) - math.asinh(VB / H))
    z = V * L0 / EA - w * L0**2 / (2 * EA) + (math.hypot(H, V) - math.hypot(H, VB)) / w
    return x, z


# ------------------------------------------------------------------ elastic elongation


def test_elastic_elongation_known_value() -> None:
    dl = float(elastic_elongation(800.0, 4.0, 8.2e5))
    assert dl == pytest.approx(3.902439e-3, rel=1e-6)
    assert round(dl * 1e3, 3) == 3.902
    assert float(elastic_elongation(800.0, 4.0, np.inf)) == 0.0


@given(
    st.lists(st.floats(0.1, 20.0), min_size=1, max_size=8),
    st.floats(0.0, 5000.0),
    st.floats(1e3, 1e9),
)
def test_compensated_then_stretched_round_trip(lengths: list[float], tau: float,
                                               ea: float) -> None:
    length = np.array(lengths)
    l0 = compensated_lengths(length, tau, ea)
    assert l0.shape == length.shape
    back = stretched_lengths(l0, tau, ea)
    np.testing.assert_allclose(back, length, rtol=1e-12, atol=0)
    # Eq. (28) approximation l0 ~ l - tau l / EA differs by l (tau/EA)^2 / (1 + tau/EA)
    approx = length - elastic_elongation(tau, length, ea)
    eps = tau / ea
    np.testing.assert_allclose(l0 - approx, length * eps**2 / (1 + eps),
                               rtol=1e-6, atol=1e-15 * length.max())


def test_compensated_rigid_is_identity() -> None:
    length = np.array([1.0, 2.5, 7.0])
    np.testing.assert_array_equal(compensated_lengths(length, [100.0, 0.0, 900.0], np.inf),
                                  length)


def test_measuring_device_against_eqs_29_31() -> None:
    tau, lp, lw, cm = 500.0, 0.12, 0.20, 2.0e5
    dlm = math.sqrt(2) * tau / cm  # Eq. (31)
    lp_ = math.sqrt(lp**2 + dlm**2 - 2 * lp * dlm * math.cos(math.pi / 4))  # Eq. (29)
    lw_ = math.sqrt(lw**2 + dlm**2 - 2 * lw * dlm * math.cos(math.pi / 4))  # Eq. (30)
    expected = lp - lp_ + lw - lw_
    got = float(measuring_device_elongation(tau, lp, lw, cm))
    assert got == pytest.approx(expected, rel=1e-9)
    # first order: 2 tau / c_m, error O(dl_m / l)
    assert got == pytest.approx(2 * tau / cm, rel=3 * dlm / lp)
    # tiny tension: no cancellation, exactly the first-order value to ~1e-12
    small = float(measuring_device_elongation(1e-6, lp, lw, cm))
    assert small == pytest.approx(2e-6 / cm, rel=1e-9)
    # Eq. (26) total and the compensated command including the device
    length, ea = 4.0, 8.2e5
    total = float(total_elongation(tau, length, ea, lp, lw, cm))
    assert total == pytest.approx(tau * length / ea + got, rel=1e-14)
    l0 = float(compensated_lengths(length, tau, ea, lp, lw, cm))
    assert l0 == pytest.approx(length / (1 + tau / ea) - got, rel=1e-14)


def test_elongation_errors() -> None:
    with pytest.raises(CableModelError, match="cables only pull"):
        elastic_elongation(-1.0, 4.0, 8.2e5)
    with pytest.raises(CableModelError, match="EA"):
        compensated_lengths(4.0, 1.0, 0.0)
    with pytest.raises(CableModelError, match="all of l_p"):
        compensated_lengths(4.0, 1.0, 8.2e5, l_p=0.1)


# ---------------------------------------------------------------------------- winch


@given(
    st.lists(st.floats(0.5, 20.0), min_size=8, max_size=8),
    st.floats(0.01, 0.2),
    st.floats(0.0, 0.01),
    st.floats(1.0, 50.0),
    st.floats(-100.0, 100.0),
)
def test_motor_angle_round_trip(lengths: list[float], r: float, b: float, km: float,
                                qh: float) -> None:
    length = np.array(lengths)
    lh = np.full(8, 5.0)
    q = motor_angles_from_lengths(length, lh, qh, r, b, km)
    back = lengths_from_motor_angles(q, lh, qh, r, b, km)
    np.testing.assert_allclose(back, length, rtol=0, atol=1e-12 * 20.0)
    q2 = motor_angles_from_lengths(back, lh, qh, r, b, km)
    np.testing.assert_allclose(q2, q, rtol=0, atol=1e-12 * np.abs(q).max() + 1e-12)


def test_paper9_units_conversion() -> None:
    # paper 9 Eq. (5) in mm per motor degree, with d_b = 104 mm, b = 5 mm, k_m = 10
    d_mm, b_mm, km = 104.0, 5.0, 10.0
    kc_mm_per_deg = (math.sqrt(math.pi**2 * d_mm**2 + b_mm**2) + b_mm) / (360 * km)
    kc = float(length_per_motor_radian(d_mm / 2000, b_mm / 1000, km))
    assert kc * 1000 * math.pi / 180 == pytest.approx(kc_mm_per_deg, rel=1e-14)


@given(st.floats(0.01, 0.2), st.floats(1e-5, 0.02))
def test_paper9_reduces_to_paper3_eq25(r: float, b: float) -> None:
    d = 2 * r
    k9 = float(length_per_motor_radian(r, b, 1.0))
    k3 = float(length_per_motor_radian(r, b, 1.0, model="paper3"))
    # Eq. (25) coefficient: r + b / (2 pi)
    assert k3 == pytest.approx(r + b / (2 * math.pi), rel=1e-15)
    rel = (k9 - k3) / k3
    # exact: sqrt(pi^2 d^2 + b^2) - pi d = b^2 / (sqrt(...) + pi d)
    expected = b**2 / ((math.hypot(math.pi * d, b) + math.pi * d) * (math.pi * d + b))
    assert rel == pytest.approx(expected, rel=1e-6, abs=1e-15)  # k9 - k3 rounds at ~eps
    eps = b / (math.pi * d)
    assert rel <= 0.5 * eps**2 * (1 + 1e-12) + 1e-15
    # lengths: Eq. (25) l = l_h + (q - q_h) r + (q - q_h) b / (2 pi)
    q, qh, lh = 300.0, 10.0, 4.0
    l25 = lh + (q - qh) * r + (q - qh) * b / (2 * math.pi)
    l9 = float(lengths_from_motor_angles(q, lh, qh, r, b, 1.0))
    assert abs(l9 - l25) <= 0.5 * eps**2 * abs(l25 - lh) * (1 + 1e-9) + 1e-13


def test_winch_errors() -> None:
    with pytest.raises(CableModelError, match="drum_radius"):
        length_per_motor_radian(0.0, 0.005)
    with pytest.raises(CableModelError, match="gear_ratio"):
        motor_angles_from_lengths(1.0, 1.0, 0.0, 0.05, 0.005, 0.0)


# ------------------------------------------------------------------------- catenary


@pytest.mark.parametrize("w", [0.0, 1e-300, 1e-12])
@pytest.mark.parametrize(("H", "V"), [(100.0, -50.0), (100.0, 0.0), (1.0, 1e3), (250.0, 3.0)])
@pytest.mark.parametrize("EA", [1e4, 8.2e5, np.inf])
def test_weightless_limit_is_straight_elastic(w: float, H: float, V: float,
                                              EA: float) -> None:
    L0 = 3.7
    x, z = catenary_endpoint(H, V, L0, w, EA)
    xs, zs = straight(H, V, L0, EA)
    scale = max(abs(xs), abs(zs))  # V = 0: z is O(w L0^2 / T), not 0, for w > 0
    assert abs(float(x) - xs) <= 1e-12 * abs(xs)
    assert abs(float(z) - zs) <= 1e-12 * scale
    jac = catenary_jacobian(H, V, L0, w, EA)
    T = math.hypot(H, V)
    inv = 1.0 / EA
    jac_s = np.array([[L0 * inv + L0 * V**2 / T**3, -L0 * H * V / T**3],
                      [-L0 * H * V / T**3, L0 * inv + L0 * H**2 / T**3]])
    np.testing.assert_allclose(jac, jac_s, rtol=1e-12, atol=1e-12 * np.abs(jac_s).max())


def test_forward_matches_direct_formula_and_vectorises() -> None:
    H = np.array([50.0, 100.0, 400.0, 20.0])
    V = np.array([-80.0, 2.0, 300.0, 10.0])
    L0, w, EA = 4.0, 3.0, 2e5
    x, z = catenary_endpoint(H, V, L0, w, EA)
    assert x.shape == z.shape == (4,)
    for i in range(4):
        xd, zd = irvine_direct(H[i], V[i], L0, w, EA)
        assert x[i] == pytest.approx(xd, rel=1e-12)
        assert z[i] == pytest.approx(zd, rel=1e-11, abs=1e-14)
    jac = catenary_jacobian(H[:, None], V[:, None], L0, w, np.array([EA, 1e6]))
    assert jac.shape == (4, 2, 2, 2)


@pytest.mark.parametrize(("H", "V"), [(100.0, -50.0), (30.0, 5.0), (200.0, 400.0)])
def test_inextensible_limit_matches_paper1(H: float, V: float) -> None:
    L, w = 5.0, STEEL_RHO * G * 3
    xp, zp = paper1_inextensible(H, V, L, w)
    x, z = catenary_endpoint(H, V, L, w, np.inf)
    assert float(x) == pytest.approx(xp, rel=1e-12)
    assert float(z) == pytest.approx(zp, rel=1e-11)
    # stiff but finite: converges to it, difference ~ T/EA
    x2, z2 = catenary_endpoint(H, V, L, w, 1e15)
    assert float(x2) == pytest.approx(xp, rel=1e-11)
    assert float(z2) == pytest.approx(zp, rel=1e-10)


def test_midspan_sag_parabolic_steel_cable() -> None:
    w = STEEL_RHO * G
    H, span = 100.0, 6.0

    def span_error(L0: float) -> float:
        return float(catenary_endpoint(H, 0.5 * w * L0, L0, w, STEEL_EA)[0]) - span

    L0 = brentq(span_error, 5.0, 7.0, xtol=1e-15)
    # symmetric: end at the same height, half the weight on each end
    x, z = catenary_endpoint(H, 0.5 * w * L0, L0, w, STEEL_EA)
    assert float(x) == pytest.approx(span, abs=1e-12)
    assert abs(float(z)) < 1e-13
    # mid-span point: half the cable with V = 0 there
    xm, zm = catenary_endpoint(H, 0.0, 0.5 * L0, w, STEEL_EA)
    assert float(xm) == pytest.approx(0.5 * span, rel=1e-12)
    sag = -float(zm)
    parabolic = w * span**2 / (8 * H)
    assert sag == pytest.approx(parabolic, rel=0.01)
    assert sag == pytest.approx(0.02825, rel=2e-3)
    # solve_catenary recovers H = 100 N from the span
    Hs, Vs = solve_catenary(span, 0.0, L0, w, STEEL_EA)
    assert Hs == pytest.approx(H, rel=1e-10)
    assert Vs == pytest.approx(0.5 * w * L0, rel=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(1.0, 1e3),
    st.floats(-1e3, 1e3),
    st.floats(0.5, 10.0),
    st.floats(0.0, 5.0),
    st.floats(1e4, 1e8),
)
@example(2.0, 5e-324, 1.0, 0.0, 1e4)  # a subnormal V on a weightless cable (was NaN)
def test_jacobian_matches_central_differences(H: float, V: float, L0: float, w: float,
                                              EA: float) -> None:
    jac = catenary_jacobian(H, V, L0, w, EA, with_length=True)
    T = math.hypot(H, V)
    num = np.empty((2, 3))
    base = np.array([H, V, L0])
    steps = [1e-5 * T, 1e-5 * T, 1e-5 * L0]
    for k in range(3):
        up, dn = base.copy(), base.copy()
        up[k] += steps[k]
        dn[k] -= steps[k]
        fp = np.array(catenary_endpoint(up[0], up[1], up[2], w, EA), dtype=float)
        fm = np.array(catenary_endpoint(dn[0], dn[1], dn[2], w, EA), dtype=float)
        num[:, k] = (fp - fm) / (2 * steps[k])
    block = np.abs(jac[:, :2]).max()
    np.testing.assert_allclose(jac[:, :2], num[:, :2], rtol=0, atol=1e-6 * block)
    col = np.abs(jac[:, 2]).max()
    np.testing.assert_allclose(jac[:, 2], num[:, 2], rtol=0, atol=1e-6 * col)
    assert jac[0, 1] == jac[1, 0]


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0.1, 10.0),
    st.floats(-5.0, 5.0),
    st.floats(0.9, 1.2),
    st.floats(0.0, 5.0),
    st.floats(1e4, 1e8),
)
def test_solve_then_forward_round_trip(x: float, z: float, factor: float, w: float,
                                       EA: float) -> None:
    chord = math.hypot(x, z)
    L0 = factor * chord
    # slack and (almost) weightless: no solution, or forces ~ w L0 below 1e-300 N
    assume(factor < 1.0 or w >= 1e-290)  # weightless and slack: no solution
    H, V, info = solve_catenary(x, z, L0, w, EA, full_output=True)
    assert H > 0
    assert info.iterations <= 60
    xe, ze = catenary_endpoint(H, V, L0, w, EA)
    assert abs(float(xe) - x) <= 1e-10 * chord
    assert abs(float(ze) - z) <= 1e-10 * chord


@settings(max_examples=300, deadline=None)
@given(
    st.floats(1.0, 1e3),
    st.floats(-1e3, 1e3),
    st.floats(0.5, 10.0),
    st.floats(0.0, 5.0),
    st.floats(1e4, 1e8),
)
def test_forward_then_solve_round_trip(H: float, V: float, L0: float, w: float,
                                       EA: float) -> None:
    x, z = (float(v) for v in catenary_endpoint(H, V, L0, w, EA))
    assume(x > 0)
    Hs, Vs = solve_catenary(x, z, L0, w, EA)
    # spans are rounded to ~eps * L: the forces are known to eps * L * |J^-1|
    jac = catenary_jacobian(H, V, L0, w, EA)
    cond_force = 1e-15 * max(x, abs(z), L0) * np.abs(np.linalg.inv(jac)).max()
    T = math.hypot(H, V)
    tol = 1e-10 * T + 100 * cond_force
    assert abs(Hs - H) <= tol
    assert abs(Vs - V) <= tol


def test_solve_round_trip_well_conditioned_forces() -> None:
    # EA / T moderate: the forces themselves round-trip to 1e-10 relative
    for H, V, L0, w, EA in [(100.0, -50.0, 4.0, 0.63, 8.2e5), (5.0, 1.0, 8.0, 4.0, 1e4),
                            (300.0, 200.0, 2.0, 0.0, 1e5), (0.01, 0.3, 6.0, 0.2, 1e6)]:
        x, z = (float(v) for v in catenary_endpoint(H, V, L0, w, EA))
        Hs, Vs = solve_catenary(x, z, L0, w, EA)
        T = math.hypot(H, V)
        assert abs(Hs - H) <= 1e-10 * T
        assert abs(Vs - V) <= 1e-10 * T


def test_solve_nearly_weightless_slack_cable() -> None:
    # w = 1e-300, cable 10 % longer than the chord: forces ~1e-300 N but finite shape
    x, z, L0, w = 3.0, -1.0, 1.1 * math.hypot(3.0, 1.0), 1e-300
    H, V = solve_catenary(x, z, L0, w, 1e5)
    assert 0 < H < 1e-298
    xe, ze = catenary_endpoint(H, V, L0, w, 1e5)
    assert float(xe) == pytest.approx(x, rel=1e-12)
    assert float(ze) == pytest.approx(z, rel=1e-12)
    # shape is that of the inextensible catenary with w = 1 scaled
    H1, V1 = solve_catenary(x, z, L0, 1.0, np.inf)
    assert H / w == pytest.approx(H1, rel=1e-9)
    assert V / w == pytest.approx(V1, rel=1e-9)


def test_solve_errors_and_vertical() -> None:
    with pytest.raises(CableModelError, match="too small to resolve"):
        solve_catenary(1.0, 0.0, 1.125, 5e-324, 1e4)
    with pytest.raises(CableModelError, match="too short"):
        solve_catenary(3.0, 4.0, 4.99, 1.0, np.inf)
    with pytest.raises(CableModelError, match="slack"):
        solve_catenary(3.0, 4.0, 5.0, 0.0, 1e5)
    with pytest.raises(CableModelError, match="x must be"):
        solve_catenary(-1.0, 4.0, 5.0, 1.0, 1e5)
    # vertical hanging cable (platform below the exit point), closed form
    H, V = solve_catenary(0.0, -3.0, 2.999, 0.6, 1e5)
    assert H == 0.0
    x, z = catenary_endpoint(H, V, 2.999, 0.6, 1e5)
    assert float(x) == 0.0
    assert float(z) == pytest.approx(-3.0, rel=1e-14)
    with pytest.raises(CableModelError, match="slack"):
        solve_catenary(0.0, -3.0, 3.1, 0.6, 1e5)


# ------------------------------------------------------------ sagging cable length


def test_sagging_length_exceeds_straight_and_converges() -> None:
    x, z, tau = 6.0, 0.0, 100.0
    straight_l0 = math.hypot(x, z) / (1 + tau / STEEL_EA)
    prev = None
    for rho in [0.5, 0.064, 0.01, 1e-3]:
        sol = sagging_cable_length(x, z, tau, rho * G, STEEL_EA)
        excess = sol.unstrained_length - straight_l0
        assert excess > 0
        if prev is not None:
            # excess ~ rho^2 (parabolic: w^2 x^3 / (24 H^2))
            assert excess < prev
        prev = excess
        w = rho * G
        assert excess == pytest.approx(w**2 * x**3 / (24 * tau**2), rel=0.05)
    sol0 = sagging_cable_length(x, z, tau, 0.0, STEEL_EA)
    assert sol0.unstrained_length == pytest.approx(straight_l0, rel=1e-14)
    np.testing.assert_allclose(sol0.direction, sol0.chord_direction, atol=1e-15)


def test_sagging_steep_cable_can_be_shorter_than_straight() -> None:
    # Platform 3 m below the exit point: the tension grows to ~tau + w |z| at the frame, so
    # the extra stretch (~w |z| L / (2 EA)) beats the extra arc length and the sagging
    # unstrained length is *shorter* than the straight elastic one; inextensible: longer.
    x, z, tau, w = 4.0, -3.0, 500.0, STEEL_RHO * G
    straight_l0 = 5.0 / (1 + tau / STEEL_EA)
    sol = sagging_cable_length(x, z, tau, w, STEEL_EA)
    assert sol.unstrained_length < straight_l0
    assert straight_l0 - sol.unstrained_length == pytest.approx(4.99e-7, rel=0.01)
    assert sagging_cable_length(x, z, tau, w, np.inf).unstrained_length > 5.0


def test_sagging_inextensible_solves_paper1_eq36() -> None:
    x, z, tau, w = 4.0, -3.0, 60.0, STEEL_RHO * G
    sol = sagging_cable_length(x, z, tau, w, np.inf)
    F = [paper1_inextensible(sol.H, sol.V, sol.unstrained_length, w)[0] - x,
         paper1_inextensible(sol.H, sol.V, sol.unstrained_length, w)[1] - z,
         math.hypot(sol.H, sol.V) - tau]
    np.testing.assert_allclose(F, 0.0, atol=1e-12)
    assert sol.unstrained_length > 5.0  # an inextensible sagging cable is longer than chord
    # the cable leaves the (lower) platform flatter than the chord
    assert sol.direction[1] < sol.chord_direction[1]
    assert np.linalg.norm(sol.direction) == pytest.approx(1.0, abs=1e-15)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.1, 10.0),
    st.floats(-5.0, 5.0),
    st.floats(20.0, 3000.0),
    st.floats(0.0, 0.5),
    st.floats(1e4, 1e8),
)
def test_sagging_recovers_tension(x: float, z: float, tau: float, rho: float,
                                  EA: float) -> None:
    w = rho * G
    assume(tau >= 4 * w * math.hypot(x, z))  # taut regime; lower tensions may not reach
    sol = sagging_cable_length(x, z, tau, w, EA)
    assert math.hypot(sol.H, sol.V) == pytest.approx(tau, rel=1e-9)
    xe, ze = catenary_endpoint(sol.H, sol.V, sol.unstrained_length, w, EA)
    chord = math.hypot(x, z)
    assert abs(float(xe) - x) <= 1e-10 * chord
    assert abs(float(ze) - z) <= 1e-10 * chord
    # consistent with solve_catenary on the computed unstrained length
    H2, V2 = solve_catenary(x, z, sol.unstrained_length, w, EA,
                            guess=(sol.H, sol.V))
    assert abs(H2 - sol.H) <= 1e-6 * tau
    assert abs(V2 - sol.V) <= 1e-6 * tau


def test_sagging_too_low_tension_raises() -> None:
    # 20 N at the upper end cannot hold ~20 N of cable over a 4 m rise and 1 m span
    with pytest.raises(CableModelError, match="too low"):
        sagging_cable_length(1.0, 4.0, 20.0, 0.5 * G, 1e4)


def test_sagging_vertical_closed_form() -> None:
    w, EA, tau = 0.63, 8.2e5, 400.0
    for z in (-3.0, 3.0):
        sol = sagging_cable_length(0.0, z, tau, w, EA)
        _, ze = catenary_endpoint(0.0, sol.V, sol.unstrained_length, w, EA)
        assert float(ze) == pytest.approx(z, rel=1e-14)
        assert sol.direction[1] == -math.copysign(1.0, z)


def frame_robot() -> tuple[np.ndarray, np.ndarray]:
    a = np.array([[-2.0, -1.5, 3.0], [2.0, -1.5, 3.0], [2.0, 1.5, 3.0], [-2.0, 1.5, 3.0],
                  [-2.0, -1.5, 0.0], [2.0, -1.5, 0.0], [2.0, 1.5, 0.0], [-2.0, 1.5, 0.0]])
    b = np.array([[-0.2, -0.1, 1.6], [0.2, -0.1, 1.6], [0.2, 0.1, 1.6], [-0.2, 0.1, 1.6],
                  [-0.2, -0.1, 1.2], [0.2, -0.1, 1.2], [0.2, 0.1, 1.2], [-0.2, 0.1, 1.2]])
    return a, b


def test_sag_lengths_3d() -> None:
    anchors, attach = frame_robot()
    tau = np.array([300.0, 320.0, 280.0, 310.0, 90.0, 100.0, 80.0, 95.0])
    lengths, dirs = sag_lengths(anchors, attach, tau, STEEL_RHO, STEEL_EA)
    assert lengths.shape == (8,)
    assert dirs.shape == (8, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-15)
    chord = anchors - attach
    lc = np.linalg.norm(chord, axis=1)
    u = chord / lc[:, None]
    # horizontal part of each direction stays in the cable's vertical plane
    cross = dirs[:, 0] * u[:, 1] - dirs[:, 1] * u[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-15)
    # sag bends the end direction downwards relative to the chord
    assert (dirs[:, 2] < u[:, 2]).all()
    for i in range(8):
        d = attach[i] - anchors[i]
        sol = sagging_cable_length(math.hypot(d[0], d[1]), d[2], tau[i], STEEL_RHO * G,
                                   STEEL_EA)
        assert lengths[i] == pytest.approx(sol.unstrained_length, rel=1e-14)
    # massless cables: straight elastic cables and the kinematics unit vectors
    l_straight, d_straight = sag_lengths(anchors, attach, tau, 0.0, STEEL_EA)
    np.testing.assert_allclose(l_straight, lc / (1 + tau / STEEL_EA), rtol=1e-14)
    np.testing.assert_allclose(d_straight, u, atol=1e-14)
    # errors carry the cable index
    with pytest.raises(CableModelError, match="cable 2"):
        sag_lengths(anchors, attach, np.where(np.arange(8) == 2, -1.0, tau), STEEL_RHO,
                    STEEL_EA)
