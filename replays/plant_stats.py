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

from cdpr.jit import kernel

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


# StreamWatch accumulators (one float64 array, so that one compiled call updates them)
(_SQ, _N, _MAX_ERR, _LOW, _HIGH, _COUNT, _SLACK, _BELOW, _ABOVE, _SPEED, _ACCEL, _HAVE_L1,
 _HAVE_L2, _HAVE_SENT) = range(14)
HAVE_L1, HAVE_L2, HAVE_SENT = _HAVE_L1, _HAVE_L2, _HAVE_SENT
"""The rate-history flags of the accumulators (a caller's kernel resets them)."""


@kernel
def watch_setpoint(acc: FloatArray, rows: FloatArray, inv: float) -> None:
    """A setpoint (rows[0] lengths, rows[3] tensions, staged): the speed and acceleration
    maxima against the previous two (rows 1, 2), then shift them. Python's max semantics
    (a later value replaces only when greater), as the interpreted form had."""
    m = rows.shape[1]
    if acc[_HAVE_L1] > 0.0:
        v = abs(rows[0, 0] - rows[1, 0])
        for i in range(1, m):
            x = abs(rows[0, i] - rows[1, i])
            if x > v:
                v = x
        v = v * inv
        if v > acc[_SPEED]:
            acc[_SPEED] = v
        if acc[_HAVE_L2] > 0.0:
            a = abs(rows[0, 0] - 2.0 * rows[1, 0] + rows[2, 0])
            for i in range(1, m):
                x = abs(rows[0, i] - 2.0 * rows[1, i] + rows[2, i])
                if x > a:
                    a = x
            a = a * inv * inv
            if a > acc[_ACCEL]:
                acc[_ACCEL] = a
    acc[_HAVE_L2] = acc[_HAVE_L1]
    acc[_HAVE_L1] = 1.0
    for i in range(m):
        rows[2, i] = rows[1, i]
        rows[1, i] = rows[0, i]
        rows[4, i] = rows[3, i]  # the tensions of the setpoint last sent
    acc[_HAVE_SENT] = 1.0


@kernel
def watch_plant(acc: FloatArray, hist: NDArray[np.int64], t: FloatArray, lo: FloatArray,
                 hi: FloatArray, sent: FloatArray, slack: float, bin_n: float) -> None:
    """The plant's tensions ``t`` after the last setpoint: range, slack / below / above
    ticks, and the error against ``sent`` (sum of squares, max, histogram)."""
    m = t.shape[0]
    acc[_COUNT] += 1.0
    tmin, tmax = t[0], t[0]
    for i in range(1, m):
        if t[i] < tmin:
            tmin = t[i]
        if t[i] > tmax:
            tmax = t[i]
    if tmin < acc[_LOW]:
        acc[_LOW] = tmin
    if tmax > acc[_HIGH]:
        acc[_HIGH] = tmax
    if tmin <= slack:
        acc[_SLACK] += 1.0
    for i in range(m):
        if t[i] < lo[i] - 1e-9:
            acc[_BELOW] += 1.0
            break
    for i in range(m):
        if t[i] > hi[i] + 1e-9:
            acc[_ABOVE] += 1.0
            break
    if acc[_HAVE_SENT] == 0.0:
        return
    last = hist.shape[0] - 1
    for i in range(m):
        e = t[i] - sent[i]
        if not math.isfinite(e):
            continue
        a = -e if e < 0.0 else e
        acc[_SQ] += e * e
        acc[_N] += 1.0
        if a > acc[_MAX_ERR]:
            acc[_MAX_ERR] = a
        q = a / bin_n
        hist[int(q) if q < last else last] += 1


class StreamWatch:
    """Tick-by-tick accumulation of the module's statistics (bounded memory), two
    compiled calls per tick (:func:`watch_setpoint`, :func:`watch_plant`), or none of
    its own when the pybullet plant feeds it from its kernels
    (:meth:`replays.plant.CablePlant.attach_watch`, with :attr:`setpoint_arrays` and
    :attr:`plant_arrays`).

    Parameters
    ----------
    tension_min, tension_max : array_like (m,), the robot's limits, N.
    period : float, the nominal loop period T, s.
    """

    def __init__(self, tension_min: ArrayLike, tension_max: ArrayLike, period: float
                 ) -> None:
        self._lo = np.array(tension_min, dtype=float).reshape(-1)
        self._hi = np.array(tension_max, dtype=float).reshape(-1)
        m = self._lo.shape[0]
        self._m = m
        self.period = float(period)
        self._hist = np.zeros(ERROR_BINS, dtype=np.int64)
        self._acc = np.zeros(14)
        self._acc[_LOW], self._acc[_HIGH] = math.inf, -math.inf
        self._rows = np.zeros((5, m))  # lengths now, -1, -2; tensions staged, sent
        self._t = np.zeros(m)
        for f in (self._warm_setpoint, self._warm_plant):  # compile or load now
            f()

    def _warm_setpoint(self) -> None:
        watch_setpoint(np.zeros(14), self._rows.copy(), 1.0)

    def _warm_plant(self) -> None:
        watch_plant(np.zeros(14), np.zeros(4, dtype=np.int64), self._t, self._lo, self._hi,
                     self._t, SLACK_THRESHOLD_N, ERROR_BIN_N)

    def setpoint(self, lengths: ArrayLike, tensions: ArrayLike) -> None:
        """A setpoint was sent: its lengths (m) and feed-forward tensions (N)."""
        lengths = np.asarray(lengths, dtype=float)
        tensions = np.asarray(tensions, dtype=float)
        if lengths.shape != (self._m,) or tensions.shape != (self._m,):
            self._acc[_HAVE_L1] = self._acc[_HAVE_L2] = self._acc[_HAVE_SENT] = 0.0
            return  # not this robot's cables: no rates, no error against it
        rows = self._rows
        rows[0] = lengths
        rows[3] = tensions
        watch_setpoint(self._acc, rows, 1.0 / self.period)

    def plant(self, tensions: ArrayLike) -> None:
        """The plant's tensions (N) after the last setpoint."""
        t = np.asarray(tensions, dtype=float)
        if t.shape != (self._m,) or self._m == 0:
            return
        self._t[:] = t
        watch_plant(self._acc, self._hist, self._t, self._lo, self._hi, self._rows[4],
                     SLACK_THRESHOLD_N, ERROR_BIN_N)

    @property
    def setpoint_arrays(self) -> tuple[FloatArray, FloatArray, float]:
        """(acc, rows, 1 / period): what :func:`watch_setpoint` updates, for a caller's
        kernel that watches the setpoints it takes (:mod:`replays.plant_kernel`)."""
        return self._acc, self._rows, 1.0 / self.period

    @property
    def plant_arrays(self) -> tuple[FloatArray, NDArray[np.int64], FloatArray, FloatArray,
                                    FloatArray, float, float]:
        """(acc, hist, lo, hi, sent, slack, bin): the arguments of :func:`watch_plant`
        but the plant's tensions, for a caller's kernel that reads them."""
        return (self._acc, self._hist, self._lo, self._hi, self._rows[4],
                SLACK_THRESHOLD_N, ERROR_BIN_N)

    @property
    def count(self) -> int:
        """Plant states seen."""
        return int(self._acc[_COUNT])

    @property
    def low(self) -> float:
        return float(self._acc[_LOW])

    @property
    def high(self) -> float:
        return float(self._acc[_HIGH])

    @property
    def slack_ticks(self) -> int:
        return int(self._acc[_SLACK])

    @property
    def below_min_ticks(self) -> int:
        return int(self._acc[_BELOW])

    @property
    def above_max_ticks(self) -> int:
        return int(self._acc[_ABOVE])

    @property
    def speed_max(self) -> float:
        return float(self._acc[_SPEED])

    @property
    def accel_max(self) -> float:
        return float(self._acc[_ACCEL])

    def error(self) -> dict[str, float | None]:
        """``plant_tension_error_n``: rms, p99 (upper edge of its bin, capped at the max)
        and max of the tension error, N."""
        n = int(self._acc[_N])
        if n == 0:
            return tension_error_summary(None, None, None)
        top = float(self._acc[_MAX_ERR])
        cum = np.cumsum(self._hist)
        k = int(np.searchsorted(cum, math.ceil(0.99 * n)))
        p99 = min((k + 1) * ERROR_BIN_N, top)
        return tension_error_summary(math.sqrt(float(self._acc[_SQ]) / n), p99, top)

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
