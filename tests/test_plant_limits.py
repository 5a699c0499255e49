"""Safe in physics: the plant's tensions stay inside the robot's limits on the shared
captures, for each drive (DESIGN.md "The setpoint stream": margins that make that true
belong to the robot file).

Short segments here (5 s, the live pipeline into the pybullet plant); the full captures
run in ``make bench`` (``python -m tools.tension_bench``). The DiRT segment holds the
stage's hardest tension swing of its first minute (34-39 s: before the stretch-rate
feed-forward and the margin, the servo drive's plant went slack there, 0 N).
"""

from __future__ import annotations

import pytest

from cdpr.robot import Robot
from replays.plant import DRIVES
from tests.conftest import shared_data
from tools.tension_bench import run_one

SEGMENTS = {"dirt": 34.0, "f1": 6.0, "synthetic": 10.0}
"""Start of each capture's 5 s segment, s."""
FILES = {"dirt": "telemetry/dr2_noorinbee_descent.npz", "f1": "telemetry/f1_24_full_lap.bin"}

OFFERED = tuple(d for d in DRIVES if d != "double-loop")
"""The drives the plant offers for vrms8: double-loop (seed 000's motor) is refused on it,
too slow for its cables (test_double_loop_is_refused_for_vrms8)."""
CASES = [pytest.param(capture, drive, id=f"{capture}-{drive}")
         for capture in SEGMENTS for drive in OFFERED]


def test_double_loop_is_refused_for_vrms8(vrms8: Robot) -> None:
    with pytest.raises(ValueError, match=r"double-loop.*cable speed.*max_speed"):
        run_one(vrms8, "synthetic", "double-loop", SEGMENTS["synthetic"], 1.0)


@pytest.mark.parametrize(("capture", "drive"), CASES)
def test_plant_tensions_inside_the_limits(vrms8: Robot, capture: str, drive: str) -> None:
    if capture in FILES:
        shared_data(FILES[capture])
    row = run_one(vrms8, capture, drive, SEGMENTS[capture], 5.0)
    assert row["seconds"] >= 4.9  # the whole segment ran (no park on a gap)
    lo, hi = float(vrms8.tension_min.min()), float(vrms8.tension_max.max())
    assert row["slack_ticks"] == 0, row
    assert row["below_min_ticks"] == 0 and row["above_max_ticks"] == 0, row
    assert lo <= row["plant_tension_min_n"] and row["plant_tension_max_n"] <= hi, row
    # the setpoints keep the margin; the plant's excursion beyond them is the drive's error
    assert row["setpoint_tension_min_n"] >= lo + vrms8.tension_margin - 1e-6
    assert row["setpoint_tension_max_n"] <= hi - vrms8.tension_margin + 1e-6
    assert row["error_max_n"] is not None and row["error_rms_n"] <= row["error_max_n"]
