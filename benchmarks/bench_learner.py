"""The learner's two costs per update, replay `sample()` and `Learner.update()`, for this tree
and for another revision side by side, on the same replay of room-map episodes.

    python benchmarks/bench_learner.py --against 8020b0c [--recipe RECIPE.yaml]
        [--agents 4 8 16 32] [--updates 20] [--repeats 5]

(RECIPE: sigma/train/recipes/sigma-small-crowd.yaml, the shipped stage 4, by default.)

Each tree runs in its own process (the other revision from `git archive`), its repeats
interleaved with this tree's. Both build the same replay (the same seeded episodes: random
moves on the 40 x 40 test sets' instances) and the same learner, so their TD errors must
agree bit for bit; the script stops if they do not. Prints the medians over the repeats of the
time per call and the ratio other / this; paste it into BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def measure(recipe: str, agents: list[int], updates: int, steps: int) -> dict:
    """Runs in the tree that is first on sys.path: seconds per sample() and per update()."""
    import numpy as np
    import torch

    from sigma.grid import GridEnv
    from sigma.grid.testsets import load_testset
    from sigma.train import TrainConfig
    from sigma.train.learner import Learner
    from sigma.train.replay import Episode, SequenceReplay

    torch.manual_seed(0)
    cfg = TrainConfig.from_yaml(recipe)
    rng = np.random.default_rng(0)
    replay = SequenceReplay(cfg.replay_transitions, cfg.seq_len, cfg.n_step, cfg.gamma,
                            cfg.priority_alpha, cfg.priority_beta, cfg.priority_eps, seed=0)
    for n in agents:  # a replay of every setting, as the crowded stage's curriculum holds
        for inst in load_testset(40, n)[:3]:
            net = cfg.network_config
            env = GridEnv(inst, **net.env_options())
            obs, pos = env.observe()
            obs_buf, pos_buf, act_buf, rew_buf = [obs], [pos], [], []
            for _ in range(steps):
                act = rng.integers(0, 5, n)
                (obs, pos), rew, done, _ = env.step(act)
                obs_buf.append(obs)
                pos_buf.append(pos)
                act_buf.append(act)
                rew_buf.append(rew)
                if done:
                    break
            replay.add(Episode(obs=np.stack(obs_buf), pos=np.stack(pos_buf).astype(np.int16),
                               actions=np.stack(act_buf).astype(np.uint8),
                               rewards=np.stack(rew_buf), success=False, setting=(n, 40),
                               demo=bool(n % 8 == 0)))
    learner = Learner(cfg)
    t_sample = t_update = 0.0
    td_sum = 0.0
    for _ in range(updates):
        t0 = time.perf_counter()
        batch = replay.sample(cfg.batch_size, cfg.max_agents)
        t1 = time.perf_counter()
        td, _ = learner.update(batch)
        t2 = time.perf_counter()
        replay.update_priorities(batch.slots, td)
        t_sample += t1 - t0
        t_update += t2 - t1
        td_sum += float(np.sum(td, dtype=np.float64))
    return {"sample": t_sample / updates, "update": t_update / updates, "td_sum": td_sum}


def run_tree(tree: Path, args: argparse.Namespace) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--recipe",
           str(ROOT / args.recipe), "--updates", str(args.updates), "--steps", str(args.steps),
           "--agents", *map(str, args.agents)]
    out = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True)
    if out.returncode:
        sys.exit(f"bench_learner: the run in {tree} failed:\n{out.stderr.strip()}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--against", help="git revision to compare with")
    p.add_argument("--recipe", default="sigma/train/recipes/sigma-small-crowd.yaml")
    p.add_argument("--agents", type=int, nargs="+", default=[4, 8, 16, 32])
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--steps", type=int, default=64, help="steps per replayed episode")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(measure(args.recipe, args.agents, args.updates, args.steps)))
        return
    if not args.against:
        p.error("--against REV is required")
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp)
        archive = subprocess.run(["git", "archive", args.against, "sigma"], cwd=ROOT,
                                 capture_output=True, check=True).stdout
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(other, filter="data")
        this_runs, other_runs = [], []
        for _ in range(args.repeats):
            this_runs.append(run_tree(ROOT, args))
            other_runs.append(run_tree(other, args))
    if {r["td_sum"] for r in this_runs} != {r["td_sum"] for r in other_runs}:
        sys.exit(f"bench_learner: TD errors differ: this tree {this_runs[0]['td_sum']!r}, "
                 f"{args.against} {other_runs[0]['td_sum']!r}")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"{time.strftime('%Y-%m-%d')}, {args.recipe}, agents {args.agents}, "
          f"{args.updates} updates x {args.repeats} repeats; TD errors identical")
    print(f"| per call | this tree (ms) | {args.against} (ms) | {args.against} / this |")
    print("|---|---|---|---|")
    for key in ("sample", "update"):
        a = statistics.median(r[key] for r in this_runs) * 1e3
        b = statistics.median(r[key] for r in other_runs) * 1e3
        print(f"| {key}() | {a:.1f} | {b:.1f} | {b / a:.2f} |")


if __name__ == "__main__":
    main()
