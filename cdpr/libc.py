"""Calls into libc that compiled kernels can make: the monotonic clock, an absolute sleep,
the thread's involuntary context switches and its CPU.

numba has no binding for them; each is an ``@intrinsic`` that emits the libc call by name
(glibc's ``clock_gettime`` is the vDSO one: ~30 ns, no system call). Under
``NUMBA_DISABLE_JIT`` the same names are Python functions of :mod:`time`, :mod:`resource`
and :mod:`ctypes`. Used by the stall probe (:mod:`tools.stall_probe`) and by the compiled
tick (:mod:`bridge.fastpath`) to time its stages on the clock of ``time.perf_counter``
(CLOCK_MONOTONIC on Linux).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import resource
import time
from typing import Any

import numba

from cdpr.jit import kernel

EINTR = 4
CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
NS_PER_S = 1_000_000_000


if numba.config.DISABLE_JIT:
    def monotonic_ns() -> int:
        """CLOCK_MONOTONIC in ns (Python fallback)."""
        return time.monotonic_ns()

    def sleep_until_ns(deadline_ns: int) -> None:
        """Sleep until CLOCK_MONOTONIC reaches ``deadline_ns`` (Python fallback)."""
        delay = deadline_ns - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / NS_PER_S)

    def involuntary_switches() -> int:
        """The calling thread's involuntary context switches (Python fallback)."""
        who = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)
        return int(resource.getrusage(who).ru_nivcsw)

    _LIBC = ctypes.CDLL(ctypes.util.find_library("c"))

    def current_cpu() -> int:
        """The CPU the calling thread runs on (-1: unknown; libc through ctypes)."""
        getcpu = getattr(_LIBC, "sched_getcpu", None)
        return int(getcpu()) if getcpu is not None else -1

    CLOCK_SOURCE = "time.monotonic_ns / time.sleep (NUMBA_DISABLE_JIT)"
else:
    from llvmlite import binding as _llvm
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    for _symbol in ("clock_gettime", "clock_nanosleep", "getrusage", "sched_getcpu"):
        if _llvm.address_of_symbol(_symbol) is None:  # pragma: no cover - glibc has both
            _libc = ctypes.util.find_library("c")
            if _libc:
                _llvm.load_library_permanently(_libc)

    _LONG = ir.IntType(8 * ctypes.sizeof(ctypes.c_long))  # time_t and long on Linux
    _I32 = ir.IntType(32)
    _TIMESPEC = ir.LiteralStructType([_LONG, _LONG])

    @intrinsic
    def _clock_gettime_ns(typingctx: Any) -> Any:
        """``clock_gettime(CLOCK_MONOTONIC, &ts)``; ``ts.tv_sec * 1e9 + ts.tv_nsec`` (ns)."""
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            fnty = ir.FunctionType(_I32, [_I32, _TIMESPEC.as_pointer()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
            ts = cgutils.alloca_once(builder, _TIMESPEC)
            builder.call(fn, [ir.Constant(_I32, CLOCK_MONOTONIC), ts])
            sec = builder.sext(builder.load(cgutils.gep_inbounds(builder, ts, 0, 0)),
                               ir.IntType(64))
            nsec = builder.sext(builder.load(cgutils.gep_inbounds(builder, ts, 0, 1)),
                                ir.IntType(64))
            return builder.add(builder.mul(sec, ir.Constant(ir.IntType(64), NS_PER_S)), nsec)
        return types.int64(), codegen

    @intrinsic
    def _clock_nanosleep_abs(typingctx: Any, sec: Any, nsec: Any) -> Any:
        """``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, {sec, nsec}, NULL)``: 0 or an
        error number (EINTR: a signal woke it early)."""
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            fnty = ir.FunctionType(_I32, [_I32, _I32, _TIMESPEC.as_pointer(),
                                          _TIMESPEC.as_pointer()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_nanosleep")
            ts = cgutils.alloca_once(builder, _TIMESPEC)
            builder.store(builder.trunc(args[0], _LONG) if _LONG.width < 64 else args[0],
                          cgutils.gep_inbounds(builder, ts, 0, 0))
            builder.store(builder.trunc(args[1], _LONG) if _LONG.width < 64 else args[1],
                          cgutils.gep_inbounds(builder, ts, 0, 1))
            return builder.call(fn, [ir.Constant(_I32, CLOCK_MONOTONIC),
                                     ir.Constant(_I32, TIMER_ABSTIME), ts,
                                     ir.Constant(_TIMESPEC.as_pointer(), None)])
        return types.int32(types.int64, types.int64), codegen

    _RUSAGE_LONGS = 18
    """``struct rusage`` on 64-bit Linux as longs: two timevals (4), then 14 longs of
    which ``ru_nivcsw`` is the last."""
    _RUSAGE_THREAD = 1

    @intrinsic
    def _getrusage_nivcsw(typingctx: Any) -> Any:
        """``getrusage(RUSAGE_THREAD, &ru)``; ``ru.ru_nivcsw`` (-1 on failure or where
        ``long`` is not 64 bits)."""
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            i64 = ir.IntType(64)
            if _LONG.width != 64:  # pragma: no cover - 32-bit builds
                return ir.Constant(i64, -1)
            ru_t = ir.ArrayType(i64, _RUSAGE_LONGS)
            fnty = ir.FunctionType(_I32, [_I32, ru_t.as_pointer()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "getrusage")
            ru = cgutils.alloca_once(builder, ru_t)
            rc = builder.call(fn, [ir.Constant(_I32, _RUSAGE_THREAD), ru])
            value = builder.load(cgutils.gep_inbounds(builder, ru, 0, _RUSAGE_LONGS - 1))
            return builder.select(builder.icmp_signed("==", rc, ir.Constant(_I32, 0)),
                                  value, ir.Constant(i64, -1))
        return types.int64(), codegen

    @intrinsic
    def _sched_getcpu(typingctx: Any) -> Any:
        """libc ``sched_getcpu()``: the CPU the calling thread runs on (-1 on failure)."""
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I32, []),
                                                "sched_getcpu")
            return builder.sext(builder.call(fn, []), ir.IntType(64))
        return types.int64(), codegen

    @kernel
    def involuntary_switches() -> int:
        """The calling thread's involuntary context switches so far (a syscall, ~1 us)."""
        return _getrusage_nivcsw()

    @kernel
    def current_cpu() -> int:
        """The CPU the calling thread runs on."""
        return _sched_getcpu()

    @kernel
    def monotonic_ns() -> int:
        """CLOCK_MONOTONIC in ns, from compiled code (libc ``clock_gettime``, vDSO)."""
        return _clock_gettime_ns()

    @kernel
    def sleep_until_ns(deadline_ns: int) -> None:
        """Sleep until CLOCK_MONOTONIC reaches ``deadline_ns`` (absolute; EINTR retried)."""
        while _clock_nanosleep_abs(deadline_ns // NS_PER_S, deadline_ns % NS_PER_S) == EINTR:
            pass

    CLOCK_SOURCE = "clock_gettime / clock_nanosleep(CLOCK_MONOTONIC), compiled"
