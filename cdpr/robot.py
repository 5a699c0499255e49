"""Robot files: load a TOML robot description into one immutable, validated :class:`Robot`.

The keys are the contract of DESIGN.md ("The robot model"). Loading validates every field
once (shape, finiteness, units, min < max, enough cables) and raises
:class:`~cdpr.errors.RobotFileError` naming the file, the key and the reason; the maths
downstream assumes valid arrays and carries no checks.

Planar robots (``dof = 3``: x, y and rotation about z) are stored embedded in 3-D (z = 0,
rotation about z only) so that the spatial code serves both; :attr:`Robot.wrench_rows`
selects the rows (fx, fy, mz) of 6-D wrenches and structure matrices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr.config import TomlValidator, read_toml, resolve_config_path
from cdpr.errors import RobotFileError

FloatArray = NDArray[np.float64]

ROBOTS_DIR = Path(__file__).parent / "robots"
DEFAULT_ROBOT = "vrms8"

_CABLE_KEYS = {
    "anchor",
    "attachment",
    "stiffness",
    "linear_density",
    "pulley_radius",
    "pulley_axis",
    "tension_min",
    "tension_max",
    "drum_radius",
    "groove_pitch",
    "gear_ratio",
    "max_speed",
    "max_acceleration",
}
_TOP_KEYS = {"name", "dof", "gravity", "platform", "tension", "cable_defaults", "cable",
             "workspace", "home", "notes", "interference"}
_INTERFERENCE_KEYS = {"envelope", "box_min", "box_max", "attachment_neighbourhood",
                      "clearance_cable_cabin", "clearance_cable_cable"}
_TENSION_KEYS = {"min", "max", "margin", "max_rate", "brake_band"}
_PLATFORM_KEYS = {"mass", "com", "inertia", "mass_range", "size", "com_range"}
_WORKSPACE_KEYS_6 = {"x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg", "max_velocity",
                     "max_acceleration", "max_jerk", "max_angular_acceleration"}
_WORKSPACE_KEYS_3 = {"x", "y", "yaw_deg", "max_velocity", "max_acceleration", "max_jerk",
                     "max_angular_acceleration"}


@dataclass(frozen=True)
class SafeBox:
    """The safe workspace box (m and rad) and motion limits the washout keeps to."""

    lower: FloatArray  # (6,): x, y, z, roll, pitch, yaw
    upper: FloatArray  # (6,)
    max_velocity: float  # m/s, and rad/s for rotations
    max_acceleration: float  # m/s^2, and rad/s^2 unless max_angular_acceleration is set
    max_jerk: float  # m/s^3
    max_angular_acceleration: float  # rad/s^2

    def contains(self, pose: FloatArray, tol: float = 0.0) -> NDArray[np.bool_]:
        """True where ``pose`` (..., 6: x, y, z, roll, pitch, yaw) lies inside the box."""
        pose = np.asarray(pose, dtype=float)
        return np.all((pose >= self.lower - tol) & (pose <= self.upper + tol), axis=-1)


@dataclass(frozen=True)
class InterferenceSpec:
    """The robot file's ``[interference]`` (:mod:`cdpr.interference`), m.

    The cabin envelope is the box ``[box_min, box_max]`` of the platform frame F_p; the
    first ``neighbourhood`` m of each cable from its own attachment are not checked.
    """

    box_min: FloatArray  # (3,), F_p
    box_max: FloatArray  # (3,)
    neighbourhood: float
    clearance_cabin: float
    clearance_cable: float


@dataclass(frozen=True)
class Robot:
    """An immutable, validated cable robot (SI units, base frame F_b, platform frame F_p).

    Attributes
    ----------
    anchors : ndarray, shape (m, 3)
        Frame exit points a_i in F_b, metres (planar robots: z = 0).
    attachments : ndarray, shape (m, 3)
        Platform attachment points b_i in F_p, metres.
    tension_min, tension_max : ndarray, shape (m,)
        Admissible tension range per cable, newtons.
    tension_margin : float
        ``[tension] margin``, N (default 0): the tension planning (the feasibility gate,
        the setpoints' distribution) keeps to ``[tension_min + margin, tension_max -
        margin]``, so that the plant's (the rig's) tensions stay inside the limits
        although its drives track the setpoints' tensions only to within their tension
        error. Sized from the drive's measured error (``python -m tools.tension_bench``:
        the margin must exceed the largest plant-minus-setpoint error on real sessions).
    tension_max_rate : float
        ``[tension] max_rate``, N/s (default inf: none): the feasibility gate admits a
        state only with tensions within ``max_rate`` x the tick of the previous tick's
        (:func:`cdpr.gate.open_tick`), so that the setpoints' tensions never jump at the
        feasibility edge and the limiter brakes before it instead.
    tension_brake_band : float
        ``[tension] brake_band``, N (default 0): the limiter brakes when its candidate has
        no tensions ``brake_band`` inside the planning bounds (the braking states may use
        the whole planning range): it slows down before the feasible tension set gets
        thin, where the distribution's tensions jump.
    """

    name: str
    source: str
    dof: int
    gravity: FloatArray  # (3,)
    mass: float
    com: FloatArray  # (3,), F_p
    inertia: FloatArray  # (3, 3) about the com, platform axes
    mass_range: tuple[float, float]
    anchors: FloatArray
    attachments: FloatArray
    tension_min: FloatArray
    tension_max: FloatArray
    stiffness: FloatArray  # EA, N (inf = rigid)
    linear_density: FloatArray  # kg/m
    pulley_radius: FloatArray  # m (0 = fixed exit point)
    pulley_axis: FloatArray  # (m, 3) unit, direction the cable travels into the exit point
    drum_radius: FloatArray  # m
    groove_pitch: FloatArray  # m per drum turn
    gear_ratio: FloatArray  # motor turns per drum turn
    workspace: SafeBox
    home_position: FloatArray  # (3,)
    home_rpy: FloatArray  # (3,) rad
    notes: str = ""
    size: FloatArray | None = None  # (3,) cabin envelope L x W x H, m, for drawing
    interference: InterferenceSpec | None = None  # [interference]; None: not checked
    wrench_rows: tuple[int, ...] = field(default=(0, 1, 2, 3, 4, 5))
    # the rig's per-cable rate limits (the setpoint stream's contract, DESIGN.md): m/s and
    # m/s^2 of the commanded lengths; inf = not declared (no limit)
    cable_max_speed: FloatArray = field(default_factory=lambda: np.zeros(0))
    cable_max_acceleration: FloatArray = field(default_factory=lambda: np.zeros(0))
    tension_margin: float = 0.0  # N, [tension] margin (see the class docstring)
    tension_max_rate: float = math.inf  # N/s, [tension] max_rate (see the class docstring)
    tension_brake_band: float = 0.0  # N, [tension] brake_band (see the class docstring)
    # how far (m, per axis) a payload's com may lie from ``com`` (platform.com_range;
    # inf = not declared): a payload estimate beyond it keeps the cabin parked
    com_range: float = math.inf

    @property
    def n_cables(self) -> int:
        """Number of cables m."""
        return int(self.anchors.shape[0])

    @property
    def redundancy(self) -> int:
        """Degree of redundancy m - dof."""
        return self.n_cables - self.dof

    def __post_init__(self) -> None:
        m = int(self.anchors.shape[0])
        for name in ("cable_max_speed", "cable_max_acceleration"):
            if np.shape(getattr(self, name)) != (m,):  # not given: no limit
                object.__setattr__(self, name, np.full(m, math.inf))
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    @cached_property
    def has_pulleys(self) -> bool:
        """True when any cable leaves the frame over a swivel pulley of non-zero radius."""
        return bool(np.any(self.pulley_radius > 0.0))

    @cached_property
    def anchors_t(self) -> FloatArray:
        """Anchors as a contiguous (3, m) array (the layout of the single-pose IK)."""
        out = np.ascontiguousarray(self.anchors.T)
        out.setflags(write=False)
        return out

    @cached_property
    def attachments_t(self) -> FloatArray:
        """Attachments as a contiguous (3, m) array."""
        out = np.ascontiguousarray(self.attachments.T)
        out.setflags(write=False)
        return out

    @cached_property
    def planning_tension_min(self) -> FloatArray:
        """``tension_min + tension_margin`` (m,), N: the lower bound the tension planning
        (gate, setpoints) keeps to."""
        out = self.tension_min + self.tension_margin
        out.setflags(write=False)
        return out

    @cached_property
    def planning_tension_max(self) -> FloatArray:
        """``tension_max - tension_margin`` (m,), N: the upper bound of the planning."""
        out = self.tension_max - self.tension_margin
        out.setflags(write=False)
        return out

    @cached_property
    def tension_mid(self) -> FloatArray:
        """Mid-range tensions (tau_min + tau_max) / 2, N."""
        return 0.5 * (self.tension_min + self.tension_max)

    def pose6(self, pose: Any) -> FloatArray:
        """A pose of this robot's dof (3 planar or 6) as the 6-vector x, y, z, roll, pitch, yaw."""
        pose = np.asarray(pose, dtype=float)
        if self.dof == 6:
            return pose
        full = np.zeros((*pose.shape[:-1], 6))
        full[..., 0], full[..., 1], full[..., 5] = pose[..., 0], pose[..., 1], pose[..., 2]
        return full

    def reduce_vector(self, full: Any) -> FloatArray:
        """The dof entries (fx, fy, mz for planar robots) of 6-vectors, shape (..., 6)."""
        full = np.asarray(full, dtype=float)
        return full if self.dof == 6 else full[..., list(self.wrench_rows)]

    def reduce_matrix(self, full: Any) -> FloatArray:
        """The dof rows of 6 x m structure matrices, shape (..., 6, m) -> (..., dof, m)."""
        full = np.asarray(full, dtype=float)
        return full if self.dof == 6 else full[..., list(self.wrench_rows), :]

    @cached_property
    def home_pose(self) -> FloatArray:
        """Home pose as x, y, z, roll, pitch, yaw (m, rad)."""
        return np.concatenate([self.home_position, self.home_rpy])

    def with_mass(self, mass: float) -> Robot:
        """The same robot with another platform mass (payload change), inertia scaled."""
        from dataclasses import replace

        scale = mass / self.mass
        return replace(self, mass=float(mass), inertia=self.inertia * scale)

    def with_payload(self, mass: float, com: Any = None) -> Robot:
        """:meth:`with_mass`, and the centre of mass ``com`` (3,) in F_p, m (None: the
        file's): the platform with another payload (seed 001 paper 3, Eq. (34))."""
        robot = self.with_mass(mass)
        if com is None:
            return robot
        from dataclasses import replace

        c = np.array(com, dtype=float).reshape(3)
        c.setflags(write=False)
        return replace(robot, com=c)


# --------------------------------------------------------------------------- loading


def resolve_robot_path(name_or_path: str | Path) -> Path:
    """A shipped robot by name (``vrms8``) or any ``.toml`` path."""
    return resolve_config_path(name_or_path, ROBOTS_DIR)


def shipped_robots() -> list[str]:
    """Names of the robots under ``cdpr/robots/``."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def load(name_or_path: str | Path = DEFAULT_ROBOT) -> Robot:
    """Load and validate a robot file.

    Raises
    ------
    RobotFileError
        naming the file, the key and the reason.
    """
    path = resolve_robot_path(name_or_path)
    data = read_toml(path, RobotFileError, shipped_robots())
    return parse(data, source=path.name)


def parse(data: dict[str, Any], source: str = "<robot>") -> Robot:
    """Validate the parsed TOML table ``data`` and build a :class:`Robot`."""
    v = _Validator(source)
    v.no_unknown(data, _TOP_KEYS, "")
    name = v.string(data, "name")
    dof = v.integer(data, "dof")
    if dof not in (3, 6):
        v.fail("dof", f"must be 6 (spatial) or 3 (planar), got {dof}")
    dim = 3 if dof == 6 else 2

    gravity_default = [0.0, 0.0, -9.81] if dof == 6 else [0.0, -9.81]
    gravity = v.vector(data, "gravity", dim, default=gravity_default)
    platform = v.table(data, "platform")
    v.no_unknown(platform, _PLATFORM_KEYS, "platform.")
    mass = v.positive(platform, "mass", "platform.mass")
    com = v.vector(platform, "com", dim, key="platform.com", default=[0.0] * dim)
    if dof == 6:
        inertia = v.matrix(platform, "inertia", (3, 3), "platform.inertia")
        if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-9):
            v.fail("platform.inertia", "must be symmetric")
        if np.min(np.linalg.eigvalsh(inertia)) <= 0.0:
            v.fail("platform.inertia", "must be positive definite (kg m^2)")
    else:
        iz = v.positive(platform, "inertia", "platform.inertia")
        inertia = np.diag([iz, iz, iz])
    mass_range = v.vector(platform, "mass_range", 2, key="platform.mass_range",
                          default=[mass, mass])
    if not 0.0 < mass_range[0] <= mass_range[1]:
        v.fail("platform.mass_range", f"must be 0 < min <= max kg, got {list(mass_range)}")

    tension = v.table(data, "tension")
    tmin_all = v.number(tension, "min", "tension.min")
    tmax_all = v.number(tension, "max", "tension.max")
    if tmin_all < 0.0:
        v.fail("tension.min", f"must be >= 0 N (cables only pull), got {tmin_all}")
    if not tmin_all < tmax_all:
        v.fail("tension", f"min must be < max (got min={tmin_all}, max={tmax_all})")
    v.no_unknown(tension, _TENSION_KEYS, "tension.")
    margin = v.number(tension, "margin", "tension.margin", default=0.0)
    if margin < 0.0:
        v.fail("tension.margin", f"must be >= 0 N, got {margin}")
    max_rate = v.number(tension, "max_rate", "tension.max_rate", default=math.inf)
    if not max_rate > 0.0:
        v.fail("tension.max_rate", f"must be > 0 N/s, got {max_rate}")
    brake_band = v.number(tension, "brake_band", "tension.brake_band", default=0.0)
    if brake_band < 0.0:
        v.fail("tension.brake_band", f"must be >= 0 N, got {brake_band}")

    defaults = data.get("cable_defaults", {})
    if not isinstance(defaults, dict):
        v.fail("cable_defaults", "must be a table")
    v.no_unknown(defaults, _CABLE_KEYS - {"anchor", "attachment"}, "cable_defaults.")

    cables = data.get("cable")
    if not isinstance(cables, list) or not cables:
        v.fail("cable", "needs one [[cable]] table per cable, in cable order")
    m = len(cables)
    if m < dof + 1:
        v.fail("cable", f"a fully controlled robot needs at least dof + 1 = {dof + 1} cables, "
               f"got {m}")

    cols: dict[str, list[Any]] = {k: [] for k in _CABLE_KEYS}
    for i, raw in enumerate(cables):
        where = f"cable[{i}]"
        if not isinstance(raw, dict):
            v.fail(where, "must be a table")
        v.no_unknown(raw, _CABLE_KEYS, f"{where}.")
        merged = {**defaults, **raw}
        anchor = v.vector(merged, "anchor", dim, key=f"{where}.anchor")
        attachment = v.vector(merged, "attachment", dim, key=f"{where}.attachment")
        cols["anchor"].append(np.append(anchor, 0.0) if dim == 2 else anchor)
        cols["attachment"].append(np.append(attachment, 0.0) if dim == 2 else attachment)
        stiff = v.number(merged, "stiffness", f"{where}.stiffness", default=math.inf,
                         allow_inf=True)
        if stiff <= 0.0:
            v.fail(f"{where}.stiffness", f"must be > 0 N (EA), got {stiff}")
        cols["stiffness"].append(stiff)
        cols["linear_density"].append(
            v.nonnegative(merged, "linear_density", f"{where}.linear_density", 0.0))
        cols["pulley_radius"].append(
            v.nonnegative(merged, "pulley_radius", f"{where}.pulley_radius", 0.0))
        axis = v.vector(merged, "pulley_axis", 3, key=f"{where}.pulley_axis",
                        default=[0.0, 0.0, 1.0])
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            v.fail(f"{where}.pulley_axis", "must be a non-zero vector")
        cols["pulley_axis"].append(axis / norm)
        lo = v.number(merged, "tension_min", f"{where}.tension_min", default=tmin_all)
        hi = v.number(merged, "tension_max", f"{where}.tension_max", default=tmax_all)
        if lo < 0.0 or not lo < hi:
            v.fail(f"{where}.tension_min", f"need 0 <= tension_min < tension_max N, "
                   f"got {lo}, {hi}")
        if not 2.0 * margin < hi - lo:
            v.fail("tension.margin", f"{margin:g} N leaves no tensions in {where}'s range "
                   f"{lo:g} .. {hi:g} N (need 2 margin < max - min)")
        cols["tension_min"].append(lo)
        cols["tension_max"].append(hi)
        cols["drum_radius"].append(
            v.positive(merged, "drum_radius", f"{where}.drum_radius", default=0.05))
        cols["groove_pitch"].append(
            v.nonnegative(merged, "groove_pitch", f"{where}.groove_pitch", 0.005))
        cols["gear_ratio"].append(
            v.positive(merged, "gear_ratio", f"{where}.gear_ratio", default=1.0))
        for rate, unit in (("max_speed", "m/s"), ("max_acceleration", "m/s^2")):
            key = f"{where}.{rate}" if rate in raw else f"cable_defaults.{rate}"
            value = v.number(merged, rate, key, default=math.inf, allow_inf=True)
            if not value > 0.0:
                v.fail(key, f"must be > 0 {unit} (the rig's cable {rate.replace('_', ' ')})"
                       f", got {value}")
            cols[rate].append(value)

    anchors = np.array(cols["anchor"])
    attachments = np.array(cols["attachment"])
    for i in range(m):
        for j in range(i):
            if np.allclose(anchors[i], anchors[j]) and np.allclose(attachments[i],
                                                                    attachments[j]):
                v.fail(f"cable[{i}]", f"duplicates cable[{j}] (same anchor and attachment)")

    ws = v.table(data, "workspace")
    v.no_unknown(ws, _WORKSPACE_KEYS_6 if dof == 6 else _WORKSPACE_KEYS_3, "workspace.")
    if dof == 6:
        names = ["x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg"]
    else:
        names = ["x", "y", "yaw_deg"]
    lower, upper = np.zeros(6), np.zeros(6)
    slots = [0, 1, 2, 3, 4, 5] if dof == 6 else [0, 1, 5]
    for slot, key in zip(slots, names, strict=True):
        lo, hi = v.vector(ws, key, 2, key=f"workspace.{key}")
        if not lo < hi:
            v.fail(f"workspace.{key}", f"min must be < max, got [{lo}, {hi}]")
        scale = math.pi / 180.0 if key.endswith("_deg") else 1.0
        lower[slot], upper[slot] = lo * scale, hi * scale
    if dof == 6 and (upper[4] >= math.pi / 2 or lower[4] <= -math.pi / 2):
        v.fail("workspace.pitch_deg", "must stay inside (-90, 90) deg (Euler singularity)")
    max_v = v.positive(ws, "max_velocity", "workspace.max_velocity")
    max_a = v.positive(ws, "max_acceleration", "workspace.max_acceleration")
    max_j = v.positive(ws, "max_jerk", "workspace.max_jerk", default=50.0)
    max_aa = v.positive(ws, "max_angular_acceleration", "workspace.max_angular_acceleration",
                        default=max_a)
    box = SafeBox(lower, upper, max_v, max_a, max_j, max_aa)

    home = v.table(data, "home")
    if dof == 6:
        home_p = v.vector(home, "position", 3, key="home.position")
        home_rpy = np.radians(v.vector(home, "rpy_deg", 3, key="home.rpy_deg",
                                       default=[0.0, 0.0, 0.0]))
    else:
        home_p = np.append(v.vector(home, "position", 2, key="home.position"), 0.0)
        home_rpy = np.array([0.0, 0.0, math.radians(v.number(home, "yaw_deg", "home.yaw_deg",
                                                              default=0.0))])
    if not box.contains(np.concatenate([home_p, home_rpy]), tol=1e-12):
        v.fail("home", "the home pose must lie inside [workspace]")

    size = None
    if "size" in platform:
        size = v.vector(platform, "size", dim, key="platform.size")
        if np.any(size <= 0.0):
            v.fail("platform.size", f"must be > 0 m, got {list(size)}")
        if dim == 2:
            size = np.append(size, 0.0)

    com_range = v.number(platform, "com_range", "platform.com_range", default=math.inf,
                         allow_inf=True)
    if not com_range > 0.0:
        v.fail("platform.com_range", f"must be > 0 m (the com's bound, per axis), got "
               f"{com_range}")

    notes = data.get("notes", "")
    if not isinstance(notes, str):
        v.fail("notes", "must be a string")
    interference = _interference(v, data, size, dim)

    return Robot(
        name=name,
        source=source,
        dof=dof,
        gravity=np.append(gravity, 0.0) if dim == 2 else gravity,
        mass=mass,
        com=np.append(com, 0.0) if dim == 2 else com,
        inertia=inertia,
        mass_range=(float(mass_range[0]), float(mass_range[1])),
        anchors=anchors,
        attachments=attachments,
        tension_min=np.array(cols["tension_min"]),
        tension_max=np.array(cols["tension_max"]),
        tension_margin=margin,
        tension_max_rate=max_rate,
        tension_brake_band=brake_band,
        stiffness=np.array(cols["stiffness"]),
        linear_density=np.array(cols["linear_density"]),
        pulley_radius=np.array(cols["pulley_radius"]),
        pulley_axis=np.array(cols["pulley_axis"]),
        drum_radius=np.array(cols["drum_radius"]),
        groove_pitch=np.array(cols["groove_pitch"]),
        gear_ratio=np.array(cols["gear_ratio"]),
        workspace=box,
        home_position=home_p,
        home_rpy=home_rpy,
        notes=notes,
        size=size,
        interference=interference,
        wrench_rows=(0, 1, 2, 3, 4, 5) if dof == 6 else (0, 1, 5),
        cable_max_speed=np.array(cols["max_speed"]),
        cable_max_acceleration=np.array(cols["max_acceleration"]),
        com_range=com_range,
    )


def _interference(v: _Validator, data: dict[str, Any], size: FloatArray | None,
                  dim: int) -> InterferenceSpec | None:
    """``[interference]``: the envelope box (default: ``platform.size`` with P at the centre
    of its floor, planar robots: centred, z +-0.5 size), neighbourhood and clearances, m."""
    if "interference" not in data:
        return None
    table = v.table(data, "interference")
    v.no_unknown(table, _INTERFERENCE_KEYS, "interference.")
    envelope = table.get("envelope", "box")
    if envelope != "box":
        v.fail("interference.envelope", f'must be "box" (the oriented box of the platform '
               f'frame), got {envelope!r}')
    if "box_min" in table or "box_max" in table or size is None:
        if size is None and not ("box_min" in table and "box_max" in table):
            v.fail("interference.box_min", "missing (with box_max; or give platform.size)")
        lo = v.vector(table, "box_min", dim, key="interference.box_min")
        hi = v.vector(table, "box_max", dim, key="interference.box_max")
        if dim == 2:
            lo, hi = np.append(lo, -0.5), np.append(hi, 0.5)
    else:
        half = 0.5 * size
        lo = np.array([-half[0], -half[1], 0.0 if dim == 3 else -0.5])
        hi = np.array([half[0], half[1], size[2] if dim == 3 else 0.5])
    if not np.all(lo < hi):
        v.fail("interference.box_max", f"must be > box_min on every axis, got "
               f"{list(lo)} .. {list(hi)}")
    near = v.nonnegative(table, "attachment_neighbourhood",
                         "interference.attachment_neighbourhood", 0.0)
    cabin = v.nonnegative(table, "clearance_cable_cabin", "interference.clearance_cable_cabin",
                          0.0)
    cable = v.nonnegative(table, "clearance_cable_cable", "interference.clearance_cable_cable",
                          0.0)
    lo.setflags(write=False)
    hi.setflags(write=False)
    return InterferenceSpec(lo, hi, near, cabin, cable)


class _Validator(TomlValidator):
    """Checks one field at a time and raises RobotFileError naming file, key and reason."""

    error = RobotFileError

    def integer(self, data: dict[str, Any], key: str) -> int:
        if key not in data:
            self.fail(key, "missing")
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {value!r}")
        return int(value)

    def number(self, data: dict[str, Any], name: str, key: str, default: float | None = None,
               allow_inf: bool = False) -> float:
        if name not in data:
            if default is None:
                self.fail(key, "missing")
            return float(default)
        value = data[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {value!r}")
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            self.fail(key, f"must be finite, got {value}")
        return value

    def positive(self, data: dict[str, Any], name: str, key: str,
                 default: float | None = None) -> float:
        value = self.number(data, name, key, default)
        if value <= 0.0:
            self.fail(key, f"must be > 0, got {value}")
        return value

    def nonnegative(self, data: dict[str, Any], name: str, key: str, default: float) -> float:
        value = self.number(data, name, key, default)
        if value < 0.0:
            self.fail(key, f"must be >= 0, got {value}")
        return value

    def vector(self, data: dict[str, Any], name: str, length: int, key: str | None = None,
               default: list[float] | None = None) -> np.ndarray:
        key = key or name
        if name not in data:
            if default is None:
                self.fail(key, f"missing (a list of {length} numbers)")
            return np.array(default, dtype=float)
        value = data[name]
        if not isinstance(value, list) or len(value) != length:
            self.fail(key, f"must be a list of {length} numbers, got {value!r}")
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                self.fail(key, f"must contain numbers only, got {item!r}")
        arr = np.array(value, dtype=float)
        if not np.all(np.isfinite(arr)):
            self.fail(key, f"must be finite, got {value}")
        return arr

    def matrix(self, data: dict[str, Any], name: str, shape: tuple[int, int],
               key: str) -> np.ndarray:
        if name not in data:
            self.fail(key, f"missing ({shape[0]} x {shape[1]} list of lists)")
        value = data[name]
        ok = isinstance(value, list) and len(value) == shape[0] and all(
            isinstance(row, list) and len(row) == shape[1] for row in value)
        if not ok:
            self.fail(key, f"must be a {shape[0]} x {shape[1]} list of lists, got {value!r}")
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            self.fail(key, "must contain numbers only")
        if not np.all(np.isfinite(arr)):
            self.fail(key, "must be finite")
        return arr
