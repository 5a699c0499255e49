"""``cablesim tune``: 3 trials on a LocalCluster write a best.toml that ``--profile`` loads
and that replays to the score the tuner reported; the declared ranges (washout/tuning.toml)
always make valid profiles; unsafe trials are rejected with their reason.

tests/data/session_dirt.mcap is 3 s of the shared DiRT stage from 100 s and its park
(``python -m tools.make_sessions DIR --seconds 3 --dirt 100 --f1 '' --synthetic 0``,
renamed), with non-constant perceived fx and fy, so the objective is defined."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from replays.sweep import Combination, Shipped, run_combination
from replays.tune import SAFETY_KEYS, judge
from washout.profile import load_profile, parse_profile
from washout.tuning import TuningError, apply, load_space, profile_toml

ROOT = Path(__file__).resolve().parents[1]
SESSION = "tests/data/session_dirt.mcap"


def test_tune_three_trials_writes_a_profile_that_replays_to_its_score(tmp_path: Path) -> None:
    out = tmp_path / "tune"
    proc = subprocess.run(
        [sys.executable, "-m", "bridge", "tune", SESSION, "--trials", "3", "--workers", "2",
         "--seed", "3", "--out", str(out), "--json", "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    assert result["trials"] == 3 and result["workers"] == 2 and result["seed"] == 3
    assert result["accepted"] + result["rejected"] == 3
    start = result["start_score"]
    assert start is not None and -1.0 < start < 1.0
    assert result["best_score"] >= start  # the best of start and trials: never worse
    # trials.csv: the start profile and 3 trials, objective = mean of the fx, fy correlations
    with open(out / "trials.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["trial"] for r in table] == ["start", "0", "1", "2"]
    for r in table:
        if r["state"] == "accepted":
            want = (float(r["corr_fx"]) + float(r["corr_fy"])) / 2.0
            assert float(r["objective"]) == pytest.approx(want, abs=1e-12)
            assert all(r[k] == "0" for k in SAFETY_KEYS)
        else:
            assert r["state"] == "rejected" and r["reason"] and not r["objective"]
    assert (out / "convergence.png").stat().st_size > 10_000
    # best.toml: a profile with its header, loaded by --profile, replays to the same score
    text = (out / "best.toml").read_text()
    assert text.startswith("# Tuned by cablesim tune (classical)")
    assert "seed=3" in text and "Trials: 3" in text and SESSION in text
    assert f"Start profile default: {start:.4f}" in text
    best = out / "best.toml"
    profile = load_profile(best)
    assert profile.name == "default-tuned"
    row = run_combination((ROOT / SESSION).read_bytes(),
                          Combination(SESSION, str(best), "classical", None),
                          Shipped(str(best), text), None, compare=False)
    assert row["error"] is None and row["profile"] == str(best)
    score = (row["cueing.correlation.fx"] + row["cueing.correlation.fy"]) / 2.0
    assert score == pytest.approx(result["best_score"], abs=1e-12)  # deterministic replay
    values = result["best_values"]
    params = load_space("classical")
    for p in params:
        assert p.low <= values[p.label] <= p.high or result["best"] == "default"
        assert p.get(tomllib.loads(text)) == pytest.approx(values[p.label], rel=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_any_values_within_the_declared_ranges_make_a_valid_profile(data: st.DataObject
                                                                    ) -> None:
    for algorithm, start in (("classical", "default"), ("pose", "default"),
                             ("mpc", "mpc-default")):
        params = load_space(algorithm, start)
        values = {p.label: data.draw(st.floats(p.low, p.high, allow_nan=False), p.label)
                  for p in params}
        tables = apply(start, values, params, name="t")
        text = profile_toml(tables, "a header\nof two lines")
        back = tomllib.loads(text)
        assert back == tables  # the TOML round trip is exact (repr floats)
        parse_profile(back)
        for p in params:
            assert p.get(back) == values[p.label]


@pytest.mark.parametrize(("entry", "needle"), [
    ('key = "tilt.max_angle_deg"\nlow = 30.0\nhigh = 5.0', "must be > low"),
    ('key = "tilt.max_angle_deg"\nlow = 5.0\nhigh = 95.0', "makes an invalid profile"),
    ('key = "tilt.nosuch"\nlow = 1.0\nhigh = 2.0', "not a key of the start profile"),
    ('key = "translational.scale"\nlow = 0.1\nhigh = 1.0', "axis must be one of"),
    ('key = "tilt.omega_n"\naxis = "x"\nlow = 1.0\nhigh = 2.0', "a single number: no axis"),
    ('key = "pose.acceleration_pitch_gain"\nlow = 0.0\nhigh = 1.0\nlog = true',
     "must be > 0 on a log scale"),
    ('key = "tilt.omega_n"\nlow = 1.0\nhigh = 2.0\nstep = 1', "unknown key"),
])
def test_bad_tuning_ranges_name_the_entry(entry: str, needle: str, tmp_path: Path) -> None:
    path = tmp_path / "ranges.toml"
    path.write_text(f"[[classical]]\n{entry}\n")
    with pytest.raises(TuningError, match=r"ranges\.toml: classical") as info:
        load_space("classical", path=path)
    assert needle in str(info.value)


def test_unsafe_or_undefined_trials_are_rejected_with_their_reason() -> None:
    good = {"session": "a.mcap", "error": None, "cueing.correlation.fx": 0.5,
            "cueing.correlation.fy": 0.3, **dict.fromkeys(SAFETY_KEYS, 0)}
    other = {**good, "session": "b.mcap", "cueing.correlation.fx": 0.1}
    score, reason = judge([good, other])
    assert reason is None and score == pytest.approx((0.4 + 0.2) / 2)
    for key in SAFETY_KEYS:
        score, reason = judge([good, {**other, key: 3}])
        assert score is None and reason == f"b.mcap: 3 {key}"
    assert judge([good, {**other, "error": "RecordingError: x"}])[1] == \
        "b.mcap: error RecordingError: x"
    score, reason = judge([{**good, "cueing.correlation.fy": None}])
    assert score is None and "undefined" in str(reason)
    assert not math.isnan(judge([good])[0] or math.nan)
