"""MuJoCo room scenes generated from grid maps: floor with a faint cell grid, walls as few merged
boxes, outer walls, lights, named cameras, visual-only goal markers, and robots attached at
their start cells with per-robot prefixes (`robot_00/`...).

Grid cell (row, col) -> world through `sigma.grid.frames`, the one owner of that conversion.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from robots.mecanum.model import (
    FLOOR_CONAFFINITY,
    FLOOR_CONTYPE,
    WALL_CONAFFINITY,
    WALL_CONTYPE,
    build_robot,
)
from robots.mecanum.params import RobotParams
from sigma.grid.frames import DEFAULT_CELL_SIZE, cell_to_world
from sigma.grid.maps import as_map

WALL_HEIGHT = 0.15
_PALETTE = np.array([[0.90, 0.30, 0.25], [0.20, 0.55, 0.90], [0.25, 0.75, 0.35],
                     [0.95, 0.70, 0.20], [0.60, 0.40, 0.80], [0.20, 0.75, 0.75],
                     [0.85, 0.45, 0.65], [0.55, 0.55, 0.30]])


def robot_prefix(i: int) -> str:
    return f"robot_{i:02d}/"


def robot_color(i: int) -> np.ndarray:
    """RGB in [0, 1]: the palette's eight for the first robots, then hues a golden angle
    apart in three shades, so that no two robots of a fleet share a colour."""
    if i < len(_PALETTE):
        return _PALETTE[i]
    hue = (0.13 + 0.618034 * i) % 1.0
    sat, val = ((0.65, 0.90), (0.85, 0.70), (0.45, 0.80))[i % 3]
    k = (np.array([5.0, 3.0, 1.0]) + hue * 6) % 6
    return val - val * sat * np.clip(np.minimum(k, 4 - k), 0, 1)


def merge_rectangles(grid: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover the obstacle cells with few axis-aligned rectangles (row, col, height, width):
    greedy, each rectangle grown right then down from the first uncovered cell in row order."""
    todo = np.asarray(grid, dtype=bool).copy()
    rects = []
    h, w = todo.shape
    for r in range(h):
        c = 0
        while c < w:
            if not todo[r, c]:
                c += 1
                continue
            width = 1
            while c + width < w and todo[r, c + width]:
                width += 1
            height = 1
            while r + height < h and todo[r + height, c : c + width].all():
                height += 1
            todo[r : r + height, c : c + width] = False
            rects.append((r, c, height, width))
            c += width
    return rects


@dataclass(frozen=True)
class SceneInfo:
    """What the scene holds, for the code that drives it."""

    shape: tuple[int, int]
    cell_size: float
    fidelity: str
    prefixes: list[str]
    wall_boxes: int


def build_room_scene(
    grid: np.ndarray,
    starts: np.ndarray | None = None,
    goals: np.ndarray | None = None,
    fidelity: str = "planar",
    cell_size: float = DEFAULT_CELL_SIZE,
    params: RobotParams | None = None,
    start_yaw: np.ndarray | None = None,
) -> tuple[mujoco.MjSpec, SceneInfo]:
    """A scene for a grid map (H x W, 1 = obstacle) with robots on `starts` (n, 2) cells and
    goal markers on `goals`. Returns the spec (compile it) and a description."""
    grid = as_map(grid, where="scene map")
    h, w = grid.shape
    p = params or RobotParams.load()
    starts = np.zeros((0, 2), dtype=int) if starts is None else np.asarray(starts)
    goals = np.zeros((0, 2), dtype=int) if goals is None else np.asarray(goals)
    for name, cells in (("start", starts), ("goal", goals)):
        if cells.size and (np.any(cells < 0) or np.any(cells[:, 0] >= h) or
                           np.any(cells[:, 1] >= w) or np.any(grid[cells[:, 0], cells[:, 1]])):
            raise ValueError(f"scene: every {name} must be a free cell of the {h} x {w} map")

    spec = mujoco.MjSpec()
    spec.modelname = f"room_{h}x{w}_{len(starts)}_robots"
    spec.compiler.degree = False
    robot_spec = build_robot(fidelity, p)
    spec.option.timestep = robot_spec.option.timestep
    spec.option.integrator = robot_spec.option.integrator
    spec.option.cone = robot_spec.option.cone
    spec.option.impratio = robot_spec.option.impratio
    spec.option.noslip_iterations = robot_spec.option.noslip_iterations
    # Offscreen rendering of big fleets (software GL): no multisampling, coarse cylinders.
    spec.visual.quality.offsamples = 0
    spec.visual.quality.numslices = 8
    spec.visual.quality.numstacks = 4
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.map.znear = 0.01
    spec.stat.extent = max(h, w) * cell_size
    spec.stat.center = [(w - 1) * cell_size / 2, (h - 1) * cell_size / 2, 0]

    main = spec.default
    wall_cls = spec.add_default("wall", main)
    wall_cls.geom.contype, wall_cls.geom.conaffinity = WALL_CONTYPE, WALL_CONAFFINITY
    wall_cls.geom.rgba = [0.55, 0.57, 0.62, 1]
    goal_cls = spec.add_default("goal", main)
    goal_cls.geom.contype = goal_cls.geom.conaffinity = 0
    goal_cls.geom.group = 1

    spec.add_texture(name="cells", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT, mark=mujoco.mjtMark.mjMARK_EDGE,
                     rgb1=[0.93, 0.93, 0.90], markrgb=[0.78, 0.78, 0.76], width=64, height=64)
    floor_mat = spec.add_material(name="floor", texuniform=True,
                                  texrepeat=[1 / cell_size, 1 / cell_size])
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "cells"

    world = spec.worldbody
    cx, cy = (w - 1) * cell_size / 2, (h - 1) * cell_size / 2
    half_w, half_h = w * cell_size / 2, h * cell_size / 2
    # The floor plane's texture grid starts at its centre: shift it half a cell so that the
    # lines fall between cells.
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                   size=[half_w + 0.5, half_h + 0.5, 0.05],
                   pos=[cx + (0.5 * cell_size if w % 2 else 0),
                        cy + (0.5 * cell_size if h % 2 else 0), 0],
                   material="floor", contype=FLOOR_CONTYPE, conaffinity=FLOOR_CONAFFINITY,
                   friction=[p.contact.friction, 0.005, 0.0001])
    rects = merge_rectangles(grid)
    for k, (r, c, rh, rw) in enumerate(rects):
        # Centre of the block of cells rows r..r+rh-1, cols c..c+rw-1.
        centre = cell_to_world(np.array([r + (rh - 1) / 2, c + (rw - 1) / 2]), h, cell_size)
        # Each wall in a body of its own (static: no joint): MuJoCo's broad phase bounds each
        # body, and one body holding every wall would be as large as the room, sending every
        # robot to the narrow phase against every wall, every step (half of a 256-robot step).
        body = world.add_body(name=f"wall_{k:04d}", pos=[centre[0], centre[1], WALL_HEIGHT / 2])
        body.add_geom(wall_cls, name=f"wall_{k:04d}", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[rw * cell_size / 2, rh * cell_size / 2, WALL_HEIGHT / 2])
    t = cell_size / 4  # outer walls just outside the map
    z = WALL_HEIGHT / 2
    for name, pos, size in (
        ("outer_north", [cx, cy + half_h + t, z], [half_w + 2 * t, t, z]),
        ("outer_south", [cx, cy - half_h - t, z], [half_w + 2 * t, t, z]),
        ("outer_east", [cx + half_w + t, cy, z], [t, half_h, z]),
        ("outer_west", [cx - half_w - t, cy, z], [t, half_h, z]),
    ):
        world.add_body(name=name, pos=pos).add_geom(wall_cls, name=name,
                                                    type=mujoco.mjtGeom.mjGEOM_BOX, size=size)

    sun = world.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                          pos=[cx, cy, 10], dir=[0.2, 0.3, -1], diffuse=[0.6, 0.6, 0.6])
    sun.castshadow = False  # shadow maps cost more than the rest of a 128-robot frame
    extent = max(half_w, half_h)
    fovy = 45.0
    height = extent / np.tan(np.radians(fovy) / 2) * 1.08
    world.add_camera(name="top", pos=[cx, cy, height], quat=[1, 0, 0, 0], fovy=fovy)
    world.add_camera(name="perspective", pos=[cx, cy - 1.6 * extent, 1.3 * extent],
                     xyaxes=[1, 0, 0, 0, 0.63, 0.78], fovy=fovy)

    for i, cell in enumerate(goals):
        xy = cell_to_world(cell, h, cell_size)
        world.add_geom(goal_cls, name=f"goal_{i:02d}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                       size=[cell_size * 0.3, 0.002, 0], pos=[xy[0], xy[1], 0.002],
                       rgba=[*robot_color(i), 0.45])

    prefixes = []
    yaw = np.zeros(len(starts)) if start_yaw is None else np.asarray(start_yaw)
    for i, cell in enumerate(starts):
        xy = cell_to_world(cell, h, cell_size)
        prefix = robot_prefix(i)
        child = build_robot(fidelity, p, rgba=(*robot_color(i), 1.0), sensors=False)
        frame = world.add_frame(pos=[xy[0], xy[1], 0.0],
                                quat=[np.cos(yaw[i] / 2), 0, 0, np.sin(yaw[i] / 2)])
        frame.attach_body(child.body("base"), prefix, "")
        prefixes.append(prefix)
    # Every attached robot brings its own copy of the roller mesh: keep one, so the convex
    # hull is computed once (128 rollers robots compile in half the time).
    spec.dedup_assets()
    info = SceneInfo((h, w), cell_size, fidelity, prefixes, len(rects))
    return spec, info
