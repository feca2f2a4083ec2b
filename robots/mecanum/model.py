"""The mecanum robot as an MjSpec, at two fidelity levels with one interface.

- `rollers`: the reference. The chassis `base` on a free joint; four wheels, each a hinge
  driven by a velocity servo (`wheel_fl`, `wheel_fr`, `wheel_rl`, `wheel_rr`, rad/s, positive
  rolls forward) and carrying passive rollers at 45 degrees whose barrel profile keeps the
  wheel round; the rollers alone touch the floor.
- `planar`: for whole fleets. The same chassis on slide-x, slide-y and hinge-yaw joints, whose
  velocity servos (`drive_x`, `drive_y`, `drive_yaw`) receive what the wheel speeds would do
  (`robots.mecanum.fleet` maps wheels to chassis through the same kinematics and limits).

Both collide with walls and other robots through the chassis box. Collision bits: the floor
meets rollers only; walls and chassis meet chassis.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from .kinematics import WHEELS
from .params import RobotParams

FIDELITIES = ("rollers", "planar")

# contype / conaffinity bits.
FLOOR_CONTYPE, FLOOR_CONAFFINITY = 1, 2
WALL_CONTYPE, WALL_CONAFFINITY = 1, 4
CHASSIS_CONTYPE, CHASSIS_CONAFFINITY = 4, 4
ROLLER_CONTYPE, ROLLER_CONAFFINITY = 2, 0

_SIDE = {"fl": (1, 1), "fr": (1, -1), "rl": (-1, 1), "rr": (-1, -1)}
# Tilt of each wheel's rollers toward the wheel axis, so that the floor rollers sit at +45 deg
# (fl, rr) or -45 deg (fr, rl) from the forward axis: the X of robots.mecanum.kinematics.
_TILT = {"fl": -1.0, "fr": 1.0, "rl": 1.0, "rr": -1.0}


def roller_profile(params: RobotParams, s: np.ndarray) -> np.ndarray:
    """Radius of a roller at positions `s` along its axis such that the roller's outer edge
    lies exactly on the wheel's radius R: the round rolling profile of a mecanum wheel."""
    r, ro = params.wheels.radius, params.rollers
    d = r - ro.max_radius
    theta = np.linspace(-np.pi, np.pi, 721)

    def envelope(si: float, rho: float) -> float:
        # Farthest point from the wheel axis of the roller's cross-section at si (axis at 45
        # deg between the rim tangent and the wheel axis).
        x = si / np.sqrt(2.0) - rho * np.sin(theta) / np.sqrt(2.0)
        z = d + rho * np.cos(theta)
        return float(np.sqrt(x * x + z * z).max())

    out = np.empty_like(s, dtype=np.float64)
    for k, si in enumerate(s):  # a few dozen bisections, once per model build
        lo, hi = 0.0, ro.max_radius * 1.5
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if envelope(si, mid) < r else (lo, mid)
        out[k] = lo
    return out


@functools.lru_cache(maxsize=8)
def roller_mesh(params: RobotParams, rings: int = 15, sides: int = 32) -> np.ndarray:
    """Vertices of one roller, axis along its local z: a barrel with the exact profile of
    `roller_profile`, fine enough (32 sides) that its facets do not make the wheel bump."""
    ro = params.rollers
    s = np.linspace(-ro.half_length, ro.half_length, rings)
    rho = roller_profile(params, s)
    theta = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.stack([np.cos(theta), np.sin(theta)], -1)  # (sides, 2)
    pts = np.concatenate([rho[:, None, None] * ring[None], np.broadcast_to(
        s[:, None, None], (rings, sides, 1))], -1)
    out = pts.reshape(-1, 3)
    out.setflags(write=False)  # cached and shared by every robot built with these params
    return out


def build_robot(fidelity: str = "rollers", params: RobotParams | None = None,
                rgba: tuple[float, float, float, float] = (0.15, 0.45, 0.85, 1.0),
                sensors: bool = True) -> mujoco.MjSpec:
    """The robot alone: a spec whose world holds the `base` body at the origin (wheel axles at
    z = wheel radius above z = 0). `sensors`: its IMU-like sensors and wheel encoders (MuJoCo
    computes them every step; a fleet, which reads its poses from the joints, goes without)."""
    if fidelity not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {FIDELITIES}, got {fidelity!r}")
    p = params or RobotParams.load()
    spec = mujoco.MjSpec()
    spec.modelname = f"mecanum_{fidelity}"
    spec.compiler.degree = False
    spec.option.timestep = (p.simulation.timestep_rollers if fidelity == "rollers"
                            else p.simulation.timestep_planar)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if fidelity == "rollers":
        # Rolling without creep: elliptic friction cones, stiff friction, and the noslip
        # post-solver, which removes the slip soft contacts would otherwise allow.
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10.0
        spec.option.noslip_iterations = 4

    main = spec.default
    chassis_cls = spec.add_default("chassis", main)
    chassis_cls.geom.contype, chassis_cls.geom.conaffinity = CHASSIS_CONTYPE, CHASSIS_CONAFFINITY
    chassis_cls.geom.rgba = list(rgba)
    visual_cls = spec.add_default("visual", main)
    visual_cls.geom.contype = visual_cls.geom.conaffinity = 0
    visual_cls.geom.group = 2
    visual_cls.geom.rgba = [0.12, 0.12, 0.12, 1.0]
    visual_cls.geom.mass = 0.0
    wheel_cls = spec.add_default("wheel", main)
    wheel_cls.joint.damping = [0.0005, 0, 0]
    wheel_cls.joint.armature = p.motors.reflected_inertia
    roller_cls = spec.add_default("roller", main)
    roller_cls.geom.contype, roller_cls.geom.conaffinity = ROLLER_CONTYPE, ROLLER_CONAFFINITY
    roller_cls.geom.friction = [p.contact.friction, 0.005, 0.0001]
    roller_cls.geom.condim = 3
    # Stiff contacts: each roller touches down for a few tens of ms and must spin up at once;
    # MuJoCo's default 20 ms contact time constant lets it slip for most of that time.
    roller_cls.geom.solref = [p.contact.timeconst, 1.0]
    roller_cls.geom.rgba = [0.25, 0.25, 0.25, 1.0]
    roller_cls.geom.mass = p.rollers.mass
    roller_cls.joint.damping = [p.rollers.damping, 0, 0]
    roller_cls.joint.armature = p.rollers.armature

    c, w = p.chassis, p.wheels
    base = spec.worldbody.add_body(name="base", pos=[0, 0, w.radius])
    if fidelity == "rollers":
        base.add_freejoint(name="root")
    else:
        base.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, name="base_x", axis=[1, 0, 0])
        base.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, name="base_y", axis=[0, 1, 0])
        base.add_joint(type=mujoco.mjtJoint.mjJNT_HINGE, name="base_yaw", axis=[0, 0, 1])
    box_z = c.clearance + c.height / 2 - w.radius
    # The collision box is the whole footprint (wheels included), hidden (group 3); what one
    # sees is a body between the wheels and a deck on top.
    base.add_geom(chassis_cls, name="chassis", type=mujoco.mjtGeom.mjGEOM_BOX,
                  size=[c.length / 2, c.width / 2, c.height / 2], pos=[0, 0, box_z],
                  mass=c.mass, group=3, rgba=[*rgba[:3], 0.0])
    inner = w.base_y - w.width / 2 - 0.004
    base.add_geom(visual_cls, name="body", type=mujoco.mjtGeom.mjGEOM_BOX,
                  size=[c.length / 2 - 0.01, inner, c.height / 2 - 0.004], pos=[0, 0, box_z],
                  rgba=list(rgba))
    deck_z = box_z + c.height / 2 - 0.002
    base.add_geom(visual_cls, name="deck", type=mujoco.mjtGeom.mjGEOM_BOX,
                  size=[c.length / 2, c.width / 2, 0.002], pos=[0, 0, deck_z],
                  rgba=[rgba[0] * 0.8, rgba[1] * 0.8, rgba[2] * 0.8, 1.0])
    # A nose so the heading reads in pictures and video.
    base.add_geom(visual_cls, name="nose", type=mujoco.mjtGeom.mjGEOM_BOX,
                  size=[0.015, 0.03, 0.003], pos=[c.length / 2 - 0.02, 0, deck_z + 0.003],
                  rgba=[0.95, 0.95, 0.95, 1])
    base.add_site(name="imu", pos=[0, 0, box_z])

    if fidelity == "rollers":
        spec.add_mesh(name="roller", uservert=roller_mesh(p).ravel().tolist())
    for wheel in WHEELS:
        sx, sy = _SIDE[wheel]
        pos = [sx * w.base_x, sy * w.base_y, 0.0]
        if fidelity == "planar":
            base.add_geom(visual_cls, name=f"wheel_{wheel}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                          size=[w.radius, w.width / 2, 0], pos=pos,
                          quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0])
            continue
        body = base.add_body(name=f"wheel_{wheel}", pos=pos)
        body.add_joint(wheel_cls, name=f"wheel_{wheel}", type=mujoco.mjtJoint.mjJNT_HINGE,
                       axis=[0, 1, 0])
        body.add_geom(visual_cls, name=f"hub_{wheel}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                      size=[w.radius * 0.55, w.width / 2, 0], mass=w.hub_mass,
                      quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0],
                      rgba=[0.7, 0.7, 0.72, 1])
        body.inertia = [0, 0, 0]
        _add_rollers(spec, body, wheel, p, roller_cls)

    for wheel in WHEELS if fidelity == "rollers" else ():
        act = spec.add_actuator(name=f"wheel_{wheel}", target=f"wheel_{wheel}",
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=p.motors.velocity_gain)
        act.ctrlrange = [-p.motors.max_speed, p.motors.max_speed]
        act.ctrllimited = True
        act.forcerange = [-p.motors.max_torque, p.motors.max_torque]
        act.forcelimited = True
        if sensors:
            spec.add_sensor(name=f"wheel_{wheel}_vel", type=mujoco.mjtSensor.mjSENS_JOINTVEL,
                            objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=f"wheel_{wheel}")
    if fidelity == "planar":
        for axis, joint, limit in (("x", "base_x", p.planar.max_force),
                                   ("y", "base_y", p.planar.max_force),
                                   ("yaw", "base_yaw", p.planar.max_torque)):
            act = spec.add_actuator(name=f"drive_{axis}", target=joint,
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_velocity(kv=p.planar.velocity_gain * (c.mass if axis != "yaw" else 0.01))
            act.forcerange = [-limit, limit]
            act.forcelimited = True
    for name, sensor_type in () if not sensors else (
                             ("base_pos", mujoco.mjtSensor.mjSENS_FRAMEPOS),
                              ("base_quat", mujoco.mjtSensor.mjSENS_FRAMEQUAT),
                              ("base_linvel", mujoco.mjtSensor.mjSENS_VELOCIMETER),
                              ("base_gyro", mujoco.mjtSensor.mjSENS_GYRO)):
        spec.add_sensor(name=name, type=sensor_type, objtype=mujoco.mjtObj.mjOBJ_SITE,
                        objname="imu")
    return spec


def _add_rollers(spec: mujoco.MjSpec, wheel_body, wheel: str, p: RobotParams, roller_cls) -> None:
    d = p.wheels.radius - p.rollers.max_radius
    tilt = _TILT[wheel]
    for k in range(p.rollers.count):
        phi = 2 * np.pi * k / p.rollers.count
        radial = np.array([np.sin(phi), 0.0, -np.cos(phi)])  # k = 0 points at the floor
        tangent = np.array([np.cos(phi), 0.0, np.sin(phi)])
        axis = (tangent + tilt * np.array([0.0, 1.0, 0.0])) / np.sqrt(2.0)
        quat = np.zeros(4)
        mujoco.mju_quatZ2Vec(quat, axis)
        roller = wheel_body.add_body(name=f"roller_{wheel}_{k:02d}", pos=(d * radial).tolist(),
                                     quat=quat.tolist())
        roller.add_joint(roller_cls, name=f"roller_{wheel}_{k:02d}",
                         type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
        roller.add_geom(roller_cls, name=f"roller_{wheel}_{k:02d}",
                        type=mujoco.mjtGeom.mjGEOM_MESH, meshname="roller")


def standalone_scene(fidelity: str = "rollers", params: RobotParams | None = None) -> mujoco.MjSpec:
    """The robot on a floor, with a light: loads and simulates on its own."""
    spec = build_robot(fidelity, params)
    spec.modelname = f"mecanum_{fidelity}_scene"
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05],
                            contype=FLOOR_CONTYPE, conaffinity=FLOOR_CONAFFINITY,
                            rgba=[0.85, 0.85, 0.82, 1],
                            friction=[(params or RobotParams.load()).contact.friction, 0.005,
                                      0.0001])
    spec.worldbody.add_light(name="sun", pos=[0, 0, 3], dir=[0.3, 0.2, -1],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.visual.map.znear = 0.02
    spec.visual.quality.shadowsize = 4096
    spec.worldbody.add_camera(name="overview", pos=[0.32, -0.30, 0.16],
                              xyaxes=[0.68, 0.73, 0, -0.25, 0.23, 0.94], fovy=40)
    return spec
