"""The compiled tick: sanitizer -> cueing -> soft-start blend -> safety limiter -> setpoint
in one kernel call, so that the rig's message is written before any object of the tick.

:meth:`washout.pipeline.Washout.step` and
:meth:`cdpr.setpoint.SetpointGenerator.compute_gated` run five compiled kernels, with
Python between them that checks each stage's inputs and builds its output object
(VehicleState, PlatformTarget twice, CableSetpoint). In the 1 kHz loop that Python was
~2/3 of the tick's compute (~36 of 58 us per tick in ``tools.bench_loop``, ~2x that live)
and all of it lay between the game's packet and the rig's message.

:class:`CompiledTick` runs the same tick as: each stage's bookkeeping in Python
(:meth:`~washout.sanitize.InputSanitizer.plan`, the cueing's step matrices, the limiter's
:func:`~washout.limiter.substeps`), then :func:`tick_kernel`, which calls the stages'
own kernels in order (:func:`~washout.sanitize._sanitize_kernel`,
:func:`~washout.classical.classical_step`, :func:`~washout.pipeline.blend_kernel`,
:func:`~washout.limiter._tick`, :func:`~cdpr.setpoint.setpoint_kernel`) on their own
state arrays and writes the message rows (lengths, velocities, tensions, motor angles).
The loop sends the message; then :meth:`CompiledTick.finish` builds the tick's objects
from the same arrays with each stage's own finishing method, for the recorder and the
loop's accounting. The objects are the ones the object path makes, value for value
(``tools.bench_loop --compare`` against traces of the object path: 0.0 difference).

A tick the kernel does not cover takes the object path: the cueing not yet started (the
first tick, after a reset), a step under ``MIN_DT``, and every non-default stage (the
``pose`` cueing, a non-level home, a robot whose gate is not the compiled one, a setpoint
tension method other than the gate's QP):
:meth:`CompiledTick.step` returns None for it before changing any state. When the
limiter's candidate is not feasible as it stands (the rare brake / back-off paths), the
kernel stops after the limiter's tick and Python finishes that tick as
:meth:`~washout.limiter.SafetyLimiter.apply` does; :meth:`CompiledTick.step` then
returns the finished (target, setpoint).

Stage times come from the kernel's own clock reads (:func:`cdpr.libc.monotonic_ns`,
CLOCK_MONOTONIC, the clock of ``time.perf_counter``).
"""

from __future__ import annotations

import math
from time import perf_counter
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr.jit import kernel
from cdpr.libc import monotonic_ns
from cdpr.setpoint import CableSetpoint, SetpointGenerator, setpoint_kernel
from cdpr.shaper import NAME as SHAPER_NAME
from cdpr.shaper import CableShaper, shape_kernel
from washout.classical import ClassicalWashout, classical_step
from washout.cueing import TARGET_SIZE
from washout.limiter import _SAME, _tick, substeps
from washout.messages import PlatformTarget, VehicleState
from washout.pipeline import Washout, blend_kernel, with_acted
from washout.sanitize import _OUT_SIZE, _sanitize_kernel

FloatArray = NDArray[np.float64]

SENT = 1 << 32
"""Bit of :func:`tick_kernel`'s answer: the message rows hold the tick's setpoint."""
SHAPED = 1 << 33
"""Bit of :func:`tick_kernel`'s answer: the cable shaper changed the message rows."""
N_STAMPS = 5
"""Clock reads of one :func:`tick_kernel` call: start, after the sanitizer, after the
cueing and blend, after the limiter, after the setpoint (ns)."""


@kernel
def tick_kernel(sf: FloatArray, w: FloatArray, rpy: FloatArray, vel: FloatArray,
                pos: FloatArray, present: int, run_sanitizer: bool, is_new: bool, s: float,
                san_out: FloatArray, m_deriv: FloatArray, m_lin: FloatArray, dt: float,
                cue_out: FloatArray, gain: float, n_sub: int, h: float, message: FloatArray,
                shape: bool, h_shape: float, san_mem: FloatArray, san_params: FloatArray,
                cue_state: FloatArray, home: FloatArray, blend_out: FloatArray, P: FloatArray,
                S: FloatArray, G: FloatArray, W: FloatArray, lim_out: FloatArray, rows: FloatArray,
                t_sp: float, constants: FloatArray, shaper_state: FloatArray,
                shaper_params: FloatArray, stamps: NDArray[np.int64]) -> int:
    """One tick of the washout and the setpoint, the stages' kernels in order.

    1. ``run_sanitizer``: :func:`~washout.sanitize._sanitize_kernel` of the plan's inputs
       into ``san_out`` (15); else ``san_out`` already holds the sanitized sample.
    2. :func:`~washout.classical.classical_step` of its specific force and angular
       velocity (``san_out[0:6]``) by ``dt`` into ``cue_out`` (TARGET_SIZE).
    3. ``gain < 1``: :func:`~washout.pipeline.blend_kernel` of the cue with ``home`` by
       ``max(gain, 0)`` into ``blend_out`` (22), the limiter's input instead of the cue.
    4. :func:`~washout.limiter._tick` (track, gate, commit) into ``lim_out`` (22).
    5. When the gate found the committed state feasible and it is the state it checked
       (status 1, ``_SAME``): :func:`~cdpr.setpoint.setpoint_kernel` of the gate's
       ``rows`` (11, m), the target's twist and its time ``t_sp`` (s) into ``message``
       (4, m): compensated lengths l0 (m), their rates (m/s), tensions (N), motor angles
       (rad), the rig message's rows (``constants``' memory rows updated); then, with
       ``shape``, :func:`~cdpr.shaper.shape_kernel` of those rows (the final per-cable
       shaper, step ``h_shape`` s, the last stage before the rig).

    ``stamps`` (5, int64) gets CLOCK_MONOTONIC (ns) at the start and after steps 1, 3, 4
    and 5. The arguments from ``san_mem`` on, but ``t_sp``, are the same arrays every
    tick (:class:`CompiledTick` passes them as two tuples around ``t_sp``). Returns the
    limiter's code (bits 0-19: flags and gate status + 2), the cueing's limit bits << 20,
    the sanitizer's acted bits << 28, :data:`SENT` when step 5 ran and :data:`SHAPED` when
    the shaper changed the rows.
    """
    stamps[0] = monotonic_ns()
    acted = 0
    if run_sanitizer:
        acted = _sanitize_kernel(san_mem, san_params, sf, w, rpy, vel, pos, present, is_new,
                                 s, san_out)
    stamps[1] = monotonic_ns()
    cue_bits = classical_step(m_deriv, m_lin, cue_state, san_out[0:3], san_out[3:6], dt,
                              cue_out)
    src = cue_out
    if gain < 1.0:
        blend_kernel(cue_out[0:3], cue_out[3:6], cue_out[10:13], cue_out[13:16],
                     cue_out[16:19], cue_out[19:22], home, 0.0 if gain < 0.0 else gain,
                     blend_out)
        src = blend_out
    stamps[2] = monotonic_ns()
    code = _tick(P, S, G, W, lim_out, src[0:3], src[3:6], src[10:13], src[13:16],
                 src[16:19], src[19:22], n_sub, h)
    stamps[3] = monotonic_ns()
    answer = code | cue_bits << 20 | acted << 28
    if (code >> 16) - 2 == 1 and code & _SAME:
        setpoint_kernel(rows[1:7], rows[0], rows[10], lim_out[10:13], lim_out[13:16],
                        t_sp, constants, message)
        m = message.shape[1]
        for i in range(m):  # rows l0, l_dot, q -> l0, l_dot, tensions, q
            message[3, i] = message[2, i]
            message[2, i] = rows[10, i]
        answer |= SENT
        if shape and shape_kernel(message[0], message[1], message[3], shaper_state,
                                  shaper_params, h_shape) > 0:
            answer |= SHAPED
    stamps[4] = monotonic_ns()
    return answer


class CompiledTick:
    """:meth:`Washout.step` and :meth:`SetpointGenerator.compute_gated` of a tick as one
    :func:`tick_kernel` call (module notes).

    Build it with :meth:`of`, which says None for a pipeline it does not cover. Per tick:
    :meth:`step`; when it returns True the message rows hold the setpoint (send them),
    then :meth:`finish` gives the tick's (target, setpoint).

    Attributes
    ----------
    setpoint_s : float
        Seconds of the last kernel call's setpoint part (step 5).
    """

    def __init__(self, washout: Washout, setpoints: SetpointGenerator,
                 shaper: CableShaper | None = None) -> None:
        cueing, arrays = washout.cueing, washout.limiter.tick_arrays
        if not isinstance(cueing, ClassicalWashout) or arrays is None:
            raise ValueError("the compiled tick needs the classical cueing and the "
                             "limiter's compiled gate")
        if not setpoints.reuses(washout.limiter):
            raise ValueError(f"the setpoints' tension method {setpoints.method!r} is not "
                             "the gate's: its tensions are solved in Python")
        self.washout, self.setpoints = washout, setpoints
        self._cueing: ClassicalWashout = cueing
        m = arrays[5].shape[1]
        if setpoints.robot.n_cables != m:
            raise ValueError(f"the setpoints are for {setpoints.robot.n_cables} cables, "
                             f"the limiter's gate for {m}")
        self._message = np.zeros((4, m))
        self._stamps = np.zeros(N_STAMPS, dtype=np.int64)
        self.shaper = shaper
        if shaper is not None and shaper.params.shape[1] != m:
            raise ValueError(f"the shaper is for {shaper.params.shape[1]} cables, the "
                             f"limiter's gate for {m}")
        sh_state, sh_params = (np.zeros(2 * m + 1), np.zeros((4, m))) if shaper is None \
            else shaper.kernel_arrays
        # tick_kernel's arguments that are the same arrays every tick (its last ones)
        self._static = (*washout.sanitizer.kernel_arrays, cueing.state, washout.home,
                        np.empty(22), *arrays)
        self._tail = (setpoints.constants, sh_state, sh_params, self._stamps)
        self._pending: tuple[Any, ...] | None = None
        # the next tick's output arrays (its objects' fields are views of them, so each
        # tick has its own), made after the send: an allocation before it cost ~1-2 us
        self._spare_san, self._spare_cue = np.empty(_OUT_SIZE), np.empty(TARGET_SIZE)
        self._dt, self._substeps = math.nan, substeps(math.nan)
        self.setpoint_s = 0.0
        self._warm_up()

    @classmethod
    def of(cls, washout: Washout, setpoints: SetpointGenerator,
           shaper: CableShaper | None = None) -> CompiledTick | None:
        """The compiled tick of this pipeline (with the final cable ``shaper``, if any),
        or None where it does not apply."""
        try:
            return cls(washout, setpoints, shaper)
        except (ValueError, AttributeError):
            return None

    def _warm_up(self) -> None:
        """Compile (or load) the kernel now, on copies of every state: no tick pays."""
        cueing = self._cueing
        x = np.zeros(3)
        copies = tuple(a.copy() for a in self._static)
        tail = tuple(a.copy() for a in self._tail)
        m_deriv, m_lin = cueing.step_matrices(1e-3)
        tick_kernel(x, x, x, x, x, 0, True, False, 1.0, np.zeros(_OUT_SIZE), m_deriv, m_lin,
                    1e-3, np.empty(TARGET_SIZE), 0.5, 1, 1e-3, np.empty_like(self._message),
                    True, 1e-3, *copies, 0.0, *tail)
        if getattr(tick_kernel, "signatures", None):
            # a tick never compiles: other array kinds (float32, read-only, strided
            # samples) raise TypeError, and step() runs the sanitizer the Python way
            tick_kernel.disable_compile()

    @property
    def message(self) -> FloatArray:
        """The compiled tick's own message rows (4, m), for a rig without a message
        block of its own."""
        return self._message

    def step(self, state: VehicleState | None, t: float, gain: float,
             message: FloatArray | None = None
             ) -> bool | tuple[PlatformTarget, CableSetpoint] | None:
        """:meth:`Washout.step` (``state``, ``t``, ``gain``) and the setpoint of its
        target, as one kernel call writing ``message`` (4, m; default :attr:`message`).

        Returns True when ``message`` holds the tick's setpoint (the common path: send
        it, then call :meth:`finish`); the finished (target, setpoint) when the limiter
        took a rare path; None, having changed nothing, for a tick the kernel does not
        cover (take the object path)."""
        if self._pending is not None:  # a tick left unfinished (its send raised)
            self._finish_washout()  # its stages' bookkeeping, so that this one follows it
        washout, cueing = self.washout, self._cueing
        dt = washout.dt_to(t)
        dt_cue = 0.0 if dt < 0.0 else dt  # max(dt, 0.0), NaN and -0.0 included
        if not cueing.steps_in_kernel(dt_cue):
            return None
        washout.last_dt = dt
        c0 = perf_counter()
        washout.clock_to(t)
        san = washout.sanitizer
        step = san.plan(state, t)
        if step is None:
            san_out, _ = san.held()
            run_sanitizer = False
            step_args: tuple[Any, ...] = (False, 1.0, None, 0)
            vectors: tuple[Any, ...] = (san_out,) * 5
        else:
            san_out = self._spare_san
            run_sanitizer = step[9]
            if run_sanitizer:
                vectors = step[4:9]
            else:  # lists, other shapes: the sanitizer's own copies
                san.run(step, san_out)
                vectors = (san_out,) * 5
            step_args = step
        if dt != self._dt:  # the same dt (the loop's grid): the same limiter steps
            self._dt, self._substeps = dt, substeps(dt)
        dt_f, n_sub, h, flags = self._substeps
        m_deriv, m_lin = cueing.step_matrices(dt_cue)
        cue_out = self._spare_cue
        if message is None:
            message = self._message
        if type(gain) is not float:
            gain = float(gain)
        shape = self.shaper is not None
        t_sp = washout.limiter.next_t(cueing.t + dt_cue, dt_f)  # the target's time
        c1 = perf_counter()
        try:
            code = tick_kernel(*vectors, step_args[3], run_sanitizer, step_args[0],
                               step_args[1], san_out, m_deriv, m_lin, dt_cue, cue_out, gain,
                               n_sub, h, message, shape, dt_f, *self._static, t_sp,
                               *self._tail)
        except TypeError:  # sample arrays the kernel was not built for: the Python way
            if step is None or not run_sanitizer:
                raise  # not the sample's: a caller's message rows of another kind
            san.run(step, san_out)
            run_sanitizer = False
            code = tick_kernel(*(san_out,) * 5, 0, False, False, 1.0, san_out, m_deriv,
                               m_lin, dt_cue, cue_out, gain, n_sub, h, message, shape, dt_f,
                               *self._static, t_sp, *self._tail)
        if run_sanitizer and step is not None and step[0]:
            san.took(step, code >> 28 & 15)
        self._pending = (step, san_out, dt_cue, cue_out, code, flags, n_sub, h, dt_f,
                         message, c1 - c0)
        if code & SENT:
            return True
        target = self._finish_washout()
        setpoint = self.setpoints.compute_gated(target, washout.limiter)
        if self.shaper is not None:
            target = shape_setpoint(self.shaper, target, setpoint, dt_f)
        return target, setpoint

    def t_target(self) -> float:
        """The time of the pending tick's target (the message's stamp), s."""
        pending = self._pending
        assert pending is not None
        return self.washout.limiter.next_t(self._cueing.t + pending[2], pending[8])

    def finish(self) -> tuple[PlatformTarget, CableSetpoint]:
        """The (target, setpoint) of the tick :meth:`step` answered True for, built from
        its arrays by each stage's own finishing method; the setpoint's arrays are a copy
        of the message rows."""
        message = self._pending[9]  # type: ignore[index]
        shaped = self._pending[4] & SHAPED  # type: ignore[index]
        target = self._finish_washout()
        if shaped:
            self.shaper.actions += 1  # type: ignore[union-attr]
            target = with_acted(target, (SHAPER_NAME,))
        rows = message.copy()
        return target, self.setpoints.setpoint_from_rows(target.t, rows)

    def _finish_washout(self) -> PlatformTarget:
        """The pending tick's sanitizer output, cue and limited target (their finishing
        methods, as :meth:`Washout.step` runs them), and its stage times."""
        (step, san_out, dt_cue, cue_out, code, flags, n_sub, h, dt_f, _,
         plan_s) = self._pending  # type: ignore[misc]
        s0, s1, s2, s3, s4 = self._stamps.tolist()  # ints: np.int64 * float costs ~2.6 us
        self.setpoint_s = (s4 - s3) * 1e-9
        tick_s = (s3 - s2) * 1e-9
        self._pending = None
        if san_out is self._spare_san:  # taken: the next tick's own
            self._spare_san = np.empty(_OUT_SIZE)
        self._spare_cue = np.empty(TARGET_SIZE)
        washout = self.washout
        san = washout.sanitizer
        acted = san.held()[1] if step is None else san.finish(step, san_out)[1]
        cue = self._cueing.finish(dt_cue, cue_out, code >> 20 & 31)
        limiter = washout.limiter
        k0, q0 = limiter.kinematics_s, limiter.tensions_s
        rare = code >> 16 & 15 != 3  # not the common path (status 1): timed
        c0 = perf_counter() if rare else 0.0
        flags = limiter.after_tick(code & 0xFFFFF, tick_s, flags, n_sub, h)
        target = limiter.emit(cue.t, cue.limited, dt_f, flags)
        if acted:
            target = with_acted(target, acted)
        kin, ten = limiter.kinematics_s - k0, limiter.tensions_s - q0
        rare_s = perf_counter() - c0 if rare else 0.0
        washout.last_stage_s = (plan_s + (s1 - s0) * 1e-9, (s2 - s1) * 1e-9,
                                tick_s + rare_s - kin - ten, kin, ten)
        return target


def shape_setpoint(shaper: CableShaper, target: PlatformTarget, setpoint: CableSetpoint,
                   h: float) -> PlatformTarget:
    """The object path's final stage: ``setpoint``'s lengths, velocities and motor angles
    shaped in place by ``shaper`` (step ``h`` s; :func:`cdpr.shaper.shape_kernel`, as the
    compiled tick runs it) before anything else sees them; returns ``target``, with
    ``"cable-rate"`` in its ``limited`` when the shaper acted."""
    rows = (setpoint.lengths, setpoint.velocities, setpoint.motor_angles)
    if not all(r.flags.writeable and r.flags.c_contiguous and r.dtype == np.float64
               for r in rows):
        rows = tuple(np.array(r, dtype=np.float64) for r in rows)
        object.__setattr__(setpoint, "lengths", rows[0])
        object.__setattr__(setpoint, "velocities", rows[1])
        object.__setattr__(setpoint, "motor_angles", rows[2])
    if shaper.apply(*rows, h):
        return with_acted(target, (SHAPER_NAME,))
    return target
