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
from hypothesis import HealthCheck, given, settings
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


# --------------------------------------------------------------------------- column blocks


def _record_all(path: Any, items: list[tuple[str, float, object]], block_items: int,
                **kwargs: Any) -> Any:
    from replays.recorder import McapRecorder

    rec = McapRecorder(path, {"robot": "test"}, queue_size=len(items) + 1,
                       flush_interval_s=0.0, block_items=block_items, **kwargs)
    rec._queue.extend(items)  # all at once, as record() would queue them
    rec.close(timeout=60.0)
    return rec


def _ticks(objects: list[dict[str, Any]], t0: float = 5.0
           ) -> list[tuple[str, float, object]]:
    """The loop's per-tick items (target, setpoint, rig state, timing) of each tick."""
    from bridge.loop import LoopTiming

    items: list[tuple[str, float, object]] = []
    for k, o in enumerate(objects):
        t = t0 + 1e-3 * k
        items += [("/washout/target", t, o["target"]), ("/cdpr/setpoint", t, o["setpoint"]),
                  ("/rig/state", t, o["state"]),
                  ("/loop/timing", t, o.get("timing") or LoopTiming(
                      t, 1e-4 * k, 0.0, k % 3 != 0, None if k % 5 == 0 else 1e-3 * k,
                      (1e-5, 2e-5, 3e-7 * k, 4e-6, 5e-7)))]
    return items


@st.composite
def ticks(draw: st.DrawFn, uniform: bool) -> dict[str, Any]:
    """One tick's objects: ``uniform``: float64 arrays as the loop hands over (any
    values, NaN and inf included); else any of the forms :func:`arrays` draws."""
    d = draw
    vec = (lambda n, optional=False: st.lists(FLOATS, min_size=n, max_size=n).map(
        np.array)) if uniform else arrays
    t = d(st.floats(0.0, 1e6)) if uniform else d(FLOATS)
    target = PlatformTarget(t=t, position=d(vec(3)), rpy=d(vec(3)), quaternion=d(vec(4)),
                            velocity=d(vec(3)), angular_velocity=d(vec(3)),
                            acceleration=d(vec(3)), angular_acceleration=d(vec(3)),
                            limited=d(st.sampled_from([(), ("box",), ("box", "tilt"),
                                                       ("tilt-rate", "jerk")])))
    setpoint = CableSetpoint(t=t, lengths=d(vec(8)), velocities=d(vec(8)),
                             tensions=d(vec(8)), motor_angles=d(vec(8)),
                             feasible=d(st.booleans()),
                             method=d(st.sampled_from(["qp", "closed-form", 'q"p\\'])))
    true = d(st.booleans()) if not uniform else True
    state = RigState(t=t, lengths=d(vec(8, True)), tensions=d(vec(8, True)),
                     position=d(vec(3, True)), rpy=d(vec(3, True)),
                     true_position=d(vec(3, True)) if true else None,
                     true_rpy=d(vec(3, True)) if true else None)
    return {"target": target, "setpoint": setpoint, "state": state}


def _messages(path: Any) -> list[tuple[int, int, int, int, bytes]]:
    from mcap.records import Message

    from replays.recorder import iter_records

    return [(r.channel_id, r.sequence, r.log_time, r.publish_time, bytes(r.data))
            for r in iter_records(path) if isinstance(r, Message)]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.data_too_large])
@given(data=st.data())
def test_column_blocks_write_the_per_message_files_bytes(tmp_path_factory: Any,
                                                         data: st.DataObject) -> None:
    """Blocks of the loop's objects (float64 arrays: the compiled splice, whatever the
    values) and of any other form (lists, float32, strided views, None, wrong sizes, NaN
    times: the per-message path for that topic and block) give the file the per-message
    path writes, byte for byte: every message, sequence, chunk and index."""
    uniform = data.draw(st.booleans())
    drawn = [data.draw(ticks(uniform)) for _ in range(data.draw(st.integers(1, 4)))]
    n = data.draw(st.integers(2, 60))  # a topic's first object: per message (channel)
    objects = [drawn[k % len(drawn)] for k in range(n)]
    items = _ticks(objects)
    folder = tmp_path_factory.mktemp("blocks")
    block = data.draw(st.sampled_from([4, 7, 64, 1024]))
    chunk = data.draw(st.sampled_from([1500, 1 << 20]))
    ref = _record_all(folder / "ref.mcap", items, 0, chunk_size=chunk)
    got = _record_all(folder / "got.mcap", items, block, chunk_size=chunk)
    assert got.as_dict()["blocks"] > 0
    for key in ("written", "transforms", "errors", "dropped"):
        assert got.as_dict()[key] == ref.as_dict()[key], key
    assert _messages(folder / "got.mcap") == _messages(folder / "ref.mcap")
    assert (folder / "got.mcap").read_bytes() == (folder / "ref.mcap").read_bytes()


def test_the_loops_objects_take_the_compiled_splice(tmp_path: Any) -> None:
    """The plant's and a real rig's states (no true pose), targets, setpoints and
    timings are written by the kernel (a layout each, no per-message fallback): the
    file equals the per-message one, and every message reads back as its object."""
    import orjson

    rng = np.random.default_rng(5)
    objects = []
    for k in range(300):
        pose = np.concatenate([rng.normal(size=3) * 0.1 + [0, 0, 1], rng.normal(size=3)])
        true = k < 150  # the plant, then a real rig
        objects.append({
            "target": PlatformTarget.from_pose(5.0 + 1e-3 * k, pose,
                                               velocity=rng.normal(size=3),
                                               limited=("box",) if k % 7 else ()),
            "setpoint": CableSetpoint(t=5.0 + 1e-3 * k, lengths=rng.uniform(1, 3, 8),
                                      velocities=rng.normal(size=8),
                                      tensions=rng.uniform(50, 900, 8),
                                      motor_angles=rng.normal(size=8),
                                      feasible=bool(k % 2), method="qp"),
            "state": RigState(t=5.0 + 1e-3 * k, lengths=rng.uniform(1, 3, 8),
                              tensions=rng.uniform(50, 900, 8), position=pose[:3].copy(),
                              rpy=pose[3:] + 1e-3,
                              true_position=pose[:3] + 1e-3 if true else None,
                              true_rpy=pose[3:].copy() if true else None)})
    items = _ticks(objects)
    ref = _record_all(tmp_path / "ref.mcap", items, 0)
    got = _record_all(tmp_path / "got.mcap", items, 64)
    splicer = got._splicer
    assert {topic for topic, _ in splicer._layouts} == {
        "/washout/target", "/cdpr/setpoint", "/rig/state", "/loop/timing"}
    assert got.as_dict()["blocks"] >= len(items) // 64 and got.errors == 0
    assert got.written == 4 * 300 and got.transforms == 2 * 300 == ref.transforms
    assert (tmp_path / "got.mcap").read_bytes() == (tmp_path / "ref.mcap").read_bytes()
    from replays.recorder import read_session

    states = [m for topic, _, m in read_session(tmp_path / "got.mcap") if topic == "/rig/state"]
    assert [m["true_position"] is None for m in states] == [k >= 150 for k in range(300)]
    for msg, o in zip(states, objects, strict=True):
        np.testing.assert_array_equal(msg["tensions"], o["state"].tensions)
    raw = orjson.loads(_messages(tmp_path / "got.mcap")[0][4])
    assert raw["t"] == 5.0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(FLOATS, FLOATS, FLOATS), min_size=1, max_size=40))
def test_the_kernels_plant_quaternion_is_the_schemas(rpys: list[tuple[float, ...]]) -> None:
    """The splice's plant quaternion (compiled, libm sin/cos) equals
    :func:`replays.schemas.quaternion_from_rpy` bit for bit, and it picks the pose
    :func:`replays.schemas.rig_pose` picks (the true one only when all six are finite)."""
    from replays.columns import kernel_libm_agrees, plant_pose_kernel
    from replays.schemas import quaternion_from_rpy

    assert kernel_libm_agrees()
    n = len(rpys)
    rpy = np.array(rpys, dtype=np.float64)
    reported = np.zeros((n, 3)) + 0.25
    flat = np.concatenate([np.ones((n, 3)), rpy, np.zeros((n, 3)), reported], axis=1)
    pose, ok = np.empty((n, 7)), np.empty(n, np.uint8)
    plant_pose_kernel(flat.ravel(), n, 0, 12, np.array([0, 3, 6, 9], np.int64), pose, ok)
    assert ok.all()
    for k in range(n):
        finite = bool(np.all(np.isfinite(rpy[k])))
        expect = quaternion_from_rpy(rpy[k] if finite else reported[k])
        assert pose[k, 3:].tolist() == expect, (rpy[k], pose[k], expect)
        assert pose[k, :3].tolist() == ([1.0] * 3 if finite else [0.0] * 3)


def test_a_viewer_gets_every_message_of_the_blocks(tmp_path: Any) -> None:
    """With a viewer attached, the recorder offers it each message the kernel wrote
    (topic, log time, data) in file order: the file's messages exactly."""
    from replays.recorder import McapRecorder

    class Sink:
        subscriptions = 1

        def __init__(self) -> None:
            self.got: list[tuple[str, int, bytes]] = []

        def offer(self, topic: str, log_ns: int, data: bytes) -> None:
            self.got.append((topic, log_ns, data))

    rng = np.random.default_rng(9)
    objects = [{"target": PlatformTarget.from_pose(1.0 + k * 1e-3, rng.normal(size=6) * 0.1),
                "setpoint": CableSetpoint(t=1.0, lengths=rng.uniform(1, 3, 8),
                                          velocities=np.zeros(8), tensions=np.ones(8),
                                          motor_angles=np.zeros(8), feasible=True,
                                          method="qp"),
                "state": RigState(t=1.0, lengths=None, tensions=None,
                                  position=rng.normal(size=3), rpy=rng.normal(size=3))}
               for k in range(100)]
    items = _ticks(objects)
    rec = McapRecorder(tmp_path / "v.mcap", {}, queue_size=len(items) + 1,
                       flush_interval_s=0.0, block_items=64)
    sink = Sink()
    rec.viewer = sink
    rec._queue.extend(items)
    rec.close()
    from replays.recorder import read_schemas

    topics = {cid: topic for cid, topic in enumerate(read_schemas(tmp_path / "v.mcap"))}
    assert rec.as_dict()["blocks"] > 0 and len(topics) == 6
    file_msgs = [(rec._topic_of[c], log, data) for c, _, log, _, data in
                 _messages(tmp_path / "v.mcap")]
    assert sink.got == file_msgs and len(file_msgs) == 6 * 100
