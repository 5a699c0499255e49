"""Session files for sweeps and tuning from the shared captures and the synthetic drive.

Usage::

    python -m tools.make_sessions OUT_DIR [--seconds 10] [--dirt 0,40,80,120]
        [--f1 0,30] [--synthetic 1] [--robot vrms8]

Each session is ``seconds`` of one capture (``dirt``: the shared DiRT Rally 2.0 stage, raw
264-byte datagrams; ``f1``: the shared F1 24 lap, its recorder file's datagrams;
``synthetic``: the built-in drive as native datagrams) from a start time, written as
``cablesim live --rig pybullet --record --duration`` would write it (the input topics
``/game/raw``, ``/vehicle/state``, ``/events`` and the ``cablesim`` metadata; an e-stop
"duration" at the end, then the park), made without sockets on the simulated clock by
:func:`replays.replay.run_packets` as ``tests/data/make_fixtures.py`` makes the test
fixture. Deterministic: a rerun writes the same messages. The files are generated data:
never commit them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from bridge.decoders import make_decoder
from bridge.send import read_capture, synthetic_datagrams
from cdpr.robot import DEFAULT_ROBOT, load, resolve_robot_path
from replays.replay import ReplayPacket, run_packets

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "telemetry"
CAPTURES = {"dirt": ("dr2_noorinbee_descent.npz", "dirt"), "f1": ("f1_24_full_lap.bin", "f1")}
T0 = 1000.0
"""Monotonic time of a session's first datagram, s."""
PARK_S = 2.0
INPUT_TOPICS = ("/game/raw", "/vehicle/state", "/events")


def datagrams(capture: str, start: float, seconds: float) -> tuple[list[tuple[float, bytes]],
                                                                   str]:
    """(seconds from the segment start, datagram) of ``capture`` in [start, start + seconds],
    and the wire format."""
    if capture == "synthetic":
        items = synthetic_datagrams(start + seconds, 60.0, fmt="native")
        fmt = "native"
    else:
        name, fmt = CAPTURES[capture]
        items = read_capture(SHARED / name)
    out = [(t - start, d) for t, d in items if start <= t <= start + seconds]
    if not out:
        raise ValueError(f"{capture}: no datagrams in [{start}, {start + seconds}] s")
    return out, fmt


def make_session(path: Path, capture: str, start: float, seconds: float,
                 robot_name: str = DEFAULT_ROBOT) -> dict[str, Any]:
    """Write one session file; returns the run's summary."""
    items, fmt = datagrams(capture, start, seconds)
    packets = [ReplayPacket(d, T0 + t, "127.0.0.1:40000") for t, d in items]
    t_stop = T0 + seconds
    meta = {"robot": robot_name, "robot_toml": resolve_robot_path(robot_name).read_text(),
            "profile": "default", "algorithm": "classical", "method": "qp",
            "rate_hz": "1000", "format": fmt, "rig": "pybullet", "version": "make_sessions",
            "command_line": " ".join(sys.argv), "source": "live", "hold_policy": "hold",
            "capture": f"{capture} {start:g}-{start + seconds:g} s"}
    return run_packets(packets, load(robot_name), decoder=make_decoder(fmt), t0=T0,
                       t_end=t_stop + PARK_S, estops=[(t_stop, "duration")], out=path,
                       metadata=meta, record_topics=INPUT_TOPICS)


def _starts(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="folder for the session files")
    p.add_argument("--seconds", type=float, default=10.0, help="length of each session, s")
    p.add_argument("--dirt", default="0,40,80,120", help="start times in the DiRT stage, s")
    p.add_argument("--f1", default="0,30", help="start times in the F1 lap, s")
    p.add_argument("--synthetic", type=int, default=1, help="synthetic-drive sessions")
    p.add_argument("--robot", default=DEFAULT_ROBOT)
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [("dirt", s) for s in _starts(args.dirt)] + [("f1", s) for s in _starts(args.f1)]
    jobs += [("synthetic", 10.0 * k) for k in range(args.synthetic)]
    for capture, start in jobs:
        path = out / f"{capture}_{start:03.0f}.mcap"
        s = make_session(path, capture, start, args.seconds, args.robot)
        print(f"{path}: {s['ticks']} ticks, {s['packets']} packets, final {s['final_mode']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
