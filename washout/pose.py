"""Direct pose mapping: the game's attitude, height and lateral motion, scaled, limited and
smoothed (the seeds' approach), for games or players that prefer it to washout.

Seed 001, paper 3 (Tho & Thinh 2023, Sect. 6, Fig. 12): the game's z, roll and pitch are
sent to the platform, limited to roll/pitch +-40 deg, yaw +-10 deg and z in the safe range.
Paper 7 (Quan, Tho & Thinh 2022, "Implementation of the Racing Game with the Virtual
Reality and CSPR", Sect. 4): the car's offset across the road, its rotation about z, and a
rotation about y "to create an additional feeling of acceleration or deceleration".

Per step (vehicle frame ISO 8855 = platform axes at the neutral pose; SI units):

* roll, pitch: the vehicle's roll and pitch (``VehicleState.rpy``), same sign (ISO 8855
  and the platform both have positive pitch nose-down: the platform tilts forward when the
  game's car or sled goes downhill, as in paper 3 Fig. 9a);
* acceleration pitch (paper 7): ``pitch += gain asin(-a_x / g)`` with the longitudinal
  kinematic acceleration ``a_x = f_x + g sin(pitch_v)`` (the specific force minus the body-x
  component of gravity, exact for R = Rz Ry Rx; ``a_x = f_x`` when rpy is absent). Braking
  pitches nose-down (DESIGN.md sign sense);
* yaw: the vehicle heading, unwrapped (increments wrapped to [-pi, pi)), relative to the
  first sample, through ``H(s) = s^2 / (s + w_y)^2``: the heading of a steady turn grows
  without bound, H brings a ramp back to zero;
* heave: the world height (``position[2]``) relative to the first sample through
  ``s^2 / (s + w_h)^2`` (a slowly tracking reference: hills and ramps wash out, bumps pass);
* lateral: the body lateral velocity integrated and high-passed,
  ``Y = s / (s + w_l)^2 v_y``, i.e. the lateral displacement relative to a slowly tracking
  path (paper 7's "distance from the centre line" without a track model);
* each axis scaled, soft-limited ``L tanh(x / L)`` and smoothed by the critically damped
  low-pass ``w_s^2 / (s + w_s)^2``, whose states give the velocity and acceleration.

Missing inputs (``rpy``, ``position`` or ``velocity`` None) make those axes neutral: the
angle inputs go to 0, the held relative heading/height decays through the high-pass, the
lateral input goes to 0; when an input comes back it is re-anchored (no jump).
"""

from __future__ import annotations

import math

import numpy as np

from cdpr.robot import Robot
from cdpr.rotation import wrap_angle
from washout.cueing import MIN_DT, SCALE_LIMIT, SoftLimit, TargetBuilder
from washout.filters import LtiFilter, second_order_high_pass, second_order_low_pass
from washout.messages import GRAVITY, PlatformTarget, VehicleState
from washout.profile import Profile


class PoseMapping:
    """Direct, scaled, limited and smoothed pose mapping (seed 001 papers 3 and 7).

    Parameters
    ----------
    robot : Robot
        Its home pose is the neutral platform pose.
    profile : Profile
        The ``pose`` table is used.
    """

    name = "pose"

    def __init__(self, robot: Robot, profile: Profile) -> None:
        self.robot = robot
        self.profile = profile
        pp = profile.pose
        self._builder = TargetBuilder(robot)
        hp_y = second_order_high_pass(pp.yaw_washout, 1.0)
        hp_h = second_order_high_pass(pp.heave_washout, 1.0)
        _, den_l = second_order_high_pass(pp.lateral_washout, 1.0)
        self._hp = LtiFilter.parallel([
            (LtiFilter.from_transfer_functions([hp_y[0]], hp_y[1]), [0]),
            (LtiFilter.from_transfer_functions([hp_h[0]], hp_h[1]), [1]),
            (LtiFilter.from_transfer_functions([[1.0, 0.0]], den_l), [2]),
        ], 3)
        num, den = second_order_low_pass(pp.smoothing, 1.0)
        lp = [np.polymul(num, [1.0] + [0.0] * k) for k in range(3)]  # y, y', y''
        self._lp = LtiFilter.parallel(
            [(LtiFilter.from_transfer_functions(lp, den), [i]) for i in range(5)], 5)
        self._limit = SoftLimit(
            (pp.roll_scale, 1.0, pp.yaw_scale, pp.heave_scale, pp.lateral_scale),
            (pp.roll_limit, pp.pitch_limit, pp.yaw_limit, pp.heave_limit, pp.lateral_limit))
        self._pitch_scale = pp.pitch_scale
        self._acc_gain = pp.acceleration_pitch_gain
        self._hp_in = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        """Forget all history; the next step starts anew (relative heading/height = 0)."""
        self._started = False
        self._t = 0.0
        self._last: PlatformTarget | None = None
        self._yaw_last: float | None = None
        self._yaw_rel = 0.0
        self._z_last: float | None = None
        self._z_rel = 0.0
        self._hp.reset()
        self._lp.reset()

    def _stage1(self, state: VehicleState) -> np.ndarray:
        """Relative heading (rad), relative height (m), lateral velocity (m/s)."""
        rpy = state.rpy
        if rpy is None:
            self._yaw_last = None
        else:
            yaw = float(rpy[2])
            if self._yaw_last is not None:
                self._yaw_rel += wrap_angle(yaw - self._yaw_last)
            self._yaw_last = yaw
        pos = state.position
        if pos is None:
            self._z_last = None
        else:
            z = float(pos[2])
            if self._z_last is not None:
                self._z_rel += z - self._z_last
            self._z_last = z
        u = self._hp_in
        u[0] = self._yaw_rel
        u[1] = self._z_rel
        u[2] = 0.0 if state.velocity is None else float(state.velocity[1])
        return u

    def step(self, state: VehicleState, dt: float) -> PlatformTarget:
        """Advance by dt (s) to ``state``; the unlimited platform target.

        Parameters
        ----------
        state : VehicleState
            ``rpy``, ``position``, ``velocity`` and ``specific_force[0]`` are used.
        dt : float
            Time since the previous step, s. Below 1 us (or NaN) the last target is held.
        """
        if not dt >= MIN_DT:
            return self._builder.hold(self._last, self._t)
        u = self._stage1(state)
        if not self._started:
            self._hp.initialize(u, steady=True)
            self._t = float(state.t_recv) - dt
            self._started = True
        hp = self._hp.step(u, dt)
        rpy = state.rpy
        fx = float(state.specific_force[0])
        if rpy is None:
            roll = pitch = 0.0
        else:
            roll = float(rpy[0])
            pitch = self._pitch_scale * float(rpy[1])
            fx += GRAVITY * math.sin(float(rpy[1]))
        if self._acc_gain:
            pitch += self._acc_gain * math.asin(min(1.0, max(-1.0, -fx / GRAVITY)))
        lim, acted = self._limit((roll, pitch, *hp.tolist()))
        y = self._lp.step(lim, dt).tolist()  # per axis: value, rate, acceleration
        self._t += dt
        p = (0.0, y[12], y[9])
        v = np.array((0.0, y[13], y[10]))
        a = np.array((0.0, y[14], y[11]))
        target = self._builder.build(self._t, p, v, a, (y[0], y[3], y[6]),
                                     (y[1], y[4], y[7]), (y[2], y[5], y[8]),
                                     (SCALE_LIMIT,) if any(acted) else ())
        self._last = target
        return target
