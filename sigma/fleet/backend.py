"""The one contract between the fleet code and the robots (the Robotarium pattern): a clock,
`poses()` and `command(twists)`. `MujocoBackend` is the simulated side; the hardware bridge
implements the same protocol. The fleet code never knows which one it drives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np

from robots.mecanum.fleet import MecanumFleet
from robots.mecanum.params import RobotParams


@dataclass(frozen=True)
class PoseReading:
    """Per robot: x, y, yaw (world, z up), when it was measured, and whether it is valid."""

    xyyaw: np.ndarray
    """(n, 3)"""
    stamp: np.ndarray
    """(n,) seconds on the backend's clock"""
    valid: np.ndarray
    """(n,) bool"""


class Clock(Protocol):
    def now(self) -> float: ...


class Backend(Protocol):
    n_robots: int
    clock: Clock

    def poses(self) -> PoseReading: ...

    def command(self, twists: np.ndarray) -> None:
        """Body twists (n, 3): vx, vy, wz, held until the next command."""

    def advance(self, dt: float) -> None:
        """Let `dt` seconds pass (simulate them, or wait for them)."""

    def close(self) -> None: ...


class SimClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class MujocoBackend:
    """Robots of a compiled room scene (`scenes.build_room_scene`), simulated by MuJoCo."""

    def __init__(self, model: mujoco.MjModel, prefixes: list[str], fidelity: str,
                 params: RobotParams | None = None) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.fleet = MecanumFleet(model, prefixes, fidelity, params)
        self.n_robots = len(prefixes)
        self.clock = SimClock()
        self._twists = np.zeros((self.n_robots, 3))
        # Contacts: which robot each geom belongs to (-1: none), and which geoms are walls.
        names = [model.geom(i).name for i in range(model.ngeom)]
        self._geom_robot = np.full(model.ngeom, -1, dtype=np.int64)
        for r, pre in enumerate(prefixes):
            for g, name in enumerate(names):
                if name.startswith(pre):
                    self._geom_robot[g] = r
        self._geom_wall = np.array([n.startswith(("wall_", "outer_")) for n in names])
        self._touching_pairs: set[tuple[int, int]] = set()
        self._touching_walls: set[int] = set()
        self.robot_robot_contacts = 0
        self.robot_wall_contacts = 0
        self.contact_events: list[tuple[float, str, int, int]] = []
        mujoco.mj_forward(model, self.data)

    def poses(self) -> PoseReading:
        xyyaw = self.fleet.poses(self.data)
        n = self.n_robots
        return PoseReading(xyyaw, np.full(n, self.clock.now()), np.ones(n, dtype=bool))

    def command(self, twists: np.ndarray) -> None:
        self._twists = np.asarray(twists, dtype=np.float64).reshape(self.n_robots, 3)

    def wheel_speeds(self) -> np.ndarray:
        return self.fleet.wheel_command.copy()

    def measured_twists(self) -> np.ndarray:
        """(n, 3) body-frame twists the robots actually have."""
        return self.fleet.twists(self.data)

    def traffic(self) -> list[tuple[float, str, str]]:
        """Messages a backend exchanged with its robots, for the log: none in simulation."""
        return []

    def advance(self, dt: float) -> None:
        m, d = self.model, self.data
        steps = max(1, round(dt / m.opt.timestep))
        for _ in range(steps):
            self.fleet.command_twists(d, self._twists, m.opt.timestep)
            mujoco.mj_step(m, d)
            self.clock.t += m.opt.timestep
            self._count_contacts()

    def _count_contacts(self) -> None:
        d = self.data
        if d.ncon:
            geoms = d.contact.geom[: d.ncon]
            robots = self._geom_robot[geoms]
            both = (robots[:, 0] >= 0) & (robots[:, 1] >= 0) & (robots[:, 0] != robots[:, 1])
            pairs = {tuple(sorted(p)) for p in robots[both].tolist()}
            wall = (robots >= 0) & self._geom_wall[geoms[:, ::-1]]
            walls = set(robots[wall].tolist())
        else:
            pairs, walls = set(), set()
        for a, b in pairs - self._touching_pairs:
            self.robot_robot_contacts += 1
            self.contact_events.append((self.clock.now(), "robot-robot", a, b))
        for r in walls - self._touching_walls:
            self.robot_wall_contacts += 1
            self.contact_events.append((self.clock.now(), "robot-wall", r, -1))
        self._touching_pairs, self._touching_walls = pairs, walls

    def stop(self) -> None:
        self._twists[:] = 0.0
        self.fleet.stop(self.data)

    def estop(self) -> None:
        self.stop()

    def close(self) -> None:
        pass
