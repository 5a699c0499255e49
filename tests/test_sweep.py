"""``cablesim sweep`` on Dask: a row per combination equal to the serial ``cablesim replay
--report`` summary.json of the same combination, on a LocalCluster of 2 processes (the CLI)
and on a ``dask scheduler`` + ``dask worker`` started as subprocesses on loopback, with a
worker killed mid-task; a failing task is a row with its error; bad input exits 2.

The session is tests/data/session_native.mcap (1.5 s drive and its park: a few seconds per
replay)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from bridge.cli import main
from replays import sweep
from replays.sweep import (
    MEASURED_KEYS,
    TASK_PREFIX,
    WORKER_KEYS,
    check_inputs,
    combinations,
    flatten,
    gather,
    open_client,
    scatter_sessions,
    submit,
)
from tools.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
SESSION = "tests/data/session_native.mcap"
PROFILES = ("default", "gentle")


def comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary.json (or a row) without the measured keys, worker paths and labels."""
    flat = flatten({k: v for k, v in summary.items() if k not in WORKER_KEYS})
    return {k: v for k, v in flat.items() if k.split(".")[0] not in MEASURED_KEYS
            and not k.startswith(TASK_PREFIX) and k not in ("session", "drive", "error",
                                                            "algorithm")}


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """summary.json of ``cablesim replay SESSION --profile P --report DIR`` per profile."""
    out: dict[str, dict[str, Any]] = {}
    for profile in PROFILES:
        folder = tmp_path_factory.mktemp(f"serial-{profile}")
        cwd = os.getcwd()
        os.chdir(ROOT)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                code = main(["replay", SESSION, "--profile", profile, "--report",
                             str(folder), "--quiet", "--json"])
        finally:
            os.chdir(cwd)
        assert code == 0
        out[profile] = json.loads((folder / "summary.json").read_text())
    return out


def check_rows(rows: list[dict[str, Any]], serial: dict[str, dict[str, Any]]) -> None:
    good = [r for r in rows if r["error"] is None]
    assert [r["profile"] for r in good] == list(PROFILES)
    for r in good:
        want = comparable(serial[r["profile"]])
        got = comparable(r)
        assert got == want, {k: (got.get(k), want.get(k)) for k in set(got) | set(want)
                             if got.get(k) != want.get(k)}
        assert r["session"] == SESSION and r["drive"] == "servo"
        assert r["algorithm"] == "classical"
        # the rows are not vacuous: a replay into the plant with cueing metrics
        assert r["ticks"] > 3000 and r["cueing.correlation.fx"] > 0.5
        assert 0 < r["tension_min_n"] < r["tension_max_n"] < r["tension_limits_n"][1]
    # the two profiles differ somewhere (equality per row means something)
    assert comparable(good[0]) != comparable(good[1])


def test_sweep_cli_local_cluster_equals_serial_and_reports_a_failing_task(
        serial: dict[str, dict[str, Any]], tmp_path: Path) -> None:
    broken = tmp_path / "broken.mcap"
    blob = (ROOT / SESSION).read_bytes()
    broken.write_bytes(blob[: len(blob) // 3])  # the MCAP magic, then a cut-off file
    out = tmp_path / "sweep"
    proc = subprocess.run(
        [sys.executable, "-m", "bridge", "sweep", SESSION, str(broken), "--profile",
         ",".join(PROFILES), "--workers", "2", "--out", str(out), "--json", "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 1, proc.stderr[-2000:]  # one run failed
    result = json.loads(proc.stdout)  # JSON and nothing else on stdout
    assert set(result) == {"rows", "wall_s", "workers", "scheduler"}
    assert result["workers"] == 2 and result["scheduler"].startswith("LocalCluster")
    rows = result["rows"]
    assert len(rows) == 4
    assert [r["session"] for r in rows] == [SESSION, SESSION, str(broken), str(broken)]
    check_rows(rows[:2], serial)
    for r in rows[2:]:
        assert r["error"] and "\n" not in r["error"] and "truncated" in r["error"], r
    # two worker processes did the work
    assert len({r["task.worker"] for r in rows}) == 2
    saved = json.loads((out / "results.json").read_text())
    assert saved == rows
    with open(out / "results.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4 and table[0]["cueing.correlation.fx"] == repr(
        rows[0]["cueing.correlation.fx"])
    assert (out / "ranking.png").stat().st_size > 10_000


@contextlib.contextmanager
def dask_cluster(n_workers: int) -> Iterator[str]:
    """``dask scheduler`` and ``dask worker`` as subprocesses on loopback (free ports)."""
    port = free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host",
                               "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)]
    try:
        procs.extend([subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", address, "--nworkers", str(n_workers),
             "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)] if n_workers else [])
        yield address
    finally:
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)


def test_sweep_on_remote_scheduler_equals_serial_with_a_worker_killed_mid_task(
        serial: dict[str, dict[str, Any]]) -> None:
    sessions = [SESSION]
    data, shipped, robot = check_inputs(sessions, list(PROFILES), None, None, None)
    combos = combinations(sessions, list(PROFILES), None, None)
    with dask_cluster(2) as address, open_client(address) as client:
        client.wait_for_workers(2, timeout=60)
        pids = client.run(os.getpid)
        futures = submit(client, combos, scatter_sessions(client, data), shipped, robot)
        deadline = time.monotonic() + 60
        victim = None
        while victim is None and time.monotonic() < deadline:
            busy = [w for w, keys in client.processing().items() if keys]
            victim = busy[0] if busy else None
            time.sleep(0.2)
        assert victim is not None
        time.sleep(1.0)  # inside the replay
        os.kill(pids[victim], signal.SIGKILL)  # the nanny starts a new worker
        rows = gather(futures, combos)
        assert all(r["error"] is None for r in rows), rows
        assert pids[victim] not in {int(r["task.worker"].rsplit(":", 1)[1]) for r in rows}
        check_rows(rows, serial)


@pytest.mark.parametrize(("args", "needle"), [
    (["missing.mcap"], "missing.mcap: no such file"),
    ([SESSION, "--profile", "default,nosuch"], "--profile nosuch"),
    ([SESSION, "--drive", "warp"], "--drive: unknown drive 'warp'"),
    ([SESSION, "--algorithm", "magic"], "unknown algorithm 'magic'"),
    ([SESSION, "--scheduler", "127.0.0.1:8786"], "--scheduler must be tcp://HOST:PORT"),
    ([SESSION, "--workers", "0"], "--workers must be >= 1"),
])
def test_sweep_bad_input_is_one_line_exit_2(args: list[str], needle: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        code = main(["sweep", *args, "--out", str(tmp_path)])
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err.strip()
    assert code == 2 and needle in err and "\n" not in err, err


def test_sweep_unreachable_scheduler_is_one_line_exit_2(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT_S", 2.0)
    port = free_tcp_port()  # nothing listens there
    code = main(["sweep", str(ROOT / SESSION), "--scheduler", f"tcp://127.0.0.1:{port}",
                 "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "cannot connect" in err and "\n" not in err, err
    assert not (tmp_path / "results.csv").exists()


def test_sweep_on_a_scheduler_without_workers_is_one_line_exit_2(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sweep, "WORKER_WAIT_S", 2.0)
    with dask_cluster(0) as address:
        deadline = time.monotonic() + 30
        code = None
        while time.monotonic() < deadline:  # the scheduler may still be starting
            code = main(["sweep", str(ROOT / SESSION), "--scheduler", address, "--out",
                         str(tmp_path), "--quiet"])
            err = capsys.readouterr().err.strip()
            if "cannot connect" not in err:
                break
            time.sleep(0.5)
    assert code == 2 and "no worker connected within 2 s" in err and "\n" not in err, err
