"""Decisions in the default precision (`precision="auto"`): what it picks on this CPU, whether
bfloat16 makes the same decisions as float32 (the project's rule: equal greedy actions on at
least 99.9 % of a recorded set of agent-steps), and what a 128-agent decision step costs.

    python benchmarks/bench_precision.py [--instances 5] [--repeats 20] [--rounds 5]
    python benchmarks/bench_precision.py --breakdown   # where a paper-preset step goes

Agreement: shielded rollouts of the shipped SIGMA (float32) on the first instances of the
40 x 40 room sets with 16, 32, 64 and 128 agents (at most 150 steps each) are recorded; float32
and bfloat16 policies then decide on the same states, each with its own memory. Speed: one
`SigmaPolicy.act` on the first 128-agent 40 x 40 instance, one thread, after `reset()` (every
observation encoded), for the paper preset (random weights) and the shipped small policy, in
float32 and in the default precision; each cell the median over `rounds` interleaved rounds of
each round's median over `repeats` calls.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from bench_policy import step_ms  # this folder: one timing of a decision step for both

from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.planners import Shield
from sigma.policy import SigmaPolicy, auto_precision


def agreement(instances: int) -> tuple[int, int]:
    f32 = SigmaPolicy.load(precision="float32")
    bf16 = SigmaPolicy.load(precision="bfloat16")
    same = total = 0
    for n in (16, 32, 64, 128):
        for inst in load_testset(40, n)[:instances]:
            env = GridEnv(inst, max_steps=150, **f32.env_options())
            shield = Shield(f32, inst)
            bf16.reset()
            obs, pos = env.observe()
            done = False
            while not done:
                a = shield.act(obs, pos)  # f32 decides the trajectory
                b = bf16.act(obs, pos)
                same += int((f32.last_q.argmax(1) == b).sum())
                total += b.size
                (obs, pos), _, done, _ = env.step(a)
    return same, total


def _median_ms(fn, repeats: int, rounds: int) -> float:
    fn()
    per_round = []
    for _ in range(rounds):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        per_round.append(np.median(times))
    return 1e3 * float(np.median(per_round))


@torch.inference_mode()
def breakdown(repeats: int, rounds: int) -> None:
    """The parts of a paper-preset 128-agent step, and the arithmetic they do."""
    obs, pos = GridEnv(load_testset(40, 128)[0]).observe()
    torch.manual_seed(0)
    policy = SigmaPolicy.from_preset("paper", precision="bfloat16")
    net, c = policy.network, policy.config
    images = torch.tensor(obs, dtype=torch.float32)
    obs_t, pos_t = images[None], torch.from_numpy(pos).to(torch.int64)[None]
    stalk = policy._encode_rows(images).view(1, len(images), -1)
    k = c.fov - 2
    conv_flop = 2 * k * k * (c.obs_channels * 9 * c.cnn_channels
                             + 2 * c.res_blocks * c.cnn_channels**2 * 9
                             + c.cnn_channels * c.stalk_channels)
    gru_flop = 2 * 3 * c.hidden_dim * ((c.stalk_dim + c.hidden_dim)
                                       + c.comm_rounds * (c.comm_head_dim + c.hidden_dim))
    n = len(images)
    a = torch.randn(n * k * k, 9 * c.cnn_channels).to(torch.bfloat16)
    b = torch.randn(9 * c.cnn_channels, c.cnn_channels).to(torch.bfloat16)
    parts = [
        ("encoder, bfloat16 (packed oneDNN)", lambda: policy._encode_rows(images),
         conv_flop * n),
        ("encoder, float32 (packed oneDNN)",
         lambda: policy._encode_rows(images, policy._float32_encoder()), conv_flop * n),
        ("one residual convolution's work as a bfloat16 matmul "
         f"({n * k * k} x {9 * c.cnn_channels} x {c.cnn_channels})", lambda: a @ b,
         2 * a.shape[0] * a.shape[1] * b.shape[1]),
        ("after the encoder: GRU, attention, heads (float32)",
         lambda: net.step(obs_t, pos_t, None, stalk=stalk), gru_flop * n),
    ]
    print("| part, 128 agents, paper preset, 1 thread | ms (median) | GFLOP | GFLOP/s |")
    print("|---|---|---|---|")
    for name, fn, flop in parts:
        ms = _median_ms(fn, repeats, rounds)
        print(f"| {name} | {ms:.2f} | {flop / 1e9:.2f} | {flop / 1e6 / ms:.0f} |", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--instances", type=int, default=5)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--breakdown", action="store_true",
                   help="only time the parts of a paper-preset 128-agent step")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.breakdown:
        print(f"# bench_precision --breakdown: {os.cpu_count()} cores, 1 thread, torch "
              f"{torch.__version__}, {time.strftime('%Y-%m-%d %H:%M')}")
        breakdown(args.repeats, args.rounds)
        return
    print(f"# bench_precision: {os.cpu_count()} cores, 1 thread, torch {torch.__version__}, "
          f"auto -> {auto_precision()}, {time.strftime('%Y-%m-%d %H:%M')}")
    same, total = agreement(args.instances)
    print(f"bfloat16 greedy actions equal float32's on {100 * same / total:.3f} % of {total} "
          f"agent-steps ({total - same} differ)")
    inst = load_testset(40, 128)[0]
    shipped = SigmaPolicy.load(precision="float32")
    torch.manual_seed(0)
    paper = SigmaPolicy.from_preset("paper")
    print("| policy | float32 (ms) | auto (ms) | float32 / auto |")
    print("|---|---|---|---|")
    for name, base in (("paper preset (random weights)", paper), ("shipped small", shipped)):
        f32 = SigmaPolicy(base.network, precision="float32")
        auto = SigmaPolicy(base.network, precision="auto")
        obs, pos = GridEnv(inst, **f32.env_options()).observe()
        for policy in (f32, auto):
            step_ms(policy, obs, pos, 3)
        runs: dict[str, list[float]] = {"f32": [], "auto": []}
        for _ in range(args.rounds):
            runs["f32"].append(step_ms(f32, obs, pos, args.repeats))
            runs["auto"].append(step_ms(auto, obs, pos, args.repeats))
        ratio = np.median(np.array(runs["f32"]) / np.array(runs["auto"]))
        print(f"| {name}, 128 agents | {np.median(runs['f32']):.2f} | "
              f"{np.median(runs['auto']):.2f} | {ratio:.2f} |", flush=True)


if __name__ == "__main__":
    main()
