"""One fleet run: plan on the grid, build the room scene, execute the plan through the action
dependency graph with cell tracking on a backend, record everything, and summarize.

    scenario -> Instance -> Planner -> Plan -> Executor (ADG) -> EnvelopeTracker -> Backend -> MCAP
"""

from __future__ import annotations

import gc
import importlib.metadata
import json
import platform
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from tqdm import tqdm

import sigma
from robots.mecanum.controller import PoseController
from robots.mecanum.params import RobotParams
from scenes import merge_rectangles, robot_color
from scenes.room import WALL_HEIGHT
from sigma.grid import GridEnv, Instance
from sigma.grid.frames import cell_to_world
from sigma.grid.rules import rotation_members
from sigma.planners import Plan, Shield, make_planner, validate_plan

from .backend import Backend, BackendFactory, MujocoBackend
from .events import FleetEvent
from .executor import FOOTPRINT_HALF, ActionDependencyGraph, Executor
from .recorder import BATCH_S, REALTIME_BATCH_S, NullRecorder, Recorder
from .safety import Safety
from .scenario import Scenario
from .spacing import DEFAULT_MARGIN, SpacingRule
from .tracker import CentreTracker, EnvelopeLimits, EnvelopeTracker, hop_seconds, make_tracker

if TYPE_CHECKING:
    from .live import LiveView
    from .video import VideoWriter




@dataclass(frozen=True)
class GridPlan:
    plan: Plan
    planner: str
    grid_success: bool
    note: str = ""
    checkpoint_sha256: str = ""
    tried: str = ""
    """A learned planner whose failed rollout the fleet did not execute (see `fallback`)."""
    shield: str = ""
    """The collision shield the learned planner's rollout ran in ('pibt', 'none'); '' for a
    classical plan."""
    shield_changed: float | None = None
    """Share of the policy's greedy actions the shield replaced in the rollout."""


TIME_MARGIN = 2.0
"""The default time limit allows this many times the plan's execution bound
(`ActionDependencyGraph.makespan_bound`). Measured: the envelope tracker takes 1.10 to 1.17
times the bound (BENCHMARKS.md, "Fleet throughput at scale")."""
TIME_SLACK_S = 20.0


REAL_ROBOT_MARGIN = 0.02
"""m added to a real robot's footprint: poses come late (tracking, the link) and stops
overshoot by up to 2 cm or so (measured on the emulator's robots: without it, a few of 300
recorded footprints per run reached 1 to 5 mm into a cell not held)."""
REAL_ROBOT_TURN_SPEED = 0.1
"""m/s through a turn for real robots (simulated ones: `EnvelopeLimits.turn_speed`)."""
REAL_ROBOT_BRAKE_SHARE = 0.4
"""Share of the acceleration limit the envelope plans a real robot's braking with (simulated
ones: 0.7, `EnvelopeLimits.for_robot`)."""


def time_limit_for(bound_s: float, faults: tuple = ()) -> float:
    """Simulated seconds a run may take by default: a margin over `bound_s`, the least time
    any execution keeping cells exclusive needs for the plan (`execution_bound`), plus the
    injected faults' durations and a fixed slack for the start. A limit, not an estimate: a
    run ends as soon as every robot has arrived."""
    faults_s = sum(float(f.get("duration_s", Faults.DEFAULT_S.get(f.get("kind"), 1.0)))
                   + float(f.get("start_s", 0.0)) * (f.get("kind") == "delay") for f in faults)
    return round(TIME_MARGIN * bound_s + faults_s + TIME_SLACK_S, 1)


def execution_bound(adg: ActionDependencyGraph, cell_size: float,
                    params: RobotParams, follow: bool = True) -> float:
    """`ActionDependencyGraph.makespan_bound` for these robots: a whole-cell hand-off costs a
    hop, a following dependency (`follow`) lets the follower reach a cell's centre as soon as
    two footprints' closest spacing allows."""
    return adg.makespan_bound(*execution_times(cell_size, params, follow))


def execution_times(cell_size: float, params: RobotParams,
                    follow: bool = True) -> tuple[float, float, float | None]:
    """(move_s, hop_s, follow_s) of `ActionDependencyGraph.makespan_bound` for these robots;
    follow_s is None without following (every dependency a hand-off)."""
    v = params.controller.max_linear_speed
    closest = params.chassis.width + 2 * DEFAULT_MARGIN  # centres, one behind the other
    return (cell_size / v, hop_seconds(FOOTPRINT_HALF, params.controller),
            (closest - cell_size) / v if follow else None)


def rotations(paths: np.ndarray) -> list[tuple[int, list[int]]]:
    """Steps at which robots move in a cycle (each into the cell the next one leaves), with the
    cycle's robots: a grid plan may do that, robots that can be late cannot. The cycles are
    the grid rules' (`sigma.grid.rules.rotation_members`)."""
    paths = np.asarray(paths, dtype=np.int64)
    if paths.shape[0] < 2 or paths.shape[1] == 0:
        return []
    shape = tuple(int(v) + 1 for v in paths.reshape(-1, 2).max(0))
    found = []
    for t in range(1, paths.shape[0]):  # over time; agents are vectorized
        members = np.flatnonzero(rotation_members(shape, paths[t - 1], paths[t]))
        if members.size == 0:
            continue
        robot_at = {tuple(paths[t - 1, i]): int(i) for i in members}
        seen: set[int] = set()
        for start in members.tolist():  # split the members into their cycles
            if start in seen:
                continue
            cycle, i = [], start
            while i not in seen:
                seen.add(i)
                cycle.append(i)
                i = robot_at[tuple(paths[t, i])]
            found.append((t, sorted(cycle)))
    return found


def plan_grid(scenario: Scenario, inst: Instance, emit: Callable[[str], None]) -> GridPlan:
    """Plan with the scenario's planner. With planner sigma/dhc and no checkpoint given, the
    shipped policy of that variant is used (a package without it plans with LaCAM, and the
    summary's note says so)."""
    name = scenario.planner
    if name in ("sigma", "dhc"):
        import torch

        from sigma.policy import CheckpointError, SigmaPolicy, file_sha256, shipped_checkpoint

        used = Path(scenario.checkpoint) if scenario.checkpoint else shipped_checkpoint(name)
        try:
            if not used.is_file():
                raise CheckpointError(f"no shipped {name} checkpoint at {used}")
            policy = SigmaPolicy.load(used)
            if policy.config.variant != name:
                raise RuntimeError(f"{used} holds a {policy.config.variant} policy, the "
                                   f"scenario's planner is {name}")
        except CheckpointError as exc:
            if scenario.checkpoint is not None:
                raise RuntimeError(str(exc)) from None
            note = f"{exc}; planning with LaCAM instead"  # said once, in the summary
            result = lacam_for_fleet(scenario, inst, emit)
            if not result.success:
                raise RuntimeError(
                    f"LaCAM found no plan ({result.status}: {result.message})") from None
            return GridPlan(result.plan, "lacam", True, note)
        sha = file_sha256(used)
        # Robots that can be late cannot execute rotations: the rollout's rules cancel them,
        # and the shield plans none.
        env = GridEnv(inst, max_steps=scenario.max_plan_steps, rotations=False,
                      **policy.env_options())
        shield = Shield(policy, inst, mode=scenario.shield, rotations=False,
                        seed=scenario.seed)
        shield.reset()
        obs, pos = env.observe()
        steps, done, info = [pos], False, None
        # One thread: a fleet's decision step is small, and torch's worker threads stall
        # behind any other busy process (every op then waits a scheduler slice).
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            while not done:
                (obs, pos), _, done, info = env.step(shield.act(obs, pos))
                steps.append(pos)
        finally:
            torch.set_num_threads(threads)
        shielded = {"shield": scenario.shield, "shield_changed": shield.changed}
        if scenario.shield != "none":
            emit(f"{name} planned in the {scenario.shield} shield, which changed "
                 f"{100 * shield.changed:.1f} % of its actions")
        if not info.success and scenario.fallback == "lacam":
            arrived = int(env.on_goal.sum())
            note = (f"{name} did not solve this instance on the grid ({arrived}/{inst.n_agents} "
                    f"agents on their goals after {env.steps} steps, shield "
                    f"{scenario.shield}); the robots execute LaCAM's plan instead (scenario "
                    f"key fallback: none executes {name}'s)")
            emit(f"{name} did not solve the instance on the grid: falling back to LaCAM "
                 f"(the summary says more)")
            result = lacam_for_fleet(scenario, inst, emit)
            if result.success:
                return GridPlan(result.plan, "lacam", True, note, checkpoint_sha256=sha,
                                tried=name, **shielded)
            emit(f"note: LaCAM found no plan either ({result.status}); executing {name}'s")
        return GridPlan(Plan(np.stack(steps)), name, bool(info.success),
                        checkpoint_sha256=sha, **shielded)
    # Robots that can be late cannot execute rotations: plan without them.
    result = lacam_for_fleet(scenario, inst, emit) if name == "lacam" else \
        make_planner(name, rotations=False).plan(inst, time_limit=scenario.plan_time_limit_s)
    if not result.success:
        raise RuntimeError(f"{name} found no plan ({result.status}: {result.message})")
    return GridPlan(result.plan, name, True)


def lacam_for_fleet(scenario: Scenario, inst: Instance, emit: Callable[[str], None],
                    params: RobotParams | None = None):
    """LaCAM's plan for the fleet: of up to `scenario.plan_candidates` searches (seeds 0, 1,
    ...; each more only while `plan_time_limit_s` is not spent), the plan whose execution bound
    under the scenario's hand-off rule is lowest (the issue's plan side: LaCAM's seeds differ by
    up to a third in how long robots need to execute them, at a tenth of a second each in a
    128-robot room). Seed 0's result where it fails."""
    params = params or RobotParams.load()
    follow = scenario.handoff == "follow" and scenario.tracking == "envelope"
    t0 = time.perf_counter()
    first = make_planner("lacam", rotations=False).plan(
        inst, time_limit=scenario.plan_time_limit_s)
    if not first.success or scenario.plan_candidates == 1:
        return first

    def bound(result) -> float:
        return execution_bound(ActionDependencyGraph.from_paths(result.plan.paths),
                               scenario.cell_size, params, follow)

    best, bounds = first, [bound(first)]
    best_bound = bounds[0]
    for seed in range(1, scenario.plan_candidates):
        left = scenario.plan_time_limit_s - (time.perf_counter() - t0)
        if left <= 0:
            break
        result = make_planner("lacam", rotations=False, seed=seed).plan(inst, time_limit=left)
        if not result.success:
            continue
        bounds.append(bound(result))
        if bounds[-1] < best_bound:
            best, best_bound = result, bounds[-1]
    if best is not first:  # said where the choice changed the plan
        emit(f"lacam: the plan of the lowest execution bound of {len(bounds)} "
             f"({best_bound:.1f} s, seed 0's {bounds[0]:.1f} s)")
    return best


class Faults:
    """Injected faults: `delay` (a robot starts late), `stop` (halts for a while, braking at
    its acceleration limit), `slip` (moves at `factor` of what it is commanded for a while),
    `brake` (the robot's own emergency stop: it brakes as hard as it can and stays stopped for
    `duration_s`, 0.5 s by default), `stall` (its drive stops as hard and it stays put for
    `duration_s`, 5 s by default). None of them is told to the executor: the fleet must keep
    the spacing rule through whatever the robots do."""

    HALTS = ("brake", "stall")
    DEFAULT_S = {"brake": 0.5, "stall": 5.0}

    def __init__(self, specs: tuple, n: int) -> None:
        self.specs = []
        for k, f in enumerate(specs):
            robot = int(f.get("robot", 0))
            if not 0 <= robot < n:
                raise ValueError(f"faults[{k}]: robot {robot} does not exist ({n} robots)")
            self.specs.append({"kind": f["kind"], "robot": robot,
                               "start_s": float(f.get("start_s", 0.0)),
                               "duration_s": float(f.get("duration_s",
                                                         self.DEFAULT_S.get(f["kind"], 1.0))),
                               "factor": float(f.get("factor", 0.5))})
        self.active: set[int] = set()

    def apply(self, t: float, twists: np.ndarray
              ) -> tuple[np.ndarray, list[tuple[int, str]], np.ndarray]:
        """The twists the faulty robots get, what began or ended, and the (n,) mask of robots
        to stop as hard as they can now (`brake`, `stall`)."""
        out = twists.copy()
        changes = []
        halted = np.zeros(len(out), dtype=bool)
        for k, f in enumerate(self.specs):
            if f["kind"] == "delay":
                on = t < f["start_s"] + f["duration_s"]
            else:
                on = f["start_s"] <= t < f["start_s"] + f["duration_s"]
            if on:
                out[f["robot"]] *= f["factor"] if f["kind"] == "slip" else 0.0
                halted[f["robot"]] |= f["kind"] in self.HALTS
            if on and k not in self.active:
                self.active.add(k)
                changes.append((f["robot"], f"{f['kind']} begins"))
            elif not on and k in self.active:
                self.active.discard(k)
                changes.append((f["robot"], f"{f['kind']} ends"))
        return out, changes, halted


@dataclass
class _Run:
    """Everything one run holds while its control loop runs."""

    scenario: Scenario
    inst: Instance
    grid_plan: GridPlan
    backend: Backend
    safety: Safety
    adg: ActionDependencyGraph
    executor: Executor
    tracker: EnvelopeTracker | CentreTracker
    rule: SpacingRule
    controller: PoseController
    faults: Faults
    recorder: Recorder | NullRecorder
    video: VideoWriter | None
    time_limit: float
    estop: threading.Event | None
    emit: Callable[[str], None]
    dt: float = 0.0
    log_every: int = 1
    state_every: int = 1
    video_every: int = 1
    tick: int = 0
    arrival: np.ndarray = field(default_factory=lambda: np.zeros(0))
    track_err_sum: float = 0.0
    track_err_max: float = 0.0
    track_samples: int = 0
    gather_s: float = 0.0
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    track_err: np.ndarray = field(default_factory=lambda: np.zeros(0))
    execution_bound: float = 0.0
    braking: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """(n,) robots the tracker stopped hard last tick."""
    emergency_stops: int = 0
    """Hard stops of followers (each counted once however many ticks it lasts)."""

    def __post_init__(self) -> None:
        hz = self.scenario.control_hz
        self.dt = 1.0 / hz
        self.log_every = max(1, round(hz / self.scenario.log_hz))
        self.state_every = max(1, round(hz / self.scenario.state_hz))
        self.video_every = max(1, round(hz / self.scenario.video_hz))
        self.arrival = np.full(self.inst.n_agents, np.nan)
        self.track_err = np.zeros(self.inst.n_agents)
        self.braking = np.zeros(self.inst.n_agents, dtype=bool)


def run_fleet(scenario: Scenario, out_dir: str | Path, emit: Callable[[str], None] = print,
              progress: bool = True, params: RobotParams | None = None,
              record: bool = True, backend: BackendFactory | None = None,
              estop: threading.Event | None = None, live: LiveView | None = None,
              pace: float | None = None) -> dict:
    """Run a scenario end to end; returns the summary (also written into the MCAP file).

    `backend` builds the robots once the instance is known (default: MuJoCo's,
    `MujocoBackend.for_scenario`; `sigma.fleet_sim` picks one by name). `record=False` writes
    no log (to measure what logging costs). Setting `estop` (from a key press, say) stops every
    robot at once and ends the run. `live` (a `sigma.fleet.live.LiveView`) also serves every
    channel of the log to Foxglove while the run goes; `pace` holds the run to that many of
    its seconds per wall second (1: real time, for watching a simulated run live)."""
    t_wall = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    params = params or RobotParams.load()
    run = _prepare(scenario, out_dir, emit, params, record,
                   backend or MujocoBackend.for_scenario, estop, live, pace)
    interrupted = False
    summary: dict | None = None
    bar = tqdm(total=run.time_limit, unit="sim s", disable=not progress,
               bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} sim s [{elapsed}<{remaining}]")
    # What setup built (the policy, torch, the scene) stays: out of the collector's sight, so
    # that a full collection in the loop scans only the loop's own objects. Measured on the
    # bridge's demo: a full collection took 200 to 260 ms, a control tick 0.3 s late.
    gc.collect()
    gc.freeze()
    try:
        try:
            t_start = time.perf_counter()
            while _tick(run):
                bar.update(run.dt)
                if pace:
                    ahead = run.backend.clock.now() / pace - (time.perf_counter() - t_start)
                    if ahead > 0:
                        time.sleep(ahead)
        except KeyboardInterrupt:
            interrupted = True
            emit("interrupted: stopping the robots and closing the log")
        finally:
            bar.close()
            run.backend.stop()  # whatever ended the run, every robot gets zero twist now
        summary = _summarize(run, time.perf_counter() - t_wall, interrupted,
                             str(out_dir / "run.mcap") if record else None)
    finally:  # also when a tick raised: the robots' links, ffmpeg and the log are closed
        gc.unfreeze()
        run.backend.close()
        if run.video is not None:
            run.video.close()
            if summary is not None:
                summary["video"] = str(out_dir / "video.mp4")
        run.recorder.close(summary)
    return summary


def _prepare(scenario: Scenario, out_dir: Path, emit: Callable[[str], None],
             params: RobotParams, record: bool, factory: BackendFactory,
             estop: threading.Event | None, live: LiveView | None = None,
             pace: float | None = None) -> _Run:
    """Plan, build and start the backend, the safety layer, the executor and the log."""
    inst = scenario.instance()
    h, w = inst.shape
    n = inst.n_agents
    grid_plan = plan_grid(scenario, inst, emit)
    paths = grid_plan.plan.paths
    validate_plan_or_partial(inst, grid_plan)
    cycles = rotations(paths)
    if cycles:
        t, robots = cycles[0]
        raise RuntimeError(f"the {grid_plan.planner} plan moves robots {robots} in a rotation at "
                           f"step {t}; the executor needs plans without rotations")
    emit(f"planned with {grid_plan.planner}"
         + (f" in the {grid_plan.shield} shield" if grid_plan.shield
            and grid_plan.planner not in ("lacam", "pibt") else "")
         + f": {n} robots, makespan {grid_plan.plan.makespan} steps (lower bound "
         f"{inst.makespan_lower_bound}), grid success {grid_plan.grid_success}")
    adg = ActionDependencyGraph.from_paths(paths)
    follow = scenario.handoff == "follow" and scenario.tracking == "envelope"
    if scenario.handoff == "follow" and not follow:
        emit(f"note: tracking {scenario.tracking} keeps whole-cell hand-offs only")
    bound = execution_bound(adg, scenario.cell_size, params, follow)
    time_limit = scenario.time_limit_s or time_limit_for(bound, scenario.faults)
    backend = factory(inst, scenario, params)
    try:
        scene = backend.scene()
        if scenario.video and scene is None:
            raise ValueError(f"video: the {backend.name} backend has nothing to render; "
                             f"re-render the run from its log with `python -m "
                             f"sigma.fleet.review RUN.mcap --video OUT.mp4`")
        started = backend.start(cell_to_world(inst.starts, h, scenario.cell_size))
    except BaseException:
        backend.close()
        raise
    if started:
        emit(started)
    # Real robots' poses arrive late and their stops overshoot: a wider footprint (released
    # later, waited for further back), slower turns and softer planned braking keep them
    # inside their cells and their followers further back.
    real = backend.fidelity is None
    # A simulated follower counts on its emergency stop (measured in MuJoCo); a real one, whose
    # stops were not measured, on the envelope's planned braking only.
    brake_share = REAL_ROBOT_BRAKE_SHARE if real else EnvelopeLimits.BRAKE_SHARE
    rule = SpacingRule.for_robot(params, scenario.control_hz,
                                 margin=DEFAULT_MARGIN + (REAL_ROBOT_MARGIN if real else 0.0),
                                 pose_latency_s=backend.pose_latency_s,
                                 brake=brake_share * params.controller.max_linear_acceleration
                                 if real else None)
    limits, margin = backend.safety_limits, backend.geofence_margin
    if limits.geofence is None:  # the map's bounds, widened by the margin
        limits = replace(limits, geofence=(-0.5 * scenario.cell_size - margin,
                                           -0.5 * scenario.cell_size - margin,
                                           (w - 0.5) * scenario.cell_size + margin,
                                           (h - 0.5) * scenario.cell_size + margin))
    metadata = {
        "scenario": {k: json.dumps(v) for k, v in scenario.to_dict().items()},
        "backend": backend.metadata(),
        "versions": {"sigma-fleet": sigma.__version__, "mujoco": mujoco.__version__,
                     "numpy": np.__version__, "python": platform.python_version(),
                     "foxglove-sdk": importlib.metadata.version("foxglove-sdk")},
        "planner": {"name": grid_plan.planner, "note": grid_plan.note, "tried": grid_plan.tried,
                    "checkpoint_sha256": grid_plan.checkpoint_sha256,
                    "shield": grid_plan.shield,
                    "shield_changed": "" if grid_plan.shield_changed is None
                    else f"{grid_plan.shield_changed:.6f}",
                    "time_limit_s": f"{time_limit:g}",
                    "execution_bound_s": f"{bound:.3f}"},
        "spacing": {**rule.to_metadata(), "handoff": "follow" if follow else "cell"},
    }
    colors = np.array([robot_color(i) for i in range(n)])
    video = None
    if scenario.video:  # before the log: a renderer that cannot start leaves no broken run.mcap
        from .video import VideoWorld, VideoWriter

        world = VideoWorld(inst.map, scenario.cell_size, paths, colors,
                           (params.chassis.length, params.chassis.width))
        try:
            video = VideoWriter(out_dir / "video.mp4", *scene, world, fps=scenario.video_hz)
        except BaseException:
            backend.close()
            raise
    try:
        # A run at real time (real robots, paced, watched live) logs in short batches.
        real_time = backend.fidelity is None or pace is not None or live is not None
        recorder = Recorder(out_dir / "run.mcap" if record else None, metadata,
                            start_ns=backend.clock.epoch_ns, live=live,
                            batch_s=REALTIME_BATCH_S if real_time else BATCH_S) \
            if record or live is not None else NullRecorder()
        recorder.write_world(0.0, inst.map, scenario.cell_size, merge_rectangles(inst.map),
                             inst.goals, paths, colors, WALL_HEIGHT, grid_plan.planner,
                             grid_plan.grid_success)
        recorder.write_robot_markers(0.0, colors, params.chassis, params.wheels)
        recorder.log(0.0, f"start: {n} robots, planner {grid_plan.planner}, backend "
                          f"{backend.name}"
                          + (f", fidelity {backend.fidelity}" if backend.fidelity else ""))
    except BaseException:
        backend.close()
        if video is not None:
            video.close()
        raise
    executor = Executor(adg, h, scenario.cell_size,
                        footprint_half=max(FOOTPRINT_HALF, rule.footprint_half),
                        follow=follow)
    run = _Run(scenario, inst, grid_plan, backend, Safety(limits, n), adg, executor,
               make_tracker(scenario.tracking, executor, params.controller,
                            turn_speed=REAL_ROBOT_TURN_SPEED if real else None,
                            brake_share=brake_share, rule=rule if follow else None),
               rule, PoseController(params.controller, n),
               Faults(scenario.faults, n), recorder, video, time_limit, estop, emit,
               colors=colors, execution_bound=bound)
    recorder.set_visit_centres(run.executor.centres, colors, scenario.cell_size)
    _write_granted(run, 0.0, range(n))
    return run


def _write_granted(run: _Run, t: float, robots) -> None:
    """The cells the executor grants these robots now: visits released..allowed."""
    robots = sorted(set(robots))
    if robots:
        run.recorder.write_granted(t, robots, run.executor.released, run.executor.allowed)


def _tick(run: _Run) -> bool:
    """One control tick: read poses, check safety, advance the executor, command the robots,
    log. False once the run is over (every robot arrived, the time limit, an e-stop)."""
    backend, executor, adg, recorder = run.backend, run.executor, run.adg, run.recorder
    n = run.inst.n_agents
    t = backend.clock.now()
    reading = backend.poses()
    xy = reading.xyyaw[:, :2]
    watch = run.safety.check(t, reading.xyyaw, reading.stamp, reading.valid)
    if run.estop is not None and run.estop.is_set():
        run.safety.estop("e-stop requested")
        watch.estop = watch.estop or run.safety.estop_reason
    changes = executor.update(xy, stopped=~reading.valid | run.safety.hold)
    events = [FleetEvent(t, "allowed", r, k, _cell(adg, r, k)) for r, k in changes.allowed]
    events += [FleetEvent(t, "released", r, k, _cell(adg, r, k)) for r, k in changes.released]
    events += [FleetEvent(t, "waiting", r, k, _cell(adg, r, k), other)
               for r, k, other in changes.waiting]
    if changes.waiting:
        recorder.log(t, "; ".join(f"robot {r} waits for robot {other} to clear cell "
                                  f"{_cell(adg, r, k)}" for r, k, other in changes.waiting),
                     "debug")
    for r in changes.arrived:
        run.arrival[r] = t
        last = int(adg.lengths[r] - 1)
        events.append(FleetEvent(t, "arrived", r, last, _cell(adg, r, last)))
        recorder.log(t, f"robot {r} arrived at t = {t:.2f} s")
    for r in watch.stale:
        events.append(FleetEvent(t, "fault", r, detail="tracking lost"))
        recorder.log(t, f"watchdog: robot {r} pose stale or invalid: robot stopped, fleet held",
                     "warning")
    for r in watch.recovered:
        events.append(FleetEvent(t, "fault", r, detail="tracking back"))
        recorder.log(t, f"watchdog: robot {r} tracked again", "info")
    if watch.estop:
        backend.command(np.zeros((n, 3)))
        backend.estop()
        events.append(FleetEvent(t, "fault", detail=f"e-stop: {watch.estop}"))
        recorder.log(t, f"E-STOP: {watch.estop}", "error")
        run.emit(f"E-STOP: {watch.estop}")
    if executor.arrived.all() or t >= run.time_limit or run.safety.estopped:
        recorder.events(t, events)
        _write_granted(run, t, [r for r, _ in changes.allowed] + [r for r, _ in changes.released])
        if watch.stale or watch.recovered or watch.estop:
            _write_alerts(run, t)
        return False
    velocity = run.tracker(xy, reading.xyyaw[:, 2])
    targets = run.tracker.stop_points
    twists = run.controller.track(reading.xyyaw, velocity, 0.0, run.dt)
    twists, faults, halted = run.faults.apply(t, twists)
    for r, what in faults:
        events.append(FleetEvent(t, "fault", r, detail=what))
        recorder.log(t, f"fault: robot {r} {what}", "warning")
    hard = run.tracker.emergency & ~run.braking  # a follower too close behind a hard stop
    for r in np.flatnonzero(hard):
        recorder.log(t, f"robot {r} stops hard: its leader is closer than its planned braking "
                     "needs", "warning")
    run.emergency_stops += int(hard.sum())
    run.braking = run.tracker.emergency.copy()
    halted = halted | run.tracker.emergency
    twists[run.tracker.emergency] = 0.0
    run.controller.twist[halted] = 0.0  # a halted robot starts again from rest
    backend.command(run.safety.limit(twists, run.dt, immediate=halted))
    if halted.any():
        backend.halt(halted)
    # Cross-track error: distance from the path's centre line.
    err = run.tracker.cross_track
    run.track_err = err
    run.track_err_sum += float(err.sum())
    run.track_err_max = max(run.track_err_max, float(err.max()))
    run.track_samples += n
    if run.tick % run.log_every == 0:
        recorder.write_transforms(t, reading.xyyaw)
    if run.video is not None and run.tick % run.video_every == 0:
        run.video.frame(t, reading.xyyaw, run.video.progress(executor))
    if run.tick % run.state_every == 0:
        t_log = time.perf_counter()
        state = (backend.measured_twists(), backend.wheel_speeds())
        run.gather_s += time.perf_counter() - t_log  # the recorder times its own writes
        recorder.write_state(t, reading.xyyaw, state[0], state[1], targets, executor.released,
                             executor.allowed, executor.arrived, run.track_err,
                             run.safety.stale | run.safety.estopped)
    backend.advance(run.dt)
    for when, topic, fields in backend.traffic():
        recorder.traffic(when, topic, fields)
    for contact in backend.take_contacts():
        events.append(FleetEvent(contact.t, "contact", contact.robot, other=contact.other,
                                 detail=contact.kind))
        recorder.log(contact.t, f"contact {contact.kind}: robot {contact.robot}"
                     + (f" and robot {contact.other}" if contact.other >= 0 else ""), "warning")
    recorder.events(t, events)
    _write_granted(run, t, [r for r, _ in changes.allowed] + [r for r, _ in changes.released])
    if watch.stale or watch.recovered or watch.estop:
        _write_alerts(run, t)
    recorder.tick(t)
    run.tick += 1
    return True


def _write_alerts(run: _Run, t: float) -> None:
    """Mark the robots the safety layer stops (in the 3D view)."""
    safety = run.safety
    run.recorder.write_alerts(t, safety.stale | safety.estopped,
                              "e-stop" if safety.estopped else "tracking lost")


def _cell(adg: ActionDependencyGraph, robot: int, visit: int) -> tuple[int, int]:
    row, col = adg.cells[robot, visit]
    return int(row), int(col)


def _summarize(run: _Run, wall: float, interrupted: bool, log: str | None) -> dict:
    backend, grid_plan, safety = run.backend, run.grid_plan, run.safety
    t_end = backend.clock.now()
    arrived = run.executor.arrived.copy()
    summary = {
        "success": bool(arrived.all() and grid_plan.grid_success and not interrupted
                        and not safety.estopped),
        "grid_success": grid_plan.grid_success,
        "interrupted": interrupted,
        "planner": grid_plan.planner,
        "shield": grid_plan.shield or None,
        "shield_changed": grid_plan.shield_changed,
        "time_limit_s": run.time_limit,
        "note": grid_plan.note or None,
        "learned_planner_failed": grid_plan.tried or None,
        "fidelity": backend.fidelity,
        "robots": run.inst.n_agents,
        "makespan_steps": int(grid_plan.plan.makespan),
        "makespan_lower_bound": int(run.inst.makespan_lower_bound),
        "makespan_s": float(np.nanmax(run.arrival)) if arrived.all() else None,
        "execution_bound_s": run.execution_bound,
        "arrival_s": [None if np.isnan(a) else round(float(a), 3) for a in run.arrival],
        "tracking_error_mean_m": run.track_err_sum / max(run.track_samples, 1),
        "tracking_error_max_m": run.track_err_max,
        "robot_robot_contacts": backend.robot_robot_contacts,
        "robot_wall_contacts": backend.robot_wall_contacts,
        "emergency_stops": run.emergency_stops,
        "sim_s": t_end,
        "wall_s": wall,
        "realtime_factor": t_end / wall if wall > 0 else None,
        "logging_s": run.gather_s + run.recorder.seconds,
        "log": log,
        "backend": backend.name,
        "estop": safety.estop_reason or None,
        **backend.stats(),
    }
    run.recorder.log(t_end, "stop: " + (
        "interrupted" if interrupted else f"e-stop ({safety.estop_reason})" if safety.estopped
        else "all robots arrived" if arrived.all() else "time limit"))
    return summary


def validate_plan_or_partial(inst: Instance, grid_plan: GridPlan) -> None:
    """A solved plan must be valid; a learned policy's unfinished rollout must be valid up to
    where it stopped (it does not end on every goal)."""
    if grid_plan.grid_success:
        validate_plan(inst, grid_plan.plan)
        return
    partial = Instance(inst.map, inst.starts, grid_plan.plan.paths[-1], name=inst.name)
    validate_plan(partial, grid_plan.plan)


def _shield_words(summary: dict) -> str:
    """' in the pibt shield (3.9 % of actions changed)' for a learned plan that ran in one."""
    shield = summary.get("shield")
    if not shield or summary.get("learned_planner_failed") or shield == "none":
        return ""
    return f" in the {shield} shield ({100 * summary['shield_changed']:.1f} % of actions changed)"


def describe(summary: dict) -> str:
    lines = [f"note               {summary['note']}"] if summary.get("note") else []
    lines += [
        f"success            {summary['success']} (grid plan "
        f"{'solved' if summary['grid_success'] else 'not solved'}, planner "
        f"{summary['planner']}{_shield_words(summary)}, "
        + (f"{summary['fidelity']} robots in MuJoCo)" if summary.get("fidelity")
           else "real robots)"),
        f"makespan           {summary['makespan_steps']} steps (lower bound "
        f"{summary['makespan_lower_bound']}), "
        + (f"{summary['makespan_s']:.2f} s" if summary["makespan_s"] is not None
           else "not finished")
        + (f" (no execution under the spacing rule takes less than "
           f"{summary['execution_bound_s']:.1f} s)" if summary.get("execution_bound_s")
           else ""),
        "arrivals (s)       " + " ".join("-" if a is None else f"{a:.1f}"
                                         for a in summary["arrival_s"]),
        f"tracking error     mean {100 * summary['tracking_error_mean_m']:.1f} cm, max "
        f"{100 * summary['tracking_error_max_m']:.1f} cm",
        f"contacts           robot-robot {summary['robot_robot_contacts']}, robot-wall "
        + (str(summary["robot_wall_contacts"]) if summary["robot_wall_contacts"] is not None
           else "not measured (poses only)"),
        f"time               {summary['sim_s']:.1f} sim s in {summary['wall_s']:.1f} wall s "
        f"(real-time factor {summary['realtime_factor']:.1f})",
        f"log                {summary['log']}",
    ]
    if summary.get("estop"):
        lines.insert(1, f"E-STOP             {summary['estop']}")
    if "link" in summary:
        link = summary["link"]
        natnet = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in link["natnet"].items())
        signed = "signed" if link.get("signed") else "UNSIGNED (insecure)"
        lines.append(f"bridge             {link['frames_received']} mocap frames in, "
                     f"{link['commands_sent']} {signed} commands out, "
                     f"{link['send_errors']} send errors"
                     + (f"; NatNet: {natnet}" if natnet else ""))
        if "loop" in link:
            loop = link["loop"]
            lines.append(f"control loop       {loop['late_ticks']} of {loop['ticks']} ticks late"
                         + (f" (at most {loop['max_late_ms']:.1f} ms, at t = "
                            f"{loop['max_late_at_s']:.2f} s): the robots kept their last command "
                            f"meanwhile" if loop["late_ticks"] else ""))
    if "video" in summary:
        lines.append(f"video              {summary['video']}")
    return "\n".join(lines)


__all__ = ["GridPlan", "describe", "plan_grid", "rotations", "run_fleet", "time_limit_for"]
