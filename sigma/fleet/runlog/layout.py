"""The Foxglove layout shipped with the run log (`sigma/fleet/runlog/foxglove-layout.json`): the 3D
panel on the run (room, robots, goals, paths, granted cells, alerts), plots of each robot's
tracking error and speed, the log, and the executor's events.

In Foxglove: Layouts > Import from file > sigma/fleet/runlog/foxglove-layout.json, then open a
run.mcap (or `--live`'s connection). Built here with the SDK's layout types;
`python -m sigma.fleet.runlog.layout` writes the file again (a test checks it is current).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from .channels import EVENTS, LOG, MAP, SCENE_TOPICS, STATE

LAYOUT_FILE = Path(__file__).with_name("foxglove-layout.json")


def _per_robot_plot(field: str, title: str) -> fl.PlotPanel:
    """One line per robot (the robots of /robots/state, by name) of one of its fields."""
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{STATE}.robots", dynamic_label_field="name",
                             dynamic_value_field=field, label=title,
                             timestamp_method="receiveTime")],
        show_legend=True, legend_display="left", x_axis_val="timestamp"))


def build_layout() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="run", config=fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none",
        topics={**{topic: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                   for topic in SCENE_TOPICS},
                MAP: fl.BaseRendererGridTopicSettings(visible=False)}))
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=_per_robot_plot("tracking_error", "tracking error (m)")),
        fl.SplitItem(content=_per_robot_plot("speed", "speed (m/s)"))])
    bottom = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=fl.LogPanel(title="log", config=fl.LogConfig(
            topic_to_render=LOG))),
        fl.SplitItem(content=fl.TablePanel(title="executor events", config=fl.TableConfig(
            topic_path=f"{EVENTS}.events")))])
    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=2, content=three_d),
            fl.SplitItem(proportion=1, content=plots)])),
        fl.SplitItem(proportion=1, content=bottom)]))


def layout_json() -> str:
    return json.dumps(json.loads(build_layout().to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    out = Path(argv[0]) if argv else LAYOUT_FILE
    out.write_text(layout_json())
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
