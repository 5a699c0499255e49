"""Sweep throughput: the same combinations serially in one process, then on a LocalCluster.

Usage::

    python -m tools.sweep_bench SESSION.mcap... [--profile default,sport] [--workers 2]
        [--no-compare] [--json]

Serial: :func:`replays.sweep.run_combination` for each combination in turn in this process
(what a loop of ``cablesim replay --report`` does, without the process starts and plots);
then :func:`replays.sweep.run_sweep` on a LocalCluster of ``--workers`` processes, cluster
start included. Both start cold (imports and kernel cache loads are in both times). Prints
the wall times, their ratio, the load average before and after, whether every row equals
its serial twin (except the measured keys) and the workers' peak RSS per task.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

from replays.sweep import (
    MEASURED_KEYS,
    TASK_PREFIX,
    check_inputs,
    combinations,
    run_combination,
    run_sweep,
)


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    def keep(row: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in row.items() if k.split(".")[0] not in MEASURED_KEYS
                and not k.startswith(TASK_PREFIX)}

    return keep(a) == keep(b)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sessions", nargs="+")
    p.add_argument("--profile", default="default,sport")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-compare", action="store_true")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    profiles = args.profile.split(",")
    data, shipped, robot = check_inputs(args.sessions, profiles, None, None, None)
    combos = combinations(args.sessions, profiles, None, None)
    load0 = os.getloadavg()
    t = time.perf_counter()
    serial = [run_combination(data[c.session], c, shipped[str(c.profile)], robot,
                              not args.no_compare) for c in combos]
    serial_s = time.perf_counter() - t
    load1 = os.getloadavg()
    result = run_sweep(combos, data, shipped, robot, workers=args.workers,
                       compare=not args.no_compare)
    load2 = os.getloadavg()
    rows = result["rows"]
    out = {"combinations": len(combos), "workers": result["workers"], "serial_s": serial_s,
           "sweep_s": result["wall_s"], "ratio": result["wall_s"] / serial_s,
           "rows_equal_serial": all(_same(a, b) for a, b in zip(serial, rows, strict=True)),
           "errors": sum(r.get("error") is not None for r in rows),
           "serial_task_s": [r[f"{TASK_PREFIX}wall_s"] for r in serial],
           "sweep_task_s": [r[f"{TASK_PREFIX}wall_s"] for r in rows],
           "peak_rss_mb": max(r[f"{TASK_PREFIX}peak_rss_mb"] for r in rows),
           "rss_start_mb": [r[f"{TASK_PREFIX}rss_start_mb"] for r in rows],
           "serial_peak_rss_mb": serial[-1][f"{TASK_PREFIX}peak_rss_mb"],
           "load_before": load0, "load_after_serial": load1, "load_after_sweep": load2,
           "cpus": os.cpu_count()}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{len(combos)} combinations: serial {serial_s:.1f} s, sweep on "
              f"{out['workers']} workers {result['wall_s']:.1f} s = {out['ratio']:.2f}x serial; "
              f"rows equal serial: {out['rows_equal_serial']}; worker peak RSS "
              f"{out['peak_rss_mb']:.0f} MB; load {load0[0]:.2f} / {load1[0]:.2f} / "
              f"{load2[0]:.2f} (1-min average before / after serial / after sweep)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
