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
    """Compile the numba kernels (:mod:`cdpr.jit`) in this process before any test starts a
    ``cablesim`` subprocess: the subprocesses then load the machine code from the cache in
    milliseconds instead of each compiling it (seconds, inside the tests' time limits)."""
    from bridge.fastpath import CompiledTick
    from bridge.synthetic import synthetic_drive
    from cdpr.setpoint import SetpointGenerator
    from cdpr.shaper import CableShaper
    from washout.pipeline import Washout

    for name in ("vrms8", "planar4"):
        robot = load(name)
        washout = Washout(robot)
        washout.prepare(1e-3)
        setpoints = SetpointGenerator(robot)
        for i, state in enumerate(synthetic_drive(0.1)):
            target = washout.step(state, 1e-3 * (i + 1), 0.5 if i < 2 else 1.0)
            setpoints.compute_gated(target, washout.limiter)
        # the loop's compiled tick (where it applies) with its final cable shaper
        CompiledTick.of(washout, setpoints, CableShaper(robot, 1e-3))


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
