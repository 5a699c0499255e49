"""Model-predictive motion cueing: the platform motion that makes the player *perceive* what
the vehicle does, planned over a horizon within the robot's limits.

Per MPC period T (profile ``mpc.rate_hz``) one condensed QP per channel (x-pitch, y-roll,
z, yaw; :mod:`washout.mpc_model`) minimises the perceived specific-force and
angular-velocity error (otolith and canal models of Telban & Cardullo 2005,
:mod:`washout.vestibular`) plus excursion, rate, acceleration and jerk weights, subject to
the box, velocity, acceleration and jerk bounds, the tilt-rate threshold (soft, Groen &
Bles 2004) and a terminal rest condition (the classical MPC cueing structure of Dagdelen
et al. 2009, "Model-based predictive motion cueing strategy for vehicle driving
simulators", Control Eng. Practice 17; here with a jerk input and the vestibular models
on the error). Solver: daqp through qpsolvers (dense dual active set; measured fastest of
daqp, quadprog, proxqp, piqp, osqp on these 30-70 variable problems).

Timing (the one thing to know before changing it): the plan for ``[t_{k+1}, ...)`` is
solved during ``[t_k, t_{k+1})`` from the state the active plan reaches at t_{k+1} and
the vehicle signal at t_k, so the tick never waits: at t_{k+1} it takes the new plan if
the solve is done, else it goes on along the previous plan (which runs to rest inside the
box) and reports ``mpc-fallback`` until a plan is taken again. ``asynchronous=True``
(live) solves on a worker thread; otherwise (replay, tests, offline evaluation) the solve
runs inline at t_k, with the same result when the worker is on time. Every tick samples
the active plan exactly (piecewise-constant jerk: cubic position), so position, velocity
and acceleration are consistent at any loop rate.

Vehicle prediction over the horizon (``mpc.prediction``): ``hold`` (the last value),
``decay`` (exponential return to rest with ``mpc.decay_time_constant``) or, in replay
only, a preview of the recorded future (:meth:`MpcCueing.set_preview`). The reference is
``r_f = L tanh(k (f - (0, 0, g)) / L)`` per axis, ``r_w = L_w tanh(k_w w / L_w)``.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr.jit import kernel
from cdpr.robot import Robot
from washout.cueing import (
    ACCELERATION,
    MIN_DT,
    POSITION,
    RPY,
    RPY_ACCELERATION,
    RPY_RATE,
    SCALE_LIMIT,
    SOFT_LIMIT_KNEE,
    TARGET_SIZE,
    VELOCITY,
    TargetBuilder,
    compose_level,
    new_target,
)
from washout.messages import GRAVITY, PlatformTarget, VehicleState
from washout.mpc_model import CondensedQP, FloatArray, heave_spec, pair_spec, yaw_spec
from washout.profile import MpcParams, Profile, ProfileError, load_profile, shipped_profiles

MPC_FALLBACK = "mpc-fallback"
"""The tick runs on the previous plan: the solve for it failed or was late."""
MPC_CLIP = "mpc-clip"
"""The sampled plan was clipped to the robot's box (a guard: the QP keeps its knots inside
the margin box, ``mpc.margin`` of it)."""

SOLVER = "daqp"
REFERENCE_SOLVER = "quadprog"
PREDICTIONS = ("hold", "decay", "preview")
FEASIBILITY_TOL = 1e-6
"""Constraint violation (m, rad, ...) above which a solution is refused (a fallback)."""

SWITCH_INTERVAL = 1e-4
"""The interpreter's thread switch interval (s) while the worker thread solves."""

_P = slice(POSITION, POSITION + 3)
_RPY = slice(RPY, RPY + 3)


@kernel
def sample_plan(knots: FloatArray, kin: FloatArray, jerk: FloatArray, tau: float,
                lower: FloatArray, upper: FloatArray, home: FloatArray,
                out: FloatArray) -> int:
    """The plan at time ``tau`` (s since its start) into the target block ``out``.

    Parameters
    ----------
    knots : (N + 1,) s; kin : (N + 1, 6, 3) value, rate, acceleration of x, y, z (m),
        roll, pitch, yaw (rad) at the knots; jerk : (N, 6) per segment (m/s^3, rad/s^3).
    lower, upper : (6,) the box relative to home (a guard: values are clipped to it).
    home : (3,) home position (level home), m.

    Returns 1 when the guard clipped. Within segment i (``s = tau - knots[i]``)::

        p = p_i + v_i s + a_i s^2 / 2 + j_i s^3 / 6,  v = v_i + a_i s + j_i s^2 / 2,
        a = a_i + j_i s

    before the first knot the first knot is held, after the last the last (at rest).
    """
    n = knots.shape[0] - 1
    i = 0
    s = 0.0
    if tau >= knots[n]:
        i, s = n, 0.0
    elif tau > knots[0]:
        lo, hi = 0, n
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if knots[mid] <= tau:
                lo = mid
            else:
                hi = mid
        i, s = lo, tau - knots[lo]
    clipped = 0
    for d in range(6):
        p, v, a = kin[i, d, 0], kin[i, d, 1], kin[i, d, 2]
        j = jerk[i, d] if i < n else 0.0
        if i == n:
            v, a = 0.0, 0.0
        pos = p + s * (v + s * (0.5 * a + s * j / 6.0))
        vel = v + s * (a + 0.5 * s * j)
        acc = a + s * j
        if pos > upper[d]:
            pos, vel, acc, clipped = upper[d], 0.0, 0.0, 1
        elif pos < lower[d]:
            pos, vel, acc, clipped = lower[d], 0.0, 0.0, 1
        if d < 3:
            out[POSITION + d], out[VELOCITY + d], out[ACCELERATION + d] = pos, vel, acc
        else:
            k = d - 3
            out[RPY + k], out[RPY_RATE + k], out[RPY_ACCELERATION + k] = pos, vel, acc
    compose_level(home, out)
    return clipped


@dataclass
class Plan:
    """A solved (or rest) plan: absolute start time, knots, kinematic states, jerks, and
    the channels' full states at the knots (for the next solve's initial state)."""

    t_start: float
    knots: FloatArray
    kin: FloatArray
    jerk: FloatArray
    inputs: list[FloatArray]


class Preview:
    """The recorded future of a replay: vehicle specific force and angular velocity held
    (zero-order) on their receive times, for :meth:`MpcCueing.set_preview`."""

    def __init__(self, t: FloatArray, specific_force: FloatArray,
                 angular_velocity: FloatArray) -> None:
        self.t = np.asarray(t, dtype=float)
        self.f = np.asarray(specific_force, dtype=float).reshape(-1, 3)
        self.w = np.asarray(angular_velocity, dtype=float).reshape(-1, 3)

    @classmethod
    def of_states(cls, states: list[VehicleState]) -> Preview:
        return cls(np.array([s.t_recv for s in states]),
                   np.array([s.specific_force for s in states]),
                   np.array([s.angular_velocity for s in states]))

    def at(self, times: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(f, w) at ``times`` (M, 3 each)."""
        idx = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.t) - 1)
        return self.f[idx], self.w[idx]


def mpc_profile(profile: Profile | str | Path) -> Profile:
    """The profile the mpc cueing runs with: ``profile`` itself when it has an [mpc]
    table; a shipped name without one (``default``) means its ``mpc-`` twin; else
    :class:`ProfileError` saying what to use."""
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    if prof.mpc is not None:
        return prof
    text = str(profile) if not isinstance(profile, Profile) else prof.name
    twin = f"mpc-{text}"
    if twin in shipped_profiles():
        return load_profile(twin)
    names = ", ".join(p for p in shipped_profiles() if p.startswith("mpc"))
    raise ProfileError(prof.source, "[mpc]",
                       f"missing table: the mpc cueing needs one (shipped: {names})")


def grid_steps(params: MpcParams) -> FloatArray:
    """The prediction grid: ``n_fine`` steps of T, then ``n_coarse`` of ``coarse_factor T``."""
    T = 1.0 / params.rate_hz
    return np.array([T] * params.fine_steps + [params.coarse_factor * T] * params.coarse_steps)


def build_qps(robot: Robot, profile: Profile) -> tuple[list[CondensedQP], FloatArray]:
    """The four channels' QPs (x, y, z, yaw) for this robot and profile, and the box
    relative to home (lower, upper) the MPC uses (the robot's box times ``margin``)."""
    mp = profile.mpc
    if mp is None:
        raise ProfileError(profile.source, "mpc", "missing: the mpc cueing needs an [mpc] "
                           "table (use --profile mpc-default)")
    box = robot.workspace
    home = np.concatenate([robot.home_position, robot.home_rpy])
    lo = (np.asarray(box.lower, float) - home) * mp.margin
    hi = (np.asarray(box.upper, float) - home) * mp.margin
    lo[3:5] = np.maximum(lo[3:5], -mp.max_tilt)
    hi[3:5] = np.minimum(hi[3:5], mp.max_tilt)
    ang_acc = min(box.max_angular_acceleration, mp.max_angular_acceleration)
    limits = {"velocity": mp.margin * box.max_velocity,
              "acceleration": mp.margin * box.max_acceleration,
              "jerk": min(box.max_jerk, mp.max_jerk),
              "angular_velocity": mp.margin * box.max_velocity,
              "angular_acceleration": mp.margin * ang_acc,
              "angular_jerk": mp.max_angular_jerk,
              "tilt_rate_threshold": mp.tilt_rate_threshold}

    def weights(i: int, j: int) -> dict[str, float]:
        return {"force": mp.weight_force[i], "rotation": mp.weight_rotation[j],
                "position": mp.weight_position[i], "velocity": mp.weight_velocity[i],
                "acceleration": mp.weight_acceleration[i], "jerk": mp.weight_jerk[i],
                "tilt": mp.weight_angle[j], "tilt_rate": mp.weight_angular_velocity[j],
                "tilt_acceleration": mp.weight_angular_acceleration[j],
                "angular_jerk": mp.weight_angular_jerk[j],
                "tilt_rate_excess": mp.weight_tilt_rate_excess}

    h = float(profile.head.offset[2])
    steps = grid_steps(mp)
    specs = [pair_spec("x", -1.0, h, weights(0, 1), (lo[0], hi[0], lo[4], hi[4]), limits,
                       (0, 4)),
             pair_spec("y", 1.0, h, weights(1, 0), (lo[1], hi[1], lo[3], hi[3]), limits,
                       (1, 3)),
             heave_spec(weights(2, 2), (lo[2], hi[2]), limits),
             yaw_spec(weights(2, 2), (lo[5], hi[5]), limits)]
    return [CondensedQP(s, steps) for s in specs], np.vstack([lo, hi])


SolveFn = Callable[[int, CondensedQP, FloatArray, FloatArray, FloatArray],
                   FloatArray | None]
"""``solve(channel, qp, q, h, b)``: the QP's minimiser z, or None for a failed solve."""

_BIG = 1e30  # daqp's infinity


class DaqpSolver:
    """daqp workspaces (``daqp.Model``), one per channel: the factorisation of H and of
    the constraints' LDP form is done once (``setup``); a solve updates q and the bounds
    and starts from the previous solve's active set (``warm``), or from none (cold).

    Measured on the x-pitch QP (66 variables, 308 + 4 rows), one core: ``daqp.solve``
    0.9-1.0 ms (0.65 of it setup), through ``qpsolvers.solve_qp`` 6-7 ms; the reused
    workspace with a warm start ~0.05 ms.
    """

    def __init__(self, qps: list[CondensedQP], warm: bool = True) -> None:
        import daqp

        self.warm = warm
        self._models: list[Any] = []
        self._sense: list[NDArray[np.int32]] = []
        self._lb: list[FloatArray] = []
        self._ub: list[FloatArray] = []
        for qp in qps:
            A = np.ascontiguousarray(np.vstack([qp.G, qp.A_eq]))
            n_in, n_eq = qp.G.shape[0], qp.A_eq.shape[0]
            sense = np.concatenate([np.zeros(len(qp.lb) + n_in), np.full(n_eq, 5)]
                                   ).astype(np.int32)
            lb = np.where(np.isfinite(qp.lb), qp.lb, -_BIG)
            ub = np.where(np.isfinite(qp.ub), qp.ub, _BIG)
            q0, h0, b0 = qp.vectors(np.zeros(qp.n), np.zeros((qp.N, qp.q)))
            model = daqp.Model()
            flag, _ = model.setup(qp.H, q0, A, *self._bounds(lb, ub, h0, b0), sense.copy())
            if flag < 0:
                raise ValueError(f"daqp setup failed for channel {qp.spec.name} ({flag})")
            self._models.append(model)
            self._sense.append(sense)
            self._lb.append(lb)
            self._ub.append(ub)

    @staticmethod
    def _bounds(lb: FloatArray, ub: FloatArray, h: FloatArray, b: FloatArray
                ) -> tuple[FloatArray, FloatArray]:
        upper = np.concatenate([ub, h, b])
        lower = np.concatenate([lb, np.full(len(h), -_BIG), b])
        return upper, lower

    def __call__(self, c: int, qp: CondensedQP, q: FloatArray, h: FloatArray,
                 b: FloatArray) -> FloatArray | None:
        upper, lower = self._bounds(self._lb[c], self._ub[c], h, b)
        model = self._models[c]
        if self.warm:
            model.update(f=q, bupper=upper, blower=lower)
        else:
            model.update(f=q, bupper=upper, blower=lower, sense=self._sense[c].copy())
        x, _, flag, _ = model.solve()
        if flag < 1:
            model.update(sense=self._sense[c].copy())  # forget a broken active set
            return None
        return np.asarray(x, dtype=float)


def qpsolvers_solver(name: str) -> SolveFn:
    """A solve through ``qpsolvers.solve_qp`` with backend ``name`` (the reference)."""
    import qpsolvers

    def solve(c: int, qp: CondensedQP, q: FloatArray, h: FloatArray, b: FloatArray
              ) -> FloatArray | None:
        try:
            return qpsolvers.solve_qp(qp.H, q, qp.G, h, qp.A_eq, b, qp.lb, qp.ub,
                                      solver=name)
        except Exception:  # a backend's own error is a failed solve
            return None

    return solve


class MpcCueing:
    """Model-predictive cueing (module notes) behind the cueing interface.

    Parameters
    ----------
    robot : Robot
    profile : Profile
        ``head`` and ``mpc`` tables are used.
    asynchronous : bool
        Solve on a worker thread (live); else inline (deterministic).
    solver : str
        ``"daqp"`` (default: :class:`DaqpSolver`, warm-started workspaces) or a
        qpsolvers backend name (``"quadprog"``, ...).

    Attributes
    ----------
    solve_times, solve_cpu_times : deque of float
        Wall and thread-CPU seconds of the last solves (all four channels), for the
        benchmark (on a loaded machine the wall time includes preemption).
    fallbacks, solves : int
        Boundaries that fell back; solves started.
    """

    name = "mpc"

    def __init__(self, robot: Robot, profile: Profile, asynchronous: bool = False,
                 solver: str = SOLVER) -> None:
        self.robot = robot
        self.profile = profile
        self.params: MpcParams = profile.mpc  # type: ignore[assignment]
        self.qps, _ = build_qps(robot, profile)
        self.period = 1.0 / self.params.rate_hz
        self._steps = grid_steps(self.params)
        self._knots = np.concatenate([[0.0], np.cumsum(self._steps)])
        home = np.concatenate([robot.home_position, robot.home_rpy])
        # the guard clips at the robot's own box (the QP keeps the knots in the margin box)
        self._lower = np.asarray(robot.workspace.lower, float) - home
        self._upper = np.asarray(robot.workspace.upper, float) - home
        self._builder = TargetBuilder(robot)
        self._level = self._builder.level
        self._home = (np.array(robot.home_position, dtype=float) if self._level
                      else np.zeros(3))
        mp = self.params
        self._kf = np.array(mp.force_scale)
        self._lf = np.array(mp.force_limit)
        self._kw = np.array(mp.rotation_scale)
        self._lw = np.array(mp.rotation_limit)
        self.solver = solver
        self.solve_fn: SolveFn = (DaqpSolver(self.qps) if solver == SOLVER
                                  else qpsolvers_solver(solver))
        self.asynchronous = asynchronous
        self.preview: Preview | None = None
        self.solve_times: deque[float] = deque(maxlen=200_000)
        self.solve_cpu_times: deque[float] = deque(maxlen=200_000)
        self._executor: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        # one-period ZOH step of each channel (for the boundary state update)
        from washout.mpc_model import discretize

        self._step1 = [discretize(qp.spec.A, qp.spec.B, qp.spec.E, self.period)
                       for qp in self.qps]
        # the vestibular error states carried from one plan to the next fade with
        # mpc.vestibular_memory: the canal's 80 s adaptation (and the otolith's 5 s) would
        # otherwise keep the cabin off home long after the vehicle stopped
        self._forget = math.exp(-self.period / self.params.vestibular_memory)
        self._vestibular = [np.arange(qp.n) >= qp.n_kinematic for qp in self.qps]
        self._warm_up()
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _warm_up(self) -> None:
        """Compile (or load) the sampling kernel and run one solve now: no tick pays."""
        plan = self._rest_plan(0.0)
        sample_plan(plan.knots, plan.kin, plan.jerk, 0.0, self._lower, self._upper,
                    self._home, np.empty(TARGET_SIZE))
        zeros = [np.zeros(qp.n) for qp in self.qps]
        refs = [np.zeros((qp.N, qp.q)) for qp in self.qps]
        self._solve(0.0, zeros, refs, record=False)

    def set_preview(self, preview: Preview | None) -> None:
        """Let the MPC see the recorded future (replay only: an upper bound, never live)."""
        self.preview = preview

    def close(self) -> None:
        """Stop the worker thread (if any)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def reset(self) -> None:
        """Forget all history: the next step starts at home, at rest."""
        with self._lock:
            self._generation = getattr(self, "_generation", 0) + 1
        self._started = False
        self._t = 0.0
        self._t0 = 0.0
        self._k = 0
        self._last: PlatformTarget | None = None
        self._plan = self._rest_plan(0.0)
        self._x = [np.zeros(qp.n) for qp in self.qps]
        self._pending: Future[Plan | None] | None = None
        self._pending_plan: Plan | None = None
        self._pending_done = False
        self._fallback = False
        self._scaled = False
        self.fallbacks = 0
        self.solves = 0

    def _rest_plan(self, t_start: float) -> Plan:
        N = len(self._steps)
        return Plan(t_start, self._knots, np.zeros((N + 1, 6, 3)), np.zeros((N, 6)),
                    [np.zeros((N, qp.m)) for qp in self.qps])

    # ------------------------------------------------------------------ reference
    def reference(self, f: Any, w: Any) -> tuple[FloatArray, FloatArray, bool]:
        """Scaled, soft-limited perceived-cue references (r_f (3), m/s^2 relative to 1 g;
        r_w (3), rad/s); non-finite components count as rest. Also whether a soft limit
        took more than 5 %."""
        fa = np.asarray(f, dtype=float).reshape(3) - np.array([0.0, 0.0, GRAVITY])
        wa = np.asarray(w, dtype=float).reshape(3)
        fa = np.where(np.isfinite(fa), fa, 0.0)
        wa = np.where(np.isfinite(wa), wa, 0.0)
        sf, sw = self._kf * fa, self._kw * wa
        rf = self._lf * np.tanh(sf / self._lf)
        rw = self._lw * np.tanh(sw / self._lw)
        acted = bool(np.any(np.abs(sf) > SOFT_LIMIT_KNEE * self._lf)
                     or np.any(np.abs(sw) > SOFT_LIMIT_KNEE * self._lw))
        return rf, rw, acted

    def _predicted(self, t_start: float, rf: FloatArray, rw: FloatArray
                   ) -> list[FloatArray]:
        """Per channel the reference sequence (N, q) over the grid from t_start."""
        N = len(self._steps)
        mp = self.params
        if self.preview is not None:
            mids = t_start + self._knots[:-1] + 0.5 * self._steps
            F, W = self.preview.at(mids)
            RF = np.empty((N, 3))
            RW = np.empty((N, 3))
            for i in range(N):
                RF[i], RW[i], _ = self.reference(F[i], W[i])
        else:
            if mp.prediction == "decay":
                lead = self._knots[:-1] + self.period + 0.5 * self._steps
                fade = np.exp(-lead / mp.decay_time_constant)[:, None]
            else:
                fade = np.ones((N, 1))
            RF, RW = fade * rf[None, :], fade * rw[None, :]
        # channel x: (f_x, w_pitch), y: (f_y, w_roll), z: (f_z,), yaw: (w_yaw,)
        return [np.column_stack([RF[:, 0], RW[:, 1]]), np.column_stack([RF[:, 1], RW[:, 0]]),
                RF[:, 2:3], RW[:, 2:3]]

    # ------------------------------------------------------------------ solving
    def _solve(self, t_start: float, x0: list[FloatArray], refs: list[FloatArray],
               record: bool = True) -> Plan | None:
        """The plan from t_start: all four QPs, checked; None when one fails."""
        c0, p0 = time.perf_counter(), time.thread_time()
        N = len(self._steps)
        kin = np.zeros((N + 1, 6, 3))
        jerk = np.zeros((N, 6))
        inputs = []
        for c, qp in enumerate(self.qps):
            q, h, b = qp.vectors(x0[c], refs[c])
            z = self.solve_fn(c, qp, q, h, b)
            if z is None or z.shape != (qp.H.shape[0],) or not np.all(np.isfinite(z)):
                return None
            if (np.max(qp.G @ z - h, initial=0.0) > FEASIBILITY_TOL
                    or np.max(qp.lb - z, initial=0.0) > FEASIBILITY_TOL
                    or np.max(z - qp.ub, initial=0.0) > FEASIBILITY_TOL
                    or np.max(np.abs(qp.A_eq @ z - b), initial=0.0) > FEASIBILITY_TOL):
                return None
            U = z[:N * qp.m].reshape(N, qp.m)
            X = qp.trajectory(x0[c], refs[c], U)
            for j, (dof, idx) in enumerate(zip(qp.spec.dof, qp.spec.kin, strict=True)):
                kin[:, dof, :] = X[:, list(idx)]
                jerk[:, dof] = U[:, j]
            inputs.append(U)
        if record:
            self.solve_times.append(time.perf_counter() - c0)
            self.solve_cpu_times.append(time.thread_time() - p0)
        return Plan(t_start, self._knots, kin, jerk, inputs)

    def _job(self, generation: int, t_start: float, x0: list[FloatArray],
             refs: list[FloatArray]) -> Plan | None:
        plan = self._solve(t_start, x0, refs)
        with self._lock:
            if generation != self._generation:
                return None
        return plan

    def _input_at(self, t: float) -> list[FloatArray]:
        """Each channel's input of the active plan on ``[t, t + T)``."""
        plan = self._plan
        tau = t - plan.t_start
        i = int(np.searchsorted(plan.knots, tau + 1e-9, side="right")) - 1
        if i < 0 or i >= len(self._steps):
            return [np.zeros(qp.m) for qp in self.qps]
        return [u[i] for u in plan.inputs]

    def _boundary(self, state: VehicleState) -> None:
        """Period boundary k at t_k = t0 + k T: take the solved plan (or fall back), move
        the channels' states to t_{k+1}, start the solve for the plan from t_{k+1}."""
        t_k = self._t0 + self._k * self.period
        if self._k > 0:
            plan, ready = None, False
            if self._pending is not None:
                if self._pending.done():
                    plan, ready = self._pending.result(), True
                    self._pending = None
            elif self._pending_done:
                plan, ready = self._pending_plan, True
            self._pending_plan, self._pending_done = None, False
            if ready and plan is not None:
                self._plan = plan
                self._fallback = False
            else:
                self._fallback = True
                self.fallbacks += 1
        rf, rw, self._scaled = self.reference(state.specific_force, state.angular_velocity)
        u = self._input_at(t_k)
        r_now = [np.array([rf[0], rw[1]]), np.array([rf[1], rw[0]]), rf[2:3], rw[2:3]]
        x_next = []
        for c, (Ad, Bd, Ed) in enumerate(self._step1):
            x = Ad @ self._x[c] + Bd @ u[c] + Ed @ r_now[c]
            x[self._vestibular[c]] *= self._forget
            x_next.append(x)
        self._x = x_next
        t_next = t_k + self.period
        if self._pending is None:  # a late solve still running: no second one
            refs = self._predicted(t_next, rf, rw)
            x0 = [x.copy() for x in x_next]
            self.solves += 1
            if self.asynchronous:
                if self._executor is None:
                    # the solve holds the GIL in its numpy and daqp calls (~0.05-0.3 ms
                    # each): a tick that wakes meanwhile gets it after the switch
                    # interval, 5 ms by default, 0.1 ms from here on
                    sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
                    self._executor = ThreadPoolExecutor(1, thread_name_prefix="mpc")
                self._pending = self._executor.submit(self._job, self._generation, t_next,
                                                      x0, refs)
            else:
                self._pending_plan = self._solve(t_next, x0, refs)
                self._pending_done = True
        self._k += 1

    # ------------------------------------------------------------------ the tick
    def step(self, state: VehicleState, dt: float) -> PlatformTarget:
        """Advance by dt (s) to ``state``; the unlimited platform target.

        Parameters
        ----------
        state : VehicleState
            Specific force and angular velocity are used (body frame, SI).
        dt : float
            Time since the previous step, s. Below 1 us (or NaN) the last target is held.
        """
        if not dt >= MIN_DT:
            return self._builder.hold(self._last, self._t)
        if not self._started:
            self._t = self._t0 = float(state.t_recv) - dt
            if not math.isfinite(self._t):
                self._t = self._t0 = 0.0
            self._plan = self._rest_plan(self._t0)
            self._started = True
        self._t += dt
        eps = 1e-9 * self.period
        while self._t0 + self._k * self.period <= self._t + eps:
            self._boundary(state)
        plan = self._plan
        out = np.empty(TARGET_SIZE)
        clipped = sample_plan(plan.knots, plan.kin, plan.jerk, self._t - plan.t_start,
                              self._lower, self._upper, self._home, out)
        limited: tuple[str, ...] = ()
        if self._fallback:
            limited += (MPC_FALLBACK,)
        if clipped:
            limited += (MPC_CLIP,)
        if self._scaled:
            limited += (SCALE_LIMIT,)
        t = self._t
        if self._level:
            target = new_target(t, out[_P], out[_RPY], out[6:10], out[10:13], out[13:16],
                                out[16:19], out[19:22], limited)
        else:
            target = self._builder.build(t, out[_P], out[10:13], out[16:19],
                                         tuple(out[_RPY].tolist()),
                                         tuple(out[22:25].tolist()),
                                         tuple(out[25:28].tolist()), limited)
        self._last = target
        return target

    def solve_stats(self) -> dict[str, float]:
        """Solve time statistics (s): count, wall p50 / p99 / max, thread-CPU p50 / p99,
        the period and the fallbacks."""
        ts = np.array(self.solve_times, dtype=float)
        cpu = np.array(self.solve_cpu_times, dtype=float)
        nan = math.nan
        if ts.size == 0:
            return {"count": 0, "p50_s": nan, "p99_s": nan, "max_s": nan, "cpu_p50_s": nan,
                    "cpu_p99_s": nan, "period_s": self.period, "fallbacks": self.fallbacks}
        return {"count": int(ts.size), "p50_s": float(np.percentile(ts, 50)),
                "p99_s": float(np.percentile(ts, 99)), "max_s": float(ts.max()),
                "cpu_p50_s": float(np.percentile(cpu, 50)),
                "cpu_p99_s": float(np.percentile(cpu, 99)),
                "period_s": self.period, "fallbacks": self.fallbacks}
