"""The networks on each device (issue 42): one paper-size SIGMA decision for 128 agents (a
40 x 40 room test instance, float32, recurrent state carried) and one paper-size training
update (imitation, the sheaf loss kept), on every device asked for, side by side in one run.

    python benchmarks/bench_device.py [--devices cpu cuda] [--repeats 20] [--batch 32]

Each figure is the median over `repeats` timed calls after warm-up calls (a GPU's are
synchronized before the clock stops). Where several devices run, the decisions are compared:
the share of equal greedy actions and the largest Q-value difference against the first device.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import torch

from sigma.device import resolve_device
from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.policy import SigmaPolicy
from sigma.train import TrainConfig
from sigma.train.learner import Learner
from sigma.train.replay import SequenceReplay
from sigma.train.solutions import follow, solve


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def decision(device: torch.device, repeats: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(median ms of one 128-agent decision, the actions, the Q-values) at paper size."""
    inst = load_testset(40, 128)[0]
    policy = SigmaPolicy.from_preset("paper", seed=0, device=device)
    env = GridEnv(inst, **policy.env_options())
    obs, pos = env.observe()
    times = []
    for k in range(repeats + 3):
        policy.reset()
        _sync(device)
        t0 = time.perf_counter()
        actions = policy.act(obs, pos)
        _sync(device)
        if k >= 3:
            times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times), actions, policy.last_q


def update(device: torch.device, repeats: int, batch_size: int) -> float:
    """Median ms of one paper-size imitation update on a batch of LaCAM's whole solutions."""
    cfg = TrainConfig(preset="paper", objective="imitation", batch_size=batch_size, seq_len=8,
                      max_agents=32, train_all_agents=True, num_actors=0,
                      expert_data="(the solutions below)", device=str(device))
    replay = SequenceReplay(100_000, cfg.seq_len, cfg.n_step, cfg.gamma, seed=0)
    for inst in load_testset(40, 32)[:4]:
        replay.add(follow(inst, solve(inst, seed=0), cfg.network_config.env_options()))
    learner = Learner(dataclasses.replace(cfg))
    times = []
    for k in range(repeats + 2):
        batch = replay.sample(cfg.batch_size, cfg.max_agents)
        _sync(device)
        t0 = time.perf_counter()
        learner.update(batch)
        _sync(device)
        if k >= 2:
            times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--devices", nargs="+", default=["cpu", "auto"])
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--batch", type=int, default=32, help="sequences per training update")
    args = p.parse_args()
    devices = list(dict.fromkeys(resolve_device(d) for d in args.devices))
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads"
          + (f", {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"))
    print("| device | 128-agent decision (ms) | training update, batch "
          f"{args.batch} x 8 steps x 32 agents (ms) | actions equal to {devices[0]} | "
          f"max Q difference |")
    print("|---|---|---|---|---|")
    first = None
    for device in devices:
        ms, actions, q = decision(device, args.repeats)
        up = update(device, max(3, args.repeats // 4), args.batch)
        if first is None:
            first = (actions, q)
        same = float((actions == first[0]).mean())
        diff = float(np.abs(q - first[1]).max())
        print(f"| {device} | {ms:.1f} | {up:.0f} | {100 * same:.1f} % | {diff:.2e} |")


if __name__ == "__main__":
    main()
