"""The session recorder: the loop's objects into one MCAP file, off the real-time loop.

:class:`McapRecorder` implements :class:`bridge.loop.Recorder`. ``record()`` only appends
``(topic, t, obj)`` to a bounded deque (an atomic ``append`` under the GIL, ~1 us: no
lock, no condition variable waking the writer per item; when the deque holds
``queue_size`` items the item is dropped and counted, the caller never blocks). A writer
thread takes the items off, converts them to JSON (:mod:`replays.schemas`, orjson),
registers each schema and channel on first use and writes the messages: log time = ``t``
(the tick's monotonic time) in ns, publish time = the game's time where known
(``VehicleState.t_game``), else the log time.

When the writer works. The writer shares the GIL with the real-time loop, and CPython
hands the GIL to a waiting thread only when the holder blocks or after the 5 ms switch
interval: a busy writer makes the loop's tick start up to 5 ms late (measured: 1149
deadline misses in 22k ticks with the first version of this recorder). With
``period_s`` (``cablesim live`` passes the loop period) the writer works in the loop's
idle time only: each tick's ``/loop/timing`` (its last item, logged at the tick's start
on ``time.monotonic``) wakes it, and it writes until ``t + period_s - idle_margin_s``,
then blocks until the next tick's end (6 misses in 22k ticks, 4 without recording).
Without ``period_s`` (replay, tests) it writes as items come, polling every ``poll_s``
and releasing the GIL every :data:`_YIELD_EVERY` items.

Derived in the writer thread (never in the loop):

* ``/tf/platform``: a ``foxglove.FrameTransform`` base -> platform per ``/washout/target``;
* ``/tf/plant``: base -> plant per ``/rig/state`` (the plant's true pose when the state has
  one, else the pose the rig reports; :func:`replays.schemas.rig_pose`);
* ``/scene/rig`` (with ``robot=``): a ``foxglove.SceneUpdate`` (:mod:`replays.scene`) at
  ``scene_rate_hz`` of log time (30 Hz: a 3D view needs no more): due when a
  ``/cdpr/setpoint`` arrives 1 / scene_rate_hz after the last scene, made from the latest
  setpoint, ``/washout/target`` and ``/rig/state`` (one tick older) at the setpoint's log
  time; with ``period_s`` when an idle window has room for it (~0.1-0.2 ms), at the
  latest three scene periods late.

Cost: the loop's per-tick topics (target, setpoint, rig state, timing) and their
``/tf/*`` are written column-wise (:mod:`replays.columns`): the writer appends each item
to a block (``block_items`` items: :data:`BLOCK_ITEMS`, :data:`LIVE_BLOCK_ITEMS` with
``period_s``), and a full block is gathered into one float array per topic, serialised
by one orjson call and framed into the chunk as MCAP Message records by a compiled
kernel that releases the GIL (replays; live keeps the per-message path: see
:data:`LIVE_BLOCK_ITEMS`); every other message (``/game/raw``, ``/vehicle/state``,
``/events``, ``/scene/rig``, objects of a shape the block's layout does not take) is
encoded here as before and copied in at its place, so the file is byte-identical to the
per-message path's (``block_items=0``: the converters, one ``struct.pack`` per message
into the chunk, :class:`_FastWriter`, byte-identical to mcap's own Writer). A finished
chunk is compressed (zstd level :data:`ZSTD_LEVEL`) and CRC'd in a compressor thread
with the GIL released, while the writer thread goes on with the next one. In a replay at
full speed the writer and the loop take turns at the GIL: the writer thread's GIL-held
time is what recording adds to the replay's (``tools/recorder_bench.py`` reports it and
the kernel's share: :attr:`as_dict` ``splice_s``).

The file is chunked (zstd, ~1 MiB chunks) and written without a user-space buffer: each
complete chunk is in the file as soon as it is compressed (the writer thread writes it at
its next batch of items, or waits for it before any other record), and a chunk is
finished (its block written first) at the latest ``flush_interval_s`` after its first
message. A file whose writer died (``kill -9``, power loss) therefore has everything up
to its last complete chunk (less the one being compressed, ~1.5 ms of work, and in a
replay the block being filled: ~0.25 s of log time, ~10 ms of work), readable with the
non-seeking reader (:func:`read_session` with ``allow_truncated=True``). The metadata
record ``cablesim`` (robot, washout profile, software version, command line) is written
at the start; ``close()`` adds ``cablesim.stats`` and the summary/footer.

Objects handed to ``record()`` are converted later, in the writer thread: they must not
be mutated afterwards (the loop's objects are frozen dataclasses of fresh arrays).
"""

from __future__ import annotations

import json
import os
import struct
import sys
import threading
import time
import zlib
from array import array
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
import orjson
import zstandard
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Chunk, ChunkIndex, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from replays.columns import TF_OF, Splicer
from replays.mcap_scan import ScanError, scan
from replays.schemas import (
    CONVERTERS,
    SCENE_TOPIC,
    TF_PLANT_TOPIC,
    TF_TOPIC,
    dumps,
    encode,
    frame_transform_json,
    plant_transform_json,
    rig_pose,
    schema_for,
)

if TYPE_CHECKING:
    from cdpr.robot import Robot

METADATA_NAME = "cablesim"
STATS_METADATA_NAME = "cablesim.stats"
PROFILE = ""
LIBRARY = "cablesim replays.recorder"
_YIELD_EVERY = 16  # the writer thread releases the GIL at least this often (items)
ZSTD_LEVEL = 1
"""zstd level of the chunks. Measured on 10 s of a 1 kHz DiRT replay's chunks (33.5 MB of
JSON): level 1 9.5 MB in 10.6 us per tick, level 3 (zstandard's default) 10.5 MB in 21 us,
level 6 9.9 MB in 50 us: on this JSON level 1 is both the smallest and the fastest."""
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, seq, log, pub
_OPCODE_MESSAGE = 0x05
_OPCODE_MESSAGE_INDEX = 0x07
_INDEX_HEAD = struct.Struct("<HI")  # channel id, records length in bytes
_LITTLE_ENDIAN = sys.byteorder == "little" and array("Q").itemsize == 8
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time
TARGET_TOPIC, SETPOINT_TOPIC = "/washout/target", "/cdpr/setpoint"
RIG_STATE_TOPIC, TIMING_TOPIC = "/rig/state", "/loop/timing"
_CONVERT_TARGET, _CONVERT_SETPOINT = CONVERTERS[TARGET_TOPIC], CONVERTERS[SETPOINT_TOPIC]
_CONVERT_RIG_STATE = CONVERTERS[RIG_STATE_TOPIC]
_COLUMN_TOPICS = (TARGET_TOPIC, SETPOINT_TOPIC, RIG_STATE_TOPIC, TIMING_TOPIC)
"""The column-encoded topics, by slot (:mod:`replays.columns`)."""
_TF_MAKERS = {TF_TOPIC: frame_transform_json, TF_PLANT_TOPIC: plant_transform_json}
BLOCK_ITEMS = 1024
"""Items per column block without ``period_s`` (a replay: ~250 ticks of the loop's four
per-tick topics): the block's fixed costs (~40 numpy and orjson calls, the kernel calls)
spread over 1024 items. Measured writer thread, us per tick (tools/recorder_bench.py, 5 s
of DiRT, one run): per message 53, blocks of 256 47, 1024 29, 2048 34."""
LIVE_BLOCK_ITEMS = 0
"""Items per column block with ``period_s`` (``cablesim live``): none, the per-message
path. Live, the writer works in the loop's idle windows only and the loop does not wait
for it; a block's GIL-held gathering and orjson call (~0.1-0.2 ms for 8 ticks) is one
burst where the loop may want the GIL, and measured ``make demo`` deadline misses (one
run each, loaded box, ~22k ticks): per message 247 and 254, blocks of 8 items 661, of 32
385 and 605. With ``block_items`` given, a full block is written at the start of an idle
window."""


class RecordingError(Exception):
    """A session file that cannot be read (names the file)."""


class _RawFile:
    """An unbuffered binary file with the stream interface mcap's Writer uses.

    ``Writer`` wraps raw files in a ``BufferedWriter``, whose buffer a ``kill -9`` loses;
    the writer already hands over whole records (a chunk, its indexes), so write through.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._file = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by close()
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        n = len(view)
        while view:
            k = self._file.write(view)
            if k is None:  # pragma: no cover - non-blocking files only
                continue
            view = view[k:]
        self._pos += n
        return n

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex whose entries (log time, offset) are kept flat in an
    ``array('Q')`` and written with one ``tobytes()`` (the base class keeps a list of
    tuples and makes two calls per entry: ~20k for a 1 MiB chunk, milliseconds holding
    the GIL). ``records`` is filled only when read."""

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.flat = array("Q")

    def write(self, stream: Any) -> None:
        flat = self.flat
        stream.start_record(_OPCODE_MESSAGE_INDEX)
        stream.write(_INDEX_HEAD.pack(self.channel_id, 8 * len(flat)))
        if _LITTLE_ENDIAN:
            stream.write(flat.tobytes())
        else:  # pragma: no cover - big-endian machines
            stream.write(struct.pack(f"<{len(flat)}Q", *flat))
        stream.finish_record()


class _FastWriter(Writer):
    """mcap's :class:`~mcap.writer.Writer`, cheaper where the recorder's thread spends
    its time (it shares the GIL with the 1 kHz loop), writing the same bytes.

    * ``add_message``: the record header in one ``struct.pack`` and the (log time,
      offset) index entry, instead of a ``Message`` dataclass written field by field;
      the base class's statistics and chunk times are folded in from the index arrays
      when the chunk ends (:meth:`_fold`), not per message;
    * chunk end: one reused ``ZstdCompressor`` of level ``zstd_level`` (default
      :data:`ZSTD_LEVEL`; ``zstandard.compress``, which mcap calls, builds a compressor
      per call and holds the GIL for it: ~4 ms stalls of the loop measured), run with
      the CRC in a compressor thread while the caller goes on; the chunk is written by
      :meth:`complete` (at the next chunk's end, before any record written straight to
      the file, or when the caller sees :attr:`compressed`), and
      :class:`_MessageIndex`.

    Uses the base class's private attributes (``_Writer__*``); if an mcap version renames
    them, :attr:`fast` is False and the base methods run. tests/test_recorder.py checks
    that the files are byte-identical to mcap's.
    """

    def __init__(self, output: Any, *, zstd_level: int | None = None, **kwargs: Any) -> None:
        super().__init__(output, **kwargs)
        names = ("statistics", "chunk_builder", "chunk_size", "compression", "flush",
                 "stream", "record_builder", "index_types", "enable_crcs", "chunk_indices")
        got = {n: getattr(self, f"_Writer__{n}", None) for n in names}
        cb = got["chunk_builder"]
        self.fast = (None not in got.values()
                     and all(hasattr(cb, a) for a in (
                         "message_indices", "num_messages", "message_start_time",
                         "message_end_time", "record_writer", "reset", "end"))
                     and hasattr(getattr(cb, "record_writer", None), "_buffer")
                     and hasattr(got["statistics"], "channel_message_counts"))
        self._stats = got["statistics"]
        self._chunk = cb
        self._chunk_limit = got["chunk_size"]
        self._flats: dict[int, array[int]] = {}  # this chunk's (log time, offset) per channel
        level = ZSTD_LEVEL if zstd_level is None else zstd_level
        self._zstd = zstandard.ZstdCompressor(level=level)
        self._compressor: ThreadPoolExecutor | None = None  # started by the first chunk
        self.compress_cpu_s = 0.0  # CPU time of the compressor thread, s
        self._in_flight: tuple[Future[tuple[bytes, int]], tuple[Any, ...]] | None = None

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        if not self.fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        buf = self._chunk.record_writer._buffer
        offset = buf.tell()
        n = len(data)
        buf.write(_MESSAGE_HEADER.pack(_OPCODE_MESSAGE, _MESSAGE_FIXED + n, channel_id,
                                       sequence, log_time, publish_time))
        buf.write(data)
        flat = self._flats.get(channel_id)
        if flat is None:  # as the base class: an index per channel and chunk, in order
            flat = self._flats[channel_id] = array("Q")
        flat.append(log_time)
        flat.append(offset)
        if offset + 31 + n > self._chunk_limit:
            self._Writer__finalize_chunk()

    def chunk_tell(self) -> int:
        """Bytes in the unfinished chunk (the next record's offset in it)."""
        return int(self._chunk.record_writer._buffer.tell())

    @property
    def chunk_limit(self) -> int:
        """The chunk size: a chunk ends after the message that ends past it."""
        return int(self._chunk_limit)

    def add_records(self, data: Any, index: Any, counts: Any, channels: Any) -> None:
        """Message records framed by :func:`replays.columns.splice_kernel` into the chunk:
        ``data`` (uint8), and per channel of ``channels`` (in order of first message)
        its ``counts[channel]`` (log time, chunk offset) pairs ``index[channel]``."""
        self._chunk.record_writer._buffer.write(data)
        flats = self._flats
        for channel_id in channels.tolist():
            flat = flats.get(channel_id)
            if flat is None:
                flat = flats[channel_id] = array("Q")
            pairs = index[channel_id, :counts[channel_id]]
            if _LITTLE_ENDIAN:
                flat.frombytes(pairs.tobytes())
            else:  # pragma: no cover - big-endian machines
                flat.extend(pairs.ravel().tolist())

    def end_chunk(self) -> None:
        """Finish the chunk (it is full)."""
        self._Writer__finalize_chunk()

    @property
    def pending(self) -> bool:
        """Messages are waiting in the unfinished chunk."""
        return bool(self._flats) if self.fast else self._chunk.num_messages > 0

    def _fold(self) -> None:
        """The chunk's messages into the chunk builder and the statistics (counts, time
        spans: what the base class updates per message), from the per-channel indexes."""
        cb, st = self._chunk, self._stats
        counts = st.channel_message_counts
        total, lo, hi = 0, None, None
        for channel_id, flat in self._flats.items():
            n = len(flat) // 2
            counts[channel_id] += n
            total += n
            times = flat[0::2]
            a, b = min(times), max(times)
            lo = a if lo is None or a < lo else lo
            hi = b if hi is None or b > hi else hi
            index = cb.message_indices[channel_id] = _MessageIndex(channel_id)
            index.flat = flat
        self._flats = {}
        if not total:
            return
        assert lo is not None and hi is not None
        if st.message_count == 0 or lo < st.message_start_time:
            st.message_start_time = lo
        if hi > st.message_end_time:
            st.message_end_time = hi
        st.message_count += total
        cb.num_messages += total
        cb.message_start_time, cb.message_end_time = lo, hi

    def _Writer__finalize_chunk(self) -> None:  # noqa: N802 - overrides the private method
        if self.fast:
            self._fold()
        if not self.fast or self._Writer__compression != CompressionType.ZSTD:
            Writer._Writer__finalize_chunk(self)  # type: ignore[attr-defined]
            return
        cb = self._chunk
        if cb.num_messages == 0:
            return
        self._stats.chunk_count += 1
        data = cb.end()
        chunk = (len(data), cb.message_start_time, cb.message_end_time,
                 dict(cb.message_indices))
        if self._compressor is None:
            self._compressor = ThreadPoolExecutor(1, thread_name_prefix="mcap-zstd")
        job = self._compressor.submit(self._compress, data)
        cb.reset()
        self.complete()  # the chunk before this one: the file keeps their order
        self._in_flight = (job, chunk)

    def _compress(self, data: bytes) -> tuple[bytes, int]:
        """A chunk's zstd bytes and CRC (the compressor thread: both release the GIL)."""
        started = time.thread_time()
        out = self._zstd.compress(data), zlib.crc32(data) if self._Writer__enable_crcs else 0
        self.compress_cpu_s += time.thread_time() - started
        return out

    def shutdown(self) -> None:
        """Stop the compressor thread (idempotent; :meth:`finish` does)."""
        if self._compressor is not None:
            self._compressor.shutdown(wait=True)
            self._compressor = None

    @property
    def compressed(self) -> bool:
        """The chunk in the compressor thread, if any, is done (:meth:`complete` writes
        it without waiting)."""
        return self._in_flight is not None and self._in_flight[0].done()

    def complete(self) -> None:
        """Write the chunk the compressor thread has (waiting for it): its Chunk record,
        message indexes and chunk index, as mcap's Writer writes them."""
        if self._in_flight is None:
            return
        job, (size, start_time, end_time, indices) = self._in_flight
        self._in_flight = None
        compressed, crc = job.result()
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=start_time,
                      message_end_time=end_time, uncompressed_crc=crc,
                      uncompressed_size=size)
        builder = self._Writer__record_builder
        stream = self._Writer__stream
        self._Writer__flush()
        chunk_start_offset = stream.tell()
        chunk.write(builder)
        chunk_index = ChunkIndex(
            message_start_time=start_time, message_end_time=end_time,
            chunk_start_offset=chunk_start_offset, chunk_length=builder.count,
            message_index_offsets={}, message_index_length=0, compression="zstd",
            compressed_size=len(compressed), uncompressed_size=size)
        self._Writer__flush()
        index_start = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for channel_id, index in indices.items():
                chunk_index.message_index_offsets[channel_id] = index_start + builder.count
                index.write(builder)
        chunk_index.message_index_length = builder.count
        self._Writer__flush()
        self._Writer__chunk_indices.append(chunk_index)

    # the records written straight to the stream come after the chunk in compression
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.complete()
        super().add_metadata(name, data)

    def add_attachment(self, *args: Any, **kwargs: Any) -> None:
        self.complete()
        super().add_attachment(*args, **kwargs)

    def flush(self) -> None:
        self._Writer__finalize_chunk()
        self.complete()
        super().flush()

    def finish(self) -> None:
        try:
            self._Writer__finalize_chunk()
            self.complete()
            super().finish()
        finally:
            self.shutdown()


class McapRecorder:
    """Records the loop's objects to an MCAP file without blocking the loop.

    Parameters
    ----------
    path : str or Path
        The session file (created or truncated).
    metadata : dict of str to str
        The ``cablesim`` metadata record: robot, washout profile, software version,
        command line... (values converted with ``str``).
    queue_size : int
        Capacity of the deque between ``record()`` and the writer thread; when it is
        full, ``record()`` drops the item and counts it in :attr:`dropped`.
    chunk_size : int
        Uncompressed chunk size, bytes (chunks are zstd-compressed).
    flush_interval_s : float
        A chunk is finished at the latest this long after the last one (crash safety
        at low message rates); 0 or less: only by size.
    decoder : str, optional
        Decoder name of the ``/game/raw`` payloads (channel metadata, and each message's
        ``decoder`` unless the packet has a ``decoder`` attribute).
    frame_transforms : bool
        Also write the ``foxglove.FrameTransform`` of ``/tf/platform`` (per target) and
        ``/tf/plant`` (per rig state).
    robot : Robot, optional
        Draw the rig on ``/scene/rig`` (``foxglove.SceneUpdate``); None: no scene.
    scene_rate_hz : float
        Scenes per second of log time.
    poll_s : float
        How long the writer thread sleeps when it has nothing to do, s.
    period_s : float, optional
        The real-time loop's period, s. Given (``cablesim live`` does), the writer works
        in the loop's idle time only: each ``/loop/timing`` item (the last of a tick,
        logged at the tick's start ``t`` on ``time.monotonic``) wakes it, and it writes
        until ``t + period_s - idle_margin_s``, then waits for the next tick's end; so
        the two threads do not fight over the GIL (a waiting thread gets it only after
        the 5 ms switch interval: five missed ticks). When the queue is more than half
        full it also writes a few items past that time (progress before drops).
    idle_margin_s : float
        How long before the next tick's deadline the writer stops, s. The loop wakes
        ``spin_s`` (0.2 ms) before its deadline and spins until it: a writer still busy
        when the loop wakes delays only the spin, so the tick starts on time as long as
        the writer's last item ends within ``spin_s - idle_margin_s`` of its stop time.
    block_items : int, optional
        Items per column block (:mod:`replays.columns`); 0: every message by the
        per-message path. None: :data:`BLOCK_ITEMS`, or :data:`LIVE_BLOCK_ITEMS` with
        ``period_s``. A subclass with its own :meth:`_add` (the viewer's sink) writes
        per message. An attached :attr:`viewer` gets each message when its block is
        written (a block's time later).

    Attributes
    ----------
    written : int
        Messages written from ``record()`` items (derived ones not included).
    transforms, scenes : int
        Derived ``/tf/*`` and ``/scene/rig`` messages written.
    errors : int
        Items that could not be converted (the last message is in :attr:`last_error`).
    """

    def __init__(self, path: str | os.PathLike[str], metadata: dict[str, str] | None = None,
                 queue_size: int = 20000, *, chunk_size: int = 1 << 20,
                 flush_interval_s: float = 1.0, decoder: str | None = None,
                 frame_transforms: bool = True, robot: Robot | None = None,
                 scene_rate_hz: float = 30.0, poll_s: float = 0.002,
                 period_s: float | None = None, idle_margin_s: float = 1e-4,
                 block_items: int | None = None) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        if block_items is None:
            block_items = BLOCK_ITEMS if period_s is None else LIVE_BLOCK_ITEMS
        if block_items < 0:
            raise ValueError(f"block_items must be >= 0, got {block_items}")
        if not scene_rate_hz > 0.0:
            raise ValueError(f"scene_rate_hz must be > 0, got {scene_rate_hz}")
        self.path = Path(path)
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self.queue_size = int(queue_size)
        self.chunk_size = int(chunk_size)
        self.flush_interval_s = float(flush_interval_s)
        self.decoder = decoder
        self.frame_transforms = frame_transforms
        self.robot = robot
        self.scene_period_ns = round(1e9 / scene_rate_hz)
        self.poll_s = float(poll_s)
        if period_s is not None and not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = None if period_s is None else float(period_s)
        self.idle_margin_s = float(idle_margin_s)
        self._tick = threading.Event()
        self._tick_t = -1.0
        self.late_windows = 0  # scheduled mode: windows that had already ended on waking
        self.overruns = 0  # ... that the writer overran by more than 0.1 ms
        self.overrun_max_s = 0.0
        self.writer_cpu_s = 0.0  # the writer thread's CPU time, s (set when it ends)
        self.written = 0
        self._dropped_caller = 0  # each counter has one writing thread
        self._dropped_writer = 0
        self.errors = 0
        self.transforms = 0
        self.scenes = 0
        self.last_error = ""
        self.failed: BaseException | None = None
        self._queue: deque[tuple[str, float, object]] = deque()
        self._closing = False
        self._closed = threading.Event()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._hot: dict[str, Any] = {  # topic -> its writer (the others: _write)
            TARGET_TOPIC: self._write_target, SETPOINT_TOPIC: self._write_setpoint,
            RIG_STATE_TOPIC: self._write_rig_state,
            TIMING_TOPIC: partial(self._encoded, TIMING_TOPIC, CONVERTERS[TIMING_TOPIC])}
        self._target: Any = None
        self._rig_state: Any = None
        self._next_scene_ns = 0
        self._setpoint: Any = None
        self._setpoint_ns = 0
        self._scene_due = False
        self._scene_cost_s = 3e-4  # running estimate, s: a scene waits for a window this long
        self._frame_json: bytes | None = None
        self.viewer: Any = None  # a replays.viewer.FoxgloveViewer: offered every message
        self._file = _RawFile(self.path)
        try:
            self._writer = _FastWriter(self._file, chunk_size=self.chunk_size,
                                       compression=CompressionType.ZSTD)
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._writer.add_metadata(METADATA_NAME, self.metadata)
        except BaseException:
            self._file.close()
            raise
        # column-wise blocks (replays.columns): with mcap's internals we know, and only
        # where every message goes into this file (a subclass's own _add: per message)
        self.block_items = int(block_items)
        # with period_s a full block waits for the start of the next idle window (its
        # GIL-held gathering there, not at whatever item fills it late in a window);
        # items past 4 blocks are written at once (a loop that stopped ticking)
        self._fill_limit = self.block_items * (1 if period_s is None else 4)
        self._columns_on = (self.block_items > 0 and self._writer.fast
                            and type(self)._add is McapRecorder._add)
        self._splicer = Splicer(self._channel, frame_transforms) if self._columns_on else None
        self._order: list[int] = []  # the block: slot per item (-1: a message in _raw)
        self._raw: list[tuple[int, int, int, bytes]] = []
        self._col_ts: list[list[float]] = [[] for _ in _COLUMN_TOPICS]
        self._col_objs: list[list[Any]] = [[] for _ in _COLUMN_TOPICS]
        self._seq = np.zeros(16, np.int64)  # next sequence per channel id (column mode)
        self._topic_of: dict[int, str] = {}
        self._put = self._pend if self._columns_on else self._add
        if self._columns_on:
            self._hot = {TARGET_TOPIC: self._col_target, SETPOINT_TOPIC: self._col_setpoint,
                         RIG_STATE_TOPIC: self._col_rig_state, TIMING_TOPIC: self._col_timing}
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ caller side

    def record(self, topic: str, t: float, obj: object) -> None:
        """Queue one object for writing; never blocks (full queue or closed: dropped).

        Parameters
        ----------
        topic : str
            ``/game/raw``, ``/vehicle/state``, ... (:data:`replays.schemas.SCHEMAS`).
        t : float
            The tick's monotonic time, s (the message's log time).
        obj : object
            The topic's object; not to be mutated afterwards.
        """
        q = self._queue
        if self._closing or len(q) >= self.queue_size:
            self._dropped_caller += 1
            return
        q.append((topic, t, obj))
        if topic == "/loop/timing" and self.period_s is not None:
            self._tick_t = t
            self._tick.set()

    @property
    def queued(self) -> int:
        """Items waiting for the writer thread."""
        return len(self._queue)

    @property
    def dropped(self) -> int:
        """Items dropped: queue full, recorder closed, or the file failed."""
        return self._dropped_caller + self._dropped_writer

    @property
    def closed(self) -> bool:
        """The file is finished (or the writer thread has ended)."""
        return self._closed.is_set()

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (complete records only)."""
        return self._file.tell()

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready statistics."""
        return {"path": str(self.path), "written": self.written, "dropped": self.dropped,
                "errors": self.errors, "transforms": self.transforms, "scenes": self.scenes,
                "queued": len(self._queue), "queue_size": self.queue_size,
                "bytes": self.bytes_written, "closed": self.closed,
                "late_windows": self.late_windows, "overruns": self.overruns,
                "overrun_max_us": round(self.overrun_max_s * 1e6, 1),
                "writer_cpu_s": self.writer_cpu_s,
                "compress_cpu_s": self._writer.compress_cpu_s,
                "splice_s": 0.0 if self._splicer is None else self._splicer.splice_s,
                "blocks": 0 if self._splicer is None else self._splicer.blocks,
                "failed": None if self.failed is None else repr(self.failed),
                "last_error": self.last_error}

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued, then the summary and footer; idempotent.

        Safe from a signal-triggered path: it only sets a flag and joins the writer
        thread (which does all the file work), at most ``timeout`` s.

        Parameters
        ----------
        timeout : float
            Longest wait for the writer thread, s.
        """
        self._closing = True
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"McapRecorder({str(self.path)!r}, written={self.written}, "
                f"dropped={self.dropped}, closed={self.closed})")

    # ------------------------------------------------------------------ writer thread

    def _channel(self, topic: str) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is None:
            name, schema = schema_for(topic)
            schema_id = self._schemas.get(name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode())
                self._schemas[name] = schema_id
            meta = {"decoder": self.decoder} if topic == "/game/raw" and self.decoder else {}
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id, metadata=meta)
            self._channels[topic] = channel_id
            self._sequence[channel_id] = 0
            self._topic_of[channel_id] = topic
            if channel_id >= self._seq.shape[0]:
                self._seq = np.concatenate([self._seq, np.zeros(channel_id + 16, np.int64)])
        return channel_id

    def _add(self, topic: str, log_ns: int, publish_ns: int, data: bytes) -> None:
        """One message into the chunk (and to the viewer): every message of the file."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channel(topic)
        seq = self._sequence[channel]
        self._sequence[channel] = seq + 1
        self._writer.add_message(channel, log_ns, data, publish_ns, seq)
        if self.viewer is not None:
            self.viewer.offer(topic, log_ns, data)

    def _failed_item(self, topic: str, exc: Exception) -> None:
        """An object that cannot be converted: counted, the recording goes on."""
        self.errors += 1
        self.last_error = f"{topic}: {type(exc).__name__}: {exc}"

    def _write(self, topic: str, t: float, obj: object) -> None:
        hot = self._hot.get(topic)
        if hot is not None:  # the loop's per-tick topics: one call each
            hot(t, obj)
            return
        try:
            log_ns = max(int(t * 1e9), 0)
            data = encode(topic, obj, self.decoder)
        except Exception as exc:  # a bad object must not stop the recording
            self._failed_item(topic, exc)
            return
        publish_ns = log_ns
        if topic == "/vehicle/state":
            t_game = getattr(obj, "t_game", None)
            if t_game is not None and 0.0 <= t_game < 1.8e10:
                publish_ns = int(t_game * 1e9)
        self._put(topic, log_ns, publish_ns, data)
        self.written += 1

    def _encoded(self, topic: str, convert: Any, t: float, obj: object) -> int | None:
        """Write one object of a per-tick topic (``convert``: its converter); returns its
        log time, ns (None: it could not be converted, counted)."""
        try:
            log_ns = max(int(t * 1e9), 0)
            data = dumps(convert(obj, None))
        except Exception as exc:
            self._failed_item(topic, exc)
            return None
        self._put(topic, log_ns, log_ns, data)
        self.written += 1
        return log_ns

    def _write_target(self, t: float, obj: Any) -> None:
        """``/washout/target`` and its ``/tf/platform``."""
        log_ns = self._encoded(TARGET_TOPIC, _CONVERT_TARGET, t, obj)
        if log_ns is not None:
            self._target = obj
            if self.frame_transforms:
                self._derived(TF_TOPIC, log_ns, frame_transform_json, obj)

    def _write_rig_state(self, t: float, obj: Any) -> None:
        """``/rig/state`` and its ``/tf/plant``."""
        log_ns = self._encoded(RIG_STATE_TOPIC, _CONVERT_RIG_STATE, t, obj)
        if log_ns is not None:
            self._rig_state = obj
            if self.frame_transforms:
                self._derived(TF_PLANT_TOPIC, log_ns, plant_transform_json, obj)

    def _write_setpoint(self, t: float, obj: Any) -> None:
        """``/cdpr/setpoint``; with a robot, a ``/scene/rig`` when one is due."""
        log_ns = self._encoded(SETPOINT_TOPIC, _CONVERT_SETPOINT, t, obj)
        if log_ns is not None and self.robot is not None:
            self._setpoint, self._setpoint_ns = obj, log_ns
            if log_ns >= self._next_scene_ns:
                self._scene_due = True
                if self.period_s is None or self._closing:  # else: when the window allows
                    self._scene()

    def _derived(self, topic: str, log_ns: int, make: Any, obj: object) -> None:
        try:
            data = make(log_ns, obj)
        except Exception as exc:
            self._failed_item(topic, exc)
            return
        if data is not None:
            self._put(topic, log_ns, log_ns, data)
            self.transforms += 1

    # ------------------------------------------------------------ column-wise blocks

    def _pend(self, topic: str, log_ns: int, publish_ns: int, data: bytes) -> None:
        """Column mode's :meth:`_add`: a message encoded here, into the block's order."""
        channel = self._channels.get(topic)
        if channel is None:  # a new channel: its record where the per-message path has it
            self._direct(self._add, topic, log_ns, publish_ns, data)
            return
        self._raw.append((channel, log_ns, publish_ns, data))
        order = self._order
        order.append(-1)
        if len(order) >= self._fill_limit:
            self._splice()

    def _col_target(self, t: float, obj: Any) -> None:
        channels = self._channels
        if TARGET_TOPIC not in channels or (self.frame_transforms
                                            and TF_TOPIC not in channels):
            self._direct(self._write_target, t, obj)  # until both channels are there
            return
        self._target = obj
        self._col_add(0, t, obj)

    def _col_setpoint(self, t: float, obj: Any) -> None:
        if SETPOINT_TOPIC not in self._channels:
            self._direct(self._write_setpoint, t, obj)
            return
        self._col_add(1, t, obj)
        if self.robot is not None:
            try:
                log_ns = max(int(t * 1e9), 0)
            except (ValueError, OverflowError, TypeError):
                log_ns = None  # the block's per-message path counts the error
            if log_ns is not None:
                self._setpoint, self._setpoint_ns = obj, log_ns
                if log_ns >= self._next_scene_ns:
                    self._scene_due = True
                    if self.period_s is None or self._closing:
                        self._scene()

    def _col_rig_state(self, t: float, obj: Any) -> None:
        channels = self._channels
        if RIG_STATE_TOPIC not in channels or (self.frame_transforms
                                               and TF_PLANT_TOPIC not in channels):
            self._direct(self._write_rig_state, t, obj)
            return
        self._rig_state = obj
        self._col_add(2, t, obj)

    def _col_timing(self, t: float, obj: Any) -> None:
        if TIMING_TOPIC not in self._channels:
            self._direct(self._write_timing, t, obj)
            return
        self._col_add(3, t, obj)

    def _col_add(self, slot: int, t: float, obj: Any) -> None:
        """Queue one object of a per-tick topic (``slot``) in the block; a full block is
        spliced."""
        self._col_ts[slot].append(t)
        self._col_objs[slot].append(obj)
        order = self._order
        order.append(slot)
        if len(order) >= self._fill_limit:
            self._splice()

    def _write_timing(self, t: float, obj: Any) -> None:
        self._encoded(TIMING_TOPIC, CONVERTERS[TIMING_TOPIC], t, obj)

    def _direct(self, write: Any, *args: Any) -> None:
        """Column mode: the block so far, then one item by the per-message path (the
        first of a topic: the channel's records come right before its first message,
        where the per-message path writes them, so the files are the same)."""
        self._splice()
        sequence, seq = self._sequence, self._seq
        for channel, _ in sequence.items():
            sequence[channel] = int(seq[channel])
        self._put = self._add
        try:
            write(*args)
        finally:
            self._put = self._pend
            if self._seq.shape[0] <= max(self._channels.values(), default=0):
                self._channel_room()
            for channel, n in self._sequence.items():
                self._seq[channel] = n

    def _one_by_one(self, slot: int, t: float, obj: Any) -> list[tuple[int, int, int, bytes]]:
        """The messages of one object of a column topic by the per-message converters
        (a block that does not fit one layout): as :meth:`_encoded` and
        :meth:`_derived` make them, errors counted the same."""
        topic = _COLUMN_TOPICS[slot]
        try:
            log_ns = max(int(t * 1e9), 0)
            data = dumps(CONVERTERS[topic](obj, None))
        except Exception as exc:
            self._failed_item(topic, exc)
            return []
        out = [(self._channel(topic), log_ns, log_ns, data)]
        self.written += 1
        tf_topic = TF_OF.get(topic)
        if tf_topic is not None and self.frame_transforms:
            try:
                tf = _TF_MAKERS[tf_topic](log_ns, obj)
            except Exception as exc:
                self._failed_item(tf_topic, exc)
                tf = None
            if tf is not None:
                out.append((self._channel(tf_topic), log_ns, log_ns, tf))
                self.transforms += 1
        return out

    def _splice(self) -> None:
        """Write the block (:mod:`replays.columns`): gather each topic's columns, then
        one orjson call and the splice kernel into the chunk; every message in its
        arrival order."""
        order_list, raw = self._order, self._raw
        if not order_list:
            return
        self._order, self._raw = [], []
        splicer = self._splicer
        assert splicer is not None
        blocks: list[Any] = []
        slot_of = [-1] * len(_COLUMN_TOPICS)
        unfit: list[int] = []
        for k in range(len(_COLUMN_TOPICS)):
            objs = self._col_objs[k]
            if not objs:
                continue
            ts = self._col_ts[k]
            try:
                block = splicer.gather(_COLUMN_TOPICS[k], ts, objs)
            except Exception:  # UnfitError, or a conversion numpy refuses
                unfit.append(k)
                continue
            slot_of[k] = len(blocks)
            blocks.append(block)
            self.written += len(objs)
            if len(block[0].programs) > 1:
                self.transforms += int(block[3][1::2].sum())
        order = np.array(order_list, np.int64)
        rows = np.empty(order.shape[0], np.int64)
        for k in range(-1, len(_COLUMN_TOPICS)):
            mask = order == k
            rows[mask] = np.arange(int(mask.sum()))
        if unfit:  # those topics' objects one by one, at their places in the order
            raw = list(raw)
            slots_l, rows_l = [], []
            for k, r in zip(order.tolist(), rows.tolist(), strict=True):
                if k >= 0 and k in unfit:
                    for msg in self._one_by_one(k, self._col_ts[k][r], self._col_objs[k][r]):
                        slots_l.append(-1)
                        rows_l.append(len(raw))
                        raw.append(msg)
                else:
                    slots_l.append(k if k < 0 else slot_of[k])
                    rows_l.append(r)
            pairs = np.array([slots_l, rows_l], np.int64).T.copy()
        else:
            mapped = np.array([*slot_of, -1], np.int64)  # index -1: a raw message
            pairs = np.stack([mapped[order], rows], axis=1)
        for k in range(len(_COLUMN_TOPICS)):
            self._col_ts[k] = []
            self._col_objs[k] = []
        if self._seq.shape[0] <= max(self._channels.values(), default=0):
            self._channel_room()
        viewer = self.viewer
        offer = None
        if viewer is not None and getattr(viewer, "subscriptions", 1):
            offer = self._offer
        splicer.splice(blocks, pairs.reshape(-1, 2), raw, self._seq, self._writer, offer)

    def _channel_room(self) -> None:
        need = max(self._channels.values(), default=0) + 16
        self._seq = np.concatenate([self._seq, np.zeros(need, np.int64)])

    def _offer(self, out: Any, messages: Any) -> None:
        """Each record the kernel wrote to the viewer (its data sliced out)."""
        offer, topic_of = self.viewer.offer, self._topic_of
        for channel, log_ns, at, n in messages.tolist():
            offer(topic_of[channel], log_ns, out[at + 31:at + 31 + n].tobytes())

    def warm_up(self) -> None:
        """Import the scene module and serialise the static frame entity now, before the
        loop starts (:mod:`bridge.warmup`): done by the writer thread on the first scene,
        the import held the GIL ~40 ms (180 ms seen in a loaded demo) in the loop's
        first ticks."""
        if self.robot is not None:
            self._frame_fragment(0)
        if self._splicer is not None:
            self._splicer.warm_up()

    def _frame_fragment(self, log_ns: int) -> Any:
        """The static ``frame`` entity, serialised once; only its timestamp changes."""
        from replays.scene import frame_entity, stamp

        if self._frame_json is None:
            assert self.robot is not None
            entity = frame_entity(self.robot, 0)
            del entity["timestamp"]
            self._frame_json = dumps(entity)
        frame = self._frame_json
        fragment = getattr(orjson, "Fragment", None)
        if fragment is None:  # orjson < 3.9: the dict
            return dict(orjson.loads(frame), timestamp=stamp(log_ns))
        return fragment(b'{"timestamp":' + dumps(stamp(log_ns)) + b"," + frame[1:])

    def _scene(self) -> None:
        """The ``/scene/rig`` message of the latest target, setpoint and rig state, at
        the setpoint's log time."""
        from replays.scene import scene_update

        self._scene_due = False
        target, setpoint, log_ns = self._target, self._setpoint, self._setpoint_ns
        if target is None or setpoint is None or self.robot is None:
            return
        self._next_scene_ns = log_ns + self.scene_period_ns
        started = time.perf_counter()
        try:
            plant = None
            state = self._rig_state
            if state is not None:
                pose = rig_pose(state)
                if pose is not None:
                    plant = (pose[0], pose[1], getattr(state, "tensions", None))
            msg = scene_update(self.robot, log_ns, target.position, target.rpy,
                               getattr(setpoint, "tensions", None), plant,
                               self._frame_fragment(log_ns))
            data = dumps(msg)
        except Exception as exc:
            self.errors += 1
            self.last_error = f"{SCENE_TOPIC}: {type(exc).__name__}: {exc}"
            return
        self._put(SCENE_TOPIC, log_ns, log_ns, data)
        self.scenes += 1
        cost = time.perf_counter() - started
        self._scene_cost_s = max(0.8 * self._scene_cost_s + 0.2 * cost, 0.5 * cost)

    def _write_one(self) -> None:
        item = self._queue.popleft()
        if self.failed is None:
            try:
                self._write(*item)
            except Exception as exc:  # the file failed (disk full...)
                self.failed = exc
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._dropped_writer += 1
        else:
            self._dropped_writer += 1

    def _write_some(self, n: int) -> None:
        """Write up to ``n`` queued items (:meth:`_write_one` without a call per item)."""
        q = self._queue
        popleft, hot = q.popleft, self._hot
        for _ in range(min(n, len(q))):
            topic, t, obj = popleft()
            if self.failed is not None:
                self._dropped_writer += 1
                continue
            try:
                write = hot.get(topic)
                if write is None:
                    self._write(topic, t, obj)
                else:
                    write(t, obj)
            except Exception as exc:  # the file failed (disk full...)
                self.failed = exc
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._dropped_writer += 1

    def _idle_window(self) -> None:
        """Scheduled mode: wait for a tick's end, write until shortly before the next."""
        period = self.period_s
        assert period is not None
        woke = self._tick.wait(max(4.0 * period, self.poll_s))
        self._tick.clear()
        q = self._queue
        clock = time.monotonic
        now = clock()
        t_tick = self._tick_t
        if woke and now - 2.0 * period <= t_tick <= now:
            deadline = t_tick + period - self.idle_margin_s
        else:  # no tick lately (the loop stalls or stopped ticking): a short slice
            deadline = now + 0.25 * period
        if now >= deadline:
            self.late_windows += 1
        elif self._order and len(self._order) >= self.block_items and self.failed is None:
            try:
                self._splice()  # the window's start: the most room for the block
            except Exception as exc:  # the file failed (disk full...)
                self.failed = exc
                self.last_error = f"{type(exc).__name__}: {exc}"
        while clock() < deadline:
            if self._scene_due and (
                    clock() + min(self._scene_cost_s, 0.25 * period) < deadline
                    or self._setpoint_ns > self._next_scene_ns + 2 * self.scene_period_ns):
                self._scene()  # when it fits, or once 3 periods late (a late tick start
                # is no miss unless the tick's compute is long too)
            elif q:
                self._write_one()
            else:
                break
        over = clock() - deadline
        if over > self.overrun_max_s:
            self.overrun_max_s = over
        if over > 1e-4:
            self.overruns += 1
        if len(q) > self.queue_size // 2:  # falling behind: progress before drops
            for _ in range(min(len(q), _YIELD_EVERY)):
                self._write_one()

    def _run(self) -> None:
        q = self._queue
        last_size = self._file.tell()
        last_chunk = time.monotonic()
        sleep = time.sleep
        try:
            while True:
                if q and (self.period_s is None or self._closing):
                    self._write_some(_YIELD_EVERY)
                    sleep(0)  # let the real-time loop take the GIL
                elif self._closing:
                    if self._scene_due:
                        self._scene()
                    break
                elif self.period_s is not None:
                    self._idle_window()
                else:
                    sleep(self.poll_s)
                now = time.monotonic()
                if self._writer.compressed:
                    self._writer.complete()
                size = self._file.tell()
                if size != last_size:  # a chunk was finished
                    last_size, last_chunk = size, now
                elif ((self._writer.pending or self._order) and self.flush_interval_s > 0
                      and self.failed is None and now - last_chunk >= self.flush_interval_s):
                    self._splice_pending()
                    self._writer.flush()
                    last_size, last_chunk = self._file.tell(), now
        finally:
            self._finish()

    def _splice_pending(self) -> None:
        """Write the block so far (flush, close)."""
        if self._order and self.failed is None:
            self._splice()

    def _finish(self) -> None:
        try:
            if self.failed is None:
                self._splice_pending()
                self._writer.add_metadata(STATS_METADATA_NAME, {
                    "written": str(self.written), "dropped": str(self.dropped),
                    "errors": str(self.errors), "transforms": str(self.transforms),
                    "scenes": str(self.scenes)})
                self._writer.finish()
                self._file.fsync()
        except Exception as exc:
            self.failed = exc
            self.last_error = f"{type(exc).__name__}: {exc}"
        finally:
            self._writer.shutdown()
            self._file.close()
            self.writer_cpu_s = time.thread_time()
            self._closing = True
            self._closed.set()


# --------------------------------------------------------------------------- reading


def _read_error(path: str | os.PathLike[str], exc: Exception, at_end: bool) -> RecordingError:
    """The one-line error of a file the reader cannot go on with (``at_end``: it stopped
    at the end of the file, so the writer was likely killed)."""
    what = "truncated or corrupt" if at_end else "corrupt"
    return RecordingError(f"{path}: {what} MCAP ({type(exc).__name__}: {exc})")


def iter_records(path: str | os.PathLike[str], allow_truncated: bool = False
                 ) -> Iterator[Any]:
    """The records of an MCAP file in file order, with the non-seeking reader.

    Parameters
    ----------
    path : str or Path
    allow_truncated : bool
        A file that ends early (its writer was killed) yields its records up to the
        last complete chunk instead of raising.

    Yields
    ------
    mcap record (Header, Schema, Channel, Message, Metadata, ...)

    Raises
    ------
    RecordingError
        The file is missing, corrupt, or truncated (unless ``allow_truncated``).
    """
    try:
        size = os.path.getsize(path)
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open ({exc})") from exc
    with f:
        reader = StreamReader(f, validate_crcs=True)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:
                at_end = isinstance(exc, EndOfFile) or f.tell() >= size
                if at_end and allow_truncated:
                    return
                raise _read_error(path, exc, at_end) from exc
            yield record


@dataclass
class MessageStats:
    """What :func:`iter_messages` counts of every message: per channel id the message
    count, and the first and last log times (ns; None before any message)."""

    counts: dict[int, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None

    def span(self, first: int, last: int) -> None:
        """Widen the log-time span to [first, last] (ns)."""
        if self.first_ns is None or first < self.first_ns:
            self.first_ns = first
        if self.last_ns is None or last > self.last_ns:
            self.last_ns = last


def iter_messages(path: str | os.PathLike[str], allow_truncated: bool = False,
                  topics: Iterable[str] | None = None, stats: MessageStats | None = None
                  ) -> Iterator[Channel | Metadata | tuple[int, int, bytes]]:
    """The channels, metadata and ``topics``' messages of an MCAP file in file order, fast.

    What :func:`iter_records` reads (the same checks: chunk CRCs, truncation, corruption
    as :class:`RecordingError`), but a message is yielded as ``(channel_id, log_time_ns,
    data)`` and only when its channel's topic is in ``topics`` (all when None); every
    message is counted in ``stats`` (the log-time span taken from the chunk headers).
    :mod:`replays.mcap_scan` does the reading: the top-level records by length, the
    chunks decompressed in threads and walked by one compiled call each (the 202 s DiRT
    session, 213 MB, 2.0 M messages, for a replay's input topics: see that module).
    """
    wanted = None if topics is None else frozenset(topics)
    stats = stats if stats is not None else MessageStats()
    try:
        yield from scan(path, wanted, stats)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open ({exc})") from exc
    except ScanError as exc:
        if exc.at_end and allow_truncated:
            return
        raise _read_error(path, exc.cause, exc.at_end) from exc


def read_session(path: str | os.PathLike[str], allow_truncated: bool = False,
                 topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """The messages of a session file, in file order.

    Parameters
    ----------
    path : str or Path
    allow_truncated : bool
        Read a file whose writer was killed up to its last complete chunk.
    topics : iterable of str, optional
        Only these topics.

    Yields
    ------
    topic : str
    log_time_s : float
        The tick's monotonic time, s.
    message : dict
        The decoded JSON message.

    Raises
    ------
    RecordingError
        Corrupt or truncated file (see :func:`iter_messages`, which reads it),
        undecodable message.
    """
    channels: dict[int, str] = {}
    for record in iter_messages(path, allow_truncated, topics):
        if isinstance(record, tuple):
            cid, log_time, data = record
            topic = channels[cid]
            try:  # orjson (5x); json for what it refuses (NaN, big ints) and its errors
                msg = orjson.loads(data)
            except orjson.JSONDecodeError:
                try:
                    msg = json.loads(data)
                except ValueError as exc:
                    raise RecordingError(f"{path}: corrupt message on {topic} ({exc})"
                                         ) from exc
            yield topic, log_time * 1e-9, msg
        elif isinstance(record, Channel):
            channels[record.id] = record.topic


def read_metadata(path: str | os.PathLike[str], allow_truncated: bool = False
                  ) -> dict[str, dict[str, str]]:
    """The metadata records of a session file, by name (``cablesim``, ``cablesim.stats``).

    Parameters
    ----------
    path : str or Path
    allow_truncated : bool

    Returns
    -------
    dict of str to dict of str to str
    """
    out: dict[str, dict[str, str]] = {}
    for record in iter_messages(path, allow_truncated, topics=()):  # no message decoded
        if isinstance(record, Metadata):
            out[record.name] = dict(record.metadata)
    return out


def read_schemas(path: str | os.PathLike[str], allow_truncated: bool = False
                 ) -> dict[str, tuple[str, dict[str, Any]]]:
    """The schema name and JSON Schema of each topic of a session file.

    Parameters
    ----------
    path : str or Path
    allow_truncated : bool

    Returns
    -------
    dict of topic to (schema name, schema dict)
    """
    schemas: dict[int, Schema] = {}
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for record in iter_records(path, allow_truncated):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel) and record.schema_id in schemas:
            schema = schemas[record.schema_id]
            out[record.topic] = (schema.name, json.loads(schema.data))
    return out
