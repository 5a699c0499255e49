"""No compilation inside the loop: every kernel a tick of ``cablesim live`` can reach is
compiled, or loaded from the cache, before ``live`` prints ``listening on`` (issue 14).

numba compiles a kernel (``cdpr/jit.py``) on its first call for each new signature (the
argument types: float64 or float32, C or strided layout, writable or read-only, int or
float scalars): seconds per kernel on this machine, and a tick that makes such a call
stands still that long. On a fresh clone the ``auto`` decoder built the native decoder on
the first datagram and the loop stood still ~6-10 s compiling its kernels; the supervisor
then saw a jump and faded out, and the plant went slack.

The rule, in one place (this module):

1. An object whose methods a tick calls warms its own kernels in its constructor: it calls
   each kernel once with the argument types the tick passes (read-only arrays included
   where a tick can pass them), on throw-away copies of its state, and where a tick must
   never compile it then calls ``disable_compile()`` and passes copies on TypeError
   (:class:`~bridge.supervisor.Supervisor`, :class:`~bridge.decoders.native.NativeDecoder`,
   :class:`~washout.limiter.SafetyLimiter` and its gate, the cueing,
   :class:`~washout.pipeline.Washout`, :class:`~cdpr.setpoint.SetpointGenerator`,
   :class:`~bridge.fastpath.CompiledTick`, the QP's distributor).
2. A part of the loop (:data:`LOOP_PARTS`) that makes such objects later, or has kernels
   only a rare path calls, has a ``warm_up()`` method that does it now (the ``auto``
   decoder: every protocol's decoder, :meth:`~bridge.decoders.AutoDecoder.warm_up`).
3. Anything else a tick calls outside an object: a function ``f(loop)`` registered in
   :data:`WARMERS` with :func:`warmer`.

:func:`warm_up` runs 2 and 3 on a built loop; ``live`` calls it before ``listening on``.
:func:`build_cache` (``cablesim warmup``, run by ``make install``) builds and warms the
loop of every shipped robot, cueing algorithm, tension method and plant drive, so that the
cache (keyed by a digest of the kernels' sources, ``cdpr/jit.py``) holds every kernel and a
newcomer's first ``live`` loads them in well under a second. After a source edit the cache
starts empty again: ``live`` still warms before it listens, only slower (~40 s here).
``tests/test_warmup.py`` checks the rule: from an empty cache, the warm-up of ``live``,
then a scripted session through every path (every format, pause, signal loss, teleport,
e-stop and park, the sanitizer's spike and clamp, the limiter's brake and back-off, the
recorder, the plant with every drive) makes zero numba compile events
(:func:`compile_events`).

Adding a kernel a tick can reach:

* called by an object's method: call it once in that object's constructor with the
  argument types the tick passes (as ``SafetyLimiter._warm_up`` does); nothing to register.
  If only a rare path calls it, still call it there (on copies), not in the path.
* an object the loop makes after it is built, or a new loop attribute: a ``warm_up()``
  method on the part that makes it (and its attribute name in :data:`LOOP_PARTS`).
* a module-level function a tick calls: ``@warmer`` on a function ``f(loop)`` in that
  module that calls it (the module must be imported by the loop's construction, as every
  module a tick calls is).
* a new cueing algorithm, tension method or plant drive is in :func:`build_cache` through
  ``washout.cueing.ALGORITHMS``, ``cdpr.tension.METHODS`` and ``replays.winch.DRIVES``.
* a path only some input reaches: a segment in ``tests/test_warmup.py``'s ``SCRIPT`` and
  its mode or limit name in that test's assertions.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from numba.core import event

LOOP_PARTS = ("decoder", "washout", "setpoints", "compiled", "supervisor", "rig", "recorder")
"""The attributes of a :class:`~bridge.loop.RealTimeLoop` whose ``warm_up()`` method (where
they have one) :func:`warm_up` calls, in this order."""

W = TypeVar("W", bound=Callable[[Any], None])

WARMERS: list[Callable[[Any], None]] = []
"""Functions ``f(loop)`` that compile (or load) kernels a tick of ``loop`` calls outside the
loop's objects; :func:`warm_up` calls each (register with :func:`warmer`)."""


def warmer(fn: W) -> W:
    """Register ``fn(loop)`` in :data:`WARMERS` (a decorator)."""
    WARMERS.append(fn)
    return fn


def warm_up(loop: Any) -> None:
    """Compile or load, now, every kernel a tick of ``loop`` can reach that its objects'
    constructors did not: each :data:`LOOP_PARTS` part's ``warm_up()``, then
    :data:`WARMERS`."""
    for name in LOOP_PARTS:
        warm = getattr(getattr(loop, name, None), "warm_up", None)
        if callable(warm):
            warm()
    for fn in WARMERS:
        fn(loop)


@dataclass
class CompileLog(event.Listener):  # type: ignore[misc]
    """What numba compiled while installed (:func:`compile_events`): ``kernels`` the
    outermost compilations ("module.function (argument types)"), ``events`` every one
    (numba's own helpers a kernel needs included), ``seconds`` the outermost ones' time."""

    kernels: list[str] = field(default_factory=list)
    events: int = 0
    seconds: float = 0.0
    _depth: int = 0
    _t0: float = 0.0

    def on_start(self, ev: event.Event) -> None:
        self.events += 1
        if self._depth == 0:
            fn = ev.data["dispatcher"].py_func
            self.kernels.append(f"{fn.__module__}.{fn.__qualname__} {ev.data['args']}")
            self._t0 = time.perf_counter()
        self._depth += 1

    def on_end(self, ev: event.Event) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.seconds += time.perf_counter() - self._t0


@contextmanager
def compile_events() -> Iterator[CompileLog]:
    """numba's ``numba:compile`` events (a real compilation, not a cache load) in the
    block, from every thread, as a :class:`CompileLog`."""
    log = CompileLog()
    with event.install_listener("numba:compile", log):
        yield log


def cache_dir() -> Path | None:
    """The kernel cache's folder of these sources (None: numba's default places)."""
    from cdpr import jit  # (so spelt: a module naming the decorator's module by its dotted
    # name is part of the cache's source digest, and an edit here would empty the cache)

    return jit.CACHE_DIR


def _shipped_robots() -> list[str]:
    from cdpr.robot import ROBOTS_DIR

    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def build_cache(robots: list[str] | None = None) -> CompileLog:
    """Build and warm, as ``live`` does, the loop of every shipped robot (or ``robots``)
    with each cueing algorithm, each tension method and each plant drive, and a recorder
    (and a replay's :class:`replays.plant_stats.StreamWatch`): every kernel they reach
    lands in the cache (``cdpr/jit.py``). Returns what compiled."""
    from bridge.live import build_loop
    from cdpr.robot import load
    from cdpr.setpoint import SetpointGenerator
    from cdpr.tension import METHODS
    from replays.plant_stats import StreamWatch
    from replays.recorder import McapRecorder
    from replays.winch import DRIVES
    from washout.cueing import ALGORITHMS

    with compile_events() as log:
        for name in robots or _shipped_robots():
            robot = load(name)
            rig = "pybullet" if robot.dof == 6 else "none"  # the plant is 6-DOF only
            for k, algorithm in enumerate(ALGORITHMS):  # every drive once (the first)
                for drive in DRIVES if k == 0 and rig != "none" else (None,):
                    try:
                        loop = build_loop(robot, "udp://127.0.0.1:0", rig=rig,
                                          algorithm=algorithm, drive=drive)
                    except ValueError:  # a drive that cannot carry this robot (refused)
                        continue
                    try:
                        with tempfile.TemporaryDirectory() as folder:
                            loop.recorder = McapRecorder(Path(folder) / "warmup.mcap",
                                                         robot=robot)
                            warm_up(loop)
                            loop.recorder.close(timeout=10.0)
                    finally:
                        loop.listener.close()
                        loop.rig.close()
            for method in METHODS:
                SetpointGenerator(robot, method)
            StreamWatch(robot.tension_min, robot.tension_max, 1e-3)  # a replay's watch
    return log
