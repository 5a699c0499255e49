"""Exact QP tension distribution for n + 2 cables: the minimum-norm point of a polygon.

Problem (the one of :mod:`cdpr.tension.qp`, for an n x m structure matrix with
m = n + 2, e.g. 6 x 8 for vrms8 and hir8)::

    minimise    ||tau - target||^2
    subject to  A tau = w,   lo <= tau <= hi

Method (Gouttefarde, Lamaury, Reichert & Bruckmann 2015, "A versatile tension
distribution algorithm for n-DOF parallel robots driven by n+2 cables", IEEE T-RO 31(6);
seed 000 Sec. 4.2, Eqs. (23)-(26) writes the same null-space parametrisation):

* ``tau = tau_p + N lambda`` with ``tau_p`` the projection of ``target`` onto the affine
  set ``{A tau = w}``, ``tau_p = target + A^T y`` with ``(A A^T) y = w - A target``, and
  ``N`` (m, 2) an orthonormal basis of ``null(A)``; both from one LAPACK QR factorisation
  of the m x m matrix ``[A^T 0] = Q R`` (``A^T = Q_1 R_1``, so
  ``tau_p = target + Q_1 R_1^-T (w - A target)``, and ``N = Q[:, n:]``: the two zero
  columns make the last Householder reflections identities). The QR (~4 us in numba on
  the dev box) replaces an SVD (~13 us) with the same null space.
* ``tau_p - target`` lies in ``range(A^T)``, orthogonal to ``null(A)``, so
  ``||tau - target||^2 = ||tau_p - target||^2 + ||lambda||^2``: the problem is the
  minimum-norm point of the convex polygon ``{lambda : lo - tau_p <= N lambda <= hi - tau_p}``
  (2m half-planes; the bounds of seed 000 Eq. (26)).
* ``lambda = 0`` when it is inside (``lo <= tau_p <= hi``). Otherwise the polygon is built
  by clipping a square that contains it (side ``2 (R + 1)``, ``R = ||(max(|lo_i - tau_p,i|,
  |hi_i - tau_p,i|))_i|| >= ||lambda||`` on the polygon since ``N`` is orthonormal) by the
  half-planes one after the other (Sutherland-Hodgman; at most 4 + 2m vertices), and
  the answer is the nearest point to the origin over its edges. Finite and exact up to
  round-off, with no active-set iterations (Gouttefarde walks the same polygon's
  vertices).

Tolerance policy (scale ``s = max(1, max|lo|, max|hi|)`` [N], ``btol = BOUND_RTOL s``,
the round-off rule of :mod:`cdpr.tension.solution`):

* rank: ``A`` counts as rank-deficient (status -1) when
  ``min |R_kk| <= RANK_RTOL max |R_kk|`` (:data:`RANK_RTOL` = 1e-10);
* fixed tensions: a cable whose tension can move by at most ``btol`` over the whole
  search square (``||N_i|| R <= btol``) is fixed at ``tau_p,i``; it must lie in
  ``[lo_i - btol, hi_i + btol]`` (else infeasible, status 0) and its half-planes are
  dropped (the final clip puts it inside its bounds);
* the other half-planes are clipped exactly (a vertex is kept iff ``N_i lambda`` is on
  the admissible side in floating point): a polygon that is empty or of zero area up
  to round-off may come out either way. That is the margin band: with
  ``margin = max t`` such that some ``tau`` with ``A tau = w`` has
  ``lo + t <= tau <= hi - t``, problems with ``|margin| <= 1e-6 s`` may be reported feasible
  by DAQP and infeasible here or the other way round (tests/test_polygon.py);
* the result is clipped into ``[lo, hi]`` and accepted with the residual rule of
  :func:`cdpr.tension.solution.finish` (``||A tau - w|| <= FEASIBILITY_RTOL max(1, ||w||)``);
  an answer that fails it (numerically ill-conditioned ``A``) gives status -1, so the
  caller can fall back to DAQP.

Timing (dev box, shared, structure matrices of vrms8 and hir8 at random workspace poses,
median per call from Python, ``timeit``): 5.5 us when ``tau_p`` is inside the bounds, 6.1 us
through the polygon, 5.8 us for an infeasible problem (of which ~4 us the QR and ~1.5 us
the call with six arrays), against 16.5 us for the bare ``daqp.solve`` call and 30-45 us
for :meth:`cdpr.tension.qp.QpWorkspace.solve` when it called DAQP (12 us now that it
calls this kernel). Agreement with DAQP
over 8000 random problems of both robots: same feasibility on every one, tensions within
2e-11 N.
"""

from __future__ import annotations

import math

import numpy as np

from cdpr.jit import kernel
from cdpr.tension.solution import BOUND_RTOL, FEASIBILITY_RTOL, FloatArray

FEASIBLE_STATUS = 1
"""Status of :func:`project_tensions`: ``out`` holds the minimiser."""
INFEASIBLE_STATUS = 0
"""Status of :func:`project_tensions`: no admissible tensions exert ``w``."""
INVALID_STATUS = -1
"""Status of :func:`project_tensions`: non-finite input, wrong shapes, rank-deficient or
numerically ill-conditioned ``A`` (the caller falls back to the general solver)."""

RANK_RTOL = 1e-10
"""``A`` counts as rank-deficient when ``min_k |R_kk| <= RANK_RTOL max_k |R_kk|`` in
``A^T = Q_1 R_1`` (condition number beyond ~1e10: the caller falls back to DAQP)."""
_CAPACITY = 64  # vertex buffer; a convex polygon clipped by 2m half-planes has <= 4 + 2m


@kernel
def _clip(px: FloatArray, py: FloatArray, k: int, cx: float, cy: float, b: float,
          qx: FloatArray, qy: FloatArray) -> int:
    """Clip the polygon ``p`` (k vertices, in order) by ``cx x + cy y <= b`` into ``q``.

    Returns the number of vertices written (0: empty; -1: buffer overflow).
    """
    j = 0
    for a in range(k):
        nxt = a + 1 if a + 1 < k else 0
        da = cx * px[a] + cy * py[a] - b
        db = cx * px[nxt] + cy * py[nxt] - b
        if da <= 0.0:
            if j >= qx.shape[0]:
                return -1
            qx[j] = px[a]
            qy[j] = py[a]
            j += 1
        if (da < 0.0 < db) or (db < 0.0 < da):
            if j >= qx.shape[0]:
                return -1
            t = da / (da - db)
            qx[j] = px[a] + t * (px[nxt] - px[a])
            qy[j] = py[a] + t * (py[nxt] - py[a])
            j += 1
    return j


@kernel
def _nearest_point(Q: FloatArray, n: int, lo: FloatArray, hi: FloatArray,
                   tau_p: FloatArray, radius: float, btol: float) -> tuple[float, float, int]:
    """Minimum-norm point ``lambda`` of ``{lo - tau_p <= N lambda <= hi - tau_p}``,
    ``N[i] = (Q[i, n], Q[i, n + 1])``, with the fixed-tension rule of the module notes.

    Returns ``(lambda_0, lambda_1, k)`` with k the polygon's vertex count (0: empty,
    infeasible; -1: vertex buffer overflow).
    """
    m = lo.shape[0]
    px = np.empty(_CAPACITY)
    py = np.empty(_CAPACITY)
    qx = np.empty(_CAPACITY)
    qy = np.empty(_CAPACITY)
    half = radius + 1.0
    px[0], py[0] = -half, -half
    px[1], py[1] = half, -half
    px[2], py[2] = half, half
    px[3], py[3] = -half, half
    k = 4
    origin_in = True
    for i in range(m):
        nx = Q[i, n]
        ny = Q[i, n + 1]
        bl = lo[i] - tau_p[i]
        bh = hi[i] - tau_p[i]
        if math.sqrt(nx * nx + ny * ny) * radius <= btol:  # a fixed tension
            if bl > btol or bh < -btol:
                return 0.0, 0.0, 0
            continue
        if bl > 0.0 or bh < 0.0:
            origin_in = False
        k = _clip(px, py, k, nx, ny, bh, qx, qy)  # N_i lambda <= hi_i - tau_p,i
        if k <= 0:
            return 0.0, 0.0, k
        k = _clip(qx, qy, k, -nx, -ny, -bl, px, py)  # N_i lambda >= lo_i - tau_p,i
        if k <= 0:
            return 0.0, 0.0, k
    lam0 = 0.0
    lam1 = 0.0
    if origin_in:  # only a fixed tension was (within btol) outside its bounds
        return lam0, lam1, k
    best = math.inf
    for a in range(k):  # the origin is outside: the nearest point is on an edge
        nxt = a + 1 if a + 1 < k else 0
        ax, ay = px[a], py[a]
        dx, dy = px[nxt] - ax, py[nxt] - ay
        dd = dx * dx + dy * dy
        t = 0.0
        if dd > 0.0:
            t = min(1.0, max(0.0, -(ax * dx + ay * dy) / dd))
        cx, cy = ax + t * dx, ay + t * dy
        d2 = cx * cx + cy * cy
        if d2 < best:
            best, lam0, lam1 = d2, cx, cy
    return lam0, lam1, k


@kernel
def project(A: FloatArray, w: FloatArray, lo: FloatArray, hi: FloatArray,
            target: FloatArray, out: FloatArray) -> tuple[int, float]:
    """:func:`project_tensions` with the residual: ``(status, ||A out - w||)`` [N, N·m]
    (NaN when no answer was computed)."""
    n = A.shape[0]
    m = A.shape[1]
    if (m != n + 2 or w.shape[0] != n or lo.shape[0] != m or hi.shape[0] != m
            or target.shape[0] != m or out.shape[0] != m):
        return -1, math.nan
    scale = 1.0
    for i in range(m):
        if not (math.isfinite(lo[i]) and math.isfinite(hi[i]) and math.isfinite(target[i])):
            return -1, math.nan
        scale = max(scale, abs(lo[i]), abs(hi[i]))
    wnorm2 = 0.0
    for r in range(n):
        if not math.isfinite(w[r]):
            return -1, math.nan
        wnorm2 += w[r] * w[r]
        for i in range(m):
            if not math.isfinite(A[r, i]):
                return -1, math.nan
    btol = BOUND_RTOL * scale

    # A^T = Q_1 R_1 from the QR factorisation of the m x m matrix [A^T 0]: the two zero
    # columns make Householder steps n, n + 1 identities, so Q[:, n:] spans null(A)
    M = np.zeros((m, m))
    for r in range(n):
        for i in range(m):
            M[i, r] = A[r, i]
    Q, R = np.linalg.qr(M)
    rmax = 0.0
    rmin = math.inf
    for k in range(n):
        rmax = max(rmax, abs(R[k, k]))
        rmin = min(rmin, abs(R[k, k]))
    if not rmin > RANK_RTOL * rmax:
        return -1, math.nan
    # tau_p = target + A^T (A A^T)^-1 (w - A target) = target + Q_1 R_1^-T (w - A target)
    z = np.empty(n)
    for r in range(n):
        acc = w[r]
        for i in range(m):
            acc -= A[r, i] * target[i]
        for j in range(r):  # forward substitution with the lower triangular R_1^T
            acc -= R[j, r] * z[j]
        z[r] = acc / R[r, r]
    tau_p = out  # built in place
    for i in range(m):
        acc = target[i]
        for k in range(n):
            acc += Q[i, k] * z[k]
        tau_p[i] = acc
    # polygon lo - tau_p <= N lambda <= hi - tau_p, N[i] = (Q[i, n], Q[i, n + 1])
    radius2 = 0.0
    inside = True
    for i in range(m):
        bl = lo[i] - tau_p[i]
        bh = hi[i] - tau_p[i]
        radius2 += max(bl * bl, bh * bh)
        if bl > 0.0 or bh < 0.0:
            inside = False
    radius = math.sqrt(radius2)
    lam0 = 0.0
    lam1 = 0.0
    if not inside:
        lam0, lam1, count = _nearest_point(Q, n, lo, hi, tau_p, radius, btol)
        if count <= 0:
            return (0 if count == 0 else -1), math.nan
    for i in range(m):
        v = tau_p[i] + Q[i, n] * lam0 + Q[i, n + 1] * lam1
        out[i] = min(max(v, lo[i]), hi[i])
    r2 = 0.0
    for r in range(n):
        acc = -w[r]
        for i in range(m):
            acc += A[r, i] * out[i]
        r2 += acc * acc
    res = math.sqrt(r2)
    if not res <= FEASIBILITY_RTOL * max(1.0, math.sqrt(wnorm2)):
        return -1, res
    return 1, res


@kernel
def project_tensions(A: FloatArray, w: FloatArray, lo: FloatArray, hi: FloatArray,
                     target: FloatArray, out: FloatArray) -> int:
    """Tensions nearest to ``target`` that exert ``w`` within ``[lo, hi]`` (m = n + 2).

    Solves ``min ||tau - target||^2 s.t. A tau = w, lo <= tau <= hi`` exactly (module
    notes: Gouttefarde et al. 2015; seed 000 Eqs. (23)-(26)).

    Parameters
    ----------
    A : ndarray, shape (n, m), m = n + 2
        Structure matrix (float64), column i = wrench of a unit tension in cable i.
    w : ndarray, shape (n,)
        Wrench the cables must exert [N, N·m].
    lo, hi : ndarray, shape (m,)
        Tension bounds [N], validated upstream (finite, ``lo <= hi``).
    target : ndarray, shape (m,)
        Tensions to stay near [N] (mid-range, or the QP's continuity blend).
    out : ndarray, shape (m,)
        Written: the minimiser [N], inside ``[lo, hi]`` (only meaningful for status 1).

    Returns
    -------
    int
        1: feasible, ``out`` is the minimiser, clipped into the bounds, with
        ``||A out - w|| <= FEASIBILITY_RTOL max(1, ||w||)``; 0: no admissible tensions
        (``out`` unspecified); -1: non-finite input, wrong shapes, ``A`` rank-deficient
        or so ill-conditioned that the answer fails the residual test.
    """
    return project(A, w, lo, hi, target, out)[0]
