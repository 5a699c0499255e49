"""End-to-end latency benchmark of the bridge (``cablesim bench``, ``make bench``).

Runs the real thing as separate processes on loopback, one scenario at a time: a stand-in
game (``tools.latency_probes sender``: the synthetic drive in the native format), the
bridge (``cablesim live --rig zmq+pub://... --json``) and a rig-side subscriber
(``tools.latency_probes rig``).

Matching a packet to its setpoint: packet k carries sequence number k and its send time
``t_send`` (``time.monotonic()`` just before the send call; also written into the packet's
timestamp field). The bridge's rig protocol, version 2 (``docs/rig_protocol.md``), puts
into every setpoint the sequence number, receive time and timestamp of the game packet
whose VehicleState it was computed from. The subscriber stamps every setpoint with
``time.monotonic()`` on arrival. Latency of packet k = arrival of the FIRST setpoint
carrying ``input_seq == k`` - ``t_send`` of packet k. All stamps are CLOCK_MONOTONIC,
one clock shared by all processes of a Linux machine, so they subtract directly. A
packet that no setpoint carries is *unmatched*: superseded by a newer one before a tick
read it (the loop takes the newest packet, never queues), dropped by the kernel or lost;
unmatched packets are counted per scenario (``packets_sent - packets_matched``), never
left out silently.

Scenarios (``--scenarios``; each in the two loop modes of ``--modes``): ``game60-udp``
(60 Hz, the game rate), ``input1k-udp`` and ``input1k-zmq`` (1 kHz input over UDP and a
ZeroMQ PUSH -> ``zmq+pull://``), ``flood10k-udp`` (10 kHz: the loop must keep its
deadline and supersede, not queue) and ``record1k-udp`` (1 kHz with ``live --record``,
fixed mode only). Modes: ``fixed`` (the 1 kHz tick; a packet waits on average half a
period for the next tick) and ``wake`` (``live --wake-on-input``: a packet starts a tick).

The floor: a bare UDP echo on loopback measured in the same run (round trip: two hops
through two processes woken by a packet, like game -> bridge -> rig); each scenario's
p50 is also given as a multiple of the floor's p50. The baseline: the same pipeline with
the plain SLSQP tension solver (``scipy.optimize.minimize``, as in ``tools/bench_cdpr.py``)
instead of the warm-started QP, measured in-process on the same ticks (SLSQP takes
milliseconds, so a live 1 kHz run with it would only measure missed deadlines): the
compute ratio, and the end-to-end p50 it implies.

``--duration`` defaults to 10 s per scenario, so that the default run (9 scenarios, ~4 s
of start-up and parking each, floor and baseline) stays under 3 minutes; ``--duration
30`` gives the issue's 30 s per scenario (~6 minutes). Output: a table (p50 / p90 / p99 /
p99.9 / max per scenario), a histogram PNG (``--out`` folder, ``--plot`` file), and
``--json``: JSON only on stdout, ``{"scenarios": [{"name", "transport", "rate_hz",
"latency_us": {"p50", "p90", "p99", "p999", "max"}, "deadline_misses", "ticks",
"packets_sent", "packets_matched", ...}], "floor_us": {"p50", "p99"}, "baseline": {...}}``
(extra keys: ``mode``, ``packets_unmatched``, ``superseded``, ``x_floor``, ``detail``
with the bridge's per-stage times and jitter; skipped scenarios are listed with their
reason in ``skipped``). A progress line goes to stderr. Timings are measured, never
asserted: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tools.ports import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
MODES = ("fixed", "wake")
START_TIMEOUT_S = 180.0  # the first run on a machine compiles the kernels (~20-40 s)
RIG_TRANSPORTS = ("tcp", "ipc")
DEFAULT_RIG_TRANSPORT = "ipc"
"""The rig hop (bridge -> rig probe) runs over a Unix-domain socket by default: the same
ZeroMQ PUB/SUB messages as over TCP, measured ~10-15 us faster per hop on loopback
(``--rig-transport tcp`` for the TCP endpoint a rig on another machine needs)."""


class BenchError(RuntimeError):
    """A process of the benchmark failed; the message says which and why."""


@dataclass(frozen=True, slots=True)
class Scenario:
    """One benchmark run: input ``transport`` ("udp" | "zmq") at ``rate_hz``, loop ``mode``
    ("fixed" | "wake"), recording on or off."""

    base: str
    transport: str
    rate_hz: float
    mode: str = "fixed"
    record: bool = False

    @property
    def name(self) -> str:
        return f"{self.base}-{self.mode}"


BASES = {
    "game60-udp": ("udp", 60.0, False),
    "input1k-udp": ("udp", 1000.0, False),
    "flood10k-udp": ("udp", 10_000.0, False),
    "input1k-zmq": ("zmq", 1000.0, False),
    "record1k-udp": ("udp", 1000.0, True),
}
FIXED_ONLY = ("record1k-udp",)


def scenarios(bases: Sequence[str] = tuple(BASES), modes: Sequence[str] = MODES
              ) -> list[Scenario]:
    """The scenario list: each base in each mode (``record1k-udp`` in fixed mode only);
    a full name such as ``input1k-udp-wake`` in ``bases`` is that one scenario."""
    out = []
    for mode in modes:
        if mode not in MODES:
            raise ValueError(f"--modes: {mode!r} is not one of {', '.join(MODES)}")
    for item in bases:
        base, _, mode_given = item.rpartition("-")
        if mode_given in MODES and base in BASES:
            transport, rate, record = BASES[base]
            out.append(Scenario(base, transport, rate, mode_given, record))
            continue
        if item not in BASES:
            raise ValueError(f"--scenarios: {item!r} is not one of {', '.join(BASES)} "
                             f"(optionally with -{'/-'.join(MODES)})")
        transport, rate, record = BASES[item]
        for mode in modes:
            if item in FIXED_ONLY and mode != "fixed":
                continue
            out.append(Scenario(item, transport, rate, mode, record))
    return out


# ----------------------------------------------------------------------------- statistics


def latency_percentiles_us(latency_s: np.ndarray) -> dict[str, float | None]:
    """p50 / p90 / p99 / p99.9 / max (us) of latencies in s; None for no samples."""
    if latency_s.size == 0:
        return {"p50": None, "p90": None, "p99": None, "p999": None, "max": None}
    p = np.percentile(latency_s, [50, 90, 99, 99.9]) * 1e6
    return {"p50": float(p[0]), "p90": float(p[1]), "p99": float(p[2]), "p999": float(p[3]),
            "max": float(latency_s.max()) * 1e6}


@dataclass(frozen=True, slots=True)
class Matched:
    """Packets matched to the first setpoint that used them (arrays over matched packets,
    s): ``seq``, ``t_send``, ``t_recv`` (bridge), ``t_arrival`` (rig side)."""

    sent: int
    seq: np.ndarray
    t_send: np.ndarray
    t_recv: np.ndarray
    t_arrival: np.ndarray

    @property
    def latency_s(self) -> np.ndarray:
        return self.t_arrival - self.t_send


def match_packets(sent_seq: np.ndarray, t_send: np.ndarray, valid: np.ndarray,
                  input_seq: np.ndarray, input_t_recv: np.ndarray,
                  t_arrival: np.ndarray) -> Matched:
    """Match sent packets to the first arriving setpoint carrying their sequence number.

    ``sent_seq``/``t_send`` are the sender's log, the rest the rig side's per message in
    arrival order. Setpoints with ``valid`` False (no input yet) or an input seq never
    sent are ignored.
    """
    order = np.argsort(sent_seq, kind="stable")
    sent_seq, t_send = sent_seq[order], t_send[order]
    seqs, recvs, arrivals = input_seq[valid], input_t_recv[valid], t_arrival[valid]
    first_seq, first_idx = np.unique(seqs, return_index=True)  # first occurrence each
    pos = np.searchsorted(sent_seq, first_seq)
    ok = (pos < sent_seq.size) & (sent_seq[np.minimum(pos, sent_seq.size - 1)] == first_seq)
    pos, idx = pos[ok], first_idx[ok]
    return Matched(int(sent_seq.size), sent_seq[pos], t_send[pos], recvs[idx], arrivals[idx])


# ----------------------------------------------------------------------------- processes


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only add jitter
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _spawn(args: Sequence[str], text: bool = True, prefix: Sequence[str] = ()
           ) -> subprocess.Popen[str]:
    return subprocess.Popen([*prefix, sys.executable, *args], cwd=ROOT, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=text)


def realtime_prefix(priority: int | None) -> list[str]:
    """``chrt -f PRIORITY`` (SCHED_FIFO, as a rig PC runs the bridge) or nothing; a
    ValueError if chrt is missing or the priority is out of 1-99."""
    if priority is None:
        return []
    if not 1 <= priority <= 99:
        raise ValueError(f"--rt-priority must be within 1-99, got {priority}")
    chrt = shutil.which("chrt")
    if chrt is None:
        raise ValueError("--rt-priority needs chrt (util-linux)")
    return [chrt, "-f", str(priority)]


def _readline(proc: subprocess.Popen[str], stream: Any, timeout: float, what: str) -> str:
    ready, _, _ = select.select([stream], [], [], timeout)
    if not ready:
        raise BenchError(f"{what}: nothing within {timeout:.0f} s")
    line = stream.readline()
    if not line:
        err = proc.stderr.read() if proc.stderr is not None and stream is not proc.stderr \
            else ""
        raise BenchError(f"{what}: the process ended (exit {proc.wait()}): {err[-800:]}")
    return str(line)


def _stop(proc: subprocess.Popen[str] | None) -> None:
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()


def live_has_option(option: str) -> bool:
    """Whether ``cablesim live`` knows a command-line option (e.g. ``--record``)."""
    from bridge.cli import build_parser

    parser = build_parser()
    for action in parser._subparsers._group_actions if parser._subparsers else []:
        live = getattr(action, "choices", {}).get("live")
        if live is not None:
            return any(option in a.option_strings for a in live._actions)
    return False


def rig_url_for(transport: str, workdir: Path, name: str) -> str:
    """The bridge's ``--rig`` URL: ``zmq+pub://127.0.0.1:PORT`` (``tcp``) or
    ``zmq+pub://ipc:///WORKDIR/NAME.rig`` (``ipc``, a Unix-domain socket)."""
    if transport == "tcp":
        return f"zmq+pub://127.0.0.1:{free_tcp_port()}"
    if transport == "ipc":
        return f"zmq+pub://ipc://{workdir.resolve() / name}.rig"
    raise ValueError(f"--rig-transport must be one of {', '.join(RIG_TRANSPORTS)}, "
                     f"got {transport!r}")


def _live_wake_guard() -> float:
    """``cablesim live``'s default ``--wake-guard`` (periods)."""
    from bridge.loop import WAKE_GUARD

    return WAKE_GUARD


def run_scenario(sc: Scenario, duration: float, workdir: Path, robot: str = "vrms8",
                 progress: Callable[[str], None] | None = None,
                 wake_min_spacing: float = 0.25, rt_priority: int | None = None,
                 rig_transport: str = DEFAULT_RIG_TRANSPORT,
                 object_path: bool = False, wake_guard: float | None = None,
                 algorithm: str = "classical", curve: Path | None = None) -> dict[str, Any]:
    """One scenario: start rig probe, bridge and sender; return its result row.
    ``curve``: a ``cablesim keys`` folder: the rig hop over TCP with CURVE (``live
    --curve``, the probe as its client; the row is named ``...-curve``).
    ``rt_priority`` runs the bridge and the rig probe (the rig side; not the game) under
    SCHED_FIFO at that priority; ``rig_transport`` is the rig hop's (:func:`rig_url_for`);
    ``object_path`` runs the bridge without its compiled tick (``live --object-path``);
    ``wake_guard`` is the wake mode's ``live --wake-guard`` (None: its default)."""
    say = progress or (lambda text: None)
    in_port = free_udp_port() if sc.transport == "udp" else free_tcp_port()
    rig_url = rig_url_for("tcp" if curve is not None else rig_transport, workdir, sc.name)
    listen = f"udp://127.0.0.1:{in_port}" if sc.transport == "udp" else \
        f"zmq+pull://127.0.0.1:{in_port}?bind=1"
    to = f"udp://127.0.0.1:{in_port}" if sc.transport == "udp" else \
        f"zmq+push://127.0.0.1:{in_port}"
    rig_log, send_log = workdir / f"{sc.name}-rig.npz", workdir / f"{sc.name}-send.npz"
    cmd = ["-m", "bridge", "live", "--robot", robot, "--listen", listen, "--format", "native",
           "--rig", rig_url, "--json", "--quiet"]
    if algorithm != "classical":
        cmd += ["--algorithm", algorithm]
    if sc.mode == "wake":
        cmd += ["--wake-on-input", "--wake-min-spacing", f"{wake_min_spacing:g}"]
        if wake_guard is not None:
            cmd += ["--wake-guard", f"{wake_guard:g}"]
    if object_path:
        cmd.append("--object-path")
    if sc.record:
        cmd += ["--record", str(workdir / f"{sc.name}.mcap")]
    probe_curve: list[str] = []
    if curve is not None:
        cmd += ["--curve", str(curve)]
        probe_curve = ["--curve", str(curve)]
    rig = live = sender = None
    try:
        say(f"{sc.name}: starting the rig probe and the bridge")
        rig = _spawn(["-m", "tools.latency_probes", "rig", "--connect", rig_url,
                      "--log", str(rig_log), *probe_curve],
                     prefix=realtime_prefix(rt_priority))
        live = _spawn(cmd, prefix=realtime_prefix(rt_priority))
        line = _readline(live, live.stderr, START_TIMEOUT_S, "cablesim live")
        if not line.startswith("cablesim live: listening on"):
            raise BenchError(f"cablesim live: unexpected first line {line.strip()!r}")
        _readline(rig, rig.stdout, 10.0, "the rig probe (first setpoint)")
        time.sleep(0.3)  # the loop's first ticks (imports warm, caches filled)
        say(f"{sc.name}: sending {duration:g} s at {sc.rate_hz:g} Hz over {sc.transport}")
        sender = _spawn(["-m", "tools.latency_probes", "sender", "--to", to, "--rate",
                         f"{sc.rate_hz:g}", "--duration", f"{duration:g}", "--log",
                         str(send_log)])
        _, send_err = sender.communicate(timeout=duration + START_TIMEOUT_S)
        if sender.returncode != 0:
            raise BenchError(f"the sender failed (exit {sender.returncode}): {send_err[-800:]}")
        time.sleep(0.2)  # the last packets' setpoints
        say(f"{sc.name}: parking the bridge")
        live.send_signal(signal.SIGINT)
        out, err = live.communicate(timeout=30.0)
        if live.returncode != 0 or not out.strip():
            raise BenchError(f"cablesim live failed (exit {live.returncode}): {err[-800:]}")
        summary = json.loads(out.strip().splitlines()[-1])
        rig.send_signal(signal.SIGTERM)
        rig.communicate(timeout=30.0)
        if rig.returncode != 0:
            raise BenchError(f"the rig probe failed (exit {rig.returncode})")
    finally:
        for proc in (sender, live, rig):
            _stop(proc)
    s, r = np.load(send_log), np.load(rig_log)
    m = match_packets(s["seq"], s["t_send"], r["valid"], r["input_seq"], r["input_t_recv"],
                      r["t_arrival"])
    lat = m.latency_s
    listener = summary.get("listener", {})
    return {
        "name": sc.name if curve is None else f"{sc.name}-curve",
        "rig_link": "curve" if curve is not None else "plain",
        "transport": sc.transport,
        "rate_hz": sc.rate_hz,
        "latency_us": latency_percentiles_us(lat),
        "deadline_misses": int(summary["deadline_misses"]),
        "ticks": int(summary["ticks"]),
        "packets_sent": int(m.sent),
        "packets_matched": int(lat.size),
        "mode": sc.mode,
        "record": sc.record,
        "packets_unmatched": int(m.sent - lat.size),
        "superseded": int(summary.get("superseded", 0)),
        "mpc": summary.get("mpc"),
        "detail": {
            "latency_min_us": float(lat.min()) * 1e6 if lat.size else None,
            "send_to_bridge_us": latency_percentiles_us(m.t_recv - m.t_send),
            "bridge_to_rig_us": latency_percentiles_us(m.t_arrival - m.t_recv),
            "packets_received": int(listener.get("received", summary.get("packets", 0))),
            "send_errors": int(s["errors"]),
            "decoded": int(summary.get("decoded", 0)),
            "input_ticks": int(summary.get("input_ticks", 0)),
            "compiled_ticks": int(summary.get("compiled_ticks", 0)),
            "compute_us": summary.get("compute_us"),
            "jitter_us": summary.get("jitter_us"),
            "stages_us": summary.get("stages_us"),
            "setpoints_received": int(r["t_arrival"].size),
            "recording": summary.get("recording"),
        },
        "_latency_s": lat,
    }


def measure_floor(count: int = 2000) -> dict[str, float]:
    """p50 / p99 (us) of a bare UDP echo round trip on loopback (another process)."""
    from tools.latency_probes import udp_echo_floor

    echo = _spawn(["-m", "tools.latency_probes", "echo"])
    try:
        port = int(_readline(echo, echo.stdout, START_TIMEOUT_S, "the UDP echo"))
        rtt = udp_echo_floor(port, count)
    finally:
        _stop(echo)
    if rtt.size == 0:
        raise BenchError("the UDP echo answered nothing")
    p50, p99 = np.percentile(rtt, [50, 99]) * 1e6
    return {"p50": float(p50), "p99": float(p99), "samples": int(rtt.size)}


def measure_baseline(robot_name: str = "vrms8", ticks: int = 1500) -> dict[str, Any]:
    """The pipeline's compute per tick with its QP tensions vs. the plain SLSQP solver.

    Runs washout + setpoint in-process on the synthetic drive (60 Hz held at 1 kHz),
    collects each tick's tension problem (A, w = A tau of the gate's feasible solution),
    then times the warm-started QP (``cdpr.tension.TensionDistributor``) and SLSQP
    (``tools.bench_cdpr._slsqp``) on the same problems: baseline tick = our tick - QP +
    SLSQP.
    """
    from bridge.synthetic import synthetic_drive
    from cdpr.robot import load
    from cdpr.setpoint import SetpointGenerator
    from cdpr.tension import TensionDistributor
    from tools.bench_cdpr import _slsqp
    from washout.pipeline import Washout

    robot = load(robot_name)
    washout, gen = Washout(robot), SetpointGenerator(robot)
    drive = synthetic_drive(ticks / 1000.0 + 1.0, 60.0)
    clock = time.perf_counter
    compute, problems = [], []
    for k in range(ticks):
        state = drive[int(k * 60 / 1000)]
        c0 = clock()
        target = washout.step(state, 100.0 + k * 1e-3)
        gen.compute_gated(target, washout.limiter)
        compute.append(clock() - c0)
        gate = washout.limiter.last_gate
        if gate is not None and gate[1].feasible:
            A = gate[0].structure_matrix
            problems.append((A, A @ gate[1].tensions))
    if not problems:
        raise BenchError("the baseline found no tension problem to time")
    problems = problems[:: max(1, len(problems) // 300)]
    lo, hi = robot.tension_min, robot.tension_max
    qp = TensionDistributor(lo, hi, "qp")
    t_qp, t_slsqp = [], []
    for A, w in problems:
        c0 = clock()
        qp.solve(A, w)
        t_qp.append(clock() - c0)
        c0 = clock()
        _slsqp(A, w, lo, hi)
        t_slsqp.append(clock() - c0)
    ours = np.array(compute[100:])  # past the first ticks' cache fills
    qp_p50, slsqp_p50 = float(np.median(t_qp)), float(np.median(t_slsqp))
    base = ours - qp_p50 + slsqp_p50
    return {
        "method": "slsqp (scipy.optimize.minimize) instead of the warm-started QP",
        "ours_compute_us": {"p50": float(np.median(ours)) * 1e6,
                            "p99": float(np.percentile(ours, 99)) * 1e6},
        "baseline_compute_us": {"p50": float(np.median(base)) * 1e6,
                                "p99": float(np.percentile(base, 99)) * 1e6},
        "tension_us": {"qp_p50": qp_p50 * 1e6, "slsqp_p50": slsqp_p50 * 1e6},
        "compute_ratio": float(np.median(base) / np.median(ours)),
        "problems": len(problems),
    }


# ----------------------------------------------------------------------------- output


def format_table(result: dict[str, Any]) -> str:
    """The printed table."""
    floor = result.get("floor_us") or {}
    f50 = floor.get("p50")
    lines = [f"{'scenario':<22s} {'p50':>7s} {'p90':>7s} {'p99':>7s} {'p99.9':>7s} "
             f"{'max':>8s} {'xfloor':>6s} {'sent':>7s} {'matched':>7s} {'supers.':>7s} "
             f"{'misses':>6s} {'ticks':>6s}   (us)"]

    def num(v: float | None, width: int) -> str:
        return f"{'-':>{width}s}" if v is None else f"{v:{width}.0f}"

    for sc in result["scenarios"]:
        lat = sc["latency_us"]
        xf = None if lat["p50"] is None or not f50 else lat["p50"] / f50
        lines.append(f"{sc['name']:<22s} {num(lat['p50'], 7)} {num(lat['p90'], 7)} "
                     f"{num(lat['p99'], 7)} {num(lat['p999'], 7)} {num(lat['max'], 8)} "
                     f"{'-' if xf is None else f'{xf:.1f}':>6s} {sc['packets_sent']:7d} "
                     f"{sc['packets_matched']:7d} {sc['superseded']:7d} "
                     f"{sc['deadline_misses']:6d} {sc['ticks']:6d}")
    for sk in result.get("skipped", []):
        lines.append(f"{sk['name']:<22s} skipped: {sk['reason']}")
    for sc in result["scenarios"]:
        m = sc.get("mpc")
        if m and m.get("count"):
            half = 0.5 * m["period_s"]
            lines.append(f"mpc {sc['name']}: {m['count']} solves, p50 {m['p50_s'] * 1e3:.2f}"
                         f" ms, p99 {m['p99_s'] * 1e3:.2f} ms (CPU "
                         f"{m['cpu_p99_s'] * 1e3:.2f}), max {m['max_s'] * 1e3:.2f} ms "
                         f"(half the period {half * 1e3:.0f} ms: "
                         f"{'met' if m['p99_s'] <= half else 'MISSED'}), "
                         f"{m['fallbacks']} fallbacks")
    if f50:
        lines.append(f"floor: bare UDP echo round trip on loopback p50 {f50:.0f} us, "
                     f"p99 {floor['p99']:.0f} us")
    transport = (result.get("config") or {}).get("rig_transport")
    if transport:
        lines.append(f"rig hop: ZeroMQ PUB -> SUB over {transport}"
                     + (" (a Unix-domain socket)" if transport == "ipc" else " (loopback)"))
    for c in result.get("curve_vs_plain", []):
        lines.append(f"CURVE vs plain TCP, {c['scenario']}: p50 {c['curve_p50_us']:.0f} vs "
                     f"{c['plain_p50_us']:.0f} us ({c['p50_us']:+.0f} us; rig hop p50 "
                     f"{c['rig_hop_p50_us']:+.0f} us)" if c["p50_us"] is not None else
                     f"CURVE vs plain TCP, {c['scenario']}: no latency measured")
    hop = result.get("curve_hop")
    if hop:
        lines.append(f"rig hop alone (tools.curve_hop, {hop['rounds']} alternating rounds): "
                     f"p50 plain {hop['plain']['p50_us']:.0f} us, CURVE "
                     f"{hop['curve']['p50_us']:.0f} us ({hop['p50_diff_us']:+.0f} us); CPU "
                     f"per message {hop['plain']['cpu_us_per_message']:.1f} vs "
                     f"{hop['curve']['cpu_us_per_message']:.1f} us")
    b = result.get("baseline")
    if b:
        lines.append(f"baseline (SLSQP tensions): compute p50 {b['baseline_compute_us']['p50']:.0f}"
                     f" us vs ours {b['ours_compute_us']['p50']:.0f} us = "
                     f"{b['compute_ratio']:.1f}x; tensions QP {b['tension_us']['qp_p50']:.0f} us, "
                     f"SLSQP {b['tension_us']['slsqp_p50']:.0f} us")
        if b.get("latency_ratio") is not None:
            lines.append(f"  implied end-to-end p50 of the baseline "
                         f"{b['latency_p50_us']:.0f} us = {b['latency_ratio']:.2f}x ours "
                         f"({b['latency_reference']})")
    stage_names = ("decode", "sanitize", "cueing", "limiter", "kinematics", "tensions",
                   "washout", "setpoint", "publish", "record")
    lines.append("stages p50/p99 us: " + "  ".join(stage_names) + "  | jitter p50/p99/max")
    for sc in result["scenarios"]:
        st = sc["detail"].get("stages_us") or {}
        cells = [f"{st[n]['p50']:.0f}/{st[n]['p99']:.0f}" if n in st else "-"
                 for n in stage_names]
        j = sc["detail"].get("jitter_us") or {}
        jit = f"{j['p50']:.0f}/{j['p99']:.0f}/{j['max']:.0f}" if j else "-"
        lines.append(f"  {sc['name']:<22s} " + " ".join(cells) + f" | {jit}")
    return "\n".join(lines)


def plot_histograms(rows: list[dict[str, Any]], path: Path,
                    floor_us: float | None = None) -> None:
    """One panel per base scenario, the modes overlaid; log-spaced latency bins."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bases = list(dict.fromkeys(r["name"].rsplit("-", 1)[0] for r in rows))
    fig, axes = plt.subplots(len(bases), 1, figsize=(8, 2.2 * len(bases) + 0.6), squeeze=False)
    all_lat = np.concatenate([r["_latency_s"] for r in rows if r["_latency_s"].size]
                             or [np.array([1e-4])]) * 1e6
    bins = np.geomspace(max(1.0, all_lat.min() * 0.8), all_lat.max() * 1.2, 80)
    for ax, base in zip(axes[:, 0], bases, strict=True):
        for r in rows:
            if r["name"].rsplit("-", 1)[0] == base and r["_latency_s"].size:
                ax.hist(r["_latency_s"] * 1e6, bins=bins, histtype="step",
                        label=f"{r['mode']} (p50 {r['latency_us']['p50']:.0f} us)")
        if floor_us:
            ax.axvline(floor_us, color="k", ls=":", lw=1, label=f"UDP echo floor {floor_us:.0f} us")
        ax.set_xscale("log")
        ax.set_title(base, fontsize=9)
        ax.legend(fontsize=7)
        ax.set_ylabel("packets")
    axes[-1, 0].set_xlabel("end-to-end latency, game send -> setpoint at the rig (us)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- the run


def run_bench(duration: float = 10.0, bases: Sequence[str] = tuple(BASES),
              modes: Sequence[str] = MODES, robot: str = "vrms8", out_dir: Path | None = None,
              plot: Path | None = None, floor: bool = True, baseline: bool = True,
              progress: Callable[[str], None] | None = None,
              wake_min_spacing: float = 0.25, rt_priority: int | None = None,
              rig_transport: str = DEFAULT_RIG_TRANSPORT,
              object_path: bool = False, wake_guard: float | None = None,
              algorithm: str = "classical", rig_curve: bool = False) -> dict[str, Any]:
    """The whole benchmark; returns the JSON-ready result (module docstring).
    ``algorithm``: the bridge's cueing (``live --algorithm``; mpc adds its solve times).
    ``rig_curve``: each scenario twice, interleaved, over TCP: plain (``...-tcp``) and
    with CURVE (``...-curve``); ``curve_vs_plain`` gives the p50 differences."""
    if not (0.5 <= duration <= 600.0):
        raise ValueError(f"--duration must be within 0.5-600 s per scenario, got {duration}")
    plan = scenarios(bases, modes)
    realtime_prefix(rt_priority)  # refuse a bad priority before anything starts
    if rig_transport not in RIG_TRANSPORTS:
        raise ValueError(f"--rig-transport must be one of {', '.join(RIG_TRANSPORTS)}, "
                         f"got {rig_transport!r}")
    load_start = os.getloadavg()[0]  # a shared machine: say how busy it was
    say = progress or (lambda text: None)
    rows: list[dict[str, Any]] = []
    skipped: list[dict[str, str]] = []
    record_ok = live_has_option("--record")
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="cablesim-bench-") as tmp:
        for i, sc in enumerate(plan, 1):
            if sc.record and not record_ok:
                skipped.append({"name": sc.name, "reason": "cablesim live has no --record"})
                continue
            if rig_curve:  # issue 17: the CURVE link next to the plain one, interleaved
                rows.extend(_curve_pair(sc, duration, Path(tmp), robot,
                                        lambda text, i=i: say(f"[{i}/{len(plan)}] {text}"),
                                        wake_min_spacing, rt_priority, object_path,
                                        wake_guard, algorithm))
                continue
            rows.append(run_scenario(sc, duration, Path(tmp), robot,
                                     lambda text, i=i: say(f"[{i}/{len(plan)}] {text}"),
                                     wake_min_spacing, rt_priority, rig_transport,
                                     object_path, wake_guard, algorithm))
        if floor:
            say("floor: bare UDP echo on loopback")
            result["floor_us"] = measure_floor(1000 if duration < 5.0 else 3000)
        else:
            result["floor_us"] = {"p50": None, "p99": None}
    if baseline:
        say("baseline: the pipeline with SLSQP tensions, in-process")
        base = measure_baseline(robot, int(min(max(300 * duration, 500), 1500)))
        ref = next((r for r in rows if r["name"] == "input1k-udp-fixed"), rows[0] if rows else None)
        if ref is not None and ref["latency_us"]["p50"] is not None:
            extra = base["baseline_compute_us"]["p50"] - base["ours_compute_us"]["p50"]
            base["latency_p50_us"] = ref["latency_us"]["p50"] + extra
            base["latency_ratio"] = base["latency_p50_us"] / ref["latency_us"]["p50"]
            base["latency_reference"] = ref["name"]
        result["baseline"] = base
    else:
        result["baseline"] = {}
    f50 = result["floor_us"].get("p50")
    for r in rows:
        p50 = r["latency_us"]["p50"]
        r["x_floor"] = None if p50 is None or not f50 else p50 / f50
    if plot is None and out_dir is not None:
        plot = out_dir / "latency_hist.png"
    if plot is not None and rows:
        plot_histograms(rows, plot, f50)
        result["plot"] = str(plot)
    result["scenarios"] = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    if rig_curve:
        from tools.curve_hop import measure as measure_curve_hop

        result["curve_vs_plain"] = curve_vs_plain(result["scenarios"])
        say("the rig hop alone: plain vs CURVE, alternating rounds")
        result["curve_hop"] = measure_curve_hop(2000 if duration >= 5.0 else 500, 3)
    result["skipped"] = skipped
    result["config"] = {
        "duration_s": duration, "robot": robot, "modes": list(modes), "algorithm": algorithm,
        "wake_min_spacing_periods": wake_min_spacing,
        "wake_guard_periods": wake_guard if wake_guard is not None else _live_wake_guard(),
        "bridge_scheduling": "other" if rt_priority is None else f"SCHED_FIFO {rt_priority}",
        "rig_transport": "tcp (plain and CURVE)" if rig_curve else rig_transport,
        "bridge_tick": "object path" if object_path else "compiled",
        "load_average_1min": {"start": load_start, "end": os.getloadavg()[0]},
        "cpus": os.cpu_count(),
        "clock": "time.monotonic (CLOCK_MONOTONIC, shared by all processes of a Linux host)",
        "matching": "latency = arrival of the first setpoint whose rig-protocol-v2 input_seq "
                    "is the packet's sequence number - the packet's send time",
    }
    ordered = {k: result[k] for k in ("scenarios", "floor_us", "baseline")}
    ordered.update({k: v for k, v in result.items() if k not in ordered})
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "latency_bench.json").write_text(json.dumps(ordered, indent=1) + "\n")
    return ordered


def _curve_pair(sc: Scenario, duration: float, workdir: Path, robot: str,
                progress: Callable[[str], None], wake_min_spacing: float,
                rt_priority: int | None, object_path: bool, wake_guard: float | None,
                algorithm: str = "classical") -> list[dict[str, Any]]:
    """One scenario over TCP without, then with CURVE (keys made in ``workdir``)."""
    from bridge.rigs.curve import write_keys

    keys = workdir / "curve-keys"
    if not (keys / "server.key_secret").exists():
        write_keys(keys)
    plain = run_scenario(sc, duration, workdir, robot, progress, wake_min_spacing,
                         rt_priority, "tcp", object_path, wake_guard, algorithm)
    plain["name"] = f"{sc.name}-tcp"
    secure = run_scenario(sc, duration, workdir, robot, progress, wake_min_spacing,
                          rt_priority, "tcp", object_path, wake_guard, algorithm, curve=keys)
    return [plain, secure]


def curve_vs_plain(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per scenario: the p50 / p99 of the CURVE link minus the plain TCP one, us (the
    bridge -> rig hop and end to end)."""
    out = []
    by_name = {r["name"]: r for r in rows}
    for r in rows:
        if not r["name"].endswith("-curve"):
            continue
        base = by_name.get(r["name"].removesuffix("-curve") + "-tcp")
        if base is None:
            continue

        def diff(a: dict[str, Any], b: dict[str, Any], key: str) -> float | None:
            return None if a.get(key) is None or b.get(key) is None else a[key] - b[key]

        hop_c, hop_p = r["detail"]["bridge_to_rig_us"], base["detail"]["bridge_to_rig_us"]
        out.append({"scenario": r["name"].removesuffix("-curve"),
                    "p50_us": diff(r["latency_us"], base["latency_us"], "p50"),
                    "p99_us": diff(r["latency_us"], base["latency_us"], "p99"),
                    "rig_hop_p50_us": diff(hop_c, hop_p, "p50"),
                    "curve_p50_us": r["latency_us"]["p50"],
                    "plain_p50_us": base["latency_us"]["p50"],
                    "curve_setpoints": r["detail"]["setpoints_received"],
                    "plain_setpoints": base["detail"]["setpoints_received"]})
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cablesim bench", description=__doc__.split("\n")[0])
    add_arguments(parser)
    parser.add_argument("--robot", default="vrms8", help="robot name or .toml")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The benchmark's options (shared with the ``cablesim bench`` subcommand)."""
    parser.add_argument("--duration", type=float, default=10.0,
                        help="seconds of input per scenario (default 10: the default run "
                        "takes under 3 minutes)")
    parser.add_argument("--scenarios", default=",".join(BASES),
                        help=f"comma-separated, of {', '.join(BASES)}")
    parser.add_argument("--modes", default=",".join(MODES),
                        help="fixed (1 kHz tick), wake (--wake-on-input), or both")
    parser.add_argument("--out", default="out/bench", help="folder for the JSON and the PNG")
    parser.add_argument("--plot", help="histogram PNG (default OUT/latency_hist.png)")
    parser.add_argument("--no-floor", action="store_true", help="skip the UDP echo floor")
    parser.add_argument("--no-baseline", action="store_true", help="skip the SLSQP baseline")
    parser.add_argument("--wake-min-spacing", type=float, default=0.25, metavar="PERIODS",
                        help="the wake mode's least tick spacing (live --wake-min-spacing)")
    parser.add_argument("--wake-guard", type=float, metavar="PERIODS",
                        help="the wake mode's timer-tick guard (live --wake-guard; default: "
                        "live's)")
    parser.add_argument("--rt-priority", type=int, metavar="1-99",
                        help="run the bridge and the rig probe under chrt -f (SCHED_FIFO), as "
                        "on a rig PC; "
                        "default: normal scheduling")
    parser.add_argument("--rig-transport", choices=RIG_TRANSPORTS, default=DEFAULT_RIG_TRANSPORT,
                        help="the rig hop's ZeroMQ endpoint: ipc (a Unix-domain socket, the "
                        "faster on one machine; default) or tcp (loopback TCP)")
    parser.add_argument("--object-path", action="store_true",
                        help="run the bridge without its compiled tick (live --object-path), "
                        "to compare")
    parser.add_argument("--algorithm", choices=("classical", "pose", "mpc"), default="classical",
                        help="the bridge's cueing (live --algorithm); mpc also reports its "
                        "solve times against half its period")
    parser.add_argument("--rig-curve", action="store_true",
                        help="run each scenario twice over TCP, plain and with CURVE "
                        "(live --curve), interleaved, and report the difference")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def progress_line(text: str) -> None:
    """The one-line progress indicator on stderr."""
    sys.stderr.write(f"\r\033[K{text}")
    sys.stderr.flush()


def run_from_args(args: argparse.Namespace) -> int:
    """``cablesim bench`` / ``python -m tools.latency_bench``."""
    bases = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    modes = [s.strip() for s in args.modes.split(",") if s.strip()]
    progress = None if args.quiet else progress_line
    try:
        result = run_bench(args.duration, bases, modes, args.robot, Path(args.out),
                           Path(args.plot) if args.plot else None, not args.no_floor,
                           not args.no_baseline, progress, args.wake_min_spacing,
                           args.rt_priority, getattr(args, "rig_transport",
                                                     DEFAULT_RIG_TRANSPORT),
                           getattr(args, "object_path", False),
                           getattr(args, "wake_guard", None),
                           getattr(args, "algorithm", "classical"),
                           getattr(args, "rig_curve", False))
    except (BenchError, subprocess.TimeoutExpired) as exc:
        if progress is not None:
            sys.stderr.write("\n")
        print(f"cablesim bench: {exc}", file=sys.stderr)
        return 2
    if progress is not None:
        sys.stderr.write("\r\033[K")
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
    else:
        print(format_table(result))
        if "plot" in result:
            print(f"histogram: {result['plot']}; JSON: {Path(args.out) / 'latency_bench.json'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run_from_args(args)
    except ValueError as exc:
        print(f"cablesim bench: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
