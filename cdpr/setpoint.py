"""From a platform target to what the winches are told: the CableSetpoint of one tick.

Per tick (DESIGN.md data flow): inverse kinematics at the target pose, the dynamics
wrench with the target's accelerations (seed 001 paper 3 Eq. (19)), the tension
distribution warm-started from the previous tick (:class:`cdpr.tension.TensionDistributor`),
cable length rates l_dot = -A^T [v; w] (seed 000 Eq. (10)), elastic compensation
l0 = l / (1 + tau / EA) (seed 001 paper 3 Eqs. (26)-(28), see
:func:`cdpr.cable.compensated_lengths`) and motor angles q = q_h + (l0 - l_h) / k_c
(paper 9 Eq. (6), :func:`cdpr.cable.motor_angles_from_lengths`).

:class:`SetpointGenerator` evaluates the per-cable constants (1 / EA, k_c, home lengths)
once through those functions, so the tick itself is a few array operations: the checked
functions of :mod:`cdpr.cable` cost ~40-60 us a call here, their arithmetic ~3 us.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cdpr.cable import length_per_motor_radian
from cdpr.dynamics import required_wrench
from cdpr.kinematics import CableGeometry, inverse_kinematics_rotation
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy
from cdpr.tension import DEFAULT_METHOD, TensionDistributor, TensionSolution

FloatArray = NDArray[np.float64]


class PlatformState(Protocol):
    """What a setpoint needs of a platform target (``washout.messages.PlatformTarget``
    has these fields; cdpr does not import washout)."""

    t: float
    position: FloatArray
    rpy: FloatArray
    velocity: FloatArray
    angular_velocity: FloatArray
    acceleration: FloatArray
    angular_acceleration: FloatArray


@dataclass(frozen=True, slots=True)
class CableSetpoint:
    """What the rig is asked to do this tick (DESIGN.md field names).

    Attributes
    ----------
    t : float, s.
    lengths : ndarray (m,), commanded (compensated, unstrained) cable lengths, m.
    velocities : ndarray (m,), cable length rates, m/s.
    tensions : ndarray (m,), feed-forward tensions, N (always within the robot's limits).
    motor_angles : ndarray (m,), rad, from the home calibration.
    feasible : bool, the tensions exert the required wrench.
    method : str, tension distribution method.
    """

    t: float
    lengths: FloatArray
    velocities: FloatArray
    tensions: FloatArray
    motor_angles: FloatArray
    feasible: bool
    method: str


class SetpointGenerator:
    """Turns :class:`~washout.messages.PlatformTarget`-like inputs into setpoints.

    Parameters
    ----------
    robot : Robot
    method : str
        Tension distribution method (``qp`` default; see :data:`cdpr.tension.METHODS`).
    compensate : bool
        Apply the elastic compensation (a robot file without stiffness is rigid anyway).
    """

    def __init__(self, robot: Robot, method: str = DEFAULT_METHOD, compensate: bool = True
                 ) -> None:
        self.robot = robot
        self.method = method
        self._distributor = TensionDistributor(robot.tension_min, robot.tension_max, method)
        self._inv_ea = 1.0 / robot.stiffness if compensate else np.zeros(robot.n_cables)
        self._kc = length_per_motor_radian(robot.drum_radius, robot.groove_pitch,
                                           robot.gear_ratio)
        home = inverse_kinematics_rotation(robot, robot.home_position,
                                           matrix_from_rpy(robot.home_rpy))
        self.home_lengths = home.lengths.copy()
        self._planar = robot.dof != 6

    def reset(self) -> None:
        """Forget the previous tensions (the QP continuity term)."""
        self._distributor.reset()

    def compute(self, t: float, position: FloatArray, rpy: FloatArray, velocity: FloatArray,
                angular_velocity: FloatArray, acceleration: FloatArray,
                angular_acceleration: FloatArray,
                solved: tuple[CableGeometry, TensionSolution] | None = None) -> CableSetpoint:
        """The setpoint for a platform state (base frame, SI units).

        ``solved`` is the IK and tension solution of exactly this state when a previous
        stage has them (the safety limiter's feasibility gate solves the same problem):
        then the tick does not solve it twice.
        """
        if solved is None:
            R = matrix_from_rpy(rpy)
            geo = inverse_kinematics_rotation(self.robot, position, R)
            wrench = required_wrench(self.robot, R, acceleration, angular_velocity,
                                     angular_acceleration)
            sol = self._distributor.solve(geo.structure_matrix, wrench)
        else:
            geo, sol = solved
        A = geo.structure_matrix
        twist = np.concatenate([velocity, angular_velocity])
        if self._planar:
            twist = self.robot.reduce_vector(twist)
        np.negative(twist, out=twist)  # l_dot = (-twist) A: the same numbers as -(twist A)
        velocities = twist.dot(A)
        lengths = geo.lengths / (1.0 + sol.tensions * self._inv_ea)
        angles = (lengths - self.home_lengths) / self._kc
        return CableSetpoint(float(t), lengths, velocities, np.asarray(sol.tensions), angles,
                             bool(sol.feasible), self.method)

    def compute_target(self, target: PlatformState,
                       solved: tuple[CableGeometry, TensionSolution] | None = None,
                       ) -> CableSetpoint:
        """:meth:`compute` for a :class:`washout.messages.PlatformTarget`."""
        return self.compute(target.t, target.position, target.rpy, target.velocity,
                            target.angular_velocity, target.acceleration,
                            target.angular_acceleration, solved)
