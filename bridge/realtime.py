"""Real-time settings of the bridge process: SCHED_FIFO priority and locked memory.

What a rig PC does for a 1 kHz control loop (as LinuxCNC or ros2_control advise):

* :func:`set_fifo_priority`: ``sched_setscheduler(0, SCHED_FIFO, priority)`` for the
  calling process; threads started afterwards (the recorder's writer, ZeroMQ's I/O
  threads) inherit it. A SCHED_FIFO task runs before every normal one, so the game, a
  browser or a compiler on the same machine no longer delays a tick. The same as running
  the bridge under ``chrt -f PRIORITY``.
* :func:`lock_memory`: ``mlockall(MCL_CURRENT | MCL_FUTURE)``: every page the process has
  or will map stays in RAM, so no tick waits for a page fault (swap-in, or the first touch
  of a freshly mapped page). No stdlib call exists for it; it is libc's, through ctypes.

* :func:`raise_zmq_io_threads`: under SCHED_FIFO (``--rt-priority`` or ``chrt -f``),
  ZeroMQ's I/O threads one priority above the loop (below).

Both need root, CAP_SYS_NICE / CAP_IPC_LOCK, or the matching ``ulimit -r`` / ``ulimit -l``;
a refusal raises :class:`RealtimeError` naming what is missing. Linux only.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

MCL_CURRENT = 1
MCL_FUTURE = 2
PRIORITY_RANGE = (1, 99)
"""SCHED_FIFO priorities Linux accepts."""


class RealtimeError(OSError):
    """A real-time setting was refused (the message says which and why)."""


def set_fifo_priority(priority: int) -> None:
    """Run this process under SCHED_FIFO at ``priority`` (1-99; see the module notes).

    Raises
    ------
    ValueError
        ``priority`` outside 1-99.
    RealtimeError
        No SCHED_FIFO here (not Linux) or not permitted.
    """
    lo, hi = PRIORITY_RANGE
    if isinstance(priority, bool) or not isinstance(priority, int) or not lo <= priority <= hi:
        raise ValueError(f"--rt-priority must be an integer within {lo}-{hi}, got {priority!r}")
    if not hasattr(os, "sched_setscheduler"):
        raise RealtimeError("--rt-priority needs Linux (SCHED_FIFO)")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        raise RealtimeError(f"--rt-priority {priority}: not permitted ({exc.strerror}); run as "
                            "root, with CAP_SYS_NICE, or raise 'ulimit -r'") from exc


def lock_memory() -> None:
    """Lock all current and future pages of this process in RAM (``mlockall``).

    Raises
    ------
    RealtimeError
        libc or mlockall is missing, or the call was refused (errno named).
    """
    name = ctypes.util.find_library("c")
    if name is None:
        raise RealtimeError("--lock-memory needs the C library (mlockall)")
    libc = ctypes.CDLL(name, use_errno=True)
    mlockall = getattr(libc, "mlockall", None)
    if mlockall is None:
        raise RealtimeError("--lock-memory: this C library has no mlockall")
    if mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        errno = ctypes.get_errno()
        raise RealtimeError(f"--lock-memory: mlockall failed ({os.strerror(errno)}); run as "
                            "root, with CAP_IPC_LOCK, or raise 'ulimit -l'")


ZMQ_IO_BOOST = 1
"""SCHED_FIFO priorities ZeroMQ's I/O threads run above the loop (:func:`raise_zmq_io_threads`)."""


def raise_zmq_io_threads(boost: int = ZMQ_IO_BOOST) -> int | None:
    """Make the I/O threads of ``zmq.Context.instance()`` run under SCHED_FIFO ``boost``
    priorities above this thread, when it runs under SCHED_FIFO (``set_fifo_priority``
    or ``chrt -f``); returns their priority, or None (normal scheduling, already at 99,
    or not permitted: they inherit the process's). Call it before the context's first
    socket: its I/O thread starts with it and reads the options then.

    Why: the rig's send hands the message to the I/O thread. At the loop's own priority
    an I/O thread woken on the loop's CPU waits until the loop has built the tick's
    objects (~50 us) before it writes the message to the rig. One priority above, it runs
    at once. ``cablesim bench --rt-priority 20`` (1 kHz UDP, wake mode, 8 pairs): p50
    140-148 us in 8 of 8 runs against 142-159 us (6 of 16 runs over 150) without.

    libzmq aborts the process when an I/O thread cannot take the priority it was given,
    so the priority is tried on this thread first, then put back.
    """
    if not hasattr(os, "sched_getscheduler") or os.sched_getscheduler(0) != os.SCHED_FIFO:
        return None
    own = os.sched_getparam(0).sched_priority
    io = min(own + boost, PRIORITY_RANGE[1])
    if io <= own:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(io))
    except OSError:
        return None
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(own))
    import zmq

    ctx = zmq.Context.instance()
    ctx.set(zmq.THREAD_SCHED_POLICY, os.SCHED_FIFO)
    ctx.set(zmq.THREAD_PRIORITY, io)
    return io
