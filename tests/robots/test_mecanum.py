"""The mecanum robot: kinematics conventions, the rollers model's fidelity, the planar level
against it, the model's names, and its parameter file."""

import mujoco
import numpy as np
import pytest

from robots.mecanum import kinematics as K
from robots.mecanum.controller import PoseController, wrap_angle
from robots.mecanum.fleet import MecanumFleet
from robots.mecanum.model import build_robot, standalone_scene
from robots.mecanum.params import RobotParams

P = RobotParams.load()
GEOM = (P.wheels.radius, P.wheels.base_x, P.wheels.base_y)


def test_inverse_kinematics_signs():
    fwd = K.inverse(np.array([0.3, 0, 0]), *GEOM)
    assert np.allclose(fwd, 0.3 / P.wheels.radius)  # all wheels roll forward
    left = K.inverse(np.array([0, 0.3, 0]), *GEOM)
    assert np.sign(left).tolist() == [-1, 1, 1, -1]  # fl back, fr fwd, rl fwd, rr back
    ccw = K.inverse(np.array([0, 0, 1.0]), *GEOM)
    assert np.sign(ccw).tolist() == [-1, 1, -1, 1]  # left side back, right side forward


def test_forward_inverts_inverse_and_speed_limit_scales_uniformly():
    rng = np.random.default_rng(0)
    twists = rng.normal(size=(50, 3)) * [0.3, 0.3, 1.0]
    np.testing.assert_allclose(K.forward(K.inverse(twists, *GEOM), *GEOM), twists, atol=1e-12)
    fast = np.array([[1.0, 0.5, 2.0]])
    limited = K.inverse(fast, *GEOM, max_speed=10.0)
    assert np.abs(limited).max() == pytest.approx(10.0)
    # Same direction of motion, just slower.
    back = K.forward(limited, *GEOM)
    np.testing.assert_allclose(back / np.linalg.norm(back), fast / np.linalg.norm(fast))


def test_body_world_frames():
    t = np.array([[1.0, 0.0, 0.2]])
    np.testing.assert_allclose(K.body_to_world(t, np.array([np.pi / 2])), [[0, 1, 0.2]],
                               atol=1e-12)
    np.testing.assert_allclose(K.world_to_body(K.body_to_world(t, np.array([0.7])),
                                               np.array([0.7])), t)


def test_standalone_scene_has_the_named_parts_and_loads_from_its_xml(tmp_path):
    spec = standalone_scene("rollers")
    spec.compile()
    path = tmp_path / "robot.xml"
    path.write_text(spec.to_xml())
    model = mujoco.MjModel.from_xml_path(str(path))
    assert [model.actuator(i).name for i in range(model.nu)] == [
        "wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr"]
    base = model.body("base")
    assert model.jnt_type[base.jntadr[0]] == mujoco.mjtJoint.mjJNT_FREE
    assert model.actuator_biastype[0] == mujoco.mjtBias.mjBIAS_AFFINE  # a velocity servo
    rollers = [model.body(i).name for i in range(model.nbody)
               if model.body(i).name.startswith("roller_")]
    assert len(rollers) == 4 * P.rollers.count and P.rollers.count >= 12
    dims = {"base_pos": 3, "base_quat": 4, "base_linvel": 3, "base_gyro": 3, "wheel_fl_vel": 1}
    for name, dim in dims.items():
        assert model.sensor(name).dim[0] == dim


def test_rolling_profile_has_no_gaps():
    # Adjacent rollers meet: the angle one roller covers on the floor exceeds 360 / count.
    d = P.wheels.radius - P.rollers.max_radius
    covered = 2 * np.arctan(P.rollers.half_length * np.sqrt(0.5) / d)
    assert covered >= 2 * np.pi / P.rollers.count


def run_twist(fidelity, twist, seconds=2.5):
    model = standalone_scene(fidelity).compile()
    data = mujoco.MjData(model)
    fleet = MecanumFleet(model, [""], fidelity)
    mujoco.mj_forward(model, data)
    dt = model.opt.timestep
    start = fleet.poses(data)[0].copy()
    speeds = []
    for i in range(int(seconds / dt)):
        fleet.command_twists(data, np.array([twist]), dt)
        mujoco.mj_step(model, data)
        if i * dt > 1.0:
            speeds.append(fleet.twists(data)[0])
    return np.mean(speeds, axis=0), fleet.poses(data)[0] - start


@pytest.mark.parametrize(("twist", "axis"), [((0.3, 0, 0), 0), ((0, 0.3, 0), 1),
                                             ((0, -0.3, 0), 1), ((0, 0, 1.5), 2)],
                         ids=["forward", "strafe-left", "strafe-right", "rotate"])
def test_rollers_reach_95_percent_of_commanded_speed(twist, axis):
    steady, _ = run_twist("rollers", twist)
    assert steady[axis] / twist[axis] >= 0.95, steady


@pytest.mark.parametrize("sign", [1, -1])
def test_a_strafe_of_0_6_m_drifts_under_1_cm_and_1_degree(sign):
    model = standalone_scene("rollers").compile()
    data = mujoco.MjData(model)
    fleet = MecanumFleet(model, [""], "rollers")
    mujoco.mj_forward(model, data)
    start = fleet.poses(data)[0].copy()
    for _ in range(int(4.0 / model.opt.timestep)):
        if abs(fleet.poses(data)[0, 1] - start[1]) >= 0.6:
            break
        fleet.command_twists(data, np.array([[0, sign * 0.3, 0]]), model.opt.timestep)
        mujoco.mj_step(model, data)
    moved = fleet.poses(data)[0] - start
    assert abs(moved[1]) >= 0.6
    assert abs(moved[0]) < 0.01 and abs(np.degrees(wrap_angle(moved[2]))) < 1.0, moved


def follow(fidelity, waypoints, tolerance=0.05, seconds=20.0):
    """Drive a 7-cell path with the pose controller, moving on to the next waypoint once within
    `tolerance` (passing through, as a cell tracker does). Returns (trajectory (T, 2) sampled
    every 10 ms, the step indices at which each waypoint was passed)."""
    model = standalone_scene(fidelity).compile()
    data = mujoco.MjData(model)
    fleet = MecanumFleet(model, [""], fidelity)
    ctrl = PoseController(P.controller, 1)
    mujoco.mj_forward(model, data)
    dt = model.opt.timestep
    every = round(0.01 / dt)
    trajectory, passed, k = [], [], 0
    for i in range(int(seconds / dt)):
        pose = fleet.poses(data)
        if i % every == 0:
            trajectory.append(pose[0, :2].copy())
        if k < len(waypoints) and np.linalg.norm(pose[0, :2] - waypoints[k, :2]) < tolerance:
            passed.append(len(trajectory) - 1)
            k += 1
        target = waypoints[min(k, len(waypoints) - 1)][None]
        fleet.command_twists(data, ctrl(pose, target, dt), dt)
        mujoco.mj_step(model, data)
    return np.array(trajectory), passed


def test_planar_level_follows_the_rollers_path_within_2_cm():
    cell = 0.3
    path = [(cell * i, 0.0) for i in range(1, 5)] + [(4 * cell, cell * j) for j in range(1, 4)]
    waypoints = np.array([(x, y, 0.0) for x, y in path])  # 7 cells, a 90 degree turn
    rollers, passed = follow("rollers", waypoints)
    planar, _ = follow("planar", waypoints)
    assert len(passed) == 7
    # Where each robot is at the moment the reference passes each waypoint, and at the end.
    at = passed + [len(rollers) - 1]
    gaps = np.linalg.norm(rollers[at] - planar[at], axis=1)
    assert gaps.max() < 0.02, gaps
    assert np.linalg.norm(rollers[-1] - waypoints[-1, :2]) < 0.01


def test_fleet_rejects_a_model_of_the_other_fidelity():
    model = standalone_scene("planar").compile()
    with pytest.raises(ValueError, match="no actuator 'wheel_fl'"):
        MecanumFleet(model, [""], "rollers")
    with pytest.raises(ValueError, match="fidelity must be one of"):
        build_robot("wheels")


def test_acceleration_limit_ramps_wheel_commands():
    model = standalone_scene("planar").compile()
    data = mujoco.MjData(model)
    fleet = MecanumFleet(model, [""], "planar")
    applied = fleet.command_wheels(data, np.full((1, 4), 10.0), 0.01)
    assert np.allclose(applied, P.motors.max_acceleration * 0.01)
    applied = fleet.command_wheels(data, np.full((1, 4), 100.0), 10.0)
    assert np.allclose(applied, P.motors.max_speed)


@pytest.mark.parametrize(("text", "message"), [
    ("chassis: {length: 1}\n", "missing section 'wheels'|section 'chassis'"),
    ("- a\n", "expected a mapping of robot parameter keys"),
])
def test_bad_parameter_files_are_reported(tmp_path, text, message):
    (tmp_path / "p.yaml").write_text(text)
    with pytest.raises(ValueError, match=message):
        RobotParams.load(tmp_path / "p.yaml")


def test_parameter_values_are_checked(tmp_path):
    text = (RobotParams.load.__globals__["DEFAULT_PARAMS"]).read_text()
    (tmp_path / "p.yaml").write_text(text.replace("mass: 1.2", "mass: -1.2"))
    with pytest.raises(ValueError, match="chassis.mass = -1.2"):
        RobotParams.load(tmp_path / "p.yaml")
    (tmp_path / "q.yaml").write_text(text.replace("mass: 1.2", "mass: 1.2\n  colour: 3"))
    with pytest.raises(ValueError, match=r"unknown keys \['colour'\]"):
        RobotParams.load(tmp_path / "q.yaml")


def test_planar_calibration_matches_the_rollers_model():
    measured = [run_twist("rollers", t)[0][k] / t[k]
                for k, t in enumerate([(0.3, 0, 0), (0, 0.3, 0), (0, 0, 1.5)])]
    calibrated = [P.planar.efficiency_x, P.planar.efficiency_y, P.planar.efficiency_yaw]
    np.testing.assert_allclose(measured, calibrated, atol=0.01)
    planar = [run_twist("planar", t)[0][k] / t[k]
              for k, t in enumerate([(0.3, 0, 0), (0, 0.3, 0), (0, 0, 1.5)])]
    np.testing.assert_allclose(planar, calibrated, atol=0.01)


def test_cli_writes_a_scene_that_loads_and_refuses_bad_paths(tmp_path, capsys):
    from robots.mecanum.__main__ import main

    assert main(["--fidelity", "planar", "--xml", str(tmp_path / "robot.xml")]) == 0
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "robot.xml"))
    out = capsys.readouterr().out
    assert f"{model.nu} actuators" in out and model.nu > 0
    (tmp_path / "p.yaml").write_text("- a\n")
    cases = [
        (["--xml", str(tmp_path / "no" / "r.xml")], "--xml", "does not exist"),
        (["--xml", str(tmp_path / "r.xml"), "--png", str(tmp_path)], "--png", "is a folder"),
        (["--xml", str(tmp_path / "r.xml"), "--params", str(tmp_path / "p.yaml")],
         "p.yaml", "expected a mapping"),
    ]
    for argv, *needles in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: "), err
        assert all(n in err[0] for n in needles), err[0]
    assert not (tmp_path / "r.xml").exists()
