"""SIGMA inference speed: one decision step (all agents, one forward) at the paper's size and
the small preset, one thread, float32 and bfloat16 encoder, on a 40 x 40 room test instance.

    python benchmarks/bench_policy.py [--repeats 20]

Also reports how often the bfloat16 encoder's greedy actions equal float32's over an episode.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.policy import SigmaPolicy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=20)
    args = p.parse_args()
    torch.set_num_threads(1)
    print(f"# bench_policy: {os.cpu_count()} cores, 1 thread, torch {torch.__version__}, "
          f"{time.strftime('%Y-%m-%d')}")
    print("| preset | precision | agents | ms per decision step (median) |")
    print("|---|---|---|---|")
    for name in ("paper", "small"):
        for precision in ("float32", "bfloat16"):
            for n in (4, 16, 64, 128):
                inst = load_testset(40, n)[0]
                obs, pos = GridEnv(inst).observe()
                policy = SigmaPolicy.from_preset(name, precision=precision)
                for _ in range(3):
                    policy.act(obs, pos)
                times = []
                for _ in range(args.repeats):
                    t = time.perf_counter()
                    policy.act(obs, pos)
                    times.append(time.perf_counter() - t)
                print(f"| {name} | {precision} | {n} | {1e3 * np.median(times):.2f} |", flush=True)
    inst = load_testset(40, 128)[0]
    env = GridEnv(inst, max_steps=64)
    f32 = SigmaPolicy.from_preset("paper")
    bf16 = SigmaPolicy(f32.network, precision="bfloat16")
    same = []
    obs, pos = env.observe()
    done = False
    while not done:
        a, b = f32.act(obs, pos), bf16.act(obs, pos)
        same.append(float((a == b).mean()))
        (obs, pos), _, done, _ = env.step(a)
    print(f"bfloat16 vs float32 greedy actions equal: {100 * np.mean(same):.2f} % of agent-steps "
          f"({len(same)} steps x 128 agents, random paper-size weights)")


if __name__ == "__main__":
    main()
