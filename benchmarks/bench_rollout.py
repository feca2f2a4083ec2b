"""Greedy rollouts of a learned policy as `sigma.eval` runs them (batched, one process, one
thread), with the encoder options side by side: the eager encoder on every observation (as
before the packed encoder), the packed encoder on every observation, and the packed encoder on
the changed observations only (the default).

    python benchmarks/bench_rollout.py [CHECKPOINT] [--agents 4 8 16 32 64 128] [--limit 16]
                                       [--batch 16] [--repeat 3]

Each configuration runs the first `limit` instances of every 40 x 40 setting, round-robin,
`repeat` times; the table gives the median wall time per setting and the median of the per-round
ratios to the default. Also checks that all configurations played the same episodes (float32).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import torch

from sigma.eval.runner import EpisodeRunner, prepare_planner
from sigma.grid.testsets import load_testset
from sigma.policy import SigmaPolicy

CONFIGS = {"eager, all": dict(packed=False, skip_unchanged=False),
           "packed, all": dict(packed=True, skip_unchanged=False),
           "packed, changed (default)": dict(packed=True, skip_unchanged=True)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", type=Path, default=None)
    p.add_argument("--planner", default="sigma")
    p.add_argument("--agents", type=int, nargs="+", default=[4, 8, 16, 32, 64, 128])
    p.add_argument("--limit", type=int, default=16)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    torch.set_num_threads(1)
    spec = prepare_planner(args.planner, args.checkpoint)
    runner = EpisodeRunner(spec, 512, 0)
    network = runner.policy.network
    print(f"# bench_rollout: {spec.label}, {os.cpu_count()} cores, 1 thread, torch "
          f"{torch.__version__}, {time.strftime('%Y-%m-%d')}; first {args.limit} instances per "
          f"setting, batch {args.batch}, {args.repeat} rounds")
    names = list(CONFIGS)
    print("| agents | " + " | ".join(f"{n} (s)" for n in names) + " | "
          + " | ".join(f"{n} / default" for n in names[:-1]) + " |")
    print("|---" * (2 * len(names)) + "|")
    totals = {n: [0.0] * args.repeat for n in names}
    for agents in args.agents:
        insts = load_testset(40, agents)[:args.limit]
        times = {n: [] for n in names}
        played = {}
        for r in range(args.repeat):
            for name in names:
                runner.policy = SigmaPolicy(network, **CONFIGS[name])
                t = time.perf_counter()
                out = sorted((i, f) for i, f, _ in runner.batched_rollouts(insts, args.batch))
                times[name].append(time.perf_counter() - t)
                totals[name][r] += times[name][-1]
                played.setdefault(name, out)
                if out != played[names[0]]:
                    raise SystemExit(f"{name} played other episodes than {names[0]} "
                                     f"({agents} agents)")
        default = times[names[-1]]
        cells = [f"{statistics.median(times[n]):.2f}" for n in names]
        ratios = [f"{statistics.median(a / b for a, b in zip(times[n], default, strict=True)):.2f}"
                  for n in names[:-1]]
        print(f"| {agents} | " + " | ".join(cells) + " | " + " | ".join(ratios) + " |",
              flush=True)
    default = totals[names[-1]]
    cells = [f"{statistics.median(totals[n]):.2f}" for n in names]
    ratios = [f"{statistics.median(a / b for a, b in zip(totals[n], default, strict=True)):.2f}"
              for n in names[:-1]]
    print("| all | " + " | ".join(cells) + " | " + " | ".join(ratios) + " |")
    print("all configurations played the same episodes")


if __name__ == "__main__":
    main()
