"""Whole expert solutions, followed along: the training data of MAPF-GPT (issue 43).

LaCAM solves an instance once; the grid env then follows that one joint solution from start to
end and records, at every step, every agent's observation (the exact view the recipe's network
reads: `NetworkConfig.env_options`) and its move in the solution. The labels therefore agree
across agents and steps, which LaCAM's first move from each visited state (a new search every
step, the crowd-LaCAM stage) does not: a second search from the same state moves differently at
10 to 22 % of the agent-steps in crowds (RESULTS.md, "Where it flattened").

The data lives in a folder of shards, `shard-NNNNNN.npz` (whole solutions) and `delta-NNNNNN.npz`
(the DDG loop's expert windows, `sigma.train.delta`), each a few hundred thousand agent-steps,
npz without pickles, written whole and moved into place. A shard holds its episodes' arrays
concatenated (`write_shard`); `read_shard` gives them back as `sigma.train.Episode`s marked as
demonstrations (the taken action is the label), which is what `SequenceReplay` cuts into the
recipe's sequences (`seq_len` steps, the GRU from zeros at a sequence's first step, as the
learner trains). Shard k's instances come from the seed (seed, k), so a generator that stops
resumes where it stopped with the same data; it stops by itself once the folder holds `--cap-gb`.

    python -m sigma.train.solutions generate DIR [--recipe R] [--agents 8 16 32 64 128]
        [--families room-40 room-60 random-20 random-40] [--shards N] [--cap-gb 6]
        [--shard-agent-steps 200000] [--tries 4] [--time-limit 5] [--seed 0]
    python -m sigma.train.solutions info DIR
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import zipfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sigma.grid import GridEnv, Instance, InstanceError, random_map, room_map, sample_instance
from sigma.planners.lacam import LaCAMPlanner
from sigma.planners.plan import Plan

from .config import TrainConfig
from .replay import Episode

FORMAT = "sigma-solutions/1"
KINDS = ("solution", "delta")
"""What a shard's episodes are: whole solutions from the start, or DDG's expert windows."""
PREFIX = {"solution": "shard", "delta": "delta"}
RECIPE = Path(__file__).resolve().parent / "recipes" / "sigma-small-prio-solutions.yaml"
EPISODE_COLUMNS = ("steps", "agents", "success", "size", "kind")


@dataclass(frozen=True)
class Family:
    """A kind of map the generator draws instances on."""

    kind: str
    """'room' (`sigma.grid.room_map`, the project's test sets' generator) or 'random'."""
    size: int
    density: tuple[float, float] = (0.1, 0.3)
    """Obstacle density range of random maps (POGEMA's random maps: 0.1 to 0.3)."""

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        if self.kind == "room":
            return room_map(self.size, seed=rng)
        return random_map(self.size, density=float(rng.uniform(*self.density)), seed=rng)


FAMILIES = {"room-40": Family("room", 40), "room-60": Family("room", 60),
            "random-20": Family("random", 20), "random-40": Family("random", 40)}
MAX_FILL = 0.25
"""Agents per free cell at most: a draw denser than this is skipped (a 20 x 20 random map holds
at most about 70 agents)."""


def solve(instance: Instance, seed: int, tries: int = 1, time_limit: float = 5.0) -> Plan | None:
    """LaCAM's solution with the lowest sum of costs over `tries` searches (seeds seed,
    seed + 1, ...); None where none finds one within `time_limit` seconds each."""
    best: Plan | None = None
    for k in range(tries):
        result = LaCAMPlanner(seed=seed + k).plan(instance, time_limit=time_limit)
        if result.success and (best is None or result.plan.sum_of_costs < best.sum_of_costs):
            best = result.plan
    return best


def follow(instance: Instance, plan: Plan, env_options: dict, steps: int | None = None,
           env: GridEnv | None = None) -> Episode:
    """The episode of the grid env following `plan` from its first configuration: every agent's
    observation before each step and after the last, its move in the plan as action and label.
    `steps` cuts it short; `env` continues one that stands at the plan's first configuration
    (its history, the priority channel's steps since each goal, kept). ValueError where the env
    does not reproduce the plan (a move its rules cancel)."""
    actions = plan.actions()[:steps]
    if env is None:
        env = GridEnv(instance, max_steps=max(len(actions), 1), **env_options)
    elif not np.array_equal(env.positions, plan.paths[0]):
        raise ValueError("follow: the env does not stand at the plan's first configuration")
    obs, pos = env.observe()
    obs_buf, pos_buf, rew_buf = [obs], [pos], []
    success = bool(env.on_goal.all())
    for t, act in enumerate(actions):
        (obs, pos), rewards, _, info = env.step(act)
        if not np.array_equal(pos, plan.paths[t + 1]):
            wrong = np.flatnonzero((pos != plan.paths[t + 1]).any(1))
            raise ValueError(f"follow: step {t + 1} of the plan is not what the env does "
                             f"(agents {wrong[:5].tolist()} end elsewhere)")
        obs_buf.append(obs)
        pos_buf.append(pos)
        rew_buf.append(rewards)
        success = info.success
    n = instance.n_agents
    return Episode(obs=np.stack(obs_buf), pos=np.stack(pos_buf).astype(np.int16),
                   actions=actions.astype(np.uint8).reshape(len(actions), n),
                   rewards=(np.stack(rew_buf) if rew_buf else np.zeros((0, n))).astype(np.float32),
                   success=success, demo=True, setting=(n, max(instance.shape)))


# ---------------------------------------------------------------------------------------------
# Shards


def write_shard(path: Path, episodes: list[Episode], kind: str = "solution") -> int:
    """Write `episodes` to `path` (whole, then moved into place); returns its bytes."""
    if kind not in KINDS:
        raise ValueError(f"shard kind {kind!r}: allowed {list(KINDS)}")
    if not episodes:
        raise ValueError(f"{path}: a shard needs at least one episode")
    shape = episodes[0].obs.shape[2:]
    for ep in episodes:
        if ep.obs.shape[2:] != shape:
            raise ValueError(f"{path}: observations {ep.obs.shape[2:]} and {shape} in one shard")
    packed = (*shape[:-1], (shape[-1] + 7) // 8)
    table = np.array([[ep.steps, ep.n_agents, int(ep.success), ep.setting[1], KINDS.index(kind)]
                      for ep in episodes], dtype=np.int64)
    arrays = {
        "format": np.array(FORMAT), "episodes": table,
        "obs_shape": np.array(shape, dtype=np.int64),
        "obs": np.concatenate([np.packbits(ep.obs, axis=-1).reshape(-1, *packed)
                               for ep in episodes]),
        "pos": np.concatenate([ep.pos.reshape(-1, 2) for ep in episodes]).astype(np.int16),
        "actions": np.concatenate([ep.actions.reshape(-1) for ep in episodes]).astype(np.uint8),
        "rewards": np.concatenate([ep.rewards.reshape(-1) for ep in episodes]).astype(np.float32),
    }
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    os.replace(tmp, path)
    return path.stat().st_size


def read_shard(path: str | Path) -> list[Episode]:
    """The episodes of one shard, as demonstrations; ValueError naming the file and what is
    wrong with it otherwise."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a solution shard ({exc})") from None
    try:
        with data:
            missing = [k for k in ("format", "episodes", "obs_shape", "obs", "pos", "actions",
                                   "rewards") if k not in data.files]
            if missing:
                raise ValueError(f"lacks {', '.join(missing)}")
            if str(data["format"]) != FORMAT:
                raise ValueError(f"format {str(data['format'])!r}, expected {FORMAT!r}")
            table, shape = data["episodes"], tuple(int(v) for v in data["obs_shape"])
            obs, pos, actions, rewards = (data[k] for k in ("obs", "pos", "actions", "rewards"))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    except (OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:  # damaged
        raise ValueError(f"{path}: damaged shard ({exc})") from None
    if table.ndim != 2 or table.shape[1] != len(EPISODE_COLUMNS) or len(shape) != 3:
        raise ValueError(f"{path}: episode table {table.shape} or observation shape {shape} is "
                         f"not ({len(EPISODE_COLUMNS)} columns, 3 dims)")
    steps, agents = table[:, 0], table[:, 1]
    views, moves = int(((steps + 1) * agents).sum()), int((steps * agents).sum())
    packed = (shape[0], shape[1], (shape[2] + 7) // 8)
    if (obs.shape != (views, *packed) or pos.shape != (views, 2) or actions.shape != (moves,)
            or rewards.shape != (moves,) or (table < 0).any() or (actions > 4).any()):
        raise ValueError(f"{path}: arrays do not match its episode table (obs {obs.shape}, pos "
                         f"{pos.shape}, actions {actions.shape} for {views} views and {moves} "
                         f"moves of {packed} packed)")
    episodes = []
    v = m = 0
    for t, n, success, size, _ in table.tolist():
        view = slice(v, v + (t + 1) * n)
        move = slice(m, m + t * n)
        episodes.append(Episode(
            obs=np.unpackbits(obs[view], axis=-1, count=shape[2]).astype(bool).reshape(
                t + 1, n, *shape),
            pos=pos[view].reshape(t + 1, n, 2), actions=actions[move].reshape(t, n),
            rewards=rewards[move].reshape(t, n), success=bool(success), demo=True,
            setting=(n, size)))
        v, m = view.stop, move.stop
    return episodes


def shard_index(path: Path) -> int:
    return int(path.stem.split("-")[-1])


def list_shards(folder: str | Path, kind: str | None = None) -> list[Path]:
    """The finished shards in `folder` (of one kind, or both), oldest index first."""
    kinds = [kind] if kind else list(KINDS)
    found = [p for k in kinds for p in Path(folder).glob(f"{PREFIX[k]}-[0-9]*.npz")]
    return sorted(found, key=lambda p: (p.name.split("-")[0], shard_index(p)))


def folder_bytes(folder: str | Path) -> int:
    return sum(p.stat().st_size for p in list_shards(folder))


# ---------------------------------------------------------------------------------------------
# The generator


def instances(rng: np.random.Generator, families: list[str], agents: list[int]
              ) -> Iterator[tuple[str, Instance]]:
    """(family, instance) draws, the family and agent count uniform each time; a draw whose map
    has too little room (`MAX_FILL`) is drawn again."""
    while True:
        name = families[int(rng.integers(len(families)))]
        n = agents[int(rng.integers(len(agents)))]
        grid = FAMILIES[name].draw(rng)
        if n > MAX_FILL * int((grid == 0).sum()):
            continue
        try:
            yield name, sample_instance(grid, n, seed=rng, name=f"{name}-{n}")
        except InstanceError:
            continue


def make_shard(index: int, seed: int, families: list[str], agents: list[int],
               env_options: dict, agent_steps: int, tries: int, time_limit: float
               ) -> tuple[list[Episode], dict]:
    """Shard `index`'s episodes (its instances drawn from the seed (seed, index)) until they
    hold `agent_steps` agent-steps; and counts of what was skipped."""
    rng = np.random.default_rng([seed, index])
    episodes: list[Episode] = []
    stats = {"unsolved": 0, "not_followed": 0, "solve_s": 0.0}
    held = 0
    for _, instance in instances(rng, families, agents):
        t0 = time.perf_counter()
        plan = solve(instance, int(rng.integers(2**31)), tries, time_limit)
        stats["solve_s"] += time.perf_counter() - t0
        if plan is None:
            stats["unsolved"] += 1
            continue
        try:
            ep = follow(instance, plan, env_options)
        except ValueError:
            stats["not_followed"] += 1
            continue
        episodes.append(ep)
        held += ep.steps * ep.n_agents
        if held >= agent_steps:
            return episodes, stats


def generate(out: Path, cfg: TrainConfig, families: list[str], agents: list[int],
             shards: int | None, cap_bytes: int, agent_steps: int, tries: int,
             time_limit: float, seed: int, emit: Callable[[str], None] = print) -> int:
    """Write shards into `out` after those it has, until it has `shards` of them or holds
    `cap_bytes`; returns the number written now."""
    out.mkdir(parents=True, exist_ok=True)
    unknown = sorted(set(families) - set(FAMILIES))
    if unknown or not families:
        raise ValueError(f"families {unknown or families}: allowed {sorted(FAMILIES)}")
    if not agents or min(agents) < 1:
        raise ValueError(f"agents {agents}: need agent counts >= 1")
    env_options = cfg.network_config.env_options()
    have = list_shards(out, "solution")
    first = shard_index(have[-1]) + 1 if have else 0
    size = size_before = folder_bytes(out)
    t0 = time.perf_counter()
    written = steps_done = 0
    emit(f"{out}: {len(have)} shards ({size / 2**30:.3f} GiB) there; writing from shard "
         f"{first}, cap {cap_bytes / 2**30:.2f} GiB" + (f", up to {shards} shards" if shards
                                                      else ""))
    index = first
    while (shards is None or index < shards) and size < cap_bytes:
        episodes, stats = make_shard(index, seed, families, agents, env_options, agent_steps,
                                     tries, time_limit)
        bytes_ = write_shard(out / f"{PREFIX['solution']}-{index:06d}.npz", episodes)
        size += bytes_
        written += 1
        steps_done += sum(ep.steps * ep.n_agents for ep in episodes)
        took = time.perf_counter() - t0
        rate = steps_done / took
        shard_bytes = (size - size_before) / written
        left = max(cap_bytes - size, 0) / shard_bytes
        if shards is not None:
            left = min(left, shards - index - 1)
        eta = left * took / written
        held = sum(e.steps * e.n_agents for e in episodes)
        emit(f"shard {index}: {len(episodes)} episodes, {held} agent-steps, "
             f"{bytes_ / 2**20:.1f} MiB (unsolved {stats['unsolved']}, not "
             f"followed {stats['not_followed']}, LaCAM {stats['solve_s']:.1f} s); "
             f"{rate:.0f} agent-steps/s, folder {size / 2**30:.3f} GiB, ETA {eta / 60:.0f} min")
        index += 1
    emit(f"stopped: {written} shards written, folder {size / 2**30:.3f} GiB"
         + (" (cap reached)" if size >= cap_bytes else ""))
    return written


def info(folder: Path, emit: Callable[[str], None] = print) -> dict:
    """Counts of a data folder: shards, episodes, agent-steps by kind and agent count."""
    summary: dict = {}
    for path in list_shards(folder):
        with np.load(path, allow_pickle=False) as data:
            if "episodes" not in data.files:
                raise ValueError(f"{path}: not a solution shard (no episode table)")
            table = data["episodes"]
        for t, n, success, _, kind in table.tolist():
            row = summary.setdefault(KINDS[kind], {}).setdefault(n, [0, 0, 0])
            row[0] += 1
            row[1] += t * n
            row[2] += success
    for kind, rows in summary.items():
        for n, (episodes, steps, solved) in sorted(rows.items()):
            emit(f"{kind:8s} {n:4d} agents: {episodes} episodes ({solved} to the end), "
                 f"{steps} agent-steps")
    emit(f"{len(list_shards(folder))} shards, {folder_bytes(folder) / 2**30:.3f} GiB")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sigma.train.solutions",
                                 description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    g = sub.add_parser("generate", help="solve instances with LaCAM and write followed-along "
                                        "episodes as shards")
    g.add_argument("out", type=Path)
    g.add_argument("--recipe", type=Path, default=RECIPE,
                   help="the training recipe whose observations to record")
    g.add_argument("--agents", type=int, nargs="+", default=[8, 16, 32, 64, 128])
    g.add_argument("--families", nargs="+", default=list(FAMILIES), choices=sorted(FAMILIES))
    g.add_argument("--shards", type=int, help="stop at this shard index (default: the cap)")
    g.add_argument("--cap-gb", type=float, default=6.0, help="stop when the folder holds this")
    g.add_argument("--shard-agent-steps", type=int, default=200_000)
    g.add_argument("--tries", type=int, default=4,
                   help="LaCAM searches per instance; the lowest sum of costs is kept")
    g.add_argument("--time-limit", type=float, default=5.0, help="seconds per LaCAM search")
    g.add_argument("--seed", type=int, default=0)
    i = sub.add_parser("info", help="what a data folder holds")
    i.add_argument("out", type=Path)
    args = ap.parse_args(argv)
    try:
        if args.command == "info":
            info(args.out)
            return 0
        if args.tries < 1 or args.shard_agent_steps < 1 or args.cap_gb <= 0:
            ap.error("--tries and --shard-agent-steps must be >= 1, --cap-gb > 0")
        cfg = TrainConfig.from_yaml(args.recipe)
        generate(args.out, cfg, args.families, args.agents, args.shards,
                 int(args.cap_gb * 2**30), args.shard_agent_steps, args.tries, args.time_limit,
                 args.seed, emit=lambda line: print(line, flush=True))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
