"""Replay speed: x-real-time of ``cablesim replay --speed max --out`` per drive, and per stage.

Usage::

    python -m tools.replay_bench [--seconds S] [--drive servo,robust-pid,double-loop]
        [--session FILE] [--no-out] [--profile] [--json]

The session is the shared DiRT Rally 2.0 stage (``../shared/data/telemetry/
dr2_noorinbee_descent.npz``, ~202 s): its datagrams (:func:`bridge.send.read_capture`) go
through :func:`replays.replay.run_packets` once, recorded with ``/game/raw`` into a session
MCAP (as ``live --record`` records one), cut to ``--seconds`` (default: all of it). Then
each drive replays it as ``cablesim replay SESSION --speed max --out X.mcap`` does
(:func:`replays.replay.replay_session`: decode, the fused washout / limiter / gate /
setpoint tick, the plant, the recording): servo and robust-pid on vrms8, double-loop on
hir8 (refused on vrms8, whose cables may be commanded faster than its motor runs).

A row per drive: simulated s, wall s of the whole ``replay_session`` call (session load
included), x real time (sim / wall), process CPU s and its x real time (sim / CPU: the
speed on an otherwise idle core), the schedule's own x real time (the summary's
``speed_up``: the ticks only), main-thread and "writer" CPU us per tick (the process's
CPU less the main thread's during the ticks: the recorder's threads, and the set-up
and session load), the recorder's own threads measured in them (writer thread,
zstd compressor thread: ``writer_cpu_s`` / ``compress_cpu_s`` of its statistics, and
the writer thread's time in its compiled splice kernels, GIL released: ``splice_s``), the
output file's size, and the loop's per-stage main-thread CPU us per tick (decode,
washout, setpoint, rig = the tick's target and setpoint objects, built before the send
since the plant lends no message rows, and the plant's send + feedback, record; the
washout's parts in parentheses: the sanitizer's plan and kernel, the cueing, the
limiter's tracking, the gate's kinematics and tensions, from the compiled tick's clock).
The box is
shared: compare the rows of one run, not runs of different times. ``--profile`` prints
cProfile's top functions of the first drive's replay. ``--blocks 0,1024 --reps 3``
alternates the recorder's column block size (:data:`replays.recorder.BLOCK_ITEMS`; 0:
the per-message path) run by run in one process, for a comparison the box's drifting
load does not skew. ``--no-out`` replays without
recording (``cablesim replay --speed max`` without ``--out``: the main thread alone, no
writer thread taking the GIL).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from cdpr.robot import load

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "telemetry"
DIRT = SHARED / "dr2_noorinbee_descent.npz"
ROBOT_OF = {"servo": "vrms8", "robust-pid": "vrms8", "double-loop": "hir8"}
"""The robot each drive is measured on (double-loop cannot carry vrms8)."""


def make_session(path: Path, robot: str = "vrms8", seconds: float = math.inf) -> Path:
    """Record the DiRT stage's first ``seconds`` as a session with ``/game/raw`` (what
    ``live --record`` + ``send`` records), through the pipeline into the plant once."""
    from bridge.decoders import make_decoder
    from bridge.send import read_capture
    from replays.replay import ReplayPacket, _session_metadata, run_packets

    items = read_capture(DIRT)
    packets = [ReplayPacket(d, t, "dirt") for t, d in items if t <= seconds]
    r = load(robot)
    meta = _session_metadata(robot, "", "default", "classical", "qp", 1000.0, "dirt",
                             "live", {})
    run_packets(packets, r, decoder=make_decoder("dirt"), t0=packets[0].t_recv,
                t_end=packets[-1].t_recv, out=path, metadata=meta)
    return path


def bench_drive(session: Path, drive: str, out: Path | None) -> dict[str, Any]:
    """One ``replay --speed max --out`` of ``session`` with ``drive``: the summary's
    speed keys."""
    from replays.replay import replay_session

    start, cpu = time.perf_counter(), time.process_time()
    s = replay_session(session, out=out, drive=drive, robot=ROBOT_OF[drive])
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    ticks = max(s["ticks"], 1)
    rec = s.get("recorder") or {}
    return {"drive": drive, "robot": ROBOT_OF[drive], "sim_s": s["sim_s"],
            "wall_s": wall, "x_real_time": s["sim_s"] / wall, "cpu_s": cpu,
            "cpu_x_real_time": s["sim_s"] / cpu,
            "loop_x_real_time": s["speed_up"], "loop_cpu_x_real_time": s["cpu_speed_up"],
            "main_cpu_us": 1e6 * s["cpu_s"]["main"] / ticks,
            "writer_cpu_us": 1e6 * s["cpu_s"]["other_threads"] / ticks,
            "recorder_cpu_us": 1e6 * rec.get("writer_cpu_s", math.nan) / ticks,
            "compress_cpu_us": 1e6 * rec.get("compress_cpu_s", math.nan) / ticks,
            "splice_us": 1e6 * rec.get("splice_s", math.nan) / ticks,
            "out_mb": out.stat().st_size / 1e6 if out is not None and out.exists() else math.nan,
            "recorder_wait_s": s["recorder_wait_s"],
            "stage_us": s["stage_us"], "washout_us": s.get("washout_us") or {},
            "us_per_tick": 1e6 * wall / ticks,
            "plant_tension_min_n": s["plant_tension_min_n"],
            "plant_tension_max_n": s["plant_tension_max_n"],
            "slack_ticks": s["plant_slack_ticks"]}


def format_row(r: dict[str, Any]) -> str:
    stages = "  ".join(f"{k} {v:5.1f}" for k, v in r["stage_us"].items())
    parts = " ".join(f"{k} {v:.1f}" for k, v in r.get("washout_us", {}).items())
    if parts:
        stages += f" (washout: {parts})"
    return (f"{r['drive']:<11} {r['robot']:<6} {r['sim_s']:6.1f} s in {r['wall_s']:6.2f} s "
            f"= x{r['x_real_time']:5.1f} real time ({r['us_per_tick']:5.1f} us/tick; process "
            f"CPU {r['cpu_s']:.1f} s = x{r['cpu_x_real_time']:5.1f}; loop x"
            f"{r['loop_x_real_time']:.1f}; CPU us/tick main {r['main_cpu_us']:.0f} writer "
            f"{r['writer_cpu_us']:.0f}, recorder thread {r['recorder_cpu_us']:.0f} (GIL "
            f"released in its kernels {r.get('splice_us', math.nan):.0f}) + zstd "
            f"{r['compress_cpu_us']:.0f}; {r['out_mb']:.1f} MB)  per tick us: {stages}  plant "
            f"{r['plant_tension_min_n']:.0f}..{r['plant_tension_max_n']:.0f} N, "
            f"{r['slack_ticks']} slack")


def int_list(text: str) -> list[int | None]:
    """An argparse type: comma-separated integers (``--blocks 0,1024``)."""
    try:
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of integers: {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=math.inf, help="session length, s")
    p.add_argument("--drive", default="servo,robust-pid,double-loop")
    p.add_argument("--session", type=Path, help="an existing session MCAP (vrms8)")
    p.add_argument("--no-out", action="store_true", help="replay without recording")
    p.add_argument("--profile", action="store_true", help="cProfile the first drive")
    p.add_argument("--blocks", type=int_list, default=[None],
                   help="recorder column block sizes to alternate per drive, e.g. 0,1024 "
                        "(replays.recorder.BLOCK_ITEMS; 0: per message), --reps times")
    p.add_argument("--reps", type=int, default=1, help="runs per drive (and block size)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    drives = args.drive.split(",")
    unknown = [d for d in drives if d not in ROBOT_OF]
    if unknown:
        print(f"replay_bench: --drive: unknown drive {unknown[0]!r} (expected one of "
              f"{', '.join(ROBOT_OF)})", file=sys.stderr)
        return 2
    blocks: list[int | None] = args.blocks
    if args.reps < 1:
        print("replay_bench: --reps: must be >= 1", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        session = args.session or make_session(tmp / "session.mcap", seconds=args.seconds)
        runs = [(drive, block) for drive in drives for _ in range(args.reps)
                for block in blocks]  # alternated: the box's load drifts
        for k, (drive, block) in enumerate(runs):
            out = None if args.no_out else tmp / f"replay-{drive}.mcap"
            if block is not None:
                import replays.recorder

                replays.recorder.BLOCK_ITEMS = block  # type: ignore[attr-defined]
            if args.profile and k == 0:
                import cProfile
                import pstats

                prof = cProfile.Profile()
                prof.enable()
                row = bench_drive(session, drive, out)
                prof.disable()
                pstats.Stats(prof).sort_stats("tottime").print_stats(30)
            else:
                row = bench_drive(session, drive, out)
            row["block_items"] = block
            rows.append(row)
            if not args.json:
                print(("" if block is None else f"block {block:5d} ") + format_row(row),
                      flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
