"""Cueing algorithms (classical washout, direct pose mapping), profiles and discretisation.

Numbers, not smoke: step responses against the closed form, tilt angles against asin(f/g),
sign sense against DESIGN.md, and the same motion at 60, 250 and 1000 Hz.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import cont2discrete, dlsim, impulse, tf2ss

from cdpr.robot import Robot
from cdpr.rotation import angular_rates_from_rpy_rates, matrix_from_rpy, quaternion_from_matrix
from washout.classical import translational_filter
from washout.cueing import (
    SCALE_LIMIT,
    TILT_RATE,
    Cueing,
    make_cueing,
)
from washout.filters import LtiFilter, second_order_high_pass
from washout.messages import GRAVITY, VehicleState
from washout.profile import (
    Profile,
    ProfileError,
    load_profile,
    parse_profile,
    profile_data,
    shipped_profiles,
)

G = GRAVITY
ALGORITHMS = ("classical", "pose")
PROFILES = ("default", "gentle", "sport")


def _state(t: float, f: tuple[float, float, float] = (0.0, 0.0, G),
           w: tuple[float, float, float] = (0.0, 0.0, 0.0), **kw: object) -> VehicleState:
    return VehicleState(t_recv=t, specific_force=np.array(f, dtype=float),
                        angular_velocity=np.array(w, dtype=float), **kw)  # type: ignore[arg-type]


def _profile(**tables: dict[str, object]) -> Profile:
    """The default profile with some keys replaced (table -> {key: value})."""
    data = profile_data("default")
    for table, values in tables.items():
        data[table].update(values)
    return parse_profile(data, source="test")


# --------------------------------------------------------------------------- at rest


def _internal_state(cue: Cueing) -> np.ndarray:
    """Every filter state and tracker variable of a cueing object, flattened."""
    parts = [np.asarray(v, dtype=float).ravel() for v in vars(cue).values()
             if isinstance(v, list) and v and isinstance(v[0], float)]
    parts += [v._z for v in vars(cue).values() if isinstance(v, LtiFilter)]
    parts += [v for k, v in vars(cue).items() if k == "_tracker"]  # the tilt tracker's array
    parts += [np.array([v]) for k, v in vars(cue).items()
              if k in ("_yaw_rel", "_z_rel") and isinstance(v, float)]
    return np.concatenate(parts)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_vehicle_at_rest_keeps_platform_at_home(vrms8: Robot, algorithm: str,
                                                profile: str) -> None:
    """A vehicle at rest at 1 kHz: home within 1e-6 on every axis at every tick.

    The default profile runs the full 60 s. The others run 5 s and then show that every
    internal state is still *exactly* zero (gravity cancels exactly, 9.81 - 9.81 = 0): the
    step is deterministic, so the remaining 55 s repeat the same ticks bit for bit; this
    keeps the test file fast.
    """
    cue = make_cueing(algorithm, vrms8, profile)
    home = vrms8.home_pose
    dt = 1e-3
    n = 60_000 if profile == "default" else 5_000
    rest = VehicleState.at_rest(0.0)
    targets = [cue.step(rest, dt) for _ in range(n)]  # checked below, every tick
    pose = np.array([np.concatenate([tg.position, tg.rpy]) for tg in targets])
    rates = np.array([np.concatenate([tg.velocity, tg.angular_velocity, tg.acceleration,
                                      tg.angular_acceleration]) for tg in targets])
    assert np.max(np.abs(pose - home)) <= 1e-6
    assert np.max(np.abs(rates)) <= 1e-6
    assert not any(tg.limited for tg in targets)
    assert targets[-1].t == pytest.approx((n - 1) * dt)
    state = _internal_state(cue)
    assert state.size >= 20
    assert np.all(state == 0.0)


# --------------------------------------------------------------------------- classical


def _surge_run(cue: Cueing, accel: tuple[float, float, float], duration: float,
               dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray, list]:
    """Rest at t = 0, then a constant specific force (accel + gravity) from the first tick."""
    cue.step(VehicleState.at_rest(0.0), dt)
    f = (accel[0], accel[1], G + accel[2])
    n = round(duration / dt)
    t = np.arange(1, n + 1) * dt
    targets = [cue.step(_state(tk, f), dt) for tk in t]
    return t, np.array([tg.pose for tg in targets]), targets


def test_translational_step_matches_closed_form(vrms8: Robot) -> None:
    """1 m/s^2 surge, omega_n 2.5, zeta 1, omega_b 0.25, no tilt: X = 1/((s+2.5)^2 (s+0.25))."""
    prof = _profile(translational={"scale": [1.0] * 3, "limit": [math.inf] * 3,
                                   "omega_n": [2.5] * 3, "zeta": [1.0] * 3,
                                   "omega_b": [0.25] * 3, "smoothing_time_constant": 0.0},
                    tilt={"enabled": False})
    t, pose, targets = _surge_run(make_cueing("classical", vrms8, prof), (1.0, 0.0, 0.0), 32.0)
    x = pose[:, 0] - vrms8.home_pose[0]
    k = int(np.argmax(x))
    assert x[k] == pytest.approx(0.116, rel=0.02)
    assert x[k] == pytest.approx(0.11577, rel=1e-3)  # the closed form, to 0.1 %
    assert t[k] == pytest.approx(1.607, abs=0.05)
    assert np.max(np.abs(x[t >= 30.0])) < 5e-3
    # the whole curve is the impulse response of 1 / den (FOH is exact here but for the
    # first ramp of 1 ms)
    den = np.polymul(np.polymul([1.0, 2.5], [1.0, 2.5]), [1.0, 0.25])
    _, x_ref = impulse(([1.0], den), T=t)
    assert np.max(np.abs(x - x_ref)) < 1e-3 * x_ref.max()
    # consistent derivatives: velocity and acceleration outputs match differences
    v = np.array([tg.velocity[0] for tg in targets])
    a = np.array([tg.acceleration[0] for tg in targets])
    assert np.max(np.abs(np.gradient(x, t)[5:-5] - v[5:-5])) < 1e-4
    assert np.max(np.abs(np.gradient(v, t)[5:-5] - a[5:-5])) < 2e-3
    # no other axis moves, no tilt
    assert np.max(np.abs(pose[:, 1:] - vrms8.home_pose[1:])) < 1e-12


def test_sustained_surge_tilts_nose_up_under_the_rate_limit(vrms8: Robot) -> None:
    """1 m/s^2 surge: pitch -> asin(-1/9.81) = -5.85 deg (nose up), |rate| <= 3 deg/s."""
    prof = _profile(translational={"scale": [1.0] * 3, "limit": [math.inf] * 3})
    dt = 1e-3
    t, pose, targets = _surge_run(make_cueing("classical", vrms8, prof), (1.0, 0.0, 0.0),
                                  12.0, dt)
    pitch = np.degrees(pose[:, 4])
    assert pitch[-1] == pytest.approx(-math.degrees(math.asin(1.0 / G)), abs=0.01)
    assert pitch[-1] == pytest.approx(-5.85, abs=0.005)
    rate = np.degrees([tg.angular_velocity[1] for tg in targets])
    assert np.max(np.abs(rate)) <= 3.0 + 1e-9
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], pitch])) / dt)) <= 3.0 + 1e-6
    accel = np.degrees([tg.angular_acceleration[1] for tg in targets])
    assert np.max(np.abs(accel)) <= 8.0 + 1e-9
    assert any(TILT_RATE in tg.limited for tg in targets)  # the ramp runs at the limit
    # the ramp: 5.85 deg at <= 3 deg/s takes at least 1.95 s
    assert t[np.argmax(pitch < -5.8)] > 1.95
    assert np.max(np.abs(pose[:, 3])) < 1e-12  # no roll


@pytest.mark.parametrize(("accel", "axis", "sign"), [
    ((-3.0, 0.0, 0.0), 4, +1.0),  # braking: nose down = positive pitch
    ((0.0, 2.0, 0.0), 3, +1.0),  # left turn (f_y > 0): right side down = positive roll
    ((0.0, -2.0, 0.0), 3, -1.0),  # right turn
])
def test_tilt_sign_sense_matches_design(vrms8: Robot, accel: tuple[float, float, float],
                                        axis: int, sign: float) -> None:
    """Steady tilt: f_x = -g sin(pitch), f_y = +g sin(roll); the platform feels the cue."""
    prof = _profile(translational={"scale": [1.0] * 3, "limit": [math.inf] * 3})
    _, pose, _ = _surge_run(make_cueing("classical", vrms8, prof), accel, 16.0, dt=5e-3)
    angle = pose[-1, axis]
    mag = math.hypot(accel[0], accel[1])
    assert angle == pytest.approx(sign * math.asin(mag / G), abs=1e-4)
    # DESIGN.md: a platform rotated by R feels R^T (0, 0, g); that is the sustained cue
    felt = matrix_from_rpy(pose[-1, 3:]).T @ np.array([0.0, 0.0, G])
    assert felt[:2] == pytest.approx(np.array(accel[:2]), abs=1e-3)


def test_tilt_clip_and_soft_limit_are_reported(vrms8: Robot) -> None:
    """Hard braking (9 m/s^2): the soft limit acts; tilt stops at the profile's max."""
    prof = load_profile("default")
    _, pose, targets = _surge_run(make_cueing("classical", vrms8, prof), (-9.0, 0.0, 0.0),
                                  20.0, dt=5e-3)
    assert SCALE_LIMIT in targets[0].limited
    lim = prof.translational.limit[0]
    expected = math.asin(lim * math.tanh(prof.translational.scale[0] * 9.0 / lim) / G)
    assert pose[-1, 4] == pytest.approx(min(expected, prof.tilt.max_angle), abs=1e-4)


# --------------------------------------------------------------------------- drive signal


def _drive(t: np.ndarray) -> dict[str, np.ndarray]:
    """A smooth drive: accelerate, brake, corners with yaw and roll, bumps, a hill."""
    def bump(t0: float, width: float) -> np.ndarray:  # smooth pulse, 0..1..0
        x = np.clip((t - t0) / width, 0.0, 1.0)
        return np.sin(np.pi * x) ** 2

    fx = 3.0 * bump(0.5, 4.0) - 7.0 * bump(5.0, 2.5) + 2.0 * bump(9.0, 5.0) \
        - 5.0 * bump(15.0, 3.0) + 0.4 * np.sin(2 * np.pi * 1.3 * t)
    fy = 6.0 * bump(2.0, 4.0) - 7.0 * bump(7.0, 3.0) + 5.0 * bump(11.0, 4.0) \
        - 4.0 * bump(16.0, 3.0)
    fz = G + 0.8 * np.sin(2 * np.pi * 2.1 * t) * bump(8.0, 10.0)
    yaw_rate = 0.5 * bump(2.0, 4.0) - 0.6 * bump(7.0, 3.0) + 0.45 * bump(11.0, 4.0) \
        - 0.4 * bump(16.0, 3.0)
    # heading: integral of yaw_rate (numerically, on a fine grid, then sampled)
    fine = np.linspace(0.0, float(t[-1]) + 1.0, 200_001)
    yr_f = np.interp(fine, t, yaw_rate) if t.size > 1 else fine * 0
    heading = np.interp(t, fine, np.concatenate([[0.0], np.cumsum(
        0.5 * (yr_f[1:] + yr_f[:-1]) * np.diff(fine))])) + 3.0  # crosses +pi
    roll = -0.03 * fy / G * 10 / 3
    pitch = 0.02 * np.sin(2 * np.pi * 0.05 * t)
    roll_rate = np.gradient(roll, t)
    pitch_rate = 0.02 * 2 * np.pi * 0.05 * np.cos(2 * np.pi * 0.05 * t)
    z = 5.0 * np.sin(2 * np.pi * 0.02 * t) + 0.05 * np.sin(2 * np.pi * 1.7 * t)
    vy = 0.5 * bump(7.0, 3.0) - 0.3 * bump(11.0, 4.0)
    return {"f": np.stack([fx, fy, fz], axis=1),
            "w": np.stack([roll_rate, pitch_rate, yaw_rate], axis=1),
            "rpy": np.stack([roll, pitch, np.angle(np.exp(1j * heading))], axis=1),
            "z": z, "vy": vy}


def _run_drive(cue: Cueing, rate: float, duration: float = 20.0) -> tuple[np.ndarray,
                                                                          np.ndarray]:
    n = round(duration * rate)
    t = np.arange(n + 1) / rate
    # angular rates as analytic functions need the fine grid: sample them at 1 kHz and
    # interpolate, the same underlying signal for every rate
    t_fine = np.arange(round(duration * 1000) + 1) / 1000.0
    sig = _drive(t_fine)
    f = np.stack([np.interp(t, t_fine, sig["f"][:, i]) for i in range(3)], axis=1)
    w = np.stack([np.interp(t, t_fine, sig["w"][:, i]) for i in range(3)], axis=1)
    rpy = np.stack([np.interp(t, t_fine, sig["rpy"][:, i]) for i in range(2)]
                   + [np.angle(np.exp(1j * np.interp(t, t_fine, np.unwrap(sig["rpy"][:, 2]))))],
                   axis=1)
    z = np.interp(t, t_fine, sig["z"])
    vy = np.interp(t, t_fine, sig["vy"])
    poses = np.empty((n + 1, 6))
    dt = 1.0 / rate
    for k in range(n + 1):
        st = _state(t[k], f[k], w[k], rpy=rpy[k], position=np.array([0.0, 0.0, z[k]]),
                    velocity=np.array([10.0, vy[k], 0.0]))
        poses[k] = cue.step(st, dt).pose
    return t, poses


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_same_motion_at_60_250_1000_hz(vrms8: Robot, algorithm: str) -> None:
    """The same drive sampled at 60, 250 and 1000 Hz: within 1 % of each axis' range."""
    runs = {rate: _run_drive(make_cueing(algorithm, vrms8, "default"), rate)
            for rate in (60.0, 250.0, 1000.0)}
    common = np.arange(0.0, 20.0 + 1e-9, 0.1)  # on every grid: k/60, k/250, k/1000
    ref_t, ref = runs[1000.0]
    idx_ref = np.rint(common * 1000.0).astype(int)
    span = np.ptp(ref, axis=0)
    moving = span > 1e-6
    assert moving.sum() >= (5 if algorithm == "classical" else 4)
    for rate in (60.0, 250.0):
        t, poses = runs[rate]
        idx = np.rint(common * rate).astype(int)
        assert np.allclose(t[idx], ref_t[idx_ref], atol=1e-9)
        err = np.max(np.abs(poses[idx] - ref[idx_ref]), axis=0)
        assert np.all(err[moving] <= 0.01 * span[moving]), (rate, err / np.maximum(span, 1e-12))


# --------------------------------------------------------------------------- pose mapping


def test_pose_mapping_direct_angles_heave_yaw_and_missing_inputs(vrms8: Robot) -> None:
    prof = load_profile("default")
    pp = prof.pose
    cue = make_cueing("pose", vrms8, prof)
    dt = 4e-3
    # a steady left turn at 0.5 rad/s crossing +-pi, banked 0.1 rad, level road: yaw rises
    # and washes out, roll settles at roll_scale * 0.1 (smoothing has unit gain)
    yaw0 = 3.0
    ys, rolls = [], []
    for k in range(round(30.0 / dt)):
        t = k * dt
        yaw = math.remainder(yaw0 + 0.5 * t, 2 * math.pi)
        tg = cue.step(_state(t, rpy=np.array([0.1, 0.0, yaw]),
                             position=np.array([0.0, 0.0, 2.0])), dt)
        ys.append(tg.rpy[2])
        rolls.append(tg.rpy[0])
    ys_a = np.array(ys)
    assert ys_a.max() > math.radians(3.0)  # the onset of the turn is cued to the left
    assert ys_a.max() < pp.yaw_limit + 1e-9
    assert abs(ys_a[-1]) < 1e-3  # washed out, no jump at the +-pi crossing
    assert np.max(np.abs(np.diff(ys_a))) < 1e-3
    assert rolls[-1] == pytest.approx(pp.roll_limit * math.tanh(pp.roll_scale * 0.1
                                                                / pp.roll_limit), rel=1e-6)
    # the game stops sending rpy: those axes go neutral, smoothly (roll and pitch within
    # the smoothing, the held heading through the yaw high-pass)
    rpy_missing = []
    for k in range(round(20.0 / dt)):
        rpy_missing.append(cue.step(_state(30.0 + k * dt), dt).rpy)
    r_m = np.array(rpy_missing)
    assert np.max(np.abs(r_m[round(2.0 / dt):, :2])) < 1e-4
    assert np.max(np.abs(np.diff(r_m[:, 2]))) < 1e-3
    assert abs(r_m[-1, 2]) < 2e-3
    # heave: a 0.2 m step in height is cued up, then the reference catches up
    cue.reset()
    zs = []
    for k in range(round(20.0 / dt)):
        z = 0.0 if k < 10 else 0.2
        zs.append(cue.step(_state(k * dt, position=np.array([0.0, 0.0, z])), dt).position[2])
    dz = np.array(zs) - vrms8.home_pose[2]
    assert 0.01 < dz.max() <= pp.heave_limit
    assert abs(dz[-1]) < 1e-3
    # braking pitches nose-down (positive pitch), as in DESIGN.md
    cue.reset()
    for k in range(round(5.0 / dt)):
        tg = cue.step(_state(k * dt, f=(-5.0, 0.0, G), rpy=np.zeros(3)), dt)
    cue_pitch = pp.acceleration_pitch_gain * math.asin(5.0 / G)
    assert tg.rpy[1] == pytest.approx(pp.pitch_limit * math.tanh(cue_pitch / pp.pitch_limit),
                                      rel=1e-6)
    assert tg.rpy[1] > 0.0


# --------------------------------------------------------------------------- targets


def test_target_orientation_and_rates_are_consistent(vrms8: Robot) -> None:
    """Quaternion = the rpy's rotation; angular velocity = d/dt of the rotation (F_b)."""
    cue = make_cueing("classical", vrms8, "sport")
    t, _ = np.arange(0, 6, 1e-3), None
    sig = _drive(t)
    prev = None
    for k in range(t.size):
        tg = cue.step(_state(t[k], sig["f"][k], sig["w"][k]), 1e-3)
        R = matrix_from_rpy(tg.rpy)
        q = quaternion_from_matrix(R)
        assert tg.quaternion == pytest.approx(q, abs=1e-12)
        if prev is not None and k % 500 == 0:
            # skew(omega) ~ (R - R_prev) R^T / dt; the tilt tracker integrates
            # semi-implicitly (angle from the new rate), so the difference sits between the
            # two rates: tolerance = max tilt acceleration x dt
            W = (R - matrix_from_rpy(prev.rpy)) @ R.T / 1e-3
            omega_fd = np.array([W[2, 1], W[0, 2], W[1, 0]])
            mid = 0.5 * (tg.angular_velocity + prev.angular_velocity)
            tol = 1e-5 + load_profile("sport").tilt.acceleration_limit * 1e-3
            assert omega_fd == pytest.approx(mid, abs=tol)
        prev = tg


def test_angular_acceleration_is_the_derivative_of_angular_velocity() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        rpy, rate, acc = rng.normal(size=3) * 0.5, rng.normal(size=3), rng.normal(size=3)
        h = 1e-6
        w0, a0 = angular_rates_from_rpy_rates(tuple(rpy), tuple(rate), tuple(acc))
        w1, _ = angular_rates_from_rpy_rates(tuple(rpy + h * rate), tuple(rate + h * acc),
                                             tuple(acc))
        assert (w1 - w0) / h == pytest.approx(a0, abs=1e-4)


# --------------------------------------------------------------------------- filters


def test_foh_filter_matches_scipy_foh_and_handles_changing_dt() -> None:
    num, den = second_order_high_pass(2.0, 0.7)
    filt = LtiFilter.from_transfer_functions([num], den)
    dt = 0.01
    t = np.arange(0, 5, dt)
    u = np.sin(3 * t) + 0.3 * t
    y = [filt.step([uk], dt)[0] for uk in u]
    # scipy's own FOH (transformed state): the same outputs
    sysd = cont2discrete(tf2ss(num, den), dt, method="foh")
    _, y_ref, _ = dlsim((*sysd[:4], dt), u)
    assert np.max(np.abs(np.array(y) - y_ref[:, 0])) < 1e-10
    # a ramp input through s / (s + 1) with dt changing every step: no transient,
    # y = 1 - exp(-t) exactly (FOH is exact for piecewise-linear inputs)
    hp = LtiFilter.from_transfer_functions([[1.0, 0.0]], [1.0, 1.0])
    tk = 0.0
    for k in range(400):
        step = (0.001, 0.004, 0.0167, 0.002)[k % 4]
        tk += step
        yk = hp.step([tk], step)[0]
        assert yk == pytest.approx(1.0 - math.exp(-tk), abs=1e-9)
    assert len(hp._cache) == 4  # one matrix per distinct dt


def test_translational_filter_outputs_are_integrals() -> None:
    """Outputs position, velocity, acceleration of W(s) = s^3/((s^2+2 z w s+w^2)(s+wb))."""
    filt = translational_filter(2.5, 1.0, 0.25)
    assert filt.n_outputs == 3
    filt.initialize([1.0], steady=True)  # steady for a constant input: all outputs zero
    assert filt.step([1.0], 1e-3) == pytest.approx(np.zeros(3), abs=1e-12)


# --------------------------------------------------------------------------- profiles


def test_all_shipped_profiles_load_with_sane_values() -> None:
    assert set(PROFILES) <= set(shipped_profiles())
    for name in PROFILES:
        prof = load_profile(name)
        assert prof.name == name
        assert prof.tilt.rate_limit <= math.radians(4.0)
        assert 0.0 < prof.tilt.max_angle < math.radians(40.0)
        assert all(w > 0 for w in prof.translational.omega_n)
        assert prof.head.offset[2] > 0.5
    gentle, default, sport = (load_profile(n) for n in ("gentle", "default", "sport"))
    assert gentle.translational.scale[0] < default.translational.scale[0] \
        < sport.translational.scale[0]


@pytest.mark.parametrize(("table", "key", "value", "reason"), [
    ("translational", "zeta", "one", "list of 3 numbers"),
    ("tilt", "rate_limit_deg_s", None, "missing"),
    ("translational", "omega_n", [-1.0, 2.5, 4.0], "must be > 0"),
    ("rotational", "omega_nn", [1.0, 1.0, 1.0], "unknown key"),
    ("tilt", "enabled", 1, "true or false"),
    ("pose", "smoothing", math.inf, "finite"),
    ("head", "offset", [0.0, 0.0], "list of 3"),
])
def test_bad_profile_names_the_key(table: str, key: str, value: object, reason: str) -> None:
    data = profile_data("default")
    if value is None:
        del data[table][key]
    else:
        data[table][key] = value
    with pytest.raises(ProfileError) as err:
        parse_profile(data, source="bad.toml")
    assert err.value.key == f"{table}.{key}"
    assert reason in str(err.value)
    assert str(err.value).startswith("bad.toml: ")


def test_bad_profile_file_names_file_and_key(tmp_path: Path) -> None:
    text = (Path(__file__).parents[1] / "washout" / "profiles" / "gentle.toml").read_text()
    bad = tmp_path / "mine.toml"
    bad.write_text(text.replace("[tilt]", "[tilt]\nwobble = 2.0", 1))
    with pytest.raises(ProfileError, match=r"mine\.toml: tilt\.wobble: unknown key"):
        load_profile(bad)
    with pytest.raises(ProfileError, match="no such profile"):
        load_profile("nonexistent")
    with pytest.raises(ValueError, match="unknown cueing algorithm"):
        make_cueing("nonsense")


# --------------------------------------------------------------------------- variable dt


def _zoh_reference(f: LtiFilter, dt: float) -> np.ndarray:
    """The step matrix as the first version built it: cont2discrete of the augmented model."""
    n, m = f.n_states, f.n_inputs
    Aa = np.zeros((n + m, n + m))
    Aa[:n, :n], Aa[:n, n:] = f.A, f.B
    Ba = np.zeros((n + m, m))
    Ba[n:] = np.eye(m)
    Ad, Bd, *_ = cont2discrete((Aa, Ba, np.zeros((1, n + m)), np.zeros((1, m))), dt,
                               method="zoh")
    G1 = Bd[:n] / dt
    step = np.hstack([Ad[:n, :n], Ad[:n, n:] - G1, G1])
    out = f.C @ step
    out[:, n + m:] += f.D
    return np.vstack([step, out])


def test_discretisation_from_powers_of_two_matches_cont2discrete() -> None:
    """M(dt) composed from expm(X 2^j us) equals the direct ZOH of the augmented model to
    ~1e-13 relative, for dt from 1 us to beyond the composed range (direct expm)."""
    f = translational_filter(2.0, 1.0, 0.5, 0.02)
    n, m = f.n_states, f.n_inputs
    for us in (1, 250, 999, 1000, 1001, 16667, 100_000, 2_000_000):
        M = f.discrete(us * 1e-6)
        ref = _zoh_reference(f, us * 1e-6)
        got = np.vstack([M[:n], M[n + 2 * m:]])  # without the u[k+1] -> u[k] copy rows
        assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref)), us
        np.testing.assert_array_equal(M[n:n + m, n + m:], np.eye(m))


def test_jittery_dt_keeps_the_cache_bounded_and_equals_fixed_filters() -> None:
    """A loop with ticks 0.25-1 ms apart: every dt stays cached (no re-sampling once seen),
    the cache never exceeds CACHE_SIZE, and the output equals that of a filter whose cache
    is cleared every 100 steps (the LRU bookkeeping never hands out another dt's matrix)."""
    from washout import filters

    f = translational_filter(2.0, 1.0, 0.5, 0.02)
    rng = np.random.default_rng(2)
    dts = np.round(rng.uniform(0.25e-3, 1e-3, 3000), 6)
    u = np.sin(np.cumsum(dts) * 7.0)
    ref = translational_filter(2.0, 1.0, 0.5, 0.02)
    for k, (dt, uk) in enumerate(zip(dts, u, strict=True)):
        y = f.step([uk], dt).copy()
        if k % 100 == 0:  # a fresh cache each time: the same numbers
            ref._cache.clear()
            ref._last_key = None
        y_ref = ref.step([uk], dt)
        np.testing.assert_allclose(y, y_ref, rtol=1e-12, atol=1e-15)
        assert len(f._cache) <= filters.CACHE_SIZE
    assert len(f._cache) == len(set(np.round(dts / 1e-6).astype(int)))  # all kept
    # far more distinct steps than the cache holds: bounded, the most recent kept
    for us in range(1, 3 * filters.CACHE_SIZE):
        f.step([0.0], 1e-3 + us * 1e-6)
    assert len(f._cache) == filters.CACHE_SIZE
    assert round((1e-3 + (3 * filters.CACHE_SIZE - 1) * 1e-6) / 1e-6) in f._cache
