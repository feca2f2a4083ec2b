"""What the collision shield costs in a decision step: shielded rollouts of the shipped SIGMA
(default precision, one thread) on 40 x 40 room test instances, every step timed in its parts:
the policy's forward (`SigmaPolicy.act`), the shield's candidate orders (numpy, vectorized over
agents) and the compiled PIBT step that turns them into moves.

    python benchmarks/bench_shield.py [--agents 32 64 128] [--instances 3] [--steps 150]

Per agent count: medians over every timed step of all instances; "share" is the shield's part
of a shielded decision step (shield / (forward + shield)), the issue's target <= 15 % at 128.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.planners import Shield
from sigma.policy import SigmaPolicy


class TimedShield(Shield):
    """The shield with its two parts timed (the same code path as `Shield.correct`)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.times: dict[str, list[float]] = {"candidates": [], "pibt": []}
        self._step = self.space.step
        self.space.step = self._timed_step  # type: ignore[method-assign]

    def candidates(self, q, v):
        t = time.perf_counter()
        out = super().candidates(q, v)
        self.times["candidates"].append(time.perf_counter() - t)
        return out

    def _timed_step(self, *args, **kwargs):
        t = time.perf_counter()
        out = self._step(*args, **kwargs)
        self.times["pibt"].append(time.perf_counter() - t)
        return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--agents", type=int, nargs="+", default=[32, 64, 128])
    p.add_argument("--instances", type=int, default=3)
    p.add_argument("--steps", type=int, default=150, help="timed steps per instance (at most)")
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = SigmaPolicy.load()
    print(f"# bench_shield: {os.cpu_count()} cores, 1 thread, torch {torch.__version__}, "
          f"shipped SIGMA in {policy.precision}, {time.strftime('%Y-%m-%d %H:%M')}")
    print("| agents | forward (ms) | shield (ms) | of which candidates / PIBT (ms) | share |")
    print("|---|---|---|---|---|")
    for n in args.agents:
        forward, shield_ms, cand, core, share = [], [], [], [], []
        for inst in load_testset(40, n)[: args.instances]:
            env = GridEnv(inst, max_steps=args.steps, **policy.env_options())
            shield = TimedShield(policy, inst)
            obs, pos = env.observe()
            done = False
            while not done:
                t0 = time.perf_counter()
                policy.act(obs, pos)
                t1 = time.perf_counter()
                actions = shield.correct(policy.last_q, pos)
                t2 = time.perf_counter()
                forward.append(t1 - t0)
                shield_ms.append(t2 - t1)
                share.append((t2 - t1) / (t2 - t0))
                (obs, pos), _, done, _ = env.step(actions)
            cand += shield.times["candidates"]
            core += shield.times["pibt"]
        ms = lambda x: 1e3 * float(np.median(x))  # noqa: E731
        print(f"| {n} | {ms(forward):.2f} | {ms(shield_ms):.3f} | {ms(cand):.3f} / "
              f"{ms(core):.3f} | {100 * np.median(share):.1f} % |", flush=True)


if __name__ == "__main__":
    main()
