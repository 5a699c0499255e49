"""The tunable washout parameters (``washout/tuning.toml``) and profiles made from them.

``tuning.toml`` declares, per cueing algorithm, the profile keys ``cablesim tune`` may
change, in the profile file's own names and units (``translational.scale`` axis ``x``,
``tilt.max_angle_deg``...), with bounds and a log-scale flag. :func:`load_space` validates
it in the style of :mod:`washout.profile` (:class:`TuningError` names the file, the entry
and the reason) and checks that the start profile with each bound applied still passes
:func:`washout.profile.parse_profile`, so every value a sampler may propose within the
bounds makes a valid profile. :func:`apply` writes values into a profile's tables and
:func:`profile_toml` turns the tables back into TOML text that ``--profile FILE`` loads.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cdpr.config import ConfigFileError, TomlValidator, read_toml
from washout.profile import ProfileError, parse_profile, profile_data

TUNING_FILE = Path(__file__).parent / "tuning.toml"
AXIS_NAMES = {"x": 0, "y": 1, "z": 2, "roll": 0, "pitch": 1, "yaw": 2}
_ENTRY_KEYS = {"key", "axis", "low", "high", "log"}


class TuningError(ConfigFileError):
    """The tuning-range file has a bad entry (file, entry, reason)."""

    kind = "tuning ranges"


class _Validator(TomlValidator):
    error = TuningError


@dataclass(frozen=True)
class Param:
    """One tunable value: ``table.name`` of the profile, element ``index`` of a 3-list
    (None for a scalar), sampled in [low, high] (file units), on a log scale if ``log``."""

    table: str
    name: str
    index: int | None
    axis: str | None
    low: float
    high: float
    log: bool

    @property
    def label(self) -> str:
        """``table.name`` or ``table.name.axis`` (the Optuna parameter name)."""
        base = f"{self.table}.{self.name}"
        return base if self.axis is None else f"{base}.{self.axis}"

    def get(self, data: dict[str, Any]) -> float:
        """The value in profile tables ``data`` (file units)."""
        value = data[self.table][self.name]
        return float(value if self.index is None else value[self.index])

    def set(self, data: dict[str, Any], value: float) -> None:
        """Write ``value`` into ``data`` (in place)."""
        table = data[self.table]
        if self.index is None:
            table[self.name] = float(value)
        else:
            items = list(table[self.name])
            items[self.index] = float(value)
            table[self.name] = items


def load_space(algorithm: str, start: str = "default", path: str | Path = TUNING_FILE
               ) -> list[Param]:
    """The parameters of ``algorithm`` declared in ``path``, checked against the profile
    ``start`` (every bound applied to it must give a valid profile).

    Raises
    ------
    TuningError
        A bad entry, or no entry for ``algorithm``.
    ProfileError
        The start profile cannot be loaded.
    """
    path = Path(path)
    raw = read_toml(path, TuningError, [TUNING_FILE.stem])
    v = _Validator(path.name)
    entries = raw.get(algorithm)
    if not isinstance(entries, list) or not entries:
        v.fail(f"[[{algorithm}]]", "no tunable parameters declared for this algorithm; "
               f"declared: {', '.join(sorted(k for k in raw if isinstance(raw[k], list)))}")
    base = profile_data(start)
    params: list[Param] = []
    for i, entry in enumerate(entries):
        where = f"{algorithm}[{i}]"
        if not isinstance(entry, dict):
            v.fail(where, "must be a table")
        v.no_unknown(entry, _ENTRY_KEYS, f"{where}.")
        params.append(_param(v, entry, where, base))
    labels = [p.label for p in params]
    for label in labels:
        if labels.count(label) > 1:
            v.fail(f"{algorithm}: {label}", "declared twice")
    for p in params:
        for bound in (p.low, p.high):
            trial = copy.deepcopy(base)
            p.set(trial, bound)
            try:
                parse_profile(trial, source=f"{start} with {p.label} = {bound:g}")
            except ProfileError as exc:
                v.fail(f"{algorithm}: {p.label}", f"bound {bound:g} makes an invalid "
                       f"profile ({exc})")
    return params


def _param(v: TomlValidator, entry: dict[str, Any], where: str, base: dict[str, Any]
           ) -> Param:
    key = entry.get("key")
    if not isinstance(key, str) or key.count(".") != 1:
        v.fail(f"{where}.key", f"must be 'table.name' of a profile key, got {key!r}")
    table, name = key.split(".")
    if not isinstance(base.get(table), dict) or name not in base[table]:
        v.fail(f"{where}.key", f"{key!r} is not a key of the start profile")
    current = base[table][name]
    axis = entry.get("axis")
    index = None
    if isinstance(current, list):
        if axis not in AXIS_NAMES:
            v.fail(f"{where}.axis", f"{key} is a list of 3: axis must be one of "
                   f"{', '.join(AXIS_NAMES)}, got {axis!r}")
        index = AXIS_NAMES[axis]
    elif axis is not None:
        v.fail(f"{where}.axis", f"{key} is a single number: no axis, got {axis!r}")
    elif isinstance(current, bool) or not isinstance(current, int | float):
        v.fail(f"{where}.key", f"{key} is not a number")
    bounds = []
    for b in ("low", "high"):
        x = entry.get(b)
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            v.fail(f"{where}.{b}", f"must be a finite number, got {x!r}")
        bounds.append(float(x))
    low, high = bounds
    if not low < high:
        v.fail(f"{where}.high", f"must be > low ({low:g}), got {high:g}")
    log = entry.get("log", False)
    if not isinstance(log, bool):
        v.fail(f"{where}.log", f"must be true or false, got {log!r}")
    if log and low <= 0.0:
        v.fail(f"{where}.low", f"must be > 0 on a log scale, got {low:g}")
    return Param(table, name, index, axis if index is not None else None, low, high, log)


def apply(start: str, values: dict[str, float], params: list[Param],
          name: str | None = None, description: str | None = None) -> dict[str, Any]:
    """The profile tables of ``start`` with ``values`` (by :attr:`Param.label`) written in;
    ``name``/``description`` replace the start's. Validated (ProfileError)."""
    data = copy.deepcopy(profile_data(start))
    data.pop("base", None)
    for p in params:
        if p.label in values:
            p.set(data, values[p.label])
    if name is not None:
        data["name"] = name
    if description is not None:
        data["description"] = description
    parse_profile(data, source=name or start)
    return data


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(x) for x in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def profile_toml(data: dict[str, Any], header: str = "") -> str:
    """Profile tables as TOML text (top-level keys first, then one ``[table]`` each);
    ``header`` lines become ``#`` comments at the top."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    lines += [f"{k} = {_toml_value(v)}" for k, v in data.items() if k not in tables]
    for table, items in tables.items():
        lines += ["", f"[{table}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in items.items()]
    return "\n".join(lines) + "\n"
