"""Side-by-side cueing: run another algorithm offline on a session's vehicle states, on the
same tick times, through the same safety limiter, for the reports (classical vs mpc).

The loop holds the last VehicleState between packets; so does :func:`offline_targets`:
tick i steps the cueing by ``t[i] - t[i-1]`` with the last state received at or before
``t[i]`` (the first state before it), then the limiter, as :class:`washout.pipeline.Washout`
does without the sanitizer (recorded states are already clean).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from cdpr.robot import Robot
from washout.messages import PlatformTarget, VehicleState
from washout.profile import Profile

COMPARED = ("classical", "mpc")
"""The algorithms a report puts side by side."""


def offline_targets(states: Sequence[VehicleState], t_ticks: ArrayLike, robot: Robot,
                    profile: Profile | str | Path, algorithm: str, limiter: bool = True,
                    preview: bool = False) -> list[PlatformTarget]:
    """Targets of ``algorithm`` for ``states`` on the ticks ``t_ticks`` (s, monotonic).

    ``preview`` (mpc only) lets the MPC see the states' future (:class:`washout.mpc.Preview`).
    """
    from washout.cueing import make_cueing

    cue = make_cueing(algorithm, robot, profile)
    if preview:
        from washout.mpc import Preview

        cue.set_preview(Preview.of_states(list(states)))  # type: ignore[attr-defined]
    lim = None
    if limiter:
        from washout.limiter import SafetyLimiter

        lim = SafetyLimiter(robot)
    t = np.asarray(t_ticks, dtype=float)
    t_recv = np.array([s.t_recv for s in states], dtype=float)
    idx = np.clip(np.searchsorted(t_recv, t, side="right") - 1, 0, len(states) - 1)
    out: list[PlatformTarget] = []
    prev = t[0] - (t[1] - t[0] if len(t) > 1 else 1e-3)
    for ti, k in zip(t, idx, strict=True):
        dt = float(ti - prev)
        prev = ti
        target = cue.step(states[int(k)], dt)
        if lim is not None:
            target = lim.apply(target, dt)
        out.append(target)
    close = getattr(cue, "close", None)
    if close is not None:
        close()
    return out
