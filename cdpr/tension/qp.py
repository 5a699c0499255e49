"""Quadratic-programming tension distribution (the default method).

Problem (full form, m variables)::

    minimise    ||tau - tau_mid||^2 + c ||tau - tau_prev||^2
    subject to  A tau = w,   tau_min <= tau <= tau_max

with ``tau_mid = (tau_min + tau_max) / 2`` (the closed-form reference of Pott,
Bruckmann & Mikelsons 2009, seed 001 paper 3 Eq. (21)) and a continuity term towards
the previous tick's tensions (``c`` = ``continuity``, used only when ``previous`` is
given). Its minimiser is the projection of ``t* = (tau_mid + c tau_prev) / (1 + c)``
onto the admissible set, so it is solved as ``min 1/2 tau^T tau - t*^T tau``.

Seed 000 (Song, Xiao, Li, Zhang, Xue & Li 2023, "Modeling and control strategy of a
haptic interactive robot based on a cable-driven parallel mechanism", Sec. 4.2,
Eqs. (23)-(26)) writes the same problem in null-space form
``tau = A^+ w + Null(A) lambda`` with ``lambda`` in R^r (r = m - n = 2 for 6x8) and the
bounds as ``tau_max - F_s >= Null(A) lambda >= tau_min - F_s`` (Eq. (26)); its
objective (``min F_g``, the null-space part) keeps tensions near the least-norm
``A^+ w`` instead of mid-range, so only its parametrisation is borrowed here. Both forms
were timed on the 6x8 test robot (dev box, median per call, ``timeit``):

===============================================  ===========
full form, ``qpsolvers.solve_qp(solver="daqp")``      48 us
null-space form (QR of A^T + 2-var QP), qpsolvers    182 us
full form, ``daqp.solve`` called directly             16 us
null-space form, ``daqp.solve`` called directly      143 us
===============================================  ===========

The null-space basis (QR/SVD of a 6x8 matrix, ~30-50 us in numpy) costs more than
the whole full-form solve, so the full form is used. ``qpsolvers.solve_qp`` spends
~30 us building and checking its ``Problem``; when DAQP is available this module
therefore calls ``daqp.solve`` itself with the exact arrays qpsolvers' DAQP interface
would build (bounds as DAQP's simple bounds, ``A tau = w`` as rows with sense 5 =
immutable active equality): ~17 us for the solver call, ~43 us median per call
end-to-end through ``distribute`` (validation, clipping, residual check, result; ~46-60 us
with the continuity term), against ~52 us for the bare ``qpsolvers.solve_qp`` call with
DAQP and ~91 us with quadprog. (The dev box is shared and slow: every small numpy call
costs 1-3 us there and a 6x6 ``np.linalg.solve`` ~12 us.) Without DAQP the module uses
``qpsolvers.solve_qp(..., solver="quadprog")``. A solver failure (infeasible problem,
``None``) gives an infeasible result with the nearest admissible tensions (~0.25 ms
extra for the bounded least squares).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from ctypes import c_int
from functools import lru_cache
from time import perf_counter
from typing import Final

import numpy as np
import qpsolvers
from numpy.typing import ArrayLike

from cdpr.tension.solution import (
    FEASIBILITY_RTOL,
    FEASIBLE,
    Box,
    FloatArray,
    TensionSolution,
    finish,
    prepare,
)

METHOD = "qp"

SOLVER: Final[str] = "daqp" if "daqp" in qpsolvers.available_solvers else "quadprog"
"""qpsolvers backend: "daqp" when installed, else "quadprog"."""

DEFAULT_CONTINUITY: Final[float] = 1.0

if SOLVER == "daqp":
    import daqp as _daqp
else:  # pragma: no cover - depends on the environment
    _daqp = None


@lru_cache(maxsize=16)
def _eye(m: int) -> FloatArray:
    return np.eye(m)  # DAQP needs writable buffers; it does not modify them


@lru_cache(maxsize=16)
def _sense(m: int, n: int) -> np.ndarray:
    sense = np.zeros(m + n, dtype=c_int)
    sense[m:] = 5  # DAQP: ACTIVE | IMMUTABLE -> equality row (not modified by daqp.solve)
    return sense


def _solve_daqp(A: FloatArray, w: FloatArray, lo: FloatArray, hi: FloatArray,
                target: FloatArray) -> FloatArray | None:
    n, m = A.shape
    x, _, exitflag, _ = _daqp.solve(
        _eye(m), -target, A if A.flags.c_contiguous else np.ascontiguousarray(A),
        np.concatenate((hi, w)), np.concatenate((lo, w)), _sense(m, n),
    )
    return x if exitflag > 0 else None


def _solve_qpsolvers(A: FloatArray, w: FloatArray, lo: FloatArray, hi: FloatArray,
                     target: FloatArray) -> FloatArray | None:
    try:
        return qpsolvers.solve_qp(_eye(A.shape[1]), -target, A=A, b=w, lb=lo, ub=hi,
                                  solver=SOLVER)
    except (ValueError, np.linalg.LinAlgError):
        return None


def qp(
    A: ArrayLike,
    w: ArrayLike,
    tau_min: ArrayLike,
    tau_max: ArrayLike,
    previous: ArrayLike | None = None,
    continuity: float = DEFAULT_CONTINUITY,
) -> TensionSolution:
    """Tensions closest to mid-range (and to ``previous``) that exert ``w`` within bounds.

    Parameters
    ----------
    A : array_like, shape (n, m)
        Structure matrix, column i = wrench of a unit tension in cable i.
    w : array_like, shape (n,)
        Wrench the cables must exert on the platform [N, N·m].
    tau_min, tau_max : float or array_like, shape (m,)
        Tension bounds [N].
    previous : array_like, shape (m,), optional
        Previous tick's tensions [N] for the continuity term; None disables it.
    continuity : float
        Weight ``c >= 0`` of ``||tau - previous||^2`` relative to ``||tau - tau_mid||^2``.

    Returns
    -------
    TensionSolution
        ``method == "qp"``; infeasible (nearest admissible tensions) when the solver
        finds no admissible distribution.

    Raises
    ------
    ValueError
        Wrong shapes, bad bounds, negative continuity, non-finite ``previous`` (or, on
        the fallback path, non-finite ``A``/``w``).
    """
    A, w, box = prepare(A, w, tau_min, tau_max)
    if not 0.0 <= continuity < np.inf:
        raise ValueError(f"continuity must be finite and >= 0, got {continuity}")
    prev = None
    if previous is not None:
        prev = np.asarray(previous, dtype=np.float64)
        if prev.shape != box.mid.shape or not np.isfinite(prev).all():
            raise ValueError(
                f"previous must be finite with shape {box.mid.shape}, got {prev.shape}"
            )
    return qp_prepared(A, w, box, prev, continuity)


def qp_prepared(A: FloatArray, w: FloatArray, box: Box, previous: FloatArray | None = None,
                continuity: float = DEFAULT_CONTINUITY) -> TensionSolution:
    """:func:`qp` on float64 ``A`` (n, m), ``w`` (n,), validated ``box`` and ``previous`` (m,)."""
    t0 = perf_counter()
    if previous is not None and continuity > 0.0:
        target = (box.mid + continuity * previous) / (1.0 + continuity)
    else:
        target = box.mid
    if _daqp is not None:
        tau = _solve_daqp(A, w, box.lo, box.hi, target)
    else:  # pragma: no cover - depends on the environment
        tau = _solve_qpsolvers(A, w, box.lo, box.hi, target)
    return finish(A, w, box, tau, METHOD, t0)


class QpWorkspace:
    """Preallocated DAQP inputs for one problem size: the real-time loop's per-tick solve.

    :meth:`solve` is :func:`qp_prepared` (the same objective, bounds and result) with the
    bound vectors ``[tau_max; w]``, ``[tau_min; w]`` and the linear term written into
    buffers kept between calls instead of concatenated anew.

    Parameters
    ----------
    box : Box
        Validated bounds of the m cables.
    n : int
        Rows of the structure matrix (wrench components).
    """

    __slots__ = ("_c", "_eye", "_f", "_k", "_lower", "_m", "_mid_k", "_sense", "_upper", "box",
                 "n")

    def __init__(self, box: Box, n: int) -> None:
        m = box.lo.shape[0]
        self.box, self._m, self.n = box, m, n
        self._upper = np.empty(m + n)
        self._upper[:m] = box.hi
        self._lower = np.empty(m + n)
        self._lower[:m] = box.lo
        self._f = np.empty(m)
        self._eye, self._sense = _eye(m), _sense(m, n)
        self._c, self._k, self._mid_k = math.nan, 0.0, box.mid

    def solve(self, A: FloatArray, w: Sequence[float], previous: FloatArray | None = None,
              continuity: float = DEFAULT_CONTINUITY) -> TensionSolution:
        """:func:`qp_prepared` for a C-contiguous float64 ``A`` (n, m) and ``w`` (n floats or
        an ndarray), both finite.

        The linear term ``-(tau_mid + c tau_prev) / (1 + c)`` is evaluated as
        ``tau_prev (-c / (1 + c)) + (-tau_mid / (1 + c))`` (two calls; it differs from
        :func:`qp_prepared`'s by round-off, ~1e-16 relative).
        """
        box = self.box
        if _daqp is None:  # pragma: no cover - depends on the environment
            return qp_prepared(A, np.asarray(w, dtype=np.float64), box, previous, continuity)
        t0 = perf_counter()
        f = self._f
        if previous is not None and continuity > 0.0:
            if continuity != self._c:
                self._c = continuity
                self._k = -continuity / (1.0 + continuity)
                self._mid_k = -box.mid / (1.0 + continuity)
            np.multiply(previous, self._k, out=f)
            f += self._mid_k
        else:
            np.negative(box.mid, out=f)
        m = self._m
        upper = self._upper
        upper[m:] = w
        self._lower[m:] = w
        x, _, exitflag, _ = _daqp.solve(self._eye, f, A, upper, self._lower, self._sense)
        wv = upper[m:]  # w as float64 (a view: valid until the next call)
        if exitflag > 0:
            # finish()'s feasible path, written for one call: clip, residual, tolerance
            tau = np.maximum(x, box.lo)
            np.minimum(tau, box.hi, out=tau)
            r = A.dot(tau)
            r -= wv
            res = math.sqrt(r.dot(r))
            if res <= FEASIBILITY_RTOL * max(1.0, math.sqrt(wv.dot(wv))):
                tau.flags.writeable = False
                return TensionSolution(tau, True, FEASIBLE, res, METHOD, perf_counter() - t0)
        return finish(A, wv.copy(), box, x if exitflag > 0 else None, METHOD, t0)
