"""The prediction model and condensed QP of the model-predictive cueing (:mod:`washout.mpc`).

Four decoupled channels, each a linear model with the vestibular models of
:mod:`washout.vestibular` on the *error* between platform and vehicle cue (the models are
linear, so ``G(f_p) - G(f_v) = G(f_p - f_v)``: one filter per cue instead of two):

* ``x`` (surge with pitch) and ``y`` (sway with roll): platform position p, velocity v,
  acceleration a (input: jerk j) and tilt angle theta, rate omega, angular acceleration
  alpha (input: angular jerk); the specific force at the head, linearised for small tilt
  (DESIGN.md sign sense, head at height h above P, :func:`washout.evaluate.platform_cues`)::

      f_x = a_x - g theta_pitch + h alpha_pitch,     f_y = a_y + g theta_roll - h alpha_roll

  the otolith on ``f - r_f`` and the canal on ``omega - r_w`` (11 states, 2 inputs);
* ``z`` (heave): p, v, a, the otolith on ``a - r_f`` (5 states, 1 input);
* ``yaw``: angle, rate, acceleration, the canal on ``rate - r_w`` (6 states, 1 input).

Time grid: ``n_fine`` steps of the MPC period T, then ``n_coarse`` steps of ``m T`` (a
longer horizon for the same number of variables; every knot lies on the MPC's period grid,
so a plan is piecewise constant in jerk on that grid). Exact zero-order-hold
discretisation of inputs and references (matrix exponential of the augmented system).

Condensed QP in z = (U, s) (inputs, tilt-rate slacks)::

    min 1/2 z' H z + q' z    s.t.  G z <= h,  A z = b,  lb <= z <= ub

with the stacked prediction ``X = Phi x0 + Gamma U + Psi R`` (R the predicted reference),
the cost ``sum_k dt_k (x_k' Q x_k + u_k' Ru u_k + w_s s_k^2)``, Q = perceived-error weights
(``C' C`` of the vestibular outputs) plus excursion, rate and acceleration weights, the box,
velocity and acceleration bounds at every knot, ``|omega_k| <= thr + s_k`` (soft tilt rate)
and the terminal condition ``v_N = a_N = 0`` (and ``omega_N = alpha_N = 0``): the plan ends
at rest inside the box, so that holding its last knot is always a safe continuation.
H and the constraint matrices depend on the grid only; per solve only q, h and b change
(matrix-vector products).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from washout.vestibular import otolith, semicircular_canal

FloatArray = NDArray[np.float64]

GRAVITY = 9.81


def _ss(model: object) -> tuple[FloatArray, FloatArray, FloatArray]:
    A, B, C, _ = model._ss  # type: ignore[attr-defined]
    return np.asarray(A, float), np.asarray(B, float)[:, 0], np.asarray(C, float)[0]


@dataclass(frozen=True)
class ChannelSpec:
    """One channel's continuous model, weights and bounds (SI, rad).

    Attributes
    ----------
    name : "x", "y", "z" or "yaw"
    A, B, E : continuous x' = A x + B u + E r
    Q : (n, n) state weight per second; ``r_weight`` (m,) input weights per second
    lower, upper : (n,) state bounds at the knots (+-inf: none)
    terminal : indices of the states that must be 0 at the last knot
    kin : (2, 3) indices of the kinematic states (value, rate, acceleration) of the two
        platform coordinates this channel drives (-1 where it drives only one)
    dof : (2,) the pose coordinates (0-5: x, y, z, roll, pitch, yaw), -1 for none
    rate_index : index of the tilt rate for the soft tilt-rate bound, -1 for none
    rate_threshold : rad/s; slack_weight : weight per second on the slack squared
    input_bound : (m,) |u| bound (jerk m/s^3, rad/s^3)
    """

    name: str
    A: FloatArray
    B: FloatArray
    E: FloatArray
    Q: FloatArray
    r_weight: FloatArray
    lower: FloatArray
    upper: FloatArray
    terminal: tuple[int, ...]
    kin: tuple[tuple[int, int, int], ...]
    dof: tuple[int, ...]
    rate_index: int
    rate_threshold: float
    slack_weight: float
    input_bound: FloatArray


def _block(*blocks: FloatArray) -> FloatArray:
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i:i + k, i:i + k] = b
        i += k
    return out


_CHAIN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])  # p' = v, v' = a


def pair_spec(name: str, sign: float, head_height: float, w: dict[str, float],
              box: tuple[float, float, float, float], limits: dict[str, float],
              dof: tuple[int, int]) -> ChannelSpec:
    """The x-pitch (sign -1) or y-roll (sign +1) channel (module notes).

    ``w`` weights: force, rotation, position, velocity, acceleration, jerk, tilt,
    tilt_rate, tilt_acceleration, angular_jerk, tilt_rate_excess. ``box``: (p_lo, p_hi,
    theta_lo, theta_hi) relative to home. ``limits``: velocity, acceleration, jerk,
    angular_velocity, angular_acceleration, angular_jerk, tilt_rate_threshold.
    """
    Ao, Bo, Co = _ss(otolith())
    Ac, Bc, Cc = _ss(semicircular_canal())
    A = _block(_CHAIN, _CHAIN, Ao, Ac)
    n = A.shape[0]
    B = np.zeros((n, 2))
    B[2, 0] = 1.0
    B[5, 1] = 1.0
    # otolith input f - r_f, f = a + sign (g theta - h alpha)
    f_row = np.zeros(n)
    f_row[2], f_row[3], f_row[5] = 1.0, sign * GRAVITY, -sign * head_height
    A[6:8, :] += np.outer(Bo, f_row)
    A[8:11, 4] += Bc  # canal input omega - r_w
    E = np.zeros((n, 2))
    E[6:8, 0] = -Bo
    E[8:11, 1] = -Bc
    Q = np.zeros((n, n))
    Q[6:8, 6:8] = w["force"] * np.outer(Co, Co)
    Q[8:11, 8:11] = w["rotation"] * np.outer(Cc, Cc)
    for i, key in enumerate(("position", "velocity", "acceleration", "tilt", "tilt_rate",
                             "tilt_acceleration")):
        Q[i, i] += w[key]
    inf = np.inf
    lower = np.full(n, -inf)
    upper = np.full(n, inf)
    lower[0], upper[0], lower[3], upper[3] = box
    for i, key in ((1, "velocity"), (2, "acceleration"), (4, "angular_velocity"),
                   (5, "angular_acceleration")):
        lower[i], upper[i] = -limits[key], limits[key]
    return ChannelSpec(name, A, B, E, Q, np.array([w["jerk"], w["angular_jerk"]]), lower,
                       upper, (1, 2, 4, 5), ((0, 1, 2), (3, 4, 5)), dof, 4,
                       limits["tilt_rate_threshold"], w["tilt_rate_excess"],
                       np.array([limits["jerk"], limits["angular_jerk"]]))


def _single_axis_spec(name: str, sensor: tuple[FloatArray, FloatArray, FloatArray],
                      driven: int, cue: str, costs: tuple[str, str, str], jerk: str,
                      box: tuple[float, float], bands: tuple[float, float, float],
                      w: dict[str, float], output: int) -> ChannelSpec:
    """One axis without tilt: the chain x, x_dot, x_ddot (jerk input) and the vestibular
    ``sensor`` (A, B, C) on state ``driven`` minus the vehicle's cue, weighted ``w[cue]``;
    ``costs`` weight the chain's states, ``bands`` are (box is the first) the velocity,
    acceleration and jerk limits."""
    As, Bs, Cs = sensor
    k = As.shape[0]
    A = _block(_CHAIN, As)
    n = A.shape[0]
    A[3:3 + k, driven] += Bs
    B = np.zeros((n, 1))
    B[2, 0] = 1.0
    E = np.zeros((n, 1))
    E[3:3 + k, 0] = -Bs
    Q = np.zeros((n, n))
    Q[3:3 + k, 3:3 + k] = w[cue] * np.outer(Cs, Cs)
    for i, key in enumerate(costs):
        Q[i, i] += w[key]
    lower = np.full(n, -np.inf)
    upper = np.full(n, np.inf)
    lower[0], upper[0] = box
    velocity, acceleration, jerk_limit = bands
    lower[1], upper[1] = -velocity, velocity
    lower[2], upper[2] = -acceleration, acceleration
    return ChannelSpec(name, A, B, E, Q, np.array([w[jerk]]), lower, upper, (1, 2),
                       ((0, 1, 2),), (output,), -1, 0.0, 0.0, np.array([jerk_limit]))


def heave_spec(w: dict[str, float], box: tuple[float, float], limits: dict[str, float]
               ) -> ChannelSpec:
    """The z channel: p, v, a and the otolith on ``a - r_f``."""
    return _single_axis_spec("z", _ss(otolith()), 2, "force",
                             ("position", "velocity", "acceleration"), "jerk", box,
                             (limits["velocity"], limits["acceleration"], limits["jerk"]),
                             w, 2)


def yaw_spec(w: dict[str, float], box: tuple[float, float], limits: dict[str, float]
             ) -> ChannelSpec:
    """The yaw channel: angle, rate, acceleration and the canal on ``rate - r_w``."""
    return _single_axis_spec("yaw", _ss(semicircular_canal()), 1, "rotation",
                             ("tilt", "tilt_rate", "tilt_acceleration"), "angular_jerk", box,
                             (limits["angular_velocity"], limits["angular_acceleration"],
                              limits["angular_jerk"]), w, 5)


def discretize(A: FloatArray, B: FloatArray, E: FloatArray, dt: float
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact zero-order hold of ``x' = A x + B u + E r`` over dt: (Ad, Bd, Ed)."""
    n, m, q = A.shape[0], B.shape[1], E.shape[1]
    M = np.zeros((n + m + q, n + m + q))
    M[:n, :n], M[:n, n:n + m], M[:n, n + m:] = A, B, E
    F = expm(M * dt)
    return F[:n, :n], F[:n, n:n + m], F[:n, n + m:]


class CondensedQP:
    """The condensed QP of one channel on a fixed grid (module notes).

    Parameters
    ----------
    spec : ChannelSpec
    steps : (N,) s, the grid's step lengths
    """

    def __init__(self, spec: ChannelSpec, steps: FloatArray) -> None:
        self.spec = spec
        self.steps = np.asarray(steps, dtype=float)
        A, B, E = spec.A, spec.B, spec.E
        n, m, q = A.shape[0], B.shape[1], E.shape[1]
        N = len(self.steps)
        self.n, self.m, self.q, self.N = n, m, q, N
        self.n_kinematic = 3 * len(spec.kin)
        """The first states are the platform's (value, rate, acceleration per coordinate);
        the rest the vestibular error filters'."""
        self.disc = [discretize(A, B, E, float(dt)) for dt in self.steps]
        Phi = np.zeros((N * n, n))
        Gam = np.zeros((N * n, N * m))
        Psi = np.zeros((N * n, N * q))
        x_phi = np.eye(n)
        for k, (Ad, Bd, Ed) in enumerate(self.disc):
            rows = slice(k * n, (k + 1) * n)
            prev = slice((k - 1) * n, k * n)
            Phi[rows] = Ad @ x_phi
            x_phi = Phi[rows]
            if k > 0:
                Gam[rows, :k * m] = Ad @ Gam[prev, :k * m]
                Psi[rows, :k * q] = Ad @ Psi[prev, :k * q]
            Gam[rows, k * m:(k + 1) * m] = Bd
            Psi[rows, k * q:(k + 1) * q] = Ed
        self.Phi, self.Gam, self.Psi = Phi, Gam, Psi
        Qb = np.zeros((N * n, N * n))
        for k, dt in enumerate(self.steps):
            Qb[k * n:(k + 1) * n, k * n:(k + 1) * n] = dt * spec.Q
        self._QG = Qb @ Gam  # q = Gam' Qb (Phi x0 + Psi R)
        soft = spec.rate_index >= 0 and spec.slack_weight > 0.0
        self.n_slack = N if soft else 0
        nu = N * m
        nz = nu + self.n_slack
        H = np.zeros((nz, nz))
        H[:nu, :nu] = Gam.T @ Qb @ Gam + np.diag(np.repeat(self.steps, m)
                                                  * np.tile(spec.r_weight, N))
        if soft:
            H[nu:, nu:] = np.diag(self.steps * spec.slack_weight)
        self.H = 0.5 * (H + H.T)
        # inequality rows: state bounds at every knot, then the soft tilt-rate rows
        sel, sign, bound = [], [], []
        for k in range(N):
            for i in range(n):
                for s, lim in ((1.0, spec.upper[i]), (-1.0, -spec.lower[i])):
                    if np.isfinite(lim):
                        sel.append(k * n + i)
                        sign.append(s)
                        bound.append(lim)
        self._sel = np.array(sel, dtype=int)
        self._sign = np.array(sign)
        G_state = self._sign[:, None] * Gam[self._sel]
        G_state = np.hstack([G_state, np.zeros((len(sel), self.n_slack))])
        self._h_state = np.array(bound)
        rows = [G_state]
        self._h_soft = np.zeros(0)
        if soft:
            r = spec.rate_index
            idx = np.arange(N) * n + r
            Gs = np.zeros((2 * N, nz))
            Gs[:N, :nu] = Gam[idx]
            Gs[N:, :nu] = -Gam[idx]
            Gs[:N, nu:] = -np.eye(N)
            Gs[N:, nu:] = -np.eye(N)
            rows.append(Gs)
            self._soft_sel = np.concatenate([idx, idx])
            self._soft_sign = np.concatenate([np.ones(N), -np.ones(N)])
            self._h_soft = np.full(2 * N, spec.rate_threshold)
        self.G = np.vstack(rows)
        term = [(N - 1) * n + i for i in spec.terminal]
        self._term = np.array(term, dtype=int)
        self.A_eq = np.hstack([Gam[self._term], np.zeros((len(term), self.n_slack))])
        ub = np.concatenate([np.tile(spec.input_bound, N), np.full(self.n_slack, np.inf)])
        lb = np.concatenate([-np.tile(spec.input_bound, N), np.zeros(self.n_slack)])
        self.lb, self.ub = lb, ub

    def free_response(self, x0: FloatArray, R: FloatArray) -> FloatArray:
        """``Phi x0 + Psi R`` (N n,): the prediction with zero input."""
        return self.Phi @ x0 + self.Psi @ R.reshape(-1)

    def vectors(self, x0: FloatArray, R: FloatArray
                ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """q, h, b of the QP for initial state x0 (n,) and references R (N, q)."""
        free = self.free_response(x0, R)
        q = np.zeros(self.H.shape[0])
        q[:self.N * self.m] = self._QG.T @ free
        h_state = self._h_state - self._sign * free[self._sel]
        if self.n_slack:
            h_soft = self._h_soft - self._soft_sign * free[self._soft_sel]
            h = np.concatenate([h_state, h_soft])
        else:
            h = h_state
        b = -free[self._term]
        return q, h, b

    def trajectory(self, x0: FloatArray, R: FloatArray, U: FloatArray) -> FloatArray:
        """States at the knots 0..N (N + 1, n) for inputs U (N, m)."""
        X = (self.free_response(x0, R) + self.Gam @ U.reshape(-1)).reshape(self.N, self.n)
        return np.vstack([x0[None, :], X])

    def cost(self, z: FloatArray, q: FloatArray) -> float:
        """``1/2 z' H z + q' z`` (the QP's objective without its constant)."""
        return float(0.5 * z @ self.H @ z + q @ z)
