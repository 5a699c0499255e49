"""Replay: a recorded session through the live pipeline into the pybullet plant, again.

The fixture ``tests/data/session_native.mcap`` (``tests/data/make_fixtures.py``) holds the
input of a 1.5 s live session (native datagrams at 60 Hz, then a 2 s park). Every replay
is read back with the mcap library's own reader.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from bridge.cli import main
from cdpr.robot import Robot, load
from replays.recorder import McapRecorder, RecordingError, read_metadata
from replays.replay import (
    ReplayPacket,
    ReplaySource,
    load_session,
    replay_session,
    vehicle_state_from_json,
)
from tests.conftest import zeroed_copy
from washout.messages import VehicleState

DATA = Path(__file__).resolve().parent / "data"
FIXTURE = DATA / "session_native.mcap"
T0 = 1000.0  # first receive time in the fixture (make_fixtures.T0)


def messages(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """(log time ns, publish time ns, data) per topic, read with the mcap library."""
    out: dict[str, list[tuple[int, int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((msg.log_time, msg.publish_time, msg.data))
    return out


def decoded(path: Path, topic: str) -> list[tuple[int, dict[str, Any]]]:
    return [(ns, json.loads(data)) for ns, _, data in messages(path).get(topic, [])]


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("replay") / "a.mcap"
    return replay_session(FIXTURE, out=out), out


def test_fixture_is_small_and_has_the_input() -> None:
    assert FIXTURE.stat().st_size < 300_000
    session = load_session(FIXTURE)
    assert len(session.raw) == len(session.vehicle) == 90  # 1.5 s at 60 Hz
    assert session.metadata["robot"] == "vrms8" and session.metadata["format"] == "native"
    assert session.t_first == pytest.approx(T0, abs=1e-3)
    assert [reason for _, reason in session.estops] == ["duration"]


def test_replay_runs_the_whole_session(replayed: tuple[dict[str, Any], Path],
                                       vrms8: Robot) -> None:
    summary, out = replayed
    assert summary["decoded"] == 90 and summary["decode_errors"] == 0
    assert summary["packets_left"] == 0
    assert summary["final_mode"] == "stopped"  # the recorded e-stop parked the replay too
    # 1.5 s of drive + 2 s park at 1 kHz, ending when the supervisor stops
    assert 3400 <= summary["ticks"] <= 3600
    assert summary["sim_s"] == pytest.approx(summary["ticks"] / 1000.0)
    rec = summary["recorder"]
    assert rec["dropped"] == 0 and rec["errors"] == 0
    topics = messages(out)
    for topic in ("/washout/target", "/cdpr/setpoint", "/rig/state", "/loop/timing"):
        assert len(topics[topic]) == summary["ticks"], topic
    # the ticks keep the recorded time base: t_k = t_0 + k / rate
    log = np.array([ns for ns, _, _ in topics["/washout/target"]]) * 1e-9
    assert log[0] == pytest.approx(T0, abs=1e-6)
    np.testing.assert_allclose(np.diff(log), 1e-3, atol=2e-9)
    meta = read_metadata(out)["cablesim"]
    assert meta["source"] == "replay" and meta["input"] == str(FIXTURE)
    assert meta["rate_hz"] == "1000" and meta["robot"] == "vrms8"
    assert load("vrms8").n_cables == vrms8.n_cables


def test_replay_tracks_within_5_mm_and_tensions_within_limits(
        replayed: tuple[dict[str, Any], Path], vrms8: Robot) -> None:
    _, out = replayed
    targets = dict(decoded(out, "/washout/target"))
    rig = decoded(out, "/rig/state")
    err, tensions = [], []
    for ns, state in rig:
        pos = state.get("true_position") or state["position"]
        err.append(np.subtract(pos, targets[ns]["position"]))
        tensions.append(state["tensions"])
    err_a, tens = np.array(err), np.array(tensions)
    rms = float(np.sqrt(np.mean(np.sum(err_a ** 2, axis=1))))
    assert rms < 5e-3, f"tracking RMS {rms * 1e3:.2f} mm"
    assert np.all(tens >= vrms8.tension_min) and np.all(tens <= vrms8.tension_max), \
        f"plant tensions {tens.min():.1f}..{tens.max():.1f} N"
    sp = np.array([m["tensions"] for _, m in decoded(out, "/cdpr/setpoint")])
    assert np.all(sp >= vrms8.tension_min - 1e-6) and np.all(sp <= vrms8.tension_max + 1e-6)
    # the cue moved the platform (the test cannot pass on a platform left at home)
    x = np.array([m["position"][0] for m in targets.values()])
    assert x.max() - x.min() > 0.02


def test_same_input_twice_gives_identical_messages(replayed: tuple[dict[str, Any], Path],
                                                   tmp_path: Path) -> None:
    _, first = replayed
    second = tmp_path / "b.mcap"
    replay_session(FIXTURE, out=second)
    a, b = messages(first), messages(second)
    assert set(a) == set(b)
    for topic in a:
        if topic == "/loop/timing":  # wall-clock compute times
            assert [m[:2] for m in a[topic]] == [m[:2] for m in b[topic]]
            continue
        assert a[topic] == b[topic], topic


def test_from_vehicle_gives_the_raw_replay(replayed: tuple[dict[str, Any], Path],
                                           tmp_path: Path) -> None:
    """The native decoder is deterministic, so re-decoding /game/raw and replaying the
    recorded /vehicle/state must drive the pipeline identically."""
    _, raw = replayed
    out = tmp_path / "v.mcap"
    summary = replay_session(FIXTURE, out=out, source="vehicle")
    assert summary["source"] == "vehicle" and summary["decoded"] == 90
    a, v = messages(raw), messages(out)
    assert "/game/raw" not in v
    for topic in ("/vehicle/state", "/washout/target", "/cdpr/setpoint", "/rig/state"):
        assert a[topic] == v[topic], topic
    assert read_metadata(out)["cablesim"]["input_source"] == "vehicle"


def test_speed_paces_to_the_wall_clock(vrms8: Robot) -> None:
    """speed s: the replay sleeps so that simulated time runs at most s x wall time. At a
    200 Hz loop the plant sub-steps its physics (1 ms): the cables stay taut and within
    limits (a 5 ms explicit step swings them 0-1200 N)."""
    summary = replay_session(FIXTURE, rate_hz=200.0, speed=8.0)
    assert summary["wall_s"] >= summary["sim_s"] / 8.0 - 0.01
    assert summary["speed_up"] <= 8.0 * 1.01
    assert vrms8.tension_min.min() < summary["plant_tension_min_n"]
    assert summary["plant_tension_max_n"] < vrms8.tension_max.max()


def test_replay_source_releases_each_packet_once_in_receive_order() -> None:
    rng = np.random.default_rng(3)
    times = rng.uniform(0.0, 1.0, 200)
    source = ReplaySource([ReplayPacket(i, float(t), "x") for i, t in enumerate(times)])
    got: list[ReplayPacket] = []
    for now in np.arange(0.0, 1.0005, 0.001):
        source.advance(float(now))
        batch = source.poll()
        assert all(p.t_recv <= now for p in batch)
        got.extend(batch)
    assert [p.data for p in got] == list(np.argsort(times, kind="stable"))
    assert source.remaining == 0 and source.poll() == []


def test_vehicle_state_round_trip_keeps_nulls() -> None:
    msg = {"t_recv": 2.5, "specific_force": [0.1, None, 9.8], "angular_velocity": [0, 0, 1],
           "source": "native", "t_game": None, "seq": 4, "rpy": None, "velocity": [1, 2, 3],
           "position": None, "extra": {"gear": 3}}
    s = vehicle_state_from_json(msg)
    assert isinstance(s, VehicleState) and s.t_recv == 2.5 and s.seq == 4
    assert math.isnan(s.specific_force[1]) and s.rpy is None and s.extra == {"gear": 3}


# --------------------------------------------------------------------------- bad input


def test_missing_and_non_mcap_files_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"nosuch\.mcap: no such file"):
        replay_session(tmp_path / "nosuch.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    with pytest.raises(RecordingError, match=r"notes\.mcap: not an MCAP file"):
        replay_session(text)


def test_truncated_and_corrupt_files_name_the_file(replayed: tuple[dict[str, Any], Path],
                                                   tmp_path: Path) -> None:
    _, out = replayed
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"cut\.mcap: truncated.*--allow-truncated"):
        replay_session(cut)
    partial = load_session(cut, allow_truncated=True)  # up to the last complete chunk
    assert 0 < len(partial.raw) <= 90 and partial.t_last < load_session(out).t_last
    corrupt = zeroed_copy(data, tmp_path / "corrupt.mcap", len(data) // 3)
    with pytest.raises(RecordingError, match=r"corrupt\.mcap"):
        replay_session(corrupt)


def test_a_session_without_input_is_a_clear_error(tmp_path: Path) -> None:
    from bridge.supervisor import Event

    empty = tmp_path / "events_only.mcap"
    with McapRecorder(empty, {"robot": "vrms8"}) as rec:
        rec.record("/events", 1.0, Event(1.0, "starting", "signal-lost", "no packet yet"))
    with pytest.raises(RecordingError, match=r"events_only\.mcap: no /game/raw messages"):
        replay_session(empty)
    with pytest.raises(RecordingError, match=r"events_only\.mcap: no /vehicle/state"):
        replay_session(empty, source="vehicle")
    states = tmp_path / "states_only.mcap"
    with McapRecorder(states, {"robot": "vrms8"}) as rec:
        rec.record("/vehicle/state", 1.0, VehicleState.at_rest(1.0))
    with pytest.raises(RecordingError, match="use --from vehicle"):
        replay_session(states)
    with pytest.raises(ValueError, match="--from must be raw or vehicle"):
        replay_session(FIXTURE, source="game")


# --------------------------------------------------------------------------- command line


@pytest.mark.parametrize("argv, expected", [
    (["replay", "{tmp}/missing.mcap"], "missing.mcap: no such file"),
    (["replay", "{tmp}/notes.mcap"], "notes.mcap: not an MCAP file"),
    (["replay", str(FIXTURE), "--speed", "fast"], "--speed must be max or a positive"),
    (["replay", str(FIXTURE), "--speed", "-1"], "--speed must be max or a positive"),
    (["replay", str(FIXTURE), "--robot", "nosuch"], "nosuch"),
    (["replay", str(FIXTURE), "--rate", "0"], "--rate must be within"),
    (["replay", str(FIXTURE), "--out", str(FIXTURE)], "is the input file"),
])
def test_cli_errors_are_one_line_and_exit_2(argv: list[str], expected: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "notes.mcap").write_text("hello")
    code = main([a.replace("{tmp}", str(tmp_path)) for a in argv] + ["--quiet"])
    captured = capsys.readouterr()
    assert code == 2
    lines = [line for line in captured.err.splitlines()
             if line and not line.startswith("pybullet build time")]
    assert len(lines) == 1 and lines[0].startswith("cablesim replay: error: "), captured.err
    assert expected in lines[0]
    assert captured.out == ""
    assert "Traceback" not in captured.err


def test_cli_replay_json_with_report(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     vrms8: Robot) -> None:
    report = tmp_path / "report"
    code = main(["replay", str(FIXTURE), "--rate", "250", "--from", "vehicle",
                 "--report", str(report), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    out = json.loads(captured.out)  # JSON only on stdout
    assert out["source"] == "vehicle" and out["rate_hz"] == 250.0
    assert out["out"] == str(report / "replay.mcap") and (report / "replay.mcap").is_file()
    summary = out["report"]
    assert summary == json.loads((report / "summary.json").read_text())
    assert summary["wall_s"] == pytest.approx(out["wall_s"])
    assert summary["tracking_rms_m"] < 5e-3
    assert vrms8.tension_min.min() <= summary["tension_min_n"] <= summary["tension_max_n"] \
        <= vrms8.tension_max.max()
    assert "replay" in captured.err  # the progress line is on stderr


def test_a_recorded_park_off_the_tick_grid_still_finishes(tmp_path: Path) -> None:
    """Live ticks are irregular: the recorded e-stop falls between replay ticks, is applied
    at the next one, and the park (2 s) still completes within the replay."""
    from bridge.listeners import Packet
    from bridge.supervisor import Event

    session = load_session(FIXTURE)
    t_stop = T0 + 1.5037
    path = tmp_path / "offgrid.mcap"
    with McapRecorder(path, {**session.metadata, "rate_hz": "200"}) as rec:
        for p in session.raw:
            rec.record("/game/raw", p.t_recv, Packet(p.data, p.t_recv, p.source))
        rec.record("/events", t_stop, Event(t_stop, "starting", "parking", "duration"))
        rec.record("/events", t_stop + 2.0, Event(t_stop + 2.0, "parking", "stopped", "parked"))
    summary = replay_session(path)
    assert summary["final_mode"] == "stopped"
    parked = [e for e in summary["events"] if e["to"] == "parking"]
    assert len(parked) == 1 and parked[0]["reason"] == "duration"
    assert 0.0 <= parked[0]["t"] - t_stop < 1.0 / 200.0
