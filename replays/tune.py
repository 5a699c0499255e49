"""``cablesim tune``: a washout profile tuned by Optuna on sessions replayed on Dask.

The parameters and their ranges are those of ``washout/tuning.toml`` for the algorithm
(:mod:`washout.tuning`). Optuna's TPE sampler (seeded, ``constant_liar``) is asked for a
batch of trials at once, one per worker, so that every worker is busy; each trial's profile
is written as TOML text and every session is replayed with it through the sweep's task
runner (:func:`replays.sweep.run_combination`, without the report's offline comparison).

Objective (maximised): the mean over the sessions of the perceived specific-force
correlation, (corr fx + corr fy) / 2 (:func:`replays.sweep.cueing_score`, from
:func:`washout.evaluate.evaluate` in the report). A trial is rejected (told to Optuna as
pruned, its reason in trials.csv) when any session's run has an error, a slack tick, a
commanded or plant pose outside the safe box, an infeasible setpoint, a plant tension
outside [tension.min, tension.max] or an undefined correlation: TPE ranks it below every
accepted trial. The start profile is run first on the same sessions; DIR/best.toml is the
best accepted trial's profile, or the start profile when no trial beats it (so the result
is never worse than the start on the tuning sessions).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from replays.sweep import (
    Combination,
    Shipped,
    SweepError,
    add_cluster_arguments,
    check_inputs,
    cueing_score,
    gather,
    n_workers,
    open_client,
    scatter_sessions,
    submit,
    tension_margin,
)

SAFETY_KEYS = ("slack_events", "box_violation_ticks", "plant_box_violation_ticks",
               "infeasible_setpoints", "below_min_ticks", "above_max_ticks")
"""Counts in a run's row that reject a trial when any is > 0."""
BEST_TOML, TRIALS_CSV, CONVERGENCE_PNG = "best.toml", "trials.csv", "convergence.png"
DEFAULT_START = {"classical": "default", "pose": "default", "mpc": "mpc-default"}


def judge(rows: Sequence[dict[str, Any]]) -> tuple[float | None, str | None]:
    """(objective, None) of a trial's runs, or (None, reason) when it is rejected."""
    for r in rows:
        name = Path(str(r["session"])).name
        if r.get("error") is not None:
            return None, f"{name}: error {r['error']}"
        bad = [f"{r[k]} {k}" for k in SAFETY_KEYS if (r.get(k) or 0) > 0]
        if bad:
            return None, f"{name}: {', '.join(bad)}"
    scores = [cueing_score(r) for r in rows]
    if not scores or any(not math.isfinite(s) for s in scores):
        return None, "correlation fx or fy undefined (a constant signal)"
    return float(sum(scores) / len(scores)), None


def _safety(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {k: sum(int(r.get(k) or 0) for r in rows) for k in SAFETY_KEYS}
    margins = [tension_margin(r) for r in rows if r.get("error") is None]
    out["tension_margin_n"] = min(margins) if margins else None
    return out


def run_tune(sessions: Sequence[str], trials: int, out_dir: str | Path, *,
             algorithm: str = "classical", start: str | None = None,
             robot: str | None = None, scheduler: str | None = None,
             workers: int | None = None, seed: int = 0, quiet: bool = False
             ) -> dict[str, Any]:
    """Tune, write DIR/best.toml, trials.csv and convergence.png; returns the summary."""
    import optuna

    from washout.profile import ProfileError
    from washout.tuning import TuningError, apply, load_space, profile_toml

    if trials < 1:
        raise SweepError(f"--trials must be >= 1, got {trials}")
    start = start or DEFAULT_START.get(algorithm, "default")
    data, shipped, robot_item = check_inputs(sessions, [start], [algorithm], None, robot)
    try:
        params = load_space(algorithm, start)
    except (TuningError, ProfileError) as exc:
        raise SweepError(str(exc)) from exc
    start_values = {p.label: p.get(apply(start, {}, params)) for p in params}
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    t_begin = time.perf_counter()
    records: list[dict[str, Any]] = []
    with open_client(scheduler, workers) as client:
        batch = max(n_workers(client), 1)
        sampler = optuna.samplers.TPESampler(seed=seed, constant_liar=True,
                                             n_startup_trials=min(10, max(2, trials // 3)))
        study = optuna.create_study(direction="maximize", sampler=sampler)
        blobs = scatter_sessions(client, data)
        pending: list[tuple[Any, str, dict[str, float]]] = []  # (trial, label, values)
        profiles = {start: shipped[start]}
        start_rows: list[dict[str, Any]] = []
        done = 0
        while done < trials:
            pending = []
            for _ in range(min(batch, trials - done)):
                trial = study.ask()
                values = {p.label: trial.suggest_float(p.label, p.low, p.high, log=p.log)
                          for p in params}
                label = f"trial-{trial.number}"
                text = profile_toml(apply(start, values, params, name=label,
                                          description=f"cablesim tune trial {trial.number}"))
                profiles[label] = Shipped(label, text)
                pending.append((trial, label, values))
            labels = [label for _, label, _ in pending]
            if not start_rows:
                labels = [start, *labels]  # the start profile with the first batch
            combos = [Combination(s, label, algorithm, None)
                      for label in labels for s in sessions]
            rows = gather(submit(client, combos, blobs, profiles, robot_item, compare=False),
                          combos)
            by_label: dict[str, list[dict[str, Any]]] = {}
            for c, r in zip(combos, rows, strict=True):
                by_label.setdefault(str(c.profile), []).append(r)
            if not start_rows:
                start_rows = by_label[start]
                score, reason = judge(start_rows)
                records.append(_record("start", start, None, score, reason, start_values,
                                       start_rows))
                _say(quiet, f"tune start {start}: " + (f"score {score:.4f}" if reason is None
                                                        else f"rejected: {reason}"))
            for trial, label, values in pending:
                score, reason = judge(by_label[label])
                if reason is None:
                    study.tell(trial, score)
                else:
                    trial.set_user_attr("reason", reason)
                    study.tell(trial, state=optuna.trial.TrialState.PRUNED)
                records.append(_record(trial.number, label, trial.number, score, reason,
                                       values, by_label[label]))
                done += 1
                best = _best(records)
                _say(quiet, f"tune trial {trial.number} ({done}/{trials}): " +
                     (f"score {score:.4f}" if reason is None else f"rejected: {reason}") +
                     (f"  (best {best['objective']:.4f}, {best['profile']})" if best else ""))
        count = n_workers(client)
    wall = time.perf_counter() - t_begin
    start_rec = records[0]
    best = _best(records) or start_rec
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    accepted = sum(1 for r in records[1:] if r["state"] == "accepted")
    header = _header(sessions, trials, accepted, seed, algorithm, start, start_rec, best,
                     batch, wall)
    name = f"{Path(start).stem}-tuned"
    best_data = apply(start, best["values"], params, name=name,
                      description=f"{start} tuned by cablesim tune on {len(sessions)} "
                      f"sessions ({trials} trials, seed {seed})")
    (out / BEST_TOML).write_text(profile_toml(best_data, header), encoding="utf-8")
    _write_trials(records, params, out / TRIALS_CSV)
    _convergence_plot(records, out / CONVERGENCE_PNG)
    return {"best": best["profile"], "best_score": best["objective"],
            "start": start, "start_score": start_rec["objective"],
            "trials": trials, "accepted": accepted, "rejected": trials - accepted,
            "seed": seed, "algorithm": algorithm, "workers": count, "wall_s": wall,
            "best_values": best["values"], "best_toml": str(out / BEST_TOML),
            "records": records}


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        print(text, file=sys.stderr, flush=True)


def _record(number: int | str, label: str, trial: int | None, score: float | None,
            reason: str | None, values: dict[str, float], rows: Sequence[dict[str, Any]]
            ) -> dict[str, Any]:
    return {"trial": number, "profile": label, "optuna_trial": trial,
            "state": "accepted" if reason is None else "rejected", "objective": score,
            "reason": reason, "values": dict(values),
            "sessions": {str(r["session"]): _finite(cueing_score(r)) for r in rows},
            "corr_fx": _mean([r.get("cueing.correlation.fx") for r in rows]),
            "corr_fy": _mean([r.get("cueing.correlation.fy") for r in rows]),
            **_safety(rows)}


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _mean(values: Sequence[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(vals) / len(vals) if vals and len(vals) == len(values) else None


def _best(records: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The accepted record with the highest objective (the start wins ties)."""
    ok = [r for r in records if r["state"] == "accepted"]
    return max(ok, key=lambda r: r["objective"]) if ok else None


def _header(sessions: Sequence[str], trials: int, accepted: int, seed: int, algorithm: str,
            start: str, start_rec: dict[str, Any], best: dict[str, Any], batch: int,
            wall: float) -> str:
    def score(r: dict[str, Any]) -> str:
        return "rejected: " + str(r["reason"]) if r["objective"] is None \
            else f"{r['objective']:.4f}"

    which = ("the start profile itself (no accepted trial beat it)"
             if best is start_rec else f"trial {best['trial']}")
    return "\n".join([
        f"Tuned by cablesim tune ({algorithm}): Optuna TPESampler(seed={seed}, "
        f"constant_liar=True), batches of {batch} trials on the cluster, {wall:.0f} s.",
        f"Sessions ({len(sessions)}): {', '.join(str(s) for s in sessions)}",
        f"Trials: {trials} ({accepted} accepted, {trials - accepted} rejected for an error, "
        "slack, a box violation, an infeasible setpoint or a plant tension outside the limits).",
        "Objective: mean over the sessions of (corr fx + corr fy) / 2, the perceived "
        "specific-force correlations of washout.evaluate.",
        f"Start profile {start}: {score(start_rec)}; this profile: {score(best)} = {which}.",
        "Parameters tuned and ranges: washout/tuning.toml.",
    ])


def _write_trials(records: Sequence[dict[str, Any]], params: Sequence[Any], path: Path
                  ) -> None:
    fixed = ["trial", "profile", "state", "objective", "reason", "corr_fx", "corr_fy",
             *SAFETY_KEYS, "tension_margin_n"]
    sessions = list(dict.fromkeys(s for r in records for s in r["sessions"]))
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow([*fixed, *(p.label for p in params), *(f"score {s}" for s in sessions)])
        for r in records:
            w.writerow([*("" if r.get(k) is None else r[k] for k in fixed),
                        *(r["values"].get(p.label, "") for p in params),
                        *("" if r["sessions"].get(s) is None else r["sessions"][s]
                          for s in sessions)])


def _convergence_plot(records: Sequence[dict[str, Any]], path: Path) -> None:
    """Objective per trial (accepted dots, rejected crosses at the bottom), the best so far
    and the start profile's score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    start, trials = records[0], records[1:]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ok = [(i, r["objective"]) for i, r in enumerate(trials) if r["state"] == "accepted"]
    scores = [s for _, s in ok] + ([start["objective"]] if start["objective"] is not None
                                   else [])
    floor = min(scores) - 0.05 if scores else 0.0
    bad = [i for i, r in enumerate(trials) if r["state"] != "accepted"]
    if ok:
        ax.plot(*zip(*ok, strict=True), "o", label="accepted trial")
    if bad:
        ax.plot(bad, [floor] * len(bad), "x", color="red", label="rejected (safety or error)")
    best, line = start["objective"] if start["objective"] is not None else -math.inf, []
    for r in trials:
        if r["state"] == "accepted":
            best = max(best, r["objective"])
        line.append(best if math.isfinite(best) else math.nan)
    ax.step(range(len(trials)), line, where="post", color="k", label="best so far")
    if start["objective"] is not None:
        ax.axhline(start["objective"], color="gray", ls="--",
                   label=f"start profile {start['profile']}")
    ax.set_xlabel("trial (Optuna trial number, as in trials.csv)")
    ax.set_ylabel("mean (corr fx + corr fy) / 2 over the sessions")
    ax.set_title("cablesim tune: convergence")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- command line


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``cablesim tune``'s options (besides ``--robot`` and ``--json``)."""
    p.add_argument("sessions", nargs="+", metavar="SESSION.mcap")
    p.add_argument("--trials", type=int, required=True, help="Optuna trials")
    p.add_argument("--algorithm", default="classical", choices=["classical", "pose", "mpc"])
    p.add_argument("--profile", help="start profile, name or .toml (default: default; mpc: "
                   "mpc-default)")
    p.add_argument("--seed", type=int, default=0, help="TPE sampler seed (default 0)")
    add_cluster_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="best.toml, trials.csv and "
                   "convergence.png go here")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def run_from_args(args: argparse.Namespace) -> int:
    """``cablesim tune``: exit 0, 2 on bad input."""
    try:
        result = run_tune(args.sessions, args.trials, args.out, algorithm=args.algorithm,
                          start=args.profile, robot=args.robot, scheduler=args.scheduler,
                          workers=args.workers, seed=args.seed, quiet=args.quiet)
    except SweepError as exc:
        print(f"cablesim tune: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        from replays.report import json_ready

        sys.stdout.write(json.dumps(json_ready(result)) + "\n")
        return 0

    def f(v: float | None) -> str:
        return "rejected" if v is None else f"{v:.4f}"

    print(f"cablesim tune: {result['trials']} trials ({result['accepted']} accepted) on "
          f"{result['workers']} workers in {result['wall_s']:.0f} s; start {result['start']} "
          f"{f(result['start_score'])} -> best {result['best']} {f(result['best_score'])}; "
          f"wrote {result['best_toml']}, {TRIALS_CSV}, {CONVERGENCE_PNG}")
    return 0
