"""The compiled plant against the interpreted plant's stored traces (issue 16).

``tests/data/plant_reference.npz`` holds a fixed 2 s DiRT setpoint stream (the stage's
hardest manoeuvre: a 300 N setpoint step) and the traces that the interpreted
:class:`replays.plant.CablePlant` of main 460d222 made from it, fed directly (no washout),
for servo and robust-pid on vrms8 and double-loop on hir8 (``tools/plant_reference.py``).
The compiled plant must reproduce them to round-off.

Tolerances: the servo and double-loop drives sum the net wrench in the same cable order
and evaluate every expression in the same order as the interpreted plant, so their
dynamics come out bit-identical (measured max difference 0); the robust-pid drive solves
(A A^T) y = f - A tau_ff by a compiled Cholesky instead of LAPACK's posv and forms the
products in loops instead of BLAS, a different summation order: measured 1.7e-13 N on
the tensions, 1e-16 m / rad on the pose, 1.2e-10 N on a 2000-tick tension sum. The pose
estimate's Gauss-Newton stops at a 1e-10 update (measured 2.4e-15 apart). The bounds
below leave ~100x room above those, and are ~1e6 x below any modelling change (a changed
damping, gain or step moves the tensions by > 1e-3 N within the first ticks).
"""

from __future__ import annotations

import numpy as np
import pytest

from cdpr.robot import load
from tools.plant_reference import CASES, FIXTURE, load_stream, load_traces, run_reference

TOLERANCE = {"true_position": 1e-12, "true_rpy": 1e-12, "com_velocity": 1e-10,
             "angular_velocity": 1e-10, "lengths": 1e-12, "tensions": 1e-9,
             "position": 1e-11, "rpy": 1e-11, "tension_sum": 1e-7, "tension_min": 1e-9,
             "tension_max": 1e-9, "length_sum": 1e-10, "counters": 0}
"""Largest |compiled - stored| per trace (m, rad, m/s, rad/s, N; see the module notes)."""


@pytest.mark.parametrize("robot,drive", CASES)
def test_compiled_plant_reproduces_the_reference(robot: str, drive: str) -> None:
    ref = load_traces(FIXTURE, robot, drive)
    stream = load_stream(FIXTURE, robot)
    new = run_reference(load(robot), drive, stream)
    assert set(new) == set(TOLERANCE) == set(ref)
    for key, tol in TOLERANCE.items():
        assert new[key].shape == ref[key].shape, key
        diff = float(np.max(np.abs(new[key] - ref[key])))
        assert diff <= tol, f"{robot}/{drive} {key}: {diff:.3e} > {tol:g}"


def test_reference_stream_is_a_hard_manoeuvre() -> None:
    """Not vacuous: the stream steps the setpoint tensions by > 250 N in one tick, the
    platform moves centimetres, and the traces vary (the servo goes slack once at the
    start, robust-pid meets its tension box)."""
    stream = load_stream(FIXTURE, "vrms8")
    assert stream["lengths"].shape == (2000, 8)
    assert np.abs(np.diff(stream["tensions"], axis=0)).max() > 250.0
    servo = load_traces(FIXTURE, "vrms8", "servo")
    span = np.ptp(servo["true_position"], axis=0)
    assert span.max() > 0.01
    assert servo["tension_min"].min() == 0.0  # the slack branch is exercised
    pid = load_traces(FIXTURE, "vrms8", "robust-pid")
    robot = load("vrms8")
    assert pid["tension_max"].max() == pytest.approx(robot.tension_max.max(), abs=1e-6)
    dl = load_traces(FIXTURE, "hir8", "double-loop")
    assert np.ptp(dl["tensions"], axis=0).max() > 50.0
