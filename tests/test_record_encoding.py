"""The writer's fast encodings equal the reference ones byte for byte, on any input.

The converters of :mod:`replays.schemas` skip the per-field conversion when a field
already is a float64 ndarray, and the ``/tf/*`` transforms are written into a template
from one orjson call: both must give exactly the bytes of the plain path (every field
through ``np.asarray(..., float64)``, the transform's dict through ``dumps``) whatever
the object holds: float32 or integer arrays, lists, strided views, NaN and inf, None.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.rigs.base import RigState
from cdpr.setpoint import CableSetpoint
from replays.schemas import (
    dumps,
    encode,
    frame_transform,
    frame_transform_json,
    plant_transform,
    plant_transform_json,
)
from washout.messages import PlatformTarget

FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.sampled_from([0.0, -0.0, 1e-7, 1e20, 5e-324, 0.1]))


def _ref(value: Any) -> Any:
    """The reference per-field conversion (what every field went through before)."""
    return None if value is None else np.asarray(value, dtype=np.float64)


@st.composite
def arrays(draw: st.DrawFn, n: int, optional: bool = False) -> Any:
    """A field of n numbers in one of the forms a rig or a test may hand over."""
    values = draw(st.lists(FLOATS, min_size=n, max_size=n))
    kind = draw(st.sampled_from(["f64", "f64", "strided", "f32", "int", "list", "tuple",
                                 "none", "short"]))
    if kind == "none" and optional:
        return None
    if kind == "strided":
        return np.repeat(np.array(values), 2)[::2]
    if kind == "f32":
        with np.errstate(over="ignore"):
            return np.array(values, dtype=np.float32)
    if kind == "int":
        return [int(v) if np.isfinite(v) and abs(v) < 1e15 else 0 for v in values]
    if kind == "list":
        return list(values)
    if kind == "tuple":
        return tuple(values)
    if kind == "short":
        return np.array(values[: max(n - 1, 1)])
    return np.array(values)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_converters_equal_the_per_field_reference(data: st.DataObject) -> None:
    d = data.draw
    t = d(FLOATS)
    target = PlatformTarget(t=t, position=d(arrays(3)), rpy=d(arrays(3)),
                            quaternion=d(arrays(4)), velocity=d(arrays(3)),
                            angular_velocity=d(arrays(3)), acceleration=d(arrays(3)),
                            angular_acceleration=d(arrays(3)),
                            limited=d(st.sampled_from([(), ("box",), ("box", "tilt")])))
    ref = {"t": t, **{k: _ref(getattr(target, k)) for k in (
        "position", "rpy", "quaternion", "velocity", "angular_velocity", "acceleration",
        "angular_acceleration")}, "limited": list(target.limited)}
    assert encode("/washout/target", target) == dumps(ref)

    setpoint = CableSetpoint(t=t, lengths=d(arrays(8)), velocities=d(arrays(8)),
                             tensions=d(arrays(8)), motor_angles=d(arrays(8)),
                             feasible=d(st.booleans()), method="qp")
    ref = {"t": t, **{k: _ref(getattr(setpoint, k)) for k in (
        "lengths", "velocities", "tensions", "motor_angles")},
        "feasible": setpoint.feasible, "method": "qp"}
    assert encode("/cdpr/setpoint", setpoint) == dumps(ref)

    state = RigState(t=t, lengths=d(arrays(8, True)), tensions=d(arrays(8, True)),
                     position=d(arrays(3, True)), rpy=d(arrays(3, True)),
                     true_position=d(arrays(3, True)), true_rpy=d(arrays(3, True)))
    ref = {"t": t, **{k: _ref(getattr(state, k)) for k in (
        "lengths", "tensions", "position", "rpy", "true_position", "true_rpy")}}
    assert encode("/rig/state", state) == dumps(ref)


@settings(max_examples=500, deadline=None)
@given(st.data())
def test_transforms_equal_the_dict_reference(data: st.DataObject) -> None:
    d = data.draw
    t_ns = d(st.integers(-10**9, 2**62))
    target = PlatformTarget(t=0.0, position=d(arrays(3)), rpy=np.zeros(3),
                            quaternion=d(arrays(4)), velocity=np.zeros(3),
                            angular_velocity=np.zeros(3), acceleration=np.zeros(3),
                            angular_acceleration=np.zeros(3), limited=())
    ref = frame_transform(t_ns, target)
    assert frame_transform_json(t_ns, target) == (None if ref is None else dumps(ref))

    state = RigState(t=0.0, lengths=None, tensions=None, position=d(arrays(3, True)),
                     rpy=d(arrays(3, True)), true_position=d(arrays(3, True)),
                     true_rpy=d(arrays(3, True)))
    ref = plant_transform(t_ns, state)
    assert plant_transform_json(t_ns, state) == (None if ref is None else dumps(ref))


def test_a_plant_pose_is_written_by_the_template() -> None:
    """The common case takes the template (a finite float64 true pose) and its numbers
    read back exactly."""
    import orjson

    state = RigState(t=0.0, lengths=None, tensions=None, position=np.zeros(3),
                     rpy=np.zeros(3), true_position=np.array([0.1, -0.2, 1.3]),
                     true_rpy=np.array([0.01, -0.02, 0.3]))
    data = plant_transform_json(12_345_678_901, state)
    assert data is not None
    msg = orjson.loads(data)
    assert msg["timestamp"] == {"sec": 12, "nsec": 345_678_901}
    assert [msg["translation"][k] for k in "xyz"] == [0.1, -0.2, 1.3]
    q = [msg["rotation"][k] for k in "xyzw"]
    assert abs(np.linalg.norm(q) - 1.0) < 1e-15 and q[3] >= 0.0
    assert data == dumps(plant_transform(12_345_678_901, state))
