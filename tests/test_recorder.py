"""The MCAP session recorder: round trip per topic, non-blocking drops, crash safety."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from bridge.listeners import Packet
from bridge.loop import LoopTiming
from bridge.rigs.base import RigState
from bridge.supervisor import Event
from cdpr.setpoint import CableSetpoint
from replays.recorder import (
    McapRecorder,
    RecordingError,
    read_metadata,
    read_schemas,
    read_session,
)
from replays.scene import tension_color
from replays.schemas import (
    SCENE_TOPIC,
    SCENE_UPDATE_SCHEMA,
    SCHEMAS,
    TF_PLANT_TOPIC,
    TF_TOPIC,
    schema_for,
    to_json,
)
from tests.conftest import zeroed_copy
from tests.test_scene import check_schema
from washout.messages import PlatformTarget, VehicleState

REPO = Path(__file__).resolve().parents[1]
META = {"robot": "vrms8", "washout": "default", "version": "0.1", "command": "cablesim live"}


def _objects() -> list[tuple[str, float, object]]:
    rng = np.random.default_rng(1)
    state = VehicleState(t_recv=10.0, specific_force=rng.normal(size=3),
                         angular_velocity=rng.normal(size=3), source="forza", t_game=123.25,
                         seq=7, rpy=None, velocity=rng.normal(size=3), position=None,
                         extra={"rpm": np.float64(5000.5), "gear": 3, "flags": (1, 2)})
    target = PlatformTarget.from_pose(10.001, np.array([0.1, -0.2, 1.3, 0.05, -0.1, 0.2]),
                                      velocity=rng.normal(size=3), limited=("box", "park"))
    setpoint = CableSetpoint(t=10.001, lengths=rng.uniform(1, 3, 8),
                             velocities=rng.normal(size=8), tensions=rng.uniform(100, 900, 8),
                             motor_angles=rng.normal(size=8), feasible=True, method="qp")
    rig = RigState(t=10.001, lengths=rng.uniform(1, 3, 8), tensions=rng.uniform(100, 900, 8),
                   position=rng.normal(size=3), rpy=rng.normal(size=3))
    event = Event(t=10.0, previous="idle", mode="soft_start", reason="signal")
    timing = LoopTiming(t=10.001, compute_s=1.2e-4, late_s=3e-6, deadline_met=True,
                        input_age_s=0.004, stages=(1e-5, 2e-5, 3e-5, 4e-6, 5e-7))
    packet = Packet(data=bytes(range(256)) + b"\x00\xff", t_recv=9.999, source="127.0.0.1:5300")
    return [("/game/raw", 10.0, packet), ("/vehicle/state", 10.0, state),
            ("/washout/target", 10.001, target), ("/cdpr/setpoint", 10.001, setpoint),
            ("/rig/state", 10.001, rig), ("/events", 10.0, event),
            ("/loop/timing", 10.001, timing)]


def _assert_same(expected: Any, got: Any) -> None:
    if isinstance(expected, dict):
        assert isinstance(got, dict) and set(got) == set(expected)
        for k in expected:
            _assert_same(expected[k], got[k])
    elif isinstance(expected, list):
        assert isinstance(got, list) and len(got) == len(expected)
        for a, b in zip(expected, got, strict=True):
            _assert_same(a, b)
    elif isinstance(expected, float):
        assert got == pytest.approx(expected, rel=1e-15, abs=0.0)
    else:
        assert got == expected


def _check_required(topic: str, msg: dict[str, Any], schema: dict[str, Any]) -> None:
    assert set(schema["required"]) <= set(msg), topic
    for key, sub in schema["properties"].items():
        if isinstance(msg.get(key), dict) and "required" in sub:
            assert set(sub["required"]) <= set(msg[key]), (topic, key)


def test_round_trip_every_topic(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    objects = _objects()
    with McapRecorder(path, META, decoder="forza") as rec:
        for topic, t, obj in objects:
            rec.record(topic, t, obj)
    assert rec.closed and rec.written == len(objects) and rec.dropped == 0
    assert rec.as_dict()["written"] == len(objects)

    got = list(read_session(path))
    by_topic = {topic: (t, msg) for topic, t, msg in got}
    assert set(by_topic) == {t for t, _, _ in objects} | {TF_TOPIC, TF_PLANT_TOPIC}
    schemas = read_schemas(path)
    for topic, t, obj in objects:
        log_t, msg = by_topic[topic]
        assert log_t == pytest.approx(t, abs=1e-9)
        _assert_same(to_json(topic, obj, "forza"), msg)
        name, schema = schemas[topic]
        assert (name, schema) == schema_for(topic)
        _check_required(topic, msg, schema)
        check_schema(schema, msg, topic)

    state, target = objects[1][2], objects[2][2]
    vs = by_topic["/vehicle/state"][1]
    assert vs["rpy"] is None and vs["position"] is None and vs["t_game"] == 123.25
    assert vs["extra"] == {"rpm": 5000.5, "gear": 3, "flags": [1, 2]}
    np.testing.assert_array_equal(vs["specific_force"], state.specific_force)  # type: ignore[attr-defined]
    raw = by_topic["/game/raw"][1]
    assert base64.b64decode(raw["data"]) == objects[0][2].data  # type: ignore[attr-defined]
    assert raw["decoder"] == "forza" and raw["source"] == "127.0.0.1:5300"
    tg = by_topic["/washout/target"][1]
    np.testing.assert_array_equal(tg["quaternion"], target.quaternion)  # type: ignore[attr-defined]
    assert tg["limited"] == ["box", "park"]

    # FrameTransform: the official schema name, readable, base -> platform
    tf_name, tf_schema = schemas[TF_TOPIC]
    assert tf_name == "foxglove.FrameTransform" and tf_schema == SCHEMAS[TF_TOPIC]
    tf = by_topic[TF_TOPIC][1]
    _check_required(TF_TOPIC, tf, tf_schema)
    assert tf["parent_frame_id"] == "base" and tf["child_frame_id"] == "platform"
    assert tf["timestamp"] == {"sec": 10, "nsec": 1_000_000}
    assert [tf["translation"][k] for k in "xyz"] == target.position.tolist()  # type: ignore[attr-defined]
    assert [tf["rotation"][k] for k in "xyzw"] == target.quaternion.tolist()  # type: ignore[attr-defined]

    # the seeking reader (summary, footer) agrees; publish time is the game's time
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(objects) + 2
        assert summary.statistics.chunk_count >= 1
        publish = {ch.topic: m.publish_time for _, ch, m in reader.iter_messages()}
    assert publish["/vehicle/state"] == 123_250_000_000
    assert publish["/loop/timing"] == 10_001_000_000

    meta = read_metadata(path)
    assert meta["cablesim"] == META
    assert meta["cablesim.stats"]["written"] == str(len(objects))


def test_non_finite_numbers_become_null(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    timing = LoopTiming(t=1.0, compute_s=1e-4, late_s=0.0, deadline_met=False,
                        input_age_s=float("inf"), stages=(float("nan"), 0, 0, 0, 0))
    with McapRecorder(path, META) as rec:
        rec.record("/loop/timing", 1.0, timing)
        rec.record("/events", 1.0, object())  # not an Event: counted, not fatal
    (_, _, msg), = read_session(path)
    assert msg["input_age_s"] is None and msg["stages"][0] is None
    assert rec.errors == 1 and "/events" in rec.last_error


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    rec = McapRecorder(tmp_path / "q.mcap", META, queue_size=10)
    timing = _objects()[-1][2]
    n = 10_000
    t0 = time.perf_counter()
    for i in range(n):
        rec.record("/loop/timing", i * 1e-3, timing)
    elapsed = time.perf_counter() - t0
    rec.close()
    rec.close()  # idempotent
    assert elapsed < 1.0  # ~a few us per call, never blocked
    assert rec.dropped > 0
    assert rec.written + rec.dropped == n
    assert sum(1 for _ in read_session(tmp_path / "q.mcap")) == rec.written
    rec.record("/loop/timing", 99.0, timing)  # after close: dropped, no error
    assert rec.written + rec.dropped == n + 1


def test_corrupt_or_truncated_file_raises_naming_it(tmp_path: Path) -> None:
    good = tmp_path / "good.mcap"
    with McapRecorder(good, META, chunk_size=2000) as rec:
        for topic, t, obj in _objects() * 50:
            rec.record(topic, t, obj)
    data = good.read_bytes()

    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(RecordingError, match=r"truncated\.mcap: truncated or corrupt MCAP"):
        list(read_session(truncated))
    partial = list(read_session(truncated, allow_truncated=True))
    assert 0 < len(partial) < rec.written + rec.transforms

    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(RecordingError, match=r"garbage\.mcap"):
        list(read_session(garbage, allow_truncated=True))

    corrupt = zeroed_copy(data, tmp_path / "corrupt.mcap", len(data) // 2)
    with pytest.raises(RecordingError, match=r"corrupt\.mcap"):
        list(read_session(corrupt))

    with pytest.raises(RecordingError, match=r"missing\.mcap"):
        list(read_session(tmp_path / "missing.mcap"))


_CHILD = """
import sys, time
import numpy as np
from bridge.loop import LoopTiming
from replays.recorder import McapRecorder
from washout.messages import VehicleState, PlatformTarget
rec = McapRecorder(sys.argv[1], {"robot": "vrms8"}, chunk_size=4096)
pose = np.zeros(6)
i = 0
while True:
    t = time.monotonic()
    rec.record("/vehicle/state", t, VehicleState.at_rest(t, "forza"))
    rec.record("/washout/target", t, PlatformTarget.from_pose(t, pose))
    rec.record("/loop/timing", t, LoopTiming(t, 1e-4, 0.0, True, 0.01, (0.0,) * 5))
    i += 1
    if i == 200:
        print("running", flush=True)
    time.sleep(0.001)
"""


def test_kill_9_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(_CHILD), str(path)],
                            env=env, stdout=subprocess.PIPE, cwd=REPO)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == b"running"
        time.sleep(1.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        if proc.stdout is not None:
            proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL

    with pytest.raises(RecordingError, match=r"killed\.mcap"):
        list(read_session(path))
    messages = list(read_session(path, allow_truncated=True))
    assert len(messages) > 100
    schemas = read_schemas(path, allow_truncated=True)
    assert set(schemas) == {"/vehicle/state", "/washout/target", "/loop/timing", TF_TOPIC}
    for topic, t, msg in messages:
        _check_required(topic, msg, schemas[topic][1])
        assert t > 0
    assert read_metadata(path, allow_truncated=True)["cablesim"] == {"robot": "vrms8"}
    # JSON really is JSON (no NaN literals)
    json.loads(json.dumps(messages[-1][2], allow_nan=False))


# --------------------------------------------------------------------------- added with live


def _plant_state(t: float, rng: np.random.Generator, true_pose: bool = True) -> RigState:
    extra = {"true_position": rng.normal(size=3) * 0.01 + [0.0, 0.0, 1.0],
             "true_rpy": rng.normal(size=3) * 0.01} if true_pose else {}
    return RigState(t=t, lengths=rng.uniform(1, 3, 8), tensions=rng.uniform(100, 700, 8),
                    position=rng.normal(size=3) * 0.01 + [0.0, 0.0, 1.0],
                    rpy=rng.normal(size=3) * 0.01, **extra)


def _fields_equal(msg: dict[str, Any], obj: object, names: list[str]) -> None:
    """Each recorded field equals the object's, exactly (float64 repr round-trips)."""
    for name in names:
        value = getattr(obj, name)
        if value is None:
            assert msg[name] is None, name
        elif isinstance(value, (np.ndarray, tuple, list)):
            np.testing.assert_array_equal(np.asarray(msg[name], dtype=float),
                                          np.asarray(value, dtype=float), err_msg=name)
        else:
            assert msg[name] == value, name


def test_read_back_equals_the_objects_field_by_field(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    objects = _objects()
    plant = _plant_state(10.002, rng)
    objects.append(("/rig/state", 10.002, plant))
    path = tmp_path / "fields.mcap"
    with McapRecorder(path, META, decoder="forza") as rec:
        for topic, t, obj in objects:
            rec.record(topic, t, obj)
    got = list(read_session(path))
    by_topic: dict[str, list[dict[str, Any]]] = {}
    for topic, _, msg in got:
        by_topic.setdefault(topic, []).append(msg)
    fields = {
        "/vehicle/state": ["t_game", "t_recv", "source", "seq", "specific_force",
                           "angular_velocity", "rpy", "velocity", "position"],
        "/washout/target": ["t", "position", "rpy", "quaternion", "velocity",
                            "angular_velocity", "acceleration", "angular_acceleration"],
        "/cdpr/setpoint": ["t", "lengths", "velocities", "tensions", "motor_angles",
                           "feasible", "method"],
        "/rig/state": ["t", "lengths", "tensions", "position", "rpy", "true_position",
                       "true_rpy"],
        "/events": ["t", "previous", "mode", "reason"],
        "/loop/timing": ["t", "compute_s", "late_s", "deadline_met", "input_age_s", "stages"],
    }
    seen: dict[str, int] = {}
    for topic, _, obj in objects:
        k = seen.get(topic, 0)
        seen[topic] = k + 1
        msg = by_topic[topic][k]
        if topic in fields:
            _fields_equal(msg, obj, fields[topic])
    first, second = by_topic["/rig/state"]
    assert first["true_position"] is None and first["true_rpy"] is None  # a real rig's
    assert second["true_position"] == plant.true_position.tolist()  # type: ignore[union-attr]
    assert by_topic["/game/raw"][0]["size"] == 258


def test_plant_transform_is_the_true_pose_else_the_reported_one(tmp_path: Path) -> None:
    from cdpr.rotation import quaternion_from_rpy

    rng = np.random.default_rng(3)
    with_truth, without = _plant_state(1.0, rng), _plant_state(1.001, rng, true_pose=False)
    broken = RigState(t=1.002, lengths=None, tensions=None,  # type: ignore[arg-type]
                      position=np.array([np.nan, 0.0, 1.0]), rpy=np.zeros(3))
    path = tmp_path / "tf.mcap"
    with McapRecorder(path, META) as rec:
        for state in (with_truth, without, broken):
            rec.record("/rig/state", state.t, state)
    assert rec.errors == 0 and rec.transforms == 2  # the non-finite pose: no transform
    tfs = [msg for topic, _, msg in read_session(path) if topic == TF_PLANT_TOPIC]
    assert len(tfs) == 2
    schema = read_schemas(path)[TF_PLANT_TOPIC]
    assert schema[0] == "foxglove.FrameTransform"
    for tf, state, (p, r) in zip(tfs, (with_truth, without), (
            (with_truth.true_position, with_truth.true_rpy),
            (without.position, without.rpy)), strict=True):
        check_schema(schema[1], tf)
        assert tf["parent_frame_id"] == "base" and tf["child_frame_id"] == "plant"
        np.testing.assert_array_equal([tf["translation"][k] for k in "xyz"], p)
        np.testing.assert_allclose([tf["rotation"][k] for k in "xyzw"],
                                   quaternion_from_rpy(*r), atol=1e-15)
        ns = round(state.t * 1e9)
        assert tf["timestamp"]["sec"] * 10**9 + tf["timestamp"]["nsec"] == \
            pytest.approx(ns, abs=1)


def test_scenes_at_30_hz_of_log_time_drawing_the_tensions(tmp_path: Path) -> None:
    from cdpr.robot import load
    from cdpr.rotation import matrix_from_rpy

    robot = load("vrms8")
    rng = np.random.default_rng(5)
    path = tmp_path / "scene.mcap"
    setpoints: dict[int, CableSetpoint] = {}
    states: dict[int, RigState] = {}
    with McapRecorder(path, META, robot=robot, scene_rate_hz=30.0) as rec:
        for k in range(1000):  # one second at 1 kHz
            t = 50.0 + k * 1e-3
            pose = robot.home_pose + np.r_[rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.02]
            sp = CableSetpoint(t=t, lengths=rng.uniform(2, 4, 8), velocities=np.zeros(8),
                               tensions=rng.uniform(40, 800, 8), motor_angles=np.zeros(8),
                               feasible=True, method="qp")
            rec.record("/washout/target", t, PlatformTarget.from_pose(t, pose))
            rec.record("/cdpr/setpoint", t, sp)
            state = _plant_state(t, rng)
            rec.record("/rig/state", t, state)
            setpoints[round(t * 1e9)] = sp
            states[round(t * 1e9)] = state
    assert rec.errors == 0, rec.last_error
    scenes = [(t, msg) for topic, t, msg in read_session(path) if topic == SCENE_TOPIC]
    assert rec.scenes == len(scenes) == 30  # t0 + k / 30 s for k = 0..29 within 0.999 s
    gaps = np.diff([t for t, _ in scenes])
    assert np.all(gaps >= 1 / 30 - 1e-9) and np.all(gaps <= 1 / 30 + 1e-3 + 1e-9)
    name, schema = read_schemas(path)[SCENE_TOPIC]
    assert name == "foxglove.SceneUpdate" and schema == SCENE_UPDATE_SCHEMA
    keys = sorted(setpoints)
    for t, msg in scenes:
        check_schema(schema, msg)
        ns = min(keys, key=lambda key: abs(key - t * 1e9))
        entities = {e["id"]: e for e in msg["entities"]}
        colors = entities["cables"]["lines"][0]["colors"][0::2]
        tau = setpoints[ns].tensions
        for i, c in enumerate(colors):
            assert c == tension_color(float(tau[i]), float(robot.tension_min[i]),
                                      float(robot.tension_max[i]))
        # the plant: the rig state of the previous tick (the scene is made when the
        # setpoint arrives, before this tick's rig state); none before the first one
        if ns == keys[0]:
            assert set(entities) == {"frame", "cabin", "cables"}
            continue
        assert set(entities) == {"frame", "cabin", "cables", "plant"}
        previous = states[keys[keys.index(ns) - 1]]
        plant = entities["plant"]
        assert plant["lines"][0]["colors"][0] == tension_color(
            float(previous.tensions[0]), float(robot.tension_min[0]),
            float(robot.tension_max[0]), 0.6)
        centre = plant["cubes"][0]["pose"]["position"]
        expect = previous.true_position + matrix_from_rpy(previous.true_rpy) @ [  # type: ignore[operator]
            0.0, 0.0, 0.5 * robot.size[2]]  # type: ignore[index]
        np.testing.assert_allclose([centre[k] for k in "xyz"], expect, atol=1e-12)


def test_fast_writer_writes_the_same_bytes_as_mcap(tmp_path: Path) -> None:
    import io

    from mcap.writer import CompressionType, Writer

    from replays.recorder import _FastWriter

    rng = np.random.default_rng(11)
    payloads = [bytes(rng.integers(0, 256, int(n), dtype=np.uint8))
                for n in rng.integers(0, 600, 3000)]
    outputs = []
    for cls in (Writer, _FastWriter):
        out = io.BytesIO()
        kwargs = {"zstd_level": 3} if cls is _FastWriter else {}  # mcap: zstd default
        w = cls(out, chunk_size=4096, compression=CompressionType.ZSTD, **kwargs)
        if cls is _FastWriter:
            assert w.fast
        w.start(profile="", library="test")
        ids = [w.register_channel(topic=f"/t{i}", message_encoding="json",
                                  schema_id=w.register_schema(f"s{i}", "jsonschema", b"{}"))
               for i in range(3)]
        for k, data in enumerate(payloads):  # times out of order now and then
            t = 10**9 + k * 10**6 - (5 * 10**6 if k % 97 == 0 else 0)
            w.add_message(ids[k % 3], t, data, t + 7, k // 3)
        w.finish()
        outputs.append(out.getvalue())
    assert len(outputs[0]) > 100_000
    assert outputs[0] == outputs[1]


@pytest.mark.parametrize("block_items", [None, 32])
def test_idle_window_mode_writes_everything_between_ticks(tmp_path: Path,
                                                          block_items: int | None) -> None:
    """With ``period_s`` the writer works only after each tick's /loop/timing: a 1 kHz
    stand-in loop of 0.6 s loses nothing, and the scenes still come at 30 Hz (per
    message, live's default, and in column blocks written at the windows' starts)."""
    from cdpr.robot import load

    robot = load("vrms8")
    rng = np.random.default_rng(2)
    path = tmp_path / "idle.mcap"
    rec = McapRecorder(path, META, robot=robot, period_s=1e-3, block_items=block_items)
    n, next_t = 600, time.monotonic()
    for _ in range(n):
        while time.monotonic() < next_t:
            time.sleep(1e-4)
        t = time.monotonic()
        rec.record("/washout/target", t, PlatformTarget.from_pose(t, robot.home_pose))
        rec.record("/cdpr/setpoint", t, CableSetpoint(
            t=t, lengths=np.full(8, 3.0), velocities=np.zeros(8),
            tensions=rng.uniform(40, 800, 8), motor_angles=np.zeros(8), feasible=True,
            method="qp"))
        rec.record("/rig/state", t, _plant_state(t, rng))
        rec.record("/loop/timing", t, LoopTiming(t, 1e-4, 0.0, True, 0.01, (0.0,) * 5))
        next_t += 1e-3
    rec.close()
    assert rec.dropped == 0 and rec.errors == 0, rec.as_dict()
    assert rec.written == 4 * n and rec.transforms == 2 * n
    assert (rec.as_dict()["blocks"] > 0) == (block_items is not None)
    counts: dict[str, int] = {}
    times = []
    for topic, log_t, _ in read_session(path):
        counts[topic] = counts.get(topic, 0) + 1
        if topic == SCENE_TOPIC:
            times.append(log_t)
    assert counts["/loop/timing"] == n and counts[TF_PLANT_TOPIC] == n
    duration = rec._setpoint_ns * 1e-9 - times[0]
    assert len(times) == rec.scenes
    assert 30 * duration * 0.5 <= rec.scenes <= 30 * duration + 1, (rec.scenes, duration)
    assert np.all(np.diff(times) >= 1 / 30 - 1e-9)


def test_chunks_compressed_aside_stay_in_order_with_the_metadata(tmp_path: Path) -> None:
    """Many small chunks, each compressed in the compressor thread while the next fills:
    the seeking reader finds every message once, in log-time order, each chunk index
    pointing at its chunk, and ``cablesim.stats`` after the last chunk; both threads'
    CPU is accounted."""
    path = tmp_path / "chunks.mcap"
    objects = _objects()
    n = 3000
    with McapRecorder(path, META, chunk_size=2048, decoder="forza") as rec:
        for k in range(n):
            for topic, t, obj in objects[2:5]:  # target, setpoint, rig state
                rec.record(topic, t + k * 1e-3, obj)
    stats = rec.as_dict()
    assert stats["written"] == 3 * n and stats["dropped"] == 0 and stats["errors"] == 0
    assert stats["writer_cpu_s"] > 0.0 and stats["compress_cpu_s"] > 0.0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.chunk_count > 100
        assert summary.statistics.message_count == 5 * n  # + /tf/platform, /tf/plant
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
    assert len(times) == 5 * n and times == sorted(times)
    assert len(list(read_session(path))) == 5 * n
    assert read_metadata(path)["cablesim.stats"]["written"] == str(3 * n)
