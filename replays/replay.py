"""``cablesim replay``: a recorded session through the live pipeline again, into the plant.

The session file (MCAP, :mod:`replays.recorder`) gives the game input and the defaults:
the metadata record ``cablesim`` names the robot (and holds its TOML text), the washout
profile and algorithm, the tension method, the wire format and the loop rate; arguments
override each. The input is either the raw datagrams of ``/game/raw``, decoded again by
the recorded decoder (``source="raw"``, the default: a changed decoder shows), or the
decoded ``/vehicle/state`` messages as they were (``source="vehicle"``).

The pipeline is the live one, built as :func:`bridge.live.build_loop` builds it
(:class:`bridge.loop.RealTimeLoop` with decoder, :class:`washout.pipeline.Washout`,
:class:`cdpr.setpoint.SetpointGenerator`, :class:`bridge.supervisor.Supervisor`), with two
stand-ins: a :class:`ReplaySource` instead of the socket listener, which releases the
recorded packets whose receive time ``t_recv`` is at or before the tick's time, and the
pybullet plant (:class:`replays.plant.PybulletRig`) instead of the rig. Time is simulated:
tick k runs at ``t_k = t_0 + k / rate_hz`` (``t_0`` the earliest log time in the file, so
the ticks share the recorded monotonic time base), and the e-stops of the recording (its
``/events`` into ``parking``) are applied at the first tick at or after their time, so a
session that parked at its end parks in the replay too; the replay stops once the
supervisor has stopped, or after the last recorded message (plus :data:`PARK_MARGIN_S`
when the recording has an e-stop, so that the same park can finish).

``speed = inf`` runs as fast as it goes; a finite speed s sleeps so that simulated time
advances s times as fast as the wall clock (1 = real time). Every object of every tick is
recorded to ``out`` (a new MCAP, metadata ``source = "replay"``, ``input`` = the input
file). Replay is not real time, so losing nothing matters more than never waiting: when
the recorder's queue is more than half full the replay waits for the writer thread
(the recorder itself never blocks, as the live loop requires).

Determinism: the pipeline and the plant (pybullet DIRECT) are deterministic on the
simulated clock, so the same input and options give identical messages on every topic
except ``/loop/timing``, whose compute times are measurements.

Cost: the loop's stage times of a replay are measured on the main thread's CPU clock
(``time.thread_time``) by default, so that ``/loop/timing`` and the summary's per-stage
costs are the pipeline's own work, not the waits of a loaded machine or of the recorder's
writer thread (whose CPU time is reported apart: ``cpu_s``). That clock is read twice a
tick (a system call each), and the tick's CPU time is split among the stages in the
proportions of ``time.perf_counter`` readings (:class:`bridge.loop.RealTimeLoop`
``cpu_clock``; module notes of :mod:`bridge.loop`).
"""

from __future__ import annotations

import gc
import json
import math
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import orjson
from mcap.records import Channel, Metadata

from bridge.decoders import make_decoder
from bridge.loop import HOLD_POLICY, STAGES, RealTimeLoop
from bridge.supervisor import Supervisor
from cdpr.payload import plant_robot
from cdpr.robot import DEFAULT_ROBOT, Robot, load, parse, resolve_robot_path
from cdpr.setpoint import SetpointGenerator
from cdpr.tension import DEFAULT_METHOD
from replays.plant_stats import SHAPER_LIMIT, StreamWatch
from replays.recorder import (
    METADATA_NAME,
    McapRecorder,
    MessageStats,
    RecordingError,
    iter_messages,
)
from washout.messages import PlatformTarget, VehicleState
from washout.pipeline import Washout

SOURCES = ("raw", "vehicle")
"""Replay inputs: re-decode ``/game/raw``, or use the recorded ``/vehicle/state``."""
DEFAULT_RATE_HZ = 1000.0
RAW_TOPIC = "/game/raw"
VEHICLE_TOPIC = "/vehicle/state"
EVENTS_TOPIC = "/events"
QUEUE_SIZE = 50_000
"""Recorder queue of a replay (items); the replay waits when it is half full."""
PARK_MARGIN_S = 0.1
"""A replay with recorded e-stops may run this long past the last message (s) to finish
its park (it stops as soon as the supervisor has)."""
_CHECK_EVERY = 32  # ticks between recorder-queue checks and progress reports
ProgressCallback = Callable[[float, float, float], None]
"""progress(simulated s done, simulated s in total, wall s so far)."""


# --------------------------------------------------------------------------- JSON -> objects


def _vec(value: Any) -> np.ndarray | None:
    """A JSON list of numbers (null items = NaN) as a float array; null stays None."""
    if value is None:
        return None
    return np.array([math.nan if x is None else x for x in value], dtype=float)


def vehicle_state_from_json(msg: dict[str, Any]) -> VehicleState:
    """A ``/vehicle/state`` message back into a :class:`VehicleState` (same field names)."""
    sf, w = _vec(msg.get("specific_force")), _vec(msg.get("angular_velocity"))
    return VehicleState(
        t_recv=float(msg["t_recv"]),
        specific_force=np.full(3, math.nan) if sf is None else sf,
        angular_velocity=np.full(3, math.nan) if w is None else w,
        source=str(msg.get("source", "unknown")), t_game=msg.get("t_game"),
        seq=msg.get("seq"), rpy=_vec(msg.get("rpy")), velocity=_vec(msg.get("velocity")),
        position=_vec(msg.get("position")), extra=dict(msg.get("extra") or {}))


def target_from_json(msg: dict[str, Any]) -> PlatformTarget:
    """A ``/washout/target`` message back into a :class:`PlatformTarget`."""
    def v(key: str) -> np.ndarray:
        out = _vec(msg.get(key))
        return np.full(4 if key == "quaternion" else 3, math.nan) if out is None else out

    return PlatformTarget(t=float(msg["t"]), position=v("position"), rpy=v("rpy"),
                          quaternion=v("quaternion"), velocity=v("velocity"),
                          angular_velocity=v("angular_velocity"),
                          acceleration=v("acceleration"),
                          angular_acceleration=v("angular_acceleration"),
                          limited=tuple(str(x) for x in msg.get("limited") or ()))


# --------------------------------------------------------------------------- the input


@dataclass(frozen=True, slots=True)
class ReplayPacket:
    """One input item, as a listener's packet: ``data`` (bytes, or a VehicleState when
    replaying ``/vehicle/state``), ``t_recv`` (s, recorded receive time), ``source``."""

    data: Any
    t_recv: float
    source: str


class ReplaySource:
    """A :class:`bridge.loop.PacketSource` over recorded packets on a simulated clock.

    :meth:`advance` sets the clock; :meth:`poll` returns the packets received (``t_recv``)
    at or before it that were not returned yet, in receive order. Like the live listener
    (``latest_only``) the loop decodes the newest of them and counts the rest superseded.
    """

    def __init__(self, packets: Sequence[ReplayPacket]) -> None:
        self.packets = sorted(packets, key=lambda p: p.t_recv)  # stable: file order on ties
        self._times = [float(p.t_recv) for p in self.packets]
        self._next = 0
        self._now = -math.inf
        self.released = 0

    def advance(self, t: float) -> None:
        """Set the simulated clock to ``t`` (s)."""
        self._now = t

    def poll(self) -> list[ReplayPacket]:
        """Packets with ``t_recv <= now`` not returned yet (a scan from the last one
        returned: the clock only advances, ~0.1 us a tick against ~1 us for a search)."""
        times, now, end = self._times, self._now, self._next
        n = len(times)
        while end < n and times[end] <= now:
            end += 1
        if end <= self._next:
            return []
        out = self.packets[self._next:end]
        self._next = end
        self.released += len(out)
        return out

    @property
    def remaining(self) -> int:
        """Packets not released yet."""
        return len(self.packets) - self._next

    def close(self) -> None:
        """Nothing to release (the listener interface)."""


class VehicleStateDecoder:
    """The decoder of ``source="vehicle"``: the packets already are VehicleStates."""

    name = "vehicle"

    def matches(self, datagram: Any) -> bool:
        return isinstance(datagram, VehicleState)

    def decode(self, datagram: Any, t_recv: float) -> VehicleState | None:
        return datagram if isinstance(datagram, VehicleState) else None

    def reset(self) -> None:
        pass


class _TopicFilter:
    """A recorder that passes on the topics in ``keep`` (all if None) but not in ``skip``
    (``/game/raw`` when the input is ``/vehicle/state``: there are no datagrams)."""

    def __init__(self, recorder: Any, keep: Collection[str] | None = None,
                 skip: Collection[str] = ()) -> None:
        self.recorder = recorder
        self.keep = None if keep is None else frozenset(keep)
        self.skip = frozenset(skip)

    def record(self, topic: str, t: float, obj: object) -> None:
        if topic not in self.skip and (self.keep is None or topic in self.keep):
            self.recorder.record(topic, t, obj)


@dataclass
class Session:
    """What a replay needs of a session file (see :func:`load_session`)."""

    path: Path
    metadata: dict[str, str]
    raw: list[ReplayPacket] = field(default_factory=list)
    raw_decoder: str | None = None
    vehicle: list[ReplayPacket] = field(default_factory=list)
    estops: list[tuple[float, str]] = field(default_factory=list)
    t_first: float = math.inf
    t_last: float = -math.inf
    topics: Counter[str] = field(default_factory=Counter)


MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_mcap(path: str | Path) -> Path:
    """``path`` as a Path if it is a file that starts with the MCAP magic, else a
    RecordingError naming it (missing, a directory, unreadable, not an MCAP file)."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if path.is_dir():
        raise RecordingError(f"{path}: is a directory, not an MCAP file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open ({exc})") from exc
    if head != MCAP_MAGIC:
        raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    return path


def load_session(path: str | Path, allow_truncated: bool = False, vehicle: bool = True
                 ) -> Session:
    """Read the input of a replay from a session file, in one pass.

    Parameters
    ----------
    path : str or Path
    allow_truncated : bool
        Use a file whose writer was killed up to its last complete chunk.
    vehicle : bool
        Decode the ``/vehicle/state`` messages (False: ``vehicle`` stays empty, their
        count is in ``topics``; a replay from ``/game/raw`` does not need them: 12 k
        messages, ~0.15 s CPU of the DiRT stage's load).

    Returns
    -------
    Session
        The metadata record ``cablesim`` (empty if absent), the ``/game/raw`` packets
        (base64 payloads decoded) and ``/vehicle/state`` messages, the e-stops of
        ``/events`` (transitions into ``parking``), the first and last log times (s) of
        any message and the message count per topic.

    Raises
    ------
    RecordingError
        Missing, not an MCAP, corrupt or truncated file, or a bad message (names the file).
    """
    import base64
    import binascii

    path = check_mcap(path)
    session = Session(path, {})
    channels: dict[int, str] = {}
    wanted = {RAW_TOPIC, EVENTS_TOPIC} | ({VEHICLE_TOPIC} if vehicle else set())
    stats = MessageStats()
    try:
        for record in iter_messages(path, allow_truncated, wanted, stats):
            if isinstance(record, tuple):
                cid, _, raw = record
                topic = channels[cid]
                try:  # orjson: 5x json's speed; json for what it refuses (NaN, big ints)
                    msg = orjson.loads(raw)
                except orjson.JSONDecodeError:
                    msg = json.loads(raw)
                if topic == RAW_TOPIC:
                    data = base64.b64decode(msg["data"], validate=True)
                    session.raw.append(ReplayPacket(data, float(msg["t_recv"]),
                                                    str(msg.get("source", ""))))
                    if session.raw_decoder is None and msg.get("decoder"):
                        session.raw_decoder = str(msg["decoder"])
                elif topic == VEHICLE_TOPIC:
                    state = vehicle_state_from_json(msg)
                    session.vehicle.append(ReplayPacket(state, state.t_recv, state.source))
                elif msg.get("mode") == "parking":
                    session.estops.append((float(msg["t"]), str(msg.get("reason", "e-stop"))))
            elif isinstance(record, Channel):
                channels[record.id] = record.topic
                if record.topic == RAW_TOPIC and record.metadata.get("decoder"):
                    session.raw_decoder = record.metadata["decoder"]
            elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                session.metadata = dict(record.metadata)
    except RecordingError as exc:
        hint = "" if allow_truncated or "truncated" not in str(exc) else \
            " (--allow-truncated replays its complete chunks)"
        raise RecordingError(f"{exc}{hint}") from exc
    except (ValueError, KeyError, TypeError, binascii.Error) as exc:
        raise RecordingError(f"{path}: bad message in the session "
                             f"({type(exc).__name__}: {exc})") from exc
    for cid, n in stats.counts.items():
        if n:
            session.topics[channels[cid]] += n
    if stats.first_ns is not None and stats.last_ns is not None:
        session.t_first, session.t_last = stats.first_ns * 1e-9, stats.last_ns * 1e-9
    session.estops.sort()
    return session


# --------------------------------------------------------------------------- set-up


def resolve_robot(robot: str | Path | Robot | None, metadata: dict[str, str]
                  ) -> tuple[Robot, str, str]:
    """The robot of a replay: the argument, else the recorded robot file's text
    (``robot_toml``), else the recorded name, else the default.

    Returns
    -------
    robot : Robot
    label : str, the name or path as given (metadata ``robot``)
    toml_text : str, the robot file's text ("" for a Robot object)
    """
    if isinstance(robot, Robot):
        return robot, robot.name, ""
    if robot is not None:
        path = resolve_robot_path(robot)
        return load(robot), str(robot), path.read_text() if path.is_file() else ""
    text = metadata.get("robot_toml", "")
    label = metadata.get("robot") or DEFAULT_ROBOT
    if text:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"the recorded robot_toml of {label!r} is not TOML: {exc}"
                             ) from exc
        return parse(data, source=f"{label} (recorded)"), label, text
    path = resolve_robot_path(label)
    return load(label), label, path.read_text() if path.is_file() else ""


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("cablesim")
    except Exception:
        return "unknown"


def _open_recorder(out: str | Path, metadata: dict[str, str], decoder: str,
                   robot: Robot) -> McapRecorder:
    """The output recorder (with the robot: it draws the /scene/rig scenes)."""
    return McapRecorder(out, metadata, queue_size=QUEUE_SIZE, decoder=decoder, robot=robot)


def _make_rig(robot: Robot, rate_hz: float, drive: str | None, gui: bool = False) -> Any:
    """The pybullet plant as live opens it (:func:`bridge.rigs.open_rig`: physics in steps
    of at most 1 ms whatever the loop rate); the replay's ticks are exactly one period
    apart, so each setpoint advances it one period."""
    from bridge.rigs import open_rig

    return open_rig("pybullet+gui" if gui else "pybullet", robot=robot, dt=1.0 / rate_hz,
                    drive=drive)


# --------------------------------------------------------------------------- the schedule


@dataclass
class ScheduleStats:
    """What :func:`run_schedule` measured: ticks, simulated and wall seconds, seconds
    spent per loop stage (:data:`bridge.loop.STAGES`) and per washout stage (where the
    washout reports ``last_stage_s``), their medians per tick, and the time spent waiting
    for the recorder.

    The stage times are the loop's own per-tick rows (:class:`bridge.loop.StageTable`,
    ``loop.stats.stages``; no second copy per tick here): the sums over this run's ticks,
    the medians over the loop's window (its last :data:`bridge.loop.WINDOW_TICKS`
    ticks)."""

    ticks: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0
    stage_s: np.ndarray = field(default_factory=lambda: np.zeros(len(STAGES)))
    washout_stage_s: np.ndarray | None = None
    loop_p50_s: np.ndarray | None = None
    washout_p50_s: np.ndarray | None = None
    recorder_wait_s: float = 0.0
    pacing_sleep_s: float = 0.0
    main_cpu_s: float = 0.0


def _wait_for_writer(recorder: Any) -> float:
    """Wait while the recorder's queue is more than half full; returns the seconds waited."""
    if not hasattr(recorder, "as_dict"):
        return 0.0
    limit = getattr(recorder, "queue_size", QUEUE_SIZE) // 2
    if recorder.as_dict()["queued"] <= limit:
        return 0.0
    start = time.perf_counter()
    while recorder.as_dict()["queued"] > limit // 2 and not recorder.closed:
        time.sleep(0.002)
    return time.perf_counter() - start


def run_schedule(loop: RealTimeLoop, source: ReplaySource, t0: float, t_end: float,
                 rate_hz: float, speed: float = math.inf,
                 estops: Sequence[tuple[float, str]] = (), recorder: Any = None,
                 progress: ProgressCallback | None = None) -> ScheduleStats:
    """Tick ``loop`` on the simulated clock t_k = t0 + k / rate_hz up to ``t_end`` (s).

    Before each tick the source releases what was received by t_k; after it, recorded
    e-stops due by t_k are applied (``Supervisor.estop``); the run ends after ``t_end`` or
    once the supervisor has stopped. ``speed`` finite: sleep so that t_k - t0 is reached
    at wall time (t_k - t0) / speed.
    """
    period = 1.0 / rate_hz
    n = max(math.floor((t_end - t0) * rate_hz + 1e-9) + 1, 1)
    stats = ScheduleStats()
    pending = list(estops)
    next_estop = pending[0][0] if pending else math.inf
    total = (n - 1) * period
    table = loop.stats.stages  # the loop's per-tick stage rows (ScheduleStats)
    sums0 = np.array(table.sums)
    supervisor, tick, advance = loop.supervisor, loop.tick, source.advance
    paced = math.isfinite(speed)
    ticks = 0

    # the loaded session is long-lived: keep it out of the collections (no collect
    # first: a full collection of the loaded session cost ~0.15-0.2 s of every replay;
    # garbage frozen with it is collected after the unfreeze)
    gc.freeze()
    start = time.perf_counter()
    cpu_start = time.thread_time()
    try:
        for k in range(n):
            t = t0 + k * period
            advance(t)
            tick(t)
            ticks += 1
            if t >= next_estop:
                while pending and pending[0][0] <= t:
                    supervisor.estop(t, pending.pop(0)[1])
                next_estop = pending[0][0] if pending else math.inf
            if supervisor.stopped:
                break
            if paced:
                ahead = start + (k + 1) * period / speed - time.perf_counter()
                if ahead > 0.0:
                    time.sleep(ahead)
                    stats.pacing_sleep_s += ahead
            if k % _CHECK_EVERY == 0:
                if recorder is not None:
                    stats.recorder_wait_s += _wait_for_writer(recorder)
                if progress is not None:
                    progress(t - t0, total, time.perf_counter() - start)
    finally:
        gc.unfreeze()
        stats.ticks = ticks
    stats.wall_s = time.perf_counter() - start
    stats.main_cpu_s = time.thread_time() - cpu_start
    stats.sim_s = stats.ticks * period
    if stats.ticks:
        sums = np.array(table.sums) - sums0
        medians = table.medians()
        k = len(STAGES)
        stats.stage_s, stats.loop_p50_s = sums[:k], medians[:k]
        if loop.stats.washout_parts:  # columns: STAGES, jitter, the washout's parts
            stats.washout_stage_s, stats.washout_p50_s = sums[k + 1:], medians[k + 1:]
    if progress is not None:  # the end (a stop before t_end included): 100 %
        progress(stats.sim_s, stats.sim_s, stats.wall_s)
    return stats


def _session_metadata(robot_label: str, robot_toml: str, profile: str, algorithm: str,
                      method: str, rate_hz: float, fmt: str, source: str,
                      extra: dict[str, str]) -> dict[str, str]:
    meta = {"robot": robot_label, "robot_toml": robot_toml, "profile": profile,
            "algorithm": algorithm, "method": method, "rate_hz": f"{rate_hz:g}",
            "format": fmt, "rig": "pybullet", "version": _version(),
            "command_line": " ".join(sys.argv), "source": source,
            "hold_policy": HOLD_POLICY}
    meta.update(extra)
    return meta


def run_packets(packets: Sequence[ReplayPacket], robot: Robot, *, decoder: Any,
                t0: float, t_end: float, profile: str = "default",
                algorithm: str = "classical", method: str = DEFAULT_METHOD,
                rate_hz: float = DEFAULT_RATE_HZ, speed: float = math.inf,
                estops: Sequence[tuple[float, str]] = (), out: str | Path | None = None,
                metadata: dict[str, str] | None = None, record_raw: bool = True,
                record_topics: Collection[str] | None = None,
                drive: str | None = None, progress: ProgressCallback | None = None,
                clock: Callable[[], float] | None = None, gui: bool = False,
                preview: Any = None, viewer: Any = None,
                plant: Robot | None = None) -> dict[str, Any]:
    """The live pipeline on packets, into the pybullet plant, on the simulated clock.

    The core of :func:`replay_session` (and of the test fixtures' generator).

    Parameters
    ----------
    packets : sequence of ReplayPacket
    robot : Robot
    decoder : Decoder
        Decodes ``packet.data`` (:func:`bridge.decoders.make_decoder`, or a
        :class:`VehicleStateDecoder`).
    t0, t_end : float
        First tick and last tick time, s (monotonic time base of the packets).
    out : str or Path, optional
        Record every tick's objects there (MCAP) with ``metadata``.
    record_raw : bool
        Record ``/game/raw`` (False when the packets are not datagrams).
    record_topics : collection of str, optional
        Record only these topics (default all).
    gui : bool
        Open pybullet's window on the plant.
    viewer : replays.viewer.FoxgloveViewer, optional
        Serve the replay live to Foxglove (fed by the recorder's writer thread; without
        ``out`` by a :class:`replays.viewer.ViewerSink`).
    plant : Robot, optional
        The plant's true platform (``--plant-mass/--plant-com``; default ``robot``): the
        bridge is not told and estimates the payload (:mod:`bridge.payload`).
    clock : callable, optional
        The loop's clock for its stage times (default: the main thread's CPU time, read
        at each tick's start and end and split among the stages as ``time.perf_counter``
        saw them; pass ``time.perf_counter`` for wall time).

    Returns
    -------
    dict
        The loop's summary (:meth:`bridge.loop.LoopStats.summary`) plus ``sim_s``,
        ``wall_s``, ``speed_up``, ``stage_us`` (mean per tick and stage), ``washout_us``
        (per washout stage, where reported), ``stage_p50_us`` (medians of both),
        ``plant_tension_min_n``/``max_n``, ``plant_tension_error_n`` (rms, p99, max),
        ``plant_slack_ticks``/``below_min_ticks``/``above_max_ticks``, ``cable_speed_max``,
        ``cable_accel_max``, ``shaper_actions`` (:mod:`replays.plant_stats`), ``cpu_s``
        (main thread, whole process, other threads: the recorder's writer),
        ``cpu_speed_up`` (simulated s per CPU s of the process: the speed-up on one
        otherwise idle core; threads that release the GIL can make the wall-clock
        speed-up of an idle multi-core machine higher) and
        ``recorder`` statistics.
    """
    if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 20_000.0):
        raise ValueError(f"--rate must be within 1-20000 Hz, got {rate_hz}")
    if not (speed > 0.0):
        raise ValueError(f"--speed must be positive (or max), got {speed}")
    source = ReplaySource(packets)
    rig = _make_rig(plant or robot, rate_hz, drive, gui)
    recorder: McapRecorder | None = None
    viewer_sink: Any = None
    cpu_start = time.process_time()
    try:
        if out is not None:
            recorder = _open_recorder(out, metadata or {}, getattr(decoder, "name", ""), robot)
        sink: Any = recorder
        if recorder is not None and (not record_raw or record_topics is not None):
            sink = _TopicFilter(recorder, record_topics, () if record_raw else (RAW_TOPIC,))
        if viewer is not None:  # issue 17: the live viewer
            from replays.viewer import ViewerSink

            if recorder is not None:
                recorder.viewer = viewer
            else:
                viewer_sink = ViewerSink(viewer, robot=robot,
                                         decoder=getattr(decoder, "name", None))
                sink = viewer_sink
        washout = Washout(robot, profile, algorithm)
        if preview is not None:  # mpc --preview: the recorded future
            washout.cueing.set_preview(preview)  # type: ignore[attr-defined]
        loop = RealTimeLoop(source, decoder, washout,
                            SetpointGenerator(robot, method), rig, Supervisor(),
                            recorder=sink, rate_hz=rate_hz,
                            clock=time.perf_counter if clock is None else clock,
                            cpu_clock=time.thread_time if clock is None else None,
                            prepared_steps=1)  # simulated ticks: one period apart
        tension = _TensionWatch(rig, robot, 1.0 / rate_hz)
        if tension.inside is None:  # a rig that cannot feed the watch itself: wrapped
            loop.rig = tension  # type: ignore[assignment]
        stats = run_schedule(loop, source, t0, t_end, rate_hz, speed, estops, recorder,
                             progress)
    finally:
        rig.close()
        if recorder is not None:
            recorder.close(timeout=600.0)
        if viewer_sink is not None:
            viewer_sink.close(timeout=10.0)
    process_cpu = time.process_time() - cpu_start  # the writer's tail included
    summary = loop.stats.summary(loop.supervisor.events)
    summary.pop("compute_us", None)
    ticks = max(stats.ticks, 1)
    p50 = {name: float(v) * 1e6 for name, v in zip(STAGES, stats.loop_p50_s
                                                    if stats.loop_p50_s is not None else (),
                                                    strict=False)}
    if stats.washout_p50_s is not None:
        p50.update({name: float(v) * 1e6 for name, v in
                    zip(getattr(Washout, "STAGE_NAMES", ()), stats.washout_p50_s,
                        strict=False)})
    summary.update({
        "sim_s": stats.sim_s, "wall_s": stats.wall_s,
        "speed_up": stats.sim_s / stats.wall_s if stats.wall_s > 0 else math.inf,
        "rate_hz": rate_hz, "final_mode": loop.supervisor.mode.value,
        "stage_us": {name: float(s) / ticks * 1e6
                     for name, s in zip(STAGES, stats.stage_s, strict=True)},
        "washout_us": None if stats.washout_stage_s is None else
        {name: float(s) / ticks * 1e6 for name, s in
         zip(getattr(Washout, "STAGE_NAMES", ()), stats.washout_stage_s, strict=False)},
        "stage_p50_us": p50,
        "recorder_wait_s": stats.recorder_wait_s,
        "cpu_s": {"main": stats.main_cpu_s, "process": process_cpu,
                  "other_threads": max(process_cpu - stats.main_cpu_s, 0.0)},
        "cpu_speed_up": stats.sim_s / process_cpu if process_cpu > 0 else math.inf,
        **tension.watch.summary(),
        "shaper_actions": int(summary.get("limits", {}).get(SHAPER_LIMIT, 0)),
        "packets_left": source.remaining,
        **({} if loop.payload is None else loop.payload.summary()),
        "recorder": None if recorder is None else recorder.as_dict(),
    })
    return summary


class _TensionWatch:
    """The rig, watched: what it was sent against the tensions it reports
    (:class:`replays.plant_stats.StreamWatch`: plant tension range and error, slack ticks,
    cable speed and acceleration of the setpoint stream).

    A rig with a ``watch(stream)`` method (the pybullet plant) feeds the watch from its own
    kernels (``inside`` is then the rig, and the loop keeps the rig itself: no wrapper
    call and no second pass over the arrays per tick); any other is wrapped by this
    object's :meth:`send` and :meth:`feedback`."""

    def __init__(self, rig: Any, robot: Robot, period: float) -> None:
        self.rig = rig
        self.url = rig.url
        self.takes_target = bool(getattr(rig, "takes_target", False))
        self.watch = StreamWatch(robot.tension_min, robot.tension_max, period)
        feed = getattr(rig, "watch", None)
        self.inside: Any = None
        if callable(feed):
            feed(self.watch)
            self.inside = rig

    def send(self, setpoint: Any, *args: Any, **kwargs: Any) -> None:
        self.rig.send(setpoint, *args, **kwargs)
        self.watch.setpoint(setpoint.lengths, setpoint.tensions)

    def feedback(self) -> Any:
        state = self.rig.feedback()
        if state is not None and state.tensions is not None:
            self.watch.plant(state.tensions)
        return state

    def close(self) -> None:
        self.rig.close()


def _preview(packets: Sequence[ReplayPacket], fmt: str) -> Any:
    """The recorded vehicle signal of ``packets`` (a fresh decoder of ``fmt``), for
    ``--preview``: :class:`washout.mpc.Preview` on the packets' receive times."""
    from washout.mpc import Preview

    decoder: Any = VehicleStateDecoder() if fmt == "vehicle" else make_decoder(fmt)
    t, f, w = [], [], []
    for packet in packets:
        try:
            state = decoder.decode(packet.data, packet.t_recv)
        except Exception:  # malformed packets are the loop's to count, not the preview's
            continue
        if state is None:
            continue
        t.append(state.t_recv)
        f.append(state.specific_force)
        w.append(state.angular_velocity)
    if not t:
        raise ValueError("--preview: no packet of the session decodes to a vehicle state")
    return Preview(np.array(t), np.array(f), np.array(w))


def _rate_from(metadata: dict[str, str], path: Path) -> float:
    text = metadata.get("rate_hz", "")
    if not text:
        return DEFAULT_RATE_HZ
    try:
        return float(text)
    except ValueError as exc:
        raise RecordingError(f"{path}: metadata rate_hz is not a number: {text!r}") from exc


def replay_session(path: str | Path, *, out: str | Path | None = None,
                   robot: str | Path | Robot | None = None, profile: str | None = None,
                   algorithm: str | None = None, source: str = "raw",
                   speed: float = math.inf, rate_hz: float | None = None,
                   drive: str | None = None, method: str | None = None,
                   allow_truncated: bool = False,
                   progress: ProgressCallback | None = None, gui: bool = False,
                   preview: bool = False, viewer: Any = None,
                   plant_mass: float | None = None, plant_com: str | None = None
                   ) -> dict[str, Any]:
    """Replay a session file through the live pipeline into the pybullet plant.

    ``plant_mass`` (kg) / ``plant_com`` (``"X,Y,Z"``, m, F_p): the plant's true payload
    (:func:`cdpr.payload.plant_robot`); the bridge estimates it (:mod:`bridge.payload`).

    Parameters
    ----------
    path : str or Path
        The session (MCAP from ``live --record`` or from a replay).
    out : str or Path, optional
        Record the replay there (MCAP, metadata ``source = "replay"``).
    robot, profile, algorithm, method : optional
        Override the recorded robot (name, ``.toml`` path or Robot), washout profile,
        cueing algorithm and tension method.
    source : ``"raw"`` or ``"vehicle"``
        Re-decode ``/game/raw`` or use ``/vehicle/state``.
    speed : float
        Simulated seconds per wall second; ``math.inf``: as fast as it goes.
    rate_hz : float, optional
        Loop rate (default: the recorded one, else 1000 Hz); the plant advances 1 / rate
        per tick, its physics in sub-steps of at most :data:`bridge.rigs.PHYSICS_DT_S`.
    drive : str, optional
        The plant's winch drive model (:class:`replays.plant.PybulletRig` ``drive``).
    gui : bool
        Open pybullet's window on the plant (GUI instead of DIRECT; best with speed 1).
    allow_truncated : bool
        Replay a file whose writer was killed up to its last complete chunk.
    progress : callable, optional
        ``progress(sim_done_s, sim_total_s, wall_s)``, called every few ticks.
    preview : bool
        mpc only: the MPC sees the recorded future vehicle signal (its packets decoded
        up front, :class:`washout.mpc.Preview`); an upper bound, never live.
    viewer : replays.viewer.FoxgloveViewer, optional
        Serve the replay live to Foxglove (:func:`run_packets`).

    Returns
    -------
    dict
        See :func:`run_packets`; plus ``input``, ``out``, ``source``, ``robot``,
        ``profile``, ``algorithm``, ``method``, ``format``, ``duration_s`` (the recording's
        span of log times, s).

    Raises
    ------
    RecordingError
        The file cannot be read, or has no input for ``source`` (names the file).
    ValueError
        Bad options (source, speed, rate, robot, profile).
    """
    if source not in SOURCES:
        raise ValueError(f"--from must be raw or vehicle, got {source!r}")
    session = load_session(path, allow_truncated, vehicle=source == "vehicle")
    p = session.path
    meta = session.metadata
    if source == "raw" and not session.raw:
        vehicles = session.topics[VEHICLE_TOPIC]
        hint = (f"; it has {vehicles} /vehicle/state messages: use --from vehicle"
                if vehicles else "")
        raise RecordingError(f"{p}: no /game/raw messages to replay{hint}")
    if source == "vehicle" and not session.vehicle:
        raise RecordingError(f"{p}: no /vehicle/state messages to replay")
    rate = rate_hz if rate_hz is not None else _rate_from(meta, p)
    robot_obj, robot_label, robot_toml = resolve_robot(robot, meta)
    profile = profile or meta.get("profile") or "default"
    algorithm = algorithm or meta.get("algorithm") or "classical"
    method = method or meta.get("method") or DEFAULT_METHOD
    if source == "raw":
        fmt = meta.get("format") or session.raw_decoder or "auto"
        decoder: Any = make_decoder(fmt)
        packets = session.raw
    else:
        fmt, decoder, packets = "vehicle", VehicleStateDecoder(), session.vehicle
    metadata = _session_metadata(
        robot_label, robot_toml, profile, algorithm, method, rate, fmt, "replay",
        {"input": str(p), "input_source": source,
         "speed": "max" if math.isinf(speed) else f"{speed:g}",
         "input_version": meta.get("version", ""), "input_command_line":
         meta.get("command_line", "")})
    # a recorded park ends at the session's last message; the replay's e-stop comes at
    # its first tick at or after the recorded one: a little room to finish the same park
    t_end = session.t_last + (PARK_MARGIN_S if session.estops else 0.0)
    if preview and algorithm != "mpc":
        raise ValueError("--preview needs --algorithm mpc")
    if preview:
        metadata["preview"] = "recorded future"
    summary = run_packets(packets, robot_obj, decoder=decoder, t0=session.t_first,
                          t_end=t_end, profile=profile, algorithm=algorithm,
                          method=method, rate_hz=rate, speed=speed, estops=session.estops,
                          out=out, metadata=metadata, record_raw=source == "raw",
                          drive=drive, progress=progress, gui=gui,
                          preview=_preview(packets, fmt) if preview else None, viewer=viewer,
                          plant=plant_robot(robot_obj, plant_mass, plant_com))
    summary.update({"input": str(p), "out": None if out is None else str(out),
                    "source": source, "robot": robot_obj.name, "profile": str(profile),
                    "algorithm": algorithm, "method": method, "format": fmt,
                    "duration_s": session.t_last - session.t_first})
    return summary


# --------------------------------------------------------------------------- for people


def progress_printer(stream: TextIO | None = None, min_interval_s: float = 0.2
                     ) -> ProgressCallback:
    """A one-line progress display (``\\r``): percent, simulated time, speed-up."""
    out = stream if stream is not None else sys.stderr
    last = [-math.inf]

    def show(done: float, total: float, wall: float) -> None:
        now = time.monotonic()
        if now - last[0] < min_interval_s and done < total:
            return
        last[0] = now
        pct = 100.0 * done / total if total > 0 else 100.0
        rate = done / wall if wall > 0 else 0.0
        out.write(f"\rreplay {pct:5.1f} %  sim {done:7.2f} / {total:.2f} s  "
                  f"{rate:5.2f}x real time ")
        out.flush()

    return show


def format_replay(summary: dict[str, Any]) -> str:
    """The replay's own lines of the printed summary."""
    s = summary
    stage = "  ".join(f"{k} {v:.0f}" for k, v in s["stage_us"].items())
    lines = [
        f"cablesim replay of {s['input']} ({s['source']}, {s['format']}) on {s['robot']}, "
        f"profile {s['profile']}, {s['rate_hz']:g} Hz",
        f"  run       {s['ticks']} ticks, {s['sim_s']:.2f} s simulated in {s['wall_s']:.2f} s "
        f"wall = {s['speed_up']:.2f}x real time; final state {s['final_mode']}",
        f"  per tick  {stage} (us, main-thread CPU); CPU {s['cpu_s']['main']:.2f} s main + "
        f"{s['cpu_s']['other_threads']:.2f} s other threads = {s['cpu_speed_up']:.2f}x",
        f"  input     {s['packets']} packets, {s['decoded']} decoded, {s['ignored']} ignored, "
        f"{s['decode_errors']} malformed, {s['superseded']} superseded",
    ]
    if s.get("plant_tension_min_n") is not None:
        lines.append(f"  plant     tensions {s['plant_tension_min_n']:.1f} .. "
                     f"{s['plant_tension_max_n']:.1f} N; setpoints {s['tension_min_n']:.1f} .. "
                     f"{s['tension_max_n']:.1f} N, {s['infeasible_setpoints']} infeasible")
        err = s.get("plant_tension_error_n") or {}
        if err.get("rms") is not None:
            lines.append(f"  error     plant - setpoint tension RMS {err['rms']:.1f} N, p99 "
                         f"{err['p99']:.1f} N, max {err['max']:.1f} N; "
                         f"{s['plant_slack_ticks']} slack ticks, {s['plant_below_min_ticks']} "
                         f"below / {s['plant_above_max_ticks']} above the limits")
    if s.get("cable_speed_max") is not None:
        lines.append(f"  cables    setpoint speed max {s['cable_speed_max']:.3f} m/s, "
                     f"acceleration max {s['cable_accel_max']:.1f} m/s^2; shaper "
                     f"{s.get('shaper_actions', 0)} actions")
    if s.get("washout_us"):
        lines.append("  washout   " + "  ".join(f"{k} {v:.0f}"
                                                 for k, v in s["washout_us"].items()) + " (us)")
    rec = s.get("recorder")
    if rec:
        lines.append(f"  out       {rec['path']}: {rec['written']} messages, "
                     f"{rec['dropped']} dropped, {rec['errors']} errors")
    return "\n".join(lines)
