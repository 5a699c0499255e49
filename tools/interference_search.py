"""Search vrms8's cable layout for an interference-free, wrench-feasible safe box (issue 19).

The layout is C4-symmetric (pillar k is pillar 0 turned by k 90 deg about z); pillar 0 at
(+x, +y) has a top cable and a bottom cable, each with

* a corner of the cabin: ``far`` (the far corner of the adjacent face it runs along, the
  crossed CoGiRo-like pattern), ``near`` (the pillar's own corner), ``other`` (the far
  corner of the other adjacent face);
* an attachment height on the corner post (m) and an outrigger: the attachment sits
  ``o_n`` m outside the face the cable runs along and ``o_t`` m beyond the corner along it;
* an anchor height on the pillar (m); the exit points stay 2.5 cm either side of the
  pillar's corner line.

Each layout is scored on the 3^6 grid of the declared box (every corner included) by its
worst clearance margin ``min(d_cabin - c_cabin, d_cable - c_cable)`` (m, > 0 = free) and
its wrench-feasible fraction (both masses); the best few are checked on the 5^6 grid, for
wrench feasibility (:func:`cdpr.workspace.workspace_report`) and on random poses.

    PYTHONPATH=. python tools/interference_search.py --budget 3000 --out /tmp/search.json

Bounded: ``--budget`` layouts (sampled without repetition from the product of the choices,
seeded), ~40 ms each on one core, plus ~2 s per finalist.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from cdpr.interference import clearances
from cdpr.robot import ROBOTS_DIR, Robot, parse
from cdpr.workspace import feasible_poses, workspace_report

PILLAR = 3.09  # m, pillar corner lines at x, y = +-PILLAR (the paper's 6180 mm frame)
SPLIT = 0.025  # m, exit points either side of the corner line
HALF = (0.4925, 0.4675)  # m, half the cabin's length and width

CHOICES: dict[str, tuple[Any, ...]] = {
    "top_corner": ("far", "near"),
    "bottom_corner": ("far", "near", "other"),
    "top_height": (0.9, 1.0, 1.1, 1.2, 1.3, 1.401),
    "bottom_height": (0.0, 0.15, 0.3, 0.5),
    "top_on": (0.0, 0.05, 0.1, 0.15, 0.2, 0.3),
    "top_ot": (0.0, 0.05, 0.1, 0.2),
    "bottom_on": (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4),
    "bottom_ot": (0.0, 0.05, 0.1, 0.2),
    "top_anchor": (2.6, 2.9, 3.2),
    "bottom_anchor": (1.0, 1.5, 2.0, 2.6, 3.2),
}


def _corner(kind: str, face: str) -> tuple[int, int, str]:
    """Pillar 0's corner signs (sx, sy) for a cable and the face (x or y) it runs along.

    ``face`` is the face the cable type runs along in the crossed pattern (top: x, bottom:
    y, as in the shipped layout)."""
    if kind == "near":
        return 1, 1, face
    other = "y" if face == "x" else "x"
    use = face if kind == "far" else other
    return (1, -1, "x") if use == "x" else (-1, 1, "y")


def _attachment(kind: str, face: str, height: float, o_n: float,
                o_t: float) -> tuple[tuple[int, int], tuple[float, float], float]:
    """Pillar 0's attachment as corner signs, outrigger offset (m) and height (m)."""
    sx, sy, along = _corner(kind, face)
    if along == "x":  # runs along the +x face: normal +x, beyond the corner in sy
        return (sx, sy), (sx * o_n, sy * o_t), height
    return (sx, sy), (sx * o_t, sy * o_n), height


def layout_cables(p: dict[str, Any]) -> list[dict[str, list[float]]]:
    """The 8 [[cable]] tables of a layout (cable order of vrms8.toml).

    Pillar k is pillar 0 turned by k 90 deg: its corner signs and outrigger offsets turn,
    the cabin's half sizes (length != width) do not."""
    base = [
        ([PILLAR, PILLAR - SPLIT, p["top_anchor"]],
         _attachment(p["top_corner"], "x", p["top_height"], p["top_on"], p["top_ot"])),
        ([PILLAR - SPLIT, PILLAR, p["bottom_anchor"]],
         _attachment(p["bottom_corner"], "y", p["bottom_height"], p["bottom_on"],
                     p["bottom_ot"])),
    ]
    cables = []
    for k in range(4):
        c, s = round(math.cos(k * math.pi / 2)), round(math.sin(k * math.pi / 2))

        def turn(v: tuple[float, float], c: int = c, s: int = s) -> tuple[float, float]:
            return c * v[0] - s * v[1], s * v[0] + c * v[1]

        for anchor, (signs, offset, height) in base:
            ax, ay = turn((anchor[0], anchor[1]))
            sx, sy = turn(signs)
            ox, oy = turn(offset)
            att = [sx * HALF[0] + ox, sy * HALF[1] + oy, height]
            cables.append({"anchor": [round(x, 6) for x in (ax, ay, anchor[2])],
                           "attachment": [round(x, 6) for x in att]})
    return cables


def build(data: dict[str, Any], p: dict[str, Any]) -> Robot:
    """vrms8 with the layout p (and its [interference] section)."""
    new = dict(data)
    new["cable"] = layout_cables(p)
    return parse(new, source="search")


def grid(robot: Robot, n: int) -> np.ndarray:
    lo, hi = robot.workspace.lower, robot.workspace.upper
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi, strict=True)]
    return np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=-1)


def margin(robot: Robot, poses: np.ndarray) -> tuple[float, float, float]:
    """(worst margin, worst cabin distance, worst cable distance) over poses, m."""
    spec = robot.interference
    c = clearances(robot, poses)
    cab, cab_pair = float(np.min(c.cabin)), float(np.min(c.cable))
    return min(cab - spec.clearance_cabin, cab_pair - spec.clearance_cable), cab, cab_pair


def score(robot: Robot, poses: np.ndarray) -> dict[str, Any]:
    """A layout's score on poses: interference-free fraction + wrench-feasible fraction
    + 3 x the worst clearance margin clipped to [-0.1, 0.03] m (the fractions lead the
    descent off the plateaus of a min-only objective, the margin then widens the gap)."""
    spec = robot.interference
    c = clearances(robot, poses)
    cab, cable = float(np.min(c.cabin)), float(np.min(c.cable))
    m = min(cab - spec.clearance_cabin, cable - spec.clearance_cable)
    free = float(np.mean(c.free))
    wrench = float(np.mean(feasible_poses(robot, poses)))
    return {"score": free + wrench + 3.0 * min(max(m, -0.1), 0.03), "margin": m,
            "cabin": cab, "cable": cable, "free_3": free, "wrench_3": wrench}


def descent(data: dict[str, Any], poses: np.ndarray, start: dict[str, Any],
            max_sweeps: int = 6) -> dict[str, Any]:
    """Coordinate descent over CHOICES from ``start``: each sweep tries every value of
    every parameter and keeps the best; stops when a sweep improves nothing."""
    best = {"params": dict(start), **score(build(data, start), poses)}
    for _ in range(max_sweeps):
        improved = False
        for key, values in CHOICES.items():
            for value in values:
                if value == best["params"][key]:
                    continue
                p = {**best["params"], key: value}
                s = score(build(data, p), poses)
                if s["score"] > best["score"] + 1e-9:
                    best = {"params": p, **s}
                    improved = True
        print(f"  sweep: score {best['score']:+.4f} margin {best['margin']:+.4f} "
              f"free {best['free_3']:.3f} wrench {best['wrench_3']:.3f}", flush=True)
        if not improved:
            break
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=3000, help="layouts scored on 3^6")
    ap.add_argument("--finalists", type=int, default=6)
    ap.add_argument("--random", type=int, default=200_000, help="random poses per finalist")
    ap.add_argument("--seed", type=int, default=19)
    ap.add_argument("--out", type=Path, default=Path("/tmp/interference_search.json"))
    ap.add_argument("--method", choices=("descent", "random"), default="descent",
                    help="coordinate descent from --starts random layouts, or --budget random")
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--start", action="append", default=[], type=json.loads,
                    help="a descent start (JSON of CHOICES keys over the outrigged shipped "
                    "pattern); repeatable")
    ap.add_argument("--tilt", type=float, default=None,
                    help="score the box with roll and pitch limited to +-TILT deg instead")
    args = ap.parse_args(argv)
    data = tomllib.loads((ROBOTS_DIR / "vrms8.toml").read_text())
    if args.tilt is not None:
        data["workspace"] = {**data["workspace"], "roll_deg": [-args.tilt, args.tilt],
                             "pitch_deg": [-args.tilt, args.tilt]}
    data.setdefault("interference", {"attachment_neighbourhood": 0.02,
                                     "clearance_cable_cabin": 0.02,
                                     "clearance_cable_cable": 0.01})
    keys = list(CHOICES)
    combos = list(itertools.product(*(CHOICES[k] for k in keys)))
    rng = np.random.default_rng(args.seed)
    order = rng.permutation(len(combos))[:args.budget]
    first = build(data, dict(zip(keys, combos[order[0]], strict=True)))
    coarse = grid(first, 3)
    t0 = time.perf_counter()
    scored = []
    if args.method == "descent":
        shipped = {"top_corner": "far", "bottom_corner": "far", "top_height": 1.1,
                   "bottom_height": 0.0, "top_on": 0.0, "top_ot": 0.0, "bottom_on": 0.0,
                   "bottom_ot": 0.0, "top_anchor": 3.2, "bottom_anchor": 3.2}
        # the shipped pattern with 10 cm outriggers (the shipped one itself sits on a plateau:
        # its corner attachments keep no clearance at any pose)
        outrigged = {**shipped, "top_on": 0.1, "bottom_on": 0.1, "top_ot": 0.05,
                     "bottom_ot": 0.05}
        starts = [outrigged] + [{**outrigged, **p} for p in args.start]
        starts += [dict(zip(keys, combos[i], strict=True))
                   for i in order[:max(args.starts - len(starts), 0)]]
        for n, start in enumerate(starts):
            print(f"start {n}: {start}", flush=True)
            scored.append(descent(data, coarse, start))
            print(f"  -> {scored[-1]} ({time.perf_counter() - t0:.0f} s)", flush=True)
        order = order[:0]
    for n, idx in enumerate(order):
        p = dict(zip(keys, combos[idx], strict=True))
        robot = build(data, p)
        scored.append({"params": p, **score(robot, coarse)})
        if n % 200 == 0:
            print(f"{n}/{len(order)} layouts, {time.perf_counter() - t0:.0f} s", flush=True)
    ok = [s for s in scored if s["margin"] > 0.0 and s["wrench_3"] == 1.0]
    best = sorted(scored, key=lambda s: -s["score"])[:30]
    print(f"{len(ok)} of {len(scored)} layouts free and feasible on 3^6", flush=True)
    ok.sort(key=lambda s: -s["margin"])
    finals = []
    for s in ok[:args.finalists]:
        robot = build(data, s["params"])
        fine = grid(robot, 5)
        m5, cab5, cable5 = margin(robot, fine)
        rep = workspace_report(robot)
        u = rng.uniform(robot.workspace.lower, robot.workspace.upper, (args.random, 6))
        free_r = clearances(robot, u).free
        feas_r = feasible_poses(robot, u)
        s.update({"margin_5": m5, "cabin_5": cab5, "cable_5": cable5,
                  "wrench_5": rep.feasible_fraction,
                  "random_free": float(np.mean(free_r)), "random_wrench": float(np.mean(feas_r)),
                  "cables": layout_cables(s["params"])})
        finals.append(s)
        print(json.dumps({k: v for k, v in s.items() if k != "cables"}), flush=True)
    args.out.write_text(json.dumps({"scored": len(scored), "ok": len(ok), "finals": finals,
                                    "top": ok[:50], "best": best}, indent=1))
    print(f"wrote {args.out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
