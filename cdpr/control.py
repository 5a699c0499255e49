"""Task-space robust PID with internal forces (seed 002, Eqs. (26)-(31)).

The controller works on the platform pose error and returns cable tensions:

* Eq. (26), the task-space PID wrench::

      f = K_V de/dt + K_P e + K_I int_0^t e ds,     e = x_d - x  (6,)

  Position error in m; orientation error as the rotation vector of R_d R^T (rad, base
  frame; to first order the paper's Euler-angle error mapped by E^T, without the
  singularities), its rate being w_d - w (rad/s). A feed-forward wrench w_ff (for example
  the dynamics wrench the setpoint's tensions exert) may be added: f_total = w_ff + f. The
  paper's law has none (the integral takes up gravity); with it the PID only corrects.
* Eqs. (27)-(30): tau = tau_bar + Q, with the minimum-norm solution tau_bar = A^+ f_total
  (Eq. (28); A the 6 x m structure matrix of :mod:`cdpr.kinematics`, A tau = w, so the
  paper's -J^T is A) and internal forces Q = N(A) c in the null space of A (Eqs. (29)-(30),
  A Q = 0). We take c so that tau is nearest to reference tensions tau_ref (the setpoint's
  feed-forward tensions, or mid-range): Q = (I - A^+ A) tau_ref, i.e.
  tau = tau_ref + A^+ (f_total - A tau_ref) (:func:`cdpr.tension.closed_form.min_norm_solution`).
* Eq. (31), tensionability, here the full box tau_min <= tau <= tau_max: when the nearest
  internal force leaves the box, the box-constrained distribution of the same wrench
  (:func:`cdpr.tension.distribute`, ``qp``) chooses c; if no tension in the box exerts the
  wrench, the nearest admissible tensions are returned and ``feasible`` is False.

Gains (seed 002 Sect. 4, experiments): K_P = 10000, K_V = 3000, K_I = 1000 on every axis
(SI: N/m, N s/m, N/(m s); N m/rad, ... for rotations). The integral is clamped
(``integral_limit``) so that a long saturation cannot wind it up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.tension import distribute
from cdpr.tension.closed_form import min_norm_solution

FloatArray = NDArray[np.float64]


def rotation_error(R_d: FloatArray, R: FloatArray) -> FloatArray:
    """Rotation vector phi of R_d R^T (rad, base frame): exp([phi]x) R = R_d.

    Axis-angle by the standard log map, stable for small angles (phi ~ vee(R_d R^T - its
    transpose) / 2) and valid up to |phi| < pi.
    """
    E = R_d @ R.T
    cos_t = max(-1.0, min(1.0, 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)))
    t = math.acos(cos_t)
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    if cos_t > -0.99:  # t < ~3.0 rad: phi = t / (2 sin t) vee(E - E^T)
        s = math.sin(t)
        scale = 0.5 + t * t / 12.0 if s < 1e-6 else 0.5 * t / s
        return scale * v
    # near pi: (E + E^T) / 2 - cos t I = (1 - cos t) k k^T; the sign of k from vee(E - E^T)
    B = 0.5 * (E + E.T) - cos_t * np.eye(3)
    j = int(np.argmax(np.diag(B)))
    k = B[:, j] / math.sqrt(B[j, j] * (1.0 - cos_t))
    if float(k @ v) < 0.0:
        k = -k
    return t * k


def pose_error(position_d: ArrayLike, R_d: FloatArray, position: ArrayLike,
               R: FloatArray) -> FloatArray:
    """e = [p_d - p; phi(R_d R^T)] (m, rad), the pose error of Eq. (26)."""
    out = np.empty(6)
    out[:3] = np.asarray(position_d, dtype=float) - np.asarray(position, dtype=float)
    out[3:] = rotation_error(R_d, R)
    return out


def pid_wrench(error: FloatArray, integral: FloatArray, rate: FloatArray, kp: FloatArray,
               ki: FloatArray, kv: FloatArray) -> FloatArray:
    """Seed 002 Eq. (26): f = K_V de/dt + K_P e + K_I int e (N, N m), diagonal gains (6,)."""
    return kv * rate + kp * error + ki * integral


def internal_force_tensions(A: FloatArray, wrench: FloatArray, tension_min: FloatArray,
                            tension_max: FloatArray, reference: FloatArray
                            ) -> tuple[FloatArray, bool]:
    """Seed 002 Eqs. (27)-(31): tensions tau = A^+ w + Q, Q = (I - A^+ A) tau_ref in N(A),
    inside [tension_min, tension_max] (N); see the module docstring.

    Returns (tensions (m,), feasible): feasible is False when no tension in the box exerts
    ``wrench`` (then the nearest admissible tensions of the box distribution).
    """
    tau = min_norm_solution(A, wrench, reference)
    if tau is not None and np.all(tau >= tension_min) and np.all(tau <= tension_max):
        return tau, True
    sol = distribute(A, wrench, tension_min, tension_max, "qp", previous=reference)
    return np.asarray(sol.tensions, dtype=float), bool(sol.feasible)


def _axis_gains(value: float | ArrayLike) -> FloatArray:
    out = np.broadcast_to(np.asarray(value, dtype=float), (6,)).copy()
    out.setflags(write=False)
    return out


@dataclass
class RobustPID:
    """Seed 002's controller with state (the error integral).

    Parameters
    ----------
    tension_min, tension_max : array_like (m,), N.
    kp, ki, kv : float or (6,), gains of Eq. (26) (paper's experiment values by default).
    integral_limit : float or (6,), |int e| clamp (m s, rad s).
    """

    tension_min: ArrayLike
    tension_max: ArrayLike
    kp: float | ArrayLike = 10000.0
    ki: float | ArrayLike = 1000.0
    kv: float | ArrayLike = 3000.0
    integral_limit: float | ArrayLike = 0.05
    integral: FloatArray = field(default_factory=lambda: np.zeros(6))
    feasible: bool = True

    def __post_init__(self) -> None:
        self.tension_min = np.asarray(self.tension_min, dtype=float)
        self.tension_max = np.asarray(self.tension_max, dtype=float)
        if np.any(self.tension_min > self.tension_max):
            raise ValueError("tension_min: must not exceed tension_max")
        self._kp, self._ki, self._kv = (_axis_gains(self.kp), _axis_gains(self.ki),
                                        _axis_gains(self.kv))
        self._limit = _axis_gains(self.integral_limit)
        self._mid = 0.5 * (self.tension_min + self.tension_max)

    def reset(self) -> None:
        """Zero the integral."""
        self.integral = np.zeros(6)

    def update(self, A: FloatArray, error: FloatArray, rate: FloatArray, dt: float,
               feed_forward: FloatArray | None = None,
               reference: FloatArray | None = None) -> FloatArray:
        """Integrate the error over ``dt`` (s) and return the tensions (m,), N.

        ``A`` the structure matrix at the measured pose; ``error``/``rate`` the pose error
        and its rate (:func:`pose_error`, (6,)); ``feed_forward`` a wrench added to the PID
        (N, N m); ``reference`` the tensions the internal forces aim at (mid-range if None).
        """
        self.integral = np.clip(self.integral + error * dt, -self._limit, self._limit)
        f = pid_wrench(error, self.integral, rate, self._kp, self._ki, self._kv)
        if feed_forward is not None:
            f = f + feed_forward
        ref = self._mid if reference is None else reference
        tau, self.feasible = internal_force_tensions(A, f, self.tension_min,
                                                     self.tension_max, ref)
        return tau
