"""Live view of a session in Foxglove: a Foxglove WebSocket server (``--foxglove``).

:class:`FoxgloveViewer` serves the recording's channels (same topics, JSON Schemas and JSON
encoding as :mod:`replays.recorder` writes: ``/vehicle/state``, ``/washout/target``,
``/cdpr/setpoint``, ``/rig/state``, ``/events``, ``/loop/timing``, ``/game/raw``,
``/tf/platform``, ``/tf/plant`` as ``foxglove.FrameTransform``, ``/scene/rig`` as
``foxglove.SceneUpdate``) with the ``foxglove-sdk`` package (its server runs in the SDK's
own native threads: it never takes the GIL to send). Foxglove connects to
``ws://127.0.0.1:PORT`` with the subprotocol ``foxglove.sdk.v1``.

Where the messages come from: the recorder's writer thread, never the 1 kHz tick. With
``--record`` the :class:`~replays.recorder.McapRecorder` hands each JSON message it writes
to :meth:`FoxgloveViewer.offer` (``recorder.viewer``); without, :class:`ViewerSink` is a
recorder on the same thread mechanism (the loop's ``record()`` only appends to a deque,
the writer works in the loop's idle time) that writes no file.

Decimation (a viewer cannot take 1 kHz, nor needs it): each topic at most ``rate_hz``
messages per second of wall time (default :data:`POSE_RATE_HZ`, 60), ``/scene/rig`` at
``scene_rate_hz`` (:data:`SCENE_RATE_HZ`, 30); ``/events`` is never decimated. A message
is let through when ``now >= due - 0.2 period`` and ``due`` then advances by one period
(the 20 % slack keeps a jittery 30 Hz source at 30 Hz, not 15).

Cost without a client: :meth:`offer` tests the subscription count and returns (~0.6-1 us
in the writer thread); :class:`ViewerSink` drops every item in ``record()`` after the
same test (~0.2-0.3 us more than the loop's call to a null recorder) and its writer
dozes in 0.1 s waits (the process's idle CPU 0.6 ms per 5 s).
A client that stops reading: the SDK keeps at most ``backlog`` messages per client and
drops the oldest (``Channel.log`` never waits for a socket).
"""

from __future__ import annotations

import json
import os
import threading
import time
from typing import TYPE_CHECKING, Any

from bridge.rigs.curve import is_loopback
from replays.recorder import McapRecorder
from replays.schemas import SCENE_TOPIC, TF_PLANT_TOPIC, TF_TOPIC, schema_for

if TYPE_CHECKING:
    from cdpr.robot import Robot

POSE_RATE_HZ = 60.0
"""Default rate of the high-rate topics at a viewer, Hz."""
SCENE_RATE_HZ = 30.0
"""Default rate of ``/scene/rig`` at a viewer, Hz."""
EVENTS_TOPIC = "/events"
TOPICS = ("/game/raw", "/vehicle/state", "/washout/target", "/cdpr/setpoint", "/rig/state",
          EVENTS_TOPIC, "/loop/timing", TF_TOPIC, TF_PLANT_TOPIC, SCENE_TOPIC)
"""The channels a viewer is offered (all advertised when the server starts)."""
SUBPROTOCOL = "foxglove.sdk.v1"
"""The WebSocket subprotocol the SDK's server speaks (it refuses foxglove.websocket.v1)."""
DEFAULT_PORT = 8765
SLACK = 0.2
"""A message may come this fraction of a period early (jitter of the source)."""
SCENE_OVERDRAW = 1.15
"""The viewer-only sink draws this many times the scene rate (a scene is due one period
after the last, drawn at the next setpoint after that: without the margin ~15 % fewer)."""


def parse_address(text: str, allow_remote: bool = False) -> tuple[str, int]:
    """``--foxglove [HOST:]PORT`` -> (host, port); host 127.0.0.1 when omitted.

    Raises
    ------
    ValueError
        Not ``[HOST:]PORT``, a port outside 0-65535, or a non-loopback host without
        ``allow_remote`` (named in the message).
    """
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"--foxglove {text!r}: expected [HOST:]PORT, e.g. 8765 or "
                         f"127.0.0.1:8765") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--foxglove {text!r}: port must be within 0-65535")
    if not host:
        raise ValueError(f"--foxglove {text!r}: empty host")
    if not allow_remote and not is_loopback(host):
        raise ValueError(f"--foxglove {text!r}: {host} is not a loopback address; "
                         f"pass --allow-remote to serve the viewer to the network")
    return host, port


class _Listener:
    """Counts the server's subscriptions (called from the SDK's threads, with the GIL)."""

    def __init__(self, viewer: FoxgloveViewer) -> None:
        self._viewer = viewer

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._viewer._lock:
            self._viewer.subscriptions += 1
            self._viewer.clients_seen.add(int(client.id))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._viewer._lock:
            self._viewer.subscriptions = max(self._viewer.subscriptions - 1, 0)


class FoxgloveViewer:
    """A Foxglove WebSocket server with the session's channels, decimated.

    Parameters
    ----------
    host : str
        Address to bind (127.0.0.1; another only through :func:`parse_address` with
        ``allow_remote``).
    port : int
        TCP port (0: any free one; :attr:`port` tells which).
    rate_hz : float
        Most messages per second and topic (``/events``: all).
    scene_rate_hz : float
        Most ``/scene/rig`` messages per second.
    backlog : int
        Messages the SDK buffers per client before it drops the oldest.
    decoder : str, optional
        The ``/game/raw`` channel's ``decoder`` metadata, as in the recording.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 rate_hz: float = POSE_RATE_HZ, scene_rate_hz: float = SCENE_RATE_HZ,
                 backlog: int = 1024, decoder: str | None = None) -> None:
        import foxglove

        for name, value in (("rate", rate_hz), ("scene rate", scene_rate_hz)):
            if not 0.1 <= value <= 1000.0:
                raise ValueError(f"--foxglove {name} must be within 0.1-1000 Hz, got {value}")
        self.rate_hz = float(rate_hz)
        self.scene_rate_hz = float(scene_rate_hz)
        self._lock = threading.Lock()
        self.subscriptions = 0
        self.clients_seen: set[int] = set()
        self.sent = 0
        self.decimated = 0
        self._ctx = foxglove.Context()
        self._channels: dict[str, Any] = {}
        for topic in TOPICS:
            name, schema = schema_for(topic)
            meta = {"decoder": decoder} if topic == "/game/raw" and decoder else None
            self._channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=name, encoding="jsonschema",
                                              data=json.dumps(schema).encode()),
                message_encoding="json", context=self._ctx, metadata=meta)
        self._period = {t: 1.0 / (self.scene_rate_hz if t == SCENE_TOPIC else self.rate_hz)
                        for t in TOPICS}
        self._period[EVENTS_TOPIC] = 0.0
        self._due = dict.fromkeys(TOPICS, 0.0)
        self._server = foxglove.start_server(
            name="cablesim", host=host, port=port, context=self._ctx,
            server_listener=_Listener(self), supported_encodings=["json"],
            message_backlog_size=int(backlog))
        self.host = host
        self.port = int(self._server.port)

    @property
    def url(self) -> str:
        """Where Foxglove connects: ``ws://HOST:PORT``."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def active(self) -> bool:
        """Whether any client is subscribed to anything."""
        return self.subscriptions > 0

    def due(self, topic: str, now: float) -> bool:
        """Decimation: whether ``topic`` may send at wall time ``now`` (s); advances the
        topic's due time when it may. Unknown topics: never."""
        period = self._period.get(topic)
        if period is None:
            return False
        if period == 0.0:
            return True
        due = self._due[topic]
        if now < due - SLACK * period:
            return False
        self._due[topic] = due + period if now - due < period else now + period
        return True

    def offer(self, topic: str, log_ns: int, data: bytes) -> None:
        """One JSON message of the session (from the recorder's writer thread): sent to
        the subscribed clients if the topic is due, else dropped (counted)."""
        if not self.subscriptions:
            return
        channel = self._channels.get(topic)
        if channel is None or not channel.has_sinks():
            return
        if not self.due(topic, time.monotonic()):
            self.decimated += 1
            return
        channel.log(data, log_time=log_ns)
        self.sent += 1

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready statistics."""
        return {"url": self.url, "sent": self.sent, "decimated": self.decimated,
                "clients": len(self.clients_seen), "rate_hz": self.rate_hz,
                "scene_rate_hz": self.scene_rate_hz}

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self._server = self._server, None
        if server is not None:
            server.stop()


class ViewerSink(McapRecorder):
    """A recorder that feeds a :class:`FoxgloveViewer` and writes no file: the recorder's
    writer thread (idle-time scheduling with ``period_s``, transforms, scenes), its MCAP
    output going nowhere.

    ``record()`` drops everything while no client is subscribed (one attribute test) and
    otherwise lets through each topic at the viewer's rate of log time (``/events`` and
    the scheduling ``/loop/timing`` wake-up always), so the writer encodes ~60 messages/s
    per topic, not 1000.
    """

    def __init__(self, viewer: FoxgloveViewer, *, robot: Robot | None = None,
                 decoder: str | None = None, period_s: float | None = None,
                 queue_size: int = 4096) -> None:
        # a scene is due 1 / rate after the last, drawn at the next setpoint: 15 % more
        # scenes and setpoints at 4x the scene rate keep the viewer at its scene rate
        # (offer() caps it) where setpoints at the pose rate gave half (measured 14.8 Hz)
        super().__init__(os.devnull, {}, queue_size, flush_interval_s=0.0, decoder=decoder,
                         robot=robot, scene_rate_hz=SCENE_OVERDRAW * viewer.scene_rate_hz,
                         period_s=period_s)
        self._file.fsync = lambda: None  # type: ignore[method-assign]  # /dev/null
        self.viewer = viewer
        pose_period = 1.0 / viewer.rate_hz
        self._gate_period = {t: pose_period for t in TOPICS}
        self._gate_period["/cdpr/setpoint"] = min(pose_period, 0.25 / viewer.scene_rate_hz)
        self._gate_period[EVENTS_TOPIC] = 0.0
        self._gate_due = dict.fromkeys(TOPICS, 0.0)

    def record(self, topic: str, t: float, obj: object) -> None:
        """Queue one object if a client is subscribed and the topic is due (log time)."""
        if not self.viewer.subscriptions:
            return
        period = self._gate_period.get(topic, 0.0)
        if period:
            due = self._gate_due[topic]
            if t < due - SLACK * period:
                if topic == "/loop/timing" and self.period_s is not None and self._queue:
                    self._tick_t = t  # wake the writer for what is queued
                    self._tick.set()
                return
            self._gate_due[topic] = due + period if t - due < period else t + period
        super().record(topic, t, obj)

    def _add(self, topic: str, log_ns: int, publish_ns: int, data: bytes) -> None:
        self.viewer.offer(topic, log_ns, data)

    def _idle_window(self) -> None:
        viewer = self.viewer  # None for a moment: the thread starts in super().__init__
        if (viewer is None or not viewer.subscriptions) and not self._queue:  # doze
            self._tick.wait(0.1)
            self._tick.clear()
            return
        super()._idle_window()


def open_viewer(address: str, *, allow_remote: bool = False, rate_hz: float = POSE_RATE_HZ,
                scene_rate_hz: float = SCENE_RATE_HZ, decoder: str | None = None
                ) -> FoxgloveViewer:
    """The viewer of ``--foxglove [HOST:]PORT`` (refused as :func:`parse_address` says;
    a port in use: OSError naming it)."""
    host, port = parse_address(address, allow_remote)
    try:
        return FoxgloveViewer(host, port, rate_hz=rate_hz, scene_rate_hz=scene_rate_hz,
                              decoder=decoder)
    except RuntimeError as exc:  # the SDK's bind error
        raise OSError(f"--foxglove {address}: cannot serve on {host}:{port} ({exc})") from exc


def attach_viewer(address: str, *, robot: Robot | None, recorder: McapRecorder | None,
                  period_s: float | None, allow_remote: bool = False,
                  rate_hz: float | None = None, scene_rate_hz: float | None = None,
                  decoder: str | None = None) -> tuple[FoxgloveViewer, ViewerSink | None]:
    """Start the ``--foxglove`` viewer of a session: fed by ``recorder`` when there is one
    (``recorder.viewer``), else by a new :class:`ViewerSink` (returned: the loop's
    recorder). ``rate_hz`` / ``scene_rate_hz`` None: the defaults."""
    viewer = open_viewer(address, allow_remote=allow_remote,
                         rate_hz=POSE_RATE_HZ if rate_hz is None else rate_hz,
                         scene_rate_hz=SCENE_RATE_HZ if scene_rate_hz is None
                         else scene_rate_hz, decoder=decoder)
    if recorder is not None:
        recorder.viewer = viewer
        return viewer, None
    try:
        return viewer, ViewerSink(viewer, robot=robot, decoder=decoder, period_s=period_s)
    except BaseException:
        viewer.close()
        raise
