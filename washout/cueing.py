"""The common interface of the cueing algorithms and the factory that builds them.

A cueing algorithm turns game motion (:class:`~washout.messages.VehicleState`, vehicle frame
ISO 8855) into the *unlimited* platform target (:class:`~washout.messages.PlatformTarget`,
base frame F_b): the robot's home pose plus the cue, with the cue's velocity, angular
velocity, acceleration and angular acceleration taken from the filter states (consistent
derivatives, no finite differences), and ``limited`` naming the soft limits that acted.
The safety limiter (:mod:`washout.limiter`) runs after it.

Algorithms: ``classical`` (default; :class:`washout.classical.ClassicalWashout`, Reid &
Nahon structure), ``pose`` (:class:`washout.pose.PoseMapping`, the direct mapping of
seed 001 papers 3 and 7) and ``mpc`` (:class:`washout.mpc.MpcCueing`, model-predictive
cueing on the perceived cues). None holds per-step dicts, JSON or logging.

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

from cdpr.fastinit import slot_filler
from cdpr.jit import kernel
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

ALGORITHMS = ("classical", "pose", "mpc")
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
        ``"classical"``, ``"pose"`` or ``"mpc"``.
    robot : Robot, optional
        Its home pose is the neutral platform pose; default ``cdpr.robot.load("vrms8")``.
    profile : Profile or str or Path
        A loaded profile, a shipped profile name or a ``.toml`` path. For ``mpc`` a
        shipped name without an [mpc] table (``default``, ``gentle``, ``sport``) means its
        ``mpc-`` twin.

    Raises
    ------
    ValueError
        for an unknown algorithm name; :class:`~washout.profile.ProfileError` for a bad
        profile.
    """
    if robot is None:
        from cdpr.robot import load

        robot = load()
    if name == "mpc":
        from washout.mpc import MpcCueing, mpc_profile

        return MpcCueing(robot, mpc_profile(profile))
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    if name == "classical":
        from washout.classical import ClassicalWashout

        return ClassicalWashout(robot, prof)
    if name == "pose":
        from washout.pose import PoseMapping

        return PoseMapping(robot, prof)
    raise ValueError(f"unknown cueing algorithm {name!r}; choose one of {', '.join(ALGORITHMS)}")


# --------------------------------------------------------------------------- shared maths


@kernel
def soft_limit(par: FloatArray, x: FloatArray, out: FloatArray) -> int:
    """Per-axis smooth saturation ``out_i = L_i tanh(k_i x_i / L_i)`` (L_i = inf:
    ``k_i x_i``), n = len(x) axes.

    Parameters
    ----------
    par : ndarray, shape (3 n,)
        Gains k (dimensionless), limits L (unit of the output, > 0, inf allowed) and knees
        ``SOFT_LIMIT_KNEE L``, n of each.
    x, out : ndarray, shape (n,)
        Input and output (may be the same array).

    Returns
    -------
    int
        Bit i set when the limit of axis i acted (``|k_i x_i| > knee_i``; never for L = inf
        nor for NaN).
    """
    n = x.shape[0]
    acted = 0
    for i in range(n):
        lim = par[n + i]
        s = par[i] * x[i]
        out[i] = s if math.isinf(lim) else lim * math.tanh(s / lim)
        if abs(s) > par[2 * n + i]:
            acted |= 1 << i
    return acted


class SoftLimit:
    """Per-axis smooth saturation ``y = L tanh(k x / L)`` (L = inf: ``y = k x``), the
    compiled :func:`soft_limit` behind a list interface.

    Parameters
    ----------
    scale : sequence of float, length n
        Gains k (dimensionless).
    limit : sequence of float, length n
        Soft limits L in the unit of the output (> 0, inf allowed).

    Notes
    -----
    ``d y / d x = k sech^2(k x / L)``: slope k at 0; at the reporting knee
    ``|k x| = SOFT_LIMIT_KNEE L`` the output is 95 % of ``k x``.
    """

    def __init__(self, scale: Sequence[float], limit: Sequence[float]) -> None:
        k = [float(v) for v in scale]
        lim = [float(v) for v in limit]
        if len(k) != len(lim):
            raise ValueError(f"{len(k)} scales for {len(lim)} limits")
        self.n = len(k)
        self.par = np.array(k + lim + [SOFT_LIMIT_KNEE * v for v in lim])
        """The kernel's parameters (:func:`soft_limit`)."""
        soft_limit(self.par, np.zeros(self.n), np.empty(self.n))  # compile/load now

    def __call__(self, x: Sequence[float]) -> tuple[list[float], list[bool]]:
        """The limited values and, per axis, whether the limit acted."""
        xa = np.asarray(x, dtype=np.float64)
        if xa.shape != (self.n,):
            raise ValueError(f"expected {self.n} values, got shape {xa.shape}")
        out = np.empty(self.n)
        acted = soft_limit(self.par, xa, out)
        return out.tolist(), [bool(acted >> i & 1) for i in range(self.n)]


# The cue and target block of a compiled cueing step (:func:`compose_level`), float64:
POSITION, RPY, QUATERNION = 0, 3, 6  # [0:3] m, [3:6] rad, [6:10] (x, y, z, w)
VELOCITY, ANGULAR_VELOCITY = 10, 13  # [10:13] m/s, [13:16] rad/s
ACCELERATION, ANGULAR_ACCELERATION = 16, 19  # [16:19] m/s^2, [19:22] rad/s^2
RPY_RATE, RPY_ACCELERATION = 22, 25  # [22:25] rad/s, [25:28] rad/s^2: d/dt of rpy, twice
TARGET_SIZE = 28


@kernel
def compose_level(home: FloatArray, out: FloatArray) -> None:
    """Home pose + cue for a level home orientation (R_h = I), in place on the target block.

    In: cue position p, velocity, acceleration (vehicle-aligned platform axes = F_b),
    angles rpy with their rates and accelerations, at the offsets above. Out:
    ``position = p_h + p``, the quaternion of R = Rz Ry Rx (rpy) and the angular velocity
    and acceleration in F_b; velocity and acceleration stay as they are.

    Notes
    -----
    Written out from :func:`cdpr.rotation.quaternion_from_rpy` (half-angle products
    ``q = q_z(yaw) q_y(pitch) q_x(roll)``, w >= 0) and
    :func:`cdpr.rotation.angular_rates_from_rpy_rates` (seed 001 paper 3 Eqs. (6)-(7):
    ``omega = E(rpy) r``, ``alpha = E(rpy) r' + E' r`` with
    ``E = [[c_y c_p, -s_y, 0], [s_y c_p, c_y, 0], [-s_p, 0, 1]]``), the same operations in
    the same order, so the two agree to the last bit.
    """
    for i in range(3):
        out[POSITION + i] = home[i] + out[POSITION + i]
    roll, pitch, yaw = out[RPY], out[RPY + 1], out[RPY + 2]
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    w = cr * cp * cy + sr * sp * sy
    qx = sr * cp * cy - cr * sp * sy
    qy = cr * sp * cy + sr * cp * sy
    qz = cr * cp * sy - sr * sp * cy
    sign = -1.0 if w < 0.0 else 1.0
    out[QUATERNION] = sign * qx
    out[QUATERNION + 1] = sign * qy
    out[QUATERNION + 2] = sign * qz
    out[QUATERNION + 3] = sign * w
    ra, rb, rg = out[RPY_RATE], out[RPY_RATE + 1], out[RPY_RATE + 2]
    qa, qb, qg = out[RPY_ACCELERATION], out[RPY_ACCELERATION + 1], out[RPY_ACCELERATION + 2]
    cb, sb, cg, sg = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    out[ANGULAR_VELOCITY] = cg * cb * ra - sg * rb
    out[ANGULAR_VELOCITY + 1] = sg * cb * ra + cg * rb
    out[ANGULAR_VELOCITY + 2] = -sb * ra + rg
    out[ANGULAR_ACCELERATION] = (cg * cb * qa - sg * qb + (-cg * sb * rb - sg * cb * rg) * ra
                                 - cg * rg * rb)
    out[ANGULAR_ACCELERATION + 1] = (sg * cb * qa + cg * qb
                                     + (-sg * sb * rb + cg * cb * rg) * ra - sg * rg * rb)
    out[ANGULAR_ACCELERATION + 2] = -sb * qa + qg - cb * rb * ra


new_target = slot_filler(PlatformTarget)
"""``PlatformTarget(t, position, rpy, quaternion, velocity, angular_velocity, acceleration,
angular_acceleration, limited)`` without the frozen ``__init__`` (~2.5 -> ~1 us a tick;
:mod:`cdpr.fastinit`): the same frozen object."""


class TargetBuilder:
    """Home pose + cue -> :class:`PlatformTarget` (composition as in the module notes)."""

    def __init__(self, robot: Robot) -> None:
        self.home_position = np.array(robot.home_position, dtype=float)
        self.home_rpy = np.array(robot.home_rpy, dtype=float)
        self._Rh = matrix_from_rpy(self.home_rpy)
        self.level = not bool(np.any(self.home_rpy))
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
        if self.level:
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
