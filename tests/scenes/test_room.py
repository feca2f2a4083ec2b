"""Room scenes from grid maps: merged walls, cameras, goal markers, robots at their starts, and
collisions that hold robots out of walls and out of each other."""

import mujoco
import numpy as np
import pytest

from robots.mecanum import kinematics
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


def _reference_controls(fleet, data, wheel_command, twists, dt, steps):
    """The numpy form the compiled loops of `MecanumFleet` replaced: the inverse kinematics
    with the speed limit, the ramp, the forward kinematics and efficiency, each step's body
    velocities turned into the world at the heading then. Yields (wheel command, ctrl) of
    each step; `data` is stepped by the caller between them."""
    p = fleet.params
    geometry = (p.wheels.radius, p.wheels.base_x, p.wheels.base_y)
    wheels = kinematics.inverse(twists, *geometry, max_speed=p.motors.max_speed)
    peak = np.abs(wheels).max(axis=1, keepdims=True)
    wheels = wheels * np.minimum(1.0, p.motors.max_speed / np.maximum(peak, 1e-12))
    bound = (p.motors.max_acceleration * dt) * np.arange(1, steps + 1, dtype=np.float64)
    ramp = wheel_command + np.clip(wheels - wheel_command, -bound[:, None, None],
                                   bound[:, None, None])
    eff = np.array([p.planar.efficiency_x, p.planar.efficiency_y, p.planar.efficiency_yaw])
    for k in range(steps):
        body = kinematics.forward(ramp[k], *geometry) * eff
        yaw = fleet._yaw0 + data.qpos[fleet._qpos[:, 2]]
        c, s = np.cos(yaw), np.sin(yaw)
        ctrl = data.ctrl.copy()
        ctrl[fleet.actuators] = np.column_stack((c * body[:, 0] - s * body[:, 1],
                                                 s * body[:, 0] + c * body[:, 1], body[:, 2]))
        yield ramp[k], ctrl


def test_a_held_command_is_the_numpy_form_step_by_step_and_walls_are_bodies_of_their_own():
    """`hold_twists` + `actuate` (a tick's commands at once, compiled) give the actuators
    what the numpy form gave step by step, to rounding; `command_twists` is one such step;
    each wall is its own static body (the broad phase then bounds walls one by one)."""
    grid = room_map(12, np.random.default_rng(3))
    inst = sample_instance(grid, 4, np.random.default_rng(3))
    spec, _ = build_room_scene(inst.map, inst.starts, inst.goals, "planar", 0.3)
    model = spec.compile()
    walls = [model.geom(i) for i in range(model.ngeom) if model.geom(i).name.startswith("wall_")]
    assert walls and len({int(g.bodyid[0]) for g in walls}) == len(walls)
    assert all(model.body_jntnum[g.bodyid[0]] == 0 for g in walls)
    a, b, c = mujoco.MjData(model), mujoco.MjData(model), mujoco.MjData(model)
    fa = MecanumFleet(model, _prefixes(model), "planar")
    fc = MecanumFleet(model, _prefixes(model), "planar")
    wheel_command = np.zeros((4, 4))
    rng = np.random.default_rng(0)
    dt = model.opt.timestep
    fastest = 0.0
    big = rng.normal(0, 2.0, (4, 3))
    for tick in range(60):
        # big twists held for 30 ticks (the speed limit scales them down, the ramp binds
        # until the wheels reach them), then a new small one every tick
        twists = big if tick < 30 else rng.normal(0, 0.3, (4, 3))
        reference = _reference_controls(fa, b, wheel_command, twists, dt, 4)
        for drive in fa.hold_twists(twists, dt, 4):
            wheel_command, ctrl_b = next(reference)
            fa.actuate(a, drive)
            fc.command_twists(c, twists, dt)
            np.testing.assert_allclose(a.ctrl, ctrl_b, rtol=0, atol=1e-12)
            np.testing.assert_allclose(a.ctrl, c.ctrl, rtol=0, atol=1e-12)
            b.ctrl[:] = ctrl_b
            for data in (a, b, c):
                mujoco.mj_step(model, data)
        np.testing.assert_allclose(fa.wheel_command, wheel_command, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fa.wheel_command, fc.wheel_command, rtol=0, atol=1e-12)
        fastest = max(fastest, np.abs(wheel_command).max())
    assert fastest == pytest.approx(16.0)  # the wheels reached the speed limit (16 rad/s)
    with pytest.raises(ValueError, match=r"expected \(4, 3\) twists, got \(3, 3\)"):
        fa.hold_twists(np.zeros((3, 3)), dt, 4)


def _prefixes(model) -> list[str]:
    names = [model.body(i).name for i in range(model.nbody)]
    return [name.removesuffix("base") for name in names if name.endswith("base")]
