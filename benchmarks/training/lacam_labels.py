"""Would LaCAM label the policy's crowd states differently from PIBT? A label diagnostic (#19).

Every imitation stage so far learned PIBT's one-step labels. Imitating a conflict-free expert's
whole solutions (MAPF-GPT imitates LaCAM's) was the label source the training for crowds had not
tried (the crowd-LaCAM stage tried it since), and LaCAM generates its configurations with
PIBT, so its first moves from the policy's own states may mostly be PIBT's anyway. This
measures how often. The given policy plays crowded
40 x 40 room instances (greedy but for `--epsilon`, as the DAgger actors do), PIBT labels every
step with its priorities carried through the episode (its move and its tied moves: the training's
label set), and every `--every` steps LaCAM plans from the agents' current cells to their goals.
At those agent-steps it reports the share where LaCAM's first move is in PIBT's label set, where
the policy's move is in PIBT's set, where it equals LaCAM's move, and where LaCAM planning the
same query with another seed makes the same first move (how much a label hangs on the search's
random order, which no agent can see): over all agents, at blocked agents (another agent in a
cell one step closer to the goal) and at PIBT's yields (blocked, and PIBT's move does not step
closer). Queries that either LaCAM search does not solve in `--time-limit` are left out.

    python benchmarks/training/lacam_labels.py [--policy CKPT] [--agents 32 64] [--episodes 10]
        [--every 8] [--max-steps 128] [--time-limit 5] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from sigma.grid import blocked
from sigma.grid.env import OBS_CHANNELS
from sigma.planners import PIBT
from sigma.planners.lacam import LaCAMPlanner
from sigma.train import TrainConfig, policy_for_recipe
from sigma.train.actor import Actor, lacam_first_moves

RECIPE = Path(__file__).resolve().parents[2] / "sigma/train/recipes/sigma-small-prio-outranked.yaml"
KINDS = ("all", "blocked", "yield")
MEASURES = ("lacam_in_pibt", "policy_in_pibt", "policy_is_lacam", "lacam_reseeded")


def in_set(masks: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(n,) whether each action is in its agent's bit mask of accepted actions."""
    return (masks.astype(np.int64) >> actions.astype(np.int64)) & 1 == 1


def kinds(obs: np.ndarray, label: np.ndarray) -> dict[str, np.ndarray]:
    """The agent masks of each kind, read from the observations (n, C, k, k) and PIBT's moves."""
    stuck = blocked(obs)
    r = obs.shape[-1] // 2
    closer = np.concatenate([np.zeros((len(obs), 1), bool), obs[:, 2:OBS_CHANNELS, r, r]], -1)
    label_closer = np.take_along_axis(closer, label[:, None].astype(np.int64), -1)[:, 0]
    return {"all": np.ones_like(stuck), "blocked": stuck, "yield": stuck & ~label_closer}


@torch.inference_mode()
def measure(args: argparse.Namespace) -> dict:
    cfg = replace(TrainConfig.from_yaml(RECIPE), max_episode_steps=args.max_steps)
    try:
        network = policy_for_recipe(cfg, args.policy)
    except ValueError as exc:
        raise SystemExit(f"{exc} (the priority channel's recipe)") from None
    torch.set_num_threads(args.threads)
    actor = Actor(cfg, index=0, network=network, role="dagger", seed=args.seed)  # draws the maps
    rng = np.random.default_rng(args.seed)
    lacam = LaCAMPlanner(seed=args.seed)
    reseeded = LaCAMPlanner(seed=args.seed + 1)  # the same query, another search order
    report: dict = {}
    start = time.perf_counter()
    for agents in args.agents:
        hits = {m: dict.fromkeys(KINDS, 0) for m in MEASURES}
        counts = dict.fromkeys(KINDS, 0)
        unsolved = queries = 0
        plan_s = 0.0
        for episode in range(args.episodes):
            env = actor.new_env((agents, args.size))
            expert = PIBT(env.instance, seed=int(rng.integers(2**31)))
            obs, pos = env.observe()
            hidden, done = None, False
            while not done:
                q, hidden, _, _ = network.step(torch.from_numpy(obs).float()[None],
                                               torch.from_numpy(pos)[None], hidden)
                actions = q[0].argmax(-1).numpy()
                explore = rng.random(agents) < args.epsilon
                actions = np.where(explore, rng.integers(0, 5, agents), actions)
                label, ties = expert.next_actions_and_ties(pos)
                if env.steps % args.every == 0:
                    queries += 1
                    t0 = time.perf_counter()
                    first = lacam_first_moves(lacam, env.instance, pos, args.time_limit)
                    plan_s += time.perf_counter() - t0
                    again = (lacam_first_moves(reseeded, env.instance, pos, args.time_limit)
                             if first is not None else None)
                    if first is None or again is None:
                        unsolved += 1
                    else:
                        verdicts = {"lacam_in_pibt": in_set(ties, first),
                                    "policy_in_pibt": in_set(ties, actions),
                                    "policy_is_lacam": actions == first,
                                    "lacam_reseeded": again == first}
                        for kind, mask in kinds(obs, label).items():
                            counts[kind] += int(mask.sum())
                            for name, ok in verdicts.items():
                                hits[name][kind] += int(ok[mask].sum())
                (obs, pos), _, done, _ = env.step(actions)
            took = time.perf_counter() - start
            print(f"{agents} agents, episode {episode + 1}/{args.episodes}: {env.steps} steps, "
                  f"{queries} LaCAM queries ({plan_s / max(queries, 1):.2f} s each); "
                  f"{took:.0f} s so far", flush=True)
        report[str(agents)] = {
            "agent_steps": counts, "lacam_queries": queries, "lacam_unsolved": unsolved,
            "lacam_s_per_query": plan_s / max(queries, 1),
            **{name: {kind: hits[name][kind] / counts[kind] if counts[kind] else float("nan")
                      for kind in KINDS} for name in MEASURES}}
    return report


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", help="checkpoint with the priority channel (default: the shipped "
                                    "SIGMA)")
    p.add_argument("--agents", type=int, nargs="+", default=[32, 64])
    p.add_argument("--size", type=int, default=40)
    p.add_argument("--episodes", type=int, default=10, help="episodes per agent count")
    p.add_argument("--every", type=int, default=8, help="a LaCAM query every this many steps")
    p.add_argument("--max-steps", type=int, default=128)
    p.add_argument("--epsilon", type=float, default=0.02)
    p.add_argument("--time-limit", type=float, default=5.0, help="LaCAM's limit per query (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if min(args.agents) < 1 or args.episodes < 1 or args.every < 1 or args.max_steps < 1:
        p.error("--agents, --episodes, --every and --max-steps must be >= 1")
    report = measure(args)
    for agents, row in report.items():
        print(f"{agents} agents: {row['lacam_queries']} LaCAM queries "
              f"({row['lacam_unsolved']} unsolved, {row['lacam_s_per_query']:.2f} s each), "
              f"agent-steps {row['agent_steps']}")
        for name in MEASURES:
            print(f"  {name:16s} " + "  ".join(f"{k} {row[name][k]:.3f}" for k in KINDS))
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) if isinstance(v, Path) else v
                                                  for k, v in vars(args).items()},
                                         "results": report}, indent=1))


if __name__ == "__main__":
    sys.exit(main())
