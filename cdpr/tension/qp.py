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

For m = n + 2 cables (the 6 x 8 robots vrms8 and hir8) the same problem is solved
exactly by :func:`cdpr.tension.polygon.project` (the minimum-norm point of the
null-space polygon, Gouttefarde et al. 2015; one compiled call, ~6 us against ~17 us for
``daqp.solve``): :class:`QpWorkspace` and :func:`qp_prepared` call :func:`solve_kernel`,
which forms the continuity target and projects it. The result is still ``method ==
"qp"`` (the name of the problem, not of the solver). DAQP solves every other shape and
the problems the kernel refuses (status -1: non-finite input, rank-deficient or
ill-conditioned ``A``), and is the cross-check of the kernel in tests/test_polygon.py.
An infeasible problem (status 0) takes the slow path as before:
:func:`cdpr.tension.solution.finish` with no candidate (the nearest admissible tensions).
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

from cdpr.jit import kernel
from cdpr.tension.polygon import project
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


LO, HI, MID, WRENCH, TARGET = range(5)
"""Rows of the (5, m) problem array of :func:`solve_kernel`: bounds, mid-range [N], the
wrench (first n entries) [N, N·m] and the continuity target (scratch) [N]."""


def problem_array(box: Box) -> FloatArray:
    """The (5, m) problem array of :func:`solve_kernel` for ``box`` (wrench row unset)."""
    P = np.zeros((5, box.lo.shape[0]))
    P[LO], P[HI], P[MID] = box.lo, box.hi, box.mid
    return P


@kernel
def solve_kernel(A: FloatArray, P: FloatArray, previous: FloatArray, continuity: float,
                 out: FloatArray) -> tuple[int, float]:
    """The QP for m = n + 2 cables: target ``t* = (tau_mid + c tau_prev) / (1 + c)``
    (``tau_mid`` alone when ``c == 0``), then :func:`cdpr.tension.polygon.project`.

    Parameters
    ----------
    A : ndarray (n, m), C-contiguous float64 structure matrix.
    P : ndarray (5, m), :func:`problem_array` with the wrench in ``P[WRENCH, :n]``.
    previous : ndarray (m,), previous feasible tensions [N] (read only when c > 0).
    continuity : float, c >= 0.
    out : ndarray (m,), written: the tensions [N] (status 1).

    Returns
    -------
    (int, float)
        The status of :func:`cdpr.tension.polygon.project_tensions` and the residual
        ``||A out - w||``.
    """
    n = A.shape[0]
    m = P.shape[1]
    target = P[TARGET]
    if continuity > 0.0:
        for i in range(m):
            target[i] = (P[MID, i] + continuity * previous[i]) / (1.0 + continuity)
    else:
        for i in range(m):
            target[i] = P[MID, i]
    return project(A, P[WRENCH, :n], P[LO], P[HI], target, out)


def warm_up() -> None:
    """Compile (or load from the cache) :func:`solve_kernel` for the argument types the
    solvers pass (previous tensions read-only, as solutions hold them, or writable)."""
    A = np.zeros((1, 3))
    A[0, 0] = 1.0
    P = np.zeros((5, 3))
    P[HI] = 1.0
    out = np.empty(3)
    previous = np.zeros(3)
    solve_kernel(A, P, previous, 1.0, out)
    previous.flags.writeable = False
    solve_kernel(A, P, previous, 1.0, out)


def _solve_exact(A: FloatArray, P: FloatArray, box: Box, previous: FloatArray | None,
                 continuity: float, t0: float) -> TensionSolution | None:
    """One :func:`solve_kernel` call for an n + 2 problem (``P`` with the wrench in its
    WRENCH row): the solution, the slow path's nearest admissible tensions when none is
    admissible, or None when the kernel refused the problem (DAQP takes it then)."""
    n, m = A.shape
    out = np.empty(m)
    if previous is not None and continuity > 0.0:
        status, res = solve_kernel(A, P, previous, continuity, out)
    else:
        status, res = solve_kernel(A, P, box.mid, 0.0, out)
    if status == 1:
        out.flags.writeable = False
        return TensionSolution(out, True, FEASIBLE, res, METHOD, perf_counter() - t0)
    if status == 0:
        return finish(A, P[WRENCH, :n].copy(), box, None, METHOD, t0)
    return None


def qp_prepared(A: FloatArray, w: FloatArray, box: Box, previous: FloatArray | None = None,
                continuity: float = DEFAULT_CONTINUITY) -> TensionSolution:
    """:func:`qp` on float64 ``A`` (n, m), ``w`` (n,), validated ``box`` and ``previous`` (m,)."""
    t0 = perf_counter()
    n, m = A.shape
    if m == n + 2:
        P = problem_array(box)
        P[WRENCH, :n] = w
        if not (A.flags.c_contiguous and A.flags.writeable):
            A = np.array(A, order="C")
        sol = _solve_exact(A, P, box, previous, continuity, t0)
        if sol is not None:
            return sol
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
    """Preallocated inputs for one problem size: the real-time loop's per-tick solve.

    :meth:`solve` is :func:`qp_prepared` (the same objective, bounds and result) with the
    problem written into buffers kept between calls: for m = n + 2 the
    :func:`problem_array` of :func:`solve_kernel` (one compiled call), otherwise DAQP's
    bound vectors ``[tau_max; w]``, ``[tau_min; w]`` and linear term.

    Parameters
    ----------
    box : Box
        Validated bounds of the m cables.
    n : int
        Rows of the structure matrix (wrench components).
    """

    __slots__ = ("_P", "_c", "_exact", "_eye", "_f", "_k", "_lower", "_m", "_mid_k", "_sense",
                 "_upper", "box", "n")

    def __init__(self, box: Box, n: int) -> None:
        m = box.lo.shape[0]
        self.box, self._m, self.n = box, m, n
        self._exact = m == n + 2
        self._P = problem_array(box)
        self._upper = np.empty(m + n)
        self._upper[:m] = box.hi
        self._lower = np.empty(m + n)
        self._lower[:m] = box.lo
        self._f = np.empty(m)
        self._eye, self._sense = _eye(m), _sense(m, n)
        self._c, self._k, self._mid_k = math.nan, 0.0, box.mid
        if self._exact:
            warm_up()

    def solve(self, A: FloatArray, w: Sequence[float], previous: FloatArray | None = None,
              continuity: float = DEFAULT_CONTINUITY) -> TensionSolution:
        """:func:`qp_prepared` for a C-contiguous float64 ``A`` (n, m) and ``w`` (n floats or
        an ndarray), both finite.

        For m = n + 2: one :func:`solve_kernel` call (~12 us with this wrapper, 30 us
        with DAQP). Otherwise, DAQP's linear term ``-(tau_mid + c tau_prev) / (1 + c)``
        is evaluated as ``tau_prev (-c / (1 + c)) + (-tau_mid / (1 + c))`` (two calls; it
        differs from :func:`qp_prepared`'s by round-off, ~1e-16 relative).
        """
        box = self.box
        t0 = perf_counter()
        if self._exact:
            self._P[WRENCH, :self.n] = w
            sol = _solve_exact(A, self._P, box, previous, continuity, t0)
            if sol is not None:
                return sol
        if _daqp is None:  # pragma: no cover - depends on the environment
            return qp_prepared(A, np.asarray(w, dtype=np.float64), box, previous, continuity)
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
