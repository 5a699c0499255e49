"""The ``cablesim`` command line: JSON contracts of DESIGN.md and one-line errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.cli import main
from cdpr.kinematics import inverse_kinematics
from cdpr.robot import load

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """The real command line in its own process (``python -m bridge``)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "bridge", *args], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=120, check=False)


def test_ik_json_contract() -> None:
    proc = run_cli("ik", "--pose", "0.1,0,1.0,10,0,5", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {"lengths", "structure_matrix", "clearance"}
    robot = load("vrms8")
    pose = np.array([0.1, 0, 1.0, np.radians(10), 0, np.radians(5)])
    assert np.allclose(out["lengths"], inverse_kinematics(robot, pose).lengths, atol=1e-12)
    assert np.array(out["structure_matrix"]).shape == (6, 8)
    # the clearances of issue 19 (m), the same numbers as cdpr.interference
    from cdpr.interference import clearances

    c = clearances(robot, pose[None, :])
    clear = out["clearance"]
    assert np.allclose(clear["cable_cabin"], c.cabin[0], atol=1e-12)
    assert np.array(clear["cable_cable"]).shape == (8, 8)
    assert clear["min_cable_cable"] == pytest.approx(float(c.min_cable[0]), abs=1e-12)
    assert clear["interference_free"] is True
    assert clear["min_cable_cabin"] >= clear["required_cable_cabin"] == 0.02


def test_fk_json_inverts_ik(capsys: pytest.CaptureFixture[str]) -> None:
    robot = load("vrms8")
    pose = np.array([0.2, -0.1, 1.1, 0.2, -0.1, 0.05])
    lengths = ",".join(f"{v:.15f}" for v in inverse_kinematics(robot, pose).lengths)
    assert main(["fk", "--lengths", lengths, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"position", "rpy", "iterations", "residual"}
    assert np.allclose(out["position"], pose[:3], atol=1e-9)
    assert np.allclose(out["rpy"], pose[3:], atol=1e-9)
    assert out["iterations"] >= 1 and out["residual"] < 1e-9


@pytest.mark.parametrize("method", ["qp", "lp", "closed-form", "improved-closed-form"])
def test_tensions_json_contract(method: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tensions", "--pose", "0,0,1.0,0,0,0", "--method", method, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"tensions", "feasible", "method", "residual"}
    assert out["method"] == method and out["feasible"] is True
    tensions = np.array(out["tensions"])
    assert np.all((tensions >= 40.0) & (tensions <= 800.0))
    assert out["residual"] < 1e-3


def test_tensions_with_wrench_and_planar(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tensions", "--robot", "planar4", "--pose", "0.1,0.05,10",
                 "--wrench", "0,24.5,0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["tensions"]) == 4 and out["feasible"] is True


def test_pose_far_outside_frame_is_infeasible_not_a_crash(
        capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["tensions", "--pose", "40,0,1.0,0,0,0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["feasible"] is False
    assert np.all((np.array(out["tensions"]) >= 40.0) & (np.array(out["tensions"]) <= 800.0))
    assert out["residual"] > 1.0


@pytest.mark.parametrize(("args", "needle"), [
    (["ik", "--pose", "0,0,1"], "expected 6 numbers"),
    (["ik", "--pose", "0,0,1,a,0,0"], "comma-separated numbers"),
    (["ik", "--pose", "0,0,nan,0,0,0"], "finite"),
    (["ik", "--robot", "nope", "--pose", "0,0,1,0,0,0"], "no such robot file"),
    (["fk", "--lengths", "1,2,3"], "expected 8 numbers"),
    (["fk", "--lengths", "50,50,50,50,50,50,50,50"], "forward kinematics"),
])
def test_bad_input_is_one_line_on_stderr(args: list[str], needle: str) -> None:
    proc = run_cli(*args)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_workspace_json_and_plot(tmp_path: Path) -> None:
    plot = tmp_path / "ws.png"
    proc = run_cli("workspace", "--robot", "planar4", "--plot", str(plot), "--json")
    assert proc.returncode in (0, 1), proc.stderr
    out = json.loads(proc.stdout)
    assert 0.0 <= out["feasible_fraction"] <= 1.0
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
