"""The synthetic drive is physically plausible; the zmq rig protocol round-trips on real
sockets."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
import zmq

from bridge.rigs import open_rig
from bridge.rigs.base import RigState
from bridge.rigs.zmq_pub import (
    NO_INPUT,
    VERSION,
    InputStamp,
    RigProtocolError,
    pack_rigstate,
    pack_setpoint,
    peek_input,
    setpoint_struct,
    unpack_rigstate,
    unpack_setpoint,
    unpack_setpoint_stamped,
)
from bridge.synthetic import synthetic_drive
from cdpr.setpoint import CableSetpoint
from tests.conftest import free_tcp_port


def _controller(ctx: zmq.Context, port: int) -> zmq.Socket:
    """A motion controller's SUB socket on the rig's setpoints at 127.0.0.1:port."""
    controller = ctx.socket(zmq.SUB)
    controller.setsockopt(zmq.SUBSCRIBE, b"")
    controller.setsockopt(zmq.LINGER, 0)
    controller.connect(f"tcp://127.0.0.1:{port}")
    return controller


def _assert_refused(unpack: Callable[[bytes], object], messages: tuple[bytes, ...]) -> None:
    """Every one of ``messages`` raises RigProtocolError (none is accepted)."""
    for bad in messages:
        with pytest.raises(RigProtocolError):
            unpack(bad)

def test_synthetic_drive_is_plausible_and_keeps_the_sign_sense() -> None:
    drive = synthetic_drive(120.0)
    f = np.array([s.specific_force for s in drive])
    w = np.array([s.angular_velocity for s in drive])
    speed = np.array([s.extra["speed"] for s in drive])
    pos = np.array([s.position for s in drive])
    rpy = np.array([s.rpy for s in drive])
    assert len(drive) == 7200 and np.all(np.isfinite(f))
    assert np.max(np.linalg.norm(f, axis=1)) < 30.0
    assert abs(np.median(f[:, 2]) - 9.81) < 0.5
    # speed agrees with position differences
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1) * 60.0
    assert np.median(np.abs(step - speed[1:]) / speed[1:]) < 0.01
    braking = np.diff(speed, prepend=speed[0]) * 60.0 < -5.0
    assert braking.sum() > 100 and np.all(f[braking, 0] < -5.0)
    assert np.mean(rpy[braking, 1] > 0.0) > 0.8       # nose dives (0.15 s lag): positive pitch
    left = w[:, 2] > 0.2
    assert left.sum() > 100 and np.all(f[left, 1] > 0.0)
    assert np.mean(rpy[left, 0]) > 0.0                 # rolls out: right side down
    # crests lighten the car
    assert f[:, 2].min() < 9.81 - 2.0


def test_setpoint_and_rigstate_round_trip() -> None:
    rng = np.random.default_rng(2)
    sp = CableSetpoint(1.25, rng.uniform(2, 4, 8), rng.normal(size=8), rng.uniform(40, 800, 8),
                       rng.normal(size=8) * 100, True, "qp")
    seq, back = unpack_setpoint(pack_setpoint(sp, 7))
    assert seq == 7 and back.t == sp.t and back.feasible
    for name in ("lengths", "velocities", "tensions", "motor_angles"):
        assert np.array_equal(getattr(back, name), getattr(sp, name))
    rs = RigState(2.5, rng.uniform(2, 4, 8), rng.uniform(40, 800, 8), np.array([0.1, 0.2, 1.0]),
                  np.array([0.01, -0.02, 0.03]))
    back_rs = unpack_rigstate(pack_rigstate(rs, 3))
    assert back_rs.t == rs.t and np.array_equal(back_rs.tensions, rs.tensions)
    assert np.array_equal(back_rs.rpy, rs.rpy)
    _assert_refused(unpack_setpoint, (b"", b"XXXX" + bytes(40), pack_setpoint(sp, 1)[:-8]))


def test_zmq_rig_publishes_and_reads_feedback_on_loopback() -> None:
    ctx = zmq.Context.instance()
    port = free_tcp_port()
    fb_pub = ctx.socket(zmq.PUB)
    fb_port = fb_pub.bind_to_random_port("tcp://127.0.0.1")
    rig = open_rig(f"zmq+pub://127.0.0.1:{port}", f"zmq+sub://127.0.0.1:{fb_port}")
    controller = _controller(ctx, port)
    sp = CableSetpoint(0.5, np.full(8, 3.0), np.zeros(8), np.full(8, 300.0), np.zeros(8),
                       True, "qp")
    got = None
    rs = RigState(0.5, np.full(8, 3.0), np.full(8, 301.0), np.zeros(3), np.zeros(3))
    feedback = None
    deadline = time.monotonic() + 3.0
    while (got is None or feedback is None) and time.monotonic() < deadline:
        rig.send(sp)  # PUB drops until the subscription has propagated: keep sending
        fb_pub.send(pack_rigstate(rs, 1))
        if controller.poll(10):
            got = unpack_setpoint(controller.recv())[1]
        feedback = feedback or rig.feedback()
    assert got is not None and np.array_equal(got.tensions, sp.tensions)
    assert feedback is not None and np.array_equal(feedback.tensions, rs.tensions)
    rig.close()
    controller.close()
    fb_pub.close()


def test_unknown_rig_is_a_clear_error() -> None:
    try:
        open_rig("serial:///dev/ttyUSB0")
    except ValueError as exc:
        assert "unknown rig" in str(exc)
    else:
        raise AssertionError("accepted an unknown rig")


def test_setpoint_v2_says_which_input_it_used_and_v1_still_decodes() -> None:
    rng = np.random.default_rng(5)
    sp = CableSetpoint(3.5, rng.uniform(2, 4, 8), rng.normal(size=8), rng.uniform(40, 800, 8),
                       rng.normal(size=8), False, "qp")
    stamp = InputStamp(True, 123456, 1000.25, 1000.125)
    data = pack_setpoint(sp, 9, stamp=stamp)
    assert len(data) == 48 + 32 * 8 and data[4:6] == VERSION.to_bytes(2, "little")
    seq, back, got = unpack_setpoint_stamped(data)
    assert seq == 9 and got == stamp and not back.feasible
    assert np.array_equal(back.motor_angles, sp.motor_angles)
    assert peek_input(data) == stamp
    # before the first packet the stamp says so
    assert unpack_setpoint_stamped(pack_setpoint(sp, 1))[2] == NO_INPUT
    assert not peek_input(pack_setpoint(sp, 1)).valid
    # a version-1 message (no input fields) is still read
    v1 = setpoint_struct(8, 1).pack(b"CSSP", 1, 8, 4, 2.0, 1, *sp.lengths, *sp.velocities,
                                    *sp.tensions, *sp.motor_angles)
    seq1, back1, stamp1 = unpack_setpoint_stamped(v1)
    assert len(v1) == 24 + 32 * 8 and seq1 == 4 and back1.feasible and stamp1 == NO_INPUT
    assert np.array_equal(back1.tensions, sp.tensions)
    _assert_refused(unpack_setpoint_stamped, (v1[:-8], data[:-1], b"CSSP\x03\x00" + data[6:]))


def test_zmq_rig_stamps_every_setpoint_with_the_noted_input() -> None:
    ctx = zmq.Context.instance()
    port = free_tcp_port()
    rig = open_rig(f"zmq+pub://127.0.0.1:{port}")
    controller = _controller(ctx, port)
    sp = CableSetpoint(0.5, np.full(8, 3.0), np.zeros(8), np.full(8, 300.0), np.zeros(8),
                       True, "qp")
    rig.note_input(77, 12.5, None)  # a format without a sender timestamp
    stamps = []
    deadline = time.monotonic() + 3.0
    while len(stamps) < 3 and time.monotonic() < deadline:
        rig.send(sp)
        if controller.poll(10):
            stamps.append(peek_input(controller.recv()))
    rig.close()
    controller.close()
    assert len(stamps) == 3
    for s in stamps:
        assert s.valid and s.seq == 77 and s.t_recv == 12.5 and np.isnan(s.t_sent)


def test_zmq_rig_over_ipc_sends_what_pack_setpoint_packs(tmp_path) -> None:
    """``zmq+pub://ipc:///PATH``: the same messages over a Unix-domain socket; the reused
    send buffer gives every message its own values (byte-equal to pack_setpoint)."""
    ctx = zmq.Context.instance()
    url = f"zmq+pub://ipc://{tmp_path}/rig.sock"
    rig = open_rig(url)
    controller = ctx.socket(zmq.SUB)
    controller.setsockopt(zmq.SUBSCRIBE, b"")
    controller.setsockopt(zmq.LINGER, 0)
    controller.connect(url.removeprefix("zmq+pub://"))
    rig.note_input(5, 1.5, 1.25)
    got: list[bytes] = []
    deadline = time.monotonic() + 3.0
    k = 0
    while len(got) < 3 and time.monotonic() < deadline:
        sp = CableSetpoint(0.5 + k, np.full(8, 3.0 + k), np.zeros(8), np.full(8, 300.0),
                           np.arange(8.0), True, "qp")
        rig.send(sp)
        k += 1
        if controller.poll(10):
            got.append(controller.recv())
    rig.close()
    controller.close()
    assert len(got) == 3
    for data in got:
        seq, sp, stamp = unpack_setpoint_stamped(data)
        assert data == pack_setpoint(sp, seq, stamp=stamp)
        assert np.all(sp.lengths == 3.0 + (sp.t - 0.5)) and stamp.seq == 5
    with pytest.raises(ValueError, match="ipc"):
        open_rig("zmq+pub://ipc://")
