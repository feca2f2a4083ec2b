"""`python -m sigma.grid`: look at instances and run a baseline on the grid world.

  show FILE [--index K]          print an instance as text, with its lower bounds
  demo [--testset SIZE AGENTS]   greedy heuristic agents (no planning, no communication) on a
                                 shipped test set under DHC's rules; prints EL / AR / SR
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .env import GridEnv
from .formats import FormatError, load_instances
from .instance import Instance
from .metrics import EpisodeResult, summarize
from .rules import STAY, UP
from .testsets import load_testset


def render(instance: Instance, positions: np.ndarray | None = None) -> str:
    """Text picture: '@' obstacle, 'A'..'Z' / 'a'..'z' agents (cycling), '*' goal cells."""
    positions = instance.starts if positions is None else positions
    canvas = np.where(instance.map == 1, "@", ".").astype("<U1")
    canvas[instance.goals[:, 0], instance.goals[:, 1]] = "*"
    letters = np.array(list("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"))
    canvas[positions[:, 0], positions[:, 1]] = letters[np.arange(len(positions)) % len(letters)]
    return "\n".join("".join(row) for row in canvas)


def greedy_actions(obs: np.ndarray, on_goal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Each agent takes a random action among those its heuristic channels say lower its
    distance to goal at its own cell; it stays once on its goal."""
    r = obs.shape[-1] // 2
    preferred = obs[:, 2:, r, r]  # (n, 4): up, down, left, right at the agent's own cell
    noise = rng.random(preferred.shape) * preferred
    actions = np.argmax(noise, axis=1) + UP  # heuristic channel d is action d + 1
    return np.where(on_goal | ~preferred.any(axis=1), STAY, actions)


def _demo(args: argparse.Namespace) -> int:
    size, n_agents = args.testset
    instances = load_testset(size, n_agents)[: args.limit]
    rng = np.random.default_rng(args.seed)
    results = []
    t0 = time.perf_counter()
    steps = 0
    for inst in tqdm(instances, desc=f"room {size}x{size}, {n_agents} agents", unit="ep"):
        env = GridEnv(inst, max_steps=args.max_steps)
        obs, _ = env.observe()
        done = False
        while not done:
            (obs, _), _, done, _ = env.step(greedy_actions(obs, env.on_goal, rng))
        steps += env.steps
        results.append(EpisodeResult.from_env(env))
    wall = time.perf_counter() - t0
    print(f"greedy heuristic agents, room {size}x{size}, {n_agents} agents: {summarize(results)}")
    print(f"{len(results)} episodes, {steps} env steps in {wall:.2f} s "
          f"({steps / wall:.0f} steps/s, step + observe + policy)")
    return 0


def _show(args: argparse.Namespace) -> int:
    instances = load_instances(args.file)
    if not 0 <= args.index < len(instances):
        raise FormatError(f"{args.file}: --index {args.index} out of range (file holds "
                          f"{len(instances)} instances)")
    inst = instances[args.index]
    print(render(inst))
    h, w = inst.shape
    print(f"{inst.name}: {h} x {w}, {inst.n_agents} agents, obstacles "
          f"{100 * inst.map.mean():.1f} %, makespan lower bound {inst.makespan_lower_bound}, "
          f"sum-of-costs lower bound {inst.sum_of_costs_lower_bound}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.grid", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    show = sub.add_parser("show", help="print an instance")
    show.add_argument("file", type=Path)
    show.add_argument("--index", type=int, default=0)
    demo = sub.add_parser("demo", help="greedy heuristic agents on a shipped test set")
    demo.add_argument("--testset", type=int, nargs=2, default=(40, 16),
                      metavar=("SIZE", "AGENTS"))
    demo.add_argument("--limit", type=int, default=200, help="first N instances")
    demo.add_argument("--max-steps", type=int, default=512)
    demo.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        return _show(args) if args.command == "show" else _demo(args)
    except (FormatError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
