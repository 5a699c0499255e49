"""Cable and winch models: elasticity, drum kinematics and the elastic catenary (SI units).

Pure functions, arrays in and arrays out; nothing here holds state.

Elastic elongation (seed 001 paper 3 Eqs. (26)-(31))
    A linear spring: a cable of unstrained length l0 under tension tau has length
    ``l = l0 (1 + tau / EA)``. The paper writes Eq. (27) ``dl_c = tau / c_c`` with
    Eq. (28) ``c_c = EA / l0 ~= EA / l``; the commanded (unstrained) length here uses the
    exact form ``l0 = l / (1 + tau / EA)``. The two differ by ``l (tau/EA)^2 / (1 + tau/EA)``
    (second order), i.e. about 1e-4 um for 800 N on 4 m of 4 mm steel. The tension-measuring
    device (paper 3 Fig. 3b) adds the Eq. (29)-(31) term.

Winch (seed 001 paper 9 Eqs. (4)-(6), paper 3 Eq. (25))
    Cable length per motor radian ``k_c = (sqrt(pi^2 d_b^2 + b^2) + b) / (2 pi k_m)`` with
    pitch diameter d_b = 2 r, groove pitch b (m per drum turn) and gear ratio k_m (motor
    turns per drum turn). Paper 9 states Eq. (5) per motor *degree* (denominator 360 k_m,
    lengths in mm); here it is per radian (denominator 2 pi k_m), lengths in m. Paper 3
    Eq. (25) is its first-order form ``k_c = r + b / (2 pi)`` (k_m = 1): the two agree to a
    relative ``(b / (pi d_b))^2 / 2``. The code uses paper 9's form.

Elastic catenary (Irvine 1981, "Cable Structures", Sect. 2; seed 001 paper 1 Eqs. (33)-(36)
is the inextensible case EA -> inf)
    Plane of the cable: origin at the frame exit point B (arc length s = 0), horizontal axis
    along the horizontal projection of B -> M, vertical axis up (gravity along -z). The
    platform attachment M sits at (x, z), x >= 0, z of either sign (z < 0: platform below
    the exit point), at s = L0 (unstrained arc length). (H, V) are the components of the
    cable tension at M, taken along the tangent in the direction of increasing s (B -> M);
    the cable pulls the platform with force -(H, V), tension magnitude tau = sqrt(H^2+V^2)
    (paper 1 Eq. (35)). The vertical component at B is V_B = V - w L0. With w = rho_L g:

        x = H L0 / EA + (H / w) [asinh(V / H) - asinh(V_B / H)]
        z = V L0 / EA - w L0^2 / (2 EA) + (1 / w) [sqrt(H^2 + V^2) - sqrt(H^2 + V_B^2)]

    Both brackets vanish as w -> 0; they are evaluated in cancellation-free closed forms
    (see :func:`catenary_endpoint`) so that w = 0 gives the straight elastic cable
    ``x = H L0 / EA + H L0 / tau`` exactly and tiny w loses no digits.

    Given the platform tension tau (:func:`sagging_cable_length`), the sagging unstrained
    length is longer than the straight elastic one ``chord / (1 + tau/EA)`` for level or
    gently sloped cables, but can be *shorter* when the platform hangs well below the exit
    point: the tension rises to about tau + w |z| at B and the extra stretch outweighs the
    extra arc length (4 mm steel, 4 m x 3 m drop, 500 N: 0.50 um shorter).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.errors import CableModelError

FloatArray = NDArray[np.float64]

__all__ = [
    "CatenaryInfo",
    "SagSolution",
    "catenary_endpoint",
    "catenary_jacobian",
    "compensated_lengths",
    "elastic_elongation",
    "length_per_motor_radian",
    "lengths_from_motor_angles",
    "measuring_device_elongation",
    "motor_angles_from_lengths",
    "sag_lengths",
    "sagging_cable_length",
    "solve_catenary",
    "stretched_lengths",
    "total_elongation",
]


# ----------------------------------------------------------------------------- helpers


def _arr(value: ArrayLike, name: str) -> FloatArray:
    out = np.asarray(value, dtype=np.float64)
    if np.isnan(out).any():
        raise CableModelError(f"{name} contains NaN; pass finite numbers")
    return out


def _check_tensions(tau: FloatArray, name: str = "tensions") -> None:
    if not np.isfinite(tau).all():
        raise CableModelError(f"{name} must be finite")
    if (tau < 0).any():
        raise CableModelError(
            f"{name} must be >= 0 N (cables only pull); got min {float(tau.min()):.6g}"
        )


def _check_stiffness(ea: FloatArray, name: str = "stiffness") -> None:
    if (ea <= 0).any():
        raise CableModelError(f"{name} (EA) must be > 0 N (use inf for a rigid cable)")


def _check_nonneg_finite(value: FloatArray, name: str, unit: str) -> None:
    if not np.isfinite(value).all() or (value < 0).any():
        raise CableModelError(f"{name} must be finite and >= 0 {unit}")


# ----------------------------------------------------------------- elastic elongation


def elastic_elongation(
    tensions: ArrayLike, lengths: ArrayLike, stiffness: ArrayLike
) -> FloatArray:
    """Elastic elongation of the cables, seed 001 paper 3 Eqs. (27)-(28).

    Parameters
    ----------
    tensions : array_like, shape (...)
        Cable tensions tau, N (>= 0).
    lengths : array_like, broadcastable to ``tensions``
        Cable length l used in the stiffness c_c = EA / l, m.
    stiffness : array_like, broadcastable
        Axial stiffness EA, N; ``inf`` means a rigid cable (elongation 0).

    Returns
    -------
    ndarray, shape = broadcast shape
        dl_c = tau / c_c = tau l / EA, m.

    Notes
    -----
    Eq. (28) uses the stretched length l in place of the unstrained l0; with l = l0 the
    result is exact for a linear spring, with l it over-estimates by a factor
    (1 + tau/EA). See :func:`compensated_lengths` for the exact inverse.
    """
    tau = _arr(tensions, "tensions")
    length = _arr(lengths, "lengths")
    ea = _arr(stiffness, "stiffness")
    _check_tensions(tau)
    _check_nonneg_finite(length, "lengths", "m")
    _check_stiffness(ea)
    return tau * length / ea


def measuring_device_elongation(
    tensions: ArrayLike, l_p: ArrayLike, l_w: ArrayLike, c_m: ArrayLike
) -> FloatArray:
    """Cable taken up by the tension-measuring device, seed 001 paper 3 Eqs. (29)-(31).

    Parameters
    ----------
    tensions : array_like, shape (...)
        Cable tensions tau, N.
    l_p, l_w : array_like, broadcastable
        Free cable lengths on either side of the measuring pulley (pulley side l_p,
        winch side l_w, paper 3 Fig. 3b), m (> 0).
    c_m : array_like, broadcastable
        Stiffness of the measuring mechanism, N/m (> 0; ``inf`` = rigid).

    Returns
    -------
    ndarray
        ``l_p - l'_p + l_w - l'_w`` of Eq. (26), m, where (Eqs. (29)-(31))
        dl_m = sqrt(2) tau / c_m and l' = sqrt(l^2 + dl_m^2 - sqrt(2) l dl_m)
        (law of cosines with angle pi/4).

    Notes
    -----
    Each difference is evaluated as ``(l^2 - l'^2) / (l + l') = dl_m (sqrt(2) l - dl_m) /
    (l + l')`` to avoid cancellation; to first order the result is ``2 tau / c_m``.
    """
    tau = _arr(tensions, "tensions")
    lp = _arr(l_p, "l_p")
    lw = _arr(l_w, "l_w")
    cm = _arr(c_m, "c_m")
    _check_tensions(tau)
    if (lp <= 0).any() or (lw <= 0).any() or not (np.isfinite(lp).all() and np.isfinite(lw).all()):
        raise CableModelError("l_p and l_w must be finite and > 0 m")
    if (cm <= 0).any():
        raise CableModelError("c_m must be > 0 N/m (use inf for a rigid measuring device)")
    dlm = np.sqrt(2.0) * tau / cm  # Eq. (31)

    def shortening(length: FloatArray) -> FloatArray:
        primed = np.sqrt(length**2 + dlm**2 - np.sqrt(2.0) * length * dlm)  # Eqs. (29)-(30)
        return dlm * (np.sqrt(2.0) * length - dlm) / (length + primed)

    return shortening(lp) + shortening(lw)


def total_elongation(
    tensions: ArrayLike,
    lengths: ArrayLike,
    stiffness: ArrayLike,
    l_p: ArrayLike | None = None,
    l_w: ArrayLike | None = None,
    c_m: ArrayLike | None = None,
) -> FloatArray:
    """Total compensation length dl of seed 001 paper 3 Eq. (26).

    Parameters
    ----------
    tensions, lengths, stiffness : array_like
        As in :func:`elastic_elongation` (N, m, N).
    l_p, l_w, c_m : array_like or None
        Measuring-device geometry (m) and stiffness (N/m); all ``None`` to leave the
        device term out.

    Returns
    -------
    ndarray
        dl = dl_c + l_p - l'_p + l_w - l'_w, m.
    """
    out = elastic_elongation(tensions, lengths, stiffness)
    device = _device_term(tensions, l_p, l_w, c_m)
    return out + device


def _device_term(
    tensions: ArrayLike,
    l_p: ArrayLike | None,
    l_w: ArrayLike | None,
    c_m: ArrayLike | None,
) -> FloatArray | float:
    given = [v is not None for v in (l_p, l_w, c_m)]
    if not any(given):
        return 0.0
    if not all(given):
        raise CableModelError("pass all of l_p, l_w and c_m for the measuring device, or none")
    assert l_p is not None and l_w is not None and c_m is not None
    return measuring_device_elongation(tensions, l_p, l_w, c_m)


def stretched_lengths(
    unstrained_lengths: ArrayLike, tensions: ArrayLike, stiffness: ArrayLike
) -> FloatArray:
    """Length of a linear-elastic cable under tension: ``l = l0 (1 + tau / EA)``.

    Parameters
    ----------
    unstrained_lengths : array_like, shape (...)
        l0, m.
    tensions : array_like, broadcastable
        tau, N.
    stiffness : array_like, broadcastable
        EA, N (inf = rigid).

    Returns
    -------
    ndarray
        l, m.
    """
    l0 = _arr(unstrained_lengths, "unstrained_lengths")
    tau = _arr(tensions, "tensions")
    ea = _arr(stiffness, "stiffness")
    _check_tensions(tau)
    _check_nonneg_finite(l0, "unstrained_lengths", "m")
    _check_stiffness(ea)
    return l0 + l0 * (tau / ea)


def compensated_lengths(
    geometric_lengths: ArrayLike,
    tensions: ArrayLike,
    stiffness: ArrayLike,
    l_p: ArrayLike | None = None,
    l_w: ArrayLike | None = None,
    c_m: ArrayLike | None = None,
) -> FloatArray:
    """Unstrained cable length to command so that the loaded cable spans the geometry.

    Parameters
    ----------
    geometric_lengths : array_like, shape (...)
        l, the length the cable must have under load (inverse kinematics), m.
    tensions : array_like, broadcastable
        tau, N (>= 0).
    stiffness : array_like, broadcastable
        EA, N (inf = rigid).
    l_p, l_w, c_m : array_like or None
        Optional measuring device (seed 001 paper 3 Eqs. (29)-(31)), m, m, N/m.

    Returns
    -------
    ndarray
        l0 = l / (1 + tau / EA) - (l_p - l'_p + l_w - l'_w), m.

    Notes
    -----
    Seed 001 paper 3 Eqs. (26)-(28) give l0 = l - dl with dl_c = tau l / EA, i.e. the
    stiffness c_c = EA / l0 approximated by EA / l. The exact linear-elastic inverse used
    here, l0 = l / (1 + tau/EA), differs from l (1 - tau/EA) by
    l (tau/EA)^2 / (1 + tau/EA) = O((tau/EA)^2); ``stretched_lengths(l0, tau, EA)`` gives
    back l to rounding.
    """
    length = _arr(geometric_lengths, "geometric_lengths")
    tau = _arr(tensions, "tensions")
    ea = _arr(stiffness, "stiffness")
    _check_tensions(tau)
    _check_nonneg_finite(length, "geometric_lengths", "m")
    _check_stiffness(ea)
    l0 = length / (1.0 + tau / ea)
    return l0 - _device_term(tau, l_p, l_w, c_m)


# ------------------------------------------------------------------------------ winch


def length_per_motor_radian(
    drum_radius: ArrayLike,
    groove_pitch: ArrayLike,
    gear_ratio: ArrayLike = 1.0,
    model: Literal["paper9", "paper3"] = "paper9",
) -> FloatArray:
    """Cable paid out per motor radian, k_c in m/rad.

    Parameters
    ----------
    drum_radius : array_like, shape (...)
        Pitch radius r = d_b / 2 of the grooved drum, m (> 0).
    groove_pitch : array_like, broadcastable
        Groove pitch b (axial advance per drum turn), m (>= 0).
    gear_ratio : array_like, broadcastable
        k_m, motor turns per drum turn (> 0).
    model : {"paper9", "paper3"}
        ``"paper9"``: seed 001 paper 9 Eq. (5) converted from mm/degree to m/rad,
        k_c = (sqrt(pi^2 d_b^2 + b^2) + b) / (2 pi k_m). ``"paper3"``: seed 001 paper 3
        Eq. (25), k_c = (r + b / (2 pi)) / k_m (the paper has k_m = 1), which equals the
        paper-9 form to first order in b / (pi d_b).

    Returns
    -------
    ndarray
        k_c, m per motor radian.
    """
    r = _arr(drum_radius, "drum_radius")
    b = _arr(groove_pitch, "groove_pitch")
    km = _arr(gear_ratio, "gear_ratio")
    if (r <= 0).any() or not np.isfinite(r).all():
        raise CableModelError("drum_radius must be finite and > 0 m")
    _check_nonneg_finite(b, "groove_pitch", "m")
    if (km <= 0).any() or not np.isfinite(km).all():
        raise CableModelError("gear_ratio must be finite and > 0 (motor turns per drum turn)")
    if model == "paper9":
        per_turn = np.hypot(np.pi * 2.0 * r, b) + b
    elif model == "paper3":
        per_turn = 2.0 * np.pi * r + b
    else:
        raise CableModelError(f"model must be 'paper9' or 'paper3', got {model!r}")
    return per_turn / (2.0 * np.pi * km)


def motor_angles_from_lengths(
    lengths: ArrayLike,
    home_lengths: ArrayLike,
    home_angles: ArrayLike,
    drum_radius: ArrayLike,
    groove_pitch: ArrayLike,
    gear_ratio: ArrayLike = 1.0,
) -> FloatArray:
    """Motor angles for given cable lengths, seed 001 paper 9 Eq. (6) in rad and m.

    Parameters
    ----------
    lengths : array_like, shape (..., m)
        Cable lengths l (off the drum), m.
    home_lengths, home_angles : array_like, broadcastable
        Home calibration l_h (m) and q_h (rad).
    drum_radius, groove_pitch, gear_ratio : array_like, broadcastable
        See :func:`length_per_motor_radian` (m, m per drum turn, motor turns per drum turn).

    Returns
    -------
    ndarray
        q = q_h + (l - l_h) / k_c, rad.
    """
    kc = length_per_motor_radian(drum_radius, groove_pitch, gear_ratio)
    length = _arr(lengths, "lengths")
    lh = _arr(home_lengths, "home_lengths")
    qh = _arr(home_angles, "home_angles")
    return qh + (length - lh) / kc


def lengths_from_motor_angles(
    angles: ArrayLike,
    home_lengths: ArrayLike,
    home_angles: ArrayLike,
    drum_radius: ArrayLike,
    groove_pitch: ArrayLike,
    gear_ratio: ArrayLike = 1.0,
) -> FloatArray:
    """Cable lengths for given motor angles, seed 001 paper 9 Eq. (4) in rad and m.

    Parameters
    ----------
    angles : array_like, shape (..., m)
        Motor angles q, rad.
    home_lengths, home_angles, drum_radius, groove_pitch, gear_ratio : array_like
        As in :func:`motor_angles_from_lengths`.

    Returns
    -------
    ndarray
        l = l_h + (q - q_h) k_c, m.
    """
    kc = length_per_motor_radian(drum_radius, groove_pitch, gear_ratio)
    q = _arr(angles, "angles")
    lh = _arr(home_lengths, "home_lengths")
    qh = _arr(home_angles, "home_angles")
    return lh + (q - qh) * kc


# -------------------------------------------------------------------------- catenary


def _asinhc(s: FloatArray) -> FloatArray:
    """asinh(s) / s for s >= 0, with its series near 0 (error < 1e-25 for s < 1e-4)."""
    small = s < 1e-4
    safe = np.where(small, 1.0, s)
    s2 = s * s
    series = 1.0 - s2 / 6.0 + 3.0 * s2 * s2 / 40.0
    return np.where(small, series, np.arcsinh(safe) / safe)


@dataclass(frozen=True)
class _Parts:
    """Cancellation-free pieces of the elastic catenary shared by value and Jacobian."""

    H: FloatArray
    V: FloatArray
    VB: FloatArray
    T: FloatArray
    TB: FloatArray
    q: FloatArray  # V + V_B = 2 V - w L0
    g: FloatArray  # (asinh(V/H) - asinh(V_B/H)) = asinh((w L0 / H) g), see _parts
    xc: FloatArray  # (H / w) (asinh(V/H) - asinh(V_B/H))
    L0: FloatArray
    inv_ea: FloatArray
    F: FloatArray  # force scale max(T, T_B)
    Hn: FloatArray  # H / F, and likewise below
    qn: FloatArray
    Tn: FloatArray
    TBn: FloatArray


def _parts(H: FloatArray, V: FloatArray, L0: FloatArray, w: FloatArray,
           EA: FloatArray) -> _Parts:
    H, V, L0, w, EA = np.broadcast_arrays(H, V, L0, w, EA)
    wl = w * L0
    VB = V - wl
    T = np.hypot(H, V)
    TB = np.hypot(H, VB)
    q = 2.0 * V - wl
    # g is homogeneous of degree 0 in the forces: evaluate it on forces scaled by
    # F = max(T, T_B) so that products such as V T_B neither underflow nor overflow.
    F = np.maximum(T, TB)
    F = np.where(F > 0, F, 1.0)
    Hn, Vn, VBn, Tn, TBn, qn = H / F, V / F, VB / F, T / F, TB / F, q / F
    same = ((V > 0) & (VB > 0)) | ((V < 0) & (VB < 0))  # not V * VB > 0: underflow
    with np.errstate(divide="ignore", invalid="ignore"):
        # asinh(a) - asinh(b) = asinh(s), s = (a - b) g, a = V/H, b = V_B/H, a - b = w L0/H.
        # Same signs: g = (a + b) / (a sqrt(1+b^2) + b sqrt(1+a^2)) = H q / (V T_B + V_B T).
        g_big = Hn * qn / (Vn * TBn + VBn * Tn)
        # |a|, |b| <= 1: the same g as 1 / (1 + a b (a/(1+ra) + b/(1+rb)) / (a + b)),
        # ra = sqrt(1+a^2), where the ratio (~1/2) is damped by a b, so tiny (even
        # subnormal) V and V_B cost no digits.
        Hs = np.where(Hn > 0, Hn, 1.0)
        a, b = Vn / Hs, VBn / Hs
        # a + b = 0 with V, V_B of one sign: both underflowed to 0 once scaled (V ~ 1e-323
        # N), where a b = 0 makes the ratio's value irrelevant (g = 1), not 0/0 = NaN
        total = a + b
        ratio = (a / (1.0 + np.hypot(1.0, a)) + b / (1.0 + np.hypot(1.0, b))) / np.where(
            total != 0.0, total, 1.0)
        g_small = 1.0 / (1.0 + a * b * ratio)
        g_same = np.where((np.abs(Vn) <= Hn) & (np.abs(VBn) <= Hn), g_small, g_big)
        # V >= 0 >= V_B: g = (a sqrt(1+b^2) - b sqrt(1+a^2)) / (a - b) = mean / H, mean a
        # weighted mean of T_B and T (weights V and -V_B); V = V_B = 0 gives mean = T.
        span = Vn - VBn
        mean = np.where(span > 0, (Vn * TBn - VBn * Tn) / np.where(span > 0, span, 1.0), Tn)
        g_opp = mean / Hn
        g = np.where(same, g_same, g_opp)
        s = (wl / H) * g
        xc = np.where(H > 0, L0 * g * _asinhc(np.where(H > 0, s, 0.0)), 0.0)
    inv_ea = 1.0 / EA
    return _Parts(H=H, V=V, VB=VB, T=T, TB=TB, q=q, g=g, xc=xc, L0=L0, inv_ea=inv_ea,
                  F=F, Hn=Hn, qn=qn, Tn=Tn, TBn=TBn)


def _validate_catenary(H: FloatArray, L0: FloatArray, w: FloatArray, EA: FloatArray) -> None:
    if (H < 0).any():
        raise CableModelError("H (horizontal tension) must be >= 0 N")
    if (L0 < 0).any() or not np.isfinite(L0).all():
        raise CableModelError("L0 (unstrained length) must be finite and >= 0 m")
    if (w < 0).any() or not np.isfinite(w).all():
        raise CableModelError("w (weight per length) must be finite and >= 0 N/m")
    _check_stiffness(EA, "EA")


def catenary_endpoint(
    H: ArrayLike, V: ArrayLike, L0: ArrayLike, w: ArrayLike, EA: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Position of the platform end M of an elastic catenary (Irvine 1981).

    Parameters
    ----------
    H : array_like, shape (...)
        Horizontal tension component at M, N (> 0; H = 0 gives x = 0, a vertical cable).
    V : array_like, broadcastable
        Vertical tension component at M along the tangent B -> M (up positive), N.
    L0 : array_like, broadcastable
        Unstrained cable length, m.
    w : array_like, broadcastable
        Weight per unit length rho_L g, N/m (>= 0; 0 is the straight elastic cable).
    EA : array_like, broadcastable
        Axial stiffness, N (inf = inextensible, seed 001 paper 1 Eqs. (33)-(34)).

    Returns
    -------
    x, z : ndarray, broadcast shape
        Horizontal span and vertical rise of M relative to the exit point B, m.

    Notes
    -----
    With V_B = V - w L0, T = hypot(H, V), T_B = hypot(H, V_B), q = 2 V - w L0:

    * ``(1/w) [T - T_B] = (T^2 - T_B^2) / (w (T + T_B)) = L0 q / (T + T_B)``, so
      ``z = L0 q [1 / (2 EA) + 1 / (T + T_B)]``;
    * ``asinh(a) - asinh(b) = asinh(s)``, ``s = (w L0 / H) g`` with
      ``g = H q / (V T_B + V_B T)`` when V and V_B have the same sign, and
      ``g = (V T_B - V_B T) / (H (V - V_B))`` otherwise (both free of cancellation), so
      ``x = H L0 / EA + L0 g asinh(s) / s`` with a series for asinh(s)/s at small s.

    For w = 0: g = H / T, s = 0 and x = H L0 / EA + H L0 / T, z = V L0 / EA + V L0 / T.
    """
    Ha, Va, L0a, wa, EAa = (_arr(v, n) for v, n in
                            ((H, "H"), (V, "V"), (L0, "L0"), (w, "w"), (EA, "EA")))
    _validate_catenary(Ha, L0a, wa, EAa)
    p = _parts(Ha, Va, L0a, wa, EAa)
    return _endpoint_from_parts(p)


def _endpoint_from_parts(p: _Parts) -> tuple[FloatArray, FloatArray]:
    x = p.H * p.L0 * p.inv_ea + p.xc
    with np.errstate(divide="ignore", invalid="ignore"):
        zc = np.where(p.T + p.TB > 0, p.L0 * p.q / (p.T + p.TB), 0.0)
    z = 0.5 * p.L0 * p.q * p.inv_ea + zc
    return x, z


def _jacobian_from_parts(p: _Parts) -> FloatArray:
    """Rows (x, z), columns (H, V, L0); shape (..., 2, 3)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ttb = p.Tn * p.TBn * p.F
        # (V/T - V_B/T_B) / w = L0 H g / (T T_B)
        dvt = p.L0 * p.Hn * p.g / ttb
        # (H / w) (1/T - 1/T_B) = -H L0 q / (T T_B (T + T_B))
        cross = -p.Hn * p.L0 * p.qn / (ttb * (p.Tn + p.TBn))
        dx_dh = p.L0 * p.inv_ea + p.xc / p.H - dvt
        dz_dv = p.L0 * p.inv_ea + dvt
        dx_dl = p.H * p.inv_ea + p.H / p.TB
        dz_dl = p.VB * p.inv_ea + p.VB / p.TB
    jac = np.empty((*p.H.shape, 2, 3))
    jac[..., 0, 0] = dx_dh
    jac[..., 0, 1] = cross
    jac[..., 0, 2] = dx_dl
    jac[..., 1, 0] = cross
    jac[..., 1, 1] = dz_dv
    jac[..., 1, 2] = dz_dl
    return jac


def catenary_jacobian(
    H: ArrayLike,
    V: ArrayLike,
    L0: ArrayLike,
    w: ArrayLike,
    EA: ArrayLike,
    *,
    with_length: bool = False,
) -> FloatArray:
    """Analytic partial derivatives of :func:`catenary_endpoint`.

    Parameters
    ----------
    H, V, L0, w, EA : array_like, broadcastable
        As in :func:`catenary_endpoint` (H > 0).
    with_length : bool
        Also return the column d(x, z)/dL0.

    Returns
    -------
    ndarray, shape (..., 2, 2) or (..., 2, 3)
        ``[[dx/dH, dx/dV(, dx/dL0)], [dz/dH, dz/dV(, dz/dL0)]]``; x, z in m, forces in N.

    Notes
    -----
    Differentiating Irvine's equations (T = hypot(H, V), T_B = hypot(H, V_B)):

    * dx/dH = L0/EA + (1/w)[asinh(V/H) - asinh(V_B/H)] - (1/w)[V/T - V_B/T_B]
    * dx/dV = dz/dH = (H/w)[1/T - 1/T_B] = -H L0 q / (T T_B (T + T_B))
    * dz/dV = L0/EA + (1/w)[V/T - V_B/T_B],   (1/w)[V/T - V_B/T_B] = L0 H g / (T T_B)
    * dx/dL0 = H/EA + H/T_B,   dz/dL0 = V_B/EA + V_B/T_B

    with q and g as in :func:`catenary_endpoint`; every w-quotient is cancelled
    analytically, so w = 0 is allowed. The 2x2 block is symmetric (x, z derive from the
    complementary energy).
    """
    Ha, Va, L0a, wa, EAa = (_arr(v, n) for v, n in
                            ((H, "H"), (V, "V"), (L0, "L0"), (w, "w"), (EA, "EA")))
    _validate_catenary(Ha, L0a, wa, EAa)
    if (Ha <= 0).any():
        raise CableModelError("catenary_jacobian needs H > 0 (dx/dH is unbounded at H = 0)")
    jac = _jacobian_from_parts(_parts(Ha, Va, L0a, wa, EAa))
    return jac if with_length else jac[..., :2]


@dataclass(frozen=True)
class CatenaryInfo:
    """Convergence report of :func:`solve_catenary`.

    Attributes
    ----------
    iterations : int
        Newton iterations taken (0 for closed-form cases).
    residual : float
        Final ``|(x, z) - target| / max(chord, L0)``, dimensionless.
    """

    iterations: int
    residual: float


@dataclass(frozen=True)
class SagSolution:
    """Result of :func:`sagging_cable_length`.

    Attributes
    ----------
    H, V : float
        Tension components at the platform end M (see module docstring), N.
    unstrained_length : float
        L0, m.
    direction : ndarray, shape (2,)
        Unit vector (horizontal, vertical) along which the cable pulls the platform at M,
        i.e. ``-(H, V) / tau`` (from M back along the tangent towards B); the straight-cable
        value is ``-(x, z) / chord``.
    chord_direction : ndarray, shape (2,)
        ``-(x, z) / chord`` for comparison.
    iterations : int
        Newton iterations.
    residual : float
        Final scaled residual (spans / chord, tension / tau).
    """

    H: float
    V: float
    unstrained_length: float
    direction: FloatArray
    chord_direction: FloatArray
    iterations: int
    residual: float


_TINY_FORCE = 1e-305  # N; end forces below this are near-subnormal and lose digits


def _scalar(value: float, name: str) -> float:
    out = float(value)
    if np.isnan(out):
        raise CableModelError(f"{name} is NaN; pass a number")
    return out


def _span_and_cable(x: float, z: float, w: float, EA: float
                    ) -> tuple[float, float, float, float]:
    """Validated scalars of a catenary problem: span x >= 0, rise z, weight w >= 0, EA > 0."""
    x, z, w, EA = _scalar(x, "x"), _scalar(z, "z"), _scalar(w, "w"), _scalar(EA, "EA")
    if x < 0 or not np.isfinite(x) or not np.isfinite(z):
        raise CableModelError(f"x must be finite and >= 0 m and z finite (got x={x}, z={z})")
    if w < 0 or not np.isfinite(w):
        raise CableModelError(f"w must be finite and >= 0 N/m (got {w})")
    if not EA > 0:
        raise CableModelError(f"EA must be > 0 N (got {EA})")
    return x, z, w, EA


def _vertical_solve(z: float, L0: float, w: float, EA: float) -> tuple[float, float]:
    """x = 0: H = 0 and z = L0 q / (2 EA) + sign(z) L0 for a taut vertical cable."""
    if z == 0.0:
        raise CableModelError("x = z = 0: the cable has no chord; nothing to solve")
    sigma = 1.0 if z > 0 else -1.0
    if not np.isfinite(EA):
        if z != sigma * L0:
            raise CableModelError(
                f"inextensible vertical cable: L0 = {L0:.6g} m must equal |z| = {abs(z):.6g} m"
            )
        raise CableModelError("inextensible vertical cable of exact length: tension undetermined")
    q = 2.0 * EA * (z - sigma * L0) / L0
    V = 0.5 * (q + w * L0)
    VB = V - w * L0
    if sigma * V <= 0 or sigma * VB <= 0:
        raise CableModelError(
            f"vertical cable of unstrained length {L0:.6g} m is slack over |z| = {abs(z):.6g} m"
            " (it would fold); shorten it or give it a horizontal span"
        )
    return 0.0, V


@overload
def solve_catenary(
    x: float, z: float, L0: float, w: float, EA: float,
    guess: tuple[float, float] | None = ..., *, tol: float = ..., max_iter: int = ...,
    full_output: Literal[False] = ...,
) -> tuple[float, float]: ...


@overload
def solve_catenary(
    x: float, z: float, L0: float, w: float, EA: float,
    guess: tuple[float, float] | None = ..., *, tol: float = ..., max_iter: int = ...,
    full_output: Literal[True],
) -> tuple[float, float, CatenaryInfo]: ...


def solve_catenary(
    x: float,
    z: float,
    L0: float,
    w: float,
    EA: float,
    guess: tuple[float, float] | None = None,
    *,
    tol: float = 1e-14,
    max_iter: int = 100,
    full_output: bool = False,
) -> tuple[float, float] | tuple[float, float, CatenaryInfo]:
    """End forces of an elastic catenary of given span and unstrained length.

    Parameters
    ----------
    x : float
        Horizontal span B -> M, m (>= 0).
    z : float
        Vertical rise of M above B, m (either sign).
    L0 : float
        Unstrained length, m (> 0).
    w : float
        Weight per length, N/m (>= 0).
    EA : float
        Axial stiffness, N (> 0, inf = inextensible).
    guess : (float, float), optional
        Starting (H, V), N. Default: the better (smaller residual) of the straight elastic
        cable (tau = EA (chord - L0) / L0 along the chord, plus half the weight on V) and
        the Peyrot & Goulois (1979) catenary estimate.
    tol : float
        Convergence threshold on ``|residual| / max(chord, L0)``.
    max_iter : int
        Newton iteration limit.
    full_output : bool
        Also return a :class:`CatenaryInfo` (iterations, residual).

    Returns
    -------
    H, V : float
        Tension components at M, N (H > 0).
    info : CatenaryInfo
        Only with ``full_output=True``.

    Raises
    ------
    CableModelError
        If no equilibrium exists (inextensible cable shorter than the chord, weightless
        cable not stretched over the chord, slack vertical cable) or Newton fails.

    Notes
    -----
    Damped Newton with the analytic Jacobian (:func:`catenary_jacobian`) and a backtracking
    line search on the residual norm, keeping H > 0. Forces are scaled by the magnitude of
    the starting guess, so a nearly weightless slack cable (H ~ w L0 ~ 1e-300 N) is solved
    as well as a taut one.
    """
    x, z, w, EA = _span_and_cable(x, z, w, EA)
    L0 = _scalar(L0, "L0")
    if not (L0 > 0 and np.isfinite(L0)):
        raise CableModelError(f"L0 must be finite and > 0 m (got {L0})")
    chord = float(np.hypot(x, z))
    if x == 0.0:
        H, V = _vertical_solve(z, L0, w, EA)
        info = CatenaryInfo(iterations=0, residual=0.0)
        return (H, V, info) if full_output else (H, V)
    if not np.isfinite(EA) and chord >= L0:
        raise CableModelError(
            f"cable too short: an inextensible cable of L0 = {L0:.9g} m cannot span the chord"
            f" {chord:.9g} m with any finite tension; lengthen it or give it a finite EA"
        )
    if w == 0.0 and chord <= L0:
        raise CableModelError(
            f"a weightless cable with L0 = {L0:.9g} m >= chord {chord:.9g} m is slack: no"
            " tension holds it; shorten it or give it weight (w > 0)"
        )
    lref = max(chord, L0)
    target = np.array([x, z])

    candidates: list[tuple[float, float]] = []
    if guess is not None:
        candidates.append((float(guess[0]), float(guess[1])))
    else:
        if chord > L0 and np.isfinite(EA):
            t0 = EA * (chord - L0) / L0
            candidates.append((t0 * x / chord, t0 * z / chord + 0.5 * w * L0))
        if w > 0:
            ratio = (L0 * L0 - z * z) / (x * x) - 1.0
            lam = float(np.sqrt(3.0 * ratio)) if chord < L0 and ratio > 0 else 0.2
            lam = max(lam, 1e-6)
            candidates.append((w * x / (2.0 * lam), 0.5 * w * (z / np.tanh(lam) + L0)))
    candidates = [c for c in candidates if np.isfinite(c).all()]
    if guess is None and all(c[0] < _TINY_FORCE for c in candidates):
        raise CableModelError(
            f"w = {w:.3g} N/m is too small to resolve the tension of a slack cable"
            f" (L0 = {L0:.9g} m >= chord {chord:.9g} m): the end forces, ~w L0, would be"
            " subnormal; treat the cable as weightless and shorten it, or use a larger w"
        )
    candidates = [c for c in candidates if c[0] > 0]
    if not candidates:
        raise CableModelError("no usable starting guess (need H > 0); pass guess=(H, V)")

    def residual(y: FloatArray, scale: float) -> FloatArray:
        p = _parts(np.float64(y[0]), np.float64(y[1]), np.float64(L0),
                   np.float64(w / scale), np.float64(EA / scale))
        xe, ze = _endpoint_from_parts(p)
        return (np.array([float(xe), float(ze)]) - target) / lref

    # Pick the best starting point; scale forces by its magnitude.
    best = None
    for cand in candidates:
        scale = float(np.hypot(*cand))
        y0 = np.array(cand) / scale
        r0 = residual(y0, scale)
        norm0 = float(np.linalg.norm(r0))
        if np.isfinite(norm0) and (best is None or norm0 < best[0]):
            best = (norm0, y0, scale)
    if best is None:
        raise CableModelError("starting guess gives a non-finite residual; pass guess=(H, V)")
    _, y, scale = best
    w_s, ea_s = w / scale, EA / scale

    def res_jac(yv: FloatArray) -> tuple[FloatArray, FloatArray]:
        p = _parts(np.float64(yv[0]), np.float64(yv[1]), np.float64(L0), np.float64(w_s),
                   np.float64(ea_s))
        xe, ze = _endpoint_from_parts(p)
        jac = _jacobian_from_parts(p)[:2, :2] / lref
        return (np.array([float(xe), float(ze)]) - target) / lref, jac

    y, iterations, norm = _damped_newton(res_jac, y, tol, max_iter, positive=(0,),
                                         what="solve_catenary")
    H, V = float(y[0] * scale), float(y[1] * scale)
    info = CatenaryInfo(iterations=iterations, residual=norm)
    return (H, V, info) if full_output else (H, V)


def _damped_newton(
    res_jac: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
    y: FloatArray,
    tol: float,
    max_iter: int,
    positive: tuple[int, ...],
    what: str,
) -> tuple[FloatArray, int, float]:
    """Newton with backtracking on |r|; components in ``positive`` stay > 0."""
    r, jac = res_jac(y)
    norm = float(np.linalg.norm(r))
    for iteration in range(1, max_iter + 1):
        if norm <= tol:
            return y, iteration - 1, norm
        try:
            step = np.linalg.solve(jac, -r)
        except np.linalg.LinAlgError as exc:
            raise CableModelError(f"{what}: singular Jacobian at iterate {y}") from exc
        alpha = 1.0
        for idx in positive:
            if y[idx] + step[idx] <= 0:
                alpha = min(alpha, 0.5 * y[idx] / -step[idx])
        accepted = False
        while alpha > 1e-12:
            trial = y + alpha * step
            r_t, jac_t = res_jac(trial)
            norm_t = float(np.linalg.norm(r_t))
            if np.isfinite(norm_t) and norm_t <= (1.0 - 1e-4 * alpha) * norm:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            if norm <= 1e3 * tol:  # rounding floor reached
                return y, iteration - 1, norm
            raise CableModelError(
                f"{what}: line search failed after {iteration} iterations (residual {norm:.3g});"
                " the cable configuration may have no equilibrium"
            )
        small_step = float(np.linalg.norm(alpha * step)) <= 1e-15 * float(np.linalg.norm(y))
        y, r, jac, norm = trial, r_t, jac_t, norm_t
        if small_step and norm <= 1e3 * tol:
            return y, iteration, norm
    if norm <= tol:
        return y, max_iter, norm
    raise CableModelError(
        f"{what}: no convergence in {max_iter} iterations (residual {norm:.3g})"
    )


def sagging_cable_length(
    x: float,
    z: float,
    tension: float,
    w: float,
    EA: float,
    *,
    guess: tuple[float, float, float] | None = None,
    tol: float = 1e-14,
    max_iter: int = 100,
) -> SagSolution:
    """Unstrained length and end forces of a sagging cable with given platform tension.

    Solves the elastic version of seed 001 paper 1 Eq. (36): unknowns (H, V, L0), equations
    ``x(H, V, L0) = x``, ``z(H, V, L0) = z`` (:func:`catenary_endpoint`) and
    ``hypot(H, V) = tau`` (paper 1 Eq. (35)).

    Parameters
    ----------
    x : float
        Horizontal span B -> M, m (>= 0).
    z : float
        Vertical rise of M above B, m.
    tension : float
        Tension magnitude tau at the platform end M (from the tension distribution), N (> 0).
    w : float
        Weight per length rho_L g, N/m (>= 0).
    EA : float
        Axial stiffness, N (inf = inextensible, exactly paper 1 Eq. (36)).
    guess : (H, V, L0), optional
        Starting point; default the straight elastic cable (H, V) = tau (x, z) / chord,
        L0 = chord / (1 + tau / EA).
    tol, max_iter : float, int
        Newton stopping rule on the scaled residual and iteration limit.

    Returns
    -------
    SagSolution
        H, V (N), unstrained_length (m), the pull direction at M (shape (2,)), the chord
        direction, iterations and residual.

    Raises
    ------
    CableModelError
        Bad inputs, a vertical cable that cannot carry its own weight with this tension,
        or no Newton convergence (tension too low to lift the cable over the span).

    Notes
    -----
    Newton on the scaled unknowns (H/tau, V/tau, L0/chord) with the analytic 3x3 Jacobian
    (the extra row is (H/tau, V/tau, 0)) and backtracking; H is kept > 0. For x = 0 the
    vertical cable is solved in closed form: H = 0, V = sign(z) tau and
    ``|z| = L0 (1 + tau/EA) - sign(z) w L0^2 / (2 EA)``.
    """
    x, z, w, EA = _span_and_cable(x, z, w, EA)
    tau = _scalar(tension, "tension")
    if not (tau > 0 and np.isfinite(tau)):
        raise CableModelError(f"tension must be finite and > 0 N (got {tau})")
    chord = float(np.hypot(x, z))
    if chord == 0.0:
        raise CableModelError("x = z = 0: the cable has no chord; nothing to solve")
    chord_dir = -np.array([x, z]) / chord
    inv_ea = 1.0 / EA

    if x == 0.0:
        sigma = 1.0 if z > 0 else -1.0
        a = 1.0 + tau * inv_ea
        disc = a * a - 2.0 * sigma * w * abs(z) * inv_ea
        if disc < 0:
            raise CableModelError(
                f"vertical cable: tension {tau:.6g} N cannot hold the cable up over {z:.6g} m"
            )
        L0 = 2.0 * abs(z) / (a + float(np.sqrt(disc)))
        if sigma > 0 and tau - w * L0 <= 0:
            raise CableModelError(
                f"vertical cable: tension {tau:.6g} N at the top is below its weight "
                f"{w * L0:.6g} N"
            )
        return SagSolution(H=0.0, V=sigma * tau, unstrained_length=L0,
                           direction=np.array([0.0, -sigma]), chord_direction=chord_dir,
                           iterations=0, residual=0.0)

    if guess is None:
        y0 = np.array([x / chord, z / chord, 1.0 / (1.0 + tau * inv_ea)])
    else:
        y0 = np.array([guess[0] / tau, guess[1] / tau, guess[2] / chord])
    def res_jac(y: FloatArray) -> tuple[FloatArray, FloatArray]:
        H, V, L0 = y[0] * tau, y[1] * tau, y[2] * chord
        p = _parts(np.float64(H), np.float64(V), np.float64(L0), np.float64(w),
                   np.float64(EA))
        xe, ze = _endpoint_from_parts(p)
        jac_xz = _jacobian_from_parts(p)
        t = float(p.T)
        r = np.array([(float(xe) - x) / chord, (float(ze) - z) / chord, t / tau - 1.0])
        jac = np.empty((3, 3))
        jac[:2, :2] = jac_xz[:, :2] * (tau / chord)
        jac[:2, 2] = jac_xz[:, 2]
        jac[2] = [H / t, V / t, 0.0]
        return r, jac

    try:
        y, iterations, norm = _damped_newton(res_jac, y0, tol, max_iter, positive=(0, 2),
                                             what="sagging_cable_length")
    except CableModelError as exc:
        raise CableModelError(
            f"{exc}. The platform-end tension {tau:.6g} N is probably too low to hold a cable"
            f" of {w:.6g} N/m over span x = {x:.6g} m, z = {z:.6g} m (no catenary joins both"
            " ends); raise the tension or pass guess=(H, V, L0)"
        ) from exc
    H, V, L0 = float(y[0] * tau), float(y[1] * tau), float(y[2] * chord)
    t = float(np.hypot(H, V))
    return SagSolution(H=H, V=V, unstrained_length=L0, direction=-np.array([H, V]) / t,
                       chord_direction=chord_dir, iterations=iterations, residual=norm)


def sag_lengths(
    anchors: ArrayLike,
    attach_world: ArrayLike,
    tensions: ArrayLike,
    linear_density: ArrayLike,
    stiffness: ArrayLike,
    g: float = 9.81,
) -> tuple[FloatArray, FloatArray]:
    """Unstrained lengths and platform-end directions of m sagging cables (3-D).

    Parameters
    ----------
    anchors : array_like, shape (m, 3)
        Frame exit points B_i in the base frame, m.
    attach_world : array_like, shape (m, 3)
        Platform attachment points M_i in the base frame, m.
    tensions : array_like, shape (m,)
        Tension magnitude at each platform attachment, N (> 0).
    linear_density : array_like, shape (m,) or scalar
        rho_L, kg/m.
    stiffness : array_like, shape (m,) or scalar
        EA, N (inf = inextensible).
    g : float
        Gravity magnitude, m/s^2; gravity acts along -z of the base frame.

    Returns
    -------
    unstrained_lengths : ndarray, shape (m,)
        L0_i, m (what the winch must pay out, before pulley/drum terms).
    end_directions : ndarray, shape (m, 3)
        Unit vectors along which each cable pulls the platform at M_i (from M_i towards the
        exit point along the cable tangent), the sag-corrected u_i of
        :mod:`cdpr.kinematics`.

    Notes
    -----
    Each chord d = M - B is split into the horizontal span x = |d_xy| with unit e_h and
    the rise z = d_z; :func:`sagging_cable_length` gives (H, V, L0) and the 3-D direction
    is ``-(H e_h + V e_z) / tau``.
    """
    a = _arr(anchors, "anchors")
    m_pts = _arr(attach_world, "attach_world")
    if a.ndim != 2 or a.shape[1] != 3 or m_pts.shape != a.shape:
        raise CableModelError(
            f"anchors and attach_world must both have shape (m, 3); got {a.shape}, {m_pts.shape}"
        )
    n = a.shape[0]
    tau = np.broadcast_to(_arr(tensions, "tensions"), (n,))
    rho = np.broadcast_to(_arr(linear_density, "linear_density"), (n,))
    ea = np.broadcast_to(_arr(stiffness, "stiffness"), (n,))
    _check_nonneg_finite(rho, "linear_density", "kg/m")
    if not (np.isfinite(g) and g >= 0):
        raise CableModelError(f"g must be finite and >= 0 m/s^2 (got {g})")
    lengths = np.empty(n)
    directions = np.empty((n, 3))
    for i in range(n):
        d = m_pts[i] - a[i]
        x = float(np.hypot(d[0], d[1]))
        e_h = d[:2] / x if x > 0 else np.zeros(2)
        try:
            sol = sagging_cable_length(x, float(d[2]), float(tau[i]), float(rho[i] * g),
                                       float(ea[i]))
        except CableModelError as exc:
            raise CableModelError(f"cable {i}: {exc}") from exc
        lengths[i] = sol.unstrained_length
        directions[i, :2] = sol.direction[0] * e_h
        directions[i, 2] = sol.direction[1]
    return lengths, directions
