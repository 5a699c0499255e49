"""Telemetry decoders: DiRT (real capture), BeamNG, LFS OutSim, native; registry, detection.

DiRT runs on the team's real Noorinbee Ridge Descent capture. No real BeamNG or LFS capture
is available: those tests build datagrams from the documented layouts (the modules'
``encode`` helpers, the inverse conversions) and check round trips and the sign sense of
DESIGN.md; the BeamNG tests add five real ``BNG1`` datagrams published as Wireshark hex
dumps (see ``bridge/decoders/beamng.py``), which pin the game's signs.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.decoders import (
    DECODERS,
    AutoDecoder,
    DecodeError,
    Decoder,
    DecoderUnavailableError,
    beamng,
    detect,
    dirt,
    make_decoder,
    native,
    outsim,
)
from cdpr.rotation import matrix_from_rpy
from tests.conftest import SHARED_DATA, shared_data
from washout.messages import GRAVITY, VehicleState

DIRT_CAPTURE = "telemetry/dr2_noorinbee_descent.npz"
F32 = dict(rtol=1e-6, atol=1e-5)  # float32 round trip

# Five real BeamNG MotionSim datagrams (Wireshark dumps in a public README, "BeamNG.drive
# data decoding"): parked on a slope, parked rolled, turning right, braking, falling.
BNG_REAL_HEX = {
    "slope": ("424e4731fbdca9c10c9c5ec36e45214161208738c3f8263a7802efb926d286ba"
              "b0d569ba83c6f0ba265ad4b969054a3fa83c1d3fe081873b0dc6683f68c248c0"
              "ab4d88b84cb16db9ceb9f0b8f15c0dbda96f193de49f21be"),
    "rolled": ("424e4731526f1843648026c2fb8b4140989f1f3994a53039996b5738f025f63a"
               "4c59cb395847543ab967efbe31bd6fbc6042623f2e12f8be3cbe4abddd59ffbd"
               "fcbd253772a3fb37038206392a00c33de4e624be5a2a6c3e"),
    "right_turn": ("424e47317ba01244608023c3e7325e3e5bb7bfc060533cc158dd97bb511eed40"
                   "4027febda5778cbe3c630d3d0ae1b7bc6cc87f3f9a5e27bd4af19fbb57332cc0"
                   "6b8912bd9200b6bd9832193f9de811c2088be6c2487b8441"),
    "braking": ("424e473168c2a9c4fe6fbc43c021da3d7e032ec2d112a23f482c95bb572799be"
                "517b2ec1e98ff3bef00affbc7db1aab93be07f3fc03d92ba3773fbbc00d0c5bf"
                "96a2a13b3dd648bdd35c08bc95a40a424534b1c28a7f6ec1"),
    "falling": ("424e4731974f5b43d50cb1c3f85a284448efa2bc4c7c93420b062fc24e56b83e"
                "f118a240f3ee01c13f0c573d818e253f58cc423f87ac083d279534bfb333f23c"
                "599c7e3c244784be73314d3c562617be8775c0bfd3fe2e3d"),
}
BNG_REAL = {k: bytes.fromhex(v) for k, v in BNG_REAL_HEX.items()}


def _finite(state: VehicleState) -> None:
    for value in (state.specific_force, state.angular_velocity, state.rpy, state.velocity,
                  state.position):
        if value is not None:
            assert np.all(np.isfinite(value))
    assert math.isfinite(state.t_recv)


# ------------------------------------------------------------------------------------ DiRT


@pytest.fixture(scope="module")
def dirt_samples() -> np.ndarray:
    return dirt.load_capture(shared_data(DIRT_CAPTURE))


@pytest.fixture(scope="module")
def dirt_stream(dirt_samples) -> list[VehicleState]:
    decoder = dirt.DirtDecoder()
    states = []
    for k, col in enumerate(dirt_samples.T):
        state = decoder.decode(struct.pack("<66f", *col), t_recv=0.01 * k)
        assert state is not None
        states.append(state)
    return states


def test_dirt_streaming_every_column(dirt_samples, dirt_stream) -> None:
    assert len(dirt_stream) == dirt_samples.shape[1] == 12151
    for s in dirt_stream[::500]:
        _finite(s)
        assert s.source == "dirt" and "derived" in s.extra
    f = np.linalg.norm([s.specific_force for s in dirt_stream], axis=1)
    # causal (backward, 1/15 s) differences: landings peak below 80 m/s^2
    assert f.max() < 80.0 and np.mean(f < 60.0) > 0.999
    w = np.array([s.angular_velocity for s in dirt_stream])
    assert np.all(np.abs(w) < math.radians(250.0))
    assert [s.seq for s in dirt_stream[:3]] == [0, 1, 2]
    assert dirt_stream[7].t_recv == pytest.approx(0.07)


def test_dirt_streaming_equals_batch_causal(dirt_samples, dirt_stream) -> None:
    span = dirt.STREAM_SPAN
    batch = dirt.states_from_samples(dirt_samples, causal=True, span=span)
    np.testing.assert_allclose([s.specific_force for s in dirt_stream[span:]],
                               [s.specific_force for s in batch[span:]], atol=1e-9)
    np.testing.assert_allclose([s.angular_velocity for s in dirt_stream[span:]],
                               [s.angular_velocity for s in batch[span:]], atol=1e-9)
    np.testing.assert_allclose([s.extra["t_physics"] for s in dirt_stream],
                               [s.t_recv for s in batch], atol=1e-9)
    # the first datagram has no predecessor: no motion derived, gravity only
    assert np.linalg.norm(dirt_stream[0].specific_force) == pytest.approx(GRAVITY)
    np.testing.assert_array_equal(dirt_stream[0].angular_velocity, 0.0)


def test_dirt_streaming_sign_sense(dirt_samples, dirt_stream) -> None:
    speed = dirt_samples[dirt.INDEX["speed"]]
    t = np.array([s.extra["t_physics"] for s in dirt_stream])
    f = np.array([s.specific_force for s in dirt_stream])
    w = np.array([s.angular_velocity for s in dirt_stream])
    decel = np.convolve(np.gradient(speed, t), np.ones(15) / 15, mode="same")
    braking = decel < -6.0
    assert braking.sum() > 100 and f[braking, 0].mean() < -5.0
    moving = speed > 5.0
    left = moving & (w[:, 2] > 0.2)
    assert f[left, 1].mean() > 2.0  # a left turn: f_y > 0


def test_dirt_streaming_reset_and_errors(dirt_samples) -> None:
    decoder = dirt.DirtDecoder()
    pkt = struct.pack("<66f", *dirt_samples[:, 100])
    assert decoder.matches(pkt) and not decoder.matches(pkt[:-1])
    decoder.decode(pkt, 0.0)
    decoder.decode(struct.pack("<66f", *dirt_samples[:, 101]), 0.016)
    decoder.reset()
    first = decoder.decode(pkt, 1.0)
    assert first is not None and first.seq == 0
    np.testing.assert_array_equal(first.angular_velocity, 0.0)
    with pytest.raises(DecodeError, match="264"):
        decoder.decode(pkt + b"\0", 0.0)
    nan = dirt_samples[:, 100].copy()
    nan[8] = np.nan
    with pytest.raises(DecodeError, match="non-finite"):
        decoder.decode(struct.pack("<66f", *nan), 0.0)
    assert decoder.decode(dirt.encode({"run_time": 1.0}), 0.0) is None  # menu: zeros
    with pytest.raises(DecodeError, match="unit"):
        decoder.decode(dirt.encode({"roll_x": 3.0, "pitch_z": 1.0}), 0.0)
    assert dirt.encode(dirt_samples[:, 5]) == struct.pack("<66f", *dirt_samples[:, 5])


# ---------------------------------------------------------------------------------- BeamNG


def test_beamng_at_rest_and_round_trip() -> None:
    dec = beamng.BeamNGDecoder()
    rest = dec.decode(beamng.encode(), 1.5)
    np.testing.assert_allclose(rest.specific_force, [0.0, 0.0, GRAVITY], atol=1e-6)
    assert rest.t_recv == 1.5 and rest.source == "beamng" and rest.t_game is None
    rpy = np.array([0.1, -0.2, 2.5])
    vel, acc = np.array([20.0, 0.5, -0.1]), np.array([1.0, -2.0, 0.3])
    w, pos = np.array([0.05, -0.1, 0.4]), np.array([100.0, -50.0, 12.0])
    s = dec.decode(beamng.encode(rpy, pos, vel, acc, w, (1.0, 2.0, 3.0)), 0.0)
    np.testing.assert_allclose(s.rpy, rpy, **F32)
    np.testing.assert_allclose(s.velocity, vel, **F32)
    np.testing.assert_allclose(s.angular_velocity, w, **F32)
    np.testing.assert_allclose(s.position, pos, **F32)
    np.testing.assert_allclose(s.extra["angular_acceleration"], [1.0, 2.0, 3.0], **F32)
    R = matrix_from_rpy(rpy)
    np.testing.assert_allclose(s.specific_force, acc + R.T @ [0, 0, GRAVITY], **F32)
    # tilted at rest: R^T (0, 0, g) (DESIGN.md sign sense)
    tilt = dec.decode(beamng.encode((0.2, 0.3, -1.0)), 0.0)
    R = matrix_from_rpy([0.2, 0.3, -1.0])
    np.testing.assert_allclose(tilt.specific_force, R.T @ [0, 0, GRAVITY], **F32)


def test_beamng_sign_sense_synthetic() -> None:
    dec = beamng.BeamNGDecoder()
    brake = dec.decode(beamng.encode(velocity=(25, 0, 0), acceleration=(-8, 0, 0)), 0.0)
    assert brake.specific_force[0] == pytest.approx(-8.0)
    left = dec.decode(beamng.encode(velocity=(20, 0, 0), acceleration=(0, 6, 0),
                                    angular_velocity=(0, 0, 0.3)), 0.0)
    assert left.specific_force[1] == pytest.approx(6.0) and left.angular_velocity[2] > 0


def test_beamng_real_datagrams_pin_the_signs() -> None:
    dec = beamng.BeamNGDecoder()
    s = {k: dec.decode(v, 0.0) for k, v in BNG_REAL.items()}
    for state in s.values():
        _finite(state)
        roll, pitch, _ = state.extra["beamng_rpy"]
        # the orientation from up vector + yaw agrees with the game's roll and pitch
        assert state.rpy[0] == pytest.approx(roll, abs=1e-3)
        assert state.rpy[1] == pytest.approx(-pitch, abs=1e-3)
    # parked: |f| = g; nose up on the slope reads f_x > 0, rolled left side down f_y < 0
    for k in ("slope", "rolled"):
        assert np.linalg.norm(s[k].specific_force) == pytest.approx(GRAVITY, rel=1e-3)
    assert s["slope"].specific_force[0] > 7.0 and s["rolled"].specific_force[1] < -4.0
    # turning right at 13 m/s: yaw rate < 0 and f_y < 0 (= -v w); forward speed positive
    rt = s["right_turn"]
    assert rt.angular_velocity[2] < -0.5 and rt.specific_force[1] < -7.0
    assert rt.velocity[0] == pytest.approx(rt.extra["speed"], rel=0.01)
    assert s["braking"].specific_force[0] < -10.0 and s["braking"].velocity[0] > 40.0
    # free fall: gravity not included in acc, so the specific force is drag only
    assert np.linalg.norm(s["falling"].specific_force) < 2.0


def test_beamng_errors() -> None:
    dec = beamng.BeamNGDecoder()
    good = beamng.encode()
    assert dec.matches(good) and not dec.matches(b"BNG2" + good[4:])
    with pytest.raises(DecodeError, match="magic"):
        dec.decode(b"XXXX" + good[4:], 0.0)
    with pytest.raises(DecodeError, match="88"):
        dec.decode(good[:80], 0.0)
    bad = bytearray(good)
    bad[40:44] = struct.pack("<f", math.inf)
    with pytest.raises(DecodeError, match="non-finite"):
        dec.decode(bytes(bad), 0.0)
    bad[40:52] = struct.pack("<3f", 0.0, 0.0, 0.0)
    with pytest.raises(DecodeError, match="unit"):
        dec.decode(bytes(bad), 0.0)


# ------------------------------------------------------------------------------ LFS OutSim


def test_outsim_layout_sizes() -> None:
    assert outsim.PACKET_SIZE == 64 and outsim.PACKET_SIZE_ID == 68
    assert outsim.packet_size(0xFF) == 272 and outsim.packet_size(0x1FF) == 280
    assert outsim.packet_size(outsim.OSO_HEADER | outsim.OSO_MAIN) == 64


def test_outsim_at_rest_and_round_trip() -> None:
    dec = outsim.OutSimDecoder()
    rest = dec.decode(outsim.encode(time_ms=1234), 0.0)
    np.testing.assert_allclose(rest.specific_force, [0.0, 0.0, GRAVITY], atol=1e-6)
    assert rest.t_game == pytest.approx(1.234)
    rpy = np.array([-0.1, 0.15, 1.2])
    vel, acc, w = np.array([30.0, -1.0, 0.2]), np.array([-3.0, 4.0, 0.5]), [0.1, 0.2, -0.3]
    pos = np.array([512.25, -100.5, 3.0])
    pkt = outsim.encode(rpy, pos, vel, acc, w, time_ms=7, outsim_id=42)
    assert len(pkt) == 68
    s = dec.decode(pkt, 2.0)
    assert s.extra["id"] == 42
    np.testing.assert_allclose(s.rpy, rpy, **F32)
    np.testing.assert_allclose(s.velocity, vel, **F32)
    np.testing.assert_allclose(s.angular_velocity, w, **F32)
    np.testing.assert_allclose(s.position, pos, atol=1.0 / 65536)
    R = matrix_from_rpy(rpy)
    np.testing.assert_allclose(s.specific_force, acc + R.T @ [0, 0, GRAVITY], **F32)


def test_outsim_axes_from_the_documentation() -> None:
    # heading 0 faces world +Y; pitch "anticlockwise from right" = nose up;
    # roll "anticlockwise from front" = right side down; Accel and Vel in world axes
    main = struct.Struct("<I12f3i")
    dec = outsim.OutSimDecoder()
    s = dec.decode(main.pack(0, 0, 0, 0.5, 0, 0, 0, 0, 3.0, 0, 0, 20.0, 0, 0, 0, 0), 0.0)
    np.testing.assert_allclose(s.velocity, [20.0, 0, 0], atol=1e-6)  # forward
    np.testing.assert_allclose(s.specific_force, [3.0, 0, GRAVITY], atol=1e-6)
    np.testing.assert_allclose(s.angular_velocity, [0, 0, 0.5], atol=1e-6)  # turning left
    assert s.rpy[2] == pytest.approx(math.pi / 2)  # facing world +Y
    nose_up = dec.decode(main.pack(0, 0, 0, 0, 0, 0.3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), 0.0)
    assert nose_up.rpy[1] == pytest.approx(-0.3) and nose_up.specific_force[0] > 2.0
    right_down = dec.decode(main.pack(0, 0, 0, 0, 0, 0, 0.2, 0, 0, 0, 0, 0, 0, 0, 0, 0), 0.0)
    assert right_down.rpy[0] == pytest.approx(0.2)
    assert right_down.specific_force[1] == pytest.approx(GRAVITY * math.sin(0.2))


def test_outsim_sign_sense() -> None:
    dec = outsim.OutSimDecoder()
    brake = dec.decode(outsim.encode(rpy=(0, 0, 0.7), velocity=(30, 0, 0),
                                     acceleration=(-9, 0, 0)), 0.0)
    assert brake.specific_force[0] == pytest.approx(-9.0, abs=1e-5)
    left = dec.decode(outsim.encode(rpy=(0, 0, -2.0), velocity=(15, 0, 0),
                                    acceleration=(0, 5, 0), angular_velocity=(0, 0, 0.33)),
                      0.0)
    assert left.specific_force[1] == pytest.approx(5.0, abs=1e-5)
    assert left.angular_velocity[2] == pytest.approx(0.33, abs=1e-6)


def test_outsim2_blocks() -> None:
    rpy, vel = (0.05, -0.02, 0.4), (12.0, 0.0, 0.0)
    full = outsim.encode2(outsim.OSO_ALL, rpy=rpy, velocity=vel, time_ms=5000, outsim_id=9,
                          inputs=(0.8, 0.0, -0.1, 0.0, 0.0), gear=3, engine_ang_vel=500.0,
                          distances=(120.0, 130.0), steer_torque=2.5)
    assert len(full) == 280 and full[:4] == b"LFST"
    for dec in (outsim.OutSimDecoder(), outsim.OutSimDecoder(opts=0x1FF)):
        s = dec.decode(full, 0.0)
        assert s.t_game == pytest.approx(5.0) and s.extra["id"] == 9
        assert s.extra["throttle"] == pytest.approx(0.8) and s.extra["gear"] == 2
        assert s.extra["rpm"] == pytest.approx(500.0 * 30 / math.pi, rel=1e-6)
        assert s.extra["current_lap_dist"] == pytest.approx(120.0)
        assert s.extra["steer_torque"] == pytest.approx(2.5)
        assert len(s.extra["wheels"]) == 4
        np.testing.assert_allclose(s.rpy, rpy, **F32)
        np.testing.assert_allclose(s.velocity, vel, **F32)
    # main block only, without the header: needs the Opts
    bare = outsim.encode2(outsim.OSO_TIME | outsim.OSO_MAIN, rpy=rpy, time_ms=10)
    dec = outsim.OutSimDecoder(opts=outsim.OSO_TIME | outsim.OSO_MAIN)
    assert dec.decode(bare, 0.0).t_game == pytest.approx(0.01)
    with pytest.raises(DecodeError):
        dec.decode(full, 0.0)
    with pytest.raises(ValueError, match="OSO_MAIN"):
        outsim.OutSimDecoder(opts=outsim.OSO_HEADER | outsim.OSO_TIME)
    with pytest.raises(DecodeError, match="OutSim"):
        outsim.OutSimDecoder().decode(b"LFST" + bytes(13), 0.0)


# ---------------------------------------------------------------------------------- native


def _state(**kw) -> VehicleState:
    base = dict(t_recv=0.0, specific_force=np.array([0.0, 0.0, GRAVITY]),
                angular_velocity=np.zeros(3), t_game=10.0, seq=1,
                rpy=np.zeros(3), velocity=np.zeros(3), position=np.zeros(3))
    base.update(kw)
    return VehicleState(**base)


def test_native_layout_and_round_trip() -> None:
    assert native.PACKET_SIZE == 84
    original = _state(specific_force=np.array([-3.0, 2.0, 9.5]),
                      angular_velocity=np.array([0.1, -0.2, 0.3]),
                      rpy=np.array([0.1, 0.2, -2.9]), velocity=np.array([33.0, -1.0, 0.2]),
                      position=np.array([1000.5, -20.25, 4.0]), t_game=123.456789, seq=77)
    pkt = native.encode_native(original)
    assert len(pkt) == 84 and pkt[:4] == b"CSIM"
    assert struct.unpack_from("<HHId", pkt, 4) == (1, native.FLAGS_ALL, 77, 123.456789)
    s = native.NativeDecoder().decode(pkt, 5.0)
    assert s.t_game == 123.456789 and s.seq == 77 and s.t_recv == 5.0
    for name in ("specific_force", "angular_velocity", "rpy", "velocity", "position"):
        np.testing.assert_allclose(getattr(s, name), getattr(original, name), **F32)
    assert "derived" not in s.extra and s.extra["paused"] is False


def test_native_at_rest_sign_sense_and_derivation() -> None:
    dec = native.NativeDecoder()
    rest = dec.decode(native.encode_native(_state()), 0.0)
    np.testing.assert_allclose(rest.specific_force, [0, 0, GRAVITY], **F32)
    # only orientation and velocity sent: the decoder derives the rest
    flags = native.FLAG_ORIENTATION | native.FLAG_VELOCITY
    dec.reset()
    first = dec.decode(native.encode_native(_state(velocity=np.array([30.0, 0, 0])),
                                            seq=1, timestamp=0.0, flags=flags), 0.0)
    np.testing.assert_allclose(first.specific_force, [0, 0, GRAVITY], **F32)  # static
    brake = dec.decode(native.encode_native(
        _state(velocity=np.array([29.8, 0, 0]), rpy=np.array([0, 0, 0.01])),
        seq=2, timestamp=0.02, flags=flags), 0.02)
    assert brake.specific_force[0] == pytest.approx(-10.0, rel=0.05)  # braking: f_x < 0
    assert brake.angular_velocity[2] == pytest.approx(0.5, rel=1e-3)  # turning left
    assert "specific_force" in brake.extra["derived"]
    # duplicates and late packets are ignored, a restart is accepted
    assert dec.decode(native.encode_native(_state(), seq=2, flags=flags), 0.03) is None
    assert dec.decode(native.encode_native(_state(), seq=1000, timestamp=5.0), 1.0)
    assert dec.decode(native.encode_native(_state(), seq=1, timestamp=0.0), 2.0)


def test_native_errors() -> None:
    dec = native.NativeDecoder()
    pkt = bytearray(native.encode_native(_state()))
    with pytest.raises(DecodeError, match="version"):
        dec.decode(bytes(pkt[:4]) + struct.pack("<H", 2) + bytes(pkt[6:]), 0.0)
    with pytest.raises(DecodeError, match="84"):
        dec.decode(bytes(pkt[:83]), 0.0)
    with pytest.raises(DecodeError, match="magic"):
        dec.decode(b"CSIN" + bytes(pkt[4:]), 0.0)
    quat = bytearray(pkt)
    quat[32:48] = struct.pack("<4f", 0, 0, 0, 0)
    with pytest.raises(DecodeError, match="quaternion"):
        dec.decode(bytes(quat), 0.0)
    nan = bytearray(pkt)
    nan[72:76] = struct.pack("<f", math.nan)
    with pytest.raises(DecodeError, match="non-finite"):
        dec.decode(bytes(nan), 0.0)


# The rotation log of the derived angular velocity, against scipy's (the reference the
# decoder used before its compiled kernel).

_EPS = np.finfo(float).eps


def _hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (x, y, z, w)."""
    av, aw, bv, bw = a[:3], a[3], b[:3], b[3]
    return np.append(aw * bv + bw * av + np.cross(av, bv), aw * bw - av @ bv)


def _block(q: np.ndarray) -> np.ndarray:
    """A decoder output block holding the raw quaternion q and its norm (rows 8-9)."""
    out = np.zeros((10, 3))
    out[8], out[9, 0], out[9, 1] = q[:3], q[3], np.linalg.norm(q)
    return out


def _kernel_rate(q_prev: np.ndarray, q: np.ndarray, dt: float) -> np.ndarray:
    out = _block(q)
    native._rotation_rate(_block(q_prev), out, dt)
    return out[2]


def _scipy_rate(q_prev: np.ndarray, q: np.ndarray, dt: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rel = Rotation.from_quat(q_prev).inv() * Rotation.from_quat(q)  # R_prev^T R
    return rel.as_rotvec() / dt


_unit4 = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).map(np.array).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(lambda q: q / np.linalg.norm(q))
_axis = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array).filter(
    lambda a: np.linalg.norm(a) > 0.1).map(lambda a: a / np.linalg.norm(a))
_angle = st.one_of(st.floats(1e-9, 1e-6), st.floats(1e-6, 1e-2), st.floats(1e-2, 3.0),
                   st.floats(1e-7, 1e-3).map(lambda e: math.pi - e))
"""rad: tiny, small (the series' branch ends at 1e-3), large and near-pi rotations."""
_sign = st.sampled_from([1.0, -1.0])
_scale = st.floats(0.95, 1.05)
"""The wire quaternion's norm (the decoder accepts 0.9-1.1 and normalises)."""
_dt = st.floats(1e-4, 1.0)


@settings(max_examples=400, deadline=None)
@given(q_prev=_unit4, q=_unit4, signs=st.tuples(_sign, _sign),
       scales=st.tuples(_scale, _scale), dt=_dt)
def test_native_rotation_log_equals_scipy_for_any_pair(q_prev, q, signs, scales, dt) -> None:
    """Any two orientations, either sign of either quaternion (q and -q are one rotation),
    any norm the decoder accepts: omega = log(R_prev^T R) / dt equals scipy's to 1e-9
    relative (random pairs rotate by ~1 rad: the round-off floor below is ~1e-16 of it)."""
    qp, qq = signs[0] * scales[0] * q_prev, signs[1] * scales[1] * q
    got, want = _kernel_rate(qp, qq, dt), _scipy_rate(qp, qq, dt)
    if np.linalg.norm(want) * dt > math.pi - 1e-6:  # |w_rel| ~ round-off: phi or -phi
        want = want if got @ want > 0 else -want
    assert np.linalg.norm(got - want) <= 1e-9 * np.linalg.norm(want) + 8 * _EPS / dt


@settings(max_examples=400, deadline=None)
@given(q_prev=_unit4, axis=_axis, angle=_angle, signs=st.tuples(_sign, _sign), dt=_dt)
def test_native_rotation_log_tiny_and_near_pi_rotations(q_prev, axis, angle, signs,
                                                        dt) -> None:
    """q = q_prev (x) exp(angle axis / 2), angle from 1e-9 rad to pi - 1e-7: the kernel's
    omega is angle axis / dt and scipy's answer, to 1e-9 relative plus the floor of the
    problem itself: R_prev^T R of two float64 quaternions is known to ~eps rad only (their
    own rounding), which is 1e-7 of a 1e-9 rad rotation (the next test, from the identity,
    has no such floor)."""
    dq = np.append(math.sin(angle / 2) * axis, math.cos(angle / 2))
    q = _hamilton(q_prev, dq)
    qp, qq = signs[0] * q_prev, signs[1] * q
    got, want = _kernel_rate(qp, qq, dt), _scipy_rate(qp, qq, dt)
    floor = 8 * _EPS / dt
    assert np.linalg.norm(got - want) <= 1e-9 * np.linalg.norm(want) + floor
    assert np.linalg.norm(got - angle * axis / dt) <= 1e-9 * angle / dt + floor


@settings(max_examples=200, deadline=None)
@given(axis=_axis, angle=_angle, sign=_sign, dt=_dt)
def test_native_rotation_log_from_the_identity_to_1e9_relative(axis, angle, sign,
                                                               dt) -> None:
    """From the identity the relative quaternion is q itself (no cancellation): 1e-9
    relative against scipy and against angle axis / dt, down to 1e-9 rad; zero rotation
    gives exactly zero (the small-angle series, no 0/0); exactly pi about an axis gives
    pi axis / dt up to the sign (w = 0: q and -q are the same rotation)."""
    ident = np.array([0.0, 0.0, 0.0, 1.0])
    q = sign * np.append(math.sin(angle / 2) * axis, math.cos(angle / 2))
    got, want = _kernel_rate(ident, q, dt), _scipy_rate(ident, q, dt)
    assert np.linalg.norm(got - want) <= 1e-9 * np.linalg.norm(want)
    assert np.linalg.norm(got - angle * axis / dt) <= 1e-9 * angle / dt
    assert np.array_equal(_kernel_rate(q, q, dt), np.zeros(3))
    flip = _kernel_rate(ident, np.append(axis, 0.0), dt)
    assert min(np.linalg.norm(flip - s * math.pi * axis / dt) for s in (1, -1)) <= (
        1e-12 * math.pi / dt)


def _old_rates(flags: int, stamp: float, sent: dict, prev: tuple | None,
               ) -> tuple[np.ndarray, np.ndarray, dict]:
    """The native decoder's derivation before its kernel (scipy's rotation log, numpy), as
    the reference: (omega, specific force, extra["derived"]) of one accepted packet given
    the previous one's (stamp, R or None, velocity or None)."""
    from scipy.spatial.transform import Rotation

    R = sent["R"] if flags & native.FLAG_ORIENTATION else None
    v = sent["v"] if flags & native.FLAG_VELOCITY else None
    dt = stamp - prev[0] if prev is not None else 0.0
    usable = prev is not None and 0.0 < dt <= 1.0
    derived = {}
    if flags & native.FLAG_ANGULAR_VELOCITY:
        omega = sent["omega"]
    elif usable and R is not None and prev[1] is not None:
        omega = Rotation.from_matrix(prev[1].T @ R).as_rotvec() / dt
        derived["angular_velocity"] = "orientation differences (rotation log)"
    else:
        omega = np.zeros(3)
        derived["angular_velocity"] = "not sent: zero"
    Rw = np.eye(3) if R is None else R
    g_world = np.array([0.0, 0.0, -GRAVITY])
    if flags & native.FLAG_SPECIFIC_FORCE:
        force = sent["force"]
    elif usable and v is not None and prev[2] is not None:
        prev_R = np.eye(3) if prev[1] is None else prev[1]
        force = Rw.T @ ((Rw @ v - prev_R @ prev[2]) / dt - g_world)
        derived["specific_force"] = "velocity differences, minus gravity"
    else:
        force = -(Rw.T @ g_world)
        derived["specific_force"] = "not sent: gravity only (static)"
    return omega, force, derived


_RATE_FLAGS = st.sets(st.sampled_from([native.FLAG_ORIENTATION, native.FLAG_VELOCITY,
                                       native.FLAG_ANGULAR_VELOCITY,
                                       native.FLAG_SPECIFIC_FORCE])).map(sum)
_STEP = st.tuples(_RATE_FLAGS,
                  st.sampled_from([1, 1, 1, 1, 2, 0, -3, -1000]),  # seq step: late, restart
                  st.one_of(st.floats(1e-3, 0.05), st.sampled_from([0.0, -0.01, 1.5])),
                  st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),  # rpy, rad
                  st.lists(st.floats(-40.0, 40.0), min_size=3, max_size=3))  # velocity


@settings(max_examples=150, deadline=None)
@given(steps=st.lists(_STEP, min_size=2, max_size=12))
def test_native_derived_rates_equal_the_scipy_decoder(steps) -> None:
    """A packet stream with any mix of blocks, late packets, restarts, stalled or long
    timestamp steps: every state equals what the scipy/numpy derivation gave (omega and
    specific force within 1e-9, the same ``extra["derived"]``, the same None for a late
    packet), from the float32 values on the wire. A decoder given prepare_next() after
    every packet, as the loop does after each send, decodes the very same states, each
    into arrays of its own."""
    dec, prev, last_seq, seq, stamp = native.NativeDecoder(), None, None, 100, 10.0
    prepared, earlier = native.NativeDecoder(), []
    for flags, seq_step, dt, rpy, vel in steps:
        seq, stamp = seq + seq_step, stamp + dt
        pkt = native.encode_native(
            _state(rpy=np.array(rpy), velocity=np.array(vel),
                   angular_velocity=np.array([0.1, -0.2, 0.3]),
                   specific_force=np.array([1.0, 2.0, 9.0])),
            seq=seq, timestamp=stamp, flags=flags)
        values = np.array(struct.unpack_from("<16f", pkt, 20), dtype=float)
        q = values[3:7] / np.linalg.norm(values[3:7])
        sent = {"R": native.matrix_from_quaternion(q), "v": values[7:10],
                "omega": values[10:13], "force": values[13:16]}
        s = dec.decode(pkt, 0.0)
        p = prepared.decode(pkt, 0.0)
        prepared.prepare_next()
        assert (p is None) == (s is None)
        if p is not None:
            for name in VehicleState.__dataclass_fields__:
                got, want = getattr(p, name), getattr(s, name)
                if isinstance(want, np.ndarray):
                    assert np.array_equal(got, want) and got.dtype == want.dtype, name
                    assert not any(np.shares_memory(got, e) for e in earlier), name
                else:
                    assert got == want, name
            earlier += [a for a in (p.position, p.velocity, p.rpy) if a is not None]
        if last_seq is not None:
            behind = (last_seq - seq) & 0xFFFFFFFF
            if behind < 64:
                assert s is None
                continue
            if behind < 0x80000000:
                prev = None
        assert s is not None
        omega, force, derived = _old_rates(flags, stamp, sent, prev)
        np.testing.assert_allclose(s.angular_velocity, omega, rtol=0, atol=1e-9)
        np.testing.assert_allclose(s.specific_force, force, rtol=0, atol=1e-9)
        assert s.extra.get("derived") == (derived or None)
        prev = (stamp, sent["R"] if flags & native.FLAG_ORIENTATION else None,
                sent["v"] if flags & native.FLAG_VELOCITY else None)
        last_seq = seq


def test_native_derived_omega_of_a_1khz_stream_equals_scipy() -> None:
    """A 1 kHz stream without the angular velocity block (a game that sends orientation,
    velocity and specific force), turning up to 3 rad/s: the derived omega equals scipy's
    rotation log of R_prev^T R within 1e-9 rad/s, and the body rate of the trajectory
    within the float32 quantisation of the quaternions."""
    from scipy.spatial.transform import Rotation

    dec = native.NativeDecoder()
    flags = native.FLAGS_ALL & ~native.FLAG_ANGULAR_VELOCITY
    t = np.arange(2000) * 1e-3
    rpy = np.stack([0.2 * np.sin(3 * t), 0.1 * np.cos(2 * t), 3.0 * t], axis=1)
    R_prev = None
    worst = 0.0
    for k in range(len(t)):
        pkt = native.encode_native(_state(rpy=rpy[k]), seq=k + 1, timestamp=float(t[k]),
                                   flags=flags)
        q = np.array(struct.unpack_from("<4f", pkt, 32), dtype=float)
        R = native.matrix_from_quaternion(q / np.linalg.norm(q))
        s = dec.decode(pkt, 0.0)
        if R_prev is not None:
            want = Rotation.from_matrix(R_prev.T @ R).as_rotvec() / 1e-3
            worst = max(worst, float(np.max(np.abs(s.angular_velocity - want))))
            assert s.extra["derived"]["angular_velocity"].startswith("orientation")
        R_prev = R
    assert worst <= 1e-9
    assert s.angular_velocity[2] == pytest.approx(3.0, abs=0.05)  # yaw rate, body z


# ------------------------------------------------------------------- registry and detection


def _sample_datagrams() -> dict[str, list[bytes]]:
    samples = dirt.load_capture(shared_data(DIRT_CAPTURE))
    forza = shared_data("telemetry/forza_fh4_one_packet.bin").read_bytes()
    raw = shared_data("telemetry/f1_24_full_lap.bin").read_bytes()
    (count,) = struct.unpack_from("<I", raw, 0)
    off, f1 = 4, []
    for _ in range(count):
        _, length = struct.unpack_from("<fI", raw, off)
        f1.append(raw[off + 8:off + 8 + length])
        off += 8 + length
    return {
        "dirt": [struct.pack("<66f", *samples[:, k]) for k in (0, 3000, 9000)],
        "beamng": [beamng.encode((0.1, 0.0, 1.0)), *BNG_REAL.values()],
        "outsim": [outsim.encode(), outsim.encode(outsim_id=1), outsim.encode2(0xFF),
                   outsim.encode2(0x1FF), outsim.encode2(outsim.OSO_HEADER | outsim.OSO_MAIN)],
        "native": [native.encode_native(_state())],
        "forza": [forza],
        "f1": f1[:40],
    }


@pytest.fixture(scope="module")
def datagrams() -> dict[str, list[bytes]]:
    return _sample_datagrams()


def test_detect_each_format(datagrams) -> None:
    for name, packets in datagrams.items():
        for pkt in packets:
            assert detect(pkt) == name, (name, len(pkt))
    for garbage in (b"", b"\x00", bytes(100), b"BNG1" + bytes(10), b"CSIM" + bytes(83),
                    bytes(range(200)), b"LFST" + bytes(7)):
        assert detect(garbage) is None
    # DiRT floats never pass for an F1 header
    samples = dirt.load_capture(shared_data(DIRT_CAPTURE))
    assert all(detect(struct.pack("<66f", *c)) == "dirt" for c in samples.T[::7])


def test_registry() -> None:
    assert {"dirt", "beamng", "outsim", "native", "forza", "f1"} <= set(DECODERS)
    for name in ("dirt", "beamng", "outsim", "native"):
        decoder = make_decoder(name)
        assert decoder.name == name and isinstance(decoder, Decoder)
    assert isinstance(make_decoder("auto"), AutoDecoder)
    with pytest.raises(ValueError, match="known"):
        make_decoder("gran-turismo")
    assert issubclass(DecoderUnavailableError, ImportError)


def test_auto_decoder_delegates_and_counts(datagrams) -> None:
    auto = AutoDecoder()
    assert isinstance(auto, Decoder)
    for name in ("dirt", "beamng", "outsim", "native"):
        for pkt in datagrams[name]:
            state = auto.decode(pkt, 0.0)
            if state is not None:
                assert state.source == name
                _finite(state)
        assert auto.counts[name] == len(datagrams[name])
    assert auto.decoder_for("dirt") is auto.decoder_for("dirt")  # state kept
    with pytest.raises(DecodeError, match="unrecognised"):
        auto.decode(b"hello", 0.0)


# -------------------------------------------------------------------------------- fuzzing

_FUZZ = settings(max_examples=150, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture,
                                        HealthCheck.too_slow])
_OWN = ("dirt", "beamng", "outsim", "native")


def _fuzz_seeds() -> list[bytes]:
    """Valid datagrams to mutate: encoded ones, the real BeamNG ones, and (where the shared
    data is present; fuzzing must not skip) real DiRT, Forza and F1 datagrams."""
    seeds = [beamng.encode((0.1, 0.0, 1.0)), *BNG_REAL.values(), outsim.encode(),
             outsim.encode(outsim_id=1), outsim.encode2(0x1FF), native.encode_native(_state()),
             dirt.encode({"run_time": 1.0, "lap_time": 1.0, "roll_x": 1.0, "pitch_z": 1.0,
                          "speed": 10.0, "vel_z": 10.0})]
    if (SHARED_DATA / DIRT_CAPTURE).exists():
        seeds += [p for name in ("dirt", "forza", "f1") for p in _sample_datagrams()[name][:3]]
    return seeds


def _check(decoder: Decoder, datagram: bytes) -> None:
    try:
        state = decoder.decode(datagram, 0.0)
    except DecodeError:
        return
    if state is not None:
        assert isinstance(state, VehicleState)
        _finite(state)


def _mutations() -> st.SearchStrategy[bytes]:
    real = _fuzz_seeds()

    @st.composite
    def mutate(draw: st.DrawFn) -> bytes:
        pkt = bytearray(draw(st.sampled_from(real)))
        kind = draw(st.sampled_from(["truncate", "extend", "flip", "float"]))
        if kind == "truncate":
            return bytes(pkt[:draw(st.integers(0, len(pkt)))])
        if kind == "extend":
            return bytes(pkt) + draw(st.binary(min_size=1, max_size=16))
        if kind == "flip":
            for _ in range(draw(st.integers(1, 8))):
                i = draw(st.integers(0, len(pkt) - 1))
                pkt[i] ^= 1 << draw(st.integers(0, 7))
            return bytes(pkt)
        i = draw(st.integers(0, max(0, len(pkt) - 4)))
        pkt[i:i + 4] = struct.pack("<f", draw(st.sampled_from(
            [math.nan, math.inf, -math.inf, 3.0e38, -3.0e38, 1e-40])))
        return bytes(pkt)

    return mutate()


_ANY = st.one_of(st.binary(max_size=400),
                 st.sampled_from([64, 68, 84, 88, 264, 272, 280]).flatmap(
                     lambda n: st.binary(min_size=n, max_size=n)),
                 st.binary(min_size=84, max_size=84).map(lambda b: b"CSIM\x01\x00" + b[6:]),
                 st.binary(min_size=88, max_size=88).map(lambda b: b"BNG1" + b[4:]),
                 st.binary(min_size=276, max_size=276).map(lambda b: b"LFST" + b),
                 _mutations())


@_FUZZ
@given(datagram=_ANY)
def test_fuzz_every_decoder(datagram: bytes) -> None:
    for name in _OWN:
        _check(make_decoder(name), datagram)


@_FUZZ
@given(stream=st.lists(_ANY, min_size=1, max_size=8))
def test_fuzz_auto_decoder_stream(stream: list[bytes]) -> None:
    auto = AutoDecoder()
    stateful = [dirt.DirtDecoder(), native.NativeDecoder()]
    for datagram in stream:
        _check(auto, datagram)
        for decoder in stateful:
            _check(decoder, datagram)


def test_an_outsim_packet_that_looks_like_an_f1_header_is_still_outsim() -> None:
    """Found by the encoder round trips: time_ms = 24 * 65536 + 2024 puts 2024 and 24 in
    the first bytes, which an F1 23-25 header also has."""
    from bridge.decoders import detect, outsim

    datagram = outsim.encode(time_ms=24 * 65536 + 2024)
    assert detect(datagram) == "outsim"


def test_native_kernel_arrays_and_buffer_types() -> None:
    """One compiled call decodes a packet: the state's vectors are writable, contiguous
    float64 (the type every later kernel was compiled for), any bytes-like datagram
    decodes the same, and a bad quaternion or a non-finite block is still refused."""
    pkt = native.encode_native(_state(rpy=np.array([0.3, -0.2, 2.5]),
                                      velocity=np.array([3.0, 4.0, 0.0])), seq=5)
    ref = native.NativeDecoder().decode(pkt, 1.0)
    for data in (bytearray(pkt), memoryview(pkt)):
        got = native.NativeDecoder().decode(data, 1.0)
        for name in ("specific_force", "angular_velocity", "rpy", "velocity", "position"):
            a = getattr(got, name)
            assert a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
            assert np.array_equal(a, getattr(ref, name))
    assert ref.extra["speed"] == 5.0
    bad = bytearray(pkt)
    struct.pack_into("<4f", bad, 32, 0.5, 0.0, 0.0, 0.5)  # norm 0.71
    with pytest.raises(DecodeError, match="unit quaternion"):
        native.NativeDecoder().decode(bytes(bad), 1.0)
    struct.pack_into("<f", bad, 72, math.nan)  # specific force x
    with pytest.raises(DecodeError, match="0x10"):
        native.NativeDecoder().decode(bytes(bad), 1.0)
    # a non-finite value in a block whose flag is clear is ignored, as before
    flags = native.FLAGS_ALL & ~native.FLAG_POSITION
    pkt = bytearray(native.encode_native(_state(), seq=6, flags=flags))
    struct.pack_into("<f", pkt, 20, math.inf)
    assert native.NativeDecoder().decode(bytes(pkt), 1.0).position is None


def test_native_fast_state_equals_the_dataclass_and_packets_own_their_arrays() -> None:
    """The decoder builds its VehicleState through the slots (no frozen ``__init__``): the
    same fields and extra as the constructor, in the same order; each packet's vectors are
    rows of its own output block, so decoding the next packet (or a malformed one, which
    reuses the input buffer) leaves the previous state's values alone."""
    dec = native.NativeDecoder()
    a_in = _state(rpy=np.array([0.1, 0.2, 0.3]), velocity=np.array([3.0, 4.0, 0.0]),
                  position=np.array([1.0, 2.0, 3.0]), seq=1, t_game=0.5)
    a = dec.decode(native.encode_native(a_in), 2.0)
    ref = VehicleState(t_recv=2.0, specific_force=a.specific_force.copy(),
                       angular_velocity=a.angular_velocity.copy(), source="native",
                       t_game=0.5, seq=1, rpy=a.rpy.copy(), velocity=a.velocity.copy(),
                       position=a.position.copy(),
                       extra={"flags": native.FLAGS_ALL, "paused": False, "speed": 5.0})
    for name in VehicleState.__dataclass_fields__:
        got, want = getattr(a, name), getattr(ref, name)
        if isinstance(want, np.ndarray):
            assert got.shape == (3,) and np.array_equal(got, want), name
        else:
            assert got == want and type(got) is type(want), name
    assert list(a.extra) == ["flags", "paused", "speed"]
    with pytest.raises(AttributeError):
        a.seq = 2  # type: ignore[misc]  # still frozen
    kept = {n: getattr(a, n).copy() for n in ("specific_force", "rpy", "velocity", "position")}
    b = dec.decode(native.encode_native(_state(rpy=np.array([-0.5, 0.0, 1.0]),
                                               velocity=np.array([9.0, 0.0, 0.0]),
                                               position=np.array([7.0, 8.0, 9.0]), seq=2)), 3.0)
    bad = bytearray(native.encode_native(_state(seq=3)))
    struct.pack_into("<f", bad, 72, math.nan)
    with pytest.raises(DecodeError, match="0x10"):
        dec.decode(bytes(bad), 4.0)
    for name, values in kept.items():
        assert np.array_equal(getattr(a, name), values), name
        assert not np.shares_memory(getattr(a, name), getattr(b, name)), name
    assert b.extra["speed"] == 9.0 and b.position.tolist() == [7.0, 8.0, 9.0]
    # a paused packet without velocity: no speed, the pause flag kept
    c = dec.decode(native.encode_native(_state(seq=4, velocity=None, extra={"paused": True})),
                   5.0)
    assert c.velocity is None and c.extra == {"flags": c.extra["flags"], "paused": True}
    assert c.extra["flags"] & native.FLAG_PAUSED
