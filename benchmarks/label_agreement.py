"""Where a learned policy parts from its expert: greedy rollouts on the test sets with PIBT run
beside them as a DAgger actor runs it (the expert's move and its tied moves for every agent in
every state the policy reaches), and each agent-step sorted by what the agent sees:

- on goal;
- free: off its goal, no other agent in any cell one step closer to its goal;
- blocked: off its goal, another agent in a cell one step closer. There the expert either
  *proceeds* (a move one step closer) or *yields* (a wait or a move that is not closer).

For each kind: the share of agent-steps and how often the policy's greedy action is one the
expert accepts (its move or a tied one). Where the expert yields, what the policy did instead
(push: a move into an agent's cell one step closer; wait; another move).

    python benchmarks/label_agreement.py [CHECKPOINT] [--size 40] [--agents 16 32] [--limit 30]
        [--steps 128]

`--steps` counts only each episode's first steps (a gridlocked episode repeats one state for
hundreds of steps; the first ones are where it got there).
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np
import torch

from sigma.grid import GridEnv, blocked
from sigma.grid.env import OBS_CHANNELS
from sigma.grid.testsets import load_testset
from sigma.planners.pibt import PIBT
from sigma.policy import SigmaPolicy

# the four moves' neighbour cells in the field of view, relative to its centre (up down left right)
_NEIGHBOURS = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]])


def classify(obs: np.ndarray, on_goal: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kind, closer, occupied) for every agent from its observation (n, C, k, k): kind 0 on
    goal, 1 free, 2 blocked (`sigma.grid.blocked`); closer (n, 5) bool, the actions one step
    closer to its goal (stay never is); occupied (n, 4) bool, another agent in the cell up,
    down, left, right."""
    r = obs.shape[-1] // 2
    closer = obs[:, 2:OBS_CHANNELS, r, r].astype(bool)  # (n, 4)
    occupied = obs[:, 0, r + _NEIGHBOURS[:, 0], r + _NEIGHBOURS[:, 1]].astype(bool)  # (n, 4)
    kind = np.where(on_goal, 0, np.where(blocked(obs), 2, 1))
    return kind, np.concatenate([np.zeros((len(obs), 1), bool), closer], axis=1), occupied


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", type=Path, default=None)
    p.add_argument("--size", type=int, default=40)
    p.add_argument("--agents", type=int, nargs="+", default=[16, 32])
    p.add_argument("--limit", type=int, default=30, help="instances per setting (all: 200)")
    p.add_argument("--steps", type=int, default=128, help="first steps of each episode counted")
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = SigmaPolicy.load(args.checkpoint)
    names = ("on goal", "free", "blocked, expert proceeds", "blocked, expert yields")
    for n in args.agents:
        count = np.zeros(4, np.int64)
        agree = np.zeros(4, np.int64)
        instead: collections.Counter[str] = collections.Counter()
        solved = 0
        instances = load_testset(args.size, n)[:args.limit]
        for k, inst in enumerate(instances):
            env = GridEnv(inst, max_steps=512, **policy.env_options())
            expert = PIBT(inst, seed=k)
            obs, pos = env.observe()
            policy.reset()
            done = bool(env.on_goal.all())
            while not done:
                actions = policy.act(obs, pos)
                if env.steps < args.steps:
                    label, tied = expert.next_actions_and_ties(pos)
                    accepted = (tied[:, None] >> np.arange(5)) & 1 != 0
                    accepted[np.arange(n), label] = True
                    kind, closer, occupied = classify(obs, env.on_goal)
                    yields = (kind == 2) & ~closer[np.arange(n), label]
                    kind = np.where(yields, 3, kind)
                    ok = accepted[np.arange(n), actions]
                    np.add.at(count, kind, 1)
                    np.add.at(agree, kind, ok)
                    wrong = yields & ~ok
                    moved = np.clip(actions - 1, 0, 3)
                    push = wrong & (actions > 0) & closer[np.arange(n), actions] \
                        & occupied[np.arange(n), moved]
                    instead["push"] += int(push.sum())
                    instead["wait"] += int((wrong & (actions == 0)).sum())
                    instead["other move"] += int((wrong & (actions > 0) & ~push).sum())
                else:
                    expert.next_actions(pos)  # the expert's priorities follow the episode
                (obs, pos), _, done, _ = env.step(actions)
            solved += int(env.on_goal.all())
        total = count.sum()
        print(f"{args.size} x {args.size}, {n} agents, {len(instances)} instances "
              f"(SR {100 * solved / len(instances):.1f} %), first {args.steps} steps: "
              f"{total} agent-steps")
        for name, c, a in zip(names, count, agree, strict=True):
            print(f"  {name:26s} {100 * c / total:5.1f} % of agent-steps, "
                  f"policy agrees {100 * a / max(c, 1):5.1f} %")
        yielded = count[3] - agree[3]
        print("  where the expert yields and the policy does not: "
              + ", ".join(f"{k} {100 * v / max(yielded, 1):.0f} %" for k, v in instead.items()))


if __name__ == "__main__":
    main()
