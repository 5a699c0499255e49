"""The ``cablesim`` command line (also ``python -m bridge``).

Human edges (DESIGN.md): poses on the command line are ``x,y,z,roll,pitch,yaw`` in metres
and degrees (planar robots: ``x,y,yaw``); ``--json`` prints SI units (m, rad, N) and
nothing else on stdout. Errors go to stderr in one line with a non-zero exit code.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from cdpr.errors import CdprError
from cdpr.robot import DEFAULT_ROBOT, Robot, load

EXIT_USAGE = 2


class CliError(Exception):
    """A bad argument: printed as one line on stderr, exit code 2."""


# --------------------------------------------------------------------------- parsing helpers


def parse_numbers(text: str, what: str, count: int | None = None) -> np.ndarray:
    """Comma-separated finite numbers, e.g. ``0,0,1.2``; ``count`` checks how many."""
    try:
        values = [float(item) for item in text.replace(" ", "").split(",") if item != ""]
    except ValueError as exc:
        raise CliError(f"{what}: expected comma-separated numbers, got {text!r}") from exc
    if count is not None and len(values) != count:
        raise CliError(f"{what}: expected {count} numbers, got {len(values)} in {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise CliError(f"{what}: numbers must be finite, got {text!r}")
    return np.array(values)


def parse_pose(robot: Robot, text: str) -> np.ndarray:
    """A pose in m and degrees to SI: (x, y, z, roll, pitch, yaw) or planar (x, y, yaw)."""
    if robot.dof == 6:
        pose = parse_numbers(text, "--pose x,y,z,roll,pitch,yaw (m, deg)", 6)
        pose[3:] = np.radians(pose[3:])
    else:
        pose = parse_numbers(text, "--pose x,y,yaw (m, deg) for a planar robot", 3)
        pose[2] = math.radians(pose[2])
    return pose


def format_pose(robot: Robot, pose: np.ndarray) -> str:
    """A pose for people: metres and degrees."""
    pose = np.asarray(pose, dtype=float)
    if robot.dof == 6:
        return (f"x={pose[0]:.6f} m  y={pose[1]:.6f} m  z={pose[2]:.6f} m  "
                f"roll={math.degrees(pose[3]):.6f} deg  pitch={math.degrees(pose[4]):.6f} deg  "
                f"yaw={math.degrees(pose[5]):.6f} deg")
    return f"x={pose[0]:.6f} m  y={pose[1]:.6f} m  yaw={math.degrees(pose[2]):.6f} deg"


def emit_json(payload: dict[str, Any]) -> None:
    """JSON on stdout and nothing else."""
    sys.stdout.write(json.dumps(payload) + "\n")


def _robot(args: argparse.Namespace) -> Robot:
    return load(args.robot)


# --------------------------------------------------------------------------- subcommands


def cmd_ik(args: argparse.Namespace) -> int:
    from cdpr.kinematics import inverse_kinematics

    robot = _robot(args)
    pose = parse_pose(robot, args.pose)
    geo = inverse_kinematics(robot, pose)
    clear = None
    if robot.interference is not None:
        from cdpr.interference import clearances

        clear = clearances(robot, pose[None, :])
    if args.json:
        payload: dict[str, Any] = {"lengths": geo.lengths.tolist(),
                                   "structure_matrix": geo.structure_matrix.tolist()}
        if clear is not None:
            spec = robot.interference
            pair = clear.cable[0]
            payload["clearance"] = {
                "cable_cabin": clear.cabin[0].tolist(),
                "cable_cable": np.where(np.isfinite(pair), pair, 0.0).tolist(),
                "min_cable_cabin": float(clear.min_cabin[0]),
                "min_cable_cable": float(clear.min_cable[0]),
                "required_cable_cabin": spec.clearance_cabin,
                "required_cable_cable": spec.clearance_cable,
                "interference_free": bool(clear.free[0])}
        emit_json(payload)
        return 0
    print(f"{robot.name}: {format_pose(robot, pose)}")
    print("cable  length [m]   wrap [deg]" + ("   to cabin [m]  to cables [m]" if clear else ""))
    for i, (length, wrap) in enumerate(zip(geo.lengths, geo.wrap_angles, strict=True)):
        extra = (f"   {clear.cabin[0, i]:12.4f}   {np.min(clear.cable[0, i]):12.4f}"
                 if clear is not None else "")
        print(f"{i + 1:5d}  {length:10.6f}   {math.degrees(wrap):9.3f}{extra}")
    if clear is not None:
        print("interference-free" if clear.free[0] else "INTERFERENCE: a clearance of "
              "[interference] is not kept")
    return 0


def cmd_fk(args: argparse.Namespace) -> int:
    from cdpr.forward import forward_kinematics

    robot = _robot(args)
    lengths = parse_numbers(args.lengths, f"--lengths (m, {robot.n_cables} values)",
                            robot.n_cables)
    guess = parse_pose(robot, args.guess) if args.guess else None
    sol = forward_kinematics(robot, lengths, guess=guess)
    if args.json:
        emit_json({"position": sol.position[: 3 if robot.dof == 6 else 2].tolist(),
                   "rpy": sol.rpy.tolist() if robot.dof == 6 else [float(sol.rpy[2])],
                   "iterations": sol.iterations, "residual": sol.residual})
        return 0
    print(f"{robot.name}: {format_pose(robot, sol.pose(robot))}")
    print(f"converged in {sol.iterations} iterations, max length residual {sol.residual:.3g} m")
    return 0


def cmd_tensions(args: argparse.Namespace) -> int:
    from cdpr.dynamics import static_wrench
    from cdpr.kinematics import inverse_kinematics
    from cdpr.rotation import matrix_from_rpy
    from cdpr.tension import distribute

    robot = _robot(args)
    pose = parse_pose(robot, args.pose)
    geo = inverse_kinematics(robot, pose)
    if args.wrench:
        n = robot.dof
        label = "fx,fy,fz,mx,my,mz" if n == 6 else "fx,fy,mz"
        wrench = parse_numbers(args.wrench, f"--wrench {label} (N, N m)", n)
    else:
        pose6 = robot.pose6(pose)
        wrench = static_wrench(robot, matrix_from_rpy(pose6[3:]), mass=args.mass)
    sol = distribute(geo.structure_matrix, wrench, robot.tension_min, robot.tension_max,
                     method=args.method)
    if args.json:
        emit_json({"tensions": sol.tensions.tolist(), "feasible": bool(sol.feasible),
                   "method": sol.method, "residual": float(sol.residual)})
        return 0
    print(f"{robot.name}: {format_pose(robot, pose)}")
    print(f"wrench the cables must produce: {np.array2string(wrench, precision=3)}")
    print("cable  tension [N]   limits [N]")
    for i, t in enumerate(sol.tensions):
        print(f"{i + 1:5d}  {t:11.3f}   [{robot.tension_min[i]:g}, {robot.tension_max[i]:g}]")
    verdict = "feasible" if sol.feasible else "INFEASIBLE (nearest admissible tensions shown)"
    print(f"method {sol.method}: {verdict}, residual {sol.residual:.3g}, "
          f"{sol.solve_time_s * 1e6:.1f} us")
    return 0 if sol.feasible else 1


def cmd_workspace(args: argparse.Namespace) -> int:
    from cdpr.workspace import plot_workspace, workspace_report

    robot = _robot(args)
    report = workspace_report(robot, points_per_axis=args.points)
    if args.plot:
        plot_workspace(robot, args.plot, report=report)
    if args.json:
        emit_json(report.summary())
        return 0
    print(report.describe())
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0 if report.n_usable == report.n_poses else 1


def cmd_live(args: argparse.Namespace) -> int:
    from bridge.live import run_live

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise CliError(f"--duration must be a positive number of seconds, got {args.duration}")
    robot = _robot(args)
    plant = check_payload_args(robot, args)
    if plant is not robot and not args.rig.startswith("pybullet"):
        raise CliError(f"--plant-mass/--plant-com need --rig pybullet, not {args.rig!r}")
    args.plant_robot = plant
    return run_live(robot, args)


def cmd_send(args: argparse.Namespace) -> int:
    from bridge.send import progress_printer, read_capture, stream, synthetic_datagrams

    if args.capture:
        datagrams = read_capture(args.capture, args.packet_size, args.rate or 60.0)
        label = args.capture
    else:
        seconds = args.duration if args.duration else 120.0
        datagrams = synthetic_datagrams(min(seconds, 600.0), args.rate or 60.0,
                                        fmt=args.format)
        label = f"synthetic drive, {args.format} format"
    progress = None if args.quiet else progress_printer(label)
    stats = stream(datagrams, args.to, rate_hz=args.rate, loop=args.loop,
                   duration=args.duration, progress=progress)
    if progress is not None:
        sys.stderr.write("\n")
    if args.json:
        emit_json({"sent": stats.sent, "errors": stats.errors, "seconds": stats.seconds,
                   "to": args.to, "source": label})
    else:
        print(f"sent {stats.sent} datagrams to {args.to} in {stats.seconds:.1f} s "
              f"({label}); {stats.errors} send errors")
    return 0 if stats.errors == 0 else 1


def cmd_bench(args: argparse.Namespace) -> int:
    """``cablesim bench``: :mod:`tools.latency_bench` (its options, ``--robot``, ``--json``)."""
    from tools.latency_bench import run_from_args

    return run_from_args(args)


def cmd_stalls(args: argparse.Namespace) -> int:
    """``cablesim stalls``: :mod:`tools.stall_probe` (its options, ``--json``)."""
    from tools.stall_probe import run_from_args

    return run_from_args(args)


def cmd_warmup(args: argparse.Namespace) -> int:
    """``cablesim warmup``: compile every kernel a live tick can reach into the cache
    (:func:`bridge.warmup.build_cache`; ``make install`` runs it)."""
    from bridge.warmup import build_cache, cache_dir

    robots = None if args.robot is None else [args.robot]
    log = build_cache(robots)
    if args.json:
        emit_json({"compiled": len(log.kernels), "events": log.events,
                   "seconds": log.seconds, "cache": str(cache_dir()), "kernels": log.kernels})
    else:
        what = (f"compiled {len(log.kernels)} kernels in {log.seconds:.0f} s"
                if log.kernels else "every kernel was cached already")
        print(f"cablesim warmup: {what} (cache {cache_dir()})")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from tools.demo import DemoError, run

    if not (math.isfinite(args.seconds) and 2.0 <= args.seconds <= 600.0):
        raise CliError(f"--seconds must be within 2-600 s, got {args.seconds}")
    try:
        check_payload_args(load(args.robot), args)
        return run(args.robot, seconds=args.seconds, out_dir=args.out, profile=args.profile,
                   algorithm=args.algorithm, plant_mass=args.plant_mass,
                   plant_com=args.plant_com, **_demo_foxglove(args))
    except DemoError as exc:
        print(f"cablesim demo: {exc}", file=sys.stderr)
        return 2


def parse_speed(text: str) -> float:
    """``--speed``: ``max`` (as fast as it goes, inf) or a positive number (1 = real time)."""
    if text.strip().lower() == "max":
        return math.inf
    try:
        speed = float(text)
    except ValueError as exc:
        raise CliError(f"--speed must be max or a positive number, got {text!r}") from exc
    if not (math.isfinite(speed) and speed > 0.0):
        raise CliError(f"--speed must be max or a positive number, got {text!r}")
    return speed


def cmd_replay(args: argparse.Namespace) -> int:
    """``cablesim replay IN.mcap``: the session again through the pipeline into the plant;
    ``--report DIR`` reports the replay (recorded to DIR/replay.mcap without ``--out``)."""
    from pathlib import Path

    from bridge.decoders import DecoderUnavailableError
    from replays.recorder import RecordingError
    from replays.replay import format_replay, progress_printer, replay_session
    from replays.report import format_summary, json_ready, session_report

    speed = parse_speed(args.speed)
    if args.plant_mass is not None or args.plant_com is not None:
        from cdpr.payload import plant_robot

        try:  # the values now; the recorded robot is resolved by the replay
            plant_robot(load(args.robot or DEFAULT_ROBOT), args.plant_mass, args.plant_com)
        except ValueError as exc:
            raise CliError(str(exc)) from exc
    out = args.out
    if out is None and args.report:
        out = str(Path(args.report) / "replay.mcap")
    if out is not None:
        if Path(out).resolve() == Path(args.input).resolve():
            raise CliError(f"--out {out} is the input file: choose another name")
        Path(out).parent.mkdir(parents=True, exist_ok=True)
    progress = None if args.quiet else progress_printer()
    viewer = None
    if args.foxglove:  # issue 17: watch the replay live
        from replays.viewer import open_viewer

        viewer = open_viewer(args.foxglove, allow_remote=args.allow_remote,
                             **_foxglove_rates(args))
        print(f"cablesim replay: Foxglove at {viewer.url}", file=sys.stderr)
    try:
        summary = replay_session(args.input, out=out, robot=args.robot, profile=args.profile,
                                 algorithm=args.algorithm, source=args.source, speed=speed,
                                 rate_hz=args.rate, drive=args.drive,
                                 allow_truncated=args.allow_truncated, progress=progress,
                                 gui=args.gui, preview=args.preview, viewer=viewer,
                                 plant_mass=args.plant_mass, plant_com=args.plant_com)
        if progress is not None:
            sys.stderr.write("\n")
        report = None
        if args.report:
            report = session_report(out, args.report, robot=args.robot,
                                    wall_s=summary["wall_s"],
                                    extra={k: v for k, v in summary.items()
                                           if k.startswith("payload_")})
    except (RecordingError, DecoderUnavailableError) as exc:
        raise CliError(str(exc)) from exc
    finally:
        if viewer is not None:
            viewer.close()
    summary["report"] = report
    summary["foxglove"] = None if viewer is None else viewer.as_dict()
    if args.json:
        emit_json(json_ready(summary))
    else:
        print(format_replay(summary))
        if report is not None:
            print(format_summary(report))
    rec = summary.get("recorder")
    return 1 if rec and (rec["dropped"] or rec["errors"]) else 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``cablesim sweep``: :mod:`replays.sweep` (every combination a replay task on Dask)."""
    from replays.sweep import run_from_args

    return run_from_args(args)


def cmd_tune(args: argparse.Namespace) -> int:
    """``cablesim tune``: :mod:`replays.tune` (Optuna TPE over the declared profile ranges)."""
    from replays.tune import run_from_args

    return run_from_args(args)


def cmd_keys(args: argparse.Namespace) -> int:
    """``cablesim keys DIR``: the CURVE certificates of the rig link (bridge.rigs.curve)."""
    from bridge.rigs.curve import write_keys

    paths = write_keys(args.folder, force=args.force)
    if args.json:
        emit_json({k: str(v) for k, v in paths.items()})
        return 0
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    print(f"  bridge machine: server.key_secret and client.key (cablesim live --rig "
          f"zmq+pub://HOST:PORT --curve {args.folder})")
    print("  rig controller: server.key and client.key_secret (docs/rig_protocol.md)")
    return 0


def _demo_foxglove(args: argparse.Namespace) -> dict[str, Any]:
    """``demo --foxglove``: the options passed on to its ``live`` (none without)."""
    if not getattr(args, "foxglove", None):
        return {}
    from replays.viewer import parse_address

    parse_address(args.foxglove)  # refused here, in one line, not in the child
    return {"foxglove": args.foxglove, "foxglove_rates": _foxglove_rates(args)}


def _foxglove_rates(args: argparse.Namespace) -> dict[str, float]:
    """The ``--foxglove-rate`` / ``--foxglove-scene-rate`` given (the viewer's defaults
    for the others)."""
    out = {}
    if getattr(args, "foxglove_rate", None) is not None:
        out["rate_hz"] = args.foxglove_rate
    if getattr(args, "foxglove_scene_rate", None) is not None:
        out["scene_rate_hz"] = args.foxglove_scene_rate
    return out


def add_link_arguments(p: argparse.ArgumentParser) -> None:
    """``live``'s rig-link security options (issue 17)."""
    p.add_argument("--curve", metavar="DIR", help="--rig zmq+pub://: authenticate and "
                   "encrypt the link with CURVE, keys from DIR (cablesim keys DIR)")
    p.add_argument("--insecure", action="store_true", help="allow a plain rig link on a "
                   "non-loopback address (said on every status line)")


def add_foxglove_arguments(p: argparse.ArgumentParser) -> None:
    """``--foxglove [HOST:]PORT`` and its rates (live, replay, demo; issue 17)."""
    p.add_argument("--foxglove", metavar="[HOST:]PORT", help="serve the session live to "
                   "Foxglove (ws://127.0.0.1:PORT; another host needs --allow-remote)")
    p.add_argument("--foxglove-rate", type=float, metavar="HZ", help="most messages per "
                   "second and topic at the viewer (default 60; /events: all)")
    p.add_argument("--foxglove-scene-rate", type=float, metavar="HZ",
                   help="most /scene/rig messages per second at the viewer (default 30)")


# --------------------------------------------------------------------------- parser


def add_plant_payload(p: argparse.ArgumentParser) -> None:
    """``--plant-mass`` / ``--plant-com``: the plant's true payload (the bridge is not
    told; it estimates it, :mod:`bridge.payload`)."""
    p.add_argument("--plant-mass", type=float, metavar="KG", help="the pybullet plant's "
                   "true platform mass with payload, kg (default: the robot file's)")
    p.add_argument("--plant-com", metavar="X,Y,Z", help="the plant's true centre of mass, "
                   "platform frame, m (default: the robot file's; write "
                   "--plant-com=-0.03,0,0.55 for a leading minus)")


def check_payload_args(robot: Robot, args: argparse.Namespace) -> Robot:
    """The plant's robot of ``--plant-mass/--plant-com`` (CliError on bad values), and a
    valid ``--payload``."""
    from cdpr.payload import plant_robot

    payload = getattr(args, "payload", None)
    if payload is not None and not (math.isfinite(payload) and payload > 0.0):
        raise CliError(f"--payload must be a positive mass in kg, got {payload}")
    try:
        return plant_robot(robot, getattr(args, "plant_mass", None),
                           getattr(args, "plant_com", None))
    except ValueError as exc:
        raise CliError(str(exc)) from exc


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree; later issues add live, replay, send, bench and demo."""
    parser = argparse.ArgumentParser(
        prog="cablesim",
        description="VR motion-simulator bridge for cable-driven parallel robots.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    def add(name: str, func: Callable[[argparse.Namespace], int], help_text: str,
            ) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--robot", default=DEFAULT_ROBOT,
                       help=f"shipped robot name or path to a .toml file (default {DEFAULT_ROBOT})")
        p.add_argument("--json", action="store_true", help="print SI-unit JSON only")
        p.set_defaults(func=func)
        return p

    p = add("ik", cmd_ik, "inverse kinematics: cable lengths and structure matrix of a pose")
    p.add_argument("--pose", required=True, help="x,y,z,roll,pitch,yaw in m and deg")

    p = add("fk", cmd_fk, "forward kinematics: the pose from cable lengths")
    p.add_argument("--lengths", required=True, help="l1,...,lm in m")
    p.add_argument("--guess", help="start pose x,y,z,roll,pitch,yaw (m, deg); default home")

    from cdpr.tension import DEFAULT_METHOD, METHODS
    from replays.winch import DRIVES

    p = add("tensions", cmd_tensions, "tension distribution at a pose")
    p.add_argument("--pose", required=True, help="x,y,z,roll,pitch,yaw in m and deg")
    p.add_argument("--wrench", help="fx,fy,fz,mx,my,mz the cables must produce (N, N m); "
                   "default: hold the platform still under gravity")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD)
    p.add_argument("--mass", type=float, help="platform mass with payload, kg (default: file)")

    p = add("workspace", cmd_workspace, "how much of the safe box is wrench-feasible and "
            "free of cable interference")
    p.add_argument("--plot", help="write a PNG of workspace slices to this file")
    p.add_argument("--points", type=int, default=5, help="grid points per axis (default 5)")

    p = add("live", cmd_live, "the live game session: listen, wash out, drive the rig")
    p.add_argument("--listen", default="udp://127.0.0.1:5300",
                   help="udp://HOST:PORT, zmq+sub://HOST:PORT or zmq+pull://HOST:PORT")
    p.add_argument("--format", default="auto",
                   choices=["auto", "forza", "f1", "dirt", "beamng", "outsim", "native"])
    p.add_argument("--rig", default="none", help="none, pybullet (the simulated plant; "
                   "pybullet+gui opens its window) or zmq+pub://HOST:PORT")
    p.add_argument("--drive", choices=DRIVES,
                   help="--rig pybullet: the plant's winch drive model (default servo)")
    p.add_argument("--feedback", help="zmq+sub://HOST:PORT where the rig publishes RigState")
    p.add_argument("--control", help="zmq+sub://HOST:PORT of an operator console; the "
                   "message 'estop' parks the rig and stops")
    p.add_argument("--profile", default="default", help="washout profile name or .toml")
    p.add_argument("--algorithm", default="classical", choices=["classical", "pose", "mpc"])
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                   help="tension distribution")
    p.add_argument("--rate", type=float, default=1000.0, help="loop rate, Hz")
    p.add_argument("--duration", type=float, help="stop cleanly (park first) after S seconds")
    add_plant_payload(p)
    p.add_argument("--payload", type=float, metavar="KG", help="the payload mass to use "
                   "(kg), instead of estimating it from the rig's load cells")
    p.add_argument("--record", metavar="FILE.mcap", help="record the session to this MCAP "
                   "file (finished on --duration, SIGINT or SIGTERM)")
    p.add_argument("--wake-on-input", action="store_true", help="start a tick as soon as "
                   "a packet arrives instead of at the next fixed tick: about half a "
                   "period less latency")
    p.add_argument("--wake-min-spacing", type=float, default=0.25, metavar="PERIODS",
                   help="with --wake-on-input: least time between tick starts, in loop "
                   "periods (default 0.25: a flood ticks at most 4x --rate)")
    p.add_argument("--wake-guard", type=float, metavar="PERIODS",
                   help="with --wake-on-input: how much later than one period the first "
                   "timer tick after a packet's tick comes, so that input at the loop's "
                   "own rate does not race it (default bridge.loop.WAKE_GUARD, 0.1)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow listening on a non-loopback address")
    p.add_argument("--allow-source", action="append",
                   help="accept datagrams only from this IP (repeatable)")
    p.add_argument("--rt-priority", type=int, metavar="1-99", help="run under SCHED_FIFO "
                   "at this priority, as a rig PC should (like chrt -f; needs root or "
                   "CAP_SYS_NICE)")
    p.add_argument("--lock-memory", action="store_true", help="lock the process's memory in "
                   "RAM (mlockall): no tick waits for a page fault (needs root or "
                   "CAP_IPC_LOCK)")
    p.add_argument("--object-path", action="store_true", help="run every tick through the "
                   "stage objects, without the compiled tick (bridge/fastpath.py): the same "
                   "output, slower; to compare")
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_link_arguments(p)
    add_foxglove_arguments(p)

    p = add("send", cmd_send, "the stand-in game: stream a capture or a synthetic drive")
    p.add_argument("capture", nargs="?", help="a capture file (.npz DiRT, F1 recorder .bin, "
                   "raw datagrams); default: the built-in synthetic drive")
    p.add_argument("--to", default="udp://127.0.0.1:5300", help="udp://HOST:PORT")
    p.add_argument("--rate", type=float, help="send at this rate (Hz) instead of the "
                   "recorded times")
    p.add_argument("--packet-size", type=int, help="bytes per datagram of a raw capture")
    p.add_argument("--format", default="native",
                   choices=["native", "forza", "f1", "dirt", "beamng", "outsim"],
                   help="wire format of the synthetic drive (a capture is sent as it is)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--duration", type=float, help="stop after S seconds")
    p.add_argument("--quiet", action="store_true", help="no progress line")

    p = add("replay", cmd_replay, "a recorded session again through the live pipeline, "
            "into the pybullet plant (robot, profile... default to the recorded ones)")
    p.set_defaults(robot=None)
    p.add_argument("input", metavar="IN.mcap", help="a session file (live --record, replay)")
    p.add_argument("--from", dest="source", choices=["raw", "vehicle"], default="raw",
                   help="re-decode /game/raw (default) or use the recorded /vehicle/state")
    p.add_argument("--profile", help="washout profile name or .toml (default: recorded)")
    p.add_argument("--algorithm", choices=["classical", "pose", "mpc"],
                   help="cueing algorithm (default: recorded)")
    p.add_argument("--preview", action="store_true", help="mpc: let the MPC see the "
                   "recorded future of the vehicle signal (an upper bound for tuning, "
                   "never live)")
    p.add_argument("--speed", default="max", help="max (as fast as it goes, default), 1 "
                   "(real time) or any positive factor")
    p.add_argument("--rate", type=float, help="loop and plant rate, Hz (default: recorded)")
    p.add_argument("--gui", action="store_true",
                   help="watch the plant in pybullet's window (with --speed 1)")
    p.add_argument("--drive", choices=DRIVES,
                   help="drive model of the plant's winches (default servo; replays.winch)")
    add_plant_payload(p)
    p.add_argument("--out", metavar="OUT.mcap", help="record the replay to this MCAP file")
    p.add_argument("--report", metavar="DIR", help="write plots, summary.json and a table "
                   "of the replay into DIR")
    p.add_argument("--allow-truncated", action="store_true",
                   help="replay a file whose writer was killed up to its last chunk")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    add_foxglove_arguments(p)
    p.add_argument("--allow-remote", action="store_true",
                   help="allow --foxglove on a non-loopback address")

    p = add("sweep", cmd_sweep, "every session x profile x algorithm x drive replayed into "
            "the plant as one task on Dask distributed; results.csv/json, ranking.png")
    p.set_defaults(robot=None)  # the recorded robot
    from replays.sweep import add_arguments as add_sweep_arguments

    add_sweep_arguments(p)

    p = add("tune", cmd_tune, "tune a washout profile with Optuna (TPE) on sessions replayed "
            "on Dask: best.toml, trials.csv, convergence.png")
    p.set_defaults(robot=None)
    from replays.tune import add_arguments as add_tune_arguments

    add_tune_arguments(p)

    p = add("warmup", cmd_warmup, "compile every kernel a live tick can reach into the "
            "kernel cache (make install runs it): the first live session starts warm")
    p.set_defaults(robot=None)  # every shipped robot

    p = add("demo", cmd_demo, "the embedded default: a synthetic drive over UDP through "
            "cablesim live into the pybullet plant, recorded to MCAP, with its report")
    p.add_argument("--seconds", type=float, default=20.0, help="length of the drive, s")
    p.add_argument("--profile", default="default", help="washout profile name or .toml")
    p.add_argument("--algorithm", default="classical", choices=["classical", "pose", "mpc"],
                   help="cueing algorithm")
    p.add_argument("--out", default="out", help="folder for the files it writes")
    add_plant_payload(p)
    add_foxglove_arguments(p)

    p = add("keys", cmd_keys, "write a CURVE certificate pair for the bridge and one for the "
            "rig controller (--rig zmq+pub:// --curve DIR)")
    p.add_argument("folder", metavar="DIR", help="where to write server.key, "
                   "server.key_secret, client.key, client.key_secret")
    p.add_argument("--force", action="store_true", help="replace existing keys")

    p = add("bench", cmd_bench, "end-to-end latency benchmark: stand-in game -> cablesim "
            "live -> rig-side subscriber on loopback, per scenario, with the UDP floor")
    from tools.latency_bench import add_arguments as add_bench_arguments

    add_bench_arguments(p)

    p = add("stalls", cmd_stalls, "machine stall probe: can this PC hold a 1 kHz deadline? "
            "clock-read gaps (like hwlatdetect), 1 kHz wake latency (like cyclictest), "
            "steal time and preemptions")
    from tools.stall_probe import add_arguments as add_stall_arguments

    add_stall_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (CliError, CdprError, ValueError, OSError) as exc:
        print(f"cablesim {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"cablesim {args.command}: interrupted", file=sys.stderr)
        return 130
