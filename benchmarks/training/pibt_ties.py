"""Can the PIBT expert's labels be a function of what an agent sees? PIBT breaks ties between
candidates at the same distance to goal at random, so the same observation can get different
labels (a floor under the imitation loss). `PIBT(fixed_ties=True)` breaks them in a fixed order
of direction instead; this measures what that does to the expert itself: success rate and mean
steps over the first instances of the 40 x 40 test sets, 512-step limit, side by side.

    python benchmarks/training/pibt_ties.py [--agents 32 64 128] [--limit 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sigma.grid.testsets import load_testset
from sigma.planners.pibt import PIBT


def rollout(inst, seed: int, fixed: bool, max_steps: int = 512) -> tuple[bool, int]:
    pibt = PIBT(inst, seed=seed, fixed_ties=fixed)
    q = pibt.space.starts.copy()
    for t in range(max_steps):
        if np.array_equal(q, pibt.space.goals):
            return True, t
        q = pibt.step_vertices(q)
    return bool(np.array_equal(q, pibt.space.goals)), max_steps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", type=int, nargs="+", default=[32, 64, 128])
    p.add_argument("--limit", type=int, default=50)
    args = p.parse_args()
    print(f"# PIBT ties, 40 x 40 test sets, first {args.limit}, {time.strftime('%Y-%m-%d')}")
    print("| agents | ties | SR | mean steps | wall (s) |")
    print("|---|---|---|---|---|")
    for n in args.agents:
        insts = load_testset(40, n)[:args.limit]
        for fixed in (False, True):
            t0 = time.perf_counter()
            runs = [rollout(inst, k, fixed) for k, inst in enumerate(insts)]
            sr = 100 * np.mean([ok for ok, _ in runs])
            steps = np.mean([t for _, t in runs])
            print(f"| {n} | {'fixed' if fixed else 'random'} | {sr:.0f} % | {steps:.1f} | "
                  f"{time.perf_counter() - t0:.1f} |", flush=True)


if __name__ == "__main__":
    main()
