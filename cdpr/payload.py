"""Who is in the cabin: the payload's mass and centre of mass from the load cells.

Seed 001 paper 3 (payload estimation, Eq. (34)) estimates the payload at a level static
pose from the tension sensors: J^T tau = (0, 0, -m g, -m g y_g, m g x_g, 0) (their sign
convention; ours, A tau = w = -w_g of :mod:`cdpr.dynamics` Eq. (16) with g = (0, 0, -g),
is the negation). Here it is generalised to any orientation and to a moving platform:
over a window of K samples (pose x_k, measured tensions tau_k, and where the platform
moves its twist and accelerations), the required wrench of Eq. (19),

    A(x_k) tau_k = m [a_k - g ; I1_k alpha_k + w_k x I1_k w_k]
                   + [[alpha_k]x + [w_k]x^2 ; -[a_k - g]x] R_k (m c_p),

is linear in theta = (m, m c_p) (c_p: com in the platform frame F_p, m). I1_k is the
inertia per kg about P in base axes, R (I_G / m0 + |c0|^2 I - c0 c0^T) R^T: the file's
inertia scaled with the mass (as :meth:`cdpr.robot.Robot.with_mass` does) and the
parallel-axis term at the prior com c0 (quadratic in c, ~0.4 % of I_G for 5 cm; taken
as known). Stacking the 6 K rows gives H theta = y, solved by weighted least squares
(each of the 6 wrench rows weighted by its own residual scatter, one refinement).

Observability: at a level pose the z row of R c_p multiplies (a - g) x e_z = 0 in the
moments, so z_g does not enter the static wrench (the paper's Eq. (34) has no z_g) and
is not estimated; it becomes observable when the window holds roll/pitch (or horizontal
acceleration) large enough. :func:`estimate_payload` keeps the prior z_g and says so
(``z_observable`` False) unless that column's singular value is at least
``z_threshold`` (relative to the mass column's).

Uncertainty: sigma^2 = RSS / (6 K - p) of the weighted residuals, cov(theta) =
sigma^2 (H^T H)^-1, and the com's by the delta method for c = (m c)/m:
J = [-(m c)/m^2, I/m]. Pure functions, arrays in, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.kinematics import inverse_kinematics_rotation
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy

FloatArray = NDArray[np.float64]

Z_THRESHOLD = 0.02
"""Least singular value of the z_g column (relative to the mass column's, both in N per
unit of theta) for z_g to count as observable."""


@dataclass(frozen=True, slots=True)
class PayloadEstimate:
    """A payload estimate: mass (kg), com in F_p (m), their standard errors, and what the
    window supported.

    Attributes
    ----------
    mass : float, kg.
    com : ndarray (3,), m, platform frame (z: the prior's unless ``z_observable``).
    mass_sigma : float, kg (one standard error).
    com_sigma : ndarray (3,), m (z: 0 when not observable: it was not estimated).
    residual_rms : float, weighted residual RMS (unitless; 1 for a consistent model).
    samples : int, poses in the window.
    z_observable : bool.
    """

    mass: float
    com: FloatArray
    mass_sigma: float
    com_sigma: FloatArray
    residual_rms: float
    samples: int
    z_observable: bool


def _cross(v: FloatArray) -> FloatArray:
    """[v]x for a stack (..., 3) -> (..., 3, 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def regressor(robot: Robot, rotations: ArrayLike, acceleration: ArrayLike | None = None,
              angular_velocity: ArrayLike | None = None,
              angular_acceleration: ArrayLike | None = None,
              com_prior: ArrayLike | None = None) -> FloatArray:
    """The regressor Phi_k (K, 6, 4) with A(x_k) tau_k = Phi_k (m, m c_p) (module
    docstring); rotations (K, 3, 3); the motion terms (K, 3) each, base frame, m/s^2,
    rad/s, rad/s^2 (None: static)."""
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    K = R.shape[0]
    zero = np.zeros((K, 3))
    a = zero if acceleration is None else np.asarray(acceleration, dtype=float).reshape(K, 3)
    w = zero if angular_velocity is None else np.asarray(angular_velocity,
                                                         dtype=float).reshape(K, 3)
    al = zero if angular_acceleration is None else np.asarray(angular_acceleration,
                                                              dtype=float).reshape(K, 3)
    c0 = np.asarray(robot.com if com_prior is None else com_prior, dtype=float)
    g = np.asarray(robot.gravity, dtype=float)
    i_unit = robot.inertia / robot.mass + (c0 @ c0) * np.eye(3) - np.outer(c0, c0)
    I1 = R @ i_unit @ R.transpose(0, 2, 1)  # (K, 3, 3), per kg, base axes
    ag = a - g
    phi = np.zeros((K, 6, 4))
    phi[:, :3, 0] = ag
    h = np.einsum("kij,kj->ki", I1, w)
    phi[:, 3:, 0] = np.einsum("kij,kj->ki", I1, al) + np.cross(w, h)
    W = _cross(w)
    force_map = _cross(al) + W @ W  # f = ... + (alpha x v + w x (w x v)), v = R m c_p
    moment_map = -_cross(ag)  # n = ... + v x (a - g)
    phi[:, :3, 1:] = force_map @ R
    phi[:, 3:, 1:] = moment_map @ R
    return phi


def measured_wrenches(robot: Robot, positions: ArrayLike, rotations: ArrayLike,
                      tensions: ArrayLike) -> FloatArray:
    """A(x_k) tau_k (K, 6): the wrench the measured tensions exert at each pose, N, N m."""
    P = np.asarray(positions, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    T = np.asarray(tensions, dtype=float).reshape(P.shape[0], -1)
    out = np.empty((P.shape[0], 6))
    for k in range(P.shape[0]):
        A = inverse_kinematics_rotation(robot, P[k], R[k]).structure_matrix
        out[k] = A @ T[k]
    return out


def estimate_payload(robot: Robot, positions: ArrayLike, rpy: ArrayLike,
                     tensions: ArrayLike, acceleration: ArrayLike | None = None,
                     angular_velocity: ArrayLike | None = None,
                     angular_acceleration: ArrayLike | None = None,
                     z_threshold: float = Z_THRESHOLD,
                     wrenches: ArrayLike | None = None) -> PayloadEstimate:
    """Least-squares payload (m, c_p) of a window of K samples (module docstring).

    Parameters
    ----------
    robot : Robot (6-dof); its com is the prior (z_g where unobservable) and its inertia
        per kg the rotational term's.
    positions, rpy : (K, 3) each: the measured poses, m and rad.
    tensions : (K, n_cables): the load cells, N.
    acceleration, angular_velocity, angular_acceleration : (K, 3) each, optional: the
        platform's motion (base frame; None where it holds still).
    z_threshold : see :data:`Z_THRESHOLD`.
    wrenches : (K, 6), optional: :func:`measured_wrenches` of the same samples, computed
        already (the loop does it as the samples come, ~20 us each, so that the estimate's
        tick does not pay ~0.6 ms of IK).

    Raises
    ------
    ValueError
        Non-finite input, wrong shapes, fewer than one pose, or a planar robot.
    """
    if robot.dof != 6:
        raise ValueError("payload: the estimate needs a 6-dof robot")
    P = np.asarray(positions, dtype=float).reshape(-1, 3)
    K = P.shape[0]
    angles = np.asarray(rpy, dtype=float).reshape(K, 3)
    T = np.asarray(tensions, dtype=float)
    if K < 1 or T.shape != (K, robot.n_cables):
        raise ValueError(f"payload: need K >= 1 poses and tensions of shape (K, "
                         f"{robot.n_cables}), got {K} poses, tensions {T.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(angles)) and
            np.all(np.isfinite(T))):
        raise ValueError("payload: poses and tensions must be finite")
    R = np.stack([matrix_from_rpy(r) for r in angles])
    y = measured_wrenches(robot, P, R, T) if wrenches is None else \
        np.asarray(wrenches, dtype=float).reshape(K, 6)
    phi = regressor(robot, R, acceleration, angular_velocity, angular_acceleration)
    # is z_g observable? the z column against the mass column
    cols = phi.reshape(-1, 4)
    scale = float(np.linalg.norm(cols[:, 0])) or 1.0
    z_obs = bool(np.linalg.norm(cols[:, 3]) / scale >= z_threshold and
                 np.linalg.svd(cols / np.linalg.norm(cols, axis=0).clip(1e-300),
                               compute_uv=False)[-1] >= z_threshold)
    c0 = np.asarray(robot.com, dtype=float)
    if z_obs:
        H3, y3, p = phi, y, 4
    else:  # m c_z = m z0: move the known part to the right-hand side
        H3 = phi[:, :, :3].copy()
        H3[:, :, 0] += phi[:, :, 3] * c0[2]
        y3 = y
        p = 3
    weights = np.ones(6)
    for _ in range(2):  # ordinary, then rows weighted by their own residual scatter
        Hw = (H3 * weights[None, :, None]).reshape(-1, p)
        yw = (y3 * weights[None, :]).reshape(-1)
        theta, *_ = np.linalg.lstsq(Hw, yw, rcond=None)
        resid = (y3 - np.einsum("krp,p->kr", H3, theta))
        row_rms = np.sqrt(np.mean(resid * resid, axis=0))
        floor = max(float(row_rms.max()) * 1e-6, 1e-12)
        weights = 1.0 / np.maximum(row_rms, floor)
    Hw = (H3 * weights[None, :, None]).reshape(-1, p)
    yw = (y3 * weights[None, :]).reshape(-1)
    theta, *_ = np.linalg.lstsq(Hw, yw, rcond=None)
    r = yw - Hw @ theta
    dof = max(Hw.shape[0] - p, 1)
    sigma2 = float(r @ r) / dof
    cov = sigma2 * np.linalg.pinv(Hw.T @ Hw)
    m = float(theta[0])
    v = np.array([theta[1], theta[2], theta[3] if z_obs else m * c0[2]])
    com = v / m
    J = np.zeros((3, p))
    J[:, 0] = -v / (m * m)
    if not z_obs:
        J[2, 0] = 0.0  # z = z0 exactly
    for i in range(p - 1):
        J[i, 1 + i] = 1.0 / m
    cov_c = J @ cov @ J.T
    return PayloadEstimate(mass=m, com=com, mass_sigma=math.sqrt(max(cov[0, 0], 0.0)),
                           com_sigma=np.sqrt(np.clip(np.diag(cov_c), 0.0, None)),
                           residual_rms=math.sqrt(sigma2), samples=K, z_observable=z_obs)


def payload_problem(robot: Robot, estimate: PayloadEstimate, k_sigma: float = 2.0
                    ) -> str | None:
    """Why an estimate may not be used (one line), or None: the mass outside the robot's
    ``mass_range`` or the com further than ``platform.com_range`` (m, per axis) from the
    file's com, each by more than ``k_sigma`` standard errors (a payload at the range's
    end is not refused for its estimate's noise)."""
    lo, hi = robot.mass_range
    m, dm = estimate.mass, k_sigma * estimate.mass_sigma
    if not math.isfinite(m) or m - dm > hi:
        return f"payload out of range: {m:.0f} kg > {hi:.0f} kg"
    if m + dm < lo:
        return f"payload out of range: {m:.0f} kg < {lo:.0f} kg"
    bound = float(getattr(robot, "com_range", math.inf))
    offset = np.asarray(estimate.com, dtype=float) - np.asarray(robot.com, dtype=float)
    if not np.all(np.isfinite(offset)):
        return "payload out of range: com not finite"
    excess = np.abs(offset) - k_sigma * np.asarray(estimate.com_sigma, dtype=float)
    worst = int(np.argmax(excess))
    if excess[worst] > bound:
        axis = "xyz"[worst]
        return (f"payload out of range: com {axis} offset {offset[worst] * 100:+.1f} cm, "
                f"beyond +-{bound * 100:.1f} cm")
    return None


PLANT_MASS_MAX_KG = 1000.0
"""The largest ``--plant-mass`` accepted (a payload out of the robot's range is a use of
the flag: the bridge must then refuse it, so the flag is not bounded by mass_range)."""


def plant_robot(robot: Robot, mass: float | None = None, com: str | None = None) -> Robot:
    """The plant's true platform: ``robot`` with ``--plant-mass KG`` and ``--plant-com
    X,Y,Z`` (F_p, m; None: the file's), inertia scaled with the mass.

    Raises
    ------
    ValueError
        One line naming the flag and the reason.
    """
    if mass is None and com is None:
        return robot
    m = robot.mass if mass is None else mass
    if not (math.isfinite(m) and 0.0 < m <= PLANT_MASS_MAX_KG):
        raise ValueError(f"--plant-mass must be within 0-{PLANT_MASS_MAX_KG:g} kg, got {m}")
    c = None
    if com is not None:
        try:
            values = [float(v) for v in com.replace(" ", "").split(",")]
        except ValueError:
            raise ValueError(f"--plant-com must be X,Y,Z in m (platform frame), got "
                             f"{com!r}") from None
        if len(values) != 3 or not all(math.isfinite(v) and abs(v) <= 2.0 for v in values):
            raise ValueError(f"--plant-com must be 3 finite numbers within +-2 m (X,Y,Z, "
                             f"platform frame), got {com!r}")
        c = np.array(values)
    return robot.with_payload(m, c)


def motion_from_poses(t: ArrayLike, positions: ArrayLike, rpy: ArrayLike
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The platform's motion at the interior samples of a measured pose series, for the
    dynamic terms of :func:`estimate_payload`: acceleration (K-2, 3), m/s^2, angular
    velocity and acceleration (K-2, 3 each), rad/s and rad/s^2, by central differences
    on the (possibly uneven) times ``t`` (K,), s.

    The angular terms are the roll/pitch/yaw rates and their derivatives, i.e. E = I of
    seed 001 paper 3 Eq. (6): exact at a level pose, first order near it (the soft start
    at home). A central second difference of step h attenuates a sinusoid of angular
    frequency w by (2 - 2 cos(w h)) / (w h)^2: 0.985 for the plant's 6.7 Hz bounce sampled
    at 100 Hz."""
    tt = np.asarray(t, dtype=float).reshape(-1)
    x = np.concatenate([np.asarray(positions, dtype=float).reshape(-1, 3),
                        np.unwrap(np.asarray(rpy, dtype=float).reshape(-1, 3), axis=0)], axis=1)
    if tt.size < 3 or x.shape[0] != tt.size:
        raise ValueError(f"payload: need >= 3 poses with times, got {tt.size} times and "
                         f"{x.shape[0]} poses")
    h1 = (tt[1:-1] - tt[:-2])[:, None]
    h2 = (tt[2:] - tt[1:-1])[:, None]
    if np.any(h1 <= 0.0) or np.any(h2 <= 0.0):
        raise ValueError("payload: pose times must increase")
    d1 = (x[1:-1] - x[:-2]) / h1
    d2 = (x[2:] - x[1:-1]) / h2
    acc = 2.0 * (d2 - d1) / (h1 + h2)
    vel = (x[2:] - x[:-2]) / (h1 + h2)
    return acc[:, :3], vel[:, 3:], acc[:, 3:]
