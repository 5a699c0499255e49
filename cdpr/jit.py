"""The compiled kernels' decorator: numba's ``njit`` with this project's options, in one place.

The 1 kHz path (cueing filters and tilt tracker, the safety limiter's trackers, the
feasibility gate's inverse kinematics, wrench and tension distribution, the setpoint) runs
as a few compiled calls per tick instead of hundreds of interpreted float operations: at
30-60 ns per Python float operation and 1-3 us per small numpy call the interpreted tick
cost ~250 us, several times the latency budget of the bridge (issue 6).

Options:

* ``cache=True``: the machine code is written next to the module (``__pycache__``) by the
  first process that compiles it and loaded by every later one (ms instead of seconds).
* ``nogil=True``: a kernel releases the GIL while it runs, so the recorder's writer
  thread does not wait for the loop (and the other way round).
* ``error_model="numpy"``: a float division by zero gives inf/nan as numpy does (the
  kernels test ``math.isfinite`` where it matters) instead of raising, which keeps the
  exception checks out of the inner loops.
* no ``fastmath``: IEEE semantics, so a kernel and the numpy form of the same equation agree
  to round-off and NaN/inf tests stay exact.

``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (for a debugger or coverage).
Kernels compile (or load from the cache) on their first call: objects that hold them call
each kernel once while they are built, so that no tick of a live session pays for it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` with :mod:`numba` in nopython mode (the options of the module notes)."""
    return njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[no-any-return]
