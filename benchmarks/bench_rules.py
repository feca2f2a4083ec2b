"""Conflict resolution (`sigma.grid.resolve_moves`) on the states a policy really visits, side by
side with the same function from another git revision: the shipped SIGMA plays the first
instances of the 40 x 40 test sets, every step's (positions, actions) is recorded, and both
implementations resolve every recorded step (their results must agree), interleaved over the
repeats.

    python benchmarks/bench_rules.py --against a0e990f [--agents 32 128] [--steps 150]

Prints medians over the repeats of the time per step, and the ratio; paste it into BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
import types
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sigma.grid import GridEnv, resolve_moves  # noqa: E402
from sigma.grid.testsets import load_testset  # noqa: E402
from sigma.policy import SigmaPolicy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def rules_at(rev: str) -> types.ModuleType:
    """sigma/grid/rules.py as it was at `rev`, as a module of its own."""
    source = subprocess.run(["git", "show", f"{rev}:sigma/grid/rules.py"], cwd=ROOT,
                            capture_output=True, text=True, check=True).stdout
    module = types.ModuleType(f"rules_{rev}")
    sys.modules[module.__name__] = module  # its dataclasses look their module up there
    exec(compile(source, f"rules.py@{rev}", "exec"), module.__dict__)
    return module


def record(n_agents: int, steps: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    policy = SigmaPolicy.load()
    inst = load_testset(40, n_agents)[0]
    env = GridEnv(inst, **policy.env_options())
    policy.reset()
    obs, pos = env.observe()
    states = []
    for _ in range(steps):
        actions = policy.act(obs, pos)
        states.append((inst.map, pos.copy(), actions.copy()))
        (obs, pos), _, done, _ = env.step(actions)
        if done:
            break
    return states


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--against", required=True, help="git revision of the other rules.py")
    p.add_argument("--agents", type=int, nargs="+", default=[32, 128])
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    torch.set_num_threads(1)
    other = rules_at(args.against)
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"this tree against {args.against}")
    print("| agents | steps | this tree (us/step) | "
          f"{args.against} (us/step) | {args.against} / this |")
    print("|---|---|---|---|---|")
    for n in args.agents:
        states = record(n, args.steps)
        for grid, pos, act in states:
            a, b = resolve_moves(grid, pos, act), other.resolve_moves(grid, pos, act)
            if not (np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])):
                raise SystemExit(f"{n} agents: the two implementations disagree on a step")
        times: dict[str, list[float]] = {"this": [], "other": []}
        for _ in range(args.repeats):
            for name, fn in (("this", resolve_moves), ("other", other.resolve_moves)):
                t0 = time.perf_counter()
                for grid, pos, act in states:
                    fn(grid, pos, act)
                times[name].append((time.perf_counter() - t0) / len(states) * 1e6)
        mine, theirs = np.median(times["this"]), np.median(times["other"])
        ratios = np.array(times["other"]) / np.array(times["this"])
        print(f"| {n} | {len(states)} | {mine:.1f} | {theirs:.1f} | {np.median(ratios):.2f} |")


if __name__ == "__main__":
    main()
