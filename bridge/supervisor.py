"""Safety supervisor: a small explicit state machine over the game stream.

It decides, once per control tick, how much of the cue the rig may follow: a gain in
[0, 1] that blends the cueing's target with the neutral (home) pose before the safety
limiter, and it reports every transition as an :class:`Event`.

States and transitions (``t`` is the tick's monotonic time)::

    STARTING --ramp done--> RUNNING --paused flag--> PAUSED --flag cleared--> RUNNING
        any live state --no valid packet for signal_timeout_s--> SIGNAL_LOST
        SIGNAL_LOST --packets again--> STARTING (soft start again)
        RUNNING --position/orientation jump--> TELEPORT --faded out--> STARTING
        any state --estop()--> PARKING --parked--> STOPPED

Ramps use the quintic smootherstep s(u) = 6u^5 - 15u^4 + 10u^3, whose first and second
derivatives vanish at both ends, so the blend adds no jump in velocity or acceleration
and a bounded jerk: parking from full cue to neutral in ``park_s`` seconds keeps the
blend's jerk below 60 / park_s^3 times the cue amplitude (max |s'''| = 60). A transition
that interrupts a ramp towards the same gain keeps it; one that reverses it starts from
the current gain (the gain stays continuous; its slope may turn, and the safety limiter's
jerk limit smooths the platform motion that follows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from cdpr.jit import kernel
from washout.messages import VehicleState

FloatArray = NDArray[np.float64]


class Mode(Enum):
    """Supervisor states."""

    STARTING = "starting"
    RUNNING = "running"
    PAUSED = "paused"
    SIGNAL_LOST = "signal-lost"
    TELEPORT = "teleport"
    PARKING = "parking"
    STOPPED = "stopped"


# the members as module globals: reading ``Mode.RUNNING`` goes through the enum class's
# attribute machinery (~0.18 us each on CPython 3.11), a tick tests up to a dozen of them
_STARTING, _RUNNING, _PAUSED = Mode.STARTING, Mode.RUNNING, Mode.PAUSED
_SIGNAL_LOST, _TELEPORT = Mode.SIGNAL_LOST, Mode.TELEPORT
_PARKING, _STOPPED = Mode.PARKING, Mode.STOPPED


@dataclass(frozen=True, slots=True)
class Event:
    """One transition: at time ``t`` (s) from ``previous`` to ``mode``, and why."""

    t: float
    previous: str
    mode: str
    reason: str


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """Timings (s) and teleport thresholds (m, rad)."""

    soft_start_s: float = 3.0
    signal_timeout_s: float = 0.5
    park_s: float = 2.0
    pause_fade_s: float = 1.5
    teleport_fade_s: float = 1.0
    teleport_distance_m: float = 10.0
    teleport_angle_rad: float = math.radians(60.0)
    teleport_speed_margin: float = 2.0  # a jump counts beyond margin x (speed x dt) + distance


def smootherstep(u: float) -> float:
    """6u^5 - 15u^4 + 10u^3 on [0, 1] (clamped): C2, zero slope and curvature at the ends."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


@dataclass(frozen=True, slots=True)
class _Ramp:
    """Gain moving from ``start`` to ``end`` between ``t0`` and ``t0 + duration``.

    Once ``t - t0 >= duration`` the smootherstep's argument (t - t0) / duration is >= 1
    (a correctly rounded quotient of a >= b > 0 is >= 1), so it clamps to 1 and the value
    is the constant :attr:`settled`, computed once: the same float as the full formula,
    ~0.1 us instead of ~1.5 us for every tick of a finished ramp."""

    t0: float = 0.0
    duration: float = 1.0
    start: float = 0.0
    end: float = 0.0
    settled: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        settled = self.end if self.duration <= 0.0 else min(max(
            self.start + (self.end - self.start) * smootherstep(1.0), 0.0), 1.0)
        object.__setattr__(self, "settled", settled)

    def value(self, t: float) -> float:
        if t - self.t0 >= self.duration:
            return self.settled
        if self.duration <= 0.0:
            return self.end
        value = self.start + (self.end - self.start) * smootherstep((t - self.t0) / self.duration)
        return min(max(value, 0.0), 1.0)

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.duration


@dataclass
class Supervisor:
    """The state machine; feed it every tick with :meth:`update`.

    Parameters
    ----------
    config : SupervisorConfig
    """

    config: SupervisorConfig = field(default_factory=SupervisorConfig)
    mode: Mode = Mode.STARTING
    events: list[Event] = field(default_factory=list)
    _ramp: _Ramp = field(default_factory=_Ramp)
    _last_valid_t: float | None = None
    _last_seen: tuple[float, int | None] | None = None
    _last_state: VehicleState | None = None
    _reset_cueing: bool = False

    def _go(self, t: float, mode: Mode, reason: str, gain_now: float, target: float,
            duration: float) -> None:
        self.events.append(Event(t, self.mode.value, mode.value, reason))
        self.mode = mode
        ramp = self._ramp
        if ramp.end == target and not ramp.done(t) and ramp.t0 + ramp.duration <= t + duration:
            return  # already heading there, no later: keep that ramp (no kink in the gain)
        self._ramp = _Ramp(t, duration, gain_now, target)

    def estop(self, t: float, reason: str = "e-stop") -> None:
        """Emergency stop (SIGINT, a control message): park, then STOPPED."""
        self.settle()
        if self.mode in (Mode.PARKING, Mode.STOPPED):
            return
        self._go(t, Mode.PARKING, reason, self._ramp.value(t), 0.0, self.config.park_s)

    def hold(self, t: float, reason: str) -> None:
        """Keep the cabin parked at home for the rest of the session (the gain ramps to 0
        in ``park_s`` and stays there; packets start nothing), with one event naming
        ``reason`` (a payload out of range, :mod:`bridge.payload`). An e-stop still parks
        and stops."""
        self.settle()
        if self.held is not None or self.mode in (Mode.PARKING, Mode.STOPPED):
            return
        self.held = reason
        self._go(t, Mode.STARTING, reason, self._ramp.value(t), 0.0, self.config.park_s)

    @property
    def stopped(self) -> bool:
        """True once parked after an e-stop: the loop may exit."""
        return self.mode is Mode.STOPPED

    def take_reset(self) -> bool:
        """True once after a teleport faded out: the caller resets the cueing filters."""
        reset, self._reset_cueing = self._reset_cueing, False
        return reset

    def update(self, t: float, state: VehicleState | None) -> float:
        """Advance to time ``t`` with the latest decoded state (None before any);
        returns the gain in [0, 1] the cue may have this tick."""
        gain = self.begin(t, state)
        self.settle()
        return gain

    def begin(self, t: float, state: VehicleState | None) -> float:
        """:meth:`update`'s gain for the tick at ``t``, leaving the rest of the update
        of a new packet in RUNNING or STARTING to :meth:`settle` (the loop calls it after
        the tick's send: the teleport test is off the path from packet to setpoint).

        What is left cannot change this tick's gain or cueing reset: every transition
        from there starts its ramp at the current gain (a ramp of positive duration is
        at its start value at its own start time, exactly: ``start + (end - start) *
        0.0``), and the one transition that resets the cueing (a teleport's fade done)
        starts from TELEPORT, not from these modes. With a ramp duration for which that
        does not hold (zero, or too short to be later than ``t``), ``begin`` does it all.
        Call :meth:`settle` before reading :attr:`mode` or :attr:`events` again."""
        if self._unsettled is not None:
            self.settle()  # a tick left unsettled (its send raised): keep the order
        cfg = self.config
        ramp = self._ramp
        gain = ramp.value(t)
        new = False
        if state is not None and (state is not self._seen_state
                                  or self._seen_key is not self._last_seen):
            key = (state.t_recv, state.seq)
            new = key != self._last_seen
            if new:
                self._last_seen = key
                self._last_valid_t = state.t_recv
            # the state (its key cannot change: frozen) whose key _last_seen holds
            self._seen_state, self._seen_key = state, self._last_seen
        alive = self._last_valid_t is not None and t - self._last_valid_t <= cfg.signal_timeout_s
        paused = bool(state is not None and state.extra.get("paused", False))
        mode = self.mode

        if mode is _RUNNING and alive and not paused and not new:
            return gain  # the steady state: no transition can happen this tick
        if mode is _PARKING:
            if ramp.done(t):
                self.events.append(Event(t, mode.value, Mode.STOPPED.value, "parked"))
                self.mode = _STOPPED
            return gain
        if mode is _STOPPED:
            return 0.0
        if self.held is not None:
            return gain  # parked by hold(): nothing starts the cue again

        if not alive:
            if mode is not _SIGNAL_LOST:
                reason = "no packet yet" if self._last_valid_t is None else \
                    f"no valid packet for {cfg.signal_timeout_s:g} s"
                self._go(t, _SIGNAL_LOST, reason, gain, 0.0, cfg.park_s)
            return self._gain(t, ramp, gain)

        if new and (mode is _RUNNING or mode is _STARTING) and t + self._shortest_ramp > t:
            self._unsettled = (t, state, ramp, gain, paused, mode)
            return gain  # what _rest returns for these (begin's docstring)
        return self._rest(t, state, ramp, gain, paused, new, mode)

    def settle(self) -> None:
        """The rest of the update :meth:`begin` left, if any (its transitions and events,
        at that tick's time)."""
        left = self._unsettled
        if left is not None:
            self._unsettled = None
            t, state, ramp, gain, paused, mode = left
            self._rest(t, state, ramp, gain, paused, True, mode)

    def _rest(self, t: float, state: VehicleState | None, ramp: _Ramp, gain: float,
              paused: bool, new: bool, mode: Mode) -> float:
        """:meth:`update` from the teleport test of a new packet on (the state alive,
        not parking), returning the tick's gain."""
        cfg = self.config
        if new and (mode is _RUNNING or mode is _STARTING) and self._teleported(state):
            self._go(t, _TELEPORT, "position or orientation jumped", gain, 0.0,
                     cfg.teleport_fade_s)
        if new:
            self._last_state = state
            if self.mode is _RUNNING and not paused:
                return gain  # a new packet, no jump: nothing else can change

        if self.mode is _SIGNAL_LOST:
            self._go(t, _STARTING, "packets again", gain, 1.0, cfg.soft_start_s)
        elif self.mode is _TELEPORT:
            if self._ramp.done(t):
                self._reset_cueing = True
                self._go(t, _STARTING, "faded out after the jump", 0.0, 1.0,
                         cfg.soft_start_s)
        elif paused and self.mode is not _PAUSED:
            self._go(t, _PAUSED, "game paused or in a menu", gain, 0.0, cfg.pause_fade_s)
        elif not paused and self.mode is _PAUSED:
            self._go(t, _STARTING, "game resumed", gain, 1.0, cfg.soft_start_s)
        elif self.mode is _STARTING and self._ramp.done(t) and self._ramp.end == 1.0:
            self.events.append(Event(t, self.mode.value, Mode.RUNNING.value, "soft start done"))
            self.mode = _RUNNING
        elif self.mode is _STARTING and not self.events:
            self._go(t, _STARTING, "first packet", gain, 1.0, cfg.soft_start_s)
        return self._gain(t, ramp, gain)

    def _gain(self, t: float, ramp: _Ramp, gain: float) -> float:
        """The gain at ``t``: ``gain`` (``ramp``'s value) unless a transition replaced
        the ramp."""
        return gain if self._ramp is ramp else self._ramp.value(t)

    def _teleported(self, state: VehicleState | None) -> bool:
        """A jump the vehicle cannot have driven: position beyond its speed allows, or a
        large orientation change between two consecutive packets (:func:`_jumped`)."""
        prev = self._last_state
        if state is None or prev is None:
            return False
        present = 0
        pos = prev_pos = vel = rpy = prev_rpy = _NO_VECTOR
        if state.position is not None and prev.position is not None:
            present |= _HAS_POSITION
            pos, prev_pos = state.position, prev.position
            if state.velocity is not None:
                present |= _HAS_VELOCITY
                vel = state.velocity
        if state.rpy is not None and prev.rpy is not None:
            present |= _HAS_RPY
            rpy, prev_rpy = state.rpy, prev.rpy
        if not present:
            return False
        dt = state.t_recv - prev.t_recv
        try:  # the vectors as they are (the decoders' float64 arrays)
            return bool(_jumped(self._params, pos, prev_pos, vel, rpy, prev_rpy, present, dt))
        except TypeError:  # kinds the kernel was not built for: float64 copies
            return bool(_jumped(self._params, _vector(pos), _vector(prev_pos), _vector(vel),
                                _vector(rpy), _vector(prev_rpy), present, float(dt)))

    def __post_init__(self) -> None:
        cfg = self.config
        self._unsettled: tuple[float, VehicleState | None, _Ramp, float, bool, Mode] | None \
            = None
        # the shortest ramp a transition of a new packet in RUNNING/STARTING can start
        # (NaN compares False: begin() then does it all)
        ramps = (cfg.teleport_fade_s, cfg.pause_fade_s, cfg.soft_start_s)
        self._shortest_ramp = min(ramps) if all(d > 0.0 for d in ramps) else math.nan
        self.held: str | None = None  # hold()'s reason: the cabin stays parked
        self._seen_state: VehicleState | None = None
        self._seen_key: tuple[float, int | None] | None = None
        self._params = np.array([cfg.teleport_distance_m, cfg.teleport_speed_margin,
                                 cfg.teleport_angle_rad])
        x = np.zeros(3)  # compile (or load) the kernel now, not in a tick
        _jumped(self._params, x, x, x, x, x, _HAS_POSITION | _HAS_VELOCITY | _HAS_RPY, 0.0)
        if getattr(_jumped, "signatures", None):
            _jumped.disable_compile()  # a tick never compiles: other kinds TypeError


_HAS_POSITION, _HAS_VELOCITY, _HAS_RPY = 1, 2, 4
_NO_VECTOR = np.zeros(3)
_F64 = np.dtype(np.float64)


def _vector(value: object) -> FloatArray:
    """``value`` as the kernel's array type (C-contiguous, writable float64; itself when it
    is one: numba's dispatcher is ~10 us slower for a read-only array)."""
    if type(value) is np.ndarray and (value.dtype is _F64 or value.dtype == _F64):
        flags = value.flags
        if flags.c_contiguous and flags.writeable:
            return value
    return np.array(value, dtype=np.float64).reshape(-1)


@kernel
def _jumped(params: FloatArray, pos: FloatArray, prev_pos: FloatArray, vel: FloatArray,
            rpy: FloatArray, prev_rpy: FloatArray, present: int, dt: float) -> bool:
    """The teleport test of two consecutive samples (``present``: which pairs are given).

    Position: |p - p_prev| > d_max + margin |v| max(dt, 1 ms) (m; ``params`` = d_max,
    margin, angle_max). Orientation: max_k |wrap(rpy_k - rpy_prev_k)| > angle_max (rad),
    wrap(a) = (a + pi) mod 2 pi - pi.
    """
    if present & _HAS_POSITION:
        dt = max(dt, 1e-3)
        speed = 0.0
        if present & _HAS_VELOCITY:
            speed = math.sqrt(np.dot(vel, vel))
        d = pos - prev_pos
        if math.sqrt(np.dot(d, d)) > params[0] + params[1] * speed * dt:
            return True
    if present & _HAS_RPY:
        worst = 0.0
        for k in range(rpy.size):
            d = (rpy[k] - prev_rpy[k] + math.pi) % (2 * math.pi) - math.pi
            worst = max(worst, abs(d))
        if worst > params[2]:
            return True
    return False
