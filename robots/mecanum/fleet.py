"""Many mecanum robots in one compiled model, driven and read as arrays (one row per robot).

The one interface of both fidelity levels: `poses(data)` -> (n, 3) x, y, yaw in the world,
`command_wheels(data, wheels, dt)` and `command_twists(data, twists, dt)`. Wheel commands go
through the same limits either way: the motor's speed limit (uniform scaling) and its
acceleration limit; the `rollers` model then servoes its wheels, the `planar` model moves its
chassis as those wheel speeds would (forward kinematics, turned into the world frame).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import mujoco
import numpy as np
from numba import njit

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
        # What the compiled loops take: the wheel matrices, the joints and actuators as flat
        # int64 indices (any layout of the model's arrays).
        self._inverse = np.ascontiguousarray(kinematics._matrix(*self._geometry))
        self._forward = np.ascontiguousarray(kinematics._pinv(*self._geometry))
        self._act_index = np.ascontiguousarray(self.actuators, dtype=np.int64)
        if fidelity == "planar":
            self._qpos_index = np.ascontiguousarray(self._qpos, dtype=np.int64)
            self._yaw_index = np.ascontiguousarray(self._qpos[:, 2], dtype=np.int64)
            self._origin = np.ascontiguousarray(self._origin, dtype=np.float64)
            self._yaw0 = np.ascontiguousarray(self._yaw0, dtype=np.float64)

    def reset(self) -> None:
        self.wheel_command[:] = 0.0

    def poses(self, data: mujoco.MjData) -> np.ndarray:
        """(n, 3) world x, y, yaw of every robot's chassis."""
        if self.fidelity == "rollers":
            q = data.qpos[self._qpos[:, None] + np.arange(7)]
            yaw = np.arctan2(2 * (q[:, 3] * q[:, 6] + q[:, 4] * q[:, 5]),
                             1 - 2 * (q[:, 5] ** 2 + q[:, 6] ** 2))
            return np.column_stack((q[:, 0], q[:, 1], yaw))
        return _planar_poses(data.qpos, self._qpos_index, self._origin, self._yaw0)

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
        self.actuate(data, self._hold(np.asarray(wheels, dtype=np.float64), False, dt, 1)[0])
        return self.wheel_command

    def command_twists(self, data: mujoco.MjData, twists: np.ndarray, dt: float) -> np.ndarray:
        """Command (n, 3) body twists through the inverse kinematics and the wheel limits."""
        self.actuate(data, self.hold_twists(twists, dt, 1)[0])
        return self.wheel_command

    def hold_twists(self, twists: np.ndarray, dt: float, steps: int) -> np.ndarray:
        """(n, 3) body twists held over the next `steps` physics steps of `dt` seconds: what
        `actuate` takes at each of them, (steps, n, 4) wheel speeds (rollers) or (steps, n, 3)
        body velocities (planar), all at once. The same as `command_twists` step by step: the
        wheels ramp towards the twists' speeds at the acceleration limit."""
        return self._hold(np.asarray(twists, dtype=np.float64), True, dt, steps)

    def _hold(self, command: np.ndarray, twist: bool, dt: float, steps: int) -> np.ndarray:
        """`steps` steps' actuator inputs for (n, 3) twists or (n, 4) wheel speeds: the inverse
        kinematics (twists), the speed limit (the fastest wheel scaled to it, the others with
        it), the ramp at the acceleration limit from `wheel_command` (which ends at the last
        step's), the forward kinematics and efficiency (planar). One compiled loop."""
        if command.shape != (self.n, 3 if twist else 4):
            raise ValueError(f"expected ({self.n}, {3 if twist else 4}) "
                             f"{'twists' if twist else 'wheel speeds'}, got {command.shape}")
        m = self.params.motors
        out = np.empty((steps, self.n, 4 if self.fidelity == "rollers" else 3))
        _hold_ramp(np.ascontiguousarray(command), twist, self.wheel_command, self._inverse,
                   self._forward, self._efficiency, m.max_speed, m.max_acceleration * dt,
                   self.fidelity == "planar", out)
        return out

    def actuate(self, data: mujoco.MjData, drive: np.ndarray) -> None:
        """One step's commands from `hold_twists` to the actuators (planar: the body velocities
        turned into the world at each robot's heading now, in one compiled loop)."""
        self.actuator(data)(drive)

    def actuator(self, data: mujoco.MjData) -> Callable[[np.ndarray], None]:
        """`actuate` bound to `data`: one step's commands in a single call (the simulator's
        inner loop; `data`'s arrays are views of its buffers, looked up here once)."""
        ctrl = data.ctrl
        if self.fidelity == "rollers":
            actuators = self.actuators

            def wheels(drive: np.ndarray) -> None:
                ctrl[actuators] = drive
            return wheels
        return functools.partial(_turn_to_world, data.qpos, self._yaw_index, self._yaw0, ctrl,
                                 self._act_index)

    def stop(self, data: mujoco.MjData, robots: np.ndarray | None = None) -> None:
        """Zero command at once (e-stop: the acceleration limit does not apply), to every
        robot or to those of the (n,) mask `robots`."""
        rows = slice(None) if robots is None else np.asarray(robots, dtype=bool)
        self.wheel_command[rows] = 0.0
        data.ctrl[self.actuators[rows]] = 0.0


@njit(cache=True)
def _hold_ramp(command, twist, wheel_command, inverse, forward, efficiency, max_speed,
               accel_step, planar, out):
    """`MecanumFleet._hold`'s loop, per robot: wheels (from the twist through `inverse`,
    scaled to the speed limit), again scaled as a whole to the limit (a no-op for a twist's,
    which already are), then per step k = 1.. the wheel command moved towards them by at most
    `accel_step * k` from `wheel_command`; `out[k - 1]` the wheels (rollers) or the body
    velocities they make, `forward` times efficiency (planar)."""
    n, steps = command.shape[0], out.shape[0]
    wheels, start = np.empty(4), np.empty(4)
    for i in range(n):
        for j in range(4):
            if twist:
                wheels[j] = (command[i, 0] * inverse[j, 0] + command[i, 1] * inverse[j, 1]
                             + command[i, 2] * inverse[j, 2])
            else:
                wheels[j] = command[i, j]
        for _ in range(2 if twist else 1):  # the twist's scaling, then the ramp's
            peak = 0.0
            for j in range(4):
                peak = max(peak, abs(wheels[j]))
            scale = min(1.0, max_speed / max(peak, 1e-12))
            for j in range(4):
                wheels[j] = wheels[j] * scale
        start[:] = wheel_command[i]
        for k in range(steps):
            bound = accel_step * (k + 1)
            for j in range(4):
                wheel_command[i, j] = start[j] + min(max(wheels[j] - start[j], -bound), bound)
            if planar:
                for a in range(3):
                    out[k, i, a] = (forward[a, 0] * wheel_command[i, 0]
                                    + forward[a, 1] * wheel_command[i, 1]
                                    + forward[a, 2] * wheel_command[i, 2]
                                    + forward[a, 3] * wheel_command[i, 3]) * efficiency[a]
            else:
                for j in range(4):
                    out[k, i, j] = wheel_command[i, j]


@njit(cache=True)
def _turn_to_world(qpos, yaw_index, yaw0, ctrl, act_index, drive):
    """Planar `actuate`: each robot's body velocities (vx, vy, wz) turned into the world at
    its heading (`yaw0` plus its yaw joint) into its drive actuators' controls."""
    for i in range(drive.shape[0]):
        yaw = yaw0[i] + qpos[yaw_index[i]]
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy = drive[i, 0], drive[i, 1]
        ctrl[act_index[i, 0]] = c * vx - s * vy
        ctrl[act_index[i, 1]] = s * vx + c * vy
        ctrl[act_index[i, 2]] = drive[i, 2]


@njit(cache=True)
def _planar_poses(qpos, qpos_index, origin, yaw0):
    """(n, 3) world x, y, yaw of planar robots: where each was placed plus its joints."""
    n = qpos_index.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        out[i, 0] = origin[i, 0] + qpos[qpos_index[i, 0]]
        out[i, 1] = origin[i, 1] + qpos[qpos_index[i, 1]]
        out[i, 2] = yaw0[i] + qpos[qpos_index[i, 2]]
    return out
