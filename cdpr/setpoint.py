"""From a platform target to what the winches are told: the CableSetpoint of one tick.

Per tick (DESIGN.md data flow): inverse kinematics at the target pose, the dynamics
wrench with the target's accelerations (seed 001 paper 3 Eq. (19)), the tension
distribution warm-started from the previous tick (:class:`cdpr.tension.TensionDistributor`),
cable length rates l_dot = -A^T [v; w] (seed 000 Eq. (10)), elastic compensation
l0 = l / (1 + tau / EA) (seed 001 paper 3 Eqs. (26)-(28), see
:func:`cdpr.cable.compensated_lengths`), the rate of l0 (geometric rate and stretch rate:
the winch's velocity feed-forward; the kernel remembers the previous tensions) and motor
angles q = q_h + (l0 - l_h) / k_c
(paper 9 Eq. (6), :func:`cdpr.cable.motor_angles_from_lengths`).

:class:`SetpointGenerator` evaluates the per-cable constants (1 / EA, k_c, home lengths)
once through those functions; the tick's arithmetic (rates, compensation, motor angles)
is one compiled call, :func:`setpoint_kernel`, writing one (3, m) array whose rows are the
setpoint's lengths, rates and angles (a fresh array per tick: a setpoint is never
changed after it is made). The checked functions of :mod:`cdpr.cable` cost ~40-60 us a
call here, the numpy form of their arithmetic ~12 us, the kernel ~3 us.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cdpr.cable import length_per_motor_radian
from cdpr.dynamics import required_wrench
from cdpr.fastinit import slot_filler
from cdpr.jit import kernel
from cdpr.kinematics import CableGeometry, inverse_kinematics_rotation
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy
from cdpr.tension import DEFAULT_METHOD, TensionDistributor, TensionSolution

FloatArray = NDArray[np.float64]

INV_EA, HOME, KC, ROWS, PREV_TAU, MEMORY = range(6)
"""Rows of the (6, m) array of :func:`setpoint_kernel`: the constants 1 / EA [1/N], home
lengths [m], k_c [m/rad] and the twist components of A's rows (first n entries, as
floats: 0-2 linear, 3-5 angular); then the kernel's memory: the previous setpoint's
tensions [N] and, in row :data:`MEMORY`, its time [s] (entry 0) and whether there is one
(entry 1, 1.0 or 0.0)."""
MAX_RATE_STEP_S = 0.05
"""Setpoints further apart than this (s), or not after the previous one, take no stretch
rate (a restart, a reset or a stall: the tension's difference is no rate)."""


@kernel
def setpoint_kernel(A: FloatArray, lengths: FloatArray, tensions: FloatArray,
                    velocity: FloatArray, angular_velocity: FloatArray, t: float,
                    C: FloatArray, out: FloatArray) -> None:
    """One tick's cable commands from the geometry and tensions of a platform state.

    For each cable i (m cables, A of shape (n, m)):

    * compensated (unstrained) length ``l0_i = l_i / (1 + tau_i / EA_i)`` (seed 001
      paper 3 Eqs. (26)-(28)), m;
    * its rate, the winch's velocity feed-forward, m/s: the derivative of ``l0_i``,
      geometric rate and cable stretch together,
      ``l0_dot_i = (l_dot_i - l0_i tau_dot_i / EA_i) / (1 + tau_i / EA_i)``, with
      ``l_dot_i = -sum_r A[r, i] t_r`` (``t`` the twist ``[v; omega]`` reduced to A's
      rows, seed 000 Eq. (10), ``l_dot = -A^T t``) and the tension rate ``tau_dot_i`` the
      backward difference to the previous setpoint, ``(tau_i - tau_prev,i) / (t - t_prev)``
      (0 for the first setpoint, or one more than :data:`MAX_RATE_STEP_S` after it). A
      position servo fed the geometric rate alone lags every change of the stretch by its
      velocity lead (25 ms for seed 000 Eq. (36)): ~50 N of tension error RMS on a
      DiRT Rally stage with steel ropes, where 0.1 mm of length is ~40 N;
    * motor angle ``q_i = (l0_i - l_h,i) / k_c,i`` (paper 9 Eq. (6), q_h = 0), rad.

    Parameters
    ----------
    A : ndarray (n, m), structure matrix.
    lengths : ndarray (m,), geometric cable lengths l_i, m.
    tensions : ndarray (m,), N.
    velocity, angular_velocity : ndarray (3,), m/s and rad/s, base frame.
    t : float, the setpoint's time, s.
    C : ndarray (6, m), the constants and the memory (rows :data:`INV_EA`, :data:`HOME`,
        :data:`KC`, :data:`ROWS`, :data:`PREV_TAU`, :data:`MEMORY`); the memory is
        updated to this setpoint.
    out : ndarray (3, m), written: rows l0 (m), l0_dot (m/s), q (rad).
    """
    n = A.shape[0]
    m = A.shape[1]
    for i in range(m):
        out[1, i] = 0.0
    for r in range(n):
        k = int(C[ROWS, r])
        tw = -(velocity[k] if k < 3 else angular_velocity[k - 3])
        for i in range(m):
            out[1, i] += tw * A[r, i]
    step = t - C[MEMORY, 0]
    rate = 1.0 / step if C[MEMORY, 1] > 0.0 and 0.0 < step <= MAX_RATE_STEP_S else 0.0
    for i in range(m):
        stretch = 1.0 + tensions[i] * C[INV_EA, i]
        l0 = lengths[i] / stretch
        tau_dot = (tensions[i] - C[PREV_TAU, i]) * rate
        out[0, i] = l0
        out[1, i] = (out[1, i] - l0 * tau_dot * C[INV_EA, i]) / stretch
        out[2, i] = (l0 - C[HOME, i]) / C[KC, i]
        C[PREV_TAU, i] = tensions[i]
    C[MEMORY, 0] = t
    C[MEMORY, 1] = 1.0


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


class SolvedGate(Protocol):
    """What a setpoint reuses of the stage that checked the target's feasibility
    (``washout.limiter.SafetyLimiter`` has these)."""

    @property
    def last_rows(self) -> FloatArray | None: ...

    @property
    def last_gate(self) -> tuple[CableGeometry, TensionSolution] | None: ...

    # and, where it has one, ``feasibility_method``: the tension method of its solutions


@dataclass(frozen=True, slots=True)
class CableSetpoint:
    """What the rig is asked to do this tick (DESIGN.md field names).

    Attributes
    ----------
    t : float, s.
    lengths : ndarray (m,), commanded (compensated, unstrained) cable lengths, m.
    velocities : ndarray (m,), cable length rates, m/s.
    tensions : ndarray (m,), feed-forward tensions, N (always within the robot's limits,
        and within the planning bounds ``[tension_min + margin, tension_max - margin]``
        of :class:`cdpr.robot.Robot`).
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
        # the planning bounds: the robot file's margin inside the limits, as the gate's
        self._distributor = TensionDistributor(robot.planning_tension_min,
                                               robot.planning_tension_max, method)
        inv_ea = 1.0 / robot.stiffness if compensate else np.zeros(robot.n_cables)
        kc = length_per_motor_radian(robot.drum_radius, robot.groove_pitch, robot.gear_ratio)
        home = inverse_kinematics_rotation(robot, robot.home_position,
                                           matrix_from_rpy(robot.home_rpy))
        self.home_lengths = home.lengths.copy()
        self._shape = (3, robot.n_cables)
        C = self._constants = np.zeros((6, robot.n_cables))
        C[INV_EA], C[HOME], C[KC] = inv_ea, self.home_lengths, kc
        rows = robot.wrench_rows if robot.dof != 6 else range(6)
        C[ROWS, :len(rows)] = rows
        zero = np.zeros(3)
        sp = self.compute(0.0, robot.home_position, robot.home_rpy, zero, zero, zero, zero)
        # and the read-only result rows of the limiter's gate (compute_rows): numba types
        # them apart, and loading that version from the cache took ~5-9 ms in a first tick
        gate_rows = np.zeros((11, robot.n_cables))
        gate_rows[0], gate_rows[10] = self.home_lengths, sp.tensions
        gate_rows.setflags(write=False)
        setpoint_kernel(gate_rows[1:1 + len(rows)], gate_rows[0], gate_rows[10], zero, zero,
                        0.0, C, np.empty(self._shape))  # A has the robot's wrench rows
        self.reset()  # the warm-up calls compiled the kernels; their tensions are forgotten

    def reset(self) -> None:
        """Forget the previous tensions (the QP continuity term and the stretch rate)."""
        self._distributor.reset()
        self._constants[PREV_TAU:] = 0.0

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
        return self._setpoint(float(t), np.asarray(velocity, dtype=np.float64),
                              np.asarray(angular_velocity, dtype=np.float64), geo, sol)

    def compute_target(self, target: PlatformState,
                       solved: tuple[CableGeometry, TensionSolution] | None = None,
                       ) -> CableSetpoint:
        """:meth:`compute` for a :class:`washout.messages.PlatformTarget` (float64 arrays)."""
        if solved is None:
            return self.compute(target.t, target.position, target.rpy, target.velocity,
                                target.angular_velocity, target.acceleration,
                                target.angular_acceleration)
        geo, sol = solved
        out = np.empty(self._shape)
        t = float(target.t)
        setpoint_kernel(geo.structure_matrix, geo.lengths, sol.tensions, target.velocity,
                        target.angular_velocity, t, self._constants, out)
        return _new_setpoint(t, out[0], out[1], sol.tensions, out[2],
                             bool(sol.feasible), self.method)

    def compute_gated(self, target: PlatformState, gate: SolvedGate) -> CableSetpoint:
        """The setpoint of the target ``gate`` (the safety limiter) emitted last, reusing
        its IK and tensions: :meth:`compute_rows` of its ``last_rows`` (the common path),
        else :meth:`compute_target` of its ``last_gate`` (which may be None: solved here).
        A gate whose tension method is not this generator's (``--method lp``, say) lends
        nothing: its tensions are another problem's, so the target is solved here."""
        if not self.reuses(gate):
            return self.compute_target(target)
        rows = gate.last_rows
        if rows is not None:
            return self.compute_rows(target, rows)
        return self.compute_target(target, gate.last_gate)

    def reuses(self, gate: SolvedGate) -> bool:
        """Whether the gate's tensions are this generator's: the same method."""
        return getattr(gate, "feasibility_method", self.method) == self.method

    def compute_rows(self, target: PlatformState, rows: FloatArray) -> CableSetpoint:
        """:meth:`compute_target` of a target whose IK and tensions are the feasibility
        gate's result rows ``rows`` (11, m): lengths (row 0), A (rows 1-6), tensions
        (row 10), as :meth:`cdpr.gate.Gate.solved` returns them for a feasible state
        (:attr:`washout.limiter.SafetyLimiter.last_rows`): the same setpoint, without
        building the (CableGeometry, TensionSolution) first. ``rows`` must not change
        afterwards (its tensions row is the setpoint's)."""
        out = np.empty(self._shape)
        tensions = rows[10]
        t = float(target.t)
        setpoint_kernel(rows[1:7], rows[0], tensions, target.velocity,
                        target.angular_velocity, t, self._constants, out)
        return _new_setpoint(t, out[0], out[1], tensions, out[2], True, self.method)

    @property
    def constants(self) -> FloatArray:
        """:func:`setpoint_kernel`'s constants and memory (6, m), for a caller's kernel
        (which then updates the memory as every setpoint of this generator does)."""
        return self._constants

    def setpoint_from_rows(self, t: float, rows: FloatArray) -> CableSetpoint:
        """The feasible setpoint at ``t`` (s) whose rows (4, m) are lengths, velocities,
        tensions and motor angles (the rig message's order; views of ``rows``, which must
        not change afterwards)."""
        return _new_setpoint(float(t), rows[0], rows[1], rows[2], rows[3], True,
                             self.method)

    def _setpoint(self, t: float, velocity: FloatArray, angular_velocity: FloatArray,
                  geo: CableGeometry, sol: TensionSolution) -> CableSetpoint:
        """One :func:`setpoint_kernel` call and the :class:`CableSetpoint` of its rows
        (:meth:`compute_target` writes the same three statements out: one Python call
        less per tick)."""
        out = np.empty(self._shape)
        setpoint_kernel(geo.structure_matrix, geo.lengths, sol.tensions, velocity,
                        angular_velocity, t, self._constants, out)
        return _new_setpoint(t, out[0], out[1], sol.tensions, out[2],
                             bool(sol.feasible), self.method)


_new_setpoint = slot_filler(CableSetpoint)
"""CableSetpoint(...) without the frozen ``__init__`` (:mod:`cdpr.fastinit`)."""
