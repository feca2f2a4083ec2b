"""The fleet: a grid plan executed by robots. Backend protocol and its MuJoCo side, the action
dependency graph executor, cell tracking, fault injection, the MCAP recorder, video, review.
"""

from .backend import Backend, MujocoBackend, PoseReading
from .executor import ActionDependencyGraph, Executor
from .recorder import Recorder
from .run import describe, plan_grid, rotations, run_fleet
from .scenario import Scenario

__all__ = [
    "ActionDependencyGraph",
    "Backend",
    "Executor",
    "MujocoBackend",
    "PoseReading",
    "Recorder",
    "Scenario",
    "describe",
    "plan_grid",
    "rotations",
    "run_fleet",
]
