"""The grid world as a PettingZoo `ParallelEnv` (extra `pettingzoo`).

    from sigma.interop.pettingzoo_env import SigmaGridParallelEnv
    env = SigmaGridParallelEnv(map_size=20, n_agents=8)      # a fresh room instance per reset
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Agents are `agent_0` .. `agent_{n-1}`, in the instance's agent order (which decides DHC's
collision rule). Each agent observes a dict: `fov` (the policy's field of view, C x k x k in
{0, 1}: other agents, obstacles, four heuristic channels), `position` and `goal` (row, col).
Actions are `Discrete(5)`: stay, up, down, left, right. Rewards are the paper's table. The
episode is one cooperative MDP: it terminates for every agent at once, when all stand on their
goals (agents stay on their goals and may have to step aside, as in DHC and POGEMA's MAPF
mode), and is truncated for every agent at once at the step limit.

A shipped SIGMA acts on these observations directly: `SigmaPolicy.act(*env.joint(obs))`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sigma.grid import GridEnv, Instance, obs_channel_count, room_map, sample_instance
from sigma.grid.rules import ACTION_NAMES

from . import require

_pz = require("pettingzoo", "pettingzoo")
_spaces = require("gymnasium.spaces", "pettingzoo")


class SigmaGridParallelEnv(_pz.ParallelEnv):
    """PettingZoo's parallel API over `GridEnv`.

    `instances`: one `Instance`, a sequence of them (each reset draws one with the reset's
    seed; all need the same agent count), or None: each reset generates a room map of
    `map_size` cells and samples `n_agents` on it (DHC's sampling), seeded by the reset.
    """

    metadata = {"name": "sigma_grid_v0", "render_modes": ["ansi"], "is_parallelizable": True}

    def __init__(self, instances: Instance | Sequence[Instance] | None = None, *,
                 map_size: int = 20, n_agents: int = 8, obs_radius: int = 4,
                 max_steps: int = 512, priority_channel: bool = False, stuck_steps: int = 0,
                 claim_channel: bool = False,
                 render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        if isinstance(instances, Instance):
            instances = [instances]
        if instances is not None:
            instances = list(instances)
            if not instances:
                raise ValueError("instances: an empty sequence (give at least one, or None)")
            for i, inst in enumerate(instances):
                if not isinstance(inst, Instance):
                    raise TypeError(f"instances[{i}]: a sigma.grid.Instance, got "
                                    f"{type(inst).__name__}")
            counts = sorted({inst.n_agents for inst in instances})
            if len(counts) > 1:
                raise ValueError(f"instances: every instance needs the same agent count "
                                 f"(PettingZoo's possible_agents), got {counts}")
            n_agents = counts[0]
            shapes = [inst.shape for inst in instances]
            h, w = max(s[0] for s in shapes), max(s[1] for s in shapes)
        else:
            if map_size < 4:
                raise ValueError(f"map_size must be >= 4, got {map_size}")
            if n_agents < 1:
                raise ValueError(f"n_agents must be >= 1, got {n_agents}")
            h = w = int(map_size)
        self.instances = instances
        self.map_size = int(map_size)
        self.obs_radius = int(obs_radius)
        self.max_steps = int(max_steps)
        self.priority_channel = bool(priority_channel)
        if stuck_steps and not priority_channel:
            raise ValueError("stuck_steps: the stuck channel comes after the priority channel; "
                             "it needs priority_channel=True")
        self.stuck_steps = int(stuck_steps)
        self.claim_channel = bool(claim_channel)
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(int(n_agents))]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        k = 2 * self.obs_radius + 1
        channels = obs_channel_count(self.priority_channel, self.stuck_steps, self.claim_channel)
        cell = _spaces.Box(low=0, high=np.array([h - 1, w - 1]), shape=(2,), dtype=np.int64)
        self._observation_space = _spaces.Dict({
            "fov": _spaces.MultiBinary([channels, k, k]),
            "position": cell,
            "goal": cell,
        })
        self._action_space = _spaces.Discrete(len(ACTION_NAMES))
        self.state_space = _spaces.Box(low=0, high=1, shape=(3, h, w), dtype=np.int8)
        self._rng = np.random.default_rng()
        self.env: GridEnv | None = None

    # PettingZoo requires the very same space object for an agent on every call: every agent
    # shares one.
    def observation_space(self, agent: str):
        self._check_agent(agent)
        return self._observation_space

    def action_space(self, agent: str):
        self._check_agent(agent)
        return self._action_space

    def _check_agent(self, agent: str) -> None:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r} (agents are agent_0 .. "
                           f"agent_{len(self.possible_agents) - 1})")

    def reset(self, seed: int | None = None, options: Mapping[str, Any] | None = None):
        """A new episode: `options={"instance": inst}` plays that instance (same agent count);
        otherwise one is drawn as the constructor says, from the seeded generator."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        inst = (options or {}).get("instance")
        if inst is not None:
            h, w = self.state_space.shape[1:]
            if not isinstance(inst, Instance) or inst.n_agents != len(self.possible_agents) \
                    or inst.shape[0] > h or inst.shape[1] > w:
                raise ValueError(f"options['instance']: a sigma.grid.Instance with "
                                 f"{len(self.possible_agents)} agents on at most {h} x {w} "
                                 f"cells (the env's spaces), got {inst!r}")
        elif self.instances is not None:
            inst = self.instances[int(self._rng.integers(len(self.instances)))]
        else:
            draw = int(self._rng.integers(2**31))
            grid = room_map(self.map_size, seed=draw)
            inst = sample_instance(grid, len(self.possible_agents), seed=draw)
        self.env = GridEnv(inst, obs_radius=self.obs_radius, max_steps=self.max_steps,
                           priority_channel=self.priority_channel, stuck_steps=self.stuck_steps,
                           claim_channel=self.claim_channel)
        self.agents = list(self.possible_agents)
        obs, pos = self.env.observe()
        on_goal = self.env.on_goal
        infos = {a: {"on_goal": bool(on_goal[i]), "collided": False, "steps": 0}
                 for a, i in self._index.items()}
        return self._observations(obs, pos), infos

    def step(self, actions: Mapping[str, Any]):
        if self.env is None or not self.agents:
            raise RuntimeError("step() with no live agents: call reset() first")
        unknown = [a for a in actions if a not in self._index]
        missing = [a for a in self.agents if a not in actions]
        if unknown or missing:
            raise ValueError("actions: one per live agent; "
                             + (f"unknown {unknown[:3]} " if unknown else "")
                             + (f"missing {missing[:3]}" if missing else ""))
        names = list(actions)
        given = [actions[a] for a in names]
        ok = np.array([np.ndim(v) == 0 and np.issubdtype(np.asarray(v).dtype, np.integer)
                       for v in given], dtype=bool)
        values = np.array([int(v) if good else -1 for v, good in zip(given, ok, strict=True)],
                          dtype=np.int64)
        bad = ~ok | (values < 0) | (values >= len(ACTION_NAMES))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"actions[{names[i]!r}]: {given[i]!r} is not an action 0..4 "
                             f"({', '.join(ACTION_NAMES)})")
        joint = np.zeros(len(self.possible_agents), dtype=np.int64)
        joint[[self._index[a] for a in names]] = values
        (obs, pos), rewards, done, info = self.env.step(joint)
        agents = self.agents
        observations = self._observations(obs, pos)
        reward = {a: float(rewards[self._index[a]]) for a in agents}
        terminated = {a: bool(info.success) for a in agents}
        truncated = {a: bool(info.timeout) for a in agents}
        infos = {a: {"on_goal": bool(info.on_goal[self._index[a]]),
                     "collided": bool(info.collided[self._index[a]]), "steps": info.steps}
                 for a in agents}
        if done:
            self.agents = []
        return observations, reward, terminated, truncated, infos

    def _observations(self, obs: np.ndarray, pos: np.ndarray) -> dict[str, dict]:
        fov = obs.astype(np.int8)
        goals = self.env.goals
        return {a: {"fov": fov[i], "position": pos[i].copy(), "goal": goals[i].copy()}
                for a, i in self._index.items()}

    def joint(self, observations: Mapping[str, Mapping[str, np.ndarray]],
              ) -> tuple[np.ndarray, np.ndarray]:
        """(obs (n, C, k, k) bool, pos (n, 2)) in agent order: what `SigmaPolicy.act` takes."""
        try:
            rows = [observations[a] for a in self.possible_agents]
        except KeyError as exc:
            raise ValueError(f"observations: no entry for {exc.args[0]!r}") from None
        return (np.stack([r["fov"] for r in rows]).astype(bool),
                np.stack([r["position"] for r in rows]).astype(np.int64))

    def state(self) -> np.ndarray:
        """(3, H, W) int8: obstacles, agents, goals; a map smaller than the env's largest is
        padded with obstacles."""
        if self.env is None:
            raise RuntimeError("state() before reset()")
        out = np.zeros(self.state_space.shape, dtype=np.int8)
        out[0] = 1
        h, w = self.env.instance.shape
        out[0, :h, :w] = self.env.instance.map
        pos, goals = self.env.positions, self.env.goals
        out[1, pos[:, 0], pos[:, 1]] = 1
        out[2, goals[:, 0], goals[:, 1]] = 1
        return out

    def render(self) -> str | None:
        """'ansi': the map as text, '#' obstacle, agents by index (last digit), goals '+'."""
        if self.render_mode is None or self.env is None:
            return None
        inst = self.env.instance
        rows = [["#" if v else "." for v in line] for line in inst.map]
        for r, c in self.env.goals:
            rows[r][c] = "+"
        for i, (r, c) in enumerate(self.env.positions):
            rows[r][c] = str(i % 10)
        return "\n".join("".join(line) for line in rows) + "\n"

    def close(self) -> None:
        self.env = None


def parallel_env(**kwargs: Any) -> SigmaGridParallelEnv:
    """PettingZoo's conventional constructor name."""
    return SigmaGridParallelEnv(**kwargs)
