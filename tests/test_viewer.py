"""The live Foxglove viewer (replays/viewer.py, ``--foxglove``): a real WebSocket client on
loopback speaking the SDK's subprotocol, the real server, the real recorder thread."""

from __future__ import annotations

import json
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.sync.client import connect

from bridge.cli import main
from bridge.supervisor import Event
from replays.recorder import read_schemas, read_session
from replays.schemas import schema_for
from replays.viewer import (
    EVENTS_TOPIC,
    SUBPROTOCOL,
    TOPICS,
    FoxgloveViewer,
    ViewerSink,
    parse_address,
)
from tests.conftest import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
_MESSAGE = struct.Struct("<BIQ")  # opcode 1, subscription id, log time (ns)


class Client:
    """A Foxglove WebSocket client: advertise, subscribe, binary message data."""

    def __init__(self, url: str, timeout: float = 30.0, **options: Any) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.ws = connect(url, subprotocols=[SUBPROTOCOL], max_size=None,
                                  open_timeout=5.0, **options).__enter__()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert self.ws.subprotocol == SUBPROTOCOL
        self.channels: dict[int, dict[str, Any]] = {}
        self.by_topic: dict[str, dict[str, Any]] = {}
        self.server_info: dict[str, Any] = {}
        self._subs: dict[int, str] = {}
        self.messages: dict[str, list[tuple[float, int, dict[str, Any]]]] = defaultdict(list)

    def read_advertise(self, topics: int = len(TOPICS), timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.channels) < topics and time.monotonic() < deadline:
            msg = self.ws.recv(timeout=max(deadline - time.monotonic(), 0.01))
            if isinstance(msg, str):
                j = json.loads(msg)
                if j["op"] == "serverInfo":
                    self.server_info = j
                elif j["op"] == "advertise":
                    for c in j["channels"]:
                        self.channels[c["id"]] = c
                        self.by_topic[c["topic"]] = c

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            sid = len(self._subs) + 1
            self._subs[sid] = topic
            subs.append({"id": sid, "channelId": self.by_topic[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def collect(self, seconds: float, until: Any = None) -> None:
        """Read data messages for ``seconds`` (or until ``until(self)`` is true)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not (until and until(self)):
            try:
                msg = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(msg, bytes) and msg[0] == 1:
                _, sid, log_ns = _MESSAGE.unpack_from(msg)
                self.messages[self._subs[sid]].append(
                    (time.monotonic(), log_ns, json.loads(msg[_MESSAGE.size:])))

    def close(self) -> None:
        self.ws.close()


def _wait(predicate: Any, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


# --------------------------------------------------------------------------- address


def test_address_defaults_to_loopback_and_refuses_remote_without_allow() -> None:
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("localhost:9000") == ("localhost", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    with pytest.raises(ValueError, match="--allow-remote"):
        parse_address("0.0.0.0:8765")
    with pytest.raises(ValueError, match="--allow-remote"):
        parse_address("viewer.example:8765")
    assert parse_address("0.0.0.0:8765", allow_remote=True) == ("0.0.0.0", 8765)
    for bad in ("x", "127.0.0.1:99999", "127.0.0.1:"):
        with pytest.raises(ValueError, match="--foxglove"):
            parse_address(bad)


def test_live_refuses_a_remote_viewer_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["live", "--listen", f"udp://127.0.0.1:{free_udp_port()}", "--duration", "1",
                 "--foxglove", "0.0.0.0:8765", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "--allow-remote" in err[0], err


# --------------------------------------------------------------------------- decimation


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 5e-2), min_size=1, max_size=3000),
       st.sampled_from([10.0, 30.0, 60.0]))
def test_decimation_never_exceeds_the_rate(gaps: list[float], rate: float) -> None:
    """Whatever the arrival times, a topic sends at most rate * T + 2 messages in any
    window of T s (the slack lets one message come 0.2 period early, never more)."""
    viewer = FoxgloveViewer.__new__(FoxgloveViewer)  # the decimator alone, no server
    viewer._period = {"/washout/target": 1.0 / rate, EVENTS_TOPIC: 0.0}
    viewer._due = {"/washout/target": 0.0, EVENTS_TOPIC: 0.0}
    t, sent = 0.0, []
    for gap in gaps:
        t += gap
        if viewer.due("/washout/target", t):
            sent.append(t)
        assert viewer.due(EVENTS_TOPIC, t)  # never decimated
    for i, start in enumerate(sent):
        window = [s for s in sent[i:] if s < start + 1.0]
        assert len(window) <= rate * 1.0 + 2


def test_decimation_keeps_a_1khz_source_at_the_rate_and_a_jittery_30hz_whole() -> None:
    viewer = FoxgloveViewer.__new__(FoxgloveViewer)
    viewer._period = {"/washout/target": 1 / 60, "/scene/rig": 1 / 30}
    viewer._due = dict.fromkeys(viewer._period, 0.0)
    passed = sum(viewer.due("/washout/target", i * 1e-3) for i in range(10_000))
    assert 590 <= passed <= 602  # 10 s at 60 Hz
    # a 30 Hz source with +-3 ms of jitter: none lost
    times = [k / 30 + (3e-3 if k % 2 else -3e-3) for k in range(1, 301)]
    assert sum(viewer.due("/scene/rig", t) for t in times) == 300


# --------------------------------------------------------------------------- in process


@pytest.fixture
def viewer() -> Any:
    v = FoxgloveViewer("127.0.0.1", 0)
    yield v
    v.close()


def test_advertise_has_the_recordings_channels(viewer: FoxgloveViewer) -> None:
    client = Client(viewer.url)
    try:
        client.read_advertise()
        assert set(client.by_topic) == set(TOPICS)
        for topic, c in client.by_topic.items():
            name, schema = schema_for(topic)
            assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
            assert c["schemaName"] == name
            assert json.loads(c["schema"]) == schema
        assert client.by_topic["/tf/platform"]["schemaName"] == "foxglove.FrameTransform"
        assert client.by_topic["/scene/rig"]["schemaName"] == "foxglove.SceneUpdate"
    finally:
        client.close()


def test_events_are_never_decimated(viewer: FoxgloveViewer) -> None:
    """1000 /events at 1 kHz of log time through the viewer-only sink (with 1 kHz
    /loop/timing beside them): the client gets every event, in order, and the timing
    at the viewer's rate."""
    sink = ViewerSink(viewer)
    client = Client(viewer.url)
    try:
        client.read_advertise()
        client.subscribe([EVENTS_TOPIC, "/loop/timing"])
        assert _wait(lambda: viewer.active)
        from bridge.loop import LoopTiming

        t0 = time.monotonic()
        for i in range(1000):
            t = t0 + i * 1e-3
            sink.record(EVENTS_TOPIC, t, Event(t, "running", "running", f"event {i}"))
            sink.record("/loop/timing", t, LoopTiming(t, 1e-4, 0.0, True, 0.0, ()))
            time.sleep(1e-3)
        client.collect(10.0, until=lambda c: len(c.messages[EVENTS_TOPIC]) >= 1000)
        reasons = [m[2]["reason"] for m in client.messages[EVENTS_TOPIC]]
        assert reasons == [f"event {i}" for i in range(1000)]
        timings = len(client.messages["/loop/timing"])
        assert 5 <= timings <= 1.0 * 60 * 1.5 + 3, timings  # ~1 s of 1 kHz at <= 60 Hz
        assert sink.dropped == 0 and sink.errors == 0
    finally:
        client.close()
        sink.close()


def test_without_a_client_the_sink_queues_nothing(viewer: FoxgloveViewer) -> None:
    sink = ViewerSink(viewer)
    try:
        t = time.monotonic()
        for i in range(2000):
            sink.record(EVENTS_TOPIC, t + i, Event(t, "a", "b", "c"))
        assert sink.queued == 0 and sink.written == 0 and viewer.sent == 0
    finally:
        sink.close()


def test_a_client_that_stops_reading_never_blocks_the_writer(viewer: FoxgloveViewer) -> None:
    """A client subscribes to everything and never reads again (its socket buffers fill):
    offer() keeps returning, 2000 messages of 64 kB (~130 MB) all pass through it, and a
    second client that connects afterwards still gets data: the server is not wedged."""
    fast = FoxgloveViewer("127.0.0.1", 0, rate_hz=1000.0, scene_rate_hz=1000.0, backlog=64)
    stalled = Client(fast.url, max_queue=1)
    try:
        stalled.read_advertise()
        stalled.subscribe(list(TOPICS))
        assert _wait(lambda: fast.active)
        stalled.ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        payload = json.dumps({"pad": "x" * 65536}).encode()
        done = threading.Event()

        def feed() -> None:
            for i in range(2000):
                fast.offer("/scene/rig", i * 1_000_000, payload)
                time.sleep(2e-4)
            done.set()

        thread = threading.Thread(target=feed, daemon=True)
        thread.start()
        thread.join(120.0)
        assert done.is_set(), "offer() blocked on a client that does not read"
        assert fast.sent + fast.decimated == 2000
        late = Client(fast.url)
        try:
            late.read_advertise()
            late.subscribe([EVENTS_TOPIC])
            assert _wait(lambda: fast.subscriptions >= len(TOPICS) + 1)
            fast.offer(EVENTS_TOPIC, 1, b'{"t": 1.0, "previous": "a", "mode": "b", '
                                        b'"reason": "after the stall"}')
            late.collect(10.0, until=lambda c: c.messages[EVENTS_TOPIC])
            assert [m[2]["reason"] for m in late.messages[EVENTS_TOPIC]] == ["after the stall"]
        finally:
            late.close()
    finally:
        stalled.ws.socket.close()
        fast.close()


# --------------------------------------------------------------------------- end to end


def test_live_session_serves_the_recorded_channels_decimated(tmp_path: Path) -> None:
    """``cablesim live --rig pybullet --record --foxglove``: a client subscribed to every
    channel gets the recording's channels and schemas, /washout/target at <= 60 Hz and
    a live /scene/rig, and every message it got is in the recording (same bytes after
    JSON decoding, same log time); a second client that stops reading at once costs the
    recording no message."""
    port, ws_port = free_udp_port(), free_tcp_port()
    mcap = tmp_path / "s.mcap"
    live = subprocess.Popen(
        [sys.executable, "-m", "bridge", "live", "--listen", f"udp://127.0.0.1:{port}",
         "--rig", "pybullet", "--record", str(mcap), "--foxglove", f"127.0.0.1:{ws_port}",
         "--duration", "6", "--json", "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert live.stderr is not None
        ready, _, _ = select.select([live.stderr], [], [], 120.0)
        assert ready
        line = live.stderr.readline()
        while line.startswith("pybullet build time"):
            line = live.stderr.readline()
        assert line.startswith("cablesim live: listening on"), line
        assert f"Foxglove at ws://127.0.0.1:{ws_port}" in line
        client = Client(f"ws://127.0.0.1:{ws_port}")
        client.read_advertise()
        client.subscribe(list(TOPICS))
        stalled = Client(f"ws://127.0.0.1:{ws_port}", max_queue=1)  # never reads again
        stalled.read_advertise()
        stalled.subscribe(list(TOPICS))
        stalled.ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        send = subprocess.Popen(
            [sys.executable, "-m", "bridge", "send", "--to", f"udp://127.0.0.1:{port}",
             "--duration", "4", "--rate", "60", "--quiet"], cwd=ROOT,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        client.collect(4.5)
        client.close()
        send.wait(30)
        out, err = live.communicate(timeout=60)
        stalled.ws.socket.close()
    finally:
        if live.poll() is None:
            live.kill()
            live.wait()
    assert live.returncode == 0, err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["foxglove"]["clients"] == 2 and summary["foxglove"]["sent"] > 0
    # the stalled client cost the recording nothing: its writer thread never blocked
    assert summary["recording"]["dropped"] == 0 and summary["recording"]["errors"] == 0
    recorded_schemas = read_schemas(mcap)
    for topic, c in client.by_topic.items():
        if topic in recorded_schemas:
            name, schema = recorded_schemas[topic]
            assert (c["schemaName"], json.loads(c["schema"])) == (name, schema), topic
    targets = client.messages["/washout/target"]
    assert len(targets) >= 20, {k: len(v) for k, v in client.messages.items()}
    span_s = (targets[-1][1] - targets[0][1]) * 1e-9
    assert len(targets) - 1 <= span_s * 60 * 1.25 + 2  # decimated from 1 kHz
    scenes = client.messages["/scene/rig"]
    assert len(scenes) >= 5
    assert {e["id"] for e in scenes[-1][2]["entities"]} >= {"frame", "cabin", "cables"}
    recorded = {(topic, round(t * 1e9)): msg for topic, t, msg in
                read_session(mcap, topics=["/washout/target", "/scene/rig"])}
    for topic in ("/washout/target", "/scene/rig"):
        for _, log_ns, msg in client.messages[topic]:
            match = recorded.get((topic, log_ns))
            if match is None:  # float round trip of the log time: within 1 ns
                match = recorded.get((topic, log_ns + 1)) or recorded.get((topic, log_ns - 1))
            assert match == msg, topic


# --------------------------------------------------------------------------- layout


def _strings(node: Any) -> list[str]:
    if isinstance(node, dict):
        return [s for v in node.values() for s in _strings(v)]
    if isinstance(node, list):
        return [s for v in node for s in _strings(v)]
    return [node] if isinstance(node, str) else []


def test_shipped_layout_is_current_and_names_only_served_fields() -> None:
    """docs/foxglove_layout.json is what tools.foxglove_layout builds, and every message
    path in it is a served topic with a field its JSON Schema has (index within the
    cable count for arrays)."""
    import re

    from tools.foxglove_layout import LIMITS_TOPIC, build_layout, layout_text

    shipped = (ROOT / "docs" / "foxglove_layout.json").read_text()
    assert shipped == layout_text(), "regenerate: python -m tools.foxglove_layout"
    layout = build_layout()
    paths = [s for s in _strings(layout["content"]) if re.match(r"^/[a-z/]+\.", s)]
    assert len(paths) >= 8 + 2 + 6 + 1 + 1
    for path in paths:
        topic, _, field = path.partition(".")
        if topic == LIMITS_TOPIC:
            assert field in ("min", "max")
            continue
        assert topic in TOPICS, path
        name = re.match(r"[a-z_]+", field)
        assert name is not None
        props = schema_for(topic)[1]["properties"]
        assert name.group(0) in props, path
        index = re.search(r"\[(\d+)\]", field)
        if index:
            assert int(index.group(1)) < 8, path
    three_d = layout["content"]["items"][0]["content"]
    assert three_d["panelType"] == "ThreeDee"
    assert three_d["config"]["topics"]["/scene/rig"]["visible"] is True
    assert set(three_d["config"]["transforms"]) == {"frame:base", "frame:platform",
                                                    "frame:plant"}
    script = layout["userScripts"]["tension-limits"]["sourceCode"]
    assert "min: 40, max: 800" in script  # vrms8's limits


def test_replay_at_real_time_feeds_a_viewer_without_recording(viewer: FoxgloveViewer) -> None:
    """``replay --speed 1 --foxglove`` without ``--out``: the viewer-only sink on the
    replay's loop; the client gets targets at <= 60 Hz of log time, scenes, and every
    supervisor event of the replay."""
    from replays.replay import replay_session

    client = Client(viewer.url)
    client.read_advertise()
    client.subscribe(["/washout/target", "/scene/rig", EVENTS_TOPIC])
    assert _wait(lambda: viewer.subscriptions == 3)
    reader = threading.Thread(target=client.collect, args=(25.0,), kwargs={
        "until": lambda c: any(m[2]["mode"] == "stopped" for m in c.messages[EVENTS_TOPIC])},
        daemon=True)
    reader.start()
    try:
        summary = replay_session(ROOT / "tests" / "data" / "session_native.mcap", speed=1.0,
                                 viewer=viewer)
        reader.join(30.0)
    finally:
        client.close()
    assert summary["recorder"] is None  # nothing written
    modes = [m[2]["mode"] for m in client.messages[EVENTS_TOPIC]]
    assert modes == [e["to"] for e in summary["events"]]
    targets = client.messages["/washout/target"]
    span_s = (targets[-1][1] - targets[0][1]) * 1e-9
    assert span_s > 1.0 and len(targets) <= span_s * 60 * 1.25 + 2
    assert len(targets) >= span_s * 20  # the aim: >= 20 Hz at the client
    assert client.messages["/scene/rig"]
