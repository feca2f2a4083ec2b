"""A collision shield around a learned policy: the policy proposes, PIBT disposes.

Each env step the policy's Q-values become one candidate order per agent, and one step of the
compiled PIBT core (priority inheritance with backtracking, Okumura et al. AIJ 2022) turns the
orders into a joint move that breaks none of the grid's rules. This is CS-PIBT of Veerapaneni
et al., "Improving Learnt Local MAPF Policies with Heuristic Search" (ICAPS 2024), with the
policy's greedy action first and the rest by distance to goal:

- an agent tries its greedy action first, then the cells around it by distance to its goal
  (ties by the policy's Q-values), then staying put; PIBT pushes lower-priority agents out of
  the way and backtracks where they cannot move, so a head-on standoff always resolves;
- priority: PIBT's rule (`sigma.grid.rules`, shared with PIBT and `GridEnv.priorities`): steps
  since the agent was last on its goal, which lets the agent that has waited longest go first,
  ties broken by the initial distance to goal, then by agent index;
- the swap operation of "Engineering LaCAM*" (Okumura, AAMAS 2024): an agent that would push
  another along a corridor which the other must come back through backs away with it instead,
  so that the two pass at the next branch. It applies only to agents whose first candidate is
  a move along a shortest path, as in PIBT, where the operation was defined: for an agent whose
  policy steps aside (a yield), backing away turns its order upside down and sends it the
  farthest way, and two agents with neighbouring goals can then chase each other round the
  same four cells forever;
- an agent on its goal stays there unless another agent pushes it, as in PIBT: a policy that
  walks an agent off its goal and back makes a cycle that the stuck rule does not see, since
  the agent is on its goal once a cycle (RESULTS.md, "The SIGMA that ships since 2026-12-20,
  and the two rules it needed");
- stuck rule: an agent that has come no closer to its goal for `stuck_after` steps drops the
  policy's greedy action and tries the cells by distance only, until it gets closer than
  ever (a policy that oscillates, or wanders, moves without progress: counting steps without
  a move does not catch it);
- PIBT takes over around a jam: every agent within `spread_radius` cells (Chebyshev) of an
  agent stuck for `spread_after` steps follows the distance order too, the region growing by
  a cell every `spread_grow` steps the jam lasts, so that the jam is untangled by PIBT alone,
  which solves these rooms; the policy keeps the rest of the map;
- where PIBT decides (stuck agents and the jam's region), ties between cells equally far from
  the goal are broken at random, as PIBT's own rule does (`random_ties`): a fixed order can
  push a goal-sitter the same wrong way along a corridor forever;
- livelock breaking: the swap operation can make two agents trade places back and forth
  forever in a door; an agent stuck for `swap_drop_after` steps does without it, at random,
  with probability `swap_drop_p` a step, which breaks such cycles.

An agent keeps its greedy action unless PIBT has to change it: another agent of higher
priority takes the cell, pushes it, or the swap operation foresees a corridor standoff (so a
greedy action that breaks no rule this step can still be replaced). `rotations=False` plans
no rotations (a cycle of agents each entering the next one's cell), as a fleet of robots that
can be late needs.

    shield = Shield(SigmaPolicy.load(), instance)    # mode="pibt"
    shield.reset()                                  # every episode
    actions = shield.act(obs, pos)                  # GridEnv.observe() arrays in
    shield.changed                                  # share of actions overridden this episode
"""

from __future__ import annotations

from typing import Protocol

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

SHIELD_MODES = ("none", "pibt")
"""`none`: the policy's greedy actions as they are (the paper's protocol); `pibt`: this shield."""
STUCK_RULES = ("progress", "still")
"""When an agent counts as stuck: 'progress', no new closest approach to its goal (since it was
last on it) for `stuck_after` steps; 'still', no move for `stuck_after` steps."""
STUCK_AFTER = 3
SWAP_DROP_AFTER = 5
SWAP_DROP_P = 0.3
SPREAD_AFTER = 10
SPREAD_RADIUS = 3
SPREAD_GROW = 5


class QPolicy(Protocol):
    """What the shield needs of a policy: greedy actions, and the Q-values behind them."""

    last_q: np.ndarray | None

    def act(self, obs: np.ndarray, pos: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...


class Shield:
    """PIBT with the policy's preferences, over one instance (see the module docstring).

    The defaults were chosen on the shipped SIGMA, 40 x 40 rooms (BENCHMARKS.md, "Collision
    shield"); `seed` seeds the livelock breaker."""

    def __init__(self, policy: QPolicy | None, instance: Instance, mode: str = "pibt",
                 rotations: bool = True, stuck_after: int = STUCK_AFTER,
                 stuck_rule: str = "progress", swap_drop_after: int = SWAP_DROP_AFTER,
                 swap_drop_p: float = SWAP_DROP_P, spread_after: int = SPREAD_AFTER,
                 spread_radius: int = SPREAD_RADIUS, spread_grow: int = SPREAD_GROW,
                 random_ties: bool = True, seed: int = 0) -> None:
        if mode not in SHIELD_MODES:
            raise ValueError(f"shield mode {mode!r}: allowed {list(SHIELD_MODES)}")
        if stuck_rule not in STUCK_RULES:
            raise ValueError(f"stuck_rule {stuck_rule!r}: allowed {list(STUCK_RULES)}")
        if stuck_after < 1 or swap_drop_after < 1 or min(spread_after, spread_radius,
                                                         spread_grow) < 0:
            raise ValueError(f"stuck_after = {stuck_after}, swap_drop_after = "
                             f"{swap_drop_after}: must be >= 1; spread_after = {spread_after}, "
                             f"spread_radius = {spread_radius}, spread_grow = {spread_grow}: "
                             f"must be >= 0")
        if not 0 <= swap_drop_p <= 1:
            raise ValueError(f"swap_drop_p = {swap_drop_p}: must be in [0, 1]")
        if not isinstance(instance, Instance):
            raise TypeError(f"Shield needs a sigma.grid.Instance, got {type(instance).__name__}")
        self.policy = policy
        self.instance = instance
        self.mode = mode
        self.rotations = bool(rotations)
        self.stuck_after = int(stuck_after)
        self.stuck_rule = stuck_rule
        self.swap_drop_after = int(swap_drop_after)
        self.swap_drop_p = float(swap_drop_p)
        self.spread_after = int(spread_after)
        self.spread_radius = int(spread_radius)
        self.spread_grow = int(spread_grow)
        self.random_ties = bool(random_ties)
        self.seed = int(seed)
        self.space = SearchSpace(instance, swap=True, rotations=self.rotations)
        n = instance.n_agents
        self._rows = np.arange(n)
        self._eps = priority_tiebreaks(self.space.dist[self._rows, self.space.starts])
        self.reset()

    def reset(self) -> None:
        """Forget the episode: priorities, stuck counters, counts (and the policy's memory)."""
        n = self.instance.n_agents
        self.priorities = self._eps.copy()
        self._since_goal = np.zeros(n, dtype=np.int64)
        self.stuck = np.zeros(n, dtype=np.int64)
        self._last: np.ndarray | None = None
        self._best: np.ndarray | None = None
        self._rng = np.random.default_rng(self.seed)
        self.decisions = 0
        self.overridden = 0
        if self.policy is not None:
            self.policy.reset()

    @property
    def changed(self) -> float:
        """Share of the policy's greedy actions this episode that the shield replaced."""
        return self.overridden / self.decisions if self.decisions else 0.0

    def act(self, obs: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """`GridEnv.observe()` arrays -> (n,) actions that break no rule of the grid."""
        if self.policy is None:
            raise ValueError("this shield has no policy: call correct(q, pos) with Q-values")
        greedy = self.policy.act(obs, pos)
        if self.mode == "none":
            self.decisions += len(greedy)
            return greedy
        return self.correct(self.policy.last_q, pos)

    def correct(self, q: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """The policy's Q-values (n, 5) at positions (n, 2) -> (n,) safe actions; advances the
        episode's priorities and stuck counters by one step."""
        n = self.instance.n_agents
        q = np.asarray(q, dtype=np.float64)
        pos = np.asarray(pos, dtype=np.int64)
        if q.shape != (n, N_ACTIONS) or pos.shape != (n, 2):
            raise ValueError(f"expected Q-values ({n}, {N_ACTIONS}) and positions ({n}, 2), got "
                             f"{q.shape} and {pos.shape}")
        greedy = q.argmax(1)
        self.decisions += n
        if self.mode == "none":
            return greedy
        space = self.space
        v = space.to_vertices(pos)
        self._count_stuck(v)
        prefs = self.candidates(q, v)
        # Both draws every step, so that the random stream does not depend on the state.
        seed = int(self._rng.integers(2**62))
        drop = self._rng.random(n) < self.swap_drop_p
        swap_agents = ~(drop & (self.stuck >= self.swap_drop_after)) & self._heading(v, prefs)
        order = priority_order(self.priorities).astype(np.int32)
        nxt = space.step(v, order, seed, prefs=prefs, swap_agents=swap_agents)
        if nxt is None:  # impossible without fixed agents: a broken invariant, not bad input
            raise RuntimeError("the shield's PIBT step found no configuration")
        actions = move_actions(space.to_cells(nxt) - space.to_cells(v))
        self.overridden += int((actions != greedy).sum())
        return actions

    def _heading(self, v: np.ndarray, prefs: np.ndarray) -> np.ndarray:
        """(n,) bool: each agent's first candidate is as close to its goal as any cell it can
        reach this step (its own included)."""
        space = self.space
        reach, valid = candidate_vertices(space.neighbours, v)
        dist = space.dist[self._rows[:, None], np.where(valid, reach, v[:, None])]
        return space.dist[self._rows, prefs[:, 0]] == dist.min(1)

    def _count_stuck(self, v: np.ndarray) -> None:
        """Advance priorities (PIBT's rule, `sigma.grid.rules`) and stuck counters to state v."""
        space = self.space
        goal = v == space.goals
        self._since_goal, self.priorities = advance_priorities(self._eps, self._since_goal, goal)
        d = space.dist[self._rows, v]
        if self._last is None:
            self._best = d.copy()
        elif self.stuck_rule == "progress":
            closer = d < self._best
            self._best = np.where(goal, 0, np.minimum(self._best, d))
            self.stuck = np.where(goal | closer, 0, self.stuck + 1)
        else:
            self.stuck = np.where(goal | (v != self._last), 0, self.stuck + 1)
        self._last = v

    def candidates(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Each agent's candidate vertices in order, (n, 5) int32 with -1 after the last: the
        greedy action first (unless the agent is on its goal, stuck or near a jam), then by
        distance to goal, ties by Q-value. A greedy move into a wall or off the map gives way to
        the best legal one."""
        space = self.space
        targets, valid = candidate_vertices(space.neighbours, v)
        dist = space.dist[self._rows[:, None], np.where(valid, targets, 0)].astype(np.float64)
        q = np.where(valid, q, -np.inf)
        q_rank = np.argsort(np.argsort(-q, axis=1, kind="stable"), axis=1)  # 0: the best
        first = (self.stuck < self.stuck_after) & (v != space.goals)
        jammed = self.stuck >= self.spread_after if self.spread_after else None
        if jammed is not None and jammed.any():  # (n, jammed) Chebyshev distances
            cells = space.to_cells(v)
            near = np.abs(cells[:, None, :] - cells[None, jammed, :]).max(-1)
            radius = self.spread_radius
            if self.spread_grow:  # a jam that lasts hands a wider region to PIBT
                radius = radius + (self.stuck[jammed] - self.spread_after) // self.spread_grow
            first &= ~(near <= radius).any(1)
        # Distance first; ties by the policy's Q-values, or at random where PIBT decides
        # (PIBT's own rule: a fixed order could push a goal-sitter the same wrong way forever).
        tie = 0.1 * q_rank
        if self.random_ties:
            tie = np.where(first[:, None], tie, 0.5 * self._rng.random(q.shape))
        key = np.where(valid, dist + tie, np.inf)
        greedy = q.argmax(1)
        key[self._rows, greedy] = np.where(first, -1.0, key[self._rows, greedy])
        order = np.argsort(key, axis=1, kind="stable")
        prefs = np.take_along_axis(np.where(valid, targets, -1), order, axis=1)
        return np.ascontiguousarray(prefs, dtype=np.int32)

