"""Static wrench-feasible workspace of a cable robot (seed 001 paper 3, Sect. 5.2).

A pose x is statically feasible when the cables can hold the platform still under gravity
with admissible tensions, Eq. (36) of the VR-simulator paper (seed 001, paper 3):

    w_e + w_g - A tau = 0,   tau_min <= tau <= tau_max,

written in the sign convention of DESIGN.md, A tau = w with w = M xdd + C xd - w_g - w_e
(Eq. (19) there); at rest and without external wrench the cables must produce

    w = -w_g,   w_g = [m g ; (R c) x (m g)]     (Eq. (16)),

c the centre of mass in F_p, g ``robot.gravity``. Because w is linear in the mass m and the
set {A tau : tau_min <= tau <= tau_max} is convex, a pose that is feasible at both ends of
``robot.mass_range`` is feasible for every mass in between: checking the two ends is exact.

The existence test itself is :func:`cdpr.tension.feasibility.feasible_batch_wrenches` (vertex
enumeration of the tension polygon in the null space of A, batch over poses).

Public API: :func:`is_pose_feasible`, :func:`feasible_poses`, :func:`workspace_report`
(-> :class:`WorkspaceReport`), :func:`plot_workspace`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.kinematics import inverse_kinematics
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy
from cdpr.tension.feasibility import feasible_batch_wrenches

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_AXES_6 = ("x", "y", "z", "roll", "pitch", "yaw")
_AXES_3 = ("x", "y", "yaw")
_SLOTS_3 = (0, 1, 5)  # where the planar dof sit in the 6-vector x, y, z, roll, pitch, yaw
_CHUNK = 8192  # poses per call of feasible_batch (bounds the memory of the enumeration)


# --------------------------------------------------------------------------- wrenches


def _gravity_wrench(robot: Robot, R: ArrayLike, mass: float | None = None) -> FloatArray:
    """Gravity wrench about P, w_g = [m g ; (R c) x (m g)] (seed 001 paper 3, Eq. (16)).

    Parameters
    ----------
    robot : Robot
        Supplies ``gravity`` (3,) and ``com`` (3,) in F_p (planar robots embedded in 3-D).
    R : array_like, shape (..., 3, 3)
        Platform orientation(s).
    mass : float, optional
        Platform mass in kg; default ``robot.mass``.

    Returns
    -------
    ndarray, shape (..., 6)
        Force (N) and moment about P (N m), base-frame axes.
    """
    m = robot.mass if mass is None else float(mass)
    R = np.asarray(R, dtype=float)
    force = m * robot.gravity
    arm = np.einsum("...jk,k->...j", R, robot.com)
    moment = np.cross(arm, np.broadcast_to(force, arm.shape))
    return np.concatenate([np.broadcast_to(force, arm.shape), moment], axis=-1)


def _static_wrench(robot: Robot, R: ArrayLike, mass: float | None = None) -> FloatArray:
    """The wrench the cables must produce to hold the platform at rest, w = -w_g.

    DESIGN.md sign convention A tau = w, w = M xdd + C xd - w_g - w_e (seed 001 paper 3
    Eq. (19)) with xdd = xd = 0 and w_e = 0, i.e. Eq. (36).

    Returns
    -------
    ndarray, shape (..., dof)
        (fx, fy, fz, mx, my, mz), or (fx, fy, mz) for planar robots.
    """
    return robot.reduce_vector(-_gravity_wrench(robot, R, mass))


# --------------------------------------------------------------------------- feasibility


def _frame_box(robot: Robot) -> tuple[FloatArray, FloatArray]:
    """Axis-aligned box of the frame: the anchors' bounding box, extended to the floor.

    The base origin lies on the floor (DESIGN.md), so z = 0 bounds a suspended robot from
    below even when every exit point is at the top.
    """
    lo = np.minimum(robot.anchors.min(axis=0), 0.0)
    hi = np.maximum(robot.anchors.max(axis=0), 0.0)
    return lo, hi


def _masses(robot: Robot, masses: ArrayLike | None) -> tuple[float, ...]:
    """The masses to check: the two ends of ``robot.mass_range`` unless given."""
    if masses is None:
        lo, hi = robot.mass_range
        return (lo,) if lo == hi else (lo, hi)
    values = np.atleast_1d(np.asarray(masses, dtype=float)).ravel()
    if values.size == 0 or not np.all(np.isfinite(values)) or np.any(values <= 0.0):
        raise ValueError(f"masses must be finite and > 0 kg, got {values.tolist()}")
    return tuple(float(v) for v in values)


def _feasible_matrix(robot: Robot, poses: ArrayLike, masses: Sequence[float]) -> BoolArray:
    """Feasibility of every pose for every mass, shape (len(masses), B).

    Poses that are not finite, whose point P lies outside the frame box, or whose structure
    matrix is singular (a cable of zero length, rank-deficient A) are infeasible.
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim == 1:
        poses = poses[None, :]
    if poses.ndim != 2 or poses.shape[1] != robot.dof:
        raise ValueError(f"poses must have shape (B, {robot.dof}), got {poses.shape}")
    B = poses.shape[0]
    out = np.zeros((len(masses), B), dtype=bool)
    if B == 0:
        return out
    full = robot.pose6(poses)
    lo, hi = _frame_box(robot)
    ok = np.all(np.isfinite(full), axis=1)
    ok &= np.all((full[:, :3] >= lo - 1e-9) & (full[:, :3] <= hi + 1e-9), axis=1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    tmin, tmax = robot.tension_min, robot.tension_max
    for start in range(0, idx.size, _CHUNK):
        sel = idx[start:start + _CHUNK]
        pose = full[sel]
        with np.errstate(invalid="ignore", divide="ignore"):  # zero-length cables -> nan
            geo = inverse_kinematics(robot, poses[sel])
        A = geo.structure_matrix
        good = np.all(geo.lengths > 1e-9, axis=1) & np.all(np.isfinite(A), axis=(1, 2))
        if not np.any(good):
            continue
        keep = sel[good]
        # static wrench per unit mass; w is linear in m (Eq. (16)); one SVD serves every
        # mass, and a singular A counts as infeasible (it cannot resist every disturbance)
        w_unit = _static_wrench(robot, matrix_from_rpy(pose[good, 3:]), 1.0)
        wrenches = np.asarray(masses, dtype=float)[None, :, None] * w_unit[:, None, :]
        out[:, keep] = feasible_batch_wrenches(A[good], wrenches, tmin, tmax,
                                               singular="infeasible").T
    return out


def feasible_poses(
    robot: Robot, poses: ArrayLike, masses: ArrayLike | None = None
) -> BoolArray:
    """Static wrench feasibility (Eq. (36)) of a batch of poses, for every mass.

    Parameters
    ----------
    robot : Robot
    poses : array_like, shape (B, dof)
        x, y, z, roll, pitch, yaw (m, rad); planar robots x, y, rotation about z.
    masses : array_like, optional
        Platform masses (kg) that must all be held. Default: both ends of
        ``robot.mass_range``, which is exact for the whole range (w linear in m, the
        wrench set convex).

    Returns
    -------
    ndarray of bool, shape (B,)
        True where an admissible tension vector exists for every mass. Non-finite poses,
        poses with P outside the frame and singular structure matrices give False.
    """
    return np.all(_feasible_matrix(robot, poses, _masses(robot, masses)), axis=0)


def is_pose_feasible(robot: Robot, pose: ArrayLike, mass: float | None = None) -> bool:
    """Static wrench feasibility (Eq. (36)) of one pose.

    Parameters
    ----------
    robot : Robot
    pose : array_like, shape (dof,)
        m and rad.
    mass : float, optional
        Check this mass only; default: both ends of ``robot.mass_range``.

    Returns
    -------
    bool
        Never raises for a bad pose (outside the frame, non-finite, singular A): False.
    """
    arr = np.asarray(pose, dtype=float).reshape(1, -1)
    if arr.shape[1] != robot.dof:
        raise ValueError(f"pose must have {robot.dof} entries, got {arr.shape[1]}")
    return bool(feasible_poses(robot, arr, None if mass is None else [mass])[0])


# --------------------------------------------------------------------------- report


@dataclass(frozen=True)
class WorkspaceReport:
    """How much of a robot's safe box is statically wrench-feasible (grid check).

    Attributes
    ----------
    robot : str
        Robot name.
    axis_names : tuple of str
        Grid axes, ("x", "y", "z", "roll", "pitch", "yaw") or ("x", "y", "yaw").
    axes : tuple of ndarray
        Grid values per axis (m, rad), end points of the safe box included.
    lower, upper : ndarray, shape (dof,)
        The safe box (m, rad).
    masses : tuple of float
        Masses checked (kg).
    tension_range : tuple of float
        Smallest tension_min and largest tension_max over the cables (N).
    n_poses, n_feasible : int
        Grid poses, and how many are feasible for every mass.
    feasible_fraction : float
        n_feasible / n_poses.
    fraction_per_mass : tuple of float
        Feasible fraction for each mass alone.
    feasible : ndarray of bool, shape (len(axes[0]), ..., len(axes[-1]))
        Per grid pose, feasible for every mass (the data for plots).
    feasible_per_mass : ndarray of bool, shape (len(masses), *feasible.shape)
    infeasible_poses : ndarray, shape (k, dof)
        Up to ``max_samples`` infeasible grid poses, evenly picked (m, rad).
    home_feasible : bool
        The home pose is feasible for every mass.
    elapsed_s : float
        Wall time of the check.
    interference_free : ndarray of bool, shape of ``feasible``, or None
        Per grid pose, the cables keep the robot file's ``[interference]`` clearances
        (:mod:`cdpr.interference`); None for a robot without that section.
    min_clearance_cabin, min_clearance_cable : float
        The smallest cable-cabin and cable-cable distance over the grid, m (nan: none).
    """

    robot: str
    axis_names: tuple[str, ...]
    axes: tuple[FloatArray, ...]
    lower: FloatArray
    upper: FloatArray
    masses: tuple[float, ...]
    tension_range: tuple[float, float]
    n_poses: int
    n_feasible: int
    feasible_fraction: float
    fraction_per_mass: tuple[float, ...]
    feasible: BoolArray
    feasible_per_mass: BoolArray
    infeasible_poses: FloatArray
    home_feasible: bool
    elapsed_s: float
    interference_free: BoolArray | None = None
    min_clearance_cabin: float = math.nan
    min_clearance_cable: float = math.nan

    @property
    def n_interference_free(self) -> int | None:
        """Grid poses free of interference (None: not checked)."""
        free = self.interference_free
        return None if free is None else int(free.sum())

    @property
    def interference_free_fraction(self) -> float | None:
        """n_interference_free / n_poses (None: not checked)."""
        free = self.interference_free
        return None if free is None else float(free.mean())

    @property
    def n_usable(self) -> int:
        """Grid poses both wrench-feasible and free of interference."""
        free = self.interference_free
        return self.n_feasible if free is None else int(np.sum(self.feasible & free))

    @property
    def points_per_axis(self) -> tuple[int, ...]:
        """Grid points along each axis."""
        return tuple(len(a) for a in self.axes)

    @property
    def all_feasible(self) -> bool:
        """Every grid pose of the safe box is feasible for every mass."""
        return self.n_feasible == self.n_poses

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary in SI units (m, rad, N, kg); ``cablesim workspace --json``."""
        return {
            "robot": self.robot,
            "axis_names": list(self.axis_names),
            "lower": [float(v) for v in self.lower],
            "upper": [float(v) for v in self.upper],
            "points_per_axis": list(self.points_per_axis),
            "masses": list(self.masses),
            "tension_range": list(self.tension_range),
            "n_poses": self.n_poses,
            "n_feasible": self.n_feasible,
            "feasible_fraction": self.feasible_fraction,
            "fraction_per_mass": list(self.fraction_per_mass),
            "home_feasible": self.home_feasible,
            "infeasible_poses": self.infeasible_poses.tolist(),
            "elapsed_s": self.elapsed_s,
            "n_interference_free": self.n_interference_free,
            "interference_free_fraction": self.interference_free_fraction,
            "n_usable": self.n_usable,
            "min_clearance_cable_cabin": _finite_or_none(self.min_clearance_cabin),
            "min_clearance_cable_cable": _finite_or_none(self.min_clearance_cable),
        }

    def describe(self) -> str:
        """A few human-readable lines (lengths in m, angles in deg)."""
        box = []
        for name, lo, hi in zip(self.axis_names, self.lower, self.upper, strict=True):
            if name in ("roll", "pitch", "yaw"):
                box.append(f"{name} [{math.degrees(lo):+.1f}, {math.degrees(hi):+.1f}] deg")
            else:
                box.append(f"{name} [{lo:+.3f}, {hi:+.3f}] m")
        grid = " x ".join(str(n) for n in self.points_per_axis)
        per_mass = ", ".join(f"{m:g} kg: {f:.1%}" for m, f in
                             zip(self.masses, self.fraction_per_mass, strict=True))
        lines = [
            f"robot {self.robot}: static wrench-feasible workspace (seed 001, Eq. (36))",
            "safe box: " + ", ".join(b for b in box if not b.endswith("deg")),
            "          " + ", ".join(b for b in box if b.endswith("deg")),
            f"grid {grid} = {self.n_poses} poses, tensions "
            f"{self.tension_range[0]:g}-{self.tension_range[1]:g} N",
            f"feasible for all masses: {self.n_feasible}/{self.n_poses} "
            f"({self.feasible_fraction:.1%}); per mass: {per_mass}",
            f"home pose feasible: {'yes' if self.home_feasible else 'NO'}; "
            f"checked in {self.elapsed_s:.2f} s",
        ]
        if self.interference_free is None:
            lines.insert(-1, "interference: not checked (no [interference] in the robot file)")
        else:
            lines.insert(-1, f"interference-free: {self.n_interference_free}/{self.n_poses} "
                         f"({self.interference_free_fraction:.1%}); smallest clearance "
                         f"cable-cabin {self.min_clearance_cabin * 100:.1f} cm, cable-cable "
                         f"{self.min_clearance_cable * 100:.1f} cm")
            lines.insert(-1, f"feasible and free: {self.n_usable}/{self.n_poses} "
                         f"({self.n_usable / self.n_poses:.1%})")
        if self.infeasible_poses.shape[0]:
            lines.append("some infeasible poses (lengths m, angles deg):")
            for pose in self.infeasible_poses[:5]:
                lines.append("  " + _format_pose(pose, self.axis_names))
        return "\n".join(lines)


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _format_pose(pose: FloatArray, names: Sequence[str]) -> str:
    """One pose as text: lengths in m, angles in deg."""
    parts = []
    for name, value in zip(names, pose, strict=True):
        if name in ("roll", "pitch", "yaw"):
            parts.append(f"{name}={math.degrees(value):+.1f}")
        else:
            parts.append(f"{name}={value:+.3f}")
    return " ".join(parts)


def _box(robot: Robot) -> tuple[FloatArray, FloatArray, tuple[str, ...]]:
    """The safe box in the robot's own dof coordinates."""
    ws = robot.workspace
    if robot.dof == 6:
        return ws.lower.copy(), ws.upper.copy(), _AXES_6
    slots = list(_SLOTS_3)
    return ws.lower[slots].copy(), ws.upper[slots].copy(), _AXES_3


def workspace_report(
    robot: Robot,
    points_per_axis: int | Sequence[int] | None = None,
    masses: ArrayLike | None = None,
    max_samples: int = 20,
) -> WorkspaceReport:
    """Check a grid over every dof axis of the safe box (Eq. (36), both mass ends).

    Parameters
    ----------
    robot : Robot
    points_per_axis : int or sequence of int, optional
        Grid points per axis, end points included (so the grid holds every corner of the
        box). Default 5 for 6-DOF robots (5**6 = 15,625 poses), 21 for planar robots.
    masses : array_like, optional
        Masses to check (kg); default both ends of ``robot.mass_range``.
    max_samples : int
        At most this many infeasible poses are kept in the report.

    Returns
    -------
    WorkspaceReport
    """
    t0 = time.perf_counter()
    lower, upper, names = _box(robot)
    dof = robot.dof
    if points_per_axis is None:
        points_per_axis = 5 if dof == 6 else 21
    if isinstance(points_per_axis, (int, np.integer)):
        counts = [int(points_per_axis)] * dof
    else:
        counts = [int(n) for n in points_per_axis]
    if len(counts) != dof or min(counts) < 1:
        raise ValueError(f"points_per_axis must be >= 1 for each of the {dof} axes, "
                         f"got {counts}")
    axes = tuple(np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])
                 for lo, hi, n in zip(lower, upper, counts, strict=True))
    mesh = np.meshgrid(*axes, indexing="ij")
    poses = np.stack([g.ravel() for g in mesh], axis=-1)
    mass_list = _masses(robot, masses)
    per_mass = _feasible_matrix(robot, poses, mass_list)
    feasible = np.all(per_mass, axis=0)
    bad = np.flatnonzero(~feasible)
    if bad.size > max_samples:
        bad = bad[np.linspace(0, bad.size - 1, max_samples).round().astype(int)]
    home = robot.home_pose if dof == 6 else robot.home_pose[list(_SLOTS_3)]
    home_ok = bool(np.all(_feasible_matrix(robot, home[None, :], mass_list)))
    shape = tuple(counts)
    n = int(poses.shape[0])
    free, cab, cable = None, math.nan, math.nan
    if robot.interference is not None:
        from cdpr.interference import clearances

        c = clearances(robot, poses)
        free = c.free.reshape(shape)
        cab, cable = float(np.min(c.cabin)), float(np.min(c.cable))
    return WorkspaceReport(
        robot=robot.name,
        axis_names=names,
        axes=axes,
        lower=lower,
        upper=upper,
        masses=mass_list,
        tension_range=(float(robot.tension_min.min()), float(robot.tension_max.max())),
        n_poses=n,
        n_feasible=int(feasible.sum()),
        feasible_fraction=float(feasible.mean()),
        fraction_per_mass=tuple(float(f) for f in per_mass.mean(axis=1)),
        feasible=feasible.reshape(shape),
        feasible_per_mass=per_mass.reshape((len(mass_list), *shape)),
        infeasible_poses=poses[bad],
        home_feasible=home_ok,
        elapsed_s=time.perf_counter() - t0,
        interference_free=free,
        min_clearance_cabin=cab,
        min_clearance_cable=cable,
    )


# --------------------------------------------------------------------------- plot

# colour classes of the slice maps
_LEVEL_ONLY = 1  # feasible with the platform level (home orientation) but not at every corner
_ALL = 2  # feasible at every orientation corner (and level), every mass
_INTERFERES = 3  # feasible at every corner, but a cable interferes at one of them


def _orientation_set(lower: FloatArray, upper: FloatArray, home: FloatArray) -> FloatArray:
    """The home orientation followed by the 2**k corners of an orientation box, (n, k)."""
    k = lower.size
    corners = np.array([[upper[j] if (c >> j) & 1 else lower[j] for j in range(k)]
                        for c in range(2 ** k)])
    return np.vstack([home[None, :], corners])


def _classify(
    robot: Robot, positions: FloatArray, orientations: FloatArray, masses: Sequence[float]
) -> NDArray[np.int_]:
    """Per position (P, 3 or 2): 0 infeasible level, 1 level only, 2 all orientations."""
    n_pos, n_ori = positions.shape[0], orientations.shape[0]
    poses = np.concatenate([np.repeat(positions, n_ori, axis=0),
                            np.tile(orientations, (n_pos, 1))], axis=1)
    ok = np.all(_feasible_matrix(robot, poses, masses), axis=0).reshape(n_pos, n_ori)
    return _classes(robot, poses, ok)


def _classes(robot: Robot, poses: FloatArray, ok: BoolArray) -> NDArray[np.int_]:
    """The colour class per row of ok (n, k: wrench-feasible at k orientations of the
    poses, row-major); :data:`_INTERFERES` where every orientation is feasible but one
    of them breaks the ``[interference]`` clearances."""
    cls = np.where(np.all(ok, axis=1), _ALL, np.where(ok[:, 0], _LEVEL_ONLY, 0))
    if robot.interference is not None:
        from cdpr.interference import interference_free

        free = interference_free(robot, poses).reshape(ok.shape)
        cls = np.where((cls == _ALL) & ~np.all(free, axis=1), _INTERFERES, cls)
    return cls


def _draw_map(ax: Any, xs: FloatArray, ys: FloatArray, cls: NDArray[np.int_], cmap: Any,
              norm: Any) -> None:
    """Draw a class map ``cls`` (len(xs), len(ys)) as cells centred on the grid values."""
    dx = 0.5 * (xs[1] - xs[0]) if xs.size > 1 else 0.5
    dy = 0.5 * (ys[1] - ys[0]) if ys.size > 1 else 0.5
    ax.imshow(cls.T, origin="lower", cmap=cmap, norm=norm, interpolation="nearest",
              extent=(xs[0] - dx, xs[-1] + dx, ys[0] - dy, ys[-1] + dy), aspect="equal")


def _draw_box(ax: Any, x0: float, x1: float, y0: float, y1: float, label: str | None) -> None:
    """Outline the safe box's slice as a dashed rectangle."""
    ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="black", lw=1.6, ls="--",
            label=label)


def plot_workspace(
    robot: Robot,
    path: str | Path,
    *,
    resolution: int = 51,
    z_levels: Sequence[float] | None = None,
    masses: ArrayLike | None = None,
    report: WorkspaceReport | None = None,
) -> Path:
    """Save a PNG of workspace slices (static wrench feasibility, Eq. (36)).

    6-DOF robots: x-y slices at three heights (safe-box bottom, middle, top by default),
    an x-z slice through y = home y and a roll-pitch slice at the home position. A cell is
    green when the pose is feasible for every mass and every corner of the orientation box
    (and level), amber when feasible only with the platform level (home orientation), red
    when not even then. In the roll-pitch slice "corners" are the yaw limits. Planar
    robots: an x-y slice (over the rotation limits) and an x-rotation slice.

    Parameters
    ----------
    robot : Robot
    path : str or Path
        PNG file to write (parent directories are created).
    resolution : int
        Cells per slice axis.
    z_levels : sequence of float, optional
        Heights of the x-y slices (m).
    masses : array_like, optional
        Masses (kg); default both ends of ``robot.mass_range``.
    report : WorkspaceReport, optional
        A report to quote in the title; computed with the defaults when absent.

    Returns
    -------
    Path
        The file written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mass_list = _masses(robot, masses)
    if report is None:
        report = workspace_report(robot, masses=mass_list)
    cmap = ListedColormap(["#d9544d", "#f2b134", "#3aa655", "#7b4fa0"])
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 3.5], cmap.N)
    ws = robot.workspace
    frame_lo, frame_hi = _frame_box(robot)
    home = robot.home_pose
    res = max(int(resolution), 3)

    def span(k: int) -> FloatArray:
        """Slice extent along spatial axis k: the box widened about its centre, in the frame."""
        centre, half = 0.5 * (ws.lower[k] + ws.upper[k]), 0.5 * (ws.upper[k] - ws.lower[k])
        half = max(2.5 * half, half + 0.5)
        lo, hi = max(centre - half, frame_lo[k]), min(centre + half, frame_hi[k])
        return np.linspace(lo, hi, res)

    tmin, tmax = report.tension_range
    mtext = (f"{mass_list[0]:g} kg" if len(mass_list) == 1
             else f"{min(mass_list):g}-{max(mass_list):g} kg")
    title = (f"{robot.name}: static wrench-feasible workspace (Eq. (36))\n"
             f"{report.feasible_fraction:.1%} of the safe-box grid feasible "
             f"({report.n_feasible}/{report.n_poses} poses, "
             f"{' x '.join(map(str, report.points_per_axis))}), tensions {tmin:g}-{tmax:g} N, "
             f"mass {mtext}")
    if report.interference_free_fraction is not None:
        title += (f"; interference-free {report.interference_free_fraction:.1%} "
                  f"({report.n_interference_free}/{report.n_poses})")
    legend = [Patch(color="#3aa655", label="feasible at every orientation corner (and level),\n"
                    "for every mass"),
              Patch(color="#f2b134", label="feasible only when level"),
              Patch(color="#d9544d", label="infeasible even when level")]
    if robot.interference is not None:
        legend.insert(1, Patch(color="#7b4fa0", label="feasible, but a cable interferes\n"
                               "(cabin or cable closer than [interference])"))

    if robot.dof == 6:
        ori = _orientation_set(ws.lower[3:], ws.upper[3:], home[3:])
        xs, ys = span(0), span(1)
        if z_levels is None:
            z_levels = [ws.lower[2], 0.5 * (ws.lower[2] + ws.upper[2]), ws.upper[2]]
        fig, axs = plt.subplots(2, 3, figsize=(16, 10.5), constrained_layout=True)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        for ax, z in zip(axs[0], z_levels, strict=False):
            pos = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
            cls = _classify(robot, pos, ori, mass_list).reshape(gx.shape)
            _draw_map(ax, xs, ys, cls, cmap, norm)
            _draw_box(ax, ws.lower[0], ws.upper[0], ws.lower[1], ws.upper[1], "safe box")
            ax.plot(home[0], home[1], "k+", ms=10, mew=2)
            ax.set(title=f"x-y slice at z = {z:.2f} m (worst case over orientations)",
                   xlabel="x [m] (forward)", ylabel="y [m] (left)")
        # x-z slice at home y
        zs = np.linspace(max(frame_lo[2], ws.lower[2] - 0.5), min(frame_hi[2],
                         ws.upper[2] + 0.5), res)
        gx, gz = np.meshgrid(xs, zs, indexing="ij")
        pos = np.stack([gx.ravel(), np.full(gx.size, home[1]), gz.ravel()], axis=1)
        cls = _classify(robot, pos, ori, mass_list).reshape(gx.shape)
        ax = axs[1, 0]
        _draw_map(ax, xs, zs, cls, cmap, norm)
        _draw_box(ax, ws.lower[0], ws.upper[0], ws.lower[2], ws.upper[2], "safe box")
        ax.plot(home[0], home[2], "k+", ms=10, mew=2)
        ax.set(title=f"x-z slice at y = {home[1]:.2f} m (worst case over orientations)",
               xlabel="x [m]", ylabel="z [m] (height of P)")
        # roll-pitch slice at the home position, yaw limits as corners
        deg = np.degrees
        r_lo, r_hi = ws.lower[3] - 0.35 * (ws.upper[3] - ws.lower[3]), \
            ws.upper[3] + 0.35 * (ws.upper[3] - ws.lower[3])
        p_lo, p_hi = ws.lower[4] - 0.35 * (ws.upper[4] - ws.lower[4]), \
            ws.upper[4] + 0.35 * (ws.upper[4] - ws.lower[4])
        rs = np.linspace(max(r_lo, -math.radians(85)), min(r_hi, math.radians(85)), res)
        ps = np.linspace(max(p_lo, -math.radians(85)), min(p_hi, math.radians(85)), res)
        yaw_set = np.array([home[5], ws.lower[5], ws.upper[5]])
        gr, gp = np.meshgrid(rs, ps, indexing="ij")
        n_cell, n_yaw = gr.size, yaw_set.size
        poses = np.empty((n_cell * n_yaw, 6))
        poses[:, :3] = home[:3]
        poses[:, 3] = np.repeat(gr.ravel(), n_yaw)
        poses[:, 4] = np.repeat(gp.ravel(), n_yaw)
        poses[:, 5] = np.tile(yaw_set, n_cell)
        ok = np.all(_feasible_matrix(robot, poses, mass_list), axis=0).reshape(n_cell, n_yaw)
        cls = _classes(robot, poses, ok)
        ax = axs[1, 1]
        _draw_map(ax, deg(rs), deg(ps), cls.reshape(gr.shape), cmap, norm)
        _draw_box(ax, deg(ws.lower[3]), deg(ws.upper[3]), deg(ws.lower[4]), deg(ws.upper[4]),
                  "safe box")
        ax.set_aspect("auto")
        ax.set(title=f"roll-pitch slice at home ({home[0]:.2f}, {home[1]:.2f}, "
                     f"{home[2]:.2f}) m\ngreen: yaw 0 and +-{deg(ws.upper[5]):.0f} deg; "
                     "amber: yaw 0 only",
               xlabel="roll [deg] (+: right side down)", ylabel="pitch [deg] (+: nose down)")
        text_ax = axs[1, 2]
    else:
        rot_lo, rot_hi = ws.lower[5], ws.upper[5]
        ori = np.array([[robot.home_rpy[2]], [rot_lo], [rot_hi]])
        xs, ys = span(0), span(1)
        fig, axs = plt.subplots(1, 3, figsize=(16, 5.8), constrained_layout=True)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        pos = np.stack([gx.ravel(), gy.ravel()], axis=1)
        cls = _classify(robot, pos, ori, mass_list).reshape(gx.shape)
        _draw_map(axs[0], xs, ys, cls, cmap, norm)
        _draw_box(axs[0], ws.lower[0], ws.upper[0], ws.lower[1], ws.upper[1], "safe box")
        axs[0].plot(robot.home_position[0], robot.home_position[1], "k+", ms=10, mew=2)
        axs[0].set(title="x-y slice (worst case over the rotation limits)", xlabel="x [m]",
                   ylabel="y [m]")
        half = 0.35 * (rot_hi - rot_lo)
        ts = np.linspace(max(rot_lo - half, -math.pi), min(rot_hi + half, math.pi), res)
        gx, gt = np.meshgrid(xs, ts, indexing="ij")
        poses = np.stack([gx.ravel(), np.full(gx.size, robot.home_position[1]), gt.ravel()],
                         axis=1)
        ok = np.all(_feasible_matrix(robot, poses, mass_list), axis=0)
        cls = np.where(ok, _ALL, 0).reshape(gx.shape)
        _draw_map(axs[1], xs, np.degrees(ts), cls, cmap, norm)
        axs[1].set_aspect("auto")
        _draw_box(axs[1], ws.lower[0], ws.upper[0], math.degrees(rot_lo),
                  math.degrees(rot_hi), "safe box")
        axs[1].set(title=f"x-rotation slice at y = {robot.home_position[1]:.2f} m",
                   xlabel="x [m]", ylabel="rotation about z [deg]")
        text_ax = axs[2]
    text_ax.axis("off")
    text_ax.legend(handles=[*legend, plt.Line2D([], [], color="black", ls="--",
                                                 label="declared safe box"),
                            plt.Line2D([], [], color="black", marker="+", ls="",
                                       label="home pose")],
                   loc="upper left", fontsize=11, frameon=False)
    text_ax.text(0.0, 0.55, report.describe().replace("; per mass", "\nper mass")
                 .replace("; checked", "\nchecked"),
                 transform=text_ax.transAxes, va="top", ha="left", fontsize=9,
                 family="monospace")
    fig.suptitle(title, fontsize=13)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
