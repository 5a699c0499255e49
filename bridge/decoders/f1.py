"""EA / Codemasters F1 23, F1 24 and F1 25 UDP telemetry (packet formats 2023-2025) -> VehicleState.

Protocol
--------
The game sends several packet types to port 20777 (20-60 Hz, set in the menus), each a
little-endian, packed datagram that starts with the 29-byte ``PacketHeader``:
``packetFormat`` u16 (2023/2024/2025) at 0, ``gameYear`` u8 2, ``gameMajorVersion`` u8 3,
``gameMinorVersion`` u8 4, ``packetVersion`` u8 5, ``packetId`` u8 6, ``sessionUID`` u64 7,
``sessionTime`` f32 15, ``frameIdentifier`` u32 19, ``overallFrameIdentifier`` u32 23,
``playerCarIndex`` u8 27, ``secondaryPlayerCarIndex`` u8 28. Packet ids 0-15 exist (15,
LapPositions, since F1 25). Two carry motion:

* **Motion** (id 0, 1349 bytes in all three formats): header + 22 x 60-byte
  ``CarMotionData``: worldPosition X/Y/Z f32 (m), worldVelocity X/Y/Z f32 (m/s),
  worldForwardDir X/Y/Z i16, worldRightDir X/Y/Z i16 (unit vectors x 32767), gForceLateral,
  gForceLongitudinal, gForceVertical f32, yaw, pitch, roll f32 (rad). We use car
  ``playerCarIndex``; an index >= 22 (255: spectating) gives ``None``.
* **MotionEx** (id 13, player car only; 217 bytes in 2023, 237 in 2024 (+ front/rear aero
  height, front/rear roll angle, chassis yaw), 273 in 2025 (+ chassis pitch, wheel camber
  and camber gain x 4)): header + 8 x float[4] wheel arrays, heightOfCOGAboveGround, then
  localVelocity X/Y/Z, angularVelocity X/Y/Z, angularAcceleration X/Y/Z, frontWheelsAngle
  (floats 32-42 of the body, bytes 157-200 of the packet in every format).

Every other packet id is valid but carries no motion for us: ``decode`` returns ``None``.
Source of the layout: EA's "F1 23 / F1 24 / F1 25 UDP Specification" (EA Answers HQ forum;
its C++ header "Motion - 1349 bytes", "Motion Ex - 273 bytes" for F1 25); the 1349 / 237
byte sizes and the 2024 header are checked on the capture ``telemetry/f1_24_full_lap.bin``
(github DavidHlavacek/IT52-NHLSF1).

Axes and units, determined from that capture (F1 24, 91 Motion and 73 MotionEx packets;
the tests recheck every statement)
----------------------------------------------------------------------------------------
* World: **y is up** (height -6..4 m over the lap; forward and right vectors have y ~ 0),
  x and z horizontal; ``forward x right = -y`` with the numbers as sent, so the game world
  (x, y, z) is **right-handed** (physically forward x right = down).
* Body frame (ISO 8855): ``R = [f, -r, f x (-r)]`` (columns: forward, left, up in world
  coordinates), Gram-Schmidt orthonormalised, mapped into the right-handed z-up world
  ``(x_w, y_w, z_w) = (z, x, y)`` of the game (the map of :mod:`bridge.decoders.dirt`).
  ``rpy`` = roll, pitch, yaw of that R. They equal the game's ``roll``, ``pitch``, ``yaw``
  fields (to 2e-3 rad on the capture): the game's yaw is atan2(f_x, f_z), growing in left
  turns; its pitch is positive nose-down and its roll positive right-side-down, as ISO.
* ``gForceLongitudinal``, ``gForceLateral``, ``gForceVertical`` are the **kinematic**
  acceleration of the car in g along ISO x (forward), y (**left**) and z (up), gravity
  **not** included: they match the world-velocity differences of consecutive frames
  rotated into the body frame (e.g. -3.88 g vs -3.80 g under braking, -2.13 vs -2.09 g
  lateral in a right turn), and gForceVertical is 0 +- 0.2 g on the straights (0 exactly
  at rest in the garage), not 1 g. Hence **specific force** (derived, listed in
  ``extra["derived"]``): ``f = 9.81 (g_lon, g_lat, g_vert) + R^T (0, 0, +9.81)``.
* MotionEx ``localVelocity`` is in car axes X **left**, Y up, Z forward (it equals
  R^T v as (v_y, v_z, v_x): 3.34 m/s of sideslip to the left in a right turn).
  MotionEx ``angularVelocity`` however is in **world** axes (x, y up, z), despite sitting
  next to it: it matches the orientation differences of consecutive Motion frames
  expressed in world axes (e.g. (0.022, -0.880, -0.035) rad/s against (0.021, -0.878,
  -0.036) in a right-hand hairpin; on a straight heading -z, (0.006, -0.004, -0.006)
  against (0.008, -0.004, -0.007), where car axes would give the opposite sign of x and
  z). So ``omega_body = R^T P omega_world``, P = (z, x, y).

Angular velocity: from the latest MotionEx when its ``sessionTime`` is within
:data:`MOTION_EX_MAX_AGE` of the Motion packet (same session), converted with the Motion
packet's R (``extra["angular_velocity_source"] = "motion_ex"``); else derived from
successive Motion orientations, ``omega = log(R_prev^T R) / dt`` with dt from
``sessionTime`` (0 < dt <= :data:`MAX_DERIVE_DT`; ``"orientation"``, listed as derived);
else zero (``"none"``, derived). ``t_game`` = ``sessionTime``, ``seq`` =
``overallFrameIdentifier`` (it does not go back after flashbacks). ``velocity`` = R^T v;
``position`` = P p (m, z-up world). Non-finite floats, or forward/right vectors that are not
an orthogonal pair of unit vectors, raise :class:`DecodeError`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bridge.decoders.base import DecodeError
from cdpr.rotation import rpy_from_matrix
from washout.messages import GRAVITY, VehicleState

FloatArray = NDArray[np.float64]

SOURCE = "f1"
PACKET_FORMATS = (2023, 2024, 2025)
HEADER = struct.Struct("<HBBBBBQfIIBB")
"""packetFormat, gameYear, major, minor, packetVersion, packetId, sessionUID, sessionTime,
frameIdentifier, overallFrameIdentifier, playerCarIndex, secondaryPlayerCarIndex."""
HEADER_SIZE = HEADER.size  # 29
CAR_MOTION = struct.Struct("<6f6h6f")
"""One CarMotionData: position, velocity, forward (i16), right (i16), g-forces, yaw/pitch/roll."""
NUM_CARS = 22
MOTION_ID = 0
MOTION_EX_ID = 13
MAX_PACKET_ID = 15
MOTION_SIZE = HEADER_SIZE + NUM_CARS * CAR_MOTION.size  # 1349
MOTION_EX_SIZES = {2023: 217, 2024: 237, 2025: 273}
"""MotionEx size per packet format (47, 52, 61 floats after the header)."""
MOTION_EX_BLOCK = struct.Struct("<11f")
"""heightOfCOG, localVelocity xyz, angularVelocity xyz, angularAcceleration xyz,
frontWheelsAngle: floats 32-42 of the MotionEx body."""
MOTION_EX_BLOCK_OFFSET = HEADER_SIZE + 32 * 4  # 157
MOTION_EX_MAX_AGE = 0.1
"""Largest |sessionTime(Motion) - sessionTime(MotionEx)| for which the MotionEx angular
velocity is used, s (a few frames at 60 Hz, two at 20 Hz)."""
MAX_DERIVE_DT = 0.2
"""Largest sessionTime step over which angular velocity is derived from orientations, s."""
UNIT_TOLERANCE = 0.05
"""Allowed error of |forward|, |right| (1 after /32767) and of forward . right (0)."""

GAME_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Game world (x, y up, z) -> right-handed z-up world (z, x, y)."""


def parse_header(datagram: bytes) -> tuple[Any, ...]:
    """The 12 header fields, after checking length and packet format.

    Raises
    ------
    DecodeError
        Shorter than 29 bytes, an unsupported ``packetFormat`` or an unknown ``packetId``.
    """
    if len(datagram) < HEADER_SIZE:
        raise DecodeError(f"F1 datagram of {len(datagram)} bytes is shorter than the "
                          f"{HEADER_SIZE}-byte header")
    header = HEADER.unpack_from(datagram)
    if header[0] not in PACKET_FORMATS:
        raise DecodeError(f"F1 packetFormat {header[0]} not supported (2023, 2024, 2025)")
    if header[5] > MAX_PACKET_ID:
        raise DecodeError(f"F1 packetId {header[5]} unknown (0-{MAX_PACKET_ID})")
    return header


def encode_header(packet_id: int, session_time: float = 0.0, frame: int = 0,
                  packet_format: int = 2024, session_uid: int = 0,
                  overall_frame: int | None = None, player_car: int = 0,
                  secondary_car: int = 255, game_version: tuple[int, int] = (1, 0),
                  packet_version: int = 1) -> bytes:
    """The 29-byte ``PacketHeader`` (``gameYear`` = ``packet_format`` - 2000)."""
    frame &= 0xFFFFFFFF
    overall = frame if overall_frame is None else overall_frame & 0xFFFFFFFF
    return HEADER.pack(packet_format, packet_format - 2000, game_version[0], game_version[1],
                       packet_version, packet_id, session_uid & 0xFFFFFFFFFFFFFFFF,
                       float(session_time), frame, overall, player_car, secondary_car)


def encode_motion(car: Sequence[float], **header: Any) -> bytes:
    """A Motion packet (id 0, 1349 bytes): ``car`` (the 18 values of :data:`CAR_MOTION`, as
    sent) at ``playerCarIndex`` (``header["player_car"]``, default 0), the other 21 cars
    zero; ``header`` goes to :func:`encode_header`."""
    index = int(header.get("player_car", 0))
    out = bytearray(MOTION_SIZE)
    out[:HEADER_SIZE] = encode_header(MOTION_ID, **header)
    CAR_MOTION.pack_into(out, HEADER_SIZE + index * CAR_MOTION.size, *car)
    return bytes(out)


def encode_motion_ex(block: Sequence[float], **header: Any) -> bytes:
    """A MotionEx packet (id 13, size of ``header["packet_format"]``, default 2024) with the
    11 floats of :data:`MOTION_EX_BLOCK` (heightOfCOG, localVelocity, angularVelocity,
    angularAcceleration, frontWheelsAngle; as sent) and every other float zero."""
    out = bytearray(MOTION_EX_SIZES[int(header.get("packet_format", 2024))])
    out[:HEADER_SIZE] = encode_header(MOTION_EX_ID, **header)
    MOTION_EX_BLOCK.pack_into(out, MOTION_EX_BLOCK_OFFSET, *map(float, block))
    return bytes(out)


def body_matrix(forward: tuple[int, int, int], right: tuple[int, int, int]) -> FloatArray:
    """World (z-up, P-mapped) <- body rotation from the int16 forward/right vectors.

    Raises
    ------
    DecodeError
        If the vectors are not (nearly) orthogonal unit vectors.
    """
    ex, ey, ez = body_axes(forward, right)
    return np.array(((ex[0], ey[0], ez[0]), (ex[1], ey[1], ez[1]), (ex[2], ey[2], ez[2])))


Vec3 = tuple[float, float, float]


def body_axes(forward: tuple[int, int, int], right: tuple[int, int, int],
              ) -> tuple[Vec3, Vec3, Vec3]:
    """The columns (body x, y, z in the world) of :func:`body_matrix`, as floats."""
    # GAME_TO_WORLD @ v = (v_z, v_x, v_y); scalar maths (one 3x3 per packet: numpy's
    # per-call overhead, np.cross ~45 us here, would dominate the decode)
    fx, fy, fz = forward[2] / 32767.0, forward[0] / 32767.0, forward[1] / 32767.0
    rx, ry, rz = right[2] / 32767.0, right[0] / 32767.0, right[1] / 32767.0
    nf = math.sqrt(fx * fx + fy * fy + fz * fz)
    nr = math.sqrt(rx * rx + ry * ry + rz * rz)
    fr = fx * rx + fy * ry + fz * rz
    if abs(nf - 1.0) > UNIT_TOLERANCE or abs(nr - 1.0) > UNIT_TOLERANCE \
            or abs(fr) > UNIT_TOLERANCE:
        raise DecodeError(f"F1 Motion: forward/right are not orthonormal (|f| = {nf:.3f}, "
                          f"|r| = {nr:.3f}, f.r = {fr:.3f})")
    ex = (fx / nf, fy / nf, fz / nf)
    d = ex[0] * -rx + ex[1] * -ry + ex[2] * -rz  # ex . (-r)
    ey = (-rx - d * ex[0], -ry - d * ex[1], -rz - d * ex[2])
    ne = math.sqrt(ey[0] * ey[0] + ey[1] * ey[1] + ey[2] * ey[2])
    ey = (ey[0] / ne, ey[1] / ne, ey[2] / ne)
    ez = (ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2],
          ex[0] * ey[1] - ex[1] * ey[0])
    return ex, ey, ez


def log_rotation(R: FloatArray) -> FloatArray:
    """Rotation vector (axis x angle, rad) of a rotation matrix, angle in [0, pi)."""
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = math.sqrt(w @ w)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    angle = math.atan2(s, c)
    if s < 1e-12:
        return w
    return w * (angle / s)


class F1Decoder:
    """F1 23/24/25 UDP -> :class:`VehicleState` (keeps the last MotionEx and orientation)."""

    name = SOURCE

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the stored MotionEx and the previous orientation."""
        self._ex: tuple[int, float, tuple[float, ...]] | None = None
        self._prev: tuple[int, float, FloatArray] | None = None

    def matches(self, datagram: bytes) -> bool:
        """True for a supported header whose Motion / MotionEx has the right size."""
        try:
            header = parse_header(datagram)
        except DecodeError:
            return False
        if header[5] == MOTION_ID:
            return len(datagram) == MOTION_SIZE
        if header[5] == MOTION_EX_ID:
            return len(datagram) == MOTION_EX_SIZES[header[0]]
        return True

    def decode(self, datagram: bytes, t_recv: float) -> VehicleState | None:
        """Decode one datagram received at monotonic time ``t_recv`` (s).

        Returns
        -------
        VehicleState or None
            A state for a Motion packet of the player car; None for every other packet
            (a MotionEx is stored for the next Motion packet).

        Raises
        ------
        DecodeError
            Bad header, wrong size for Motion / MotionEx, non-finite values, degenerate
            orientation vectors.
        """
        header = parse_header(datagram)
        fmt, packet_id, uid, t_session = header[0], header[5], header[6], header[7]
        if packet_id == MOTION_EX_ID:
            self._store_motion_ex(datagram, fmt, uid, t_session)
            return None
        if packet_id != MOTION_ID:
            return None
        if len(datagram) != MOTION_SIZE:
            raise DecodeError(f"F1 Motion packet of {len(datagram)} bytes, expected "
                              f"{MOTION_SIZE}")
        if not math.isfinite(t_session):
            raise DecodeError("F1 header: non-finite sessionTime")
        car = header[10]
        if car >= NUM_CARS:
            return None
        m = CAR_MOTION.unpack_from(datagram, HEADER_SIZE + car * CAR_MOTION.size)
        floats = m[0:6] + m[12:18]
        if not math.isfinite(sum(floats)):
            raise DecodeError(f"F1 Motion: non-finite value in car {car}")
        axes = body_axes(m[6:9], m[9:12])
        ex, ey, ez = axes
        R = np.array(((ex[0], ey[0], ez[0]), (ex[1], ey[1], ez[1]), (ex[2], ey[2], ez[2])))
        g_lat, g_lon, g_vert, yaw, pitch, roll = m[12:18]
        # R^T (0, 0, g) and R^T v, written out (GAME_TO_WORLD @ v = (v_z, v_x, v_y))
        specific_force = (GRAVITY * g_lon + ex[2] * GRAVITY, GRAVITY * g_lat + ey[2] * GRAVITY,
                          GRAVITY * g_vert + ez[2] * GRAVITY)
        velocity = _to_body(axes, (m[5], m[3], m[4]))
        speed = math.sqrt(velocity[0] * velocity[0] + velocity[1] * velocity[1]
                          + velocity[2] * velocity[2])
        derived = ["specific_force"]
        extra: dict[str, Any] = {
            "speed": speed, "g_lat": g_lat, "g_lon": g_lon,
            "g_vert": g_vert, "game_rpy": (roll, pitch, yaw), "frame": header[8],
            "packet_format": fmt, "session_uid": uid, "car_index": car,
        }
        omega, src = self._angular_velocity(R, axes, uid, t_session)
        if src != "motion_ex":
            derived.append("angular_velocity")
        extra["angular_velocity_source"] = src
        extra["derived"] = derived
        self._prev = (uid, t_session, R)
        if not math.isfinite(sum(specific_force) + sum(velocity) + sum(omega) + speed):
            raise DecodeError("F1 Motion: values overflow in the conversion")
        return VehicleState(t_recv=t_recv, specific_force=np.array(specific_force),
                            angular_velocity=np.array(omega), source=SOURCE,
                            t_game=float(t_session), seq=header[9], rpy=rpy_from_matrix(R),
                            velocity=np.array(velocity),
                            position=np.array((float(m[2]), float(m[0]), float(m[1]))),
                            extra=extra)

    def _store_motion_ex(self, datagram: bytes, fmt: int, uid: int, t_session: float) -> None:
        expected = MOTION_EX_SIZES[fmt]
        if len(datagram) != expected:
            raise DecodeError(f"F1 MotionEx (format {fmt}) of {len(datagram)} bytes, "
                              f"expected {expected}")
        block = MOTION_EX_BLOCK.unpack_from(datagram, MOTION_EX_BLOCK_OFFSET)
        if not math.isfinite(sum(block) + t_session):
            raise DecodeError("F1 MotionEx: non-finite value")
        self._ex = (uid, t_session, block)

    def _angular_velocity(self, R: FloatArray, axes: tuple[Vec3, Vec3, Vec3], uid: int,
                          t_session: float) -> tuple[Sequence[float], str]:
        if self._ex is not None:
            ex_uid, ex_t, block = self._ex
            if ex_uid == uid and abs(t_session - ex_t) <= MOTION_EX_MAX_AGE:
                return _to_body(axes, (block[6], block[4], block[5])), "motion_ex"
        if self._prev is not None:
            prev_uid, prev_t, R_prev = self._prev
            dt = t_session - prev_t
            if prev_uid == uid and 0.0 < dt <= MAX_DERIVE_DT:
                return (log_rotation(R_prev.T @ R) / dt).tolist(), "orientation"
        return (0.0, 0.0, 0.0), "none"


def _to_body(axes: tuple[Vec3, Vec3, Vec3], v: Sequence[float]) -> Vec3:
    """R^T v for R with columns ``axes`` (world -> body)."""
    ex, ey, ez = axes
    return (ex[0] * v[0] + ex[1] * v[1] + ex[2] * v[2],
            ey[0] * v[0] + ey[1] * v[1] + ey[2] * v[2],
            ez[0] * v[0] + ez[1] * v[1] + ez[2] * v[2])
