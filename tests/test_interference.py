"""Cable interference (cdpr.interference): distances, the gate, the limiter, the robot files."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cdpr.errors import RobotFileError
from cdpr.gate import Gate
from cdpr.interference import (
    clearances,
    interference_free,
    segment_box_distance,
    segment_segment_distance,
)
from cdpr.robot import ROBOTS_DIR, load, parse, shipped_robots
from cdpr.workspace import workspace_report
from washout.limiter import SafetyLimiter
from washout.messages import PlatformTarget, VehicleState
from washout.pipeline import Washout

coord = st.floats(-2.0, 2.0, allow_nan=False)
point = st.tuples(coord, coord, coord)
LO, HI = np.array([-0.5, -0.3, 0.0]), np.array([0.5, 0.3, 1.4])
T = np.linspace(0.0, 1.0, 20001)


def _box_point_distance(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.maximum(np.maximum(LO - p, 0.0), p - HI), axis=-1)


@settings(max_examples=150, deadline=None)
@given(point, point)
def test_segment_box_distance_matches_brute_force_sampling(a, b) -> None:
    a, b = np.array(a), np.array(b)
    exact = float(segment_box_distance(a, b, LO, HI))
    sampled = float(np.min(_box_point_distance(a + T[:, None] * (b - a))))
    # the exact minimum is below every sample and within the sampling step of the best
    step = np.linalg.norm(b - a) / (T.size - 1)
    assert exact <= sampled + 1e-12
    assert sampled - exact <= step + 1e-9


@settings(max_examples=150, deadline=None)
@given(point, point, point, point)
def test_segment_segment_distance_matches_brute_force_sampling(p0, p1, q0, q1) -> None:
    p0, p1, q0, q1 = (np.array(v) for v in (p0, p1, q0, q1))
    exact = float(segment_segment_distance(p0, p1, q0, q1))
    s = np.linspace(0.0, 1.0, 801)
    P = p0 + s[:, None] * (p1 - p0)
    Q = q0 + s[:, None] * (q1 - q0)
    sampled = float(np.min(np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=-1)))
    step = (np.linalg.norm(p1 - p0) + np.linalg.norm(q1 - q0)) / (s.size - 1)
    # segments shorter than 1e-6 m count as points (the kernels' threshold): 1e-6 m slack
    assert exact <= sampled + 1e-6
    assert sampled - exact <= step + 1e-9
    # symmetric in the two segments and in the direction of each
    assert float(segment_segment_distance(q1, q0, p1, p0)) == pytest.approx(exact, abs=1e-6)


def test_hand_built_distances() -> None:
    # through the box, above it by 0.3 m, past its edge diagonally
    assert segment_box_distance([-1, 0, 0.5], [1, 0, 0.5], LO, HI) == 0.0
    assert segment_box_distance([-1, 0, 1.7], [1, 0, 1.7], LO, HI) == pytest.approx(0.3)
    assert segment_box_distance([0.8, 0.6, 2.0], [0.8, 0.6, -2.0], LO, HI) == pytest.approx(
        math.hypot(0.3, 0.3))
    # crossing perpendicular segments 5 cm apart; parallel ones 2 cm apart; a point
    assert segment_segment_distance([-1, 0, 0], [1, 0, 0], [0, -1, 0.05],
                                    [0, 1, 0.05]) == pytest.approx(0.05)
    assert segment_segment_distance([0, 0, 0], [1, 0, 0], [0.5, 0.02, 0],
                                    [3, 0.02, 0]) == pytest.approx(0.02)
    assert segment_segment_distance([0, 0, 0], [0, 0, 0], [3, 4, 0],
                                    [3, 4, 0]) == pytest.approx(5.0)


def _robot(extra: str, name: str = "vrms8"):
    data = tomllib.loads((ROBOTS_DIR / f"{name}.toml").read_text())
    data["interference"] = tomllib.loads(extra)
    return parse(data, source="test")


# the shipped vrms8 cables with a cabin check that interferes inside the declared box (the
# pre-issue-19 layout with a 15 cm fitting neighbourhood): the limiter must keep out of it
WIDE = """
envelope = "box"
box_min = [-0.4925, -0.4675, 0.0]
box_max = [0.4925, 0.4675, 1.401]
attachment_neighbourhood = 0.15
clearance_cable_cabin = 0.02
clearance_cable_cable = 0.01
"""


def _old_vrms8_interfering():
    """The pre-rework vrms8 layout and +-40 deg box (vrms8.toml before issue 19) with WIDE."""
    data = tomllib.loads((ROBOTS_DIR / "vrms8.toml").read_text())
    data["interference"] = tomllib.loads(WIDE)
    data["workspace"] = {**data["workspace"], "roll_deg": [-40.0, 40.0],
                         "pitch_deg": [-40.0, 40.0]}
    p, q = 3.09, 3.065
    anchors = [[p, q], [q, p], [-q, p], [-p, q], [-p, -q], [-q, -p], [q, -p], [p, -q]]
    x, y = 0.4925, 0.4675
    atts = [[x, -y, 1.1], [-x, y, 0.0], [x, y, 1.1], [-x, -y, 0.0], [-x, y, 1.1],
            [x, -y, 0.0], [-x, -y, 1.1], [x, y, 0.0]]
    data["cable"] = [{"anchor": [a[0], a[1], 3.2], "attachment": b}
                     for a, b in zip(anchors, atts, strict=True)]
    return parse(data, source="old-vrms8")


OLD = _old_vrms8_interfering()


def test_known_contact_pose_is_found_by_numpy_gate_and_kernel() -> None:
    # issue 19: x, y -0.6 m, z 0.7 m, -40/-40/-5 deg (the first such grid pose): two cables
    # closer than 1 cm
    pose = np.array([-0.6, -0.6, 0.7, *np.radians([-40.0, -40.0, -5.0])])
    c = clearances(OLD, pose[None, :])
    assert not c.free[0] and c.min_cable[0] < 0.01
    home = clearances(OLD, OLD.home_pose[None, :])
    # (at home the closest cables are the two of a pillar, 3.5 cm apart at their exits)
    assert home.free[0] and home.min_cabin[0] > 0.05 and home.min_cable[0] > 0.03
    gate = Gate(OLD, OLD.tension_min + 1.0, OLD.tension_max - 1.0)
    assert gate.fast
    X = np.zeros(18)
    X[:6] = pose
    assert not gate.check(X) and gate.interfering and gate.result() is None
    assert gate.clearances[1] == pytest.approx(c.min_cable[0], abs=1e-12)
    X[:6] = OLD.home_pose
    assert gate.check(X) and not gate.interfering


def test_kernel_equals_numpy_on_random_poses() -> None:
    rng = np.random.default_rng(19)
    ws = OLD.workspace
    poses = rng.uniform(ws.lower, ws.upper, (400, 6))
    c = clearances(OLD, poses)
    assert 0.05 < np.mean(c.free) < 0.95  # both kinds present
    gate = Gate(OLD, OLD.tension_min + 1.0, OLD.tension_max - 1.0)
    X = np.zeros(18)
    for k, pose in enumerate(poses):
        X[:6] = pose
        gate.check(X)
        cab, cable = gate.clearances
        assert cab == pytest.approx(c.min_cabin[k], abs=1e-9)
        assert cable == pytest.approx(c.min_cable[k], abs=1e-9)
        assert gate.interfering == (not c.free[k])


def test_generic_gate_path_checks_interference_too() -> None:
    # the Python gate path (another tension method) runs the same kernel on its own IK
    gate = Gate(OLD, OLD.tension_min + 1.0, OLD.tension_max - 1.0, method="closed-form")
    assert not gate.fast
    X = np.zeros(18)
    X[:6] = [-0.6, -0.6, 0.7, *np.radians([-40.0, -40.0, -5.0])]
    assert not gate.check(X) and gate.interfering


def _target(pose, t: float = 0.0) -> PlatformTarget:
    pose = np.asarray(pose, dtype=float)
    z = np.zeros(3)
    return PlatformTarget(t=t, position=pose[:3].copy(), rpy=pose[3:].copy(),
                          quaternion=np.array([0.0, 0.0, 0.0, 1.0]), velocity=z,
                          angular_velocity=z, acceleration=z, angular_acceleration=z)


def test_limiter_backs_off_before_contact_and_names_it() -> None:
    lim = SafetyLimiter(OLD)
    bad = np.array([-0.6, -0.6, 0.7, *np.radians([-40.0, -40.0, -5.0])])
    names: set[str] = set()
    outs = []
    for k in range(3000):
        out = lim.apply(_target(bad, 1e-3 * k), 1e-3)
        names.update(out.limited)
        outs.append(np.concatenate([out.position, out.rpy]))
    outs = np.array(outs)
    assert "interference" in names
    assert np.all(interference_free(OLD, outs))
    # it got close: the last pose is within a few cm of the clearance limit, not stuck at home
    last = clearances(OLD, outs[-1:])
    assert min(last.min_cabin[0] - 0.02, last.min_cable[0] - 0.01) < 0.05
    assert np.linalg.norm(outs[-1] - OLD.home_pose) > 0.3
    assert lim.hard_clamps == 0


finite_or_bad = st.one_of(
    st.floats(-3.0, 3.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300]),
)
vec3 = st.tuples(finite_or_bad, finite_or_bad, finite_or_bad)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(vec3, vec3, st.integers(20, 400)), min_size=1, max_size=4))
def test_any_input_stream_keeps_every_target_interference_free(seq) -> None:
    # vehicle states of any kind through the washout pipeline (cueing + limiter)
    washout = Washout(OLD)
    washout.prepare(1e-3)
    t = 0.0
    poses = []
    for force, omega, repeat in seq:
        state = VehicleState(t_recv=t, specific_force=np.array(force) * 9.81,
                             angular_velocity=np.array(omega))
        for _ in range(repeat):
            t += 1e-3
            state = VehicleState(t_recv=t, specific_force=state.specific_force,
                                 angular_velocity=state.angular_velocity)
            out = washout.step(state, t)
            poses.append(np.concatenate([out.position, out.rpy]))
    assert np.all(interference_free(OLD, np.array(poses)))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.lists(finite_or_bad, min_size=6, max_size=6),
                          st.integers(1, 200)), min_size=1, max_size=5))
def test_any_target_stream_keeps_every_output_interference_free(seq) -> None:
    lim = SafetyLimiter(OLD)
    poses = []
    k = 0
    for pose, repeat in seq:
        for _ in range(repeat):
            k += 1
            out = lim.apply(_target(np.array(pose, dtype=float), 1e-3 * k), 1e-3)
            poses.append(np.concatenate([out.position, out.rpy]))
    assert np.all(interference_free(OLD, np.array(poses)))


@pytest.mark.parametrize("name", [n for n in shipped_robots()
                                  if load(n).interference is not None])
def test_shipped_declared_boxes_are_interference_free_on_a_grid(name: str) -> None:
    robot = load(name)
    report = workspace_report(robot)
    assert report.n_interference_free == report.n_poses
    assert report.min_clearance_cabin >= robot.interference.clearance_cabin
    assert report.min_clearance_cable >= robot.interference.clearance_cable


def test_vrms8_box_is_feasible_and_free_on_random_poses() -> None:
    # the aim of issue 19 (the header's 200,000 poses; 20,000 here): 0 interfering, 0
    # infeasible for 60 and 150 kg
    from cdpr.workspace import feasible_poses

    robot = load("vrms8")
    ws = robot.workspace
    poses = np.random.default_rng(2019).uniform(ws.lower, ws.upper, (20000, 6))
    assert np.all(interference_free(robot, poses))
    assert np.all(feasible_poses(robot, poses))


@pytest.mark.parametrize(("extra", "field"), [
    ('envelope = "hull"', "interference.envelope"),
    ("clearance_cable_cabin = -0.1", "interference.clearance_cable_cabin"),
    ('clearance_cable_cable = "1 cm"', "interference.clearance_cable_cable"),
    ("attachment_neighbourhood = nan", "interference.attachment_neighbourhood"),
    ("box_min = [0.0, 0.0, 0.0]\nbox_max = [0.0, 1.0, 1.0]", "interference.box_max"),
    ("box_min = [0.0, 0.0]", "interference.box_min"),
    ("clearance = 0.1", "interference.clearance"),
])
def test_bad_interference_section_names_the_field(extra: str, field: str) -> None:
    with pytest.raises(RobotFileError) as err:
        _robot(extra)
    assert field in str(err.value)
    assert "\n" not in str(err.value)
