"""Inverse kinematics: cable lengths, unit vectors and the structure matrix A.

Straight-line model (seed 000 Eqs. (2)-(3); seed 001 paper 3 Eqs. (2)-(3)): the cable runs
from the platform attachment B_i = p + R b_i to the frame exit point a_i,

    L_i = a_i - p - R b_i,   l_i = |L_i|,   u_i = L_i / l_i,

u_i pointing from the platform towards the frame (the direction the cable pulls).
Structure matrix (DESIGN.md; seed 000 Eq. (8) transposed), column i:

    A[:, i] = [u_i ; (R b_i) x u_i],     A tau = w.

Swivel-pulley model (seed 001 paper 3 Eq. (33), l_pc = l + r zeta; geometry after
Pott 2018, "Cable-Driven Parallel Robots", Sect. 4.3, and Kieu & Huang 2021): cable i
arrives at a_i travelling along the unit swivel axis k_i, wraps around a pulley of radius
r_i that swivels about that axis to face the platform, and leaves at the tangent point C_i.
With v = B_i - a_i, e_r = unit(v - (v.k) k), pulley centre M = a_i + r e_r and, in the
pulley plane (e_r, k), d = B_i - M = (d_r, d_k):

    l_free = sqrt(|d|^2 - r^2),  zeta = pi - atan2(d_k, d_r) - arccos(r / |d|),
    C_i = M + r (cos phi e_r + sin phi k),  phi = atan2(d_k, d_r) + arccos(r / |d|),
    l_i = l_free + r zeta,  u_i = (C_i - B_i) / l_free.

For r -> 0 this is the straight-line model. The length is counted from a_i, so it
differs from the straight-line length by a constant on the winch side only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.jit import kernel
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CableGeometry:
    """Inverse-kinematics result for one pose (or a batch along the leading axis).

    Attributes
    ----------
    lengths : ndarray, shape (..., m)
        Cable lengths from exit point to attachment, m (pulley wrap included).
    unit_vectors : ndarray, shape (..., m, 3)
        u_i, from the attachment towards the exit point (base frame).
    arms : ndarray, shape (..., m, 3)
        R b_i, attachment points relative to P in base-frame axes, m.
    structure_matrix : ndarray, shape (..., dof, m)
        A; rows (fx, fy, fz, mx, my, mz), or (fx, fy, mz) for planar robots.
    exit_points : ndarray, shape (..., m, 3)
        Where each cable leaves the frame: a_i, or the pulley tangent point C_i.
    wrap_angles : ndarray, shape (..., m)
        zeta_i, rad (zeros without pulleys).
    """

    lengths: FloatArray
    unit_vectors: FloatArray
    arms: FloatArray
    structure_matrix: FloatArray
    exit_points: FloatArray
    wrap_angles: FloatArray


def straight_cables(
    anchors: FloatArray, attach_world: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Straight-line cable lengths and unit vectors (seed 000 Eqs. (2)-(3)).

    Parameters
    ----------
    anchors : ndarray, shape (m, 3), metres, base frame.
    attach_world : ndarray, shape (..., m, 3), attachment points B_i in the base frame.

    Returns
    -------
    lengths : ndarray (..., m); unit_vectors : ndarray (..., m, 3)
    """
    vec = anchors - attach_world
    lengths = np.sqrt(np.einsum("...ij,...ij->...i", vec, vec))
    return lengths, vec / lengths[..., None]


def pulley_cables(
    anchors: FloatArray,
    axes: FloatArray,
    radii: FloatArray,
    attach_world: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Swivel-pulley cable model (seed 001 paper 3 Eq. (33); Pott 2018 Sect. 4.3).

    Parameters
    ----------
    anchors : ndarray, shape (m, 3)
        Points a_i where the cable meets the pulley on its swivel axis, m.
    axes : ndarray, shape (m, 3)
        Unit swivel axes k_i: the direction the cable travels as it arrives at a_i.
    radii : ndarray, shape (m,)
        Pulley radii r_i, m (0 allowed: straight-line model for that cable).
    attach_world : ndarray, shape (..., m, 3)
        Attachment points B_i, base frame, m.

    Returns
    -------
    lengths (..., m), unit_vectors (..., m, 3), exit_points (..., m, 3), wrap_angles (..., m)
    """
    v = attach_world - anchors
    d_k = np.einsum("...ij,ij->...i", v, axes)
    v_perp = v - d_k[..., None] * axes
    rho = np.sqrt(np.einsum("...ij,...ij->...i", v_perp, v_perp))
    e_r = v_perp / np.where(rho > 0.0, rho, 1.0)[..., None]
    d_r = rho - radii
    dist = np.sqrt(d_r * d_r + d_k * d_k)
    free = np.sqrt(np.maximum(dist * dist - radii * radii, 0.0))
    theta = np.arctan2(d_k, d_r)
    alpha = np.arccos(np.clip(radii / dist, -1.0, 1.0))
    phi = theta + alpha
    wrap = np.mod(np.pi - phi, 2.0 * np.pi)
    centre = anchors + radii[:, None] * e_r
    exit_points = centre + radii[:, None] * (
        np.cos(phi)[..., None] * e_r + np.sin(phi)[..., None] * axes
    )
    vec = exit_points - attach_world
    unit = vec / free[..., None]
    return free + radii * wrap, unit, exit_points, wrap


def structure_matrix(unit_vectors: FloatArray, arms: FloatArray) -> FloatArray:
    """A with columns [u_i ; (R b_i) x u_i] (DESIGN.md; seed 000 Eq. (8)).

    Parameters
    ----------
    unit_vectors, arms : ndarray, shape (..., m, 3)

    Returns
    -------
    ndarray, shape (..., 6, m)
    """
    moments = np.cross(arms, unit_vectors)
    return np.concatenate([unit_vectors, moments], axis=-1).swapaxes(-1, -2)


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0
_LEVI_CIVITA_9 = _LEVI_CIVITA.reshape(3, 9)  # (a x u)_k = eps_kij a_i u_j as one matmul
_ONES_3 = np.ones(3)


def _straight_single(
    anchors_t: FloatArray, attachments_t: FloatArray, position: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One pose, straight-line model, in the (3, m) layout: lengths, A (6, m), arms (3, m).

    The same maths as :func:`straight_cables` and :func:`structure_matrix`, written with
    as few numpy calls as possible for the 1 kHz loop (the cross products as one matmul
    with the Levi-Civita symbol).
    """
    arms_t = R @ attachments_t
    vec_t = anchors_t - position[:, None]
    vec_t -= arms_t
    lengths = np.sqrt(_ONES_3 @ (vec_t * vec_t))
    vec_t /= lengths
    m = lengths.shape[0]
    A = np.empty((6, m))
    A[:3] = vec_t
    np.matmul(_LEVI_CIVITA_9, (arms_t[:, None, :] * vec_t[None, :, :]).reshape(9, m),
              out=A[3:])
    return lengths, A, arms_t


@kernel
def straight_ik(points: FloatArray, position: FloatArray, R: FloatArray, lengths: FloatArray,
                A: FloatArray, arms: FloatArray) -> None:
    """One pose, straight-line model (seed 000 Eqs. (2)-(3) and (8)), in the (3, m) layout.

    For each cable i: ``R b_i``, ``L_i = a_i - p - R b_i``, ``l_i = |L_i|``,
    ``u_i = L_i / l_i`` and ``A[:, i] = [u_i ; (R b_i) x u_i]``.

    Parameters
    ----------
    points : ndarray (6 m,)
        Anchors a_i (rows 0-2: x of every cable, then y, then z) and attachments b_i
        (rows 3-5, the same layout), m; :meth:`Robot.anchors_t` over
        :meth:`Robot.attachments_t`, flattened.
    position : ndarray (>= 3,), P in the base frame, m (only the first 3 entries are read).
    R : ndarray (9,), rotation, row-major.
    lengths : ndarray (m,), written: l_i, m.
    A : ndarray (6 m,), written: the structure matrix (6, m), row-major.
    arms : ndarray (3 m,), written: R b_i as (3, m), row-major, m.
    """
    m = lengths.shape[0]
    px, py, pz = position[0], position[1], position[2]
    for i in range(m):
        bx, by, bz = points[3 * m + i], points[4 * m + i], points[5 * m + i]
        rx = R[0] * bx + R[1] * by + R[2] * bz
        ry = R[3] * bx + R[4] * by + R[5] * bz
        rz = R[6] * bx + R[7] * by + R[8] * bz
        lx = points[i] - px - rx
        ly = points[m + i] - py - ry
        lz = points[2 * m + i] - pz - rz
        n = math.sqrt(lx * lx + ly * ly + lz * lz)
        ux, uy, uz = lx / n, ly / n, lz / n
        lengths[i] = n
        A[i] = ux
        A[m + i] = uy
        A[2 * m + i] = uz
        A[3 * m + i] = ry * uz - rz * uy
        A[4 * m + i] = rz * ux - rx * uz
        A[5 * m + i] = rx * uy - ry * ux
        arms[i] = rx
        arms[m + i] = ry
        arms[2 * m + i] = rz


class PoseKinematics:
    """Single-pose inverse kinematics of one robot for the 1 kHz loop.

    The maths of :func:`inverse_kinematics_rotation` (seed 000 Eqs. (2)-(3) and (8)) for
    one pose, as the compiled :func:`straight_ik` on the robot's anchors and attachments
    packed once (:attr:`points`). Robots with pulleys or planar robots (``_fast`` False)
    use :func:`inverse_kinematics_rotation` itself.

    Parameters
    ----------
    robot : Robot
    """

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self._fast = robot.dof == 6 and not robot.has_pulleys
        self._wrap = np.zeros(robot.n_cables)
        self._wrap.setflags(write=False)
        self.points = np.ascontiguousarray(
            np.concatenate([robot.anchors_t, robot.attachments_t]), dtype=np.float64).reshape(-1)
        if self._fast:
            self.geometry((0.0, 0.0, 0.0), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))

    def geometry(self, position: ArrayLike, R: ArrayLike) -> CableGeometry:
        """IK at position (3 floats, m) and rotation R ((3, 3) or 3 rows of 3 floats)."""
        if not self._fast:
            return inverse_kinematics_rotation(self.robot, np.array(position), np.array(R))
        m = self.robot.n_cables
        block = np.empty((10, m))
        flat = block.reshape(10 * m)
        straight_ik(self.points, np.ascontiguousarray(position, dtype=np.float64).reshape(3),
                    np.ascontiguousarray(R, dtype=np.float64).reshape(9), flat[:m],
                    flat[m:7 * m], flat[7 * m:])
        return geometry_from(block, self.robot.anchors, self._wrap)


def geometry_from(block: FloatArray, exit_points: FloatArray,
                  wrap_angles: FloatArray) -> CableGeometry:
    """The :class:`CableGeometry` of :func:`straight_ik`'s outputs as rows of ``block``
    (>= 10, m): lengths (row 0), A (rows 1-6), arms (rows 7-9). Views, not copies.

    Built without the frozen dataclass's ``__init__`` (one ``object.__setattr__`` per
    field, ~2 us of the 1 kHz tick): the instance dict is set in one call; the object is
    the same (fields, equality, immutability) as ``CableGeometry(...)`` makes.
    """
    geo = _new(CableGeometry)
    _setattr(geo, "__dict__", {"lengths": block[0], "unit_vectors": block[1:4].T,
                               "arms": block[7:10].T, "structure_matrix": block[1:7],
                               "exit_points": exit_points, "wrap_angles": wrap_angles})
    return geo


_new = object.__new__
_setattr = object.__setattr__


def inverse_kinematics_rotation(
    robot: Robot, position: ArrayLike, R: ArrayLike
) -> CableGeometry:
    """Inverse kinematics for a pose given as position (..., 3) and rotation matrix (..., 3, 3)."""
    position = np.asarray(position, dtype=float)
    R = np.asarray(R, dtype=float)
    if position.ndim == 1 and not robot.has_pulleys:
        lengths, A6, arms_t = _straight_single(robot.anchors_t, robot.attachments_t, position,
                                               R)
        return CableGeometry(lengths, A6[:3].T, arms_t.T, robot.reduce_matrix(A6),
                             robot.anchors, np.zeros_like(lengths))
    arms = np.einsum("...jk,ik->...ij", R, robot.attachments)
    attach_world = position[..., None, :] + arms
    if robot.has_pulleys:
        lengths, unit, exits, wrap = pulley_cables(
            robot.anchors, robot.pulley_axis, robot.pulley_radius, attach_world
        )
    else:
        lengths, unit = straight_cables(robot.anchors, attach_world)
        exits = np.broadcast_to(robot.anchors, attach_world.shape)
        wrap = np.zeros_like(lengths)
    A = robot.reduce_matrix(structure_matrix(unit, arms))
    return CableGeometry(lengths, unit, arms, A, exits, wrap)


def inverse_kinematics(robot: Robot, pose: ArrayLike) -> CableGeometry:
    """Inverse kinematics for pose(s) x, y, z, roll, pitch, yaw (m, rad), shape (..., 6).

    Planar robots take (..., 3): x, y, rotation about z.
    """
    pose6 = robot.pose6(np.asarray(pose, dtype=float))
    return inverse_kinematics_rotation(robot, pose6[..., :3], matrix_from_rpy(pose6[..., 3:]))


def cable_lengths(robot: Robot, pose: ArrayLike) -> FloatArray:
    """Cable lengths only, m, shape (..., m)."""
    return inverse_kinematics(robot, pose).lengths


def cable_velocities(A: FloatArray, twist: ArrayLike) -> FloatArray:
    """Cable length rates l_dot = -A^T [p_dot; omega] (seed 000 Eq. (10)), m/s.

    Parameters
    ----------
    A : ndarray, shape (..., dof, m)
    twist : array_like, shape (..., dof): linear velocity (m/s) and angular velocity
        (rad/s, base frame).
    """
    return -np.einsum("...ji,...j->...i", A, np.asarray(twist, dtype=float))
