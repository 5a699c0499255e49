"""The pybullet plant's compiled kernels: winch drives, cable forces, robust PID, pose estimate.

:class:`replays.plant.CablePlant` keeps its state in a few float64 arrays and calls one
kernel per physics step (:func:`physics_step`: the drive's update and the cables' net
wrench at the com, so pybullet gets one force and one torque call; the first one of a
length-following drive's step also takes the setpoint, :func:`take_and_step`), one per
setpoint of the robust-pid drive (:func:`take_setpoint`, :func:`set_target_from`) and
per its control step (:func:`pid_step`), one per pose estimate (:func:`track`) and one
per state read (:func:`read_feedback`). A replay's
:class:`replays.plant_stats.StreamWatch` is updated inside the take and the read. The
equations are those of :mod:`replays.plant` and :mod:`replays.winch` (their docstrings
give them with the papers' equation numbers), written in the same order of operations,
so that the trajectories equal the interpreted plant's to round-off
(``tests/test_plant_reference.py``).

Layouts (``n`` cables; column indices below):

* ``geo`` (n, 8): anchor a_i (world), arm Q^T (b_i - c) (inertial frame), EA_i, cfac_i
  (c_i = cfac_i / sqrt(L0_i)).
* ``ws`` (n, 16): the drive's state and command: rest length L0, its rate, the double
  loop's current, motor speed, voltage, speed and position integrals, derivative filter,
  previous velocity command; the commanded length and velocity; the cable tension and
  length of the last physics step; the robust PID's commanded tension and its box
  [tau_min, tau_max].
* ``par`` (24,): the drive's constants (servo: ZOH matrix, input, lead; double loop: motor
  ZOH, gains, limits; :func:`servo_parameters`, :func:`double_loop_parameters`).
* body state: pybullet's com position (3), quaternion (x, y, z, w), com velocity and
  angular velocity (world), as the tuples pybullet returns.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cdpr.jit import kernel
from cdpr.kinematics import straight_ik
from replays.plant_stats import HAVE_L1, HAVE_L2, HAVE_SENT, watch_plant, watch_setpoint

FloatArray = NDArray[np.float64]

# geo columns
AX, AY, AZ, BX, BY, BZ, EA, CFAC = range(8)
# ws columns
(X, RATE, CUR, SPD, VOLT, IV, IP, ZF, VPREV, CMD_L, CMD_V, TENSION, LENGTH, TCMD, TMIN,
 TMAX) = range(16)
WS_COLUMNS = 16
SERVO, DOUBLE_LOOP, TENSION_SOURCE = 0, 1, 2
"""Drive codes of :func:`physics_step` (servo, double-loop, robust-pid)."""
PAR_SIZE = 24


@kernel
def _quat_matrix(q: tuple[float, float, float, float]
                 ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Row-major rotation matrix of the unit quaternion (x, y, z, w), as 9 floats."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, xw, yw, zw = x * y, x * z, y * z, x * w, y * w, z * w
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - zw), 2.0 * (xz + yw),
            2.0 * (xy + zw), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - xw),
            2.0 * (xz - yw), 2.0 * (yz + xw), 1.0 - 2.0 * (xx + yy))


@kernel
def _servo(ws: FloatArray, par: FloatArray) -> None:
    """Servo winches, seed 000 Eq. (36) normalised, ZOH (:class:`replays.winch.ServoWinch`):
    x <- a00 x + a01 v + b0 r, v <- a10 x + a11 v + b1 r, r = l_cmd + lead v_cmd."""
    a00, a01, a10, a11, b0, b1, lead = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    for i in range(ws.shape[0]):
        r = ws[i, CMD_L] + lead * ws[i, CMD_V]
        xi, vi = ws[i, X], ws[i, RATE]
        ws[i, X] = a00 * xi + a01 * vi + b0 * r
        ws[i, RATE] = a10 * xi + a11 * vi + b1 * r


@kernel
def _double_loop(ws: FloatArray, par: FloatArray) -> None:
    """DC motor + ball screw under the speed / position loops, seed 000 Eqs. (27)-(39)
    (:class:`replays.winch.DoubleLoopWinch`, whose step this is, loaded by the tensions of
    the last physics step)."""
    h, ks, n_f, d_den = par[0], par[1], par[2], par[3]
    kp, ki, kd, eps1, eps2 = par[4], par[5], par[6], par[7], par[8]
    skp, ski, umax, ff, lead = par[9], par[10], par[11], par[12], par[13]
    a00, a01, a10, a11 = par[14], par[15], par[16], par[17]
    bu0, bf0, bu1, bf1 = par[18], par[19], par[20], par[21]
    for k in range(ws.shape[0]):
        e = ws[k, CMD_L] - ws[k, X]
        a = e if e >= 0.0 else -e
        if a <= eps1:
            ws[k, IP] += e * h
        elif a <= eps1 + eps2:
            ws[k, IP] += (eps2 - a + eps1) / eps2 * e * h
        z = (ws[k, ZF] + h * n_f * e) * d_den
        ws[k, ZF] = z
        vc = ws[k, CMD_V]
        v_ref = ff * vc + lead * (vc - ws[k, VPREV]) + kp * (e + ki * ws[k, IP]
                                                           + kd * n_f * (e - z))
        ws[k, VPREV] = vc
        w = ws[k, SPD]
        ev = v_ref - ks * w
        u = skp * (ev + ski * (ws[k, IV] + ev * h))
        if u > umax:
            u = umax
        elif u < -umax:
            u = -umax
        else:
            ws[k, IV] += ev * h
        i = ws[k, CUR]
        f = ws[k, TENSION]
        ws[k, CUR] = a00 * i + a01 * w + bu0 * u + bf0 * f
        w_new = a10 * i + a11 * w + bu1 * u + bf1 * f
        ws[k, SPD] = w_new
        ws[k, VOLT] = u
        ws[k, X] += 0.5 * h * ks * (w + w_new)
        ws[k, RATE] = ks * w_new


@kernel
def drive_update(drive: int, ws: FloatArray, par: FloatArray) -> None:
    """One period of the winch bank ``drive`` (``SERVO`` or ``DOUBLE_LOOP``) on ``ws``."""
    if drive == SERVO:
        _servo(ws, par)
    elif drive == DOUBLE_LOOP:
        _double_loop(ws, par)


@kernel
def physics_step(drive: int, geo: FloatArray, ws: FloatArray, par: FloatArray,
                 com: tuple[float, float, float], quat: tuple[float, float, float, float],
                 vel: tuple[float, float, float], omega: tuple[float, float, float]
                 ) -> tuple[float, float, float, float, float, float]:
    """One physics step's drive update and cable forces; returns the net force (N) and the
    torque about the com (N m), world frame.

    The drive (``SERVO``, ``DOUBLE_LOOP``) advances the rest lengths L0 first; then per
    cable (:mod:`replays.plant`): B_i - c = R r_i, L_i = |a_i - B_i|, dL_i/dt = -u_i . v_B,
    T_i = max(0, EA_i (L_i - L0_i) / L0_i + c_i (dL_i/dt - dL0_i/dt)), 0 if L_i <= L0_i;
    ``TENSION_SOURCE`` (robust-pid): T_i is the commanded tension and the rest length
    L0_i = L_i / (1 + T_i / EA_i). The sums run in cable
    order, as the interpreted plant summed them.
    """
    drive_update(drive, ws, par)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _quat_matrix(quat)
    cx, cy, cz = com[0], com[1], com[2]
    vx, vy, vz = vel[0], vel[1], vel[2]
    wx, wy, wz = omega[0], omega[1], omega[2]
    fx = fy = fz = tx = ty = tz = 0.0
    for i in range(geo.shape[0]):
        bx, by, bz = geo[i, BX], geo[i, BY], geo[i, BZ]
        rx = r00 * bx + r01 * by + r02 * bz  # B_i - p_com, world
        ry = r10 * bx + r11 * by + r12 * bz
        rz = r20 * bx + r21 * by + r22 * bz
        dx, dy, dz = geo[i, AX] - cx - rx, geo[i, AY] - cy - ry, geo[i, AZ] - cz - rz
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        ws[i, LENGTH] = length
        if drive == TENSION_SOURCE:  # the rest length paid out: L_i / (1 + T_i / EA_i)
            tension = ws[i, TCMD]
            ws[i, X] = length / (1.0 + tension * (1.0 / geo[i, EA]))
        else:
            r0 = ws[i, X]
            if length <= r0:
                ws[i, TENSION] = 0.0  # slack: pushes nothing, damping included
                continue
            l_rate = -(dx * (vx + wy * rz - wz * ry) + dy * (vy + wz * rx - wx * rz)
                       + dz * (vz + wx * ry - wy * rx)) / length
            tension = (geo[i, EA] * (length - r0) / r0
                       + geo[i, CFAC] / math.sqrt(r0) * (l_rate - ws[i, RATE]))
            if tension <= 0.0:
                ws[i, TENSION] = 0.0
                continue
        ws[i, TENSION] = tension
        s = tension / length
        gx, gy, gz = s * dx, s * dy, s * dz
        fx += gx
        fy += gy
        fz += gz
        tx += ry * gz - rz * gy
        ty += rz * gx - rx * gz
        tz += rx * gy - ry * gx
    return fx, fy, fz, tx, ty, tz


@kernel
def take_command(ws: FloatArray, cmd: FloatArray, use_tensions: bool) -> bool:
    """Take the staged command ``cmd`` (3, n: lengths, velocities, tensions) if every entry
    (the tensions only when ``use_tensions``) is finite; False (the last command holds)
    otherwise."""
    rows = 3 if use_tensions else 2
    total = 0.0
    for r in range(rows):
        for i in range(ws.shape[0]):
            total += cmd[r, i]
    if not math.isfinite(total):
        return False
    for i in range(ws.shape[0]):
        ws[i, CMD_L] = cmd[0, i]
        ws[i, CMD_V] = cmd[1, i]
    return True


@kernel
def take_setpoint(ws: FloatArray, lengths: FloatArray, velocities: FloatArray,
                  tensions: FloatArray, use_tensions: bool, ff_tensions: FloatArray,
                  watch: bool, acc: FloatArray, rows: FloatArray, inv: float) -> bool:
    """A setpoint's own arrays (m,) into the plant, and into its watch: one call per
    setpoint (:meth:`replays.plant.CablePlant._take`).

    With ``watch``: :func:`replays.plant_stats.watch_setpoint` of the lengths and
    tensions (``acc``, ``rows``, ``inv`` = 1 / period; lengths or tensions of another
    size reset its rate history, as :meth:`~replays.plant_stats.StreamWatch.setpoint`
    does). Then :func:`take_command`'s test and copy (the tensions too, into
    ``ff_tensions``, when ``use_tensions``): False (the last command holds) for arrays of
    another size or a non-finite entry."""
    n = ws.shape[0]
    m = rows.shape[1]
    if watch:
        if lengths.shape[0] == m and tensions.shape[0] == m:
            for i in range(m):
                rows[0, i] = lengths[i]
                rows[3, i] = tensions[i]
            watch_setpoint(acc, rows, inv)
        else:
            acc[HAVE_L1] = 0.0
            acc[HAVE_L2] = 0.0
            acc[HAVE_SENT] = 0.0
    if lengths.shape[0] != n or velocities.shape[0] != n:
        return False
    if use_tensions and tensions.shape[0] != n:
        return False
    total = 0.0  # take_command's order: lengths, velocities, tensions
    for i in range(n):
        total += lengths[i]
    for i in range(n):
        total += velocities[i]
    if use_tensions:
        for i in range(n):
            total += tensions[i]
    if not math.isfinite(total):
        return False
    for i in range(n):
        ws[i, CMD_L] = lengths[i]
        ws[i, CMD_V] = velocities[i]
    if use_tensions:
        for i in range(n):
            ff_tensions[i] = tensions[i]
    return True


@kernel
def take_and_step(drive: int, geo: FloatArray, ws: FloatArray, par: FloatArray,
                  com: tuple[float, float, float], quat: tuple[float, float, float, float],
                  vel: tuple[float, float, float], omega: tuple[float, float, float],
                  lengths: FloatArray, velocities: FloatArray, tensions: FloatArray,
                  ff_tensions: FloatArray, watch: bool, acc: FloatArray, rows: FloatArray,
                  inv: float) -> tuple[bool, float, float, float, float, float, float]:
    """:func:`take_setpoint` (without the tensions: a length-following drive) then the
    first :func:`physics_step`, in one call: (taken, the net force N and torque N m).
    The physics step runs whether or not the setpoint was taken (the last command holds)."""
    taken = take_setpoint(ws, lengths, velocities, tensions, False, ff_tensions, watch, acc,
                          rows, inv)
    fx, fy, fz, tx, ty, tz = physics_step(drive, geo, ws, par, com, quat, vel, omega)
    return taken, fx, fy, fz, tx, ty, tz


@kernel
def _cholesky_solve(M: FloatArray, b: FloatArray, out: FloatArray) -> bool:
    """Solve M x = b for symmetric positive definite M (k, k) by Cholesky (LAPACK posv's
    maths, in place on a copy); False when M is not positive definite."""
    k = M.shape[0]
    L = np.zeros((k, k))
    for j in range(k):
        s = M[j, j]
        for p in range(j):
            s -= L[j, p] * L[j, p]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, k):
            s = M[i, j]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            L[i, j] = s / d
    for i in range(k):
        s = b[i]
        for p in range(i):
            s -= L[i, p] * out[p]
        out[i] = s / L[i, i]
    for i in range(k - 1, -1, -1):
        s = out[i]
        for p in range(i + 1, k):
            s -= L[p, i] * out[p]
        out[i] = s / L[i, i]
    return True


@kernel
def _rotation_error(Rd: FloatArray, R: FloatArray, out: FloatArray) -> None:
    """phi of R_d R^T into out[3:6] (:func:`cdpr.control.rotation_error`)."""
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = Rd[i, 0] * R[j, 0] + Rd[i, 1] * R[j, 1] + Rd[i, 2] * R[j, 2]
    cos_t = max(-1.0, min(1.0, 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)))
    t = math.acos(cos_t)
    vx, vy, vz = E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]
    if cos_t > -0.99:
        s = math.sin(t)
        scale = 0.5 + t * t / 12.0 if s < 1e-6 else 0.5 * t / s
        out[3], out[4], out[5] = scale * vx, scale * vy, scale * vz
        return
    j = 0
    for c in range(1, 3):
        if E[c, c] - cos_t > E[j, j] - cos_t:
            j = c
    bjj = E[j, j] - cos_t
    norm = math.sqrt(bjj * (1.0 - cos_t))
    k = np.empty(3)
    for i in range(3):
        k[i] = (0.5 * (E[i, j] + E[j, i]) - (cos_t if i == j else 0.0)) / norm
    if k[0] * vx + k[1] * vy + k[2] * vz < 0.0:
        for i in range(3):
            k[i] = -k[i]
    out[3], out[4], out[5] = t * k[0], t * k[1], t * k[2]


@kernel
def pid_step(geo: FloatArray, ws: FloatArray, com_in: FloatArray, q: FloatArray,
             com: tuple[float, float, float], quat: tuple[float, float, float, float],
             vel: tuple[float, float, float], omega: tuple[float, float, float],
             target: FloatArray, Rd: FloatArray, ff_tensions: FloatArray,
             gains: FloatArray, integral: FloatArray, dt: float,
             A: FloatArray, wrench: FloatArray) -> bool:
    """The robust-pid drive's control step, seed 002 Eqs. (26)-(31) at the measured pose
    (:meth:`replays.plant.CablePlant._control_tensions`, :class:`cdpr.control.RobustPID`).

    A[:, i] = [u_i; (B_i - p) x u_i]; e = [p_d - p; phi(R_d R^T)], de/dt = [v_d - v_P;
    w_d - w]; int e clamped; f = K_V de/dt + K_P e + K_I int e + A tau_ff; tau = tau_ff +
    A^T (A A^T)^-1 (f - A tau_ff) (Eq. (28) plus the internal forces towards tau_ff).
    Writes ``A`` (6, n), ``wrench`` (f) and, when tau is inside [tau_min, tau_max]
    (ws[:, TMIN], ws[:, TMAX]), the commanded tensions max(tau, 0) into ws[:, TCMD]: True.
    False: outside the box (or A A^T singular); the caller distributes ``wrench`` with
    the box QP (:func:`cdpr.tension.distribute`).

    ``target`` (12,): desired pose (position; rpy unused, ``Rd`` is its rotation) and
    twist; ``gains`` (4, 6): K_P, K_I, K_V and the integral limit per axis; ``integral``
    (6,) the controller's error integral, updated."""
    n = geo.shape[0]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _quat_matrix(quat)
    cx, cy, cz = com[0], com[1], com[2]
    vx, vy, vz = vel[0], vel[1], vel[2]
    wx, wy, wz = omega[0], omega[1], omega[2]
    gx, gy, gz = com_in[0], com_in[1], com_in[2]
    ox = r00 * gx + r01 * gy + r02 * gz  # p_com - p, world
    oy = r10 * gx + r11 * gy + r12 * gz
    oz = r20 * gx + r21 * gy + r22 * gz
    for i in range(n):
        bx, by, bz = geo[i, BX], geo[i, BY], geo[i, BZ]
        rx = r00 * bx + r01 * by + r02 * bz
        ry = r10 * bx + r11 * by + r12 * bz
        rz = r20 * bx + r21 * by + r22 * bz
        dx, dy, dz = geo[i, AX] - cx - rx, geo[i, AY] - cy - ry, geo[i, AZ] - cz - rz
        inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        ux, uy, uz = dx * inv, dy * inv, dz * inv
        qx, qy, qz = rx + ox, ry + oy, rz + oz  # B_i - p
        A[0, i] = ux
        A[1, i] = uy
        A[2, i] = uz
        A[3, i] = qy * uz - qz * uy
        A[4, i] = qz * ux - qx * uz
        A[5, i] = qx * uy - qy * ux
    M = np.array([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]])
    R = np.empty((3, 3))  # R = M Q^T (platform frame)
    for i in range(3):
        for j in range(3):
            R[i, j] = M[i, 0] * q[j, 0] + M[i, 1] * q[j, 1] + M[i, 2] * q[j, 2]
    error = np.empty(6)
    error[0], error[1], error[2] = (target[0] - cx + ox, target[1] - cy + oy,
                                    target[2] - cz + oz)
    _rotation_error(Rd, R, error)
    rate = np.empty(6)  # v_P = v_com - w x (p_com - p)
    rate[0] = target[6] - vx + (wy * oz - wz * oy)
    rate[1] = target[7] - vy + (wz * ox - wx * oz)
    rate[2] = target[8] - vz + (wx * oy - wy * ox)
    rate[3], rate[4], rate[5] = target[9] - wx, target[10] - wy, target[11] - wz
    for r in range(6):
        v = integral[r] + error[r] * dt
        lim = gains[3, r]
        integral[r] = -lim if v < -lim else (lim if v > lim else v)
    Atau = np.zeros(6)
    for r in range(6):
        s = 0.0
        for i in range(n):
            s += A[r, i] * ff_tensions[i]
        Atau[r] = s
    for r in range(6):
        wrench[r] = (gains[2, r] * rate[r] + gains[0, r] * error[r]
                     + gains[1, r] * integral[r]) + Atau[r]
    AAt = np.empty((6, 6))
    for r in range(6):
        for c in range(6):
            s = 0.0
            for i in range(n):
                s += A[r, i] * A[c, i]
            AAt[r, c] = s
    rhs = np.empty(6)
    for r in range(6):
        rhs[r] = wrench[r] - Atau[r]
    y = np.empty(6)
    if not _cholesky_solve(AAt, rhs, y):
        return False
    tau = np.empty(n)
    for i in range(n):
        s = 0.0
        for r in range(6):
            s += A[r, i] * y[r]
        tau[i] = ff_tensions[i] + s
        if not (tau[i] >= ws[i, TMIN] and tau[i] <= ws[i, TMAX]):
            return False
    for i in range(n):
        ws[i, TCMD] = tau[i] if tau[i] > 0.0 else 0.0
    return True


@kernel
def read_state(geo: FloatArray, ws: FloatArray, com_in: FloatArray, qt: FloatArray,
               com: tuple[float, float, float], quat: tuple[float, float, float, float],
               cables: FloatArray, pose: FloatArray) -> None:
    """The state read of :meth:`replays.plant.CablePlant.state`: ``cables`` (2, n) the
    encoder lengths L0 and the tensions; ``pose``
    (12,) the true pose p = c_world - M Q^T c, rpy of R = M Q^T (entries 6-11; 0-5 are
    the caller's estimate)."""
    for i in range(geo.shape[0]):
        cables[0, i] = ws[i, X]
        cables[1, i] = ws[i, TENSION]
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = _quat_matrix(quat)
    kx, ky, kz = com_in[0], com_in[1], com_in[2]
    pose[6] = com[0] - (m00 * kx + m01 * ky + m02 * kz)
    pose[7] = com[1] - (m10 * kx + m11 * ky + m12 * kz)
    pose[8] = com[2] - (m20 * kx + m21 * ky + m22 * kz)
    r00 = m00 * qt[0] + m01 * qt[3] + m02 * qt[6]
    r10 = m10 * qt[0] + m11 * qt[3] + m12 * qt[6]
    r20 = m20 * qt[0] + m21 * qt[3] + m22 * qt[6]
    r21 = m20 * qt[1] + m21 * qt[4] + m22 * qt[7]
    r22 = m20 * qt[2] + m21 * qt[5] + m22 * qt[8]
    pose[9] = math.atan2(r21, r22)
    pose[10] = math.asin(min(1.0, max(-1.0, -r20)))
    pose[11] = math.atan2(r10, r00)


@kernel
def read_feedback(geo: FloatArray, ws: FloatArray, com_in: FloatArray, qt: FloatArray,
                  com: tuple[float, float, float], quat: tuple[float, float, float, float],
                  cables: FloatArray, pose: FloatArray, estimate: FloatArray,
                  use_estimate: bool, watch: bool, acc: FloatArray,
                  hist: NDArray[np.int64], lo: FloatArray, hi: FloatArray,
                  sent: FloatArray, slack: float, bin_n: float) -> None:
    """:meth:`replays.plant.CablePlant.state` in one call: :func:`read_state`, then
    ``pose[0:6]`` = ``estimate`` (``use_estimate``) or the true pose, and with ``watch``
    the tensions into the watch (:func:`replays.plant_stats.watch_plant`: ``acc``,
    ``hist``, limits ``lo``/``hi``, the tensions ``sent``, thresholds ``slack``, ``bin_n``)."""
    read_state(geo, ws, com_in, qt, com, quat, cables, pose)
    if use_estimate:
        for i in range(6):
            pose[i] = estimate[i]
    else:
        for i in range(6):
            pose[i] = pose[6 + i]
    if watch:
        watch_plant(acc, hist, cables[1], lo, hi, sent, slack, bin_n)


@kernel
def set_target_from(target: FloatArray, Rd: FloatArray, staged: FloatArray,
                    position: FloatArray, rpy: FloatArray, velocity: FloatArray,
                    angular_velocity: FloatArray) -> int:
    """:func:`set_target` of a target's own arrays (3,): 1 taken, 0 not finite (both
    kept), -1 an array of another size (nothing staged: the caller's slow path)."""
    if (position.shape[0] != 3 or rpy.shape[0] != 3 or velocity.shape[0] != 3
            or angular_velocity.shape[0] != 3):
        return -1
    for i in range(3):
        staged[0, i] = position[i]
        staged[1, i] = rpy[i]
        staged[2, i] = velocity[i]
        staged[3, i] = angular_velocity[i]
    return 1 if set_target(target, Rd, staged) else 0


@kernel
def track(points: FloatArray, geo: FloatArray, ws: FloatArray, estimate: FloatArray,
          R: FloatArray, residual_tol: float, iterations: int, tol: float) -> bool:
    """Gauss-Newton pose estimate from the stretch-corrected encoder lengths L0 (1 + T/EA)
    (:meth:`replays.plant.CablePlant._track`; seed 000 Eqs. (12)-(14): A A^T dx = A (l(x) -
    l_measured), R <- exp([dphi]x) R), from ``estimate`` (6,) and ``R`` (9,, row-major).
    True (both updated) when the update fell below ``tol`` with a residual below
    ``residual_tol``; False leaves them as they were."""
    m = geo.shape[0]
    measured = np.empty(m)
    for i in range(m):
        measured[i] = ws[i, X] * (1.0 + ws[i, TENSION] * (1.0 / geo[i, EA]))
    pos = estimate[:3].copy()
    Rc = R.copy()
    lengths = np.empty(m)
    A = np.empty(6 * m)
    arms = np.empty(3 * m)
    AAt = np.empty((6, 6))
    rhs = np.empty(6)
    d = np.empty(6)
    for _ in range(iterations):
        straight_ik(points, pos, Rc, lengths, A, arms)
        worst = 0.0
        for i in range(m):
            lengths[i] -= measured[i]  # the residual
            a = abs(lengths[i])
            if a > worst:
                worst = a
        for r in range(6):
            s = 0.0
            for i in range(m):
                s += A[r * m + i] * lengths[i]
            rhs[r] = s
            for c in range(6):
                s = 0.0
                for i in range(m):
                    s += A[r * m + i] * A[c * m + i]
                AAt[r, c] = s
        if not _cholesky_solve(AAt, rhs, d):
            return False
        size = 0.0
        for r in range(6):
            a = abs(d[r])
            if not a <= size:
                size = a
        if not math.isfinite(size):
            return False
        pos[0] += d[0]
        pos[1] += d[1]
        pos[2] += d[2]
        if size >= tol:
            x, y, z = d[3], d[4], d[5]  # R <- exp([d]x) R (cdpr.rotation)
            t2 = x * x + y * y + z * z
            if t2 < 1e-8:
                a = 1.0 - t2 / 6.0
                b = 0.5 - t2 / 24.0
            else:
                t = math.sqrt(t2)
                a = math.sin(t) / t
                b = (1.0 - math.cos(t)) / t2
            E = ((1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y),
                 (b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x),
                 (b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)))
            old = Rc.copy()
            for i in range(3):
                for j in range(3):
                    Rc[3 * i + j] = (E[i][0] * old[j] + E[i][1] * old[3 + j]
                                     + E[i][2] * old[6 + j])
        elif worst < residual_tol:  # below tol the update is round-off: skip it
            estimate[0], estimate[1], estimate[2] = pos[0], pos[1], pos[2]
            estimate[3] = math.atan2(Rc[7], Rc[8])
            estimate[4] = math.asin(min(1.0, max(-1.0, -Rc[6])))
            estimate[5] = math.atan2(Rc[3], Rc[0])
            R[:] = Rc
            return True
    return False


@kernel
def set_target(target: FloatArray, Rd: FloatArray, staged: FloatArray) -> bool:
    """The robust PID's desired state from ``staged`` (4, 3: position, rpy, velocity,
    angular velocity): ``target`` (12,) and ``Rd`` = Rz(yaw) Ry(pitch) Rx(roll)
    (:func:`cdpr.rotation.matrix_from_rpy`), if all 12 entries are finite; False (both
    kept) otherwise."""
    total = 0.0
    for r in range(4):
        for i in range(3):
            total += staged[r, i]
    if not math.isfinite(total):
        return False
    for r in range(4):
        for i in range(3):
            target[3 * r + i] = staged[r, i]
    ca, cb, cg = math.cos(staged[1, 0]), math.cos(staged[1, 1]), math.cos(staged[1, 2])
    sa, sb, sg = math.sin(staged[1, 0]), math.sin(staged[1, 1]), math.sin(staged[1, 2])
    Rd[0, 0], Rd[0, 1], Rd[0, 2] = cb * cg, sa * sb * cg - ca * sg, ca * sb * cg + sa * sg
    Rd[1, 0], Rd[1, 1], Rd[1, 2] = cb * sg, sa * sb * sg + ca * cg, ca * sb * sg - sa * cg
    Rd[2, 0], Rd[2, 1], Rd[2, 2] = -sb, sa * cb, ca * cb
    return True
