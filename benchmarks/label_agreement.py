"""Where a learned policy parts from its expert: greedy rollouts on the test sets with PIBT run
beside them as a DAgger actor runs it (the expert's move and its tied moves for every agent in
every state the policy reaches), and each agent-step sorted by what the agent sees:

- on goal;
- free: off its goal, no other agent in any cell one step closer to its goal;
- blocked: off its goal, another agent in a cell one step closer. There the expert either
  *proceeds* (a move one step closer) or *yields* (a wait or a move that is not closer).

For each kind: the share of agent-steps and how often the policy's greedy action is one the
expert accepts (its move or a tied one). Where the expert yields, what the policy did instead
(push: a move into an agent's cell one step closer; wait; another move), and the yields split
three ways: head-on (a blocker has this agent's cell one step closer to its own goal: the
standoff), with every blocker ahead of this agent in PIBT's order (the priority rule at work in
view, which the priority channel shows), or not (PIBT yields because a blocker cannot make way,
for reasons beyond the view); or no blocker head-on (the cell ahead is taken by an agent that
is not heading for this one's cell: no standoff).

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


def _blockers(env: GridEnv, pos: np.ndarray, blocking: np.ndarray, obs: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """For the agents in the cells marked in `blocking` (n, 4: up down left right of each
    agent): (every one goes before this agent in PIBT's order (`GridEnv.ranks`), one of them
    has this agent's cell one step closer to its own goal: a head-on standoff), each (n,) bool;
    the first True and the second False where none is marked."""
    h, w = env.instance.shape
    at = np.full((h, w), -1, dtype=np.int64)
    at[pos[:, 0], pos[:, 1]] = np.arange(len(pos))
    cells = pos[:, None, :] + _NEIGHBOURS[None]
    inside = (cells >= 0).all(-1) & (cells[..., 0] < h) & (cells[..., 1] < w)
    who = np.where(inside, at[cells[..., 0].clip(0, h - 1), cells[..., 1].clip(0, w - 1)], -1)
    marked = blocking & (who >= 0)
    ranks = env.ranks
    ahead = ranks[who.clip(min=0)] < ranks[:, None]
    # the blocker in direction d reaches this agent's cell by the opposite move: up <-> down,
    # left <-> right (heuristic channels 2 + (d ^ 1) at the centre of its view)
    r = obs.shape[-1] // 2
    back = obs[who.clip(min=0), 2 + (np.arange(4) ^ 1)[None, :], r, r].astype(bool)
    return np.where(marked, ahead, True).all(axis=1), (marked & back).any(axis=1)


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
        split = collections.defaultdict(lambda: [0, 0])  # name: [agent-steps, agreed]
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
                    # A head-on yield where every blocker outranks this agent is PIBT's priority
                    # rule at work in view; where one does not, PIBT yields for what lies beyond
                    # (the blocker cannot make way), which no view shows.
                    outranked, head_on = _blockers(env, pos, closer[:, 1:] & occupied, obs)
                    for name, sub in (("head-on, outranked", yields & head_on & outranked),
                                      ("head-on, not outranked", yields & head_on & ~outranked),
                                      ("no blocker head-on", yields & ~head_on)):
                        split[name][0] += int(sub.sum())
                        split[name][1] += int((sub & ok).sum())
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
        for name, (c, a) in split.items():
            print(f"  expert yields, {name:30s} {100 * c / max(count[3], 1):5.1f} % of those, "
                  f"policy agrees {100 * a / max(c, 1):5.1f} %")


if __name__ == "__main__":
    main()
