"""Delta data: where the current policy loses most against the expert, the expert's next steps
(MAPF-GPT-DDG's loop, issue 43), written beside the whole solutions as `delta-NNNNNN.npz`.

For each drawn instance (dense: 32 to 192 agents by default) the current policy plays greedily
(no shield, as it is evaluated) for up to `horizon` steps; every `every` steps LaCAM solves from
the state it reached. A window's loss is how much the policy's `every` steps added to the
expert's makespan from there (`every` + makespan after - makespan before); the window that
loses most, if it loses more than `threshold` steps, is solved again from its first state and
the expert's plan is followed for `window` steps from that state (`sigma.train.solutions.follow`,
the env's history kept: the priority channel's steps since each goal are the policy's own),
every agent's observation labelled with its expert move. Instances the policy solves with no
window over the threshold add nothing.

The policy file is read again every `--reload-s` seconds (the learner rewrites RUN/policy.pt
as it trains), so the data follows the policy being trained. Shard k's instances come from the
seed (seed, k); the loop stops at `--cap-gb` (the folder's size, both kinds together) or
`--shards`.

    python -m sigma.train.delta DIR --policy RUN/policy.pt [--recipe R]
        [--agents 32 64 96 128 192] [--families room-40 random-40 room-60] [--every 16]
        [--window 32] [--threshold 3] [--horizon 256] [--shard-agent-steps 20000]
        [--cap-gb 4] [--time-limit 2] [--seed 0] [--reload-s 600]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sigma.grid import GridEnv, Instance, InstanceError
from sigma.policy.policy import SigmaPolicy

from .config import TrainConfig
from .replay import Episode
from .runner import policy_for_recipe
from .solutions import (
    FAMILIES,
    PREFIX,
    RECIPE,
    folder_bytes,
    follow,
    instances,
    list_shards,
    shard_index,
    solve,
    write_shard,
)


@dataclass
class DeltaStats:
    """What one shard's instances gave."""

    instances: int = 0
    solved_by_policy: int = 0
    windows: int = 0
    """Windows recorded (a loss above the threshold)."""
    below: int = 0
    """Instances whose worst window lost no more than the threshold."""
    unsolved: int = 0
    """Checkpoints LaCAM found no plan from within its time limit."""
    losses: list[int] = field(default_factory=list)
    """The recorded windows' losses (steps)."""
    solve_s: float = 0.0


def rollout_checkpoints(policy: SigmaPolicy, instance: Instance, env_options: dict,
                        every: int, horizon: int, window: int) -> tuple[list[GridEnv], bool]:
    """The policy's greedy play on `instance`: a copy of the env every `every` steps from the
    start (each able to run `window` more steps), and whether the policy solved it within
    `horizon` steps."""
    env = GridEnv(instance, max_steps=horizon + window + 1, **env_options)
    obs, pos = env.observe()
    policy.reset()
    snapshots = [copy.deepcopy(env)]
    for t in range(1, horizon + 1):
        (obs, pos), _, _, info = env.step(policy.act(obs, pos))
        if info.success:
            return snapshots, True
        if t % every == 0:
            snapshots.append(copy.deepcopy(env))
    return snapshots, False


def from_state(env: GridEnv, instance: Instance) -> Instance:
    """The instance left at an env's state: its agents where they stand, the same goals."""
    return Instance(instance.map, np.array(env.positions), instance.goals,
                    name=f"{instance.name}@{env.steps}")


def worst_window(policy: SigmaPolicy, instance: Instance, env_options: dict, every: int,
                 horizon: int, window: int, threshold: int, seed: int, time_limit: float,
                 stats: DeltaStats) -> Episode | None:
    """The expert's `window` steps from the start of the window the policy loses most in, or
    None (no window loses more than `threshold`, or the policy solved it without loss)."""
    snapshots, solved = rollout_checkpoints(policy, instance, env_options, every, horizon,
                                            window)
    stats.instances += 1
    stats.solved_by_policy += solved
    if len(snapshots) < 2:  # solved within the first window: nothing to compare
        stats.below += 1
        return None
    makespans = []
    t0 = time.perf_counter()
    for k, snap in enumerate(snapshots):
        plan = solve(from_state(snap, instance), seed + k, 1, time_limit)
        makespans.append(None if plan is None else plan.makespan)
        stats.unsolved += plan is None
    stats.solve_s += time.perf_counter() - t0
    losses = [every + after - before if before is not None and after is not None else -1
              for before, after in zip(makespans, makespans[1:], strict=False)]
    k = int(np.argmax(losses))
    if losses[k] <= threshold:
        stats.below += 1
        return None
    start = snapshots[k]
    t0 = time.perf_counter()
    plan = solve(from_state(start, instance), seed + 10_000 + k, 2, time_limit)
    stats.solve_s += time.perf_counter() - t0
    if plan is None:
        stats.unsolved += 1
        return None
    try:
        episode = follow(from_state(start, instance), plan, env_options, steps=window,
                         env=copy.deepcopy(start))
    except ValueError:
        return None
    stats.windows += 1
    stats.losses.append(int(losses[k]))
    return episode


def load_policy(cfg: TrainConfig, path: Path) -> SigmaPolicy:
    return SigmaPolicy(policy_for_recipe(cfg, path), precision="float32")


def make_delta_shard(index: int, seed: int, policy: SigmaPolicy, families: list[str],
                     agents: list[int], env_options: dict, agent_steps: int, every: int,
                     window: int, threshold: int, horizon: int, time_limit: float,
                     emit: Callable[[str], None] | None = None
                     ) -> tuple[list[Episode], DeltaStats]:
    """Delta shard `index`: windows from instances drawn from the seed (seed, index) until they
    hold `agent_steps` agent-steps; `emit` hears a line per instance."""
    rng = np.random.default_rng([seed, 1_000_003, index])
    stats = DeltaStats()
    episodes: list[Episode] = []
    held = 0
    t0 = time.perf_counter()
    for _, instance in instances(rng, families, agents):
        try:
            ep = worst_window(policy, instance, env_options, every, horizon, window,
                              threshold, int(rng.integers(2**31)), time_limit, stats)
        except InstanceError:
            continue
        if emit is not None:
            emit(f"  delta shard {index}, instance {stats.instances} ({instance.name}): "
                 + (f"window recorded, loss {stats.losses[-1]} steps" if ep is not None else
                    "nothing recorded") + f"; {held + (ep.steps * ep.n_agents if ep else 0)}"
                 f" of {agent_steps} agent-steps, {time.perf_counter() - t0:.0f} s")
        if ep is None:
            continue
        episodes.append(ep)
        held += ep.steps * ep.n_agents
        if held >= agent_steps:
            return episodes, stats
    raise AssertionError("unreachable: instances() never ends")


def run(out: Path, cfg: TrainConfig, policy_path: Path, families: list[str],
        agents: list[int], shards: int | None, cap_bytes: int, agent_steps: int, every: int,
        window: int, threshold: int, horizon: int, time_limit: float, seed: int,
        reload_s: float, emit: Callable[[str], None] = print) -> int:
    """Write delta shards into `out` after those it has, until `shards` or `cap_bytes`;
    returns the number written now."""
    unknown = sorted(set(families) - set(FAMILIES))
    if unknown or not families:
        raise ValueError(f"families {unknown or families}: allowed {sorted(FAMILIES)}")
    if not agents or min(agents) < 1:
        raise ValueError(f"agents {agents}: need agent counts >= 1")
    if every < 1 or window < 1 or horizon < every:
        raise ValueError(f"every = {every}, window = {window}, horizon = {horizon}: need "
                         "every, window >= 1 and horizon >= every")
    out.mkdir(parents=True, exist_ok=True)
    env_options = cfg.network_config.env_options()
    policy = load_policy(cfg, policy_path)
    loaded_at, loaded_mtime = time.monotonic(), policy_path.stat().st_mtime
    have = list_shards(out, "delta")
    index = shard_index(have[-1]) + 1 if have else 0
    size = folder_bytes(out)
    emit(f"{out}: {len(have)} delta shards there, folder {size / 2**30:.3f} GiB; writing "
         f"from delta shard {index} with {policy_path}")
    t0, written, steps_done = time.perf_counter(), 0, 0
    while (shards is None or index < shards) and size < cap_bytes:
        if time.monotonic() - loaded_at > reload_s and \
                policy_path.stat().st_mtime != loaded_mtime:
            try:
                policy = load_policy(cfg, policy_path)
                loaded_mtime = policy_path.stat().st_mtime
                emit(f"reloaded {policy_path}")
            except (ValueError, OSError) as exc:  # mid-write: the next try
                emit(f"could not reload {policy_path} ({exc}); keeping the policy loaded")
            loaded_at = time.monotonic()
        episodes, stats = make_delta_shard(index, seed, policy, families, agents, env_options,
                                           agent_steps, every, window, threshold, horizon,
                                           time_limit, emit)
        bytes_ = write_shard(out / f"{PREFIX['delta']}-{index:06d}.npz", episodes, "delta")
        size = folder_bytes(out)
        written += 1
        held = sum(e.steps * e.n_agents for e in episodes)
        steps_done += held
        rate = steps_done / (time.perf_counter() - t0)
        emit(f"delta shard {index}: {stats.windows} windows of {stats.instances} instances "
             f"({stats.solved_by_policy} solved by the policy, {stats.below} lost <= "
             f"{threshold}, {stats.unsolved} LaCAM misses), loss median "
             f"{float(np.median(stats.losses)):.0f} steps, {held} agent-steps, "
             f"{bytes_ / 2**20:.1f} MiB, LaCAM {stats.solve_s:.0f} s; {rate:.0f} agent-steps/s, "
             f"folder {size / 2**30:.3f} GiB")
        index += 1
    emit(f"stopped: {written} delta shards written, folder {size / 2**30:.3f} GiB"
         + (" (cap reached)" if size >= cap_bytes else ""))
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sigma.train.delta",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--policy", type=Path, required=True,
                    help="the policy to play (the run's policy.pt, reread as it changes)")
    ap.add_argument("--recipe", type=Path, default=RECIPE)
    ap.add_argument("--agents", type=int, nargs="+", default=[32, 64, 96, 128, 192])
    ap.add_argument("--families", nargs="+", default=["room-40", "random-40", "room-60"],
                    choices=sorted(FAMILIES))
    ap.add_argument("--every", type=int, default=16)
    ap.add_argument("--window", type=int, default=32)
    ap.add_argument("--threshold", type=int, default=3)
    ap.add_argument("--horizon", type=int, default=256)
    ap.add_argument("--shards", type=int)
    ap.add_argument("--shard-agent-steps", type=int, default=20_000)
    ap.add_argument("--cap-gb", type=float, default=4.0)
    ap.add_argument("--time-limit", type=float, default=2.0, help="seconds per LaCAM search")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reload-s", type=float, default=600.0)
    args = ap.parse_args(argv)
    try:
        if not args.policy.is_file():
            raise ValueError(f"--policy {args.policy}: no such file")
        cfg = TrainConfig.from_yaml(args.recipe)
        run(args.out, cfg, args.policy, args.families, args.agents, args.shards,
            int(args.cap_gb * 2**30), args.shard_agent_steps, args.every, args.window,
            args.threshold, args.horizon, args.time_limit, args.seed, args.reload_s,
            emit=lambda line: print(line, flush=True))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
