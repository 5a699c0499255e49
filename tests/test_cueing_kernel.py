"""The classical washout's compiled step against numpy references of its parts.

The kernel (washout.classical.classical_step) replaces the per-step maths of the filters,
the head-point inputs, the soft limit and the target composition; these tests check each
of them, over random dt sequences, against the plain-numpy forms: ``M(dt) z`` for the FOH
step (LtiFilter.discrete), the rigid-body transfer with np.cross and np.tanh, and cdpr's
rotation functions for the target's quaternion and angular rates.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpr.robot import Robot
from cdpr.rotation import angular_rates_from_rpy_rates, matrix_from_rpy, quaternion_from_rpy
from washout import classical, filters
from washout.classical import ClassicalWashout
from washout.cueing import SCALE_LIMIT, SOFT_LIMIT_KNEE, TILT_ACCELERATION, TILT_CLIP, TILT_RATE
from washout.messages import GRAVITY, VehicleState
from washout.profile import load_profile

_DTS = st.lists(st.sampled_from([1, 250, 500, 999, 1000, 1001, 4000, 16667, 100_000])
                | st.integers(1, 20_000), min_size=5, max_size=40)


def _state(t: float, f: np.ndarray, w: np.ndarray) -> VehicleState:
    return VehicleState(t_recv=t, specific_force=f, angular_velocity=w)


def _same_filter(filt: filters.LtiFilter) -> filters.LtiFilter:
    """A new filter of the same model in the same state."""
    twin = filters.LtiFilter(filt.A, filt.B, filt.C, filt.D)
    twin._buf[:] = filt._buf
    return twin


def _inputs_reference(cue: ClassicalWashout, f: np.ndarray, w: np.ndarray,
                      wd: np.ndarray) -> np.ndarray:
    """f + w' x r + w x (w x r) - g e_z and w, each soft-limited L tanh(k x / L) (numpy)."""
    prof = cue.profile
    r = np.array(prof.head.offset, dtype=float)
    fh = f + np.cross(wd, r) + np.cross(w, np.cross(w, r)) - np.array([0.0, 0.0, GRAVITY])
    x = np.concatenate([fh, w])
    k = np.array([*prof.translational.scale, *prof.rotational.scale], dtype=float)
    lim = np.array([*prof.translational.limit, *prof.rotational.limit], dtype=float)
    s = k * x
    with np.errstate(invalid="ignore"):
        return np.where(np.isinf(lim), s, lim * np.tanh(s / lim))


@settings(max_examples=25, deadline=None)
@given(dts=_DTS, seed=st.integers(0, 2**31 - 1), profile=st.sampled_from(["default", "sport"]))
def test_kernel_step_equals_ltifilter_steps_over_random_dt(vrms8: Robot, dts: list[int],
                                                           seed: int, profile: str) -> None:
    """Each step of the kernel: the filter buffers equal LtiFilter.step (and M(dt) z in
    numpy) fed with the numpy inputs; the target equals the outputs composed with cdpr's
    rotation functions."""
    rng = np.random.default_rng(seed)
    cue = ClassicalWashout(vrms8, load_profile(profile))
    t = 0.0
    f = np.array([0.0, 0.0, GRAVITY])
    w = np.zeros(3)
    cue.step(_state(t, f, w), 1e-3)
    deriv, lin = (_same_filter(cue._deriv), _same_filter(cue._lin))
    home = vrms8.home_position
    for us in dts:
        dt = us * filters.DT_RESOLUTION
        t += dt
        f = np.array([6.0, 6.0, GRAVITY + 3.0]) * rng.uniform(-1.0, 1.0, 3)
        w = rng.uniform(-1.5, 1.5, 3)
        tracker_before = cue._tracker.copy()
        # numpy references of the FOH steps (before stepping the copies)
        zd = deriv._z.copy()
        zd[deriv.n_states + 3:] = w
        yd_ref = deriv.discrete(dt) @ zd
        wd = deriv.step(w, dt).copy()
        np.testing.assert_allclose(wd, yd_ref[-3:], rtol=1e-12, atol=1e-12)
        u = _inputs_reference(cue, f, w, wd)
        zl = lin._z.copy()
        zl[lin.n_states + 6:] = u
        yl_ref = lin.discrete(dt) @ zl
        y = lin.step(u, dt).copy()
        np.testing.assert_allclose(y, yl_ref[-22:], rtol=1e-12, atol=1e-12)

        target = cue.step(_state(t, f, w), dt)
        np.testing.assert_allclose(cue._deriv._buf[0], deriv._buf[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cue._lin._buf[0], lin._buf[0], rtol=1e-12, atol=1e-12)
        assert target.t == pytest.approx(t, abs=1e-9)
        # target = home + cue, tilt tracker + rotational channel, cdpr's rotation maths
        assert target.position == pytest.approx(home + y[[0, 3, 6]], rel=1e-12, abs=1e-12)
        assert target.velocity == pytest.approx(y[[1, 4, 7]], rel=1e-12, abs=1e-12)
        assert target.acceleration == pytest.approx(y[[2, 5, 8]], rel=1e-12, abs=1e-12)
        th, om, al = cue._tracker[0:2], cue._tracker[2:4], cue._tracker[4:6]
        rpy = np.array([th[0] + y[13], th[1] + y[16], y[19]])
        rate = np.array([om[0] + y[14], om[1] + y[17], y[20]])
        acc = np.array([al[0] + y[15], al[1] + y[18], y[21]])
        assert target.rpy == pytest.approx(rpy, rel=1e-12, abs=1e-12)
        assert target.quaternion == pytest.approx(quaternion_from_rpy(*target.rpy.tolist()),
                                                  abs=1e-15)
        omega, alpha = angular_rates_from_rpy_rates(target.rpy, rate, acc)
        assert target.angular_velocity == pytest.approx(omega, rel=1e-12, abs=1e-12)
        assert target.angular_acceleration == pytest.approx(alpha, rel=1e-12, abs=1e-12)
        # the tracker moved under its limits (rate, acceleration) from where it was
        prof = cue.profile.tilt
        assert np.all(np.abs(om) <= prof.rate_limit + 1e-15)
        assert np.all(np.abs(al) <= prof.acceleration_limit + 1e-15)
        assert np.all(np.abs(th - tracker_before[0:2]) <= prof.rate_limit * dt + 1e-12)
        # limited names: the soft limit's knee on the specific force channel
        k = np.array(cue.profile.translational.scale, dtype=float)
        lim = np.array(cue.profile.translational.limit, dtype=float)
        x = _inputs_reference_raw(cue, f, w, wd)[:3]
        assert ("scale-limit" in target.limited) == bool(np.any(np.abs(k * x)
                                                                > SOFT_LIMIT_KNEE * lim))


def _inputs_reference_raw(cue: ClassicalWashout, f: np.ndarray, w: np.ndarray,
                          wd: np.ndarray) -> np.ndarray:
    """The head-point inputs before the soft limit."""
    r = np.array(cue.profile.head.offset, dtype=float)
    return np.concatenate([f + np.cross(wd, r) + np.cross(w, np.cross(w, r))
                           - np.array([0.0, 0.0, GRAVITY]), w])


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="NUMBA_DISABLE_JIT: nothing compiles")
def test_no_live_step_compiles(vrms8: Robot) -> None:
    """The constructor compiled (or loaded) every kernel the step uses: the first steps,
    at new and repeated dts, add no signature."""
    cue = ClassicalWashout(vrms8, load_profile("default"))
    kernels = (classical.classical_step, classical.head_inputs, filters.foh_step)
    before = [len(k.signatures) for k in kernels]
    assert all(before)
    f, w = np.array([1.0, -2.0, GRAVITY]), np.array([0.1, 0.2, -0.3])
    for k, dt in enumerate((1e-3, 1e-3, 2.5e-4, 1e-3)):
        cue.step(_state(k * 1e-3, f, w), dt)
    assert [len(k.signatures) for k in kernels] == before


def test_nan_input_does_not_crash_and_reset_recovers(vrms8: Robot) -> None:
    """The sanitizer upstream guarantees finite input; a NaN that got here anyway gives NaN
    outputs (the dense step spreads it through all states, as numpy's product did), sets no
    tilt flag, raises nothing; holds (dt < 1 us, NaN dt) still hold; reset recovers."""
    cue = ClassicalWashout(vrms8, load_profile("default"))
    f, w = np.array([2.0, 1.0, GRAVITY]), np.array([0.0, 0.1, 0.2])
    for k in range(50):
        cue.step(_state(k * 1e-3, f, w), 1e-3)
    bad = cue.step(_state(0.05, np.array([math.nan, 1.0, GRAVITY]), w), 1e-3)
    assert np.all(np.isnan(bad.position)) and np.all(np.isnan(bad.quaternion))
    assert not {TILT_CLIP, TILT_RATE, TILT_ACCELERATION} & set(bad.limited)
    after = cue.step(_state(0.051, f, w), 1e-3)  # NaN stays in the filter states
    assert np.all(np.isnan(after.rpy))
    held = cue.step(_state(0.051, f, w), math.nan)
    assert held.t == after.t and held.position is after.position
    cue.reset()
    ok = cue.step(_state(1.0, f, w), 1e-3)
    assert np.all(np.isfinite(ok.pose)) and np.all(np.isfinite(ok.angular_acceleration))
    # +inf specific force with a finite soft limit: the limit's value, reported
    inf = cue.step(_state(1.001, np.array([math.inf, 0.0, GRAVITY]), w), 1e-3)
    assert SCALE_LIMIT in inf.limited
    assert np.all(np.isfinite(inf.pose))


def test_tilted_home_composes_with_the_home_rotation(vrms8: Robot) -> None:
    """A robot whose home is not level: p = p_h + R_h p_cue, R = R_h R_cue, rates rotated
    by R_h (TargetBuilder's general path), from the same cue as the level robot's."""
    tilted = replace(vrms8, home_rpy=np.array([0.05, -0.03, 0.0]))
    level_cue = ClassicalWashout(vrms8, load_profile("default"))
    tilted_cue = ClassicalWashout(tilted, load_profile("default"))
    Rh = matrix_from_rpy(tilted.home_rpy)
    f, w = np.array([3.0, -2.0, GRAVITY]), np.array([0.2, -0.1, 0.4])
    for k in range(300):
        a = level_cue.step(_state(k * 1e-3, f, w), 1e-3)
        b = tilted_cue.step(_state(k * 1e-3, f, w), 1e-3)
    p_cue = a.position - vrms8.home_position
    assert b.position == pytest.approx(tilted.home_position + Rh @ p_cue, abs=1e-12)
    assert matrix_from_rpy(b.rpy) == pytest.approx(Rh @ matrix_from_rpy(a.rpy), abs=1e-12)
    assert b.velocity == pytest.approx(Rh @ a.velocity, abs=1e-12)
    assert b.angular_velocity == pytest.approx(Rh @ a.angular_velocity, abs=1e-12)
    assert b.limited == a.limited


def test_soft_limit_kernel_matches_tanh() -> None:
    """SoftLimit (the kernel behind a list interface): L tanh(k x / L), k x for L = inf,
    acted above the knee; wrong lengths are refused."""
    from washout.cueing import SoftLimit

    lim = SoftLimit([2.0, 1.0, 0.5], [1.0, math.inf, 3.0])
    out, acted = lim([0.1, 7.0, -30.0])
    assert out == pytest.approx([math.tanh(0.2), 7.0, 3.0 * math.tanh(-15.0 / 3.0)],
                                rel=1e-15)
    assert acted == [False, False, True]
    with pytest.raises(ValueError):
        lim([1.0, 2.0])


def test_use_buffer_moves_the_state_and_refuses_a_wrong_buffer() -> None:
    """A filter whose buffer lives in a larger array steps exactly as its twin."""
    filt = classical.translational_filter(2.0, 1.0, 0.5, 0.02)
    twin = _same_filter(filt)
    filt.step([0.3], 1e-3)
    twin.step([0.3], 1e-3)
    big = np.zeros(10 + filt._buf.size)
    filt.use_buffer(big[10:].reshape(filt._buf.shape))
    assert np.shares_memory(filt._z, big)
    for k in range(50):
        u, dt = [math.sin(0.1 * k)], (1e-3, 4e-4)[k % 2]
        np.testing.assert_array_equal(filt.step(u, dt), twin.step(u, dt))
    np.testing.assert_array_equal(big[10:], twin._buf.ravel())
    with pytest.raises(ValueError):
        filt.use_buffer(np.zeros((2, filt._buf.shape[1] + 1)))
    with pytest.raises(ValueError):
        filt.use_buffer(np.zeros((filt._buf.shape[1], 2)).T)
