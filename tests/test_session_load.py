"""The fast session reader (:func:`replays.recorder.iter_messages`) against mcap's reader.

``load_session`` reads every message header of a session but decodes only its input
topics, walking the decompressed chunks with ``struct`` (issue 16: the load was ~40 us per
replayed tick of a 1 kHz session). Here a real replay recording (the pipeline into the
plant, every topic, several zstd chunks) is read both ways: the same messages of the
chosen topics in the same order with the same bytes, the same per-topic counts and
log-time span; and the checks of :func:`replays.recorder.iter_records` still hold
(CRC, truncation).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from mcap.records import Channel, Message

from replays.recorder import MessageStats, RecordingError, iter_messages, iter_records
from replays.replay import load_session, replay_session

FIXTURE = Path(__file__).parent / "data" / "session_native.mcap"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("load") / "replay.mcap"
    replay_session(FIXTURE, out=out)
    return out


def _reference(path: Path, topics: set[str] | None
               ) -> tuple[list[tuple[str, int, bytes]], Counter[str], int, int]:
    channels: dict[int, str] = {}
    messages, counts, times = [], Counter(), []
    for record in iter_records(path):
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Message):
            topic = channels[record.channel_id]
            counts[topic] += 1
            times.append(record.log_time)
            if topics is None or topic in topics:
                messages.append((topic, record.log_time, bytes(record.data)))
    return messages, counts, min(times), max(times)


@pytest.mark.parametrize("topics", [None, {"/game/raw", "/vehicle/state", "/events"},
                                    {"/rig/state"}, set()])
def test_fast_reader_equals_mcap_reader(recording: Path, topics: set[str] | None) -> None:
    ref, ref_counts, first, last = _reference(recording, topics)
    stats = MessageStats()
    channels: dict[int, str] = {}
    got = []
    for record in iter_messages(recording, topics=topics, stats=stats):
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, tuple):
            cid, log_time, data = record
            got.append((channels[cid], log_time, bytes(data)))
    assert got == ref
    assert {channels[c]: n for c, n in stats.counts.items() if n} == dict(ref_counts)
    assert (stats.first_ns, stats.last_ns) == (first, last)
    assert sum(ref_counts.values()) > 1000 and len(ref_counts) >= 8  # every topic, chunks
    if topics == {"/rig/state"}:
        assert got and all(json.loads(d)["tensions"] for _, _, d in got)


def test_session_load_checks_the_chunk_crc(recording: Path, tmp_path: Path) -> None:
    """A flipped byte inside a compressed chunk is a corrupt file, named, not a crash."""
    data = bytearray(recording.read_bytes())
    bad = tmp_path / "flipped.mcap"
    at = len(data) // 2
    data[at] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"flipped\.mcap"):
        load_session(bad)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[: len(data) * 2 // 3])
    with pytest.raises(RecordingError, match=r"cut\.mcap: truncated"):
        load_session(cut)
    partial = load_session(cut, allow_truncated=True)
    full = load_session(recording)
    assert 0 < sum(partial.topics.values()) < sum(full.topics.values())
    assert partial.t_first == full.t_first and partial.t_last < full.t_last
    assert [p.data for p in partial.raw] == [p.data for p in full.raw[:len(partial.raw)]]


def test_load_without_vehicle_states(recording: Path) -> None:
    """A raw replay's load (vehicle=False): the same raw packets, e-stops and counts, no
    decoded /vehicle/state (still counted)."""
    full, raw_only = load_session(recording), load_session(recording, vehicle=False)
    assert full.vehicle and not raw_only.vehicle
    assert raw_only.topics == full.topics and raw_only.topics["/vehicle/state"] >= 90
    assert [p.data for p in raw_only.raw] == [p.data for p in full.raw]
    assert (raw_only.t_first, raw_only.t_last, raw_only.estops, raw_only.metadata) == \
        (full.t_first, full.t_last, full.estops, full.metadata)
