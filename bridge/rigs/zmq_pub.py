"""The ``zmq+pub://`` rig: CableSetpoints published over ZeroMQ to a real motion controller.

Wire format (little-endian, one single-frame message per tick; also in
``docs/rig_protocol.md``):

CableSetpoint (``SETPOINT``), version 2: ``<4sHHIdBB2xI4xdd`` header (48 bytes) -- magic
``b"CSSP"``, version 2, cable count m, sequence number, t (s, the bridge's monotonic
clock), feasible (0/1), input_valid (0/1), 2 pad bytes, input_seq (the sequence number
of the game packet whose VehicleState this setpoint was computed from; 0 when the packet
format has none), 4 pad bytes, input_t_recv (s, the bridge's monotonic clock when that
packet was read from the socket), input_t_sent (s, the timestamp the sender put into the
packet -- the game's clock, NaN if the format carries none) -- then 4 m float64:
lengths (m), velocities (m/s), tensions (N), motor angles (rad). ``input_valid`` is 0
before the first game packet (the input fields are then 0, NaN, NaN). Between packets
the bridge holds the last VehicleState, so successive setpoints repeat the same input;
the first setpoint carrying an ``input_seq`` is the one that used that packet first.
Version 1 (a 24-byte ``<4sHHIdB3x`` header without the input fields) is still decoded.

RigState feedback (``RIGSTATE``), published by the controller on its own PUB socket that
this driver subscribes to (CONFLATE: only the newest counts): ``<4sHHId`` header -- magic
``b"CSRS"``, version 1, m, sequence, t -- then 2 m + 6 float64: lengths (m), tensions (N),
position (3, m), rpy (3, rad).

Packing is one precompiled ``struct.Struct`` for the header and one ``np.concatenate``
into a reused buffer for the arrays (no JSON, no per-value boxing in the 1 kHz path).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from urllib.parse import urlparse

import numpy as np
import zmq

from bridge.rigs.base import FloatArray, RigState
from cdpr.setpoint import CableSetpoint

SETPOINT_MAGIC = b"CSSP"
RIGSTATE_MAGIC = b"CSRS"
VERSION = 2
"""Version of the setpoint messages this driver sends."""
RIGSTATE_VERSION = 1
_SETPOINT_HEADER_V1 = struct.Struct("<4sHHIdB3x")
_SETPOINT_HEADER = struct.Struct("<4sHHIdBB2xI4xdd")
_PREFIX = struct.Struct("<4sHH")
_RIGSTATE_HEADER = struct.Struct("<4sHHId")


class RigProtocolError(ValueError):
    """A message that is not a valid setpoint or rig state."""


@dataclass(frozen=True, slots=True)
class InputStamp:
    """Which game packet a setpoint used (the v2 header's input fields).

    Attributes
    ----------
    valid : bool, False before the first packet.
    seq : int, the packet's sequence number (0 when its format has none).
    t_recv : float, s, the bridge's monotonic clock when the packet was received.
    t_sent : float, s, the sender's own timestamp in the packet (NaN if none).
    """

    valid: bool
    seq: int
    t_recv: float
    t_sent: float


NO_INPUT = InputStamp(False, 0, math.nan, math.nan)


def setpoint_struct(m: int, version: int = VERSION) -> struct.Struct:
    """The whole setpoint message for m cables."""
    header = _SETPOINT_HEADER if version == VERSION else _SETPOINT_HEADER_V1
    return struct.Struct(header.format + f"{4 * m}d")


def rigstate_struct(m: int) -> struct.Struct:
    """The whole rig-state message for m cables."""
    return struct.Struct(_RIGSTATE_HEADER.format + f"{2 * m + 6}d")


def pack_setpoint(sp: CableSetpoint, seq: int, fmt: struct.Struct | None = None,
                  stamp: InputStamp = NO_INPUT) -> bytes:
    """Encode a setpoint, version 2 (see the module docstring). ``fmt`` is accepted for
    compatibility (:func:`pack_setpoint_into` does the work)."""
    m = len(sp.lengths)
    buf = bytearray(_SETPOINT_HEADER.size + 32 * m)
    pack_setpoint_into(buf, np.frombuffer(buf, "<f8", 4 * m, _SETPOINT_HEADER.size), sp,
                       seq, stamp.valid, stamp.seq, stamp.t_recv, stamp.t_sent)
    return bytes(buf)


def pack_setpoint_into(buf: bytearray, block: FloatArray, sp: CableSetpoint, seq: int,
                       valid: bool, input_seq: int, t_recv: float, t_sent: float) -> None:
    """Encode a setpoint (version 2) into ``buf`` (its size for ``len(sp.lengths)``
    cables), whose float64 block after the header is the array ``block`` (4 m, a view of
    ``buf``): the header by :func:`pack_header_into`, the four arrays by one
    ``np.concatenate`` into the block (no per-value boxing; ~2 us)."""
    m = block.size // 4
    if not (len(sp.lengths) == len(sp.velocities) == len(sp.tensions)
            == len(sp.motor_angles) == m):
        raise RigProtocolError(f"setpoint arrays must all have {m} entries")
    pack_header_into(buf, m, seq, sp.t, sp.feasible, valid, input_seq, t_recv, t_sent)
    np.concatenate((sp.lengths, sp.velocities, sp.tensions, sp.motor_angles), out=block)


def pack_header_into(buf: bytearray, m: int, seq: int, t: float, feasible: bool,
                     valid: bool, input_seq: int, t_recv: float, t_sent: float) -> None:
    """The version-2 setpoint header (one ``struct.pack_into``) at the start of ``buf``."""
    _SETPOINT_HEADER.pack_into(buf, 0, SETPOINT_MAGIC, VERSION, m, seq & 0xFFFFFFFF, t,
                               int(feasible), int(valid), input_seq & 0xFFFFFFFF, t_recv,
                               t_sent)


def unpack_setpoint_stamped(data: bytes) -> tuple[int, CableSetpoint, InputStamp]:
    """Decode a setpoint message (version 2, or 1 with :data:`NO_INPUT`) ->
    (sequence, setpoint, input stamp)."""
    if len(data) < _SETPOINT_HEADER_V1.size:
        raise RigProtocolError(f"setpoint message too short ({len(data)} bytes)")
    magic, version, m = _PREFIX.unpack_from(data)
    if magic != SETPOINT_MAGIC or version not in (1, VERSION):
        raise RigProtocolError(f"not a version-1 or -{VERSION} setpoint (magic {magic!r}, "
                               f"version {version})")
    fmt = setpoint_struct(m, version)
    if len(data) != fmt.size:
        raise RigProtocolError(f"version-{version} setpoint for {m} cables must be "
                               f"{fmt.size} bytes, got {len(data)}")
    fields = fmt.unpack(data)
    if version == VERSION:
        _, _, _, seq, t, feasible, valid, in_seq, t_recv, t_sent = fields[:10]
        stamp = InputStamp(bool(valid), in_seq, t_recv, t_sent) if valid else NO_INPUT
        values = np.array(fields[10:])
    else:
        _, _, _, seq, t, feasible = fields[:6]
        stamp = NO_INPUT
        values = np.array(fields[6:])
    lengths, velocities, tensions, angles = values.reshape(4, m)
    sp = CableSetpoint(t, lengths, velocities, tensions, angles, bool(feasible), "wire")
    return seq, sp, stamp


def unpack_setpoint(data: bytes) -> tuple[int, CableSetpoint]:
    """Decode a setpoint message (version 1 or 2) -> (sequence, setpoint)."""
    seq, sp, _ = unpack_setpoint_stamped(data)
    return seq, sp


def peek_input(data: bytes) -> InputStamp:
    """Only the input stamp of a version-2 setpoint (a header read, ~1 us: what a
    latency probe needs); :data:`NO_INPUT` for version 1."""
    if len(data) < _SETPOINT_HEADER.size:
        raise RigProtocolError(f"setpoint message too short ({len(data)} bytes)")
    magic, version, _, _, _, _, valid, in_seq, t_recv, t_sent = \
        _SETPOINT_HEADER.unpack_from(data)
    if magic != SETPOINT_MAGIC or version not in (1, VERSION):
        raise RigProtocolError(f"not a setpoint (magic {magic!r}, version {version})")
    if version == 1 or not valid:
        return NO_INPUT
    return InputStamp(True, in_seq, t_recv, t_sent)


def pack_rigstate(state: RigState, seq: int) -> bytes:
    """Encode a rig state (what a controller sends back)."""
    m = len(state.lengths)
    return rigstate_struct(m).pack(RIGSTATE_MAGIC, RIGSTATE_VERSION, m, seq & 0xFFFFFFFF,
                                   state.t, *state.lengths, *state.tensions, *state.position,
                                   *state.rpy)


def unpack_rigstate(data: bytes) -> RigState:
    """Decode a rig-state message."""
    if len(data) < _RIGSTATE_HEADER.size:
        raise RigProtocolError(f"rig state message too short ({len(data)} bytes)")
    magic, version, m, _, t = _RIGSTATE_HEADER.unpack_from(data)
    if magic != RIGSTATE_MAGIC or version != RIGSTATE_VERSION:
        raise RigProtocolError(f"not a version-{RIGSTATE_VERSION} rig state "
                               f"(magic {magic!r})")
    fmt = rigstate_struct(m)
    if len(data) != fmt.size:
        raise RigProtocolError(f"rig state for {m} cables must be {fmt.size} bytes")
    v = np.array(fmt.unpack(data)[5:])
    return RigState(t, v[:m], v[m:2 * m], v[2 * m:2 * m + 3], v[2 * m + 3:])


def _endpoint(url: str, scheme: str) -> str:
    """The ZeroMQ endpoint of ``SCHEME://HOST:PORT`` (TCP) or ``SCHEME://ipc:///PATH`` (a
    Unix-domain socket: the same messages without the TCP stack, ~10-15 us less per hop
    on loopback; same machine only)."""
    rest = url.removeprefix(f"{scheme}://")
    if rest != url and rest.startswith("ipc://"):
        if len(rest) <= len("ipc://"):
            raise ValueError(f"rig URL {url!r}: the ipc endpoint needs a path")
        return rest
    parsed = urlparse(url)
    if parsed.scheme != scheme or not parsed.hostname or parsed.port is None:
        raise ValueError(f"rig URL must look like {scheme}://HOST:PORT or "
                         f"{scheme}://ipc:///PATH, got {url!r}")
    return f"tcp://{parsed.hostname}:{parsed.port}"


class ZmqPubRig:
    """Publishes setpoints on a bound PUB socket; optionally subscribes to RigState feedback.

    Parameters
    ----------
    url : str
        ``zmq+pub://HOST:PORT`` to bind (the controller connects a SUB to it), or
        ``zmq+pub://ipc:///PATH`` for a Unix-domain socket on the same machine.
    feedback_url : str, optional
        ``zmq+sub://HOST:PORT`` (or ``zmq+sub://ipc:///PATH``) where the controller
        publishes RigState (connected).
    context : zmq.Context, optional
    curve : str or Path, optional
        A ``cablesim keys`` folder: the PUB is a CURVE server, its subscribers
        authenticated against the public keys there (:mod:`bridge.rigs.curve`).
    insecure : bool
        Allow a plain link on a non-loopback address (else refused before binding).

    Attributes
    ----------
    link : str
        ``curve``, ``plain`` (loopback or ipc) or ``insecure``.
    """

    def __init__(self, url: str, feedback_url: str | None = None,
                 context: zmq.Context | None = None, *, curve: str | None = None,
                 insecure: bool = False) -> None:
        from bridge.rigs.curve import CurveServer, check_link

        self.url = url
        endpoint = _endpoint(url, "zmq+pub")
        self.link = check_link(url, endpoint, curve, insecure)  # before any socket
        self._ctx = context or zmq.Context.instance()
        self._curve = CurveServer(curve, self._ctx) if curve else None
        self._pub = self._ctx.socket(zmq.PUB)
        self._pub.setsockopt(zmq.LINGER, 0)
        self._pub.setsockopt(zmq.SNDHWM, 100)
        try:
            if self._curve is not None:
                self._curve.secure(self._pub)
            self._pub.bind(endpoint)
        except BaseException:
            self._pub.close()
            if self._curve is not None:
                self._curve.close()
            raise
        self._sub = None
        if feedback_url:
            self._sub = self._ctx.socket(zmq.SUB)
            self._sub.setsockopt(zmq.LINGER, 0)
            self._sub.setsockopt(zmq.CONFLATE, 1)
            self._sub.setsockopt(zmq.SUBSCRIBE, b"")
            self._sub.connect(_endpoint(feedback_url, "zmq+sub"))
        self._seq = 0
        self._buf = bytearray()
        self._block: FloatArray = np.empty(0)
        # the noted input (note_input): valid, seq, t_recv, t_sent
        self._input: tuple[bool, int, float, float] = (False, 0, math.nan, math.nan)
        self.sent = 0
        self.dropped = 0
        self.bad_feedback = 0

    @property
    def _stamp(self) -> InputStamp:
        """The noted input as an :class:`InputStamp` (:data:`NO_INPUT` before any)."""
        valid, seq, t_recv, t_sent = self._input
        return InputStamp(True, seq, t_recv, t_sent) if valid else NO_INPUT

    def note_input(self, seq: int | None, t_recv: float, t_sent: float | None) -> None:
        """The game packet the next setpoints are computed from: its sequence number
        (None: the format has none), receive time and sender's timestamp (s). The loop
        calls this when its VehicleState changes; the stamp goes into every following
        setpoint."""
        self._input = (True, 0 if seq is None else int(seq), float(t_recv),
                       math.nan if t_sent is None else float(t_sent))

    def send(self, setpoint: CableSetpoint) -> None:
        """Publish one setpoint without blocking (a full queue drops it, counted). The
        message is packed into one reused buffer; ZeroMQ copies it (small messages)."""
        block = self.message_block(len(setpoint.lengths))
        pack_setpoint_into(self._buf, block.reshape(-1), setpoint, self._seq,
                           *self._input)
        self._publish()

    def message_block(self, m: int) -> FloatArray:
        """The (4, m) float64 rows of the next message (lengths, velocities, tensions,
        motor angles: a view of the reused buffer), for a caller that writes them itself
        and then calls :meth:`send_message` (the loop's compiled tick)."""
        if len(self._buf) != _SETPOINT_HEADER.size + 32 * m:
            self._buf = bytearray(_SETPOINT_HEADER.size + 32 * m)
            self._block = np.frombuffer(self._buf, "<f8", 4 * m, _SETPOINT_HEADER.size)
        return self._block.reshape(4, m)

    def send_message(self, t: float, feasible: bool) -> None:
        """Publish the message whose rows :meth:`message_block` holds, stamped ``t`` (s)
        and ``feasible`` with the noted input (:meth:`send`, without the rows' copy)."""
        pack_header_into(self._buf, self._block.size // 4, self._seq, t, feasible,
                         *self._input)
        self._publish()

    def _publish(self) -> None:
        """Send the packed buffer without blocking; count it sent or dropped."""
        try:
            self._pub.send(self._buf, zmq.NOBLOCK)
            self.sent += 1
        except zmq.Again:
            self.dropped += 1
        self._seq += 1

    def feedback(self) -> RigState | None:
        if self._sub is None:
            return None
        try:
            data = self._sub.recv(zmq.NOBLOCK)
        except zmq.Again:
            return None
        try:
            return unpack_rigstate(data)
        except RigProtocolError:
            self.bad_feedback += 1
            return None

    def close(self) -> None:
        self._pub.close()
        if self._sub is not None:
            self._sub.close()
        if self._curve is not None:
            self._curve.close()
            self._curve = None
