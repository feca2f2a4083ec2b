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
        # Planar robots' yaw joints and drive actuators, where they lie evenly in the model's
        # arrays (a scene of robots alone does): read and written as views, every step.
        self._yaw_slice = self._ctrl_slice = None
        if fidelity == "planar":
            self._yaw_slice = _even(self._qpos[:, 2])
            start = int(self.actuators[0, 0])
            if np.array_equal(self.actuators.ravel(), np.arange(start, start + 3 * self.n)):
                self._ctrl_slice = slice(start, start + 3 * self.n)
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
        self.actuate(data, self._drive(self._ramp(np.asarray(wheels, dtype=np.float64), dt, 1)[0]))
        return self.wheel_command

    def command_twists(self, data: mujoco.MjData, twists: np.ndarray, dt: float) -> np.ndarray:
        """Command (n, 3) body twists through the inverse kinematics and the wheel limits."""
        wheels = kinematics.inverse(twists, *self._geometry, max_speed=self.params.motors.max_speed)
        return self.command_wheels(data, wheels, dt)

    def hold_twists(self, twists: np.ndarray, dt: float, steps: int) -> np.ndarray:
        """(n, 3) body twists held over the next `steps` physics steps of `dt` seconds: what
        `actuate` takes at each of them, (steps, n, 4) wheel speeds (rollers) or (steps, n, 3)
        body velocities (planar), all at once. The same as `command_twists` step by step: the
        wheels ramp towards the twists' speeds at the acceleration limit."""
        wheels = kinematics.inverse(twists, *self._geometry, max_speed=self.params.motors.max_speed)
        return self._drive(self._ramp(wheels, dt, steps))

    def actuate(self, data: mujoco.MjData, drive: np.ndarray) -> None:
        """One step's commands from `hold_twists` to the actuators (planar: the body velocities
        turned into the world at each robot's heading now)."""
        if self.fidelity == "rollers":
            data.ctrl[self.actuators] = drive
            return
        yaw = self._yaw0 + (data.qpos[self._yaw_slice] if self._yaw_slice is not None
                            else data.qpos[self._qpos[:, 2]])
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy = drive[:, 0], drive[:, 1]
        if self._ctrl_slice is None:
            data.ctrl[self.actuators] = np.column_stack((c * vx - s * vy, s * vx + c * vy,
                                                         drive[:, 2]))
            return
        ctrl = data.ctrl[self._ctrl_slice].reshape(self.n, 3)  # a view: written in place
        np.subtract(c * vx, s * vy, out=ctrl[:, 0])
        np.add(s * vx, c * vy, out=ctrl[:, 1])
        ctrl[:, 2] = drive[:, 2]

    def _ramp(self, wheels: np.ndarray, dt: float, steps: int) -> np.ndarray:
        """(steps, n, 4): the wheel commands of the next `steps` steps of `dt` towards `wheels`
        (scaled down as a whole where a wheel is over the speed limit), each at most the
        acceleration limit from the one before; `wheel_command` ends at the last."""
        m = self.params.motors
        peak = np.abs(wheels).max(axis=1, keepdims=True)
        wheels = wheels * np.minimum(1.0, m.max_speed / np.maximum(peak, 1e-12))
        bound = (m.max_acceleration * dt) * np.arange(1, steps + 1, dtype=np.float64)
        bound = bound[:, None, None]
        ramp = self.wheel_command + np.clip(wheels - self.wheel_command, -bound, bound)
        self.wheel_command = ramp[-1].copy()
        return ramp

    def _drive(self, wheels: np.ndarray) -> np.ndarray:
        """What the actuators take for wheel speeds (..., n, 4), before the heading."""
        if self.fidelity == "rollers":
            return wheels
        return kinematics.forward(wheels, *self._geometry) * self._efficiency

    def stop(self, data: mujoco.MjData, robots: np.ndarray | None = None) -> None:
        """Zero command at once (e-stop: the acceleration limit does not apply), to every
        robot or to those of the (n,) mask `robots`."""
        rows = slice(None) if robots is None else np.asarray(robots, dtype=bool)
        self.wheel_command[rows] = 0.0
        data.ctrl[self.actuators[rows]] = 0.0


def _even(index: np.ndarray) -> slice | None:
    """`index` as a slice where its entries step evenly (None where they do not)."""
    index = np.asarray(index)
    if index.size < 2:
        return slice(int(index[0]), int(index[0]) + 1) if index.size else None
    step = int(index[1] - index[0])
    if step <= 0 or not np.array_equal(index, index[0] + step * np.arange(index.size)):
        return None
    return slice(int(index[0]), int(index[-1]) + 1, step)

