"""SIGMA inference speed: one decision step (all agents, one forward) at the paper's size and
the small preset, one thread, float32 and bfloat16 encoder, on a 40 x 40 room test instance;
the pre-packed oneDNN encoder (the default) and the eager one side by side.

    python benchmarks/bench_policy.py [--repeats 10] [--rounds 5]

Each cell: the median over `rounds` interleaved rounds (packed, eager, packed, ...) of each
round's median over `repeats` calls. Also reports whether the packed float32 encoder's stalks
equal the eager encoder's bit for bit, and how often the bfloat16 encoder's greedy actions
equal float32's over an episode.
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


def step_ms(policy: SigmaPolicy, obs: np.ndarray, pos: np.ndarray, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        policy.reset()
        t = time.perf_counter()
        policy.act(obs, pos)
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    torch.set_num_threads(1)
    print(f"# bench_policy: {os.cpu_count()} cores, 1 thread, torch {torch.__version__}, "
          f"{time.strftime('%Y-%m-%d')}")
    print("| preset | precision | agents | packed (ms) | eager (ms) | eager / packed |")
    print("|---|---|---|---|---|---|")
    for name in ("paper", "small"):
        for precision in ("float32", "bfloat16"):
            for n in (4, 16, 64, 128):
                obs, pos = GridEnv(load_testset(40, n)[0]).observe()
                packed = SigmaPolicy.from_preset(name, precision=precision)
                eager = SigmaPolicy(packed.network, precision=precision, packed=False)
                for policy in (packed, eager):
                    step_ms(policy, obs, pos, 3)
                runs: dict[str, list[float]] = {"packed": [], "eager": []}
                for _ in range(args.rounds):
                    runs["packed"].append(step_ms(packed, obs, pos, args.repeats))
                    runs["eager"].append(step_ms(eager, obs, pos, args.repeats))
                ratios = np.array(runs["eager"]) / np.array(runs["packed"])
                print(f"| {name} | {precision} | {n} | {np.median(runs['packed']):.2f} | "
                      f"{np.median(runs['eager']):.2f} | {np.median(ratios):.2f} |", flush=True)
    inst = load_testset(40, 128)[0]
    obs, pos = GridEnv(inst).observe()
    f32 = SigmaPolicy.from_preset("paper")
    x = torch.from_numpy(obs)[None].float()
    same = torch.equal(f32.encode(x), SigmaPolicy(f32.network, packed=False).encode(x))
    print(f"packed float32 stalks equal the eager encoder's bit for bit: {same} (paper size, "
          f"128 agents)")
    env = GridEnv(inst, max_steps=64)
    bf16 = SigmaPolicy(f32.network, precision="bfloat16")
    agree = []
    obs, pos = env.observe()
    done = False
    while not done:
        a, b = f32.act(obs, pos), bf16.act(obs, pos)
        agree.append(float((a == b).mean()))
        (obs, pos), _, done, _ = env.step(a)
    print(f"bfloat16 vs float32 greedy actions equal: {100 * np.mean(agree):.2f} % of "
          f"agent-steps ({len(agree)} steps x 128 agents, random paper-size weights)")


if __name__ == "__main__":
    main()
