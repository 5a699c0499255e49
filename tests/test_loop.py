"""The real-time loop's scheduling options on real loopback sockets: waiting on the
listener (UDP select, ZeroMQ ZMQ_FD), ``wake_on_input`` ticks, the washout stepped on
the schedule (or a dt grid), and the per-stage / jitter summary."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest
import zmq
from hypothesis import given
from hypothesis import strategies as st

from bridge.decoders.native import encode_native
from bridge.listeners import open_listener
from bridge.live import build_loop
from bridge.loop import DETAIL_STAGES, RealTimeLoop, make_waiter
from bridge.synthetic import synthetic_drive
from cdpr.robot import Robot


class Targets:
    """A recorder that keeps the washout targets (a real object, no mock)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.ticks: list[float] = []

    def record(self, topic: str, t: float, obj: Any) -> None:
        if topic == "/washout/target":
            self.t.append(obj.t)
            self.ticks.append(t)


def test_waiters_wake_on_udp_and_zmq_input_and_time_out_otherwise() -> None:
    udp = open_listener("udp://127.0.0.1:0")
    pull = open_listener("zmq+pull://127.0.0.1:0?bind=1")
    push = zmq.Context.instance().socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    push.connect(f"tcp://127.0.0.1:{pull.port}")  # type: ignore[attr-defined]
    try:
        import socket

        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for listener, send in ((udp, lambda: sender.sendto(b"x" * 84, udp.address)),  # type: ignore[attr-defined]
                               (pull, lambda: push.send(b"y" * 84))):
            wait = make_waiter(listener)
            assert wait is not None
            t0 = time.monotonic()
            assert not wait(0.02)
            assert time.monotonic() - t0 >= 0.015  # it did wait for the timeout
            send()
            t0 = time.monotonic()
            assert wait(2.0)
            assert time.monotonic() - t0 < 1.0  # woken by the packet, not the timeout
            assert len(listener.poll()) == 1
            assert not wait(0.0)
        sender.close()
    finally:
        push.close()
        udp.close()
        pull.close()


def test_wake_on_input_needs_a_listener_it_can_wait_on(vrms8: Robot) -> None:
    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")

    class Polled:
        def poll(self) -> list[Any]:
            return []

    try:
        for bad in (1.5, -0.1, float("nan")):
            try:
                loop.enable_wake_on_input(bad)
            except ValueError as exc:
                assert "wake_min_spacing" in str(exc)
            else:
                raise AssertionError(f"min spacing {bad} was accepted")
        try:
            RealTimeLoop(Polled(), loop.decoder, loop.washout, loop.setpoints, loop.rig,
                         loop.supervisor, wake_on_input=True)
        except ValueError as exc:
            assert "Polled" in str(exc)
        else:
            raise AssertionError("a listener without fileno/socket was accepted")
    finally:
        loop.listener.close()


def test_fixed_rate_loop_steps_the_washout_on_its_schedule(vrms8: Robot) -> None:
    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    rec = Targets()
    loop.recorder = rec
    try:
        loop.run(duration=0.4)
    finally:
        loop.listener.close()
    steps = np.diff(rec.t) / loop.period
    # one period per tick, to float precision, also after a skip-ahead: setpoint k is for
    # t0 + k period (DESIGN.md "The setpoint stream")
    assert np.all(np.abs(steps - 1.0) < 1e-6), steps
    # while the tick times themselves are the measured ones (jittery, not whole periods)
    measured = np.diff(rec.ticks) / loop.period
    assert np.any(np.abs(measured - np.round(measured)) > 1e-6)
    s = loop.stats.summary([])
    assert not s["wake_on_input"] and s["input_ticks"] == 0
    assert s["stages_us"]["decode"]["p50"] <= s["stages_us"]["decode"]["max"]
    assert s["jitter_us"]["p50"] <= s["jitter_us"]["p99"] <= s["jitter_us"]["max"]


def test_wake_on_input_ticks_on_packets_on_a_dt_grid(vrms8: Robot) -> None:
    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    loop.enable_wake_on_input()
    rec = Targets()
    loop.recorder = rec
    address = loop.listener.address  # type: ignore[attr-defined]
    states = synthetic_drive(1.0, 100.0)
    stop = threading.Event()

    def game() -> None:
        import socket

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k, state in enumerate(states, 1):
            if stop.wait(0.01):
                break
            sock.sendto(encode_native(state, seq=k, timestamp=time.monotonic()), address)
        sock.close()

    thread = threading.Thread(target=game)
    thread.start()
    try:
        start = time.monotonic()
        loop.run(duration=1.0)
        elapsed = time.monotonic() - start
    finally:
        stop.set()
        thread.join()
        loop.listener.close()
    s = loop.stats.summary([])
    assert s["wake_on_input"] and s["decoded"] > 20, s
    # most packets start their own tick (a loaded machine may catch a few on timer ticks)
    assert s["input_ticks"] >= 0.5 * s["decoded"], s
    # never closer than the minimum spacing: at most 4x the rate
    assert s["ticks"] <= elapsed / (0.25 * loop.period) + 1, s
    # the washout's dt (its target times may start from their own origin) is on the grid
    q = loop.dt_quantum_s
    steps = np.diff(rec.t) / q
    assert q == 5e-5 and np.all(np.abs(steps - np.round(steps)) < 1e-3), steps
    # and is the measured tick interval to one grid step, never more than one period (a
    # late tick or a stall is one step of the stream, DESIGN.md "The setpoint stream")
    expected = np.minimum(np.diff(rec.ticks), loop.period)
    assert np.all(np.abs(np.diff(rec.t) - expected) <= q + 1e-9)
    assert np.all(np.diff(rec.t) <= loop.period + 1e-9)
    assert set(s["stages_us"]) >= {"decode", "washout", "setpoint", "publish", "record"}
    assert set(s["stages_us"]) <= set(DETAIL_STAGES)
    for v in s["stages_us"].values():
        assert 0.0 <= v["p50"] <= v["p99"] <= v["max"]


def test_robust_pid_plant_servos_on_the_ticks_target(vrms8: Robot) -> None:
    """A rig that takes targets (the plant's robust-pid drive) gets the tick's
    PlatformTarget with each setpoint: its desired pose is the washout's, not an FK guess."""
    from replays.plant import PybulletRig

    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    loop.rig.close()
    rig = PybulletRig(vrms8, drive="robust-pid", estimate_every=0)
    loop.rig = rig
    loop._rig_takes_target = rig.takes_target
    drive = synthetic_drive(0.5)
    try:
        servo = PybulletRig(vrms8)
        assert rig.takes_target and not servo.takes_target
        servo.close()
        for k in range(300):
            loop.state = drive[k // 17]
            loop.tick(k * 1e-3)
            assert loop.target is not None
            np.testing.assert_allclose(rig.plant._target_pose, loop.target.pose, atol=1e-12)
        assert rig.plant.rejected_setpoints == 0
    finally:
        loop.listener.close()
        rig.close()


def test_live_pybullet_rig_takes_the_drive_and_follows_the_clock(hir8: Robot) -> None:
    loop = build_loop(hir8, "udp://127.0.0.1:0", "native", "pybullet", rate_hz=500.0,
                      drive="double-loop")
    try:
        plant = loop.rig.plant  # type: ignore[attr-defined]
        assert plant.drive == "double-loop" and loop.rig.follow_clock  # type: ignore[attr-defined]
        # 500 Hz loop: 2 ms per tick in physics steps of 1 ms
        assert plant.dt == pytest.approx(2e-3) and plant.substeps == 2
        for k in range(50):
            loop.tick(k * 2e-3)
        assert plant.t == pytest.approx(0.1)
        assert loop.rig_state is not None and loop.rig_state.true_position is not None
        np.testing.assert_allclose(loop.rig_state.true_position, hir8.home_position,
                                   atol=1e-4)
    finally:
        loop.listener.close()
        loop.rig.close()
    with pytest.raises(ValueError, match="drive"):
        build_loop(hir8, "udp://127.0.0.1:0", "native", "pybullet", drive="warp")


class Log:
    """A recorder that keeps (topic, t, obj) in call order."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, Any]] = []

    def record(self, topic: str, t: float, obj: Any) -> None:
        self.rows.append((topic, t, obj))


def test_tick_records_the_packet_and_state_after_the_send(vrms8: Robot) -> None:
    """The packet and its state are recorded after the rig's send (off the latency path),
    with the tick's time, once each and in order per topic; a malformed packet is still
    recorded, counted and dropped (the held state goes on)."""
    from bridge.listeners import Packet

    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    loop.listener.close()
    queue: list[list[Packet]] = []

    class Source:
        def poll(self) -> list[Packet]:
            return queue.pop(0) if queue else []

    sent: list[int] = []

    class Rig:
        url = "test"

        def send(self, setpoint: Any) -> None:
            sent.append(len(log.rows))  # what was recorded before this send

        def feedback(self) -> None:
            return None

    log = Log()
    loop = RealTimeLoop(Source(), loop.decoder, loop.washout, loop.setpoints, Rig(),
                        loop.supervisor, recorder=log)
    states = synthetic_drive(0.1, 60.0)
    good = [encode_native(s, seq=k, timestamp=float(k)) for k, s in enumerate(states, 1)]
    queue.extend([[Packet(good[0], 10.0, "a")], [],
                  [Packet(b"junk", 10.002, "a")],
                  [Packet(good[1], 10.003, "a"), Packet(good[2], 10.003, "a")]])
    for k in range(5):
        before = len(log.rows)
        loop.tick(10.0 + k * 1e-3)
        assert sent[-1] == before  # nothing of this tick was recorded before the send
    topics = [(topic, t) for topic, t, _ in log.rows]
    raw = [(t, obj) for topic, t, obj in log.rows if topic == "/game/raw"]
    vs = [(t, obj) for topic, t, obj in log.rows if topic == "/vehicle/state"]
    assert [t for t, _ in raw] == [10.0, 10.002, 10.003]
    assert [p.data for _, p in raw] == [good[0], b"junk", good[2]]
    assert [t for t, _ in vs] == [10.0, 10.003] and [s.seq for _, s in vs] == [1, 3]
    # per tick: raw, then its state, then the tick's other topics
    first = topics[:topics.index(("/washout/target", 10.0))]
    assert first == [("/game/raw", 10.0), ("/vehicle/state", 10.0)]
    s = loop.stats
    assert (s.packets, s.decoded, s.decode_errors, s.superseded) == (4, 2, 1, 1)
    assert loop.state is vs[-1][1]


def test_sanitizer_kernel_takes_any_vector_type_and_never_rewrites_an_output() -> None:
    """The sanitizer's stages are one compiled call: lists, read-only and strided arrays
    give the same output as float64 arrays, and an emitted state keeps its values while
    later samples are cleaned (each output is a new block)."""
    from washout.messages import VehicleState
    from washout.sanitize import InputSanitizer

    rng = np.random.default_rng(2)
    base = InputSanitizer()
    kinds = {"list": lambda a: a.tolist(), "readonly": None,
             "strided": lambda a: np.repeat(a, 2)[::2]}
    others = {name: InputSanitizer() for name in kinds}
    kept: list[tuple[Any, np.ndarray]] = []
    for k in range(200):
        f = rng.normal(0.0, 30.0, 3) + np.array([0.0, 0.0, 9.81])
        if k % 17 == 0:
            f[1] = np.nan
        fields = {"specific_force": f, "angular_velocity": rng.normal(0.0, 3.0, 3),
                  "rpy": rng.normal(0.0, 2.0, 3), "velocity": rng.normal(0.0, 9.0, 3)}
        ref, names = base.clean(VehicleState(t_recv=k * 0.01, seq=k, **fields), k * 0.01)
        kept.append((ref, ref.specific_force.copy()))
        for name, san in others.items():
            conv = {}
            for key, value in fields.items():
                if name == "readonly":
                    value = value.copy()
                    value.flags.writeable = False
                    conv[key] = value
                else:
                    conv[key] = kinds[name](value)  # type: ignore[misc]
            got, got_names = san.clean(VehicleState(t_recv=k * 0.01, seq=k, **conv), k * 0.01)
            assert got_names == names
            for key in ("specific_force", "angular_velocity", "rpy", "velocity"):
                assert np.array_equal(getattr(got, key), getattr(ref, key)), (name, key)
    assert all(np.array_equal(out.specific_force, f) for out, f in kept)


def test_busy_poll_window_wakes_on_input_and_is_checked(vrms8: Robot) -> None:
    import socket

    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    try:
        with pytest.raises(ValueError, match="busy_poll_s"):
            RealTimeLoop(loop.listener, loop.decoder, loop.washout, loop.setpoints,
                         loop.rig, loop.supervisor, busy_poll_s=-1.0)
        loop.enable_wake_on_input()
        loop.busy_poll_s = 0.05
        wait = loop._waiter
        assert wait is not None
        t0 = time.monotonic()
        assert not loop._wait_for_input(wait, t0 + 0.02, t0)  # nothing: a timer tick
        assert time.monotonic() - t0 >= 0.019
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.sendto(b"x" * 84, loop.listener.address)  # type: ignore[attr-defined]
        sock.close()
        t0 = time.monotonic()
        assert loop._wait_for_input(wait, t0 + 1.0, t0)  # seen while spinning
        assert time.monotonic() - t0 < 0.5
    finally:
        loop.listener.close()


class SlowRig:
    """A real rig driver's interface whose send takes ``delay_s`` every ``every``-th tick
    (as a stalled rig link would)."""

    def __init__(self, delay_s: float, every: int) -> None:
        self.delay_s, self.every, self.sent = delay_s, every, 0

    def send(self, setpoint: Any) -> None:
        self.sent += 1
        if self.sent % self.every == 0:
            time.sleep(self.delay_s)

    def feedback(self) -> None:
        return None

    def close(self) -> None:
        pass


def test_missed_ticks_are_kept_with_the_stage_that_took_the_time(vrms8: Robot) -> None:
    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    loop.rig = SlowRig(3e-3, every=10)
    try:
        loop.run(duration=0.6)
    finally:
        loop.listener.close()
    s = loop.stats.summary([])
    missed = s["missed_ticks"]
    slow = [m for m in missed if m["stages_us"]["publish"] >= 3000.0]
    # every 10th send stalls 3 ms (> the 1 ms period): each is a miss, and of the last 20
    # misses kept at least 5 are those (with every 50th, a loaded box's other late ticks
    # filled the kept window: 1 of 20 in a fresh clone's make test)
    assert s["deadline_misses"] >= loop.rig.sent // 10
    assert s["deadline_misses"] >= len(slow) >= 5
    assert len(missed) == min(s["deadline_misses"], 20)
    for m in slow:
        assert m["compute_us"] >= m["stages_us"]["publish"] >= 3000.0
        assert m["mode"] in ("signal-lost", "starting", "parking")
        assert {"decode", "washout", "setpoint", "record", "sanitize", "tensions"} <= \
            set(m["stages_us"])
    assert [m["t"] for m in missed] == sorted(m["t"] for m in missed)


@pytest.mark.parametrize("wake", [False, True])
def test_steps_after_a_stall_find_their_filter_matrices_built(vrms8: Robot, wake: bool) -> None:
    """A late tick makes the next step whole periods long (fixed rate) or any multiple of
    the dt grid (wake mode): up to 8 periods, the filters' matrices exist before the run,
    so the tick after a stall builds none (building one took 1.3 ms: a second miss)."""
    from washout.filters import LtiFilter

    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    try:
        if wake:
            loop.enable_wake_on_input()
        filters = [f for f in vars(loop.washout.cueing).values() if isinstance(f, LtiFilter)]
        assert filters
        sizes = [len(f._cache) for f in filters]
        step = loop.dt_quantum_s if wake else loop.period
        for k in range(1, round(8 * loop.period / step) + 1):
            for f in filters:
                f.step_matrix(k * step)
        assert [len(f._cache) for f in filters] == sizes
    finally:
        loop.listener.close()


class Timeline:
    """Simulated time for the scheduling rule alone: a clock that moves ``step`` s per
    read (the tick's work), a ``sleep`` and a listener whose datagrams arrive at given
    times (``wait`` blocks until the next one or the timeout). On real sockets the race
    below depends on the machine's timing; here it is the same on every run."""

    def __init__(self, arrivals: list[float], datagrams: list[bytes], step: float) -> None:
        self.now, self.step = 0.0, step
        self.pending = list(zip(arrivals, datagrams, strict=True))

    def clock(self) -> float:
        self.now += self.step
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)

    def wait(self, timeout: float) -> bool:
        if self.pending and self.pending[0][0] <= self.now:
            return True
        end = self.now + max(timeout, 0.0)
        if self.pending and self.pending[0][0] <= end:
            self.now = self.pending[0][0]
            return True
        self.now = end
        return False

    def poll(self) -> list[Any]:
        from bridge.listeners import Packet

        come = [p for p in self.pending if p[0] <= self.now]
        del self.pending[:len(come)]
        return [Packet(come[-1][1], self.now, "game:1")] if come else []


class Reads:
    """A recorder that keeps when each decoded packet was read (its state's t_recv)."""

    def __init__(self) -> None:
        self.read: dict[int, float] = {}
        self.ticks: list[float] = []

    def record(self, topic: str, t: float, obj: Any) -> None:
        if topic == "/vehicle/state":
            self.read[obj.seq] = obj.t_recv
        elif topic == "/washout/target":
            self.ticks.append(t)


@pytest.mark.parametrize("guard", [0.0, 0.1])
def test_wake_guard_keeps_timer_ticks_from_racing_input_at_the_loop_rate(
        vrms8: Robot, guard: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """A game sending at the loop's own rate, 1000 +- 30 us apart: without the guard the
    first timer tick after a packet's tick is due just when the next packet comes, and
    a packet arriving after that tick's poll waits for the whole tick; with the default
    guard (0.1 period) every packet after the first is read as it comes. Once the game
    stops, the timer ticks keep the rig fed: no gap over 1.1 periods."""
    rng = np.random.default_rng(5)
    states = synthetic_drive(0.6, 1000.0)
    arrivals = [0.01 + k * 1e-3 + float(rng.uniform(-30e-6, 30e-6))
                for k in range(len(states))]
    datagrams = [encode_native(s, seq=k + 1, timestamp=a)
                 for k, (s, a) in enumerate(zip(states, arrivals, strict=True))]
    timeline = Timeline(arrivals, datagrams, step=8e-6)  # ~70 us per tick
    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    loop.listener.close()
    loop.listener, loop.clock = timeline, timeline.clock  # type: ignore[assignment]
    monkeypatch.setattr(time, "sleep", timeline.sleep)
    loop.enable_wake_on_input(guard=guard)
    rec = Reads()
    loop.recorder = rec
    loop.run(duration=0.7)
    s = loop.stats.summary([])
    assert s["decoded"] == len(rec.read) == len(states), s
    delay = np.array([rec.read[k + 1] - a for k, a in enumerate(arrivals)])[1:]
    assert delay.min() >= 0.0
    if guard == 0.0:  # the race: packets that waited for a timer tick (~60 us here)
        waited = delay[delay > 5 * timeline.step]
        assert waited.size >= 0.05 * delay.size and waited.min() >= 40e-6, waited
    else:
        assert delay.max() <= 3 * timeline.step, delay.max()
        ticks = np.array(rec.ticks)
        assert np.diff(ticks[ticks > arrivals[-1]]).max() <= 1.1e-3 + 20 * timeline.step


class BusyRig:
    """A rig driver whose send spins the CPU for ``busy_s`` (wall) every tick."""

    url = "busy"

    def __init__(self, busy_s: float) -> None:
        self.busy_s = busy_s
        self.wall_s = 0.0  # the last send's wall time

    def send(self, setpoint: Any) -> None:
        start = time.perf_counter()
        end = start + self.busy_s
        while time.perf_counter() < end:
            pass
        self.wall_s = time.perf_counter() - start

    def feedback(self) -> None:
        return None


def test_cpu_clock_splits_the_ticks_cpu_time_among_the_stages(vrms8: Robot) -> None:
    """With a ``cpu_clock`` (a replay's thread CPU clock, read twice a tick) the stages sum
    to the tick's CPU time on that clock and keep the wall clock's proportions: a rig
    stage that spins 2 ms is ~all of the tick, and a send that sleeps counts (nearly)
    nothing of its wall time (the five reads of a thread CPU clock per tick cost ~8 us of
    a replay tick: they are system calls)."""
    base = build_loop(vrms8, "udp://127.0.0.1:0", "native", "none")
    base.listener.close()

    class Quiet:
        def poll(self) -> list[Any]:
            return []

    for rig, spin in ((BusyRig(2e-3), True), (SlowRig(2e-3, every=1), False)):
        loop = RealTimeLoop(Quiet(), base.decoder, base.washout, base.setpoints, rig,
                            base.supervisor, clock=time.perf_counter,
                            cpu_clock=time.thread_time)
        for k in range(20):
            cpu0, wall0 = time.thread_time(), time.perf_counter()
            timing = loop.tick(100.0 + k * 1e-3)
            cpu, wall = time.thread_time() - cpu0, time.perf_counter() - wall0
            assert sum(timing.stages) == pytest.approx(timing.compute_s, rel=1e-9)
            assert 0.0 <= timing.compute_s <= cpu + 1e-6  # CPU time, inside the call's
            assert all(x >= 0.0 for x in timing.stages)
            if spin:  # the rig stage's share of the CPU time is its share of the wall
                # time: at least the send's share of the whole call's (a loaded box may
                # give the spin less than 2 ms of CPU; the proportion holds anyway)
                share = timing.stages[3] / timing.compute_s
                assert share >= 0.999 * rig.wall_s / wall
                assert rig.wall_s >= 2e-3
            elif k >= 3:  # a sleep is no CPU time: the tick's 2 ms of wall are not counted
                assert wall >= 2e-3 and timing.compute_s < 1e-3


@given(st.lists(st.lists(st.sampled_from(["box", "velocity", "cable-rate", "nan", "stale"]),
                         max_size=4).map(tuple), max_size=60))
def test_limits_fold_equals_a_counter_of_every_ticks_names(ticks: list[tuple[str, ...]]
                                                           ) -> None:
    """LoopStats counts each tick's ``limited`` tuple and folds names when read: the same
    counts, in the same first-acted order, as a Counter updated name by name per tick
    (the summary's ``limits``)."""
    from collections import Counter

    from bridge.loop import STAGES, WASHOUT_PARTS, LoopStats, StageTable

    # a small stage window: the default's 120000 rows (10 MB) per example is slow
    stats = LoopStats(stages=StageTable((*STAGES, "jitter", *WASHOUT_PARTS), size=8))
    oracle = Counter[str]()
    for names in ticks:
        if names:
            stats.limited[names] = stats.limited.get(names, 0) + 1
        for name in names:
            oracle[name] += 1
    assert list(stats.limits.items()) == list(oracle.items())
    assert stats.summary([])["limits"] == dict(oracle)
