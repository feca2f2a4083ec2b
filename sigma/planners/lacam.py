"""LaCAM (Okumura, "LaCAM: Search-based algorithm for quick multi-agent pathfinding", AAAI
2023) and its anytime refinement LaCAM* (Okumura, IJCAI 2023).

High level: a depth-first search over configurations (one cell per agent). A node holds its
configuration, an agent order, and a queue of low-level constraints ("agent i goes to vertex v"
for a prefix of the order). Expanding a node pops one constraint, grows the constraint tree by
the next agent's choices, and asks PIBT for the configuration that honours it. Every successor
of every configuration is eventually tried, so the search is complete: it finds a solution
when one exists and, when the stack runs dry, has proved that none does. Re-reaching a known
configuration pushes its node again, so its untried constraints are not lost.

LaCAM* keeps searching after the first solution: it records every edge it finds, lowers
costs-to-come along them when a cheaper way into a known configuration turns up (rewiring),
prunes nodes whose cost-to-come plus admissible heuristic cannot beat the best solution, and,
when the stack runs dry, has proved its solution optimal.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections import deque
from typing import Literal

import numpy as np

from sigma.grid import Instance
from sigma.grid.rules import priority_order, priority_tiebreaks

from .graph import SearchSpace
from .plan import Plan, PlanResult

Objective = Literal["makespan", "sum_of_loss"]


class _Constraint:
    """A prefix of the agent order with a fixed next vertex per agent, as a linked list."""

    __slots__ = ("parent", "agent", "vertex", "depth")

    def __init__(self, parent: _Constraint | None, agent: int, vertex: int, depth: int) -> None:
        self.parent, self.agent, self.vertex, self.depth = parent, agent, vertex, depth

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        agents = np.empty(self.depth, dtype=np.int32)
        vertices = np.empty(self.depth, dtype=np.int32)
        c: _Constraint | None = self
        while c is not None and c.depth > 0:
            agents[c.depth - 1], vertices[c.depth - 1] = c.agent, c.vertex
            c = c.parent
        return agents, vertices


_ROOT = _Constraint(None, -1, -1, 0)


class _Node:
    __slots__ = ("config", "parent", "priorities", "order", "constraints", "g", "h",
                 "successors")

    def __init__(self, config: np.ndarray, parent: _Node | None, priorities: np.ndarray,
                 g: int, h: int) -> None:
        self.config = config
        self.parent = parent
        self.priorities = priorities
        self.order = priority_order(priorities).astype(np.int32)
        self.constraints: deque[_Constraint] = deque([_ROOT])
        self.g, self.h = g, h
        self.successors: set[_Node] = set()


class LaCAMPlanner:
    """LaCAM with PIBT (and its swap operation) as configuration generator.

    `anytime=True` is LaCAM*: it refines the first solution until the time limit, or until it
    has proved the solution optimal for `objective` (makespan, or sum of loss: the steps agents
    spend off their goals or moving). `rotations=False` forbids cycles of agents each entering
    the cell the next one leaves (the grid rules allow them; robots that can be late cannot
    execute them), and completeness then holds over the rotation-free moves.
    """

    name = "lacam"

    def __init__(self, seed: int = 0, anytime: bool = False, objective: Objective = "makespan",
                 swap: bool = True, rotations: bool = True,
                 default_time_limit: float = 10.0) -> None:
        if objective not in ("makespan", "sum_of_loss"):
            raise ValueError(f"objective must be 'makespan' or 'sum_of_loss', got {objective!r}")
        self.seed = seed
        self.anytime = anytime
        self.objective = objective
        self.swap = swap
        self.rotations = rotations
        self.default_time_limit = default_time_limit
        if anytime:
            self.name = "lacam*"

    def plan(self, instance: Instance, time_limit: float | None = None) -> PlanResult:
        t0 = time.perf_counter()
        limit = self.default_time_limit if time_limit is None else time_limit
        rng = np.random.default_rng(self.seed)
        space = SearchSpace(instance, swap=self.swap, rotations=self.rotations)
        n = instance.n_agents
        agents = np.arange(n)
        goals = space.goals
        goal_key = goals.tobytes()
        dist = space.dist

        if self.objective == "makespan":
            def heuristic(q: np.ndarray) -> int:
                return int(dist[agents, q].max())

            def cost(a: np.ndarray, b: np.ndarray) -> int:
                return 1
        else:
            def heuristic(q: np.ndarray) -> int:
                return int(dist[agents, q].sum())

            def cost(a: np.ndarray, b: np.ndarray) -> int:
                return int(np.count_nonzero((a != goals) | (b != goals)))

        root = _Node(space.starts.copy(), None, priority_tiebreaks(dist[agents, space.starts]),
                     0, heuristic(space.starts))
        explored: dict[bytes, _Node] = {root.config.tobytes(): root}
        stack: list[_Node] = [root]
        goal: _Node | None = root if root.config.tobytes() == goal_key else None
        first: tuple[float, int] | None = (0.0, 0) if goal is not None else None
        iterations = 0
        timed_out = False
        while stack:
            if goal is not None and not self.anytime:
                break
            iterations += 1
            if iterations % 64 == 0 and time.perf_counter() - t0 > limit:
                timed_out = True
                break
            node = stack[-1]
            if not node.constraints or (goal is not None and node.g + node.h >= goal.g):
                stack.pop()
                continue
            c = node.constraints.popleft()
            if c.depth < n:
                i = int(node.order[c.depth])
                v = int(node.config[i])
                options = [v, *(int(u) for u in space.neighbours[v] if u >= 0)]
                for k in rng.permutation(len(options)):
                    node.constraints.append(_Constraint(c, i, options[k], c.depth + 1))
            seed = int(rng.integers(2**62))
            if c.depth:
                q = space.step(node.config, node.order, seed, *c.arrays())
            else:
                q = space.step(node.config, node.order, seed)
            if q is None:
                continue
            key = q.tobytes()
            known = explored.get(key)
            if known is not None:
                if self.anytime:
                    node.successors.add(known)
                    if node.g + cost(node.config, known.config) < known.g:
                        self._rewire(node, cost)
                stack.append(known)
                continue
            on_goal = q == goals
            priorities = np.where(on_goal, node.priorities % 1.0, node.priorities + 1.0)
            new = _Node(q, node, priorities, node.g + cost(node.config, q), heuristic(q))
            node.successors.add(new)
            explored[key] = new
            stack.append(new)
            if key == goal_key:
                goal = new
                first = (time.perf_counter() - t0, new.g)

        elapsed = time.perf_counter() - t0
        stats = {"iterations": iterations, "explored": len(explored)}
        if goal is None:
            if timed_out:
                return PlanResult("timeout", None, elapsed, self.name,
                                  f"time limit {limit} s reached", stats)
            return PlanResult("unsolvable", None, elapsed, self.name,
                              f"searched all {len(explored)} reachable configurations: no "
                              f"solution exists", stats)
        stats.update(first_solution_s=round(first[0], 4), first_solution_cost=first[1],
                     cost=goal.g, objective=self.objective)
        if self.anytime:
            stats["optimal"] = not stack and not timed_out
        configs = []
        node = goal
        while node is not None:
            configs.append(node.config)
            node = node.parent
        paths = space.to_cells(np.stack(configs[::-1]))
        return PlanResult("solved", Plan(paths), elapsed, self.name, stats=stats)

    @staticmethod
    def _rewire(source: _Node, cost) -> None:
        """Propagate a lowered cost-to-come from `source` through the known edges (Dijkstra)."""
        tie = itertools.count()
        heap = [(source.g, next(tie), source)]
        while heap:
            g, _, node = heapq.heappop(heap)
            if g > node.g:
                continue
            for succ in node.successors:
                g_new = node.g + cost(node.config, succ.config)
                if g_new < succ.g:
                    succ.g = g_new
                    succ.parent = node
                    heapq.heappush(heap, (g_new, next(tie), succ))
