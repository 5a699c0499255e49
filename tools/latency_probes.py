"""The processes around ``cablesim live`` in the latency benchmark (``tools/latency_bench.py``).

Run as ``python -m tools.latency_probes ROLE ...``, each in its own process:

``sender``
    The stand-in game: the synthetic drive (``bridge.synthetic``) in the native format
    (``docs/native_protocol.md``), one continuous drive for the whole run (a cycled one
    would jump back to its start: a teleport to the safety supervisor, which then fades
    the cue out), one datagram every 1 / rate s over UDP (``udp://``) or
    a ZeroMQ PUSH socket (``zmq+push://``); above :data:`SPIN_MAX_HZ` the packets due
    since the last wake-up go out together. Packet k carries sequence number k (1, 2, ...)
    and, as its timestamp field, the send time ``t_send = time.monotonic()`` taken just
    before the send call; the log (``seq``, ``t_send``, send errors) is an ``.npz``.
``rig``
    The rig-side subscriber: a ZeroMQ SUB connected to the bridge's ``zmq+pub://`` rig.
    Every setpoint message is stamped ``time.monotonic()`` as soon as it is read; the
    log keeps (setpoint sequence, input_valid, input_seq, input_t_recv, arrival) per
    message (``docs/rig_protocol.md`` version 2). It prints ``first`` on stdout when the
    first setpoint arrived and stops on SIGTERM/SIGINT, then writes its ``.npz``.
``echo``
    The floor: a UDP echo server that sends every datagram straight back.

All three use ``time.monotonic()``, i.e. CLOCK_MONOTONIC, which on Linux is one clock
shared by every process of the machine, so times taken in different processes on the
same host can be subtracted directly (not across machines).
"""

from __future__ import annotations

import argparse
import gc
import math
import signal
import socket
import struct
import sys
import time
from collections.abc import Sequence
from typing import Any
from urllib.parse import urlparse

import numpy as np

SEQ_OFFSET = 8
"""Byte offset of the native packet's u32 sequence number."""
STAMP_OFFSET = 12
"""Byte offset of the native packet's f64 timestamp (here: the send time, s)."""
SPIN_S = 2e-4
"""The sender sleeps until this long before a packet is due, then spins."""
SPIN_MAX_HZ = 2000.0
"""Above this rate the sender only sleeps and then sends all packets due (a 10 kHz flood
arrives in bursts of one to a few packets, without the sender spinning a whole core)."""


def _host_port(url: str, schemes: tuple[str, ...]) -> tuple[str, str, int]:
    parsed = urlparse(url)
    if parsed.scheme not in schemes or not parsed.hostname or parsed.port is None:
        raise ValueError(f"URL must look like {'|'.join(schemes)}://HOST:PORT, got {url!r}")
    return parsed.scheme, parsed.hostname, parsed.port


def native_packets(rate_hz: float, duration: float) -> tuple[list[bytearray], float]:
    """Native datagrams of the synthetic drive for the whole ``duration`` (s), sampled at
    min(rate, 1 kHz) (their sequence and timestamp are overwritten when sent), and that
    sample rate. Packet k sends sample ``k sample_rate / rate`` (a 10 kHz flood sends each
    sample 10 times): one continuous drive, never cycled, since a drive that starts over
    jumps back to its start position, which the safety supervisor takes for a teleport
    (it fades the cue out and soft-starts again: a bench of that measures the blended
    fade path, never the running one)."""
    from bridge.decoders.native import encode_native
    from bridge.synthetic import synthetic_drive

    sample_hz = min(rate_hz, 1000.0)
    count = max(1, math.ceil(duration * sample_hz) + 2)
    states = synthetic_drive(count / sample_hz, sample_hz)
    return [bytearray(encode_native(s, seq=0, timestamp=0.0)) for s in states[:count]], \
        sample_hz


def run_sender(url: str, rate_hz: float, duration: float, log: str) -> int:
    """Send for ``duration`` s at ``rate_hz``; write the log (see the module docstring)."""
    scheme, host, port = _host_port(url, ("udp", "zmq+push"))
    packets, sample_hz = native_packets(rate_hz, duration)
    last = len(packets) - 1
    per_packet = sample_hz / rate_hz
    n_max = int(duration * rate_hz) + 1
    seqs = np.zeros(n_max, dtype=np.int64)
    sends = np.zeros(n_max, dtype=np.float64)
    errors = 0
    pack_into = struct.pack_into
    clock = time.monotonic
    send_errors: tuple[type[BaseException], ...] = (OSError,)
    if scheme == "udp":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.connect((host, port))

        def send(data: bytearray) -> None:
            sock.send(data)
    else:
        import zmq

        ctx = zmq.Context.instance()
        push = ctx.socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 0)
        push.setsockopt(zmq.SNDHWM, 1000)
        push.connect(f"tcp://{host}:{port}")
        send_errors = (OSError, zmq.ZMQError)
        time.sleep(0.2)  # let the TCP connection come up before the clock starts

        def send(data: bytearray) -> None:
            push.send(data, zmq.NOBLOCK)

    period = 1.0 / rate_hz
    spin = rate_hz <= SPIN_MAX_HZ
    start = clock() + 0.01
    k = 0
    while k < n_max:
        due = start + k * period
        now = clock()
        if now - start >= duration:
            break
        if spin:
            if due - now > SPIN_S:
                time.sleep(due - now - SPIN_S)
            while clock() < due:
                pass
        elif due > now:  # a flood: sleep, then send every packet due (no core spinning)
            time.sleep(due - now)
        data = packets[min(int(k * per_packet), last)]
        seq = k + 1
        pack_into("<I", data, SEQ_OFFSET, seq)
        t_send = clock()
        pack_into("<d", data, STAMP_OFFSET, t_send)
        try:
            send(data)
        except send_errors:  # a full queue or a refused port: counted
            errors += 1
            k += 1
            continue
        seqs[k], sends[k] = seq, t_send
        k += 1
    ok = sends[:k] > 0
    np.savez(log, seq=seqs[:k][ok], t_send=sends[:k][ok], attempted=k, errors=errors,
             rate_hz=rate_hz)
    return 0


def run_rig(url: str, log: str, max_seconds: float = 600.0, curve: str | None = None) -> int:
    """Subscribe to ``zmq+pub://`` setpoints and stamp each on arrival (module docstring);
    ``curve``: a ``cablesim keys`` folder, connect as its CURVE client."""
    import zmq

    from bridge.rigs.zmq_pub import RigProtocolError, peek_input, unpack_setpoint

    if url.startswith("zmq+pub://ipc://"):  # a Unix-domain socket (docs/rig_protocol.md)
        endpoint = url.removeprefix("zmq+pub://")
    else:
        _, host, port = _host_port(url, ("zmq+pub", "tcp"))
        endpoint = f"tcp://{host}:{port}"
    ctx = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.RCVHWM, 100_000)
    if curve:
        from bridge.rigs.curve import secure_client

        secure_client(sub, curve)
    sub.connect(endpoint)
    stop: list[int] = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    rows: list[tuple[int, int, int, float, float]] = []
    bad = 0
    clock = time.monotonic
    end = clock() + max_seconds
    first = True
    # a blocking recv (50 ms timeout, to see the stop signal): the message is stamped as
    # soon as ZeroMQ hands it over; a poll() before a non-blocking recv measured 10-20 us
    # more per message on this box, the probe's own cost, not the bridge's
    sub.setsockopt(zmq.RCVTIMEO, 50)
    # no cyclic GC while stamping (the rows are acyclic tuples): a full collection of
    # this process takes ~25 ms, and one at ~26k rows showed in a 5-minute soak as 25
    # packets 2-25 ms late at the rig side, with the bridge on time
    gc.disable()
    while not stop and clock() < end:
        try:
            data = sub.recv()
        except zmq.ZMQError:  # the timeout (zmq.Again) or interrupted by the stop signal
            continue
        t_arrival = clock()
        try:
            stamp = peek_input(data)
            if first:  # check the whole message once
                unpack_setpoint(data)
        except RigProtocolError:
            bad += 1
            continue
        seq = int.from_bytes(data[8:12], "little")
        rows.append((seq, int(stamp.valid), stamp.seq, stamp.t_recv, t_arrival))
        if first:
            sys.stdout.write("first\n")
            sys.stdout.flush()
            first = False
    gc.enable()
    table = np.array(rows, dtype=np.float64).reshape(-1, 5)
    np.savez(log, setpoint_seq=table[:, 0].astype(np.int64), valid=table[:, 1] > 0,
             input_seq=table[:, 2].astype(np.int64), input_t_recv=table[:, 3],
             t_arrival=table[:, 4], bad=bad)
    sub.close()
    return 0


def run_echo(port: int) -> int:
    """A UDP echo server on 127.0.0.1:port (0: any free port, printed on stdout)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sys.stdout.write(f"{sock.getsockname()[1]}\n")
    sys.stdout.flush()
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))
    while True:
        data, addr = sock.recvfrom(2048)
        if data == b"quit":
            return 0
        sock.sendto(data, addr)


def udp_echo_floor(port: int, count: int, rate_hz: float = 1000.0,
                   size: int = 84) -> np.ndarray:
    """Round-trip times (s) of ``count`` datagrams of ``size`` bytes to an echo server on
    127.0.0.1:port, one every 1 / rate s: the bare two-hop cost (two processes waking on
    a packet) that our two hops (game -> bridge -> rig) are compared with."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", port))
    sock.settimeout(0.5)
    payload = bytes(size)
    clock = time.monotonic
    rtts = []
    next_t = clock()
    for _ in range(count):
        next_t += 1.0 / rate_hz
        left = next_t - clock()
        if left > SPIN_S:
            time.sleep(left - SPIN_S)
        while clock() < next_t:
            pass
        t0 = clock()
        sock.send(payload)
        try:
            sock.recv(2048)
        except TimeoutError:
            continue
        rtts.append(clock() - t0)
    sock.send(b"quit")
    sock.close()
    return np.array(rtts)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tools.latency_probes")
    sub = parser.add_subparsers(dest="role", required=True)
    p = sub.add_parser("sender")
    p.add_argument("--to", required=True, help="udp://HOST:PORT or zmq+push://HOST:PORT")
    p.add_argument("--rate", type=float, required=True, help="packets per second")
    p.add_argument("--duration", type=float, required=True, help="s")
    p.add_argument("--log", required=True, help=".npz file")
    p = sub.add_parser("rig")
    p.add_argument("--connect", required=True,
                   help="zmq+pub://HOST:PORT or zmq+pub://ipc:///PATH of the bridge")
    p.add_argument("--log", required=True, help=".npz file")
    p.add_argument("--curve", metavar="DIR", help="connect as the CURVE client of DIR's keys")
    p = sub.add_parser("echo")
    p.add_argument("--port", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args: Any = build_parser().parse_args(argv)
    if args.role == "sender":
        return run_sender(args.to, args.rate, args.duration, args.log)
    if args.role == "rig":
        return run_rig(args.connect, args.log, curve=args.curve)
    return run_echo(args.port)


if __name__ == "__main__":
    sys.exit(main())
