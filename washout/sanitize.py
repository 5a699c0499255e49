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
rebuilding them. The stages run as one compiled kernel (:func:`_sanitize_kernel`) on
the sanitizer's state held in one float64 array; the output's vectors are views of one
new 15-vector per output (an emitted state is never written again).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr.fastinit import slot_filler
from cdpr.jit import kernel
from washout.messages import AT_REST_SPECIFIC_FORCE, GRAVITY, VehicleState

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)  # compared by identity in the hot path (5x cheaper than ==)
_SHAPE3 = (3,)

DEFAULT_CLAMPS: dict[str, float] = {"specific_force": 60.0, "angular_velocity": 10.0}
"""Per-axis limits: m/s^2 (about 6 g, beyond any road car and most crashes in games) and
rad/s (a car spinning at ~1.6 turns/s)."""

DEFAULT_SPIKE_THRESHOLD: dict[str, float] = {"specific_force": 20.0,
                                             "angular_velocity": 5.0}
"""Sample-to-sample jumps that need confirmation: m/s^2 (about 2 g in one sample) and rad/s."""

_CHANNELS = ("specific_force", "angular_velocity")


# ---------------------------------------------------------------------------- the kernel
# The sanitizer's state, one float64 array (flags are 0.0 / 1.0):
_GATE = 0        # [0:6]   spike gates' last accepted values (specific force, angular velocity)
_PENDING = 6     # [6:12]  the jumps waiting for confirmation
_HAS_PENDING = 12  # [12:18]
_GOOD = 18       # [18:24] last finite values of the two channels
_OUT = 24        # [24:30] the two channels after clamp and spike gate
_RPY_GOOD = 30   # [30:33] last finite rpy (raw yaw), [33] set
_YAW_RAW = 34    # [34] last raw yaw, [35] set, [36] unwrapped yaw
_RPY_OUT = 37    # [37:40] rpy with the unwrapped yaw, [40] set
_VEL = 41        # [41:44] velocity, [44] set
_POS = 45        # [45:48] position, [48] set
_STATE_SIZE = 49
_OUT_SIZE = 15
"""The output block: specific force [0:3], angular velocity [3:6], rpy [6:9], velocity
[9:12], position [12:15]."""
_NAN, _CLAMP, _SPIKE = 1, 2, 4
"""Bits of the kernel's "acted" mask."""
_HAS_RPY, _HAS_VEL, _HAS_POS = 1, 2, 4
"""Bits of the kernel's "present" mask (which optional fields the sample has)."""
_TWO_PI = 2.0 * math.pi


@kernel
def _hold_into(mem: FloatArray, at: int, has: int, x: FloatArray) -> int:
    """Copy ``x`` (3) to ``mem[at:at+3]``; non-finite components keep the value held there
    (0 when ``mem[has]`` says nothing is held yet; ``has < 0``: always held). Returns
    :data:`_NAN` if one was replaced, else 0."""
    acted = 0
    held = has < 0 or mem[has] != 0.0
    for k in range(3):
        v = x[k]
        if math.isfinite(v):
            mem[at + k] = v
        else:
            acted = _NAN
            mem[at + k] = mem[at + k] if held else 0.0
    if has >= 0:
        mem[has] = 1.0
    return acted


@kernel
def _sanitize_kernel(mem: FloatArray, params: FloatArray, sf: FloatArray, w: FloatArray,
                     rpy: FloatArray, vel: FloatArray, pos: FloatArray, present: int,
                     is_new: bool, s: float, out: FloatArray) -> int:
    """One tick of :class:`InputSanitizer` (the stages of the module docstring).

    With ``is_new``, a new sample goes through hold-finite ("nan"), the per-axis clamp
    ``|x_k| <= lim`` ("clamp"), the jump gate with one-sample confirmation ("spike": a jump
    ``|x - x_acc| > th`` is held back; the next sample confirms it if it is still beyond
    ``th / 2`` on the same side), and the yaw unwrap ``psi_u += wrap(psi - psi_prev)``;
    ``rpy``, ``vel``, ``pos`` are read only when their bit of ``present`` is set (absent
    velocity or position forgets the held one). Then, in every case, the output is
    blended with the neutral state by the smoothstep weight ``s``: ``f = n + s (f_o - n)``
    (n = (0, 0, 9.81) m/s^2), ``omega = s omega_o``, roll and pitch times ``s``, yaw kept,
    ``v = s v_o``, position as held. ``params``: clamps (specific force m/s^2, angular
    velocity rad/s), then the spike thresholds (same units). Returns the "acted" bits of
    the new sample (0 when not ``is_new``).
    """
    acted = 0
    if is_new:
        for c in range(2):
            x = sf if c == 0 else w
            lim, th = params[c], params[2 + c]
            base = 3 * c
            acted |= _hold_into(mem, _GOOD + base, -1, x)
            clamp = False
            for k in range(3):
                if abs(mem[_GOOD + base + k]) > lim:
                    clamp = True
            for k in range(3):
                j = base + k
                v = mem[_GOOD + j]
                if clamp:
                    v = min(max(v, -lim), lim)
                d = v - mem[_GATE + j]
                if mem[_HAS_PENDING + j] != 0.0:
                    p = mem[_PENDING + j] - mem[_GATE + j]
                    mem[_HAS_PENDING + j] = 0.0
                    if abs(d) > 0.5 * th and d * p > 0.0:  # the jump persists: a step
                        mem[_GATE + j] = v
                        mem[_OUT + j] = v
                        continue
                if abs(d) > th:  # a jump: held back for confirmation
                    mem[_PENDING + j] = v
                    mem[_HAS_PENDING + j] = 1.0
                    mem[_OUT + j] = mem[_GATE + j]
                    acted |= _SPIKE
                else:
                    mem[_GATE + j] = v
                    mem[_OUT + j] = v
            if clamp:
                acted |= _CLAMP
        if present & _HAS_RPY:
            acted |= _hold_into(mem, _RPY_GOOD, _RPY_GOOD + 3, rpy)
            yaw = mem[_RPY_GOOD + 2]
            if mem[_YAW_RAW + 1] == 0.0:
                mem[_YAW_RAW + 2] = yaw
            else:
                mem[_YAW_RAW + 2] += (yaw - mem[_YAW_RAW] + math.pi) % _TWO_PI - math.pi
            mem[_YAW_RAW] = yaw
            mem[_YAW_RAW + 1] = 1.0
            mem[_RPY_OUT] = mem[_RPY_GOOD]
            mem[_RPY_OUT + 1] = mem[_RPY_GOOD + 1]
            mem[_RPY_OUT + 2] = mem[_YAW_RAW + 2]
            mem[_RPY_OUT + 3] = 1.0
        if present & _HAS_VEL:
            acted |= _hold_into(mem, _VEL, _VEL + 3, vel)
        else:
            mem[_VEL + 3] = 0.0
        if present & _HAS_POS:
            acted |= _hold_into(mem, _POS, _POS + 3, pos)
        else:
            mem[_POS + 3] = 0.0
    for k in range(3):
        n = GRAVITY if k == 2 else 0.0
        out[k] = n + s * (mem[_OUT + k] - n)
        out[3 + k] = s * mem[_OUT + 3 + k]
        out[9 + k] = s * mem[_VEL + k]
        out[12 + k] = mem[_POS + k]
    out[6] = mem[_RPY_OUT] * s
    out[7] = mem[_RPY_OUT + 1] * s
    out[8] = mem[_RPY_OUT + 2]
    return acted


_NO_VALUE = np.full(3, math.nan)
"""Stands in for an absent optional field (never read: its ``present`` bit is clear)."""


def _as3(value: object) -> FloatArray:
    """``value`` as a float64 (3,) array (itself when it is one: the common case); NaNs
    when it cannot be read as 3 numbers (the kernel then holds the last good values)."""
    if type(value) is np.ndarray and value.shape == _SHAPE3 and (
            value.dtype is _F64 or value.dtype == _F64):  # numba's arrays: an equal dtype
        flags = value.flags
        if flags.c_contiguous and flags.writeable:  # the kernel's compiled array type
            return value
        return value.copy()
    try:
        return np.ascontiguousarray(np.asarray(value, dtype=float).reshape(3))
    except (TypeError, ValueError):
        return _NO_VALUE.copy()


def smoothstep(u: float) -> float:
    """3u^2 - 2u^3 on [0, 1] (clamped): C1, zero slope at both ends, max slope 1.5."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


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

        self._params = np.array([self.clamps[ch] for ch in _CHANNELS]
                                + [self.spike_threshold[ch] for ch in _CHANNELS])
        self.reset()
        self.prepare()

    def prepare(self) -> None:
        """Compile (or load) the kernel now, on a scratch state: no tick pays for it."""
        mem = np.zeros(_STATE_SIZE)
        x = np.zeros(3)
        _sanitize_kernel(mem, self._params, x, x, x, x, x, _HAS_RPY | _HAS_VEL | _HAS_POS,
                         True, 1.0, np.empty(_OUT_SIZE))
        if getattr(_sanitize_kernel, "signatures", None):
            # a tick never compiles: other array types (read-only, strided, not float64)
            # raise TypeError, and clean() passes them as _as3 copies instead
            _sanitize_kernel.disable_compile()

    def reset(self) -> None:
        """Forget everything: the next sample starts from the neutral state (the state
        array is cleared in place: :attr:`kernel_arrays` stay the same arrays)."""
        mem: FloatArray | None = getattr(self, "_mem", None)
        if mem is None:
            mem = self._mem = np.zeros(_STATE_SIZE)
        else:
            mem[:] = 0.0
        for base in (_GATE, _GOOD, _OUT):
            mem[base:base + 3] = AT_REST_SPECIFIC_FORCE
        self._last: VehicleState | None = None
        self._last_key: tuple[float, int | None] | None = None
        self._t_last_new = -math.inf
        self._t_prev: float | None = None
        self._w = 1.0  # blend weight, 0 = neutral, 1 = live (before the smoothstep)
        self._acted_new = 0  # the kernel's "acted" bits of the last new sample
        # the last output, returned again while neither the sample nor the blend changes
        self._emitted: tuple[VehicleState, tuple[str, ...], float, FloatArray] | None = None
        self._t_now = 0.0  # the clock of the last plan()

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

        Notes
        -----
        Three steps, which the compiled tick (:mod:`bridge.fastpath`) takes apart:
        :meth:`plan` (the tick's bookkeeping), the kernel on a new 15-vector
        (:meth:`run`), :meth:`finish` (the output state).
        """
        step = self.plan(state, t_now)
        if step is None:
            emitted = self._emitted  # the same sample and blend: the same output
            return emitted[0], emitted[1]  # type: ignore[index]
        out = np.empty(_OUT_SIZE)
        self.run(step, out)
        return self.finish(step, out)

    def plan(self, state: VehicleState | None, t_now: float) -> SanitizeStep | None:
        """The tick's bookkeeping (the clock, whether the sample is new, the stale blend
        weight): None when the last output stands (the same sample and blend), else the
        kernel's inputs ``(is_new, s, stale, present, sf, w, rpy, vel, pos, direct)``:
        the sample's five vectors as they are (None fields as NaN stand-ins, ``present``
        says which are there; ``direct``: :func:`direct_vectors` of them), or only
        stand-ins when the sample is not new."""
        if type(t_now) is not float:
            t_now = float(t_now) if _finite(t_now) else (self._t_prev or 0.0)
        elif t_now - t_now != 0.0:  # inf or nan
            t_now = self._t_prev or 0.0
        prev = self._t_prev
        dt = 0.0 if prev is None else (t_now - prev if t_now > prev else 0.0)
        self._t_prev = t_now

        is_new = False
        if state is not None:
            t_recv = state.t_recv
            if type(t_recv) is not float or t_recv - t_recv != 0.0:
                t_recv = float(t_recv) if _finite(t_recv) else math.nan
            key = (t_recv, state.seq)
            if key != self._last_key or t_recv != t_recv:
                is_new = True
                self._last_key = key
                self._t_last_new = t_recv if t_recv - t_recv == 0.0 else t_now
                self._last = state

        # Stale input: fade the blend weight (linear in time, smoothstep on output).
        stale = False
        if self._last is not None and t_now - self._t_last_new <= self.stale_after_s:
            w = self._w + dt / self.fade_in_s
            self._w = w if w < 1.0 else 1.0
        else:
            w = self._w - dt / self.fade_s
            self._w = w if w > 0.0 else 0.0
            stale = True
        s = 1.0 if self._w >= 1.0 else smoothstep(self._w)  # live: no call
        if s < 1.0:
            stale = True
        self._t_now = t_now

        emitted = self._emitted
        if not is_new:
            if emitted is not None and emitted[2] == s:
                acted = _ACTED[self._acted_new | (_STALE if stale else 0)]
                if emitted[1] == acted:
                    return None
            return (False, s, stale, 0, _NO_VALUE, _NO_VALUE, _NO_VALUE, _NO_VALUE,
                    _NO_VALUE, True)
        assert state is not None
        rpy, vel, pos = state.rpy, state.velocity, state.position
        present = 0
        if rpy is None:
            rpy = _NO_VALUE
        else:
            present = _HAS_RPY
        if vel is None:
            vel = _NO_VALUE
        else:
            present |= _HAS_VEL
        if pos is None:
            pos = _NO_VALUE
        else:
            present |= _HAS_POS
        sf, w = state.specific_force, state.angular_velocity
        return (True, s, stale, present, sf, w, rpy, vel, pos,
                direct_vectors(sf, w, rpy, vel, pos))

    def run(self, step: SanitizeStep, out: FloatArray) -> None:
        """The kernel of a :meth:`plan` step, writing ``out`` (15): the five vectors go
        as they are when they are float64 (3,) arrays (the kernel's dispatch checks the
        rest: C order, writeable), else as float64 (3,) copies (NaN when unreadable)."""
        is_new, s, _, present, sf, w, rpy, vel, pos, direct = step
        mem = self._mem
        if not is_new:
            _sanitize_kernel(mem, self._params, sf, w, rpy, vel, pos, 0, False, s, out)
            return
        try:
            if not direct:
                raise TypeError
            acted_new = _sanitize_kernel(mem, self._params, sf, w, rpy, vel, pos, present,
                                         True, s, out)
        except TypeError:  # anything else: as float64 (3,) copies, NaN when unreadable
            acted_new = _sanitize_kernel(
                mem, self._params, _as3(sf), _as3(w), _as3(rpy) if present & _HAS_RPY
                else _NO_VALUE, _as3(vel) if present & _HAS_VEL else _NO_VALUE,
                _as3(pos) if present & _HAS_POS else _NO_VALUE, present, True, s, out)
        self._acted_new = acted_new

    def finish(self, step: SanitizeStep, out: FloatArray) -> tuple[VehicleState,
                                                                   tuple[str, ...]]:
        """The output state of a step whose kernel wrote ``out`` (its vectors are views
        of ``out``, which nothing may write afterwards) and the names that acted."""
        acted = _ACTED[self._acted_new | (_STALE if step[2] else 0)]
        last = self._last
        t_now = self._t_now
        if last is None:
            out_state = VehicleState(t_recv=t_now, specific_force=out[0:3],
                                     angular_velocity=out[3:6], source="sanitizer",
                                     extra={})
            return out_state, acted
        t_recv = last.t_recv
        mem = self._mem
        # VehicleState(t_recv, specific_force, angular_velocity, source, t_game, seq, rpy,
        # velocity, position, extra) with its slots filled directly (~1 us, not ~4)
        out_state = _new_state(
            t_recv if type(t_recv) is float and t_recv - t_recv == 0.0
            else float(t_recv) if _finite(t_recv) else t_now,
            out[0:3], out[3:6], last.source, last.t_game, last.seq,
            # level the vehicle (roll, pitch faded), keep the heading
            out[6:9] if mem[_RPY_OUT + 3] != 0.0 else None,
            out[9:12] if mem[_VEL + 3] != 0.0 else None,
            out[12:15] if mem[_POS + 3] != 0.0 else None,
            dict(last.extra))
        self._emitted = (out_state, acted, step[1], out)
        return out_state, acted

    @property
    def kernel_arrays(self) -> tuple[FloatArray, FloatArray]:
        """The kernel's state and parameter arrays (the same two arrays for the
        sanitizer's life), for a caller that runs the kernel in its own
        (:mod:`bridge.fastpath`)."""
        return self._mem, self._params

    def held(self) -> tuple[FloatArray, tuple[str, ...]]:
        """The 15-vector and the names of the last output, which :meth:`plan` returning
        None says stand (only then: before a first output there is none)."""
        emitted = self._emitted
        assert emitted is not None
        return emitted[3], emitted[1]

    def took(self, step: SanitizeStep, acted_new: int) -> None:
        """A step's kernel ran in the caller's kernel and returned ``acted_new`` (the
        compiled tick, :mod:`bridge.fastpath`): keep it as :meth:`run` does."""
        if step[0]:
            self._acted_new = acted_new


SanitizeStep = tuple[bool, float, bool, int, Any, Any, Any, Any, Any, bool]
"""What :meth:`InputSanitizer.plan` hands to the kernel: (is_new, s, stale, present, the
five vectors, whether they go to the kernel as they are)."""


def direct_vectors(sf: object, w: object, rpy: object, vel: object, pos: object) -> bool:
    """Whether the five vectors can go to the kernel as they are: all numpy (3,) arrays
    (dtype, C order and writeable are left to the kernel's dispatch, which raises
    TypeError for any other kind)."""
    nd = np.ndarray
    return (type(sf) is nd and type(w) is nd and type(rpy) is nd and type(vel) is nd
            and type(pos) is nd and sf.shape == w.shape == rpy.shape  # type: ignore[union-attr]
            == vel.shape == pos.shape == _SHAPE3)  # type: ignore[union-attr]


_STALE = 8
_ACTED: tuple[tuple[str, ...], ...] = tuple(
    tuple(name for bit, name in ((_NAN, "nan"), (_CLAMP, "clamp"), (_SPIKE, "spike"),
                                 (_STALE, "stale")) if mask & bit) for mask in range(16))
"""The names of the stages that acted, by bit mask (in the order the docstring lists)."""


_new_state = slot_filler(VehicleState)
"""VehicleState(...) (all ten fields, in order) without the frozen ``__init__``."""


def _finite(value: object) -> bool:
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
