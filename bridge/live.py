"""``cablesim live``: the live game session. Listen, decode, wash out, drive the rig.

Prints a one-line status once a second on stderr (rate, input age, supervisor state,
limits acting, tension range, deadline misses) and a summary at the end (``--json``:
JSON only on stdout). SIGINT (Ctrl-C) is an e-stop: the rig parks smoothly, then the
command exits; a second SIGINT exits at once. SIGTERM does the same (park, then exit),
so a service manager's stop leaves a complete session file. So is the message ``estop``
(or ``{"command": "estop"}``) on the ``--control`` ZeroMQ channel. ``--duration`` parks and
stops cleanly.

``--record FILE.mcap`` records the session (:class:`replays.recorder.McapRecorder`: every
tick's objects, the derived transforms and the 3D scene, written by a thread off the loop)
with the metadata record ``cablesim`` (:func:`session_metadata`). The file is finished
after the rig has parked, also on SIGINT/SIGTERM; the summary gives the recorder's counts
(``recording``: written, dropped, bytes, path). A ``--record`` path that cannot be written
is refused before anything starts.

Before it prints ``listening on``, every kernel a tick can reach is compiled or loaded
from the kernel cache (:mod:`bridge.warmup`): no tick compiles. With a cold cache (the
sources changed since ``make install`` / ``cablesim warmup``) that takes ~40 s here, and
``live`` says so on stderr.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import sys
from pathlib import Path
from typing import Any

from bridge.decoders import make_decoder
from bridge.loop import HOLD_POLICY, WAKE_GUARD, LoopStatus, RealTimeLoop, Recorder
from bridge.realtime import lock_memory, raise_zmq_io_threads, set_fifo_priority
from bridge.rigs import open_rig
from bridge.supervisor import Supervisor
from bridge.warmup import compile_events, warm_up
from cdpr.robot import Robot, resolve_robot_path
from cdpr.setpoint import SetpointGenerator
from washout.pipeline import Washout


def build_loop(robot: Robot, listen: str, fmt: str = "auto", rig: str = "none",
               profile: str = "default", algorithm: str = "classical",
               rate_hz: float = 1000.0, method: str = "qp", feedback: str | None = None,
               allow_remote: bool = False, allow_sources: list[str] | None = None,
               recorder: Recorder | None = None, drive: str | None = None,
               plant: Robot | None = None, payload_kg: float | None = None, *,
               curve: str | None = None, insecure: bool = False) -> RealTimeLoop:
    """Everything a live session needs, wired (raises ValueError / OSError on bad input).

    The rig gets the robot (the ``pybullet`` plant simulates it) and the loop period as
    its time step (and ``drive``, its winch drive model); ``recorder`` takes every
    tick's objects (None: nothing recorded). ``plant``: the plant's true platform
    (``--plant-mass/--plant-com``; the bridge is not told); ``payload_kg``: ``--payload``
    (else the payload is estimated in the soft start, :mod:`bridge.payload`)."""
    from bridge.listeners import open_listener

    options: dict[str, Any] = {"latest_only": True}
    if allow_remote:
        options["allow_remote"] = True
    if allow_sources:
        options["allowed_sources"] = set(allow_sources)
    if not (1.0 <= rate_hz <= 20_000.0):  # before the rig gets 1 / rate_hz as its dt
        raise ValueError(f"--rate must be within 1-20000 Hz, got {rate_hz}")
    listener = open_listener(listen, **options)
    driver = None
    try:
        decoder = make_decoder(fmt)
        washout = Washout(robot, profile, algorithm)
        if hasattr(washout.cueing, "asynchronous"):  # mpc: solve on its worker thread
            washout.cueing.asynchronous = True
        setpoints = SetpointGenerator(robot, method)
        driver = open_rig(rig, feedback, robot=plant or robot, dt=1.0 / rate_hz,
                          drive=drive, curve=curve, insecure=insecure)
        return RealTimeLoop(listener, decoder, washout, setpoints, driver, Supervisor(),
                            recorder=recorder, rate_hz=rate_hz, payload_kg=payload_kg)
    except Exception:
        listener.close()
        if driver is not None:
            driver.close()
        raise


def check_record_path(path: str) -> Path:
    """The ``--record`` file, refused early (ValueError naming it) when it cannot be
    written: its folder missing or not writable, or the path being a folder."""
    out = Path(path)
    folder = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise ValueError(f"--record {path}: is a directory, not a file")
    if not folder.is_dir():
        raise ValueError(f"--record {path}: directory {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK) or (out.exists()
                                                     and not os.access(out, os.W_OK)):
        raise ValueError(f"--record {path}: not writable")
    return out


def software_version() -> str:
    """The installed cablesim version, else the source tree's (pyproject.toml)."""
    from importlib import metadata

    try:
        return metadata.version("cablesim")
    except metadata.PackageNotFoundError:
        import tomllib

        try:
            pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
            version = tomllib.loads(pyproject.read_text())["project"]["version"]
            return f"{version} (source tree)"
        except (OSError, KeyError, ValueError):
            return "unknown"


def session_metadata(args: Any, source: str = "live") -> dict[str, str]:
    """The ``cablesim`` metadata record of a session file (all values strings):
    robot (as given), robot_toml (the robot file's text), profile, algorithm, method,
    rate_hz, format, rig, version, command_line, source, hold_policy, rig_link (and
    rig_server_key with ``--curve``: :func:`rig_link_metadata`)."""
    try:
        robot_toml = resolve_robot_path(args.robot).read_text()
    except (OSError, ValueError) as exc:  # the robot loaded, so this is rare
        robot_toml = f"# unreadable: {exc}"
    return {"robot": str(args.robot), "robot_toml": robot_toml, "profile": str(args.profile),
            "algorithm": str(args.algorithm), "method": str(args.method),
            "rate_hz": f"{args.rate:g}", "format": str(args.format), "rig": str(args.rig),
            "version": software_version(),
            "command_line": shlex.join(["cablesim", *sys.argv[1:]]),
            "source": source, "hold_policy": HOLD_POLICY, **rig_link_metadata(args)}


def rig_link_metadata(args: Any) -> dict[str, str]:
    """``rig_link`` (:data:`bridge.rigs.curve.LINKS`: whether the rig link was
    authenticated and encrypted) and, with CURVE, ``rig_server_key`` (the server's z85
    public key: which certificate the rig had to trust)."""
    from bridge.rigs.curve import check_link, key_paths
    from bridge.rigs.zmq_pub import _endpoint

    rig = str(getattr(args, "rig", "none"))
    if not rig.startswith("zmq+pub://"):
        return {"rig_link": "none"}
    curve = getattr(args, "curve", None)
    try:
        link = check_link(rig, _endpoint(rig, "zmq+pub"), curve,
                          bool(getattr(args, "insecure", False)))
    except ValueError:  # the rig opened, so this is rare
        return {"rig_link": "unknown"}
    out = {"rig_link": link}
    if curve:
        import zmq.auth

        public, _ = zmq.auth.load_certificate(key_paths(curve)["server.key_secret"])
        out["rig_server_key"] = public.decode()
    return out


def rig_link(rig: Any) -> str:
    """How the rig link is secured: ``curve`` (authenticated, encrypted), ``insecure``
    (plain on a non-loopback address, ``--insecure``), ``plain`` (loopback or ipc) or
    ``none`` (no ZeroMQ rig)."""
    return str(getattr(rig, "link", "none"))


def rig_link_note(rig: Any) -> str:
    """The status line's warning for an ``--insecure`` rig link (else empty)."""
    return "  INSECURE rig link (no CURVE)" if rig_link(rig) == "insecure" else ""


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


def open_recorder(path: Path, robot: Robot, args: Any, decoder: str | None) -> Any:
    """The session recorder of ``--record`` (the writer thread starts at once; it writes
    in the loop's idle time, ``period_s``, so that it does not hold the GIL when a tick
    is due)."""
    from replays.recorder import McapRecorder

    return McapRecorder(path, session_metadata(args), decoder=decoder, robot=robot,
                        period_s=1.0 / args.rate)


def start_session(robot: Robot, args: Any, record_path: Path | None
                  ) -> tuple[RealTimeLoop, Any, Any, Any, Any]:
    """The loop of ``args`` (:func:`build_loop` and the loop options), its recorder,
    control channel, Foxglove viewer and viewer-only sink (None where not asked for),
    every kernel a tick can reach compiled or loaded (:func:`bridge.warmup.warm_up`):
    ready to listen."""
    loop = build_loop(robot, args.listen, args.format, args.rig, args.profile, args.algorithm,
                      args.rate, args.method, args.feedback, args.allow_remote,
                      args.allow_source, drive=getattr(args, "drive", None),
                      plant=getattr(args, "plant_robot", None),
                      payload_kg=getattr(args, "payload", None),
                      curve=getattr(args, "curve", None),
                      insecure=getattr(args, "insecure", False))
    recorder = None
    control = None
    viewer = viewer_sink = None
    try:
        if getattr(args, "object_path", False):
            loop.use_compiled_tick(False)
        if getattr(args, "wake_on_input", False):  # H4: tick as soon as a packet arrives
            loop.enable_wake_on_input(getattr(args, "wake_min_spacing", 0.25),
                                      guard=WAKE_GUARD if getattr(args, "wake_guard", None)
                                      is None else args.wake_guard)
        if args.control:
            control = open_control(args.control)
        if record_path is not None:
            decoder = None if args.format == "auto" else loop.decoder.name
            recorder = open_recorder(record_path, robot, args, decoder)
            loop.recorder = recorder
        if getattr(args, "foxglove", None):  # issue 17: the live viewer
            from replays.viewer import attach_viewer

            viewer, viewer_sink = attach_viewer(
                args.foxglove, robot=robot, recorder=recorder, period_s=1.0 / args.rate,
                allow_remote=args.allow_remote, rate_hz=args.foxglove_rate,
                scene_rate_hz=args.foxglove_scene_rate,
                decoder=None if args.format == "auto" else loop.decoder.name)
            if viewer_sink is not None:
                loop.recorder = viewer_sink
        warm_up(loop)  # every kernel a tick can reach, before the first tick
    except BaseException:
        loop.listener.close()
        loop.rig.close()
        if control is not None:
            control.close()
        if recorder is not None:
            recorder.close(timeout=10.0)
        if viewer is not None:
            viewer.close()
        raise
    return loop, recorder, control, viewer, viewer_sink


def run_live(robot: Robot, args: Any) -> int:
    """The ``live`` subcommand (``args`` from :func:`bridge.cli.build_parser`)."""
    record = getattr(args, "record", None)
    record_path = check_record_path(record) if record else None
    priority = getattr(args, "rt_priority", None)
    locked = bool(getattr(args, "lock_memory", False))
    if priority is not None:  # before anything starts: the threads started later inherit it
        set_fifo_priority(priority)
    if locked:
        lock_memory()
    io_priority = raise_zmq_io_threads()  # before the first socket (chrt -f too)
    with compile_events() as compiled:  # what the start compiles (kernels not cached)
        loop, recorder, control, viewer, viewer_sink = start_session(
            robot, args, record_path)
    if compiled.kernels:
        sys.stderr.write(f"cablesim live: compiled {len(compiled.kernels)} kernels in "
                         f"{compiled.seconds:.0f} s before listening (none cached for these "
                         f"sources yet: `cablesim warmup` or `make install` caches them)\n")
    requests: list[str] = []
    finishing: list[bool] = []
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum: int, frame: Any) -> None:
        if finishing:  # the rig has parked: let the recorder finish the file
            return
        if requests:  # a second signal: stop now (the recorder still finishes the file)
            raise KeyboardInterrupt
        requests.append(signal.Signals(signum).name)

    def estop() -> str | None:  # Supervisor.estop is idempotent once parking
        if control is not None and not requests:
            reason = control_command(control.poll())
            if reason:
                requests.append(reason)
        return requests[0] if requests else None

    def status(s: LoopStatus) -> None:
        if not args.quiet:
            extra = "" if recorder is None else f"  rec dropped {recorder.dropped}"
            extra += rig_link_note(loop.rig)
            if loop.payload is not None:
                extra += f"  {loop.payload.status()}"
            sys.stderr.write(s.line() + extra + "\n")
            sys.stderr.flush()

    for sig in previous:
        signal.signal(sig, on_signal)
    where = f", recording to {record_path}" if record_path is not None else ""
    if viewer is not None:
        where += f", Foxglove at {viewer.url}"
    where += rig_link_note(loop.rig)
    sys.stderr.write(f"cablesim live: listening on {args.listen}, rig {args.rig}, robot "
                     f"{robot.name}, loop at {args.rate:g} Hz{where} (Ctrl-C parks and "
                     f"stops)\n")
    sys.stderr.flush()
    try:
        stats = loop.run(duration=args.duration, on_status=status, estop_requested=estop)
    finally:
        finishing.append(True)
        try:
            loop.listener.close()
            loop.rig.close()
            if control is not None:
                control.close()
        finally:
            if recorder is not None:
                recorder.close(timeout=60.0)
            if viewer_sink is not None:
                viewer_sink.close(timeout=5.0)
            if viewer is not None:
                viewer.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    summary = stats.summary(loop.supervisor.events)
    summary["robot"] = robot.name
    summary["listen"] = args.listen
    summary["rig"] = args.rig
    summary["final_mode"] = loop.supervisor.mode.value
    if loop.payload is not None:
        summary.update(loop.payload.summary())
    summary["realtime"] = {"fifo_priority": priority, "memory_locked": locked,
                           "zmq_io_priority": io_priority}
    if hasattr(loop.listener, "stats"):
        summary["listener"] = loop.listener.stats.as_dict()
        summary["superseded"] += summary["listener"]["superseded"]
    counts = getattr(loop.decoder, "counts", None)
    summary["protocols"] = dict(counts) if counts else {loop.decoder.name: stats.decoded}
    summary["last_decode_error"] = stats.last_error
    summary["recording"] = None if recorder is None else recorder.as_dict()
    cueing = loop.washout.cueing
    if hasattr(cueing, "solve_stats"):  # mpc: solve times against its period
        summary["mpc"] = cueing.solve_stats()
        cueing.close()
    summary["foxglove"] = None if viewer is None else viewer.as_dict()
    summary["rig_link"] = rig_link(loop.rig)
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        print_summary(summary)
    if recorder is not None and (recorder.failed is not None or not recorder.closed):
        sys.stderr.write(f"cablesim live: error: recording {record_path} incomplete: "
                         f"{recorder.last_error or 'the writer did not finish in time'}\n")
        return 1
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
    if s.get("payload_kg") is not None:
        sigma = s.get("payload_sigma_kg")
        com = ", ".join(f"{c * 100:+.1f}" for c in s["payload_com_m"])
        print(f"  payload   {s['payload_kg']:.1f} kg" + (f" +- {sigma:.2f}" if sigma else "")
              + f", com ({com}) cm, {s['payload_source']}")
    limits = ", ".join(f"{k} {v}" for k, v in sorted(s["limits"].items(), key=lambda kv: -kv[1]))
    print(f"  limits    {limits or 'none'} (ticks)")
    m = s.get("mpc")
    if m and m["count"]:
        print(f"  mpc       {m['count']} solves, p50 {m['p50_s'] * 1e3:.2f} ms, p99 "
              f"{m['p99_s'] * 1e3:.2f} ms (period {m['period_s'] * 1e3:.0f} ms), "
              f"{m['fallbacks']} fallbacks")
    for e in s["events"]:
        print(f"  event     t={e['t']:.3f} s  {e['from']} -> {e['to']}: {e['reason']}")
    for miss in s.get("missed_ticks", []):
        stage, us = max(((k, miss["stages_us"][k]) for k in
                         ("decode", "washout", "setpoint", "publish", "record")),
                        key=lambda kv: kv[1])
        print(f"  missed    t={miss['t']:.3f} s  compute {miss['compute_us']:.0f} us, "
              f"{miss['late_us']:.0f} us late, {miss['mode']}; most in {stage} ({us:.0f} us)")
    r = s.get("recording")
    if r:
        print(f"  recorded  {r['path']}: {r['written']} messages + {r['transforms']} "
              f"transforms + {r['scenes']} scenes ({r['bytes'] / 1e6:.1f} MB), "
              f"{r['dropped']} dropped, {r['errors']} unconvertible")
