"""The replay tick's compiled shortcuts equal the checked Python ways they replace.

* The plant's setpoint take (``take_setpoint`` / ``take_and_step``) and its state read
  (``read_feedback``) with a :class:`~replays.plant_stats.StreamWatch` attached: the same
  trajectories, rejections and statistics as the checked way (setpoints as lists) with the
  watch fed from outside, as the replay did before, over hostile setpoint streams.
* The loop's ``account_kernel`` against its interpreted form (NaN and inf included).
* :class:`bridge.loop.StageTable`'s block-folded maxima, sums and medians against numpy
  over every row (short rows padded with zeros, the window wrapping).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.loop import StageTable, account_kernel
from cdpr.robot import load
from cdpr.setpoint import CableSetpoint
from replays.plant import PybulletRig, static_tensions
from replays.plant_stats import StreamWatch

ROBOT = load("vrms8")
KINDS = ("normal", "normal", "normal", "nan", "short", "float32", "readonly", "inf")


def _setpoint(k: int, kind: str, amplitude: float, as_lists: bool) -> CableSetpoint:
    """Tick k of a heave of ``amplitude`` m about home, spoilt as ``kind`` says."""
    pose = ROBOT.home_pose.copy()
    pose[2] += amplitude * math.sin(2.0 * math.pi * 2.0 * k * 1e-3)
    lengths, tensions = static_tensions(ROBOT, pose)
    rest = lengths / (1.0 + tensions / ROBOT.stiffness)
    velocities = np.full(ROBOT.n_cables, 1e-3 * math.cos(k * 1e-2))
    fields = [rest, velocities, tensions]
    if kind == "nan":
        fields[k % 3] = fields[k % 3].copy()
        fields[k % 3][k % ROBOT.n_cables] = math.nan
    elif kind == "inf":
        fields[1] = fields[1].copy()
        fields[1][0] = math.inf
    elif kind == "short":
        fields = [f[:-1] for f in fields]
    elif kind == "float32":
        fields = [f.astype(np.float32) for f in fields]
    elif kind == "readonly":
        fields = [f.copy() for f in fields]
        for f in fields:
            f.flags.writeable = False
    values: list[object] = [f.tolist() for f in fields] if as_lists else list(fields)
    return CableSetpoint(k * 1e-3, values[0], values[1], values[2],  # type: ignore[arg-type]
                         np.zeros(ROBOT.n_cables), True, "qp")


class _Target:
    def __init__(self, k: int, amplitude: float) -> None:
        self.position = ROBOT.home_position.copy()
        self.position[2] += amplitude * math.sin(2.0 * math.pi * 2.0 * k * 1e-3)
        self.rpy = np.zeros(3)
        self.velocity = np.zeros(3)
        self.angular_velocity = np.zeros(3)


@pytest.mark.parametrize("drive", ["servo", "robust-pid"])
@settings(max_examples=12, deadline=None)
@given(kinds=st.lists(st.sampled_from(KINDS), min_size=20, max_size=40),
       amplitude=st.floats(0.0, 0.02))
def test_plant_fed_watch_and_fast_take_equal_the_checked_way(drive: str, kinds: list[str],
                                                             amplitude: float) -> None:
    fast, checked = PybulletRig(ROBOT, drive=drive), PybulletRig(ROBOT, drive=drive)
    inside = StreamWatch(ROBOT.tension_min, ROBOT.tension_max, 1e-3)
    outside = StreamWatch(ROBOT.tension_min, ROBOT.tension_max, 1e-3)
    fast.watch(inside)
    try:
        for k, kind in enumerate(kinds):
            target = _Target(k, amplitude)
            a, b = _setpoint(k, kind, amplitude, False), _setpoint(k, kind, amplitude, True)
            fast.send(a, target)
            checked.send(b, target)
            outside.setpoint(b.lengths, b.tensions)
            sa, sb = fast.feedback(), checked.feedback()
            assert sa is not None and sb is not None
            outside.plant(sb.tensions)
            for name in ("lengths", "tensions", "position", "rpy", "true_position",
                         "true_rpy"):
                np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name))
        assert fast.plant.rejected_setpoints == checked.plant.rejected_setpoints
        # a NaN in the tensions (field k % 3 == 2) rejects only a drive that takes them
        bad = sum(kind in ("short", "inf") or (kind == "nan" and (k % 3 < 2
                                                                  or drive == "robust-pid"))
                  for k, kind in enumerate(kinds))
        assert fast.plant.rejected_setpoints == bad
        assert inside.summary() == outside.summary()
        assert inside.count == len(kinds)
    finally:
        fast.close()
        checked.close()


_VALUES = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(tensions=st.lists(_VALUES, min_size=1, max_size=12),
       pose=st.lists(st.one_of(st.floats(-0.6, 0.6), _VALUES), min_size=6, max_size=6),
       offset=st.floats(0.0, 1.0))
def test_account_kernel_equals_the_interpreted_form(tensions: list[float],
                                                    pose: list[float], offset: float) -> None:
    lo, hi, home = [-0.3, -0.3, 0.5, -0.2, -0.2, -0.4], [0.3, 0.3, 1.5, 0.2, 0.2, 0.4], \
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    setpoint = SimpleNamespace(tensions=np.array(tensions))
    target = SimpleNamespace(position=np.array(pose[:3]), rpy=np.array(pose[3:]))
    inside, worst = True, offset  # the interpreted form: Python's min/max, plain floats
    for p, a, b, h in zip(pose, lo, hi, home, strict=True):
        if not a <= p <= b:
            inside = False
        if abs(p - h) > worst:
            worst = abs(p - h)
    want = (min(tensions), max(tensions), int(inside), worst)
    got = account_kernel(setpoint.tensions, target.position, target.rpy, np.array(lo),
                         np.array(hi), np.array(home), offset)
    for g, w in zip(got, want, strict=True):
        assert g == w or (math.isnan(g) and math.isnan(w))
    assert account_kernel(np.zeros(3), np.zeros(2), np.zeros(3), np.array(lo),
                          np.array(hi), np.array(home), offset)[2] == -1  # not a pose


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 5000), size=st.integers(1, 3000), seed=st.integers(0, 2**31 - 1))
def test_stage_table_folds_equal_numpy(n: int, size: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    names = ("a", "b", "c", "d")
    table = StageTable(names, size=size)
    rows = []
    for _ in range(n):
        width = 4 if rng.random() < 0.9 else 2  # a short row: zeros for the rest
        row = tuple(rng.exponential(1e-5, width).tolist())
        table.append(row)
        rows.append(row + (0.0,) * (4 - width))
    full = np.array(rows).reshape(n, 4)
    want_max = np.maximum(full.max(axis=0), 0.0) if n else np.zeros(4)
    assert table.maxima == want_max.tolist()
    assert table.sums == pytest.approx(full.sum(axis=0).tolist(), rel=1e-12, abs=0.0)
    window = full[-size:] if n else np.zeros((0, 4))
    assert len(table) == len(window)
    if n:
        np.testing.assert_allclose(table.medians(), np.median(window, axis=0), rtol=0,
                                   atol=0)
        assert table.percentiles_us("b")["max"] == pytest.approx(want_max[1] * 1e6)
