"""Actors and the curriculum.

An actor plays episodes on freshly sampled instances with its own exploration rate (Ape-X:
actor i of N explores with eps_base ** (1 + alpha * i / (N - 1))) and hands them to the replay.
A demonstration actor plays the PIBT expert instead. A DAgger actor (Ross et al. 2011) plays the
policy and labels every state it visits with the action the PIBT expert would take there, so that
the demonstration term also covers the states the policy gets itself into (the expert's own
episodes never show how to get out of a deadlock it never enters); with `dagger_expert: lacam`
the label is instead the first move of LaCAM's plan from that state. The curriculum (DHC/SIGMA)
starts with a few agents on small maps and unlocks one more agent, or a map 5 cells larger,
whenever a setting's recent pass rate reaches the threshold.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from sigma.grid import GridEnv, Instance, random_map, room_map, sample_instance
from sigma.planners import PIBT
from sigma.planners.lacam import LaCAMPlanner
from sigma.policy import SigmaNetwork

from .config import TrainConfig
from .replay import Episode

Setting = tuple[int, int]  # (agents, map size)
ROLES = ("explore", "expert", "dagger")
LACAM_LABEL_TIME_LIMIT = 1.0
"""Seconds LaCAM may plan one DAgger label (every agent's move from one state): 0.02 / 0.04 /
0.12 s on average at 32 / 64 / 128 agents on 40 x 40 here (BENCHMARKS.md)."""


def actor_roles(cfg: TrainConfig) -> list[tuple[int, str]]:
    """(index, role) of every actor a recipe runs: exploring actors first, then the experts,
    then the DAgger actors."""
    roles = [(i, "explore") for i in range(cfg.num_actors)]
    roles += [(cfg.num_actors + i, "expert") for i in range(cfg.demo_actors)]
    base = cfg.num_actors + cfg.demo_actors
    roles += [(base + i, "dagger") for i in range(cfg.dagger_actors)]
    return roles


def actor_epsilon(cfg: TrainConfig, index: int) -> float:
    n = cfg.num_actors
    if n == 1:
        return cfg.epsilon_base
    return cfg.epsilon_base ** (1 + cfg.epsilon_alpha * index / (n - 1))


class Curriculum:
    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.results: dict[Setting, deque[bool]] = {
            (cfg.start_agents, cfg.start_size): deque(maxlen=cfg.pass_window)}

    @property
    def settings(self) -> list[Setting]:
        return sorted(self.results)

    def record(self, setting: Setting, success: bool) -> None:
        """Count an exploring actor's episode; unlock neighbours of settings that pass."""
        if setting not in self.results:
            return
        window = self.results[setting]
        window.append(bool(success))
        if len(window) == self.cfg.pass_window and np.mean(window) >= self.cfg.pass_rate:
            agents, size = setting
            if agents + 1 <= self.cfg.max_agents:
                self.results.setdefault((agents + 1, size), deque(maxlen=self.cfg.pass_window))
            if size + self.cfg.size_step <= self.cfg.max_size:
                self.results.setdefault((agents, size + self.cfg.size_step),
                                        deque(maxlen=self.cfg.pass_window))

    @property
    def finished(self) -> bool:
        """Every agent count passes on the largest map."""
        for agents in range(self.cfg.start_agents, self.cfg.max_agents + 1):
            window = self.results.get((agents, self.cfg.max_size))
            if window is None or len(window) < self.cfg.pass_window or \
                    np.mean(window) < self.cfg.pass_rate:
                return False
        return True

    def state_dict(self) -> dict:
        return {f"{a}x{s}": list(w) for (a, s), w in self.results.items()}

    def load_state_dict(self, state: dict) -> None:
        self.results = {}
        for key, values in state.items():
            a, s = (int(v) for v in key.split("x"))
            self.results[(a, s)] = deque(values, maxlen=self.cfg.pass_window)

    def describe(self) -> str:
        parts = [f"{a}@{s}:{np.mean(w) if w else 0:.2f}/{len(w)}"
                 for (a, s), w in sorted(self.results.items())]
        return " ".join(parts)


class Actor:
    """Plays episodes as its role says: 'explore' with a local copy of the network and its
    Ape-X epsilon, 'expert' with the PIBT expert, 'dagger' with the network (epsilon
    `dagger_epsilon`) while recording the expert's action for every agent at every step."""

    def __init__(self, cfg: TrainConfig, index: int, network: SigmaNetwork | None,
                 role: str = "explore", seed: int | None = None) -> None:
        if role not in ROLES:
            raise ValueError(f"actor role {role!r}: allowed {list(ROLES)}")
        self.cfg = cfg
        self.index = index
        self.role = role
        self.network = network
        self.epsilon = {"expert": 0.0, "dagger": cfg.dagger_epsilon}.get(
            role, actor_epsilon(cfg, index))
        self.rng = np.random.default_rng(seed if seed is not None else cfg.seed * 1000 + index)
        self.env_steps = 0

    @property
    def demo(self) -> bool:
        """Plays the expert: its episodes are demonstrations."""
        return self.role == "expert"

    def new_env(self, setting: Setting) -> GridEnv:
        agents, size = setting
        for _ in range(100):
            grid = (room_map(size, seed=self.rng) if self.cfg.map_kind == "room"
                    else random_map(size, seed=self.rng))
            try:
                inst = sample_instance(grid, agents, seed=self.rng)
                break
            except ValueError:
                continue
        else:
            raise RuntimeError(f"no {size} x {size} map with room for {agents} agents")
        net = self.cfg.network_config
        return GridEnv(inst, max_steps=self.cfg.max_episode_steps, **net.env_options())

    @torch.inference_mode()
    def play(self, setting: Setting, greedy: bool = False) -> Episode:
        if not self.demo and self.network is None:
            raise ValueError(f"actor {self.index} ({self.role}) has no network to play")
        env = self.new_env(setting)
        n = env.n_agents
        obs, pos = env.observe()
        obs_buf, pos_buf, act_buf, rew_buf, label_buf = [obs], [pos], [], [], []
        ties = self.cfg.imitation_ties
        tie_buf = []
        expert = (PIBT(env.instance, seed=int(self.rng.integers(2**31)))
                  if self.role != "explore" else None)
        lacam = (LaCAMPlanner(seed=int(self.rng.integers(2**31)))
                 if self.role == "dagger" and self.cfg.dagger_expert == "lacam" else None)
        hidden = None
        done, info = False, None
        while not done:
            if self.demo:
                actions, tied = _expert_step(expert, pos, ties)
                tie_buf += [tied] if ties else []
            else:
                dev = next(self.network.parameters()).device  # the learner's, when evaluating
                q, hidden, _, _ = self.network.step(
                    torch.from_numpy(obs).to(dev, torch.float32)[None],
                    torch.from_numpy(pos).to(dev)[None], hidden)
                actions = q[0].argmax(-1).cpu().numpy()
                if not greedy:
                    explore = self.rng.random(n) < self.epsilon
                    if self.role == "explore" and not self.cfg.explore_all_agents:
                        explore[1:] = False
                    actions = np.where(explore, self.rng.integers(0, 5, n), actions)
                if expert is not None:  # DAgger: what the expert would do here
                    label, tied = _expert_step(expert, pos, ties)
                    first = (lacam_first_moves(lacam, env.instance, pos)
                             if lacam is not None else None)
                    if first is not None:  # else PIBT's label stands
                        label = first
                        tied = None if tied is None else (1 << first).astype(np.uint8)
                    label_buf.append(label.astype(np.uint8))
                    tie_buf += [tied] if ties else []
            (obs, pos), rewards, done, info = env.step(actions)
            obs_buf.append(obs)
            pos_buf.append(pos)
            act_buf.append(actions.astype(np.uint8))
            rew_buf.append(rewards)
        self.env_steps += env.steps
        return Episode(obs=np.stack(obs_buf), pos=np.stack(pos_buf).astype(np.int16),
                       actions=np.stack(act_buf), rewards=np.stack(rew_buf).astype(np.float32),
                       success=bool(info.success), demo=self.demo, setting=setting,
                       actor=self.index,
                       expert=np.stack(label_buf) if self.role == "dagger" else None,
                       ties=np.stack(tie_buf) if tie_buf else None)


def _expert_step(expert: PIBT, pos: np.ndarray, ties: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The expert's actions from `pos`, and its tie masks where the recipe asks for them."""
    return expert.next_actions_and_ties(pos) if ties else (expert.next_actions(pos), None)


def lacam_first_moves(lacam: LaCAMPlanner, instance: Instance, pos: np.ndarray,
                      time_limit: float = LACAM_LABEL_TIME_LIMIT) -> np.ndarray | None:
    """(n,) the first move of LaCAM's plan from `pos` to `instance`'s goals; None where it finds
    no plan within `time_limit` seconds."""
    result = lacam.plan(Instance(instance.map, pos, instance.goals, name=instance.name),
                        time_limit=time_limit)
    if not result.success:
        return None
    return (result.plan.actions()[0] if result.plan.makespan
            else np.zeros(len(pos), dtype=np.int64))
