"""The viewer layouts of the run log: the 3D panel on the run (room, robots, goals, paths,
granted cells, alerts), plots of the robots' speed and tracking error, the log, and the
executor's events. Two forms of one layout:

- `layout.json`, the `LayoutData` form that Lichtblick (the open-source Foxglove Studio) and
  Foxglove Studio import (Layouts > Import from file): panels by id in `configById`, a mosaic
  tree in `layout`. Every run also writes one into its folder, its camera on that run's room
  (`layout_data`); the shipped file frames the default run's.
- `foxglove-layout.json`, the Foxglove SDK's form (`version` / `content`), built with the SDK's
  layout types, for Foxglove's own app.

Viewers without per-field series (Lichtblick has no `dynamicLabelField`) get one line per
robot for the first few robots by explicit message path (`.robots[0].speed`) and every robot
at once as points (`.robots[:].speed`: one series, a value per robot at each time).
`python -m sigma.fleet.runlog.layout` writes both shipped files again (a test checks they are
current).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import foxglove.layouts as fl

from .channels import EVENTS, LOG, MAP, SCENE_TOPICS, STATE, frame_names

LAYOUT_FILE = Path(__file__).with_name("foxglove-layout.json")
LAYOUT_DATA_FILE = Path(__file__).with_name("layout.json")
PLOTTED_ROBOTS = 4
"""Robots with a line of their own in the plots (every robot shows as points besides)."""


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


def room_camera(height: int, width: int, cell_size: float, aspect: float = 1.6,
                fovy_deg: float = 45.0, tilt_deg: float = 25.0) -> dict:
    """The 3D panel's camera (`cameraState`, degrees and metres) on a room of `height` x
    `width` cells: at its centre, north up, tilted `tilt_deg` from straight down (the walls
    read as walls), at the distance where the whole room fits a panel of `aspect` (width /
    height) with a margin. Lichtblick's orbit camera: `phi` is the angle from straight down,
    `thetaOffset` 0 keeps +y up the screen; the near edge of a tilted view limits the fit."""
    w, h = width * cell_size, height * cell_size
    cx, cy = (width - 1) * cell_size / 2, (height - 1) * cell_size / 2
    t = math.tan(math.radians(fovy_deg) / 2)
    phi = math.radians(tilt_deg)
    distance = max(h / 2 * (math.cos(phi) / t + math.sin(phi)),
                   w / (2 * aspect * t) + h / 2 * math.sin(phi)) * 1.1
    return {"perspective": True, "distance": round(distance, 3), "phi": tilt_deg,
            "thetaOffset": 0.0, "targetOffset": [round(cx, 3), round(cy, 3), 0.0],
            "target": [0.0, 0.0, 0.0], "targetOrientation": [0.0, 0.0, 0.0, 1.0],
            "fovy": fovy_deg, "near": 0.05, "far": round(max(100.0, 4 * distance), 1)}


def _plot(field: str, title: str, robots: int) -> dict:
    """A plot of one field of /robots/state: a line for each of the first robots, and every
    robot as points (a slice is one series with a value per robot at each time)."""
    paths = [{"value": f"{STATE}.robots[{i}].{field}", "enabled": True, "label": name,
              "timestampMethod": "receiveTime"}
             for i, name in enumerate(frame_names(robots)[:PLOTTED_ROBOTS])]
    paths.append({"value": f"{STATE}.robots[:].{field}", "enabled": True,
                  "label": "every robot", "timestampMethod": "receiveTime",
                  "showLine": False, "color": "#9e9e9e"})
    return {"paths": paths, "xAxisVal": "timestamp", "showLegend": True,
            "legendDisplay": "floating", "isSynced": True, "followingViewWidth": 30,
            "yAxisLabel": title, "lichtblickPanelTitle": title, "foxglovePanelTitle": title}


def layout_data(height: int, width: int, cell_size: float, robots: int) -> dict:
    """The `LayoutData` layout of a run on a room of `height` x `width` cells with `robots`
    robots: the camera framing that room, transform frames (labels, axes, the lines from the
    world to every robot) hidden, the scene's topics shown."""
    frames = {f"frame:{name}": {"visible": False} for name in ["world", *frame_names(robots)]}
    three_d = {
        "cameraState": room_camera(height, width, cell_size),
        "followTf": "world", "followMode": "follow-none",
        # preloading: the viewer's own advice for logs with /tf (poses right when seeking)
        "scene": {"transforms": {"showLabel": False, "lineWidth": 0, "axisScale": 0.5,
                                 "enablePreloading": True},
                  "enableStats": False},
        "transforms": frames,
        "topics": {**{topic: {"visible": True} for topic in SCENE_TOPICS},
                   MAP: {"visible": False}},  # the walls are in /scene, as boxes
        "layers": {}, "publish": {"type": "point"}, "imageMode": {},
        "lichtblickPanelTitle": "run", "foxglovePanelTitle": "run"}
    config = {
        "3D!run": three_d,
        "Plot!speed": _plot("speed", "speed (m/s)", robots),
        "Plot!tracking": _plot("tracking_error", "tracking error (m)", robots),
        "RosOut!log": {"topicToRender": LOG, "minLogLevel": 1, "searchTerms": [],
                       "lichtblickPanelTitle": "log", "foxglovePanelTitle": "log"},
        "Table!events": {"topicPath": f"{EVENTS}.events",
                         "lichtblickPanelTitle": "executor events",
                         "foxglovePanelTitle": "executor events"},
    }
    tree = {"direction": "column", "splitPercentage": 70,
            "first": {"direction": "row", "splitPercentage": 62, "first": "3D!run",
                      "second": {"direction": "column", "first": "Plot!speed",
                                 "second": "Plot!tracking"}},
            "second": {"direction": "row", "splitPercentage": 50, "first": "RosOut!log",
                       "second": "Table!events"}}
    return {"configById": config, "layout": tree, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}, "version": 1}


def layout_data_json(height: int, width: int, cell_size: float, robots: int) -> str:
    return json.dumps(layout_data(height, width, cell_size, robots), indent=2) + "\n"


def default_layout_data_json() -> str:
    """The shipped `layout.json`: the default run's room and robots (`Scenario()`)."""
    from sigma.fleet.scenario import Scenario

    scenario = Scenario()
    inst = scenario.instance()
    h, w = inst.map.shape
    return layout_data_json(h, w, scenario.cell_size, inst.n_agents)


def main(argv: list[str] | None = None) -> int:
    folder = Path(argv[0]) if argv else LAYOUT_FILE.parent
    for name, text in ((LAYOUT_FILE.name, layout_json()),
                       (LAYOUT_DATA_FILE.name, default_layout_data_json())):
        (folder / name).write_text(text)
        print(f"wrote {folder / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
