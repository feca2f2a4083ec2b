"""`GridEnv`: the DHC/SIGMA grid world as the policy sees it, driven like DHC's env.

`observe()` gives every agent's field of view (other agents, obstacles, four heuristic
channels) and positions; `step(actions)` applies the rules of `sigma.grid.rules`. The env takes
a validated `Instance`; it never builds maps or samples agents itself.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .distances import heuristic_maps
from .instance import Instance
from .rules import (
    MOVE_DELTAS,
    RewardConfig,
    advance_priorities,
    check_actions,
    priority_ranks,
    priority_tiebreaks,
    resolve_moves,
    step_rewards,
)

OBS_CHANNELS = 6
"""0 other agents, 1 obstacles (outside the map counts as obstacle), 2-5 heuristic
up / down / left / right: the paper's observation."""
PRIORITY_CHANNEL = 6
"""With `priority_channel=True`, a seventh channel: 1 where the cell holds an agent that
outranks the observer by PIBT's priority rule (`GridEnv.priorities`)."""
STUCK_CHANNEL = 7
"""With `stuck_steps=T` (and the priority channel), an eighth channel: 1 where the cell holds an
agent, the observer included, that has stood in its cell off its goal for the last T steps or
more (`GridEnv.still`). A deterministic policy in a gridlock sees the same view every step and
repeats its action forever; this channel changes the view once the standoff has lasted, and it
is what a robot knows of itself and can tell its neighbours."""
# The claim channel (`claim_channel=True`), the last one (index `obs_channels - 1`): 1 on the
# cells that an agent ahead of the observer in PIBT's order would step into to get one step
# closer to its goal (its heuristic channels at its own cell). It shows the intent behind a
# standoff: a blocker ahead of the observer that claims the observer's cell is coming through
# (PIBT's rule: make way), one that does not is going elsewhere (follow it). The paper's view
# shows where the neighbours stand, not where they are heading. A claim comes from an agent next
# to the claimed cell, so at the view's edge it can come from one cell beyond the view: what a
# robot hears from its neighbours' broadcast intents.


def obs_channel_count(priority_channel: bool = False, stuck_steps: int = 0,
                      claim_channel: bool = False) -> int:
    """Channels of `GridEnv`'s observations with these options: the paper's 6, plus one each
    for the priority, stuck and claim channels."""
    return OBS_CHANNELS + bool(priority_channel) + bool(stuck_steps) + bool(claim_channel)


Obs = TypeVar("Obs")  # an array type: numpy's or torch's
_NEIGHBOUR_ROWS = MOVE_DELTAS[:, 0]  # the heuristic channels' directions: up down left right
_NEIGHBOUR_COLS = MOVE_DELTAS[:, 1]


def blocked(obs: Obs) -> Obs:
    """Which agents are blocked, read from their observations (..., C, k, k), numpy or torch
    (any leading shape): another agent stands in a neighbouring cell one step closer to the
    agent's goal (the agents channel and the heuristic channels at the four neighbours). An
    agent on its goal has no closer cell and is never blocked. Returns (...) bool."""
    return _blocking(obs).any(-1)


def _blocking(obs: Obs) -> Obs:
    """(..., 4) bool: the neighbour cells (up down left right) one step closer to the agent's
    goal that another agent stands in."""
    r = obs.shape[-1] // 2
    closer = obs[..., 2:OBS_CHANNELS, r, r]
    occupied = obs[..., 0, r + _NEIGHBOUR_ROWS, r + _NEIGHBOUR_COLS]
    return closer & occupied


def outranked(obs: Obs) -> Obs:
    """Which agents are blocked (`blocked`) with every agent that blocks them ahead of them in
    PIBT's order, read from their observations (..., 7, k, k) with the priority channel: the
    states where the priority rule says "do not push", and all it needs is in view. Returns
    (...) bool."""
    if obs.shape[-3] <= PRIORITY_CHANNEL:
        raise ValueError(f"outranked: observations have {obs.shape[-3]} channels; it reads the "
                         f"priority channel ({PRIORITY_CHANNEL}), which needs priority_channel")
    r = obs.shape[-1] // 2
    blocking = _blocking(obs)
    ahead = obs[..., PRIORITY_CHANNEL, r + _NEIGHBOUR_ROWS, r + _NEIGHBOUR_COLS]
    return blocking.any(-1) & ~(blocking & ~ahead).any(-1)


@dataclass(frozen=True)
class StepInfo:
    """What happened in one step, beyond the rewards."""

    steps: int
    """Steps taken so far, this one included."""
    collided: np.ndarray
    """(n,) bool: agent tried to move and was sent back."""
    on_goal: np.ndarray
    """(n,) bool: agent stands on its goal after the step."""
    success: bool
    """All agents on their goals."""
    timeout: bool
    """The step limit was reached before success."""


class GridEnv:
    """DHC-rule grid world over one `Instance`.

    obs from `observe()` is (n, C, 2r+1, 2r+1) bool, C = `obs_channels`: 6, plus one each for
    `priority_channel`, `stuck_steps` and `claim_channel`, in that order; pos is (n, 2) int64
    row/col.
    """

    def __init__(
        self,
        instance: Instance,
        obs_radius: int = 4,
        max_steps: int = 512,
        rewards: RewardConfig | None = None,
        rotations: bool = True,
        priority_channel: bool = False,
        stuck_steps: int = 0,
        claim_channel: bool = False,
    ) -> None:
        """`rotations=False` cancels rotations of agents (see `resolve_moves`): what a fleet
        of robots, which can be late, needs from a plan. `priority_channel=True` adds the
        seventh observation channel (`PRIORITY_CHANNEL`): which agents in view outrank this
        one, a symmetry breaker beside the paper's six channels. `stuck_steps=T > 0` adds the
        eighth (`STUCK_CHANNEL`, after the priority channel, which it needs): which agents in
        view have stood still off their goals for T steps or more. `claim_channel=True` adds a
        last one (the claim channel, above): the cells that agents ahead of this one in PIBT's
        order would step into next."""
        if not isinstance(instance, Instance):
            raise TypeError(f"GridEnv needs a sigma.grid.Instance, got {type(instance).__name__}")
        if obs_radius < 0:
            raise ValueError(f"obs_radius must be >= 0, got {obs_radius}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if isinstance(stuck_steps, bool) or not isinstance(stuck_steps, int | np.integer) \
                or stuck_steps < 0:
            raise ValueError(f"stuck_steps must be an integer >= 0 (0: no stuck channel), got "
                             f"{stuck_steps!r}")
        if stuck_steps and not priority_channel:
            raise ValueError("stuck_steps: the stuck channel comes after the priority channel "
                             "(channel 7); it needs priority_channel=True")
        self.instance = instance
        self.obs_radius = int(obs_radius)
        self.max_steps = int(max_steps)
        self.rewards = rewards if rewards is not None else RewardConfig()
        self.rotations = bool(rotations)
        r = self.obs_radius
        k = 2 * r + 1
        n = instance.n_agents
        h, w = instance.shape

        self.priority_channel = bool(priority_channel)
        self.stuck_steps = int(stuck_steps)
        self.claim_channel = bool(claim_channel)
        heuristic, start_distance = heuristic_maps(instance.map, instance.goals, instance.starts)
        self._tiebreak = priority_tiebreaks(start_distance)
        heuristic_padded = np.zeros((n, 4, h + 2 * r, w + 2 * r), dtype=bool)
        heuristic_padded[:, :, r : r + h, r : r + w] = heuristic
        obstacles_padded = np.ones((h + 2 * r, w + 2 * r), dtype=bool)
        obstacles_padded[r : r + h, r : r + w] = instance.map == 1
        heuristic_padded.flags.writeable = obstacles_padded.flags.writeable = False
        self._heuristic_padded, self._obstacles_padded = heuristic_padded, obstacles_padded
        self._agents_padded = np.zeros((h + 2 * r, w + 2 * r), dtype=bool)
        self._agent_ids = np.arange(n)
        # Each agent's rank in PIBT's order (0 first) at its cell, n where no agent stands.
        self._rank_padded = np.full((h + 2 * r, w + 2 * r), n, dtype=np.int64)
        self._stuck_padded = np.zeros((h + 2 * r, w + 2 * r), dtype=bool)
        # The best (lowest) rank of the agents claiming each cell, n where none does.
        self._claim_padded = np.full((h + 2 * r, w + 2 * r), n, dtype=np.int64)
        self._make_views()
        self._obs = np.empty((n, self.obs_channels, k, k), dtype=bool)
        self.reset()

    _VIEWS = ("_heuristic_fov", "_obstacle_fov", "_agent_fov", "_rank_fov", "_stuck_fov",
              "_claim_fov")

    def _make_views(self) -> None:
        """The window views: [row, col] of a view is the field of view centred on map cell
        (row, col) of its padded grid. Views, not copies: `observe` writes the agents (ranks,
        stuck marks, claims) into the padded grids and reads them through these."""
        k = 2 * self.obs_radius + 1
        self._heuristic_fov = sliding_window_view(self._heuristic_padded, (k, k), axis=(2, 3))
        self._obstacle_fov = sliding_window_view(self._obstacles_padded, (k, k))
        self._agent_fov = sliding_window_view(self._agents_padded, (k, k))
        self._rank_fov = sliding_window_view(self._rank_padded, (k, k))
        self._stuck_fov = sliding_window_view(self._stuck_padded, (k, k))
        self._claim_fov = sliding_window_view(self._claim_padded, (k, k))

    def __deepcopy__(self, memo: dict) -> GridEnv:
        """An independent env in the same state. numpy's deepcopy turns a view into a copy of
        what it shows, which would cut the window views off their padded grids (a copy that
        observes no agents); so the views are made anew on the copied grids. The heuristic and
        obstacle grids never change after construction (read-only) and are shared."""
        new = object.__new__(type(self))
        memo[id(self)] = new
        shared = {"_heuristic_padded", "_obstacles_padded", "instance"}
        for name, value in self.__dict__.items():
            if name in self._VIEWS:
                continue
            setattr(new, name, value if name in shared else copy.deepcopy(value, memo))
        new._make_views()
        return new

    @property
    def n_agents(self) -> int:
        return self.instance.n_agents

    @property
    def positions(self) -> np.ndarray:
        """(n, 2) current cells (a copy)."""
        return self._positions.copy()

    @property
    def goals(self) -> np.ndarray:
        """(n, 2) goal cells (read-only)."""
        return self.instance.goals

    @property
    def on_goal(self) -> np.ndarray:
        return np.all(self._positions == self.instance.goals, axis=1)

    @property
    def done(self) -> bool:
        return self._done

    @property
    def obs_channels(self) -> int:
        return obs_channel_count(self.priority_channel, self.stuck_steps, self.claim_channel)

    @property
    def priorities(self) -> np.ndarray:
        """(n,) PIBT's priorities in the current state, as `sigma.planners.PIBT` computes them
        for its next step from here (the rule: `sigma.grid.rules`): eps_i (`priority_tiebreaks`)
        plus the number of states, this one included, since agent i last stood on its goal
        (eps_i on it). Higher goes first; equal priorities go by agent index. What a robot
        knows of itself (how long it has been on its way), and what the priority channel shows
        of others."""
        return self._priorities.copy()

    @property
    def arrival_steps(self) -> np.ndarray:
        """(n,) the step count at which each agent last stepped onto its goal (0: it started
        there and never left); meaningful for the agents now on their goals."""
        return self._arrived_at.copy()

    @property
    def sum_of_costs(self) -> int:
        """The episode's sum of costs so far: for each agent, the step it reached its goal for
        good (its last arrival) if it stands there now, otherwise the steps taken. An agent
        that starts on its goal and stays costs 0."""
        return int(np.where(self.on_goal, self._arrived_at, self.steps).sum())

    @property
    def ranks(self) -> np.ndarray:
        """(n,) each agent's place in PIBT's order by `priorities` (0 goes first)."""
        return priority_ranks(self._priorities)

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        """Put every agent back on its start; returns `observe()`."""
        self._positions = self.instance.starts.copy()
        self.steps = 0
        self._done = False
        self._since_goal, self._priorities = advance_priorities(
            self._tiebreak, np.zeros(self.n_agents, dtype=np.int64), self.on_goal)
        self._arrived_at = np.zeros(self.n_agents, dtype=np.int64)
        self._still = np.zeros(self.n_agents, dtype=np.int64)
        return self.observe()

    @property
    def still(self) -> np.ndarray:
        """(n,) steps each agent has stood in its cell off its goal, up to now (0 on its goal
        and after a move); what the stuck channel reads."""
        return self._still.copy()

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """(obs, pos): obs (n, C, 2r+1, 2r+1) bool (C = `obs_channels`), pos (n, 2) int64
        (copies)."""
        r = self.obs_radius
        rows, cols = self._positions[:, 0], self._positions[:, 1]
        self._agents_padded[rows + r, cols + r] = True
        obs = self._obs
        obs[:, 0] = self._agent_fov[rows, cols]
        obs[:, 0, r, r] = False  # the agent itself is not an "other agent"
        obs[:, 1] = self._obstacle_fov[rows, cols]
        obs[:, 2:OBS_CHANNELS] = self._heuristic_fov[self._agent_ids, :, rows, cols]
        self._agents_padded[rows + r, cols + r] = False
        ranks = self.ranks if self.priority_channel or self.claim_channel else None
        if self.priority_channel:
            self._rank_padded[rows + r, cols + r] = ranks
            obs[:, PRIORITY_CHANNEL] = self._rank_fov[rows, cols] < ranks[:, None, None]
            self._rank_padded[rows + r, cols + r] = self.n_agents
        if self.stuck_steps:
            self._stuck_padded[rows + r, cols + r] = self._still >= self.stuck_steps
            obs[:, STUCK_CHANNEL] = self._stuck_fov[rows, cols]
            self._stuck_padded[rows + r, cols + r] = False
        if self.claim_channel:
            # every agent's one-step-closer cells (its heuristic channels at its own cell)
            closer = obs[:, 2:OBS_CHANNELS, r, r]
            who, d = np.nonzero(closer)
            cr, cc = rows[who] + _NEIGHBOUR_ROWS[d] + r, cols[who] + _NEIGHBOUR_COLS[d] + r
            np.minimum.at(self._claim_padded, (cr, cc), ranks[who])
            obs[:, -1] = self._claim_fov[rows, cols] < ranks[:, None, None]
            self._claim_padded[cr, cc] = self.n_agents
        return obs.copy(), self._positions.copy()

    def advance_to(self, positions: object) -> tuple[np.ndarray, np.ndarray]:
        """Take one step whose outcome another simulator decided (POGEMA, a fleet): every agent
        is now at `positions` (n, 2), one move or a stay from where it was. The step count, goal
        bookkeeping and `done` advance as in `step`, with no rewards; returns `observe()`.
        Positions that no step of this grid can reach (off the map, on an obstacle, two agents
        in one cell, a jump of more than one cell, two agents swapping cells) raise ValueError
        naming the agent."""
        if self._done:
            raise RuntimeError("advance_to() called on a finished episode; call reset() first")
        pos = np.asarray(positions)
        n = self.n_agents
        if pos.shape != (n, 2) or not np.issubdtype(pos.dtype, np.integer):
            raise ValueError(f"expected ({n}, 2) integer cells, got shape {pos.shape} "
                             f"dtype {pos.dtype}")
        pos = pos.astype(np.int64)
        h, w = self.instance.shape
        inside = (pos[:, 0] >= 0) & (pos[:, 0] < h) & (pos[:, 1] >= 0) & (pos[:, 1] < w)
        bad = ~inside
        bad[inside] = self.instance.map[pos[inside, 0], pos[inside, 1]] != 0
        jump = np.abs(pos - self._positions).sum(axis=1) > 1
        cells = pos[:, 0] * w + pos[:, 1]
        order = np.argsort(cells, kind="stable")
        shared = np.zeros(n, dtype=bool)
        same = cells[order[1:]] == cells[order[:-1]]
        shared[order[1:][same]] = True
        first = np.full(n, -1, dtype=np.int64)  # for a shared cell: the agent listed before
        first[order[1:][same]] = order[:-1][same]
        # a swap: the agent whose old cell I entered entered mine
        old = self._positions[:, 0] * w + self._positions[:, 1]
        holder = np.full(h * w, -1, dtype=np.int64)
        holder[old] = np.arange(n)
        moved = (cells != old) & ~bad & ~jump
        other = np.where(moved, holder[np.where(moved, cells, 0)], -1)
        swap = (other >= 0) & (cells[np.maximum(other, 0)] == old)
        problem = bad | jump | shared | swap
        if problem.any():
            i = int(np.argmax(problem))
            where = f"agent {i}: {tuple(int(v) for v in pos[i])}"
            if bad[i]:
                raise ValueError(f"{where} is off the {h} x {w} map or on an obstacle")
            if jump[i]:
                raise ValueError(f"{where} is more than one move from "
                                 f"{tuple(int(v) for v in self._positions[i])}")
            if shared[i]:
                raise ValueError(f"{where} is also agent {int(first[i])}'s cell")
            raise ValueError(f"{where}: agent {i} and agent {int(other[i])} swapped cells, "
                             f"which the rules cancel")
        was_on_goal = self.on_goal
        stayed = (pos == self._positions).all(axis=1)
        self._positions = pos
        self.steps += 1
        on_goal = self.on_goal
        self._still = np.where(stayed & ~on_goal, self._still + 1, 0)
        self._arrived_at[on_goal & ~was_on_goal] = self.steps
        self._since_goal, self._priorities = advance_priorities(self._tiebreak,
                                                                self._since_goal, on_goal)
        self._done = bool(on_goal.all()) or self.steps >= self.max_steps
        return self.observe()

    def step(
        self, actions: object
    ) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray, bool, StepInfo]:
        """Apply one joint action. Returns ((obs, pos), rewards (n,) float32, done, info)."""
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        actions = check_actions(actions, self.n_agents)
        was_on_goal = self.on_goal
        before = self._positions
        self._positions, collided = resolve_moves(self.instance.map, self._positions, actions,
                                                 self.rotations)
        self.steps += 1
        on_goal = self.on_goal
        self._still = np.where((self._positions == before).all(axis=1) & ~on_goal,
                               self._still + 1, 0)
        self._arrived_at[on_goal & ~was_on_goal] = self.steps
        self._since_goal, self._priorities = advance_priorities(self._tiebreak,
                                                                self._since_goal, on_goal)
        success = bool(on_goal.all())
        timeout = not success and self.steps >= self.max_steps
        self._done = success or timeout
        rewards = step_rewards(actions, collided, was_on_goal, success, self.rewards)
        info = StepInfo(self.steps, collided, on_goal, success, timeout)
        return self.observe(), rewards, self._done, info
