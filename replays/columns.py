"""Column-wise encoding of the loop's per-tick topics: a block of ticks in one orjson call
and one compiled splice, instead of a dict, an orjson call and a ``struct.pack`` per message.

The recorder's writer thread (:mod:`replays.recorder`) shares the GIL with the 1 kHz loop.
Per message, converting an object to a dict, serialising it and framing it as an MCAP
Message record holds the GIL. Here the writer only
appends each item to a pending block (``(slot, row)`` in arrival order); when the block is
full (or on flush / close) it

1. gathers each topic's floats column-wise (one ``np.concatenate`` per topic of every
   object's fields, float64 as :func:`replays.schemas._arr` makes them), its booleans and
   small enums (``feasible``, ``deadline_met``, ``method``, ``limited``) as indexes into
   code tables of their JSON text, and the derived ``/tf/*`` poses (the plant's
   quaternion by :func:`plant_pose_kernel`: :func:`replays.schemas.quaternion_from_rpy`'s
   operations with libm's sin/cos, bit-identical: checked once per process by
   :func:`kernel_libm_agrees`, and in tests/test_record_encoding.py);
2. serialises ALL the block's floats with ONE ``orjson.dumps`` (``OPT_SERIALIZE_NUMPY``:
   the same shortest round-trip text as orjson writes for each float in a message, NaN
   and inf as ``null``);
3. runs :func:`splice_kernel` (numba, ``nogil``): it walks the dumped text's separators and
   writes each message of the block, in arrival order, as a complete MCAP Message record
   (opcode, length, channel, sequence, log time, publish time, JSON data: template pieces,
   value texts, code texts, sec/nsec digits) into the chunk buffer, with the per-channel
   message index; messages the writer encoded itself (other topics, scenes, objects of
   another shape) are copied in at their place in the order. It stops after the message
   that fills the chunk (mcap's rule: a message ending past ``chunk_size``), so the chunks
   end where :class:`~replays.recorder._FastWriter` ends them one message at a time.

Every message is byte-identical to the per-message path's, and so is the file (same order,
sequences and chunk boundaries) given the same flush times: a topic's first object (and
a target's or rig state's until its transform's channel exists) is written by the
per-message path after the block so far, so each Channel record lands where that path
puts it. A topic's layout (the fields present and each vector's size: a real rig's state
without a true pose is a layout of its own) is taken from the block's first object; a
block whose objects do not all fit it (lists of strings, 2-D arrays, mixed None, wrong
sizes, non-float scalars...) goes through the per-message converters for that topic and
block, each message at its place in the order.

Time: per tick of a 1 kHz replay (four topics, ~110 floats, six messages), the writer
thread holds the GIL for the appends, the gathering and the one orjson call; the kernels
(:func:`value_spans`, :func:`splice_kernel`, :func:`plant_pose_kernel`) run with it
released (:attr:`Splicer.splice_s`).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import chain, pairwise
from operator import attrgetter
from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray

from cdpr.jit import kernel
from replays.schemas import TF_CHILD, TF_PARENT, TF_PLANT_CHILD, _tf_template

_OPT = orjson.OPT_SERIALIZE_NUMPY
_FLOAT_TYPES = frozenset({float, np.float64})
_STR_TYPES = frozenset({str})
_NONE = type(None)
_NDARRAY = np.ndarray

# op kinds of a message template (ops rows: kind, a, b, c)
OP_PIECE, OP_VALUE, OP_CODE, OP_SEC, OP_NSEC = 0, 1, 2, 3, 4

# field kinds
F_FLOAT, F_OPT_FLOAT, F_VECTOR, F_OPT_VECTOR, F_FLOATS, F_BOOL, F_STR, F_NAMES = range(8)


@dataclass(frozen=True)
class Field:
    """One key of a message: its name, kind, and the attribute it comes from."""

    name: str
    kind: int
    optional_attr: bool = False  # read with getattr(obj, name, None)


TOPIC_FIELDS: dict[str, tuple[Field, ...]] = {
    "/washout/target": (
        Field("t", F_FLOAT), Field("position", F_VECTOR), Field("rpy", F_VECTOR),
        Field("quaternion", F_VECTOR), Field("velocity", F_VECTOR),
        Field("angular_velocity", F_VECTOR), Field("acceleration", F_VECTOR),
        Field("angular_acceleration", F_VECTOR), Field("limited", F_NAMES)),
    "/cdpr/setpoint": (
        Field("t", F_FLOAT), Field("lengths", F_VECTOR), Field("velocities", F_VECTOR),
        Field("tensions", F_VECTOR), Field("motor_angles", F_VECTOR),
        Field("feasible", F_BOOL), Field("method", F_STR)),
    "/rig/state": (
        Field("t", F_FLOAT), Field("lengths", F_OPT_VECTOR), Field("tensions", F_OPT_VECTOR),
        Field("position", F_OPT_VECTOR), Field("rpy", F_OPT_VECTOR),
        Field("true_position", F_OPT_VECTOR, True), Field("true_rpy", F_OPT_VECTOR, True)),
    "/loop/timing": (
        Field("t", F_FLOAT), Field("compute_s", F_FLOAT), Field("late_s", F_FLOAT),
        Field("deadline_met", F_BOOL), Field("input_age_s", F_OPT_FLOAT),
        Field("stages", F_FLOATS)),
}
"""The fields of each column-encoded topic, in the key order of its converter
(:data:`replays.schemas.CONVERTERS`)."""

TOPIC_FIELDS_KIND = {topic: {f.name: f.kind for f in fields}
                     for topic, fields in TOPIC_FIELDS.items()}

TF_OF = {"/washout/target": "/tf/platform", "/rig/state": "/tf/plant"}
"""The derived transform topic of a column-encoded topic."""


class UnfitError(Exception):
    """A block's objects do not fit one layout (it takes the per-message path)."""


# --------------------------------------------------------------------------- kernels


@kernel
def value_spans(text: NDArray[np.uint8], starts: NDArray[np.int64],
                ends: NDArray[np.int64]) -> int:
    """Start and end offsets of each number of orjson's ``[v,v,...]`` text of a flat
    float64 array (a number never holds ``,`` or ``]``); returns how many."""
    n = text.shape[0]
    k = 0
    i = 1
    if n <= 2:
        return 0
    start = 1
    while i < n:
        c = text[i]
        if c == 44 or c == 93:  # ',' ']'
            starts[k] = start
            ends[k] = i
            k += 1
            start = i + 1
        i += 1
    return k


@kernel
def _put_u64(out: NDArray[np.uint8], at: int, value: int, nbytes: int) -> None:
    for b in range(nbytes):
        out[at + b] = (value >> (8 * b)) & 0xFF


@kernel
def _copy(out: NDArray[np.uint8], pos: int, src: NDArray[np.uint8], a: int, b: int) -> int:
    """src[a:b] into out at pos (a byte loop: short copies, no slice objects); the end."""
    for i in range(a, b):
        out[pos] = src[i]
        pos += 1
    return pos


@kernel
def _put_int(out: NDArray[np.uint8], at: int, value: int) -> int:
    """Decimal digits of value >= 0 at ``at``; returns the end."""
    if value == 0:
        out[at] = 48
        return at + 1
    digits = 0
    v = value
    while v > 0:
        digits += 1
        v //= 10
    end = at + digits
    v = value
    for d in range(digits):
        out[end - 1 - d] = 48 + v % 10
        v //= 10
    return end


@kernel
def splice_kernel(text: NDArray[np.uint8], starts: NDArray[np.int64],
                  ends: NDArray[np.int64], order: NDArray[np.int64], m0: int, p0: int,
                  slots: NDArray[np.int64], slot_progs: NDArray[np.int64],
                  programs: NDArray[np.int64], ops: NDArray[np.int64],
                  pieces: NDArray[np.uint8], piece_off: NDArray[np.int64],
                  codes: NDArray[np.int64], tables: NDArray[np.uint8],
                  table_off: NDArray[np.int64], emit: NDArray[np.uint8],
                  log_ns: NDArray[np.int64], raw: NDArray[np.uint8],
                  raw_off: NDArray[np.int64], raw_meta: NDArray[np.int64],
                  seq: NDArray[np.int64], out: NDArray[np.uint8],
                  messages: NDArray[np.int64], index: NDArray[np.uint64],
                  index_count: NDArray[np.int64], first_seen: NDArray[np.int64],
                  chunk_pos: int, chunk_limit: int) -> tuple[int, int, int, int, int, int]:
    """Write the block's messages from entry ``m0`` (its program ``p0``) as MCAP Message
    records into ``out`` (chunk offset ``chunk_pos``) until the order ends or a message
    ends past ``chunk_limit`` (mcap's chunk rule; that message included).

    ``order[m] = (slot, row)``; slot -1: the ``row``-th pre-encoded message of ``raw``
    (``raw_meta[row]`` = channel, log time, publish time). ``slots[s]`` = (value base,
    rows, code base, codes per row, emit base, log base, first program, programs);
    ``programs[p]`` = (channel, first op, end op). Per message: the ``messages`` row
    (channel, log time, chunk offset, data length), the channel's (log time, offset)
    pair appended to ``index[channel]``, ``seq[channel]`` incremented; ``first_seen``
    lists the channels in order of first message. Returns (bytes, messages, next m,
    next p, channels seen, 1 if the chunk is full)."""
    pos = 0
    nmsg = 0
    nseen = 0
    for c in range(index_count.shape[0]):
        if index_count[c] > 0:
            nseen += 1
    m = m0
    p = p0
    full = 0
    n_order = order.shape[0]
    while m < n_order:
        s = order[m, 0]
        row = order[m, 1]
        if s < 0:
            channel = raw_meta[row, 0]
            t_log = raw_meta[row, 1]
            t_pub = raw_meta[row, 2]
        else:
            nprog = slots[s, 7]
            if p >= nprog:
                m += 1
                p = 0
                continue
            if emit[slots[s, 4] + row * nprog + p] == 0:
                p += 1
                continue
            prog = slot_progs[slots[s, 6] + p]
            channel = programs[prog, 0]
            t_log = log_ns[slots[s, 5] + row]
            t_pub = t_log
        start = pos
        out[pos] = 5
        pos += 9
        _put_u64(out, pos, channel, 2)
        sq = seq[channel]
        seq[channel] = sq + 1
        _put_u64(out, pos + 2, sq, 4)
        _put_u64(out, pos + 6, t_log, 8)
        _put_u64(out, pos + 14, t_pub, 8)
        pos += 22
        data0 = pos
        if s < 0:
            a = raw_off[row]
            b = raw_off[row + 1]
            pos = _copy(out, pos, raw, a, b)
            m += 1
        else:
            vbase = slots[s, 0]
            rows = slots[s, 1]
            cbase = slots[s, 2] + row * slots[s, 3]
            for o in range(programs[prog, 1], programs[prog, 2]):
                kind = ops[o, 0]
                if kind == 0:
                    a = piece_off[ops[o, 1]]
                    b = piece_off[ops[o, 1] + 1]
                    pos = _copy(out, pos, pieces, a, b)
                elif kind == 1:
                    v = vbase + rows * ops[o, 1] + row * ops[o, 2] + ops[o, 3]
                    a = starts[v]
                    b = ends[v]
                    pos = _copy(out, pos, text, a, b)
                elif kind == 2:
                    e = codes[cbase + ops[o, 1]]
                    a = table_off[e]
                    b = table_off[e + 1]
                    pos = _copy(out, pos, tables, a, b)
                elif kind == 3:
                    pos = _put_int(out, pos, t_log // 1_000_000_000)
                else:
                    pos = _put_int(out, pos, t_log % 1_000_000_000)
            p += 1
        _put_u64(out, start + 1, 22 + pos - data0, 8)
        k = index_count[channel]
        if k == 0:
            first_seen[nseen] = channel
            nseen += 1
        index[channel, k, 0] = t_log
        index[channel, k, 1] = chunk_pos + start
        index_count[channel] = k + 1
        messages[nmsg, 0] = channel
        messages[nmsg, 1] = t_log
        messages[nmsg, 2] = start
        messages[nmsg, 3] = pos - data0
        nmsg += 1
        if chunk_pos + pos > chunk_limit:
            full = 1
            break
    if full == 1 and m < n_order and order[m, 0] >= 0 and p >= slots[order[m, 0], 7]:
        m += 1
        p = 0
    return pos, nmsg, m, p, nseen, full


@kernel
def plant_pose_kernel(flat: NDArray[np.float64], n: int, base: int, width: int,
                      offsets: NDArray[np.int64], pose: NDArray[np.float64],
                      ok: NDArray[np.uint8]) -> None:
    """Per row of a gathered ``/rig/state`` block, the plant transform's position and
    quaternion (x, y, z, w; w >= 0) into ``pose`` (n, 7), ``ok`` 1 where there is one:
    the pose (position, rpy) at ``offsets[2 k], offsets[2 k + 1]`` of the row (-1:
    absent) for k = 0 (true pose), 1 (reported), the first whose six numbers are finite
    (:func:`replays.schemas.rig_pose`), turned into q = q_z(yaw) q_y(pitch) q_x(roll) with
    :func:`replays.schemas.quaternion_from_rpy`'s operations in its order (libm sin/cos,
    no fast-math: the same floats)."""
    for r in range(n):
        ok[r] = 0
        row = base + r * width
        for k in range(2):
            po = offsets[2 * k]
            ro = offsets[2 * k + 1]
            if po < 0 or ro < 0:
                continue
            finite = True
            for j in range(3):
                if not (math.isfinite(flat[row + po + j]) and math.isfinite(flat[row + ro + j])):
                    finite = False
            if not finite:
                continue
            roll = flat[row + ro]
            pitch = flat[row + ro + 1]
            yaw = flat[row + ro + 2]
            cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
            cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
            cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
            qx = sr * cp * cy - cr * sp * sy
            qy = cr * sp * cy + sr * cp * sy
            qz = cr * cp * sy - sr * sp * cy
            qw = cr * cp * cy + sr * sp * sy
            if not qw >= 0.0:
                qx, qy, qz, qw = -qx, -qy, -qz, -qw
            for j in range(3):
                pose[r, j] = flat[row + po + j]
            pose[r, 3] = qx
            pose[r, 4] = qy
            pose[r, 5] = qz
            pose[r, 6] = qw
            ok[r] = 1
            break
        if ok[r] == 0:
            for j in range(7):
                pose[r, j] = 0.0


# --------------------------------------------------------------------------- layouts


_LIBM: list[bool] = []


def kernel_libm_agrees() -> bool:
    """:func:`plant_pose_kernel`'s quaternions equal
    :func:`replays.schemas.quaternion_from_rpy`'s on a spread of angles, checked once
    (else the plant transforms take the per-message path: a build of numba or a libm
    that rounded differently would change the file's bytes)."""
    if not _LIBM:
        from replays.schemas import quaternion_from_rpy

        rng = np.random.default_rng(0)
        rpy = np.concatenate([rng.normal(size=(300, 3)) * 0.3, rng.uniform(-7, 7, (300, 3)),
                              np.zeros((1, 3)), np.full((1, 3), math.pi)])
        n = rpy.shape[0]
        flat = np.concatenate([np.zeros((n, 3)), rpy], axis=1).ravel()
        pose, ok = np.empty((n, 7)), np.empty(n, np.uint8)
        plant_pose_kernel(flat, n, 0, 6, np.array([-1, -1, 0, 3], np.int64), pose, ok)
        _LIBM.append(bool(ok.all()) and pose[:, 3:].tolist()
                     == [quaternion_from_rpy(r) for r in rpy.tolist()])
    return _LIBM[0]


@dataclass
class Layout:
    """One topic's message template for one shape of its objects.

    A block's floats (one flat array per topic): the scalars row-major (``rows`` x
    ``len(scalars)``), then the vectors row-major (each row: the present vectors in field
    order, ``width`` numbers), then (the plant's transform) 7 numbers per row; value j of
    field ``name`` in row r is at ``rows * a + r * b + c + j`` for ``place[name] = (a, b,
    c)``. ``programs``: the :class:`Splicer`'s program ids of each message a row makes
    (the topic's, then its transform's); ``codes``: the code fields in code-slot order."""

    topic: str
    present: tuple[int | None, ...]  # per field: vector size, None for absent/scalar
    scalars: list[str] = field(default_factory=list)
    vectors: list[tuple[str, int]] = field(default_factory=list)
    absent: list[str] = field(default_factory=list)
    codes: list[Field] = field(default_factory=list)
    place: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    programs: list[int] = field(default_factory=list)
    plant_tf: bool = False  # 7 numbers per row appended: the plant transform's pose
    width: int = 0
    scalar_get: Any = None
    vector_get: Any = None
    absent_get: Any = None


def _getter(names: list[str]) -> Any:
    """attrgetter of names (a 1-tuple's getter returns the value: callers check)."""
    return attrgetter(*names) if names else None


class Splicer:
    """The column encoder of one recorder: layouts, piece and code tables, scratch buffers
    and the kernel calls (:func:`splice_kernel`)."""

    def __init__(self, channel_of: Callable[[str], int], frame_transforms: bool) -> None:
        self.channel_of = channel_of
        self.frame_transforms = frame_transforms
        self._layouts: dict[tuple[str, tuple[int | None, ...]], Layout] = {}
        self._pieces = bytearray()
        self._piece_off = [0]
        self._piece_ids: dict[bytes, int] = {}
        self._tables = bytearray()
        self._table_off = [0]
        self._table_ids: dict[tuple[int, Any], int] = {}
        self._known: dict[int, dict[Any, int]] = {}  # per code kind: value -> entry
        self._programs: list[tuple[int, int, int]] = []  # channel, op start, op end
        self._ops: list[tuple[int, int, int, int]] = []
        self._arrays: tuple[Any, ...] | None = None  # numpy views of the tables (cached)
        self._out = np.zeros(1 << 16, np.uint8)
        self.splice_s = 0.0  # CPU time in the kernels (GIL released), s
        self.blocks = 0

    # ------------------------------------------------------------------ tables

    def _piece(self, data: bytes) -> int:
        k = self._piece_ids.get(data)
        if k is None:
            k = self._piece_ids[data] = len(self._piece_off) - 1
            self._pieces += data
            self._piece_off.append(len(self._pieces))
            self._arrays = None
        return k

    def code(self, slot_kind: int, key: Any, text: Callable[[], bytes]) -> int:
        """The table entry of a code (``slot_kind``: its field kind, ``key``: its value)."""
        k = self._table_ids.get((slot_kind, key))
        if k is None:
            k = self._table_ids[(slot_kind, key)] = len(self._table_off) - 1
            self._tables += text()
            self._table_off.append(len(self._tables))
            self._arrays = None
        return k

    def _arrays_now(self) -> tuple[Any, ...]:
        if self._arrays is None:
            self._arrays = (
                np.frombuffer(bytes(self._pieces) or b"\0", np.uint8),
                np.array(self._piece_off, np.int64),
                np.frombuffer(bytes(self._tables) or b"\0", np.uint8),
                np.array(self._table_off, np.int64),
                np.array(self._programs or [(0, 0, 0)], np.int64),
                np.array(self._ops or [(0, 0, 0, 0)], np.int64))
        return self._arrays

    # ------------------------------------------------------------------ layouts

    def _program(self, topic: str, parts: list[Any]) -> int:
        """Register a message template: parts are bytes (literal) or op tuples."""
        ops: list[tuple[int, int, int, int]] = []
        literal = b""
        for part in parts:
            if isinstance(part, bytes):
                literal += part
                continue
            if literal:
                ops.append((OP_PIECE, self._piece(literal), 0, 0))
                literal = b""
            ops.append(part)
        if literal:
            ops.append((OP_PIECE, self._piece(literal), 0, 0))
        start = len(self._ops)
        self._ops.extend(ops)
        self._programs.append((self.channel_of(topic), start, len(self._ops)))
        self._arrays = None
        return len(self._programs) - 1

    def layout(self, topic: str, present: tuple[int | None, ...]) -> Layout:
        """The layout of ``topic`` for objects with these vector sizes (None: absent)."""
        key = (topic, present)
        lay = self._layouts.get(key)
        if lay is not None:
            return lay
        lay = Layout(topic, present)
        fields = TOPIC_FIELDS[topic]
        for f, size in zip(fields, present, strict=True):
            if f.kind in (F_FLOAT, F_OPT_FLOAT):
                lay.scalars.append(f.name)
            elif f.kind in (F_VECTOR, F_OPT_VECTOR, F_FLOATS):
                if size is None:
                    lay.absent.append(f.name)
                else:
                    lay.vectors.append((f.name, size))
            else:
                lay.codes.append(f)
        k = len(lay.scalars)
        for i, name in enumerate(lay.scalars):
            lay.place[name] = (0, k, i)
        at = 0
        for name, size in lay.vectors:
            lay.place[name] = (k, 0, at)
            at += size
        lay.width = at
        for name, _ in lay.vectors:
            a, _, c = lay.place[name]
            lay.place[name] = (a, at, c)
        lay.scalar_get = _getter(lay.scalars)
        lay.vector_get = _getter([name for name, _ in lay.vectors])
        lay.absent_get = _getter(lay.absent)
        sizes = dict(zip([f.name for f in fields], present, strict=True))
        tf_topic = TF_OF.get(topic) if self.frame_transforms else None
        if topic == "/rig/state" and tf_topic is not None:
            lay.plant_tf = True
            lay.place["tf_position"] = (k + at, 7, 0)
            lay.place["tf_quaternion"] = (k + at, 7, 3)

        def values(name: str, n: int) -> list[Any]:
            a, b, c = lay.place[name]
            out: list[Any] = []
            for j in range(n):
                if j:
                    out.append(b",")
                out.append((OP_VALUE, a, b, c + j))
            return out

        parts: list[Any] = [b"{"]
        code_slot = 0
        for i, (f, size) in enumerate(zip(fields, present, strict=True)):
            parts.append((b"," if i else b"") + orjson.dumps(f.name) + b":")
            if f.kind in (F_FLOAT, F_OPT_FLOAT):
                parts.extend(values(f.name, 1))
            elif f.kind in (F_VECTOR, F_OPT_VECTOR, F_FLOATS):
                if size is None:
                    parts.append(b"null")
                else:
                    parts.append(b"[")
                    parts.extend(values(f.name, size))
                    parts.append(b"]")
            else:
                parts.append((OP_CODE, code_slot, 0, 0))
                code_slot += 1
        parts.append(b"}")
        lay.programs.append(self._program(topic, parts))
        if tf_topic is not None:
            if topic == "/washout/target":
                pose = ("position", "quaternion")
                child = TF_CHILD
                ok = sizes["position"] == 3 and sizes["quaternion"] == 4
            else:
                pose = ("tf_position", "tf_quaternion")
                child = TF_PLANT_CHILD
                ok = True
            if ok:
                pieces = re.split(rb"%[db]", _tf_template(TF_PARENT, child).replace(
                    b"%%", b"%"))
                holes: list[Any] = [(OP_SEC, 0, 0, 0), (OP_NSEC, 0, 0, 0)]
                holes += values(pose[0], 3)[::2] + values(pose[1], 4)[::2]
                tf_parts: list[Any] = [pieces[0]]
                for hole, piece in zip(holes, pieces[1:], strict=True):
                    tf_parts += [hole, piece]
                lay.programs.append(self._program(tf_topic, tf_parts))
        self._layouts[key] = lay
        return lay

    # ------------------------------------------------------------------ a topic's block

    def _present(self, topic: str, obj: Any) -> tuple[int | None, ...]:
        """The layout key of one object: each vector's size, None where absent."""
        out: list[int | None] = []
        for f in TOPIC_FIELDS[topic]:
            if f.kind in (F_VECTOR, F_OPT_VECTOR, F_FLOATS):
                v = getattr(obj, f.name, None) if f.optional_attr else getattr(obj, f.name)
                out.append(None if v is None and f.kind == F_OPT_VECTOR else len(v))
            else:
                out.append(None)
        return tuple(out)

    def gather(self, topic: str, ts: list[float], objs: list[Any]
               ) -> tuple[Layout, NDArray[np.float64], NDArray[np.int64],
                          NDArray[np.uint8], NDArray[np.int64]]:
        """A topic's block: (layout, flat floats, codes (n * slots), emit flags
        (n * programs), log times ns). Raises (:class:`UnfitError` or numpy's errors)
        when the objects do not all fit the first one's layout as the per-message
        converters would write them."""
        n = len(objs)
        lay = self.layout(topic, self._present(topic, objs[0]))
        parts: list[Any] = []
        if lay.scalars:
            col = list(map(lay.scalar_get, objs))
            arr = np.array(col)
            if arr.dtype != np.float64:  # None (null where optional), or other types
                many = len(lay.scalars) > 1
                if not set(map(type, chain.from_iterable(col) if many else col)
                           ) <= _FLOAT_TYPES | {_NONE}:
                    raise UnfitError("scalar")
                grid = arr.reshape(n, -1)
                for i, name in enumerate(lay.scalars):
                    if (TOPIC_FIELDS_KIND[topic][name] != F_OPT_FLOAT
                            and any(v is None for v in grid[:, i].tolist())):
                        raise UnfitError(name)
                arr = np.array(col, np.float64)  # None -> nan -> null, as None
            parts.append(arr.ravel())
        if lay.absent:
            none = (None,) * len(lay.absent) if len(lay.absent) > 1 else None
            if list(map(lay.absent_get, objs)) != [none] * n:
                raise UnfitError("absent")
        if lay.vectors:
            if len(lay.vectors) > 1:
                vecs = list(chain.from_iterable(map(lay.vector_get, objs)))
            else:
                vecs = list(map(lay.vector_get, objs))
            if list(map(len, vecs)) != [size for _, size in lay.vectors] * n:
                raise UnfitError("sizes")
            for name, _ in lay.vectors:
                if TOPIC_FIELDS_KIND[topic][name] == F_FLOATS:  # written as they are
                    col = list(map(attrgetter(name), objs))
                    if not set(map(type, col)) <= {tuple, list} or not set(
                            map(type, chain.from_iterable(col))) <= _FLOAT_TYPES:
                        raise UnfitError(name)
            parts.extend(vecs)
        flat = np.concatenate(parts) if parts else np.empty(0)
        if (flat.dtype != np.float64 or flat.ndim != 1
                or flat.shape[0] != n * (len(lay.scalars) + lay.width)):
            raise UnfitError("shape")
        ts_arr = np.array(ts, np.float64) * 1e9
        if not (np.isfinite(ts_arr).all() and (ts_arr < 9.2e18).all()):
            raise UnfitError("t")
        log_ns = np.maximum(ts_arr.astype(np.int64), 0)
        codes = np.empty((n, len(lay.codes)), np.int64)
        for j, f in enumerate(lay.codes):
            codes[:, j] = self._codes(f, list(map(attrgetter(f.name), objs)))
        nprog = len(lay.programs)
        emit = np.ones((n, nprog), np.uint8)
        if nprog > 1:
            if lay.plant_tf:
                flat, emit[:, 1] = self._plant_pose(lay, flat, n)
            else:
                emit[:, 1] = np.isfinite(self._field(lay, flat, n, "position")).all(1) & \
                    np.isfinite(self._field(lay, flat, n, "quaternion")).all(1)
        return lay, flat, codes.ravel(), emit.ravel(), log_ns

    @staticmethod
    def _field(lay: Layout, flat: NDArray[np.float64], n: int, name: str
               ) -> NDArray[np.float64]:
        """(n, size) view of a vector field of a gathered block."""
        k = len(lay.scalars)
        _, _, c = lay.place[name]
        size = dict(lay.vectors)[name]
        return flat[n * k:n * (k + lay.width)].reshape(n, lay.width)[:, c:c + size]

    def _plant_pose(self, lay: Layout, flat: NDArray[np.float64], n: int
                    ) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """The plant transform's position and quaternion per row appended to ``flat``
        (:func:`plant_pose_kernel`; as :func:`replays.schemas.plant_transform_json`: the
        true pose when its six numbers are finite, else the reported one, else none)."""
        if not kernel_libm_agrees():
            raise UnfitError("sin/cos")
        have = dict(lay.vectors)
        offsets = np.full(4, -1, np.int64)
        for k, (p_name, r_name) in enumerate((("true_position", "true_rpy"),
                                              ("position", "rpy"))):
            if p_name in have and r_name in have:
                if have[p_name] != 3 or have[r_name] != 3:
                    raise UnfitError("planar pose")
                offsets[2 * k] = lay.place[p_name][2]
                offsets[2 * k + 1] = lay.place[r_name][2]
        pose = np.empty((n, 7))
        ok = np.empty(n, np.uint8)
        plant_pose_kernel(flat, n, n * len(lay.scalars), lay.width, offsets, pose, ok)
        return np.concatenate([flat, pose.ravel()]), ok

    def _codes(self, f: Field, col: list[Any]) -> NDArray[np.int64]:
        """Table entries of a code field's values (their JSON text: bool, str, names)."""
        kind = f.kind
        if kind == F_BOOL:
            t = self.code(F_BOOL, True, lambda: b"true")
            fl = self.code(F_BOOL, False, lambda: b"false")
            return np.where(np.fromiter(map(bool, col), bool, len(col)), t, fl)
        known = self._known.setdefault(kind, {})
        try:
            out = list(map(known.get, col))
        except TypeError:  # unhashable: a list of names
            raise UnfitError(f.name) from None
        if None in out:
            if kind == F_STR:
                if not set(map(type, col)) <= _STR_TYPES:
                    raise UnfitError(f.name)
                for v in col:
                    known.setdefault(v, self.code(F_STR, v, partial_dumps(v)))
            else:
                if not set(map(type, col)) <= {tuple} or not set(
                        map(type, chain.from_iterable(col))) <= _STR_TYPES:
                    raise UnfitError(f.name)
                for v in col:
                    known.setdefault(v, self.code(F_NAMES, v, partial_dumps(list(v))))
            out = list(map(known.get, col))
        return np.array(out, np.int64)

    # ------------------------------------------------------------------ the block

    def splice(self, blocks: list[tuple[Layout, Any, Any, Any, Any]],
               order: NDArray[np.int64], raw: list[tuple[int, int, int, bytes]],
               seq: NDArray[np.int64], writer: Any,
               offer: Callable[[NDArray[np.uint8], NDArray[np.int64]], None] | None = None
               ) -> None:
        """Write a block: the topics' gathered ``blocks`` (slot = index) and the ``raw``
        messages (channel, log ns, publish ns, data) in ``order`` into ``writer``'s
        chunks (:meth:`replays.recorder._FastWriter.add_records`), ending each chunk where
        it fills; ``offer(out, messages)`` after each kernel call sees the records written
        (rows: channel, log ns, offset in ``out``, data length)."""
        flats = [b[1] for b in blocks]
        text_bytes = orjson.dumps(np.concatenate(flats) if flats else np.empty(0),
                                  option=_OPT)
        text = np.frombuffer(text_bytes, np.uint8)
        nval = sum(int(f.shape[0]) for f in flats)
        starts = np.empty(max(nval, 1), np.int64)
        ends = np.empty(max(nval, 1), np.int64)
        slots = np.zeros((max(len(blocks), 1), 8), np.int64)
        slot_progs: list[int] = []
        vbase = cbase = ebase = lbase = 0
        n_msgs_max = len(raw)
        code_slots = 0
        for s, (lay, flat, codes, emit, log_ns) in enumerate(blocks):
            rows = log_ns.shape[0]
            slots[s] = (vbase, rows, cbase, len(lay.codes), ebase, lbase, len(slot_progs),
                        len(lay.programs))
            slot_progs.extend(lay.programs)
            vbase += flat.shape[0]
            cbase += codes.shape[0]
            ebase += emit.shape[0]
            lbase += rows
            n_msgs_max += emit.shape[0]
            code_slots = max(code_slots, len(lay.codes))
        if blocks:
            codes_all = np.concatenate([b[2] for b in blocks])
            emit_all = np.concatenate([b[3] for b in blocks])
            log_all = np.concatenate([b[4] for b in blocks])
        else:
            codes_all = np.zeros(1, np.int64)
            emit_all = np.zeros(1, np.uint8)
            log_all = np.zeros(1, np.int64)
        raw_data = b"".join([r[3] for r in raw])
        raw_arr = np.frombuffer(raw_data or b"\0", np.uint8)
        raw_off = np.zeros(len(raw) + 1, np.int64)
        if raw:
            np.cumsum([len(r[3]) for r in raw], out=raw_off[1:])
        raw_meta = np.array([r[:3] for r in raw] or [(0, 0, 0)], np.int64)
        pieces, piece_off, tables, table_off, programs, ops = self._arrays_now()
        progs = np.array(slot_progs or [0], np.int64)
        off = self._table_off
        longest = max((b - a for a, b in pairwise(off)), default=0)
        bound = (2 * len(text_bytes) + len(raw_data)
                 + n_msgs_max * (31 + 40 + len(self._pieces) + code_slots * longest))
        if self._out.shape[0] < bound:
            self._out = np.zeros(max(bound, 2 * self._out.shape[0]), np.uint8)
        out = self._out
        n_ch = seq.shape[0]
        rows_max = max(n_msgs_max, 1)
        messages = np.empty((rows_max, 4), np.int64)
        index = np.empty((n_ch, rows_max, 2), np.uint64)
        index_count = np.zeros(n_ch, np.int64)
        first_seen = np.empty(n_ch, np.int64)
        m = p = 0
        n_order = order.shape[0]
        clock = time.thread_time  # the kernels' CPU (GIL released), not their wall time
        started = clock()
        value_spans(text, starts, ends)
        kernel_s = clock() - started
        while m < n_order:
            index_count[:] = 0
            t0 = clock()
            nbytes, nmsg, m, p, nseen, full = splice_kernel(
                text, starts, ends, order, m, p, slots, progs, programs, ops, pieces,
                piece_off, codes_all, tables, table_off, emit_all, log_all, raw_arr,
                raw_off, raw_meta, seq, out, messages, index, index_count, first_seen,
                writer.chunk_tell(), writer.chunk_limit)
            kernel_s += clock() - t0
            if nmsg:
                writer.add_records(out[:nbytes], index, index_count, first_seen[:nseen])
                if offer is not None:
                    offer(out, messages[:nmsg])
            if full:
                writer.end_chunk()
        self.splice_s += kernel_s
        self.blocks += 1

    def warm_up(self) -> None:
        """Compile (or load) the kernels now: a one-message block into a scratch writer."""
        text = np.frombuffer(orjson.dumps(np.array([1.0, 2.0]), option=_OPT), np.uint8)
        starts, ends = np.empty(2, np.int64), np.empty(2, np.int64)
        value_spans(text, starts, ends)
        kernel_libm_agrees()
        i64, u8 = np.zeros((1, 8), np.int64), np.zeros(64, np.uint8)
        ro = np.frombuffer(b"\0", np.uint8)  # pieces, tables, raw: read-only, as splice's
        splice_kernel(text, starts, ends, np.zeros((0, 2), np.int64), 0, 0, i64,
                      np.zeros(1, np.int64), np.zeros((1, 3), np.int64),
                      np.zeros((1, 4), np.int64), ro, np.zeros(2, np.int64),
                      np.zeros(1, np.int64), ro, np.zeros(2, np.int64), u8,
                      np.zeros(1, np.int64), ro, np.zeros(2, np.int64),
                      np.zeros((1, 3), np.int64), np.zeros(1, np.int64), u8,
                      np.zeros((1, 4), np.int64), np.zeros((1, 1, 2), np.uint64),
                      np.zeros(1, np.int64), np.zeros(1, np.int64), 0, 1 << 20)


def partial_dumps(value: Any) -> Callable[[], bytes]:
    """A thunk of ``orjson.dumps(value)`` (a code table entry's text)."""
    return lambda: orjson.dumps(value)
