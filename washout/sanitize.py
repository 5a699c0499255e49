"""Input sanitation: make every VehicleState finite, bounded and spike-free before cueing.

:meth:`InputSanitizer.clean` runs once per control tick on the state the bridge holds
(a new one or the same as last tick) and returns a cleaned state plus the names of what
acted. Stages, per channel component, in this order:

* ``"nan"``: a non-finite value holds the channel's last good value (at the start: the
  neutral value, i.e. a vehicle at rest);
* ``"clamp"``: per-channel limits (default: specific force +-60 m/s^2 per axis, about
  6 g; angular velocity +-10 rad/s);
* ``"spike"``: a jump gate with confirmation. A new sample that jumps from the last
  accepted value by more than the channel's ``spike_threshold`` is held back for one
  sample; the next sample confirms it (it is still beyond half the threshold on the same
  side: a step, passed with one sample of delay) or rejects it (it came back: a
  single-sample spike, never passed downstream). Ordinary motion (jumps below the
  threshold) passes without delay, unlike a median-of-3 filter, which delays everything
  by a sample.
* yaw unwrap: ``rpy[2]`` is made continuous across +-pi (the sum of wrapped increments);
* ``"stale"``: when no new sample (``None`` or the same ``t_recv``) has arrived for
  ``stale_after_s``, the output fades to the neutral state (specific force
  (0, 0, 9.81) m/s^2, zero rates, level roll/pitch, yaw held) over ``fade_s`` with the
  C1 smoothstep ``s(u) = 3u^2 - 2u^3``; when samples return it fades back in over
  ``fade_in_s``, so that neither the loss nor the return of the stream is a step.

Between packets (the loop holds the last state at 1 kHz) a repeated sample with an
unchanged blend weight gets the previous output object back: the same values, without
rebuilding them (scalar maths throughout; the 3-vectors are lists of floats inside).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from cdpr.rotation import wrap_angle
from washout.messages import AT_REST_SPECIFIC_FORCE, VehicleState

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)  # compared by identity in the hot path (5x cheaper than ==)

DEFAULT_CLAMPS: dict[str, float] = {"specific_force": 60.0, "angular_velocity": 10.0}
"""Per-axis limits: m/s^2 (about 6 g, beyond any road car and most crashes in games) and
rad/s (a car spinning at ~1.6 turns/s)."""

DEFAULT_SPIKE_THRESHOLD: dict[str, float] = {"specific_force": 20.0,
                                             "angular_velocity": 5.0}
"""Sample-to-sample jumps that need confirmation: m/s^2 (about 2 g in one sample) and rad/s."""

_CHANNELS = ("specific_force", "angular_velocity")
_NEUTRAL = {"specific_force": AT_REST_SPECIFIC_FORCE, "angular_velocity": np.zeros(3)}
_NEUTRAL_F = tuple(AT_REST_SPECIFIC_FORCE.tolist())


def _hold_finite(value: object, last_good: list[float] | None,
                 names: set[str]) -> list[float]:
    """``value`` as 3 floats; non-finite (or unreadable) components take ``last_good``'s
    (0 when there is none yet) and add "nan" to ``names``."""
    if type(value) is np.ndarray and value.shape == (3,) and value.dtype is _F64:
        x = value.tolist()
        if math.isfinite(x[0] + x[1] + x[2]):  # the common case: all finite
            return x
    else:
        try:
            x = np.asarray(value, dtype=float).reshape(3).tolist()
        except (TypeError, ValueError):
            x = [math.nan] * 3
    for k in range(3):
        if not math.isfinite(x[k]):
            names.add("nan")
            x[k] = 0.0 if last_good is None else last_good[k]
    return x


def smoothstep(u: float) -> float:
    """3u^2 - 2u^3 on [0, 1] (clamped): C1, zero slope at both ends, max slope 1.5."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


class _SpikeGate:
    """Jump gate with one-sample confirmation for one scalar channel component."""

    __slots__ = ("pending", "threshold", "value")

    def __init__(self, threshold: float, value: float) -> None:
        self.threshold = threshold
        self.value = value  # last accepted value
        self.pending: float | None = None  # a jump waiting for confirmation

    def step(self, x: float) -> tuple[float, bool]:
        """Feed one new sample; returns (output, acted)."""
        th = self.threshold
        d = x - self.value
        if self.pending is not None:
            p = self.pending - self.value
            self.pending = None
            if abs(d) > 0.5 * th and d * p > 0.0:  # the jump persists: a step, confirmed
                self.value = x
                return x, False
            # the jump did not persist: the held-back sample was a spike
        if abs(d) > th:
            self.pending = x
            return self.value, True
        self.value = x
        return x, False


class InputSanitizer:
    """Clean VehicleStates for the cueing (see the module docstring for the stages).

    Parameters
    ----------
    clamps : mapping, optional
        Per-axis limits by channel name (``"specific_force"`` m/s^2,
        ``"angular_velocity"`` rad/s); missing channels use :data:`DEFAULT_CLAMPS`.
    spike_threshold : mapping, optional
        Jump (per sample) that needs confirmation, by channel; default
        :data:`DEFAULT_SPIKE_THRESHOLD`.
    stale_after_s : float
        Input age (s, ``t_now - t_recv`` of the last new sample) from which the output
        fades to neutral.
    fade_s : float
        Duration of the fade to neutral, s.
    fade_in_s : float
        Duration of the fade back in when samples return, s.
    """

    def __init__(self, *, clamps: Mapping[str, float] | None = None,
                 spike_threshold: Mapping[str, float] | None = None,
                 stale_after_s: float = 0.5, fade_s: float = 2.0,
                 fade_in_s: float = 0.5) -> None:
        self.clamps = {**DEFAULT_CLAMPS, **(clamps or {})}
        self.spike_threshold = {**DEFAULT_SPIKE_THRESHOLD, **(spike_threshold or {})}
        for name, table in (("clamps", self.clamps), ("spike_threshold", self.spike_threshold)):
            for key, value in table.items():
                if key not in _CHANNELS or not value > 0.0 or not math.isfinite(value):
                    raise ValueError(f"{name}[{key!r}] must be a channel of {_CHANNELS} "
                                     f"with a finite value > 0, got {value!r}")
        if not (stale_after_s >= 0.0 and fade_s > 0.0 and fade_in_s > 0.0):
            raise ValueError("need stale_after_s >= 0, fade_s > 0 and fade_in_s > 0")
        self.stale_after_s = float(stale_after_s)
        self.fade_s = float(fade_s)
        self.fade_in_s = float(fade_in_s)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next sample starts from the neutral state."""
        self._gates = {ch: [_SpikeGate(self.spike_threshold[ch], float(v))
                            for v in _NEUTRAL[ch]] for ch in _CHANNELS}
        self._good = {ch: _NEUTRAL[ch].tolist() for ch in _CHANNELS}
        self._out = {ch: _NEUTRAL[ch].tolist() for ch in _CHANNELS}
        self._rpy_good: list[float] | None = None
        self._yaw_raw: float | None = None
        self._yaw_unwrapped = 0.0
        self._rpy_out: list[float] | None = None
        self._velocity: list[float] | None = None
        self._position: list[float] | None = None
        self._last: VehicleState | None = None
        self._last_key: tuple[float, int | None] | None = None
        self._t_last_new = -math.inf
        self._t_prev: float | None = None
        self._w = 1.0  # blend weight, 0 = neutral, 1 = live (before the smoothstep)
        self._names_new: tuple[str, ...] = ()
        # the last output, returned again while neither the sample nor the blend changes
        self._emitted: tuple[VehicleState, tuple[str, ...], float] | None = None

    # ------------------------------------------------------------------ stages

    def _channel(self, ch: str, value: object, names: set[str]) -> list[float]:
        x = _hold_finite(value, self._good[ch], names)
        self._good[ch] = list(x)
        lim = self.clamps[ch]
        if abs(x[0]) > lim or abs(x[1]) > lim or abs(x[2]) > lim:
            names.add("clamp")
            x = [min(max(v, -lim), lim) for v in x]
        out = [0.0] * 3
        for k, gate in enumerate(self._gates[ch]):
            out[k], acted = gate.step(x[k])
            if acted:
                names.add("spike")
        return out

    def _rpy(self, value: object, names: set[str]) -> list[float] | None:
        if value is None:
            return self._rpy_out
        x = _hold_finite(value, self._rpy_good, names)
        self._rpy_good = list(x)
        yaw = x[2]
        if self._yaw_raw is None:
            self._yaw_unwrapped = yaw
        else:
            self._yaw_unwrapped += wrap_angle(yaw - self._yaw_raw)
        self._yaw_raw = yaw
        x[2] = self._yaw_unwrapped
        return x

    @staticmethod
    def _optional(value: object, previous: list[float] | None,
                  names: set[str]) -> list[float] | None:
        if value is None:
            return None
        return _hold_finite(value, previous, names)

    # ------------------------------------------------------------------ main

    def clean(self, state: VehicleState | None,
              t_now: float) -> tuple[VehicleState, tuple[str, ...]]:
        """Sanitize the state in use at monotonic time ``t_now`` (s).

        Parameters
        ----------
        state : VehicleState or None
            The latest decoded state (the same object again when no packet arrived), or
            None when there is none.
        t_now : float
            Monotonic time of the tick, s (the clock of ``t_recv``).

        Returns
        -------
        (VehicleState, names)
            A finite state and the names of the stages that acted ("nan", "clamp",
            "spike", "stale"). A repeated sample reports the names of its first pass.
        """
        names: set[str] = set()
        t_now = float(t_now) if _finite(t_now) else (self._t_prev or 0.0)
        dt = 0.0 if self._t_prev is None else max(t_now - self._t_prev, 0.0)
        self._t_prev = t_now

        key = None
        if state is not None:
            t_recv = float(state.t_recv) if _finite(state.t_recv) else math.nan
            key = (t_recv, state.seq)
        is_new = state is not None and (key != self._last_key or math.isnan(key[0]))
        if is_new:
            assert state is not None and key is not None
            self._last_key = key
            self._t_last_new = key[0] if math.isfinite(key[0]) else t_now
            for ch in _CHANNELS:
                self._out[ch] = self._channel(ch, getattr(state, ch), names)
            self._rpy_out = self._rpy(state.rpy, names)
            self._velocity = self._optional(state.velocity, self._velocity, names)
            self._position = self._optional(state.position, self._position, names)
            self._last = state
            self._names_new = tuple(sorted(names))
        else:
            names.update(self._names_new)

        # Stale input: fade the blend weight (linear in time, smoothstep on output).
        fresh = self._last is not None and t_now - self._t_last_new <= self.stale_after_s
        if fresh:
            self._w = min(1.0, self._w + dt / self.fade_in_s)
        else:
            self._w = max(0.0, self._w - dt / self.fade_s)
            names.add("stale")
        s = smoothstep(self._w)
        if s < 1.0:
            names.add("stale")

        acted = tuple(n for n in ("nan", "clamp", "spike", "stale") if n in names)
        emitted = self._emitted
        if not is_new and emitted is not None and emitted[2] == s and emitted[1] == acted:
            return emitted[0], acted  # the same sample and blend: the same output
        fo = self._out["specific_force"]
        f = np.array([n + s * (o - n) for n, o in zip(_NEUTRAL_F, fo, strict=True)])
        wo = self._out["angular_velocity"]
        w = np.array((s * wo[0], s * wo[1], s * wo[2]))
        ro = self._rpy_out
        # level the vehicle (roll, pitch faded), keep the heading
        rpy = None if ro is None else np.array((ro[0] * s, ro[1] * s, ro[2]))
        vo = self._velocity
        vel = None if vo is None else np.array((s * vo[0], s * vo[1], s * vo[2]))
        last = self._last
        out = VehicleState(
            t_recv=float(last.t_recv) if last is not None and _finite(last.t_recv) else t_now,
            specific_force=f,
            angular_velocity=w,
            source=last.source if last is not None else "sanitizer",
            t_game=last.t_game if last is not None else None,
            seq=last.seq if last is not None else None,
            rpy=rpy,
            velocity=vel,
            position=None if self._position is None else np.array(self._position),
            extra=dict(last.extra) if last is not None else {},
        )
        self._emitted = (out, acted, s) if last is not None else None
        return out, acted


def _finite(value: object) -> bool:
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
