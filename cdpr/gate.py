"""The feasibility gate of one platform state as one compiled kernel: IK, wrench, tensions.

A state of the safety limiter's tracker is ``X = [x (6), r (6), r_dot (6)]``: the pose
(x, y, z in m; roll, pitch, yaw in rad), its rates (m/s; roll/pitch/yaw rates, rad/s) and
their derivatives (m/s^2, rad/s^2). The gate (DESIGN.md "The robot model") answers: does
this state have an admissible cable-tension distribution? :func:`gate` computes, with no
Python in between,

1. ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (seed 001 paper 3 Eq. (4)) and the base-frame
   ``omega = E r``, ``alpha = E r_dot + E_dot r`` (seed 001 paper 3 Eqs. (6)-(7); the maths
   of :func:`cdpr.rotation.matrix_from_rpy` and :func:`cdpr.rotation.angular_rates_from_rpy_rates`,
   written inline);
2. the cable lengths, unit vectors and structure matrix A (6, m) (seed 000 Eqs. (2)-(3),
   (8); :func:`cdpr.kinematics.straight_ik`);
3. the required wrench ``w`` (seed 001 paper 3 Eq. (19); :func:`cdpr.dynamics.wrench_kernel`);
4. the interference check of the pose (:func:`cdpr.interference.interference_kernel`:
   cable-cabin and cable-cable clearances of the robot file's ``[interference]``); an
   interfering state is not admissible (status 0, :attr:`Gate.interfering`), without a
   tension solve;
5. the tensions ``argmin ||tau - t*||^2`` s.t. ``A tau = w``, ``lo <= tau <= hi``, with the
   continuity target ``t* = (tau_mid + c tau_prev) / (1 + c)`` towards the previous
   feasible tensions (the problem of :mod:`cdpr.tension.qp`, solved exactly by
   :func:`cdpr.tension.polygon.project_tensions` for m = n + 2 cables).

Everything lives in two float64 vectors: the constants ``G`` (built once per robot by
:class:`Gate`) and the work vector ``W`` (inputs, outputs and the previous tensions), at
the offsets of :func:`work_layout`. The fast kernel is for 6-DOF robots without pulleys
(``PoseKinematics._fast``) and the QP method; :class:`Gate` runs the same steps through
:class:`cdpr.kinematics.PoseKinematics`, :class:`cdpr.dynamics.WrenchModel` and
:class:`cdpr.tension.TensionDistributor` for every other robot or method.

Status codes of :func:`gate`: 1 feasible (W holds the tensions and their residual); 0 no
admissible tensions were found, or the pose interferes (W's interference flag, see
:func:`interference_offsets`, is then 1); -1 the tension step refused the problem (A rank
deficient); -2 non-finite A or w (no tension solve). For 0 and -1 :class:`Gate` asks the
slow path (:func:`cdpr.tension.solution.finish`: the nearest admissible tensions, feasible
when their residual is within tolerance), exactly as the QP path did.
"""

from __future__ import annotations

import math
from time import perf_counter

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr.dynamics import WRENCH_CONSTANTS, WrenchModel, wrench_kernel
from cdpr.fastinit import slot_filler
from cdpr.interference import (
    INTERFERENCE_CONSTANTS,
    interference_constants,
    interference_kernel,
)
from cdpr.jit import kernel
from cdpr.kinematics import CableGeometry, PoseKinematics, geometry_from, straight_ik
from cdpr.robot import Robot
from cdpr.tension import TensionDistributor, TensionSolution
from cdpr.tension.polygon import project_tensions
from cdpr.tension.qp import DEFAULT_CONTINUITY
from cdpr.tension.solution import FEASIBLE, Box, finish, make_box

FloatArray = NDArray[np.float64]

STATE = 0
"""Offset of the checked state X (18) in W."""
ROT = 18
"""Offset of R (9, row-major), then omega (3) at 27 and alpha (3) at 30, in W."""
OMEGA = 27
ALPHA = 30
WRENCH = 33
"""Offset of w (6) in W."""
LENGTHS = 39
"""Offset of the result block in W, an (11, m) row-major array: lengths (row 0), A (rows
1-6), arms R b_i (rows 7-9; :func:`cdpr.kinematics.geometry_from`), tensions (row 10);
then the residual, the previous tensions (m), the has-previous flag and the continuity
target (m)."""

# G: wrench constants, continuity c, m, anchor/attachment points (6 m), lo, hi, mid (m each),
# then the interference constants (INTERFERENCE_CONSTANTS + m^2)
_G_C = WRENCH_CONSTANTS
_G_M = WRENCH_CONSTANTS + 1
_G_POINTS = WRENCH_CONSTANTS + 2


def work_layout(m: int) -> tuple[int, int, int, int, int, int]:
    """Offsets in W for m cables: (tensions, residual, previous tensions, has-previous
    flag, continuity target, total length)."""
    tau = LENGTHS + 10 * m
    return tau, tau + m, tau + m + 1, tau + 2 * m + 1, tau + 2 * m + 2, tau + 3 * m + 2


def interference_offsets(m: int) -> tuple[int, int, int]:
    """Offsets in W after :func:`work_layout`'s total for m cables: (clearances (2: the
    smallest cable-cabin and cable-cable distance, m), interfering flag (1), scratch
    (9 (m + 1))); the total length is the scratch's end."""
    total = work_layout(m)[5]
    return total, total + 2, total + 3


def rate_offsets(m: int) -> tuple[int, int, int]:
    """Offsets in W after the interference scratch for m cables: the tick's bounds
    (:func:`open_tick`): lower (m), upper (m), then the end of W."""
    lo = interference_offsets(m)[2] + 9 * (m + 1)
    return lo, lo + m, lo + 2 * m


@kernel
def open_tick(G: FloatArray, W: FloatArray, dt: float, band: float) -> None:
    """The tension bounds of the checks of one limiter tick of ``dt`` s into W
    (:func:`rate_offsets`): the gate's box ``[lo + band, hi - band]`` (N) intersected
    with ``tau_prev +- rho dt``, ``tau_prev`` the last feasible tensions (the previous
    tick's) and ``rho`` the tension rate bound (N/s, G's last entry; inf: the box alone,
    and so with no previous tensions). The limiter checks its candidate with the brake
    band of the robot file (:attr:`Gate.brake_band`) and brakes inside the band, so that
    it slows down while the feasible tension polygon is still thick: where it is thin
    the distribution's minimiser jumps across it (a 264 N step in 1 ms on vrms8 at
    150 kg). A cable whose interval is empty (its previous tension more than ``rho dt``
    outside) is pinned to the nearer bound."""
    m = int(G[_G_M])
    lo = G[_G_POINTS + 6 * m:_G_POINTS + 7 * m]
    hi = G[_G_POINTS + 7 * m:_G_POINTS + 8 * m]
    lo_o = LENGTHS + 13 * m + 2 + 3 + 9 * (m + 1)  # rate_offsets(m)[0]
    prev_o = LENGTHS + 11 * m + 1
    step = G[G.shape[0] - 1] * dt
    bounded = W[prev_o + m] > 0.0 and step < math.inf
    for i in range(m):
        a, b = lo[i] + band, hi[i] - band
        if a > b:
            a = b = 0.5 * (lo[i] + hi[i])
        if bounded:
            p = W[prev_o + i]
            if p - step > a:
                a = p - step
            if p + step < b:
                b = p + step
            if a > b:
                a = b = lo[i] + band if p < lo[i] + band else hi[i] - band
        W[lo_o + i] = a
        W[lo_o + m + i] = b


@kernel
def clear(G: FloatArray, X: FloatArray, W: FloatArray) -> bool:
    """Step 4 of the module docstring on W's IK block (after :func:`problem`): the
    clearances into W, the flag set when the pose interferes; True when it does not."""
    m = int(G[_G_M])
    c = _G_POINTS + 9 * m
    total = LENGTHS + 13 * m + 2  # work_layout(m)[5]
    ok = interference_kernel(G[c:c + INTERFERENCE_CONSTANTS + m * m], G[_G_POINTS:_G_POINTS
                             + 3 * m], X, W[ROT:ROT + 9], W[LENGTHS + 7 * m:LENGTHS + 10 * m],
                             W[total + 3:total + 12 + 9 * m].reshape((m + 1, 9)),
                             W[total:total + 2])
    W[total + 2] = 0.0 if ok else 1.0
    return ok


@kernel
def motion(X: FloatArray, W: FloatArray) -> None:
    """R, omega, alpha of the state X (18) into W[ROT:ALPHA + 3].

    ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:func:`cdpr.rotation.matrix_from_rpy`, seed 001
    paper 3 Eq. (4)); ``omega = E r`` and ``alpha = E r_dot + E_dot r`` with
    ``E = [[c_y c_p, -s_y, 0], [s_y c_p, c_y, 0], [-s_p, 0, 1]]``
    (:func:`cdpr.rotation.angular_rates_from_rpy_rates`, Eqs. (6)-(7)).
    """
    ca, cb, cg = math.cos(X[3]), math.cos(X[4]), math.cos(X[5])
    sa, sb, sg = math.sin(X[3]), math.sin(X[4]), math.sin(X[5])
    W[ROT] = cb * cg
    W[ROT + 1] = sa * sb * cg - ca * sg
    W[ROT + 2] = ca * sb * cg + sa * sg
    W[ROT + 3] = cb * sg
    W[ROT + 4] = sa * sb * sg + ca * cg
    W[ROT + 5] = ca * sb * sg - sa * cg
    W[ROT + 6] = -sb
    W[ROT + 7] = sa * cb
    W[ROT + 8] = ca * cb
    ra, rb, rg = X[9], X[10], X[11]
    qa, qb, qg = X[15], X[16], X[17]
    W[OMEGA] = cg * cb * ra - sg * rb
    W[OMEGA + 1] = sg * cb * ra + cg * rb
    W[OMEGA + 2] = -sb * ra + rg
    W[ALPHA] = cg * cb * qa - sg * qb + (-cg * sb * rb - sg * cb * rg) * ra - cg * rg * rb
    W[ALPHA + 1] = sg * cb * qa + cg * qb + (-sg * sb * rb + cg * cb * rg) * ra - sg * rg * rb
    W[ALPHA + 2] = -sb * qa + qg - cb * rb * ra


@kernel
def problem(G: FloatArray, X: FloatArray, W: FloatArray) -> int:
    """Steps 1-3 of the module docstring for the state X: W gets X, R, omega, alpha, w and
    the IK block. Returns 1, or -2 when A or w is not finite."""
    m = int(G[_G_M])
    for k in range(18):
        W[STATE + k] = X[k]
    motion(X, W)
    lengths = W[LENGTHS:LENGTHS + m]
    A = W[LENGTHS + m:LENGTHS + 7 * m]
    straight_ik(G[_G_POINTS:_G_POINTS + 6 * m], X, W[ROT:ROT + 9], lengths, A,
                W[LENGTHS + 7 * m:LENGTHS + 10 * m])
    w = W[WRENCH:WRENCH + 6]
    wrench_kernel(G[:WRENCH_CONSTANTS], W[ROT:ROT + 9], X[12:15], W[OMEGA:OMEGA + 3],
                  W[ALPHA:ALPHA + 3], w)
    total = 0.0  # a sum is finite iff every (bounded) entry is
    for k in range(6 * m):
        total += A[k]
    for k in range(6):
        total += w[k]
    return 1 if math.isfinite(total) else -2


@kernel
def gate(G: FloatArray, X: FloatArray, W: FloatArray) -> int:
    """The whole gate of the state X (module docstring): returns the status code.

    On status 1, W holds the tensions (m) and their residual ``||A tau - w||``, and they
    become the previous tensions of the next continuity target.
    """
    status = problem(G, X, W)
    if status != 1:
        return status
    if not clear(G, X, W):
        return 0
    m = int(G[_G_M])
    tau_o = LENGTHS + 10 * m
    res_o = tau_o + m
    prev_o = res_o + 1
    flag_o = prev_o + m
    target_o = flag_o + 1
    lo_o = LENGTHS + 13 * m + 2 + 3 + 9 * (m + 1)  # rate_offsets(m)[0]: this tick's bounds
    lo = W[lo_o:lo_o + m]
    hi = W[lo_o + m:lo_o + 2 * m]
    mid = G[_G_POINTS + 8 * m:_G_POINTS + 9 * m]
    c = G[_G_C]
    target = W[target_o:target_o + m]
    if W[flag_o] > 0.0 and c > 0.0:
        for i in range(m):
            target[i] = (mid[i] + c * W[prev_o + i]) / (1.0 + c)
    else:
        for i in range(m):
            target[i] = mid[i]
    A = W[LENGTHS + m:LENGTHS + 7 * m].reshape((6, m))
    w = W[WRENCH:WRENCH + 6]
    tau = W[tau_o:tau_o + m]
    status = project_tensions(A, w, lo, hi, target, tau)
    if status != 1:
        return status
    res = 0.0
    for r in range(6):
        e = -w[r]
        for i in range(m):
            e += A[r, i] * tau[i]
        res += e * e
    W[res_o] = math.sqrt(res)
    for i in range(m):
        W[prev_o + i] = tau[i]
    W[flag_o] = 1.0
    return 1


class Gate:
    """The feasibility gate of one robot: :meth:`check` a state, :meth:`result` of it.

    Parameters
    ----------
    robot : Robot
    tau_min, tau_max : array_like (m,)
        Tension bounds of the check, N.
    method : str
        Tension method (``cdpr.tension.METHODS``); the compiled path is for ``"qp"``.
    continuity : float
        Weight c of the continuity term towards the previous feasible tensions.
    tension_rate : float
        Bound of the tension rate, N/s (inf: none): the checks of one limiter tick
        (:func:`open_tick`) keep every cable within ``rate dt`` of the previous feasible
        tensions (compiled path only).
    brake_band : float
        Width of the brake band inside the bounds, N (:func:`open_tick`).

    Attributes
    ----------
    fast : bool
        The state is checked by the one compiled :func:`gate` call.
    kinematics_s, tensions_s : float
        Accumulated time, s: IK + wrench, and the tension solve. Fast path: IK, wrench and
        tension projection are one :func:`gate` call, timed once and split by the fixed
        ratio :attr:`kinematics_share` (plus the slow tension path, when it runs, to
        tensions_s). Generic path: each part timed.
    kinematics_share : float
        The IK + wrench share of a :func:`gate` call, measured once while the gate is
        built (the fastest of 50 :func:`problem` calls over the fastest of 50 :func:`gate`
        calls on the home state; a ratio of wall times, dispatch included).
    G, W : ndarray
        The constants and the work vector of :func:`gate`.
    interfering : bool
        The last checked state was rejected for interference (:mod:`cdpr.interference`).
    """

    def __init__(self, robot: Robot, tau_min: ArrayLike, tau_max: ArrayLike, *,
                 method: str = "qp", continuity: float = DEFAULT_CONTINUITY,
                 tension_rate: float = math.inf, brake_band: float = 0.0) -> None:
        if not tension_rate > 0.0:  # NaN too
            raise ValueError(f"tension_rate must be > 0 N/s (or inf), got {tension_rate}")
        if not brake_band >= 0.0:
            raise ValueError(f"brake_band must be >= 0 N, got {brake_band}")
        self.robot = robot
        self.tension_rate = float(tension_rate)
        self.brake_band = float(brake_band)
        m = robot.n_cables
        self._ik = PoseKinematics(robot)
        self._wm = WrenchModel(robot)
        self._dist = TensionDistributor(tau_min, tau_max, method=method, continuity=continuity)
        self._box = make_box(tau_min, tau_max, m)
        self.fast = bool(self._ik._fast and method == "qp" and m == robot.dof + 2)
        self.m = m
        self._exits = robot.anchors
        self._wrap = self._ik._wrap
        C = interference_constants(robot)
        G = np.empty(_G_POINTS + 9 * m + C.size + 2)
        G[:WRENCH_CONSTANTS] = self._wm.constants
        G[_G_C] = continuity
        G[_G_M] = m
        G[_G_POINTS:_G_POINTS + 6 * m] = self._ik.points
        G[_G_POINTS + 6 * m:_G_POINTS + 7 * m] = self._box.lo
        G[_G_POINTS + 7 * m:_G_POINTS + 8 * m] = self._box.hi
        G[_G_POINTS + 8 * m:_G_POINTS + 9 * m] = self._box.mid
        G[_G_POINTS + 9 * m:-2] = C
        G[-2], G[-1] = self.brake_band, self.tension_rate
        self.G = G
        self._C = C
        self._tau_o, self._res_o, self._prev_o, self._flag_o, _, _ = work_layout(m)
        clear_o, interf_o, seg_o = interference_offsets(m)
        lo_o, hi_o, end = rate_offsets(m)
        self.W = np.zeros(end)
        self._tick_lo, self._tick_hi = self.W[lo_o:hi_o], self.W[hi_o:end]
        self._tick_lo[:], self._tick_hi[:] = self._box.lo, self._box.hi
        self._clearances = self.W[clear_o:clear_o + 2]
        self._interf = self.W[interf_o:interf_o + 1]
        self._seg = self.W[seg_o:seg_o + 9 * (m + 1)].reshape(m + 1, 9)
        self.interfering = False
        self._wrench = self.W[WRENCH:WRENCH + 6]
        self._A = self.W[LENGTHS + m:LENGTHS + 7 * m].reshape(6, m)
        self._block = self.W[LENGTHS:LENGTHS + 11 * m].reshape(11, m)
        self._prev = self.W[self._prev_o:self._prev_o + m]
        self._residual = self.W[self._res_o:self._res_o + 1]
        self._state = self.W[:18]
        self.kinematics_s = 0.0
        self.tensions_s = 0.0
        self._result: tuple[CableGeometry, TensionSolution] | None = None
        self.checked = False  # W[:18] is a state the gate checked
        self._feasible = False
        home = np.zeros(18)
        home[:6] = robot.home_pose
        motion(home, self.W)
        self.kinematics_share = 1.0
        if self._ik._fast:
            problem(G, home, self.W)
            clear(G, home, self.W)
        else:
            self._clear_generic(home, self.W[ROT:ROT + 9], robot.anchors, robot.home_position,
                                robot.attachments_t)
        if self.fast:
            gate(G, home, self.W)
            open_tick(G, self.W.copy(), 1e-3, self.brake_band)  # relax()'s call, warm
            self.kinematics_share = _share(G, home, self.W)
        self.reset()

    def set_payload(self, robot: Robot) -> None:
        """Use ``robot``'s mass, com and inertia (a payload estimate, :mod:`cdpr.payload`)
        from now on: the wrench constants are rewritten in place in G (and the generic
        path's), so the compiled kernels that hold G see them with no recompilation."""
        C = self._wm.constants
        C[0] = robot.mass
        C[1:4] = np.asarray(robot.com, dtype=float).reshape(3)
        C[4:13] = np.asarray(robot.inertia, dtype=float).reshape(9)
        self._wm.m = robot.mass
        self.G[:WRENCH_CONSTANTS] = C
        self.robot = robot
        self.reset()  # a new weight: the previous tensions are no longer its (no rate)

    def reset(self) -> None:
        """Forget the previous tensions (the continuity term)."""
        self._dist.reset()
        self.W[self._flag_o] = 0.0
        self._tick_lo[:], self._tick_hi[:] = self._box.lo, self._box.hi
        self.checked = False
        self.interfering = False
        self._result = None
        self._solved: tuple[FloatArray, float, float] | None = None

    def relax(self, dt: float) -> bool:
        """This tick's checks from now on without the brake band (the rate bound kept,
        :func:`open_tick` of a tick of ``dt`` s); False when nothing changed."""
        if self.brake_band <= 0.0:
            return False
        open_tick(self.G, self.W, dt, 0.0)
        return True

    def widen(self) -> bool:
        """This tick's checks from now on with the tension box alone, neither band nor
        rate bound (:func:`open_tick`); False when they already were (nothing changed)."""
        box = self._box
        if np.array_equal(self._tick_lo, box.lo) and np.array_equal(self._tick_hi, box.hi):
            return False
        self._tick_lo[:], self._tick_hi[:] = box.lo, box.hi
        return True

    @property
    def rows(self) -> FloatArray:
        """W's (11, m) result block (a view): lengths (row 0), A (rows 1-6), arms (rows
        7-9), tensions (row 10) of the state the gate checked last; what :meth:`solved`
        copies."""
        return self._block

    def solved(self, elapsed: float) -> tuple[FloatArray, float, float]:
        """Finish a :func:`gate` call with status 1 made by a caller's kernel on ``W`` (its
        wall time, s); returns the checked state's ``(rows, residual, elapsed)``: ``rows``
        one fresh read-only copy of W's (11, m) block (lengths, A rows 1-6, arms rows 7-9,
        tensions row 10), what :meth:`cdpr.setpoint.SetpointGenerator.compute_rows` takes.

        :meth:`build` makes the (CableGeometry, TensionSolution) of it, views of the same
        copy, when it is asked for (:meth:`result` does on first use): ~4 us the 1 kHz
        loop does not spend before the rig's send."""
        share = self.kinematics_share
        self.kinematics_s += share * elapsed
        self.tensions_s += elapsed - share * elapsed
        self.checked = self._feasible = True
        block = self._block.copy()
        block.setflags(write=False)
        self._result = None
        solved = self._solved = (block, float(self._residual[0]), elapsed)
        return solved

    def build(self, solved: tuple[FloatArray, float, float]
              ) -> tuple[CableGeometry, TensionSolution]:
        """The (CableGeometry, TensionSolution) of a :meth:`solved` answer (views of its
        rows)."""
        block, residual, elapsed = solved
        return (geometry_from(block, self._exits, self._wrap),
                _new_solution(block[10], residual, elapsed))

    def status_result(self, status: int, elapsed: float) -> bool:
        """Finish a :func:`gate` call made by a caller's kernel on ``W`` (status, wall
        time, s): the answer, and :meth:`result` of the checked state (the slow tension
        path for the statuses 0 and -1)."""
        if status == 1:
            self.interfering = False
            self.solved(elapsed)
            return True
        self.interfering = interfering = status == 0 and self._interf[0] != 0.0
        share = self.kinematics_share if status != -2 and not interfering else 1.0
        self.kinematics_s += share * elapsed
        self.tensions_s += (1.0 - share) * elapsed
        self.checked = True
        self._result = self._solved = None
        self._feasible = False
        if status == -2 or interfering:
            return False
        t0 = perf_counter()
        box = self._box
        if self.tension_rate < math.inf or self.brake_band > 0.0:  # the tick's (open_tick)
            lo, hi = self._tick_lo.copy(), self._tick_hi.copy()
            box = Box(lo, hi, 0.5 * (lo + hi), box.btol)
        try:
            sol = finish(self._A.copy(), self._wrench.copy(), box, None, "qp", t0)
        except ValueError:
            return False
        finally:
            self.tensions_s += perf_counter() - t0
        if sol.feasible:
            self._prev[:] = sol.tensions
            self.W[self._flag_o] = 1.0
        self._result = (self._geometry(), sol)
        self._feasible = bool(sol.feasible)
        return self._feasible

    def check(self, X: FloatArray) -> bool:
        """Is the state X (18) wrench-feasible? (One tension solve.)"""
        if self.fast:
            t0 = perf_counter()
            status = gate(self.G, X, self.W)
            return self.status_result(status, perf_counter() - t0)
        return self._check_generic(X)

    def _check_generic(self, X: FloatArray) -> bool:
        t0 = perf_counter()
        self.checked = True
        self._result = self._solved = None
        self._feasible = False
        self.interfering = False
        W = self.W
        try:
            self._state[:] = X
            motion(X, W)
            R = W[ROT:ROT + 9].reshape(3, 3)
            geo = self._ik.geometry(X[:3], R)
            A = geo.structure_matrix
            w = self._wm.wrench(R, X[12:15], W[OMEGA:OMEGA + 3], W[ALPHA:ALPHA + 3])
            if self.robot.dof != 6:  # the planar robot's A has the rows fx, fy, mz only
                w = tuple(w[i] for i in self.robot.wrench_rows)
            if not (math.isfinite(A.sum()) and math.isfinite(sum(w))):
                return False
            exits = np.broadcast_to(geo.exit_points, (self.m, 3))
            if not self._clear_generic(X, W[ROT:ROT + 9], exits, X[:3], geo.arms.T):
                self.interfering = True
                self.kinematics_s += perf_counter() - t0
                return False
            t1 = perf_counter()
            self.kinematics_s += t1 - t0
            try:
                solution = self._dist.solve_prepared(np.ascontiguousarray(A), w)
            finally:
                self.tensions_s += perf_counter() - t1
            self._result = (geo, solution)
            self._feasible = bool(solution.feasible)
            return self._feasible
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            return False

    def _clear_generic(self, X: FloatArray, R: FloatArray, exits: FloatArray,
                       position: FloatArray, arms_t: FloatArray) -> bool:
        """:func:`interference_kernel` of a pose whose IK ran in Python: exit points (m, 3),
        arms R b_i as (3, m); the clearances and flag into W as :func:`clear` writes them."""
        ok = interference_kernel(
            self._C, np.ascontiguousarray(np.asarray(exits, dtype=np.float64).T).reshape(-1),
            np.ascontiguousarray(position, dtype=np.float64),
            np.ascontiguousarray(R, dtype=np.float64).reshape(9),
            np.ascontiguousarray(arms_t, dtype=np.float64).reshape(-1), self._seg,
            self._clearances)
        self._interf[0] = 0.0 if ok else 1.0
        return bool(ok)

    @property
    def clearances(self) -> tuple[float, float]:
        """The smallest cable-cabin and cable-cable distance of the last checked state, m
        (inf without ``[interference]``)."""
        return float(self._clearances[0]), float(self._clearances[1])

    def result(self) -> tuple[CableGeometry, TensionSolution] | None:
        """(CableGeometry, TensionSolution) of the last checked state (fresh arrays), or
        None when it had none (non-finite problem)."""
        solved = self._solved
        if solved is not None:  # the rows of the last solved() call, built on first use
            self._solved = None
            self._result = self.build(solved)
        return self._result

    def _geometry(self) -> CableGeometry:
        block = self._block.copy()
        block.setflags(write=False)
        return geometry_from(block, self._exits, self._wrap)


_make_solution = slot_filler(TensionSolution)


def _new_solution(tensions: FloatArray, residual: float, elapsed: float) -> TensionSolution:
    """``TensionSolution(tensions, True, "feasible", residual, "qp", elapsed, None)`` without
    the frozen ``__init__`` (:mod:`cdpr.fastinit`)."""
    return _make_solution(tensions, True, FEASIBLE, residual, "qp", elapsed, None)


def _share(G: FloatArray, X: FloatArray, W: FloatArray, n: int = 50) -> float:
    """The IK + wrench share of a :func:`gate` call (see :attr:`Gate.kinematics_share`)."""
    work = W.copy()
    t_problem = t_gate = math.inf
    for _ in range(n):
        t0 = perf_counter()
        problem(G, X, work)
        t1 = perf_counter()
        gate(G, X, work)
        t2 = perf_counter()
        t_problem, t_gate = min(t_problem, t1 - t0), min(t_gate, t2 - t1)
    return min(max(t_problem / t_gate, 0.05), 0.95) if t_gate > 0.0 else 0.5
