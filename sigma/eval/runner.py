"""Running an evaluation: a planner (a learned policy from a checkpoint, or PIBT / LaCAM) over
the cases of every setting, in the paper's protocol, in one process or a pool of workers.

Learned policies roll out greedily in `GridEnv` under DHC's rules until every agent is on its
goal or the step limit. A classical planner plans the whole instance in its time limit; its plan
counts as solved only if its makespan is within the step limit, EL is min(makespan, limit), and
AR is the fraction of agents on their goals at step min(makespan, limit) of the plan. For an
unsolved plan there are no paths: AR then takes the arrival count the planner reports in its
result's stats (PIBT's `arrived` at its step limit) or, where it reports none (timeout,
unsolvable), counts 0 agents arrived; such episodes carry `arrived_known = False`.

Learned policies roll out in batches (`batch` episodes of one setting at a time, default
`DEFAULT_BATCH`): one `GridEnv` per episode, their observations stacked into (B, n, ...) and one
network forward per step for all of them, as `SigmaPolicy.act` computes it for one. A finished
episode leaves the batch at once (its rows of the recurrent state are dropped) and the next case
of the setting takes its place. Each episode's `wall_s` is then its share of the batch's time:
every batched step's wall time split evenly among the episodes in that step, plus the time to
build its env; the shares of a stream of episodes add up to its wall time. `batch=1` is the
one-episode rollout through `SigmaPolicy.act` (`wall_s`: the episode's own wall time).

In float32 each episode's rows of a batched forward are meant to come out as a forward of that
episode alone would give them, so that episodes are the same as one-episode rollouts for any
batch and any number of workers. That rests on the CPU kernels working row by row: the encoder
encodes only the observations that changed since the step before (in calls of at most
`sigma.policy.policy.ENCODER_ROWS` images; an episode's first observations all count as
changed), and oneDNN's convolutions gave bitwise equal stalks for any number of images; MKL's
GEMMs (the GRUs, attention and heads, over B x n rows) gave bitwise equal Q-values for 32 agents
and more, but with fewer agents (n x 784 inputs, n < 16 rows, take another kernel) they can
differ in the last bits, so a greedy action could then differ where two Q-values nearly tie.
None did in the episodes checked (the tests, and the action sequences of 390 episodes of 40 x 40
maps with 4, 8 and 16 agents, 1.3 million decisions of a partly trained and a random small
network); it is a property of the BLAS, not a guarantee of this code. Both paths encode through
`SigmaPolicy.encode` (the packed oneDNN encoder where available). In bfloat16 the batch runs the
bfloat16 encoder `act` uses, the same float32 rest and the same float32 re-check of near ties
(`SigmaPolicy.decide`); its episodes are not promised (nor tested) to equal one-episode
bfloat16 rollouts.

Workers are spawned processes with one torch thread each, each loading the policy once; each
runs batches over its share of the cases (slices of a setting, at least `batch` cases each).
Results are the same for any number of workers and any batch (the in-process run also uses one
torch thread), except where a classical planner's time limit binds.
"""

from __future__ import annotations

import functools
import math
import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np
import torch

from sigma.device import resolve_device
from sigma.grid import GridEnv, Instance
from sigma.grid.metrics import EpisodeResult, Metrics, summarize
from sigma.planners import (
    PLANNERS,
    SHIELD_MODES,
    Plan,
    PlanViolation,
    Shield,
    make_planner,
    validate_plan,
)
from sigma.policy import VARIANTS, CheckpointError, SigmaPolicy, file_sha256, shipped_checkpoint
from sigma.policy.policy import resolve_precision

from .suite import Case, EvalError, SettingKey, display_path

LEARNED = tuple(VARIANTS)
"""Learned planners: SIGMA and its ablation variants (each a checkpoint's `config.variant`)."""
CLASSICAL = tuple(PLANNERS)
PLANNER_NAMES = LEARNED + CLASSICAL
DEFAULT_BATCH = 16
"""Episodes a learned planner rolls out together (`evaluate(batch=...)`, `--batch`)."""
Progress = Callable[[int, int, float], None]
"""progress(done, total, elapsed_s), called after every finished episode."""


@dataclass(frozen=True)
class CheckpointInfo:
    """The checkpoint a learned planner was evaluated with."""

    path: str
    sha256: str
    variant: str
    shipped: bool
    config: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PlannerSpec:
    """A planner ready to evaluate (`prepare_planner` builds and checks one)."""

    name: str
    label: str
    """The row name in tables (the name, or name and checkpoint when names repeat)."""
    checkpoint: Path | None = None
    """The file workers load (learned planners)."""
    checkpoint_info: CheckpointInfo | None = None
    precision: str = "float32"
    time_limit: float = 10.0
    """Seconds per instance (classical planners)."""
    shield: str = "none"
    """A learned planner's collision shield (`sigma.planners.Shield`): 'none' (the paper's
    protocol: the greedy actions as they are) or 'pibt'."""
    device: str = "cpu"
    """Where a learned planner's network runs (`sigma.device`, resolved: cpu, cuda:N)."""

    @property
    def learned(self) -> bool:
        return self.name in LEARNED


def shielded_label(name: str, shield: str) -> str:
    """How tables name a learned planner in its shield: 'sigma', 'sigma + pibt shield'."""
    return name if shield == "none" else f"{name} + {shield} shield"


def prepare_planner(name: str, checkpoint: str | Path | None = None,
                    precision: str = "float32", time_limit: float = 10.0,
                    label: str | None = None, shield: str = "none",
                    device: str = "cpu") -> PlannerSpec:
    """Check a planner request and, for a learned one, load its checkpoint once: it must be
    readable and hold the variant asked for. `shield` applies to learned planners only (a
    classical plan breaks no rule). Raises `EvalError`."""
    if name not in PLANNER_NAMES:
        raise EvalError(f"unknown planner {name!r} (choose from {', '.join(PLANNER_NAMES)})")
    try:
        device = str(resolve_device(device))
        precision = "float32" if precision == "auto" and device != "cpu" \
            else resolve_precision(precision)
    except ValueError as exc:
        raise EvalError(str(exc)) from None
    if shield not in SHIELD_MODES:
        raise EvalError(f"shield must be one of {', '.join(SHIELD_MODES)}, got {shield!r}")
    if name in CLASSICAL:
        if checkpoint is not None:
            raise EvalError(f"planner {name!r} is a classical planner: it takes no checkpoint")
        if not time_limit > 0:
            raise EvalError(f"time limit must be positive, got {time_limit}")
        return PlannerSpec(name, label or name, precision=precision, time_limit=time_limit)
    shipped = checkpoint is None
    try:
        if shipped and name == "sigma":
            path = shipped_checkpoint("sigma")
            # checked on the CPU: workers load it on `device` (a forked worker cannot take a
            # CUDA context over from its parent)
            policy = SigmaPolicy.load(None, precision=precision)  # its own message if absent
        else:
            path = shipped_checkpoint(name) if shipped else Path(checkpoint)
            if shipped and not path.is_file():
                raise EvalError(f"no shipped {name} checkpoint (looked for {display_path(path)}); "
                                f"pass --checkpoint FILE")
            policy = SigmaPolicy.load(path, precision=precision)
    except CheckpointError as exc:
        raise EvalError(str(exc)) from None
    variant = policy.config.variant
    if variant != name:
        raise EvalError(f"{display_path(path)}: checkpoint holds a {variant!r} policy, but the "
                        f"planner asked for is {name!r} (use --planner {variant}, or a {name} "
                        f"checkpoint)")
    info = CheckpointInfo(display_path(path), file_sha256(path), variant, shipped,
                          policy.config.to_dict(), dict(policy.meta))
    return PlannerSpec(name, label or shielded_label(name, shield), path, info, precision,
                       time_limit, shield, device)


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode's outcome and where its instance came from."""

    setting: SettingKey
    testset: str
    index: int
    instance: str
    success: bool
    steps: int
    """Steps taken: the makespan when solved, otherwise the step limit."""
    arrived: int
    n_agents: int
    max_steps: int
    makespan_lower_bound: int
    wall_s: float
    status: str
    """`solved` / `step_limit` (learned); a classical planner's status (`solved`, `timeout`,
    `failed`, `unsolvable`), `step_limit` for a plan longer than the limit, or `invalid` for a
    returned plan that breaks the grid's rules (counted as a failure, `message` says where)."""
    makespan: int | None = None
    """A classical plan's full makespan (it can exceed the limit); None otherwise."""
    arrived_known: bool = True
    """False where a classical planner returned neither a plan nor an arrival count (AR counts
    0 agents arrived)."""
    message: str = ""
    shield_changed: float | None = None
    """A shielded learned planner: the share of the policy's greedy actions the shield
    replaced in this episode; None without a shield."""
    sum_of_costs: int | None = None
    """`EpisodeResult.sum_of_costs` of the executed episode (a classical plan run to the step
    limit); None where a classical planner returned no plan."""

    @property
    def result(self) -> EpisodeResult:
        return EpisodeResult(self.success, self.steps, self.arrived, self.n_agents,
                             self.max_steps, self.makespan_lower_bound, self.sum_of_costs)

    @property
    def episode_length(self) -> int:
        return self.result.episode_length

    def comparable(self) -> dict:
        """Everything but the wall time: equal for runs that behaved the same."""
        d = asdict(self)
        d.pop("wall_s")
        return d


@dataclass
class EvalReport:
    """A planner's episodes over a set of settings, and how the run went."""

    planner: PlannerSpec
    settings: list[SettingKey]
    episodes: list[EpisodeRecord]
    """Ordered by setting (as `settings`), then by case order within it."""
    max_steps: int
    seed: int
    workers: int
    wall_s: float
    batch: int = 1
    """Episodes rolled out together (learned planners; 1 for classical ones)."""

    def episodes_of(self, setting: SettingKey) -> list[EpisodeRecord]:
        return [e for e in self.episodes if e.setting == setting]

    def summary(self) -> dict[SettingKey, Metrics]:
        return {s: summarize(e.result for e in self.episodes_of(s)) for s in self.settings}

    @property
    def episodes_per_s(self) -> float:
        return len(self.episodes) / self.wall_s if self.wall_s > 0 else float("inf")


# --------------------------------------------------------------------------------------------
# One episode.


class EpisodeRunner:
    """Runs episodes of one planner: holds the loaded policy or the planner object."""

    def __init__(self, spec: PlannerSpec, max_steps: int, seed: int) -> None:
        self.spec, self.max_steps, self.seed = spec, max_steps, seed
        if spec.learned:
            self.policy = SigmaPolicy.load(spec.checkpoint, precision=spec.precision,
                                           device=spec.device)
        else:
            options = {"max_steps": max_steps} if spec.name == "pibt" else {}
            self.planner = make_planner(spec.name, seed=seed, **options)

    def run(self, setting: SettingKey, case: Case) -> EpisodeRecord:
        """One episode on its own (a learned policy through `SigmaPolicy.act`)."""
        t0 = time.perf_counter()
        if self.spec.learned:
            fields = self._rollout(case.instance)
        else:
            fields = self._plan(case.instance)
        return self._record(setting, case, fields, time.perf_counter() - t0)

    def run_many(self, setting: SettingKey, cases: Sequence[Case],
                 batch: int = 1) -> Iterator[tuple[int, EpisodeRecord]]:
        """Every case of `cases` (one setting), yielding (position in `cases`, record) as each
        episode finishes. A learned planner with `batch > 1` rolls out up to `batch` episodes
        together (`batched_rollouts`); otherwise the episodes run one by one, in order."""
        if batch < 1:
            raise EvalError(f"batch must be >= 1, got {batch}")
        if not self.spec.learned or batch == 1:
            for i, case in enumerate(cases):
                yield i, self.run(setting, case)
            return
        for i, fields, wall in self.batched_rollouts([c.instance for c in cases], batch):
            yield i, self._record(setting, cases[i], fields, wall)

    def _record(self, setting: SettingKey, case: Case, fields: dict,
                wall_s: float) -> EpisodeRecord:
        inst = case.instance
        return EpisodeRecord(setting=setting, testset=case.source, index=case.index,
                             instance=case.name, n_agents=inst.n_agents,
                             max_steps=self.max_steps,
                             makespan_lower_bound=inst.makespan_lower_bound,
                             wall_s=wall_s, **fields)

    def batched_rollouts(self, instances: Sequence[Instance],
                         batch: int) -> Iterator[tuple[int, dict, float]]:
        """Greedy rollouts of the learned policy on `instances` (all with the same agent
        count; maps may differ), up to `batch` at a time: (index, result fields, wall share)
        for each episode as it finishes, in order of finishing.

        Each step stacks the running episodes' observations into (B, n, C, k, k) and positions
        into (B, n, 2) and runs one `SigmaPolicy.decide` for all of them (as `act` does); every
        env then takes its row's argmax actions (or its shield's correction of them). A
        finished episode's rows leave the recurrent state and the next instance joins with a
        zero state, as `act` starts one after `reset()`. The wall share is the episode's env
        set-up time plus, for every step it was in, the step's wall time over the number of
        episodes in that step.
        """
        if not self.spec.learned:
            raise EvalError(f"planner {self.spec.name!r} is not a learned policy")
        if batch < 1:
            raise EvalError(f"batch must be >= 1, got {batch}")
        counts = {inst.n_agents for inst in instances}
        if len(counts) > 1:
            raise EvalError(f"a batch needs one agent count, got {sorted(counts)}")
        policy = self.policy
        env_options = policy.env_options()
        torch.manual_seed(self.seed)  # as `_rollout` (the network draws no random numbers)
        pending = iter(enumerate(instances))
        running: list[_Episode] = []
        hidden: torch.Tensor | None = None  # (B, n, H) rows in `running`'s order; None: zeros
        # the last step's (observations, stalks), rows in `running`'s order: only the
        # observations that changed are encoded again (`SigmaPolicy.encode`)
        previous: tuple[torch.Tensor, torch.Tensor] | None = None
        while True:
            joined = 0
            while len(running) < batch and (item := next(pending, None)) is not None:
                t0 = time.perf_counter()
                i, inst = item
                env = GridEnv(inst, max_steps=self.max_steps, **env_options)
                obs, pos = env.observe()
                episode = _Episode(i, env, obs, pos, time.perf_counter() - t0,
                                   self._shield(inst))
                if env.on_goal.all():  # solved at step 0: no forward, as in `_rollout`
                    yield i, _result_fields(env, episode.shield), episode.wall_s
                else:
                    running.append(episode)
                    joined += 1
            if not running:
                return
            t0 = time.perf_counter()
            with torch.inference_mode():
                if joined and hidden is not None:
                    fresh = hidden.new_zeros((joined, *hidden.shape[1:]))
                    hidden = torch.cat((hidden, fresh))
                if joined and previous is not None:
                    prev_obs, prev_stalk = previous
                    previous = (torch.cat((prev_obs, prev_obs.new_full(
                                    (joined, *prev_obs.shape[1:]), float("nan")))),
                                torch.cat((prev_stalk, prev_stalk.new_zeros(
                                    (joined, *prev_stalk.shape[1:])))))
                obs_t = torch.from_numpy(np.stack([e.obs for e in running])).to(
                    policy.device, torch.float32)
                pos_t = torch.from_numpy(np.stack([e.pos for e in running])).to(
                    policy.device, torch.int64)
                q, hidden, stalk = policy.decide(obs_t, pos_t, hidden, previous)
                if policy.skip_unchanged:
                    previous = (obs_t, stalk)
                q = q.cpu().numpy()
            keep, finished = [], []
            for row, episode in enumerate(running):  # over episodes; each is vectorized
                shield = episode.shield
                actions = q[row].argmax(-1) if shield is None else \
                    shield.correct(q[row], episode.pos)
                (episode.obs, episode.pos), _, done, _ = episode.env.step(actions)
                (finished if done else keep).append(row)
            share = (time.perf_counter() - t0) / len(running)
            for episode in running:
                episode.wall_s += share
            for row in finished:
                episode = running[row]
                yield episode.index, _result_fields(episode.env, episode.shield), episode.wall_s
            if finished:
                with torch.inference_mode():
                    hidden = hidden[keep] if keep else None
                    if previous is not None:
                        previous = (previous[0][keep], previous[1][keep]) if keep else None
                running = [running[row] for row in keep]

    def _rollout(self, inst: Instance) -> dict:
        torch.manual_seed(self.seed)
        env = GridEnv(inst, max_steps=self.max_steps, **self.policy.env_options())
        self.policy.reset()
        shield = self._shield(inst)
        obs, pos = env.observe()
        done = bool(env.on_goal.all())
        while not done:
            actions = self.policy.act(obs, pos)
            if shield is not None:
                actions = shield.correct(self.policy.last_q, pos)
            (obs, pos), _, done, _ = env.step(actions)
        return _result_fields(env, shield)

    def _shield(self, inst: Instance) -> Shield | None:
        """A fresh shield for one episode (the env's rules: rotations allowed), or None."""
        if self.spec.shield == "none":
            return None
        return Shield(None, inst, mode=self.spec.shield, seed=self.seed)

    def _plan(self, inst: Instance) -> dict:
        limit = self.max_steps
        result = self.planner.plan(inst, time_limit=self.spec.time_limit)
        if result.success:
            plan = result.plan
            try:
                validate_plan(inst, plan)
            except PlanViolation as exc:
                return {"success": False, "steps": limit, "arrived": 0, "status": "invalid",
                        "arrived_known": False, "message": f"invalid plan: {exc}"}
            t = min(plan.makespan, limit)
            arrived = int(np.all(plan.paths[t] == inst.goals, axis=1).sum())
            ok = plan.makespan <= limit
            soc = Plan(plan.paths[:t + 1]).executed_sum_of_costs(inst.goals)  # run to the limit
            return {"success": ok, "steps": t, "arrived": arrived, "makespan": plan.makespan,
                    "sum_of_costs": soc,
                    "status": "solved" if ok else "step_limit",
                    "message": "" if ok else f"plan makespan {plan.makespan} > {limit} steps"}
        stats = result.stats or {}
        arrived = stats.get("arrived")
        known = arrived is not None
        soc = stats.get("sum_of_costs")  # a rollout that ran out of steps (PIBT) has one
        return {"success": False, "steps": limit, "arrived": int(arrived) if known else 0,
                "status": result.status, "arrived_known": known, "message": result.message,
                "sum_of_costs": None if soc is None else int(soc)}


@dataclass
class _Episode:
    """A running episode of a batched rollout."""

    index: int
    env: GridEnv
    obs: np.ndarray
    pos: np.ndarray
    wall_s: float
    shield: Shield | None = None


def _result_fields(env: GridEnv, shield: Shield | None = None) -> dict:
    """A learned rollout's `EpisodeRecord` fields, read off its finished env (and shield)."""
    r = EpisodeResult.from_env(env)
    return {"success": r.success, "steps": r.steps, "arrived": r.arrived,
            "status": "solved" if r.success else "step_limit",
            "shield_changed": None if shield is None else shield.changed,
            "sum_of_costs": r.sum_of_costs}


# --------------------------------------------------------------------------------------------
# Worker processes.

_WORKER: EpisodeRunner | None = None
_WORKER_ERROR: BaseException | None = None


def _init_worker(spec: PlannerSpec, max_steps: int, seed: int) -> None:
    global _WORKER, _WORKER_ERROR
    torch.set_num_threads(1)
    try:
        _WORKER = EpisodeRunner(spec, max_steps, seed)
    except BaseException as exc:  # noqa: BLE001 - reported by the first task, not by respawning
        _WORKER_ERROR = exc


_Task = tuple[list[int], SettingKey, list[Case]]
"""(episode ids, setting, cases): a slice of one setting's cases with one agent count."""


def _run_task(task: _Task, batch: int) -> list[tuple[int, EpisodeRecord]]:
    if _WORKER is None:
        raise RuntimeError(f"evaluation worker failed to start: {_WORKER_ERROR!r}")
    tids, setting, cases = task
    return [(tids[i], record) for i, record in _WORKER.run_many(setting, cases, batch)]


def _tasks(by_setting: list[tuple[SettingKey, list[tuple[int, Case]]]], learned: bool,
           batch: int, workers: int) -> list[_Task]:
    """The run cut into tasks: for a learned planner with `batch > 1`, each setting's cases of
    one agent count in about 2 x `workers` slices of at least `batch` cases (one slice when
    in-process), with workers largest (agents x cases) first, so that no long slice starts
    last; otherwise one case a task, in order."""
    tasks: list[_Task] = []
    for setting, items in by_setting:
        if not learned or batch == 1:
            tasks += [([tid], setting, [case]) for tid, case in items]
            continue
        groups: dict[int, list[tuple[int, Case]]] = {}
        for tid, case in items:
            groups.setdefault(case.instance.n_agents, []).append((tid, case))
        for group in groups.values():
            size = len(group) if workers == 1 else max(batch, math.ceil(len(group) / (2 * workers)))
            for lo in range(0, len(group), size):
                part = group[lo:lo + size]
                tasks.append(([t for t, _ in part], setting, [c for _, c in part]))
    if learned and batch > 1 and workers > 1:
        tasks.sort(key=lambda t: -len(t[0]) * t[2][0].instance.n_agents)  # stable: ties in order
    return tasks


def evaluate(
    planner: PlannerSpec | str,
    instances_by_setting: Mapping[SettingKey, Sequence[Case | Instance]],
    *,
    workers: int = 1,
    batch: int = DEFAULT_BATCH,
    max_steps: int = 512,
    seed: int = 0,
    progress: Progress | None = None,
) -> EvalReport:
    """Run `planner` on every case of every setting: an `EvalReport` with every episode.

    `planner` is a prepared spec or a planner name (a learned name then uses its shipped
    checkpoint). Plain `Instance`s are accepted as cases (source: their name, index: their
    position). `workers > 1` runs a pool of spawned processes. A learned planner rolls out
    `batch` episodes of a setting together (1: one at a time through `SigmaPolicy.act`);
    classical planners ignore `batch`.
    """
    spec = planner if isinstance(planner, PlannerSpec) else prepare_planner(planner)
    if workers < 1:
        raise EvalError(f"workers must be >= 1, got {workers}")
    if batch < 1:
        raise EvalError(f"batch must be >= 1, got {batch}")
    if max_steps < 1:
        raise EvalError(f"max_steps must be >= 1, got {max_steps}")
    settings = list(instances_by_setting)
    by_setting: list[tuple[SettingKey, list[tuple[int, Case]]]] = []
    total = 0
    for setting in settings:
        items = []
        for i, case in enumerate(instances_by_setting[setting]):
            if isinstance(case, Instance):
                case = Case(case, case.name, i)
            items.append((total, case))
            total += 1
        by_setting.append((setting, items))
    if not total:
        raise EvalError("nothing to evaluate: no instances")
    records: list[EpisodeRecord | None] = [None] * total
    t0 = time.perf_counter()
    workers = min(workers, total)
    tasks = _tasks(by_setting, spec.learned, batch, workers)
    done = 0
    if workers == 1:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            runner = EpisodeRunner(spec, max_steps, seed)
            for tids, setting, cases in tasks:
                for i, record in runner.run_many(setting, cases, batch):
                    records[tids[i]] = record
                    done += 1
                    if progress:
                        progress(done, total, time.perf_counter() - t0)
        finally:
            torch.set_num_threads(threads)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker,
                      initargs=(spec, max_steps, seed)) as pool:
            run = functools.partial(_run_task, batch=batch)
            for results in pool.imap_unordered(run, tasks):
                for tid, record in results:
                    records[tid] = record
                    done += 1
                    if progress:
                        progress(done, total, time.perf_counter() - t0)
    assert all(r is not None for r in records)
    return EvalReport(spec, settings, records, max_steps, seed, workers,  # type: ignore[arg-type]
                      time.perf_counter() - t0, batch if spec.learned else 1)


class ProgressPrinter:
    """A `Progress` that writes `label: done/total episodes, N ep/s, ETA` to a stream: a line
    every `every_s` seconds (rewritten in place on a terminal) and one at the end."""

    def __init__(self, label: str = "eval", stream: TextIO | None = None,
                 every_s: float = 5.0) -> None:
        self.label, self.stream, self.every_s = label, stream or sys.stderr, every_s
        self._last = -float("inf")
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._width = 0

    def __call__(self, done: int, total: int, elapsed: float) -> None:
        now = time.monotonic()
        if done < total and now - self._last < self.every_s:
            return
        self._last = now
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else float("nan")
        line = (f"{self.label}: {done}/{total} episodes, {rate:.2f} ep/s, "
                f"elapsed {_clock(elapsed)}, ETA {_clock(eta)}")
        if self._tty:
            self._width = max(self._width, len(line))
            line = "\r" + line.ljust(self._width)
        self.stream.write(line + ("\n" if done == total or not self._tty else ""))
        self.stream.flush()


def _clock(seconds: float) -> str:
    if not np.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
    return f"{s // 60}:{s % 60:02d}"
