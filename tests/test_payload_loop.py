"""The payload estimate in the loop (bridge.payload): on the pybullet plant, out of range,
without feedback, --payload, the CLI flags, and no recompilation when it is applied."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from numba.core import event

from bridge.fastpath import CompiledTick
from bridge.payload import PayloadMonitor
from bridge.supervisor import Mode, Supervisor
from cdpr.payload import plant_robot
from cdpr.robot import load
from cdpr.setpoint import SetpointGenerator
from replays.replay import run_packets
from tests.data.make_fixtures import T0, session_packets
from tests.test_live import ENV, ROOT
from washout.pipeline import Washout

ROBOT = load("vrms8")


def drive(mass: float | None, com: str | None, seconds: float = 0.8) -> dict:
    from bridge.decoders import make_decoder

    return run_packets(session_packets(seconds), ROBOT, decoder=make_decoder("native"),
                       t0=T0, t_end=T0 + seconds, plant=plant_robot(ROBOT, mass, com))


@pytest.mark.parametrize(("mass", "com"), [(60.0, "0.01,0.03,0.55"),
                                           (150.0, "-0.07,-0.02,0.55")])
def test_plant_payload_is_estimated_in_the_soft_start_and_used(mass: float, com: str
                                                                ) -> None:
    s = drive(mass, com)
    true_com = np.array([float(v) for v in com.split(",")])
    assert s["payload_source"] == "estimate"
    assert abs(s["payload_kg"] - mass) < 1.5
    assert np.abs(np.array(s["payload_com_m"])[:2] - true_com[:2]).max() < 0.01
    assert 0.0 < s["payload_sigma_kg"] < 1.5
    used = [e for e in s["events"] if e["reason"].startswith("payload estimate")]
    assert len(used) == 1 and used[0]["reason"].endswith("in use")
    assert ROBOT.tension_min.min() <= s["plant_tension_min_n"]
    assert s["plant_tension_max_n"] <= ROBOT.tension_max.max()


def test_out_of_range_payload_keeps_the_cabin_parked_with_one_event() -> None:
    s = drive(172.0, None, seconds=1.2)
    held = [e for e in s["events"] if e["reason"].startswith("payload out of range")]
    assert len(held) == 1
    found = re.fullmatch(r"payload out of range: (\d+) kg > 150 kg", held[0]["reason"])
    assert found and abs(int(found.group(1)) - 172) <= 2
    assert s["final_mode"] == "starting"
    assert s["payload_source"] == "estimate (refused)"
    # the cue never got more than the soft start's first 2 % of gain: parked at home
    assert s["max_pose_offset"] < 0.01
    assert not any(e["to"] == "running" for e in s["events"])


def test_applying_a_payload_compiles_nothing_and_changes_the_tensions() -> None:
    washout = Washout(ROBOT)
    setpoints = SetpointGenerator(ROBOT)
    tick = CompiledTick(washout, setpoints)
    gate = washout.limiter._gate
    monitor = PayloadMonitor(ROBOT, [setpoints, washout, washout.limiter], gate)
    home = np.zeros(18)
    home[:6] = ROBOT.home_pose

    def weight() -> float:
        assert gate.check(home)
        A = gate.rows[1:7]
        return float((A @ gate.rows[10])[2])

    from bridge.decoders import make_decoder

    packet = session_packets(0.1)[0]
    state = make_decoder("native").decode(packet.data, packet.t_recv)
    t = packet.t_recv
    washout.step(state, t, 0.5)  # the object path starts the washout
    assert tick.step(state, t + 1e-3, 0.5) is True
    tick.finish()
    before = weight()
    with event.install_recorder("numba:compile") as rec:
        monitor._use(ROBOT.with_payload(140.0, [0.0, 0.02, 0.55]), "estimate")
        after = weight()
        assert tick.step(state, t + 3e-3, 0.5) is True
        tick.finish()
    assert rec.buffer == []  # no kernel compiled when the payload changed
    assert before == pytest.approx(110.0 * 9.81, rel=1e-6)
    assert after == pytest.approx(140.0 * 9.81, rel=1e-6)
    assert setpoints.robot.mass == 140.0 and washout.robot.mass == 140.0


def run_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bridge", *args], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=timeout)


def test_rig_none_keeps_the_nominal_payload_and_payload_overrides() -> None:
    from tests.conftest import free_udp_port

    port = free_udp_port()
    out = run_cli("live", "--listen", f"udp://127.0.0.1:{port}", "--json", "--quiet",
                  "--duration", "1.0")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout.strip().splitlines()[-1])
    assert s["payload_kg"] == ROBOT.mass and s["payload_source"] == "nominal (no feedback)"
    assert s["payload_sigma_kg"] is None
    assert any(e["reason"].startswith("no rig feedback (tensions): nominal payload 110.0 kg")
               for e in s["events"])
    out = run_cli("live", "--listen", f"udp://127.0.0.1:{port}", "--json", "--quiet",
                  "--duration", "0.5", "--payload", "95")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout.strip().splitlines()[-1])
    assert s["payload_kg"] == 95.0 and s["payload_source"] == "override"


@pytest.mark.parametrize(("args", "message"), [
    (["--rig", "pybullet", "--plant-mass", "-3"], "--plant-mass must be within 0-1000 kg"),
    (["--rig", "pybullet", "--plant-mass", "nan"], "--plant-mass must be within"),
    (["--rig", "pybullet", "--plant-com", "0.1,0.2"], "--plant-com must be 3 finite"),
    (["--rig", "pybullet", "--plant-com", "a,b,c"], "--plant-com must be X,Y,Z"),
    (["--plant-mass", "90"], "--plant-mass/--plant-com need --rig pybullet"),
    (["--payload", "0"], "--payload must be a positive mass"),
])
def test_bad_payload_flags_are_one_line_exit_2(args: list[str], message: str) -> None:
    out = run_cli("live", "--duration", "1", *args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr


def test_replay_and_demo_refuse_bad_plant_flags() -> None:
    out = run_cli("replay", "tests/data/session_native.mcap", "--plant-mass", "0")
    assert out.returncode == 2 and "--plant-mass must be within" in out.stderr
    out = run_cli("demo", "--plant-com", "0,0,9")
    assert out.returncode == 2 and "--plant-com must be 3 finite" in out.stderr


def test_replay_report_summary_json_has_the_payload(tmp_path) -> None:
    out = run_cli("replay", "tests/data/session_native.mcap", "--plant-mass", "80",
                  "--plant-com=-0.03,0.02,0.55", "--report", str(tmp_path), "--json",
                  "--quiet", timeout=300.0)
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert abs(summary["payload_kg"] - 80.0) < 1.5
    assert abs(summary["payload_com_m"][1] - 0.02) < 0.01
    assert 0.0 < summary["payload_sigma_kg"] < 1.5
    printed = json.loads(out.stdout.strip().splitlines()[-1])
    assert printed["payload_kg"] == summary["payload_kg"]


def test_re_estimate_when_parked_at_home_after_the_cue_ran() -> None:
    """A new player in a pause: the monitor weighs again before the cue resumes (real
    plant states: one plant at 100 kg, then another at 130 kg)."""
    from replays.plant import CablePlant

    washout = Washout(ROBOT)
    setpoints = SetpointGenerator(ROBOT)
    gate = washout.limiter._gate
    monitor = PayloadMonitor(ROBOT, [setpoints, washout, washout.limiter], gate)
    supervisor = Supervisor()
    zero = np.zeros(3)
    home = setpoints.compute(0.0, ROBOT.home_position, ROBOT.home_rpy, zero, zero, zero, zero)

    def feed(plant: CablePlant, ticks: int, gain: float, t0: float) -> float:
        t = t0
        for _ in range(ticks):
            plant.step(home)
            t += 1e-3
            monitor.observe(t, supervisor, gain, plant.state(), None)
        return t

    first = CablePlant(ROBOT.with_payload(100.0, [-0.02, 0.01, 0.55]))
    t = feed(first, 400, 0.0, 0.0)  # starting, at home
    assert monitor.done and abs(monitor.mass - 100.0) < 1.5
    supervisor.mode = Mode.RUNNING
    t = feed(first, 50, 1.0, t)  # the cue runs: nothing taken
    assert monitor.done and abs(monitor.mass - 100.0) < 1.5
    supervisor.mode = Mode.PAUSED
    second = CablePlant(ROBOT.with_payload(130.0, [-0.03, -0.02, 0.55]))
    feed(second, 400, 0.0, t)
    assert monitor.done and abs(monitor.mass - 130.0) < 1.5
    assert abs(monitor.com[1] + 0.02) < 0.01
    assert gate.G[0] == monitor.mass and setpoints.robot.mass == monitor.mass
    again = [e.reason for e in supervisor.events if "again" in e.reason]
    assert len(again) == 1 and again[0].endswith("in use")
    first.close()
    second.close()
