"""The shipped Foxglove layout, ``docs/foxglove_layout.json``, built with the SDK's
layout types (``foxglove.layouts``): ``python -m tools.foxglove_layout [--robot NAME]
[--out FILE]`` writes it (tests/test_viewer.py checks that the shipped file is what this
builds for the default robot, and that every topic and field it names exists).

Panels: a 3D view of ``/scene/rig`` (frame, cabin coloured cables, the plant's cabin)
with the frames ``base``, ``platform`` (commanded) and ``plant`` (``/tf/*``); a plot of
the commanded cable tensions with the robot's limits (a layout user script publishes
them as ``/limits/tension``: the messages do not carry them); a plot of the commanded
vs the plant's pose (x, y, z); the supervisor's state (``/events.mode``); the limits
acting (``/washout/target.limited``) and the tick's timing.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cdpr.robot import DEFAULT_ROBOT, load

OUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json"
LIMITS_TOPIC = "/limits/tension"
COLORS = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1",
          "#ff9da7", "#9c755f", "#bab0ac", "#1f77b4", "#d62728")

_LIMITS_SCRIPT = """\
// cablesim: the robot's tension limits ({robot}), one message per setpoint, so that the
// tension plot can draw them (the setpoints carry tensions, not their limits).
import {{ Input }} from "./types";

export const inputs = ["/cdpr/setpoint"];
export const output = "{topic}";

type Limits = {{ min: number; max: number }};

export default function script(event: Input<"/cdpr/setpoint">): Limits {{
  return {{ min: {low:g}, max: {high:g} }};
}}
"""


def build_layout(robot_name: str = DEFAULT_ROBOT) -> dict[str, Any]:
    """The layout (a JSON-ready dict) for ``robot_name``'s cable count and limits."""
    import foxglove.layouts as fl

    robot = load(robot_name)
    m = robot.n_cables
    low, high = float(robot.tension_min.min()), float(robot.tension_max.max())
    three_d = fl.ThreeDeePanel(title="rig: /scene/rig, frames base / platform / plant",
                               config=fl.ThreeDeeConfig(
        follow_tf="base",
        topics={"/scene/rig": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        transforms={f"frame:{f}": fl.BaseRendererLayerSettingsTransform(visible=True)
                    for f in ("base", "platform", "plant")},
        camera_state=fl.ThreeDeeCameraState(distance=9.0, phi=60.0, theta_offset=45.0,
                                            target=(0.0, 0.0, 1.5), perspective=True)))
    tensions = fl.PlotPanel(title=f"commanded tensions (N), limits {low:g}-{high:g} N",
                            config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/cdpr/setpoint.tensions[{i}]", label=f"cable {i + 1}",
                             color=COLORS[i % len(COLORS)]) for i in range(m)]
        + [fl.PlotSeries(value=f"{LIMITS_TOPIC}.{k}", label=f"{k} limit", color="#d62728",
                         line_style="dashed") for k in ("min", "max")],
        min_y_value=0.0, max_y_value=1.05 * high, show_legend=True))
    pose = fl.PlotPanel(title="commanded vs plant position (m)", config=fl.PlotConfig(
        paths=[s for i, axis in enumerate("xyz") for s in (
            fl.PlotSeries(value=f"/washout/target.position[{i}]", label=f"{axis} commanded",
                          color=COLORS[i]),
            fl.PlotSeries(value=f"/rig/state.true_position[{i}]", label=f"{axis} plant",
                          color=COLORS[i], line_style="dashed"))],
        show_legend=True))
    supervisor = fl.StateTransitionsPanel(title="supervisor", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value="/events.mode", label="mode")]))
    limited = fl.RawMessagesPanel(title="limits acting", config=fl.RawMessagesConfig(
        topic_path="/washout/target.limited"))
    timing = fl.PlotPanel(title="tick compute and lateness (s)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value="/loop/timing.compute_s", label="compute"),
               fl.PlotSeries(value="/loop/timing.late_s", label="late")]))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=tensions),
        fl.SplitItem(proportion=3, content=pose),
        fl.SplitItem(proportion=1, content=supervisor),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(content=limited), fl.SplitItem(content=timing)]))])
    layout = fl.Layout(
        content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1, content=three_d),
            fl.SplitItem(proportion=1, content=right)]),
        user_scripts={"tension-limits": fl.UserScript(
            name="tension limits", source_code=_LIMITS_SCRIPT.format(
                robot=robot.name, topic=LIMITS_TOPIC, low=low, high=high))})
    result: dict[str, Any] = json.loads(layout.to_json())
    return result


def layout_text(robot_name: str = DEFAULT_ROBOT) -> str:
    """The layout file's text (indented JSON, one trailing newline)."""
    return json.dumps(build_layout(robot_name), indent=1) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.foxglove_layout",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--robot", default=DEFAULT_ROBOT)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args(argv)
    Path(args.out).write_text(layout_text(args.robot))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
