"""Hostile MCAP files: the session reader (:mod:`replays.mcap_scan` through
:func:`replays.recorder.iter_messages`) against mcap's own stream reader.

Small real files (mcap's Writer, ~300-byte chunks, zstd / lz4 / none, a channel defined
in a later chunk, metadata) are cut at every offset and have bytes flipped. The reader
must raise nothing but a one-line :class:`RecordingError`; cut files must read exactly
as with mcap's reader (the same error class, and with ``allow_truncated`` the same
records up to the last complete chunk); a flipped file it reads must give mcap's records
or, where mcap stops on a record we skip unparsed or on a frame the chunk CRC vouches
for, the intact file's. Where mcap reads a file we refuse, the flip is in a record's
length (mcap reads records field by field and takes the length as a hint).
"""

from __future__ import annotations

import zlib
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.records import Channel, Message, Metadata
from mcap.writer import CompressionType, Writer

from replays.mcap_scan import OP_CHUNK, OP_DATA_END, _records
from replays.recorder import MessageStats, RecordingError, iter_messages, iter_records

OP_MESSAGE_INDEX = 0x07
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}
WANTED = frozenset({"/a", "/c"})

Outcome = tuple[str, Any]


def _write(path: Path, compression: CompressionType, messages: int = 48) -> Path:
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=300, compression=compression)
        w.start("", "test_mcap_scan")
        schema = w.register_schema("s", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", schema)
        b = w.register_channel("/b", "json", schema, {"decoder": "dirt"})
        w.add_metadata("cablesim", {"robot": "vrms8", "source": "test"})
        c = None
        for i in range(messages):
            if i == messages * 5 // 8:  # a channel first seen in a later chunk
                c = w.register_channel("/c", "json", schema)
            cid = c if c is not None and i % 4 == 0 else (a if i % 3 else b)
            w.add_message(cid, log_time=10**9 + 7 * i, data=b'{"i": %d}' % i,
                          publish_time=i, sequence=i)
        w.finish()
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    folder = tmp_path_factory.mktemp("hostile")
    return {name: _write(folder / f"{name}.mcap", c).read_bytes()
            for name, c in COMPRESSIONS.items()}


def _channel(r: Channel) -> tuple[Any, ...]:
    return ("channel", r.id, r.schema_id, r.topic, r.message_encoding, dict(r.metadata))


def _reference(path: Path, allow: bool, wanted: frozenset[str] | None
               ) -> tuple[list[Any], dict[int, int]]:
    """What iter_messages must yield, from mcap's reader (iter_records)."""
    out: list[Any] = []
    counts: Counter[int] = Counter()
    topics: dict[int, str] = {}
    for r in iter_records(path, allow):
        if isinstance(r, Channel):
            topics[r.id] = r.topic
            out.append(_channel(r))
        elif isinstance(r, Metadata):
            out.append(("metadata", r.name, dict(r.metadata)))
        elif isinstance(r, Message):
            if r.channel_id not in topics:
                raise RecordingError(f"{path}: corrupt MCAP (message on unknown channel)")
            counts[r.channel_id] += 1
            if wanted is None or topics[r.channel_id] in wanted:
                out.append((r.channel_id, r.log_time, bytes(r.data)))
    return out, dict(counts)


def _ours(path: Path, allow: bool, wanted: frozenset[str] | None
          ) -> tuple[list[Any], dict[int, int]]:
    out: list[Any] = []
    stats = MessageStats()
    for r in iter_messages(path, allow, wanted, stats):
        if isinstance(r, Channel):
            out.append(_channel(r))
        elif isinstance(r, Metadata):
            out.append(("metadata", r.name, dict(r.metadata)))
        else:
            cid, log_time, data = r
            assert isinstance(data, bytes)
            out.append((cid, log_time, data))
    return out, {c: n for c, n in stats.counts.items() if n}


def _outcome(read: Any, path: Path, allow: bool = False,
             wanted: frozenset[str] | None = WANTED) -> Outcome:
    """("ok", what was read) or the error's class: "truncated" or "corrupt". Any other
    exception than a one-line RecordingError naming the file fails the test."""
    try:
        return "ok", read(path, allow, wanted)
    except RecordingError as exc:
        text = str(exc)
        assert text.startswith(f"{path}: ") and "\n" not in text, text
        return ("truncated" if "truncated or corrupt" in text else "corrupt"), None


@pytest.mark.parametrize("name", COMPRESSIONS)
@pytest.mark.parametrize("wanted", [None, WANTED, frozenset({"/b"}), frozenset()])
def test_intact_file_reads_as_with_mcap(files: dict[str, bytes], name: str,
                                        wanted: frozenset[str] | None,
                                        tmp_path: Path) -> None:
    path = tmp_path / "intact.mcap"
    path.write_bytes(files[name])
    ref = _outcome(_reference, path, wanted=wanted)
    assert _outcome(_ours, path, wanted=wanted) == ref
    _, counts = ref[1]
    assert sum(counts.values()) == 48 and len(counts) == 3
    chunks = sum(op == OP_CHUNK for op, _, _ in _records(memoryview(files[name]),
                                                         len(files[name])))
    assert chunks >= 5  # several chunks, the last ones with channel /c
    stats = MessageStats()
    for _ in iter_messages(path, stats=stats):
        pass
    assert (stats.first_ns, stats.last_ns) == (10**9, 10**9 + 7 * 47)


@pytest.mark.parametrize(("name", "stride"), [("zstd", 1), ("lz4", 5), ("none", 5)])
def test_cut_at_every_offset_reads_as_with_mcap(name: str, stride: int,
                                                tmp_path: Path) -> None:
    """Cut at every offset (every 5th for the compressions our recorder does not write)
    of a 20-message file (~1.4 kB, 4+ chunks)."""
    data = _write(tmp_path / "whole.mcap", COMPRESSIONS[name], messages=20).read_bytes()
    path = tmp_path / "cut.mcap"
    kinds: Counter[str] = Counter()
    offsets = range(0, len(data), stride)
    for n in offsets:
        path.write_bytes(data[:n])
        for allow in (False, True):
            ref = _outcome(_reference, path, allow)
            got = _outcome(_ours, path, allow)
            assert got == ref, (n, allow)
            kinds[got[0]] += 1
    # every cut is a truncated file; allowed, it reads its complete chunks
    assert kinds["truncated"] == len(offsets) and kinds["ok"] == len(offsets)


def _heads(data: bytes) -> dict[int, int]:
    """The offsets of the bytes of each top-level record's opcode (value 0) and length
    (1-8)."""
    return {body - 9 + k: k for _, body, _ in _records(memoryview(data), len(data))
            for k in range(9)}


def _less_one(got: Outcome, intact: Outcome) -> bool:
    """``got`` is what was read of the intact file but for one Channel or Metadata record
    (a record whose opcode was flipped into one the reader skips)."""
    (records, counts), (want, want_counts) = got[1], intact[1]
    return counts == want_counts and len(records) == len(want) - 1 and any(
        records == want[:i] + want[i + 1:] for i in range(len(want)))


def _chunk_spans(data: bytes) -> list[tuple[int, int]]:
    return [(body, end) for op, body, end in _records(memoryview(data), len(data))
            if op == OP_CHUNK]


@settings(max_examples=400, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(sorted(COMPRESSIONS)), where=st.floats(0, 1, exclude_max=True),
       mask=st.integers(1, 255))
def test_flipped_byte_never_reads_wrong_records(files: dict[str, bytes], name: str,
                                                where: float, mask: int,
                                                tmp_path: Path) -> None:
    data = files[name]
    at = int(where * len(data))
    bad = bytearray(data)
    bad[at] ^= mask
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(bad))
    ref, got = _outcome(_reference, path), _outcome(_ours, path)
    intact_path = tmp_path / "intact.mcap"
    intact_path.write_bytes(data)
    intact = _outcome(_ours, intact_path)
    heads = _heads(data)
    if got[0] == "ok":
        assert got in (ref, intact) or (heads.get(at) == 0 and _less_one(got, intact)), at
    elif ref[0] == "ok":
        assert heads.get(at, 0) > 0, at  # mcap takes a record's length as a hint
    if any(body + 16 <= at < end for body, end in _chunk_spans(data)):
        # a chunk's size, CRC, compression or records: read right or refused
        assert got[0] != "ok" or got == intact, at


def test_flip_in_chunk_records_is_refused(files: dict[str, bytes], tmp_path: Path) -> None:
    """Every byte of every chunk's compressed records flipped: the CRC (or the
    decompressor) refuses each file, as mcap's reader does, unless the decoded records
    are the intact ones (a zstd frame flag the decoder does not need)."""
    path = tmp_path / "flipped.mcap"
    for name, data in files.items():
        intact = tmp_path / "intact.mcap"
        intact.write_bytes(data)
        want = _outcome(_ours, intact)
        refused = tried = 0
        for body, end in _chunk_spans(data):
            (n,) = memoryview(data)[body + 28:body + 32].cast("I")
            for at in range(body + 32 + n + 8, end):
                bad = bytearray(data)
                bad[at] ^= 0x01
                path.write_bytes(bytes(bad))
                got = _outcome(_ours, path)
                assert got[0] == "corrupt" or got == want, (name, at)
                refused += got[0] == "corrupt"
                tried += 1
                assert _outcome(_reference, path)[0] == "corrupt" or got == want
        assert tried > 500 and refused > 0.9 * tried, (name, refused, tried)


def test_data_section_crc_is_checked(files: dict[str, bytes], tmp_path: Path) -> None:
    """A file whose DataEnd states the data section's CRC (mcap's Python writer writes 0):
    read as with mcap; a flip in a MessageIndex (a record we skip unparsed) is refused by
    both through that CRC."""
    data = bytearray(files["zstd"])
    (body,) = [b for op, b, _ in _records(memoryview(data), len(data)) if op == OP_DATA_END]
    data[body:body + 4] = zlib.crc32(data[:body - 9]).to_bytes(4, "little")
    path = tmp_path / "crc.mcap"
    path.write_bytes(bytes(data))
    ref = _outcome(_reference, path)
    assert ref[0] == "ok" and _outcome(_ours, path) == ref
    index = next(b for op, b, _ in _records(memoryview(data), len(data))
                 if op == OP_MESSAGE_INDEX)
    data[index + 12] ^= 0x10  # an entry's log time
    path.write_bytes(bytes(data))
    assert _outcome(_reference, path)[0] == "corrupt" == _outcome(_ours, path)[0]


def test_chunk_opcode_flipped_into_an_index_is_refused(files: dict[str, bytes],
                                                       tmp_path: Path) -> None:
    """A Chunk whose opcode byte reads as a skipped record's (MessageIndex 7, ChunkIndex 8,
    Schema 3, ...) is refused, as mcap's reader refuses it, not skipped with its messages
    (hypothesis found 0x06 -> 0x07 read as 'ok' with a chunk's messages missing)."""
    refused = 0
    for name, data in files.items():
        for body, _ in _chunk_spans(data)[:2]:
            for op in (1, 3, 7, 8, 11, 13, 14):
                bad = bytearray(data)
                bad[body - 9] = op
                path = tmp_path / f"{name}-{body}-{op}.mcap"
                path.write_bytes(bytes(bad))
                ref, got = _outcome(_reference, path), _outcome(_ours, path)
                if ref[0] != "ok":
                    assert got[0] != "ok", (name, body, op)
                    refused += 1
    assert refused > 0
