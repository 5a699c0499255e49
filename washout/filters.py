"""Continuous linear filters sampled exactly at whatever dt the loop runs (first-order hold).

Every washout channel is written once as continuous transfer functions
``num(s) / den(s)`` (python-control style: the model is separate from its sampling) and
realised here as one state-space model ``x' = A x + B u, y = C x + D u`` whose state ``x``
*is the continuous state*. Each step is sampled for its own dt:

    x[k+1] = Phi x[k] + Gamma0 u[k] + Gamma1 u[k+1],       y[k+1] = C x[k+1] + D u[k+1]

with the matrices of the exact first-order hold (FOH, "triangle hold", Franklin, Powell &
Workman, *Digital Control of Dynamic Systems*, 3rd ed., Sect. 6.3.2): the input is taken as
the straight line between successive samples and the model is integrated exactly over it.
The matrices are the zero-order-hold sampling (a matrix exponential, as
``scipy.signal.cont2discrete(..., method="zoh")`` computes it) of the model augmented with
the input as a state driven by its (piecewise constant) slope
``w = (u[k+1] - u[k]) / dt``::

    d/dt [x; u] = [[A, B], [0, 0]] [x; u] + [[0], [I]] w
    -> [x; u][k+1] = [[Phi, M1], [0, I]] [x; u][k] + [[N], [dt I]] w
    Gamma0 = M1 - N / dt,   Gamma1 = N / dt.

Why FOH, and why this form (the requirement: the same input sampled at 60, 250 and 1000 Hz
must give the same platform motion within 1 % of its range):

* Zero-order hold treats each sample as a step held for dt, which delays the response by
  dt / 2 (8.3 ms at 60 Hz) and differs between rates by ``omega dt / 2`` relative error at
  frequency omega: about 2.6 % of the signal at 1 Hz and 60 Hz. FOH is exact for inputs that
  are linear between samples and has an O((omega dt)^2) error otherwise, below 0.1 % for
  drive signals at 60 Hz.
* Tustin (bilinear) is also second order but warps frequencies by O((omega dt)^2) and, like
  scipy's own ``method="foh"``, works in a *transformed* state whose transformation depends
  on dt: changing dt between steps would then give a small transient. Here the state stays
  the continuous one, so one filter object runs through any sequence of dt without a
  transient; only the matrices change.

The matrices are cached per dt rounded to 1 us, so a steady loop rate costs one
matrix-vector product per step (the state update and all outputs in a single product, the
compiled :func:`foh_step`, which kernels of the cueing algorithms call inside their own
step with the matrix of :meth:`LtiFilter.step_matrix`).
The cache is a bounded LRU (:data:`CACHE_SIZE` entries per filter, enough for every dt of a
jittery 1 kHz loop with ticks 0.25-1 ms apart), and a new dt is sampled without a matrix
exponential: with ``X`` the augmented generator above (``[x; u; w]``, size n + 2m) and
``E(dt) = expm(X dt)`` (Phi, M1 and N are its blocks), ``E(k us)`` is the product of the
``E(2^j us)`` of the set bits of k (``exp(X a) exp(X b) = exp(X (a + b))``, exact in exact
arithmetic; in floating point within ~1e-15 relative of a direct ``expm``), the powers
computed once per filter by ``scipy.linalg.expm``. A miss then costs a handful of small
matrix products (~20-50 us on the shared dev box) instead of ``cont2discrete`` (~0.2-0.4 ms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import block_diag, expm

from cdpr.jit import kernel

FloatArray = NDArray[np.float64]

DT_RESOLUTION = 1e-6
"""dt is rounded to this (s) before sampling; also the cache key."""

CACHE_SIZE = 1024
"""Distinct dt values kept per filter, least recently used evicted first (a loop with ticks
0.25-1 ms apart needs 751; the classical washout's matrix is ~14 kB, so at most ~14 MB)."""

POWER_BITS = 20
"""dt up to 2^20 us (~1 s) is composed from powers of two; longer steps use expm directly."""


# --------------------------------------------------------------------------- transfer functions


def first_order_high_pass(omega_b: float) -> tuple[FloatArray, FloatArray]:
    """``s / (s + omega_b)`` (return-to-zero washout; omega_b in rad/s)."""
    return np.array([1.0, 0.0]), np.array([1.0, omega_b])


def second_order_high_pass(omega_n: float, zeta: float) -> tuple[FloatArray, FloatArray]:
    """``s^2 / (s^2 + 2 zeta omega_n s + omega_n^2)`` (omega_n in rad/s, zeta dimensionless)."""
    return np.array([1.0, 0.0, 0.0]), np.array([1.0, 2.0 * zeta * omega_n, omega_n**2])


def second_order_low_pass(omega_n: float, zeta: float) -> tuple[FloatArray, FloatArray]:
    """``omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)`` (unit DC gain)."""
    return np.array([omega_n**2]), np.array([1.0, 2.0 * zeta * omega_n, omega_n**2])


def first_order_low_pass(tau: float) -> tuple[FloatArray, FloatArray]:
    """``1 / (tau s + 1)`` (tau in s); ``tau = 0`` gives the identity ``1 / 1``."""
    if tau == 0.0:
        return np.array([1.0]), np.array([1.0])
    return np.array([1.0]), np.array([tau, 1.0])


def series(*tfs: tuple[ArrayLike, ArrayLike]) -> tuple[FloatArray, FloatArray]:
    """Product of transfer functions ``(num, den)`` (polynomials, highest power first)."""
    num, den = np.array([1.0]), np.array([1.0])
    for n, d in tfs:
        num = np.polymul(num, np.asarray(n, dtype=float))
        den = np.polymul(den, np.asarray(d, dtype=float))
    return num, den


# --------------------------------------------------------------------------- the filter


_POWERS: dict[tuple[bytes, int], FloatArray] = {}
_POWERS_SIZE = 256


def _power(X: FloatArray, j: int) -> FloatArray:
    """``expm(X 2^j us)``, shared by every filter of the same generator ``X`` (the cueing
    channels of one profile repeat theirs, and every Washout of a process, as a sweep's
    or a test's, asks again): only the powers of the set bits of a dt are computed (the
    loop's 1 ms sets 6 of its 10 bits). Read only."""
    key = (X.shape[0].to_bytes(4, "little") + X.tobytes(), j)
    P = _POWERS.get(key)
    if P is None:
        P = expm(X * ((1 << j) * DT_RESOLUTION))
        P.flags.writeable = False
        if len(_POWERS) >= _POWERS_SIZE:
            del _POWERS[next(iter(_POWERS))]
        _POWERS[key] = P
    return P


class LtiFilter:
    """A continuous LTI model ``x' = A x + B u, y = C x + D u`` stepped with exact FOH.

    Parameters
    ----------
    A, B, C, D : array_like, shapes (n, n), (n, m), (p, n), (p, m)
        The continuous model; ``A`` must be Hurwitz-invertible (no pole at s = 0) for
        :meth:`initialize` with ``steady=True``.

    Notes
    -----
    Per step: write u[k+1] into the preallocated vector ``z = [x; u[k]; u[k+1]]`` and take
    ``[x[k+1]; u[k+1]; 0; y[k+1]] = M(dt) z`` back into the same buffer (whose head is the
    next step's z; :func:`foh_step`, through a scratch row) with
    ``M = [[Phi, Gamma0, Gamma1], [0, 0, I], [0, 0, 0], [C Phi, C Gamma0, C Gamma1 + D]]``
    (see the module notes), stored in Fortran order.
    """

    def __init__(self, A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike) -> None:
        self.A = np.atleast_2d(np.asarray(A, dtype=float))
        self.B = np.atleast_2d(np.asarray(B, dtype=float))
        self.C = np.atleast_2d(np.asarray(C, dtype=float))
        self.D = np.atleast_2d(np.asarray(D, dtype=float))
        n, m, p = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        if self.A.shape != (n, n) or self.B.shape != (n, m) or self.C.shape != (p, n) \
                or self.D.shape != (p, m):
            raise ValueError(f"inconsistent state-space shapes A {self.A.shape}, "
                             f"B {self.B.shape}, C {self.C.shape}, D {self.D.shape}")
        self.n_states, self.n_inputs, self.n_outputs = n, m, p
        # row 0 [x; u[k]; u[k+1]; y], row 1 scratch: a step writes u[k+1] into row 0 and
        # :func:`foh_step` takes [x[k+1]; u[k+1]; 0; y[k+1]] = M z back into row 0
        self._set_buffer(np.zeros((2, n + 2 * m + p)))
        foh_step(np.zeros((n + 2 * m + p, n + 2 * m), order="F"), np.zeros((2, n + 2 * m + p)))
        self._cache: dict[int, FloatArray] = {}
        self._last_key: int | None = None  # the most recently used cache key
        self._powers: dict[int, FloatArray] = {}  # expm(X 2^j us) by j, as needed

    def _set_buffer(self, buf: FloatArray) -> None:
        n, m = self.n_states, self.n_inputs
        self._buf = buf
        self._z = buf[0, :n + 2 * m]  # [x; u[k]; u[k+1]], this view until use_buffer
        self._u_next = buf[0, n + m:n + 2 * m]
        self._y = buf[0, n + 2 * m:]

    def use_buffer(self, buf: FloatArray) -> None:
        """Keep the state in ``buf`` from now on (contents copied over), e.g. rows of a
        larger array that a kernel gets as one argument together with other state.

        Parameters
        ----------
        buf : ndarray, shape (2, n + 2 m + p), float64, C order
            Row 0 ``[x; u[k]; u[k+1]; y]``, row 1 scratch (:func:`foh_step`).
        """
        if buf.shape != self._buf.shape or buf.dtype != np.float64 \
                or not buf.flags.c_contiguous:
            raise ValueError(f"need a C-ordered float64 array of shape {self._buf.shape}")
        buf[...] = self._buf
        self._set_buffer(buf)

    # ----------------------------------------------------------------- construction

    @classmethod
    def from_transfer_functions(cls, nums: Sequence[ArrayLike], den: ArrayLike) -> LtiFilter:
        """One input, several outputs ``Y_j = num_j(s) / den(s) U`` with a common ``den``.

        Realised in controllable canonical form: with ``X = U / den`` (den made monic,
        ``s^n + a_{n-1} s^{n-1} + ... + a_0``) the states are ``x_i = s^i X``,
        ``x_i' = x_{i+1}``, ``x_{n-1}' = u - sum a_i x_i``, so an output
        ``sum_i b_i s^i X`` (degree <= n) is ``C = b[:n] - b_n a``, ``D = b_n``. Integrals
        and derivatives of one signal (position, velocity, acceleration of a channel) then
        share the states and are exactly consistent.
        """
        den = np.trim_zeros(np.asarray(den, dtype=float), "f")
        n = den.size - 1
        if n < 1:
            raise ValueError("the denominator must have degree >= 1")
        a = den[::-1] / den[0]  # a_0 .. a_n (a_n = 1), lowest power first
        A = np.zeros((n, n))
        A[:-1, 1:] = np.eye(n - 1)
        A[-1, :] = -a[:n]
        B = np.zeros((n, 1))
        B[-1, 0] = 1.0
        C = np.zeros((len(nums), n))
        D = np.zeros((len(nums), 1))
        for j, num in enumerate(nums):
            b = np.trim_zeros(np.asarray(num, dtype=float), "f")[::-1] / den[0]
            if b.size > n + 1:
                raise ValueError(f"output {j}: improper transfer function (degree {b.size - 1} "
                                 f"> {n})")
            b = np.concatenate([b, np.zeros(n + 1 - b.size)])
            C[j] = b[:n] - b[n] * a[:n]
            D[j, 0] = b[n]
        return cls(A, B, C, D)

    @classmethod
    def parallel(cls, parts: Sequence[tuple[LtiFilter, Sequence[int]]],
                 n_inputs: int) -> LtiFilter:
        """Independent filters side by side as one model (one product per step for all).

        Parameters
        ----------
        parts : sequence of (filter, input indices)
            Each filter reads the listed entries of the common input vector; outputs and
            states are stacked in the order given.
        n_inputs : int
            Length of the common input vector.
        """
        A = block_diag(*[f.A for f, _ in parts])
        C = block_diag(*[f.C for f, _ in parts])
        B = np.zeros((A.shape[0], n_inputs))
        D = np.zeros((C.shape[0], n_inputs))
        row, out = 0, 0
        for f, idx in parts:
            cols = list(idx)
            if len(cols) != f.n_inputs:
                raise ValueError(f"a part with {f.n_inputs} inputs got indices {cols}")
            B[row:row + f.n_states, cols] = f.B
            D[out:out + f.n_outputs, cols] = f.D
            row += f.n_states
            out += f.n_outputs
        return cls(A, B, C, D)

    # ----------------------------------------------------------------- sampling

    def discrete(self, dt: float) -> FloatArray:
        """The step matrix ``M(dt)`` of shape (n + 2 m + p, n + 2 m), cached per dt (1 us):
        rows ``[x[k+1]; u[k+1]; 0 (m); y[k+1]]`` of ``[x[k]; u[k]; u[k+1]]``.

        Parameters
        ----------
        dt : float
            Sample interval, s (rounded to :data:`DT_RESOLUTION`).
        """
        key = round(dt / DT_RESOLUTION)
        M = self._cache.get(key)
        if M is None:
            M = self._build(key)
        return M

    def _generator(self) -> FloatArray:
        """X of the module notes: d/dt [x; u; w] = X [x; u; w] (w the input's slope)."""
        n, m = self.n_states, self.n_inputs
        X = np.zeros((n + 2 * m, n + 2 * m))
        X[:n, :n] = self.A
        X[:n, n:n + m] = self.B
        X[n:n + m, n + m:] = np.eye(m)
        return X

    def _exponential(self, key: int) -> FloatArray:
        """expm(X key us) as the product of the cached powers of two (module notes)."""
        if key >= 1 << POWER_BITS:
            return expm(self._generator() * (key * DT_RESOLUTION))
        powers = self._powers
        E: FloatArray | None = None
        j = 0
        while key >> j:
            if (key >> j) & 1:
                P = powers.get(j)
                if P is None:
                    P = powers[j] = _power(self._generator(), j)
                E = P if E is None else E @ P
            j += 1
        assert E is not None
        return E

    def _build(self, key: int) -> FloatArray:
        if key <= 0:
            raise ValueError(f"dt must be >= {DT_RESOLUTION} s, got {key * DT_RESOLUTION}")
        dt = key * DT_RESOLUTION
        n, m = self.n_states, self.n_inputs
        E = self._exponential(key)
        Phi, M1, N = E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
        G1 = N / dt
        G0 = M1 - G1
        step = np.hstack([Phi, G0, G1])
        out = self.C @ step
        out[:, n + m:] += self.D
        copy = np.zeros((2 * m, n + 2 * m))  # u[k+1] moves to u[k]; the new-input slot is 0
        copy[:m, n + m:] = np.eye(m)
        M = np.asfortranarray(np.vstack([step, copy, out]))  # columns contiguous: foh_step
        if len(self._cache) >= CACHE_SIZE:
            del self._cache[next(iter(self._cache))]  # the least recently used
        self._cache[key] = M
        self._last_key = key
        return M

    # ----------------------------------------------------------------- running

    @property
    def state(self) -> FloatArray:
        """The continuous state x (a view; do not write)."""
        return self._z[:self.n_states]

    def reset(self) -> None:
        """Zero state and zero previous input (a system at rest for all past time)."""
        self._z[:] = 0.0

    def initialize(self, u: ArrayLike, steady: bool = True) -> None:
        """Start at rest (``steady=False``: x = 0, u[k] = 0) or in the steady state of ``u``.

        ``steady=True`` sets ``x = -A^-1 B u`` and ``u[k] = u``: the output is then what a
        constant ``u`` held forever gives (zero for a high-pass), so the first sample does
        not excite the filter.
        """
        u = np.asarray(u, dtype=float).reshape(self.n_inputs)
        n, m = self.n_states, self.n_inputs
        if steady:
            self._z[:n] = -np.linalg.solve(self.A, self.B @ u)
            self._z[n:n + m] = u
        else:
            self._z[:] = 0.0

    def set_states(self, sl: slice, value: float = 0.0) -> None:
        """Overwrite some states (e.g. start one part of a :meth:`parallel` model at rest)."""
        self._z[:self.n_states][sl] = value

    def step(self, u: ArrayLike, dt: float) -> FloatArray:
        """Advance by dt to the new input ``u`` (FOH from the previous one); return y (p,).

        Parameters
        ----------
        u : array_like, shape (m,)
            Input at the end of the interval (sequence of floats or ndarray).
        dt : float
            Interval length, s (>= 1 us).

        Returns
        -------
        ndarray, shape (p,)
            The outputs at the end of the interval: a view of an internal buffer, valid
            until the next step (copy or ``tolist()`` it to keep it).
        """
        M = self.step_matrix(dt)
        self._u_next[:] = u
        foh_step(M, self._buf)
        return self._y

    def step_matrix(self, dt: float) -> FloatArray:
        """:meth:`discrete` for a step that uses it now: the entry becomes the most recently
        used one of the LRU (a compiled step that takes ``M(dt)`` as an argument gets it
        here)."""
        key = round(dt / DT_RESOLUTION)
        if key == self._last_key:
            return self._cache[key]
        M = self._cache.pop(key, None)  # re-inserted below: the most recent entry
        if M is None:
            return self._build(key)
        self._cache[key] = M
        self._last_key = key
        return M

    def output(self) -> FloatArray:
        """y for the current state and the last input, without stepping."""
        n, m = self.n_states, self.n_inputs
        return self.C @ self._z[:n] + self.D @ self._z[n:n + m]


@kernel
def foh_step(M: FloatArray, buf: FloatArray) -> None:
    """One FOH step in place: ``buf[0] <- M buf[0, :K]`` (K = columns of M).

    Parameters
    ----------
    M : ndarray, shape (n + 2 m + p, n + 2 m), Fortran order
        :meth:`LtiFilter.discrete`'s step matrix (module notes: ``x[k+1] = Phi x[k] +
        Gamma0 u[k] + Gamma1 u[k+1]``, ``y[k+1] = C x[k+1] + D u[k+1]``).
    buf : ndarray, shape (2, n + 2 m + p)
        Row 0 ``[x[k]; u[k]; u[k+1]; y]`` becomes ``[x[k+1]; u[k+1]; 0; y[k+1]]``; row 1 is
        scratch.

    Notes
    -----
    Column by column (``sum_j M[:, j] z_j``, j ascending): every output is summed in the
    order of a row-by-row dot product, while the inner loop runs down a contiguous column.
    """
    rows, cols = M.shape
    acc = buf[1]
    for i in range(rows):
        acc[i] = 0.0
    for j in range(cols):
        zj = buf[0, j]
        for i in range(rows):
            acc[i] += M[i, j] * zj
    for i in range(rows):
        buf[0, i] = acc[i]


@kernel
def substeps(dt: float, h_max: float) -> int:
    """Number of equal sub-intervals of dt no longer than h_max (>= 1)."""
    return max(1, math.ceil(dt / h_max - 1e-9))
