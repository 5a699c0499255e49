"""Plant tensions and cueing against the payload: issue 18's second aim.

Usage::

    python -m tools.payload_bench [--payloads 60,90,110,120,150,150@5cm]
        [--drive servo,robust-pid] [--start S] [--seconds S] [--no-cueing] [--json]

For each true plant payload (``KG``, or ``KG@Ncm``: the com offset by N cm in x and y,
as ``replay --plant-mass KG --plant-com X,Y,Z``) and each drive, the shared DiRT Rally
2.0 stage (``[start, start + seconds]``; default the whole ~202 s) runs through the live
pipeline into the pybullet plant (:func:`tools.tension_bench.run_one`,
:func:`replays.replay.run_packets`). The bridge is not told the payload: it estimates it
in the soft start (:mod:`bridge.payload`) and uses the estimate from then on. A row per
run: the estimate, the plant's tension range, slack ticks and ticks outside the robot's
limits, the plant-minus-setpoint error (rms, p99, max; and ``in use``: from the tick
the estimate is in use on, the aim's error; and ``running``: from the supervisor's
``running`` event after it, the soft start over, i.e. without the plant's bounce that
weighing a payload other than the file's sets off), the limiter's back-off
(``feasibility``) and the final shaper's (``cable-rate``) action counts, and the cueing
correlations of fx, fy, roll and pitch (:func:`washout.evaluate.evaluate` of the targets
recorded to a temporary MCAP file and read back).

The aim: at 60 and 150 kg (com offset included) the plant stays inside [min, max], no
slack, and the error is no larger than at the nominal 110 kg, for each drive. The 25 s
window from 10 s (``--start 10 --seconds 25``) holds the stage's hardest tension swings
at 150 kg; ``make bench`` runs the whole stage.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cdpr.payload import plant_robot
from cdpr.robot import DEFAULT_ROBOT, Robot, load
from tools.tension_bench import number, run_one

PAYLOADS = "60,90,110,120,150,150@5cm"
DRIVES = "servo,robust-pid"
CUE_AXES = ("fx", "fy", "roll", "pitch")


def parse_payload(spec: str, robot: Robot) -> tuple[float, str | None]:
    """``KG`` or ``KG@Ncm`` -> (mass kg, ``--plant-com`` string or None): N cm added to the
    file's com in x and y."""
    mass_s, _, off_s = spec.partition("@")
    try:
        mass = float(mass_s)
        off = float(off_s.removesuffix("cm")) * 0.01 if off_s else 0.0
    except ValueError:
        raise ValueError(f"--payloads: {spec!r} is not KG or KG@Ncm") from None
    if not off:
        return mass, None
    c = [float(v) for v in robot.com]
    return mass, f"{c[0] + off},{c[1] + off},{c[2]}"


TOPICS = ("/vehicle/state", "/washout/target", "/cdpr/setpoint", "/rig/state", "/events")


def recorded(path: Path, robot: Robot) -> dict[str, Any]:
    """From the run's recording: the cueing correlations per axis of the targets against
    the vehicle states, and the plant-minus-setpoint tension error from the tick the
    payload estimate is in use (the ``/events`` line ending "in use"; before it the
    plant carries a payload the setpoints do not know: the soft start's weighing)."""
    from mcap.reader import make_reader

    from replays.plant_stats import tension_error
    from replays.replay import target_from_json, vehicle_state_from_json
    from replays.report import read_for_report
    from washout.evaluate import evaluate
    from washout.profile import load_profile

    s = read_for_report(path).series
    targets = [target_from_json(m) for m in s["/washout/target"].msgs]
    states = [vehicle_state_from_json(m) for m in s["/vehicle/state"].msgs]
    metrics = evaluate(states, targets, head_offset=load_profile("default").head.offset,
                       robot=robot)
    corr = dict(zip(metrics.axes, metrics.correlation, strict=True))
    rig, setp = s["/rig/state"], s["/cdpr/setpoint"]
    t_use = t_run = None
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/events"]):
            event = json.loads(message.data)
            if t_use is None and str(event.get("reason", "")).endswith("in use"):
                t_use = message.log_time
            if t_use is not None and event.get("mode") == "running":
                t_run = message.log_time
                break
    n = robot.n_cables
    plant_t, sp_t = rig.array("tensions", n), setp.array("tensions", n)
    k = min(len(plant_t), len(sp_t))
    ns = np.array(setp.ns[:k])
    start = 0 if t_use is None else int(np.searchsorted(ns, t_use))
    run = None if t_run is None else int(np.searchsorted(ns, t_run))
    return {"cueing_correlation": {axis: corr[axis] for axis in CUE_AXES},
            "estimate_in_use_s": None if t_use is None else (t_use - setp.ns[0]) * 1e-9,
            "error_in_use_n": tension_error(plant_t[start:k], sp_t[start:k]),
            "error_running_n": None if run is None or run >= k else
            tension_error(plant_t[run:k], sp_t[run:k])}


def run_payload(robot: Robot, spec: str, drive: str, start: float, seconds: float,
                with_cueing: bool = True) -> dict[str, Any]:
    """One payload through one drive on the DiRT stage: the bench's row."""
    mass, com = parse_payload(spec, robot)
    plant = plant_robot(robot, mass, com)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.mcap" if with_cueing else None
        row = run_one(robot, "dirt", drive, start, seconds, plant=plant, out=out,
                      record_topics=TOPICS if out else None)
        row.update(recorded(out, robot) if out is not None else
                   {"cueing_correlation": None, "error_in_use_n": None,
                    "error_running_n": None})
    limits = row.get("limits") or {}
    row.update({"payload": spec, "plant_mass_kg": mass, "plant_com": com,
                "backoff_actions": int(limits.get("feasibility", 0)),
                "shaper_actions": int(limits.get("cable-rate", 0))})
    return row


def format_row(r: dict[str, Any]) -> str:
    f = number

    cue = r.get("cueing_correlation")
    cue_s = "" if not cue else "  corr " + "/".join(f(cue[a], ".2f") for a in CUE_AXES)
    use = r.get("error_in_use_n")
    use_s = "" if not use else (f"  in use {f(use['rms'], '4.1f')}/{f(use['p99'], '4.1f')}/"
                                f"{f(use['max'], '5.1f')} N")
    run = r.get("error_running_n")
    if run:
        use_s += (f"  running {f(run['rms'], '4.1f')}/{f(run['p99'], '4.1f')}/"
                  f"{f(run['max'], '5.1f')} N")
    return (f"{r['payload']:<9} {r['drive']:<10} {f(r['seconds'], '5.1f')} s  est "
            f"{f(r['payload_kg'], '5.1f')} kg  plant {f(r['plant_tension_min_n'], '5.1f')}"
            f"..{f(r['plant_tension_max_n'], '5.1f')} N  slack {r['slack_ticks']}  out "
            f"{r['below_min_ticks']}/{r['above_max_ticks']}  err {f(r['error_rms_n'], '4.1f')}"
            f"/{f(r['error_p99_n'], '4.1f')}/{f(r['error_max_n'], '5.1f')} N  backoff "
            f"{r['backoff_actions']} shaper {r['shaper_actions']}{use_s}{cue_s}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--payloads", default=PAYLOADS, help="KG or KG@Ncm, comma-separated")
    p.add_argument("--drive", default=DRIVES)
    p.add_argument("--start", type=float, default=0.0, help="segment start, s")
    p.add_argument("--seconds", type=float, default=210.0, help="segment length, s")
    p.add_argument("--robot", default=DEFAULT_ROBOT)
    p.add_argument("--no-cueing", action="store_true", help="skip the cueing metrics")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = []
    try:
        robot = load(args.robot)
        for spec in args.payloads.split(","):
            for drive in args.drive.split(","):
                row = run_payload(robot, spec, drive, args.start, args.seconds,
                                  not args.no_cueing)
                rows.append(row)
                if not args.json:
                    print(format_row(row), flush=True)
    except ValueError as exc:
        print(f"payload_bench: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
