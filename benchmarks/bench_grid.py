"""Grid-world speed: instance load (GridEnv construction: heuristic maps for every agent) and
one env step (step + observe), single-threaded, over agent counts and map sizes.

    python benchmarks/bench_grid.py [--repeats 5] [--steps 300]

Prints a markdown table of medians over the repeats; paste it into BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sigma.grid import GridEnv, room_map, sample_instance  # noqa: E402
from sigma.grid.formats import read_testset  # noqa: E402
from sigma.grid.testsets import Setting  # noqa: E402


def instances_for(size: int, n_agents: int, count: int) -> list:
    setting = Setting(size, n_agents)
    if setting.path.is_file():
        return read_testset(setting.path)[0][:count]
    rng = np.random.default_rng([size, n_agents])
    return [sample_instance(room_map(size, seed=rng), n_agents, seed=rng) for _ in range(count)]


def bench(size: int, n_agents: int, repeats: int, steps: int) -> tuple[float, float, float]:
    """Returns medians (load ms, step ms, file read ms per instance)."""
    loads, step_times, reads = [], [], []
    rng = np.random.default_rng(0)
    setting = Setting(size, n_agents)
    for rep in range(repeats):
        if setting.path.is_file():
            t = time.perf_counter()
            insts, _ = read_testset(setting.path)
            reads.append((time.perf_counter() - t) / len(insts) * 1e3)
        inst = instances_for(size, n_agents, repeats)[rep]
        t = time.perf_counter()
        env = GridEnv(inst)
        loads.append((time.perf_counter() - t) * 1e3)
        actions = rng.integers(0, 5, (steps, n_agents))
        t = time.perf_counter()
        for a in actions:
            if env.done:
                env.reset()
            env.step(a)
        step_times.append((time.perf_counter() - t) / steps * 1e3)
    read = float(np.median(reads)) if reads else float("nan")
    return float(np.median(loads)), float(np.median(step_times)), read


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--steps", type=int, default=300)
    args = p.parse_args()
    cases = [(40, n) for n in (4, 8, 16, 32, 64, 128)] + [(s, 128) for s in (20, 60, 80)]
    print(f"# bench_grid: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, {time.strftime('%Y-%m-%d')}")
    print("| map | agents | load (ms) | step + observe (ms) | read from test-set file (ms) |")
    print("|---|---|---|---|---|")
    for size, n in cases:
        load, step, read = bench(size, n, args.repeats, args.steps)
        print(f"| {size} x {size} | {n} | {load:.2f} | {step:.3f} | {read:.2f} |", flush=True)


if __name__ == "__main__":
    main()
