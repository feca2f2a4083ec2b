"""The one contract between the fleet code and the robots (the Robotarium pattern, with the
Crazyswarm2 way of picking a backend by name): a clock, `poses()`, `command(twists)` and what
the loop logs and summarizes. `MujocoBackend` is the simulated side; the hardware bridge
(`hw_bridge.backend.HardwareBackend`, a layer above this package) implements the same
protocol. The fleet code never knows which one it drives.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Protocol

import mujoco
import numpy as np

from robots.mecanum.fleet import MecanumFleet
from robots.mecanum.params import RobotParams
from scenes import build_room_scene

from .safety import SafetyLimits
from .tracker import EnvelopeLimits

if TYPE_CHECKING:
    from sigma.grid import Instance

    from .scenario import Scenario


@dataclass(frozen=True)
class PoseReading:
    """Per robot: x, y, yaw (world, z up), when it was measured, and whether it is valid."""

    xyyaw: np.ndarray
    """(n, 3)"""
    stamp: np.ndarray
    """(n,) seconds on the backend's clock"""
    valid: np.ndarray
    """(n,) bool"""


class Contact(NamedTuple):
    """Two robots (or a robot and a wall: `other` -1) that came into contact."""

    t: float
    kind: str
    """'robot-robot', 'robot-wall', or how a backend measured it ('robot-robot (poses)')."""
    robot: int
    other: int


@dataclass(frozen=True)
class DriveTuning:
    """How the fleet drives a backend's robots where real and simulated robots differ: the
    backend says, the loop applies it (the loop never asks which backend it has). The
    defaults are simulated robots'; `hw_bridge.backend.HardwareBackend.TUNING` is real ones'."""

    footprint_margin: float = 0.0
    """m added a side to the spacing rule's footprint margin (`sigma.fleet.spacing`): where
    poses come late and stops overshoot, a robot is released later and waited for further
    back."""
    turn_speed: float | None = None
    """m/s through a turn; None: the envelope's own (`EnvelopeLimits.turn_speed`)."""
    brake_share: float = EnvelopeLimits.BRAKE_SHARE
    """Share of the acceleration limit the envelope plans braking with."""
    stops_measured: bool = True
    """The robots' emergency stop was measured (`python -m robots.mecanum.braking`): a
    follower counts on it. False: a follower counts on the envelope's planned braking only."""
    real_time: bool = False
    """The robots run on the wall clock: the log is written in short batches, so that a live
    viewer sees them at most `REALTIME_BATCH_S` late."""


SIMULATED = DriveTuning()


class Clock(Protocol):
    epoch_ns: int
    """Wall-clock time (epoch nanoseconds) at which `now()` was 0: where the log's times start."""

    def now(self) -> float: ...


class Backend(Protocol):
    """Everything the fleet loop (`sigma.fleet.run_fleet`) asks of the robots, and nothing it
    asks elsewhere: the loop never knows which backend it drives. `sigma.fleet_sim` picks one
    by name (`--backend mujoco | hardware`) and hands `run_fleet` its factory."""

    name: str
    """'mujoco', 'hardware': the summary's and the log's backend."""
    fidelity: str | None
    """The simulated robots' fidelity ('planar', 'wheels'); None for real robots."""
    n_robots: int
    clock: Clock
    safety_limits: SafetyLimits
    """The limits the run's safety layer applies; a geofence of None becomes the map's bounds
    widened by `geofence_margin`."""
    geofence_margin: float
    pose_latency_s: float
    """s a pose is old when `poses()` returns it: part of the spacing rule's reaction time
    (`sigma.fleet.spacing`); 0 in simulation."""
    tuning: DriveTuning
    """What differs in how the fleet drives these robots (`SIMULATED` for MuJoCo's)."""
    robot_robot_contacts: int
    robot_wall_contacts: int | None
    """None where a backend cannot measure it (real robots: poses only)."""

    def start(self, starts_xy: np.ndarray) -> str | None:
        """Get ready to drive (connect, check every robot stands on its start); a line for the
        user, or None."""

    def poses(self) -> PoseReading: ...

    def command(self, twists: np.ndarray) -> None:
        """Body twists (n, 3): vx, vy, wz, held until the next command."""

    def advance(self, dt: float) -> None:
        """Let `dt` seconds pass (simulate them, or wait for them)."""

    def halt(self, robots: np.ndarray) -> None:
        """Stop the robots of the (n,) mask as hard as they can, now (an injected fault: a
        robot's own emergency stop); the next `command` drives them again."""

    def measured_twists(self) -> np.ndarray:
        """(n, 3) body-frame twists the robots have."""

    def wheel_speeds(self) -> np.ndarray:
        """(n, 4) wheel speeds the robots run (rad/s)."""

    def traffic(self) -> list[tuple[float, str, dict]]:
        """Messages exchanged with the robots since the last call, for the log: (t, topic,
        fields of the topic's message, `Recorder.traffic`)."""

    def take_contacts(self) -> list[Contact]:
        """Contacts that began since the last call."""

    def stop(self) -> None:
        """Zero twist to every robot now."""

    def estop(self) -> None:
        """Stop every robot by the strongest means the backend has."""

    def scene(self) -> tuple[mujoco.MjModel, mujoco.MjData] | None:
        """The simulation to render video from; None where there is none (real robots)."""

    def metadata(self) -> dict[str, str]:
        """What the run log's metadata records of the backend."""

    def stats(self) -> dict:
        """Backend-specific entries of the run's summary (say, link counters)."""

    def alarm(self) -> str:
        """Why the run must stop now, as the backend sees it ('' for nothing): a tracking
        stream it no longer trusts, say. The safety layer then e-stops every robot with this
        reason (on the console, in the log and the summary)."""

    def report(self) -> list[str]:
        """Lines the run's printed summary adds for this backend (say, what the link carried):
        `describe` prints them under the summary's `backend_report`; [] for none."""

    def close(self) -> None: ...


BackendFactory = Callable[["Instance", "Scenario", RobotParams], Backend]
"""Builds a run's backend once the instance is known: (instance, scenario, robot params)."""


class SimClock:
    """Simulated seconds; the run's log puts them after the wall-clock time it started."""

    def __init__(self) -> None:
        self.t = 0.0
        self.epoch_ns = time.time_ns()

    def now(self) -> float:
        return self.t


class MujocoBackend:
    """Robots of a compiled room scene (`scenes.build_room_scene`), simulated by MuJoCo."""

    name = "mujoco"
    GEOFENCE_MARGIN = 0.3
    """Metres around the map a simulated robot may be before the safety layer e-stops it."""

    def __init__(self, model: mujoco.MjModel, prefixes: list[str], fidelity: str,
                 params: RobotParams | None = None) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.fleet = MecanumFleet(model, prefixes, fidelity, params)
        self.fidelity = fidelity
        self.n_robots = len(prefixes)
        self.clock = SimClock()
        self._steps = 0
        rate = 1.0 / model.opt.timestep  # 200 for 5 ms: then exactly the integer
        self._steps_per_s = float(round(rate)) if abs(rate - round(rate)) < 1e-6 else rate
        self.safety_limits = SafetyLimits()
        self.geofence_margin = self.GEOFENCE_MARGIN
        self.pose_latency_s = 0.0
        self.tuning = SIMULATED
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
        self._contacts: list[Contact] = []
        self._actuate = self.fleet.actuator(self.data)
        mujoco.mj_forward(model, self.data)

    @classmethod
    def for_scenario(cls, inst: Instance, scenario: Scenario,
                     params: RobotParams) -> MujocoBackend:
        """The `BackendFactory` of simulated runs: the instance's room scene, its robots."""
        spec, info = build_room_scene(inst.map, inst.starts, inst.goals, scenario.fidelity,
                                      scenario.cell_size, params)
        return cls(spec.compile(), info.prefixes, scenario.fidelity, params)

    def start(self, starts_xy: np.ndarray) -> str | None:
        return None  # the scene puts every robot on its start

    def scene(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        return self.model, self.data

    def metadata(self) -> dict[str, str]:
        return {"kind": self.name, "fidelity": self.fidelity}

    def stats(self) -> dict:
        return {}

    def report(self) -> list[str]:
        return []

    def alarm(self) -> str:
        return ""

    def take_contacts(self) -> list[Contact]:
        out, self._contacts = self._contacts, []
        return out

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

    def traffic(self) -> list[tuple[float, str, dict]]:
        """Messages a backend exchanged with its robots, for the log: none in simulation."""
        return []

    def advance(self, dt: float) -> None:
        m, d = self.model, self.data
        steps = max(1, round(dt / m.opt.timestep))
        # The commands of every physics step of the tick at once (the wheels' ramp); each
        # step only turns its command to the robot's heading.
        drives = self.fleet.hold_twists(self._twists, m.opt.timestep, steps)
        actuate, step, first = self._actuate, mujoco.mj_step, self._steps
        for k in range(steps):
            actuate(drives[k])
            step(m, d)
            if d.ncon or self._touching_pairs or self._touching_walls:
                self._count_contacts((first + k + 1) / self._steps_per_s)
        # steps counted, time derived: a sum of timesteps drifts (20.140000000000278 s after
        # 4028 steps of 5 ms), a quotient of integers is the nearest double
        self._steps = first + steps
        self.clock.t = self._steps / self._steps_per_s

    def _count_contacts(self, t: float) -> None:
        """The contacts of the step that ended at `t` (called where some geoms touch now or
        touched after the step before: the usual step, nobody touching, skips it)."""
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
            self._contacts.append(Contact(t, "robot-robot", a, b))
        for r in walls - self._touching_walls:
            self.robot_wall_contacts += 1
            self._contacts.append(Contact(t, "robot-wall", r, -1))
        self._touching_pairs, self._touching_walls = pairs, walls

    def halt(self, robots: np.ndarray) -> None:
        robots = np.asarray(robots, dtype=bool)
        self._twists[robots] = 0.0
        self.fleet.stop(self.data, robots)

    def stop(self) -> None:
        self._twists[:] = 0.0
        self.fleet.stop(self.data)

    def estop(self) -> None:
        self.stop()

    def close(self) -> None:
        pass
