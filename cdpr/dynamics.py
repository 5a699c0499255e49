"""The wrench the cables must produce: inertia, Coriolis/centrifugal and gravity terms.

Seed 001 paper 3 Eqs. (10)-(16), with the centre of mass G off the reference point P
(c = R c_p, c_p the com in F_p, all vectors in the base frame):

    H = [[m I, -m [c]x], [m [c]x, I_P]],  I_P = R I_G R^T - m [c]x [c]x   (Eqs. (11)-(13))
    C xd = [m w x (w x c) ; w x I_P w]                                    (Eq. (15))
    w_g = [m g ; m c x g]                                                 (Eq. (16))
    A tau = w = H [a ; alpha] + C xd - w_g - w_e                          (Eq. (19))

a = acceleration of P, w = angular velocity, alpha = angular acceleration (base frame).
For c = 0 this is the Newton-Euler form of seed 002 Eq. (5); seed 002 Eqs. (10)-(14)
write the same dynamics in Euler-angle rates (M = diag(m I, E^T I_P E)), i.e. our moment
rows premultiplied by E^T. Planar robots use rows (fx, fy, mz) of the same expressions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.jit import kernel
from cdpr.robot import Robot

FloatArray = NDArray[np.float64]


def _cross_matrix(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def spatial_inertia(mass: float, com_world: FloatArray, inertia_world: FloatArray) -> FloatArray:
    """H of seed 001 paper 3 Eq. (11), shape (6, 6).

    Parameters
    ----------
    mass : float, kg.
    com_world : ndarray (3,), R c_p: com relative to P in base-frame axes, m.
    inertia_world : ndarray (3, 3), R I_G R^T: inertia about the com in base axes, kg m^2.
    """
    S = _cross_matrix(mass * com_world)
    H = np.empty((6, 6))
    H[:3, :3] = mass * np.eye(3)
    H[:3, 3:] = -S
    H[3:, :3] = S
    H[3:, 3:] = inertia_world - S @ S / mass  # Huygens-Steiner, Eq. (13)
    return H


def gravity_wrench(mass: float, com_world: FloatArray, gravity: FloatArray) -> FloatArray:
    """w_g = [m g ; m c x g] about P (seed 001 paper 3 Eq. (16)), shape (6,)."""
    force = mass * np.asarray(gravity, dtype=float)
    return np.concatenate([force, np.cross(com_world, force)])


def coriolis_wrench(mass: float, com_world: FloatArray, inertia_world: FloatArray,
                    angular_velocity: FloatArray) -> FloatArray:
    """C xd = [m w x (w x c) ; w x I_P w] (seed 001 paper 3 Eq. (15)), shape (6,)."""
    w = np.asarray(angular_velocity, dtype=float)
    S = _cross_matrix(com_world)
    I_P = inertia_world - mass * S @ S
    return np.concatenate([mass * np.cross(w, np.cross(w, com_world)), np.cross(w, I_P @ w)])


WRENCH_CONSTANTS = 16
"""Length of a :class:`WrenchModel`'s constant vector: ``[m, c_p (3), I_G (9, row-major,
scaled to m), g (3)]``."""


@kernel
def wrench_kernel(C: FloatArray, R: FloatArray, acceleration: FloatArray,
                  angular_velocity: FloatArray, angular_acceleration: FloatArray,
                  out: FloatArray) -> None:
    """The required wrench of seed 001 paper 3 Eq. (19) written out (see
    :func:`required_wrench`) into ``out`` (6,): (fx, fy, fz, mx, my, mz), N and N m.

    Parameters
    ----------
    C : ndarray (16,), the constants ``[m, c_p, I_G, g]`` (:data:`WRENCH_CONSTANTS`).
    R : ndarray (9,), platform orientation, row-major.
    acceleration : ndarray (3,), m/s^2 of P; angular_velocity (3,), rad/s;
        angular_acceleration (3,), rad/s^2; all in the base frame.
    out : ndarray (6,), written.
    """
    m = C[0]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = (R[0], R[1], R[2], R[3], R[4], R[5], R[6],
                                                   R[7], R[8])
    bx, by, bz = C[1], C[2], C[3]
    cx = r00 * bx + r01 * by + r02 * bz  # c = R c_p
    cy = r10 * bx + r11 * by + r12 * bz
    cz = r20 * bx + r21 * by + r22 * bz
    j00, j01, j02, j10, j11, j12, j20, j21, j22 = (C[4], C[5], C[6], C[7], C[8], C[9],
                                                   C[10], C[11], C[12])
    # T = R I_G, then R I_G R^T (symmetric)
    t00 = r00 * j00 + r01 * j10 + r02 * j20
    t01 = r00 * j01 + r01 * j11 + r02 * j21
    t02 = r00 * j02 + r01 * j12 + r02 * j22
    t10 = r10 * j00 + r11 * j10 + r12 * j20
    t11 = r10 * j01 + r11 * j11 + r12 * j21
    t12 = r10 * j02 + r11 * j12 + r12 * j22
    t20 = r20 * j00 + r21 * j10 + r22 * j20
    t21 = r20 * j01 + r21 * j11 + r22 * j21
    t22 = r20 * j02 + r21 * j12 + r22 * j22
    cc = cx * cx + cy * cy + cz * cz  # Huygens-Steiner, Eq. (13): + m (|c|^2 I - c c^T)
    i00 = t00 * r00 + t01 * r01 + t02 * r02 + m * (cc - cx * cx)
    i11 = t10 * r10 + t11 * r11 + t12 * r12 + m * (cc - cy * cy)
    i22 = t20 * r20 + t21 * r21 + t22 * r22 + m * (cc - cz * cz)
    i01 = t00 * r10 + t01 * r11 + t02 * r12 - m * cx * cy
    i10 = t10 * r00 + t11 * r01 + t12 * r02 - m * cx * cy
    i02 = t00 * r20 + t01 * r21 + t02 * r22 - m * cx * cz
    i20 = t20 * r00 + t21 * r01 + t22 * r02 - m * cx * cz
    i12 = t10 * r20 + t11 * r21 + t12 * r22 - m * cy * cz
    i21 = t20 * r10 + t21 * r11 + t22 * r12 - m * cy * cz
    ax = acceleration[0] - C[13]
    ay = acceleration[1] - C[14]
    az = acceleration[2] - C[15]
    wx, wy, wz = angular_velocity[0], angular_velocity[1], angular_velocity[2]
    px, py, pz = angular_acceleration[0], angular_acceleration[1], angular_acceleration[2]
    # w x c, then w x (w x c)
    ux, uy, uz = wy * cz - wz * cy, wz * cx - wx * cz, wx * cy - wy * cx
    qx, qy, qz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
    # alpha x c
    sx, sy, sz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx
    # I_P w
    hx = i00 * wx + i01 * wy + i02 * wz
    hy = i10 * wx + i11 * wy + i12 * wz
    hz = i20 * wx + i21 * wy + i22 * wz
    out[0] = m * (ax + sx + qx)
    out[1] = m * (ay + sy + qy)
    out[2] = m * (az + sz + qz)
    out[3] = i00 * px + i01 * py + i02 * pz + (wy * hz - wz * hy) + m * (cy * az - cz * ay)
    out[4] = i10 * px + i11 * py + i12 * pz + (wz * hx - wx * hz) + m * (cz * ax - cx * az)
    out[5] = i20 * px + i21 * py + i22 * pz + (wx * hy - wy * hx) + m * (cx * ay - cy * ax)


class WrenchModel:
    """The required wrench of one robot (and mass), for the 1 kHz loop.

    :meth:`wrench` is :func:`required_wrench` for one pose: the compiled
    :func:`wrench_kernel` on the per-robot constants (mass, com c_p, inertia I_G scaled to
    the mass, gravity) packed once into :attr:`constants`. Kernels that need the wrench
    (the safety limiter's feasibility gate, :mod:`cdpr.gate`) call :func:`wrench_kernel`
    with these constants directly.

    Parameters
    ----------
    robot : Robot
    mass : float, optional; the platform mass with payload, kg (default: the robot file's).
        The inertia scales with it.
    """

    __slots__ = ("_out", "constants", "m")

    def __init__(self, robot: Robot, mass: float | None = None) -> None:
        self.m = robot.mass if mass is None else float(mass)
        scale = self.m / robot.mass
        C = np.empty(WRENCH_CONSTANTS)
        C[0] = self.m
        C[1:4] = np.asarray(robot.com, dtype=float).reshape(3)
        C[4:13] = (np.asarray(robot.inertia, dtype=float) * scale).reshape(9)
        C[13:16] = np.asarray(robot.gravity, dtype=float).reshape(3)
        self.constants = C
        self._out = np.empty(6)
        zero = np.zeros(3)
        wrench_kernel(C, np.eye(3).reshape(9), zero, zero, zero, self._out)  # compile/load

    def wrench(self, R: ArrayLike, acceleration: ArrayLike, angular_velocity: ArrayLike,
               angular_acceleration: ArrayLike,
               ) -> tuple[float, float, float, float, float, float]:
        """(fx, fy, fz, mx, my, mz), N and N m, of seed 001 paper 3 Eq. (19) (see
        :func:`required_wrench`); R (3, 3) or 3 rows of 3 floats, the rest 3 floats each."""
        out = self._out
        wrench_kernel(self.constants, _vec(R, 9), _vec(acceleration, 3),
                      _vec(angular_velocity, 3), _vec(angular_acceleration, 3), out)
        return out[0], out[1], out[2], out[3], out[4], out[5]


def _vec(value: ArrayLike, n: int) -> FloatArray:
    return np.ascontiguousarray(value, dtype=np.float64).reshape(n)


def required_wrench(
    robot: Robot,
    R: ArrayLike,
    acceleration: ArrayLike = (0.0, 0.0, 0.0),
    angular_velocity: ArrayLike = (0.0, 0.0, 0.0),
    angular_acceleration: ArrayLike = (0.0, 0.0, 0.0),
    external: ArrayLike | None = None,
    mass: float | None = None,
) -> FloatArray:
    """The wrench w the cables must produce, A tau = w (seed 001 paper 3 Eq. (19)).

    Written out for one pose (the loop's use, :class:`WrenchModel`) as

        f = m (a - g + alpha x c + w x (w x c)),
        n = I_P alpha + w x I_P w + m c x (a - g),   I_P = I_G + m (|c|^2 I - c c^T),

    which is H [a; alpha] + C xd - w_g of Eqs. (11)-(16) row by row (checked against
    :func:`spatial_inertia`, :func:`coriolis_wrench` and :func:`gravity_wrench` in the tests).

    Parameters
    ----------
    robot : Robot
    R : array_like (3, 3), platform orientation.
    acceleration : (3,) m/s^2, of the reference point P, base frame.
    angular_velocity, angular_acceleration : (3,) rad/s, rad/s^2, base frame.
    external : (6,) optional external wrench w_e on the platform about P (N, N m).
    mass : float, optional; the platform mass with payload (default: the robot file's).
        The inertia scales with it.

    Returns
    -------
    ndarray, shape (dof,): (fx, fy, fz, mx, my, mz), or (fx, fy, mz) for planar robots.
    """
    out = np.array(WrenchModel(robot, mass).wrench(R, acceleration, angular_velocity,
                                                   angular_acceleration))
    if external is not None:
        out -= np.asarray(external, dtype=float)
    return robot.reduce_vector(out)


def static_wrench(robot: Robot, R: ArrayLike, mass: float | None = None) -> FloatArray:
    """The wrench the cables must produce to hold the platform still: -w_g."""
    return required_wrench(robot, R, mass=mass)
