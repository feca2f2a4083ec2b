"""How a learned policy fails: for every failed episode of a test set, what each agent still
off its goal did in the last `window` steps (stuck in one cell, back and forth between two,
or wandering), and how many stuck agents tried a move at every one of those steps.

    python benchmarks/failure_modes.py [CHECKPOINT] [--size 40] [--agents 4 8] [--window 60]

Greedy rollouts through `SigmaPolicy.act`, the paper's 512-step limit, the project's test sets.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np
import torch

from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.policy import SigmaPolicy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", type=Path, default=None)
    p.add_argument("--size", type=int, default=40)
    p.add_argument("--agents", type=int, nargs="+", default=[4, 8])
    p.add_argument("--limit", type=int, default=None, help="instances per setting (all: 200)")
    p.add_argument("--window", type=int, default=60)
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = SigmaPolicy.load(args.checkpoint)
    for n in args.agents:
        kinds: collections.Counter[str] = collections.Counter()
        failed = pushing = 0
        instances = load_testset(args.size, n)[:args.limit]
        for inst in instances:
            env = GridEnv(inst, max_steps=512, **policy.env_options())
            obs, pos = env.observe()
            policy.reset()
            cells, moves = [pos.copy()], []
            done = bool(env.on_goal.all())
            while not done:
                actions = policy.act(obs, pos)
                (obs, pos), _, done, _ = env.step(actions)
                cells.append(pos.copy())
                moves.append(actions)
            if env.on_goal.all():
                continue
            failed += 1
            last = np.array(cells)[-args.window:]  # (window, n, 2)
            tried = np.array(moves)[-args.window:] != 0
            for i in np.flatnonzero(~env.on_goal):
                distinct = len(np.unique(last[:, i], axis=0))
                kind = {1: "stuck", 2: "oscillating"}.get(distinct, "wandering")
                kinds[kind] += 1
                pushing += int(kind == "stuck" and tried[:, i].all())
        print(f"{args.size} x {args.size}, {n} agents: {failed} of {len(instances)} episodes "
              f"failed; agents off goal at the end: {sum(kinds.values())} ({dict(kinds)}); "
              f"stuck agents that tried a move at every one of the last {args.window} steps: "
              f"{pushing}", flush=True)


if __name__ == "__main__":
    main()
