"""The plant's reference traces: a fixed setpoint stream fed straight into the plant.

Usage::

    python -m tools.plant_reference [--out tests/data/plant_reference.npz] [--check]

Why: the plant's implementation may change (compiled kernels, issue 16) but not its
trajectories. This tool captures, once, a stretch of setpoints of the shared DiRT Rally 2.0
stage that holds its hardest manoeuvre (the largest plant-vs-setpoint tension error of a
full replay, ~140.65 s in: a 280 N setpoint step where the gate meets its planning bound),
for vrms8 and hir8, and stores it in the fixture with the traces that
:class:`replays.plant.CablePlant` produces from it, fed DIRECTLY (not through the washout,
so a change of the cueing, limiter or gate does not invalidate it):

* vrms8: drives ``servo`` and ``robust-pid``; hir8: ``double-loop`` (refused on vrms8).
* The plant is reset to the stream's first target pose (at rest, static tensions), then
  each tick does ``plant.step(setpoint, target)`` and ``plant.state()`` (as
  :class:`replays.plant.PybulletRig` does at 1 kHz).
* Stored every :data:`EVERY` ticks: true pose, com velocity and angular velocity (pybullet),
  the RigState (encoder lengths, tensions, estimated position / rpy); over every tick: the
  per-cable sum, min and max of the tensions and the sum of the encoder lengths.

The stream is stored quantised (lengths and pose 1e-7 m / rad, velocities 1e-5 m/s and
rad/s, tensions 1e-2 N) as int64 second differences, so that the fixture stays < 300 kB;
:func:`load_stream` rebuilds the same float64 values on every machine (cumulative integer
sums times the step), and those are what the traces were made from.

``--check`` replays the stored stream into the current plant and prints the largest
difference per trace (what ``tests/test_plant_reference.py`` asserts).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from cdpr.robot import Robot, load
from cdpr.setpoint import CableSetpoint

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "plant_reference.npz"
SHARED = ROOT.parent / "shared" / "data" / "telemetry"
WINDOW_S = (139.5, 141.5)
"""The stretch of the DiRT stage stored (s from its first datagram): the hardest manoeuvre."""
PRE_ROLL_S = 20.0
"""The pipeline runs this long before the window (washout and supervisor settled)."""
EVERY = 20
"""Ticks between stored trace samples."""
CASES = (("vrms8", "servo"), ("vrms8", "robust-pid"), ("hir8", "double-loop"))
QUANTA = {"lengths": 1e-7, "velocities": 1e-5, "tensions": 1e-2, "position": 1e-7,
          "rpy": 1e-7, "velocity": 1e-5, "angular_velocity": 1e-5}
"""Quantisation step of each stream field (m, m/s, N, rad, rad/s)."""
TRACES = ("true_position", "true_rpy", "com_velocity", "angular_velocity", "lengths",
          "tensions", "position", "rpy")


@dataclass(frozen=True)
class Target:
    """The desired platform state the robust-pid drive servos on (m, rad, m/s, rad/s)."""

    position: np.ndarray
    rpy: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray


def capture_stream(robot: str) -> dict[str, np.ndarray]:
    """The setpoints and targets of the window, from the live pipeline on the DiRT stage
    (its datagrams through :func:`replays.replay.run_packets`, recorded and read back)."""
    from bridge.decoders import make_decoder
    from bridge.send import read_capture
    from replays.recorder import read_session
    from replays.replay import ReplayPacket, run_packets

    lo, hi = WINDOW_S
    items = read_capture(SHARED / "dr2_noorinbee_descent.npz")
    packets = [ReplayPacket(d, t, "dirt") for t, d in items if lo - PRE_ROLL_S <= t <= hi]
    t0 = packets[0].t_recv
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "stream.mcap"
        run_packets(packets, load(robot), decoder=make_decoder("dirt"), t0=t0, t_end=hi,
                    out=out, record_raw=False,
                    record_topics={"/cdpr/setpoint", "/washout/target"})
        rows: dict[str, dict[int, Any]] = {"/cdpr/setpoint": {}, "/washout/target": {}}
        for topic, t, msg in read_session(out, topics=rows):
            if t >= lo - 1e-9:  # tick times share the capture's time base
                rows[topic][round(t * 1e3)] = msg
    ticks = sorted(set(rows["/cdpr/setpoint"]) & set(rows["/washout/target"]))
    sp = [rows["/cdpr/setpoint"][k] for k in ticks]
    tg = [rows["/washout/target"][k] for k in ticks]
    return {"lengths": np.array([m["lengths"] for m in sp], dtype=float),
            "velocities": np.array([m["velocities"] for m in sp], dtype=float),
            "tensions": np.array([m["tensions"] for m in sp], dtype=float),
            "position": np.array([m["position"] for m in tg], dtype=float),
            "rpy": np.array([m["rpy"] for m in tg], dtype=float),
            "velocity": np.array([m["velocity"] for m in tg], dtype=float),
            "angular_velocity": np.array([m["angular_velocity"] for m in tg], dtype=float)}


def quantise(stream: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Each field as int64 second differences of round(x / quantum) (the first two rows
    as first differences): small integers, which compress to ~1.5 bytes."""
    out = {}
    for key, q in QUANTA.items():
        ints = np.round(stream[key] / q).astype(np.int64)
        first = np.concatenate([ints[:1], np.diff(ints, axis=0)])
        out[key] = np.concatenate([first[:1], np.diff(first, axis=0)])
    return out


def dequantise(stored: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The float64 stream of :func:`quantise`'s output (exact: integer sums times q)."""
    return {key: np.cumsum(np.cumsum(stored[key], axis=0), axis=0) * q
            for key, q in QUANTA.items()}


def run_reference(robot: Robot, drive: str, stream: dict[str, np.ndarray]
                  ) -> dict[str, np.ndarray]:
    """The plant's traces for ``stream`` (module docstring)."""
    from replays.plant import CablePlant

    plant = CablePlant(robot, dt=1e-3, drive=drive)
    try:
        plant.reset(np.concatenate([stream["position"][0], stream["rpy"][0]]))
        n = stream["lengths"].shape[0]
        m = robot.n_cables
        samples: dict[str, list[np.ndarray]] = {k: [] for k in TRACES}
        t_sum, t_min, t_max = np.zeros(m), np.full(m, np.inf), np.full(m, -np.inf)
        l_sum = np.zeros(m)
        for k in range(n):
            setpoint = CableSetpoint(k * 1e-3, stream["lengths"][k], stream["velocities"][k],
                                     stream["tensions"][k], np.zeros(m), True, "qp")
            target = Target(stream["position"][k], stream["rpy"][k], stream["velocity"][k],
                            stream["angular_velocity"][k])
            plant.step(setpoint, target)
            state = plant.state()
            t_sum += state.tensions
            t_min = np.minimum(t_min, state.tensions)
            t_max = np.maximum(t_max, state.tensions)
            l_sum += state.lengths
            if k % EVERY == EVERY - 1:
                vel, omega = pb.getBaseVelocity(plant._body, physicsClientId=plant._client)
                for key, value in (("true_position", state.true_position),
                                   ("true_rpy", state.true_rpy), ("com_velocity", vel),
                                   ("angular_velocity", omega), ("lengths", state.lengths),
                                   ("tensions", state.tensions), ("position", state.position),
                                   ("rpy", state.rpy)):
                    samples[key].append(np.array(value, dtype=float))
        out = {k: np.array(v) for k, v in samples.items()}
        out.update({"tension_sum": t_sum, "tension_min": t_min, "tension_max": t_max,
                    "length_sum": l_sum,
                    "counters": np.array([plant.rejected_setpoints, plant.estimate_failures])})
        return out
    finally:
        plant.close()


def load_stream(path: Path, robot: str) -> dict[str, np.ndarray]:
    """The stored stream of ``robot`` (float64, as the traces were made from)."""
    with np.load(path) as data:
        return dequantise({key: data[f"{robot}/stream/{key}"] for key in QUANTA})


def load_traces(path: Path, robot: str, drive: str) -> dict[str, np.ndarray]:
    """The stored traces of one case."""
    prefix = f"{robot}/{drive}/"
    with np.load(path) as data:
        return {k[len(prefix):]: data[k] for k in data.files if k.startswith(prefix)}


def _commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "replays"], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" (replays/ modified)" if dirty else "")


def build(path: Path) -> None:
    """Capture the streams, run every case, write the fixture."""
    arrays: dict[str, np.ndarray] = {}
    for robot in sorted({r for r, _ in CASES}):
        stored = quantise(capture_stream(robot))
        arrays.update({f"{robot}/stream/{k}": v for k, v in stored.items()})
        stream = dequantise(stored)
        for name, drive in CASES:
            if name == robot:
                traces = run_reference(load(robot), drive, stream)
                arrays.update({f"{robot}/{drive}/{k}": v for k, v in traces.items()})
    meta = {"commit": _commit(), "window_s": list(WINDOW_S), "every": EVERY,
            "capture": "dr2_noorinbee_descent.npz", "cases": [list(c) for c in CASES]}
    arrays["meta"] = np.array(repr(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB), {meta}")


def check(path: Path) -> dict[str, float]:
    """The largest |current - stored| per case and trace."""
    worst: dict[str, float] = {}
    for robot, drive in CASES:
        ref = load_traces(path, robot, drive)
        new = run_reference(load(robot), drive, load_stream(path, robot))
        for key, value in new.items():
            worst[f"{robot}/{drive}/{key}"] = float(np.max(np.abs(value - ref[key])))
    return worst


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=FIXTURE)
    p.add_argument("--check", action="store_true", help="compare the current plant")
    args = p.parse_args(argv)
    if args.check:
        for key, value in check(args.out).items():
            print(f"{key:<40} {value:.3e}")
        return 0
    build(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
