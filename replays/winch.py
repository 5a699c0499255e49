"""Winch drive models of the pybullet plant: what pays each cable's rest length L0 out.

Two length-following drives, selected by name (:func:`make_drive`), both stepping all
cables in one compiled call (:mod:`replays.plant_kernel`) on the bank's state array ``ws``
(one row per cable), which the plant's physics kernel shares:

``"servo"`` (:class:`ServoWinch`)
    The closed speed loop of seed 000 reduced to its forward channel, Eq. (36)
    (w_n = 63.28 rad/s, zeta = 0.795), normalised to unit DC gain; the rest length follows
    the command r = l_cmd + (2 zeta / w_n) v_cmd (the velocity lead cancels the ramp lag).
    Discretised exactly (zero-order hold). The cable tension does not load it.

``"double-loop"`` (:class:`DoubleLoopWinch`)
    The DC motor and ball screw of seed 000 Sect. 5.1 under the double closed loop of
    Sect. 5.2, Table 2 values by default:

    * armature, Eq. (27): L_a di/dt + R_a i + C_e w = u (u saturated at +-U_0, 48 V);
    * torque and force balance, Eqs. (29)-(30): J_m dw/dt + B_m w = C_m i + K_s F, F being
      the cable tension (N), which loads the drive: it pulls the cable out, i.e. along
      positive w (motor rad/s, positive paying out); L0 grows by K_s w (m/s). The paper's
      Eq. (30) writes T_m - K_s F_1 with the opposite sign convention for w. J_m and B_m
      are the paper's "comprehensive converted" values (slider included), so the slider
      mass and damping of Table 2 are not added again; with them Eq. (35) gives Eq. (36)
      (59.45 / (s^2 + 100.59 s + 4004); the paper prints 59.51);
    * speed loop, Eq. (37): u = k_p,v (e_v + k_vi int e_v dt), e_v = v_ref - K_s w, with the
      integral held while u saturates (anti-windup);
    * position loop, Eqs. (38)-(39): v_ref = v_cmd + k_pj (e + k_vj int f(e) e dt +
      k_dj D), e = l_cmd - L0, D the derivative through the low-pass s / (s / N + 1), and
      the variable-speed integral separation f(e) = 1 for |e| <= eps_1, (eps_2 - |e| +
      eps_1) / eps_2 up to eps_1 + eps_2, 0 beyond (eps_1 = 0.2 mm, eps_2 = 0.8 mm).
      v_cmd, the setpoint's cable velocity, is fed forward to the speed loop (our
      addition: the paper's Fig. 16 has no feed-forward; our 5 mm task-space aim needs
      it).

    Units of the gains. The paper gives k_pi = 0.0047, k_pj = 72000 without units; in SI
    (V per m/s) its speed loop would have a crossover near 0.003 rad/s, not the stated
    w_c = 57.6 rad/s. The stated crossover *and* phase margin (66.6 deg) are reproduced
    exactly by scaling k_pi by K_u = 1 / |k_pi (1 + k_vi / j w_c) G_v(j w_c)| = 18045 (a
    gain, e.g. a speed-sensor scale), so k_p,v = K_u k_pi (V per m/s) and k_vi = 33.53 1/s
    are kept. The same scale on the position loop (k_pj / K_u = 3.99 1/s) with the paper's
    k_vj = 100 1/s has a phase margin of -4 deg once the integral is fully on (|e| <= eps_1):
    a limit cycle. So the position gains follow the paper's design rule instead ("the
    speed loop bandwidth is not less than 5 times the bandwidth of the position loop",
    Sect. 5): k_pj = 20 1/s puts the position crossover at 18.8 rad/s, 1/5 of the closed
    speed loop's 93 rad/s bandwidth; k_dj = 0.01 s (the paper's 0.12 s slows a 10 mm step
    to ~0.9 s settling) and k_vj = 1 1/s (the speed loop's integral already rejects the
    tension load; the position integral only trims the last tenths of a millimetre, inside
    the separation band) give a linear phase margin of 76 deg (:func:`position_loop_margin`);
    N = 200 rad/s, eps_1 and eps_2 are the paper's. A lead of the speed command by the
    paper's measured "phase lag time" of the speed loop (0.0081 s, Sect. 5.2.1), v_ref +=
    T_lag dv_cmd/dt, halves the tracking error of a 1 Hz cable motion (our addition).

    Step response (one cable, 400 N load, 1 kHz): 10 mm -> overshoot 0.6 %, 2 % settling
    0.15 s; 0.5 mm (inside the integral band) -> overshoot 4 %, i.e. 20 um.

    Discretisation: the motor [i, w] exactly (zero-order hold on u and F over one step),
    L0 by the trapezoidal rule, the derivative filter by backward Euler.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.linalg import expm
from scipy.signal import cont2discrete

from replays import plant_kernel as pk

WINCH_NATURAL_FREQUENCY = float(np.sqrt(4004.0))
"""w_n of seed 000 Eq. (36), rad/s (63.28)."""
WINCH_DAMPING = 100.6 / (2.0 * np.sqrt(4004.0))
"""zeta of seed 000 Eq. (36) (0.795)."""
DRIVES = ("servo", "double-loop", "robust-pid")
"""Drive names accepted by :class:`replays.plant.CablePlant` (``robust-pid`` is the
task-space controller of :mod:`cdpr.control`; the others are the winches here)."""


class Drive(Protocol):
    """A bank of winches, one per cable, all stepped at once."""

    lengths: list[float]
    """Rest lengths L0 paid out, m."""
    rates: list[float]
    """dL0/dt, m/s."""

    def reset(self, lengths: Sequence[float], tensions: Sequence[float]) -> None:
        """At rest at ``lengths`` (m), holding ``tensions`` (N)."""
        ...

    def step(self, cmd_lengths: Sequence[float], cmd_velocities: Sequence[float],
             tensions: Sequence[float]) -> None:
        """Advance one period with the command (m, m/s) under the cable ``tensions`` (N)."""
        ...


class _Bank:
    """A bank of winches over the kernels' state array ``ws`` (n, ``pk.WS_COLUMNS``) and
    constants ``par``: the lists of the interpreted banks as views of its columns."""

    ws: np.ndarray
    par: np.ndarray

    def _column(self, c: int) -> list[float]:
        return self.ws[:, c].tolist()  # type: ignore[no-any-return]

    @property
    def lengths(self) -> list[float]:
        """Rest lengths L0 paid out, m."""
        return self._column(pk.X)

    @property
    def rates(self) -> list[float]:
        """dL0/dt, m/s."""
        return self._column(pk.RATE)

    def _command(self, cmd_lengths: Sequence[float], cmd_velocities: Sequence[float],
                 tensions: Sequence[float] | None) -> None:
        ws = self.ws
        ws[:, pk.CMD_L] = cmd_lengths
        ws[:, pk.CMD_V] = cmd_velocities
        if tensions is not None:
            ws[:, pk.TENSION] = tensions


class ServoWinch(_Bank):
    """Per-cable servo winch: L0 follows the command through the normalised Eq. (36).

    Parameters
    ----------
    initial : sequence (m,), rest lengths at rest, m.
    dt : float, update period, s.
    natural_frequency, damping : float
        w_n (rad/s) and zeta of the closed loop (seed 000 Eq. (36) by default).
    feed_forward : bool
        Add (2 zeta / w_n) v_cmd to the command (ramp-lag cancellation).
    """

    drive_code = pk.SERVO

    def __init__(self, initial: Sequence[float], dt: float,
                 natural_frequency: float = WINCH_NATURAL_FREQUENCY,
                 damping: float = WINCH_DAMPING, feed_forward: bool = True) -> None:
        wn, z = float(natural_frequency), float(damping)
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * z * wn]])
        b = np.array([[0.0], [wn * wn]])
        ad, bd, *_ = cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
        self.lead = 2.0 * z / wn if feed_forward else 0.0
        self.dt = float(dt)
        self.par = np.zeros(pk.PAR_SIZE)
        self.par[:4] = np.asarray(ad).ravel()
        self.par[4:6] = np.asarray(bd)[:, 0]
        self.par[6] = self.lead
        self.ws = np.zeros((len(initial), pk.WS_COLUMNS))
        self.reset(initial)
        pk.drive_update(self.drive_code, self.ws.copy(), self.par)  # compile/load now

    def reset(self, lengths: Sequence[float], tensions: Sequence[float] | None = None) -> None:
        """At rest at ``lengths`` (m); the tensions do not matter to this model."""
        self.ws[:, pk.X] = lengths
        self.ws[:, pk.RATE] = 0.0

    def step(self, cmd_lengths: Sequence[float], cmd_velocities: Sequence[float],
             tensions: Sequence[float] | None = None) -> None:
        """Advance one period with command ``cmd_lengths`` (m) and ``cmd_velocities`` (m/s)."""
        self._command(cmd_lengths, cmd_velocities, None)
        pk.drive_update(self.drive_code, self.ws, self.par)


WinchModel = ServoWinch
"""The name the first plant used."""


@dataclass(frozen=True)
class DriveUnit:
    """DC motor + ball screw of seed 000 Table 2 (SI units)."""

    voltage: float = 48.0  # U_0, V
    emf_constant: float = 0.211  # C_e, V s/rad
    torque_constant: float = 0.215  # C_m, N m/A
    inertia: float = 0.0023  # J_m, kg m^2 (rotor and load, converted)
    damping: float = 0.00136  # B_m, N m s/rad
    inductance: float = 0.005  # L_a, H
    resistance: float = 0.5  # R_a, Ohm
    screw_ratio: float = 0.00318  # K_s = P / (2 pi), m/rad (lead P = 0.02 m)

    def speed_transfer(self, s: complex) -> complex:
        """G_v(s) = V(s) / U_a(s) = C_m K_s / ((J_m s + B_m)(L_a s + R_a) + C_e C_m), seed 000
        Eq. (35), slider speed (m/s) per armature volt."""
        den = ((self.inertia * s + self.damping) * (self.inductance * s + self.resistance)
               + self.emf_constant * self.torque_constant)
        return self.torque_constant * self.screw_ratio / den


@dataclass(frozen=True)
class DoubleLoopGains:
    """Gains of the double closed loop (see the module docstring for their origin)."""

    speed_kp_paper: float = 0.0047  # k_pi of Eq. (37), paper units
    speed_ki: float = 33.5319  # k_vi of Eq. (37), 1/s
    crossover: float = 57.6  # w_c of the speed loop, rad/s (seed 000 Sect. 5.2.1)
    position_kp: float = 20.0  # k_pj, 1/s (design rule of Sect. 5, see module docstring)
    position_ki: float = 1.0  # k_vj, 1/s
    position_kd: float = 0.01  # k_dj, s
    filter_n: float = 200.0  # N, rad/s (paper)
    eps1: float = 0.2e-3  # m (paper)
    eps2: float = 0.8e-3  # m (paper)
    velocity_feed_forward: bool = True
    lag_lead: float = 0.0081  # s, the speed loop's phase lag time (seed 000 Sect. 5.2.1)


def speed_gain_scale(unit: DriveUnit, gains: DoubleLoopGains) -> float:
    """K_u = 1 / |k_pi (1 + k_vi / (j w_c)) G_v(j w_c)|: the scale that puts the speed loop's
    open-loop crossover at the paper's w_c (seed 000 Sect. 5.2.1)."""
    s = 1j * gains.crossover
    open_loop = gains.speed_kp_paper * (1.0 + gains.speed_ki / s) * unit.speed_transfer(s)
    return 1.0 / abs(open_loop)


def speed_loop_margin(unit: DriveUnit, gains: DoubleLoopGains) -> tuple[float, float]:
    """(crossover rad/s, phase margin deg) of the scaled speed loop, Eqs. (36)-(37)."""
    kp = gains.speed_kp_paper * speed_gain_scale(unit, gains)
    w = np.logspace(-1, 4, 20001)
    open_loop = kp * (1.0 + gains.speed_ki / (1j * w)) * unit.speed_transfer(1j * w)
    i = int(np.argmin(np.abs(np.abs(open_loop) - 1.0)))
    return float(w[i]), float(180.0 + np.degrees(np.angle(open_loop[i])))


def position_loop_margin(unit: DriveUnit, gains: DoubleLoopGains) -> tuple[float, float]:
    """(crossover rad/s, phase margin deg) of the position loop, Eq. (38) with f(e) = 1,
    around the closed speed loop (linear model, no saturation)."""
    kp = gains.speed_kp_paper * speed_gain_scale(unit, gains)
    s = 1j * np.logspace(-1, 4, 20001)
    speed_open = kp * (1.0 + gains.speed_ki / s) * unit.speed_transfer(s)
    speed_closed = speed_open / (1.0 + speed_open)
    pid = gains.position_kp * (1.0 + gains.position_ki / s
                               + gains.position_kd * s / (s / gains.filter_n + 1.0))
    open_loop = pid * speed_closed / s
    i = int(np.argmin(np.abs(np.abs(open_loop) - 1.0)))
    phase = float(np.degrees(np.angle(open_loop[i])))
    return float(s[i].imag), (phase + 180.0) % 360.0


def no_load_cable_speed(unit: DriveUnit) -> float:
    """The steady cable speed at full voltage and no load, m/s: K_s U_0 / (C_e + R_a B_m /
    C_m), the steady state of seed 000 Eqs. (27)-(30) (0.71 m/s for Table 2)."""
    return unit.screw_ratio * unit.voltage / (
        unit.emf_constant + unit.resistance * unit.damping / unit.torque_constant)


def stall_force(unit: DriveUnit) -> float:
    """The cable force the drive holds at standstill and full voltage, N: C_m U_0 / (R_a
    K_s), Eqs. (27)-(30) with w = 0 (6.5 kN for Table 2)."""
    return unit.torque_constant * unit.voltage / (unit.resistance * unit.screw_ratio)


def check_drive_carries(unit: DriveUnit, robot_name: str, max_speed: float,
                        max_tension: float) -> None:
    """Refuse, in one line, a drive that cannot carry the robot: its no-load cable speed
    must reach the rig's cable ``max_speed`` (m/s, the setpoint stream's bound, which the
    limiter plans up to) and its stall force the largest tension (N). Necessary, not
    sufficient: near both limits at once the speed falls with the load."""
    speed, force = no_load_cable_speed(unit), stall_force(unit)
    if not math.isfinite(max_speed):
        raise ValueError(
            f"drive double-loop: {robot_name} declares no cable_defaults.max_speed, so its "
            f"cables may be commanded faster than the {speed:.2f} m/s seed 000's motor and "
            f"ball screw reach: declare it, or use --drive servo or robust-pid")
    if speed < max_speed:
        raise ValueError(
            f"drive double-loop: seed 000's motor and ball screw reach {speed:.2f} m/s of "
            f"cable speed, {robot_name}'s cables may be commanded {max_speed:g} m/s "
            f"(cable_defaults.max_speed): use --drive servo or robust-pid")
    if force < max_tension:
        raise ValueError(
            f"drive double-loop: seed 000's motor and ball screw hold {force:.0f} N at "
            f"stall, {robot_name}'s cables carry up to {max_tension:g} N: use --drive "
            f"servo or robust-pid")


def integral_separation(e: float, eps1: float, eps2: float) -> float:
    """f(e) of seed 000 Eq. (39): 1 for |e| <= eps1, linear down to 0 at eps1 + eps2."""
    a = abs(e)
    if a <= eps1:
        return 1.0
    if a <= eps1 + eps2:
        return (eps2 - a + eps1) / eps2
    return 0.0


class DoubleLoopWinch(_Bank):
    """Per-cable DC motor + ball screw under the speed / position double loop (seed 000
    Sect. 5, Eqs. (27)-(39); module docstring).

    Parameters
    ----------
    initial : sequence (m,), rest lengths, m.
    dt : float, update period, s.
    tensions : sequence (m,), tensions held at rest, N (zeros by default).
    unit : DriveUnit, the motor and screw (Table 2 by default).
    gains : DoubleLoopGains.
    """

    drive_code = pk.DOUBLE_LOOP

    def __init__(self, initial: Sequence[float], dt: float,
                 tensions: Sequence[float] | None = None, unit: DriveUnit | None = None,
                 gains: DoubleLoopGains | None = None) -> None:
        self.unit = unit or DriveUnit()
        self.gains = gains or DoubleLoopGains()
        u, g = self.unit, self.gains
        self.dt = h = float(dt)
        self.speed_kp = g.speed_kp_paper * speed_gain_scale(u, g)
        # motor state x = [i, w], inputs [u, F]: L di/dt = u - R i - Ce w,
        # J dw/dt = Cm i - B w + Ks F
        a = np.array([[-u.resistance / u.inductance, -u.emf_constant / u.inductance],
                      [u.torque_constant / u.inertia, -u.damping / u.inertia]])
        b = np.array([[1.0 / u.inductance, 0.0], [0.0, u.screw_ratio / u.inertia]])
        big = np.zeros((4, 4))
        big[:2, :2], big[:2, 2:] = a * h, b * h
        e = expm(big)
        ff = 1.0 if g.velocity_feed_forward else 0.0
        self.par = np.zeros(pk.PAR_SIZE)  # the order pk._double_loop reads them in
        self.par[:22] = [h, u.screw_ratio, g.filter_n, 1.0 / (1.0 + h * g.filter_n),
                         g.position_kp, g.position_ki, g.position_kd, g.eps1, g.eps2,
                         self.speed_kp, g.speed_ki, u.voltage, ff, ff * g.lag_lead / h,
                         *e[:2, :2].ravel(), e[0, 2], e[0, 3], e[1, 2], e[1, 3]]
        n = len(initial)
        self.ws = np.zeros((n, pk.WS_COLUMNS))
        self.reset(initial, tensions if tensions is not None else [0.0] * n)
        pk.drive_update(self.drive_code, self.ws.copy(), self.par)  # compile/load now

    @property
    def current(self) -> list[float]:
        """Armature currents i, A."""
        return self._column(pk.CUR)

    @property
    def speed(self) -> list[float]:
        """Motor speeds w, rad/s (positive paying out)."""
        return self._column(pk.SPD)

    @property
    def voltage(self) -> list[float]:
        """Armature voltages u, V."""
        return self._column(pk.VOLT)

    def reset(self, lengths: Sequence[float], tensions: Sequence[float]) -> None:
        """At rest at ``lengths`` (m) holding ``tensions`` (N): w = 0, C_m i = -K_s F,
        u = R_a i, the speed integral carrying u."""
        u, g = self.unit, self.gains
        ws = self.ws
        ws[:] = 0.0
        ws[:, pk.X] = lengths
        ws[:, pk.TENSION] = tensions
        ws[:, pk.CUR] = [-u.screw_ratio * float(f) / u.torque_constant for f in tensions]
        ws[:, pk.VOLT] = [u.resistance * i for i in ws[:, pk.CUR].tolist()]
        ws[:, pk.IV] = [v / (self.speed_kp * g.speed_ki) for v in ws[:, pk.VOLT].tolist()]

    def step(self, cmd_lengths: Sequence[float], cmd_velocities: Sequence[float],
             tensions: Sequence[float]) -> None:
        """One period: position loop -> speed loop -> motor, for every cable, loaded by
        the cable ``tensions`` (N)."""
        self._command(cmd_lengths, cmd_velocities, tensions)
        pk.drive_update(self.drive_code, self.ws, self.par)


def make_drive(name: str, lengths: Sequence[float], dt: float,
               tensions: Sequence[float]) -> ServoWinch | DoubleLoopWinch:
    """The winch bank ``name`` ("servo" or "double-loop") at rest at ``lengths``."""
    if name == "servo":
        return ServoWinch(lengths, dt)
    if name == "double-loop":
        return DoubleLoopWinch(lengths, dt, tensions)
    raise ValueError(f"drive: unknown winch model {name!r} (expected one of "
                     f"{', '.join(DRIVES)})")


def step_response(drive: ServoWinch | DoubleLoopWinch, step: float, seconds: float,
                  tension: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Drive one cable (others held) by a length step ``step`` (m) under a constant
    ``tension`` (N); returns (t s, L0 - L0(0) m)."""
    n = len(drive.lengths)
    start = list(drive.lengths)
    cmd = list(start)
    cmd[0] += step
    zeros = [0.0] * n
    load = [tension] * n
    steps = round(seconds / drive.dt)
    out = np.empty(steps)
    for k in range(steps):
        drive.step(cmd, zeros, load)
        out[k] = drive.lengths[0] - start[0]
    return drive.dt * np.arange(1, steps + 1), out


def overshoot_and_settling(t: np.ndarray, y: np.ndarray, final: float,
                           band: float = 0.02) -> tuple[float, float]:
    """Overshoot (fraction of ``final``) and settling time (s) into +-``band`` of it."""
    r = y / final
    outside = np.nonzero(np.abs(r - 1.0) > band)[0]
    settling = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < t.size else (
        0.0 if not outside.size else math.inf)
    return float(max(r.max() - 1.0, 0.0)), settling
