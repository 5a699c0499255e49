"""The rig drawn for Foxglove's 3D panel: a ``foxglove.SceneUpdate`` per call, pure functions.

What is drawn (all in the base frame F_b, ``frame_id = "base"``, so that a scene does not
depend on the transforms being present):

* ``frame``: the anchor points a_i (spheres) and the pillars under them (vertical lines
  from a_i down to the floor z = 0), plus the floor outline (the anchors' bounding
  rectangle at z = 0);
* ``cabin``: the cabin as a box (``robot.size``, L x W x H, whose floor centre is the
  platform reference point P, as the robot files say; robots without a size: the bounding
  box of the attachments b_i, at least 5 cm a side) at the commanded pose, with an arrow
  along the platform's x axis (the way the player faces);
* ``cables``: one line per cable from a_i to the attachment B_i = p + R b_i (DESIGN.md
  conventions, R = Rz(yaw) Ry(pitch) Rx(roll)) at the commanded pose, coloured by its
  tension: blue at tau_min,i, red at tau_max,i, linear in between (clipped; grey when the
  tension is not finite);
* ``plant`` (when the plant pose is given): the plant's cabin (translucent box) and its
  cables, coloured by the plant's tensions.

The message follows the ``foxglove.SceneUpdate`` JSON schema
(:data:`replays.schemas.SCENE_UPDATE_SCHEMA`): every required field is present, colours
are r, g, b, a in [0, 1], times are ``{"sec", "nsec"}``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy, quaternion_from_rpy

FloatArray = NDArray[np.float64]

FRAME_ID = "base"
MIN_BOX = 0.05
"""Smallest side (m) of the box drawn for a robot without ``size``."""
CABLE_THICKNESS = 0.02
"""Cable line thickness, m (world units, so it scales with the view)."""
ANCHOR_DIAMETER = 0.08
"""Anchor sphere diameter, m."""
GREY = {"r": 0.5, "g": 0.5, "b": 0.5, "a": 1.0}
FRAME_COLOR = {"r": 0.6, "g": 0.6, "b": 0.65, "a": 1.0}
CABIN_COLOR = {"r": 0.3, "g": 0.55, "b": 0.9, "a": 0.6}
PLANT_COLOR = {"r": 1.0, "g": 0.6, "b": 0.1, "a": 0.35}
ARROW_COLOR = {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0}
IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
ORIGIN = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": IDENTITY}
LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2


def stamp(t_ns: int) -> dict[str, int]:
    """A foxglove ``time`` from nanoseconds (negative -> 0)."""
    t_ns = max(int(t_ns), 0)
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _vec(v: Sequence[float]) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q: Sequence[float]) -> dict[str, float]:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def tension_color(tension: float, tension_min: float, tension_max: float,
                  alpha: float = 1.0) -> dict[str, float]:
    """Blue at ``tension_min``, red at ``tension_max`` (N), linear and clipped in between:
    s = clip((T - tau_min) / (tau_max - tau_min), 0, 1), (r, g, b) = (s, 0, 1 - s).
    Grey for a non-finite tension."""
    if not math.isfinite(tension):
        return dict(GREY, a=alpha)
    span = tension_max - tension_min
    s = 0.5 if span <= 0.0 else min(max((tension - tension_min) / span, 0.0), 1.0)
    return {"r": s, "g": 0.0, "b": 1.0 - s, "a": alpha}


def tension_colors(tensions: ArrayLike, tension_min: ArrayLike, tension_max: ArrayLike,
                   alpha: float = 1.0) -> list[dict[str, float]]:
    """:func:`tension_color` of each cable."""
    return [tension_color(t, lo, hi, alpha) for t, lo, hi in zip(
        _floats(tensions), _floats(tension_min), _floats(tension_max), strict=True)]


def _floats(value: Any) -> list[float]:
    if isinstance(value, np.ndarray):
        return value.ravel().tolist()  # type: ignore[no-any-return]
    return [float(v) for v in value]


def rotation_rows(rpy: Sequence[float]) -> tuple[tuple[float, float, float], ...]:
    """R = Rz(yaw) Ry(pitch) Rx(roll) as three row tuples (Python floats: a scene is a
    few dozen small products, cheaper than numpy calls)."""
    roll, pitch, yaw = rpy
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def _apply(p: Sequence[float], R: tuple[tuple[float, float, float], ...],
           b: Sequence[float]) -> dict[str, float]:
    """p + R b as a foxglove point."""
    (r0, r1, r2) = R
    return {"x": p[0] + r0[0] * b[0] + r0[1] * b[1] + r0[2] * b[2],
            "y": p[1] + r1[0] * b[0] + r1[1] * b[1] + r1[2] * b[2],
            "z": p[2] + r2[0] * b[0] + r2[1] * b[1] + r2[2] * b[2]}


def cabin_box(robot: Robot) -> tuple[FloatArray, FloatArray]:
    """The cabin's box: size (L, W, H, m) and its centre in the platform frame F_p (m).

    With ``robot.size`` the box stands on P (centre (0, 0, H / 2)); otherwise it is the
    attachments' bounding box, each side at least :data:`MIN_BOX`.
    """
    if robot.size is not None:
        size = np.asarray(robot.size, dtype=float)[:3].copy()
        size[size <= 0.0] = MIN_BOX
        return size, np.array([0.0, 0.0, 0.5 * size[2]])
    lo, hi = robot.attachments.min(axis=0), robot.attachments.max(axis=0)
    return np.maximum(hi - lo, MIN_BOX), 0.5 * (lo + hi)


def attachment_points(robot: Robot, position: ArrayLike, rpy: ArrayLike) -> FloatArray:
    """B_i = p + R b_i in F_b, shape (m, 3), m (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    R = matrix_from_rpy(np.asarray(rpy, dtype=float))
    return np.asarray(position, dtype=float) + robot.attachments @ R.T


def _entity(t_ns: int, entity_id: str, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "timestamp": stamp(t_ns), "frame_id": FRAME_ID, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": []}
    out.update(primitives)
    return out


def _line(kind: int, points: list[dict[str, float]], color: dict[str, float],
          colors: list[dict[str, float]] | None = None,
          thickness: float = CABLE_THICKNESS) -> dict[str, Any]:
    return {"type": kind, "pose": ORIGIN, "thickness": thickness, "scale_invariant": False,
            "points": points, "color": color, "colors": colors or [], "indices": []}


def frame_entity(robot: Robot, t_ns: int) -> dict[str, Any]:
    """Anchors (spheres), pillars (a_i down to z = 0) and the floor outline."""
    anchors = robot.anchors
    spheres = [{"pose": {"position": _vec(a), "orientation": IDENTITY},
                "size": _vec((ANCHOR_DIAMETER,) * 3), "color": FRAME_COLOR} for a in anchors]
    pillars: list[dict[str, float]] = []
    for a in anchors:
        if a[2] > 0.0:
            pillars += [_vec(a), _vec((a[0], a[1], 0.0))]
    (x0, y0), (x1, y1) = anchors[:, :2].min(axis=0), anchors[:, :2].max(axis=0)
    floor = [_vec((x0, y0, 0.0)), _vec((x1, y0, 0.0)), _vec((x1, y1, 0.0)),
             _vec((x0, y1, 0.0))]
    lines = [_line(LINE_LOOP, floor, FRAME_COLOR, thickness=0.03)]
    if pillars:
        lines.append(_line(LINE_LIST, pillars, FRAME_COLOR, thickness=0.05))
    return _entity(t_ns, "frame", spheres=spheres, lines=lines)


def _box_and_cables(robot: Robot, position: ArrayLike, rpy: ArrayLike,
                    tensions: ArrayLike | None, box_color: dict[str, float],
                    cable_alpha: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """The cabin box and the cables (LINE_LIST a_i -> B_i = p + R b_i, coloured by
    tension)."""
    p = _floats(position)
    angles = _floats(rpy)
    R = rotation_rows(angles)
    size, centre = cabin_box(robot)
    q = quaternion_from_rpy(*angles)
    cube = {"pose": {"position": _apply(p, R, centre.tolist()), "orientation": _quat(q)},
            "size": _vec(size), "color": box_color}
    m = robot.n_cables
    tau = [math.nan] * m
    if tensions is not None:
        given = _floats(tensions)[:m]
        tau[: len(given)] = given
    colors = tension_colors(tau, robot.tension_min, robot.tension_max, cable_alpha)
    points: list[dict[str, float]] = []
    doubled: list[dict[str, float]] = []
    for a, b, c in zip(robot.anchors.tolist(), robot.attachments.tolist(), colors,
                       strict=True):
        points += [{"x": a[0], "y": a[1], "z": a[2]}, _apply(p, R, b)]
        doubled += [c, c]
    return cube, _line(LINE_LIST, points, GREY, doubled)


def scene_update(robot: Robot, t_ns: int, position: ArrayLike, rpy: ArrayLike,
                 tensions: ArrayLike | None,
                 plant: tuple[ArrayLike, ArrayLike, ArrayLike | None] | None = None,
                 frame: Any = None) -> dict[str, Any]:
    """The ``foxglove.SceneUpdate`` of one instant.

    Parameters
    ----------
    robot : Robot
    t_ns : int
        Timestamp of every entity, ns.
    position, rpy : array_like, shape (3,)
        Commanded platform pose: P in F_b (m) and roll, pitch, yaw (rad).
    tensions : array_like, shape (m,), optional
        Commanded (feed-forward) tensions, N; None: grey cables.
    plant : (position, rpy, tensions), optional
        The plant's pose and tensions (RigState), drawn as the ``plant`` entity.
    frame : dict or orjson.Fragment, optional
        A prebuilt :func:`frame_entity` (static: the recorder builds it once); a dict has
        its timestamp replaced, anything else is used as it is (the recorder's
        pre-serialised frame).

    Returns
    -------
    dict
        ``{"deletions": [], "entities": [frame, cabin, cables(, plant)]}``.
    """
    if frame is None:
        frame = frame_entity(robot, t_ns)
    elif isinstance(frame, dict):
        frame = dict(frame, timestamp=stamp(t_ns))
    cube, cables = _box_and_cables(robot, position, rpy, tensions, CABIN_COLOR, 1.0)
    size, centre = cabin_box(robot)
    top = [float(centre[0]), float(centre[1]), float(centre[2] + 0.5 * size[2])]  # on the roof
    arrow = {"pose": {"position": _apply(_floats(position), rotation_rows(_floats(rpy)), top),
                      "orientation": cube["pose"]["orientation"]},
             "shaft_length": float(0.6 * size[0]), "shaft_diameter": 0.03,
             "head_length": 0.12, "head_diameter": 0.08, "color": ARROW_COLOR}
    entities = [frame, _entity(t_ns, "cabin", cubes=[cube], arrows=[arrow]),
                _entity(t_ns, "cables", lines=[cables])]
    if plant is not None:
        p_pos, p_rpy, p_tau = plant
        p_cube, p_cables = _box_and_cables(robot, p_pos, p_rpy, p_tau, PLANT_COLOR, 0.6)
        entities.append(_entity(t_ns, "plant", cubes=[p_cube], lines=[p_cables]))
    return {"deletions": [], "entities": entities}
