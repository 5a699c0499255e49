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
    # whole periods (1 after a punctual tick, more after a skip-ahead), to float precision
    assert np.all(np.abs(steps - np.round(steps)) < 1e-6) and np.all(np.round(steps) >= 1)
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
    # and differs from the measured tick interval by at most one grid step
    assert np.all(np.abs(np.diff(rec.t) - np.diff(rec.ticks)) <= q + 1e-9)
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


def test_live_pybullet_rig_takes_the_drive_and_follows_the_clock(vrms8: Robot) -> None:
    loop = build_loop(vrms8, "udp://127.0.0.1:0", "native", "pybullet", rate_hz=500.0,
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
        np.testing.assert_allclose(loop.rig_state.true_position, vrms8.home_position,
                                   atol=1e-4)
    finally:
        loop.listener.close()
        loop.rig.close()
    with pytest.raises(ValueError, match="drive"):
        build_loop(vrms8, "udp://127.0.0.1:0", "native", "pybullet", drive="warp")
