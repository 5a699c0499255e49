"""Washout profiles: TOML files of cueing parameters, loaded once into a frozen :class:`Profile`.

Shipped profiles live in ``washout/profiles/`` (``default``, ``gentle``, ``sport``); a user
file is given by path. Every value in a shipped file carries its unit and its source in a
comment. Loading checks every key (type, shape, sign, finiteness, no unknown or missing keys)
and raises :class:`ProfileError` naming the file, the key and the reason, in the style of
:mod:`cdpr.robot`; the cueing code downstream assumes valid values and carries no checks.

Units in the files: SI, except angles, which are in degrees in keys ending ``_deg``
(``_deg_s`` deg/s, ``_deg_s2`` deg/s^2); the :class:`Profile` holds radians. A soft limit may
be ``inf`` (TOML ``inf``): no saturation on that axis.

Layout (all tables and keys required)::

    name, description
    [head]          offset (3, m, F_p), derivative_time_constant (s)
    [translational] scale, limit (m/s^2), omega_n (rad/s), zeta, omega_b (rad/s): 3 each
                    (x, y, z); smoothing_time_constant (s, 0 = none)
    [tilt]          enabled, omega_n (rad/s), zeta, max_angle_deg, rate_limit_deg_s,
                    acceleration_limit_deg_s2, tracking_gain (1/s)
    [rotational]    scale, limit (rad/s), omega_n (rad/s), zeta: 3 each (roll, pitch, yaw);
                    smoothing_time_constant (s, > 0)
    [pose]          roll/pitch/yaw/heave/lateral _scale, acceleration_pitch_gain,
                    roll/pitch/yaw _limit_deg, heave_limit, lateral_limit (m),
                    yaw/heave/lateral _washout (rad/s), smoothing (rad/s)
    [mpc]           optional: the model-predictive cueing (:data:`_MPC_SCHEMA`, and
                    ``prediction`` = "hold" or "decay")

``base = "NAME"`` (optional, top level): the tables and keys this file does not give are
taken from that profile (``mpc-default`` gives ``[mpc]`` and takes the rest from
``default``; ``mpc-gentle`` and ``mpc-sport`` give only the [mpc] keys they change).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cdpr.config import ConfigFileError, TomlValidator, read_toml, resolve_config_path

PROFILES_DIR = Path(__file__).parent / "profiles"
DEFAULT_PROFILE = "default"


class ProfileError(ConfigFileError):
    """A washout profile is missing, unreadable or has a bad key.

    The message names the file, the key and the reason, e.g.
    ``gentle.toml: translational.omega_n: must be > 0 (rad/s), got [-1.0, 2.5, 4.0]``.
    """

    kind = "profile"


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class HeadParams:
    """Where the specific force is felt.

    offset : (3,) m, the player's head point relative to the platform reference point P,
        platform axes (F_p).
    derivative_time_constant : s, tau of the filtered derivative ``s / (tau s + 1)`` that
        gives the angular acceleration for the head-point transfer.
    """

    offset: Vec3
    derivative_time_constant: float


@dataclass(frozen=True)
class TranslationalParams:
    """Translational (high-pass) channel, per axis x, y, z.

    scale : (3,) -, gain on the specific force.
    limit : (3,) m/s^2, soft limit L of ``L tanh(f / L)`` (inf = none).
    omega_n, zeta : (3,) rad/s and -, the second-order high-pass.
    omega_b : (3,) rad/s, the first-order return-to-zero high-pass.
    smoothing_time_constant : s, optional first-order low-pass in series (0 = none).
    """

    scale: Vec3
    limit: Vec3
    omega_n: Vec3
    zeta: Vec3
    omega_b: Vec3
    smoothing_time_constant: float


@dataclass(frozen=True)
class TiltParams:
    """Tilt coordination (low-pass channel); angles and rates in rad, rad/s, rad/s^2."""

    enabled: bool
    omega_n: float
    zeta: float
    max_angle: float
    rate_limit: float
    acceleration_limit: float
    tracking_gain: float


@dataclass(frozen=True)
class RotationalParams:
    """Rotational (high-pass) channel, per axis roll, pitch, yaw.

    scale : (3,) -; limit : (3,) rad/s soft limit; omega_n : (3,) rad/s; zeta : (3,) -;
    smoothing_time_constant : s (> 0; also makes the angular acceleration a proper output).
    """

    scale: Vec3
    limit: Vec3
    omega_n: Vec3
    zeta: Vec3
    smoothing_time_constant: float


@dataclass(frozen=True)
class PoseParams:
    """Direct pose mapping (seed 001 papers 3 and 7); angles in rad, lengths in m."""

    roll_scale: float
    pitch_scale: float
    yaw_scale: float
    heave_scale: float
    lateral_scale: float
    acceleration_pitch_gain: float
    roll_limit: float
    pitch_limit: float
    yaw_limit: float
    heave_limit: float
    lateral_limit: float
    yaw_washout: float
    heave_washout: float
    lateral_washout: float
    smoothing: float


@dataclass(frozen=True)
class MpcParams:
    """Model-predictive cueing (:mod:`washout.mpc`); SI units, radians.

    Three-vectors are per translational axis (x, y, z) for force and excursion weights and
    per rotational axis (roll, pitch, yaw) for rotation weights. Weights are per second of
    horizon (the cost is a time integral), in 1 / (unit of the weighted quantity)^2.
    """

    rate_hz: float
    fine_steps: int
    coarse_steps: int
    coarse_factor: int
    prediction: str
    decay_time_constant: float
    force_scale: Vec3
    force_limit: Vec3
    rotation_scale: Vec3
    rotation_limit: Vec3
    weight_force: Vec3
    weight_rotation: Vec3
    weight_position: Vec3
    weight_velocity: Vec3
    weight_acceleration: Vec3
    weight_jerk: Vec3
    weight_angle: Vec3
    weight_angular_velocity: Vec3
    weight_angular_acceleration: Vec3
    weight_angular_jerk: Vec3
    weight_tilt_rate_excess: float
    tilt_rate_threshold: float
    max_tilt: float
    max_jerk: float
    max_angular_acceleration: float
    max_angular_jerk: float
    margin: float
    vestibular_memory: float


@dataclass(frozen=True)
class Profile:
    """A validated washout profile (SI units, radians); ``mpc`` None without [mpc]."""

    name: str
    source: str
    description: str
    head: HeadParams
    translational: TranslationalParams
    tilt: TiltParams
    rotational: RotationalParams
    pose: PoseParams
    mpc: MpcParams | None = None


# --------------------------------------------------------------------------- schema
# TOML key -> (kind, unit text, factor to SI). Kinds: "pos" > 0, "nonneg" >= 0, "num" any
# finite, "limit" > 0 or inf, "bool"; a "3" suffix means a list of 3 of them.

_DEG = math.pi / 180.0
_SCHEMA: dict[str, dict[str, tuple[str, str, float]]] = {
    "head": {
        "offset": ("num3", "m", 1.0),
        "derivative_time_constant": ("pos", "s", 1.0),
    },
    "translational": {
        "scale": ("nonneg3", "-", 1.0),
        "limit": ("limit3", "m/s^2", 1.0),
        "omega_n": ("pos3", "rad/s", 1.0),
        "zeta": ("pos3", "-", 1.0),
        "omega_b": ("pos3", "rad/s", 1.0),
        "smoothing_time_constant": ("nonneg", "s", 1.0),
    },
    "tilt": {
        "enabled": ("bool", "", 1.0),
        "omega_n": ("pos", "rad/s", 1.0),
        "zeta": ("pos", "-", 1.0),
        "max_angle_deg": ("pos", "deg", _DEG),
        "rate_limit_deg_s": ("pos", "deg/s", _DEG),
        "acceleration_limit_deg_s2": ("pos", "deg/s^2", _DEG),
        "tracking_gain": ("pos", "1/s", 1.0),
    },
    "rotational": {
        "scale": ("nonneg3", "-", 1.0),
        "limit": ("limit3", "rad/s", 1.0),
        "omega_n": ("pos3", "rad/s", 1.0),
        "zeta": ("pos3", "-", 1.0),
        "smoothing_time_constant": ("pos", "s", 1.0),
    },
    "pose": {
        "roll_scale": ("nonneg", "-", 1.0),
        "pitch_scale": ("nonneg", "-", 1.0),
        "yaw_scale": ("nonneg", "-", 1.0),
        "heave_scale": ("nonneg", "-", 1.0),
        "lateral_scale": ("nonneg", "-", 1.0),
        "acceleration_pitch_gain": ("nonneg", "-", 1.0),
        "roll_limit_deg": ("limit", "deg", _DEG),
        "pitch_limit_deg": ("limit", "deg", _DEG),
        "yaw_limit_deg": ("limit", "deg", _DEG),
        "heave_limit": ("limit", "m", 1.0),
        "lateral_limit": ("limit", "m", 1.0),
        "yaw_washout": ("pos", "rad/s", 1.0),
        "heave_washout": ("pos", "rad/s", 1.0),
        "lateral_washout": ("pos", "rad/s", 1.0),
        "smoothing": ("pos", "rad/s", 1.0),
    },
}
_MPC_SCHEMA: dict[str, tuple[str, str, float]] = {
    "rate_hz": ("pos", "Hz", 1.0),
    "decay_time_constant": ("pos", "s", 1.0),
    "force_scale": ("nonneg3", "-", 1.0),
    "force_limit": ("limit3", "m/s^2", 1.0),
    "rotation_scale": ("nonneg3", "-", 1.0),
    "rotation_limit": ("limit3", "rad/s", 1.0),
    "weight_force": ("nonneg3", "1/(m/s^2)^2/s", 1.0),
    "weight_rotation": ("nonneg3", "1/(rad/s)^2/s", 1.0),
    "weight_position": ("nonneg3", "1/m^2/s", 1.0),
    "weight_velocity": ("nonneg3", "1/(m/s)^2/s", 1.0),
    "weight_acceleration": ("nonneg3", "1/(m/s^2)^2/s", 1.0),
    "weight_jerk": ("pos3", "1/(m/s^3)^2/s", 1.0),
    "weight_angle": ("nonneg3", "1/rad^2/s", 1.0),
    "weight_angular_velocity": ("nonneg3", "1/(rad/s)^2/s", 1.0),
    "weight_angular_acceleration": ("nonneg3", "1/(rad/s^2)^2/s", 1.0),
    "weight_angular_jerk": ("pos3", "1/(rad/s^3)^2/s", 1.0),
    "weight_tilt_rate_excess": ("nonneg", "1/(rad/s)^2/s", 1.0),
    "tilt_rate_threshold_deg_s": ("pos", "deg/s", _DEG),
    "max_tilt_deg": ("pos", "deg", _DEG),
    "max_jerk": ("pos", "m/s^3", 1.0),
    "max_angular_acceleration_deg_s2": ("pos", "deg/s^2", _DEG),
    "max_angular_jerk_deg_s3": ("pos", "deg/s^3", _DEG),
    "margin": ("pos", "-", 1.0),
    "vestibular_memory": ("pos", "s", 1.0),
}
"""The [mpc] table's numeric keys; also ``fine_steps``, ``coarse_steps``, ``coarse_factor``
(integers >= 1) and ``prediction`` ("hold" or "decay")."""
_MPC_INTS = ("fine_steps", "coarse_steps", "coarse_factor")
MPC_PREDICTIONS = ("hold", "decay")
_TOP_KEYS = {"name", "description", "base", "mpc", *_SCHEMA}
_SUFFIXES = ("_deg_s3", "_deg_s2", "_deg_s", "_deg")


def _field_name(key: str) -> str:
    """TOML key -> dataclass field (drop the degree suffix: the Profile holds radians)."""
    for suffix in _SUFFIXES:
        if key.endswith(suffix):
            return key[: -len(suffix)]
    return key


class _Validator(TomlValidator):
    """Checks one key at a time and raises ProfileError naming file, key and reason."""

    error = ProfileError

    def scalar(self, value: Any, kind: str, unit: str, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number ({unit}), got {value!r}")
        x = float(value)
        if math.isnan(x) or (math.isinf(x) and not (kind == "limit" and x > 0)):
            self.fail(key, f"must be finite ({unit}), got {x}")
        if kind in ("pos", "limit") and x <= 0.0:
            self.fail(key, f"must be > 0 ({unit}), got {x}")
        if kind == "nonneg" and x < 0.0:
            self.fail(key, f"must be >= 0 ({unit}), got {x}")
        return x

    def value(self, table: dict[str, Any], name: str, kind: str, unit: str,
              factor: float, key: str) -> Any:
        if name not in table:
            self.fail(key, f"missing ({unit})" if unit else "missing")
        raw = table[name]
        if kind == "bool":
            if not isinstance(raw, bool):
                self.fail(key, f"must be true or false, got {raw!r}")
            return raw
        if kind.endswith("3"):
            base = kind[:-1]
            if not isinstance(raw, list) or len(raw) != 3:
                self.fail(key, f"must be a list of 3 numbers ({unit}), got {raw!r}")
            try:
                vals = [self.scalar(v, base, unit, key) for v in raw]
            except ProfileError as exc:
                self.fail(key, f"{exc.reason} in {raw!r}")
            return tuple(v * factor for v in vals)
        return self.scalar(raw, kind, unit, key) * factor


def resolve_profile_path(name_or_path: str | Path) -> Path:
    """A shipped profile by name (``default``) or any ``.toml`` path."""
    return resolve_config_path(name_or_path, PROFILES_DIR)


def shipped_profiles() -> list[str]:
    """Names of the profiles under ``washout/profiles/``."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.toml"))


def load_profile(name_or_path: str | Path = DEFAULT_PROFILE) -> Profile:
    """Load and validate a profile file.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped profile name (``default``, ``gentle``, ``sport``) or a ``.toml`` path.

    Raises
    ------
    ProfileError
        naming the file, the key and the reason.
    """
    path = resolve_profile_path(name_or_path)
    data = _with_base(read_toml(path, ProfileError, shipped_profiles()), path.name, ())
    return parse_profile(data, source=path.name)


def _with_base(data: dict[str, Any], source: str, seen: tuple[str, ...]) -> dict[str, Any]:
    """``data`` with the tables of its ``base`` profile (recursively) where it has none."""
    base = data.get("base")
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ProfileError(source, "base", f"must be a profile name or .toml path, got {base!r}")
    if base in seen or len(seen) > 8:
        raise ProfileError(source, "base", f"circular bases: {' -> '.join((*seen, base))}")
    path = resolve_profile_path(base)
    if not path.exists():
        raise ProfileError(source, "base", f"no profile {base!r}; shipped: "
                           f"{', '.join(shipped_profiles())}")
    parent = _with_base(read_toml(path, ProfileError, shipped_profiles()), path.name,
                        (*seen, base))
    merged = {k: v for k, v in parent.items() if k not in ("name", "description", "base")}
    for key, value in data.items():
        if key == "base":
            continue
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}  # a table: key by key over the base's
        else:
            merged[key] = value
    return merged


def profile_data(name_or_path: str | Path = DEFAULT_PROFILE) -> dict[str, Any]:
    """The raw TOML tables of a profile (to derive a variant and :func:`parse_profile` it)."""
    path = resolve_profile_path(name_or_path)
    return _with_base(tomllib.loads(path.read_text(encoding="utf-8")), path.name, ())


def parse_profile(data: dict[str, Any], source: str = "<profile>") -> Profile:
    """Validate parsed TOML tables and build a :class:`Profile`."""
    v = _Validator(source)
    v.no_unknown(data, _TOP_KEYS, "")
    name = v.string(data, "name")
    description = v.string(data, "description")
    sections: dict[str, dict[str, Any]] = {}
    for section, schema in _SCHEMA.items():
        table = v.table(data, section)
        v.no_unknown(table, set(schema), f"{section}.")
        sections[section] = {
            _field_name(key): v.value(table, key, kind, unit, factor, f"{section}.{key}")
            for key, (kind, unit, factor) in schema.items()
        }
    mpc = _parse_mpc(v, data["mpc"]) if "mpc" in data else None
    tilt = sections["tilt"]
    if tilt["max_angle"] >= math.pi / 2:
        v.fail("tilt.max_angle_deg", f"must be < 90 deg, got {math.degrees(tilt['max_angle'])}")
    return Profile(
        name=name,
        source=source,
        description=description,
        head=HeadParams(**sections["head"]),
        translational=TranslationalParams(**sections["translational"]),
        tilt=TiltParams(**tilt),
        rotational=RotationalParams(**sections["rotational"]),
        pose=PoseParams(**sections["pose"]),
        mpc=mpc,
    )


def _parse_mpc(v: _Validator, table: Any) -> MpcParams:
    """The [mpc] table (see :data:`_MPC_SCHEMA`)."""
    if not isinstance(table, dict):
        v.fail("[mpc]", "must be a table")
    allowed = {*_MPC_SCHEMA, *_MPC_INTS, "prediction"}
    v.no_unknown(table, allowed, "mpc.")
    out: dict[str, Any] = {
        _field_name(key): v.value(table, key, kind, unit, factor, f"mpc.{key}")
        for key, (kind, unit, factor) in _MPC_SCHEMA.items()}
    for key in _MPC_INTS:
        raw = table.get(key)
        if raw is None:
            v.fail(f"mpc.{key}", "missing (integer >= 1)")
        if isinstance(raw, bool) or not isinstance(raw, int) or raw < 1:
            v.fail(f"mpc.{key}", f"must be an integer >= 1, got {raw!r}")
        out[key] = int(raw)
    pred = table.get("prediction")
    if pred not in MPC_PREDICTIONS:
        v.fail("mpc.prediction", f"must be one of {', '.join(MPC_PREDICTIONS)}, got {pred!r}")
    out["prediction"] = pred
    if not 10.0 <= out["rate_hz"] <= 200.0:
        v.fail("mpc.rate_hz", f"must be within 10-200 Hz, got {out['rate_hz']}")
    if out["margin"] > 1.0:
        v.fail("mpc.margin", f"must be in (0, 1] (fraction of the box), got {out['margin']}")
    if out["fine_steps"] + out["coarse_steps"] > 200:
        v.fail("mpc.coarse_steps", "fine_steps + coarse_steps must be <= 200 (QP size)")
    if out["max_tilt"] >= math.pi / 2:
        v.fail("mpc.max_tilt_deg", f"must be < 90 deg, got {math.degrees(out['max_tilt'])}")
    return MpcParams(**out)
