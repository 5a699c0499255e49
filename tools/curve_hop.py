"""What CURVE costs on the rig hop: ZeroMQ PUB -> SUB over loopback TCP, plain vs CURVE.

``python -m tools.curve_hop`` (also part of ``cablesim bench --rig-curve``, as
``curve_hop``): a PUB in this process (a CURVE server with ``cablesim keys`` certificates,
the rig driver's own :class:`bridge.rigs.zmq_pub.ZmqPubRig`) sends setpoint-sized
messages (48 + 32 * 8 bytes, version 2) at 1 kHz to a SUB in another process (``python -m
tools.curve_hop sub``, a CURVE client or plain) that stamps each on arrival. The message
carries its send time (``time.monotonic()``, shared by the processes of one Linux host):
latency = arrival - send. Rounds alternate plain / CURVE (``rounds`` each), so that a
loaded machine's drift hits both alike; the result gives the p50 / p99 of each link over
all its rounds and the p50 difference; and, per link, the CPU time per message of a
burst through a PUB -> SUB pair in one process (:func:`cpu_per_message`: what the
encryption costs, nearly independent of the load). Measured, never asserted.
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

_STAMP = struct.Struct("<Id")  # index, send time (s)
SIZE = 48 + 32 * 8
"""Bytes per message: a version-2 setpoint for 8 cables."""


def run_sub(endpoint: str, count: int, curve: str | None, timeout_s: float = 30.0) -> int:
    """The SUB side: print ``ready`` when the first message came, then the latencies
    (s, JSON list) of the ``count`` messages after it."""
    import zmq

    from bridge.rigs.curve import secure_client

    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
    if curve:
        secure_client(sub, curve)
    sub.connect(endpoint)
    clock = time.monotonic
    lat: list[float] = []
    ready = False
    try:
        while len(lat) < count:
            data = sub.recv()
            t = clock()
            index, t_sent = _STAMP.unpack_from(data)
            if index == 0xFFFFFFFF:  # the warm-up messages
                if not ready:
                    print("ready", flush=True)
                    ready = True
                continue
            lat.append(t - t_sent)
    except zmq.Again:
        pass
    print(json.dumps(lat), flush=True)
    sub.close()
    ctx.term()
    return 0


def _round(curve: Path | None, count: int, rate_hz: float) -> np.ndarray:
    from bridge.rigs.zmq_pub import ZmqPubRig
    from tools.ports import free_tcp_port

    port = free_tcp_port()
    rig = ZmqPubRig(f"zmq+pub://127.0.0.1:{port}", curve=None if curve is None else str(curve))
    cmd = [sys.executable, "-m", "tools.curve_hop", "sub", "--endpoint",
           f"tcp://127.0.0.1:{port}", "--count", str(count)]
    if curve is not None:
        cmd += ["--curve", str(curve)]
    sub = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True,
                           cwd=Path(__file__).resolve().parents[1])
    buf = bytearray(SIZE)
    try:
        assert sub.stdout is not None
        import select

        deadline = time.monotonic() + 60.0
        while True:  # warm-up until the SUB is connected (and authenticated)
            _STAMP.pack_into(buf, 0, 0xFFFFFFFF, time.monotonic())
            rig._pub.send(buf)
            if select.select([sub.stdout], [], [], 0.01)[0]:
                assert sub.stdout.readline().strip() == "ready"
                break
            if time.monotonic() > deadline:
                raise RuntimeError("the SUB never connected")
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for i in range(count):
            t_next += period
            while time.monotonic() < t_next:
                pass
            _STAMP.pack_into(buf, 0, i, time.monotonic())
            rig._pub.send(buf)
        out, _ = sub.communicate(timeout=60.0)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
        rig.close()
    return np.array(json.loads(out.strip().splitlines()[-1]))


def cpu_per_message(keys: Path | None, count: int = 20000) -> float:
    """CPU time of this process (the caller's thread and ZeroMQ's I/O threads: encrypt,
    send, receive, decrypt) per message through a loopback PUB -> SUB pair, us. CPU time,
    unlike a latency, hardly moves with the machine's load: the crypto's own cost."""
    import zmq

    from bridge.rigs.curve import CurveServer, secure_client
    from tools.ports import free_tcp_port

    ctx = zmq.Context()
    port = free_tcp_port()
    pub, sub = ctx.socket(zmq.PUB), ctx.socket(zmq.SUB)
    server = CurveServer(keys, ctx) if keys is not None else None
    try:
        for sock in (pub, sub):
            sock.setsockopt(zmq.LINGER, 0)
        pub.setsockopt(zmq.SNDHWM, count + 10)
        sub.setsockopt(zmq.RCVHWM, count + 10)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        if server is not None and keys is not None:
            server.secure(pub)
            secure_client(sub, keys)
        pub.bind(f"tcp://127.0.0.1:{port}")
        sub.connect(f"tcp://127.0.0.1:{port}")
        buf = bytes(SIZE)
        while not sub.poll(10):  # connected (and authenticated)
            pub.send(buf)
        while sub.poll(50):
            sub.recv()
        start = time.process_time()
        for _ in range(count):
            pub.send(buf)
        for _ in range(count):
            sub.recv()
        return (time.process_time() - start) / count * 1e6
    finally:
        pub.close()
        sub.close()
        if server is not None:
            server.close()
        ctx.term()


def measure(count: int = 2000, rounds: int = 3, rate_hz: float = 1000.0) -> dict[str, Any]:
    """Alternating plain / CURVE rounds of ``count`` messages; JSON-ready result (us)."""
    from bridge.rigs.curve import write_keys

    with tempfile.TemporaryDirectory(prefix="cablesim-curve-") as tmp:
        keys = Path(tmp) / "keys"
        write_keys(keys)
        got: dict[str, list[np.ndarray]] = {"plain": [], "curve": []}
        cpu: dict[str, list[float]] = {"plain": [], "curve": []}
        for _ in range(rounds):
            got["plain"].append(_round(None, count, rate_hz))
            got["curve"].append(_round(keys, count, rate_hz))
            cpu["plain"].append(cpu_per_message(None))
            cpu["curve"].append(cpu_per_message(keys))
    out: dict[str, Any] = {"messages_per_round": count, "rounds": rounds, "rate_hz": rate_hz,
                           "bytes": SIZE}
    for link, parts in got.items():
        lat = np.concatenate(parts) * 1e6
        out[link] = {"received": int(lat.size), "expected": count * rounds,
                     "p50_us": float(np.percentile(lat, 50)),
                     "p99_us": float(np.percentile(lat, 99)),
                     "round_p50_us": [float(np.percentile(p * 1e6, 50)) for p in parts],
                     "cpu_us_per_message": float(np.median(cpu[link]))}
    out["p50_diff_us"] = out["curve"]["p50_us"] - out["plain"]["p50_us"]
    out["cpu_diff_us_per_message"] = (out["curve"]["cpu_us_per_message"]
                                      - out["plain"]["cpu_us_per_message"])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.curve_hop",
                                     description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="role")
    p = sub.add_parser("sub")
    p.add_argument("--endpoint", required=True)
    p.add_argument("--count", type=int, required=True)
    p.add_argument("--curve")
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    if args.role == "sub":
        return run_sub(args.endpoint, args.count, args.curve)
    result = measure(args.count, args.rounds)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
