"""The whole washout stage of one tick: sanitize -> cueing -> safety limiter.

``Washout.step(state, t)`` takes the VehicleState the bridge holds this tick (the same
object again between packets, or None before the first) and the tick's monotonic time,
and returns a PlatformTarget that is inside the robot's safe box, within its motion
limits and wrench-feasible (the limiter's guarantee), with ``limited`` naming every
stage that acted (the sanitizer's "nan", "clamp", "spike", "stale" too).
"""

from __future__ import annotations

import math
from pathlib import Path
from time import perf_counter

import numpy as np
from numpy.typing import NDArray

from cdpr.jit import kernel
from cdpr.robot import Robot
from washout.cueing import DEFAULT_ALGORITHM, make_cueing, new_target
from washout.limiter import DT_NOMINAL, SafetyLimiter
from washout.messages import PlatformTarget, VehicleState
from washout.profile import DEFAULT_PROFILE, Profile
from washout.sanitize import InputSanitizer

FloatArray = NDArray[np.float64]


@kernel
def blend_kernel(p: FloatArray, r: FloatArray, v: FloatArray, w: FloatArray,
                 a: FloatArray, al: FloatArray, home: FloatArray, gain: float,
                 out: FloatArray) -> None:
    """``out`` (22) = [pose (6), quaternion (4), rates (6), accelerations (6)] of the cue
    blended with the neutral pose ``home`` (6): ``pose = home + gain (cue - home)`` (rpy
    blended per angle, fine for the small angles of a motion platform), rates and
    accelerations times ``gain``; the quaternion (x, y, z, w), w >= 0, of the blended rpy
    as :func:`cdpr.rotation.quaternion_from_rpy` computes it (its half-angle products,
    written out here)."""
    for i in range(3):
        out[i] = (p[i] - home[i]) * gain + home[i]
        out[3 + i] = (r[i] - home[3 + i]) * gain + home[3 + i]
        out[10 + i] = v[i] * gain
        out[13 + i] = w[i] * gain
        out[16 + i] = a[i] * gain
        out[19 + i] = al[i] * gain
    cr, sr = math.cos(0.5 * out[3]), math.sin(0.5 * out[3])
    cp, sp = math.cos(0.5 * out[4]), math.sin(0.5 * out[4])
    cy, sy = math.cos(0.5 * out[5]), math.sin(0.5 * out[5])
    qw = cr * cp * cy + sr * sp * sy
    sign = -1.0 if qw < 0.0 else 1.0
    out[6] = sign * (sr * cp * cy - cr * sp * sy)
    out[7] = sign * (cr * sp * cy + sr * cp * sy)
    out[8] = sign * (cr * cp * sy - sr * sp * cy)
    out[9] = sign * qw


def _blend(cue: PlatformTarget, home: FloatArray, gain: float) -> PlatformTarget:
    """The cue blended with ``home`` (the 6-pose array) by ``gain``: :func:`blend_kernel`
    (the soft start, pause and park run it every tick: ~7 us as four numpy operations and
    a Python quaternion, one compiled call now); the fields are views of one new vector,
    which nothing else holds."""
    out = np.empty(22)
    fields = (cue.position, cue.rpy, cue.velocity, cue.angular_velocity, cue.acceleration,
              cue.angular_acceleration)
    try:
        blend_kernel(*fields, home, float(gain), out)
    except TypeError:  # arrays the kernel was not built for (read-only, strided, lists)
        blend_kernel(*(np.array(f, dtype=np.float64).reshape(3) for f in fields), home,
                     float(gain), out)
    return new_target(float(cue.t), out[0:3], out[3:6], out[6:10], out[10:13], out[13:16],
                      out[16:19], out[19:22], tuple(cue.limited))


class Washout:
    """Motion cueing with its always-on input sanitation and safety limiter.

    Parameters
    ----------
    robot : Robot
    profile : Profile, shipped profile name or ``.toml`` path
    algorithm : ``"classical"`` (default) or ``"pose"``

    Attributes
    ----------
    last_stage_s : tuple of float
        Seconds spent in each of :attr:`STAGE_NAMES` during the last :meth:`step`
        (``time.perf_counter``): "limiter" is the limiter without its feasibility gate's
        IK and dynamics wrench ("kinematics") and tension solves ("tensions").
    """

    STAGE_NAMES = ("sanitize", "cueing", "limiter", "kinematics", "tensions")

    def __init__(self, robot: Robot, profile: Profile | str | Path = DEFAULT_PROFILE,
                 algorithm: str = DEFAULT_ALGORITHM) -> None:
        self.robot = robot
        self.cueing = make_cueing(algorithm, robot, profile)
        self.sanitizer = InputSanitizer()
        self.limiter = SafetyLimiter(robot)
        self._home = np.array(robot.home_pose, dtype=float)
        blend_kernel(*([self._home[:3]] * 6), self._home, 0.5, np.empty(22))  # compile now
        if getattr(blend_kernel, "signatures", None):
            blend_kernel.disable_compile()  # a tick never compiles: other kinds TypeError
        self._t: float | None = None
        self.last_dt = DT_NOMINAL  # the step of the last step(), s (before the limiter clamps)
        self.max_step = math.inf
        """Longest step (s) the cueing and limiter integrate per :meth:`step`: the loop
        sets its nominal period, so that a late tick or a stall is one step on the
        setpoint grid, never a bigger one (DESIGN.md "The setpoint stream")."""
        self.last_stage_s: tuple[float, ...] = (0.0,) * len(self.STAGE_NAMES)

    def prepare(self, *dts: float) -> None:
        """Build the cueing filters' step matrices for ticks ``dts`` (s) apart and for the
        first tick (:data:`DT_NOMINAL`) now, not in the first ticks of a session (~3 ms of
        matrix exponentials, three deadlines at 1 kHz; in the wake mode every dt of the
        loop's grid would otherwise cost ~0.1-0.2 ms the first time it occurs). Changes no
        state."""
        from washout.filters import LtiFilter

        for value in vars(self.cueing).values():
            if isinstance(value, LtiFilter):
                for dt in (*dts, DT_NOMINAL):
                    value.discrete(dt)

    @property
    def algorithm(self) -> str:
        """Name of the cueing algorithm."""
        return self.cueing.name

    def reset(self) -> None:
        """Back to the neutral (home) pose, all filter states cleared."""
        self.cueing.reset()
        self.sanitizer.reset()
        self.limiter.reset()
        self._t = None

    def step(self, state: VehicleState | None, t: float, gain: float = 1.0) -> PlatformTarget:
        """One tick at monotonic time ``t`` (s); see the module docstring.

        ``gain`` in [0, 1] blends the cue with the neutral pose before the limiter (the
        safety supervisor's soft start, pause and park): target = home + gain (cue - home),
        its rates scaled alike.
        """
        c0 = perf_counter()
        dt = self.last_dt = self.dt_to(t)
        self.clock_to(t)
        clean, acted = self.sanitizer.clean(state, t)
        c1 = perf_counter()
        cue = self.cueing.step(clean, max(dt, 0.0))
        if gain < 1.0:
            cue = _blend(cue, self._home, max(gain, 0.0))
        c2 = perf_counter()
        limiter = self.limiter
        k0, q0 = limiter.kinematics_s, limiter.tensions_s
        target = with_acted(limiter.apply(cue, dt), acted)
        c3 = perf_counter()
        kin, ten = limiter.kinematics_s - k0, limiter.tensions_s - q0
        self.last_stage_s = (c1 - c0, c2 - c1, c3 - c2 - kin - ten, kin, ten)
        return target

    def dt_to(self, t: float) -> float:
        """The step (s) from the last :meth:`step` to monotonic time ``t``, at most
        :attr:`max_step`: :data:`DT_NOMINAL` for the first step or a non-finite ``t``."""
        if self._t is None or not math.isfinite(t):
            return min(DT_NOMINAL, self.max_step)
        dt = t - self._t
        return dt if dt <= self.max_step else self.max_step

    def clock_to(self, t: float) -> None:
        """Move the washout's clock to ``t`` (s; a non-finite ``t`` leaves it), as
        :meth:`step` does (the compiled tick, :mod:`bridge.fastpath`, steps the stages
        itself)."""
        if math.isfinite(t):
            self._t = t

    @property
    def home(self) -> FloatArray:
        """The neutral pose (6: position m, rpy rad) the soft start blends with."""
        return self._home


def with_acted(target: PlatformTarget, acted: tuple[str, ...]) -> PlatformTarget:
    """``target`` with the sanitizer's names ``acted`` added to its ``limited`` (itself
    when there are none)."""
    if not acted:
        return target
    tg = target  # dataclasses.replace costs ~10 us a call; the constructor ~1 us
    return PlatformTarget(tg.t, tg.position, tg.rpy, tg.quaternion, tg.velocity,
                          tg.angular_velocity, tg.acceleration, tg.angular_acceleration,
                          tuple(dict.fromkeys(tg.limited + acted)))
