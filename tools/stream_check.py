"""Check a recorded session against the setpoint stream's contract (DESIGN.md "The setpoint
stream (the rig's contract)"): per cable, the largest step between consecutive
``/cdpr/setpoint`` lengths, the cable speed (first difference / period) and acceleration
(second difference / period^2) they imply, against the robot's ``max_speed`` and
``max_acceleration``, and how many targets name the final shaper (``cable-rate``).

Usage: ``python -m tools.stream_check SESSION.mcap [--robot R] [--rate HZ] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cdpr.robot import Robot, load
from cdpr.shaper import NAME
from replays.recorder import read_session


def stream_stats(lengths: np.ndarray, period: float, robot: Robot | None = None
                 ) -> dict[str, Any]:
    """The contract's numbers of a (ticks, m) array of consecutive setpoint lengths (m)
    at ``period`` s: max |step| (m), max speed (m/s) and acceleration (m/s^2) over all
    cables, p99.9 of the acceleration, and, with ``robot``, the ticks beyond its limits
    (with 1e-9 relative slack for round-off)."""
    d = np.diff(lengths, axis=0)
    dd = np.diff(d, axis=0)
    out: dict[str, Any] = {
        "setpoints": int(lengths.shape[0]),
        "max_step_m": float(np.abs(d).max()) if d.size else 0.0,
        "cable_speed_max": float(np.abs(d).max() / period) if d.size else 0.0,
        "cable_accel_max": float(np.abs(dd).max() / period ** 2) if dd.size else 0.0,
        "cable_accel_p999": float(np.percentile(np.abs(dd).max(axis=1), 99.9) / period ** 2)
        if dd.size else 0.0,
    }
    if robot is not None:
        v = robot.cable_max_speed * period * (1.0 + 1e-9) + 1e-12
        a = robot.cable_max_acceleration * period ** 2 * (1.0 + 1e-9) + 1e-12
        out["speed_violations"] = int(np.any(np.abs(d) > v, axis=1).sum())
        out["accel_violations"] = int(np.any(np.abs(dd) > a, axis=1).sum())
    return out


def read_stream(path: str | Path, allow_truncated: bool = False
                ) -> tuple[np.ndarray, int, int]:
    """(lengths (ticks, m), targets, targets naming ``cable-rate``) of a session file."""
    lengths: list[list[float]] = []
    targets = shaped = 0
    for topic, _, msg in read_session(path, allow_truncated,
                                      topics=("/cdpr/setpoint", "/washout/target")):
        if topic == "/cdpr/setpoint":
            lengths.append(msg["lengths"])
        else:
            targets += 1
            shaped += NAME in msg.get("limited", ())
    return np.array(lengths, dtype=float), targets, shaped


def check(path: str | Path, robot: Robot, rate_hz: float = 1000.0,
          allow_truncated: bool = False) -> dict[str, Any]:
    """:func:`stream_stats` of a session file plus ``shaper_actions``."""
    lengths, targets, shaped = read_stream(path, allow_truncated)
    out = stream_stats(lengths, 1.0 / rate_hz, robot)
    out["targets"], out["shaper_actions"] = targets, shaped
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.stream_check",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("session")
    parser.add_argument("--robot", default="vrms8")
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--allow-truncated", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        out = check(args.session, load(args.robot), args.rate, args.allow_truncated)
    except (OSError, ValueError) as exc:
        print(f"stream_check: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f"{key:>18s}  {value:.6g}" if isinstance(value, float)
                  else f"{key:>18s}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
