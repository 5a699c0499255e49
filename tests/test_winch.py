"""Winch drives (replays/winch.py): seed 000 Sect. 5 model, loops and step responses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from replays.winch import (
    WINCH_DAMPING,
    DoubleLoopGains,
    DoubleLoopWinch,
    DriveUnit,
    ServoWinch,
    integral_separation,
    make_drive,
    overshoot_and_settling,
    position_loop_margin,
    speed_gain_scale,
    speed_loop_margin,
    step_response,
)

PAPER_OVERSHOOT = math.exp(-math.pi * WINCH_DAMPING / math.sqrt(1.0 - WINCH_DAMPING**2))
"""Step overshoot of seed 000's speed-loop channel, Eq. (36) (1.6 %)."""
LOAD = 400.0  # N, a mid-range cable tension of vrms8


def test_table2_gives_eq36() -> None:
    unit = DriveUnit()
    # G_v(s) = K / (s^2 + a1 s + a0): read the coefficients back from the transfer function
    g0 = unit.speed_transfer(0.0)
    lead = unit.inertia * unit.inductance
    a0 = (unit.damping * unit.resistance + unit.emf_constant * unit.torque_constant) / lead
    a1 = (unit.inertia * unit.resistance + unit.damping * unit.inductance) / lead
    k = unit.torque_constant * unit.screw_ratio / lead
    assert a0 == pytest.approx(4004.0, rel=1e-3)
    assert a1 == pytest.approx(100.6, rel=1e-3)
    assert k == pytest.approx(59.51, rel=2e-3)
    assert g0.real == pytest.approx(k / a0, rel=1e-12)
    assert unit.screw_ratio == pytest.approx(0.02 / (2.0 * math.pi), rel=2e-3)  # K_s = P/2pi


def test_speed_loop_reproduces_paper_crossover_and_margin() -> None:
    unit, gains = DriveUnit(), DoubleLoopGains()
    wc, pm = speed_loop_margin(unit, gains)
    print(f"\nspeed loop: K_u {speed_gain_scale(unit, gains):.0f}, w_c {wc:.2f} rad/s, "
          f"PM {pm:.2f} deg (paper 57.6, 66.6)")
    assert wc == pytest.approx(57.6, rel=5e-3)
    assert pm == pytest.approx(66.6, abs=0.5)


def test_position_loop_margin_and_bandwidth_rule() -> None:
    unit, gains = DriveUnit(), DoubleLoopGains()
    wc, pm = position_loop_margin(unit, gains)
    print(f"\nposition loop: w_c {wc:.2f} rad/s, PM {pm:.1f} deg")
    assert pm > 60.0
    assert wc <= 93.3 / 4.5  # ~1/5 of the closed speed loop's bandwidth (Sect. 5 rule)


@given(st.floats(-5e-3, 5e-3))
def test_integral_separation_eq39(e: float) -> None:
    g = DoubleLoopGains()
    f = integral_separation(e, g.eps1, g.eps2)
    assert 0.0 <= f <= 1.0
    a = abs(e)
    if a <= g.eps1:
        assert f == 1.0
    elif a > g.eps1 + g.eps2:
        assert f == 0.0
    else:
        assert f == pytest.approx((g.eps2 - a + g.eps1) / g.eps2)
    # continuous and non-increasing in |e|
    assert integral_separation(a + 1e-6, g.eps1, g.eps2) <= f + 1e-12
    assert abs(integral_separation(a + 1e-9, g.eps1, g.eps2) - f) < 1e-5


def _double(n: int = 8) -> DoubleLoopWinch:
    return DoubleLoopWinch([2.0] * n, 1e-3, [LOAD] * n)


def test_double_loop_rests_under_load() -> None:
    drive = _double()
    for _ in range(2000):
        drive.step([2.0] * 8, [0.0] * 8, [LOAD] * 8)
    assert max(abs(x - 2.0) for x in drive.lengths) < 1e-9
    # the motor holds the tension: C_m i = -K_s F
    unit = drive.unit
    assert drive.current[0] == pytest.approx(-unit.screw_ratio * LOAD / unit.torque_constant)


def test_double_loop_step_response() -> None:
    t, y = step_response(_double(), 0.010, 1.5, LOAD)
    overshoot, settling = overshoot_and_settling(t, y, 0.010)
    ts, ys = step_response(_double(), 0.0005, 2.0, LOAD)
    small_os, _ = overshoot_and_settling(ts, ys, 0.0005)
    print(f"\ndouble loop 10 mm: overshoot {overshoot * 100:.2f} % (Eq. (36) "
          f"{PAPER_OVERSHOOT * 100:.2f} %), 2 % settling {settling * 1e3:.0f} ms; 0.5 mm: "
          f"overshoot {small_os * 100:.1f} %, final {ys[-1] / 0.0005:.4f}")
    assert overshoot <= PAPER_OVERSHOOT
    assert settling < 0.3
    assert small_os < 0.08  # inside the integral band the position integral acts fully
    assert abs(ys[-1] / 0.0005 - 1.0) < 0.02


def test_double_loop_voltage_saturates_and_rejects_load_step() -> None:
    drive = _double()
    peak_u, peak_v = 0.0, 0.0
    cmd = [3.0] + [2.0] * 7  # a 1 m step: the 48 V limit must hold
    for _ in range(3000):
        drive.step(cmd, [0.0] * 8, [LOAD] * 8)
        peak_u = max(peak_u, abs(drive.voltage[0]))
        peak_v = max(peak_v, abs(drive.rates[0]))
    unit = drive.unit
    no_load = unit.voltage / unit.emf_constant * unit.screw_ratio  # 0.72 m/s
    assert peak_u == pytest.approx(unit.voltage)
    assert peak_v < 1.1 * no_load
    assert abs(drive.lengths[0] - 3.0) < 1e-4
    # load step 400 -> 600 N: the speed loop's integral takes it up
    drive = _double()
    dev = []
    for _ in range(2000):
        drive.step([2.0] * 8, [0.0] * 8, [LOAD + 200.0] * 8)
        dev.append(drive.lengths[0] - 2.0)
    print(f"\nload step +200 N: peak {max(map(abs, dev)) * 1e3:.3f} mm, after 2 s "
          f"{dev[-1] * 1e6:.2f} um")
    assert max(map(abs, dev)) < 1e-3
    assert abs(dev[-1]) < 2e-5


def test_double_loop_tracks_sine_with_feed_forward() -> None:
    def rms(gains: DoubleLoopGains) -> float:
        drive = DoubleLoopWinch([2.0], 1e-3, [LOAD], gains=gains)
        w, a, err = 2.0 * math.pi, 0.05, []
        for k in range(3000):
            t = k * 1e-3
            drive.step([2.0 + a * math.sin(w * t)], [a * w * math.cos(w * t)], [LOAD])
            err.append(drive.lengths[0] - 2.0 - a * math.sin(w * t))
        return float(np.sqrt(np.mean(np.square(err[1000:]))))

    with_ff = rms(DoubleLoopGains())
    no_lead = rms(DoubleLoopGains(lag_lead=0.0))
    no_ff = rms(DoubleLoopGains(velocity_feed_forward=False))
    print(f"\n1 Hz 5 cm cable sine: RMS {with_ff * 1e3:.2f} mm (no lag lead "
          f"{no_lead * 1e3:.2f}, no feed-forward {no_ff * 1e3:.2f})")
    assert with_ff < 1.5e-3
    assert with_ff < no_lead < no_ff


def test_servo_step_overshoot_is_eq36() -> None:
    drive = ServoWinch([1.0, 1.0], 1e-3)
    t, y = step_response(drive, 0.01, 0.4)
    overshoot, settling = overshoot_and_settling(t, y, 0.01)
    assert overshoot == pytest.approx(PAPER_OVERSHOOT, abs=2e-3)
    assert settling < 0.1


def test_make_drive() -> None:
    assert isinstance(make_drive("servo", [1.0], 1e-3, [0.0]), ServoWinch)
    assert isinstance(make_drive("double-loop", [1.0], 1e-3, [100.0]), DoubleLoopWinch)
    with pytest.raises(ValueError, match="drive"):
        make_drive("stepper", [1.0], 1e-3, [0.0])
