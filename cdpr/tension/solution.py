"""Result type and shared plumbing of the tension-distribution methods.

Every method in :mod:`cdpr.tension` solves the same problem: find cable tensions
``tau`` (m,) [N] with ``A @ tau = w`` and ``tau_min <= tau <= tau_max``, where ``A``
(n, m) is the structure (wrench) matrix and ``w`` (n,) the wrench [N, N·m] that the
cables must exert on the platform.

The rules shared by all methods live here:

* a method never returns a tension outside ``[tau_min, tau_max]``;
* a method's answer is *feasible* when, after clipping it to the bounds (which only
  removes round-off sized excursions of a correct answer), its residual
  ``||A tau - w||_2`` is at most ``FEASIBILITY_RTOL * max(1, ||w||_2)``;
* when the method's answer is not feasible (out of bounds, solver failure, no
  admissible distribution), the returned tensions are the *nearest admissible
  tensions*: the bounded least-squares solution ``argmin ||A tau - w||`` subject to
  the bounds (``scipy.optimize.lsq_linear``), and the residual is that one's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from time import perf_counter
from typing import Final, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import lsq_linear

FloatArray = NDArray[np.float64]

FEASIBILITY_RTOL: Final[float] = 1e-6
"""Relative residual tolerance: feasible iff ``||A tau - w|| <= RTOL * max(1, ||w||)``."""

BOUND_RTOL: Final[float] = 1e-9
"""Relative bound tolerance: excursions beyond the bounds smaller than
``BOUND_RTOL * max(1, max|tau_max|, max|tau_min|)`` count as round-off (no ``raw`` kept)."""

METHODS: Final[tuple[str, ...]] = ("closed-form", "improved-closed-form", "qp", "lp")
"""Names of the tension-distribution methods, accepted by ``cdpr.tension.distribute``."""

DEFAULT_METHOD: Final[str] = "qp"

FEASIBLE: Final[str] = "feasible"
INFEASIBLE: Final[str] = "infeasible"


@dataclass(frozen=True, slots=True)
class TensionSolution:
    """Cable tensions chosen by one method for one wrench.

    Attributes
    ----------
    tensions : ndarray, shape (m,)
        Cable tensions [N]. Always inside ``[tau_min, tau_max]``, whatever the status.
        Read-only.
    feasible : bool
        True when the returned ``tensions`` exert ``w`` (residual within tolerance): a
        statement about the answer, so it is also True when a closed-form method left the
        bounds on a feasible problem and the nearest-admissible fallback found an exact
        admissible distribution (``raw`` then holds the method's own answer). When False,
        no admissible distribution exerts ``w`` and ``tensions`` are the nearest
        admissible ones (bounded least squares).
    status : str
        ``"feasible"`` or ``"infeasible"`` (mirrors ``feasible``).
    residual : float
        ``||A @ tensions - w||_2`` [N and N·m mixed, as in ``w``].
    method : str
        Name of the method that produced the answer (one of ``cdpr.tension.METHODS``).
    solve_time_s : float
        Wall time of the call [s], fallback included.
    raw : ndarray, shape (m,), or None
        The method's unclamped answer when it left the bounds (diagnostics), else None.
    """

    tensions: FloatArray
    feasible: bool
    status: str
    residual: float
    method: str
    solve_time_s: float
    raw: FloatArray | None = None


def unknown_method(method: str) -> ValueError:
    """The error for a method name not in :data:`METHODS`."""
    return ValueError(f"unknown tension method {method!r}; choose one of {', '.join(METHODS)}")


def residual_tolerance(w: FloatArray) -> float:
    """Absolute residual tolerance for wrench ``w`` (n,): ``FEASIBILITY_RTOL * max(1, ||w||)``.

    The norm is taken without overflow (``w.dot(w)`` is inf for entries ~1e160 and up, which
    made every answer "feasible"); a non-finite ``w`` gets tolerance 0 (nothing is feasible).
    """
    norm = math.hypot(*w.tolist())
    return FEASIBILITY_RTOL * max(1.0, norm) if math.isfinite(norm) else 0.0


class Box(NamedTuple):
    """Validated tension bounds of m cables (computed once per robot by the distributor).

    Attributes
    ----------
    lo, hi : ndarray, shape (m,)
        Lower and upper tension bounds [N], finite, ``lo <= hi``.
    mid : ndarray, shape (m,)
        Mid-range tensions ``(lo + hi) / 2`` [N].
    btol : float
        Bound tolerance [N]: ``BOUND_RTOL * max(1, max|lo|, max|hi|)``.
    """

    lo: FloatArray
    hi: FloatArray
    mid: FloatArray
    btol: float


def make_box(tau_min: ArrayLike, tau_max: ArrayLike, m: int) -> Box:
    """Validate tension bounds for m cables (cached: repeated bounds cost ~2 us).

    Parameters
    ----------
    tau_min, tau_max : float or array_like, shape (m,)
        Tension bounds [N]; scalars apply to every cable.
    m : int
        Number of cables.

    Returns
    -------
    Box
        Read-only bound arrays (shared between calls with equal bounds).

    Raises
    ------
    ValueError
        Wrong shape, non-finite bound or ``tau_min > tau_max``.
    """
    lo = np.asarray(tau_min, dtype=np.float64)
    hi = np.asarray(tau_max, dtype=np.float64)
    return _make_box(lo.tobytes(), lo.shape, hi.tobytes(), hi.shape, m)


@lru_cache(maxsize=64)
def _make_box(lo_bytes: bytes, lo_shape: tuple[int, ...], hi_bytes: bytes,
              hi_shape: tuple[int, ...], m: int) -> Box:
    lo = np.frombuffer(lo_bytes, dtype=np.float64).reshape(lo_shape)
    hi = np.frombuffer(hi_bytes, dtype=np.float64).reshape(hi_shape)
    if lo.shape not in ((), (1,), (m,)) or hi.shape not in ((), (1,), (m,)):
        raise ValueError(
            f"tau_min and tau_max must be scalars or ({m},); got {lo.shape} and {hi.shape}"
        )
    lo = np.broadcast_to(lo, (m,)).copy()
    hi = np.broadcast_to(hi, (m,)).copy()
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError("tau_min and tau_max must be finite (got NaN or inf)")
    if (lo > hi).any():
        raise ValueError(f"tau_min must be <= tau_max for every cable (got {lo} and {hi})")
    btol = BOUND_RTOL * max(1.0, float(np.abs(lo).max(initial=0.0)),
                            float(np.abs(hi).max(initial=0.0)))
    mid = 0.5 * (lo + hi)
    for arr in (lo, hi, mid):
        arr.flags.writeable = False
    return Box(lo, hi, mid, btol)


def as_problem(A: ArrayLike, w: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``A`` (n, m) and ``w`` (n,) as float64 arrays; shapes checked, values not.

    Non-finite values are caught on the (slow) fallback path, see :func:`finish`.
    """
    A = np.asarray(A, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if A.ndim != 2 or w.shape != (A.shape[0],):
        raise ValueError(f"A must be (n, m) and w (n,); got A {A.shape} and w {w.shape}")
    return A, w


def prepare(
    A: ArrayLike, w: ArrayLike, tau_min: ArrayLike, tau_max: ArrayLike
) -> tuple[FloatArray, FloatArray, Box]:
    """Check a problem: returns ``A`` (n, m), ``w`` (n,) as float64 and the :class:`Box`."""
    A, w = as_problem(A, w)
    return A, w, make_box(tau_min, tau_max, A.shape[1])


def _check_finite(A: FloatArray, w: FloatArray) -> None:
    if not (np.isfinite(A).all() and np.isfinite(w).all()):
        raise ValueError("A and w must be finite (got NaN or inf)")


def nearest_admissible(A: FloatArray, w: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Nearest admissible tensions: ``argmin ||A tau - w||_2`` s.t. ``lo <= tau <= hi``.

    Bounded least squares by ``scipy.optimize.lsq_linear(method="bvls")`` (active set,
    exact; ~0.15 ms for 6x8 against ~3 ms for the default "trf", same optimum).
    Cables with ``lo == hi`` (zero-width bounds, which ``lsq_linear`` rejects) are held
    at their bound and moved to the right-hand side.

    Parameters
    ----------
    A : ndarray, shape (n, m)
        Structure matrix.
    w : ndarray, shape (n,)
        Wrench [N, N·m].
    lo, hi : ndarray, shape (m,)
        Tension bounds [N], ``lo <= hi``.

    Returns
    -------
    ndarray, shape (m,)
        Tensions [N] inside ``[lo, hi]``.

    Raises
    ------
    ValueError
        Non-finite ``A`` or ``w``.
    """
    _check_finite(A, w)
    tau = 0.5 * (lo + hi)
    btol = BOUND_RTOL * max(1.0, float(np.abs(lo).max(initial=0.0)),
                            float(np.abs(hi).max(initial=0.0)))
    free = hi - lo > btol
    if not free.any():
        return np.clip(tau, lo, hi)
    if free.all():
        Af, rhs, lof, hif = A, w, lo, hi
    else:
        Af = A[:, free]
        rhs = w - A[:, ~free] @ tau[~free]
        lof, hif = lo[free], hi[free]
    try:
        x = lsq_linear(Af, rhs, bounds=(lof, hif), method="bvls").x
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - defensive
        x = lsq_linear(Af, rhs, bounds=(lof, hif), method="trf").x
    if np.isfinite(x).all():
        tau[free] = x
    return np.clip(tau, lo, hi)


def finish(
    A: FloatArray,
    w: FloatArray,
    box: Box,
    candidate: FloatArray | None,
    method: str,
    t0: float,
    raw: FloatArray | None = None,
) -> TensionSolution:
    """Turn a method's candidate into a :class:`TensionSolution` (clip, check, fall back).

    The candidate is clipped to the bounds (NaN stays NaN); it is feasible when the
    clipped tensions' residual is within :func:`residual_tolerance`. Otherwise the
    result holds the nearest admissible tensions (feasible when their residual is within
    the tolerance) and, when the candidate left the bounds by more than ``box.btol``, the
    candidate as ``raw``.

    Parameters
    ----------
    A : ndarray, shape (n, m)
    w : ndarray, shape (n,)
    box : Box
        Validated bounds.
    candidate : ndarray, shape (m,), or None
        The method's answer [N]; None when the method failed outright.
    method : str
        Method name stored in the result.
    t0 : float
        ``time.perf_counter()`` at the start of the call.
    raw : ndarray or None
        Unclamped answer to keep for diagnostics when ``candidate`` is None.

    Raises
    ------
    ValueError
        Non-finite ``A`` or ``w`` (detected on the fallback path only).
    """
    lo, hi = box.lo, box.hi
    tol = residual_tolerance(w)
    if candidate is not None:
        tau = np.minimum(np.maximum(candidate, lo), hi)
        r = A.dot(tau) - w
        res = math.sqrt(r.dot(r))
        if res <= tol:
            tau.flags.writeable = False
            return TensionSolution(tau, True, FEASIBLE, res, method, perf_counter() - t0, None)
        if ((candidate < lo - box.btol) | (candidate > hi + box.btol)).any():
            raw = candidate
    tau = nearest_admissible(A, w, lo, hi)
    r = A.dot(tau) - w
    res = math.sqrt(r.dot(r))
    tau.flags.writeable = False
    if raw is not None:
        raw = np.array(raw, dtype=np.float64)
        raw.flags.writeable = False
    ok = res <= tol
    return TensionSolution(tau, ok, FEASIBLE if ok else INFEASIBLE, res, method,
                           perf_counter() - t0, raw)
