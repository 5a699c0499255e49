"""Stateful tension distributor for the real-time loop.

Holds the validated tension bounds and the previous feasible tensions so that
successive QP solves (:mod:`cdpr.tension.qp`) stay continuous along a trajectory: each
tick minimises ``||tau - tau_mid||^2 + c ||tau - tau_prev||^2``. The other methods are
memoryless; the distributor just forwards to them. Bounds are validated once (per
cable count), so :meth:`TensionDistributor.solve` skips that work on every tick. QP
problems with m = n + 2 cables are solved by the compiled exact projection
(:func:`cdpr.tension.qp.solve_kernel`), others by DAQP.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from cdpr.tension.closed_form import closed_form_prepared
from cdpr.tension.improved_closed_form import improved_closed_form_prepared
from cdpr.tension.lp import lp_prepared
from cdpr.tension.qp import DEFAULT_CONTINUITY, QpWorkspace, qp_prepared, warm_up
from cdpr.tension.solution import (
    DEFAULT_METHOD,
    Box,
    FloatArray,
    TensionSolution,
    as_problem,
    make_box,
    unknown_method,
)

_MEMORYLESS = {
    "closed-form": closed_form_prepared,
    "improved-closed-form": improved_closed_form_prepared,
    "lp": lp_prepared,
}


class TensionDistributor:
    """Tension distribution with memory of the previous feasible tensions.

    Parameters
    ----------
    tau_min, tau_max : float or array_like, shape (m,)
        Tension bounds [N].
    method : str
        One of ``cdpr.tension.METHODS`` (default ``"qp"``).
    continuity : float
        Weight ``c >= 0`` of the continuity term (QP only).

    Raises
    ------
    ValueError
        Unknown method, negative or non-finite continuity, or bad bounds.
    """

    __slots__ = ("_box", "_previous", "_workspace", "continuity", "method", "tau_max", "tau_min")

    def __init__(self, tau_min: ArrayLike, tau_max: ArrayLike, method: str = DEFAULT_METHOD,
                 continuity: float = DEFAULT_CONTINUITY) -> None:
        if method != "qp" and method not in _MEMORYLESS:
            raise unknown_method(method)
        if not 0.0 <= continuity < np.inf:
            raise ValueError(f"continuity must be finite and >= 0, got {continuity}")
        self.tau_min = np.asarray(tau_min, dtype=np.float64)
        self.tau_max = np.asarray(tau_max, dtype=np.float64)
        size = max(self.tau_min.size, self.tau_max.size)
        self._box: Box | None = make_box(self.tau_min, self.tau_max, size) if size > 1 else None
        if self._box is None:
            make_box(self.tau_min, self.tau_max, 1)  # validate scalar bounds now
        self.method = method
        self.continuity = float(continuity)
        self._previous: FloatArray | None = None
        self._workspace: QpWorkspace | None = None
        if method == "qp":
            warm_up()  # the n + 2 kernel compiles (or loads) now, not on the first tick

    @property
    def previous(self) -> FloatArray | None:
        """Tensions [N] of the last feasible solve (None after :meth:`reset`)."""
        return self._previous

    def solve(self, A: ArrayLike, w: ArrayLike) -> TensionSolution:
        """Distribute wrench ``w`` (n,) [N, N·m] with structure matrix ``A`` (n, m).

        Returns the method's :class:`TensionSolution`; feasible tensions are remembered
        for the next call's continuity term.
        """
        A, w = as_problem(A, w)
        box = self._box
        m = A.shape[1]
        if box is None or box.lo.shape[0] != m:
            box = self._box = make_box(self.tau_min, self.tau_max, m)
            self._previous = None
        if self.method == "qp":
            sol = qp_prepared(A, w, box, self._previous, self.continuity)
        else:
            sol = _MEMORYLESS[self.method](A, w, box)
        if sol.feasible:
            self._previous = sol.tensions
        return sol

    def solve_prepared(self, A: FloatArray, w: Sequence[float]) -> TensionSolution:
        """:meth:`solve` for a C-contiguous float64 ``A`` (n, m) and ``w`` (n floats or an
        ndarray), finite (the real-time loop's call: no conversion, QP inputs in
        preallocated buffers; see :class:`cdpr.tension.qp.QpWorkspace`)."""
        box = self._box
        if self.method != "qp" or box is None or box.lo.shape[0] != A.shape[1]:
            return self.solve(A, np.asarray(w, dtype=np.float64))
        ws = self._workspace
        if ws is None or ws.box is not box or ws.n != A.shape[0]:
            ws = self._workspace = QpWorkspace(box, A.shape[0])
        sol = ws.solve(A, w, self._previous, self.continuity)
        if sol.feasible:
            self._previous = sol.tensions
        return sol

    def reset(self) -> None:
        """Forget the previous tensions (e.g. after a jump in pose)."""
        self._previous = None
