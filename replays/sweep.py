"""``cablesim sweep``: every session x profile x algorithm x drive, one replay task each, on
Dask distributed.

A task (:func:`run_combination`) is what ``cablesim replay FILE --profile P --algorithm A
--drive D --report DIR`` does (:func:`replays.replay.replay_session` at speed max into the
plant, then :func:`replays.report.session_report` of the replay, without its plots) and
returns the report's ``summary.json`` as one flat row: nested dicts flattened with dotted
keys (``cueing.correlation.fx``, ``limits.box``, ``topics./rig/state``), lists kept as
lists (JSON text in the CSV). The row starts with the combination (``session``,
``profile``, ``algorithm``, ``drive``), carries ``error`` (one line, else None) and the
task's own measurements under ``task.`` (wall time, worker, RSS). The workers may be on
other machines without the client's files: the client ships the session bytes (scattered
once per session to every worker) and the TOML text of any profile or robot given by
path, and the worker writes them to a temporary folder; the row's ``input`` and
``profile`` are the client's names, so a row equals the serial replay's summary.json
except for :data:`MEASURED_KEYS` (measurements) and :data:`WORKER_KEYS` (worker paths).

Without ``--scheduler``: a LocalCluster of N worker processes, one thread each (the replay
holds the GIL); with it, the cluster at that address. Tasks are submitted with Dask
retries (:data:`RETRIES`), so a worker that dies mid-task has its task run again on
another; a task that raises is a row with its error, never a lost run.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import itertools
import json
import logging
import math
import os
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

LABEL_KEYS = ("session", "profile", "algorithm", "drive")
MEASURED_KEYS = frozenset({"wall_s", "compute_us", "deadline_misses"})
"""Summary keys that are measurements of the run (wall and compute times, and the deadline
misses counted from them): they differ between two runs of the same combination."""
WORKER_KEYS = frozenset({"file", "plots", "summary_file"})
"""Summary keys that name the worker's temporary files: dropped from the rows."""
TASK_PREFIX = "task."
RETRIES = 2
"""Dask retries of a task whose worker died (a task's own errors are rows, not retried)."""
CONNECT_TIMEOUT_S = 10.0
WORKER_WAIT_S = 60.0
"""How long a sweep on a given scheduler waits for its first worker (s)."""
ALGORITHMS = ("classical", "pose", "mpc")
RESULTS_CSV, RESULTS_JSON, RANKING_PNG = "results.csv", "results.json", "ranking.png"


class SweepError(Exception):
    """Bad input of a sweep or tune (missing session, unknown profile, no scheduler...):
    one line, exit code 2."""


@dataclass(frozen=True)
class Combination:
    """One run: the session (as the client names it), profile, algorithm and drive
    (None: the recorded profile / algorithm, the default drive)."""

    session: str
    profile: str | None
    algorithm: str | None
    drive: str | None


@dataclass(frozen=True)
class Shipped:
    """A profile or robot for the workers: ``label`` as given, ``text`` the file's TOML
    text when it was given by path (None: a shipped name every worker has)."""

    label: str
    text: str | None


def _shipped(label: str, path: Path) -> Shipped:
    """``label`` as the workers get it: the TOML text of ``path`` when the label names a
    file (remote workers share no filesystem), else the shipped name itself."""
    is_file = label.endswith(".toml") or "/" in label
    return Shipped(label, path.read_text(encoding="utf-8") if is_file else None)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def flatten(value: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one dict with dotted keys (lists and scalars kept as they are)."""
    out: dict[str, Any] = {}
    for key, v in value.items():
        name = f"{prefix}{key}"
        if isinstance(v, dict):
            out.update(flatten(v, f"{name}."))
        else:
            out[name] = v
    return out


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_combination(session_bytes: bytes, combo: Combination, profile: Shipped | None,
                    robot: Shipped | None, compare: bool = True) -> dict[str, Any]:
    """The task: one replay of ``combo`` and its report's summary, as a row.

    Parameters
    ----------
    session_bytes : bytes
        The session MCAP's content (written to a temporary file on the worker).
    combo : Combination
    profile, robot : Shipped, optional
        None: the recorded one.
    compare : bool
        Also the report's ``cueing_compare`` (the other algorithm offline; the tuner
        does without).

    Returns
    -------
    dict
        :data:`LABEL_KEYS`, ``error`` (None, or the one-line error of a run that raised),
        the flattened summary and ``task.wall_s``, ``task.worker``, ``task.rss_start_mb``,
        ``task.peak_rss_mb`` (the worker process's peak so far).
    """
    from replays.replay import replay_session
    from replays.report import session_report

    start = time.perf_counter()
    rss0 = _rss_mb()
    row: dict[str, Any] = {"session": combo.session, "profile": combo.profile,
                           "algorithm": combo.algorithm, "drive": combo.drive, "error": None}
    try:
        with tempfile.TemporaryDirectory(prefix="cablesim-sweep-") as tmp:
            folder = Path(tmp)
            path = folder / "session.mcap"
            path.write_bytes(session_bytes)
            profile_arg = _materialise(profile, folder / "profile.toml")
            robot_arg = _materialise(robot, folder / "robot.toml")
            summary = replay_session(path, out=folder / "replay.mcap", robot=robot_arg,
                                     profile=profile_arg, algorithm=combo.algorithm,
                                     drive=combo.drive, speed=math.inf)
            report = session_report(folder / "replay.mcap", folder / "report", robot=robot_arg,
                                    wall_s=summary["wall_s"], plots=False, compare=compare,
                                    extra={k: v for k, v in summary.items()
                                           if k.startswith("payload_")})
    except Exception as exc:  # a bad run is a row with its error, never a lost run
        row["error"] = _one_line(exc)
    else:
        report = {k: v for k, v in report.items() if k not in WORKER_KEYS}
        report["input"] = str(Path(combo.session))
        if profile is not None:
            report["profile"] = profile.label
        row.update(flatten(report))
        row["profile"] = report.get("profile")
        row["algorithm"] = summary.get("algorithm")
    from replays.plant import DEFAULT_DRIVE

    row["drive"] = combo.drive or DEFAULT_DRIVE
    row.update({f"{TASK_PREFIX}wall_s": time.perf_counter() - start,
                f"{TASK_PREFIX}worker": f"{socket.gethostname()}:{os.getpid()}",
                f"{TASK_PREFIX}rss_start_mb": rss0,
                f"{TASK_PREFIX}peak_rss_mb": _peak_rss_mb()})
    return row


def _materialise(item: Shipped | None, path: Path) -> str | None:
    """The argument for the replay: a shipped name, or the text written to ``path``."""
    if item is None:
        return None
    if item.text is None:
        return item.label
    path.write_text(item.text, encoding="utf-8")
    return str(path)


# --------------------------------------------------------------------------- the client side


def check_inputs(sessions: Sequence[str], profiles: Sequence[str] | None,
                 algorithms: Sequence[str] | None, drives: Sequence[str] | None,
                 robot: str | None) -> tuple[dict[str, bytes], dict[str, Shipped],
                                             Shipped | None]:
    """Validate the inputs on the client (SweepError, one line, naming the bad one).

    Returns the session bytes by name, the profiles to ship by name and the robot.
    """
    from cdpr.robot import load as load_robot
    from cdpr.robot import resolve_robot_path
    from replays.recorder import RecordingError
    from replays.replay import check_mcap
    from replays.winch import DRIVES
    from washout.profile import ProfileError, load_profile, resolve_profile_path

    if not sessions:
        raise SweepError("no session given")
    data: dict[str, bytes] = {}
    for name in sessions:
        try:
            data[name] = check_mcap(name).read_bytes()
        except (RecordingError, OSError) as exc:
            raise SweepError(f"session {exc}") from exc
    shipped: dict[str, Shipped] = {}
    for name in profiles or ():
        try:
            load_profile(name)
        except ProfileError as exc:
            raise SweepError(f"--profile {name}: {exc}") from exc
        shipped[name] = _shipped(name, resolve_profile_path(name))
    for what, given, known in (("algorithm", algorithms, ALGORITHMS), ("drive", drives, DRIVES)):
        for v in given or ():
            if v not in known:
                raise SweepError(f"--{what}: unknown {what} {v!r} (expected one of "
                                 f"{', '.join(known)})")
    robot_item = None
    if robot is not None:
        try:
            load_robot(robot)
        except ValueError as exc:
            raise SweepError(f"--robot {robot}: {exc}") from exc
        robot_item = _shipped(robot, resolve_robot_path(robot))
    return data, shipped, robot_item


def combinations(sessions: Sequence[str], profiles: Sequence[str] | None,
                 algorithms: Sequence[str] | None, drives: Sequence[str] | None
                 ) -> list[Combination]:
    """Every combination, sessions outermost (None where a list was not given)."""
    return [Combination(s, p, a, d) for s, p, a, d in itertools.product(
        sessions, profiles or [None], algorithms or [None], drives or [None])]


def check_scheduler(address: str) -> str:
    """``tcp://HOST:PORT`` (SweepError otherwise)."""
    from urllib.parse import urlsplit

    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or port is None:
        raise SweepError(f"--scheduler must be tcp://HOST:PORT, got {address!r}")
    return address


@contextlib.contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None
                ) -> Iterator[Any]:
    """A Dask client: of the cluster at ``scheduler``, else of a LocalCluster of
    ``workers`` processes (default: the CPU count), one thread each; closed on exit."""
    from distributed import Client, LocalCluster

    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    if scheduler is not None:
        address = check_scheduler(scheduler)
        try:
            client = Client(address, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {address}: cannot connect ({_one_line(exc)})"
                             ) from exc
        try:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError as exc:
                raise SweepError(f"--scheduler {address}: no worker connected within "
                                 f"{WORKER_WAIT_S:g} s (start one: dask worker {address} "
                                 "--nthreads 1)") from exc
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def n_workers(client: Any) -> int:
    """Workers the scheduler knows now."""
    return len(client.scheduler_info().get("workers", {}))


def scatter_sessions(client: Any, data: dict[str, bytes]) -> dict[str, Any]:
    """The session bytes on every worker (replicated: a worker that dies loses no input),
    one future per session name."""
    return {name: client.scatter(blob, broadcast=True, hash=True)
            for name, blob in data.items()}


def submit(client: Any, combos: Sequence[Combination], blobs: dict[str, Any],
           profiles: dict[str, Shipped], robot: Shipped | None, compare: bool = True
           ) -> list[Any]:
    """One future per combination, in order (``blobs`` from :func:`scatter_sessions`,
    ``profiles`` by the combinations' profile names), with Dask retries."""
    stamp = f"{os.getpid()}-{time.monotonic_ns()}"
    return [client.submit(run_combination, blobs[c.session], c,
                          None if c.profile is None else profiles[c.profile], robot,
                          compare, pure=False, retries=RETRIES, key=f"replay-{i}-{stamp}")
            for i, c in enumerate(combos)]


ProgressFn = Callable[[int, int, int, float], None]
"""progress(done, total, errors, wall s)."""


def gather(futures: Sequence[Any], combos: Sequence[Combination],
           progress: ProgressFn | None = None) -> list[dict[str, Any]]:
    """The rows of ``futures`` in combination order; a future that failed (its worker
    died more often than Dask allows, or it raised past the task's own handling) is a row
    with its error."""
    from distributed import as_completed

    index = {f.key: i for i, f in enumerate(futures)}
    rows: list[dict[str, Any] | None] = [None] * len(futures)
    start = time.perf_counter()
    errors = 0
    for fut in as_completed(futures):
        i = index[fut.key]
        try:
            row = fut.result()
        except Exception as exc:
            c = combos[i]
            row = {"session": c.session, "profile": c.profile, "algorithm": c.algorithm,
                   "drive": c.drive, "error": _one_line(exc)}
        rows[i] = row
        errors += row.get("error") is not None
        if progress is not None:
            progress(sum(r is not None for r in rows), len(rows), errors,
                     time.perf_counter() - start)
    return [r for r in rows if r is not None]


def progress_bar(what: str = "sweep", stream: Any = None) -> ProgressFn:
    """A one-line progress display on stderr (``\\r``): runs done, errors, wall time."""
    out = stream if stream is not None else sys.stderr

    def show(done: int, total: int, errors: int, wall: float) -> None:
        width = 30
        filled = round(width * done / total) if total else width
        out.write(f"\r{what} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs, "
                  f"{errors} errors, {wall:.1f} s ")
        out.flush()
        if done == total:
            out.write("\n")

    return show


def run_sweep(combos: Sequence[Combination], data: dict[str, bytes],
              profiles: dict[str, Shipped], robot: Shipped | None, *,
              scheduler: str | None = None, workers: int | None = None,
              progress: ProgressFn | None = None, compare: bool = True) -> dict[str, Any]:
    """Every combination on the cluster; ``{"rows", "wall_s", "workers", "scheduler"}``."""
    start = time.perf_counter()
    with open_client(scheduler, workers) as client:
        futures = submit(client, combos, scatter_sessions(client, data), profiles, robot,
                         compare)
        rows = gather(futures, combos, progress)
        count = n_workers(client)
        address = client.scheduler.address
    return {"rows": rows, "wall_s": time.perf_counter() - start, "workers": count,
            "scheduler": scheduler or f"LocalCluster ({address})"}


# --------------------------------------------------------------------------- results


def json_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows with NaN / inf as None (JSON)."""
    from replays.report import json_ready

    return [json_ready(r) for r in rows]


def columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The labels and ``error`` first, then every other key in order of first sight."""
    seen: dict[str, None] = dict.fromkeys((*LABEL_KEYS, "error"))
    for r in rows:
        seen.update(dict.fromkeys(r))
    return list(seen)


def write_results(rows: Sequence[dict[str, Any]], out_dir: str | Path) -> list[Path]:
    """DIR/results.csv (lists as JSON text, missing keys empty) and DIR/results.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = json_rows(rows)
    cols = columns(clean)
    with open(out / RESULTS_CSV, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        for r in clean:
            writer.writerow(["" if r.get(c) is None else
                             json.dumps(r[c]) if isinstance(r.get(c), list | dict) else r[c]
                             for c in cols])
    (out / RESULTS_JSON).write_text(json.dumps(clean, indent=1) + "\n", encoding="utf-8")
    return [out / RESULTS_CSV, out / RESULTS_JSON]


def cueing_score(row: dict[str, Any]) -> float:
    """Mean of the perceived specific-force correlations x and y (NaN if either is
    missing): the sweep's ranking score and the tuner's objective."""
    vals = [row.get("cueing.correlation.fx"), row.get("cueing.correlation.fy")]
    if any(v is None or not math.isfinite(v) for v in vals):
        return math.nan
    return float(sum(vals)) / 2.0


def tension_margin(row: dict[str, Any]) -> float:
    """The plant's least distance to the tension limits over the run, N: min(tension_min
    - limit_lo, limit_hi - tension_max) (negative: outside the limits)."""
    lo, hi = row.get("tension_min_n"), row.get("tension_max_n")
    limits = row.get("tension_limits_n")
    if lo is None or hi is None or not limits:
        return math.nan
    return float(min(lo - limits[0], limits[1] - hi))


def ranking_plot(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """DIR/ranking.png: per configuration (profile, algorithm, drive), the mean cueing
    score over its sessions (:func:`cueing_score`) against the worst plant tension margin
    (:func:`tension_margin`); the size of a marker counts its slack ticks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("error") is None:
            profile = Path(str(r["profile"])).name  # a path: its file name
            groups.setdefault(f"{profile} / {r['algorithm']} / {r['drive']}", []).append(r)
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for label, group in sorted(groups.items()):
        scores = [cueing_score(r) for r in group]
        margins = [tension_margin(r) for r in group]
        score = float(sum(scores) / len(scores)) if scores else math.nan
        margin = min(margins) if margins else math.nan
        slack = sum(int(r.get("slack_events") or 0) for r in group)
        ax.scatter([margin], [score], s=40 + min(slack, 400), label=f"{label} "
                   f"({len(group)} sessions, {slack} slack)")
        ax.annotate(label, (margin, score), fontsize=7, xytext=(4, 4),
                    textcoords="offset points", annotation_clip=False, clip_on=True)
    ax.axvline(0.0, color="red", lw=0.8, ls="--")
    ax.margins(0.2)
    ax.set_xlabel("worst plant tension margin to [tension.min, tension.max] over sessions (N)")
    ax.set_ylabel("mean cueing score: (corr fx + corr fy) / 2")
    ax.set_title("cablesim sweep: cueing against safety, per configuration")
    ax.grid(True, alpha=0.3)
    if groups:
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def format_rows(rows: Sequence[dict[str, Any]]) -> str:
    """The printed table: one line per run."""
    def f(v: Any, spec: str) -> str:
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
            else format(v, spec)

    lines = [f"{'session':<28} {'profile':<12} {'algorithm':<9} {'drive':<11} "
             f"{'score':>6} {'corr fx':>7} {'corr fy':>7} {'margin N':>8} {'slack':>5} "
             f"{'infeas':>6}"]
    for r in rows:
        head = (f"{Path(str(r['session'])).name[:28]:<28} {str(r['profile'])[:12]:<12} "
                f"{r['algorithm']!s:<9} {r['drive']!s:<11}")
        if r.get("error") is not None:
            lines.append(f"{head} ERROR {r['error']}")
            continue
        lines.append(f"{head} {f(cueing_score(r), '6.3f')} "
                     f"{f(r.get('cueing.correlation.fx'), '7.3f')} "
                     f"{f(r.get('cueing.correlation.fy'), '7.3f')} "
                     f"{f(tension_margin(r), '8.1f')} {r.get('slack_events', '-'):>5} "
                     f"{r.get('infeasible_setpoints', '-'):>6}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- command line


def _split(text: str | None) -> list[str] | None:
    if text is None:
        return None
    items = [x.strip() for x in text.split(",") if x.strip()]
    return items or None


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``cablesim sweep``'s options (besides ``--robot`` and ``--json``)."""
    p.add_argument("sessions", nargs="+", metavar="SESSION.mcap")
    p.add_argument("--profile", help="washout profiles P,... (names or .toml; default: the "
                   "recorded one)")
    p.add_argument("--algorithm", help="cueing algorithms A,... (classical, pose, mpc; "
                   "default: the recorded one)")
    p.add_argument("--drive", help="plant drives D,... (default servo)")
    add_cluster_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="results.csv, results.json "
                   "and ranking.png go here")
    p.add_argument("--no-compare", action="store_true", help="leave out the report's "
                   "cueing_compare (the other algorithm run offline): quicker rows")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--workers`` (sweep and tune)."""
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask "
                   "scheduler (dask scheduler; workers: dask worker tcp://HOST:PORT); "
                   "default: a LocalCluster on this machine")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: "
                   "the CPU count)")


def run_from_args(args: argparse.Namespace) -> int:
    """``cablesim sweep``: exit 0, 1 when some run has an error, 2 on bad input."""
    profiles, algorithms, drives = (_split(args.profile), _split(args.algorithm),
                                    _split(args.drive))
    try:
        data, shipped, robot = check_inputs(args.sessions, profiles, algorithms, drives,
                                            args.robot)
        if args.scheduler is not None:
            check_scheduler(args.scheduler)
        combos = combinations(args.sessions, profiles, algorithms, drives)
        progress = None if args.quiet else progress_bar()
        result = run_sweep(combos, data, shipped, robot, scheduler=args.scheduler,
                           workers=args.workers, progress=progress,
                           compare=not args.no_compare)
    except SweepError as exc:
        print(f"cablesim sweep: error: {exc}", file=sys.stderr)
        return 2
    rows = result["rows"]
    write_results(rows, args.out)
    ranking_plot(rows, Path(args.out) / RANKING_PNG)
    errors = sum(r.get("error") is not None for r in rows)
    if args.json:
        sys.stdout.write(json.dumps({**result, "rows": json_rows(rows)}) + "\n")
    else:
        print(format_rows(rows))
        print(f"cablesim sweep: {len(rows)} runs ({errors} errors) on {result['workers']} "
              f"workers ({result['scheduler']}) in {result['wall_s']:.1f} s; "
              f"{args.out}/{RESULTS_CSV}, {RESULTS_JSON}, {RANKING_PNG}")
    return 1 if errors else 0
