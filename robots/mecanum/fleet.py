"""Many mecanum robots in one compiled model, driven and read as arrays (one row per robot).

The one interface of both fidelity levels: `poses(data)` -> (n, 3) x, y, yaw in the world,
`command_wheels(data, wheels, dt)` and `command_twists(data, twists, dt)`. Wheel commands go
through the same limits either way: the motor's speed limit (uniform scaling) and its
acceleration limit; the `rollers` model then servoes its wheels, the `planar` model moves its
chassis as those wheel speeds would (forward kinematics, turned into the world frame).
"""

from __future__ import annotations

import mujoco
import numpy as np

from . import kinematics
from .params import RobotParams

WHEEL_ACTUATORS = tuple(f"wheel_{w}" for w in kinematics.WHEELS)


class MecanumFleet:
    def __init__(self, model: mujoco.MjModel, prefixes: list[str], fidelity: str,
                 params: RobotParams | None = None) -> None:
        self.model = model
        self.prefixes = list(prefixes)
        self.fidelity = fidelity
        self.params = p = params or RobotParams.load()
        self.n = len(self.prefixes)
        self._geometry = (p.wheels.radius, p.wheels.base_x, p.wheels.base_y)

        def act(name: str) -> int:
            idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if idx < 0:
                raise ValueError(f"model has no actuator {name!r} (fidelity {fidelity!r}?)")
            return idx

        def joint(name: str) -> int:
            idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if idx < 0:
                raise ValueError(f"model has no joint {name!r} (fidelity {fidelity!r}?)")
            return idx

        self.base_bodies = np.array([
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{pre}base") for pre in prefixes])
        if np.any(self.base_bodies < 0):
            raise ValueError(f"model lacks a base body for some of {prefixes}")
        if fidelity == "rollers":
            self.actuators = np.array([[act(f"{pre}{a}") for a in WHEEL_ACTUATORS]
                                       for pre in prefixes])
            root = np.array([joint(f"{pre}root") for pre in prefixes])
            self._qpos = model.jnt_qposadr[root]
            self._qvel = model.jnt_dofadr[root]
        elif fidelity == "planar":
            self.actuators = np.array([[act(f"{pre}drive_{a}") for a in ("x", "y", "yaw")]
                                       for pre in prefixes])
            joints = np.array([[joint(f"{pre}base_{a}") for a in ("x", "y", "yaw")]
                               for pre in prefixes])
            self._qpos = model.jnt_qposadr[joints]
            self._qvel = model.jnt_dofadr[joints]
            # Slide joints measure displacement from where the body was placed.
            self._origin = model.body_pos[self.base_bodies, :2].copy()
            quat = model.body_quat[self.base_bodies]
            self._yaw0 = np.arctan2(2 * (quat[:, 0] * quat[:, 3] + quat[:, 1] * quat[:, 2]),
                                    1 - 2 * (quat[:, 2] ** 2 + quat[:, 3] ** 2))
        else:
            raise ValueError(f"fidelity must be 'rollers' or 'planar', got {fidelity!r}")
        self.wheel_command = np.zeros((self.n, 4))
        # The planar level moves as the rollers model does, slip included (calibrated).
        self._efficiency = np.array([p.planar.efficiency_x, p.planar.efficiency_y,
                                     p.planar.efficiency_yaw])

    def reset(self) -> None:
        self.wheel_command[:] = 0.0

    def poses(self, data: mujoco.MjData) -> np.ndarray:
        """(n, 3) world x, y, yaw of every robot's chassis."""
        if self.fidelity == "rollers":
            q = data.qpos[self._qpos[:, None] + np.arange(7)]
            yaw = np.arctan2(2 * (q[:, 3] * q[:, 6] + q[:, 4] * q[:, 5]),
                             1 - 2 * (q[:, 5] ** 2 + q[:, 6] ** 2))
            return np.column_stack((q[:, 0], q[:, 1], yaw))
        q = data.qpos[self._qpos]
        return np.column_stack((self._origin + q[:, :2], self._yaw0 + q[:, 2]))

    def place(self, data: mujoco.MjData, xyyaw: np.ndarray) -> None:
        """Put every planar robot at the world pose (n, 3) x, y, yaw, at rest (re-rendering a
        recorded run: robots placed, not simulated); `mujoco.mj_forward` then updates the
        scene."""
        if self.fidelity != "planar":
            raise ValueError(f"place: planar robots only (this fleet is {self.fidelity!r})")
        xyyaw = np.asarray(xyyaw, dtype=np.float64).reshape(self.n, 3)
        data.qpos[self._qpos[:, 0]] = xyyaw[:, 0] - self._origin[:, 0]
        data.qpos[self._qpos[:, 1]] = xyyaw[:, 1] - self._origin[:, 1]
        data.qpos[self._qpos[:, 2]] = xyyaw[:, 2] - self._yaw0
        data.qvel[self._qvel] = 0.0

    def twists(self, data: mujoco.MjData) -> np.ndarray:
        """(n, 3) body-frame vx, vy, wz."""
        yaw = self.poses(data)[:, 2]
        if self.fidelity == "rollers":
            v = data.qvel[self._qvel[:, None] + np.arange(6)]
            world = np.column_stack((v[:, 0], v[:, 1], v[:, 5]))
        else:
            world = data.qvel[self._qvel]
        return kinematics.world_to_body(world, yaw)

    def command_wheels(self, data: mujoco.MjData, wheels: np.ndarray, dt: float) -> np.ndarray:
        """Command (n, 4) wheel speeds (rad/s) for the next `dt` seconds; returns what was
        applied after the speed and acceleration limits."""
        m = self.params.motors
        wheels = np.asarray(wheels, dtype=np.float64)
        peak = np.abs(wheels).max(axis=1, keepdims=True)
        wheels = wheels * np.minimum(1.0, m.max_speed / np.maximum(peak, 1e-12))
        step = m.max_acceleration * dt
        self.wheel_command = self.wheel_command + np.clip(wheels - self.wheel_command, -step, step)
        if self.fidelity == "rollers":
            data.ctrl[self.actuators] = self.wheel_command
        else:
            body = kinematics.forward(self.wheel_command, *self._geometry) * self._efficiency
            data.ctrl[self.actuators] = kinematics.body_to_world(body, self.poses(data)[:, 2])
        return self.wheel_command

    def command_twists(self, data: mujoco.MjData, twists: np.ndarray, dt: float) -> np.ndarray:
        """Command (n, 3) body twists through the inverse kinematics and the wheel limits."""
        wheels = kinematics.inverse(twists, *self._geometry, max_speed=self.params.motors.max_speed)
        return self.command_wheels(data, wheels, dt)

    def stop(self, data: mujoco.MjData, robots: np.ndarray | None = None) -> None:
        """Zero command at once (e-stop: the acceleration limit does not apply), to every
        robot or to those of the (n,) mask `robots`."""
        rows = slice(None) if robots is None else np.asarray(robots, dtype=bool)
        self.wheel_command[rows] = 0.0
        data.ctrl[self.actuators[rows]] = 0.0
