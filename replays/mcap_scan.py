"""A fast reader of MCAP session files: the top-level records by length, the chunks' records
in one compiled walk each.

Why: a replay reads its whole session before the first tick, and mcap's stream reader
parses every record (the message indexes entry by entry, a Python call per message, a
CRC update per read). Here

* the file is memory-mapped and walked record by record (opcode u8, length u64; MCAP spec
  "Records"): Chunk, Channel, Metadata, Message, DataEnd and Footer are read, every other
  record (Header, Schema, MessageIndex, ChunkIndex, Statistics, summary offsets, ...) is
  skipped by its length without being parsed;
* a chunk is decompressed (zstd, lz4 or none), CRC-checked (zlib-ng's SIMD CRC-32) and
  walked by :func:`walk_chunk` (one compiled call: a row per Message and Channel record)
  in a pool of :data:`WORKERS` threads (all three release the GIL), :data:`PREFETCH`
  chunks ahead of the caller;
* the caller's thread parses the chunk's Channel records (a handful per file), checks
  and counts its messages per channel and slices out the wanted ones with a few numpy
  calls per chunk.

The checks are mcap's stream reader's (``validate_crcs=True``): the magic at both ends, a
record that ends past the end of the file (:class:`~mcap.exceptions.EndOfFile`), a record
longer than 4 GiB, the chunk CRC when set, the data section CRC when set; and ours: a
record inside a chunk that ends past the chunk, a message on a channel not yet defined.
An error is raised as a :class:`ScanError` with the exception and whether the reader had
reached the end of the file (a killed writer's file; the caller may stop there quietly).
"""

from __future__ import annotations

import mmap
import os
import struct
import threading
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from io import BytesIO
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, RecordLengthLimitExceeded
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import CRCValidationError

from bridge.warmup import warmer
from cdpr.jit import kernel

try:  # zlib-ng's CRC-32 (SIMD): 13x zlib 1.2's (600 MiB: 12 against 162 ms), same values
    from zlib_ng.zlib_ng import crc32
except ImportError:  # pragma: no cover - a dependency; zlib's is the same function
    from zlib import crc32

MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 4 * 2**30
"""mcap's stream reader's default ``record_size_limit`` (bytes)."""
OP_FOOTER, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_DATA_END = 2, 4, 5, 6, 12, 15
OP_MESSAGE_INDEX = 7
_HEAD = struct.Struct("<BQ")  # opcode, record length
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
PREFETCH = 4
"""Chunks decompressed ahead of the walk (~1 MiB each)."""
WORKERS = 2
"""Threads that decompress, check and walk chunks (this box's cores)."""

# walk_chunk's status codes
DONE, PAST_END, SHORT_MESSAGE = 0, 1, 2
_MIN_RECORD = 9 + 16
"""Bytes of the shortest Message (9 + 22) or Channel (9 + 16) record: rows per chunk."""


class ScanError(Exception):
    """The reader cannot go on: ``cause`` the error, ``at_end`` whether it had read to the
    end of the file (as mcap's reader: EndOfFile, or the failing record ends the file)."""

    def __init__(self, cause: Exception, at_end: bool) -> None:
        super().__init__(str(cause))
        self.cause, self.at_end = cause, at_end


@kernel
def walk_chunk(data: np.ndarray, out: np.ndarray) -> tuple[int, int]:
    """Walk the records of a decompressed chunk (MCAP spec "Chunk": opcode u8, length
    u64, body): one row of ``out`` (uint64) per Message record (opcode, channel id, log
    time ns, data start, data end) and per Channel record (opcode, 0, 0, record start,
    record end); other records skipped.

    Returns (status, rows): DONE at the chunk's end, PAST_END (a record ending past the
    chunk) or SHORT_MESSAGE (a message shorter than its 22-byte header) after the rows of
    the records before it. ``out`` has room for ``len(data) // 25 + 1`` rows.
    """
    length = data.shape[0]
    rows = 0
    at = 0
    while at < length:
        if length - at < 9 or data[at + 8] != 0:  # >= 2**56 bytes: past any chunk's end
            return PAST_END, rows
        n = np.int64(0)
        for k in range(7, 0, -1):
            n = (n << 8) | np.int64(data[at + k])
        body = at + 9
        end = body + n
        if end > length:
            return PAST_END, rows
        op = data[at]
        if op == OP_MESSAGE:
            if n < 22:
                return SHORT_MESSAGE, rows
            t = np.uint64(0)
            for k in range(13, 5, -1):
                t = (t << np.uint64(8)) | np.uint64(data[body + k])
            out[rows, 0] = np.uint64(OP_MESSAGE)
            out[rows, 1] = np.uint64(data[body]) | (np.uint64(data[body + 1]) << np.uint64(8))
            out[rows, 2] = t
            out[rows, 3] = np.uint64(body + 22)
            out[rows, 4] = np.uint64(end)
            rows += 1
        elif op == OP_CHANNEL:
            out[rows, 0] = np.uint64(OP_CHANNEL)
            out[rows, 1] = np.uint64(0)
            out[rows, 2] = np.uint64(0)
            out[rows, 3] = np.uint64(at)
            out[rows, 4] = np.uint64(end)
            rows += 1
        at = end
    return DONE, rows


@warmer
def _warm_walk(loop: object = None) -> None:
    """Compile (or load) :func:`walk_chunk` for both kinds of chunk buffer (read-only
    bytes, a writable reused buffer). Not a tick's kernel: registered so that
    ``cablesim warmup`` (``make install``) puts it in the cache and a newcomer's first
    replay loads it (ms) instead of compiling it (~1 s)."""
    record = bytes([OP_MESSAGE]) + (22).to_bytes(8, "little") + bytes(22)
    out = np.empty((2, 5), np.uint64)
    for data in (np.frombuffer(record, np.uint8), np.frombuffer(bytearray(record), np.uint8)):
        walk_chunk(data, out)


@dataclass
class Chunk:
    """A chunk record's header fields (MCAP spec "Chunk"), offsets into the file."""

    start_ns: int
    end_ns: int
    size: int
    crc: int
    compression: str
    data_at: int
    data_end: int


def _parse_chunk(buf: Any, body: int, end: int) -> Chunk:
    """The header of the Chunk record whose body is ``buf[body:end]``."""
    if end - body < _CHUNK_HEAD.size:
        raise ValueError("chunk header past the record's end")
    start_ns, end_ns, size, crc, n = _CHUNK_HEAD.unpack_from(buf, body)
    at = body + _CHUNK_HEAD.size
    if at + n + 8 > end:
        raise ValueError("chunk compression name past the record's end")
    compression = bytes(buf[at:at + n]).decode()
    at += n
    (records,) = _U64.unpack_from(buf, at)
    at += 8
    if at + records > end:
        raise ValueError("chunk records past the record's end")
    return Chunk(start_ns, end_ns, size, crc, compression, at, at + records)


_local = threading.local()


def chunk_data(buf: Any, chunk: Chunk, spare: bytearray | None = None
               ) -> tuple[Any, bytearray | None]:
    """A chunk's records, decompressed and checked against its CRC when set (as mcap's
    ``get_chunk_data_stream``: an unknown compression is taken as none).

    A zstd frame that states the chunk's size, of a chunk with a CRC, is decompressed into
    ``spare`` (or a new buffer when that is too small; returned for the next chunk): a
    fresh 1 MiB object per chunk costs its page faults (0.48 against 0.61 s CPU for the
    676 MB of the DiRT stage's chunks). The stream reader does not check that the frame
    ends (mcap's one-shot call does): the CRC vouches for the records instead.

    Returns (records as bytes or a memoryview of the buffer, the buffer or None).
    """
    compressed = buf[chunk.data_at:chunk.data_end]
    if chunk.compression == "zstd":
        dctx = getattr(_local, "zstd", None)
        if dctx is None:
            dctx = _local.zstd = zstandard.ZstdDecompressor()
        try:
            n = zstandard.frame_content_size(compressed)
        except zstandard.ZstdError:
            n = -1  # the one-shot call below says what is wrong with the frame
        if n != chunk.size or chunk.crc == 0:  # sizes disagree, or no CRC to vouch for it
            data: Any = dctx.decompress(compressed, max_output_size=chunk.size)
        else:
            if spare is None or len(spare) < n:
                spare = bytearray(n)
            data = memoryview(spare)[:n]
            reader, got = dctx.stream_reader(compressed), 0
            while got < n:
                k = reader.readinto(data[got:])
                if not k:
                    raise zstandard.ZstdError(f"frame of {n} bytes ends after {got}")
                got += k
            if reader.read(1):  # the frame's end: zstd checks its stated size there
                raise zstandard.ZstdError(f"frame longer than its stated {n} bytes")
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(compressed)
    else:
        data = bytes(compressed)
    if chunk.crc != 0:
        crc = crc32(data)
        if crc != chunk.crc:
            raise CRCValidationError(expected=chunk.crc, actual=crc, record=chunk)
    return data, spare


def _chunk_job(buf: Any, chunk: Chunk, spare: bytearray | None
               ) -> tuple[Any, np.ndarray, int, bytearray | None]:
    """In a pool thread: a chunk's records (:func:`chunk_data`), the rows of
    :func:`walk_chunk`, its status and the buffer to reuse."""
    data, spare = chunk_data(buf, chunk, spare)
    out = np.empty((len(data) // _MIN_RECORD + 1, 5), np.uint64)
    status, rows = walk_chunk(np.frombuffer(data, np.uint8), out)
    return data, out[:rows], status, spare


class _Fields:
    """The fields of one record body, read in order with bounds checks (MCAP spec
    "Serialization": little-endian integers, u32-prefixed UTF-8 strings, u32-byte-length
    maps): a field past the body's end is a corrupt record (mcap's reader reads on into
    the next records)."""

    def __init__(self, body: bytes, what: str) -> None:
        self.body, self.at, self.what = body, 0, what

    def take(self, n: int) -> bytes:
        end = self.at + n
        if end > len(self.body):
            raise ValueError(f"{self.what} fields past the record's end")
        out, self.at = self.body[self.at:end], end
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def string(self) -> str:
        return self.take(self.u32()).decode()

    def map(self) -> dict[str, str]:
        end = self.u32() + self.at
        out: dict[str, str] = {}
        while self.at < end:
            key = self.string()
            out[key] = self.string()
        if self.at != end:
            raise ValueError(f"{self.what} map past its length")
        return out


def parse_channel(body: bytes) -> Channel:
    """A Channel record from its body (id u16, schema id u16, topic, encoding, metadata)."""
    f = _Fields(body, "Channel")
    return Channel(id=f.u16(), schema_id=f.u16(), topic=f.string(),
                   message_encoding=f.string(), metadata=f.map())


def parse_metadata(body: bytes) -> Metadata:
    """A Metadata record from its body (name, metadata)."""
    f = _Fields(body, "Metadata")
    return Metadata(name=f.string(), metadata=f.map())


def _checked(future: Future[Any], at_end: bool) -> Any:
    try:
        return future.result()
    except Exception as exc:
        raise ScanError(exc, at_end) from exc


def _records(buf: Any, size: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, body start, body end) of each top-level record up to the Footer, and the
    closing magic checked; errors as :class:`ScanError`."""
    if size < 8:
        raise ScanError(EndOfFile(), True)
    if bytes(buf[:8]) != MAGIC:
        raise ScanError(InvalidMagic(tuple(buf[:8])), size <= 8)
    at = 8
    while True:
        if size - at < 9:
            raise ScanError(EndOfFile(), True)
        op, n = _HEAD.unpack_from(buf, at)
        body = at + 9
        if n > RECORD_LIMIT:
            raise ScanError(RecordLengthLimitExceeded(op, n, RECORD_LIMIT), body >= size)
        end = body + n
        if end > size:
            raise ScanError(EndOfFile(), True)
        yield op, body, end
        at = end
        if op == OP_FOOTER:
            if size - at < 8:
                raise ScanError(EndOfFile(), True)
            if bytes(buf[at:at + 8]) != MAGIC:
                raise ScanError(InvalidMagic(tuple(buf[at:at + 8])), at + 8 >= size)
            return


def scan(path: str | os.PathLike[str], wanted: frozenset[str] | None, stats: Any
         ) -> Iterator[Channel | Metadata | tuple[int, int, bytes]]:
    """The Channel and Metadata records and the wanted topics' messages (``(channel id,
    log time ns, data)``) of an MCAP file in file order; every message counted in
    ``stats`` (a ``recorder.MessageStats``: ``counts`` by channel id, ``span()``).

    Raises OSError (cannot open) and :class:`ScanError` (anything the file is wrong in).
    """
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        try:
            buf: Any = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        except ValueError as exc:  # not a regular file
            raise OSError(f"cannot map it ({exc})") from exc
    view = memoryview(buf)
    pool = ThreadPoolExecutor(WORKERS, thread_name_prefix="mcap-scan")
    try:
        yield from _scan(view, size, wanted, stats, pool)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if isinstance(buf, mmap.mmap):
            try:
                view.release()
                buf.close()
            except BufferError:  # views held by an exception's frames: unmapped with them
                pass


def _scan(buf: memoryview, size: int, wanted: frozenset[str] | None, stats: Any,
          pool: ThreadPoolExecutor) -> Iterator[Channel | Metadata | tuple[int, int, bytes]]:
    keep = np.zeros(65536, np.int8)  # per channel id: 0 unknown, 1 counted, 2 yielded

    def channel(record: Channel) -> None:
        keep[record.id] = 2 if wanted is None or record.topic in wanted else 1
        stats.counts.setdefault(record.id, 0)

    ahead: deque[tuple[Any, ...]] = deque()  # file order: chunks, top records, an error
    records = _records(buf, size)
    free: list[bytearray] = []  # decompression buffers back from the chunks walked
    chunks, done = 0, False
    while True:
        while not done and chunks < PREFETCH:  # queue the next chunks' decompression
            try:
                op, body, end = next(records)
                if op == OP_CHUNK:
                    chunk = _parse_chunk(buf, body, end)
                    spare = free.pop() if free else None
                    ahead.append((chunk, end, pool.submit(_chunk_job, buf, chunk, spare)))
                    chunks += 1
                elif op in (OP_CHANNEL, OP_METADATA, OP_MESSAGE, OP_DATA_END):
                    ahead.append((None, end, op, body))
                else:
                    _check_skipped(buf, op, body, end)
            except StopIteration:
                done = True
            except ScanError as exc:
                ahead.append((exc,))
                done = True
            except ValueError as exc:
                ahead.append((ScanError(exc, end >= size),))
                done = True
        if not ahead:
            return
        item = ahead.popleft()
        if len(item) == 1:
            raise item[0]
        if item[0] is None:  # a top-level record
            _, end, op, body = item
            try:
                yield from _top_record(buf, op, body, end, channel, keep, stats)
            except ValueError as exc:
                raise ScanError(exc, end >= size) from exc
            continue
        chunk, end, job = item
        chunks -= 1
        data, rows, status, spare = _checked(job, end >= size)
        try:
            got, messages = _chunk_records(data, rows, status, keep, stats, channel)
        except ValueError as exc:
            raise ScanError(exc, end >= size) from exc
        if spare is not None:
            free.append(spare)
        if messages:  # the chunk header's span of its messages' log times
            stats.span(chunk.start_ns, chunk.end_ns)
        yield from got


_SKIPPED = {1: Header, 3: Schema, 8: ChunkIndex, 9: Attachment, 10: AttachmentIndex,
            11: Statistics, 13: MetadataIndex, 14: SummaryOffset}
"""The known records the scan skips but for a check, by opcode (MessageIndex, 7, apart)."""


def _check_skipped(buf: memoryview, op: int, body: int, end: int) -> None:
    """Refuse a skipped record whose fields do not fit its length, as mcap's reader does
    (e.g. a Chunk whose opcode byte was flipped into an index's must not silently drop the
    chunk): a MessageIndex by its entries' byte length (O(1): one per channel and chunk),
    the rare others parsed by mcap's own record classes."""
    if op == OP_MESSAGE_INDEX:
        n = end - body  # mcap reads 16-byte entries up to the array's length, pads the rest
        if n < 6 or -(-_U32.unpack_from(buf, body + 2)[0] // 16) * 16 > n - 6:
            raise ValueError("MessageIndex fields do not fit the record's length")
        return
    cls = _SKIPPED.get(op)
    if cls is None:  # an unknown opcode: skipped, as the spec says
        return
    try:
        cls.read(ReadDataStream(BytesIO(bytes(buf[body:end]))))
    except Exception as exc:
        raise ValueError(f"{cls.__name__} record does not fit its length ({exc})") from exc


def _top_record(buf: memoryview, op: int, body: int, end: int, channel: Any,
                keep: np.ndarray, stats: Any
                ) -> Iterator[Channel | Metadata | tuple[int, int, bytes]]:
    """A Channel, Metadata, Message or DataEnd record outside the chunks."""
    if op == OP_CHANNEL:
        record = parse_channel(bytes(buf[body:end]))
        channel(record)
        yield record
    elif op == OP_METADATA:
        yield parse_metadata(bytes(buf[body:end]))
    elif op == OP_MESSAGE:
        if end - body < _MESSAGE.size:
            raise ValueError("Message fields past the record's end")
        cid, _, log_time, _ = _MESSAGE.unpack_from(buf, body)
        take = keep[cid]
        if not take:
            raise ValueError(f"message on unknown channel {cid}")
        stats.counts[cid] += 1
        stats.span(log_time, log_time)
        if take == 2:
            yield cid, log_time, bytes(buf[body + _MESSAGE.size:end])
    elif end - body >= 4:  # DataEnd: the data section's CRC, when set
        (crc,) = struct.unpack_from("<I", buf, body)
        if crc:
            got = crc32(buf[:body - 9])
            if got != crc:
                raise CRCValidationError(expected=crc, actual=got, record=DataEnd(crc))


@dataclass
class DataEnd:
    data_section_crc: int


def _chunk_records(data: Any, rows: np.ndarray, status: int, keep: np.ndarray,
                   stats: Any, channel: Any) -> tuple[list[Any], int]:
    """The Channel records and wanted messages of one chunk from :func:`walk_chunk`'s
    rows (counted in ``stats``), and its message count; a chunk without Channel records
    (all but the first few) in a few numpy calls."""
    ops = rows[:, 0]
    channels = np.flatnonzero(ops == OP_CHANNEL)
    got: list[Any] = []
    parts = np.split(rows, channels) if channels.size else [rows]
    for part in parts:  # [messages], or [messages], [channel, messages...], ...
        if part.shape[0] and part[0, 0] == OP_CHANNEL:
            _, _, _, a, b = part[0].tolist()
            record = parse_channel(bytes(data[a + 9:b]))
            channel(record)
            got.append(record)
            part = part[1:]
        if not part.shape[0]:
            continue
        cids = part[:, 1].astype(np.intp)
        take = keep[cids]
        if not take.all():
            cid = int(cids[np.argmin(take != 0)])
            raise ValueError(f"message on unknown channel {cid}")
        per_channel = np.bincount(cids)
        for cid in np.flatnonzero(per_channel).tolist():
            stats.counts[cid] += int(per_channel[cid])
        got.extend([(cid, t, bytes(data[a:b]))
                    for _, cid, t, a, b in part[take == 2].tolist()])
    if status == PAST_END:
        raise ValueError("record past the chunk's end")
    if status == SHORT_MESSAGE:
        raise ValueError("message record shorter than its 22-byte header")
    return got, int(np.count_nonzero(ops == OP_MESSAGE))
