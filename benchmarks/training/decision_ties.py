"""Symmetry breaking at decision time: the shipped (or any) SIGMA policy, unshielded, where each
agent takes its greedy action, against the same policy where actions whose Q-value is within
`delta` of the agent's best are tied and one of them is taken at random. PIBT with a fixed tie
order livelocks in crowds (`pibt_ties.py`); a greedy policy is a fixed rule too. Success rate,
mean episode length and the share of decisions that had a tie, first instances of the 40 x 40
test sets, 512-step limit, float32, side by side.

    python benchmarks/training/decision_ties.py [--checkpoint P] [--agents 32 64] \
        [--limit 20] [--delta 0 0.05 0.2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.policy import SigmaPolicy, shipped_checkpoint


def rollout(policy: SigmaPolicy, inst, delta: float, rng: np.random.Generator,
            max_steps: int = 512) -> tuple[bool, int, float]:
    env = GridEnv(inst, max_steps=max_steps, **policy.env_options())
    policy.reset()
    obs, pos = env.observe()
    done, ties, decisions = bool(env.on_goal.all()), 0, 0
    while not done:
        actions = policy.act(obs, pos)
        if delta > 0:
            q = policy.last_q
            near = q >= q.max(axis=1, keepdims=True) - delta
            ties += int((near.sum(axis=1) > 1).sum())
            pick = np.where(near, rng.random(q.shape), -1.0)
            actions = pick.argmax(axis=1)
        decisions += len(actions)
        (obs, pos), _, done, _ = env.step(actions)
    return bool(env.on_goal.all()), env.steps, ties / max(decisions, 1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="policy (default: the shipped SIGMA)")
    p.add_argument("--agents", type=int, nargs="+", default=[32, 64])
    p.add_argument("--limit", type=int, default=20)
    p.add_argument("--delta", type=float, nargs="+", default=[0.0, 0.05, 0.2])
    args = p.parse_args()
    torch.set_num_threads(2)
    path = args.checkpoint or shipped_checkpoint("sigma")
    policy = SigmaPolicy.load(path)
    shown = args.checkpoint or "the shipped SIGMA"
    print(f"# decision ties: {shown}, 40 x 40, first {args.limit}, {time.strftime('%Y-%m-%d')}")
    print("| agents | delta | SR | mean steps | decisions with a tie | wall (s) |")
    print("|---|---|---|---|---|---|")
    for n in args.agents:
        insts = load_testset(40, n)[:args.limit]
        for delta in args.delta:
            rng = np.random.default_rng(0)
            t0 = time.perf_counter()
            runs = [rollout(policy, inst, delta, rng) for inst in insts]
            print(f"| {n} | {delta:g} | {100 * np.mean([r[0] for r in runs]):.0f} % | "
                  f"{np.mean([r[1] for r in runs]):.1f} | "
                  f"{100 * np.mean([r[2] for r in runs]):.1f} % | "
                  f"{time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
