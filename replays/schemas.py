"""JSON Schemas and JSON converters of the recorded channels (DESIGN.md "MCAP layout").

Every channel of a session file is JSON-encoded with a JSON Schema, so that Foxglove and
any mcap reader can open it. The field names are those of DESIGN.md "The objects";
arrays are lists of numbers; absent values (``None``) are JSON null.

Topics and the objects :func:`to_json` accepts on them:

==================  =========================================  =========================
topic               object                                     schema name
==================  =========================================  =========================
``/game/raw``       :class:`bridge.listeners.Packet`           ``cablesim.GamePacket``
``/vehicle/state``  :class:`washout.messages.VehicleState`     ``cablesim.VehicleState``
``/washout/target`` :class:`washout.messages.PlatformTarget`   ``cablesim.PlatformTarget``
``/cdpr/setpoint``  :class:`cdpr.setpoint.CableSetpoint`       ``cablesim.CableSetpoint``
``/rig/state``      :class:`bridge.rigs.base.RigState`         ``cablesim.RigState``
``/events``         :class:`bridge.supervisor.Event`           ``cablesim.Event``
``/loop/timing``    :class:`bridge.loop.LoopTiming`            ``cablesim.LoopTiming``
``/tf/platform``    (derived from each ``/washout/target``)    ``foxglove.FrameTransform``
``/tf/plant``       (derived from each ``/rig/state``)         ``foxglove.FrameTransform``
``/scene/rig``      (derived: :mod:`replays.scene`)            ``foxglove.SceneUpdate``
==================  =========================================  =========================

The converters read attributes only (duck typing), so this module imports none of the
producing packages. They build dicts that may hold numpy arrays and tuples; :func:`encode`
serialises them with orjson (``OPT_SERIALIZE_NUMPY``: an array is written straight from
its buffer, with the shortest repr that round-trips each float64 exactly, non-finite
numbers as null), 10-20x faster than ``json.dumps`` of ``tolist()`` copies, which matters
for the writer thread that shares the GIL with the 1 kHz loop. :func:`to_json` gives the
message as a reader gets it back (plain lists, floats, None).
"""

from __future__ import annotations

import base64
import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import orjson

TF_TOPIC = "/tf/platform"
"""The topic of the platform's ``foxglove.FrameTransform`` (one per ``/washout/target``)."""

TF_PLANT_TOPIC = "/tf/plant"
"""The topic of the plant's ``foxglove.FrameTransform`` (one per ``/rig/state``)."""
SCENE_TOPIC = "/scene/rig"
"""The topic of the ``foxglove.SceneUpdate`` drawing frame, cabin and cables."""

TF_PARENT = "base"
TF_CHILD = "platform"
TF_PLANT_CHILD = "plant"

# --------------------------------------------------------------------------- schemas


def _vector(n: int | None = None, *, nullable: bool = False, description: str = ""
            ) -> dict[str, Any]:
    """Schema of a list of numbers (``n`` items if given), or null when ``nullable``."""
    out: dict[str, Any] = {"type": ["array", "null"] if nullable else "array",
                           "items": {"type": ["number", "null"]}}
    if n is not None:
        out["minItems"] = n
        out["maxItems"] = n
    if description:
        out["description"] = description
    return out


def _number(description: str = "", *, nullable: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {"type": ["number", "null"] if nullable else "number"}
    if description:
        out["description"] = description
    return out


def _object(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object",
            "properties": properties, "required": list(properties)}


GAME_RAW_SCHEMA = _object("cablesim.GamePacket", "One raw game datagram, as received", {
    "data": {"type": "string", "contentEncoding": "base64",
             "description": "The payload, base64"},
    "size": {"type": "integer", "minimum": 0, "description": "Payload length, bytes"},
    "t_recv": _number("Monotonic receive time, s"),
    "source": {"type": "string", "description": "The sender (host:port or endpoint)"},
    "decoder": {"type": ["string", "null"],
                "description": "Name of the decoder that reads it, if known"},
})

VEHICLE_STATE_SCHEMA = _object("cablesim.VehicleState", "One decoded game sample "
                               "(vehicle frame, ISO 8855)", {
    "t_game": _number("Game clock, s, if any", nullable=True),
    "t_recv": _number("Monotonic receive time, s"),
    "source": {"type": "string", "description": "Decoder name"},
    "seq": {"type": ["integer", "null"], "description": "Packet counter, if any"},
    "specific_force": _vector(3, description="m/s^2, body frame (accel - gravity)"),
    "angular_velocity": _vector(3, description="rad/s, body frame"),
    "rpy": _vector(3, nullable=True, description="roll, pitch, yaw, rad, if given"),
    "velocity": _vector(3, nullable=True, description="m/s, body frame, if given"),
    "position": _vector(3, nullable=True, description="m, world, if given"),
    "extra": {"type": "object", "description": "The game's other fields (speed, rpm...)"},
})

PLATFORM_TARGET_SCHEMA = _object("cablesim.PlatformTarget", "Platform pose and "
                                 "derivatives in the base frame F_b", {
    "t": _number("s"),
    "position": _vector(3, description="m, of P in F_b"),
    "rpy": _vector(3, description="rad, R = Rz(yaw) Ry(pitch) Rx(roll)"),
    "quaternion": _vector(4, description="x, y, z, w"),
    "velocity": _vector(3, description="m/s"),
    "angular_velocity": _vector(3, description="rad/s, F_b"),
    "acceleration": _vector(3, description="m/s^2"),
    "angular_acceleration": _vector(3, description="rad/s^2, F_b"),
    "limited": {"type": "array", "items": {"type": "string"},
                "description": "The limits that acted this tick"},
})

CABLE_SETPOINT_SCHEMA = _object("cablesim.CableSetpoint", "What the rig is asked to do "
                                "this tick", {
    "t": _number("s"),
    "lengths": _vector(description="m, per cable, compensated"),
    "velocities": _vector(description="m/s"),
    "tensions": _vector(description="N, feed-forward"),
    "motor_angles": _vector(description="rad"),
    "feasible": {"type": "boolean"},
    "method": {"type": "string", "description": "Tension distribution method"},
})

RIG_STATE_SCHEMA = _object("cablesim.RigState", "What the rig reported", {
    "t": _number("s"),
    "lengths": _vector(nullable=True, description="m"),
    "tensions": _vector(nullable=True, description="N, measured or simulated"),
    "position": _vector(3, nullable=True, description="m, F_b (rig's estimate: FK)"),
    "rpy": _vector(3, nullable=True, description="rad"),
    "true_position": _vector(3, nullable=True, description="m, F_b, plant ground truth "
                             "(null for a real rig)"),
    "true_rpy": _vector(3, nullable=True, description="rad, plant ground truth"),
})

EVENT_SCHEMA = _object("cablesim.Event", "A supervisor mode transition", {
    "t": _number("s"),
    "previous": {"type": "string"},
    "mode": {"type": "string"},
    "reason": {"type": "string"},
})

LOOP_TIMING_SCHEMA = _object("cablesim.LoopTiming", "One tick's timing, s throughout", {
    "t": _number("s"),
    "compute_s": _number("The tick's own work, s"),
    "late_s": _number("How late the tick started, s"),
    "deadline_met": {"type": "boolean"},
    "input_age_s": _number("Age of the VehicleState in use, s (null: no input yet)",
                           nullable=True),
    "stages": _vector(description="s per stage: decode, washout, cdpr, rig, record"),
})

# foxglove schemas (https://github.com/foxglove/foxglove-sdk, schemas/jsonschema), built
# from their parts: same titles, fields and required lists as the published JSON Schemas
# (the newer optional ``message_id`` / ``lineage`` fields left out: we never write them).


def _fg_object(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object",
            "properties": properties, "required": list(properties)}


def _fg_numbers(title: str, description: str, names: str, unit: str) -> dict[str, Any]:
    return _fg_object(title, description, {
        k: {"type": "number", "description": f"{k} {unit}"} for k in names})


def _fg_time(description: str, *, duration: bool = False) -> dict[str, Any]:
    sec: dict[str, Any] = {"type": "integer"} if duration else {"type": "integer",
                                                                "minimum": 0}
    return {"type": "object", "title": "duration" if duration else "time",
            "properties": {"sec": sec,
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
            "description": description}


def _fg_vector3(description: str) -> dict[str, Any]:
    return _fg_numbers("foxglove.Vector3", description, "xyz", "coordinate length")


def _fg_quaternion(description: str) -> dict[str, Any]:
    return _fg_numbers("foxglove.Quaternion", description, "xyzw", "value")


def _fg_point3() -> dict[str, Any]:
    return _fg_numbers("foxglove.Point3", "A point representing a position in 3D space",
                       "xyz", "coordinate position")


def _fg_color(description: str) -> dict[str, Any]:
    return _fg_object("foxglove.Color", description, {
        "r": {"type": "number", "description": "Red value between 0 and 1"},
        "g": {"type": "number", "description": "Green value between 0 and 1"},
        "b": {"type": "number", "description": "Blue value between 0 and 1"},
        "a": {"type": "number", "description": "Alpha value between 0 and 1"}})


def _fg_pose(description: str) -> dict[str, Any]:
    return _fg_object("foxglove.Pose", description, {
        "position": _fg_vector3("Point denoting position in 3D space"),
        "orientation": _fg_quaternion("Quaternion denoting orientation in 3D space")})


def _fg_array(items: dict[str, Any], description: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


def _fg_enum(title: str, description: str, values: list[tuple[str, int, str]]
             ) -> dict[str, Any]:
    return {"title": title, "description": description,
            "oneOf": [{"title": n, "const": v, "description": d} for n, v, d in values]}


FRAME_TRANSFORM_SCHEMA: dict[str, Any] = {
    **_fg_object("foxglove.FrameTransform",
                 "A transform between two reference frames in 3D space", {
                     "timestamp": _fg_time("Timestamp of transform"),
                     "parent_frame_id": {"type": "string",
                                         "description": "Name of the parent frame"},
                     "child_frame_id": {"type": "string",
                                        "description": "Name of the child frame"},
                     "translation": _fg_vector3("Translation component of the transform"),
                     "rotation": _fg_quaternion("Rotation component of the transform")}),
    "$comment": "Generated by https://github.com/foxglove/foxglove-sdk",
}

_POINTS = _fg_array(_fg_point3(), "Points along the line")
_COLORS = _fg_array(_fg_color("A color in RGBA format"), "Per-point colors")
_INDICES = _fg_array({"type": "integer", "minimum": 0},
                     "Indices into the `points` and `colors` attribute arrays")

ARROW_PRIMITIVE_SCHEMA = _fg_object("foxglove.ArrowPrimitive",
                                    "A primitive representing an arrow", {
    "pose": _fg_pose("Position of the arrow's tail and orientation of the arrow. Identity "
                     "orientation means the arrow points in the +x direction."),
    "shaft_length": {"type": "number", "description": "Length of the arrow shaft"},
    "shaft_diameter": {"type": "number", "description": "Diameter of the arrow shaft"},
    "head_length": {"type": "number", "description": "Length of the arrow head"},
    "head_diameter": {"type": "number", "description": "Diameter of the arrow head"},
    "color": _fg_color("Color of the arrow")})

CUBE_PRIMITIVE_SCHEMA = _fg_object("foxglove.CubePrimitive",
                                   "A primitive representing a cube or rectangular prism", {
    "pose": _fg_pose("Position of the center of the cube and orientation of the cube"),
    "size": _fg_vector3("Size of the cube along each axis"),
    "color": _fg_color("Color of the cube")})

SPHERE_PRIMITIVE_SCHEMA = _fg_object("foxglove.SpherePrimitive",
                                     "A primitive representing a sphere or ellipsoid", {
    "pose": _fg_pose("Position of the center of the sphere and orientation of the sphere"),
    "size": _fg_vector3("Size (diameter) of the sphere along each axis"),
    "color": _fg_color("Color of the sphere")})

CYLINDER_PRIMITIVE_SCHEMA = _fg_object(
    "foxglove.CylinderPrimitive",
    "A primitive representing a cylinder, elliptic cylinder, or truncated cone", {
        "pose": _fg_pose("Position of the center of the cylinder and orientation of the "
                         "cylinder. The flat face(s) are perpendicular to the z-axis."),
        "size": _fg_vector3("Size of the cylinder's bounding box"),
        "bottom_scale": {"type": "number", "description": "0-1, ratio of the diameter of "
                         "the cylinder's bottom face (min z) to the bottom of the box"},
        "top_scale": {"type": "number", "description": "0-1, ratio of the diameter of the "
                      "cylinder's top face (max z) to the top of the bounding box"},
        "color": _fg_color("Color of the cylinder")})

LINE_PRIMITIVE_SCHEMA = _fg_object("foxglove.LinePrimitive",
                                   "A primitive representing a series of points connected "
                                   "by lines", {
    "type": _fg_enum("foxglove.LineType", "Drawing primitive to use for lines", [
        ("LINE_STRIP", 0, "Connected line segments: 0-1, 1-2, ..., (n-1)-n"),
        ("LINE_LOOP", 1, "Closed polygon: 0-1, 1-2, ..., (n-1)-n, n-0"),
        ("LINE_LIST", 2, "Individual line segments: 0-1, 2-3, 4-5, ...")]),
    "pose": _fg_pose("Origin of lines relative to reference frame"),
    "thickness": {"type": "number", "description": "Line thickness"},
    "scale_invariant": {"type": "boolean", "description": "Whether `thickness` is a fixed "
                        "size in screen pixels (true), or in world coordinates (false)"},
    "points": _POINTS,
    "color": _fg_color("Solid color to use for the whole line. Ignored if `colors` is "
                       "non-empty."),
    "colors": _COLORS,
    "indices": _INDICES})

TRIANGLE_LIST_PRIMITIVE_SCHEMA = _fg_object(
    "foxglove.TriangleListPrimitive",
    "A primitive representing a set of triangles or a surface tiled by triangles", {
        "pose": _fg_pose("Origin of triangles relative to reference frame"),
        "points": _fg_array(_fg_point3(), "Vertices to use for triangles, interpreted as a "
                            "list of triples (0-1-2, 3-4-5, ...)"),
        "color": _fg_color("Solid color to use for the whole shape. Ignored if `colors` is "
                           "non-empty."),
        "colors": _fg_array(_fg_color("A color in RGBA format"), "Per-vertex colors"),
        "indices": _INDICES})

TEXT_PRIMITIVE_SCHEMA = _fg_object("foxglove.TextPrimitive",
                                   "A primitive representing a text label", {
    "pose": _fg_pose("Position of the center of the text box and orientation of the text"),
    "billboard": {"type": "boolean", "description": "Whether the text should respect "
                  "`pose.orientation` (false) or always face the camera (true)"},
    "font_size": {"type": "number", "description": "Font size (height of one line of text)"},
    "scale_invariant": {"type": "boolean", "description": "Whether `font_size` is a fixed "
                        "size in screen pixels (true), or in world coordinates (false)"},
    "color": _fg_color("Color of the text"),
    "text": {"type": "string", "description": "Text"}})

MODEL_PRIMITIVE_SCHEMA = _fg_object("foxglove.ModelPrimitive",
                                    "A primitive representing a 3D model file loaded from "
                                    "an external URL or embedded data", {
    "pose": _fg_pose("Origin of model relative to reference frame"),
    "scale": _fg_vector3("Scale factor to apply to the model along each axis"),
    "color": _fg_color("Solid color to use for the whole model if `override_color` is true."),
    "override_color": {"type": "boolean", "description": "Whether to use the color "
                       "specified in `color` instead of any materials embedded in the model"},
    "url": {"type": "string", "description": "URL pointing to model file"},
    "media_type": {"type": "string", "description": "Media type of embedded model"},
    "data": {"type": "string", "contentEncoding": "base64", "description": "Embedded model"}})

SCENE_ENTITY_SCHEMA = _fg_object(
    "foxglove.SceneEntity",
    "A visual element in a 3D scene. An entity may be composed of multiple primitives "
    "which all share the same frame of reference.", {
        "timestamp": _fg_time("Timestamp of the entity"),
        "frame_id": {"type": "string", "description": "Frame of reference"},
        "id": {"type": "string", "description": "Identifier for the entity. A entity will "
               "replace any prior entity on the same topic with the same `id`."},
        "lifetime": _fg_time("Length of time (relative to `timestamp`) after which the "
                             "entity should be automatically removed. Zero value indicates "
                             "the entity should remain visible until it is replaced or "
                             "deleted.", duration=True),
        "frame_locked": {"type": "boolean", "description": "Whether the entity should keep "
                         "its location in the fixed frame (false) or follow the frame "
                         "specified in `frame_id` as it moves (true)"},
        "metadata": _fg_array(_fg_object("foxglove.KeyValuePair",
                                         "A key with its associated value", {
                                             "key": {"type": "string", "description": "Key"},
                                             "value": {"type": "string",
                                                       "description": "Value"}}),
                              "Additional user-provided metadata associated with the "
                              "entity. Keys must be unique."),
        "arrows": _fg_array(ARROW_PRIMITIVE_SCHEMA, "Arrow primitives"),
        "cubes": _fg_array(CUBE_PRIMITIVE_SCHEMA, "Cube primitives"),
        "spheres": _fg_array(SPHERE_PRIMITIVE_SCHEMA, "Sphere primitives"),
        "cylinders": _fg_array(CYLINDER_PRIMITIVE_SCHEMA, "Cylinder primitives"),
        "lines": _fg_array(LINE_PRIMITIVE_SCHEMA, "Line primitives"),
        "triangles": _fg_array(TRIANGLE_LIST_PRIMITIVE_SCHEMA, "Triangle list primitives"),
        "texts": _fg_array(TEXT_PRIMITIVE_SCHEMA, "Text primitives"),
        "models": _fg_array(MODEL_PRIMITIVE_SCHEMA, "Model primitives")})

SCENE_ENTITY_DELETION_SCHEMA = _fg_object(
    "foxglove.SceneEntityDeletion", "Command to remove previously published entities", {
        "timestamp": _fg_time("Timestamp of the deletion. Only matching entities earlier "
                              "than this timestamp will be deleted."),
        "type": _fg_enum("foxglove.SceneEntityDeletionType",
                         "Type of deletion action to perform", [
                             ("MATCHING_ID", 0, "Delete the existing entity on the same "
                              "topic that has the provided `id`"),
                             ("ALL", 1, "Delete all existing entities on the same topic")]),
        "id": {"type": "string",
               "description": "Identifier which must match if `type` is `MATCHING_ID`."}})

SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    **_fg_object("foxglove.SceneUpdate", "An update to the entities displayed in a 3D scene",
                 {"deletions": _fg_array(SCENE_ENTITY_DELETION_SCHEMA,
                                         "Scene entities to delete"),
                  "entities": _fg_array(SCENE_ENTITY_SCHEMA,
                                        "Scene entities to add or replace")}),
    "$comment": "Generated by https://github.com/foxglove/foxglove-sdk",
}

GENERIC_SCHEMA: dict[str, Any] = {"title": "cablesim.Generic", "type": "object",
                                  "description": "An object of a topic without a schema"}

SCHEMAS: dict[str, dict[str, Any]] = {
    "/game/raw": GAME_RAW_SCHEMA,
    "/vehicle/state": VEHICLE_STATE_SCHEMA,
    "/washout/target": PLATFORM_TARGET_SCHEMA,
    "/cdpr/setpoint": CABLE_SETPOINT_SCHEMA,
    "/rig/state": RIG_STATE_SCHEMA,
    "/events": EVENT_SCHEMA,
    "/loop/timing": LOOP_TIMING_SCHEMA,
    TF_TOPIC: FRAME_TRANSFORM_SCHEMA,
    TF_PLANT_TOPIC: FRAME_TRANSFORM_SCHEMA,
    SCENE_TOPIC: SCENE_UPDATE_SCHEMA,
}
"""JSON Schema per topic; the schema name is its ``title``."""


def schema_for(topic: str) -> tuple[str, dict[str, Any]]:
    """The schema name and JSON Schema of a topic (a generic object schema if unknown).

    Parameters
    ----------
    topic : str

    Returns
    -------
    name : str
    schema : dict
    """
    schema = SCHEMAS.get(topic, GENERIC_SCHEMA)
    return str(schema["title"]), schema


# --------------------------------------------------------------------------- converters


def _arr(value: Any) -> Any:
    """An array-like for orjson: float64 numpy arrays as they are (C-contiguous ones are
    written from their buffer), anything else as a float64 array."""
    if isinstance(value, np.ndarray) and value.dtype == np.float64:
        return value
    return np.asarray(value, dtype=np.float64)


def _opt_arr(value: Any) -> Any:
    return None if value is None else _arr(value)


_NDARRAY = np.ndarray
_FLOAT64 = np.dtype(np.float64)


def _f64s(values: tuple[Any, ...], optional: bool = False) -> tuple[Any, ...]:
    """``values`` as :func:`_arr` (``optional``: :func:`_opt_arr`) makes them, in one call:
    the tuple itself when every value already is a float64 ndarray (or None if
    ``optional``): the loop's objects, one type test per field instead of a call."""
    for v in values:
        if (type(v) is not _NDARRAY or v.dtype is not _FLOAT64) and not (
                optional and v is None):
            return tuple(_opt_arr(x) if optional else _arr(x) for x in values)
    return values


def _opt_float(value: Any) -> float | None:
    return None if value is None else float(value)


def jsonable(value: Any) -> Any:
    """A JSON-ready copy of a value: numpy -> Python, tuples -> lists, dataclasses -> dicts.

    Parameters
    ----------
    value : object

    Returns
    -------
    object
        Built of dict, list, str, int, float, bool and None.
    """
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in value]
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(value)).decode("ascii")
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if hasattr(value, "value") and hasattr(value, "name"):  # Enum
        return jsonable(value.value)
    return str(value)


def sanitize(value: Any) -> Any:
    """Replace non-finite floats (not valid JSON) by None, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: sanitize(v) for k, v in value.items()}
    if isinstance(value, list):
        return [sanitize(v) for v in value]
    return value


def _game_raw(obj: Any, decoder: str | None) -> dict[str, Any]:
    data = bytes(obj.data)
    return {"data": base64.b64encode(data).decode("ascii"), "size": len(data),
            "t_recv": float(obj.t_recv), "source": str(obj.source),
            "decoder": getattr(obj, "decoder", None) or decoder}


def _vehicle_state(obj: Any, decoder: str | None) -> dict[str, Any]:
    return {"t_game": _opt_float(obj.t_game), "t_recv": float(obj.t_recv),
            "source": str(obj.source), "seq": None if obj.seq is None else int(obj.seq),
            "specific_force": _arr(obj.specific_force),
            "angular_velocity": _arr(obj.angular_velocity),
            "rpy": _opt_arr(obj.rpy), "velocity": _opt_arr(obj.velocity),
            "position": _opt_arr(obj.position), "extra": obj.extra or {}}


def _platform_target(obj: Any, decoder: str | None) -> dict[str, Any]:
    p, r, q, v, w, a, b = _f64s((obj.position, obj.rpy, obj.quaternion, obj.velocity,
                                 obj.angular_velocity, obj.acceleration,
                                 obj.angular_acceleration))
    limited = obj.limited
    return {"t": float(obj.t), "position": p, "rpy": r, "quaternion": q, "velocity": v,
            "angular_velocity": w, "acceleration": a, "angular_acceleration": b,
            "limited": [str(x) for x in limited] if limited else []}


def _cable_setpoint(obj: Any, decoder: str | None) -> dict[str, Any]:
    n, v, f, m = _f64s((obj.lengths, obj.velocities, obj.tensions, obj.motor_angles))
    return {"t": float(obj.t), "lengths": n, "velocities": v, "tensions": f,
            "motor_angles": m, "feasible": bool(obj.feasible), "method": str(obj.method)}


def _rig_state(obj: Any, decoder: str | None) -> dict[str, Any]:
    n, f, p, r, tp, tr = _f64s((obj.lengths, obj.tensions, obj.position, obj.rpy,
                                getattr(obj, "true_position", None),
                                getattr(obj, "true_rpy", None)), optional=True)
    return {"t": float(obj.t), "lengths": n, "tensions": f, "position": p, "rpy": r,
            "true_position": tp, "true_rpy": tr}


def _event(obj: Any, decoder: str | None) -> dict[str, Any]:
    return {"t": float(obj.t), "previous": str(obj.previous), "mode": str(obj.mode),
            "reason": str(obj.reason)}


def _loop_timing(obj: Any, decoder: str | None) -> dict[str, Any]:
    return {"t": float(obj.t), "compute_s": float(obj.compute_s), "late_s": float(obj.late_s),
            "deadline_met": bool(obj.deadline_met),
            "input_age_s": _opt_float(obj.input_age_s), "stages": obj.stages}


def _generic(obj: Any, decoder: str | None) -> dict[str, Any]:
    out = jsonable(obj)
    return out if isinstance(out, dict) else {"value": out}


CONVERTERS: dict[str, Callable[[Any, str | None], dict[str, Any]]] = {
    "/game/raw": _game_raw,
    "/vehicle/state": _vehicle_state,
    "/washout/target": _platform_target,
    "/cdpr/setpoint": _cable_setpoint,
    "/rig/state": _rig_state,
    "/events": _event,
    "/loop/timing": _loop_timing,
}

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def _default(value: Any) -> Any:
    """What orjson cannot write itself (non-contiguous or non-native arrays, sets,
    bytes, odd objects): the :func:`jsonable` copy."""
    return jsonable(value)


def dumps(message: Any) -> bytes:
    """A message (dict, possibly holding numpy arrays) as compact JSON bytes.

    Non-finite floats become null (orjson's rule, also inside numpy arrays), so the
    output is always valid JSON (RFC 8259 has no NaN).
    """
    return orjson.dumps(message, default=_default, option=_OPTIONS)


def encode(topic: str, obj: object, decoder: str | None = None) -> bytes:
    """The JSON bytes of an object recorded on a topic (what the writer thread stores).

    Parameters
    ----------
    topic : str
        One of :data:`SCHEMAS`; other topics get a generic conversion (dataclass fields).
    obj : object
        The object of that topic (see the module docstring).
    decoder : str, optional
        ``/game/raw`` only: the decoder name, used when the packet has no ``decoder``
        attribute.

    Returns
    -------
    bytes
    """
    return dumps(CONVERTERS.get(topic, _generic)(obj, decoder))


def to_json(topic: str, obj: object, decoder: str | None = None) -> dict[str, Any]:
    """The JSON message (a dict) of an object recorded on a topic, exactly as a reader of
    the file gets it back: lists of floats, None for absent or non-finite values.

    Parameters
    ----------
    topic, obj, decoder
        As for :func:`encode`.

    Returns
    -------
    dict
    """
    out = orjson.loads(encode(topic, obj, decoder))
    assert isinstance(out, dict)
    return out


def _floats(value: Any) -> list[float]:
    """A flat list of Python floats from an array-like."""
    if isinstance(value, np.ndarray):
        return value.ravel().tolist()  # type: ignore[no-any-return]
    return [float(v) for v in value]


_TF_TEMPLATES: dict[tuple[str, str], bytes] = {}


def _tf_template(parent: str, child: str) -> bytes:
    """The JSON of a FrameTransform with ``%d``/``%b`` holes: sec, nsec, x, y, z, qx, qy,
    qz, qw (the key order of :func:`transform`'s dict)."""
    template = _TF_TEMPLATES.get((parent, child))
    if template is None:
        template = (b'{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":'
                    + orjson.dumps(parent).replace(b"%", b"%%") + b',"child_frame_id":'
                    + orjson.dumps(child).replace(b"%", b"%%")
                    + b',"translation":{"x":%b,"y":%b,"z":%b},'
                    b'"rotation":{"x":%b,"y":%b,"z":%b,"w":%b}}')
        _TF_TEMPLATES[(parent, child)] = template
    return template


def transform_json(t_ns: int, position: Any, quaternion: Any, child: str,
                   parent: str = TF_PARENT) -> bytes | None:
    """:func:`transform` as JSON bytes (``dumps`` of it, byte for byte), or None.

    A float64 position (3,) and quaternion (4,) are written by one orjson call into a
    template (the numbers as orjson writes them in the dict: the same shortest
    round-trip text); a non-finite number shows as ``null`` there and, as any other
    input, takes :func:`transform`.
    """
    if (type(position) is _NDARRAY and type(quaternion) is _NDARRAY
            and position.shape == (3,) and quaternion.shape == (4,)
            and position.dtype is _FLOAT64 and quaternion.dtype is _FLOAT64):
        data = _pair_transform(t_ns, position, quaternion, child, parent)
        if data is not None:
            return data
    msg = transform(t_ns, position, quaternion, child, parent)
    return None if msg is None else dumps(msg)


def _pair_transform(t_ns: int, position: Any, quaternion: Any, child: str, parent: str
                    ) -> bytes | None:
    """The template filled from one orjson call of (position (3,), quaternion (4,)), each
    a float64 ndarray or a list of floats; None when a number is not finite (``null``)
    or an array is a strided view."""
    try:
        pair = orjson.dumps((position, quaternion), option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:
        return None
    if b"n" in pair:
        return None
    t_ns = max(int(t_ns), 0)  # [[x,y,z],[qx,qy,qz,qw]] -> 7 numbers
    return _tf_template(parent, child) % (t_ns // 1_000_000_000, t_ns % 1_000_000_000,
                                          *pair[2:-2].replace(b"],[", b",").split(b","))


def transform(t_ns: int, position: Any, quaternion: Any, child: str,
              parent: str = TF_PARENT) -> dict[str, Any] | None:
    """A ``foxglove.FrameTransform`` parent -> child, or None when the pose is not finite
    (the schema has no null numbers).

    Parameters
    ----------
    t_ns : int
        Timestamp, ns.
    position : array_like, shape (3,)
        Translation, m (of the child's origin in the parent frame).
    quaternion : array_like, shape (4,)
        Rotation x, y, z, w.
    child, parent : str
        Frame names.
    """
    p = _floats(position)
    q = _floats(quaternion)
    if len(p) != 3 or len(q) != 4 or not all(map(math.isfinite, p + q)):
        return None
    t_ns = max(int(t_ns), 0)
    return {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
            "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": p[0], "y": p[1], "z": p[2]},
            "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}


def frame_transform(t_ns: int, target: Any) -> dict[str, Any] | None:
    """The ``foxglove.FrameTransform`` (base -> platform) of a platform target.

    Parameters
    ----------
    t_ns : int
        Timestamp, ns (the tick's monotonic time).
    target : PlatformTarget-like
        Has ``position`` (3) and ``quaternion`` (x, y, z, w).

    Returns
    -------
    dict, or None if the pose is not finite
    """
    return transform(t_ns, target.position, target.quaternion, TF_CHILD)


def rig_pose(state: Any) -> tuple[list[float], list[float]] | None:
    """The pose to draw for a RigState: the plant's ground truth (``true_position``,
    ``true_rpy``) when it has one, else what the rig reports (``position``, ``rpy``);
    None when neither is a finite 3 + 3 pose. Planar poses (x, y and a yaw) get z = 0
    and zero roll and pitch.

    Returns
    -------
    (position, rpy) : lists of 3 floats (m, rad), or None
    """
    for pos_name, rpy_name in (("true_position", "true_rpy"), ("position", "rpy")):
        position, rpy = getattr(state, pos_name, None), getattr(state, rpy_name, None)
        if position is None or rpy is None:
            continue
        p, r = _floats(position), _floats(rpy)
        if len(p) == 2:
            p.append(0.0)
        if len(r) == 1:
            r = [0.0, 0.0, r[0]]
        if len(p) == 3 and len(r) == 3 and all(map(math.isfinite, p + r)):
            return p, r
    return None


def quaternion_from_rpy(rpy: Any) -> list[float]:
    """Unit quaternion (x, y, z, w), w >= 0, of R = Rz(yaw) Ry(pitch) Rx(roll) (rad):
    q = q_z(yaw) q_y(pitch) q_x(roll) in half-angle products (as
    :func:`cdpr.rotation.quaternion_from_rpy`, without importing cdpr)."""
    roll, pitch, yaw = rpy.tolist() if type(rpy) is _NDARRAY else map(float, rpy)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy]
    return q if q[3] >= 0.0 else [-v for v in q]


def plant_transform(t_ns: int, state: Any) -> dict[str, Any] | None:
    """The ``foxglove.FrameTransform`` (base -> plant) of a RigState (:func:`rig_pose`),
    or None when it has no finite pose."""
    pose = rig_pose(state)
    if pose is None:
        return None
    return transform(t_ns, pose[0], quaternion_from_rpy(pose[1]), TF_PLANT_CHILD)


def frame_transform_json(t_ns: int, target: Any) -> bytes | None:
    """:func:`frame_transform` as JSON bytes (:func:`transform_json`), or None."""
    p, q = target.position, target.quaternion
    if (type(p) is _NDARRAY and type(q) is _NDARRAY and p.shape == (3,) and q.shape == (4,)
            and p.dtype is _FLOAT64 and q.dtype is _FLOAT64):
        data = _pair_transform(t_ns, p, q, TF_CHILD, TF_PARENT)
        if data is not None:
            return data
    return transform_json(t_ns, p, q, TF_CHILD)


def plant_transform_json(t_ns: int, state: Any) -> bytes | None:
    """:func:`plant_transform` as JSON bytes, or None: a finite float64 true pose (the
    plant's) straight into :func:`transform_json`, anything else through
    :func:`rig_pose` (a non-finite true pose falls back to the reported one there)."""
    p, r = getattr(state, "true_position", None), getattr(state, "true_rpy", None)
    if (type(p) is _NDARRAY and type(r) is _NDARRAY and p.shape == (3,) and r.shape == (3,)
            and p.dtype is _FLOAT64 and r.dtype is _FLOAT64):
        try:
            q = quaternion_from_rpy(r)
        except ValueError:  # an infinite angle
            q = None
        data = None if q is None else _pair_transform(t_ns, p, q, TF_PLANT_CHILD,
                                                      TF_PARENT)
        if data is not None:
            return data
    msg = plant_transform(t_ns, state)
    return None if msg is None else dumps(msg)
