"""The common interface of the cueing algorithms and the factory that builds them.

A cueing algorithm turns game motion (:class:`~washout.messages.VehicleState`, vehicle frame
ISO 8855) into the *unlimited* platform target (:class:`~washout.messages.PlatformTarget`,
base frame F_b): the robot's home pose plus the cue, with the cue's velocity, angular
velocity, acceleration and angular acceleration taken from the filter states (consistent
derivatives, no finite differences), and ``limited`` naming the soft limits that acted.
The safety limiter (:mod:`washout.limiter`) runs after it.

Algorithms: ``classical`` (default; :class:`washout.classical.ClassicalWashout`, Reid &
Nahon structure) and ``pose`` (:class:`washout.pose.PoseMapping`, the direct mapping of
seed 001 papers 3 and 7). Both hold no per-step dicts, JSON or logging.

Composition with the home pose (R_h, p_h): ``R = R_h R_cue``, ``p = p_h + R_h p_cue``,
velocities rotated by R_h (vrms8's home orientation is level, so R_h = I there).
The cue's orientation is given as roll, pitch, yaw angles of R_cue = Rz Ry Rx (DESIGN.md);
its angular velocity in F_b follows from the angle rates (see
:func:`cdpr.rotation.angular_rates_from_rpy_rates`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.robot import Robot
from cdpr.rotation import (
    _rates_from_rpy_rates,
    angular_rates_from_rpy_rates,
    matrix_from_rpy,
    quaternion_from_matrix,
    quaternion_from_rpy,
    rpy_from_matrix,
)
from washout.messages import PlatformTarget, VehicleState
from washout.profile import DEFAULT_PROFILE, Profile, load_profile

FloatArray = NDArray[np.float64]

ALGORITHMS = ("classical", "pose")
DEFAULT_ALGORITHM = "classical"

# Names of the soft limits a cueing algorithm reports in PlatformTarget.limited.
SCALE_LIMIT = "scale-limit"
"""A soft limit L tanh(x / L) on a scaled input took off more than 5 % of it."""
ROTATION_LIMIT = "rotation-limit"
"""The soft limit on the scaled angular velocity (classical rotational channel) acted."""
TILT_CLIP = "tilt-clip"
"""The tilt-coordination angle asin(f / g) was clipped to the profile's max tilt."""
TILT_RATE = "tilt-rate"
"""The tilt rate ran at its limit (perception threshold, Groen & Bles 2004)."""
TILT_ACCELERATION = "tilt-acceleration"
"""The tilt angular acceleration ran at its limit."""

SOFT_LIMIT_KNEE = 0.3994581122927263
"""u at which tanh(u) / u = 0.95: a soft limit is reported when |x| > SOFT_LIMIT_KNEE L."""

MIN_DT = 1e-6
"""Steps with dt below this (s, or not finite) hold the last target."""


@runtime_checkable
class Cueing(Protocol):
    """What every cueing algorithm offers (and all the loop may call)."""

    name: str
    profile: Profile

    def step(self, state: VehicleState, dt: float) -> PlatformTarget:
        """Advance by dt (s, time since the previous step) to ``state``; the unlimited target."""
        ...

    def reset(self) -> None:
        """Forget all history: the next step starts as the first one."""
        ...


def make_cueing(name: str = DEFAULT_ALGORITHM, robot: Robot | None = None,
                profile: Profile | str | Path = DEFAULT_PROFILE) -> Cueing:
    """Build a cueing algorithm by name.

    Parameters
    ----------
    name : str
        ``"classical"`` or ``"pose"``.
    robot : Robot, optional
        Its home pose is the neutral platform pose; default ``cdpr.robot.load("vrms8")``.
    profile : Profile or str or Path
        A loaded profile, a shipped profile name or a ``.toml`` path.

    Raises
    ------
    ValueError
        for an unknown algorithm name; :class:`~washout.profile.ProfileError` for a bad
        profile.
    """
    if robot is None:
        from cdpr.robot import load

        robot = load()
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    if name == "classical":
        from washout.classical import ClassicalWashout

        return ClassicalWashout(robot, prof)
    if name == "pose":
        from washout.pose import PoseMapping

        return PoseMapping(robot, prof)
    raise ValueError(f"unknown cueing algorithm {name!r}; choose one of {', '.join(ALGORITHMS)}")


# --------------------------------------------------------------------------- shared maths


class SoftLimit:
    """Per-axis smooth saturation ``y = L tanh(k x / L)`` (L = inf: ``y = k x``).

    Parameters
    ----------
    scale : sequence of float, length n
        Gains k (dimensionless).
    limit : sequence of float, length n
        Soft limits L in the unit of the output (> 0, inf allowed).

    Notes
    -----
    ``d y / d x = k sech^2(k x / L)``: slope k at 0; at the reporting knee
    ``|k x| = SOFT_LIMIT_KNEE L`` the output is 95 % of ``k x``. Scalar maths on purpose:
    for a handful of axes it is faster than numpy's per-call overhead.
    """

    def __init__(self, scale: Sequence[float], limit: Sequence[float]) -> None:
        self._axes = tuple(
            (float(k), float(L), math.isinf(L), SOFT_LIMIT_KNEE * float(L))
            for k, L in zip(scale, limit, strict=True))

    def __call__(self, x: Sequence[float]) -> tuple[list[float], list[bool]]:
        """The limited values and, per axis, whether the limit acted."""
        out: list[float] = []
        acted: list[bool] = []
        for xi, (k, L, inf, knee) in zip(x, self._axes, strict=True):
            s = k * xi
            out.append(s if inf else L * math.tanh(s / L))
            acted.append(abs(s) > knee)
        return out, acted


class TargetBuilder:
    """Home pose + cue -> :class:`PlatformTarget` (composition as in the module notes)."""

    def __init__(self, robot: Robot) -> None:
        self.home_position = np.array(robot.home_position, dtype=float)
        self.home_rpy = np.array(robot.home_rpy, dtype=float)
        self._Rh = matrix_from_rpy(self.home_rpy)
        self._level = not bool(np.any(self.home_rpy))
        self._home = tuple(self.home_position.tolist())
        self._zero = np.zeros(3)
        self.home = self.build(0.0, self._zero, self._zero, self._zero, (0.0, 0.0, 0.0),
                               (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ())

    def build(self, t: float, p: Sequence[float], v: ArrayLike, a: ArrayLike,
              rpy: tuple[float, float, float], rate: tuple[float, float, float],
              acc: tuple[float, float, float], limited: tuple[str, ...]) -> PlatformTarget:
        """The target for cue position p, velocity v, acceleration a (3, m, m/s, m/s^2,
        vehicle-aligned platform axes; v and a are kept as given when ndarrays) and cue
        angles, angle rates and their derivatives."""
        if self._level:
            om, al = _rates_from_rpy_rates(rpy[1], rpy[2], rate, acc)
            h = self._home
            return PlatformTarget(t, np.array((h[0] + p[0], h[1] + p[1], h[2] + p[2])),
                                  np.array(rpy), quaternion_from_rpy(*rpy), np.asarray(v),
                                  np.array(om), np.asarray(a), np.array(al), limited)
        omega, alpha = angular_rates_from_rpy_rates(rpy, rate, acc)
        Rh = self._Rh
        R = Rh @ matrix_from_rpy(rpy)
        return PlatformTarget(t, self.home_position + Rh @ p, rpy_from_matrix(R),
                              quaternion_from_matrix(R), Rh @ v, Rh @ omega, Rh @ a,
                              Rh @ alpha, limited)

    def hold(self, last: PlatformTarget | None, t: float) -> PlatformTarget:
        """The last target again (or home) for a step that cannot advance time."""
        base = self.home if last is None else last
        return PlatformTarget(t, base.position, base.rpy, base.quaternion, base.velocity,
                              base.angular_velocity, base.acceleration,
                              base.angular_acceleration, base.limited)
