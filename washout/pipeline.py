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

from cdpr.robot import Robot
from cdpr.rotation import quaternion_from_rpy
from washout.cueing import DEFAULT_ALGORITHM, make_cueing, new_target
from washout.limiter import DT_NOMINAL, SafetyLimiter
from washout.messages import PlatformTarget, VehicleState
from washout.profile import DEFAULT_PROFILE, Profile
from washout.sanitize import InputSanitizer

FloatArray = NDArray[np.float64]


def _blend(cue: PlatformTarget, home: FloatArray, gain: float) -> PlatformTarget:
    """home + gain (cue - home) on the pose, rates and accelerations times gain (rpy blended
    per angle, fine for the small angles of a motion platform); ``home`` the 6-pose array.

    One 18-vector and four in-place numpy operations (the soft start, pause and park run it
    every tick: ~20 us as floats and eight arrays, ~7 us this way); the fields are views of
    the new vector, which nothing else holds."""
    out = np.concatenate((cue.position, cue.rpy, cue.velocity, cue.angular_velocity,
                          cue.acceleration, cue.angular_acceleration))
    pose = out[:6]
    np.subtract(pose, home, out=pose)
    out *= gain
    pose += home
    roll, pitch, yaw = out[3:6].tolist()
    return new_target(float(cue.t), out[0:3], out[3:6], quaternion_from_rpy(roll, pitch, yaw),
                      out[6:9], out[9:12], out[12:15], out[15:18], tuple(cue.limited))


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
        self._t: float | None = None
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
        dt = DT_NOMINAL if self._t is None or not math.isfinite(t) else t - self._t
        if math.isfinite(t):
            self._t = t
        clean, acted = self.sanitizer.clean(state, t)
        c1 = perf_counter()
        cue = self.cueing.step(clean, max(dt, 0.0))
        if gain < 1.0:
            cue = _blend(cue, self._home, max(gain, 0.0))
        c2 = perf_counter()
        limiter = self.limiter
        k0, q0 = limiter.kinematics_s, limiter.tensions_s
        target = limiter.apply(cue, dt)
        if acted:
            tg = target  # dataclasses.replace costs ~10 us a call; the constructor ~1 us
            target = PlatformTarget(tg.t, tg.position, tg.rpy, tg.quaternion, tg.velocity,
                                    tg.angular_velocity, tg.acceleration,
                                    tg.angular_acceleration,
                                    tuple(dict.fromkeys(tg.limited + acted)))
        c3 = perf_counter()
        kin, ten = limiter.kinematics_s - k0, limiter.tensions_s - q0
        self.last_stage_s = (c1 - c0, c2 - c1, c3 - c2 - kin - ten, kin, ten)
        return target
