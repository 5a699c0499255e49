"""The machine stall probe (``cablesim stalls``, tools/stall_probe.py): the gap bookkeeping
on synthetic clock readings with known stalls, the cyclic mode's deadline arithmetic, the
/proc/stat steal parser, a short real run whose JSON adds up, and bad options (exit 2).
Timings are measured, never compared with wall-clock aims: the machine is shared."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bridge.cli import main as cli_main
from cdpr.libc import monotonic_ns, sleep_until_ns
from tools.stall_probe import (
    TOP_K,
    GapRecorder,
    latency_summary,
    next_deadline,
    parse_steal,
)

ROOT = Path(__file__).resolve().parents[1]
US = 1000  # ns


def readings_with_gaps(gaps: dict[int, int], n: int = 10_000, step: int = 40) -> np.ndarray:
    """Clock readings (ns) ``step`` apart, except ``times[i+1] - times[i] = gaps[i]``."""
    steps = np.full(n - 1, step, dtype=np.int64)
    for i, gap in gaps.items():
        steps[i] = gap
    return np.concatenate([[1_000_000], 1_000_000 + np.cumsum(steps)])


def test_injected_stalls_are_found_exactly() -> None:
    # 150 us, 1.2 ms and 5 ms stalls; 99.999 us and exactly 100 us are not above 100 us
    injected = {1000: 150 * US, 2500: 1200 * US, 7000: 5000 * US, 4000: 99_999,
                5000: 100 * US}
    t = readings_with_gaps(injected)
    rec = GapRecorder(threshold_us=100.0)
    rec.scan(t, t0_ns=int(t[0]))
    s = rec.summary(period_us=1000.0)
    assert s["gaps"] == 3 and s["events_stored"] == 3 and s["events_dropped"] == 0
    found = {(e["at_s"], e["gap_us"]) for e in s["largest"]}
    expected = {((t[i] - t[0]) / 1e9, g / US) for i, g in injected.items() if g > 100 * US}
    assert found == expected
    assert [e["gap_us"] for e in s["largest"]] == [5000.0, 1200.0, 150.0]
    assert s["max_gap_us"] == 5000.0 and s["total_gap_us"] == 6350.0
    assert s["gaps_over_period"] == 2  # 1.2 ms and 5 ms exceed the 1 ms period
    assert all(e["preempted"] is None and e["cpu"] is None for e in s["largest"])
    assert s["gaps_preempted"] == 0  # recorded readings carry no context switches
    bins = {(b["lo_us"], b["hi_us"]): b["count"] for b in s["histogram"] if b["count"]}
    assert bins == {(100.0, 200.0): 1, (1000.0, 2000.0): 1, (5000.0, 10_000.0): 1}
    assert s["reads"] == t.size
    assert s["measured_s"] == pytest.approx((t[-1] - t[0]) / 1e9, abs=0.0)
    assert s["stolen_fraction"] == pytest.approx(6350e3 / (t[-1] - t[0]), rel=1e-12)


def test_largest_keeps_the_top_gaps_and_overflow_is_counted() -> None:
    gaps = {100 * (k + 1): (200 + 37 * k) * US for k in range(25)}  # 25 distinct gaps
    t = readings_with_gaps(gaps)
    rec = GapRecorder(threshold_us=100.0, capacity=20)
    rec.scan(t[:5000])  # split in two scans: the counters add up
    rec.scan(t[4999:])
    s = rec.summary(period_us=1000.0)
    assert s["gaps"] == 25 and s["events_stored"] == 20 and s["events_dropped"] == 5
    assert s["gaps_over_period"] is None  # unknown once events were dropped
    assert [e["gap_us"] for e in s["largest"]] == sorted(
        (g / US for g in gaps.values()), reverse=True)[:TOP_K]
    assert sum(b["count"] for b in s["histogram"]) == 25


def test_next_deadline_skips_the_periods_a_late_wake_slept_through() -> None:
    T = 1_000_000
    assert tuple(next_deadline(0, 300_000, T)) == (T, 0)  # on time
    assert tuple(next_deadline(0, 1_500_000, T)) == (2 * T, 1)  # 1.5 ms late: one lost
    assert tuple(next_deadline(0, T, T)) == (2 * T, 1)  # woke exactly at the next one
    assert tuple(next_deadline(0, 5_000_000, T)) == (6 * T, 5)  # a 5 ms stall: five


def test_latency_summary_counts_late_wakes_and_skips() -> None:
    lat = np.array([50, 60, 70, 799, 801, 4200, 55, 65], dtype=np.int64) * US
    at = np.arange(lat.size, dtype=np.int64) * 1_000_000
    s = latency_summary(lat, at, skipped=4, period_us=1000.0, compute_us=200.0)
    assert s["budget_us"] == 800.0
    assert s["late_wakes"] == 2 and s["missed_periods"] == 6
    p = s["wake_latency_us"]
    assert p["p50"] <= p["p99"] <= p["p999"] <= p["max"] == 4200.0
    assert s["largest"][0] == {"latency_us": 4200.0, "at_s": 0.005}
    assert s["missed_per_min"] == pytest.approx(6 / (12 * 1e-3) * 60.0)


def test_steal_is_the_eighth_value_of_each_cpu_line() -> None:
    text = ("cpu  104 0 53 1310 17 0 34 57 0 0\n"
            "cpu0 19 7 12 334 49 0 21 14 0 0\n"
            "cpu1 58 2 19 293 39 0 31 43 0 0\n"
            "intr 308 126 10\nctxt 99\n")
    assert parse_steal(text) == {"cpu0": 14, "cpu1": 43}
    assert parse_steal("cpu0 1 2 3 4\n") == {"cpu0": 0}  # old kernels: no steal column


def test_compiled_clock_is_monotonic_and_never_wakes_early() -> None:
    before = time.monotonic_ns()
    now = monotonic_ns()
    assert before <= now <= time.monotonic_ns()  # the same CLOCK_MONOTONIC
    deadline = monotonic_ns() + 2_000_000
    sleep_until_ns(deadline)
    assert monotonic_ns() >= deadline  # TIMER_ABSTIME: the wake is never before it


def test_short_run_gives_well_formed_json() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "bridge", "stalls", "--duration", "0.5",
                           "--mode", "both", "--json"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)  # only JSON on stdout
    spin, cyclic = result["runs"]
    assert spin["mode"] == "spin" and cyclic["mode"] == "cyclic"
    # spin: every recorded gap is above the threshold and the counts agree
    assert spin["reads"] > 1000 and 0.0 < spin["measured_s"] <= 0.5 + 0.1
    assert sum(b["count"] for b in spin["histogram"]) == spin["gaps"]
    assert spin["events_stored"] + spin["events_dropped"] == spin["gaps"]
    gaps = [g["gap_us"] for g in spin["largest"]]
    assert len(gaps) == min(spin["gaps"], TOP_K) and gaps == sorted(gaps, reverse=True)
    assert all(g > spin["threshold_us"] for g in gaps)
    assert spin["max_gap_us"] == (gaps[0] if gaps else 0.0)
    assert spin["total_gap_us"] >= sum(gaps) - 1e-6
    assert all(0.0 <= g["at_s"] <= 0.6 for g in spin["largest"])
    assert all(g["cpu"] in result["cpus"] and isinstance(g["preempted"], bool)
               for g in spin["largest"])
    assert 0 <= spin["gaps_preempted"] <= spin["gaps"]
    assert spin["gaps_preempted"] <= spin["system"]["involuntary_switches"]
    # cyclic: every period is a wake or a skip; percentiles are ordered
    assert cyclic["wakes"] + cyclic["skipped_periods"] == 500
    p = cyclic["wake_latency_us"]
    assert 0.0 <= p["p50"] <= p["p99"] <= p["p999"] <= p["max"]
    assert cyclic["missed_periods"] == cyclic["late_wakes"] + cyclic["skipped_periods"]
    for run in (spin, cyclic):
        system = run["system"]
        assert system["involuntary_switches"] >= 0 and system["voluntary_switches"] >= 0
        steal = system["steal"]
        assert steal is not None and steal["ticks"] >= 0
        assert all(v >= 0 for v in steal["ticks_per_cpu"].values())
        assert steal["ticks"] == sum(steal["ticks_per_cpu"].values())
        assert math.isfinite(steal["probe_cpus_fraction"]) and steal["probe_cpus_fraction"] >= 0
    assert cyclic["system"]["voluntary_switches"] >= cyclic["wakes"] // 2  # it sleeps


@pytest.mark.parametrize(("argv", "option"), [
    (["--duration", "0"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--duration", "-3"], "--duration"),
    (["--threshold-us", "0"], "--threshold-us"),
    (["--compute-us", "1000"], "--compute-us"),
    (["--period-us", "10"], "--period-us"),
    (["--width", "2"], "--width"),
    (["--rt-priority", "0"], "--rt-priority"),
    (["--rt-priority", "100"], "--rt-priority"),
    (["--cpu", "4096"], "--cpu"),
    (["--mode", "fast"], "--mode"),
    (["--duration", "abc"], "--duration"),
])
def test_bad_options_exit_2_naming_the_option(argv: list[str], option: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    try:
        rc = cli_main(["stalls", *argv])
    except SystemExit as exc:  # argparse's own refusals (type, choices)
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and option in err, err
    assert err.strip().count("\n") == 0 or "usage:" in err  # one line, or argparse usage
