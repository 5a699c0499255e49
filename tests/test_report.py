"""Session report: plots, summary.json and the table, on real MCAP files.

One replay of the fixture (``tests/data/session_native.mcap``) at 500 Hz gives a full
session file; small files written with the recorder check the metrics on known values.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.loop import LoopTiming
from bridge.rigs.base import RigState
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy
from replays.plant_stats import ERROR_BIN_N
from replays.recorder import McapRecorder, RecordingError
from replays.replay import replay_session
from replays.report import (
    PLOTS,
    SLACK_THRESHOLD_N,
    format_summary,
    rotation_angle,
    session_report,
)
from washout.messages import PlatformTarget

DATA = Path(__file__).resolve().parent / "data"
FIXTURE = DATA / "session_native.mcap"
KEYS = ("plant_tension_error_n", "cable_speed_max", "cable_accel_max", "shaper_actions",
        "duration_s", "wall_s", "tracking_rms_m", "tracking_max_m", "tracking_rms_rad",
        "tension_min_n", "tension_max_n", "slack_events", "deadline_misses", "limits",
        "cueing")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("report") / "replay.mcap"
    return out, replay_session(FIXTURE, out=out, rate_hz=500.0)


def _pngs(folder: Path) -> None:
    for name in PLOTS:
        data = (folder / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5_000, name


def test_report_of_a_replay(session: tuple[Path, dict[str, Any]], tmp_path: Path,
                            vrms8: Robot) -> None:
    path, replay = session
    summary = session_report(path, tmp_path, wall_s=replay["wall_s"])
    _pngs(tmp_path)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == summary
    for key in KEYS:
        assert key in summary, key
    ticks = replay["ticks"]
    assert summary["ticks"] == ticks
    assert summary["duration_s"] == pytest.approx((ticks - 1) / 500.0, abs=1e-6)
    assert summary["wall_s"] == pytest.approx(replay["wall_s"])
    assert summary["source"] == "replay" and summary["tracking_pose"] in ("true", "reported")
    assert 0.0 < summary["tracking_rms_m"] <= summary["tracking_max_m"] < 5e-3
    assert 0.0 < summary["tracking_rms_rad"] < math.radians(0.2)
    assert vrms8.tension_min.min() <= summary["tension_min_n"] <= summary["tension_max_n"] \
        <= vrms8.tension_max.max()
    assert summary["tension_min_n"] == pytest.approx(replay["plant_tension_min_n"])
    assert summary["slack_events"] == 0 and summary["below_min_ticks"] == 0
    assert 0 <= summary["deadline_misses"] <= ticks
    assert summary["deadline_misses"] == replay["deadline_misses"]
    assert summary["limits"] == replay["limits"]
    cue = summary["cueing"]
    assert cue["axes"] == ["fx", "fy", "fz", "roll", "pitch", "yaw"]
    assert cue["n_samples"] == ticks and all(v >= 0.0 for v in cue["rms_error"].values())
    # the report reads back what the replay's watch saw, tick by tick
    err, watched = summary["plant_tension_error_n"], replay["plant_tension_error_n"]
    assert err["rms"] == pytest.approx(watched["rms"], rel=1e-9)
    assert err["max"] == pytest.approx(watched["max"], rel=1e-9)
    assert err["p99"] <= watched["p99"] <= err["p99"] + ERROR_BIN_N + 1e-9
    assert 0.0 < err["rms"] <= err["p99"] <= err["max"]
    assert summary["cable_speed_max"] == pytest.approx(replay["cable_speed_max"], rel=1e-9)
    assert summary["cable_accel_max"] == pytest.approx(replay["cable_accel_max"], rel=1e-9)
    assert summary["shaper_actions"] == replay["shaper_actions"] == 0
    # a replay runs the robot file recorded in the session: the fixture's predates the
    # margin (replay --robot vrms8 takes the shipped one)
    assert summary["tension_margin_n"] == 0.0
    table = format_summary(summary)
    assert f"{summary['tracking_rms_m'] * 1e3:.3f} mm" in table
    assert f"{summary['slack_events']} ticks" in table
    assert f"RMS {err['rms']:.1f} N" in table


def test_report_of_a_session_without_plant_or_targets(tmp_path: Path) -> None:
    """The fixture holds only the input topics: every PNG is still written, the metrics
    that need the missing topics are null."""
    summary = session_report(FIXTURE, tmp_path)
    _pngs(tmp_path)
    assert summary["duration_s"] == pytest.approx(3.5, abs=0.01)
    assert summary["tracking_rms_m"] is None and summary["tension_min_n"] is None
    assert summary["cueing"] is None and summary["wall_s"] is None
    assert summary["limits"] == {} and summary["slack_events"] == 0
    assert "-" in format_summary(summary)


def _write(path: Path, robot: Robot, poses: np.ndarray, plant: np.ndarray,
           tensions: np.ndarray, true_pose: bool) -> None:
    """A small session: target, rig state and timing per tick, 1 ms apart."""
    meta = {"robot": robot.name, "rate_hz": "1000", "source": "live"}
    with McapRecorder(path, meta, frame_transforms=False) as rec:
        for k, (pose, got, tens) in enumerate(zip(poses, plant, tensions, strict=True)):
            t = 5.0 + k * 1e-3
            limited = ("box",) if k % 4 == 0 else ()
            rec.record("/washout/target", t, PlatformTarget.from_pose(t, pose, limited=limited))
            if true_pose:  # the reported pose 1 m off: tracking must use the true one
                state = RigState(t, np.ones(8), tens, got[:3] + 1.0, got[3:],
                                 true_position=got[:3], true_rpy=got[3:])
            else:
                state = RigState(t, np.ones(8), tens, got[:3], got[3:])
            rec.record("/rig/state", t, state)
            rec.record("/loop/timing", t, LoopTiming(t, 2e-3 if k == 3 else 1e-4, 0.0,
                                                     k != 3, 0.01, (0.0,) * 5))


def test_tension_error_cable_rates_and_shaper_on_known_values(tmp_path: Path,
                                                             vrms8: Robot) -> None:
    """Setpoints 300 N, the plant off by 0, +3, -4 N in turn on cable 0; lengths ramping
    at 0.5 m/s, then at 1 m/s from tick 10 (a 500 m/s^2 step); 'cable-rate' on 3 ticks."""
    from cdpr.setpoint import CableSetpoint

    n = 20
    path = tmp_path / "err.mcap"
    lengths = 3.0 + np.cumsum(np.where(np.arange(n) < 10, 0.5e-3, 1e-3))
    with McapRecorder(path, {"robot": vrms8.name, "rate_hz": "1000", "source": "live"},
                      frame_transforms=False) as rec:
        for k in range(n):
            t = 5.0 + k * 1e-3
            limited = ("cable-rate",) if k in (3, 4, 11) else ()
            rec.record("/washout/target", t, PlatformTarget.from_pose(t, vrms8.home_pose,
                                                                     limited=limited))
            sp = np.full(8, 300.0)
            rec.record("/cdpr/setpoint", t, CableSetpoint(t, np.full(8, lengths[k]),
                                                          np.zeros(8), sp, np.zeros(8),
                                                          True, "qp"))
            plant = sp.copy()
            plant[0] += (0.0, 3.0, -4.0)[k % 3]
            rec.record("/rig/state", t, RigState(t, np.ones(8), plant, vrms8.home_position,
                                                 np.zeros(3)))
    s = session_report(path, tmp_path / "r")
    e = np.array([(0.0, 3.0, -4.0)[k % 3] for k in range(n)] + [0.0] * (7 * n))
    err = s["plant_tension_error_n"]
    assert err["rms"] == pytest.approx(float(np.sqrt(np.mean(e * e))))
    assert err["max"] == pytest.approx(4.0) and err["p99"] == pytest.approx(4.0)
    assert s["cable_speed_max"] == pytest.approx(1.0, rel=1e-6)
    assert s["cable_accel_max"] == pytest.approx(500.0, rel=1e-6)
    assert s["shaper_actions"] == 3
    _pngs(tmp_path / "r")


def test_tracking_slack_limits_on_known_values(tmp_path: Path, vrms8: Robot) -> None:
    n = 20
    rng = np.random.default_rng(2)
    poses = vrms8.home_pose + rng.normal(0.0, 0.01, (n, 6))
    offset = np.array([0.003, -0.004, 0.0])  # 5 mm
    angle = 0.002  # rad, about z
    plant = poses.copy()
    plant[:, :3] += offset
    R = matrix_from_rpy(poses[:, 3:]) @ matrix_from_rpy(np.array([0.0, 0.0, angle]))
    from cdpr.rotation import rpy_from_matrix

    plant[:, 3:] = np.array([rpy_from_matrix(r) for r in R])
    tensions = np.full((n, 8), 300.0)
    tensions[[2, 5, 6], 1] = 0.5 * SLACK_THRESHOLD_N  # slack at three ticks
    tensions[9, 0] = 0.5 * float(vrms8.tension_min[0]) + 1.0  # taut, below the minimum
    path = tmp_path / "known.mcap"
    _write(path, vrms8, poses, plant, tensions, true_pose=True)
    s = session_report(path, tmp_path / "r")
    assert s["tracking_samples"] == n
    assert s["tracking_rms_m"] == pytest.approx(0.005, rel=1e-9)
    assert s["tracking_max_m"] == pytest.approx(0.005, rel=1e-9)
    assert s["tracking_rms_rad"] == pytest.approx(angle, rel=1e-6)
    assert s["slack_events"] == 3 and s["below_min_ticks"] == 4
    assert s["tension_min_n"] == pytest.approx(0.5 * SLACK_THRESHOLD_N)
    assert s["limits"] == {"box": 5} and s["deadline_misses"] == 1
    assert s["duration_s"] == pytest.approx((n - 1) * 1e-3)
    assert s["tracking_pose"] == "true"
    _pngs(tmp_path / "r")


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-0.7, 0.7), min_size=3, max_size=3),
       st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.floats(0.0, 3.0))
def test_rotation_angle_is_the_angle_between(rpy: list[float], axis: list[float],
                                             theta: float) -> None:
    a = np.asarray(axis)
    if np.linalg.norm(a) < 1e-3:
        return
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    E = np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * K @ K  # Rodrigues
    R = matrix_from_rpy(np.asarray(rpy))
    got = rotation_angle(R[None], (R @ E)[None])
    assert got[0] == pytest.approx(theta, abs=1e-9)


def _first_chunk_records(data: bytes) -> tuple[int, int]:
    """(offset, length) of the compressed records of the file's first MCAP Chunk record
    (opcode 0x06): the MCAP record layout, magic then opcode u8, length u64, body."""
    import struct

    offset = 8  # the magic
    while offset + 9 <= len(data):
        opcode, length = data[offset], struct.unpack_from("<Q", data, offset + 1)[0]
        body = offset + 9
        if opcode == 0x06:  # start, end, uncompressed size u64 x3, crc u32, compression
            (name_len,) = struct.unpack_from("<I", data, body + 28)
            records = body + 32 + name_len
            (records_len,) = struct.unpack_from("<Q", data, records)
            return records + 8, int(records_len)
        offset = body + length
    raise AssertionError("no chunk in the session file")


def test_unreadable_sessions_name_the_file(session: tuple[Path, dict[str, Any]],
                                           tmp_path: Path) -> None:
    path, _ = session
    with pytest.raises(RecordingError, match=r"nothing\.mcap: no such file"):
        session_report(tmp_path / "nothing.mcap", tmp_path / "r")
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"cut\.mcap: truncated"):
        session_report(cut, tmp_path / "r")
    partial = session_report(cut, tmp_path / "r", allow_truncated=True)
    assert 0.0 < partial["duration_s"] < 3.5
    bad = bytearray(data)
    start, length = _first_chunk_records(data)  # inside compressed records, wherever the
    middle = start + length // 2  # chunks fall (an offset by file size could miss them all)
    bad[middle: middle + 64] = bytes(64)
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(bad))
    with pytest.raises(RecordingError, match=r"corrupt\.mcap"):
        session_report(corrupt, tmp_path / "r")
