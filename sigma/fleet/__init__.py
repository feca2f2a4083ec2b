"""The fleet: a grid plan executed by robots. Execution here (the plan for the fleet, the
action dependency graph executor, the spacing rule, cell tracking, the safety layer, injected
faults, the Backend protocol and its MuJoCo side, the control loop, video); the run log in
`runlog` (recorder, channels, live view, reader, layout); the review of a run from its log in
`review`. The hardware bridge (`hw_bridge`) sits above this package and implements its Backend
protocol. docs/ARCHITECTURE.md draws the data flow and names the home of each rule.
"""

from ._gl import choose_gl_backend

choose_gl_backend()  # before anything below imports mujoco

from .backend import Backend, BackendFactory, Contact, MujocoBackend, PoseReading
from .events import FleetEvent
from .executor import ActionDependencyGraph, Executor
from .planning import plan_grid, rotations
from .run import run_fleet
from .runlog import Recorder
from .safety import Safety, SafetyLimits
from .scenario import Scenario
from .summary import describe

__all__ = [
    "ActionDependencyGraph",
    "Backend",
    "BackendFactory",
    "Contact",
    "Executor",
    "FleetEvent",
    "MujocoBackend",
    "PoseReading",
    "Recorder",
    "Safety",
    "SafetyLimits",
    "Scenario",
    "describe",
    "plan_grid",
    "rotations",
    "run_fleet",
]
