"""A fleet run's scenario: map, robots, planner, robot fidelity, limits, outputs. One validated
dataclass, from YAML (unknown keys rejected with the allowed ones named) or from CLI flags."""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sigma.device import check_device_spec
from sigma.grid import Instance, load_instances, room_map, sample_instance
from sigma.grid.formats import read_movingai_map
from sigma.yamlconf import build_strict, read_mapping

PLANNERS = ("sigma", "dhc", "lacam", "pibt")
FAULT_KEYS = {"kind", "robot", "start_s", "duration_s", "factor"}
BOUNDS = {"map_size": 1024, "robots": 4096, "control_hz": 1000.0, "log_hz": 1000.0,
          "state_hz": 1000.0, "video_hz": 120.0, "time_limit_s": 86400.0, "cell_size": 10.0,
          "max_plan_steps": 100_000, "plan_time_limit_s": 3600.0, "plan_candidates": 64}
"""The largest value of each key a scenario may ask for (a scenario file is input: a typo or a
hostile file must not make the run allocate without bound or never end)."""
SHIELDS = ("pibt", "none")
FIDELITIES = ("planar", "rollers")
TRACKINGS = ("envelope", "centre")
HANDOFFS = ("follow", "cell")
VIDEO_VIEWS = ("plan", "both")
"""What a video shows (`sigma.fleet.video`): the plan view, or it and MuJoCo's view."""
FAULT_KINDS = ("delay", "stop", "slip", "brake", "stall")


@dataclass(frozen=True)
class Scenario:
    map: str = "room"
    """'room' (generated, seeded), 'random', a MovingAI .map file, or a test-set / .scen file."""
    map_size: int = 16
    seed: int = 0
    robots: int = 6
    instance_index: int = 0
    """Which instance of a multi-instance file."""
    starts: tuple | None = None
    """Explicit start cells [[row, col], ...] (with goals), instead of sampling."""
    goals: tuple | None = None
    planner: str = "sigma"
    """sigma | dhc | lacam | pibt; sigma/dhc need a checkpoint (the shipped one by default)."""
    checkpoint: str | None = None
    """A policy checkpoint: the project's format or the SIGMA authors' published state_dicts."""
    device: str = "cpu"
    """Where a learned planner's network runs: cpu (default: a fleet's decisions are a few
    hundred agents a step), auto, cuda or cuda:N (`sigma.device`)."""
    shield: str = "pibt"
    """A learned planner's collision shield (`sigma.planners.Shield`): 'pibt' (PIBT with the
    policy's preferences: every step conflict-free, head-on standoffs resolved) or 'none'
    (the policy's greedy actions alone). Classical planners need none."""
    fallback: str = "lacam"
    """What the robots execute when a learned planner's grid rollout does not solve the
    instance: 'lacam' (LaCAM's plan, and the run says so) or 'none' (the rollout as it is)."""
    fidelity: str = "planar"
    cell_size: float = 0.3
    tracking: str = "envelope"
    """How robots drive their granted cells (`sigma.fleet.tracker`): 'envelope' (as fast as
    they can while able to stop inside them) or 'centre' (the stop-and-go tracker before it,
    for comparisons)."""
    handoff: str = "follow"
    """How a robot takes over a cell from the robot before it (`sigma.fleet.spacing`):
    'follow' (one behind the other on a line, at the follower's stopping distance; every other
    dependency whole-cell) or 'cell' (every dependency a whole-cell hand-off, the rule before
    safe-distance following, for comparisons; 'centre' tracking keeps only this one)."""
    control_hz: float = 50.0
    log_hz: float = 25.0
    """Rate of the robots' poses (/tf) in the log (BENCHMARKS.md, "Run log encoding": the
    control rate, 50 Hz, costs 1.5 times as much)."""
    state_hz: float = 5.0
    """Rate of the per-robot state channel (twists, speed, tracking error, wheel speeds,
    targets, held cells): what the layout's plots draw."""
    time_limit_s: float | None = None
    """Simulated seconds before the run stops; None: follows the plan (`time_limit_for`)."""
    plan_time_limit_s: float = 10.0
    max_plan_steps: int = 512
    plan_candidates: int = 6
    """LaCAM plans to choose from (seeds 0, 1, ...) wherever LaCAM plans for the fleet (the
    lacam planner, the fallback): the one whose execution bound under the run's hand-off rule
    is lowest (`sigma.fleet.planning.execution_bound`) is executed; 1: LaCAM's seed-0 plan alone."""
    faults: tuple = ()
    """[{kind: delay|stop|slip|brake|stall, robot: i, start_s: t, duration_s: d, factor: f}, ...]:
    a late start, a halt (braking at the acceleration limit), a slip to `factor` of the
    command, the hardest braking the robot has (an emergency stop of that robot alone), a
    stall (the robot stops as hard and stays put for `duration_s`, whatever it is told)."""
    video: bool = False
    video_hz: float = 10.0
    """Frames per second of the video (simulated time)."""
    video_view: str = "plan"
    """plan: the drawn plan view (robot numbers, paths, goals), a few ms a frame; both: with
    MuJoCo's perspective view beside it (software GL here: 20 to 35 ms a frame)."""

    def __post_init__(self) -> None:
        self._check_choices()
        self._check_numbers()
        self._check_cells()
        self._check_faults()

    def _check_choices(self) -> None:
        if not isinstance(self.seed, numbers.Integral) or isinstance(self.seed, bool) \
                or self.seed < 0:
            raise ValueError(f"seed = {self.seed!r}: must be an integer >= 0")
        if self.planner not in PLANNERS:
            raise ValueError(f"planner = {self.planner!r}: allowed {list(PLANNERS)}")
        if self.shield not in SHIELDS:
            raise ValueError(f"shield = {self.shield!r}: allowed {list(SHIELDS)}")
        if self.fallback not in ("lacam", "none"):
            raise ValueError(f"fallback = {self.fallback!r}: allowed ['lacam', 'none']")
        if self.tracking not in TRACKINGS:
            raise ValueError(f"tracking = {self.tracking!r}: allowed {list(TRACKINGS)}")
        if self.handoff not in HANDOFFS:
            raise ValueError(f"handoff = {self.handoff!r}: allowed {list(HANDOFFS)}")
        if self.fidelity not in FIDELITIES:
            raise ValueError(f"fidelity = {self.fidelity!r}: allowed {list(FIDELITIES)}")
        if not isinstance(self.video, bool):
            raise ValueError(f"video = {self.video!r}: must be true or false")
        if self.video_view not in VIDEO_VIEWS:
            raise ValueError(f"video_view = {self.video_view!r}: allowed {list(VIDEO_VIEWS)}")
        for key in ("map", "checkpoint"):
            value = getattr(self, key)
            if value is not None and not isinstance(value, str):
                raise ValueError(f"{key} = {value!r}: must be a string")
        check_device_spec(self.device)

    def _check_numbers(self) -> None:
        for key in ("map_size", "robots", "max_plan_steps", "instance_index",
                    "plan_candidates"):
            value = getattr(self, key)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool):
                raise ValueError(f"{key} = {value!r}: must be an integer")
        for key in ("control_hz", "log_hz", "state_hz", "video_hz", "time_limit_s",
                    "cell_size", "plan_time_limit_s"):
            value = getattr(self, key)
            if key == "time_limit_s" and value is None:
                continue
            if not isinstance(value, numbers.Real) or isinstance(value, bool) \
                    or not math.isfinite(value):
                raise ValueError(f"{key} = {value!r}: must be a finite number")
        for key in ("map_size", "robots", "control_hz", "log_hz", "state_hz", "video_hz",
                    "time_limit_s", "cell_size",
                    "max_plan_steps", "plan_time_limit_s", "plan_candidates"):
            if getattr(self, key) is not None and getattr(self, key) <= 0:
                raise ValueError(f"{key} = {getattr(self, key)}: must be positive")
        for key, hi in BOUNDS.items():
            value = getattr(self, key)
            if value is not None and value > hi:
                raise ValueError(f"{key} = {value}: at most {hi} (sigma.fleet.scenario.BOUNDS)")
        for key in ("log_hz", "state_hz", "video_hz"):
            if getattr(self, key) > self.control_hz:
                raise ValueError(f"{key} = {getattr(self, key)}: at most control_hz "
                                 f"({self.control_hz})")

    def _check_cells(self) -> None:
        if (self.starts is None) != (self.goals is None):
            raise ValueError("starts and goals: give both or neither")
        for key in ("starts", "goals"):
            cells = getattr(self, key)
            if cells is None:
                continue
            if len(cells) > BOUNDS["robots"] or not all(
                    isinstance(c, tuple) and len(c) == 2 and all(
                        isinstance(v, numbers.Integral) and not isinstance(v, bool)
                        and 0 <= v <= BOUNDS["map_size"] for v in c) for c in cells):
                raise ValueError(f"{key}: expected at most {BOUNDS['robots']} [row, col] pairs "
                                 f"of integers in 0..{BOUNDS['map_size']}")

    def _check_faults(self) -> None:
        if len(self.faults) > 1000:
            raise ValueError(f"faults: {len(self.faults)} entries, at most 1000")
        for k, f in enumerate(self.faults):
            if not isinstance(f, dict) or f.get("kind") not in FAULT_KINDS:
                raise ValueError(f"faults[{k}]: expected {{kind: {'|'.join(FAULT_KINDS)}, "
                                 f"robot, start_s, duration_s, factor}}, got {f!r}")
            unknown = sorted(set(f) - FAULT_KEYS)
            if unknown:
                raise ValueError(f"faults[{k}]: unknown keys {unknown}; allowed: "
                                 f"{', '.join(sorted(FAULT_KEYS))}")
            robot = f.get("robot", 0)
            if not isinstance(robot, numbers.Integral) or isinstance(robot, bool) or robot < 0:
                raise ValueError(f"faults[{k}].robot = {robot!r}: must be an integer >= 0")
            for name in ("start_s", "duration_s", "factor"):
                value = f.get(name, 0.0)
                if not isinstance(value, numbers.Real) or isinstance(value, bool) \
                        or not math.isfinite(value) or value < 0:
                    raise ValueError(f"faults[{k}].{name} = {value!r}: must be a finite "
                                     f"number >= 0")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "scenario") -> Scenario:
        def convert(key: str, value):
            if key in ("starts", "goals") and value is not None:
                return tuple(map(tuple, value))
            return tuple(value) if key == "faults" else value

        return build_strict(cls, data, where, convert)

    @classmethod
    def from_yaml(cls, path: str | Path) -> Scenario:
        return cls.from_dict(read_mapping(path, "scenario"), where=str(path))

    def instance(self) -> Instance:
        """The grid instance this scenario runs."""
        if self.map in ("room", "random"):
            rng = np.random.default_rng(self.seed)
            from sigma.grid import random_map

            grid = room_map(self.map_size, seed=rng) if self.map == "room" else \
                random_map(self.map_size, 0.2, seed=rng)
        else:
            path = Path(self.map)
            if path.suffix.lower() == ".map":
                grid = read_movingai_map(path)
            else:
                instances = load_instances(path)
                if not 0 <= self.instance_index < len(instances):
                    raise ValueError(f"{path}: instance_index {self.instance_index} out of range "
                                     f"({len(instances)} instances)")
                inst = instances[self.instance_index]
                if self.starts is None:
                    return inst
                grid = inst.map
        if self.starts is not None:
            return Instance(grid, np.array(self.starts), np.array(self.goals), name="scenario")
        return sample_instance(grid, self.robots, seed=self.seed, name=f"{self.map}-{self.seed}")
