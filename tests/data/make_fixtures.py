"""Generate the small session files the replay and report tests read (run from the repo root:
``python tests/data/make_fixtures.py``; deterministic, so a rerun gives the same messages).

``session_native.mcap``: the input topics (``/game/raw``, ``/vehicle/state``, ``/events``)
and metadata of a live session as ``cablesim live --rig pybullet --record`` writes them
(the per-tick topics would make it megabytes; the tests make those by replaying it), made
without sockets on a simulated clock: the synthetic drive (:mod:`bridge.synthetic`,
60 Hz, native ``CSIM`` datagrams, receive times starting at monotonic ``T0`` s with a fixed
sub-millisecond jitter) through the live pipeline (:func:`replays.replay.run_packets`: the
real-time loop's ticks, washout, cdpr, pybullet plant, MCAP recorder) at ``RATE_HZ``; after
``DRIVE_S`` s the session is stopped as ``--duration`` stops it (an e-stop "duration",
then the 2 s park), so the file ends with the cabin parked at home.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bridge.decoders import make_decoder  # noqa: E402
from bridge.send import synthetic_datagrams  # noqa: E402
from cdpr.robot import load, resolve_robot_path  # noqa: E402
from replays.replay import ReplayPacket, run_packets  # noqa: E402

HERE = Path(__file__).resolve().parent
SESSION = HERE / "session_native.mcap"
T0 = 1000.0
"""Monotonic time of the first datagram, s (not 0: the replay must keep the time base)."""
DRIVE_S = 1.5
PARK_S = 2.0
RATE_HZ = 1000.0
GAME_RATE_HZ = 60.0
ROBOT = "vrms8"
INPUT_TOPICS = ("/game/raw", "/vehicle/state", "/events")


def session_packets(seconds: float = DRIVE_S, seed: int = 5) -> list[ReplayPacket]:
    """The synthetic drive as received datagrams: t_recv = T0 + t + jitter (0-0.8 ms)."""
    rng = np.random.default_rng(seed)
    datagrams = synthetic_datagrams(seconds, GAME_RATE_HZ, fmt="native")
    jitter = rng.uniform(0.0, 8e-4, len(datagrams))
    return [ReplayPacket(data, T0 + t + float(j), "127.0.0.1:40000")
            for (t, data), j in zip(datagrams, jitter, strict=True)]


def make_session(path: Path = SESSION, seconds: float = DRIVE_S,
                 rate_hz: float = RATE_HZ) -> dict[str, object]:
    """Write the live-like session file; returns the run's summary."""
    robot = load(ROBOT)
    packets = session_packets(seconds)
    t_stop = T0 + seconds
    meta = {"robot": ROBOT, "robot_toml": resolve_robot_path(ROBOT).read_text(),
            "profile": "default", "algorithm": "classical", "method": "qp",
            "rate_hz": f"{rate_hz:g}", "format": "native", "rig": "pybullet",
            "version": "fixture", "command_line": "python tests/data/make_fixtures.py",
            "source": "live", "hold_policy": "hold"}
    return run_packets(packets, robot, decoder=make_decoder("native"), t0=T0,
                       t_end=t_stop + PARK_S + 1.0, rate_hz=rate_hz,
                       estops=[(t_stop, "duration")], out=path, metadata=meta,
                       record_topics=INPUT_TOPICS)


if __name__ == "__main__":
    summary = make_session()
    rec = summary["recorder"]
    assert isinstance(rec, dict)
    print(f"{SESSION}: {rec['written']} messages, {SESSION.stat().st_size / 1024:.0f} KiB, "
          f"{summary['ticks']} ticks, final {summary['final_mode']}, "
          f"{summary['wall_s']:.1f} s wall")
    if rec["dropped"] or rec["errors"]:
        raise SystemExit(f"dropped {rec['dropped']}, errors {rec['errors']}")
    assert math.isfinite(float(summary["sim_s"]))  # type: ignore[arg-type]
