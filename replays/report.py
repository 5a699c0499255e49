"""The report of a session file (live or replay): plots, ``summary.json`` and a table.

:func:`session_report` reads any session MCAP (:mod:`replays.recorder`) and writes into a
folder:

* ``pose.png``: commanded (``/washout/target``) against plant (``/rig/state``: the plant's
  true pose where recorded, ``true_position``/``true_rpy``, else the pose the rig reported)
  per axis, m and deg;
* ``tensions.png``: the plant's tension envelope over the cables against the
  setpoints', the limits and the planning bounds (the robot file's ``[tension] margin``),
  the envelope of the tension error plant - setpoint, and one small panel per cable of
  its error (:mod:`replays.plant_stats` has the definitions);
* ``lengths.png``: commanded (compensated) cable lengths and the rig's encoder lengths;
* ``cueing.png``: perceived specific force and angular velocity, vehicle against platform
  (:mod:`washout.evaluate`: otolith and canal models of :mod:`washout.vestibular`);
* ``timing.png``: histogram of the loop's per-tick compute time (``/loop/timing``);
* ``summary.json`` (:func:`summarize`) and returns the same dict.

Tracking compares the plant pose with the commanded pose of the same tick (the messages
of one tick share their log time), position error e_p = |p_plant - p_cmd| (m) and
orientation error the angle of R_cmd^T R_plant (rad; DESIGN.md: rotation matrices, no
Euler-angle arithmetic)::

    theta = atan2(|vee(E - E^T)| / 2, (trace(E) - 1) / 2),   E = R_cmd^T R_plant.

Slack: a tick counts as a slack event when some plant cable tension is at or below
:data:`SLACK_THRESHOLD_N` (1 N: the plant's cables are unilateral, 0 N when slack, so 1 N
separates slack from taut with margin for the damper term); ticks with a tension below
the robot's ``tension.min`` (taut but outside the design range) are counted separately as
``below_min_ticks``.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Message, Metadata

from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy
from replays.plant_stats import SHAPER_LIMIT, SLACK_THRESHOLD_N, cable_rates, tension_error
from replays.recorder import METADATA_NAME, RecordingError, iter_records
from replays.replay import check_mcap, resolve_robot, target_from_json, vehicle_state_from_json

PLOTS = ("pose.png", "tensions.png", "lengths.png", "cueing.png", "timing.png")
SUMMARY_FILE = "summary.json"
MAX_PLOT_POINTS = 4000
"""Samples per line at most in the time plots (longer series are thinned evenly)."""
_TOPICS = ("/washout/target", "/rig/state", "/cdpr/setpoint", "/vehicle/state",
           "/loop/timing")
_AXES = ("x", "y", "z", "roll", "pitch", "yaw")


# --------------------------------------------------------------------------- reading


@dataclass
class _Series:
    """One topic's messages: log times (ns) and the decoded JSON messages, in file order."""

    ns: list[int] = field(default_factory=list)
    msgs: list[dict[str, Any]] = field(default_factory=list)

    def t(self) -> np.ndarray:
        return np.array(self.ns, dtype=np.int64) * 1e-9

    def array(self, key: str, width: int) -> np.ndarray:
        """Field ``key`` as an (N, width) float array (null -> NaN)."""
        out = np.full((len(self.msgs), width), math.nan)
        for i, m in enumerate(self.msgs):
            v = m.get(key)
            if v is not None:
                out[i, : len(v)] = [math.nan if x is None else x for x in v][:width]
        return out

    def has(self, key: str) -> bool:
        return any(m.get(key) is not None for m in self.msgs)


@dataclass
class SessionData:
    """The topics a report needs, the metadata records and the span of log times."""

    path: Path
    metadata: dict[str, dict[str, str]]
    series: dict[str, _Series]
    t_first: float
    t_last: float
    topics: Counter[str]


def read_for_report(path: str | Path, allow_truncated: bool = False) -> SessionData:
    """One pass over a session file for :func:`session_report` (RecordingError names it)."""
    path = check_mcap(path)
    channels: dict[int, str] = {}
    series = {topic: _Series() for topic in _TOPICS}
    metadata: dict[str, dict[str, str]] = {}
    topics: Counter[str] = Counter()
    t_first, t_last = math.inf, -math.inf
    for record in iter_records(path, allow_truncated):
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            topic = channels.get(record.channel_id)
            if topic is None:
                raise RecordingError(f"{path}: corrupt MCAP (message on unknown channel "
                                     f"{record.channel_id})")
            topics[topic] += 1
            t = record.log_time * 1e-9
            t_first, t_last = min(t_first, t), max(t_last, t)
            s = series.get(topic)
            if s is None:
                continue
            try:
                msg = json.loads(record.data)
            except ValueError as exc:
                raise RecordingError(f"{path}: corrupt message on {topic} ({exc})") from exc
            s.ns.append(record.log_time)
            s.msgs.append(msg)
    if not topics:
        raise RecordingError(f"{path}: the session has no messages")
    return SessionData(path, metadata, series, t_first, t_last, topics)


# --------------------------------------------------------------------------- metrics


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle (rad) of E = R_a^T R_b per sample, (N, 3, 3) each (see the module docstring)."""
    E = np.einsum("nji,njk->nik", R_a, R_b)
    vee = np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0],
                    E[:, 1, 0] - E[:, 0, 1]], axis=1)
    return np.arctan2(0.5 * np.linalg.norm(vee, axis=1),
                      0.5 * (np.trace(E, axis1=1, axis2=2) - 1.0))


def _plant_pose(rig: _Series) -> tuple[np.ndarray, str]:
    """(N, 6) plant pose: the true pose where recorded, else the reported one."""
    if rig.has("true_position") and rig.has("true_rpy"):
        pose = np.hstack([rig.array("true_position", 3), rig.array("true_rpy", 3)])
        reported = np.hstack([rig.array("position", 3), rig.array("rpy", 3)])
        missing = ~np.all(np.isfinite(pose), axis=1)
        pose[missing] = reported[missing]
        return pose, "true"
    return np.hstack([rig.array("position", 3), rig.array("rpy", 3)]), "reported"


def tracking(targets: _Series, rig: _Series) -> dict[str, Any]:
    """Plant pose against the commanded pose of the same tick (same log time)."""
    index = {ns: i for i, ns in enumerate(targets.ns)}
    pairs = [(index[ns], j) for j, ns in enumerate(rig.ns) if ns in index]
    out: dict[str, Any] = {"tracking_rms_m": None, "tracking_max_m": None,
                           "tracking_rms_rad": None, "tracking_max_rad": None,
                           "tracking_pose": None, "tracking_samples": len(pairs)}
    if not pairs:
        return out
    ti, ri = np.array(pairs).T
    cmd = np.hstack([targets.array("position", 3), targets.array("rpy", 3)])[ti]
    plant, kind = _plant_pose(rig)
    plant = plant[ri]
    ok = np.all(np.isfinite(cmd), axis=1) & np.all(np.isfinite(plant), axis=1)
    if not ok.any():
        return out
    cmd, plant = cmd[ok], plant[ok]
    e_p = np.linalg.norm(plant[:, :3] - cmd[:, :3], axis=1)
    e_r = rotation_angle(matrix_from_rpy(cmd[:, 3:]), matrix_from_rpy(plant[:, 3:]))
    out.update({"tracking_rms_m": float(np.sqrt(np.mean(e_p ** 2))),
                "tracking_max_m": float(e_p.max()),
                "tracking_rms_rad": float(np.sqrt(np.mean(e_r ** 2))),
                "tracking_max_rad": float(e_r.max()), "tracking_pose": kind,
                "tracking_samples": int(ok.sum())})
    return out


BOX_TOLERANCE = 1e-9
"""m and rad: a pose further than this outside the robot's safe box is a box violation."""


def box_violations(targets: _Series, rig: _Series, robot: Robot
                   ) -> dict[str, int | float | None]:
    """Ticks whose commanded pose (``box_violation_ticks``) or plant pose (true where
    recorded; ``plant_box_violation_ticks``, None without ``/rig/state``) lies outside the
    robot's ``[workspace]`` box by more than :data:`BOX_TOLERANCE`, and how far the plant
    went outside at most (``plant_box_excess_m`` over x, y, z, ``plant_box_excess_rad``
    over roll, pitch, yaw; 0 inside)."""
    box = robot.workspace

    def outside(pose: np.ndarray) -> int:
        ok = np.all(np.isfinite(pose), axis=1)
        return int(np.sum(~box.contains(pose[ok], BOX_TOLERANCE)))

    cmd = np.hstack([targets.array("position", 3), targets.array("rpy", 3)]) \
        if targets.msgs else np.zeros((0, 6))
    out: dict[str, int | float | None] = {"box_violation_ticks": outside(cmd),
                                          "plant_box_violation_ticks": None,
                                          "plant_box_excess_m": None,
                                          "plant_box_excess_rad": None}
    if rig.msgs:
        plant = _plant_pose(rig)[0]
        plant = plant[np.all(np.isfinite(plant), axis=1)]
        excess = np.maximum(np.maximum(box.lower - plant, plant - box.upper), 0.0)
        worst = excess.max(axis=0) if len(excess) else np.zeros(6)
        out.update({"plant_box_violation_ticks": outside(plant),
                    "plant_box_excess_m": float(worst[:3].max()),
                    "plant_box_excess_rad": float(worst[3:].max())})
    return out


def _head_offset(profile: str | None) -> np.ndarray:
    from washout.profile import load_profile

    try:
        return np.asarray(load_profile(profile or "default").head.offset, dtype=float)
    except Exception:  # a profile of another machine: evaluate at P
        return np.zeros(3)


def _cue_signals(states: Sequence[Any], targets: Sequence[Any], head: np.ndarray
                 ) -> dict[str, np.ndarray]:
    """Perceived vehicle and platform cues on the targets' time base (washout.evaluate)."""
    from washout.evaluate import compare, hold, platform_cues, vehicle_cues

    tv, fv, wv = vehicle_cues(states)
    tp, fp, wp = platform_cues(targets, head)
    fv, wv = hold(tv, fv, tp), hold(tv, wv, tp)
    res = compare(tp, fv, wv, fp, wp)
    return {"t": tp, "vehicle": res["vehicle_perceived"],
            "platform": res["platform_perceived"]}


def _side_by_side(state_objs: list[Any], target_objs: list[Any], robot: Robot,
                  meta: dict[str, str], head: np.ndarray, metrics: Any
                  ) -> tuple[dict[str, Any], str | None, list[Any]]:
    """Cueing metrics of classical and mpc on the session's vehicle states: the recorded
    algorithm's own, the other one's run offline on the same ticks through the limiter
    (:func:`washout.compare.offline_targets`); and the other one's name and targets."""
    from washout.compare import COMPARED, offline_targets
    from washout.evaluate import evaluate

    own = meta.get("algorithm") or "classical"
    table: dict[str, Any] = {}
    if own in COMPARED:
        table[own] = json_ready(metrics.as_dict())
    other = next((a for a in COMPARED if a != own), None) if own in COMPARED else None
    if other is None:
        return table, None, []
    try:
        t = np.array([tg.t for tg in target_objs], dtype=float)
        targets = offline_targets(state_objs, t, robot, meta.get("profile") or "default",
                                  other)
        table[other] = json_ready(evaluate(state_objs, targets, head_offset=head,
                                           robot=robot).as_dict())
        table[other]["offline"] = True
    except Exception as exc:  # a profile of another machine, or no mpc twin of it
        table[other] = {"error": str(exc)}
        return table, None, []
    return table, other, targets


def _period(meta: dict[str, str]) -> float | None:
    """The recorded loop period, s (None when the metadata has no usable rate)."""
    try:
        rate = float(meta.get("rate_hz") or "nan")
    except ValueError:
        return None
    return 1.0 / rate if math.isfinite(rate) and rate > 0.0 else None


def _same_ticks(rig: _Series, setp: _Series) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into ``rig``, into ``setp``) of the ticks with both a rig state and a
    setpoint (the messages of one tick share their log time)."""
    where = {ns: i for i, ns in enumerate(setp.ns)}
    pairs = [(i, where[ns]) for i, ns in enumerate(rig.ns) if ns in where]
    if not pairs:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    a = np.array(pairs, dtype=int)
    return a[:, 0], a[:, 1]


def summarize(data: SessionData, robot: Robot, wall_s: float | None = None,
              compare: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    """The summary dict and the arrays the plots need; ``compare``: also the cueing of
    classical and mpc side by side (``summary["cueing_compare"]``)."""
    from washout.evaluate import evaluate

    meta = data.metadata.get(METADATA_NAME, {})
    s = data.series
    targets, rig, setp, timing = (s["/washout/target"], s["/rig/state"], s["/cdpr/setpoint"],
                                  s["/loop/timing"])
    summary: dict[str, Any] = {
        "file": str(data.path), "source": meta.get("source"), "input": meta.get("input"),
        "robot": robot.name, "profile": meta.get("profile"),
        "duration_s": data.t_last - data.t_first, "wall_s": wall_s,
        "ticks": len(timing.msgs) or len(targets.msgs),
        "topics": dict(sorted(data.topics.items())),
    }
    summary.update(tracking(targets, rig))
    n = robot.n_cables
    t_lo, t_hi = float(np.min(robot.tension_min)), float(np.max(robot.tension_max))
    plant_t = rig.array("tensions", n) if rig.msgs else np.zeros((0, n))
    sp_t = setp.array("tensions", n) if setp.msgs else np.zeros((0, n))
    tensions, kind = (plant_t, "plant") if len(plant_t) else (sp_t, "setpoint")
    finite = tensions[np.isfinite(tensions)]
    summary.update({
        "tension_source": kind if finite.size else None,
        "tension_min_n": float(finite.min()) if finite.size else None,
        "tension_max_n": float(finite.max()) if finite.size else None,
        "tension_limits_n": [t_lo, t_hi],
        "setpoint_tension_min_n": float(np.nanmin(sp_t)) if sp_t.size else None,
        "setpoint_tension_max_n": float(np.nanmax(sp_t)) if sp_t.size else None,
        "slack_threshold_n": SLACK_THRESHOLD_N,
        "slack_events": int(np.sum(np.any(plant_t <= SLACK_THRESHOLD_N, axis=1))),
        "below_min_ticks": int(np.sum(np.any(plant_t < robot.tension_min - 1e-9, axis=1))),
        "above_max_ticks": int(np.sum(np.any(plant_t > robot.tension_max + 1e-9, axis=1))),
        "infeasible_setpoints": sum(1 for m in setp.msgs if m.get("feasible") is False),
        **box_violations(targets, rig, robot),
    })
    period = _period(meta)
    plant_at, sp_at = _same_ticks(rig, setp)
    summary["plant_tension_error_n"] = tension_error(plant_t[plant_at], sp_t[sp_at])
    lengths = setp.array("lengths", n) if setp.msgs else np.zeros((0, n))
    speed, accel = cable_rates(lengths, period) if period is not None else (None, None)
    summary["cable_speed_max"], summary["cable_accel_max"] = speed, accel
    summary["tension_margin_n"] = robot.tension_margin
    compute = np.array([m.get("compute_s") or 0.0 for m in timing.msgs], dtype=float)
    summary["deadline_misses"] = sum(1 for m in timing.msgs if m.get("deadline_met") is False)
    summary["compute_us"] = None if not compute.size else {
        "p50": float(np.percentile(compute, 50)) * 1e6,
        "p99": float(np.percentile(compute, 99)) * 1e6, "max": float(compute.max()) * 1e6}
    limits: Counter[str] = Counter()
    for m in targets.msgs:
        limits.update(str(x) for x in m.get("limited") or ())
    summary["limits"] = dict(limits.most_common())
    summary["shaper_actions"] = int(limits.get(SHAPER_LIMIT, 0))
    target_objs = [target_from_json(m) for m in targets.msgs]
    state_objs = [vehicle_state_from_json(m) for m in s["/vehicle/state"].msgs]
    head = _head_offset(meta.get("profile"))
    cues: dict[str, np.ndarray] | None = None
    summary["cueing"] = None
    if target_objs and state_objs:
        metrics = evaluate(state_objs, target_objs, head_offset=head, robot=robot)
        summary["cueing"] = json_ready(metrics.as_dict())
        step = max(1, math.ceil(len(target_objs) / MAX_PLOT_POINTS))  # a plot's worth
        cues = _cue_signals(state_objs, target_objs[::step], head)
        cues["name"] = meta.get("algorithm") or "classical"  # type: ignore[assignment]
        if compare:
            table, other, other_targets = _side_by_side(state_objs, target_objs, robot,
                                                        meta, head, metrics)
            summary["cueing_compare"] = table
            if other is not None:
                cues["other"] = _cue_signals(state_objs, other_targets[::step],
                                             head)["platform"]
                cues["other_name"] = other  # type: ignore[assignment]
    arrays = {"targets": targets, "rig": rig, "setpoints": setp, "timing": timing,
              "compute": compute, "cues": cues, "t0": data.t_first}
    return summary, arrays


def json_ready(value: Any) -> Any:
    """NaN / inf -> None, numpy scalars -> float, recursively."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


# --------------------------------------------------------------------------- plots


def _thin(series: _Series, points: int = MAX_PLOT_POINTS) -> _Series:
    """Every k-th message, k = ceil(N / points): plots of long sessions stay quick."""
    step = max(1, math.ceil(len(series.msgs) / points))
    return series if step == 1 else _Series(series.ns[::step], series.msgs[::step])


def _tension_plot(plt: Any, arrays: dict[str, Any], robot: Robot, t0: float,
                  colors: Any) -> None:
    """``tensions.png``: (1) the plant's tension envelope over the cables (min .. max,
    shaded) against the setpoints' (dotted), the limits (red) and the planning bounds
    inside the margin (orange); (2) the envelope of the error plant - setpoint over the
    cables with +-margin; (3) one small panel per cable of its error. Every tick is used
    for the envelopes (min/max over each block of ticks, so a one-tick spike shows)."""
    rig, setp = arrays["rig"], arrays["setpoints"]
    n = robot.n_cables
    lo, hi = float(np.min(robot.tension_min)), float(np.max(robot.tension_max))
    margin = float(robot.tension_margin)
    plant_t = rig.array("tensions", n) if rig.msgs else np.zeros((0, n))
    sp_t = setp.array("tensions", n) if setp.msgs else np.zeros((0, n))
    plant_at, sp_at = _same_ticks(rig, setp)
    t_rig = rig.t() - t0 if rig.msgs else np.zeros(0)
    err = plant_t[plant_at] - sp_t[sp_at]
    t_err = t_rig[plant_at] if len(plant_at) else np.zeros(0)
    cols = 4 if n > 4 else n
    rows = math.ceil(n / cols)
    fig = plt.figure(figsize=(11, 6.5 + 1.7 * rows))
    grid = fig.add_gridspec(2 + rows, cols, height_ratios=[2.2, 1.6] + [1.0] * rows)
    top = fig.add_subplot(grid[0, :])
    mid = fig.add_subplot(grid[1, :], sharex=top)

    def envelope(t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, ...]:
        """(t, min, max) over the cables, then over blocks of ticks (at most
        MAX_PLOT_POINTS points)."""
        if not len(values):
            return np.zeros(0), np.zeros(0), np.zeros(0)
        low, high = np.nanmin(values, axis=1), np.nanmax(values, axis=1)
        k = max(1, math.ceil(len(t) / MAX_PLOT_POINTS))
        cut = len(t) // k * k
        if k == 1 or cut == 0:
            return t, low, high
        return (t[:cut:k], low[:cut].reshape(-1, k).min(axis=1),
                high[:cut].reshape(-1, k).max(axis=1))

    if len(plant_t):
        te, a, b = envelope(t_rig, plant_t)
        top.fill_between(te, a, b, color="tab:blue", alpha=0.35, lw=0,
                         label="plant, min .. max over the cables")
        top.plot(te, a, color="tab:blue", lw=0.6)
        top.plot(te, b, color="tab:blue", lw=0.6)
    if len(sp_t):
        ts, a, b = envelope(setp.t() - t0, sp_t)
        top.plot(ts, a, ":", color="k", lw=1.0, label="setpoint min, max")
        top.plot(ts, b, ":", color="k", lw=1.0)
    top.axhline(lo, color="r", lw=1.2, label=f"limits {lo:g} .. {hi:g} N")
    top.axhline(hi, color="r", lw=1.2)
    if margin > 0.0:
        top.axhline(lo + margin, color="tab:orange", lw=1.0, ls="--",
                    label=f"planning bounds (margin {margin:g} N)")
        top.axhline(hi - margin, color="tab:orange", lw=1.0, ls="--")
    top.set_ylabel("tension [N]")
    top.set_title("cable tensions: plant envelope against the setpoints and the limits")
    top.grid(alpha=0.3)
    top.legend(loc="upper right", fontsize=7, ncol=2)

    if len(err):
        te, a, b = envelope(t_err, err)
        mid.fill_between(te, a, b, color="tab:purple", alpha=0.4, lw=0,
                         label="plant - setpoint, min .. max over the cables")
    if margin > 0.0:
        mid.axhline(margin, color="tab:orange", lw=1.0, ls="--", label=f"+-margin {margin:g} N")
        mid.axhline(-margin, color="tab:orange", lw=1.0, ls="--")
    mid.axhline(0.0, color="k", lw=0.5)
    mid.set_ylabel("error [N]")
    mid.set_xlabel("time from the start [s]")
    mid.grid(alpha=0.3)
    if mid.get_legend_handles_labels()[0]:
        mid.legend(loc="upper right", fontsize=7)

    bound = float(np.nanmax(np.abs(err))) if err.size and np.isfinite(err).any() else 1.0
    bound = max(bound, margin, 1.0) * 1.1
    first = None
    for i in range(n):
        ax = fig.add_subplot(grid[2 + i // cols, i % cols], sharex=first, sharey=first)
        first = first or ax
        if len(err):
            te, a, b = envelope(t_err, err[:, i:i + 1])
            ax.fill_between(te, a, b, color=colors[i], lw=0.6)
            e = err[:, i][np.isfinite(err[:, i])]
            rms = float(np.sqrt(np.mean(e * e))) if e.size else math.nan
            top_e = float(np.abs(e).max()) if e.size else math.nan
            ax.set_title(f"cable {i + 1}: rms {rms:.1f}, max {top_e:.1f} N", fontsize=8)
        if margin > 0.0:
            ax.axhline(margin, color="tab:orange", lw=0.8, ls="--")
            ax.axhline(-margin, color="tab:orange", lw=0.8, ls="--")
        ax.axhline(0.0, color="k", lw=0.4)
        ax.set_ylim(-bound, bound)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if i % cols == 0:
            ax.set_ylabel("error [N]", fontsize=8)
        if i // cols == rows - 1:
            ax.set_xlabel("time [s]", fontsize=8)


def _plots(arrays: dict[str, Any], robot: Robot, out_dir: Path, period_s: float | None
           ) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = arrays["t0"]
    targets, rig, setp = (_thin(arrays[k]) for k in ("targets", "rig", "setpoints"))
    n = robot.n_cables
    written: list[Path] = []

    def legend(ax: Any, **kwargs: Any) -> None:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(**kwargs)

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)

    # pose per axis
    fig, axes = plt.subplots(6, 1, figsize=(10, 12), sharex=True)
    scale = [1.0, 1.0, 1.0, 180.0 / math.pi, 180.0 / math.pi, 180.0 / math.pi]
    units = ["m", "m", "m", "deg", "deg", "deg"]
    cmd = np.hstack([targets.array("position", 3), targets.array("rpy", 3)]) \
        if targets.msgs else np.zeros((0, 6))
    plant, kind = _plant_pose(rig) if rig.msgs else (np.zeros((0, 6)), "")
    for i, ax in enumerate(axes):
        if len(cmd):
            ax.plot(targets.t() - t0, cmd[:, i] * scale[i], label="commanded", lw=1.0)
        if len(plant):
            ax.plot(rig.t() - t0, plant[:, i] * scale[i], "--", label=f"plant ({kind})",
                    lw=1.0)
        ax.set_ylabel(f"{_AXES[i]} [{units[i]}]")
        ax.grid(alpha=0.3)
    legend(axes[0], loc="upper right")
    axes[0].set_title("platform pose: commanded (/washout/target) vs plant (/rig/state)")
    axes[-1].set_xlabel("time from the start [s]")
    save(fig, "pose.png")

    # tensions: envelopes over the cables, then the error per cable (small multiples)
    colors = plt.cm.tab10(np.arange(n) % 10)
    _tension_plot(plt, arrays, robot, t0, colors)
    save(plt.gcf(), "tensions.png")

    # cable colours of the per-cable plots below
    def per_cable(ax: Any, stream: Any, field: str, style: str, labelled: bool) -> None:
        """One line per cable of ``stream``'s ``field`` (a cable's colour in every plot)."""
        if not stream.msgs:
            return
        values = stream.array(field, n)
        for i in range(n):
            ax.plot(stream.t() - t0, values[:, i], style, color=colors[i],
                    lw=1.0 if labelled else 0.8, label=f"cable {i + 1}" if labelled else None)

    # lengths
    fig, ax = plt.subplots(figsize=(10, 5))
    per_cable(ax, setp, "lengths", "-", True)
    per_cable(ax, rig, "lengths", "--", False)
    ax.set_xlabel("time from the start [s]")
    ax.set_ylabel("length [m]")
    ax.set_title("cable lengths: commanded (solid), rig encoders (dashed)")
    ax.grid(alpha=0.3)
    legend(ax, loc="upper right", fontsize=7, ncol=3)
    save(fig, "lengths.png")

    # cueing
    fig, axes = plt.subplots(6, 1, figsize=(10, 12), sharex=True)
    cues = arrays["cues"]
    labels = ["f_x [m/s^2]", "f_y [m/s^2]", "f_z - g [m/s^2]", "w_x [deg/s]", "w_y [deg/s]",
              "w_z [deg/s]"]
    for i, ax in enumerate(axes):
        if cues is not None:
            k = 1.0 if i < 3 else 180.0 / math.pi
            ax.plot(cues["t"] - t0, cues["vehicle"][:, i] * k, label="vehicle", lw=1.0)
            ax.plot(cues["t"] - t0, cues["platform"][:, i] * k,
                    label=f"platform ({cues.get('name', 'session')})", lw=1.0)
            if "other" in cues:  # the other algorithm, offline on the same input
                ax.plot(cues["t"] - t0, cues["other"][:, i] * k,
                        label=f"platform ({cues['other_name']}, offline)", lw=1.0)
        ax.set_ylabel(labels[i])
        ax.grid(alpha=0.3)
    legend(axes[0], loc="upper right")
    axes[0].set_title("perceived specific force and angular velocity (vestibular models)"
                      if cues is not None else "no /vehicle/state or /washout/target")
    axes[-1].set_xlabel("time from the start [s]")
    save(fig, "cueing.png")

    # timing
    fig, ax = plt.subplots(figsize=(8, 4.5))
    compute = arrays["compute"] * 1e6
    if compute.size:
        positive = compute[compute > 0.0]
        lo, hi = (positive.min(), positive.max()) if positive.size else (1.0, 10.0)
        bins = np.geomspace(lo, max(hi, lo * 1.01), 80)  # log bins: the tail is long
        ax.hist(np.clip(compute, lo, None), bins=bins, color="tab:blue")
        ax.set_xscale("log")
        ax.set_yscale("log")
    if period_s is not None:
        ax.axvline(period_s * 1e6, color="r", lw=1.0, label="period")
        legend(ax)
    ax.set_xlabel("compute time per tick [us]")
    ax.set_ylabel("ticks")
    ax.set_title("loop timing (/loop/timing compute_s)")
    save(fig, "timing.png")
    return written


# --------------------------------------------------------------------------- entry points


def session_report(path: str | Path, out_dir: str | Path, robot: str | Path | Robot | None
                   = None, *, wall_s: float | None = None, allow_truncated: bool = False,
                   extra: dict[str, Any] | None = None, plots: bool = True,
                   compare: bool = True) -> dict[str, Any]:
    """Plots and ``summary.json`` of a session file into ``out_dir``; returns the summary.

    Parameters
    ----------
    path : str or Path
        A session MCAP (``live --record`` or ``replay --out``).
    out_dir : str or Path
        Created if needed; gets :data:`PLOTS` and ``summary.json``.
    robot : name, path or Robot, optional
        Default: the recorded robot (metadata ``robot_toml``, else ``robot``).
    wall_s : float, optional
        Wall time the replay took, s (``summary["wall_s"]``; None when unknown).
    allow_truncated : bool
        Report a file whose writer was killed, up to its last complete chunk.
    extra : dict, optional
        Keys the session knew and the file does not hold as such, written into
        ``summary.json`` too (the payload estimate: ``payload_kg``, ``payload_com_m``,
        ``payload_sigma_kg``, ``payload_source``).
    plots : bool
        Draw :data:`PLOTS` (False: ``summary["plots"]`` is empty; the sweep's tasks).
    compare : bool
        Also ``cueing_compare``, the other algorithm run offline (:func:`summarize`).

    Returns
    -------
    dict
        Keys (SI units): ``duration_s``, ``wall_s``, ``tracking_rms_m``,
        ``tracking_max_m``, ``tracking_rms_rad``, ``tracking_max_rad``, ``tension_min_n``,
        ``tension_max_n`` (plant, else setpoint), ``slack_events``, ``below_min_ticks``,
        ``deadline_misses``, ``limits`` (ticks per limit name), ``cueing``
        (:meth:`washout.evaluate.CueingMetrics.as_dict`), ``plots`` and more (see the
        module docstring); tracking values are None without ``/rig/state``.

    Raises
    ------
    RecordingError
        The file cannot be read (names it).
    """
    data = read_for_report(path, allow_truncated)
    meta = data.metadata.get(METADATA_NAME, {})
    robot_obj, _, _ = resolve_robot(robot, meta)
    summary, arrays = summarize(data, robot_obj, wall_s, compare=compare)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        period = 1.0 / float(meta["rate_hz"]) if meta.get("rate_hz") else None
    except ValueError:
        period = None
    summary["plots"] = [str(p) for p in _plots(arrays, robot_obj, out, period)] if plots \
        else []
    if extra:
        summary.update(extra)
    summary = json_ready(summary)
    summary_path = out / SUMMARY_FILE
    summary["summary_file"] = str(summary_path)
    summary_path.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def _fmt(value: Any, scale: float = 1.0, spec: str = ".2f", unit: str = "") -> str:
    if value is None:
        return "-"
    return f"{value * scale:{spec}}{unit}"


def _wall(s: dict[str, Any]) -> str:
    wall, span = s.get("wall_s"), s.get("duration_s")
    if wall is None or not wall > 0 or span is None:
        return ""
    return f" simulated in {wall:.2f} s wall ({span / wall:.2f}x real time)"


def _error_line(s: dict[str, Any]) -> str:
    err = s.get("plant_tension_error_n") or {}
    if err.get("rms") is None:
        return "-"
    return (f"plant - setpoint RMS {err['rms']:.1f} N, p99 {err['p99']:.1f} N, max "
            f"{err['max']:.1f} N (margin {s.get('tension_margin_n') or 0:g} N)")


def format_summary(summary: dict[str, Any]) -> str:
    """The printed table of a report summary (mm, deg, N for people)."""
    s = summary
    deg = 180.0 / math.pi
    rows = [
        ("session", f"{s.get('file', '')} ({s.get('source') or 'unknown'}), robot "
                    f"{s.get('robot')}, {s.get('ticks')} ticks"),
        ("duration", _fmt(s.get("duration_s"), 1.0, ".2f", " s") + _wall(s)),
        ("tracking", f"RMS {_fmt(s.get('tracking_rms_m'), 1e3, '.3f', ' mm')}, max "
                     f"{_fmt(s.get('tracking_max_m'), 1e3, '.3f', ' mm')}; RMS "
                     f"{_fmt(s.get('tracking_rms_rad'), deg, '.4f', ' deg')}, max "
                     f"{_fmt(s.get('tracking_max_rad'), deg, '.4f', ' deg')}"
                     f" ({s.get('tracking_pose') or 'no plant'} pose)"),
        ("tensions", f"{_fmt(s.get('tension_min_n'), 1.0, '.1f')} .. "
                     f"{_fmt(s.get('tension_max_n'), 1.0, '.1f', ' N')} "
                     f"({s.get('tension_source') or '-'}; limits "
                     f"{s['tension_limits_n'][0]:g} .. {s['tension_limits_n'][1]:g} N)"),
        ("slack", f"{s.get('slack_events')} ticks with a tension <= "
                  f"{s.get('slack_threshold_n'):g} N; {s.get('below_min_ticks')} below the "
                  f"minimum, {s.get('above_max_ticks')} above the maximum"),
        ("t. error", _error_line(s)),
        ("cables", f"setpoint speed max {_fmt(s.get('cable_speed_max'), 1.0, '.3f', ' m/s')}, "
                   f"acceleration max {_fmt(s.get('cable_accel_max'), 1.0, '.1f', ' m/s^2')}"
                   f"; shaper {s.get('shaper_actions', 0)} actions"),
        ("deadlines", f"{s.get('deadline_misses')} misses; compute "
                      + ("-" if not s.get("compute_us") else
                         f"p50 {s['compute_us']['p50']:.0f} us, p99 "
                         f"{s['compute_us']['p99']:.0f} us")),
        ("limits", ", ".join(f"{k} {v}" for k, v in (s.get("limits") or {}).items())
         or "none"),
    ]
    cue = s.get("cueing")
    if cue:
        corr = cue.get("correlation") or {}
        rows.append(("cue corr.", ", ".join(
            f"{a} {'-' if corr.get(a) is None else format(corr[a], '+.2f')}"
            for a in cue.get("axes", []))))
        rms = cue.get("rms_error") or {}
        rows.append(("cue RMS", ", ".join(
            f"{a} {'-' if rms.get(a) is None else format(rms[a], '.3f')}"
            for a in cue.get("axes", []))))
    for name, m in (s.get("cueing_compare") or {}).items():
        if "correlation" not in m:
            rows.append((f"  {name}", f"not compared: {m.get('error')}"))
            continue
        corr, false = m["correlation"], m["false_cue"]
        tilt = m["tilt_rate"]
        rows.append((f"  {name}", ("offline: " if m.get("offline") else "session: ") + ", ".join(
            f"{a} {'-' if corr.get(a) is None else format(corr[a], '+.2f')}"
            for a in ("fx", "fy", "roll", "pitch", "yaw"))
            + f"; false fx {_fmt(false.get('fx'), 100, '.1f')} fy "
              f"{_fmt(false.get('fy'), 100, '.1f')} %; tilt rate "
              f"{_fmt(tilt.get('roll'), 100, '.1f')}/{_fmt(tilt.get('pitch'), 100, '.1f')} %"))
    if s.get("summary_file"):
        rows.append(("files", f"{s['summary_file']} and {len(s.get('plots', []))} PNGs"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)
