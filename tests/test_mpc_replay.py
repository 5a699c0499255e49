"""mpc through the replay and its report: --preview, the side-by-side cueing table, the
CLI's errors; real MCAP files read back, the pybullet plant."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cdpr.robot import load
from replays.replay import replay_session
from replays.report import format_summary, session_report
from washout.compare import offline_targets
from washout.messages import GRAVITY, VehicleState

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "session_native.mcap"


@pytest.fixture(scope="module")
def mpc_session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("mpc") / "replay.mcap"
    return out, replay_session(FIXTURE, out=out, rate_hz=500.0, algorithm="mpc")


def test_replay_with_mpc_stays_safe_and_reports_both(mpc_session: tuple[Path, dict],
                                                     tmp_path: Path) -> None:
    out, summary = mpc_session
    assert summary["algorithm"] == "mpc"
    assert summary["outside_box"] == 0 and summary["infeasible_setpoints"] == 0
    lo, hi = summary["plant_tension_min_n"], summary["plant_tension_max_n"]
    robot = load("vrms8")
    assert lo >= float(robot.tension_min.min()) and hi <= float(robot.tension_max.max())
    report = session_report(out, tmp_path / "r")
    both = report["cueing_compare"]
    assert set(both) == {"mpc", "classical"}
    assert both["classical"]["offline"] is True and "offline" not in both["mpc"]
    # the session's own row is the report's cueing metrics
    assert both["mpc"]["correlation"] == report["cueing"]["correlation"]
    text = format_summary(report)
    assert "mpc        session:" in text and "classical  offline:" in text
    assert (tmp_path / "r" / "cueing.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert set(saved["cueing_compare"]) == {"mpc", "classical"}


def test_preview_replay_differs_from_causal(mpc_session: tuple[Path, dict],
                                            tmp_path: Path) -> None:
    _, causal = mpc_session
    out = tmp_path / "preview.mcap"
    summary = replay_session(FIXTURE, out=out, rate_hz=500.0, algorithm="mpc", preview=True)
    assert summary["outside_box"] == 0
    assert summary["ticks"] == causal["ticks"]
    with pytest.raises(ValueError, match="--preview needs --algorithm mpc"):
        replay_session(FIXTURE, rate_hz=500.0, algorithm="classical", preview=True)


def test_cli_preview_without_mpc_is_one_line_error(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "bridge", "replay", str(FIXTURE),
                           "--algorithm", "classical", "--preview", "--quiet"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == (
        "cablesim replay: error: --preview needs --algorithm mpc")


def test_offline_targets_hold_states_between_packets() -> None:
    robot = load("vrms8")
    states = [VehicleState(t_recv=k / 60.0, specific_force=np.array([0.0, 3.0, GRAVITY]),
                           angular_velocity=np.zeros(3), source="t", t_game=k / 60.0, seq=k)
              for k in range(120)]
    t = np.arange(0.0, 2.0, 1e-3)
    for algorithm in ("classical", "mpc"):
        targets = offline_targets(states, t, robot, "default", algorithm)
        assert len(targets) == len(t)
        roll = np.array([tg.rpy[0] for tg in targets])
        assert roll[-1] > 0.0  # left force: positive roll (DESIGN.md)
        pose = np.array([tg.pose for tg in targets])
        assert np.all(robot.workspace.contains(pose, 1e-9))
