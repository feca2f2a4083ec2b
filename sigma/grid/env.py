"""`GridEnv`: the DHC/SIGMA grid world as the policy sees it, driven like DHC's env.

`observe()` gives every agent's field of view (other agents, obstacles, four heuristic
channels) and positions; `step(actions)` applies the rules of `sigma.grid.rules`. The env takes
a validated `Instance`; it never builds maps or samples agents itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .distances import heuristic_maps
from .instance import Instance
from .rules import RewardConfig, check_actions, resolve_moves, step_rewards

OBS_CHANNELS = 6
"""0 other agents, 1 obstacles (outside the map counts as obstacle), 2-5 heuristic
up / down / left / right."""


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

    obs from `observe()` is (n, 6, 2r+1, 2r+1) bool, pos is (n, 2) int64 row/col.
    """

    def __init__(
        self,
        instance: Instance,
        obs_radius: int = 4,
        max_steps: int = 512,
        rewards: RewardConfig | None = None,
        rotations: bool = True,
    ) -> None:
        """`rotations=False` cancels rotations of agents (see `resolve_moves`): what a fleet
        of robots, which can be late, needs from a plan."""
        if not isinstance(instance, Instance):
            raise TypeError(f"GridEnv needs a sigma.grid.Instance, got {type(instance).__name__}")
        if obs_radius < 0:
            raise ValueError(f"obs_radius must be >= 0, got {obs_radius}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.instance = instance
        self.obs_radius = int(obs_radius)
        self.max_steps = int(max_steps)
        self.rewards = rewards if rewards is not None else RewardConfig()
        self.rotations = bool(rotations)
        r = self.obs_radius
        k = 2 * r + 1
        n = instance.n_agents
        h, w = instance.shape

        heuristic, _ = heuristic_maps(instance.map, instance.goals)
        heuristic_padded = np.zeros((n, 4, h + 2 * r, w + 2 * r), dtype=bool)
        heuristic_padded[:, :, r : r + h, r : r + w] = heuristic
        obstacles_padded = np.ones((h + 2 * r, w + 2 * r), dtype=bool)
        obstacles_padded[r : r + h, r : r + w] = instance.map == 1
        self._agents_padded = np.zeros((h + 2 * r, w + 2 * r), dtype=bool)
        # Window views: [row, col] of a view is the field of view centred on map cell (row, col).
        self._heuristic_fov = sliding_window_view(heuristic_padded, (k, k), axis=(2, 3))
        self._obstacle_fov = sliding_window_view(obstacles_padded, (k, k))
        self._agent_fov = sliding_window_view(self._agents_padded, (k, k))
        self._agent_ids = np.arange(n)
        self._obs = np.empty((n, OBS_CHANNELS, k, k), dtype=bool)
        self.reset()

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

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        """Put every agent back on its start; returns `observe()`."""
        self._positions = self.instance.starts.copy()
        self.steps = 0
        self._done = False
        return self.observe()

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """(obs, pos): obs (n, 6, 2r+1, 2r+1) bool, pos (n, 2) int64 (copies)."""
        r = self.obs_radius
        rows, cols = self._positions[:, 0], self._positions[:, 1]
        self._agents_padded[rows + r, cols + r] = True
        obs = self._obs
        obs[:, 0] = self._agent_fov[rows, cols]
        obs[:, 0, r, r] = False  # the agent itself is not an "other agent"
        obs[:, 1] = self._obstacle_fov[rows, cols]
        obs[:, 2:] = self._heuristic_fov[self._agent_ids, :, rows, cols]
        self._agents_padded[rows + r, cols + r] = False
        return obs.copy(), self._positions.copy()

    def step(
        self, actions: object
    ) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray, bool, StepInfo]:
        """Apply one joint action. Returns ((obs, pos), rewards (n,) float32, done, info)."""
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        actions = check_actions(actions, self.n_agents)
        was_on_goal = self.on_goal
        self._positions, collided = resolve_moves(self.instance.map, self._positions, actions,
                                                 self.rotations)
        self.steps += 1
        on_goal = self.on_goal
        success = bool(on_goal.all())
        timeout = not success and self.steps >= self.max_steps
        self._done = success or timeout
        rewards = step_rewards(actions, collided, was_on_goal, success, self.rewards)
        info = StepInfo(self.steps, collided, on_goal, success, timeout)
        return self.observe(), rewards, self._done, info
