"""The Foxglove scene of the rig (replays.scene): geometry, colours, schema validity.

jsonschema is not a dependency, so :func:`check_schema` validates messages by hand against
the JSON Schemas of :mod:`replays.schemas` (type, required, properties, items, min/max,
oneOf const): enough for the subset of JSON Schema those schemas use.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import orjson
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cdpr.kinematics import inverse_kinematics
from cdpr.robot import load
from cdpr.rotation import matrix_from_rpy, quaternion_from_rpy
from replays.scene import (
    LINE_LIST,
    cabin_box,
    frame_entity,
    rotation_rows,
    scene_update,
    tension_color,
    tension_colors,
)
from replays.schemas import (
    ARROW_PRIMITIVE_SCHEMA,
    SCENE_ENTITY_SCHEMA,
    SCENE_UPDATE_SCHEMA,
    dumps,
)

_TYPES: dict[str, Any] = {
    "object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
}


def _is(kind: str, value: Any) -> bool:
    if kind == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool) \
            and math.isfinite(value)
    if kind == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, _TYPES[kind])


def check_schema(schema: dict[str, Any], value: Any, where: str = "$") -> None:
    """Assert that ``value`` satisfies ``schema`` (the subset of JSON Schema we use)."""
    if "oneOf" in schema:
        consts = [alt["const"] for alt in schema["oneOf"]]
        assert value in consts, f"{where}: {value!r} not one of {consts}"
        return
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        assert any(_is(k, value) for k in kinds), f"{where}: {value!r} is not {kinds}"
    if isinstance(value, dict):
        missing = set(schema.get("required", ())) - set(value)
        assert not missing, f"{where}: missing {sorted(missing)}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                check_schema(sub, value[key], f"{where}.{key}")
    elif isinstance(value, list):
        if "minItems" in schema:
            assert len(value) >= schema["minItems"], where
        if "maxItems" in schema:
            assert len(value) <= schema["maxItems"], where
        if "items" in schema:
            for i, item in enumerate(value):
                check_schema(schema["items"], item, f"{where}[{i}]")
    elif _is("number", value):
        if "minimum" in schema:
            assert value >= schema["minimum"], where
        if "maximum" in schema:
            assert value <= schema["maximum"], where


def test_the_checker_rejects_what_it_should() -> None:
    entity = frame_entity(load("vrms8"), 5)
    check_schema(SCENE_ENTITY_SCHEMA, entity)
    for broken in ({k: v for k, v in entity.items() if k != "lines"},
                   dict(entity, frame_locked="no"),
                   dict(entity, timestamp={"sec": -1, "nsec": 0}),
                   dict(entity, lines=[dict(entity["lines"][0], type=7)])):
        with pytest.raises(AssertionError):
            check_schema(SCENE_ENTITY_SCHEMA, broken)


def test_tension_colour_blue_to_red() -> None:
    assert tension_color(40.0, 40.0, 800.0) == {"r": 0.0, "g": 0.0, "b": 1.0, "a": 1.0}
    assert tension_color(800.0, 40.0, 800.0) == {"r": 1.0, "g": 0.0, "b": 0.0, "a": 1.0}
    mid = tension_color(420.0, 40.0, 800.0)
    assert mid["r"] == pytest.approx(0.5) and mid["b"] == pytest.approx(0.5)
    assert tension_color(0.0, 40.0, 800.0)["b"] == 1.0  # clipped: slack is blue
    assert tension_color(5000.0, 40.0, 800.0)["r"] == 1.0
    nan = tension_color(math.nan, 40.0, 800.0, alpha=0.3)
    assert nan["r"] == nan["g"] == nan["b"] == 0.5 and nan["a"] == 0.3


@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_tension_colour_is_monotone_and_in_range(a: float, b: float) -> None:
    lo, hi = 40.0, 800.0
    ca, cb = tension_color(a, lo, hi), tension_color(b, lo, hi)
    for c in (ca, cb):
        assert all(0.0 <= c[k] <= 1.0 for k in "rgba")
        assert c["r"] + c["b"] == pytest.approx(1.0)
    if a <= b:
        assert ca["r"] <= cb["r"]


def test_cabin_box_from_size_or_attachments() -> None:
    vrms8 = load("vrms8")
    size, centre = cabin_box(vrms8)
    np.testing.assert_allclose(size, vrms8.size)
    np.testing.assert_allclose(centre, [0.0, 0.0, 0.5 * vrms8.size[2]])
    hir8 = load("hir8")  # no size: the attachments' bounding box
    size, centre = cabin_box(hir8)
    lo, hi = hir8.attachments.min(axis=0), hir8.attachments.max(axis=0)
    np.testing.assert_allclose(size, np.maximum(hi - lo, 0.05))
    np.testing.assert_allclose(centre, 0.5 * (lo + hi))


@pytest.mark.parametrize("name", ["vrms8", "hir8", "planar4"])
def test_scene_geometry_matches_inverse_kinematics(name: str) -> None:
    robot = load(name)
    pose6 = robot.pose6(robot.home_pose).copy()
    pose6[:3] += [0.05, -0.03, 0.02 if robot.dof == 6 else 0.0]
    if robot.dof == 6:
        pose6[3:] += np.radians([4.0, -3.0, 2.0])
    else:
        pose6[5] += math.radians(3.0)
    tensions = np.linspace(robot.tension_min[0], robot.tension_max[0], robot.n_cables)
    msg = scene_update(robot, 1_500_000_000, pose6[:3], pose6[3:], tensions,
                       plant=(pose6[:3] + 0.001, pose6[3:], tensions[::-1]))
    check_schema(SCENE_UPDATE_SCHEMA, msg)
    check_schema(SCENE_UPDATE_SCHEMA, orjson.loads(dumps(msg)))  # as the file holds it
    entities = {e["id"]: e for e in msg["entities"]}
    assert set(entities) == {"frame", "cabin", "cables", "plant"}
    assert all(e["timestamp"] == {"sec": 1, "nsec": 500_000_000} for e in entities.values())
    assert all(e["frame_id"] == "base" for e in entities.values())

    line = entities["cables"]["lines"][0]
    assert line["type"] == LINE_LIST and len(line["points"]) == 2 * robot.n_cables
    pts = np.array([[p["x"], p["y"], p["z"]] for p in line["points"]])
    anchors, ends = pts[0::2], pts[1::2]
    np.testing.assert_allclose(anchors, robot.anchors)
    lengths = np.linalg.norm(anchors - ends, axis=1)
    pose = pose6 if robot.dof == 6 else pose6[[0, 1, 5]]
    np.testing.assert_allclose(lengths, inverse_kinematics(robot, pose).lengths, rtol=1e-12)
    colors = line["colors"]
    assert len(colors) == len(line["points"])
    assert colors[0]["b"] == pytest.approx(1.0) and colors[-1]["r"] == pytest.approx(1.0)
    plant_colors = entities["plant"]["lines"][0]["colors"]
    assert plant_colors[0]["r"] == pytest.approx(1.0)  # reversed tensions

    cube = entities["cabin"]["cubes"][0]
    size, centre = cabin_box(robot)
    expect = pose6[:3] + matrix_from_rpy(pose6[3:]) @ centre
    got = cube["pose"]["position"]
    np.testing.assert_allclose([got["x"], got["y"], got["z"]], expect, atol=1e-12)
    q = cube["pose"]["orientation"]
    np.testing.assert_allclose([q[k] for k in "xyzw"], quaternion_from_rpy(*pose6[3:]),
                               atol=1e-12)
    np.testing.assert_allclose([cube["size"][k] for k in "xyz"], size)
    check_schema(ARROW_PRIMITIVE_SCHEMA, entities["cabin"]["arrows"][0])
    plant_cube = entities["plant"]["cubes"][0]["pose"]["position"]
    assert plant_cube["x"] - got["x"] == pytest.approx(0.001, abs=1e-12)

    frame = entities["frame"]
    assert len(frame["spheres"]) == robot.n_cables
    pillars = [ln for ln in frame["lines"] if ln["type"] == LINE_LIST]
    n_high = int(np.sum(robot.anchors[:, 2] > 0.0))
    assert sum(len(ln["points"]) for ln in pillars) == 2 * n_high


def test_scene_without_tensions_or_plant() -> None:
    robot = load("vrms8")
    msg = scene_update(robot, 0, robot.home_position, robot.home_rpy, None)
    check_schema(SCENE_UPDATE_SCHEMA, msg)
    assert [e["id"] for e in msg["entities"]] == ["frame", "cabin", "cables"]
    colors = msg["entities"][2]["lines"][0]["colors"]
    assert all(c["r"] == c["g"] == c["b"] == 0.5 for c in colors)  # grey: unknown


@given(st.lists(st.one_of(st.floats(-1e4, 1e4), st.just(math.nan)), min_size=8, max_size=8))
def test_tension_colours_of_all_cables_match_one_by_one(tensions: list[float]) -> None:
    robot = load("vrms8")
    got = tension_colors(tensions, robot.tension_min, robot.tension_max, 0.7)
    assert got == [tension_color(t, float(lo), float(hi), 0.7) for t, lo, hi in
                   zip(tensions, robot.tension_min, robot.tension_max, strict=True)]


@given(st.tuples(*[st.floats(-3.0, 3.0)] * 3))
def test_rotation_rows_is_the_rotation_matrix(rpy: tuple[float, float, float]) -> None:
    np.testing.assert_allclose(np.array(rotation_rows(rpy)), matrix_from_rpy(rpy),
                               atol=1e-15)
