"""cablesim native telemetry (``CSIM`` version 1, 84 bytes) -> :class:`VehicleState`.

Our own format for custom Unity/Unreal games that can send what a motion platform needs
(seed 001 paper 7 streams 12+ values: position, orientation, velocity, angular
velocity...). The full specification, with a C# struct and a Unity sender, is
``docs/native_protocol.md``; in short, little-endian, packed, no padding:

====== ======= ================== =====================================================
offset type    field              meaning
====== ======= ================== =====================================================
0      char[4] magic              ``b"CSIM"``
4      u16     version            1
6      u16     flags              which blocks are valid (:data:`FLAG_POSITION`...)
8      u32     sequence           +1 per packet (wraps)
12     f64     timestamp          s, game clock
20     f32[3]  position           m, world (x forward, y left, z up)
32     f32[4]  orientation        quaternion x, y, z, w: world <- body
48     f32[3]  velocity           m/s, body axes
60     f32[3]  angular_velocity   rad/s, body axes
72     f32[3]  specific_force     m/s^2, body axes, acceleration - gravity
                                  ((0, 0, +9.81) at rest on flat ground)
====== ======= ================== =====================================================

Body axes are ISO 8855 (x forward, y left, z up), the vehicle frame of DESIGN.md, so the
decoder converts nothing. Blocks whose flag is clear are ignored (send zeros). Missing
angular velocity is derived from successive orientations (rotation log over the
timestamp step, body axes: ``log(R_prev^T R) / dt``, :func:`_rotation_rate`); a missing
specific force from successive velocities (``R^T (d(R v)/dt - g)``), or, without
velocities, the static ``R^T (0, 0, 9.81)``; derived fields are named in
``extra["derived"]``. Duplicate or slightly late packets (sequence 1-63 behind the last)
decode to None; a larger jump backwards is a restart and resets the derivatives.
Flag bit 15 (:data:`FLAG_PAUSED`) reports a paused game (``extra["paused"]``).
"""

from __future__ import annotations

import math
import struct

import numpy as np
from numpy.typing import NDArray

from bridge.decoders.base import DecodeError
from cdpr.fastinit import slot_filler
from cdpr.jit import kernel
from cdpr.rotation import quaternion_from_rpy
from washout.messages import GRAVITY, VehicleState

FloatArray = NDArray[np.float64]

SOURCE = "native"
MAGIC = b"CSIM"
VERSION = 1
_STRUCT = struct.Struct("<4sHHId16f")
PACKET_SIZE = _STRUCT.size  # 84

FLAG_POSITION = 0x01
FLAG_ORIENTATION = 0x02
FLAG_VELOCITY = 0x04
FLAG_ANGULAR_VELOCITY = 0x08
FLAG_SPECIFIC_FORCE = 0x10
FLAG_PAUSED = 0x8000
FLAGS_ALL = (FLAG_POSITION | FLAG_ORIENTATION | FLAG_VELOCITY | FLAG_ANGULAR_VELOCITY
             | FLAG_SPECIFIC_FORCE)

GRAVITY_WORLD = np.array([0.0, 0.0, -GRAVITY])
_BLOCKS = ((FLAG_POSITION, 0, 3), (FLAG_ORIENTATION, 3, 7), (FLAG_VELOCITY, 7, 10),
           (FLAG_ANGULAR_VELOCITY, 10, 13), (FLAG_SPECIFIC_FORCE, 13, 16))
"""(flag, start, stop) of each block in the 16 floats after the header."""
_LATE_WINDOW = 64
"""Packets up to this many sequence numbers behind the last are late, not a restart."""
_MAX_DERIVATIVE_DT = 1.0
"""s; older previous samples are not differenced."""


def matrix_from_quaternion(q: FloatArray) -> FloatArray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def encode_native(state: VehicleState, seq: int | None = None,
                  timestamp: float | None = None, flags: int | None = None) -> bytes:
    """The ``CSIM`` datagram of a vehicle state (what a game sends).

    Parameters
    ----------
    state : VehicleState
        ``rpy`` (R = Rz Ry Rx) becomes the orientation quaternion; absent fields
        (None) clear their flag and are sent as zeros; ``extra["paused"]`` sets bit 15.
    seq : int, optional
        Sequence number (default ``state.seq`` or 0).
    timestamp : float, optional
        s (default ``state.t_game``, else ``state.t_recv``).
    flags : int, optional
        Override the flags computed from the fields present.
    """
    zero3 = (0.0, 0.0, 0.0)
    auto = FLAG_ANGULAR_VELOCITY | FLAG_SPECIFIC_FORCE
    pos = zero3 if state.position is None else tuple(map(float, state.position))
    auto |= 0 if state.position is None else FLAG_POSITION
    if state.rpy is None:
        quat: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0)
    else:
        quat = tuple(map(float, quaternion_from_rpy(*map(float, state.rpy))))
        auto |= FLAG_ORIENTATION
    vel = zero3 if state.velocity is None else tuple(map(float, state.velocity))
    auto |= 0 if state.velocity is None else FLAG_VELOCITY
    if state.extra.get("paused"):
        auto |= FLAG_PAUSED
    if seq is None:
        seq = state.seq if state.seq is not None else 0
    if timestamp is None:
        timestamp = state.t_game if state.t_game is not None else state.t_recv
    return _STRUCT.pack(MAGIC, VERSION, auto if flags is None else int(flags) & 0xFFFF,
                        int(seq) & 0xFFFFFFFF, float(timestamp), *pos, *quat, *vel,
                        *map(float, state.angular_velocity),
                        *map(float, state.specific_force))


_F4 = np.dtype("<f4")
_HEADER = struct.Struct("<4sHHId")
"""The header before the 16 float32 values (20 bytes)."""
_WORDS = PACKET_SIZE // 4
"""The datagram as float32 words (21): the header's 5, then the 16 values."""
_VALUES = _HEADER.size // 4
"""Index of the first value among the words (5)."""
_ROWS = 10
"""The kernel's output, ``(_ROWS, 3)`` float64: position [0], velocity [1], angular velocity
[2], specific force [3] (the blocks as sent; :func:`_derive_kernel` writes the derived
ones over them), rpy [4], R row-major [5:8], the quaternion's x, y, z [8], its w, its norm
and the speed [9] (the rows are the state's vectors, as views)."""
_SHAPE = (_ROWS, 3)
_BOTH_RATES = FLAG_ANGULAR_VELOCITY | FLAG_SPECIFIC_FORCE


@kernel
def _decode_kernel(words: NDArray[np.float32], flags: int, out: FloatArray) -> int:
    """The 16 float32 values of a packet (``words[5:21]``, after the header) -> ``out``
    (zeros, the rows of :data:`_ROWS`); returns the status.

    Status: 0 ok; ``-bit`` for the first block (:data:`_BLOCKS` order) whose flag is set
    and that holds a non-finite value; 1 for a non-unit quaternion (norm outside
    0.9-1.1). The orientation block (x, y, z, w), normalised, gives the rotation matrix
    world <- body of a unit quaternion, R = I + 2 w [q]x + 2 [q]x^2, and the ZYX Euler
    angles roll = atan2(R21, R22), pitch = asin(-R20) (clamped to +-1), yaw = atan2(R10,
    R00); the speed is |v| of the velocity block (m/s).
    """
    finite = True
    for i in range(16):
        if not math.isfinite(np.float64(words[_VALUES + i])):
            finite = False
    if not finite:
        for b in range(len(_BLOCKS)):
            bit, lo, hi = _BLOCKS[b]
            if flags & bit:
                for i in range(lo, hi):
                    if not math.isfinite(np.float64(words[_VALUES + i])):
                        return -bit
    for c in range(3):  # the blocks as sent: position, velocity, angular velocity, force
        out[0, c] = np.float64(words[_VALUES + c])
        out[1, c] = np.float64(words[_VALUES + 7 + c])
        out[2, c] = np.float64(words[_VALUES + 10 + c])
        out[3, c] = np.float64(words[_VALUES + 13 + c])
        out[8, c] = np.float64(words[_VALUES + 3 + c])
    out[9, 0] = np.float64(words[_VALUES + 6])
    if flags & FLAG_ORIENTATION:
        qx, qy, qz, qw = out[8, 0], out[8, 1], out[8, 2], out[9, 0]
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        out[9, 1] = norm
        if not 0.9 < norm < 1.1:
            return 1
        x, y, z, w = qx / norm, qy / norm, qz / norm, qw / norm
        r00, r10 = 1 - 2 * (y * y + z * z), 2 * (x * y + z * w)
        r20, r21, r22 = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
        out[5, 0], out[5, 1], out[5, 2] = r00, 2 * (x * y - z * w), 2 * (x * z + y * w)
        out[6, 0], out[6, 1], out[6, 2] = r10, 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
        out[7, 0], out[7, 1], out[7, 2] = r20, r21, r22
        out[4, 0] = math.atan2(r21, r22)
        out[4, 1] = math.asin(min(1.0, max(-1.0, -r20)))
        out[4, 2] = math.atan2(r10, r00)
    out[9, 2] = math.sqrt(out[1, 0] * out[1, 0] + out[1, 1] * out[1, 1] + out[1, 2] * out[1, 2])
    return 0


_SMALL_ANGLE = 1e-3
"""rad; below it :func:`_rotation_rate` takes theta / sin(theta / 2) from its series."""


@kernel
def _rotation_rate(prev: FloatArray, out: FloatArray, dt: float) -> None:
    """Body-axes angular velocity from two orientations: ``out[2] = log(R_prev^T R) / dt``
    (rad/s), with R_prev, R the orientations (world <- body) of the kernel outputs ``prev``
    and ``out`` (:data:`_ROWS`; raw quaternion in rows 8-9, its norm at ``[9, 1]``) and
    ``dt`` > 0 the timestamp step (s).

    The relative rotation R_prev^T R is the Hamilton product q_rel = q_prev^* q of the
    normalised quaternions (x, y, z, w), i.e. for q_prev = (p, p_w), q = (v, w):
    ``w_rel = p_w w + p . v``, ``v_rel = p_w v - w p - p x v``. Its rotation vector (the
    log map, what ``scipy.spatial.transform.Rotation.as_rotvec`` returns) is, with the
    sign fixed so that w_rel >= 0 (q and -q are the same rotation; the angle is then in
    [0, pi]) and q_rel normalised, ``phi = theta v_rel / |v_rel|``, ``theta = 2
    atan2(|v_rel|, w_rel)``; for theta <= 1e-3 rad the factor theta / |v_rel| = theta /
    sin(theta / 2) is the series ``2 + theta^2 / 12 + 7 theta^4 / 2880`` (no 0/0 at
    theta = 0; truncation ~1e-19 relative). Then omega = phi / dt. (The quaternion
    logarithmic map: J. Sola, "Quaternion kinematics for the error-state Kalman filter",
    arXiv:1711.02508; the same steps as scipy's ``as_rotvec``.)
    """
    pn = prev[9, 1]
    px, py, pz, pw = prev[8, 0] / pn, prev[8, 1] / pn, prev[8, 2] / pn, prev[9, 0] / pn
    n = out[9, 1]
    x, y, z, w = out[8, 0] / n, out[8, 1] / n, out[8, 2] / n, out[9, 0] / n
    rw = pw * w + px * x + py * y + pz * z
    rx = pw * x - w * px - (py * z - pz * y)
    ry = pw * y - w * py - (pz * x - px * z)
    rz = pw * z - w * pz - (px * y - py * x)
    if rw < 0.0:
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    norm = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    rw, rx, ry, rz = rw / norm, rx / norm, ry / norm, rz / norm
    s = math.sqrt(rx * rx + ry * ry + rz * rz)
    theta = 2.0 * math.atan2(s, rw)
    if theta <= _SMALL_ANGLE:
        t2 = theta * theta
        scale = 2.0 + t2 / 12.0 + 7.0 * t2 * t2 / 2880.0
    else:
        scale = theta / s
    scale /= dt
    out[2, 0], out[2, 1], out[2, 2] = scale * rx, scale * ry, scale * rz



_OMEGA_SENT = 0x01
""":func:`_derive_kernel` mode: the angular velocity block was sent (kept)."""
_OMEGA_LOG = 0x02
"""Mode: angular velocity from the orientations (:func:`_rotation_rate`); neither: zero."""
_FORCE_SENT = 0x04
"""Mode: the specific force block was sent (kept)."""
_FORCE_DIFF = 0x08
"""Mode: specific force from the velocities; neither: the static R^T (0, 0, g)."""
_HAS_R = 0x10
"""Mode: this packet holds an orientation (else R = I)."""
_PREV_HAS_R = 0x20
"""Mode: the previous sample holds an orientation (else R_prev = I)."""


@kernel
def _derive_kernel(prev: FloatArray, out: FloatArray, dt: float, mode: int) -> bool:
    """The rates a packet lacks, into its output block ``out`` (:data:`_ROWS`) from the
    previous sample's block ``prev`` over the timestamp step ``dt`` (s); ``mode`` is an
    or of :data:`_OMEGA_SENT`... ; returns whether both rates are finite.

    Angular velocity (row 2, rad/s, body axes): kept, ``log(R_prev^T R) / dt``
    (:func:`_rotation_rate`) or zero. Specific force (row 3, m/s^2, body axes): kept, from
    the velocities ``R^T ((R v - R_prev v_prev) / dt - g)`` with g = (0, 0, -9.81) world,
    or the static ``R^T (0, 0, 9.81)``; R or R_prev is I for a sample without orientation.
    """
    if mode & _OMEGA_LOG:
        _rotation_rate(prev, out, dt)
    elif not mode & _OMEGA_SENT:
        out[2, 0], out[2, 1], out[2, 2] = 0.0, 0.0, 0.0
    if not mode & _FORCE_SENT:
        r = np.eye(3)
        if mode & _HAS_R:
            r[:, :] = out[5:8]
        if mode & _FORCE_DIFF:
            rp = np.eye(3)
            if mode & _PREV_HAS_R:
                rp[:, :] = prev[5:8]
            acc = np.empty(3)
            for i in range(3):
                rv = r[i, 0] * out[1, 0] + r[i, 1] * out[1, 1] + r[i, 2] * out[1, 2]
                pv = rp[i, 0] * prev[1, 0] + rp[i, 1] * prev[1, 1] + rp[i, 2] * prev[1, 2]
                acc[i] = (rv - pv) / dt
            acc[2] += GRAVITY
            for i in range(3):
                out[3, i] = r[0, i] * acc[0] + r[1, i] * acc[1] + r[2, i] * acc[2]
        else:
            for i in range(3):
                out[3, i] = r[2, i] * GRAVITY
    finite = True
    for i in range(2, 4):
        for c in range(3):
            if not math.isfinite(out[i, c]):
                finite = False
    return finite


def _new_block() -> tuple[FloatArray, tuple[FloatArray, ...]]:
    """A zeroed output block (:data:`_ROWS`) and its rows 0-4 (position, velocity,
    angular velocity, specific force, rpy) as views. Allocated in Python, not in the
    kernel: numpy's own float64 dtype object, which the later stages' type checks compare
    by identity."""
    out = np.zeros(_SHAPE)
    return out, (out[0], out[1], out[2], out[3], out[4])


_new_state = slot_filler(VehicleState)
"""``VehicleState(*fields)`` through its slots (~1.5 us a packet instead of ~3.7)."""


class NativeDecoder:
    """``CSIM`` decoder (name ``native``); keeps the previous sample for derived fields.

    The values are read and checked by one compiled call (:func:`_decode_kernel`) from a
    word buffer the datagram is copied into; the state's vectors are rows of its output
    block (one new array per packet)."""

    name = SOURCE

    def __init__(self) -> None:
        # (seq, stamp, output block, flags) of the last sample
        self._prev: tuple[int, float, FloatArray, int] | None = None
        # a writable, aligned buffer the datagram is copied into (~0.15 us, where
        # np.frombuffer(...).copy() costs ~1.3 us): numba's dispatcher types a read-only
        # array ~10 us slower
        self._words = np.zeros(_WORDS, dtype=_F4)
        self._bytes = memoryview(self._words).cast("B")
        # the next packet's output block and its rows, made by prepare_next() where the loop
        # has time (after a tick's send): before the send they cost ~3-4 us a packet
        self._spare: tuple[FloatArray, tuple[FloatArray, ...]] | None = None
        block = np.zeros((_ROWS, 3))  # compile now (identity quaternion, norm 1)
        block[9, :2] = 1.0
        _decode_kernel(self._words, FLAGS_ALL, block)
        _derive_kernel(block, block, 1.0, _OMEGA_LOG | _FORCE_DIFF | _HAS_R | _PREV_HAS_R)

    def reset(self) -> None:
        """Forget the previous sample."""
        self._prev = None

    def prepare_next(self) -> None:
        """Make the next packet's output block now (the loop calls this after a tick's
        send, off the path from packet to setpoint). Each packet still gets a block of its
        own: the states' vectors are views of it."""
        if self._spare is None:
            self._spare = _new_block()

    def matches(self, datagram: bytes) -> bool:
        """True for an 84-byte datagram starting with ``CSIM``."""
        return len(datagram) == PACKET_SIZE and datagram[:4] == MAGIC

    def decode(self, datagram: bytes, t_recv: float) -> VehicleState | None:
        """Decode one datagram received at monotonic time ``t_recv`` (s).

        Returns
        -------
        VehicleState, or None for a duplicate or late packet.

        Raises
        ------
        DecodeError
            Wrong size, magic or version; non-finite valid fields; a non-unit quaternion.
        """
        if len(datagram) != PACKET_SIZE:
            raise DecodeError(f"native CSIM datagram is {PACKET_SIZE} bytes, "
                              f"got {len(datagram)}")
        magic, version, flags, seq, stamp = _HEADER.unpack_from(datagram)
        if magic != MAGIC:
            raise DecodeError(f"native magic is {MAGIC!r}, got {magic!r}")
        if version != VERSION:
            raise DecodeError(f"native protocol version {version} is not supported "
                              f"(this bridge reads version {VERSION})")
        if not math.isfinite(stamp):
            raise DecodeError("native timestamp is not finite")
        try:
            self._bytes[:] = datagram
        except (TypeError, ValueError):  # a buffer of another format or layout
            self._bytes[:] = bytes(datagram)
        spare, self._spare = self._spare, None
        out, rows = _new_block() if spare is None else spare
        status = _decode_kernel(self._words, flags, out)
        if status < 0:
            raise DecodeError(f"native block 0x{-status:02x} has non-finite values")
        prev = self._prev
        if prev is not None:
            behind = (prev[0] - seq) & 0xFFFFFFFF
            if behind < _LATE_WINDOW:
                return None  # duplicate (0) or late
            if behind < 0x80000000:
                self._prev = None  # far behind: the game restarted
        rpy: FloatArray | None = None
        if flags & FLAG_ORIENTATION:
            if status > 0:
                raise DecodeError(f"native orientation is not a unit quaternion "
                                  f"(norm {out[9, 1]:.3g})")
            rpy = rows[4]
        velocity = rows[1] if flags & FLAG_VELOCITY else None
        omega, specific_force = rows[2], rows[3]  # the blocks as sent, or derived into
        if flags & _BOTH_RATES == _BOTH_RATES:
            derived = None  # finite: checked above
        else:
            derived = {}
            self._derive(flags, out, stamp, derived)
        self._prev = (seq, stamp, out, flags)
        if velocity is not None:
            extra: dict[str, object] = {"flags": flags, "paused": bool(flags & FLAG_PAUSED),
                                        "speed": out.item(29)}
        else:
            extra = {"flags": flags, "paused": bool(flags & FLAG_PAUSED)}
        if derived:
            extra["derived"] = derived
        return _new_state(float(t_recv), specific_force, omega, SOURCE, stamp, seq, rpy,
                          velocity, rows[0] if flags & FLAG_POSITION else None, extra)

    def _derive(self, flags: int, out: FloatArray, stamp: float, derived: dict[str, str],
                ) -> None:
        """Angular velocity and specific force when the packet lacks one of them (module
        docstring), from the previous sample when usable (a step 0 < dt <= 1 s), by
        :func:`_derive_kernel` into rows 2 and 3 of ``out`` (the kernel's output block,
        :data:`_ROWS`); names what was derived in ``derived``."""
        prev = self._prev
        dt = stamp - prev[1] if prev is not None else 0.0
        usable = prev is not None and 0.0 < dt <= _MAX_DERIVATIVE_DT
        prev_flags = prev[3] if usable and prev is not None else 0
        mode = _HAS_R if flags & FLAG_ORIENTATION else 0
        if prev_flags & FLAG_ORIENTATION:
            mode |= _PREV_HAS_R
        if flags & FLAG_ANGULAR_VELOCITY:
            mode |= _OMEGA_SENT
        elif mode & _HAS_R and mode & _PREV_HAS_R:
            mode |= _OMEGA_LOG
            derived["angular_velocity"] = "orientation differences (rotation log)"
        else:
            derived["angular_velocity"] = "not sent: zero"
        if flags & FLAG_SPECIFIC_FORCE:
            mode |= _FORCE_SENT
        elif flags & FLAG_VELOCITY and prev_flags & FLAG_VELOCITY:
            mode |= _FORCE_DIFF
            derived["specific_force"] = "velocity differences, minus gravity"
        else:
            derived["specific_force"] = "not sent: gravity only (static)"
        if not _derive_kernel(out if prev is None else prev[2], out, dt if usable else 1.0,
                              mode):
            raise DecodeError("native datagram decodes to non-finite values")
