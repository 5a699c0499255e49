"""Cable interference: clearance of every cable to the cabin and to every other cable.

A cable is the straight segment from its frame exit point (the anchor a_i, or the swivel
pulley's tangent point C_i, :mod:`cdpr.kinematics`) to its attachment B_i = p + R b_i. Two
clearances are checked per pose (the robot file's ``[interference]``,
:class:`cdpr.robot.InterferenceSpec`):

* cable-cabin: the distance of each cable to the cabin envelope, an oriented box of the
  platform frame (``box_min``, ``box_max`` in F_p), over the part of the cable farther than
  ``neighbourhood`` (m, along the cable) from its own attachment: the fitting itself
  (eye bolt, shackle, outrigger tip) touches the cabin by construction;
* cable-cable: the segment-segment distance of each pair of cables, over the whole cables,
  except for pairs whose attachments share a fitting (closer than ``neighbourhood`` in F_p,
  planar4's bar ends): those over the parts outside the neighbourhood.

A pose is interference-free when every cable-cabin distance is >= ``clearance_cabin`` and
every pair's distance is >= ``clearance_cable``. Distances are exact Euclidean distances
(0 when a segment touches or crosses the box); the functions below are vectorised numpy for
grids of poses and one compiled kernel (:func:`interference_kernel`) for the gate.

The one thing to know before changing it: :func:`segment_box_distance` is exact because the
squared distance of ``p(t) = a + t d`` to a box is a convex piecewise quadratic in t whose
pieces end where a coordinate crosses a face plane; it is minimised piece by piece
(Ericson 2005, "Real-Time Collision Detection", Sect. 5.1.3 and 5.1.9, for the
point-box and segment-segment closest points).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.jit import kernel
from cdpr.kinematics import inverse_kinematics
from cdpr.robot import InterferenceSpec, Robot

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_EPS = 1e-12


# --------------------------------------------------------------------------- distances


def segment_box_distance(a: ArrayLike, b: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> FloatArray:
    """Exact distance of segments [a, b] to the axis-aligned box [lo, hi], m.

    The squared distance of ``p(t) = a + t (b - a)``, ``t in [0, 1]``, to the box is
    ``f(t) = sum_k e_k(t)^2`` with ``e_k = max(lo_k - p_k, 0, p_k - hi_k)`` (Ericson 2005,
    Sect. 5.1.3); each ``e_k^2`` is 0 or a quadratic in t between the parameters where p_k
    crosses lo_k or hi_k, so f is a convex piecewise quadratic of at most 7 pieces, each
    minimised in closed form (``t* = -B / (2 A)`` clipped to the piece).

    Parameters
    ----------
    a, b : array_like, shape (..., 3)
        Segment end points in the box's frame, m.
    lo, hi : array_like, shape (3,) (or broadcastable to (..., 3))
        Box corners, lo < hi.

    Returns
    -------
    ndarray, shape (...)
        Distance >= 0 (0 when the segment touches or crosses the box).
    """
    a = np.asarray(a, dtype=float)
    d = np.asarray(b, dtype=float) - a
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_lo = (lo - a) / d
        t_hi = (hi - a) / d
    shape = a.shape[:-1]
    cuts = np.concatenate([np.zeros((*shape, 1)), np.ones((*shape, 1)), t_lo, t_hi], axis=-1)
    cuts = np.where(np.isfinite(cuts), cuts, 0.0)
    cuts = np.sort(np.clip(cuts, 0.0, 1.0), axis=-1)  # (..., 8)
    ta, tb = cuts[..., :-1], cuts[..., 1:]  # (..., 7) pieces
    tm = 0.5 * (ta + tb)
    pm = a[..., None, :] + tm[..., None] * d[..., None, :]  # (..., 7, 3)
    lo_b = np.broadcast_to(lo, pm.shape)
    hi_b = np.broadcast_to(hi, pm.shape)
    below = pm < lo_b
    above = pm > hi_b
    bound = np.where(below, lo_b, hi_b)
    active = below | above
    c0 = np.where(active, a[..., None, :] - bound, 0.0)  # e_k = c0 + d_k t on the piece
    dk = np.where(active, d[..., None, :], 0.0)
    qa = np.sum(dk * dk, axis=-1)
    qb = 2.0 * np.sum(dk * c0, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.where(qa > _EPS, -qb / (2.0 * qa), ta)
    ts = np.clip(ts, ta, tb)
    e = c0 + dk * ts[..., None]  # the excess at the piece's minimiser (no cancellation)
    f = np.sum(e * e, axis=-1)
    return np.sqrt(np.maximum(np.min(f, axis=-1), 0.0))


def segment_segment_distance(p0: ArrayLike, p1: ArrayLike, q0: ArrayLike,
                             q1: ArrayLike) -> FloatArray:
    """Distance between segments [p0, p1] and [q0, q1], m (Ericson 2005, Sect. 5.1.9).

    Closest points ``p0 + s d1``, ``q0 + t d2`` with ``s, t in [0, 1]``: s from the
    unconstrained minimum clipped to [0, 1], t from s clipped, then s recomputed from the
    clipped t (exact for the convex quadratic in (s, t)); degenerate (point) segments and
    parallel segments handled.

    Parameters
    ----------
    p0, p1, q0, q1 : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (...)
    """
    p0 = np.asarray(p0, dtype=float)
    q0 = np.asarray(q0, dtype=float)
    d1 = np.asarray(p1, dtype=float) - p0
    d2 = np.asarray(q1, dtype=float) - q0
    r = p0 - q0
    a = np.sum(d1 * d1, axis=-1)
    e = np.sum(d2 * d2, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    c = np.sum(d1 * r, axis=-1)
    b = np.sum(d1 * d2, axis=-1)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > _EPS * np.maximum(a * e, _EPS), (b * f - c * e) / denom, 0.0)
        s = np.clip(s, 0.0, 1.0)
        t = np.where(e > _EPS, (b * s + f) / e, 0.0)
        s_lo = np.where(a > _EPS, np.clip(-c / a, 0.0, 1.0), 0.0)
        s_hi = np.where(a > _EPS, np.clip((b - c) / a, 0.0, 1.0), 0.0)
    s = np.where(t < 0.0, s_lo, np.where(t > 1.0, s_hi, s))
    t = np.clip(t, 0.0, 1.0)
    point_q = e <= _EPS  # the second segment is a point: closest s of the first to it
    s = np.where(point_q, s_lo, s)
    t = np.where(point_q, 0.0, t)
    diff = r + s[..., None] * d1 - t[..., None] * d2
    return np.sqrt(np.sum(diff * diff, axis=-1))


# --------------------------------------------------------------------------- poses


@dataclass(frozen=True)
class Clearances:
    """Clearances of a batch of poses (leading axis B), m.

    Attributes
    ----------
    cabin : ndarray (B, m)
        Distance of each cable (outside its attachment's neighbourhood) to the envelope.
    cable : ndarray (B, m, m)
        Symmetric distance matrix of the cables (module docstring), inf on the diagonal.
    free : ndarray of bool (B,)
        Every cabin distance >= clearance_cabin and every pair >= clearance_cable.
    """

    cabin: FloatArray
    cable: FloatArray
    free: BoolArray

    @property
    def min_cabin(self) -> FloatArray:
        """Smallest cable-cabin distance per pose, m."""
        return np.min(self.cabin, axis=-1)

    @property
    def min_cable(self) -> FloatArray:
        """Smallest cable-cable distance per pose, m."""
        return np.min(self.cable, axis=(-1, -2))


def cable_segments(robot: Robot, poses: ArrayLike
                   ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The checked parts of the cables of poses (B, dof) in the base frame.

    Returns
    -------
    start, end : ndarray (B, m, 3)
        From ``B_i + n u_i`` (n the neighbourhood, capped at the cable's length) to the
        exit point (a_i or the pulley's tangent point), m.
    attach : ndarray (B, m, 3)
        The attachments B_i, m.
    position : ndarray (B, 3); R : ndarray (B, 3, 3)
        The platform poses, for the envelope's frame.
    """
    from cdpr.rotation import matrix_from_rpy

    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    spec = robot.interference
    n = 0.0 if spec is None else spec.neighbourhood
    full = robot.pose6(poses)
    geo = inverse_kinematics(robot, poses)
    position = full[:, :3]
    attach = position[:, None, :] + geo.arms
    exits = np.broadcast_to(geo.exit_points, attach.shape)
    vec = exits - attach
    length = np.sqrt(np.sum(vec * vec, axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(length > 0.0, np.minimum(n / length, 1.0), 1.0)
    start = attach + frac[..., None] * vec
    return start, np.array(exits), attach, position, matrix_from_rpy(full[:, 3:])


def shared_fittings(robot: Robot, spec: InterferenceSpec) -> BoolArray:
    """(m, m): the attachments of cables i and j are closer than the neighbourhood (F_p)."""
    b = robot.attachments
    gap = np.sqrt(np.sum((b[:, None, :] - b[None, :, :]) ** 2, axis=-1))
    return gap <= spec.neighbourhood


def clearances(robot: Robot, poses: ArrayLike, spec: InterferenceSpec | None = None,
               chunk: int = 4096) -> Clearances:
    """Cable-cabin and cable-cable clearances of poses (B, dof) (module docstring).

    Parameters
    ----------
    robot : Robot
    poses : array_like (B, dof), m and rad.
    spec : InterferenceSpec, optional
        Default ``robot.interference``; a robot without one raises ValueError.
    chunk : int
        Poses per numpy batch (bounds the memory).
    """
    spec = robot.interference if spec is None else spec
    if spec is None:
        raise ValueError(f"robot {robot.name} has no [interference] section")
    if spec is not robot.interference:
        from dataclasses import replace

        robot = replace(robot, interference=spec)
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    B, m = poses.shape[0], robot.n_cables
    cabin = np.empty((B, m))
    cable = np.empty((B, m, m))
    iu, ju = np.triu_indices(m, 1)
    trim = shared_fittings(robot, spec)[iu, ju][None, :, None]
    for s0 in range(0, B, chunk):
        sl = slice(s0, min(B, s0 + chunk))
        start, end, attach, pos, R = cable_segments(robot, poses[sl])
        # into the platform frame: x_p = R^T (x - p)
        Rt = np.swapaxes(R, -1, -2)
        a_p = np.einsum("bij,bmj->bmi", Rt, start - pos[:, None, :])
        b_p = np.einsum("bij,bmj->bmi", Rt, end - pos[:, None, :])
        cabin[sl] = segment_box_distance(a_p, b_p, spec.box_min, spec.box_max)
        d = segment_segment_distance(np.where(trim, start[:, iu], attach[:, iu]), end[:, iu],
                                     np.where(trim, start[:, ju], attach[:, ju]), end[:, ju])
        block = np.full((start.shape[0], m, m), np.inf)
        block[:, iu, ju] = d
        block[:, ju, iu] = d
        cable[sl] = block
    with np.errstate(invalid="ignore"):
        free = (np.all(cabin >= spec.clearance_cabin, axis=1)
                & np.all(cable >= spec.clearance_cable, axis=(1, 2)))
    return Clearances(cabin, cable, free)


def interference_free(robot: Robot, poses: ArrayLike) -> BoolArray:
    """True where a pose (B, dof) keeps both clearances (all True without [interference])."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if robot.interference is None:
        return np.ones(poses.shape[0], dtype=bool)
    return clearances(robot, poses).free


# --------------------------------------------------------------------------- compiled


INTERFERENCE_CONSTANTS = 11
"""Length of the fixed head of :func:`interference_kernel`'s constants: enabled flag,
box_min (3), box_max (3), neighbourhood, clearance_cabin, clearance_cable, m; then the
(m, m) flags of :func:`shared_fittings`."""


def interference_constants(robot: Robot) -> FloatArray:
    """The constants of :func:`interference_kernel` for a robot (disabled without a spec),
    length ``INTERFERENCE_CONSTANTS + m^2``."""
    spec = robot.interference
    m = robot.n_cables
    C = np.zeros(INTERFERENCE_CONSTANTS + m * m)
    C[10] = m
    if spec is None:
        return C
    C[INTERFERENCE_CONSTANTS:] = shared_fittings(robot, spec).ravel()
    C[0] = 1.0
    C[1:4] = spec.box_min
    C[4:7] = spec.box_max
    C[7] = spec.neighbourhood
    C[8] = spec.clearance_cabin
    C[9] = spec.clearance_cable
    return C


@kernel
def _excess(a: float, d: float, t: float, lo: float, hi: float) -> float:
    """The signed excess of ``a + t d`` past [lo, hi] (0 inside)."""
    p = a + t * d
    if p < lo:
        return p - lo
    if p > hi:
        return p - hi
    return 0.0


@kernel
def _box_dist2(ax: float, ay: float, az: float, dx: float, dy: float, dz: float,
               C: FloatArray, cuts: FloatArray) -> float:
    """Squared distance of the segment a + t d, t in [0, 1], to the box of C (box frame):
    the pieces of :func:`segment_box_distance`, in scalar form (``cuts``: scratch of 8,
    kept sorted by insertion)."""
    cuts[0], cuts[1] = 0.0, 1.0
    n = 2
    for k in range(6):
        axis = k % 3
        ak = ax if axis == 0 else (ay if axis == 1 else az)
        dk = dx if axis == 0 else (dy if axis == 1 else dz)
        if dk == 0.0:
            continue
        t = (C[1 + k] - ak) / dk  # C[1:4] box_min, C[4:7] box_max
        if 0.0 < t < 1.0:
            j = n - 1  # insert t into the sorted cuts[:n] (cuts[n - 1] is 1.0)
            while cuts[j] > t:
                cuts[j + 1] = cuts[j]
                j -= 1
            cuts[j + 1] = t
            n += 1
    best = math.inf
    for p in range(n - 1):
        ta, tb = cuts[p], cuts[p + 1]
        tm = 0.5 * (ta + tb)
        # on this piece each coordinate is below, inside or above its slab throughout
        ex = _excess(ax, dx, tm, C[1], C[4])
        ey = _excess(ay, dy, tm, C[2], C[5])
        ez = _excess(az, dz, tm, C[3], C[6])
        qa = qb = 0.0
        if ex != 0.0:
            qa += dx * dx
            qb += dx * (ex - tm * dx)
        if ey != 0.0:
            qa += dy * dy
            qb += dy * (ey - tm * dy)
        if ez != 0.0:
            qa += dz * dz
            qb += dz * (ez - tm * dz)
        ts = -qb / qa if qa > 1e-12 else ta
        ts = min(max(ts, ta), tb)
        f = 0.0  # the excess at the piece's minimiser, summed directly (no cancellation)
        if ex != 0.0:
            e = ex + (ts - tm) * dx
            f += e * e
        if ey != 0.0:
            e = ey + (ts - tm) * dy
            f += e * e
        if ez != 0.0:
            e = ez + (ts - tm) * dz
            f += e * e
        if f < best:
            best = f
    return best


@kernel
def _seg_dist2(S: FloatArray, i: int, j: int, o: int) -> float:
    """Squared distance of cables i and j of S (rows: trimmed start xyz, end xyz,
    attachment xyz), from the columns o (0: trimmed, 6: whole) to the end: the clamped
    closest points of :func:`segment_segment_distance`."""
    d1x, d1y, d1z = S[i, 3] - S[i, o], S[i, 4] - S[i, o + 1], S[i, 5] - S[i, o + 2]
    d2x, d2y, d2z = S[j, 3] - S[j, o], S[j, 4] - S[j, o + 1], S[j, 5] - S[j, o + 2]
    rx, ry, rz = S[i, o] - S[j, o], S[i, o + 1] - S[j, o + 1], S[i, o + 2] - S[j, o + 2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    denom = a * e - b * b
    s = (b * f - c * e) / denom if denom > 1e-12 * max(a * e, 1e-12) else 0.0
    s = min(max(s, 0.0), 1.0)
    t = (b * s + f) / e if e > 1e-12 else 0.0
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0) if a > 1e-12 else 0.0
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0) if a > 1e-12 else 0.0
    if e <= 1e-12:  # the second is a point: the closest s of the first to it
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0) if a > 1e-12 else 0.0
    gx = rx + s * d1x - t * d2x
    gy = ry + s * d1y - t * d2y
    gz = rz + s * d1z - t * d2z
    return gx * gx + gy * gy + gz * gz


@kernel
def interference_kernel(C: FloatArray, exits: FloatArray, position: FloatArray,
                        R: FloatArray, arms: FloatArray, seg: FloatArray,
                        out: FloatArray) -> bool:
    """One pose's clearances (module docstring), compiled for the gate.

    Parameters
    ----------
    C : ndarray (INTERFERENCE_CONSTANTS,), :func:`interference_constants`.
    exits : ndarray (3 m,), exit points as (3, m) row-major (x of every cable, then y, z).
    position : ndarray (>= 3,), P, m; R : ndarray (9,), rotation, row-major.
    arms : ndarray (3 m,), R b_i as (3, m) row-major (:func:`cdpr.kinematics.straight_ik`).
    seg : ndarray (m + 1, 9), scratch: the checked parts (trimmed start, end, attachment
        xyz), base frame; the last row for the box distance's cuts.
    out : ndarray (2,), written: smallest cable-cabin and cable-cable distance, m.

    Returns
    -------
    bool
        True when both clearances hold (always True when C is disabled).
    """
    m = int(C[10])
    if C[0] == 0.0:
        out[0] = out[1] = math.inf
        return True
    nb = C[7]
    px, py, pz = position[0], position[1], position[2]
    best_cabin = math.inf
    for i in range(m):
        bx, by, bz = px + arms[i], py + arms[m + i], pz + arms[2 * m + i]
        ex, ey, ez = exits[i], exits[m + i], exits[2 * m + i]
        vx, vy, vz = ex - bx, ey - by, ez - bz
        length = math.sqrt(vx * vx + vy * vy + vz * vz)
        frac = min(nb / length, 1.0) if length > 0.0 else 1.0
        sx, sy, sz = bx + frac * vx, by + frac * vy, bz + frac * vz
        seg[i, 0], seg[i, 1], seg[i, 2] = sx, sy, sz
        seg[i, 3], seg[i, 4], seg[i, 5] = ex, ey, ez
        seg[i, 6], seg[i, 7], seg[i, 8] = bx, by, bz
        # into the platform frame: R^T (x - p)
        qx, qy, qz = sx - px, sy - py, sz - pz
        ax = R[0] * qx + R[3] * qy + R[6] * qz
        ay = R[1] * qx + R[4] * qy + R[7] * qz
        az = R[2] * qx + R[5] * qy + R[8] * qz
        dx = R[0] * (ex - sx) + R[3] * (ey - sy) + R[6] * (ez - sz)
        dy = R[1] * (ex - sx) + R[4] * (ey - sy) + R[7] * (ez - sz)
        dz = R[2] * (ex - sx) + R[5] * (ey - sy) + R[8] * (ez - sz)
        d2 = _box_dist2(ax, ay, az, dx, dy, dz, C, seg[m])
        if d2 < best_cabin:
            best_cabin = d2
    best_cable = math.inf
    for i in range(m):
        for j in range(i + 1, m):
            o = 0 if C[INTERFERENCE_CONSTANTS + m * i + j] != 0.0 else 6
            d2 = _seg_dist2(seg, i, j, o)
            if d2 < best_cable:
                best_cable = d2
    out[0] = math.sqrt(best_cabin)
    out[1] = math.sqrt(best_cable)
    ok = out[0] >= C[8] and out[1] >= C[9]
    return ok
