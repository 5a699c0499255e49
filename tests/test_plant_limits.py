"""Safe in physics: the plant's tensions stay inside the robot's limits on the shared
captures, for each drive (DESIGN.md "The setpoint stream": margins that make that true
belong to the robot file).

Short segments here (5 s, the live pipeline into the pybullet plant); the full captures
run in ``make bench`` (``python -m tools.tension_bench``). The DiRT segment holds the
stage's hardest tension swing of its first minute (34-39 s: before the stretch-rate
feed-forward and the margin, the servo drive's plant went slack there, 0 N).
"""

from __future__ import annotations

import math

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


PAYLOAD_CASES = {
    # true payload (kg), --plant-com (m, F_p; None: the file's), DiRT window (start, s),
    # and the plant's measured tension range there (N): min, max
    "heavy-150kg-com-5cm": (150.0, "0.02,0.05,0.55", 10.0, 25.0, (177.5, 738.6)),
    "light-60kg": (60.0, None, 122.0, 10.0, (87.0, 598.6)),
}
"""Issue 18's second aim on the stage's hardest windows for each payload. Without the
tension rate bound and the brake band (main before them; rate inf, band 0 here) the servo
drive's plant went to 53..849 N (91 ticks above 800 N) at 150 kg with the com 5 cm off,
and to 11 N (18 ticks below 40 N) at 60 kg: the distribution's tensions jumped (up to
264 N in one tick) where the feasible tension set got thin, and the limiter's back-off
stopped the pose within a tick. vrms8's 8000 N/s and 40 N gave 125..868 N (18 ticks
above) and 6 N (21 below). The set got thin from the accelerations (the static margin at
the same poses stayed ~150 N), where the brake to rest needs more of them: with the
limiter's ease first (accelerations to zero at the jerk limit, velocity kept) the plant
stays at 109.9..749.3 N and 87.0..598.6 N; with its payload-aware jerk as well (the
translational jerk limits x (110 / 150)^3 at 150 kg) at 177.5..738.6 N at 150 kg
(measured; the last entry of each case)."""


def _payload_run(vrms8: Robot, case: str, **gate: float) -> dict:
    import dataclasses

    from cdpr.payload import plant_robot

    shared_data(FILES["dirt"])
    robot = dataclasses.replace(vrms8, **gate) if gate else vrms8
    mass, com, start, seconds, _ = PAYLOAD_CASES[case]
    row = run_one(robot, "dirt", "servo", start, seconds, plant=plant_robot(robot, mass, com))
    assert row["seconds"] >= seconds - 0.1
    assert row["payload_kg"] == pytest.approx(mass, abs=1.5)  # the estimate is in use
    assert row["setpoint_tension_min_n"] >= float(robot.planning_tension_min.min()) - 1e-6
    assert row["setpoint_tension_max_n"] <= float(robot.planning_tension_max.max()) + 1e-6
    assert row["slack_ticks"] == 0, row
    return row


def _before_the_ease(monkeypatch: pytest.MonkeyPatch) -> None:
    """The limiter as it was before the ease: its ease never admissible (the brake to rest
    first) and the file's jerk limits at every payload."""
    from washout.limiter import SafetyLimiter

    monkeypatch.setattr(SafetyLimiter, "_ease", lambda self, n_sub, h: -1)
    monkeypatch.setattr("washout.limiter.PAYLOAD_JERK", 0.0)


def test_the_brake_band_and_rate_bound_cut_the_heavy_payloads_excursions(
        vrms8: Robot, monkeypatch: pytest.MonkeyPatch) -> None:
    """150 kg, com 5 cm off, DiRT 10-35 s, the limiter before the ease: above 800 N on 91
    ticks (to 849 N) without the gate's rate bound and brake band, on at most 25 (to
    < 880 N) with vrms8's."""
    _before_the_ease(monkeypatch)
    case = "heavy-150kg-com-5cm"
    before = _payload_run(vrms8, case, tension_max_rate=math.inf, tension_brake_band=0.0)
    after = _payload_run(vrms8, case)
    assert before["above_max_ticks"] >= 60, before  # the window is hard (not vacuous)
    assert after["above_max_ticks"] <= 25 and after["plant_tension_max_n"] < 880.0, after
    assert after["below_min_ticks"] == 0
    assert after["limits"].get("feasibility", 0) > before["limits"].get("feasibility", 0)


@pytest.mark.parametrize("case", sorted(PAYLOAD_CASES))
def test_plant_tensions_inside_the_limits_at_the_payload_extremes(vrms8: Robot,
                                                                   case: str) -> None:
    """The aim: inside [40, 800] N at 150 kg (com 5 cm off) and 60 kg, no slack, with
    the room the measured range leaves (10 N of slack for a rerun's round-off)."""
    row = _payload_run(vrms8, case)
    lo, hi = float(vrms8.tension_min.min()), float(vrms8.tension_max.max())
    measured_lo, measured_hi = PAYLOAD_CASES[case][4]
    assert row["below_min_ticks"] == 0 and row["above_max_ticks"] == 0, row
    assert lo <= row["plant_tension_min_n"] and row["plant_tension_max_n"] <= hi, row
    assert row["plant_tension_min_n"] >= measured_lo - 10.0, row
    assert row["plant_tension_max_n"] <= measured_hi + 10.0, row


def test_without_the_ease_the_heavy_payload_leaves_the_limits(
        vrms8: Robot, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same 150 kg window with the limiter before the ease (:func:`_before_the_ease`):
    the plant goes above 800 N (measured 18 ticks, 868 N), so the window holds what the
    ease fixes (the test above is not vacuous)."""
    _before_the_ease(monkeypatch)
    row = _payload_run(vrms8, "heavy-150kg-com-5cm")
    assert row["above_max_ticks"] >= 5 and row["plant_tension_max_n"] > 820.0, row
