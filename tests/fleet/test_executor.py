"""The action dependency graph keeps every cell to one robot under any delays: robots are
moved here kinematically at random speeds, with random stops, and checked at every tick."""

import numpy as np
import pytest

from sigma.fleet import ActionDependencyGraph, Executor, rotations
from sigma.grid import room_map, sample_instance
from sigma.grid.frames import cell_to_world, world_to_cell
from sigma.planners import LaCAMPlanner

CELL = 0.3
HALF = 0.115  # robot half length; yaw stays 0


def footprint_cells(xy: np.ndarray, height: int) -> set[tuple[int, int]]:
    """Cells a robot's square footprint overlaps."""
    out = set()
    for dx in (-HALF + 1e-6, HALF - 1e-6):
        for dy in (-HALF + 1e-6, HALF - 1e-6):
            out.add(tuple(world_to_cell(np.array([xy[0] + dx, xy[1] + dy]), height).tolist()))
    return out


def test_followers_wait_for_the_leader_to_leave():
    # Robot 1 follows robot 0 along a row: its first move is into robot 0's start cell.
    paths = np.array([[[0, 1], [0, 0]], [[0, 2], [0, 1]], [[0, 3], [0, 2]]])
    adg = ActionDependencyGraph.from_paths(paths)
    assert adg.lengths.tolist() == [3, 3]
    assert adg.prev_robot[1, 1] == 0 and adg.prev_visit[1, 1] == 0
    assert adg.prev_robot[0, 1] == -1


def test_rotations_are_found():
    paths = np.array([[[0, 0], [0, 1], [1, 1], [1, 0]],
                      [[0, 1], [1, 1], [1, 0], [0, 0]]])
    assert rotations(paths) == [(1, [0, 1, 2, 3])]
    chain = np.array([[[0, 0], [0, 1]], [[0, 1], [0, 2]]])
    assert rotations(chain) == []


@pytest.mark.parametrize("seed", range(6))
def test_cells_stay_exclusive_and_everyone_arrives_under_random_delays(seed):
    rng = np.random.default_rng(seed)
    inst = sample_instance(room_map(16, seed=seed), 24, seed=seed)
    plan = LaCAMPlanner(seed=seed, rotations=False).plan(inst, time_limit=10).plan
    assert rotations(plan.paths) == []
    h = inst.shape[0]
    adg = ActionDependencyGraph.from_paths(plan.paths)
    ex = Executor(adg, h, CELL, follow=False)  # whole-cell hand-offs: cells exclusive
    xy = cell_to_world(inst.starts, h).astype(float)
    speed = rng.uniform(0.05, 0.4, inst.n_agents)  # m/s, some robots much slower
    dt = 0.05
    for _tick in range(20000):
        ex.update(xy)
        if ex.arrived.all():
            break
        # Robots stall at random for a while (a delayed or stopped robot).
        stalled = rng.random(inst.n_agents) < 0.3
        step = np.where(stalled, 0.0, speed * dt)[:, None]
        target = ex.targets()
        delta = target - xy
        dist = np.linalg.norm(delta, axis=1, keepdims=True)
        xy = xy + delta / np.maximum(dist, 1e-9) * np.minimum(dist, step)
        held = ex.held_cells()
        owner = {}
        for r, cells in enumerate(held):
            assert footprint_cells(xy[r], h) <= set(cells), f"robot {r} outside its cells"
            for c in cells:
                assert c not in owner, f"cell {c} held by robots {owner[c]} and {r}"
                owner[c] = r
    assert ex.arrived.all(), "deadlock: not everyone arrived"


def test_the_fleet_never_imports_the_hardware_bridge():
    """hw_bridge sits above sigma.fleet (it implements its Backend protocol); only the
    entry point picks it, by name, and only for --backend hardware."""
    import subprocess
    import sys

    code = ("import sys, sigma.fleet, sigma.fleet.run, sigma.fleet.review, sigma.fleet_sim; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'hw_bridge'); "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
