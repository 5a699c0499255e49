"""Cueing report: run the DiRT Rally 2.0 capture through each washout profile and measure it.

Usage::

    python tools/cueing_report.py [--robot vrms8] [--profile default ...] [--json]
        [--capture PATH] [--rate HZ] [--no-limiter] [--no-frequency]
        [--compare [--plot FILE.png]]

``--compare`` runs classical (``default``), mpc (``mpc-default``) and mpc with the
capture's future as preview side by side: correlation, false cues, tilt rate, targets
outside the box and the MPC's solve p99 (the issue-15 aims; a benchmark, not a test).

The capture (``../shared/data/telemetry/dr2_noorinbee_descent.npz``, 202 s of Noorinbee
Ridge Descent at 60 Hz) is decoded with :mod:`bridge.decoders.dirt`; each profile's cueing
(``washout.cueing.make_cueing``) is stepped at the physics clock of the game (1/60 s), or
with ``--rate 1000`` at 1 kHz holding the last state between packets, optionally through
the safety limiter (on by default: what the rig would do), then evaluated with
:func:`washout.evaluate.evaluate` at the profile's head offset. The frequency-response
table feeds sinusoids through a fresh cueing object (without the limiter).
``--json`` prints SI values (m/s^2, rad/s, fractions) and nothing else on stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bridge.decoders import dirt
from cdpr.robot import DEFAULT_ROBOT, Robot, load
from washout.evaluate import FREQUENCIES, RESPONSE_AXES, evaluate, frequency_response
from washout.messages import PlatformTarget, VehicleState

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CAPTURE = ROOT.parent / "shared" / "data" / "telemetry" / "dr2_noorinbee_descent.npz"
PROFILES = ("default", "gentle", "sport")


def run_cueing(states: Sequence[VehicleState], robot: Robot, profile: str,
               rate: float | None = None, limiter: bool = True,
               algorithm: str = "classical", preview: bool = False,
               stats: dict[str, Any] | None = None) -> list[PlatformTarget]:
    """Step one profile's cueing (and the limiter) over the states.

    With ``rate`` None the cueing steps once per state at the state's time step; else at
    ``rate`` Hz with the last state held between packets. ``preview`` (mpc): the MPC sees
    the capture's future; ``stats`` gets the MPC's solve statistics.
    """
    from washout.cueing import make_cueing

    cue = make_cueing(algorithm, robot, profile)
    cue.reset()
    if preview:
        from washout.mpc import Preview

        cue.set_preview(Preview.of_states(list(states)))  # type: ignore[attr-defined]
    lim = None
    if limiter:
        from washout.limiter import SafetyLimiter

        lim = SafetyLimiter(robot)
        lim.reset()
    t = np.array([s.t_recv for s in states])
    targets: list[PlatformTarget] = []

    def tick(state: VehicleState, dt: float) -> None:
        target = cue.step(state, dt)
        if lim is not None:
            target = lim.apply(target, dt)
        targets.append(target)

    if rate is None:
        dts = np.diff(t, prepend=t[0] - dirt.PHYSICS_DT)
        for s, dt in zip(states, dts, strict=True):
            tick(s, float(dt))
    else:
        h = 1.0 / rate
        n = math.floor((t[-1] - t[0]) / h) + 1
        k = 0
        for i in range(n):
            ti = t[0] + i * h
            while k + 1 < len(t) and t[k + 1] <= ti + 1e-12:
                k += 1
            tick(states[k], h)
    if stats is not None and hasattr(cue, "solve_stats"):
        stats.update(cue.solve_stats())
    return targets


COMPARE = (("classical", "default", False), ("mpc", "mpc-default", False),
           ("mpc", "mpc-default", True))
"""The side-by-side runs of ``--compare``: (algorithm, profile, preview)."""


def compare_runs(states: Sequence[VehicleState], robot: Robot, rate: float | None,
                 limiter: bool, runs: Sequence[tuple[str, str, bool]] = COMPARE,
                 plot: Path | None = None, progress: bool = True) -> dict[str, Any]:
    """Classical against mpc (and mpc with preview) on the same capture: metrics per run
    (JSON-ready) and, with ``plot``, the perceived fx and fy of all of them."""
    from washout.evaluate import compare as compare_cues
    from washout.evaluate import hold, platform_cues, vehicle_cues
    from washout.profile import load_profile

    result: dict[str, Any] = {"robot": robot.name, "rate_hz": rate, "limiter": limiter,
                              "n_states": len(states), "runs": {}}
    curves: dict[str, Any] = {}
    for algorithm, profile, preview in runs:
        label = f"{algorithm}{' --preview' if preview else ''} ({profile})"
        t0 = time.perf_counter()
        stats: dict[str, Any] = {}
        targets = run_cueing(states, robot, profile, rate, limiter, algorithm, preview, stats)
        head = load_profile(profile).head.offset
        metrics = evaluate(states, targets, head_offset=head, robot=robot)
        outside = sum(1 for tg in targets if not robot.workspace.contains(tg.pose, 1e-9))
        result["runs"][label] = {"metrics": metrics.as_dict(), "solve": stats or None,
                                 "outside_box": outside, "run_s": time.perf_counter() - t0}
        if plot is not None:
            tv, fv, wv = vehicle_cues(states)
            tp, fp, wp = platform_cues(targets, head)
            res = compare_cues(tp, hold(tv, fv, tp), hold(tv, wv, tp), fp, wp)
            curves[label] = (tp, res["platform_perceived"], res["vehicle_perceived"])
        if progress:
            print(f"  {label}: {len(targets)} ticks, {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
    if plot is not None and curves:
        _plot_compare(curves, plot)
        result["plot"] = str(plot)
    return result


def _plot_compare(curves: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    first = next(iter(curves.values()))
    t0 = first[0][0]
    for i, (ax, name) in enumerate(zip(axes, ("f_x", "f_y"), strict=True)):
        ax.plot(first[0] - t0, first[2][:, i], "k", lw=1.2, label="vehicle")
        for label, (t, p, _) in curves.items():
            ax.plot(t - t0, p[:, i], lw=0.9, label=f"platform, {label}")
        ax.set_ylabel(f"perceived {name} - rest [m/s^2]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("perceived specific force (otolith model): vehicle vs platform")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def print_compare(result: dict[str, Any]) -> None:
    """The side-by-side table (percent, ms)."""
    print(f"robot {result['robot']}, {'limiter on' if result['limiter'] else 'no limiter'}, "
          f"rate {result['rate_hz'] or 'game (60 Hz)'}; {result['n_states']} DiRT states")
    print(f"{'run':<34}{'corr fx':>8}{'corr fy':>8}{'rms fx':>8}{'rms fy':>8}"
          f"{'false fx':>9}{'false fy':>9}"
          f"{'tilt r':>8}{'tilt p':>8}{'ws roll':>8}{'out':>5}{'p99 ms':>8}{'cpu p99':>8}")
    for label, r in result["runs"].items():
        m = r["metrics"]
        c, f, tr, ws = m["correlation"], m["false_cue"], m["tilt_rate"], m["workspace_usage"]
        p99 = (r["solve"] or {}).get("p99_s")
        cpu99 = (r["solve"] or {}).get("cpu_p99_s")
        rms = m["rms_error"]
        print(f"{label:<34}{_fmt(c['fx']):>8}{_fmt(c['fy']):>8}"
              f"{_fmt(rms['fx']):>8}{_fmt(rms['fy']):>8}"
              f"{_fmt(f['fx'], 100, 1):>9}{_fmt(f['fy'], 100, 1):>9}"
              f"{_fmt(tr['roll'], 100, 1):>8}{_fmt(tr['pitch'], 100, 1):>8}"
              f"{_fmt((ws or {}).get('roll'), 100, 0):>8}{r['outside_box']:>5}"
              f"{'-' if p99 is None else format(p99 * 1e3, '.2f'):>8}"
              f"{'-' if cpu99 is None else format(cpu99 * 1e3, '.2f'):>8}")
    print("rms = perceived specific-force error, m/s^2; "
          "false = perceived cue above threshold with the wrong sign; tilt = platform rate "
          "> 3 deg/s while the vehicle's rotation is below the canal threshold; out = "
          "targets outside the box; p99 = MPC solve (4 QPs) wall / thread-CPU ms")


def frequency_table(robot: Robot, profile: str, algorithm: str = "classical",
                    freqs: Sequence[float] = FREQUENCIES, dt: float = 0.01
                    ) -> dict[str, dict[str, list[float]]]:
    """Gain and phase (deg) per response axis at ``freqs`` (rad/s)."""
    from washout.cueing import make_cueing
    from washout.profile import load_profile

    prof = load_profile(profile)
    head = np.asarray(prof.head.offset, dtype=float)
    out = {}
    for axis in RESPONSE_AXES:
        gain, phase = frequency_response(lambda: make_cueing(algorithm, robot, prof), axis,
                                         freqs, dt=dt, head_offset=head)
        out[axis] = {"gain": [float(x) for x in gain], "phase_deg": [float(x) for x in phase]}
    return out


def report(states: Sequence[VehicleState], robot: Robot, profiles: Sequence[str],
           rate: float | None, limiter: bool, frequency: bool, algorithm: str = "classical",
           progress: bool = True) -> dict[str, Any]:
    """Metrics (and the frequency table) per profile, JSON-ready."""
    from washout.profile import load_profile

    result: dict[str, Any] = {"robot": robot.name, "rate_hz": rate, "limiter": limiter,
                              "algorithm": algorithm, "n_states": len(states),
                              "profiles": {}}
    for name in profiles:
        t0 = time.perf_counter()
        prof = load_profile(name)
        targets = run_cueing(states, robot, name, rate, limiter, algorithm)
        t_run = time.perf_counter() - t0
        metrics = evaluate(states, targets, head_offset=prof.head.offset, robot=robot)
        entry: dict[str, Any] = {"metrics": metrics.as_dict(), "run_s": t_run,
                                 "us_per_tick": 1e6 * t_run / max(len(targets), 1)}
        if frequency:
            entry["frequency_response"] = {"omega_rad_s": list(FREQUENCIES),
                                           **frequency_table(robot, name, algorithm)}
        result["profiles"][name] = entry
        if progress:
            print(f"  {name}: {len(targets)} ticks, {t_run:.1f} s, "
                  f"{time.perf_counter() - t0:.1f} s with evaluation", file=sys.stderr)
    return result


def _fmt(v: float | None, scale: float = 1.0, digits: int = 2) -> str:
    return "   -" if v is None else f"{v * scale:.{digits}f}"


def print_table(result: dict[str, Any]) -> None:
    """Human-readable tables (specific force m/s^2, angular velocity deg/s, percent)."""
    axes = ("fx", "fy", "fz", "roll", "pitch", "yaw")
    deg = 180.0 / math.pi
    print(f"robot {result['robot']}, {result['algorithm']} cueing, "
          f"{'limiter on' if result['limiter'] else 'no limiter'}, "
          f"rate {result['rate_hz'] or 'game (60 Hz)'}; {result['n_states']} DiRT states")
    print("perceived cues (Telban & Cardullo 2005 vestibular models); RMS in m/s^2 and deg/s")
    head = f"{'profile':<9}{'metric':<12}" + "".join(f"{a:>8}" for a in axes)
    print(head)
    for name, entry in result["profiles"].items():
        m = entry["metrics"]
        rows = [("RMS err", {a: m["rms_error"][a] * (deg if i > 2 else 1.0)
                             for i, a in enumerate(axes)}, 1.0, 2),
                ("corr", m["correlation"], 1.0, 2),
                ("false %", m["false_cue"], 100.0, 1)]
        for j, (label, vals, scale, dig) in enumerate(rows):
            cells = "".join(f"{_fmt(vals[a], scale, dig):>8}" for a in axes)
            print(f"{name if j == 0 else '':<9}{label:<12}{cells}")
        tr = m["tilt_rate"]
        ws = m["workspace_usage"] or {}
        print(f"{'':<9}{'tilt-rate %':<12}{'':>24}{_fmt(tr['roll'], 100, 1):>8}"
              f"{_fmt(tr['pitch'], 100, 1):>8}")
        print(f"{'':<9}{'workspace %':<12}"
              + "".join(f"{_fmt(ws.get(a), 100, 0):>8}"
                        for a in ("x", "y", "z", "roll", "pitch", "yaw"))
              + "   (x y z roll pitch yaw)")
        print(f"{'':<9}{'limited %':<12}{_fmt(m['limited'], 100, 1):>8}"
              f"   {entry['us_per_tick']:.0f} us/tick")
    if any("frequency_response" in e for e in result["profiles"].values()):
        print("\nfrequency response, perceived platform / perceived vehicle: gain (phase deg)")
        for name, entry in result["profiles"].items():
            fr = entry.get("frequency_response")
            if fr is None:
                continue
            print(f"{name:<9}{'axis':<7}" + "".join(f"{w:>16}" for w in fr["omega_rad_s"])
                  + "  rad/s")
            for axis in RESPONSE_AXES:
                cells = "".join(f"{g:>8.2f} ({p:>5.0f})"
                                for g, p in zip(fr[axis]["gain"], fr[axis]["phase_deg"],
                                                strict=True))
                print(f"{'':<9}{axis:<7}{cells}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default=DEFAULT_ROBOT, help="shipped robot name or .toml")
    parser.add_argument("--profile", nargs="+", default=list(PROFILES),
                        help="washout profiles (names or .toml paths)")
    parser.add_argument("--algorithm", default="classical", help="cueing algorithm")
    parser.add_argument("--capture", type=Path, default=DEFAULT_CAPTURE,
                        help="DiRT Rally 2.0 dr2_logger .npz capture")
    parser.add_argument("--rate", type=float, default=None,
                        help="loop rate in Hz (hold between packets); default: per packet")
    parser.add_argument("--limiter", action=argparse.BooleanOptionalAction, default=True,
                        help="run the safety limiter after the cueing (default on)")
    parser.add_argument("--frequency", action=argparse.BooleanOptionalAction, default=True,
                        help="compute the frequency-response table (default on)")
    parser.add_argument("--json", action="store_true", help="print SI JSON only")
    parser.add_argument("--compare", action="store_true", help="classical (default) vs mpc "
                        "(mpc-default) vs mpc --preview side by side, instead of profiles")
    parser.add_argument("--plot", type=Path, help="with --compare: PNG of the perceived "
                        "fx and fy of every run")
    args = parser.parse_args(argv)
    try:
        robot = load(args.robot)
        if not args.capture.exists():
            raise FileNotFoundError(f"capture {args.capture} not found (give --capture)")
        if args.rate is not None and not args.rate > 0:
            raise ValueError("--rate must be > 0")
        from washout.profile import load_profile

        profiles = []
        for name in args.profile:
            try:
                load_profile(name)
                profiles.append(name)
            except (OSError, ValueError) as exc:
                print(f"cueing_report: skipping profile {name!r}: {exc}", file=sys.stderr)
        if not profiles:
            raise ValueError("no usable washout profile")
        t0 = time.perf_counter()
        states = dirt.load_states(args.capture)
        if not args.json:
            print(f"decoded {len(states)} states in {time.perf_counter() - t0:.2f} s",
                  file=sys.stderr)
        if args.compare:
            result = compare_runs(states, robot, args.rate, args.limiter, plot=args.plot,
                                  progress=not args.json)
        else:
            result = report(states, robot, profiles, args.rate, args.limiter,
                            args.frequency, args.algorithm, progress=not args.json)
    except (OSError, ValueError, KeyError) as exc:
        print(f"cueing_report: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result))
    elif args.compare:
        print_compare(result)
    else:
        print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
