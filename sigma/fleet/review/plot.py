"""Pictures of a run from its log: a PNG of the trajectories over the map (`plot`) and a video
re-rendered from the recorded poses (`rerender`: planar robots placed, not simulated)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sigma.grid.frames import cell_to_world

from ..runlog.reader import RunLog
from .checks import summarize_log

TITLE_H, ROW_H = 34, 18
"""Pixels of the plot's title bar and of one legend row."""


def plot(log: RunLog, path: Path, px: int | None = None) -> None:
    """PNG of the run over its map: each robot's plan (thin) and driven trajectory (thick) in
    the robot's colour (the video's and the scene's), its start (dot) and its numbered goal
    (square), a title with the run's outcome and a legend of every robot."""
    import cv2

    from scenes import robot_color

    if log.grid is None or log.plan is None:
        raise ValueError("the log has no map or plan to plot")
    h, w = log.grid.shape
    px = px or max(24, 1000 // max(h, w))
    n = len(log.plan["paths"])
    per_column = max(1, (h * px - 10) // ROW_H)
    legend_w = 70 * ((n + per_column - 1) // per_column) + 10
    img = np.full((TITLE_H + h * px, w * px + legend_w, 3), 255, dtype=np.uint8)
    grid = img[TITLE_H:, : w * px]
    _draw_map(grid, log.grid, px)
    colors = [tuple(int(255 * c) for c in robot_color(i)[::-1]) for i in range(n)]  # BGR
    _draw_robots(grid, log, px, colors)
    for i, color in enumerate(colors):  # the legend: one swatch per robot, in columns
        col, row = divmod(i, per_column)
        x, y = w * px + 10 + 70 * col, TITLE_H + 8 + row * ROW_H
        cv2.line(img, (x, y + 6), (x + 22, y + 6), color, 4, cv2.LINE_AA)
        cv2.putText(img, f"robot {i}", (x + 26, y + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                    (40, 40, 40), 1, cv2.LINE_AA)
    summary = summarize_log(log)
    made = summary.get("makespan_s")
    title = (f"{log.plan.get('planner', '?')}: {n} robots on {h} x {w}, "
             + ("all arrived" if summary.get("success") else "not all arrived")
             + (f" in {made:.1f} s" if made else "")
             + "   (thin: plan, thick: driven; dot: start, square: goal)")
    cv2.putText(img, title, (10, 23), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (30, 30, 30), 1,
                cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def _draw_map(grid: np.ndarray, occupancy: np.ndarray, px: int) -> None:
    """Obstacles dark, free cells light with thin cell lines, `px` pixels a cell."""
    h, w = occupancy.shape
    grid[:] = 245
    grid[np.repeat(np.repeat(occupancy, px, 0), px, 1) == 1] = (95, 90, 85)
    for k in range(h + 1):
        grid[min(k * px, h * px - 1), :][occupancy.repeat(px, 1)[min(k, h - 1)] == 0] = (225,) * 3
    for k in range(w + 1):
        grid[:, min(k * px, w * px - 1)][occupancy.repeat(px, 0)[:, min(k, w - 1)] == 0] = \
            (225,) * 3


def _draw_robots(grid: np.ndarray, log: RunLog, px: int, colors: list[tuple]) -> None:
    """Each robot's plan, driven trajectory, start and numbered goal, in its colour."""
    import cv2

    h = log.grid.shape[0]
    cell = log.plan["cell_size"]

    def to_px(xy: np.ndarray) -> np.ndarray:
        col = xy[..., 0] / cell
        row = h - 1 - xy[..., 1] / cell
        return np.stack(((col + 0.5) * px, (row + 0.5) * px), -1).astype(np.int32)

    xy = np.array([[(r["x"], r["y"]) for r in robots] for _, robots in log.states]) \
        if log.states else np.zeros((0, 0, 2))
    font = min(0.5, px / 48)
    thick = max(2, px // 10)
    half = int(px * 0.42)
    for i, cells in enumerate(log.plan["paths"]):
        color = colors[i]
        plan_px = to_px(cell_to_world(np.array(cells), h, cell))
        cv2.polylines(grid, [plan_px], False, tuple(int(c * 0.4 + 150) for c in color), 1,
                      cv2.LINE_AA)
        if xy.size:
            cv2.polylines(grid, [to_px(xy[:, i])], False, color, thick, cv2.LINE_AA)
        start, goal = plan_px[0], plan_px[-1]
        cv2.circle(grid, tuple(int(v) for v in start), max(3, px // 6), color, -1, cv2.LINE_AA)
        corners = tuple(int(v) - half for v in goal), tuple(int(v) + half for v in goal)
        cv2.rectangle(grid, *corners, (255, 255, 255), -1)
        cv2.rectangle(grid, *corners, color, 2)
        (tw, th), _ = cv2.getTextSize(str(i), cv2.FONT_HERSHEY_SIMPLEX, font, 1)
        cv2.putText(grid, str(i), (int(goal[0] - tw / 2), int(goal[1] + th / 2)),
                    cv2.FONT_HERSHEY_SIMPLEX, font, (20, 20, 20), 1, cv2.LINE_AA)


def rerender(log: RunLog, path: Path, view: str = "plan") -> int:
    """Re-render the run from its recorded poses (`view` both: planar robots placed in the
    scene, not simulated); returns the frames written."""
    import mujoco

    from robots.mecanum.fleet import MecanumFleet
    from robots.mecanum.params import RobotParams
    from scenes import build_room_scene, robot_color

    from ..video import VideoWorld, VideoWriter

    if log.grid is None or log.plan is None or not log.states:
        raise ValueError("the log has no map, plan or states to render")
    paths = np.array(log.plan["paths"])  # (n, T, 2)
    cell_size = log.plan["cell_size"]
    model = data = fleet = None
    if view == "both":
        spec, info = build_room_scene(log.grid, paths[:, 0], paths[:, -1], "planar", cell_size)
        model = spec.compile()
        data = mujoco.MjData(model)
        fleet = MecanumFleet(model, info.prefixes, "planar")
    chassis = RobotParams.load().chassis
    world = VideoWorld(log.grid, cell_size, paths.transpose(1, 0, 2),
                       np.array([robot_color(i) for i in range(len(paths))]),
                       (chassis.length, chassis.width))
    every, fps, speed = _frame_rate(np.array([t for t, _ in log.states]))
    states = log.states[::every]
    video = VideoWriter(path, model, data, world, fps=fps, speed=speed, view=view)
    for t, robots in states:
        pose = np.array([(r["x"], r["y"], r["yaw"]) for r in robots])
        if fleet is not None:
            fleet.place(data, pose)
            mujoco.mj_forward(model, data)
        video.frame(t, pose)
    video.close()
    return len(states)


def _frame_rate(times: np.ndarray) -> tuple[int, float, float]:
    """(every, fps, speed): a frame per `every` recorded poses, at `fps`, `speed` times real
    time."""
    step = float(np.median(np.diff(times))) if times.size > 1 else 1.0
    if not step > 0:
        raise ValueError("the log's poses are not in time order")
    rate = 1.0 / step  # poses per second of the run
    if rate >= 20.0:  # a frame per pose (every other above 30 Hz), in real time
        every = math.ceil(rate / 30.0)
        return every, rate / every, 1.0
    fps = 20.0  # the logs before December 2026: 5 poses a second, played faster
    return 1, fps, fps * step
