"""Room scenes from grid maps: merged walls, cameras, goal markers, robots at their starts, and
collisions that hold robots out of walls and out of each other."""

import mujoco
import numpy as np
import pytest

from robots.mecanum.fleet import MecanumFleet
from scenes import build_room_scene, merge_rectangles
from sigma.grid import room_map, sample_instance
from sigma.grid.frames import cell_to_world


@pytest.mark.parametrize("seed", range(5))
def test_merged_rectangles_cover_exactly_the_obstacles(seed):
    grid = room_map(40, seed=seed)
    cover = np.zeros(grid.shape, dtype=int)
    rects = merge_rectangles(grid)
    for r, c, h, w in rects:
        cover[r : r + h, c : c + w] += 1
    assert np.array_equal(cover, grid.astype(int))  # every obstacle once, nothing else
    assert len(rects) < grid.sum() / 10  # one-cell walls merge into long boxes


def test_scene_holds_walls_cameras_goals_and_robots_at_their_starts():
    inst = sample_instance(room_map(20, seed=1), 6, seed=1)
    spec, info = build_room_scene(inst.map, inst.starts, inst.goals, fidelity="planar")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert info.prefixes == [f"robot_{i:02d}/" for i in range(6)]
    assert {model.camera(i).name for i in range(model.ncam)} >= {"top", "perspective"}
    walls = [model.geom(i).name for i in range(model.ngeom) if model.geom(i).name.startswith(("wall_", "outer_"))]
    assert len(walls) == info.wall_boxes + 4
    for i in range(6):
        goal = model.geom(f"goal_{i:02d}")
        assert model.geom_contype[goal.id] == 0 and model.geom_conaffinity[goal.id] == 0
        np.testing.assert_allclose(goal.pos[:2], cell_to_world(inst.goals[i], 20))
    fleet = MecanumFleet(model, info.prefixes, "planar")
    np.testing.assert_allclose(fleet.poses(data)[:, :2], cell_to_world(inst.starts, 20),
                               atol=1e-9)
    base = model.body("robot_03/base")  # planar: slides in x and y, turns about z, prefixed
    joints = range(base.jntadr[0], base.jntadr[0] + base.jntnum[0])
    assert [(model.joint(j).name, int(model.jnt_type[j])) for j in joints] == [
        ("robot_03/base_x", mujoco.mjtJoint.mjJNT_SLIDE), ("robot_03/base_y", mujoco.mjtJoint.mjJNT_SLIDE),
        ("robot_03/base_yaw", mujoco.mjtJoint.mjJNT_HINGE)]


def test_rollers_robots_can_be_placed_too():
    inst = sample_instance(room_map(10, seed=0), 2, seed=0)
    spec, info = build_room_scene(inst.map, inst.starts, inst.goals, fidelity="rollers")
    model = spec.compile()
    wheel = model.actuator("robot_01/wheel_rr")  # prefixed names, down to the joint it drives
    assert wheel.trntype[0] == mujoco.mjtTrn.mjTRN_JOINT
    assert model.joint(wheel.trnid[0]).name == "robot_01/wheel_rr"


def test_robots_stop_at_walls_and_at_each_other():
    grid = np.zeros((3, 6), dtype=np.uint8)
    grid[1, 5] = 1  # a wall block at the east end of the middle row
    spec, info = build_room_scene(grid, starts=[(1, 3), (1, 0)], fidelity="planar")
    model = spec.compile()
    data = mujoco.MjData(model)
    fleet = MecanumFleet(model, info.prefixes, "planar")
    dt = model.opt.timestep
    mujoco.mj_forward(model, data)
    x0 = fleet.poses(data)[:, 0].copy()
    for _ in range(int(4.0 / dt)):  # both drive east: robot 0 into the wall, robot 1 into it
        fleet.command_twists(data, np.array([[0.3, 0, 0], [0.3, 0, 0]]), dt)
        mujoco.mj_step(model, data)
    x = fleet.poses(data)[:, 0]
    wall_face = 4.5 * 0.3  # west face of the block at column 5
    half = 0.23 / 2
    assert (x - x0 > 0.25).all()  # both drove (1.2 m commanded, 0.3 m to 0.6 m of free way)
    assert wall_face - half - 0.02 <= x[0] <= wall_face - half + 0.005  # against the wall
    assert x[0] - 2 * half - 0.02 <= x[1] <= x[0] - 2 * half + 0.005  # against robot 0


def test_bad_start_cells_are_rejected():
    grid = np.zeros((4, 4), dtype=np.uint8)
    grid[0, 0] = 1
    with pytest.raises(ValueError, match="every start must be a free cell"):
        build_room_scene(grid, starts=[(0, 0)])


def test_big_scene_compiles():
    inst = sample_instance(room_map(80, seed=0), 128, seed=0)
    spec, info = build_room_scene(inst.map, inst.starts, inst.goals, fidelity="planar")
    model = spec.compile()
    assert len(info.prefixes) == 128 and model.nu == 3 * 128


def test_a_held_command_equals_the_step_by_step_one_and_walls_are_bodies_of_their_own():
    """`hold_twists` + `actuate` (a tick's commands at once, written as views) give the
    actuators what `command_twists` gives step by step; each wall is its own static body (the
    broad phase then bounds walls one by one)."""
    grid = room_map(12, np.random.default_rng(3))
    inst = sample_instance(grid, 4, np.random.default_rng(3))
    spec, _ = build_room_scene(inst.map, inst.starts, inst.goals, "planar", 0.3)
    model = spec.compile()
    walls = [model.geom(i) for i in range(model.ngeom) if model.geom(i).name.startswith("wall_")]
    assert walls and len({int(g.bodyid[0]) for g in walls}) == len(walls)
    assert all(model.body_jntnum[g.bodyid[0]] == 0 for g in walls)
    a, b = mujoco.MjData(model), mujoco.MjData(model)
    fa = MecanumFleet(model, _prefixes(model), "planar")
    fb = MecanumFleet(model, _prefixes(model), "planar")
    assert fa._yaw_slice is not None and fa._ctrl_slice is not None  # the fast path is taken
    rng = np.random.default_rng(0)
    dt = model.opt.timestep
    for _ in range(20):
        twists = rng.normal(0, 0.3, (4, 3))
        for drive in fa.hold_twists(twists, dt, 4):
            fa.actuate(a, drive)
            ctrl_a = a.ctrl.copy()
            fb.command_twists(b, twists, dt)
            np.testing.assert_allclose(ctrl_a, b.ctrl, rtol=0, atol=1e-12)
            mujoco.mj_step(model, a)
            mujoco.mj_step(model, b)
        np.testing.assert_allclose(fa.wheel_command, fb.wheel_command, atol=1e-12)


def _prefixes(model) -> list[str]:
    names = [model.body(i).name for i in range(model.nbody)]
    return [name.removesuffix("base") for name in names if name.endswith("base")]
