"""End to end over real sockets on loopback: `cablesim send` -> `cablesim live`.

Each test runs the real command line in its own processes (the stand-in game and the
bridge), on an ephemeral loopback port, for a few seconds.
"""

from __future__ import annotations

import dataclasses
import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from bridge.rigs.zmq_pub import unpack_setpoint
from tests.conftest import free_tcp_port, free_udp_port, shared_data

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "bridge", *args], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen[str], timeout: float = 60.0) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def live(port: int, *extra: str) -> subprocess.Popen[str]:
    return start("live", "--listen", f"udp://127.0.0.1:{port}", "--json", "--quiet", *extra)


def wait_until_ready(proc: subprocess.Popen[str]) -> None:
    """cablesim live says on stderr when its loop starts (after imports and set-up)."""
    assert proc.stderr is not None
    ready, _, _ = select.select([proc.stderr], [], [], 60.0)
    assert ready, "cablesim live did not start within 60 s"
    line = proc.stderr.readline()
    assert line.startswith("cablesim live: listening on"), line


def accounted(summary: dict) -> None:
    """Every datagram the listener accepted was decoded, ignored, malformed or superseded
    by a newer one within the same tick: none is lost unseen."""
    total = summary["decoded"] + summary["ignored"] + summary["decode_errors"] \
        + summary["superseded"]
    assert total == summary["listener"]["accepted"], summary


def send(port: int, *args: str) -> tuple[int, str, str]:
    return finish(start("send", "--to", f"udp://127.0.0.1:{port}", "--quiet", *args))


def test_synthetic_drive_end_to_end_with_zmq_rig_and_signal_loss() -> None:
    port = free_udp_port()
    ctx = zmq.Context.instance()
    rig_port = free_tcp_port()
    # --duration only caps a stuck run: the bridge is stopped by SIGINT 1 s after the game
    # (the signal-loss timeout is 0.5 s), whenever the game's start-up let it finish; a
    # fixed duration raced the game's start-up on a loaded machine
    bridge = live(port, "--duration", "40", "--rig", f"zmq+pub://127.0.0.1:{rig_port}")
    controller = ctx.socket(zmq.SUB)
    controller.setsockopt(zmq.SUBSCRIBE, b"")
    controller.setsockopt(zmq.LINGER, 0)
    controller.connect(f"tcp://127.0.0.1:{rig_port}")
    wait_until_ready(bridge)
    code, out, err = send(port, "--duration", "3")
    assert code == 0, err
    time.sleep(1.0)
    bridge.send_signal(signal.SIGINT)
    setpoints = []
    while controller.poll(100):
        setpoints.append(unpack_setpoint(controller.recv())[1])
    code, out, err = finish(bridge)
    controller.close()
    assert code == 0, err
    summary = json.loads(out)
    accounted(summary)
    # 180 sent; on a loaded machine a late tick supersedes a few (counted, not lost)
    assert summary["decoded"] >= 90 and summary["decode_errors"] == 0, summary
    assert summary["protocols"].get("native", 0) == summary["decoded"], summary
    assert summary["outside_box"] == 0 and summary["infeasible_setpoints"] == 0, summary
    assert 40.0 <= summary["tension_min_n"] <= summary["tension_max_n"] <= 800.0, summary
    modes = [e["to"] for e in summary["events"]]
    assert "signal-lost" in modes[modes.index("starting"):], summary  # the game stopped
    assert summary["final_mode"] == "stopped" and modes[-2:] == ["parking", "stopped"], \
        summary
    assert len(setpoints) > 300, (len(setpoints), summary)
    tensions = np.array([sp.tensions for sp in setpoints])
    assert np.all((tensions >= 40.0) & (tensions <= 800.0))
    assert all(sp.feasible for sp in setpoints)


def test_real_dirt_capture_end_to_end() -> None:
    capture = shared_data("telemetry/dr2_noorinbee_descent.npz")
    port = free_udp_port()
    bridge = live(port, "--duration", "4")
    wait_until_ready(bridge)
    code, _, err = send(port, str(capture), "--duration", "3")
    assert code == 0, err
    code, out, err = finish(bridge)
    assert code == 0, err
    summary = json.loads(out)
    accounted(summary)
    assert summary["protocols"].get("dirt", 0) >= 90
    assert summary["decode_errors"] == 0
    assert summary["outside_box"] == 0 and summary["infeasible_setpoints"] == 0


def test_real_f1_capture_decodes_motion_and_ignores_the_rest() -> None:
    capture = shared_data("telemetry/f1_24_full_lap.bin")
    port = free_udp_port()
    bridge = live(port, "--duration", "4", "--format", "f1")
    wait_until_ready(bridge)
    code, _, err = send(port, str(capture), "--rate", "200")  # 526 packets in 2.6 s
    assert code == 0, err
    code, out, err = finish(bridge)
    assert code == 0, err
    summary = json.loads(out)
    accounted(summary)
    assert summary["decoded"] >= 30 and summary["ignored"] >= 100
    assert summary["decode_errors"] == 0
    assert summary["outside_box"] == 0 and summary["infeasible_setpoints"] == 0


def test_hostile_datagrams_are_counted_and_dropped() -> None:
    port = free_udp_port()
    bridge = live(port, "--duration", "3")
    wait_until_ready(bridge)
    rng = np.random.default_rng(4)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for k in range(300):
            size = int(rng.choice([0, 1, 29, 64, 84, 88, 264, 324, 1349, 3000]))
            payload = bytes(rng.integers(0, 256, size, dtype=np.uint8))
            if k % 3 == 0 and size >= 4:
                payload = b"CSIM" + payload[4:]  # right magic, garbage body
            s.sendto(payload, ("127.0.0.1", port))
            time.sleep(0.002)
    code, out, err = finish(bridge)
    assert code == 0, err
    summary = json.loads(out)
    listener = summary["listener"]
    assert listener["received"] == 300 and listener["accepted"] == 300
    # every datagram is accounted for: decoded, ignored, malformed, or superseded by a
    # newer one within the same tick (the loop wants the latest state, it never queues)
    assert summary["decoded"] + summary["ignored"] + summary["decode_errors"] \
        + summary["superseded"] == 300
    assert summary["decode_errors"] >= 10
    assert summary["outside_box"] == 0 and summary["infeasible_setpoints"] == 0


def test_sigint_is_an_estop_that_parks_then_stops() -> None:
    port = free_udp_port()
    bridge = live(port)  # no --duration: only the e-stop ends it
    wait_until_ready(bridge)
    sender = start("send", "--to", f"udp://127.0.0.1:{port}", "--quiet", "--duration", "6")
    time.sleep(2.5)
    bridge.send_signal(signal.SIGINT)
    code, out, err = finish(bridge, timeout=30)
    sender.kill()
    sender.communicate()
    assert code == 0, err
    summary = json.loads(out)
    parking = [e for e in summary["events"] if e["to"] == "parking"]
    assert parking and parking[0]["reason"] == "SIGINT"
    assert summary["final_mode"] == "stopped"
    assert "Traceback" not in err


def test_bad_listen_url_is_one_line() -> None:
    code, out, err = finish(start("live", "--listen", "udp://0.0.0.0:5300", "--duration", "1"))
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "allow" in err


def test_zmq_input_and_zmq_control_estop() -> None:
    """Poses published over ZeroMQ (native format) drive the loop; an 'estop' message on
    the control channel parks the rig and stops the command."""
    from bridge.send import synthetic_datagrams

    ctx = zmq.Context.instance()
    game = ctx.socket(zmq.PUB)
    game_port = game.bind_to_random_port("tcp://127.0.0.1")
    console = ctx.socket(zmq.PUB)
    console_port = console.bind_to_random_port("tcp://127.0.0.1")
    bridge = start("live", "--listen", f"zmq+sub://127.0.0.1:{game_port}", "--json",
                   "--quiet", "--control", f"zmq+sub://127.0.0.1:{console_port}")
    wait_until_ready(bridge)
    for _, datagram in synthetic_datagrams(2.5):
        game.send(datagram)
        time.sleep(1 / 60)
    for _ in range(20):  # PUB/SUB: repeat until the subscription surely exists
        console.send(b"estop")
        time.sleep(0.05)
    code, out, err = finish(bridge, timeout=30)
    game.close()
    console.close()
    assert code == 0, err
    summary = json.loads(out)
    assert summary["decoded"] >= 60 and summary["decode_errors"] == 0
    parking = [e for e in summary["events"] if e["to"] == "parking"]
    assert parking and parking[0]["reason"] == "zmq e-stop"
    assert summary["final_mode"] == "stopped"


# --------------------------------------------------------------------------- --record


def wait_for_line(proc: subprocess.Popen[str], prefix: str, timeout: float = 90.0
                  ) -> list[str]:
    """Read stderr lines until one starts with ``prefix`` (pybullet prints its build
    line first); returns the lines read."""
    assert proc.stderr is not None
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stderr], [], [], max(deadline - time.monotonic(), 0))
        if not ready:
            break
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith(prefix):
            return lines
    raise AssertionError(f"no line starting with {prefix!r} within {timeout} s: {lines}")


def test_record_with_the_pybullet_plant_then_sigterm_finishes_the_file(tmp_path: Path
                                                                       ) -> None:
    from mcap.reader import make_reader

    from replays.recorder import read_metadata, read_schemas, read_session
    from replays.schemas import SCENE_TOPIC, TF_PLANT_TOPIC, TF_TOPIC

    port = free_udp_port()
    path = tmp_path / "session.mcap"
    bridge = live(port, "--rig", "pybullet", "--record", str(path))  # SIGTERM ends it
    wait_for_line(bridge, "cablesim live: listening on")
    code, _, err = send(port, "--duration", "3")
    assert code == 0, err
    bridge.send_signal(signal.SIGTERM)
    code, out, err = finish(bridge, timeout=60)
    assert code == 0, err
    assert "Traceback" not in err
    summary = json.loads(out)
    parking = [e for e in summary["events"] if e["to"] == "parking"]
    assert parking and parking[0]["reason"] == "SIGTERM", summary
    assert summary["final_mode"] == "stopped", summary
    rec = summary["recording"]
    assert rec["path"] == str(path) and rec["closed"] and rec["failed"] is None, rec
    assert rec["bytes"] == path.stat().st_size, rec
    assert rec["errors"] == 0, rec

    # the seeking reader needs the summary and footer: a finished file
    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics  # type: ignore[union-attr]
    assert stats.message_count == rec["written"] + rec["transforms"] + rec["scenes"], rec
    messages = list(read_session(path))
    counts: dict[str, int] = {}
    for topic, _, _ in messages:
        counts[topic] = counts.get(topic, 0) + 1
    # every tick: target, setpoint, the plant's state, timing, both transforms
    ticks = summary["ticks"]
    if rec["dropped"] == 0:
        for topic in ("/washout/target", "/cdpr/setpoint", "/rig/state", "/loop/timing",
                      TF_TOPIC, TF_PLANT_TOPIC):
            assert counts.get(topic) == ticks, (topic, counts, summary)
        assert counts["/vehicle/state"] == summary["decoded"], (counts, summary)
        assert counts["/events"] == len(summary["events"]), (counts, summary)
    assert counts.get(SCENE_TOPIC, 0) == rec["scenes"] > 0, counts
    duration = messages[-1][1] - messages[0][1]
    assert rec["scenes"] <= 30 * duration + 2, (rec, duration)
    assert read_schemas(path)[SCENE_TOPIC][0] == "foxglove.SceneUpdate"
    rig = [m for topic, _, m in messages if topic == "/rig/state"]
    assert all(len(m["tensions"]) == 8 for m in rig)
    assert all("true_position" in m and "true_rpy" in m for m in rig)  # null for real rigs

    meta = read_metadata(path)
    head = meta["cablesim"]
    assert set(head) >= {"robot", "robot_toml", "profile", "algorithm", "method", "rate_hz",
                         "format", "rig", "version", "command_line", "source",
                         "hold_policy"}, head
    assert head["source"] == "live" and head["rig"] == "pybullet" and head["robot"] == "vrms8"
    assert head["rate_hz"] == "1000" and head["hold_policy"] == "hold"
    assert "[[cable]]" in head["robot_toml"] and "--record" in head["command_line"]
    assert meta["cablesim.stats"]["written"] == str(rec["written"])
    assert meta["cablesim.stats"]["dropped"] == str(rec["dropped"])


def test_bad_record_path_is_one_line_before_anything_starts(tmp_path: Path) -> None:
    for bad, words in ((tmp_path / "missing" / "s.mcap", "does not exist"),
                       (tmp_path, "is a directory")):
        code, out, err = finish(start("live", "--listen", f"udp://127.0.0.1:{free_udp_port()}",
                                      "--record", str(bad), "--duration", "1"))
        assert code == 2 and out == "", err
        assert len(err.strip().splitlines()) == 1 and words in err and str(bad) in err, err
        assert "listening" not in err
    assert not (tmp_path / "missing").exists()


def test_open_rig_pybullet_is_the_plant_at_the_loop_period() -> None:
    from bridge.rigs import open_rig
    from cdpr.kinematics import inverse_kinematics
    from cdpr.robot import load
    from cdpr.setpoint import SetpointGenerator
    from washout.messages import PlatformTarget

    robot = load("vrms8")
    with pytest.raises(ValueError, match="needs the robot"):
        open_rig("pybullet")
    with pytest.raises(ValueError, match=r"pybullet.*zmq\+pub"):
        open_rig("pybullet+serial")
    for dt, substeps in ((1e-3, 1), (4e-3, 4)):
        rig = open_rig("pybullet", robot=robot, dt=dt)
        try:
            assert rig.url == "pybullet" and rig.plant.dt == dt
            assert rig.plant.substeps == substeps
            assert rig.feedback() is None  # nothing before the first setpoint
            sp = SetpointGenerator(robot).compute_target(
                PlatformTarget.from_pose(0.0, robot.home_pose))
            for k in range(50):  # hold home: the plant stays there
                rig.send(dataclasses.replace(sp, t=k * dt))
            state = rig.feedback()
            assert state is not None and rig.feedback() is None
            pose = state.true_position if state.true_position is not None else state.position
            np.testing.assert_allclose(pose, robot.home_position, atol=2e-3)
            assert np.all(state.tensions > 0.0)
            np.testing.assert_allclose(state.lengths,
                                       inverse_kinematics(robot, robot.home_pose).lengths,
                                       atol=0.01)
        finally:
            rig.close()


def test_kill_9_during_a_recorded_session_leaves_the_chunks_written(tmp_path: Path) -> None:
    from replays.recorder import RecordingError, read_metadata, read_session

    port = free_udp_port()
    path = tmp_path / "killed.mcap"
    bridge = live(port, "--record", str(path))
    wait_for_line(bridge, "cablesim live: listening on")
    time.sleep(3.0)  # a chunk is finished at least once a second
    bridge.kill()
    bridge.communicate(timeout=30)
    assert bridge.returncode == -signal.SIGKILL
    with pytest.raises(RecordingError, match=r"killed\.mcap"):
        list(read_session(path))
    messages = list(read_session(path, allow_truncated=True))
    timing = [m for topic, _, m in messages if topic == "/loop/timing"]
    assert len(timing) >= 500, len(timing)  # ~1 s or more of ticks at 1 kHz
    ticks = np.array([m["t"] for m in timing])
    assert np.all(np.diff(ticks) > 0)
    assert read_metadata(path, allow_truncated=True)["cablesim"]["source"] == "live"
