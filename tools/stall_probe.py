"""Machine stall probe (``cablesim stalls``): can this PC hold a 1 kHz deadline at all?

The same questions as the rt-tests reference tools, asked from user space:

* ``spin`` (like ``hwlatdetect``): a compiled busy loop reads CLOCK_MONOTONIC back to back
  (~30-40 ns per read) and records every gap between two consecutive reads above
  ``--threshold-us``. Nothing in the loop waits, so a gap is time the CPU was taken from
  it: an interrupt, a higher-priority task, or the hypervisor descheduling the vCPU
  (steal). Like hwlatdetect it spins for ``--width`` seconds of every ``--window``
  (default 0.5 of 1 s): a SCHED_FIFO task that never sleeps would hit the kernel's RT
  throttling (``sched_rt_runtime_us``, 950 ms per 1 s), whose forced 50 ms pauses are no
  property of the machine. Gap ``g_i = t_{i+1} - t_i`` (ns) for consecutive reads ``t_i``.
* ``cyclic`` (like ``cyclictest -n``): sleep until the next period with
  ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` and record the wake-up latency
  ``L_k = t_wake,k - (t_0 + k T)`` (ns), which is what a 1 kHz loop suffers before it can
  start its tick. A period is missed when ``L_k > T - C`` (``--period-us`` T, default
  1000 us, ``--compute-us`` C, default 200 us: the tick no longer ends before the next
  deadline), and so is every later deadline the late wake slept through (skipped).
* around each run: the ``steal`` column of every ``cpuN`` line of ``/proc/stat`` (time the
  hypervisor ran something else while this vCPU had work, in USER_HZ ticks, usually 10 ms)
  and the measuring thread's context switches (``getrusage(RUSAGE_THREAD)``; involuntary
  ones are preemptions), so the report says how much of the run the hypervisor took.

The clock: numba cannot call ``time.monotonic``, so the kernels call libc's
``clock_gettime`` and ``clock_nanosleep`` directly (:mod:`cdpr.libc`: LLVM calls by
symbol name, resolved in the running process: cacheable, no ctypes pointer, no GIL).
``NUMBA_DISABLE_JIT=1`` runs the same loops as Python with ``time.monotonic_ns`` /
``time.sleep`` (far larger gaps: for a debugger only).

``--rt-priority N`` runs the probe under SCHED_FIFO (:func:`bridge.realtime.
set_fifo_priority`, as ``cablesim live --rt-priority``), ``--cpu N`` pins it to one CPU.
``--json`` prints only JSON on stdout; times in it are microseconds (``_us``) or seconds
(``_s``), as the keys say; a gap's or wake's ``at_s`` counts from its run's
``t0_monotonic_s`` (CLOCK_MONOTONIC, the clock of ``time.monotonic()`` and of the kernel
log's timestamps), so stalls can be lined up with other traces and with each other.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cdpr.jit import kernel
from cdpr.libc import (
    CLOCK_SOURCE,
    NS_PER_S,
    current_cpu,
    involuntary_switches,
    monotonic_ns,
    sleep_until_ns,
)

MODES = ("spin", "cyclic", "both")
TOP_K = 10
"""How many of the largest gaps / latencies the report lists with their times."""
EVENT_CAPACITY = 1 << 16
"""Preallocated gap records (start time, length); more gaps are still counted."""
HIST_EDGES_US = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, 20_000, 50_000,
                 100_000)
"""Histogram bin edges above the threshold, us (the first bin starts at the threshold)."""
PROC_STAT = Path("/proc/stat")
NS_PER_US = 1000

# stats array slots (int64) shared by the spin and scan kernels
READS, COUNT, TOTAL, MAX, STORED, MEASURED, PREEMPTED = range(7)
N_STATS = 7
# columns of a gap record (the event list and the largest gaps)
GAP, AT, SWITCHES, CPU = range(4)
N_COLS = 4


# --------------------------------------------------------------------------- the clock
# (cdpr.libc: clock_gettime, clock_nanosleep, getrusage and sched_getcpu from kernels)

# --------------------------------------------------------------------------- kernels


@kernel
def _account_gap(gap: int, at: int, switches: int, cpu: int, edges: np.ndarray,
                 hist: np.ndarray, events: np.ndarray, top: np.ndarray,
                 stats: np.ndarray) -> None:
    """Record one gap of ``gap`` ns that started ``at`` ns after the probe's start, with
    the involuntary context switches since the previous record (``switches``; -1 unknown)
    and the CPU after it: count, total, max, histogram bin ``edges[b] <= gap <
    edges[b+1]``, the event list (while it has room) and the ``top`` rows, kept sorted by
    gap, largest first (rows: :data:`GAP`, :data:`AT`, :data:`SWITCHES`, :data:`CPU`)."""
    stats[COUNT] += 1
    stats[TOTAL] += gap
    if gap > stats[MAX]:
        stats[MAX] = gap
    if switches > 0:
        stats[PREEMPTED] += 1
    b = 0
    while b < hist.shape[0] - 1 and gap >= edges[b + 1]:
        b += 1
    hist[b] += 1
    n = stats[STORED]
    if n < events.shape[0]:
        events[n, GAP] = gap
        events[n, AT] = at
        events[n, SWITCHES] = switches
        events[n, CPU] = cpu
        stats[STORED] = n + 1
    k = top.shape[0]
    if gap > top[k - 1, GAP]:
        i = k - 1
        while i > 0 and top[i - 1, GAP] < gap:
            for c in range(N_COLS):
                top[i, c] = top[i - 1, c]
            i -= 1
        top[i, GAP] = gap
        top[i, AT] = at
        top[i, SWITCHES] = switches
        top[i, CPU] = cpu


@kernel
def scan_readings(times_ns: np.ndarray, threshold_ns: int, t0_ns: int, edges: np.ndarray,
                  hist: np.ndarray, events: np.ndarray, top: np.ndarray,
                  stats: np.ndarray) -> None:
    """The spin loop's bookkeeping on recorded clock readings (ns): every gap
    ``times_ns[i+1] - times_ns[i] > threshold_ns`` is recorded by :func:`_account_gap`
    exactly as :func:`spin_window` records it live (a pure function, for tests)."""
    n = times_ns.shape[0]
    if n == 0:
        return
    for i in range(n - 1):
        gap = times_ns[i + 1] - times_ns[i]
        if gap > threshold_ns:
            _account_gap(gap, times_ns[i] - t0_ns, -1, -1, edges, hist, events, top,
                         stats)
    stats[READS] += n
    stats[MEASURED] += times_ns[n - 1] - times_ns[0]


@kernel
def spin_window(width_ns: int, threshold_ns: int, t0_ns: int, edges: np.ndarray,
                hist: np.ndarray, events: np.ndarray, top: np.ndarray,
                stats: np.ndarray) -> None:
    """Read CLOCK_MONOTONIC back to back for ``width_ns`` and record every gap above
    ``threshold_ns`` (:func:`_account_gap`); the counters add up across calls. After a
    gap it asks the kernel whether this thread was preempted meanwhile (involuntary
    context switches: another task ran) and on which CPU it is, then reads the clock
    again, so those two calls never count as a gap: a gap without a switch is time the
    CPU was taken below the scheduler (interrupts, the hypervisor, SMIs)."""
    switches = involuntary_switches()
    start = monotonic_ns()
    end = start + width_ns
    prev = start
    reads = 1
    while prev < end:
        now = monotonic_ns()
        reads += 1
        gap = now - prev
        if gap > threshold_ns:
            after = involuntary_switches()
            _account_gap(gap, prev - t0_ns, after - switches if after >= 0 else -1,
                         current_cpu(), edges, hist, events, top, stats)
            switches = after
            now = monotonic_ns()
        prev = now
    stats[READS] += reads
    stats[MEASURED] += prev - start


@kernel
def next_deadline(deadline_ns: int, now_ns: int, period_ns: int) -> tuple[int, int]:
    """The deadline after ``deadline_ns`` that is still ahead of ``now_ns``, and how many
    deadlines in between already passed (skipped: a 1 kHz loop misses those ticks)::

        d' = d + T (1 + s),  s = max(0, floor((now - d - T) / T) + 1)
    """
    nxt = deadline_ns + period_ns
    skipped = 0
    if now_ns >= nxt:
        skipped = (now_ns - nxt) // period_ns + 1
        nxt += skipped * period_ns
    return nxt, skipped


@kernel
def cyclic_run(periods: int, period_ns: int, t0_ns: int, latency: np.ndarray,
               wake_at: np.ndarray) -> tuple[int, int]:
    """Sleep until each period's absolute deadline (TIMER_ABSTIME) for ``periods`` periods;
    ``latency[k]`` = wake time - deadline (ns), ``wake_at[k]`` = deadline - ``t0_ns``.
    Returns (wakes recorded, deadlines skipped by late wakes); the two add up to
    ``periods``."""
    deadline = monotonic_ns() + period_ns
    wakes = 0
    skipped = 0
    while wakes + skipped < periods:
        sleep_until_ns(deadline)
        now = monotonic_ns()
        latency[wakes] = now - deadline
        wake_at[wakes] = deadline - t0_ns
        wakes += 1
        deadline, s = next_deadline(deadline, now, period_ns)
        skipped += min(s, periods - wakes - skipped)
    return wakes, skipped


# --------------------------------------------------------------------------- system counters


def parse_steal(text: str) -> dict[str, int]:
    """``{"cpu0": steal, ...}`` from ``/proc/stat`` text: the 8th value of each ``cpuN``
    line (user nice system idle iowait irq softirq steal ...), USER_HZ ticks."""
    steal: dict[str, int] = {}
    for line in text.splitlines():
        name, _, rest = line.partition(" ")
        if name.startswith("cpu") and name[3:].isdigit():
            values = rest.split()
            steal[name] = int(values[7]) if len(values) > 7 else 0
    return steal


def read_steal() -> dict[str, int] | None:
    """Per-CPU steal ticks now, or None where ``/proc/stat`` is missing (not Linux)."""
    try:
        return parse_steal(PROC_STAT.read_text())
    except OSError:
        return None


def context_switches() -> tuple[int, int]:
    """(voluntary, involuntary) context switches of the calling thread so far."""
    who = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)
    usage = resource.getrusage(who)
    return int(usage.ru_nvcsw), int(usage.ru_nivcsw)


class Counters:
    """Steal and context switches at the start of a run; :meth:`delta` at its end."""

    def __init__(self) -> None:
        self.steal = read_steal()
        self.switches = context_switches()
        self.t = time.monotonic()

    def delta(self, cpus: Sequence[int]) -> dict[str, Any]:
        """What the run lost: steal ticks per CPU, in s and as a fraction of the run on
        the probe's CPUs (``steal_s / (wall_s * len(cpus))``), and context switches."""
        wall = time.monotonic() - self.t
        vol, invol = context_switches()
        out: dict[str, Any] = {"wall_s": wall, "voluntary_switches": vol - self.switches[0],
                               "involuntary_switches": invol - self.switches[1]}
        after = read_steal()
        if self.steal is None or after is None:
            out["steal"] = None
            return out
        hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        per_cpu = {name: after[name] - self.steal.get(name, after[name]) for name in after}
        mine = sum(per_cpu.get(f"cpu{c}", 0) for c in cpus)
        out["steal"] = {
            "ticks_per_cpu": per_cpu, "ticks": sum(per_cpu.values()), "user_hz": hz,
            "s": sum(per_cpu.values()) / hz, "probe_cpus_ticks": mine,
            "probe_cpus_fraction": mine / hz / (wall * max(len(cpus), 1)) if wall > 0 else 0.0,
        }
        return out


# --------------------------------------------------------------------------- runs


def gap_edges_ns(threshold_us: float) -> np.ndarray:
    """Histogram edges (ns): the threshold, the :data:`HIST_EDGES_US` above it, int64 max."""
    thr = round(threshold_us * NS_PER_US)
    edges = [thr] + [e * NS_PER_US for e in HIST_EDGES_US if e * NS_PER_US > thr]
    return np.array([*edges, np.iinfo(np.int64).max], dtype=np.int64)


class GapRecorder:
    """The preallocated arrays the gap kernels write into (touched once, so no page fault
    lands inside a measurement)."""

    def __init__(self, threshold_us: float, capacity: int = EVENT_CAPACITY) -> None:
        self.threshold_ns = round(threshold_us * NS_PER_US)
        self.edges = gap_edges_ns(threshold_us)
        self.hist = np.zeros(self.edges.shape[0] - 1, dtype=np.int64)
        self.events = np.full((capacity, N_COLS), -1, dtype=np.int64)
        self.top = np.full((TOP_K, N_COLS), -1, dtype=np.int64)
        self.stats = np.zeros(N_STATS, dtype=np.int64)

    def scan(self, times_ns: np.ndarray, t0_ns: int = 0) -> None:
        """:func:`scan_readings` on recorded clock readings (ns)."""
        scan_readings(np.ascontiguousarray(times_ns, dtype=np.int64), self.threshold_ns,
                      t0_ns, self.edges, self.hist, self.events, self.top, self.stats)

    def summary(self, period_us: float) -> dict[str, Any]:
        """Counts, total, max, histogram, largest gaps (us; start times in s)."""
        s = self.stats
        stored = int(s[STORED])
        gaps = self.events[:stored, GAP]
        measured_s = s[MEASURED] / NS_PER_S
        over = int(np.count_nonzero(gaps > period_us * NS_PER_US))
        hist = [{"lo_us": self.edges[b] / NS_PER_US,
                 "hi_us": (self.edges[b + 1] / NS_PER_US
                           if b + 1 < self.hist.shape[0] else None),
                 "count": int(self.hist[b])} for b in range(self.hist.shape[0])]
        return {
            "reads": int(s[READS]), "measured_s": measured_s,
            "ns_per_read": s[MEASURED] / max(int(s[READS]) - 1, 1),
            "gaps": int(s[COUNT]), "total_gap_us": s[TOTAL] / NS_PER_US,
            "max_gap_us": s[MAX] / NS_PER_US,
            "gaps_over_period": over if stored == s[COUNT] else None,
            "gaps_over_period_per_min": (over / measured_s * 60.0
                                         if measured_s > 0 and stored == s[COUNT] else None),
            "stolen_fraction": s[TOTAL] / s[MEASURED] if s[MEASURED] > 0 else 0.0,
            "histogram": hist,
            "gaps_preempted": int(s[PREEMPTED]),
            "largest": [{"gap_us": int(row[GAP]) / NS_PER_US,
                         "at_s": int(row[AT]) / NS_PER_S,
                         "preempted": None if row[SWITCHES] < 0 else bool(row[SWITCHES] > 0),
                         "cpu": None if row[CPU] < 0 else int(row[CPU])}
                        for row in self.top if row[GAP] >= 0],
            "events_stored": stored, "events_dropped": int(s[COUNT]) - stored,
        }


def run_spin(duration_s: float, threshold_us: float, period_us: float, width_s: float,
             window_s: float, cpus: Sequence[int]) -> dict[str, Any]:
    """The spin mode: :func:`spin_window` for ``width_s`` of every ``window_s`` during
    ``duration_s``; the gap summary and what the system took meanwhile."""
    rec = GapRecorder(threshold_us)
    spin_window(0, rec.threshold_ns, 0, rec.edges, rec.hist, rec.events, rec.top,
                rec.stats.copy())  # compile / load from the cache before measuring
    counters = Counters()
    t0 = monotonic_ns()
    k = 0
    while k * window_s < duration_s:
        start = t0 + int(k * window_s * NS_PER_S)
        sleep_until_ns(start)
        width = min(width_s, duration_s - k * window_s)
        spin_window(int(width * NS_PER_S), rec.threshold_ns, t0, rec.edges, rec.hist,
                    rec.events, rec.top, rec.stats)
        k += 1
    out = {"mode": "spin", "t0_monotonic_s": t0 / NS_PER_S, "duration_s": duration_s,
           "width_s": width_s,
           "window_s": window_s, "threshold_us": threshold_us, **rec.summary(period_us)}
    out["system"] = counters.delta(cpus)
    return out


def latency_summary(latency_ns: np.ndarray, wake_at_ns: np.ndarray, skipped: int,
                    period_us: float, compute_us: float) -> dict[str, Any]:
    """Wake-latency percentiles (us) and missed periods: wakes with ``L > T - C`` plus the
    deadlines late wakes slept through."""
    lat_us = latency_ns / NS_PER_US
    budget_us = period_us - compute_us
    late = int(np.count_nonzero(lat_us > budget_us))
    duration_s = (lat_us.shape[0] + skipped) * period_us / 1e6
    if lat_us.shape[0]:
        p50, p99, p999 = (float(v) for v in np.percentile(lat_us, [50.0, 99.0, 99.9]))
        pct = {"p50": p50, "p99": p99, "p999": p999, "max": float(lat_us.max()),
               "mean": float(lat_us.mean())}
    else:
        pct = {"p50": None, "p99": None, "p999": None, "max": None, "mean": None}
    order = np.argsort(latency_ns)[::-1][:TOP_K]
    return {"wakes": int(lat_us.shape[0]), "skipped_periods": skipped,
            "late_wakes": late, "missed_periods": late + skipped,
            "missed_per_min": (late + skipped) / duration_s * 60.0 if duration_s else 0.0,
            "budget_us": budget_us, "wake_latency_us": pct,
            "largest": [{"latency_us": float(lat_us[i]), "at_s": wake_at_ns[i] / NS_PER_S}
                        for i in order]}


def run_cyclic(duration_s: float, period_us: float, compute_us: float,
               cpus: Sequence[int]) -> dict[str, Any]:
    """The cyclic mode: :func:`cyclic_run` for ``duration_s`` at ``period_us``."""
    period_ns = round(period_us * NS_PER_US)
    periods = max(round(duration_s * 1e6 / period_us), 1)
    latency = np.zeros(periods, dtype=np.int64)
    wake_at = np.zeros(periods, dtype=np.int64)
    latency.fill(0)  # touch every page before the run
    wake_at.fill(0)
    cyclic_run(1, period_ns, 0, latency[:1].copy(), wake_at[:1].copy())  # compile / load
    counters = Counters()
    t0 = monotonic_ns()
    wakes, skipped = cyclic_run(periods, period_ns, t0, latency, wake_at)
    out = {"mode": "cyclic", "t0_monotonic_s": t0 / NS_PER_S, "duration_s": duration_s,
           "period_us": period_us,
           "compute_us": compute_us,
           **latency_summary(latency[:wakes], wake_at[:wakes], int(skipped), period_us,
                             compute_us)}
    out["system"] = counters.delta(cpus)
    return out


# --------------------------------------------------------------------------- options


def _check_range(value: float, option: str, lo: float, hi: float, unit: str,
                 lo_open: bool = False) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        lo_text = f"above {lo:g}" if lo_open else f"at least {lo:g}"
        raise ValueError(f"{option} must be {lo_text} and at most {hi:g} {unit}, got {value}")


def validate(args: argparse.Namespace) -> None:
    """Every option checked before anything runs; a ValueError names the option."""
    _check_range(args.duration, "--duration", 0.0, 3600.0, "s", lo_open=True)
    _check_range(args.threshold_us, "--threshold-us", 1.0, 1e6, "us")
    _check_range(args.period_us, "--period-us", 50.0, 1e6, "us")
    _check_range(args.compute_us, "--compute-us", 0.0, args.period_us, "us (the period)")
    if args.compute_us >= args.period_us:
        raise ValueError(f"--compute-us must be below --period-us ({args.period_us:g} us), "
                         f"got {args.compute_us:g}")
    _check_range(args.window, "--window", 0.0, 60.0, "s", lo_open=True)
    _check_range(args.width, "--width", 0.0, args.window, "s (the window)", lo_open=True)
    if args.rt_priority is not None:
        from bridge.realtime import PRIORITY_RANGE

        lo, hi = PRIORITY_RANGE
        if not lo <= args.rt_priority <= hi:
            raise ValueError(f"--rt-priority must be an integer within {lo}-{hi}, "
                             f"got {args.rt_priority}")
    if args.cpu is not None:
        allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        if args.cpu not in allowed:
            raise ValueError(f"--cpu must be one of the CPUs this process may use "
                             f"({', '.join(map(str, allowed)) or 'none known'}), "
                             f"got {args.cpu}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The probe's options (shared with the ``cablesim stalls`` subcommand)."""
    parser.add_argument("--duration", type=float, default=10.0,
                        help="seconds per mode (default 10)")
    parser.add_argument("--mode", choices=MODES, default="both",
                        help="spin (clock-read gaps, like hwlatdetect), cyclic (1 kHz wake "
                        "latency, like cyclictest) or both (default)")
    parser.add_argument("--threshold-us", type=float, default=100.0,
                        help="spin: record gaps above this, us (default 100)")
    parser.add_argument("--width", type=float, default=0.5,
                        help="spin: seconds of busy loop per window (default 0.5)")
    parser.add_argument("--window", type=float, default=1.0,
                        help="spin: window length, s (default 1; the rest of it sleeps)")
    parser.add_argument("--period-us", type=float, default=1000.0,
                        help="cyclic: loop period, us (default 1000: 1 kHz)")
    parser.add_argument("--compute-us", type=float, default=200.0,
                        help="the tick's compute budget, us: a wake later than period - "
                        "compute misses the deadline (default 200)")
    parser.add_argument("--rt-priority", type=int, metavar="1-99",
                        help="run under SCHED_FIFO at this priority (like chrt -f; needs "
                        "root or CAP_SYS_NICE)")
    parser.add_argument("--cpu", type=int, metavar="N", help="pin the probe to CPU N")


def probe(args: argparse.Namespace) -> dict[str, Any]:
    """Validate, set priority and affinity, run the modes; the report as a dict."""
    validate(args)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    if args.rt_priority is not None:
        from bridge.realtime import set_fifo_priority

        set_fifo_priority(args.rt_priority)
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    result: dict[str, Any] = {
        "clock": CLOCK_SOURCE, "cpus": cpus, "online_cpus": os.cpu_count(),
        "scheduler": ("SCHED_FIFO" if policy == getattr(os, "SCHED_FIFO", None)
                      else "SCHED_OTHER" if policy == getattr(os, "SCHED_OTHER", None)
                      else str(policy)),
        "rt_priority": args.rt_priority, "runs": [],
    }
    if args.mode in ("spin", "both"):
        result["runs"].append(run_spin(args.duration, args.threshold_us, args.period_us,
                                       args.width, args.window, cpus))
    if args.mode in ("cyclic", "both"):
        result["runs"].append(run_cyclic(args.duration, args.period_us, args.compute_us,
                                         cpus))
    return result


# --------------------------------------------------------------------------- output


def _system_lines(system: dict[str, Any]) -> list[str]:
    lines = [f"  context switches   {system['involuntary_switches']} involuntary, "
             f"{system['voluntary_switches']} voluntary"]
    steal = system["steal"]
    if steal is None:
        lines.append("  steal              unknown (no /proc/stat)")
    else:
        per = ", ".join(f"{k} {v}" for k, v in steal["ticks_per_cpu"].items())
        lines.append(f"  steal              {steal['ticks']} ticks = {steal['s'] * 1e3:.0f} ms "
                     f"in {system['wall_s']:.1f} s ({per}); probe CPUs "
                     f"{100 * steal['probe_cpus_fraction']:.2f} % of the run")
    return lines


def _us(value: float | None) -> str:
    return "inf" if value is None else f"{value:g}"


def format_report(result: dict[str, Any]) -> str:
    """The human table."""
    prio = (f"SCHED_FIFO {result['rt_priority']}" if result["rt_priority"] is not None
            else result["scheduler"])
    out = [f"cablesim stalls: {prio}, CPUs {','.join(map(str, result['cpus']))} "
           f"of {result['online_cpus']}; {result['clock']}"]
    for run in result["runs"]:
        if run["mode"] == "spin":
            per_min = run["gaps_over_period_per_min"]
            out += [f"spin {run['duration_s']:g} s ({run['width_s']:g} s of every "
                    f"{run['window_s']:g} s: {run['measured_s']:.1f} s measured, "
                    f"{run['reads']} reads, {run['ns_per_read']:.0f} ns each)",
                    f"  gaps > {run['threshold_us']:g} us     {run['gaps']} "
                    f"(total {run['total_gap_us'] / 1e3:.1f} ms = "
                    f"{100 * run['stolen_fraction']:.3f} % of the spin), "
                    f"max {run['max_gap_us']:.0f} us; {run['gaps_preempted']} with a "
                    "context switch (another task ran), the rest below the scheduler",
                    f"  gaps > period      {run['gaps_over_period']}"
                    + (f" ({per_min:.1f} per min)" if per_min is not None else "")]
            hist = "  ".join(f"[{b['lo_us']:g},{_us(b['hi_us'])}) {b['count']}"
                             for b in run["histogram"] if b["count"])
            out.append(f"  histogram (us)     {hist or 'empty'}")
            out.append("  largest            " + ", ".join(
                f"{g['gap_us']:.0f} us @ {g['at_s']:.3f} s (cpu{g['cpu']}"
                f"{', switch' if g['preempted'] else ''})" for g in run["largest"][:5]))
        else:
            p = run["wake_latency_us"]
            out += [f"cyclic {run['duration_s']:g} s at {run['period_us']:g} us "
                    f"({run['wakes']} wakes, compute budget {run['compute_us']:g} us)",
                    f"  wake latency (us)  p50 {p['p50']:.1f}  p99 {p['p99']:.1f}  "
                    f"p99.9 {p['p999']:.1f}  max {p['max']:.1f}",
                    f"  missed periods     {run['missed_periods']} "
                    f"({run['late_wakes']} wakes later than {run['budget_us']:g} us, "
                    f"{run['skipped_periods']} skipped; "
                    f"{run['missed_per_min']:.1f} per min)",
                    "  largest            " + ", ".join(
                        f"{g['latency_us']:.0f} us @ {g['at_s']:.3f} s"
                        for g in run["largest"][:5])]
        out += _system_lines(run["system"])
    return "\n".join(out)


def run_from_args(args: argparse.Namespace) -> int:
    """``cablesim stalls`` / ``python -m tools.stall_probe``: 0 (the verdict is the
    report's, not the exit code's); bad options raise ValueError (exit 2 by the caller)."""
    result = probe(args)
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
    else:
        print(format_report(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tools.stall_probe",
                                     description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print JSON only")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run_from_args(args)
    except (ValueError, OSError) as exc:
        print(f"cablesim stalls: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
