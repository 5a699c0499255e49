"""Shared fixtures: shipped robots and the path to the team's captured data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from cdpr.robot import Robot, load
from tools.ports import free_tcp_port, free_udp_port

__all__ = ["free_tcp_port", "free_udp_port", "shared_data", "zeroed_copy"]

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def hir8() -> Robot:
    return load("hir8")


@pytest.fixture(scope="session")
def vrms8() -> Robot:
    return load("vrms8")


@pytest.fixture(scope="session")
def planar4() -> Robot:
    return load("planar4")


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the numba kernels (:mod:`bridge.warmup`, as ``make install`` does) in this
    process before any test starts a ``cablesim`` subprocess: the subprocesses then load
    the machine code from the cache in milliseconds instead of each compiling it before it
    listens (seconds, inside the tests' time limits). ~3 s of CPU with a warm cache."""
    from bridge.warmup import build_cache

    build_cache(["vrms8", "planar4"])


def shared_data(name: str) -> Path:
    """A file of ../shared/data; skip where it is missing, except under CI, where it fails."""
    path = SHARED_DATA / name
    if not path.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI needs {path} (the team's shared data) but it is missing")
        pytest.skip(f"{path} is missing (a fresh clone has no ../shared/data)")
    return path



def zeroed_copy(data: bytes, path: Path, at: int, count: int = 64) -> Path:
    """Write ``data`` to ``path`` with ``count`` bytes from ``at`` zeroed (a corrupt file)."""
    damaged = bytearray(data)
    damaged[at:at + count] = bytes(count)
    path.write_bytes(bytes(damaged))
    return path
