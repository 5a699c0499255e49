"""What the plant did against what it was told: tension error, slack, cable rates.

Two forms of the same statistics (the replay summary and the report's ``summary.json``
must agree): :class:`StreamWatch` accumulates them tick by tick in bounded memory (a
replay may run for hours), :func:`stream_stats` computes them from whole arrays (the
report reads them back from the MCAP). Definitions, per cable i and tick k:

* tension error ``e_ik = T_plant,ik - T_setpoint,ik`` (N): the plant's simulated tension
  after tick k's setpoint was applied, minus that setpoint's feed-forward tension;
  ``rms`` over all cables and ticks, ``p99`` and ``max`` of ``|e|``;
* slack tick: some plant tension <= :data:`SLACK_THRESHOLD_N`; below/above: some plant
  tension outside the robot's ``[tension.min, tension.max]``;
* cable speed ``(l_k - l_{k-1}) / T`` and acceleration ``(l_k - 2 l_{k-1} + l_{k-2}) /
  T^2`` of consecutive ``/cdpr/setpoint`` lengths on the nominal period T (the stream
  contract of DESIGN.md "The setpoint stream"), maxima over cables and ticks (m/s, m/s^2).

``p99`` is the nearest-rank percentile (the ceil(0.99 N)-th smallest ``|e|``): exact in
the array form, the upper edge of its :data:`ERROR_BIN_N` bin (capped at the max) in
the streaming form's histogram.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

SLACK_THRESHOLD_N = 1.0
"""A plant tension at or below this (N) is a slack cable (replays.report uses the same)."""
SHAPER_LIMIT = "cable-rate"
"""The ``limited`` name of the final per-cable rate shaper (DESIGN.md "The setpoint
stream"): ``shaper_actions`` counts the targets that carry it."""
ERROR_BIN_N = 0.25
"""Bin width of the streaming |tension error| histogram, N."""
ERROR_BINS = 40_000
"""Histogram bins (0 .. 10 kN; larger errors go to the last bin, the max stays exact)."""


def tension_error_summary(rms: float | None, p99: float | None, top: float | None
                          ) -> dict[str, float | None]:
    """The ``plant_tension_error_n`` entry: ``{"rms", "p99", "max"}`` (N, None if no data)."""
    return {"rms": rms, "p99": p99, "max": top}


class StreamWatch:
    """Tick-by-tick accumulation of the module's statistics (bounded memory).

    Parameters
    ----------
    tension_min, tension_max : array_like (m,), the robot's limits, N.
    period : float, the nominal loop period T, s.
    """

    def __init__(self, tension_min: ArrayLike, tension_max: ArrayLike, period: float
                 ) -> None:
        self._lo = [float(x) for x in np.asarray(tension_min, dtype=float)]
        self._hi = [float(x) for x in np.asarray(tension_max, dtype=float)]
        self.period = float(period)
        self._hist = np.zeros(ERROR_BINS, dtype=np.int64)
        self._sq = 0.0
        self._n = 0
        self._max_err = 0.0
        self.low, self.high, self.count = math.inf, -math.inf, 0
        self.slack_ticks = self.below_min_ticks = self.above_max_ticks = 0
        self.speed_max = self.accel_max = 0.0
        self._l1: list[float] | None = None  # lengths of the last two setpoints
        self._l2: list[float] | None = None
        self._sent: list[float] | None = None  # tensions of the setpoint last sent

    def setpoint(self, lengths: ArrayLike, tensions: ArrayLike) -> None:
        """A setpoint was sent: its lengths (m) and feed-forward tensions (N)."""
        l0 = [float(x) for x in np.asarray(lengths, dtype=float)]
        self._sent = [float(x) for x in np.asarray(tensions, dtype=float)]
        inv = 1.0 / self.period
        l1, l2 = self._l1, self._l2
        if l1 is not None and len(l1) == len(l0):
            v = max(abs(a - b) for a, b in zip(l0, l1, strict=True)) * inv
            self.speed_max = max(self.speed_max, v)
            if l2 is not None and len(l2) == len(l0):
                a = max(abs(x - 2.0 * y + z) for x, y, z in zip(l0, l1, l2, strict=True))
                self.accel_max = max(self.accel_max, a * inv * inv)
        self._l2, self._l1 = l1, l0

    def plant(self, tensions: ArrayLike) -> None:
        """The plant's tensions (N) after the last setpoint."""
        t = [float(x) for x in np.asarray(tensions, dtype=float)]
        if not t:
            return
        self.count += 1
        self.low, self.high = min(self.low, min(t)), max(self.high, max(t))
        if min(t) <= SLACK_THRESHOLD_N:
            self.slack_ticks += 1
        if any(x < lo - 1e-9 for x, lo in zip(t, self._lo, strict=False)):
            self.below_min_ticks += 1
        if any(x > hi + 1e-9 for x, hi in zip(t, self._hi, strict=False)):
            self.above_max_ticks += 1
        sent = self._sent
        if sent is None or len(sent) != len(t):
            return
        hist, last = self._hist, ERROR_BINS - 1
        for x, s in zip(t, sent, strict=True):
            e = x - s
            if not math.isfinite(e):
                continue
            a = -e if e < 0.0 else e
            self._sq += e * e
            self._n += 1
            if a > self._max_err:
                self._max_err = a
            k = int(a / ERROR_BIN_N)
            hist[k if k < last else last] += 1

    def error(self) -> dict[str, float | None]:
        """``plant_tension_error_n``: rms, p99 (upper edge of its bin, capped at the max)
        and max of the tension error, N."""
        if self._n == 0:
            return tension_error_summary(None, None, None)
        cum = np.cumsum(self._hist)
        k = int(np.searchsorted(cum, math.ceil(0.99 * self._n)))
        p99 = min((k + 1) * ERROR_BIN_N, self._max_err)
        return tension_error_summary(math.sqrt(self._sq / self._n), p99, self._max_err)

    def summary(self) -> dict[str, Any]:
        """The replay summary's keys (SI units; None where nothing was seen)."""
        seen = self.count > 0
        return {
            "plant_tension_min_n": self.low if seen else None,
            "plant_tension_max_n": self.high if seen else None,
            "plant_tension_error_n": self.error(),
            "plant_slack_ticks": self.slack_ticks if seen else None,
            "plant_below_min_ticks": self.below_min_ticks if seen else None,
            "plant_above_max_ticks": self.above_max_ticks if seen else None,
            "cable_speed_max": self.speed_max,
            "cable_accel_max": self.accel_max,
        }


def tension_error(plant: ArrayLike, setpoint: ArrayLike) -> dict[str, float | None]:
    """``plant_tension_error_n`` of (N, m) plant and setpoint tensions of the same ticks
    (rms, nearest-rank p99, max of |T_plant - T_setpoint|, N; NaN entries are ignored)."""
    e = np.asarray(plant, dtype=float) - np.asarray(setpoint, dtype=float)
    e = np.abs(e[np.isfinite(e)])
    if not e.size:
        return tension_error_summary(None, None, None)
    return tension_error_summary(float(np.sqrt(np.mean(e * e))),
                                 float(np.percentile(e, 99, method="inverted_cdf")),
                                 float(e.max()))


def cable_rates(lengths: ArrayLike, period: float) -> tuple[float, float]:
    """(speed max m/s, acceleration max m/s^2) of consecutive setpoint lengths (N, m) on
    the nominal period (s): first and second differences over T and T^2."""
    x = np.asarray(lengths, dtype=float)
    if x.ndim != 2 or x.shape[0] < 2:
        return 0.0, 0.0
    v = np.diff(x, axis=0) / period
    speed = float(np.nanmax(np.abs(v))) if np.isfinite(v).any() else 0.0
    if x.shape[0] < 3:
        return speed, 0.0
    a = np.diff(x, n=2, axis=0) / (period * period)
    return speed, float(np.nanmax(np.abs(a))) if np.isfinite(a).any() else 0.0
