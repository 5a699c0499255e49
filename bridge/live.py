"""``cablesim live``: the live game session. Listen, decode, wash out, drive the rig.

Prints a one-line status once a second on stderr (rate, input age, supervisor state,
limits acting, tension range, deadline misses) and a summary at the end (``--json``:
JSON only on stdout). SIGINT (Ctrl-C) is an e-stop: the rig parks smoothly, then the
command exits; a second SIGINT exits at once. So is the message ``estop`` (or
``{"command": "estop"}``) on the ``--control`` ZeroMQ channel. ``--duration`` parks and
stops cleanly.
"""

from __future__ import annotations

import json
import signal
import sys
from typing import Any

from bridge.decoders import make_decoder
from bridge.loop import LoopStatus, RealTimeLoop
from bridge.rigs import open_rig
from bridge.supervisor import Supervisor
from cdpr.robot import Robot
from cdpr.setpoint import SetpointGenerator
from washout.pipeline import Washout


def build_loop(robot: Robot, listen: str, fmt: str = "auto", rig: str = "none",
               profile: str = "default", algorithm: str = "classical",
               rate_hz: float = 1000.0, method: str = "qp", feedback: str | None = None,
               allow_remote: bool = False, allow_sources: list[str] | None = None,
               ) -> RealTimeLoop:
    """Everything a live session needs, wired (raises ValueError / OSError on bad input)."""
    from bridge.listeners import open_listener

    options: dict[str, Any] = {"latest_only": True}
    if allow_remote:
        options["allow_remote"] = True
    if allow_sources:
        options["allowed_sources"] = set(allow_sources)
    listener = open_listener(listen, **options)
    try:
        return RealTimeLoop(listener, make_decoder(fmt), Washout(robot, profile, algorithm),
                            SetpointGenerator(robot, method), open_rig(rig, feedback),
                            Supervisor(), rate_hz=rate_hz)
    except Exception:
        listener.close()
        raise


def open_control(url: str) -> Any:
    """The e-stop control channel: a ZeroMQ SUB (or PULL) listener, e.g.
    ``zmq+sub://127.0.0.1:5570`` where an operator console publishes ``estop``."""
    from bridge.listeners import open_listener

    if not url.startswith(("zmq+sub://", "zmq+pull://")):
        raise ValueError(f"--control must be zmq+sub://HOST:PORT or zmq+pull://HOST:PORT, "
                         f"got {url!r}")
    return open_listener(url)


def control_command(packets: list[Any]) -> str | None:
    """An e-stop reason if any control message asks for one: the bytes ``estop`` or the
    JSON ``{"command": "estop"}`` (anything else is ignored)."""
    for packet in packets:
        data = bytes(packet.data).strip()
        if data == b"estop":
            return "zmq e-stop"
        if data.startswith(b"{"):
            try:
                message = json.loads(data)
            except ValueError:
                continue
            if isinstance(message, dict) and message.get("command") == "estop":
                return "zmq e-stop"
    return None


def run_live(robot: Robot, args: Any) -> int:
    """The ``live`` subcommand (``args`` from :func:`bridge.cli.build_parser`)."""
    loop = build_loop(robot, args.listen, args.format, args.rig, args.profile, args.algorithm,
                      args.rate, args.method, args.feedback, args.allow_remote,
                      args.allow_source)
    if getattr(args, "wake_on_input", False):  # H4: tick as soon as a packet arrives
        loop.enable_wake_on_input()
    requests: list[str] = []
    previous = signal.getsignal(signal.SIGINT)
    control = open_control(args.control) if args.control else None

    def on_sigint(signum: int, frame: Any) -> None:
        if requests:
            raise KeyboardInterrupt
        requests.append("SIGINT")

    def estop() -> str | None:  # Supervisor.estop is idempotent once parking
        if control is not None and not requests:
            reason = control_command(control.poll())
            if reason:
                requests.append(reason)
        return requests[0] if requests else None

    def status(s: LoopStatus) -> None:
        if not args.quiet:
            sys.stderr.write(s.line() + "\n")
            sys.stderr.flush()

    signal.signal(signal.SIGINT, on_sigint)
    sys.stderr.write(f"cablesim live: listening on {args.listen}, rig {args.rig}, robot "
                     f"{robot.name}, loop at {args.rate:g} Hz (Ctrl-C parks and stops)\n")
    sys.stderr.flush()
    try:
        stats = loop.run(duration=args.duration, on_status=status, estop_requested=estop)
    finally:
        signal.signal(signal.SIGINT, previous)
        loop.listener.close()
        loop.rig.close()
        if control is not None:
            control.close()
    summary = stats.summary(loop.supervisor.events)
    summary["robot"] = robot.name
    summary["listen"] = args.listen
    summary["rig"] = args.rig
    summary["final_mode"] = loop.supervisor.mode.value
    if hasattr(loop.listener, "stats"):
        summary["listener"] = loop.listener.stats.as_dict()
        summary["superseded"] += summary["listener"]["superseded"]
    counts = getattr(loop.decoder, "counts", None)
    summary["protocols"] = dict(counts) if counts else {loop.decoder.name: stats.decoded}
    summary["last_decode_error"] = stats.last_error
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        print_summary(summary)
    return 0


def print_summary(s: dict[str, Any]) -> None:
    """The end-of-session summary for people."""
    c = s["compute_us"]
    print(f"cablesim live on {s['robot']}: {s['ticks']} ticks, {s['deadline_misses']} "
          f"deadline misses, compute p50 {c['p50']:.0f} us, p99 {c['p99']:.0f} us")
    print(f"  input     {s['packets']} packets, {s['decoded']} decoded, {s['ignored']} "
          f"ignored, {s['decode_errors']} malformed (dropped), {s['superseded']} superseded")
    if s["tension_min_n"] is not None:
        print(f"  rig       tensions {s['tension_min_n']:.0f}-{s['tension_max_n']:.0f} N, "
              f"{s['infeasible_setpoints']} infeasible setpoints, {s['outside_box']} targets "
              f"outside the box, final state {s['final_mode']}")
    limits = ", ".join(f"{k} {v}" for k, v in sorted(s["limits"].items(), key=lambda kv: -kv[1]))
    print(f"  limits    {limits or 'none'} (ticks)")
    for e in s["events"]:
        print(f"  event     t={e['t']:.3f} s  {e['from']} -> {e['to']}: {e['reason']}")
