"""Plans: every agent's cell at every step, how to check one, and what a planner returns.

A plan is valid when it starts at the starts, ends at the goals, every step is a stay or a move
to a 4-neighbour free cell, no two agents share a cell and no two swap. Following an agent into
the cell it leaves in the same step is allowed, as under the grid env's DHC rules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sigma.grid import Instance
from sigma.grid.rules import move_actions

Status = Literal["solved", "unsolvable", "timeout", "failed"]


class PlanViolation(ValueError):
    """The first thing wrong with a plan: what, at which step, which agents, which cell."""

    def __init__(self, kind: str, step: int, agents: tuple[int, ...], cell: tuple[int, int] | None,
                 detail: str = "") -> None:
        self.kind, self.step, self.agents, self.cell = kind, step, agents, cell
        who = "agent" if len(agents) == 1 else "agents"
        where = f" at {cell}" if cell is not None else ""
        msg = f"{kind} at step {step}: {who} {', '.join(map(str, agents))}{where}"
        super().__init__(f"{msg} ({detail})" if detail else msg)


@dataclass(frozen=True)
class Plan:
    """`paths` is (T+1, n, 2) int64: the cell (row, col) of each agent at steps 0..T."""

    paths: np.ndarray

    def __post_init__(self) -> None:
        paths = np.asarray(self.paths)
        if paths.ndim != 3 or paths.shape[2] != 2 or paths.shape[0] < 1:
            raise ValueError(f"a plan is a (T+1, n, 2) array, got shape {paths.shape}")
        paths = paths.astype(np.int64)
        paths.setflags(write=False)
        object.__setattr__(self, "paths", paths)

    @property
    def makespan(self) -> int:
        return int(self.paths.shape[0] - 1)

    @property
    def n_agents(self) -> int:
        return int(self.paths.shape[1])

    def arrival_times(self) -> np.ndarray:
        """(n,) the step from which each agent stays on its final cell to the end."""
        off = np.any(self.paths != self.paths[-1][None], axis=2)  # (T+1, n)
        last_off = np.where(off.any(axis=0), self.makespan - np.argmax(off[::-1], axis=0), -1)
        return (last_off + 1).astype(np.int64)

    @property
    def sum_of_costs(self) -> int:
        return int(self.arrival_times().sum())

    def executed_sum_of_costs(self, goals: np.ndarray) -> int:
        """The sum of costs of these steps as an episode that stops here: an agent on its goal
        at the end costs its last arrival, any other the steps taken (`GridEnv.sum_of_costs`)."""
        there = np.all(self.paths[-1] == np.asarray(goals), axis=1)
        return int(np.where(there, self.arrival_times(), self.makespan).sum())

    def actions(self) -> np.ndarray:
        """(T, n) action ids (0 stay, 1 up, 2 down, 3 left, 4 right) that replay the plan."""
        actions = move_actions(self.paths[1:] - self.paths[:-1])
        if np.any(actions < 0):
            t, i = np.argwhere(actions < 0)[0]
            raise ValueError(f"agent {i} jumps at step {t + 1}: not a grid move")
        return actions


@dataclass
class PlanResult:
    """What a planner returns: a plan when `status == "solved"`, otherwise why not."""

    status: Status
    plan: Plan | None
    time_s: float
    planner: str
    message: str = ""
    stats: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == "solved"


def validate_plan(instance: Instance, plan: Plan) -> None:
    """Raise `PlanViolation` for the first (earliest) fault of the plan, or return."""
    paths = plan.paths
    n = instance.n_agents
    if paths.shape[1] != n:
        raise PlanViolation("wrong agent count", 0, (), None,
                            f"plan has {paths.shape[1]} agents, instance {n}")
    h, w = instance.shape
    start_off = np.flatnonzero(np.any(paths[0] != instance.starts, axis=1))
    if start_off.size:
        i = int(start_off[0])
        raise PlanViolation("not at start", 0, (i,), tuple(paths[0, i].tolist()),
                            f"start is {tuple(instance.starts[i].tolist())}")
    for t in range(1, paths.shape[0]):
        prev, cur = paths[t - 1], paths[t]
        jump = np.abs(cur - prev).sum(axis=1) > 1
        if jump.any():
            i = int(np.argmax(jump))
            raise PlanViolation("illegal move", t, (i,), tuple(cur[i].tolist()),
                                f"from {tuple(prev[i].tolist())}")
        outside = (cur[:, 0] < 0) | (cur[:, 0] >= h) | (cur[:, 1] < 0) | (cur[:, 1] >= w)
        if outside.any():
            i = int(np.argmax(outside))
            raise PlanViolation("off the map", t, (i,), tuple(cur[i].tolist()))
        blocked = instance.map[cur[:, 0], cur[:, 1]] == 1
        if blocked.any():
            i = int(np.argmax(blocked))
            raise PlanViolation("obstacle entry", t, (i,), tuple(cur[i].tolist()))
        flat = cur[:, 0] * w + cur[:, 1]
        order = np.argsort(flat, kind="stable")
        same = np.flatnonzero(flat[order][1:] == flat[order][:-1])
        if same.size:
            i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
            raise PlanViolation("vertex conflict", t, (i, j), tuple(cur[i].tolist()))
        occupant = np.full(h * w, -1, dtype=np.int64)
        occupant[prev[:, 0] * w + prev[:, 1]] = np.arange(n)
        j = occupant[flat]  # who stood, at t-1, where i stands now
        moved = np.any(cur != prev, axis=1)
        swap = moved & (j >= 0) & (j != np.arange(n))
        swap[swap] = np.all(cur[j[swap]] == prev[swap], axis=1)
        if swap.any():
            i = int(np.argmax(swap))
            a, b = sorted((i, int(j[i])))
            raise PlanViolation("swap", t, (a, b), tuple(cur[i].tolist()),
                                f"edge {tuple(prev[i].tolist())} - {tuple(cur[i].tolist())}")
    end_off = np.flatnonzero(np.any(paths[-1] != instance.goals, axis=1))
    if end_off.size:
        i = int(end_off[0])
        raise PlanViolation("not at goal", plan.makespan, (i,), tuple(paths[-1, i].tolist()),
                            f"goal is {tuple(instance.goals[i].tolist())}")
