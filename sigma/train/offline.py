"""Training on a folder of expert data, offline (issue 43): the recipe's learner (objective
'imitation', the sheaf's section loss kept) on the shards that `sigma.train.solutions` and the
DDG loop (`sigma.train.delta`) write, while they go on writing.

Two pools hold shards of the folder: whole solutions and, once there are any, delta windows,
which fill `expert_delta_share` of each batch; each pool keeps one replay per agent count.
Every `data_reload_every` updates each takes in one more shard (one it has not read yet, newest
first, else the one it read longest ago; the oldest episodes are evicted), so a long run moves
through a folder larger than memory and sees what the generators add. A batch's agent count is
drawn by its share of the agent-steps read, its sequences uniformly over that count's
agent-steps, and each trains every agent in it: every agent-step of the data weighs the same in
expectation, and batches carry no agent padding. Checkpoints, snapshots, the log and
`--resume` are the runner's own (`sigma.train.runner`); a resumed run reads the folder again.

    python -m sigma.train --config sigma/train/recipes/sigma-small-prio-solutions.yaml \\
        --data DIR --out RUN [--resume]
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .config import TrainConfig
from .replay import Batch, SequenceReplay
from .runner import _Bookkeeping, _setup
from .solutions import list_shards, read_shard

AGENT_SUM = 8 + 16 + 32 + 64 + 128
"""The generator's default agent counts, summed: the replay of n agents holds capacity * n /
AGENT_SUM agent-steps, so that a folder of those counts (each count's agent-steps about n times
its episodes' steps) fills `capacity` in all, each count in its share."""


class ShardPool:
    """The shards of one kind of a data folder, in one replay per agent count. A batch comes
    from one agent count, drawn by its share of the agent-steps read so far, and within it
    uniformly: every agent-step of the data weighs the same in expectation (a batch's loss is
    its labels' mean), and no batch is padded with agents (a 128-agent sequence beside 8-agent
    ones would make most of it padding)."""

    def __init__(self, cfg: TrainConfig, folder: Path, kind: str, capacity: int, seed: int,
                 emit: Callable[[str], None]) -> None:
        self.cfg, self.folder, self.kind, self.emit = cfg, folder, kind, emit
        self.capacity = capacity
        self.buckets: dict[int, SequenceReplay] = {}
        self.mass: dict[int, int] = {}
        """Agent count -> agent-steps read of it (what the draw of a batch's count follows)."""
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.loaded: dict[str, int] = {}
        """Shard name -> the load it was last read in."""
        self.bad: set[str] = set()
        self.loads = 0
        self.steps_read = 0

    def __len__(self) -> int:
        return sum(len(r) for r in self.buckets.values())

    def pick(self) -> Path | None:
        """The next shard to read: an unread one (newest first), else the one read longest
        ago; None where the folder has none that is not bad or already all in the replay."""
        shards = [p for p in list_shards(self.folder, self.kind) if p.name not in self.bad]
        unread = [p for p in shards if p.name not in self.loaded]
        if unread:
            return unread[-1]
        if not shards or not self.full():
            return None
        return min(shards, key=lambda p: self.loaded[p.name])

    def full(self) -> bool:
        """Some agent count's replay has evicted episodes (the folder is larger than it)."""
        return any(r.added_transitions > r.transitions for r in self.buckets.values())

    def load(self, path: Path) -> int:
        """Read one shard into the replays; returns its agent-steps (0 for a bad shard, which
        is reported once and never read again)."""
        try:
            episodes = read_shard(path)
        except ValueError as exc:
            self.bad.add(path.name)
            self.emit(f"skipping a bad shard: {exc}")
            return 0
        added = 0
        for ep in episodes:
            n = ep.n_agents
            if n not in self.buckets:
                cfg = self.cfg
                size = max(self.capacity * n // AGENT_SUM, 1)
                self.buckets[n] = SequenceReplay(size, cfg.seq_len, cfg.n_step, cfg.gamma,
                                                 seed=self.seed * 1000 + n)
            if ep.steps * n > self.buckets[n].capacity:
                continue
            self.buckets[n].add(ep)
            self.mass[n] = self.mass.get(n, 0) + ep.steps * n
            added += ep.steps * n
            self.steps_read += ep.steps
        self.loads += 1
        self.loaded[path.name] = self.loads
        return added

    def fill(self, limit: int | None = None) -> int:
        """Read unread shards until none is left or an agent count's replay is full, or (with
        `limit`) that many shards of any; returns how many."""
        count = 0
        while limit is None or count < limit:
            path = self.pick()
            if path is None or (limit is None and (path.name in self.loaded or self.full())):
                break
            self.load(path)
            count += 1
        return count

    def sample(self, batch_size: int) -> Batch:
        """`batch_size` sequences of one agent count (drawn by its agent-steps), uniform over
        its replay's agent-steps (the focus agent first; every agent of a step is trained)."""
        counts = sorted(n for n, r in self.buckets.items() if len(r))
        if not counts:
            raise ValueError(f"{self.folder}: no {self.kind} data read yet")
        mass = np.array([self.mass[n] for n in counts], dtype=np.float64)
        n = counts[int(self.rng.choice(len(counts), p=mass / mass.sum()))]
        return self.buckets[n].sample(batch_size, n)


def pad_agents(batch: Batch, n: int) -> Batch:
    """`batch` with its agent axis padded to `n` (padding as `SequenceReplay.sample` pads)."""
    have = batch.valid.shape[1]
    if have == n:
        return batch
    out = {}
    for f in dataclasses.fields(Batch):
        value = getattr(batch, f.name)
        axis = AGENT_AXIS.get(f.name)
        if value is None or axis is None:
            out[f.name] = value
            continue
        widths = [(0, 0)] * value.ndim
        widths[axis] = (0, n - have)
        out[f.name] = np.pad(value, widths, constant_values=-1 if f.name == "step_labels" else 0)
    return Batch(**out)


AGENT_AXIS = {"obs": 2, "pos": 2, "valid": 1, "labels": 1, "actions": 1, "returns": 1,
              "step_labels": 2, "step_ties": 2}


def concat(batches: list[Batch]) -> Batch:
    """One batch of several with the same sequence length and agent padding."""
    if len(batches) == 1:
        return batches[0]
    n = max(b.valid.shape[1] for b in batches)
    batches = [pad_agents(b, n) for b in batches]
    merged = {}
    for f in dataclasses.fields(Batch):
        values = [getattr(b, f.name) for b in batches]
        merged[f.name] = None if any(v is None for v in values) else np.concatenate(values)
    return Batch(**merged)


def delta_count(cfg: TrainConfig, have_delta: bool) -> int:
    """Sequences of a batch drawn from the delta windows."""
    return int(cfg.batch_size * cfg.expert_delta_share) if have_delta else 0


def train_offline(cfg: TrainConfig, out_dir: str | Path, resume: bool = False,
                  emit: Callable[[str], None] = print, poll_s: float = 30.0) -> dict:
    """The recipe's learner on `cfg.expert_data` until `total_updates` (see the module)."""
    if not cfg.expert_data:
        raise ValueError("train_offline needs expert_data: the folder of shards to train on")
    folder = Path(cfg.expert_data)
    if not folder.is_dir():
        raise ValueError(f"expert_data {folder}: no such folder (write one with python -m "
                         "sigma.train.solutions generate)")
    out_dir = Path(out_dir)
    learner, curriculum, counters = _setup(cfg, out_dir, resume)
    book = _Bookkeeping(cfg, out_dir, learner, curriculum, counters, emit)
    seed = cfg.seed * 1000 + learner.updates  # a resumed run draws other sequences
    delta_capacity = max(int(cfg.replay_transitions * cfg.expert_delta_share), 1)
    pools = {"solution": ShardPool(cfg, folder, "solution", cfg.replay_transitions, seed, emit),
             "delta": ShardPool(cfg, folder, "delta", delta_capacity, seed + 1, emit)}
    solutions, delta = pools["solution"], pools["delta"]
    counters.setdefault("labels", 0)
    counters.setdefault("sequences", 0)
    t_rate, labels_mark, seq_mark = time.perf_counter(), counters["labels"], counters["sequences"]

    def describe() -> str:
        nonlocal t_rate, labels_mark, seq_mark
        dt = max(time.perf_counter() - t_rate, 1e-9)
        rates = (f"{(counters['sequences'] - seq_mark) / dt:.1f} sequences/s, "
                 f"{(counters['labels'] - labels_mark) / dt:.0f} labels/s")
        t_rate = time.perf_counter()
        labels_mark, seq_mark = counters["labels"], counters["sequences"]
        return (f"data: {len(solutions.loaded)} solution shards ({len(solutions)} agent-steps), "
                f"{len(delta.loaded)} delta ({len(delta)}); {rates}")

    try:
        for pool in pools.values():
            pool.fill()
        while len(solutions) < cfg.learning_starts:
            book.report(f"waiting for data: {len(solutions)} of {cfg.learning_starts} "
                        f"agent-steps in {folder}", force=True)
            time.sleep(poll_s)
            for pool in pools.values():
                pool.fill()
        counters["env_steps"] = solutions.steps_read + delta.steps_read
        while learner.updates < cfg.total_updates:
            if learner.updates % cfg.data_reload_every == 0:
                for pool in pools.values():
                    pool.fill(limit=1)
                counters["env_steps"] = solutions.steps_read + delta.steps_read
            k = delta_count(cfg, len(delta) > 0)
            parts = [solutions.sample(cfg.batch_size - k)]
            if k:
                parts.append(delta.sample(k))
            _, stats = learner.update(concat(parts))
            counters["labels"] += int(stats.get("labels", 0))
            counters["sequences"] += cfg.batch_size
            book.after_update(stats)
            if time.perf_counter() - book.progress.t_last >= cfg.log_every_s:
                book.report(describe() + (f" eval SR {book.sr:.2f}" if book.sr is not None
                                          else ""))
    finally:
        result = book.finish()
    return result
