"""Planners behind one protocol: an `Instance` and a time budget in, a `PlanResult` out.

Classical planners here: PIBT (one-step, usable from any state as a demonstrator) and LaCAM
(complete search over configurations with PIBT as successor generator). The learned SIGMA and
DHC planners join the same protocol. Plans are checked by `validate_plan`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from sigma.grid import Instance

from .lacam import LaCAMPlanner
from .pibt import PIBT, PIBTPlanner
from .plan import Plan, PlanResult, PlanViolation, Status, validate_plan
from .shield import SHIELD_MODES, Shield


@runtime_checkable
class Planner(Protocol):
    """Anything that plans a whole instance: `plan(instance, time_limit)` -> PlanResult."""

    name: str

    def plan(self, instance: Instance, time_limit: float | None = None) -> PlanResult: ...


PLANNERS: dict[str, type] = {"pibt": PIBTPlanner, "lacam": LaCAMPlanner}


def make_planner(name: str, **options) -> Planner:
    """A planner by name (`pibt`, `lacam`), with its constructor options."""
    try:
        cls = PLANNERS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r} (choose from {', '.join(PLANNERS)})") from None
    return cls(**options)


__all__ = [
    "PIBT",
    "PLANNERS",
    "SHIELD_MODES",
    "LaCAMPlanner",
    "PIBTPlanner",
    "Plan",
    "PlanResult",
    "PlanViolation",
    "Shield",
    "Planner",
    "Status",
    "make_planner",
    "validate_plan",
]
