"""Forza Data Out and F1 23/24/25 decoders against the team's real captures, plus fuzzing."""

from __future__ import annotations

import itertools
import json
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.decoders import f1, forza
from bridge.decoders.base import DecodeError, Decoder
from tests.conftest import shared_data
from washout.messages import GRAVITY, VehicleState

# --------------------------------------------------------------------------- helpers


def _forza_packet() -> bytes:
    return shared_data("telemetry/forza_fh4_one_packet.bin").read_bytes()


def _forza_json() -> list[float]:
    return json.loads(shared_data("telemetry/forza_fh4_one_packet.json").read_text())


def _f1_packets() -> list[tuple[float, bytes]]:
    data = shared_data("telemetry/f1_24_full_lap.bin").read_bytes()
    (count,) = struct.unpack_from("<I", data, 0)
    offset, packets = 4, []
    for _ in range(count):
        t, length = struct.unpack_from("<fI", data, offset)
        offset += 8
        packets.append((t, data[offset:offset + length]))
        offset += length
    assert offset == len(data)
    return packets


def _check_state(state: VehicleState | None) -> None:
    if state is None:
        return
    assert isinstance(state, VehicleState)
    for arr in (state.specific_force, state.angular_velocity, state.rpy, state.velocity,
                state.position):
        if arr is not None:
            assert np.isfinite(arr).all()
    for value in state.extra.values():
        if isinstance(value, float):
            assert math.isfinite(value)
        if isinstance(value, tuple):
            assert all(math.isfinite(v) for v in value)


_STRUCT_CODE = {"i": "<i", "I": "<I", "f": "<f", "H": "<H", "B": "<B", "b": "<b"}

# --------------------------------------------------------------------------- Forza


def test_forza_protocol_and_sizes() -> None:
    dec = forza.ForzaDecoder()
    assert isinstance(dec, Decoder)
    assert dec.name == "forza"
    assert sorted(forza.LAYOUTS) == [232, 311, 324, 331]
    h = forza.LAYOUTS[324]
    # documented offsets (Turn 10 tables; FH: Dash shifted by +12)
    assert h.offset("CurrentEngineRpm") == 16 and h.offset("AccelerationX") == 20
    assert h.offset("Yaw") == 56 and h.offset("NumCylinders") == 228
    assert h.offset("PositionX") == 244 and h.offset("Speed") == 256
    assert h.offset("Gear") == 319 and h.offset("HorizonPad") == 323
    fm7 = forza.LAYOUTS[311]
    assert fm7.offset("PositionX") == 232 and fm7.offset("Gear") == 307
    fm23 = forza.LAYOUTS[331]
    assert fm23.offset("TireWearFrontLeft") == 311 and fm23.offset("TrackOrdinal") == 327


def test_forza_raw_fields_match_json_field_for_field() -> None:
    packet, expected = _forza_packet(), _forza_json()
    layout = forza.LAYOUTS[324]
    assert len(packet) == 324
    # The JSON: 58 Sled values, the 12 undocumented FH bytes one by one, 27 Dash, the pad.
    assert len(expected) == len(layout.fields) == 98
    for (name, code, offset), want in zip(layout.fields, expected, strict=True):
        (got,) = struct.unpack_from(_STRUCT_CODE[code], packet, offset)
        assert got == want, name
    raw = forza.raw_fields(packet)
    assert list(raw.values()) == expected
    assert raw["Speed"] == pytest.approx(math.hypot(raw["VelocityX"], raw["VelocityY"],
                                                    raw["VelocityZ"]), rel=1e-3)


def test_forza_converted_state() -> None:
    packet = _forza_packet()
    raw = forza.raw_fields(packet)
    dec = forza.ForzaDecoder()
    assert dec.matches(packet)
    s = dec.decode(packet, t_recv=1.5)
    _check_state(s)
    assert s is not None and s.source == "forza" and not s.extra["paused"]
    # Forza's acceleration excludes gravity: AccelerationY (up) is 0.25 m/s^2 while rolling
    assert abs(raw["AccelerationY"]) < 1.0
    assert s.specific_force[2] == pytest.approx(GRAVITY + raw["AccelerationY"], abs=0.01)
    assert 8.0 < np.linalg.norm(s.specific_force) < 12.0
    assert "specific_force" in s.extra["derived"]
    # axis map (Z, -X, Y); signs follow the raw values
    g_x = -GRAVITY * math.sin(raw["Pitch"])  # gravity along x at the packet's pitch
    assert s.specific_force[0] == pytest.approx(raw["AccelerationZ"] + g_x, abs=1e-6)
    assert s.specific_force[0] < 0  # coasting, Power < 0
    assert np.sign(s.specific_force[1]) == -np.sign(raw["AccelerationX"])
    np.testing.assert_allclose(s.velocity, [raw["VelocityZ"], -raw["VelocityX"],
                                            raw["VelocityY"]], rtol=1e-6)
    assert s.velocity[0] == pytest.approx(s.extra["speed"], rel=1e-3)
    np.testing.assert_allclose(s.angular_velocity, [-raw["AngularVelocityZ"],
                                                    raw["AngularVelocityX"],
                                                    -raw["AngularVelocityY"]], rtol=1e-6)
    np.testing.assert_allclose(s.rpy, [-raw["Roll"], raw["Pitch"], -raw["Yaw"]], rtol=1e-6)
    np.testing.assert_allclose(s.position, [raw["PositionZ"], -raw["PositionX"],
                                            raw["PositionY"]], rtol=1e-6)
    assert s.extra["rpm"] == raw["CurrentEngineRpm"] and s.extra["gear"] == 1
    assert s.t_game == pytest.approx(raw["TimestampMS"] / 1000.0)


def test_forza_paused_and_other_layouts() -> None:
    packet = bytearray(_forza_packet())
    packet[0:4] = (0).to_bytes(4, "little")
    s = forza.ForzaDecoder().decode(bytes(packet), 0.0)
    assert s is not None and s.extra["paused"] is True
    np.testing.assert_allclose(s.specific_force, [0.0, 0.0, GRAVITY])
    np.testing.assert_allclose(s.angular_velocity, 0.0)
    # Sled / FM7 / FM2023 built from the FH4 packet's fields
    fh = _forza_packet()
    sled = fh[:232]
    dash = fh[244:323]
    for data, has_pos in ((sled, False), (sled + dash, True),
                          (sled + dash + struct.pack("<4fi", 0.1, 0.1, 0.2, 0.2, 7), True)):
        s = forza.ForzaDecoder().decode(data, 0.0)
        _check_state(s)
        assert s is not None and (s.position is not None) == has_pos
        assert s.extra["speed"] == pytest.approx(3.0418, rel=1e-3)


def test_forza_rejects_bad_sizes_and_nan() -> None:
    dec = forza.ForzaDecoder()
    packet = _forza_packet()
    for n in (0, 4, 231, 233, 323, 325, 400):
        data = (packet * 2)[:n]
        assert not dec.matches(data)
        with pytest.raises(DecodeError, match="bytes"):
            dec.decode(data, 0.0)
    bad = bytearray(packet)
    bad[20:24] = struct.pack("<f", float("nan"))
    with pytest.raises(DecodeError, match="AccelerationX"):
        dec.decode(bytes(bad), 0.0)


# --------------------------------------------------------------------------- F1


@pytest.fixture(scope="module")
def f1_run() -> tuple[list[tuple[float, bytes]], list[VehicleState]]:
    packets = _f1_packets()
    dec = f1.F1Decoder()
    states = []
    for t, data in packets:
        assert dec.matches(data)
        s = dec.decode(data, t)
        _check_state(s)
        if s is not None:
            states.append(s)
    return packets, states


def test_f1_capture_decodes(f1_run) -> None:
    packets, states = f1_run
    assert len(packets) == 526
    ids = [f1.HEADER.unpack_from(d)[5] for _, d in packets]
    assert ids.count(0) == 91 and ids.count(13) == 73
    assert {len(d) for _, d in packets if d[6] == 0} == {f1.MOTION_SIZE}
    assert {len(d) for _, d in packets if d[6] == 13} == {f1.MOTION_EX_SIZES[2024]}
    assert len(states) == 91
    assert isinstance(f1.F1Decoder(), Decoder) and f1.F1Decoder().name == "f1"
    for s in states:
        assert np.linalg.norm(s.specific_force) < 60.0
        assert "specific_force" in s.extra["derived"]
    sources = {s.extra["angular_velocity_source"] for s in states}
    assert "motion_ex" in sources and "orientation" in sources


def test_f1_rpy_matches_game_angles(f1_run) -> None:
    _, states = f1_run
    for s in states:
        roll, pitch, yaw = s.extra["game_rpy"]
        d = np.array([roll, pitch, yaw]) - s.rpy
        d = (d + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(d).max() < 2e-3


def test_f1_speed_agrees_with_position_differences(f1_run) -> None:
    _, states = f1_run
    errors = []
    for a, b in itertools.pairwise(states):
        dt = b.t_game - a.t_game
        speed = 0.5 * (a.extra["speed"] + b.extra["speed"])
        if 0 < dt < 0.2 and speed > 5.0:
            errors.append(abs(np.linalg.norm(b.position - a.position) / dt - speed) / speed)
    assert len(errors) > 20
    assert np.median(errors) < 0.10


def test_f1_sign_sense(f1_run) -> None:
    _, states = f1_run
    at_rest = [s for s in states if s.extra["speed"] < 0.01]
    assert at_rest
    for s in at_rest:  # garage: gravity only
        np.testing.assert_allclose(s.specific_force, [0, 0, GRAVITY], atol=0.2)
    moving = [s for s in states if s.extra["speed"] > 20.0]
    assert abs(np.median([s.specific_force[2] for s in moving]) - GRAVITY) < 1.0
    braking = []
    for a, b in itertools.pairwise(states):
        dt = b.t_game - a.t_game
        if 0 < dt < 0.5 and (b.extra["speed"] - a.extra["speed"]) / dt < -10.0:
            braking += [a.specific_force[0], b.specific_force[0]]
    assert len(braking) >= 4 and max(braking) < 0.0
    left = [s.specific_force[1] for s in states if s.angular_velocity[2] > 0.1]
    right = [s.specific_force[1] for s in states if s.angular_velocity[2] < -0.1]
    assert len(left) >= 3 and len(right) >= 3
    assert np.mean(left) > 0.0 > np.mean(right)


def test_f1_motion_ex_angular_velocity_is_in_world_axes() -> None:
    """MotionEx omega vs orientation differences: world axes fit, car axes do not."""
    motion, ex = {}, {}
    for _, d in _f1_packets():
        h = f1.HEADER.unpack_from(d)
        if h[5] == 0:
            m = f1.CAR_MOTION.unpack_from(d, 29 + 60 * h[10])
            motion[h[8]] = (h[7], f1.body_matrix(m[6:9], m[9:12]), np.linalg.norm(m[3:6]))
        elif h[5] == 13:
            ex[h[8]] = np.array(f1.MOTION_EX_BLOCK.unpack_from(d, 157)[4:7])
    res_world, res_car = [], []
    for frame, (t, R, speed) in motion.items():
        if frame + 1 in motion and frame in ex and speed > 1.0:
            t2, R2, _ = motion[frame + 1]
            w_body = f1.log_rotation(R.T @ R2) / (t2 - t)
            raw = ex[frame]
            w_world = R.T @ (f1.GAME_TO_WORLD @ raw)
            w_car = np.array([raw[2], raw[0], raw[1]])  # car axes X left, Y up, Z forward
            res_world.append(np.linalg.norm(w_world - w_body))
            res_car.append(np.linalg.norm(w_car - w_body))
    assert len(res_world) >= 5
    assert np.median(res_world) < 0.01 < np.median(res_car)


def test_f1_rejects_and_ignores() -> None:
    packets = _f1_packets()
    motion = next(d for _, d in packets if d[6] == 0)
    ex = next(d for _, d in packets if d[6] == 13)
    other = next(d for _, d in packets if d[6] == 2)
    dec = f1.F1Decoder()
    assert dec.decode(other, 0.0) is None
    assert dec.decode(ex, 0.0) is None
    for bad in (motion[:28], motion[:-1], motion + b"\0", ex[:-1], ex + b"\0"):
        with pytest.raises(DecodeError, match="bytes"):
            dec.decode(bad, 0.0)
    wrong_format = struct.pack("<H", 2022) + motion[2:]
    assert not dec.matches(wrong_format)
    with pytest.raises(DecodeError, match="packetFormat"):
        dec.decode(wrong_format, 0.0)
    spectating = motion[:27] + b"\xff" + motion[28:]
    assert dec.decode(spectating, 0.0) is None
    nan = bytearray(motion)
    car = motion[27]
    nan[29 + 60 * car + 36:29 + 60 * car + 40] = struct.pack("<f", float("inf"))
    with pytest.raises(DecodeError, match="non-finite"):
        dec.decode(bytes(nan), 0.0)
    zero_dirs = bytearray(motion)
    zero_dirs[29 + 60 * car + 24:29 + 60 * car + 36] = bytes(12)
    with pytest.raises(DecodeError, match="orthonormal"):
        dec.decode(bytes(zero_dirs), 0.0)


# --------------------------------------------------------------------------- fuzzing


def _outcome_ok(dec, data: bytes) -> None:
    try:
        s = dec.decode(data, 0.0)
    except DecodeError:
        return
    _check_state(s)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(min_size=0, max_size=1400))
def test_fuzz_random_bytes(data: bytes) -> None:
    for dec in (forza.ForzaDecoder(), f1.F1Decoder()):
        dec.matches(data)
        _outcome_ok(dec, data)


@pytest.fixture(scope="module")
def real_packets() -> list[bytes]:
    forza_packet = _forza_packet()
    f1_packets = [d for _, d in _f1_packets()]
    picks = [d for d in f1_packets if d[6] in (0, 13)][-6:]
    return [forza_packet, *picks]


@settings(max_examples=300, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fuzz_mutated_real_packets(real_packets, data) -> None:
    packet = bytearray(data.draw(st.sampled_from(real_packets)))
    kind = data.draw(st.sampled_from(["truncate", "extend", "flip", "sized"]))
    if kind == "truncate":
        packet = packet[:data.draw(st.integers(0, len(packet)))]
    elif kind == "extend":
        packet += data.draw(st.binary(min_size=1, max_size=32))
    else:
        for _ in range(data.draw(st.integers(1, 16))):
            i = data.draw(st.integers(0, len(packet) - 1))
            if kind == "flip":
                packet[i] ^= 1 << data.draw(st.integers(0, 7))
            else:
                packet[i] = data.draw(st.integers(0, 255))
    for dec in (forza.ForzaDecoder(), f1.F1Decoder()):
        dec.matches(bytes(packet))
        _outcome_ok(dec, bytes(packet))
        if len(packet) in (f1.MOTION_SIZE, 237):  # let the F1 decoder hold state
            _outcome_ok(dec, bytes(packet))


@settings(max_examples=200, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-1.4, 1.4), st.floats(-math.pi, math.pi))
def test_f1_body_matrix_equals_the_vector_formula(yaw: float, pitch: float,
                                                  roll: float) -> None:
    """body_matrix (scalar maths) equals the numpy form ex = f/|f|, ey = Gram-Schmidt of -r,
    ez = ex x ey (GAME_TO_WORLD applied), and is a rotation."""
    cy, sy, cp, sp, cr, sr = (math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch),
                              math.cos(roll), math.sin(roll))
    fwd_world = np.array([cy * cp, sy * cp, -sp])  # z-up world
    right_world = np.array([sy * cr - cy * sp * sr, -cy * cr - sy * sp * sr, -cp * sr])
    to_game = f1.GAME_TO_WORLD.T
    fwd = tuple((to_game @ fwd_world * 32767).round().astype(int).tolist())
    right = tuple((to_game @ right_world * 32767).round().astype(int).tolist())
    R = f1.body_matrix(fwd, right)
    f = f1.GAME_TO_WORLD @ np.array(fwd, dtype=float) / 32767.0
    r = f1.GAME_TO_WORLD @ np.array(right, dtype=float) / 32767.0
    ex = f / np.linalg.norm(f)
    ey = -r - (ex @ -r) * ex
    ey /= np.linalg.norm(ey)
    ref = np.column_stack([ex, ey, np.cross(ex, ey)])
    np.testing.assert_allclose(R, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
