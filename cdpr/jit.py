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

Cache directory: numba checks a cached kernel against its own source file only, so a kernel
that calls a kernel of another module would keep stale machine code after that module is
edited. The cache therefore lives in a directory named by a digest of the sources of every
module that defines kernels (~3 ms at import): an edit of any of them starts a fresh cache,
and the directories of older digests are removed. It is ``cdpr/__pycache__/
numba-<digest>`` (or, where that is not writable, ``~/.cache/cablesim``), under
``NUMBA_CACHE_DIR`` when that is set.

``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (for a debugger or coverage).
Kernels compile (or load from the cache) on their first call: objects that hold them call
each kernel once while they are built, so that no tick of a live session pays for it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numba
from numba import njit

F = TypeVar("F", bound=Callable[..., Any])

PACKAGES = ("bridge", "cdpr", "replays", "tools", "washout")
"""The project's packages whose sources name the kernel cache (see the module notes)."""


def source_digest(root: Path) -> str:
    """A digest of the sources of every module of :data:`PACKAGES` under root that defines
    kernels (imports this module), and of this module: an edit of any of them (and only of
    them) starts a fresh cache."""
    digest = hashlib.blake2b(digest_size=8)
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            text = path.read_bytes()
            if b"cdpr.jit" in text or (path.name == "jit.py" and package == "cdpr"):
                digest.update(str(path.relative_to(root)).encode() + b"\0" + text + b"\0")
    return digest.hexdigest()


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK)


def _use_cache_dir() -> Path | None:
    """Point numba's cache at the folder of this source digest; remove older digests'."""
    root = Path(__file__).resolve().parents[1]
    user = os.environ.get("CABLESIM_NUMBA_BASE") or os.environ.get("NUMBA_CACHE_DIR")
    bases = [Path(user)] if user else [root / "cdpr" / "__pycache__",
                                       Path.home() / ".cache" / "cablesim"]
    name = f"numba-{source_digest(root)}"
    for base in bases:
        folder = base / name
        if not _writable(folder):
            continue
        for old in base.glob("numba-*"):
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)
        # the base, not the folder, stays in the environment: subprocesses compute their own
        os.environ.setdefault("CABLESIM_NUMBA_BASE", str(base))
        numba.config.CACHE_DIR = str(folder)
        return folder
    return None


CACHE_DIR = _use_cache_dir()
"""Where the compiled kernels are cached (None: numba's default places)."""


def kernel(fn: F) -> F:
    """Compile ``fn`` with :mod:`numba` in nopython mode (the options of the module notes)."""
    return njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[no-any-return]
