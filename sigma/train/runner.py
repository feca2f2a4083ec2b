"""Running actors, replay and learner: in one process (`inline`, seeded and reproducible, for
tests and debugging), as separate local processes (`local`, Python multiprocessing), or on a
Ray cluster (`ray`). The three share `Actor`, `SequenceReplay`, `Curriculum` and `Learner`;
only the plumbing between them differs.

Progress goes to the log as periodic lines (env steps/s, updates/s, loss, l_sec, curriculum,
evaluation SR); `checkpoint.pt` (learner, optimizer, curriculum, counters) and `policy.pt`
(the current network as a SigmaPolicy checkpoint) are rewritten as training goes, so a run
that stops loses at most `checkpoint_every` updates and resumes with `resume=True`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from sigma.grid.metrics import EpisodeResult, summarize
from sigma.policy import (
    CheckpointError,
    NetworkConfig,
    SigmaNetwork,
    load_checkpoint,
    preset,
    save_checkpoint,
    shipped_checkpoint,
)

from .actor import Actor, Curriculum, actor_roles
from .config import MOVED_TO_NETWORK, TrainConfig
from .learner import Learner, build_network
from .replay import Batch, Episode, SequenceReplay

CHECKPOINT_FORMAT = "sigma-train/1"
PUBLISH_EVERY = 5
"""Learner updates between two publications of its weights to the actors' copy (the
shared-memory network of `train_local`, the Ray weight store of `train_ray`; `train_inline`'s
actors read the learner's network itself). Publishing copies every parameter, and the actors
take a copy only every `actor_sync_every` env steps, so publishing after every update would
mostly copy weights that no actor reads; 5 is the pipeline's first setting, not a tuned one."""


def _replay(cfg: TrainConfig) -> SequenceReplay:
    return SequenceReplay(cfg.replay_transitions, cfg.seq_len, cfg.n_step, cfg.gamma,
                          cfg.priority_alpha, cfg.priority_beta, cfg.priority_eps, seed=cfg.seed)


def _mean_of_measured(values: list[float]) -> float:
    """The mean of a stat over the updates that measured it (nan: one had nothing to measure
    on, as a batch without a blocked agent-step for `agree_blocked`); nan if none did."""
    measured = [v for v in values if not np.isnan(v)]
    return float(np.mean(measured)) if measured else float("nan")


class Progress:
    """Periodic progress lines with rates and an ETA, to a callback and a log file."""

    def __init__(self, cfg: TrainConfig, out_dir: Path, emit: Callable[[str], None],
                 updates: int = 0, env_steps: int = 0) -> None:
        self.cfg, self.emit = cfg, emit
        self.log = open(out_dir / "train.log", "a")  # noqa: SIM115 - closed in close()
        self.t0 = self.t_last = time.perf_counter()
        self.steps_last, self.updates_last = env_steps, updates
        self.stats: list[dict] = []

    def add(self, stats: dict) -> None:
        self.stats.append(stats)

    def maybe_report(self, updates: int, env_steps: int, curriculum: str, extra: str = "",
                     force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self.t_last < self.cfg.log_every_s:
            return
        dt = max(now - self.t_last, 1e-9)
        sps = (env_steps - self.steps_last) / dt
        ups = (updates - self.updates_last) / dt
        eta = (self.cfg.total_updates - updates) / ups if ups > 0 else float("inf")
        mean = {k: _mean_of_measured([s[k] for s in self.stats]) for k in self.stats[0]} \
            if self.stats else {}
        line = (f"[{now - self.t0:7.0f}s] updates {updates}/{self.cfg.total_updates} "
                f"({ups:.1f}/s, ETA {eta / 60:.0f} min) env steps {env_steps} ({sps:.0f}/s) "
                + (f"loss {mean['loss']:.4f} l_sec {mean['l_sec']:.5f} " if mean else "")
                + (f"q {mean['q']:.2f} " if "q" in mean else "")
                + (f"agree {mean['agree']:.3f} " if "agree" in mean else "")
                + (f"(ties {mean['agree_ties']:.3f}) " if "agree_ties" in mean else "")
                + (f"blocked {mean['blocked']:.2f} (agree {mean['agree_blocked']:.3f}) "
                   if "agree_blocked" in mean else "")
                + (f"outranked {mean['outranked']:.3f} (agree {mean['agree_outranked']:.3f}) "
                   if "agree_outranked" in mean else "")
                + f"curriculum {curriculum}" + (f" {extra}" if extra else ""))
        self.emit(line)
        self.log.write(line + "\n")
        self.log.flush()
        self.t_last, self.steps_last, self.updates_last = now, env_steps, updates
        self.stats.clear()

    def close(self) -> None:
        self.log.close()


def evaluate(cfg: TrainConfig, network, episodes: int | None = None) -> float:
    """Greedy success rate on a fixed, seeded set of episodes of `cfg.eval_setting`."""
    actor = Actor(cfg, index=-1, network=network, seed=cfg.seed + 12345)
    results = []
    for _ in range(episodes or cfg.eval_episodes):
        ep = actor.play(tuple(cfg.eval_setting), greedy=True)
        results.append(EpisodeResult(ep.success, ep.steps, int(ep.success) * ep.n_agents,
                                     ep.n_agents, cfg.max_episode_steps))
    return summarize(results).success_rate


def save_training(out_dir: Path, cfg: TrainConfig, learner: Learner, curriculum: Curriculum,
                  counters: dict) -> None:
    state = {"format": CHECKPOINT_FORMAT, "config": json.dumps(cfg.to_dict()),
             "learner": learner.state_dict(), "curriculum": curriculum.state_dict(),
             "counters": dict(counters)}
    tmp = out_dir / "checkpoint.pt.tmp"
    torch.save(state, tmp)
    os.replace(tmp, out_dir / "checkpoint.pt")  # never leave a half-written checkpoint
    save_policy(out_dir / "policy.pt", cfg, learner, counters)


def save_policy(path: Path, cfg: TrainConfig, learner: Learner, counters: dict) -> None:
    """The learner's network as a `SigmaPolicy` checkpoint, with the recipe that trained it;
    written next to `path` and moved into place, so a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    save_checkpoint(tmp, learner.net,
                    {"updates": learner.updates, "variant": cfg.variant, "preset": cfg.preset,
                     "env_steps": counters.get("env_steps", 0), "recipe": cfg.to_dict()})
    os.replace(tmp, path)


def load_training(out_dir: Path, cfg: TrainConfig, learner: Learner,
                  curriculum: Curriculum) -> dict:
    path = out_dir / "checkpoint.pt"
    if not path.is_file():
        raise FileNotFoundError(f"--resume: no {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - weights_only runs no code; report the damage
        raise ValueError(f"{path}: unreadable training checkpoint ({exc})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a training checkpoint")
    saved = json.loads(state["config"])
    for key in ("preset", "variant"):
        if saved.get(key) != getattr(cfg, key):
            raise ValueError(f"{path}: was trained with {key} = {saved.get(key)!r}, the config "
                             f"says {getattr(cfg, key)!r}")
    # Checkpoints from before the network overrides kept some of them at the top level.
    saved_network = {**{k: saved[k] for k in MOVED_TO_NETWORK if k in saved},
                     **saved.get("network", {})}
    theirs = preset(cfg.preset, cfg.variant, **saved_network).to_dict()
    ours = cfg.network_config.to_dict()
    differ = [f"{k} = {theirs[k]!r} (the config says {ours[k]!r})" for k in ours
              if theirs[k] != ours[k] and k != "section_weight"]  # a weight may change on resume
    if differ:
        raise ValueError(f"{path}: was trained with a different network: {', '.join(differ)}")
    learner.load_state_dict(state["learner"])
    curriculum.load_state_dict(state["curriculum"])
    return dict(state["counters"])


def widen_input(network: SigmaNetwork, config: NetworkConfig) -> SigmaNetwork:
    """The same network reading the channels `config` adds after its own (the priority,
    stuck or claim channel): the first convolution gets zero weights for them, so that it
    decides as before until trained."""
    wide = SigmaNetwork(config)
    state = network.state_dict()
    first = "encoder.0.weight"
    weight = state[first]
    extra = config.obs_channels - weight.shape[1]
    state[first] = torch.cat((weight, weight.new_zeros(weight.shape[0], extra,
                                                       *weight.shape[2:])), 1)
    wide.load_state_dict(state)
    return wide.eval()


def _cpu_state(network) -> dict:
    """A network's weights on the CPU, where the actors play."""
    return {k: v.detach().cpu() for k, v in network.state_dict().items()}


def init_from_policy(cfg: TrainConfig, learner: Learner) -> None:
    """Warm start: the learner's and target network's weights from `cfg.init_policy`. A
    recipe with more observation channels (priority, stuck, claim) may start from a policy
    with fewer but otherwise the same network (`widen_input`)."""
    try:
        network, _ = load_checkpoint(cfg.init_policy)
    except CheckpointError as exc:
        raise ValueError(f"init_policy: {exc}") from None
    ours_cfg = learner.net.config
    channels = {"priority_channel": ours_cfg.priority_channel,
                "stuck_steps": ours_cfg.stuck_steps, "claim_channel": ours_cfg.claim_channel}
    if (network.config.obs_channels < ours_cfg.obs_channels
            and dataclasses.replace(network.config, **channels) == ours_cfg):
        network = widen_input(network, ours_cfg)
    if network.config != ours_cfg:
        theirs, ours = network.config.to_dict(), ours_cfg.to_dict()
        diff = ", ".join(f"{k} = {theirs[k]!r} (recipe: {ours[k]!r})"
                         for k in ours if theirs[k] != ours[k])
        raise ValueError(f"init_policy {cfg.init_policy}: its network differs from the "
                         f"recipe's: {diff}")
    learner.net.load_state_dict(network.state_dict())
    learner.target.load_state_dict(network.state_dict())


def policy_for_recipe(cfg: TrainConfig, path: str | Path | None = None) -> SigmaNetwork:
    """The policy at `path` (default: the shipped SIGMA) to play `cfg`'s episodes, for the
    diagnostics that run the recipe's actors; ValueError naming both channel counts where its
    observations are not the recipe's."""
    path = path or shipped_checkpoint()
    try:
        network, _ = load_checkpoint(path)
    except CheckpointError as exc:
        raise ValueError(str(exc)) from None
    if network.config.obs_channels != cfg.network_config.obs_channels:
        raise ValueError(f"{path}: the policy reads {network.config.obs_channels} observation "
                         f"channels, the recipe's observations have "
                         f"{cfg.network_config.obs_channels}")
    return network


def _setup(cfg: TrainConfig, out_dir: Path, resume: bool):
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads_per_process)
    learner = Learner(cfg)
    curriculum = Curriculum(cfg)
    counters = {"env_steps": 0, "episodes": 0}
    if resume:
        counters.update(load_training(out_dir, cfg, learner, curriculum))
    elif cfg.init_policy:
        init_from_policy(cfg, learner)
    (out_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    return learner, curriculum, counters


def _settings_for(actor: Actor, cfg: TrainConfig, unlocked: list) -> list:
    """What an actor draws its next episode's setting from: the curriculum's unlocked
    settings, or `demo_settings` for an expert or DAgger actor when the recipe gives them."""
    labelled = actor.role in ("expert", "dagger")
    return list(cfg.demo_settings) if labelled and cfg.demo_settings else list(unlocked)


def _make_actor(cfg: TrainConfig, index: int, role: str) -> Actor:
    return Actor(cfg, index, None if role == "expert" else build_network(cfg), role=role)


class _ActorLoop:
    """One actor's episodes, one after another, the same in every backend: refresh the
    network from the learner every `actor_sync_every` of its own env steps, then play a
    setting drawn from what it may play. Backends differ only in how the weights and the
    curriculum's settings reach it (`next_episode`'s callables)."""

    def __init__(self, cfg: TrainConfig, index: int, role: str) -> None:
        self.cfg = cfg
        self.actor = _make_actor(cfg, index, role)
        self.rng = np.random.default_rng(cfg.seed * 7919 + index)
        self.last_sync = -cfg.actor_sync_every

    def next_episode(self, weights: Callable[[], dict],
                     unlocked: Callable[[], list]) -> Episode:
        actor, cfg = self.actor, self.cfg
        if actor.network is not None and actor.env_steps - self.last_sync >= cfg.actor_sync_every:
            actor.network.load_state_dict(weights())
            self.last_sync = actor.env_steps
        settings = _settings_for(actor, cfg, unlocked())
        return actor.play(tuple(settings[self.rng.integers(len(settings))]))


class _Bookkeeping:
    """What every runner does around the learner's updates: progress, periodic evaluation,
    checkpoints, and the final save (also on Ctrl-C / SIGTERM)."""

    def __init__(self, cfg: TrainConfig, out_dir: Path, learner: Learner,
                 curriculum: Curriculum, counters: dict, emit: Callable[[str], None]) -> None:
        self.cfg, self.out_dir, self.learner = cfg, out_dir, learner
        self.curriculum, self.counters = curriculum, counters
        self.progress = Progress(cfg, out_dir, emit, learner.updates, counters["env_steps"])
        self.sr: float | None = None

    def after_update(self, stats: dict) -> None:
        self.progress.add(stats)
        if self.learner.updates % self.cfg.eval_every == 0:
            self.sr = evaluate(self.cfg, self.learner.net)
        if self.learner.updates % self.cfg.checkpoint_every == 0:
            save_training(self.out_dir, self.cfg, self.learner, self.curriculum, self.counters)
        if self.cfg.snapshot_every and self.learner.updates % self.cfg.snapshot_every == 0:
            folder = self.out_dir / "snapshots"
            folder.mkdir(exist_ok=True)
            save_policy(folder / f"policy-{self.learner.updates}.pt", self.cfg, self.learner,
                        self.counters)

    def report(self, extra: str = "", force: bool = False) -> None:
        if not extra and self.sr is not None:
            extra = f"eval SR {self.sr:.2f}"
        self.progress.maybe_report(self.learner.updates, self.counters["env_steps"],
                                   self.curriculum.describe(), extra, force=force)

    def finish(self) -> dict:
        save_training(self.out_dir, self.cfg, self.learner, self.curriculum, self.counters)
        self.report(force=True)
        self.progress.close()
        return {**self.counters, "updates": self.learner.updates, "eval_sr": self.sr,
                "curriculum": self.curriculum.settings}


def _learn(learner: Learner, book: _Bookkeeping, batch: Batch,
           send_priorities: Callable[[np.ndarray, np.ndarray], object],
           publish: Callable[[], object] | None = None) -> None:
    """One learner update, as every runner makes it: update on `batch`, hand its TD errors to
    the replay (`send_priorities(slots, td)`), publish the weights to the actors every
    `PUBLISH_EVERY` updates (`publish()`, where the actors have their own copy), then the
    bookkeeping (progress, evaluation, checkpoints)."""
    td, stats = learner.update(batch)
    send_priorities(batch.slots, td)
    if publish is not None and learner.updates % PUBLISH_EVERY == 0:
        publish()
    book.after_update(stats)


def pretrain(cfg: TrainConfig, learner: Learner, book: _Bookkeeping) -> None:
    """DQfD's pre-training phase (Hester et al. 2018): the learner trains on expert episodes
    alone, with the TD, n-step and large-margin terms, for `pretrain_updates` updates before
    any actor plays. Every runner calls it first; a resumed run skips what it has done."""
    if learner.updates >= cfg.pretrain_updates:
        return
    settings = list(cfg.pretrain_settings) or [(cfg.start_agents, cfg.start_size)]
    replay = _replay(cfg)
    expert = Actor(cfg, index=-2, network=None, role="expert", seed=cfg.seed + 4242)
    t0 = time.perf_counter()
    for k in range(cfg.pretrain_episodes):
        replay.add(expert.play(tuple(settings[k % len(settings)])))
        if (k + 1) % max(1, cfg.pretrain_episodes // 10) == 0:
            rate = (k + 1) / (time.perf_counter() - t0)
            book.report(f"pre-training: expert episodes {k + 1}/{cfg.pretrain_episodes} "
                        f"({rate:.1f}/s)", force=True)
    while learner.updates < cfg.pretrain_updates:
        _learn(learner, book, replay.sample(cfg.batch_size, cfg.max_agents),
               replay.update_priorities)
        book.report(f"pre-training{'' if book.sr is None else f' eval SR {book.sr:.2f}'}")


def _pretrain_first(cfg: TrainConfig, learner: Learner, book: _Bookkeeping) -> None:
    """Pre-training before any actor process starts; an interrupt still saves it."""
    try:
        pretrain(cfg, learner, book)
    except BaseException:
        book.finish()
        raise


def train_inline(cfg: TrainConfig, out_dir: str | Path, resume: bool = False,
                 updates_per_episode: int = 4, emit: Callable[[str], None] = print) -> dict:
    """Everything in this process, in a fixed order: reproducible for a given seed."""
    out_dir = Path(out_dir)
    learner, curriculum, counters = _setup(cfg, out_dir, resume)
    replay = _replay(cfg)
    loops = [_ActorLoop(cfg, i, role) for i, role in actor_roles(cfg)]
    book = _Bookkeeping(cfg, out_dir, learner, curriculum, counters, emit)
    try:
        pretrain(cfg, learner, book)
        while learner.updates < cfg.total_updates and not curriculum.finished:
            for loop in loops:
                ep = loop.next_episode(learner.net.state_dict, lambda: curriculum.settings)
                replay.add(ep)
                counters["env_steps"] += ep.steps
                counters["episodes"] += 1
                if ep.counts_for_curriculum:
                    curriculum.record(ep.setting, ep.success)
            if len(replay) < cfg.learning_starts:
                continue
            for _ in range(min(updates_per_episode, cfg.total_updates - learner.updates)):
                _learn(learner, book, replay.sample(cfg.batch_size, cfg.max_agents),
                       replay.update_priorities)
            book.report()
    finally:
        # Also on Ctrl-C or SIGTERM: whatever was learned is kept for --resume.
        result = book.finish()
    return result


# --------------------------------------------------------------------------------------------
# Local processes: actors -> episode queue -> replay process -> batch queue -> learner (here).


def _actor_process(cfg_dict: dict, index: int, role: str, shared_net, settings, episodes,
                   stop) -> None:
    cfg = TrainConfig.from_dict(cfg_dict)
    torch.set_num_threads(1)
    loop = _ActorLoop(cfg, index, role)
    while not stop.is_set():
        ep = loop.next_episode(shared_net.state_dict, lambda: _read_settings(settings))
        while not stop.is_set():
            try:
                episodes.put(ep, timeout=0.5)
                break
            except queue.Full:
                continue


def _write_settings(array, settings: list[tuple[int, int]]) -> None:
    with array.get_lock():
        array[0] = len(settings)
        for k, (a, s) in enumerate(settings[: (len(array) - 1) // 2]):
            array[1 + 2 * k], array[2 + 2 * k] = a, s


def _read_settings(array) -> list[tuple[int, int]]:
    with array.get_lock():
        n = array[0]
        return [(array[1 + 2 * k], array[2 + 2 * k]) for k in range(n)]


def _replay_process(cfg_dict: dict, curriculum_state: dict, episodes, batches, priorities,
                    settings, status, stop) -> None:
    cfg = TrainConfig.from_dict(cfg_dict)
    torch.set_num_threads(1)
    replay = _replay(cfg)
    curriculum = Curriculum(cfg)
    if curriculum_state:
        curriculum.load_state_dict(curriculum_state)
    _write_settings(settings, curriculum.settings)
    while not stop.is_set():
        moved = False
        while True:
            try:
                ep = episodes.get_nowait()
            except queue.Empty:
                break
            replay.add(ep)
            moved = True
            status.put(("episode", ep.steps, ep.demo))
            if ep.counts_for_curriculum:
                curriculum.record(ep.setting, ep.success)
        while True:
            try:
                slots, td = priorities.get_nowait()
            except queue.Empty:
                break
            replay.update_priorities(slots, td)
        if moved:
            _write_settings(settings, curriculum.settings)
            status.put(("curriculum", curriculum.state_dict(), curriculum.finished))
        if len(replay) >= cfg.learning_starts and not batches.full():
            batches.put(replay.sample(cfg.batch_size, cfg.max_agents))
        elif not moved:
            time.sleep(0.01)


def train_local(cfg: TrainConfig, out_dir: str | Path, resume: bool = False,
                emit: Callable[[str], None] = print) -> dict:
    """Actors and the replay in their own processes; the learner in this one."""
    import torch.multiprocessing as mp

    out_dir = Path(out_dir)
    learner, curriculum, counters = _setup(cfg, out_dir, resume)
    book = _Bookkeeping(cfg, out_dir, learner, curriculum, counters, emit)
    _pretrain_first(cfg, learner, book)
    ctx = mp.get_context("spawn")
    shared_net = build_network(cfg)
    shared_net.load_state_dict(learner.net.state_dict())
    shared_net.share_memory()
    stop = ctx.Event()
    episodes, batches = ctx.Queue(maxsize=64), ctx.Queue(maxsize=4)
    priorities, status = ctx.Queue(), ctx.Queue()
    settings = ctx.Array("i", 1 + 2 * 512)
    _write_settings(settings, curriculum.settings)  # before any actor reads it
    cfg_dict = cfg.to_dict()
    procs = [ctx.Process(target=_replay_process, name="replay", daemon=True,
                         args=(cfg_dict, curriculum.state_dict(), episodes, batches, priorities,
                               settings, status, stop))]
    procs += [ctx.Process(target=_actor_process, name=f"actor-{i}", daemon=True,
                          args=(cfg_dict, i, role, shared_net, settings, episodes, stop))
              for i, role in actor_roles(cfg)]
    for p in procs:
        p.start()

    def publish() -> None:
        with torch.no_grad():
            for dst, src in zip(shared_net.parameters(), learner.net.parameters(), strict=True):
                dst.copy_(src)

    finished = False
    try:
        while learner.updates < cfg.total_updates and not finished:
            while True:
                try:
                    kind, *payload = status.get_nowait()
                except queue.Empty:
                    break
                if kind == "episode":
                    counters["env_steps"] += payload[0]
                    counters["episodes"] += 1
                else:
                    curriculum.load_state_dict(payload[0])
                    finished = payload[1]
            for p in procs:
                if not p.is_alive():
                    raise RuntimeError(f"training process {p.name} died (exit code "
                                       f"{p.exitcode})")
            try:
                batch = batches.get(timeout=1.0)
            except queue.Empty:
                book.report("waiting for replay")
                continue
            _learn(learner, book, batch, lambda slots, td: priorities.put((slots, td)), publish)
            book.report()
    finally:
        stop.set()
        result = book.finish()
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
    return result


# --------------------------------------------------------------------------------------------
# Ray: the replay and a weight store are Ray actors, each actor a Ray actor; the learner is
# this driver process. `address=None` starts a local Ray instance; "auto" or "host:port"
# joins a cluster (ray.init(address=...)).


class _ReplayService:
    def __init__(self, cfg_dict: dict, curriculum_state: dict) -> None:
        self.cfg = TrainConfig.from_dict(cfg_dict)
        torch.set_num_threads(1)
        self.replay = _replay(self.cfg)
        self.curriculum = Curriculum(self.cfg)
        if curriculum_state:
            self.curriculum.load_state_dict(curriculum_state)
        self.env_steps = self.episodes = 0

    def add(self, ep) -> None:
        self.replay.add(ep)
        self.env_steps += ep.steps
        self.episodes += 1
        if ep.counts_for_curriculum:
            self.curriculum.record(ep.setting, ep.success)

    def sample(self):
        if len(self.replay) < self.cfg.learning_starts:
            return None
        return self.replay.sample(self.cfg.batch_size, self.cfg.max_agents)

    def update_priorities(self, slots, td) -> None:
        self.replay.update_priorities(slots, td)

    def settings(self) -> list:
        return self.curriculum.settings

    def status(self) -> tuple:
        return (self.env_steps, self.episodes, self.curriculum.state_dict(),
                self.curriculum.finished)


class _WeightStore:
    def __init__(self, state: dict) -> None:
        self.state, self.version, self.stopped = state, 0, False

    def set(self, state: dict) -> None:
        self.state, self.version = state, self.version + 1

    def get(self) -> tuple[int, dict]:
        return self.version, self.state

    def stop(self) -> None:
        self.stopped = True

    def is_stopped(self) -> bool:
        return self.stopped


class _ActorService:
    def __init__(self, cfg_dict: dict, index: int, role: str, replay, weights) -> None:
        import ray

        self.ray = ray
        self.cfg = TrainConfig.from_dict(cfg_dict)
        torch.set_num_threads(1)
        self.loop = _ActorLoop(self.cfg, index, role)
        self.replay, self.weights = replay, weights

    def run(self) -> int:
        ray = self.ray
        while not ray.get(self.weights.is_stopped.remote()):
            ep = self.loop.next_episode(lambda: ray.get(self.weights.get.remote())[1],
                                        lambda: ray.get(self.replay.settings.remote()))
            ray.get(self.replay.add.remote(ep))  # wait: back-pressure on a busy replay
        return self.loop.actor.env_steps


def train_ray(cfg: TrainConfig, out_dir: str | Path, resume: bool = False,
              address: str | None = None, emit: Callable[[str], None] = print) -> dict:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--backend ray needs Ray: pip install 'sigma-fleet[ray]'") from None
    out_dir = Path(out_dir)
    learner, curriculum, counters = _setup(cfg, out_dir, resume)
    book = _Bookkeeping(cfg, out_dir, learner, curriculum, counters, emit)
    _pretrain_first(cfg, learner, book)
    ray.init(address=address, ignore_reinit_error=True, include_dashboard=False,
             log_to_driver=False)
    cfg_dict = cfg.to_dict()
    replay = ray.remote(num_cpus=0)(_ReplayService).remote(cfg_dict, curriculum.state_dict())
    weights = ray.remote(num_cpus=0)(_WeightStore).remote(_cpu_state(learner.net))
    service = ray.remote(num_cpus=1)(_ActorService)
    actors = [service.remote(cfg_dict, i, role, replay, weights) for i, role in actor_roles(cfg)]
    runs = [a.run.remote() for a in actors]
    base_steps, base_episodes = counters["env_steps"], counters["episodes"]
    finished = False
    pending = replay.sample.remote()
    try:
        while learner.updates < cfg.total_updates and not finished:
            batch = ray.get(pending)
            pending = replay.sample.remote()  # prefetch the next batch while learning
            steps, episodes, cur_state, finished = ray.get(replay.status.remote())
            counters["env_steps"] = base_steps + steps
            counters["episodes"] = base_episodes + episodes
            curriculum.load_state_dict(cur_state)
            done_runs, _ = ray.wait(runs, timeout=0)
            if done_runs:
                ray.get(done_runs)  # an actor that stopped early raises its error here
                raise RuntimeError("a Ray actor stopped before training ended")
            if batch is None:
                book.report("waiting for replay")
                time.sleep(0.2)
                continue
            _learn(learner, book, batch, replay.update_priorities.remote,
                   lambda: weights.set.remote(_cpu_state(learner.net)))
            book.report()
    finally:
        ray.get(weights.stop.remote())
        ray.wait(runs, num_returns=len(runs), timeout=30)
        result = book.finish()
        ray.shutdown()
    return result
