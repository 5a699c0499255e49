"""Robot files: the shipped robots load; every bad field is named with its reason."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cdpr.errors import RobotFileError
from cdpr.robot import ROBOTS_DIR, load, parse, shipped_robots


def test_shipped_robots_load() -> None:
    assert set(shipped_robots()) >= {"vrms8", "hir8", "planar4"}
    for name in shipped_robots():
        robot = load(name)
        assert robot.n_cables >= robot.dof + 1
        assert robot.workspace.contains(robot.home_pose)
        assert np.all(robot.tension_min < robot.tension_max)


def test_hir8_matches_seed_000_table_1(hir8) -> None:
    # Table 1 (mm): B1 = (-404.51, -131.43, 216.5), B7 = (404.51, 131.43, -216.5)
    assert np.allclose(hir8.attachments[0], [-0.40451, -0.13143, 0.2165], atol=1e-5)
    assert np.allclose(hir8.attachments[6], [0.40451, 0.13143, -0.2165], atol=1e-5)
    assert hir8.mass == pytest.approx(18.62)
    assert (hir8.tension_min[0], hir8.tension_max[0]) == (30.0, 1000.0)
    frame = hir8.anchors[:, :2]
    assert np.allclose(np.abs(frame), 2.0)  # square frame of side 4000 mm


def test_planar4_matches_seed_002_tables(planar4) -> None:
    assert planar4.dof == 3 and planar4.n_cables == 4
    assert np.allclose(planar4.anchors[:, :2], [[-1.12, 1.05], [1.12, 1.05],
                                                [-1.12, -1.05], [1.12, -1.05]])
    assert np.allclose(planar4.attachments[:, 0], [-0.155, 0.155, -0.155, 0.155])
    assert planar4.mass == 2.5 and planar4.inertia[2, 2] == pytest.approx(0.1)
    assert np.allclose(planar4.gravity, [0.0, -9.8, 0.0])


def test_vrms8_is_the_vr_simulator(vrms8) -> None:
    assert vrms8.dof == 6 and vrms8.n_cables == 8
    assert np.all(vrms8.tension_min == 40.0) and np.all(vrms8.tension_max == 800.0)
    assert vrms8.workspace.max_acceleration == pytest.approx(7.0)
    # frame 6180 x 6180 x 3200 mm: every anchor inside it
    assert np.all(np.abs(vrms8.anchors[:, :2]) <= 3.09 + 1e-9)
    assert np.all((vrms8.anchors[:, 2] >= 0.0) & (vrms8.anchors[:, 2] <= 3.2 + 1e-9))
    assert vrms8.mass_range[0] <= 60.0 and vrms8.mass_range[1] >= 150.0 - 1e-9


def test_robot_is_immutable(hir8) -> None:
    with pytest.raises(ValueError):
        hir8.anchors[0, 0] = 1.0
    with pytest.raises(AttributeError):
        hir8.mass = 3.0  # type: ignore[misc]


def _base() -> dict[str, Any]:
    return tomllib.loads((ROBOTS_DIR / "hir8.toml").read_text())


def _set(data: dict[str, Any], path: str, value: Any) -> None:
    keys = path.split(".")
    node: Any = data
    for key in keys[:-1]:
        node = node[int(key)] if key.isdigit() else node[key]
    last = keys[-1]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value


_DELETE = object()

BAD_FIELDS = [
    # (path to change, new value, key named in the message, words of the reason)
    ("name", _DELETE, "name", "missing"),
    ("dof", 5, "dof", "must be 6"),
    ("dof", "six", "dof", "integer"),
    ("platform.mass", -1.0, "platform.mass", "> 0"),
    ("platform.mass", math.nan, "platform.mass", "finite"),
    ("platform.com", [0.0, 0.0], "platform.com", "3 numbers"),
    ("platform.inertia", [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]],
     "platform.inertia", "positive definite"),
    ("platform.inertia", [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
     "platform.inertia", "symmetric"),
    ("platform.colour", "red", "platform.colour", "unknown key"),
    ("tension.min", 2000.0, "tension", "min must be < max"),
    ("tension.min", -5.0, "tension.min", ">= 0"),
    ("tension.max", _DELETE, "tension.max", "missing"),
    ("tension.margin", -1.0, "tension.margin", ">= 0"),
    ("tension.margin", "60", "tension.margin", "must be a number"),
    ("tension.margin", 500.0, "tension.margin", "2 margin < max - min"),
    ("tension.margn", 5.0, "tension.margn", "unknown key"),
    ("tension.max_rate", 0.0, "tension.max_rate", "> 0 N/s"),
    ("tension.max_rate", "fast", "tension.max_rate", "must be a number"),
    ("tension.brake_band", -1.0, "tension.brake_band", ">= 0 N"),
    ("cable.0.anchor", [1.0, 2.0], "cable[0].anchor", "3 numbers"),
    ("cable.3.attachment", [0.0, "a", 0.0], "cable[3].attachment", "numbers only"),
    ("cable.2.anchor", [0.0, math.inf, 0.0], "cable[2].anchor", "finite"),
    ("cable.1.stiffness", -3.0, "cable[1].stiffness", "> 0"),
    ("cable.1.pulley_radius", -0.1, "cable[1].pulley_radius", ">= 0"),
    ("cable.1.pulley_axis", [0.0, 0.0, 0.0], "cable[1].pulley_axis", "non-zero"),
    ("cable.4.tension_max", 10.0, "cable[4].tension_min", "tension_min < tension_max"),
    ("cable.0.anchr", [0.0, 0.0, 0.0], "cable[0].anchr", "unknown key"),
    ("workspace.z", [1.5, 0.5], "workspace.z", "min must be < max"),
    ("workspace.pitch_deg", [-95.0, 95.0], "workspace.pitch_deg", "(-90, 90)"),
    ("workspace.max_velocity", 0.0, "workspace.max_velocity", "> 0"),
    ("workspace.roll_deg", _DELETE, "workspace.roll_deg", "missing"),
    ("home.position", [0.0, 0.0, 5.0], "home", "inside [workspace]"),
    ("home", _DELETE, "[home]", "missing table"),
]


@pytest.mark.parametrize(("path", "value", "key", "reason"), BAD_FIELDS,
                         ids=[f"{p}={'del' if v is _DELETE else v}" for p, v, _, _ in BAD_FIELDS])
def test_bad_field_is_named(path: str, value: Any, key: str, reason: str) -> None:
    data = copy.deepcopy(_base())
    _set(data, path, value)
    with pytest.raises(RobotFileError) as info:
        parse(data, source="bad.toml")
    message = str(info.value)
    assert message.startswith(f"bad.toml: {key}: "), message
    assert reason in message, message
    assert info.value.key == key


def test_tension_margin_gives_the_planning_bounds(vrms8) -> None:
    """hir8 has no margin (the planning bounds are the limits); vrms8 plans 60 N inside."""
    hir8 = parse(_base())
    assert hir8.tension_margin == 0.0
    assert np.array_equal(hir8.planning_tension_min, hir8.tension_min)
    data = copy.deepcopy(_base())
    data["tension"]["margin"] = 25.0
    robot = parse(data)
    assert np.allclose(robot.planning_tension_min, robot.tension_min + 25.0)
    assert np.allclose(robot.planning_tension_max, robot.tension_max - 25.0)
    assert vrms8.tension_margin == 60.0
    assert np.allclose(vrms8.planning_tension_min, 100.0)
    assert np.allclose(vrms8.planning_tension_max, 740.0)
    assert vrms8.with_mass(70.0).tension_margin == 60.0


def test_tension_rate_and_brake_band_keys(vrms8) -> None:
    """Defaults: no rate bound, no band (hir8); vrms8 declares both, kept by with_mass."""
    hir8 = parse(_base())
    assert hir8.tension_max_rate == math.inf and hir8.tension_brake_band == 0.0
    assert vrms8.tension_max_rate == 8000.0 and vrms8.tension_brake_band == 40.0
    light = vrms8.with_mass(60.0)
    assert light.tension_max_rate == 8000.0 and light.tension_brake_band == 40.0


def test_too_few_cables_named() -> None:
    data = _base()
    data["cable"] = data["cable"][:6]
    with pytest.raises(RobotFileError, match=r"cable: .*at least dof \+ 1 = 7 cables, got 6"):
        parse(data, source="bad.toml")


def test_duplicate_cable_named() -> None:
    data = _base()
    data["cable"][5] = dict(data["cable"][1])
    with pytest.raises(RobotFileError, match=r"cable\[5\]: duplicates cable\[1\]"):
        parse(data, source="bad.toml")


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(RobotFileError, match=r"no such robot file; shipped robots: .*vrms8"):
        load("no_such_robot")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = 'x'\ndof = [\n")
    with pytest.raises(RobotFileError, match=r"broken.toml: \(syntax\): not valid TOML"):
        load(broken)


def test_cable_defaults_apply_and_cables_override() -> None:
    data = _base()
    data["cable_defaults"] = {"stiffness": 1.0e5, "pulley_radius": 0.0}
    data["cable"][2]["stiffness"] = 3.0e5
    robot = parse(data)
    assert robot.stiffness[0] == 1.0e5 and robot.stiffness[2] == 3.0e5
