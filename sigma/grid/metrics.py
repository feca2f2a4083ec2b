"""The paper's metrics: EL (episode length, the step limit for a failed episode), AR (fraction
of agents on their goals at the end) and SR (fraction of episodes fully solved); and the sum of
costs (SoC) that POGEMA's protocol and most MAPF papers report beside the success rate.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EpisodeResult:
    """One episode's outcome."""

    success: bool
    steps: int
    """Steps taken (equals max_steps when the episode timed out)."""
    arrived: int
    """Agents on their goals at the end."""
    n_agents: int
    max_steps: int
    makespan_lower_bound: int = 0
    sum_of_costs: int | None = None
    """Sum over agents of the step each reached its goal for good, the steps taken for an agent
    not on its goal at the end (`GridEnv.sum_of_costs`); None where no run was executed (a
    classical planner that returned no plan)."""

    @property
    def episode_length(self) -> int:
        return self.steps if self.success else self.max_steps

    @property
    def arrival_rate(self) -> float:
        return self.arrived / self.n_agents

    @classmethod
    def from_env(cls, env) -> EpisodeResult:
        """Read the result off a `GridEnv` whose episode has ended (or been stopped)."""
        on_goal = env.on_goal
        return cls(
            success=bool(on_goal.all()),
            steps=int(env.steps),
            arrived=int(on_goal.sum()),
            n_agents=env.n_agents,
            max_steps=env.max_steps,
            makespan_lower_bound=env.instance.makespan_lower_bound,
            sum_of_costs=env.sum_of_costs,
        )


@dataclass(frozen=True)
class Metrics:
    """EL / AR / SR over a set of episodes, plus the mean makespan lower bound."""

    episode_length: float
    arrival_rate: float
    success_rate: float
    makespan_lower_bound: float
    episodes: int
    sum_of_costs: float | None = None
    """Mean SoC over the episodes that have one (None: none has)."""
    sum_of_costs_episodes: int = 0
    """How many episodes the SoC mean is over."""

    def __str__(self) -> str:
        return (f"EL {self.episode_length:.2f}  AR {100 * self.arrival_rate:.2f}%  "
                f"SR {100 * self.success_rate:.0f}%  (LB {self.makespan_lower_bound:.2f}, "
                f"{self.episodes} episodes)")


def summarize(results: Iterable[EpisodeResult]) -> Metrics:
    results = list(results)
    if not results:
        raise ValueError("summarize: no episodes")
    costs = [r.sum_of_costs for r in results if r.sum_of_costs is not None]
    return Metrics(
        episode_length=float(np.mean([r.episode_length for r in results])),
        arrival_rate=float(np.mean([r.arrival_rate for r in results])),
        success_rate=float(np.mean([r.success for r in results])),
        makespan_lower_bound=float(np.mean([r.makespan_lower_bound for r in results])),
        episodes=len(results),
        sum_of_costs=float(np.mean(costs)) if costs else None,
        sum_of_costs_episodes=len(costs),
    )
