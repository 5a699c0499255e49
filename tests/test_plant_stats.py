"""The plant-against-setpoint statistics: the streaming form agrees with the array form."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from replays.plant_stats import (
    ERROR_BIN_N,
    SLACK_THRESHOLD_N,
    StreamWatch,
    cable_rates,
    tension_error,
)

LO, HI = np.full(3, 40.0), np.full(3, 800.0)


def _watch(lengths: np.ndarray, sent: np.ndarray, plant: np.ndarray,
           period: float = 1e-3) -> StreamWatch:
    w = StreamWatch(LO, HI, period)
    for k in range(len(sent)):
        w.setpoint(lengths[k], sent[k])
        w.plant(plant[k])
    return w


@settings(max_examples=40, deadline=None)
@given(st.integers(3, 400), st.integers(0, 2**31 - 1), st.floats(0.1, 300.0))
def test_stream_and_arrays_agree(n: int, seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    sent = rng.uniform(40.0, 800.0, (n, 3))
    plant = np.clip(sent + rng.normal(0.0, scale, (n, 3)), 0.0, None)
    lengths = 3.0 + np.cumsum(rng.normal(0.0, 1e-4, (n, 3)), axis=0)
    w = _watch(lengths, sent, plant)
    got, want = w.error(), tension_error(plant, sent)
    assert got["rms"] == pytest.approx(want["rms"], rel=1e-9)
    assert got["max"] == pytest.approx(want["max"], rel=1e-12)
    # the histogram's p99 is the upper edge of the exact p99's bin (capped at the max)
    assert want["p99"] - 1e-9 <= got["p99"] <= want["p99"] + ERROR_BIN_N + 1e-9
    speed, accel = cable_rates(lengths, 1e-3)
    s = w.summary()
    assert s["cable_speed_max"] == pytest.approx(speed, rel=1e-9)
    assert s["cable_accel_max"] == pytest.approx(accel, rel=1e-6)
    assert s["plant_slack_ticks"] == int(np.sum(plant.min(axis=1) <= SLACK_THRESHOLD_N))
    assert s["plant_below_min_ticks"] == int(np.sum(np.any(plant < 40.0, axis=1)))
    assert s["plant_above_max_ticks"] == int(np.sum(np.any(plant > 800.0, axis=1)))
    assert s["plant_tension_min_n"] == plant.min() and s["plant_tension_max_n"] == plant.max()


def test_known_values() -> None:
    """A 1 m/s ramp then a stop: speed 1 m/s, acceleration 1 m/s / 1 ms; errors 3-4-5."""
    lengths = np.array([[0.0] * 3, [1e-3] * 3, [2e-3] * 3, [2e-3] * 3])
    sent = np.full((4, 3), 100.0)
    plant = sent + np.array([[3.0, 0.0, 0.0], [-4.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                             [0.0, -100.0 + 0.5, 0.0]])
    w = _watch(lengths, sent, plant)
    s = w.summary()
    assert s["cable_speed_max"] == pytest.approx(1.0)
    assert s["cable_accel_max"] == pytest.approx(1000.0)
    assert s["plant_slack_ticks"] == 1 and s["plant_below_min_ticks"] == 1
    err = s["plant_tension_error_n"]
    assert err["max"] == pytest.approx(99.5)
    assert err["rms"] == pytest.approx(np.sqrt((9 + 16 + 99.5 ** 2) / 12))


def test_nothing_seen_is_none() -> None:
    s = StreamWatch(LO, HI, 1e-3).summary()
    assert s["plant_tension_error_n"] == {"rms": None, "p99": None, "max": None}
    assert s["plant_slack_ticks"] is None and s["cable_speed_max"] == 0.0
