"""No compilation inside the loop (issue 14): from an EMPTY kernel cache, what ``live`` does
before it prints ``listening on`` (:func:`bridge.live.start_session`, which warms every
loop part, :mod:`bridge.warmup`), then a real-time session through every path a tick can
take makes zero numba compile events (and imports no module).

The session runs in a subprocess whose numba cache is a new empty folder (the suite's own
conftest has compiled everything into the usual cache; that must not hide anything here).
It is the real loop (``RealTimeLoop.run``, real UDP on loopback, the pybullet plant, the
MCAP recorder) on vrms8 with its tension limit cut to 450 N (``weak_robot`` of
test_fastpath: hard cueing is infeasible there, so the limiter brakes and backs off), fed
by a sender thread with the scripted drive of test_supervisor (``script_ticks``): every
wire format in turn, a pause, a signal loss, a teleport, a heading spin, violent input
(sanitizer spikes and clamps, the limiter's feasibility paths), malformed datagrams, then
an e-stop: park and stop. The plant's other drives each get a short session of their own,
and so does planar4 (3 DOF: no compiled gate, the limiter's and gate's Python paths).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = [("live", 1.0), ("pause", 0.7), ("live", 1.5), ("gap", 0.8), ("live", 1.5),
          ("jump", 0.05), ("live", 1.6), ("spin", 0.05), ("live", 1.0), ("violent", 1.2),
          ("live", 0.6), ("estop", 0.0)]
"""(action, seconds) of the servo session (test_supervisor's script_ticks actions, and
"violent": hard, alternating specific force and rotation with spikes and clamps)."""
SHORT = [("live", 1.2), ("estop", 0.0)]
"""The session of the other drives."""
PLANAR = [("live", 1.0), ("violent", 0.6), ("live", 0.4), ("estop", 0.0)]
"""The session of planar4 (no compiled gate, no plant)."""


def _violent(state: Any, k: int) -> Any:
    """``state`` with hard alternating specific force and rotation (test_fastpath's
    violent input), a single-sample 200 m/s^2 spike every 13th packet (spike gate, clamp)."""
    from washout.messages import VehicleState

    sign = 1.0 if (k // 9) % 2 == 0 else -1.0
    force = np.array([30.0 * sign, -25.0 * sign, 9.81 + (200.0 if k % 13 == 0 else 0.0)])
    return VehicleState(t_recv=state.t_recv, seq=state.seq, specific_force=force,
                        angular_velocity=np.array([2.0 * sign, -1.5 * sign, 1.0]),
                        position=state.position, velocity=state.velocity, rpy=state.rpy,
                        extra=state.extra)


def _send(script: list[tuple[str, float]], address: Any, start: float,
          estop: threading.Event, formats: tuple[str, ...]) -> None:
    """Stream ``script`` (script_ticks) to ``address`` in real time from ``start``: each
    "live" segment in the next of ``formats``, the others native; a malformed datagram
    (garbage, a NaN block) at the start of every segment; ``estop`` set at "estop"."""
    from bridge.encoders import encode_state
    from tests.test_supervisor import script_ticks

    ends = np.cumsum([s for _, s in script])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    last, segment, packets = None, -1, 0
    try:
        for kind, t, state in script_ticks(script):
            if kind == "estop":
                estop.set()
                return
            i = int(np.searchsorted(ends, t - 1e-9))
            action = script[min(i, len(script) - 1)][0]
            if i != segment:
                segment = i
                sock.sendto(b"\x00garbage" * 9, address)
                sock.sendto(b"CSIM\x01\x00\xff\x00" + b"\xff" * 76, address)  # NaN blocks
            if state is None or state is last:
                continue
            last = state
            fmt = formats[(i // 2) % len(formats)] if action == "live" else "native"
            if action == "violent":
                state = _violent(state, packets)
            packets += 1
            delay = start + t - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
            data = encode_state(fmt, state, seq=state.seq)
            for datagram in data if isinstance(data, list) else [data]:
                sock.sendto(datagram, address)
    finally:
        sock.close()


def session_main() -> None:
    """The subprocess: warm up as ``live`` does, then the sessions; prints one JSON line."""
    from bridge.cli import build_parser
    from bridge.encoders import FORMATS
    from bridge.live import start_session
    from bridge.warmup import compile_events
    from cdpr.robot import load
    from replays.winch import DRIVES
    from tests.test_fastpath import weak_robot

    out = Path(sys.argv[1])
    record = out / "session.mcap"
    # name: robot, live's options, script, wire formats, recorded
    plans: dict[str, tuple[Any, list[str], list[tuple[str, float]], tuple[str, ...], bool]] = {
        drive: (load("hir8") if drive == "double-loop" else weak_robot(),
                ["--rig", "pybullet", "--drive", drive], SHORT, ("native",), False)
        for drive in DRIVES}  # double-loop cannot carry vrms8 (refused): seed 000's hir8
    plans[DRIVES[0]] = (weak_robot(), ["--rig", "pybullet", "--drive", DRIVES[0], "--record",
                                       str(record)], SCRIPT, FORMATS, True)
    # a robot without the compiled gate (3 DOF): the limiter's Python path and its gate
    plans["planar4"] = (load("planar4"), ["--rig", "none"], PLANAR, ("native",), False)
    # model-predictive cueing: its plan sampler and solver set-up (the object path)
    plans["mpc"] = (load("vrms8"), ["--algorithm", "mpc", "--rig", "none"], SHORT, ("native",),
                    False)
    loops = {}
    with compile_events() as startup:
        for name, (robot, options, *_rest, recorded) in plans.items():
            args = build_parser().parse_args(["live", "--listen", "udp://127.0.0.1:0",
                                              "--quiet", *options])
            loops[name] = start_session(robot, args, record if recorded else None)
    result: dict[str, Any] = {"startup_kernels": len(startup.kernels), "sessions": {}}
    import bridge.encoders  # noqa: F401 - the sender's, imported before the count
    import tests.test_supervisor  # noqa: F401

    modules = set(sys.modules)
    with compile_events() as during:
        for name, (loop, recorder, *_) in loops.items():
            script, formats = plans[name][2], plans[name][3]
            estop = threading.Event()
            start = time.monotonic() + 0.05
            sender = threading.Thread(target=_send, args=(
                script, loop.listener.address, start, estop, formats), daemon=True)
            sender.start()
            stats = loop.run(duration=sum(s for _, s in script) + 10.0,
                             estop_requested=lambda e=estop: "scripted e-stop"
                             if e.is_set() else None)
            sender.join(timeout=10.0)
            loop.listener.close()
            loop.rig.close()
            if recorder is not None:
                recorder.close(timeout=60.0)
            result["sessions"][name] = {
                "modes": [e.mode for e in loop.supervisor.events],
                "limits": dict(stats.limits), "decode_errors": stats.decode_errors,
                "protocols": dict(getattr(loop.decoder, "counts", {})),
                "compiled_ticks": stats.compiled_ticks, "ticks": stats.ticks,
                "recorded": None if recorder is None else recorder.as_dict()["written"]}
    result["session_imports"] = sorted(set(sys.modules) - modules)
    result["session_kernels"] = during.kernels
    result["session_events"] = during.events
    print(json.dumps(result))


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="nothing compiles")
def test_no_kernel_compiles_after_the_warm_up_of_live() -> None:
    with tempfile.TemporaryDirectory() as folder:
        cache = Path(folder) / "numba"
        cache.mkdir()
        env = {**os.environ, "CABLESIM_NUMBA_BASE": str(cache), "NUMBA_CACHE_DIR": str(cache)}
        proc = subprocess.run(
            [sys.executable, "-c", "from tests.test_warmup import session_main; "
             "session_main()", folder], cwd=ROOT, env=env, capture_output=True, text=True,
            timeout=1200)
        assert proc.returncode == 0, proc.stderr[-3000:]
        result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["startup_kernels"] >= 20  # the cache was empty: the warm-up compiled
    servo = result["sessions"]["servo"]
    modes = set(servo["modes"])
    assert {"paused", "signal-lost", "teleport", "parking", "stopped"} <= modes, servo
    assert {"feasibility", "spike"} <= set(servo["limits"]), servo["limits"]
    assert set(servo["protocols"]) == {"native", "forza", "f1", "dirt", "beamng", "outsim"}
    assert servo["decode_errors"] > 0 and servo["compiled_ticks"] > 0
    assert servo["recorded"] > 1000
    for name, session in result["sessions"].items():
        assert session["modes"][-2:] == ["parking", "stopped"], (name, session["modes"])
    assert result["sessions"]["planar4"]["compiled_ticks"] == 0  # the object path
    assert result["session_kernels"] == [] and result["session_events"] == 0, \
        result["session_kernels"]
    assert result["session_imports"] == []  # nor a lazy import (the recorder's scene was)


def test_warmup_command_finds_the_suites_cache_warm() -> None:
    """``cablesim warmup`` (what ``make install`` runs) uses the cache the suite's conftest
    filled (``bridge.warmup.build_cache``): nothing left to compile; a robot that does not
    exist is one clear line."""
    run = [sys.executable, "-m", "bridge", "warmup"]
    proc = subprocess.run([*run, "--robot", "planar4", "--json"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["compiled"] == 0 and report["kernels"] == [], report
    assert report["cache"] and Path(report["cache"]).is_dir()
    assert any(Path(report["cache"]).rglob("*.nbi"))  # numba's index files
    bad = subprocess.run([*run, "--robot", "no-such-robot"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    lines = bad.stderr.strip().splitlines()
    assert bad.returncode == 2 and len(lines) == 1 and "no-such-robot" in lines[0], bad.stderr
