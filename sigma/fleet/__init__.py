"""The fleet: a grid plan executed by robots. The Backend protocol and its MuJoCo side, the
safety layer every run goes through, the action dependency graph executor, cell tracking,
fault injection, the MCAP recorder, video, review. The hardware bridge (`hw_bridge`) sits above
this package and implements its Backend protocol.
"""

from ._gl import choose_gl_backend

choose_gl_backend()  # before anything below imports mujoco

from .backend import Backend, BackendFactory, Contact, MujocoBackend, PoseReading
from .events import FleetEvent
from .executor import ActionDependencyGraph, Executor
from .recorder import Recorder
from .run import describe, plan_grid, rotations, run_fleet
from .safety import Safety, SafetyLimits
from .scenario import Scenario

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
