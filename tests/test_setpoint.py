"""CableSetpoint generation agrees with the checked cable, kinematics and tension functions."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.synthetic import synthetic_drive
from cdpr.cable import compensated_lengths, lengths_from_motor_angles, motor_angles_from_lengths
from cdpr.dynamics import required_wrench
from cdpr.kinematics import cable_velocities, inverse_kinematics, inverse_kinematics_rotation
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy
from cdpr.setpoint import SetpointGenerator
from cdpr.tension import distribute
from washout.pipeline import Washout


def test_setpoint_matches_the_reference_functions(vrms8) -> None:
    gen = SetpointGenerator(vrms8)
    rng = np.random.default_rng(5)
    previous = None
    for k in range(20):
        pose = vrms8.home_pose + rng.uniform(-1, 1, 6) * [0.3, 0.3, 0.2, 0.3, 0.3, 0.1]
        v, w = rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.3
        a, alpha = rng.normal(size=3), rng.normal(size=3)
        sp = gen.compute(k * 1e-3, pose[:3], pose[3:], v, w, a, alpha)
        geo = inverse_kinematics(vrms8, pose)
        wrench = required_wrench(vrms8, matrix_from_rpy(pose[3:]), a, w, alpha)
        assert sp.feasible
        assert np.allclose(geo.structure_matrix @ sp.tensions, wrench, atol=1e-6 * 1e3)
        assert np.all((sp.tensions >= 40.0) & (sp.tensions <= 800.0))
        assert np.allclose(sp.lengths, compensated_lengths(geo.lengths, sp.tensions,
                                                           vrms8.stiffness), atol=1e-14)
        # the rate of the compensated length: geometric rate and stretch rate, the tension
        # rate by the backward difference over the 1 ms to the previous setpoint
        stretch = 1.0 + sp.tensions / vrms8.stiffness
        tau_dot = 0.0 if previous is None else (sp.tensions - previous) / 1e-3
        l_dot = cable_velocities(geo.structure_matrix, np.concatenate([v, w]))
        np.testing.assert_allclose(
            sp.velocities, (l_dot - sp.lengths * tau_dot / vrms8.stiffness) / stretch,
            rtol=1e-9, atol=1e-12)
        previous = sp.tensions
        angles = motor_angles_from_lengths(sp.lengths, gen.home_lengths, 0.0,
                                           vrms8.drum_radius, vrms8.groove_pitch,
                                           vrms8.gear_ratio)
        assert np.allclose(sp.motor_angles, angles, atol=1e-9)
        back = lengths_from_motor_angles(sp.motor_angles, gen.home_lengths, 0.0,
                                         vrms8.drum_radius, vrms8.groove_pitch,
                                         vrms8.gear_ratio)
        assert np.allclose(back, sp.lengths, atol=1e-12)


def test_velocities_are_the_rate_of_the_compensated_lengths(vrms8) -> None:
    """Along a smooth motion the setpoint velocities are the derivative of the commanded
    (compensated) lengths, stretch included: the central difference of the lengths agrees
    to a small fraction of the stretch rate, which alone is far larger than that."""
    gen = SetpointGenerator(vrms8)
    dt, n = 1e-3, 400
    t = np.arange(n) * dt
    w = 2.0 * np.pi * 1.0
    lengths, velocities, geometric = [], [], []
    for tk in t:  # heave and roll at 1 Hz, 2 m/s^2 and 4 rad/s^2: the tensions swing
        s, c = np.sin(w * tk), np.cos(w * tk)
        z, zd, zdd = 0.05 * s, 0.05 * w * c, -0.05 * w * w * s
        r, rd, rdd = 0.1 * s, 0.1 * w * c, -0.1 * w * w * s
        pos = vrms8.home_position + np.array([0.0, 0.0, z])
        sp = gen.compute(tk, pos, np.array([r, 0.0, 0.0]), np.array([0.0, 0.0, zd]),
                         np.array([rd, 0.0, 0.0]), np.array([0.0, 0.0, zdd]),
                         np.array([rdd, 0.0, 0.0]))
        geo = inverse_kinematics(vrms8, np.concatenate([pos, [r, 0.0, 0.0]]))
        lengths.append(sp.lengths)
        velocities.append(sp.velocities)
        geometric.append(cable_velocities(geo.structure_matrix, [0.0, 0.0, zd, rd, 0.0, 0.0]))
    L, V, G = np.array(lengths), np.array(velocities), np.array(geometric)
    numeric = (L[2:] - L[:-2]) / (2 * dt)
    stretch_rate = np.abs(numeric - G[1:-1]).max()
    assert stretch_rate > 5e-4  # m/s: what the geometric rate alone would miss
    # the backward difference of the tension lags half a tick: compare at k - 1/2
    mid = 0.5 * (V[2:] + V[1:-1])
    assert np.abs((L[2:] - L[1:-1]) / dt - mid).max() < 0.05 * stretch_rate


def test_home_is_zero_motor_angle_up_to_the_stretch(vrms8) -> None:
    gen = SetpointGenerator(vrms8, compensate=False)
    sp = gen.compute(0.0, vrms8.home_position, vrms8.home_rpy, np.zeros(3), np.zeros(3),
                     np.zeros(3), np.zeros(3))
    assert np.allclose(sp.motor_angles, 0.0, atol=1e-12)
    assert np.allclose(sp.velocities, 0.0)


def test_infeasible_target_is_flagged_with_admissible_tensions(vrms8) -> None:
    gen = SetpointGenerator(vrms8)
    sp = gen.compute(0.0, vrms8.home_position, vrms8.home_rpy, np.zeros(3), np.zeros(3),
                     np.array([0.0, 0.0, 60.0]), np.zeros(3))  # 6 g upwards: beyond 800 N
    assert not sp.feasible
    assert np.all((sp.tensions >= 100.0) & (sp.tensions <= 740.0))  # the planning bounds
    ref = distribute(inverse_kinematics(vrms8, vrms8.home_pose).structure_matrix,
                     required_wrench(vrms8, np.eye(3), [0.0, 0.0, 60.0]),
                     vrms8.planning_tension_min, vrms8.planning_tension_max)
    assert sp.tensions == pytest.approx(ref.tensions, abs=1e-6)


def test_reusing_the_limiters_gate_gives_the_same_setpoint(vrms8) -> None:
    """The loop hands the limiter's gate solution to the setpoint stage: same lengths and
    an admissible, equilibrium-satisfying tension vector as solving again."""
    from washout.messages import VehicleState
    from washout.pipeline import Washout

    washout = Washout(vrms8)
    reused, fresh = SetpointGenerator(vrms8), SetpointGenerator(vrms8)
    hits = 0
    for k in range(1500):
        f = (-5.0 if k < 700 else 2.0, 3.0, 9.81)
        state = VehicleState(t_recv=k / 1000, specific_force=np.array(f),
                             angular_velocity=np.array([0.0, 0.0, 0.2]), seq=k)
        target = washout.step(state, k / 1000)
        gate = washout.limiter.last_gate
        hits += gate is not None
        a = reused.compute_target(target, gate)
        b = fresh.compute_target(target)
        assert np.allclose(a.lengths, b.lengths, atol=1e-5)  # stretch differs by the tensions
        assert a.feasible and b.feasible
        geo = inverse_kinematics(vrms8, target.pose)
        w = required_wrench(vrms8, matrix_from_rpy(target.rpy), target.acceleration,
                            target.angular_velocity, target.angular_acceleration)
        assert np.allclose(geo.structure_matrix @ a.tensions, w, atol=1e-6 * 1e3)
        assert np.all((a.tensions >= 40.0) & (a.tensions <= 800.0))
    assert hits > 1400  # the gate's solution is there on (almost) every tick


def test_the_gates_rows_give_the_setpoint_of_its_solution_bit_for_bit(vrms8) -> None:
    """compute_gated (the loop's call: the limiter's result rows, no objects built first)
    equals compute_target of the (CableGeometry, TensionSolution) built from the same rows,
    read after the setpoint; the rows are there on the common path."""
    from washout.messages import VehicleState
    from washout.pipeline import Washout

    washout = Washout(vrms8)
    gated, plain = SetpointGenerator(vrms8), SetpointGenerator(vrms8)
    with_rows = 0
    for k in range(1500):
        f = (-5.0 if k < 700 else 40.0, 3.0, 9.81 if k < 700 else -30.0)  # a hard push
        state = VehicleState(t_recv=k / 1000, specific_force=np.array(f),
                             angular_velocity=np.array([0.0, 0.0, 0.2 if k < 700 else 6.0]),
                             seq=k)
        target = washout.step(state, k / 1000)
        limiter = washout.limiter
        rows = limiter.last_rows
        a = gated.compute_gated(target, limiter)
        gate = limiter.last_gate  # built from the rows now, after the setpoint
        b = plain.compute_target(target, gate)
        for name in ("lengths", "velocities", "tensions", "motor_angles"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
        assert a.feasible == b.feasible and a.t == b.t
        if rows is not None:
            with_rows += 1
            assert gate is not None and not rows.flags.writeable
            assert np.array_equal(gate[0].lengths, rows[0])
            assert np.array_equal(gate[1].tensions, rows[10])
            assert limiter.last_gate is gate  # built once
    assert with_rows > 1400


def test_planar_setpoint_matches_the_reference_functions(planar4) -> None:
    """The kernel's twist rows follow the robot's wrench rows (vx, vy, wz for planar)."""
    gen = SetpointGenerator(planar4)
    rng = np.random.default_rng(8)
    for k in range(10):
        pose = planar4.home_pose + rng.uniform(-1, 1, 6) * [0.05, 0.05, 0, 0, 0, 0.05]
        v = np.array([rng.normal() * 0.2, rng.normal() * 0.2, 0.0])
        w = np.array([0.0, 0.0, rng.normal() * 0.3])
        sp = gen.compute(k * 1e-3, pose[:3], pose[3:], v, w, np.zeros(3), np.zeros(3))
        geo = inverse_kinematics_rotation(planar4, pose[:3], matrix_from_rpy(pose[3:]))
        twist = planar4.reduce_vector(np.concatenate([v, w]))
        np.testing.assert_allclose(sp.velocities, cable_velocities(geo.structure_matrix, twist),
                                   atol=1e-12)
        np.testing.assert_allclose(
            sp.lengths, compensated_lengths(geo.lengths, sp.tensions, planar4.stiffness),
            atol=1e-12)


def test_setpoints_are_never_rewritten_and_the_first_tick_does_not_compile(vrms8) -> None:
    """Each setpoint owns fresh arrays (a later tick does not change an earlier one), and
    the kernels were compiled by the constructor: the loop adds no signature."""
    from cdpr.setpoint import setpoint_kernel
    from cdpr.tension.qp import solve_kernel
    from washout.messages import VehicleState
    from washout.pipeline import Washout

    washout = Washout(vrms8)
    washout.prepare(1e-3)
    gen = SetpointGenerator(vrms8)
    before = (len(setpoint_kernel.signatures), len(solve_kernel.signatures))
    kept = []
    for k in range(300):
        state = VehicleState(t_recv=k / 1000, specific_force=np.array((3.0, -1.0, 9.81)),
                             angular_velocity=np.array([0.0, 0.1, 0.3]), seq=k)
        target = washout.step(state, k / 1000)
        sp = gen.compute_target(target, washout.limiter.last_gate if k % 2 else None)
        kept.append((sp, sp.lengths.copy(), sp.velocities.copy(), sp.motor_angles.copy()))
    for sp, lengths, velocities, angles in kept:
        assert np.array_equal(sp.lengths, lengths)
        assert np.array_equal(sp.velocities, velocities)
        assert np.array_equal(sp.motor_angles, angles)
    assert (len(setpoint_kernel.signatures), len(solve_kernel.signatures)) == before


@pytest.mark.parametrize("method", ["lp", "closed-form"])
def test_a_setpoint_method_other_than_the_gates_solves_its_own_tensions(
        method: str, vrms8: Robot) -> None:
    """``--method lp``: the setpoints' tensions are the LP's, not the limiter gate's QP
    reused under the LP's name (they differ by hundreds of newtons on this drive)."""
    washout = Washout(vrms8)
    gated, own = SetpointGenerator(vrms8, method), SetpointGenerator(vrms8, method)
    qp = SetpointGenerator(vrms8)
    worst = 0.0
    for k, state in enumerate(list(synthetic_drive(0.4, 1000.0))[:300]):
        target = washout.step(state, (k + 1) * 1e-3)
        sp = gated.compute_gated(target, washout.limiter)
        assert sp.method == method
        assert np.array_equal(sp.tensions, own.compute_target(target).tensions)
        assert np.all(sp.tensions >= vrms8.tension_min - 1e-6)
        assert np.all(sp.tensions <= vrms8.tension_max + 1e-6)
        reused = qp.compute_gated(target, washout.limiter).tensions
        worst = max(worst, float(np.abs(sp.tensions - reused).max()))
    if method == "lp":
        assert worst > 50.0  # the LP's tensions really are another answer


def test_setpoint_tensions_keep_the_robot_files_margin(vrms8) -> None:
    """Gate and distribution plan inside [min + margin, max - margin] (vrms8: 100 .. 740 N),
    on the compiled tick and the object path alike, through a hard push that saturates."""
    from bridge.fastpath import CompiledTick
    from washout.messages import VehicleState

    lo, hi = vrms8.planning_tension_min, vrms8.planning_tension_max
    assert vrms8.tension_margin > 0.0
    for compiled in (True, False):
        washout = Washout(vrms8)
        washout.prepare(1e-3)
        gen = SetpointGenerator(vrms8)
        fast = CompiledTick.of(washout, gen) if compiled else None
        assert (fast is not None) == compiled
        low, high = np.inf, -np.inf
        for k in range(1500):
            f = (-5.0 if k < 700 else 40.0, 3.0, 9.81 if k < 700 else -30.0)
            state = VehicleState(t_recv=k / 1000, specific_force=np.array(f),
                                 angular_velocity=np.array([0.0, 0.0, 0.2 if k < 700 else 6.0]),
                                 seq=k)
            answer = None if fast is None else fast.step(state, k / 1000, 1.0)
            if answer is None:
                sp = gen.compute_gated(washout.step(state, k / 1000), washout.limiter)
            elif answer is True:
                sp = fast.finish()[1]  # type: ignore[union-attr]
            else:
                sp = answer[1]
            assert np.all(sp.tensions >= lo - 1e-6) and np.all(sp.tensions <= hi + 1e-6), k
            low, high = min(low, sp.tensions.min()), max(high, sp.tensions.max())
        # the push swung the tensions (~280 N since the limiter plans within the cable rate
        # limits and the box is +-20 deg; 300+ before)
        assert high - low > 250.0, (low, high)
