"""The fixed-rate real-time loop: game packets in, cable setpoints out, every tick on time.

Once per tick (default 1 kHz, on the monotonic clock, independent of the game's rate):

1. ``decode``: drain the listener, decode the newest datagram (older ones queued in the
   same tick are superseded: the loop wants the latest state, it never queues);
   malformed datagrams are counted and dropped, packets of no interest are counted;
2. ``washout``: the safety supervisor's gain, then sanitize -> cueing -> safety limiter;
   between packets the last VehicleState is **held** (not extrapolated: a held sample
   cannot overshoot, and the cueing's filters smooth the 60 Hz steps);
3. ``cdpr``: the CableSetpoint (IK, dynamics wrench, warm-started tensions, elastic
   compensation, motor angles);
4. ``rig``: hand the setpoint to the rig driver, read its feedback;
5. ``record``: hand the tick's objects to the recorder's queue (non-blocking), the
   tick's packet and VehicleState included: they are recorded after the send, with the
   tick's time, so that steps 1-4 (packet -> setpoint, what the end-to-end latency
   measures) do nothing else.

Steps 2-3 run as one compiled call where the pipeline allows it (the default classical
cueing on a robot with the compiled gate: :class:`bridge.fastpath.CompiledTick`); with a
rig that lends its message rows (``message_block`` / ``send_message``: the ``zmq+pub://``
rig) the message is sent before the tick's PlatformTarget and CableSetpoint are built,
and those are built from the same arrays in step 5 (the same values as the object path;
``use_compiled_tick(False)`` / ``cablesim live --object-path`` runs the objects alone).

Two more parts of a tick wait until after the send, on either path: the rest of the
supervisor's update of a new packet (:meth:`~bridge.supervisor.Supervisor.begin` gives the
tick's gain before it, :meth:`~bridge.supervisor.Supervisor.settle` runs the teleport test
and the transitions after it; they cannot change that tick's gain or cueing reset), and
the decoder's arrays for the next packet (its optional ``prepare_next()``). In
``tools/latency_bench``'s 1 kHz UDP scenario under SCHED_FIFO they took the packet ->
send part of a tick from ~107 to ~93 us (median, the tick start to the send).

Scheduling sleeps until ``spin_s`` before the deadline, then spins. A tick that starts
late is counted in ``late_s``; one that ends after the next tick was due is a deadline
miss, and the schedule skips ahead instead of bursting to catch up. The garbage
collector is kept out of the ticks: everything alive at the start is frozen
(``gc.freeze``), automatic collection is off, and a young-generation collection runs
between ticks when at least half a period is left.

``wake_on_input`` (opt-in, ``cablesim live --wake-on-input``): a fixed-rate tick makes a
packet wait on average half a period (500 us at 1 kHz) before a tick uses it. With this
option the loop waits on the listener (``select`` on the UDP socket, or on the ZeroMQ
socket's ``ZMQ_FD`` with ``ZMQ_EVENTS``; microsecond timeouts) instead of sleeping, and
a packet starts a tick at once; the schedule then restarts from that tick (the next
timer tick is one period and a guard, :data:`WAKE_GUARD`, later). Two input-started
ticks are never closer than ``wake_min_spacing`` periods (default 0.25; a timer tick
does not delay the next packet), so a flood raises the tick rate to at most 4x and the
rest is superseded, never queued. The loop sleeps out the spacing (it does not spin: a
flood that spun there took a whole core, and under SCHED_FIFO the kernel's RT throttling
then stopped the loop for 50 ms). Measured with ``cablesim bench --rt-priority 20``:
0.25 gives a 1 kHz game p50 ~200 us end to end and a 10 kHz flood p50 ~230 us with no
deadline miss; 0.9 keeps a flood at ~1 kHz but makes the second packet of a burst wait.

The washout's filters are discretised per dt and cached per dt rounded to 1 us
(``washout.filters``, 256 entries, ~200-350 us per new dt). Handing the washout the
measured tick time makes every jittery dt a new key: on a loaded machine that was a
cache miss nearly every tick (426 discretisations in 441 ticks), which made ticks later
still. So :meth:`run` gives the washout the *scheduled* tick time (``start + k period``), and
in ``wake_on_input`` mode the tick time snapped to a grid of ``dt_quantum_s`` (default
period / 20, 50 us at 1 kHz; error <= 25 us, no drift since absolute times are snapped),
which keeps dt to a few dozen cached values. Everything else (supervisor, input age,
records) uses the measured time.

The setpoint stream (DESIGN.md "The setpoint stream (the rig's contract)"): the washout
integrates at most one period per tick (``Washout.max_step``, set here), so setpoint k is
for ``t0 + k period`` whatever the wall clock did: a late tick or a skip-ahead after a
stall is one step, and a stall is a hold (the rig keeps the last setpoint; the next one
continues from it). Before the rig, the final per-cable shaper (:mod:`cdpr.shaper`,
inside the compiled tick or on the object path's setpoint) keeps every cable within its
``max_speed`` and ``max_acceleration`` at that step, parking included; its actions are
``cable-rate`` in the target's ``limited``. Measured with ``cablesim live --rig pybullet``
on the shared DiRT stage and a SIGSTOP of 1 s: 32 mm in one tick and 27000 m/s^2 before,
0.59 mm and 17 m/s^2 after (``tools/stream_check``).

Stage times: each stage's time is the difference of two ``clock`` readings around it.
With a ``cpu_clock`` (a replay: the main thread's CPU clock, ``time.thread_time``) the
tick's compute time is read on that clock at its start and end only, and the five
stages are that CPU time split in the proportions of the (wall) ``clock``'s readings:
they still sum to the tick's CPU time, and equal each stage's own CPU time while the
thread runs through the tick undisturbed (a wait inside one stage, e.g. for the GIL, is
then shared by all in proportion). A thread CPU clock read is a system call (no vDSO):
~2.6 us inside a replay tick, so a replay reads it twice a tick, not five times.

Per-stage times (s) of every tick are kept in bounded ring buffers for the summary:
:data:`DETAIL_STAGES` (the washout's parts from ``Washout.last_stage_s`` when the
washout reports it), the loop jitter (tick start - schedule) and the compute time.
A rig driver with a ``note_input(seq, t_recv, t_sent)`` method is told which game
packet the following setpoints use (the ``zmq+pub://`` rig puts it into every message:
``docs/rig_protocol.md``, version 2), so end-to-end latency can be matched per packet.
"""

from __future__ import annotations

import gc
import math
import select
import struct
import time
from array import array
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from bridge.decoders.base import DecodeError, Decoder
from bridge.fastpath import CompiledTick, shape_setpoint
from bridge.payload import PayloadMonitor
from bridge.rigs.base import RigDriver, RigState
from bridge.supervisor import Event, Supervisor
from cdpr.fastinit import slot_filler
from cdpr.jit import kernel
from cdpr.setpoint import CableSetpoint, SetpointGenerator
from cdpr.shaper import CableShaper
from washout.limiter import substeps
from washout.messages import PlatformTarget, VehicleState
from washout.pipeline import Washout

STAGES = ("decode", "washout", "cdpr", "rig", "record")
SKIP_AHEAD_PREPARED = 8
"""The washout's filter matrices are built up front for steps of 1 to this many periods
(the dt after a stall of up to 7 periods)."""
WAKE_GUARD = 0.1
"""Wake mode: the first timer tick after an input tick comes this many periods later
than one period. Input at the loop's own rate (a 1 kHz game) arrives about when that
timer tick is due; with no guard the two raced, and a packet that came just after the
timer tick's poll waited for the whole tick: with a game sending every 1000 +- 10 us,
24 % of the packets took ~140 us longer (``cablesim bench``, 1 kHz UDP, SCHED_FIFO; a
sender steady to +-1 us lost ~5 % of its packets to timer ticks, then used at once).
The cost: at most 1.1 periods between setpoints when the input stops."""
MISSED_KEPT = 20
"""The summary's ``missed_ticks`` keeps the last this many deadline misses."""
WASHOUT_PARTS = ("sanitize", "cueing", "limiter", "kinematics", "tensions")
DETAIL_STAGES = ("decode", *WASHOUT_PARTS, "washout", "setpoint", "publish", "record")
"""The summary's stages: ``washout`` is the whole washout (supervisor gain included),
``setpoint`` the cdpr stage, ``publish`` the rig driver's send and feedback, ``record``
the recorder's part (and, on the compiled tick with a rig that lends its message rows,
the building of the tick's objects after the send)."""
HOLD_POLICY = "hold"
WINDOW_TICKS = 120_000
"""Ticks kept for percentiles: the last two minutes at 1 kHz (sessions run for hours)."""


@dataclass(frozen=True, slots=True)
class LoopTiming:
    """One tick's timing (DESIGN.md): s throughout; ``stages`` in :data:`STAGES` order."""

    t: float
    compute_s: float
    late_s: float
    deadline_met: bool
    input_age_s: float
    stages: tuple[float, ...]


_new_timing = slot_filler(LoopTiming)
"""``LoopTiming(...)`` without the frozen ``__init__`` (:mod:`cdpr.fastinit`)."""


@kernel
def account_kernel(tensions: NDArray[np.float64], position: NDArray[np.float64],
                   rpy: NDArray[np.float64], lo: NDArray[np.float64],
                   hi: NDArray[np.float64], home: NDArray[np.float64], offset: float
                   ) -> tuple[float, float, int, float]:
    """A tick's setpoint and target for :class:`LoopStats`: (min and max tension, N;
    1 if the pose (position, rpy) is inside the box [lo, hi] (6,) else 0; the larger of
    ``offset`` and the largest |pose - home|, m or rad). Python's ``min``/``max``
    semantics (a later value replaces only when smaller / greater), so NaN behaves as the
    interpreted form's. -1 (nothing computed) for vectors of other sizes."""
    if (tensions.shape[0] == 0 or position.shape[0] != 3 or rpy.shape[0] != 3
            or lo.shape[0] != 6 or hi.shape[0] != 6 or home.shape[0] != 6):
        return 0.0, 0.0, -1, offset
    tmin = tensions[0]
    tmax = tensions[0]
    for i in range(1, tensions.shape[0]):
        x = tensions[i]
        if x < tmin:
            tmin = x
        if x > tmax:
            tmax = x
    inside = 1
    for i in range(6):
        p = position[i] if i < 3 else rpy[i - 3]
        if not (lo[i] <= p and p <= hi[i]):
            inside = 0
        d = abs(p - home[i])
        if d > offset:
            offset = d
    return tmin, tmax, inside, offset


class PacketSource(Protocol):
    """What the loop needs of a listener: ``poll()`` -> packets with ``data``, ``t_recv``."""

    def poll(self) -> list[Any]: ...


class Recorder(Protocol):
    """Takes the tick's objects without blocking (the MCAP writer runs off the loop)."""

    def record(self, topic: str, t: float, obj: object) -> None: ...


class StageTable:
    """A bounded window of per-tick rows of floats (s), one column per name, in one flat
    ``array('d')`` (one slice write per tick, no per-sample objects), plus each column's
    all-time maximum (:attr:`maxima`) and sum (:attr:`sums`, for the means of a replay),
    folded from the rows in blocks of :data:`FOLD_ROWS` (one numpy max and sum per block
    instead of a Python loop per row: ~1.5 -> ~0.6 us a tick) and when read. A row
    shorter than the names is padded with zeros."""

    __slots__ = ("_buf", "_fold_at", "_folded", "_i", "_k", "_maxima", "_n", "_pack", "_pad",
                 "_sums", "names", "size")
    FOLD_ROWS = 1024

    def __init__(self, names: tuple[str, ...], size: int = WINDOW_TICKS) -> None:
        self.names = names
        self.size = size
        self._k = len(names)
        self._buf = array("d", bytes(8 * size * len(names)))
        self._i = 0
        self._n = 0
        self._folded = 0  # rows appended since the last fold (the ones before _i)
        self._fold_at = min(self.FOLD_ROWS, size)  # before a row not folded is overwritten
        self._maxima = [0.0] * len(names)
        self._sums = [0.0] * len(names)
        self._pad = (0.0,) * len(names)
        self._pack = struct.Struct(f"={len(names)}d").pack_into  # ~0.2 us, array() ~0.37

    def append(self, row: tuple[float, ...]) -> None:
        """One tick's values, in :attr:`names` order (a shorter row fills the first ones,
        zeros the rest)."""
        k = self._k
        i = self._i
        if len(row) != k:
            row = (*row, *self._pad)[:k]
        self._pack(self._buf, 8 * i * k, *row)
        self._i = 0 if i + 1 == self.size else i + 1
        if self._n < self.size:
            self._n += 1
        self._folded += 1
        if self._folded >= self._fold_at:
            self._fold()

    def _fold(self) -> None:
        """The rows appended since the last fold into :attr:`maxima`."""
        count, self._folded = min(self._folded, self.size), 0
        if count == 0:
            return
        k = self._k
        table = np.frombuffer(self._buf, dtype=np.float64).reshape(self.size, k)
        start = self._i - count
        block = table[start:self._i] if start >= 0 else \
            np.concatenate([table[start:], table[:self._i]])
        top = block.max(axis=0).tolist()
        maxima = self._maxima
        for j, value in enumerate(top):
            if value > maxima[j]:
                maxima[j] = value
        for j, value in enumerate(block.sum(axis=0).tolist()):
            self._sums[j] += value

    @property
    def maxima(self) -> list[float]:
        """Each column's all-time maximum (s; 0 if never positive)."""
        self._fold()
        return self._maxima

    @property
    def sums(self) -> list[float]:
        """Each column's sum over every row appended (s; pairwise within each block)."""
        self._fold()
        return list(self._sums)

    def __len__(self) -> int:
        return self._n

    def column(self, name: str) -> np.ndarray:
        """The samples of one column held now (order not kept)."""
        k = len(self.names)
        table = np.frombuffer(self._buf, dtype=np.float64, count=self._n * k)
        return table.reshape(self._n, k)[:, self.names.index(name)].copy()

    def medians(self) -> np.ndarray:
        """Each column's median over the window (s; zeros when empty)."""
        k = self._k
        if self._n == 0:
            return np.zeros(k)
        table = np.frombuffer(self._buf, dtype=np.float64, count=self._n * k)
        return np.median(table.reshape(self._n, k), axis=0)

    def percentiles_us(self, name: str) -> dict[str, float]:
        """p50 / p99 over the window and the all-time max of a column, us."""
        v = self.column(name)
        top = self.maxima[self.names.index(name)] * 1e6
        if v.size == 0:
            return {"p50": 0.0, "p99": 0.0, "max": top}
        p50, p99 = np.percentile(v, [50, 99])
        return {"p50": float(p50) * 1e6, "p99": float(p99) * 1e6, "max": top}


class NullRecorder:
    """Records nothing; counts what it was given."""

    def __init__(self) -> None:
        self.count = 0

    def record(self, topic: str, t: float, obj: object) -> None:
        self.count += 1


@dataclass
class LoopStats:
    """What happened over a run (the live command's summary)."""

    ticks: int = 0
    deadline_misses: int = 0
    late_ticks: int = 0
    packets: int = 0
    decoded: int = 0
    ignored: int = 0
    superseded: int = 0
    decode_errors: int = 0
    infeasible_setpoints: int = 0
    tension_min: float = math.inf
    tension_max: float = -math.inf
    max_abs_pose_offset: float = 0.0
    outside_box: int = 0
    # ticks per target ``limited`` tuple (one dict update a tick; :attr:`limits` folds it)
    limited: dict[tuple[str, ...], int] = field(default_factory=dict)
    # the last two minutes at 1 kHz, for percentiles (bounded: sessions run for hours)
    compute_s: deque[float] = field(default_factory=lambda: deque(maxlen=WINDOW_TICKS))
    compute_max_s: float = 0.0
    last_error: str = ""
    # per tick: the 5 STAGES, the jitter (late_s), then the washout's parts if reported
    stages: StageTable = field(default_factory=lambda: StageTable(
        (*STAGES, "jitter", *WASHOUT_PARTS)))
    washout_parts: bool = False
    input_ticks: int = 0
    wake_on_input: bool = False
    # ticks of the compiled tick (bridge.fastpath): message first, objects after the send
    compiled_ticks: int = 0
    # the last MISSED_KEPT deadline misses: when, how late, and where the time went
    missed: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=MISSED_KEPT))

    @property
    def limits(self) -> Counter[str]:
        """Ticks per limit name (a name twice in one tick's ``limited`` counts twice), in
        the order the names first acted: folded from :attr:`limited` when read (a
        Counter update per name and tick cost ~0.8 us of a replay tick)."""
        limits: Counter[str] = Counter()
        for names, count in self.limited.items():
            for name in names:
                limits[name] += count
        return limits

    def _stages_us(self) -> dict[str, dict[str, float]]:
        """The summary's stages (:data:`DETAIL_STAGES`; the washout's parts only when the
        washout reports them) -> p50 / p99 / max, us."""
        column = {"setpoint": "cdpr", "publish": "rig"}
        return {name: self.stages.percentiles_us(column.get(name, name))
                for name in DETAIL_STAGES if self.washout_parts or name not in WASHOUT_PARTS}

    def summary(self, events: list[Event]) -> dict[str, Any]:
        """JSON-ready summary (SI units)."""
        compute = np.array(self.compute_s) if self.compute_s else np.zeros(1)
        return {
            "ticks": self.ticks,
            "deadline_misses": self.deadline_misses,
            "late_ticks": self.late_ticks,
            "packets": self.packets,
            "decoded": self.decoded,
            "ignored": self.ignored,
            "superseded": self.superseded,
            "decode_errors": self.decode_errors,
            "infeasible_setpoints": self.infeasible_setpoints,
            "outside_box": self.outside_box,
            "tension_min_n": None if self.ticks == 0 else self.tension_min,
            "tension_max_n": None if self.ticks == 0 else self.tension_max,
            "max_pose_offset": self.max_abs_pose_offset,
            "compute_us": {"p50": float(np.percentile(compute, 50)) * 1e6,
                           "p99": float(np.percentile(compute, 99)) * 1e6,
                           "max": max(float(compute.max()), self.compute_max_s) * 1e6,
                           "window_ticks": len(self.compute_s)},
            "stages_us": self._stages_us(),
            "jitter_us": self.stages.percentiles_us("jitter"),
            "wake_on_input": self.wake_on_input,
            "input_ticks": self.input_ticks,
            "compiled_ticks": self.compiled_ticks,
            "limits": dict(self.limits),
            "events": [{"t": e.t, "from": e.previous, "to": e.mode, "reason": e.reason}
                       for e in events],
            "hold_policy": HOLD_POLICY,
            "missed_ticks": list(self.missed),
        }


@dataclass(frozen=True, slots=True)
class LoopStatus:
    """The once-a-second status line's content."""

    t: float
    rate_hz: float
    input_age_s: float
    mode: str
    limits: tuple[str, ...]
    tension_min: float
    tension_max: float
    deadline_misses: int

    def line(self) -> str:
        age = "no input" if not math.isfinite(self.input_age_s) else \
            f"input age {self.input_age_s * 1e3:5.0f} ms"
        limits = ",".join(self.limits) or "-"
        return (f"{self.rate_hz:6.0f} Hz  {age}  {self.mode:<11s}  tensions "
                f"{self.tension_min:5.0f}-{self.tension_max:5.0f} N  misses "
                f"{self.deadline_misses}  limits {limits}")


def make_waiter(listener: object) -> Callable[[float], bool] | None:
    """``wait(timeout_s) -> bool``: block until the listener has input or the timeout
    (s, microsecond resolution) passes; True if input is (probably) waiting.

    Uses the listener's own ``wait`` if it has one, else ``select`` on ``fileno()`` (UDP),
    else the ZeroMQ socket's ``ZMQ_FD`` (edge-triggered: ``ZMQ_EVENTS`` is checked
    before and after the select). None for a listener that offers none of these.
    """
    own = getattr(listener, "wait", None)
    if callable(own):
        return own  # type: ignore[no-any-return]
    sel = select.select
    fileno = getattr(listener, "fileno", None)
    if callable(fileno):
        fd = fileno()
        if isinstance(fd, int) and fd >= 0:
            fds = [fd]

            def wait_fd(timeout: float) -> bool:
                return bool(sel(fds, [], [], timeout if timeout > 0.0 else 0.0)[0])

            return wait_fd
    sock = getattr(listener, "socket", None)
    if sock is not None and hasattr(sock, "getsockopt"):
        import zmq

        zfd = [sock.getsockopt(zmq.FD)]
        events, pollin = zmq.EVENTS, zmq.POLLIN

        def wait_zmq(timeout: float) -> bool:
            if sock.getsockopt(events) & pollin:
                return True
            if timeout > 0.0:
                sel(zfd, [], [], timeout)
            return bool(sock.getsockopt(events) & pollin)

        return wait_zmq
    return None


class RealTimeLoop:
    """The loop; :meth:`tick` does one tick's work, :meth:`run` schedules ticks.

    Parameters
    ----------
    listener : PacketSource
    decoder : Decoder
    washout : Washout
    setpoints : SetpointGenerator
    rig : RigDriver
    supervisor : Supervisor
    recorder : Recorder, optional
    rate_hz : float
    spin_s : float
        How long before a deadline the loop stops sleeping and spins.
    clock : callable
        Monotonic clock (s).
    cpu_clock : callable, optional
        A thread CPU clock (s; a replay's ``time.thread_time``): each tick's compute time
        is read on it, at the tick's start and end only, and its stages are that time
        split in the proportions of ``clock``'s readings (module notes, "Stage times").
    wake_on_input : bool
        Tick as soon as a packet arrives (see the module docstring); needs a listener
        with ``wait(timeout)``, ``fileno()`` (UDP) or a ZeroMQ ``socket``.
    wake_min_spacing : float
        Least time between the starts of two input-started ticks in that mode, periods.
    dt_quantum_s : float, optional
        Grid (s) the washout's time is snapped to; default period / 20 (rounded to 1 us)
        with ``wake_on_input``, 0 (no snapping) otherwise.
    busy_poll_s : float
        ``wake_on_input`` only: spin on non-blocking readiness checks for up to this long
        (s) after each tick before blocking in ``select`` (0, the default: always block).
        Spinning skips the scheduler's wake-up of a blocked process but holds a core.
        Measured with ``cablesim bench`` (1 kHz UDP input, wake mode) on the shared
        2-core box with the game and the rig probe running, spinning the whole period
        cut the game -> bridge time by 16-20 us but the end-to-end p50 by only 6-15 us,
        and left fewer packets matched (more superseded) and more deadline misses; so
        it stays off unless a rig PC has a core to give.
    compiled_tick : bool
        Use the compiled tick where it applies (default; :meth:`use_compiled_tick`).
    prepared_steps : int
        The washout's filter matrices are built now for steps of 1 to this many periods
        (default :data:`SKIP_AHEAD_PREPARED`; a replay on its simulated clock, whose
        ticks are always one period apart, needs 1: ~0.2 s less set-up per replay).
    """

    def __init__(self, listener: PacketSource, decoder: Decoder, washout: Washout,
                 setpoints: SetpointGenerator, rig: RigDriver, supervisor: Supervisor,
                 recorder: Recorder | None = None, rate_hz: float = 1000.0,
                 spin_s: float = 2e-4, clock: Callable[[], float] = time.monotonic, *,
                 cpu_clock: Callable[[], float] | None = None,
                 wake_on_input: bool = False, wake_min_spacing: float = 0.25,
                 dt_quantum_s: float | None = None, busy_poll_s: float = 0.0,
                 compiled_tick: bool = True, payload: bool = True,
                 payload_kg: float | None = None,
                 prepared_steps: int = SKIP_AHEAD_PREPARED) -> None:
        if not (math.isfinite(busy_poll_s) and 0.0 <= busy_poll_s <= 1.0):
            raise ValueError(f"busy_poll_s must be within 0-1 s, got {busy_poll_s}")
        self.busy_poll_s = float(busy_poll_s)
        if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 20_000.0):
            raise ValueError(f"--rate must be within 1-20000 Hz, got {rate_hz}")
        self.listener = listener
        self.decoder = decoder
        # a decoder's arrays for the next packet, made after each tick's send (optional)
        self._prepare_input: Callable[[], None] | None = getattr(decoder, "prepare_next",
                                                                  None)
        self.washout = washout
        self.setpoints = setpoints
        self.rig = rig
        # a rig that servos on the platform pose (the plant's robust-pid drive) also gets
        # the tick's PlatformTarget: rig.send(setpoint, target)
        self._rig_takes_target = bool(getattr(rig, "takes_target", False))
        prepare = getattr(washout, "prepare", None)
        if prepare is not None:  # the filters' matrices now, not in the first ticks
            # and for the steps after a late tick: the schedule skips ahead by whole
            # periods, and a first-seen dt of 2 periods cost 1.3 ms of matrix building in
            # the very next tick (a second deadline miss, seen in a 5-minute soak)
            prepare(*(k / rate_hz for k in range(1, max(int(prepared_steps), 1) + 1)))
        self.supervisor = supervisor
        self.recorder = recorder or NullRecorder()
        self.period = 1.0 / rate_hz
        # the stream's contract (module docstring): one tick is at most one period of
        # motion, and the last stage before the rig keeps the cables' rate limits
        washout.max_step = self.period
        self.shaper = CableShaper(washout.robot, self.period)
        self.spin_s = spin_s
        self.clock = clock
        self.cpu_clock = cpu_clock
        self.stats = LoopStats()
        self.wake_on_input = False
        self.wake_min_spacing = 0.0
        self.wake_guard = 0.0
        self.dt_quantum_s = 0.0
        self._waiter: Callable[[float], bool] | None = None
        if wake_on_input:
            self.enable_wake_on_input(wake_min_spacing, dt_quantum_s)
        self.compiled: CompiledTick | None = None
        self._message: np.ndarray | None = None
        self._send_message: Callable[[float, bool], None] | None = None
        if compiled_tick:
            self.use_compiled_tick()
        self._note_input = getattr(rig, "note_input", None)
        self._noted: VehicleState | None = None
        self._parts = hasattr(washout, "last_stage_s")
        self.stats.washout_parts = self._parts
        self.state: VehicleState | None = None
        self.target: PlatformTarget | None = None
        self.setpoint: CableSetpoint | None = None
        self.rig_state: RigState | None = None
        self._events_seen = 0
        # the payload estimate of the soft start (bridge.payload); payload_kg: --payload
        gate = getattr(washout.limiter, "_gate", None)
        self.payload: PayloadMonitor | None = None
        if (payload or payload_kg is not None) and gate is not None:
            self.payload = PayloadMonitor(washout.robot, [setpoints, washout,
                                                          washout.limiter], gate,
                                          override=payload_kg)
        lo, hi = washout.robot.workspace.lower, washout.robot.workspace.upper
        self._home = washout.robot.home_pose
        self._home_arr = np.array(self._home, dtype=float)
        self._lo, self._hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
        n = washout.robot.n_cables
        account_kernel(np.zeros(n), np.zeros(3), np.zeros(3), self._lo, self._hi,
                       self._home_arr, 0.0)  # compiled (or loaded) now, never in a tick
        if getattr(account_kernel, "signatures", None):
            account_kernel.disable_compile()  # other array kinds: float64 copies

    def enable_wake_on_input(self, min_spacing: float = 0.25,
                             dt_quantum_s: float | None = None,
                             guard: float = WAKE_GUARD) -> None:
        """Switch :meth:`run` to waking on input (the constructor's ``wake_on_input``;
        arguments as ``wake_min_spacing`` and ``dt_quantum_s``; ``guard``: periods the
        first timer tick after an input tick waits beyond one period, :data:`WAKE_GUARD`).
        Raises ValueError for a listener that cannot be waited on or out-of-range
        arguments."""
        if not (math.isfinite(min_spacing) and 0.0 <= min_spacing <= 1.0):
            raise ValueError(f"wake_min_spacing must be within 0-1 periods, got {min_spacing}")
        if not (math.isfinite(guard) and 0.0 <= guard <= 1.0):
            raise ValueError(f"the wake guard (--wake-guard) must be within 0-1 periods, "
                             f"got {guard}")
        if dt_quantum_s is None:
            dt_quantum_s = max(round(self.period / 20, 6), 1e-6)
        if not (math.isfinite(dt_quantum_s) and 0.0 <= dt_quantum_s <= 0.5 * self.period):
            raise ValueError(f"dt_quantum_s must be within 0 and half a period, "
                             f"got {dt_quantum_s}")
        waiter = make_waiter(self.listener)
        if waiter is None:
            raise ValueError(f"--wake-on-input needs a listener that can be waited on "
                             f"(UDP or ZeroMQ), not {type(self.listener).__name__}")
        self._waiter = waiter
        self.wake_on_input = self.stats.wake_on_input = True
        self.wake_min_spacing = min_spacing * self.period
        self.wake_guard = guard * self.period
        self.dt_quantum_s = dt_quantum_s
        prepare = getattr(self.washout, "prepare", None)
        if prepare is not None and dt_quantum_s > 0.0:
            # every dt of the grid up to SKIP_AHEAD_PREPARED periods (late ticks, stalls):
            # its filter matrices now, not the first time it occurs in a session (~0.1-1.3
            # ms each, a p99.9 tail or a second miss; 160 of them take ~25 ms here)
            count = math.ceil(SKIP_AHEAD_PREPARED * self.period / dt_quantum_s - 1e-9)
            prepare(*(k * dt_quantum_s for k in range(1, count + 1)))

    # ------------------------------------------------------------------ one tick

    def _decode(self) -> tuple[Any, VehicleState | None]:
        """Poll the listener and decode the newest packet; returns (packet, state) for the
        recorder (None for what there is none of; state None for a malformed or ignored
        packet), recorded after the tick's send (the latency-critical part is before)."""
        packets = self.listener.poll()
        if not packets:
            return None, None
        stats = self.stats
        stats.packets += len(packets)
        stats.superseded += len(packets) - 1  # a latest-only listener counts its own
        packet = packets[-1]
        try:
            state = self.decoder.decode(packet.data, packet.t_recv)
        except DecodeError as exc:
            stats.decode_errors += 1
            stats.last_error = str(exc)
            return packet, None
        if state is None:
            stats.ignored += 1
            return packet, None
        stats.decoded += 1
        self.state = state
        return packet, state

    def tick(self, t: float, late_s: float = 0.0, t_washout: float | None = None
             ) -> LoopTiming:
        """Do one tick's work at monotonic time ``t``; the washout steps to ``t_washout``
        (default ``t``; :meth:`run` gives it the scheduled time, see the module docstring).

        Everything up to the rig's ``send`` is the latency-critical part (packet ->
        setpoint); the recording of the tick's packet and state (``/game/raw``,
        ``/vehicle/state``, with the tick's time ``t`` and in the same order per topic),
        the feedback poll and the accounting come after it."""
        clock, cpu = self.clock, self.cpu_clock
        p0 = 0.0 if cpu is None else cpu()
        c0 = clock()
        packet, decoded = self._decode()
        c1 = clock()
        state = self.state
        if state is not self._noted and state is not None and self._note_input is not None:
            self._note_input(state.seq, state.t_recv, state.t_game)
            self._noted = state
        supervisor = self.supervisor
        gain = supervisor.begin(t, state)  # settle() after the send
        if supervisor.take_reset():
            self.washout.cueing.reset()
        t_w = t if t_washout is None else t_washout
        compiled = self.compiled
        answer = None if compiled is None else compiled.step(state, t_w, gain, self._message)
        built = True  # the tick's objects exist before the send
        if answer is None:  # the object path
            washout = self.washout
            target = washout.step(state, t_w, gain)
            c2 = clock()
            setpoint = self.setpoints.compute_gated(target, washout.limiter)
            target = shape_setpoint(self.shaper, target, setpoint,
                                    substeps(washout.last_dt)[0])
            c3 = clock()
            self._send(setpoint, target)
        elif answer is True:  # the message rows hold the setpoint
            c2 = c3 = clock()  # c2: set from the kernel's setpoint time after the send
            if self._send_message is not None:  # the rig's own rows: send, then build
                self._send_message(compiled.t_target(), True)  # type: ignore[union-attr]
                built = False
            else:
                target, setpoint = compiled.finish()  # type: ignore[union-attr]
                if self._rig_takes_target:  # _send, written out: one call less a tick
                    self.rig.send(setpoint, target)  # type: ignore[call-arg]
                else:
                    self.rig.send(setpoint)
        else:  # a rare limiter path, finished in Python
            target, setpoint = answer
            c2 = c3 = clock()
            self._send(setpoint, target)
        feedback = self.rig.feedback()
        if feedback is not None:
            self.rig_state = feedback
        c4 = clock()
        if not built:
            target, setpoint = compiled.finish()  # type: ignore[union-attr]
        supervisor.settle()
        monitor = self.payload
        if monitor is not None:  # after the send (a re-estimate watches every tick)
            monitor.observe(t, supervisor, gain, feedback, target)
        if self._prepare_input is not None:
            self._prepare_input()
        if answer is True:
            self.stats.compiled_ticks += 1
            c2 = c3 - compiled.setpoint_s  # type: ignore[union-attr]
        record = self.recorder.record
        if packet is not None:
            record("/game/raw", t, packet)
            if decoded is not None:
                record("/vehicle/state", t, decoded)
        record("/washout/target", t, target)
        record("/cdpr/setpoint", t, setpoint)
        if feedback is not None:
            record("/rig/state", t, feedback)
        events = supervisor.events
        while self._events_seen < len(events):
            record("/events", t, events[self._events_seen])
            self._events_seen += 1
        c5 = clock()
        compute = c5 - c0
        if cpu is None:
            stages = (c1 - c0, c2 - c1, c3 - c2, c4 - c3, c5 - c4)
        else:  # the tick's CPU time, split as the wall clock saw it (module notes)
            wall, compute = compute, cpu() - p0
            k = compute / wall if wall > 0.0 else 0.0
            stages = ((c1 - c0) * k, (c2 - c1) * k, (c3 - c2) * k, (c4 - c3) * k,
                      (c5 - c4) * k)
        age = math.inf if state is None else t - state.t_recv
        met = late_s + compute <= self.period
        timing = _new_timing(t, compute, late_s, met, age, stages)
        record("/loop/timing", t, timing)
        self._account(target, setpoint, compute, stages, late_s, met, timing)
        self.target, self.setpoint = target, setpoint
        return timing

    def _send(self, setpoint: CableSetpoint, target: PlatformTarget) -> None:
        """The rig's ``send`` of a setpoint (with its target for a rig that takes it)."""
        if self._rig_takes_target:
            self.rig.send(setpoint, target)  # type: ignore[call-arg]
        else:
            self.rig.send(setpoint)

    def use_compiled_tick(self, on: bool = True) -> bool:
        """Run the ticks with the compiled tick (:mod:`bridge.fastpath`, the default where
        the pipeline allows it) or, ``on=False``, with the stages' objects alone (to
        compare). Returns whether the compiled tick is in use."""
        self.compiled = CompiledTick.of(self.washout, self.setpoints, self.shaper) if on \
            else None
        self._message = None
        self._send_message = None
        if self.compiled is not None:
            block = getattr(self.rig, "message_block", None)
            send = getattr(self.rig, "send_message", None)
            if block is not None and send is not None:
                rows = block(self.compiled.message.shape[1])
                flags = rows.flags
                if (rows.dtype == np.float64 and rows.shape == self.compiled.message.shape
                        and flags.c_contiguous and flags.writeable and flags.aligned):
                    self._message, self._send_message = rows, send  # the kernel's kind
        return self.compiled is not None

    def _account(self, target: PlatformTarget, setpoint: CableSetpoint, compute: float,
                 stages: tuple[float, ...], late_s: float, met: bool,
                 timing: LoopTiming) -> None:
        """The tick's share of :class:`LoopStats` (``timing``'s fields passed as they are:
        no attribute reads)."""
        s = self.stats
        s.ticks += 1
        s.compute_s.append(compute)
        if compute > s.compute_max_s:
            s.compute_max_s = compute
        parts = self.washout.last_stage_s if self._parts else None  # type: ignore[attr-defined]
        if parts is not None and len(parts) == len(WASHOUT_PARTS):
            s.stages.append((*stages, late_s, *parts))
        else:
            s.stages.append((*stages, late_s))
        if not met:
            s.deadline_misses += 1
            self._note_miss(timing)
        if late_s > 0.5 * self.period:
            s.late_ticks += 1
        if not setpoint.feasible:
            s.infeasible_setpoints += 1
        tensions, position, rpy = setpoint.tensions, target.position, target.rpy
        try:  # one compiled call (~0.9 us; interpreted loops ~2.6 us)
            tmin, tmax, inside, offset = account_kernel(
                tensions, position, rpy, self._lo, self._hi, self._home_arr,
                s.max_abs_pose_offset)
        except TypeError:  # arrays of another kind than the kernel's (read-only, lists)
            tmin, tmax, inside, offset = account_kernel(
                *(np.array(v, dtype=float).reshape(-1) for v in (tensions, position, rpy)),
                self._lo, self._hi, self._home_arr, s.max_abs_pose_offset)
        if inside < 0:
            raise ValueError(f"a tick of {np.size(tensions)} tensions and a pose of "
                             f"{np.size(position)} + {np.size(rpy)} values")
        if tmin < s.tension_min:
            s.tension_min = tmin
        if tmax > s.tension_max:
            s.tension_max = tmax
        if not inside:
            s.outside_box += 1
        s.max_abs_pose_offset = offset
        limited = target.limited
        if limited:
            counts = s.limited
            try:
                counts[limited] = counts.get(limited, 0) + 1
            except TypeError:  # not hashable (a list): its names as a tuple
                key = tuple(limited)
                counts[key] = counts.get(key, 0) + 1

    def _note_miss(self, timing: LoopTiming) -> None:
        """Keep a missed tick's account for the summary's ``missed_ticks``: its time (s,
        monotonic), how late it started and its compute (us), the supervisor's mode and
        every stage's time (us; the washout's parts too when it reports them), so that a
        rig owner can tell a stall inside one stage (the machine: see ``cablesim stalls``)
        from a slow stage."""
        stages = dict(zip(("decode", "washout", "setpoint", "publish", "record"),
                          (round(x * 1e6, 1) for x in timing.stages), strict=True))
        parts = getattr(self.washout, "last_stage_s", None) if self._parts else None
        if parts is not None and len(parts) == len(WASHOUT_PARTS):
            stages.update(zip(WASHOUT_PARTS, (round(x * 1e6, 1) for x in parts),
                              strict=True))
        self.stats.missed.append({"t": timing.t, "late_us": round(timing.late_s * 1e6, 1),
                                  "compute_us": round(timing.compute_s * 1e6, 1),
                                  "mode": self.supervisor.mode.value, "stages_us": stages})

    # ------------------------------------------------------------------ scheduling

    def status(self, t: float, window: list[float], limits: Counter[str]) -> LoopStatus:
        rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 else 0.0
        sp = self.setpoint
        age = math.inf if self.state is None else t - self.state.t_recv
        return LoopStatus(t, rate, age, self.supervisor.mode.value,
                          tuple(name for name, _ in limits.most_common(3)),
                          float(sp.tensions.min()) if sp is not None else math.nan,
                          float(sp.tensions.max()) if sp is not None else math.nan,
                          self.stats.deadline_misses)

    def run(self, duration: float | None = None,
            should_stop: Callable[[], bool] | None = None,
            on_status: Callable[[LoopStatus], None] | None = None,
            estop_requested: Callable[[], str | None] | None = None) -> LoopStats:
        """Tick until ``duration`` (s) has passed, ``should_stop()`` says so, or the
        supervisor has parked after an e-stop (``estop_requested()`` returns a reason).
        When ``duration`` ends, the rig is parked first (an e-stop with reason
        "duration"), so a run never ends with the cabin away from home."""
        clock = self.clock
        period = self.period
        gc.collect()
        gc.freeze()
        was_enabled = gc.isenabled()
        gc.disable()
        start = clock()
        next_t = start
        last_status = start
        last_input_tick = -math.inf
        window: list[float] = []
        limits: Counter[str] = Counter()
        wait, spin_s, spacing = self._waiter, self.spin_s, self.wake_min_spacing
        after_input = period + self.wake_guard  # the first timer tick after an input tick
        quantum = self.dt_quantum_s
        try:
            while True:
                woke = False
                if wait is None:
                    remaining = next_t - clock()
                    if remaining > spin_s:
                        time.sleep(remaining - spin_s)
                    while clock() < next_t:
                        pass
                else:
                    woke = self._wait_for_input(wait, next_t, last_input_tick + spacing)
                now = clock()
                # the washout's dt on a grid: its filters are cached per dt (1 us keys)
                t_washout = next_t if wait is None else \
                    round(now / quantum) * quantum if quantum > 0.0 else now
                timing = self.tick(now, 0.0 if woke else now - next_t, t_washout)
                if woke:
                    last_input_tick = now
                    self.stats.input_ticks += 1
                window.append(now)
                if len(window) > 1000:
                    del window[:500]
                if self.target is not None:
                    limits.update(self.target.limited)
                next_t = now + after_input if woke else next_t + period
                after = clock()
                if after > next_t:  # skip ahead rather than burst
                    next_t += math.ceil((after - next_t) / period) * period
                if on_status is not None and now - last_status >= 1.0:
                    on_status(self.status(now, window, limits))
                    limits.clear()
                    last_status = now
                reason = estop_requested() if estop_requested is not None else None
                if reason:
                    self.supervisor.estop(now, reason)
                if duration is not None and now - start >= duration:
                    self.supervisor.estop(now, "duration")
                if self.supervisor.stopped or (should_stop is not None and should_stop()):
                    break
                if next_t - clock() > 0.5 * period:
                    gc.collect(0)
                del timing
        finally:
            if was_enabled:
                gc.enable()
            gc.unfreeze()
        return self.stats

    def _wait_for_input(self, wait: Callable[[float], bool], next_t: float,
                        earliest: float) -> bool:
        """Until ``next_t``: True as soon as input waits and ``earliest`` has passed
        (the tick starts at once), False at ``next_t`` (a timer tick). Spins on
        ``wait(0)`` for the first ``busy_poll_s`` (if any), then blocks in ``wait`` until
        ``spin_s`` before ``next_t``, then polls without blocking."""
        clock, spin_s = self.clock, self.spin_s
        busy_until = clock() + self.busy_poll_s if self.busy_poll_s > 0.0 else -math.inf
        while True:
            now = clock()
            if now >= next_t:
                return False
            if now < earliest:  # too soon after the last tick: input waits (superseded)
                # sleep it out, no spin: the spacing is a rate limit, not a deadline (and
                # next_t is a period after the last input tick, past ``earliest``). A flood
                # spun here back to back, 100 % of a core: under SCHED_FIFO the kernel's RT
                # throttling then stopped the loop for 50 ms (sched_rt_runtime_us)
                if now >= busy_until:
                    time.sleep(min(earliest, next_t) - now)
                continue
            if now < busy_until:
                if wait(0.0):
                    return True
                continue
            left = next_t - now
            if wait(left - spin_s if left > spin_s else 0.0):
                return True
