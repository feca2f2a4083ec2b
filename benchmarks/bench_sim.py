"""MuJoCo fleet speed: real-time factor (simulated s per wall s) of 8 `rollers` robots in a 20 x 20
room and 128 `planar` robots in a 40 x 40 room, scene compile times up to 80 x 80 with 128
robots, and offscreen rendering of the 128-robot scene at 640 x 480.

    MUJOCO_GL=egl python benchmarks/bench_sim.py [--seconds 5] [--repeats 3]

The robots drive under the pose controller toward goal cells through the walls (so contacts
with walls and each other happen, as in a fleet). Medians of the repeats.
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np

from robots.mecanum.controller import PoseController
from robots.mecanum.fleet import MecanumFleet
from robots.mecanum.params import RobotParams
from scenes import build_room_scene
from sigma.grid import room_map, sample_instance
from sigma.grid.frames import cell_to_world


def scene(size: int, n: int, fidelity: str, seed: int = 0):
    inst = sample_instance(room_map(size, seed=seed), n, seed=seed)
    t = time.perf_counter()
    spec, info = build_room_scene(inst.map, inst.starts, inst.goals, fidelity=fidelity)
    model = spec.compile()
    return inst, model, info, time.perf_counter() - t


def realtime_factor(size: int, n: int, fidelity: str, seconds: float) -> float:
    inst, model, info, _ = scene(size, n, fidelity)
    data = mujoco.MjData(model)
    params = RobotParams.load()
    fleet = MecanumFleet(model, info.prefixes, fidelity, params)
    ctrl = PoseController(params.controller, n)
    goals = np.column_stack((cell_to_world(inst.goals, size), np.zeros(n)))
    dt = model.opt.timestep
    mujoco.mj_forward(model, data)
    t = time.perf_counter()
    for _ in range(int(seconds / dt)):
        fleet.command_twists(data, ctrl(fleet.poses(data), goals, dt), dt)
        mujoco.mj_step(model, data)
    return seconds / (time.perf_counter() - t)


def render_fps(size: int, n: int, frames: int) -> dict[str, float]:
    _, model, _, _ = scene(size, n, "planar")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    out = {}
    with mujoco.Renderer(model, height=480, width=640) as renderer:
        for camera in ("top", "perspective"):
            renderer.update_scene(data, camera=camera)
            renderer.render()
            t = time.perf_counter()
            for _ in range(frames):
                mujoco.mj_step(model, data)
                renderer.update_scene(data, camera=camera)
                renderer.render()
            out[camera] = frames / (time.perf_counter() - t)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--frames", type=int, default=60)
    args = p.parse_args()
    print(f"# bench_sim: {os.cpu_count()} cores, mujoco {mujoco.__version__}, "
          f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}, {time.strftime('%Y-%m-%d')}")
    print("| case | real-time factor (median) | runs |")
    print("|---|---|---|")
    for size, n, fidelity in ((20, 8, "rollers"), (40, 128, "planar")):
        runs = [realtime_factor(size, n, fidelity, args.seconds) for _ in range(args.repeats)]
        print(f"| {n} `{fidelity}` robots, {size} x {size} room | {np.median(runs):.2f} | "
              f"{', '.join(f'{r:.2f}' for r in runs)} |", flush=True)
    print()
    print("| scene | compile (s, median) | bodies |")
    print("|---|---|---|")
    for size, n, fidelity in ((40, 128, "planar"), (80, 128, "planar"), (80, 128, "rollers")):
        times, bodies = [], 0
        for _ in range(args.repeats):
            _, model, _, t = scene(size, n, fidelity)
            times.append(t)
            bodies = model.nbody
        print(f"| {size} x {size}, {n} `{fidelity}` robots | {np.median(times):.2f} | {bodies} |",
              flush=True)
    print()
    fps = [render_fps(40, 128, args.frames) for _ in range(args.repeats)]
    for camera in ("top", "perspective"):
        values = [f[camera] for f in fps]
        print(f"render 640 x 480, 128 robots, 40 x 40, camera {camera}: "
              f"{np.median(values):.1f} frames/s (runs {', '.join(f'{v:.1f}' for v in values)})")


if __name__ == "__main__":
    main()
