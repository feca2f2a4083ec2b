"""PIBT (Okumura et al., "Priority inheritance with backtracking for iterative multi-agent path
finding", AIJ 2022): a one-step planner with dynamic priorities.

`PIBT.next_actions(positions)` acts from any state (the training pipeline's demonstrations);
`PIBTPlanner` rolls it out into a plan. PIBT is not complete: in narrow corridors it can
livelock, and then the planner reports failure at its step limit.
"""

from __future__ import annotations

import time

import numpy as np

from sigma.grid import Instance
from sigma.grid.rules import (
    N_ACTIONS,
    advance_priorities,
    candidate_vertices,
    move_actions,
    priority_order,
    priority_tiebreaks,
)

from .graph import SearchSpace
from .plan import Plan, PlanResult

_TIE_RANK = np.array([0.4, 0.0, 0.1, 0.2, 0.3])
"""`PIBT(fixed_ties=True)`: the tie order of the actions stay, up, down, left, right."""


class PIBT:
    """PIBT's state over one instance: priorities carried from step to step.

    Priorities follow PIBT's rule (`sigma.grid.rules`): agent i's tie-breaker eps_i (from its
    initial distance to goal, in [0, 1)) plus the number of states since it was last on its
    goal; on the goal it drops back to eps_i. `GridEnv.priorities` and the collision shield
    take the same rule from there, so that a policy shown them (the env's priority channel)
    sees what this expert decides by.
    """

    def __init__(self, instance: Instance, seed: int = 0, rotations: bool = True,
                 fixed_ties: bool = False) -> None:
        self.instance = instance
        self.space = SearchSpace(instance, rotations=rotations)
        self.seed = seed
        self.fixed_ties = bool(fixed_ties)
        """Candidates at the same distance to goal in a fixed order of direction (up, down,
        left, right) instead of at random: the expert's choice then depends only on what an
        agent sees, so a policy can imitate it exactly (the training pipeline's option)."""
        n = instance.n_agents
        self._rows = np.arange(n)
        self._eps = priority_tiebreaks(self.space.dist[self._rows, self.space.starts])
        self.reset()

    def reset(self) -> None:
        self.priorities = self._eps.copy()
        self._since_goal = np.zeros(self._eps.size, dtype=np.int64)
        self._rng = np.random.default_rng(self.seed)

    def step_vertices(self, q: np.ndarray) -> np.ndarray:
        """One PIBT step from configuration `q` (vertex ids): priorities advanced to `q`, the
        agents planned in priority order; the next configuration."""
        self._update_priorities(q)
        order = priority_order(self.priorities).astype(np.int32)
        prefs = self._fixed_order(q) if self.fixed_ties else None
        q_next = self.space.step(q, order, int(self._rng.integers(2**62)), prefs=prefs)
        if q_next is None:  # impossible without constraints; a failed invariant, not input
            raise RuntimeError("PIBT produced no configuration from an unconstrained state")
        return q_next

    def _fixed_order(self, v: np.ndarray) -> np.ndarray:
        """Each agent's candidates (its cell and free neighbours) by distance to goal, ties in
        the order of the actions up, down, left, right (a move and staying never tie on a
        grid: a step changes the distance by one)."""
        targets, valid = candidate_vertices(self.space.neighbours, v)
        dist = self.space.dist[self._rows[:, None], np.where(valid, targets, 0)]
        key = np.where(valid, dist + _TIE_RANK, np.inf)
        order = np.argsort(key, axis=1, kind="stable")
        return np.ascontiguousarray(np.take_along_axis(np.where(valid, targets, -1), order,
                                                       axis=1), dtype=np.int32)

    def next_positions(self, positions: np.ndarray) -> np.ndarray:
        """(n, 2) cells after one PIBT step from `positions` (distinct free cells)."""
        return self.space.to_cells(self.step_vertices(self.space.to_vertices(positions)))

    def next_actions(self, positions: np.ndarray) -> np.ndarray:
        """(n,) action ids (0 stay, 1 up, 2 down, 3 left, 4 right) for the grid env."""
        positions = np.asarray(positions, dtype=np.int64)
        return move_actions(self.next_positions(positions) - positions)

    def next_actions_and_ties(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`next_actions`, and with them (n,) uint8 bit masks (bit a: action a) of the actions
        as right as PIBT's for each agent (the training pipeline's set-valued labels; see
        `tied_actions`)."""
        positions = np.asarray(positions, dtype=np.int64)
        v = self.space.to_vertices(positions)
        v_next = self.step_vertices(v)
        actions = move_actions(self.space.to_cells(v_next) - positions)
        return actions, self.tied_actions(v, v_next)

    def tied_actions(self, v: np.ndarray, v_next: np.ndarray) -> np.ndarray:
        """(n,) uint8 bit masks (bit a: action a; 0 stay, 1 up, 2 down, 3 left, 4 right) of
        the moves from configuration `v` as right as PIBT's step to `v_next`: each agent's own
        move, and every other move to a cell at the same distance to its goal that no other
        agent enters in that step and that swaps with nobody. Another order of PIBT's random
        ties could have chosen any of them with the rest of the step unchanged, so a label
        that singles one out teaches noise; a set-valued loss lets the policy pick any one."""
        v, v_next = np.asarray(v, dtype=np.int64), np.asarray(v_next, dtype=np.int64)
        rows = self._rows[: len(v)]
        targets, valid = candidate_vertices(self.space.neighbours, v)
        cells = np.where(valid, targets, 0)
        dist = self.space.dist[rows[:, None], cells]
        entering = np.full(self.space.neighbours.shape[0], -1, dtype=np.int64)
        entering[v_next] = rows
        here = np.full_like(entering, -1)
        here[v] = rows
        by = entering[cells]  # who enters the cell in PIBT's step
        other = here[cells]  # who is there now
        swaps = (other >= 0) & (other != rows[:, None]) \
            & (v_next[np.maximum(other, 0)] == v[:, None])
        tied = valid & (dist == self.space.dist[rows, v_next][:, None]) \
            & ((by < 0) | (by == rows[:, None])) & ~swaps
        tied |= targets == v_next[:, None]  # PIBT's own move, always
        return (tied * (1 << np.arange(N_ACTIONS))).sum(axis=1).astype(np.uint8)

    def _update_priorities(self, q: np.ndarray) -> None:
        self._since_goal, self.priorities = advance_priorities(self._eps, self._since_goal,
                                                               q == self.space.goals)


class PIBTPlanner:
    """Rolls PIBT out from the starts until every agent is on its goal, or `max_steps`."""

    name = "pibt"

    def __init__(self, max_steps: int = 512, seed: int = 0, rotations: bool = True) -> None:
        self.max_steps = max_steps
        self.seed = seed
        self.rotations = rotations

    def plan(self, instance: Instance, time_limit: float | None = None) -> PlanResult:
        t0 = time.perf_counter()
        pibt = PIBT(instance, seed=self.seed, rotations=self.rotations)
        goals = pibt.space.goals
        q = pibt.space.starts.copy()
        configs = [q]
        for t in range(self.max_steps):
            if time_limit is not None and time.perf_counter() - t0 > time_limit:
                return PlanResult("timeout", None, time.perf_counter() - t0, self.name,
                                  f"time limit {time_limit} s reached at step {t}")
            if np.array_equal(q, goals):
                break
            q = pibt.step_vertices(q)
            configs.append(q)
        elapsed = time.perf_counter() - t0
        if not np.array_equal(configs[-1], goals):
            arrived = int((configs[-1] == goals).sum())
            soc = Plan(pibt.space.to_cells(np.stack(configs))).executed_sum_of_costs(
                instance.goals)
            return PlanResult("failed", None, elapsed, self.name,
                              f"{arrived}/{instance.n_agents} agents on goal after "
                              f"{self.max_steps} steps",
                              {"steps": self.max_steps, "arrived": arrived,
                               "sum_of_costs": soc})
        paths = pibt.space.to_cells(np.stack(configs))
        return PlanResult("solved", Plan(paths), elapsed, self.name,
                          stats={"steps": len(configs) - 1})
