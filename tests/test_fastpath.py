"""The compiled tick (bridge.fastpath): value for value the targets and setpoints of the
object path (Washout.step + SetpointGenerator.compute_gated), on normal and hostile
input, through all three of its answers; and, in the loop, the rig message it sends
before building the tick's objects is the message of those objects."""

from __future__ import annotations

import math
import socket
import time
import tomllib
from collections import Counter
from typing import Any

import numpy as np
import pytest
import zmq
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.decoders.native import NativeDecoder, encode_native
from bridge.fastpath import CompiledTick, shape_setpoint
from bridge.listeners import open_listener
from bridge.loop import RealTimeLoop
from bridge.rigs.zmq_pub import ZmqPubRig, unpack_setpoint_stamped
from bridge.supervisor import Supervisor
from bridge.synthetic import synthetic_drive
from cdpr.robot import ROBOTS_DIR, Robot, load, parse
from cdpr.setpoint import CableSetpoint, SetpointGenerator
from cdpr.shaper import CableShaper
from washout.limiter import substeps
from washout.messages import PlatformTarget, VehicleState
from washout.pipeline import Washout

ROBOT = load("vrms8")
TARGET_FIELDS = ("position", "rpy", "quaternion", "velocity", "angular_velocity",
                 "acceleration", "angular_acceleration")
SETPOINT_FIELDS = ("lengths", "velocities", "tensions", "motor_angles")


class Pair:
    """The same pipeline twice: ``obj`` runs the object path, ``fast`` the compiled one."""

    def __init__(self, robot: Robot = ROBOT) -> None:
        self.obj = (Washout(robot), SetpointGenerator(robot))
        self.washout, self.setpoints = Washout(robot), SetpointGenerator(robot)
        # the final cable shaper on both paths (the loop's last stage before the rig)
        self.shapers = (CableShaper(robot, 1e-3), CableShaper(robot, 1e-3))
        fast = CompiledTick.of(self.washout, self.setpoints, self.shapers[1])
        assert fast is not None
        self.fast = fast
        self.answers: Counter[str] = Counter()

    def tick(self, state: VehicleState | None, t: float, gain: float
             ) -> tuple[tuple[PlatformTarget, CableSetpoint], ...]:
        washout, setpoints = self.obj
        target = washout.step(state, t, gain)
        sp = setpoints.compute_gated(target, washout.limiter)
        target = shape_setpoint(self.shapers[0], target, sp, substeps(washout.last_dt)[0])
        expected = (target, sp)
        answer = self.fast.step(state, t, gain)
        if answer is None:
            self.answers["object"] += 1
            target = self.washout.step(state, t, gain)
            sp = self.setpoints.compute_gated(target, self.washout.limiter)
            target = shape_setpoint(self.shapers[1], target, sp,
                                    substeps(self.washout.last_dt)[0])
            got = (target, sp)
        elif answer is True:
            self.answers["compiled"] += 1
            stamp, message = self.fast.t_target(), self.fast.message.copy()
            got = self.fast.finish()
            sp = got[1]
            assert stamp == got[0].t == sp.t
            assert np.array_equal(message, np.vstack([getattr(sp, f)
                                                      for f in SETPOINT_FIELDS]))
        else:
            self.answers["rare"] += 1
            got = answer
        return expected, got

    def reset_cueing(self) -> None:
        self.obj[0].cueing.reset()
        self.washout.cueing.reset()


def same(a: Any, b: Any) -> bool:
    return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float),
                               equal_nan=True))


def assert_identical(expected: tuple[PlatformTarget, CableSetpoint],
                     got: tuple[PlatformTarget, CableSetpoint], where: str) -> None:
    (t0, s0), (t1, s1) = expected, got
    for f in TARGET_FIELDS:
        assert same(getattr(t0, f), getattr(t1, f)), f"{where}: target {f}"
    assert t0.t == t1.t or (math.isnan(t0.t) and math.isnan(t1.t)), where
    assert t0.limited == t1.limited, where
    for f in SETPOINT_FIELDS:
        assert same(getattr(s0, f), getattr(s1, f)), f"{where}: setpoint {f}"
    assert (s0.t, s0.feasible, s0.method) == (s1.t, s1.feasible, s1.method), where


def assert_same_state(pair: Pair) -> None:
    """The stages' counters and clocks agree too (the next ticks start alike)."""
    a, b = pair.obj[0], pair.washout
    assert a.limiter.hard_clamps == b.limiter.hard_clamps
    assert a.limiter.gate_checks == b.limiter.gate_checks
    assert np.array_equal(a.sanitizer._mem, b.sanitizer._mem, equal_nan=True)
    assert np.array_equal(a.cueing.state, b.cueing.state, equal_nan=True)
    assert a.cueing.t == b.cueing.t
    assert np.array_equal(pair.shapers[0].state, pair.shapers[1].state)
    assert pair.shapers[0].actions == pair.shapers[1].actions


def test_a_drive_gives_the_object_paths_targets_and_setpoints_tick_for_tick() -> None:
    """3 s of the synthetic drive at 1 kHz input, jittered ticks, the soft start's gain
    ramp: every field of every tick identical; the first tick takes the object path
    (the cueing starts there), nearly all others the compiled one. Each tick's target
    and cue have arrays of their own: the next ticks leave the last 50 targets' and
    cues' values alone (the compiled tick makes the next tick's arrays after the send)."""
    pair = Pair()
    rng = np.random.default_rng(3)
    drive = list(synthetic_drive(3.2, 1000.0))
    t, k = 0.0, 0
    kept: list[tuple[PlatformTarget, list[np.ndarray]]] = []
    while t < 3.0:
        t += float(rng.uniform(0.25e-3, 1.0e-3))
        while k + 1 < len(drive) and drive[k + 1].t_recv <= t:
            k += 1
        expected, got = pair.tick(drive[k], t, min(1.0, t / 1.0))
        assert_identical(expected, got, f"t={t:.4f}")
        cue = pair.washout.cueing._last
        kept = kept[-98:] + [(x, [getattr(x, f).copy() for f in TARGET_FIELDS])
                             for x in (got[0], cue) if x is not None]
        for target, values in kept:
            assert all(np.array_equal(getattr(target, f), v, equal_nan=True)
                       for f, v in zip(TARGET_FIELDS, values, strict=True)), f"t={t:.4f}"
    assert_same_state(pair)
    total = sum(pair.answers.values())
    assert pair.answers["object"] == 1
    assert pair.answers["compiled"] >= 0.95 * total


def weak_robot() -> Robot:
    """vrms8 with its tension limit cut from 800 to 450 N: statically feasible, but hard
    cueing is not, so the gate sends the limiter into its brake / back-off paths."""
    data = tomllib.loads((ROBOTS_DIR / "vrms8.toml").read_text())
    data["tension"]["max"] = 450.0
    data["tension"].pop("margin", None)  # the gate's bound is 450 N (less 1 N)
    return parse(data, source="vrms8-weak")


def test_violent_input_exercises_the_rare_limiter_paths_with_the_same_result() -> None:
    """Alternating hard specific force and rotation steps on a weak robot drive the
    limiter into its rare paths (answered as finished objects): still identical."""
    pair = Pair(weak_robot())
    for k in range(1500):
        t = k * 1e-3
        sign = 1.0 if (k // 150) % 2 == 0 else -1.0
        state = VehicleState(t_recv=t, specific_force=np.array([30.0 * sign, -25.0 * sign,
                                                                9.81]),
                             angular_velocity=np.array([2.0 * sign, -1.5 * sign, 1.0]),
                             source="test", seq=k)
        expected, got = pair.tick(state, t, 1.0)
        assert_identical(expected, got, f"tick {k}")
    assert_same_state(pair)
    assert pair.answers["rare"] > 0
    assert pair.answers["compiled"] > 0


hostile = st.one_of(st.floats(-1e6, 1e6), st.just(float("nan")), st.just(float("inf")),
                    st.just(-float("inf")), st.floats(-80.0, 80.0))
vector = st.lists(hostile, min_size=3, max_size=3)


def _field(values: list[float], kind: str) -> Any:
    if kind == "list":
        return list(values)
    array = np.array(values, dtype=np.float32 if kind == "f32" else np.float64)
    if kind == "readonly":
        array.setflags(write=False)
    if kind == "strided":
        array = np.repeat(array, 2)[::2]
    return array


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(vector, vector, st.one_of(st.none(), vector),
                          st.sampled_from(["f64", "f64", "f64", "list", "f32", "readonly",
                                           "strided"]),
                          st.integers(1, 30), st.floats(-0.5, 1.5) | st.just(float("nan")),
                          st.sampled_from(["new", "same", "none", "reset"]),
                          st.floats(1e-4, 0.02)),
                min_size=1, max_size=8))
def test_hostile_input_gives_the_same_outputs_as_the_object_path(segments: Any) -> None:
    """Huge and non-finite values, lists, float32, read-only and strided arrays, absent
    states, repeated samples, cueing resets, odd gains and tick steps: the same targets,
    setpoints and stage states as the object path, tick for tick."""
    pair = Pair()
    t, seq = 0.0, 0
    state: VehicleState | None = None
    for f, w, position, kind, hold, gain, what, step in segments:
        if what == "reset":
            pair.reset_cueing()
        if what == "none":
            state = None
        elif what == "new" or state is None:
            seq += 1
            state = VehicleState(t_recv=t, specific_force=_field(f, kind),
                                 angular_velocity=_field(w, kind), source="fuzz", seq=seq,
                                 position=None if position is None
                                 else _field(position, kind))
        for _ in range(hold):
            t += step
            expected, got = pair.tick(state, t, gain)
            assert_identical(expected, got, f"t={t:.4f} {kind} {what}")
    assert_same_state(pair)


def test_stage_times_of_the_compiled_tick_are_measured() -> None:
    pair = Pair()
    drive = list(synthetic_drive(0.5, 1000.0))
    for k, state in enumerate(drive[:400]):
        pair.tick(state, k * 1e-3 + 5e-4, 1.0)
    parts = pair.washout.last_stage_s
    assert len(parts) == len(Washout.STAGE_NAMES)
    assert all(0.0 <= p < 0.05 for p in parts)
    assert sum(parts) > 0.0
    assert 0.0 <= pair.fast.setpoint_s < 0.05


def test_pipelines_it_does_not_cover_have_none() -> None:
    assert CompiledTick.of(Washout(ROBOT, algorithm="pose"), SetpointGenerator(ROBOT)) \
        is None
    assert CompiledTick.of(Washout(ROBOT), SetpointGenerator(ROBOT, "lp")) is None


@pytest.mark.parametrize("compiled", [True, False])
def test_the_loop_sends_the_message_of_its_tick_objects(compiled: bool) -> None:
    """A real loop on loopback (UDP native input, zmq PUB rig over ipc, a SUB): each
    message received equals the tick's CableSetpoint and target time, whether the
    compiled tick sent it before the objects existed or the object path after."""
    path = f"/tmp/cablesim-fastpath-{compiled:d}-{time.monotonic_ns()}.ipc"
    listener = open_listener("udp://127.0.0.1:0", latest_only=True)
    rig = ZmqPubRig(f"zmq+pub://ipc://{path}")
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVTIMEO, 2000)
    sub.connect(f"ipc://{path}")
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    loop = RealTimeLoop(listener, NativeDecoder(), Washout(ROBOT),
                        SetpointGenerator(ROBOT), rig, Supervisor(), compiled_tick=compiled)
    try:
        assert (loop.compiled is not None) is compiled
        time.sleep(0.2)  # the SUB's connection (a PUB drops what no one takes yet)
        drive = list(synthetic_drive(1.0, 1000.0))
        t0 = time.monotonic()
        received = 0
        for k, state in enumerate(drive[:300]):
            sender.sendto(encode_native(state, seq=k), listener.address)  # type: ignore
            time.sleep(2e-4)
            loop.tick(t0 + k * 1e-3)
            _, sp, _ = unpack_setpoint_stamped(sub.recv())
            received += 1
            mine = loop.setpoint
            assert mine is not None and loop.target is not None
            assert sp.t == mine.t == loop.target.t
            for f in SETPOINT_FIELDS:
                assert np.array_equal(getattr(sp, f), getattr(mine, f)), f
            assert sp.feasible == mine.feasible
        assert received == 300
        assert loop.stats.decoded >= 250
        assert (loop.stats.compiled_ticks >= 290) if compiled else \
            (loop.stats.compiled_ticks == 0)
        assert rig.sent == 300
    finally:
        sender.close()
        sub.close()
        rig.close()
        listener.close()
