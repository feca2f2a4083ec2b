"""Quick greedy evaluation of a policy checkpoint on the shipped room test sets, in the paper's
protocol (512-step limit): EL / AR / SR per setting. The full evaluation suite is sigma.eval's
job; this is for reading a training run's progress.

    python benchmarks/eval_policy_quick.py CHECKPOINT [--sizes 20 40] [--agents 4 8] [--limit 50]
"""

from __future__ import annotations

import argparse
import time

import torch

from sigma.grid import GridEnv
from sigma.grid.metrics import EpisodeResult, summarize
from sigma.grid.testsets import load_testset
from sigma.policy import SigmaPolicy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("checkpoint")
    p.add_argument("--sizes", type=int, nargs="+", default=[20, 40])
    p.add_argument("--agents", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--limit", type=int, default=50)
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = SigmaPolicy.load(args.checkpoint)
    print(f"# {args.checkpoint}: {policy.config.variant}, updates {policy.meta.get('updates')}, "
          f"{time.strftime('%Y-%m-%d')}")
    print("| map | agents | EL | AR | SR | episodes |")
    print("|---|---|---|---|---|---|")
    for size in args.sizes:
        for n in args.agents:
            results = []
            for inst in load_testset(size, n)[: args.limit]:
                env = GridEnv(inst, obs_radius=policy.config.obs_radius, max_steps=512)
                policy.reset()
                obs, pos = env.observe()
                done = False
                while not done:
                    (obs, pos), _, done, _ = env.step(policy.act(obs, pos))
                results.append(EpisodeResult.from_env(env))
            m = summarize(results)
            print(f"| {size} x {size} | {n} | {m.episode_length:.1f} | "
                  f"{100 * m.arrival_rate:.1f} % | {100 * m.success_rate:.0f} % | {m.episodes} |",
                  flush=True)


if __name__ == "__main__":
    main()
