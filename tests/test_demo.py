"""``cablesim demo`` end to end, as ``make demo`` runs it (a short drive): real processes,
real UDP, the pybullet plant, an MCAP file read back, the report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parent.parent


def test_demo_runs_the_whole_system_and_reports(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "bridge", "demo", "--seconds", "3",
                           "--out", str(tmp_path)], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    demo = tmp_path / "demo"
    assert "Foxglove" in proc.stdout and str(demo / "session.mcap") in proc.stdout
    summary = json.loads((demo / "report" / "summary.json").read_text())
    assert summary["slack_events"] == 0
    assert summary["tracking_rms_m"] is not None and summary["tracking_rms_m"] < 5e-3
    assert 40.0 <= summary["tension_min_n"] <= summary["tension_max_n"] <= 800.0
    assert summary["duration_s"] > 3.0
    for png in ("pose", "tensions", "lengths", "cueing", "timing"):
        assert (demo / "report" / f"{png}.png").stat().st_size > 10_000
    with open(demo / "session.mcap", "rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert {"/game/raw", "/vehicle/state", "/washout/target", "/cdpr/setpoint", "/rig/state",
            "/loop/timing", "/events", "/tf/platform", "/tf/plant", "/scene/rig"} <= topics
    assert metadata["cablesim"]["rig"] == "pybullet"
    assert metadata["cablesim"]["source"] == "live"
