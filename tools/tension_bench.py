"""Plant tensions against the limits: the shared captures through each drive.

Usage::

    python -m tools.tension_bench [--capture dirt,f1,synthetic] [--drive servo,...]
        [--start S] [--seconds S] [--robot vrms8] [--json]

Each capture (``dirt``: the shared DiRT Rally 2.0 stage, ``../shared/data/telemetry/
dr2_noorinbee_descent.npz``, decoded causally as the live decoder does; ``f1``: the
shared F1 24 lap, raw datagrams through the f1 decoder; ``synthetic``: the built-in
drive, :func:`bridge.synthetic.synthetic_drive`) is cut to ``[start, start + seconds]``
and run through the live pipeline into the pybullet plant
(:func:`replays.replay.run_packets`, no recording) once per drive. A row per run: the
plant's tension range, slack ticks, ticks outside the robot's limits and the
plant-minus-setpoint tension error (:mod:`replays.plant_stats`).

The tension error is what sizes the robot file's ``[tension] margin``: the gate and the
tension distribution keep the setpoints ``margin`` inside the limits, so the plant stays
inside them when ``margin`` exceeds the drive's largest error (with the margin applied,
re-run this and check ``max`` stays below it; ``make bench`` runs the full segments).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from cdpr.robot import DEFAULT_ROBOT, Robot, load
from replays.plant import DRIVES
from replays.replay import ReplayPacket, VehicleStateDecoder, run_packets

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "telemetry"
CAPTURES = ("dirt", "f1", "synthetic")


def capture_packets(name: str, start: float, seconds: float
                    ) -> tuple[list[ReplayPacket], Any, float, float]:
    """(packets, decoder, t0, t_end) of ``seconds`` of capture ``name`` from ``start`` s."""
    if name == "dirt":
        from bridge.decoders import dirt

        states = dirt.states_from_samples(dirt.load_capture(SHARED / "dr2_noorinbee_descent.npz"),
                                          causal=True)
        items: list[tuple[float, Any]] = [(s.t_recv, s) for s in states]
        decoder: Any = VehicleStateDecoder()
    elif name == "f1":
        from bridge.decoders import make_decoder
        from bridge.send import read_capture

        items = list(read_capture(SHARED / "f1_24_full_lap.bin"))
        decoder = make_decoder("f1")
    elif name == "synthetic":
        from bridge.synthetic import synthetic_drive

        items = [(s.t_recv, s) for s in synthetic_drive(start + seconds + 1.0)]
        decoder = VehicleStateDecoder()
    else:
        raise ValueError(f"--capture: unknown capture {name!r} (expected one of "
                         f"{', '.join(CAPTURES)})")
    t_first = items[0][0]
    lo, hi = t_first + start, t_first + start + seconds
    packets = [ReplayPacket(d, t, name) for t, d in items if lo <= t <= hi]
    if not packets:
        raise ValueError(f"--start: capture {name} has no packets in [{start}, "
                         f"{start + seconds}] s")
    return packets, decoder, packets[0].t_recv, hi


def run_one(robot: Robot, capture: str, drive: str, start: float, seconds: float, *,
            plant: Robot | None = None, out: str | Path | None = None,
            record_topics: tuple[str, ...] | None = None) -> dict[str, Any]:
    """One capture segment through one drive: the replay summary's plant keys.

    ``plant``: the plant's true platform (``replay --plant-mass/--plant-com``; the bridge
    estimates it in the soft start); ``out``/``record_topics``: record those topics there
    (MCAP)."""
    packets, decoder, t0, t_end = capture_packets(capture, start, seconds)
    s = run_packets(packets, robot, decoder=decoder, t0=t0, t_end=t_end, drive=drive,
                    record_raw=False, plant=plant, out=out, record_topics=record_topics)
    err = s["plant_tension_error_n"]
    return {"capture": capture, "drive": drive, "start_s": start, "seconds": s["sim_s"],
            "plant_tension_min_n": s["plant_tension_min_n"],
            "plant_tension_max_n": s["plant_tension_max_n"],
            "setpoint_tension_min_n": s["tension_min_n"],
            "setpoint_tension_max_n": s["tension_max_n"],
            "slack_ticks": s["plant_slack_ticks"], "below_min_ticks": s["plant_below_min_ticks"],
            "above_max_ticks": s["plant_above_max_ticks"], "error_rms_n": err["rms"],
            "error_p99_n": err["p99"], "error_max_n": err["max"],
            "cable_speed_max": s["cable_speed_max"], "cable_accel_max": s["cable_accel_max"],
            "speed_up": s["speed_up"], "limits": s.get("limits", {}),
            "shaper_actions": s["shaper_actions"], "payload_kg": s.get("payload_kg"),
            "payload_com_m": s.get("payload_com_m")}


def number(v: Any, spec: str) -> str:
    """``v`` formatted by ``spec``, or "-" for a missing or non-finite value."""
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
        else format(v, spec)


def format_row(r: dict[str, Any]) -> str:
    f = number

    return (f"{r['capture']:<9} {r['drive']:<11} {f(r['seconds'], '5.1f')} s  plant "
            f"{f(r['plant_tension_min_n'], '6.1f')} .. {f(r['plant_tension_max_n'], '6.1f')} N"
            f"  setpoint {f(r['setpoint_tension_min_n'], '5.1f')} .. "
            f"{f(r['setpoint_tension_max_n'], '5.1f')} N  slack {r['slack_ticks']}  out "
            f"{r['below_min_ticks']}/{r['above_max_ticks']}  error rms "
            f"{f(r['error_rms_n'], '5.1f')} p99 {f(r['error_p99_n'], '5.1f')} max "
            f"{f(r['error_max_n'], '6.1f')} N  ({f(r['speed_up'], '.2f')}x)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--capture", default=",".join(CAPTURES))
    p.add_argument("--drive", default=",".join(DRIVES))
    p.add_argument("--start", type=float, default=0.0, help="segment start, s")
    p.add_argument("--seconds", type=float, default=20.0, help="segment length, s")
    p.add_argument("--robot", default=DEFAULT_ROBOT)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        robot = load(args.robot)
        rows = []
        for capture in args.capture.split(","):
            for drive in args.drive.split(","):
                try:
                    row = run_one(robot, capture, drive, args.start, args.seconds)
                except ValueError as exc:  # a drive that cannot carry this robot
                    if drive not in DRIVES:
                        raise
                    row = {"capture": capture, "drive": drive, "refused": str(exc)}
                    if not args.json:
                        print(f"{capture:<9} {drive:<11} refused: {exc}", flush=True)
                    rows.append(row)
                    continue
                rows.append(row)
                if not args.json:
                    print(format_row(row), flush=True)
    except ValueError as exc:
        print(f"tension_bench: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
