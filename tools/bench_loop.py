"""Per-tick cost of the real-time loop's compute path, and golden traces of its outputs.

Drives the pipeline in-process as :meth:`bridge.loop.RealTimeLoop.tick` does: a game held
at the loop rate (the latest VehicleState whose ``t_recv`` is due) -> the compiled tick
(:class:`bridge.fastpath.CompiledTick`: the rig message, then the tick's objects) where it
applies, else ``Washout.step(state, t, gain)`` -> ``SetpointGenerator.compute_gated(target,
washout.limiter)`` (``--object-path``: always these), for N ticks on a robot (default
vrms8). Sources: ``synthetic`` (:func:`bridge.synthetic.
synthetic_drive`, 60 Hz), ``dirt`` (the shared DiRT Rally 2.0 capture, decoded by
:mod:`bridge.decoders.dirt`), ``f1`` (the shared F1 24 capture, decoded per packet by
:class:`bridge.decoders.f1.F1Decoder` inside the timed tick, as the loop does). The gain
ramps 0 -> 1 over the first second (the supervisor's soft start), then stays 1.
``--jitter`` makes the ticks come at irregular times (dt uniform in [0.25, 1] ms, seeded).

Prints the median and p99 (us) of each stage: ``decode`` (f1 only), ``washout`` and its
parts ``Washout.STAGE_NAMES`` (when the pipeline reports ``last_stage_s``), ``cdpr``,
``message`` (to the rig message), ``objects`` (built after it) and the ``total``.
``--save FILE.npz`` writes the trace (target poses, rates, ``limited``, setpoint lengths,
rates, tensions, motor angles, feasible); ``--compare FILE.npz`` prints the largest
absolute difference per field against such a trace (m, rad, N) and whether the
``limited`` names agree, and exits 1 when any field differs by more than ``--tol``.
Timings are measured, never asserted: the machines are shared, read ratios within one run.

Example::

    python -m tools.bench_loop --ticks 20000 --save /tmp/golden_synthetic.npz
    python -m tools.bench_loop --ticks 20000 --compare /tmp/golden_synthetic.npz
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bridge.fastpath import CompiledTick
from bridge.synthetic import synthetic_drive
from cdpr.robot import DEFAULT_ROBOT, load
from cdpr.setpoint import SetpointGenerator
from washout.messages import VehicleState
from washout.pipeline import Washout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "telemetry"
SOFT_START_S = 1.0
TARGET_FIELDS = ("position", "rpy", "quaternion", "velocity", "angular_velocity",
                 "acceleration", "angular_acceleration")
SETPOINT_FIELDS = ("lengths", "velocities", "tensions", "motor_angles")


def _game(source: str, seconds: float, input_rate_hz: float = 60.0,
          ) -> tuple[list[tuple[float, Any]], bool]:
    """(t_recv, payload) pairs in time order; payload is a VehicleState, or raw bytes for
    f1 (decoded in the tick). Returns the pairs and whether they need decoding.
    ``input_rate_hz`` is the synthetic drive's sample rate (a new sample every tick at
    1000: the sanitizer's and decoder's full path every tick, as the 1 kHz bench input)."""
    if source == "synthetic":
        return [(s.t_recv, s) for s in synthetic_drive(seconds, input_rate_hz)], False
    if source == "dirt":
        from bridge.decoders import dirt

        states = dirt.states_from_samples(dirt.load_capture(SHARED / "dr2_noorinbee_descent.npz"))
        t0 = states[0].t_recv
        return [(s.t_recv - t0, s) for s in states if s.t_recv - t0 <= seconds], False
    if source == "f1":
        data = (SHARED / "f1_24_full_lap.bin").read_bytes()
        (count,) = struct.unpack_from("<I", data, 0)
        offset, packets = 4, []
        for _ in range(count):
            t, length = struct.unpack_from("<fI", data, offset)
            offset += 8
            packets.append((float(t), data[offset:offset + length]))
            offset += length
        t0 = packets[0][0]
        return [(t - t0, d) for t, d in packets], True
    raise SystemExit(f"unknown --source {source!r}; choose synthetic, dirt or f1")


def _tick_times(n: int, rate_hz: float, jitter: bool, seed: int = 7) -> np.ndarray:
    if not jitter:
        return np.arange(n) / rate_hz
    dt = np.random.default_rng(seed).uniform(0.25e-3, 1e-3, n)
    dt[0] = 0.0
    return np.cumsum(dt)


def run(robot_name: str = DEFAULT_ROBOT, ticks: int = 10_000, source: str = "synthetic",
        rate_hz: float = 1000.0, jitter: bool = False, algorithm: str = "classical",
        input_rate_hz: float = 60.0, compiled: bool = True) -> dict[str, Any]:
    """Run the ticks; returns {"times": {stage: ndarray s}, "trace": {field: ndarray}}.

    ``compiled``: the loop's compiled tick (:class:`bridge.fastpath.CompiledTick`) where
    it applies, as the loop runs it; then ``message`` is the time to the rig message and
    ``objects`` the tick's objects built after it. Else the object path only."""
    robot = load(robot_name)
    times_t = _tick_times(ticks, rate_hz, jitter)
    game, needs_decode = _game(source, float(times_t[-1]) + 1.0, input_rate_hz)
    decoder = None
    if needs_decode:
        from bridge.decoders.f1 import F1Decoder

        decoder = F1Decoder()
    washout = Washout(robot, algorithm=algorithm)
    setpoints = SetpointGenerator(robot)
    fast = CompiledTick.of(washout, setpoints) if compiled else None
    names = tuple(getattr(Washout, "STAGE_NAMES", ()))
    stage = {k: np.zeros(ticks) for k in ("decode", "washout", "cdpr", "message", "objects",
                                          "total", *names)}
    trace: dict[str, Any] = {f: np.empty((ticks, 4 if f == "quaternion" else 3))
                             for f in TARGET_FIELDS}
    m = robot.n_cables
    trace.update({f: np.empty((ticks, m)) for f in SETPOINT_FIELDS})
    trace["feasible"] = np.empty(ticks, dtype=bool)
    trace["t"] = np.empty(ticks)
    limited: list[str] = []
    state: VehicleState | None = None
    nxt = 0
    clock = time.perf_counter
    for k in range(ticks):
        t = float(times_t[k])
        gain = min(1.0, t / SOFT_START_S)
        c0 = clock()
        while nxt < len(game) and game[nxt][0] <= t:
            payload = game[nxt][1]
            if decoder is not None:
                payload = decoder.decode(payload, game[nxt][0])
            if payload is not None:
                state = payload
            nxt += 1
        c1 = clock()
        answer = None if fast is None else fast.step(state, t, gain)
        if answer is None:  # the object path
            target = washout.step(state, t, gain)
            c2 = clock()
            sp = setpoints.compute_gated(target, washout.limiter)
            c3 = c4 = clock()
        elif answer is True:  # the message rows hold the setpoint; then the objects
            c3 = clock()
            target, sp = fast.finish()  # type: ignore[union-attr]
            c4 = clock()
            c2 = c3 - fast.setpoint_s  # type: ignore[union-attr]
        else:  # a rare limiter path: finished before the message
            target, sp = answer
            c2 = c3 = c4 = clock()
        stage["decode"][k], stage["washout"][k] = c1 - c0, c2 - c1
        stage["cdpr"][k], stage["total"][k] = c3 - c2, c4 - c0
        stage["message"][k], stage["objects"][k] = c3 - c0, c4 - c3
        parts = getattr(washout, "last_stage_s", None)
        if parts is not None:
            for name, value in zip(names, parts, strict=True):
                stage[name][k] = value
        for f in TARGET_FIELDS:
            trace[f][k] = getattr(target, f)
        for f in SETPOINT_FIELDS:
            trace[f][k] = getattr(sp, f)
        trace["feasible"][k] = sp.feasible
        trace["t"][k] = target.t
        limited.append(",".join(target.limited))
    trace["limited"] = np.array(limited)
    if decoder is None:
        del stage["decode"]
    return {"times": stage, "trace": trace}


def table(times: dict[str, np.ndarray], skip: int = 100) -> str:
    """Median and p99 per stage, us (the first ``skip`` ticks are warm-up)."""
    lines = [f"{'stage':<12s} {'p50 us':>8s} {'p99 us':>8s}"]
    for name, values in times.items():
        v = values[skip:] * 1e6
        lines.append(f"{name:<12s} {np.percentile(v, 50):8.1f} {np.percentile(v, 99):8.1f}")
    return "\n".join(lines)


def compare(trace: dict[str, Any], golden_path: str | Path) -> tuple[float, list[str]]:
    """Largest absolute difference over the numeric fields and a line per field."""
    with np.load(golden_path) as golden:
        n = min(len(trace["t"]), len(golden["t"]))  # the common first ticks
        lines, worst = [f"compared over the first {n} ticks"], 0.0
        for name in (*TARGET_FIELDS, *SETPOINT_FIELDS, "t"):
            d = float(np.max(np.abs(trace[name][:n] - golden[name][:n])))
            worst = max(worst, d if math.isfinite(d) else math.inf)
            lines.append(f"{name:<22s} max |diff| {d:.3e}")
        feas = int(np.sum(trace["feasible"][:n] != golden["feasible"][:n]))
        lim = int(np.sum(trace["limited"][:n] != golden["limited"][:n]))
        lines.append(f"feasible differs on {feas} ticks; limited differs on {lim} ticks")
        if feas or lim:
            worst = math.inf
    return worst, lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default=DEFAULT_ROBOT)
    parser.add_argument("--ticks", type=int, default=10_000)
    parser.add_argument("--source", default="synthetic", choices=("synthetic", "dirt", "f1"))
    parser.add_argument("--algorithm", default="classical", choices=("classical", "pose"))
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--jitter", action="store_true")
    parser.add_argument("--input-rate", type=float, default=60.0,
                        help="the synthetic drive's sample rate, Hz (default 60, the game's)")
    parser.add_argument("--save", help="write the output trace to this .npz")
    parser.add_argument("--compare", help="compare the output trace with this .npz")
    parser.add_argument("--tol", type=float, default=1e-9)
    parser.add_argument("--object-path", action="store_true",
                        help="without the loop's compiled tick (bridge.fastpath)")
    args = parser.parse_args(argv)
    result = run(args.robot, args.ticks, args.source, args.rate, args.jitter, args.algorithm,
                 args.input_rate, compiled=not args.object_path)
    print(f"{args.ticks} ticks, {args.source}"
          f"{f' at {args.input_rate:g} Hz' if args.source == 'synthetic' else ''}"
          f"{' jitter' if args.jitter else ''}, "
          f"{args.algorithm}, {args.robot}"
          f"{', object path' if args.object_path else ''}")
    print(table(result["times"]))
    if args.save:
        np.savez_compressed(args.save, **result["trace"])
        print(f"trace written to {args.save}")
    if args.compare:
        worst, lines = compare(result["trace"], args.compare)
        print("\n".join(lines))
        if not worst <= args.tol:
            print(f"DIFFERS from {args.compare} (worst {worst:.3e} > {args.tol:g})")
            return 1
        print(f"matches {args.compare} within {args.tol:g} (worst {worst:.3e})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
