"""Cost of the interference test in the feasibility gate (issue 19), per tick.

Times the compiled :func:`cdpr.gate.gate` on states along a path through the robot's safe
box, with the interference constants enabled (the robot file's ``[interference]``) and
disabled (the same G with its enabled flag 0: the gate as it was before), in alternating
batches of one process; and the interference kernel alone. Prints the medians (us per
call) and their difference and ratio. Measured, never asserted (shared machines: read the
ratio within one run).

    PYTHONPATH=. python tools/bench_interference.py --robot vrms8 --calls 20000
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cdpr.gate import _G_POINTS, Gate, gate
from cdpr.robot import DEFAULT_ROBOT, load


def _states(robot, n: int) -> np.ndarray:
    """n states (18) on a slow Lissajous path through the inner 60 % of the box, at rest."""
    ws = robot.workspace
    mid, half = 0.5 * (ws.lower + ws.upper), 0.3 * (ws.upper - ws.lower)
    t = np.linspace(0.0, 2.0 * np.pi, n)
    X = np.zeros((n, 18))
    for k in range(6):
        X[:, k] = mid[k] + half[k] * np.sin((k + 1) * t + 0.3 * k)
    return X


def _time(G: np.ndarray, W: np.ndarray, X: np.ndarray) -> float:
    t0 = time.perf_counter_ns()
    for x in X:
        gate(G, x, W)
    return (time.perf_counter_ns() - t0) / X.shape[0] / 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default=DEFAULT_ROBOT)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--batches", type=int, default=9)
    args = ap.parse_args(argv)
    robot = load(args.robot)
    g = Gate(robot, robot.tension_min + 1.0, robot.tension_max - 1.0)
    if not g.fast:
        print(f"{robot.name}: no compiled gate (pulleys, planar or m != dof + 2)")
        return 1
    if robot.interference is None:
        print(f"{robot.name}: no [interference] section; nothing to compare")
        return 1
    X = _states(robot, args.calls)
    on = g.G.copy()
    off = g.G.copy()
    off[_G_POINTS + 9 * robot.n_cables] = 0.0  # interference_constants' enabled flag
    W = g.W.copy()
    _time(on, W, X[:100])
    _time(off, W, X[:100])
    t_on, t_off = [], []
    for _ in range(args.batches):
        t_on.append(_time(on, W, X))
        t_off.append(_time(off, W, X))
    a, b = float(np.median(t_on)), float(np.median(t_off))
    print(f"{robot.name}: gate {b:.2f} us without, {a:.2f} us with the interference test: "
          f"+{a - b:.2f} us per call (x{a / b:.2f}), median of {args.batches} batches of "
          f"{args.calls} states")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
