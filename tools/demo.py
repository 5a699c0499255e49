"""``cablesim demo`` (``make demo``): the whole system on the embedded default, as a user runs it.

Three things happen, each the real command a user would type:

1. ``cablesim live --listen udp://127.0.0.1:PORT --rig pybullet --record SESSION.mcap``
   starts in its own process: the fixed-rate loop (1 kHz) with the pybullet plant
   standing in for the rig, every stage recorded to MCAP;
2. ``cablesim send`` starts in another process as the stand-in game: the built-in
   synthetic drive (a car lapping a circuit of straights, braking zones, corners, crests
   and bumps) as 60 Hz native-format datagrams over real UDP on loopback;
3. when both have finished (live parks the cabin, then closes the file), the session file
   is read back with the mcap reader and :func:`replays.report.session_report` writes the
   plots and ``summary.json``; the summary table is printed, with where the files are and
   how to open them in Foxglove.

The exit code is 0 when the session met the replay issue's aims (no slack cable, the
platform inside the safe box on every tick, tensions within the robot's limits) and 1
otherwise; 2 when a process failed (its stderr is shown).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

from cdpr.robot import DEFAULT_ROBOT, load
from tools.ports import free_udp_port

READY_LINE = "cablesim live: listening on"
STARTUP_TIMEOUT_S = 600.0
"""How long the demo waits for live's ``listening on`` line: live compiles every kernel
before it (bridge/warmup.py) when the cache is cold (sources edited since ``make
install``): ~40 s on an idle 2-core box, minutes on a loaded one."""
SLOW_START_S = 10.0
"""After this long without ``listening on`` the demo says why it waits."""
PARK_ALLOWANCE_S = 4.0
"""Extra seconds the live session runs after the drive: the supervisor parks the cabin."""

FOXGLOVE_HINT = """\
  open it in Foxglove: File > Open local file... > {mcap}
    3D panel: frames base, platform (commanded), plant (the plant's cabin); scene /scene/rig
    Plot panel: /rig/state.tensions[0..7], /washout/target.position, /loop/timing.compute_s"""


class DemoError(RuntimeError):
    """A demo process that failed (the message carries its stderr)."""


def _cablesim(*args: str) -> list[str]:
    """The command line of ``cablesim ARGS`` with this interpreter."""
    return [sys.executable, "-m", "bridge", *args]


def _drain(stream: IO[str], lines: list[str], ready: threading.Event) -> None:
    """Collect a process's stderr; set ``ready`` when live says it is listening."""
    for line in stream:
        lines.append(line)
        if line.startswith(READY_LINE):
            ready.set()
    ready.set()  # the process ended: stop waiting either way


def _start_live(robot: str, profile: str, port: int, mcap: Path, seconds: float,
                rate_hz: float, algorithm: str = "classical", extra: tuple[str, ...] = ()
                ) -> tuple[subprocess.Popen[str], list[str], threading.Thread]:
    cmd = _cablesim("live", "--listen", f"udp://127.0.0.1:{port}", "--rig", "pybullet",
                    "--record", str(mcap), "--robot", robot, "--profile", profile,
                    "--rate", f"{rate_hz:g}", "--duration", f"{seconds + PARK_ALLOWANCE_S:g}",
                    "--algorithm", algorithm, "--json", "--quiet", *extra)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: list[str] = []
    ready = threading.Event()
    assert proc.stderr is not None
    reader = threading.Thread(target=_drain, args=(proc.stderr, lines, ready), daemon=True)
    reader.start()
    if not ready.wait(SLOW_START_S):
        print(f"  live     not listening after {SLOW_START_S:g} s: compiling the kernels (the "
              f"cache is cold; `make warmup` builds it)...", flush=True)
    if not ready.wait(STARTUP_TIMEOUT_S) or proc.poll() is not None:
        proc.kill()
        proc.wait()
        raise DemoError("cablesim live did not start:\n" + "".join(lines[-20:]))
    return proc, lines, reader


def _last_json(text: str, what: str, stderr: str) -> dict[str, Any]:
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            result: dict[str, Any] = json.loads(line)
            return result
    raise DemoError(f"{what} printed no summary:\n{stderr[-2000:]}")


def run(robot_name: str = DEFAULT_ROBOT, seconds: float = 20.0, out_dir: str | Path = "out",
        profile: str = "default", rate_hz: float = 1000.0, algorithm: str = "classical",
        foxglove: str | None = None, foxglove_rates: dict[str, float] | None = None,
        plant_mass: float | None = None, plant_com: str | None = None) -> int:
    """Run the demo; returns the exit code (see the module docstring). ``foxglove``:
    ``live --foxglove [HOST:]PORT`` (watch it live; ``foxglove_rates``: ``rate_hz``,
    ``scene_rate_hz``). ``plant_mass`` (kg) / ``plant_com`` (``X,Y,Z``, m): the plant's
    true payload (``live --plant-mass``, ``--plant-com``); the bridge estimates it."""
    from replays.report import format_summary, session_report

    robot = load(robot_name)
    out = Path(out_dir) / "demo"
    out.mkdir(parents=True, exist_ok=True)
    mcap = out / "session.mcap"
    report_dir = out / "report"
    port = free_udp_port()
    started = time.monotonic()
    print(f"cablesim demo on {robot.name}: a synthetic {seconds:g} s drive at 60 Hz over UDP "
          f"-> cablesim live ({rate_hz:g} Hz loop, {algorithm} cueing '{profile}', pybullet "
          f"plant) -> {mcap}", flush=True)
    extra: tuple[str, ...] = tuple(
        ([] if plant_mass is None else ["--plant-mass", f"{plant_mass:g}"])
        + ([] if plant_com is None else [f"--plant-com={plant_com}"]))
    if foxglove:
        rates = foxglove_rates or {}
        extra += ("--foxglove", foxglove)
        if "rate_hz" in rates:
            extra += ("--foxglove-rate", f"{rates['rate_hz']:g}")
        if "scene_rate_hz" in rates:
            extra += ("--foxglove-scene-rate", f"{rates['scene_rate_hz']:g}")
    live, live_err, reader = _start_live(robot_name, profile, port, mcap, seconds, rate_hz,
                                         algorithm, extra)
    if foxglove:
        url = next((line.split("Foxglove at ")[1].split(",")[0].split(" ")[0]
                    for line in live_err if "Foxglove at " in line), foxglove)
        print(f"  watch    Foxglove: Open connection... > Foxglove WebSocket > {url} "
              f"(layout docs/foxglove_layout.json)", flush=True)
    try:
        send = subprocess.run(
            _cablesim("send", "--to", f"udp://127.0.0.1:{port}", "--duration", f"{seconds:g}",
                      "--rate", "60", "--json", "--quiet"),
            capture_output=True, text=True, timeout=seconds + 60.0)
        stdout, _ = live.communicate(timeout=seconds + 60.0)
    except BaseException:
        live.kill()
        live.wait()
        raise
    reader.join(timeout=5.0)
    if send.returncode != 0:
        raise DemoError("cablesim send failed:\n" + send.stderr[-2000:])
    if live.returncode != 0:
        raise DemoError("cablesim live failed:\n" + "".join(live_err[-20:]))
    sent = _last_json(send.stdout, "cablesim send", send.stderr)
    session = _last_json(stdout, "cablesim live", "".join(live_err))
    print(f"  game     sent {sent['sent']} datagrams in {sent['seconds']:.1f} s; the bridge "
          f"decoded {session['decoded']}, {session['decode_errors']} malformed", flush=True)
    print(f"  loop     {session['ticks']} ticks, {session['deadline_misses']} deadline misses, "
          f"compute p50 {session['compute_us']['p50']:.0f} us, p99 "
          f"{session['compute_us']['p99']:.0f} us", flush=True)
    if session.get("foxglove"):
        v = session["foxglove"]
        print(f"  viewer   {v['sent']} messages to {v['clients']} Foxglove client(s) at "
              f"{v['url']}", flush=True)
    print(f"  report   reading {mcap} ...", flush=True)
    summary = session_report(mcap, report_dir, robot=robot,
                             extra={k: v for k, v in session.items()
                                    if k.startswith("payload_")})
    print(format_summary(summary))
    elapsed = time.monotonic() - started
    print(f"  recorded {mcap} ({mcap.stat().st_size / 1e6:.1f} MB); the demo took "
          f"{elapsed:.0f} s in all")
    print(FOXGLOVE_HINT.format(mcap=mcap.resolve()))
    print(f"  replay   cablesim replay {mcap} --report {out / 'replay'}")
    commanded_ok = (session["tension_min_n"] is not None
                    and session["tension_min_n"] >= float(robot.tension_min.min()) - 1e-6
                    and session["tension_max_n"] <= float(robot.tension_max.max()) + 1e-6)
    ok = summary.get("slack_events") == 0 and session["outside_box"] == 0 and commanded_ok
    return 0 if ok else 1
