"""The setpoint stream's contract (DESIGN.md "The setpoint stream (the rig's contract)"):
per cable, consecutive setpoints within the rig's speed and acceleration limits at the
nominal period, whatever the input and whatever the loop's clock does (stalls, jitter,
late ticks); a stall is a hold. The final shaper (cdpr.shaper), the robot-file keys, the
loop on an injected clock, and a real `cablesim live --rig pybullet` stopped with SIGSTOP.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from bridge.decoders.native import NativeDecoder, encode_native
from bridge.live import build_loop
from bridge.loop import RealTimeLoop
from bridge.rigs.none import NullRig
from bridge.supervisor import Supervisor, SupervisorConfig
from cdpr.errors import RobotFileError
from cdpr.robot import ROBOTS_DIR, Robot, load, parse
from cdpr.setpoint import SetpointGenerator
from cdpr.shaper import NAME, CableShaper, cable_rate_bounds
from tests.conftest import free_udp_port, shared_data
from tests.test_live import finish, live, wait_for_line
from tools.stream_check import check, stream_stats
from washout.limiter import CABLE_MARGIN, SafetyLimiter
from washout.messages import VehicleState
from washout.pipeline import Washout

ROBOT = load("vrms8")
PERIOD = 1e-3
V_STEP = ROBOT.cable_max_speed * PERIOD * (1 + 1e-9) + 1e-12
A_STEP = ROBOT.cable_max_acceleration * PERIOD ** 2 * (1 + 1e-9) + 1e-12


def within_limits(lengths: np.ndarray, robot: Robot = ROBOT, period: float = PERIOD) -> None:
    """Per cable: first differences <= max_speed period, second <= max_acceleration
    period^2 (1e-9 relative slack for round-off)."""
    d = np.diff(lengths, axis=0)
    dd = np.diff(d, axis=0)
    v = robot.cable_max_speed * period * (1 + 1e-9) + 1e-12
    a = robot.cable_max_acceleration * period ** 2 * (1 + 1e-9) + 1e-12
    assert np.all(np.abs(d) <= v), np.abs(d).max() / period
    assert np.all(np.abs(dd) <= a), np.abs(dd).max() / period ** 2


# --------------------------------------------------------------------------- robot file


def _vrms8_data() -> dict[str, Any]:
    import tomllib

    return tomllib.loads((ROBOTS_DIR / "vrms8.toml").read_text())


def test_robot_files_declare_the_cable_rate_limits() -> None:
    assert np.all(ROBOT.cable_max_speed == 2.0)
    assert np.all(ROBOT.cable_max_acceleration == 50.0)
    for name in ("hir8", "planar4"):
        robot = load(name)
        assert np.all(np.isfinite(robot.cable_max_speed)) and \
            np.all(np.isfinite(robot.cable_max_acceleration)), name
    data = _vrms8_data()
    data["cable"][3]["max_speed"] = 1.5  # a per-cable override
    robot = parse(data)
    assert robot.cable_max_speed[3] == 1.5 and robot.cable_max_speed[2] == 2.0
    del data["cable_defaults"]["max_speed"], data["cable_defaults"]["max_acceleration"]
    data["cable"][3].pop("max_speed")
    assert np.all(np.isinf(parse(data).cable_max_speed))  # not declared: no limit


@pytest.mark.parametrize(("where", "key", "value", "field"), [
    ("defaults", "max_speed", 0.0, "cable_defaults.max_speed"),
    ("defaults", "max_acceleration", -5.0, "cable_defaults.max_acceleration"),
    ("defaults", "max_speed", "fast", "cable_defaults.max_speed"),
    ("defaults", "max_acceleration", float("nan"), "cable_defaults.max_acceleration"),
    ("cable", "max_speed", -1.0, "cable[2].max_speed"),
    ("cable", "max_acceleration", 0.0, "cable[2].max_acceleration"),
])
def test_bad_cable_rate_limits_name_the_field(where: str, key: str, value: Any,
                                              field: str) -> None:
    data = _vrms8_data()
    (data["cable_defaults"] if where == "defaults" else data["cable"][2])[key] = value
    with pytest.raises(RobotFileError) as info:
        parse(data, source="bad.toml")
    message = str(info.value)
    assert field in message and "\n" not in message, message


# --------------------------------------------------------------------------- the shaper


finite_or_not = st.one_of(st.floats(-1.0, 1.0), st.floats(-1e3, 1e3),
                          st.just(float("nan")), st.just(float("inf")))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.lists(finite_or_not, min_size=8, max_size=8),
                          st.floats(-50.0, 50.0), st.integers(1, 200)),
                min_size=1, max_size=12))
def test_shaper_keeps_any_stream_within_the_limits(segments: list[Any]) -> None:
    """Any requested lengths (jumps, huge, non-finite) and velocities, held for a while:
    the shaped stream keeps both limits on every cable, its velocities are within
    max_speed and finite, and a shaped cable's motor angle is its length's."""
    shaper = CableShaper(ROBOT, PERIOD)
    home, kc = shaper.params[2], shaper.params[3]
    out = []
    for offsets, velocity, ticks in segments:
        for _ in range(ticks):
            rows = np.vstack([home + np.array(offsets), np.full(8, velocity),
                              np.zeros(8)])
            shaper.apply(rows[0], rows[1], rows[2])
            out.append(rows.copy())
    lengths = np.array([r[0] for r in out])
    assert np.all(np.isfinite(lengths))
    within_limits(lengths)
    vel = np.array([r[1] for r in out])
    assert np.all(np.abs(vel) <= ROBOT.cable_max_speed)
    angles = np.array([r[2] for r in out])
    shaped = angles != 0.0
    assert np.allclose(angles[shaped], ((lengths - home) / kc)[shaped], rtol=0, atol=1e-9)


def test_shaper_passes_a_stream_within_the_limits_untouched() -> None:
    shaper = CableShaper(ROBOT, PERIOD)
    home = shaper.params[2]
    t = np.arange(3000) * PERIOD
    wanted = home + 0.2 * (1 - np.cos(2 * np.pi * 0.5 * t))[:, None]  # 0.63 m/s, 2 m/s^2
    for row in wanted:
        lengths, v = row.copy(), np.zeros(8)
        assert not shaper.apply(lengths, v, np.zeros(8))
        assert np.array_equal(lengths, row)
    assert shaper.actions == 0


def test_a_jump_is_reached_without_overshoot_beyond_a_step() -> None:
    """A 49 mm jump (the stall of issue 14): reached at the limits, then held."""
    shaper = CableShaper(ROBOT, PERIOD)
    home = shaper.params[2]
    got = []
    for k in range(500):
        lengths = home + (0.049 if k >= 5 else 0.0)
        shaper.apply(lengths, np.zeros(8), np.zeros(8))
        got.append(lengths.copy())
    got = np.array(got)
    within_limits(got)
    assert np.allclose(got[-100:], home + 0.049, atol=1e-12)  # settled on the target
    assert got.max() - (home.max() + 0.049) <= 2 * V_STEP.max()  # no overshoot worth a step
    assert 30 <= shaper.actions <= 200


def test_the_limiter_plans_within_the_cable_limits() -> None:
    """The per-axis limits scaled so that every cable's speed / acceleration bound over
    the box (all axes at their limits at once) is within CABLE_MARGIN of the limits."""
    for name in ("vrms8", "hir8", "planar4"):
        robot = load(name)
        limiter = SafetyLimiter(robot)
        speed, accel = cable_rate_bounds(robot, limiter.v_max, limiter.a_max)
        assert np.all(speed <= CABLE_MARGIN * robot.cable_max_speed * (1 + 1e-9)), name
        assert np.all(accel <= CABLE_MARGIN * robot.cable_max_acceleration * (1 + 1e-9)), name
        plain = SafetyLimiter(robot, cable_limits=False)
        assert np.all(limiter.v_max <= plain.v_max) and np.all(limiter.a_max <= plain.a_max)


# --------------------------------------------------------------------------- the loop


class Script:
    """A loop's world on simulated time: its clock (``step`` s per read, plus the stalls
    and late ticks injected after given ticks), ``sleep``, and a listener whose datagrams
    arrive at given times. The recorder keeps every setpoint and target."""

    def __init__(self, arrivals: list[float], datagrams: list[bytes], step: float,
                 delays: dict[int, float]) -> None:
        self.now, self.step, self.delays = 0.0, step, delays
        self.pending = list(zip(arrivals, datagrams, strict=True))
        self.lengths: list[np.ndarray] = []
        self.t: list[float] = []
        self.limited = 0
        self.stalled_at: list[int] = []

    def clock(self) -> float:
        self.now += self.step
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)

    def poll(self) -> list[Any]:
        from bridge.listeners import Packet

        come = [p for p in self.pending if p[0] <= self.now]
        del self.pending[:len(come)]
        return [Packet(come[-1][1], self.now, "game:1")] if come else []

    def record(self, topic: str, t: float, obj: Any) -> None:
        if topic == "/cdpr/setpoint":
            self.lengths.append(np.array(obj.lengths))
            k = len(self.lengths) - 1
            delay = self.delays.get(k, 0.0)
            if delay > 0.0:  # the process stops after this tick's send
                self.now += delay
                self.stalled_at.append(k)
        elif topic == "/washout/target":
            self.t.append(obj.t)
            self.limited += NAME in obj.limited


def states(seed: int, n: int, scale: float, hostile: float = 0.0) -> list[VehicleState]:
    """A random game: specific force and angular velocity steps of up to ``scale``
    (m/s^2, a tenth of it in rad/s), changing every few packets; a fraction ``hostile``
    of the packets carries NaN, inf or huge values instead."""
    rng = np.random.default_rng(seed)
    out = []
    sf, w = np.array([0.0, 0.0, 9.81]), np.zeros(3)
    bad = (math.nan, math.inf, -math.inf, 1e12, -1e12)
    for k in range(n):
        if k % int(rng.integers(1, 20)) == 0:
            sf = np.array([0.0, 0.0, 9.81]) + rng.uniform(-scale, scale, 3)
            w = rng.uniform(-0.1 * scale, 0.1 * scale, 3)
        f, r = sf, w
        if rng.uniform() < hostile:
            f, r = sf.copy(), w.copy()
            f[int(rng.integers(0, 3))] = bad[int(rng.integers(0, 5))]
            r[int(rng.integers(0, 3))] = bad[int(rng.integers(0, 5))]
        out.append(VehicleState(t_recv=0.0, specific_force=f, angular_velocity=r,
                                source="test", seq=k + 1))
    return out


@pytest.mark.parametrize("compiled", [True, False])
@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2 ** 31), scale=st.floats(0.0, 60.0),
       stalls=st.lists(st.tuples(st.integers(20, 1500), st.floats(0.0, 2.0)), max_size=3),
       late=st.lists(st.tuples(st.integers(0, 1500), st.floats(0.0, 5e-3)), max_size=30),
       jitter=st.floats(0.0, 4e-4), rate=st.sampled_from([60.0, 250.0, 1000.0]),
       hostile=st.sampled_from([0.0, 0.0, 0.05]))
@example(seed=1, scale=40.0, stalls=[(700, 0.3), (1100, 1.0)], late=[], jitter=0.0,
         rate=60.0, hostile=0.0)
@example(seed=0, scale=0.0, stalls=[(20, 2.0), (21, 1.0)], late=[], jitter=0.0, rate=60.0,
         hostile=0.0)  # stalls longer than the session: it still runs its ticks
def test_any_clock_keeps_consecutive_setpoints_within_the_cable_limits(
        compiled: bool, seed: int, scale: float, stalls: list[tuple[int, float]],
        late: list[tuple[int, float]], jitter: float, rate: float, hostile: float) -> None:
    """Random stalls (0-2 s), late ticks (0-5 periods) and jitter injected into the
    loop's clock, for a random game (some packets NaN, inf or huge): every consecutive
    pair of setpoints keeps the cable limits (first and second differences at the
    nominal period), the targets are one
    period apart (setpoint k is for t0 + k period), and across a stall the stream
    resumes from the last setpoint (the next one is within one step of it)."""
    rng = np.random.default_rng(seed)
    sim = 1.6  # s of game
    game = states(seed, int(sim * rate), scale, hostile)
    arrivals, t, datagrams = [], 0.005, []
    for state in game:
        arrivals.append(t)
        datagrams.append(encode_native(state, seq=state.seq, timestamp=t))
        t += 1.0 / rate
    delays: dict[int, float] = {}
    for k, d in late:
        delays[k] = delays.get(k, 0.0) + d
    for k, d in stalls:
        delays[k] = delays.get(k, 0.0) + d
    for k in range(1500):
        if jitter > 0.0:
            delays[k] = delays.get(k, 0.0) + float(rng.uniform(0.0, jitter))
    script = Script(arrivals, datagrams, 8e-6, delays)
    loop = build_loop(ROBOT, "udp://127.0.0.1:0", "native", "none")
    loop.listener.close()
    loop.listener, loop.clock = script, script.clock  # type: ignore[assignment]
    loop.recorder = script
    loop.supervisor = Supervisor(SupervisorConfig(soft_start_s=0.2, park_s=0.3,
                                                  signal_timeout_s=5.0))
    loop.use_compiled_tick(compiled)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(time, "sleep", script.sleep)
        loop.run(duration=sim + sum(delays.values()))  # ~sim / period ticks, any stalls
    lengths = np.array(script.lengths)
    assert len(lengths) > 200
    within_limits(lengths)
    steps = np.diff(script.t)
    assert np.allclose(steps, PERIOD, rtol=0, atol=1e-9), steps.max()
    for k in script.stalled_at:  # a hold: the next setpoint starts from the last one
        if k + 1 < len(lengths):
            assert np.all(np.abs(lengths[k + 1] - lengths[k]) <= V_STEP)
    assert loop.stats.outside_box == 0


def test_the_loop_counts_the_shaper_as_cable_rate(monkeypatch: pytest.MonkeyPatch) -> None:
    """A robot whose cables are slower than its box allows (the limiter told not to plan
    with them): the shaper acts, and every target it acted on names ``cable-rate``."""
    data = _vrms8_data()
    data["cable_defaults"]["max_speed"] = 0.05
    data["cable_defaults"]["max_acceleration"] = 1.0
    robot = parse(data)
    game = states(3, 200, 40.0)
    arrivals = [0.005 + k / 60.0 for k in range(len(game))]
    datagrams = [encode_native(s, seq=s.seq, timestamp=a) for s, a in zip(game, arrivals,
                                                                          strict=True)]
    script = Script(arrivals, datagrams, 8e-6, {})
    washout = Washout(robot)
    washout.limiter = SafetyLimiter(robot, cable_limits=False)
    loop = RealTimeLoop(script, NativeDecoder(), washout, SetpointGenerator(robot),
                        NullRig(), Supervisor(SupervisorConfig(soft_start_s=0.1, park_s=0.3)),
                        recorder=script, clock=script.clock)
    assert loop.compiled is not None
    monkeypatch.setattr(time, "sleep", script.sleep)
    loop.run(duration=1.5)
    within_limits(np.array(script.lengths), robot)
    assert script.limited == loop.shaper.actions > 0
    assert loop.stats.limits[NAME] == script.limited


# --------------------------------------------------------------------------- real process


def test_sigstop_of_live_pybullet_keeps_the_recorded_stream_within_limits(
        tmp_path: Path) -> None:
    """`cablesim live --rig pybullet --record` on the real DiRT capture, stopped for
    0.3 s with SIGSTOP mid-session: the recorded /cdpr/setpoint stream keeps the cable
    limits (issue 14: 49 mm in one tick, 4500 m/s^2 before)."""
    capture = shared_data("telemetry/dr2_noorinbee_descent.npz")
    port = free_udp_port()
    path = tmp_path / "stall.mcap"
    bridge = live(port, "--rig", "pybullet", "--record", str(path), "--duration", "3.5")
    wait_for_line(bridge, "cablesim live: listening on")
    from tests.test_live import start

    game = start("send", "--to", f"udp://127.0.0.1:{port}", "--quiet", str(capture),
                 "--duration", "4")
    time.sleep(2.0)
    bridge.send_signal(signal.SIGSTOP)
    time.sleep(0.3)
    bridge.send_signal(signal.SIGCONT)
    code, out, err = finish(bridge, timeout=90)
    finish(game, timeout=30)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["deadline_misses"] >= 1  # the stall was seen
    result = check(path, ROBOT)
    assert result["setpoints"] > 1000, result
    assert result["speed_violations"] == 0 and result["accel_violations"] == 0, result
    assert result["max_step_m"] <= 2.0e-3 * (1 + 1e-9), result
    assert math.isfinite(result["cable_accel_max"]) and \
        result["cable_accel_max"] <= 50.0 * (1 + 1e-6), result


def test_stream_stats_counts_violations() -> None:
    lengths = np.zeros((10, 8))
    lengths[5:, 0] = 0.003  # a 3 mm step: beyond 2 mm per tick, and 3 mm of 2nd difference
    out = stream_stats(lengths, PERIOD, ROBOT)
    assert out["speed_violations"] == 1 and out["accel_violations"] == 2
    assert out["max_step_m"] == pytest.approx(0.003)
    assert out["cable_accel_max"] == pytest.approx(3000.0)
