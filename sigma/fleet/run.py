"""One fleet run: plan on the grid, start the backend, execute the plan through the action
dependency graph with cell tracking, record everything, and summarize.

    scenario -> plan_for_fleet -> Executor (ADG) -> tracker -> Backend -> Recorder (MCAP)

Every control tick runs five stages, in this order (docs/ARCHITECTURE.md, "One tick"):
sense (the clock, poses, what the backend reports), guard (the safety layer: watchdog, limits,
geofence, e-stop), advance (the executor: grants, releases, arrivals), drive (tracker,
controller, injected faults, commands) and record (the log's channels, the video); then the
backend steps `dt`. What differs between simulated and real robots comes from the backend
(`Backend.tuning`, `Backend.report`): the loop never asks which one it drives.
"""

from __future__ import annotations

import contextlib
import gc
import importlib.metadata
import json
import platform
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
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
from sigma.grid import Instance
from sigma.grid.frames import cell_to_world
from sigma.paths import write_output

from .backend import Backend, BackendFactory, MujocoBackend, PoseReading
from .events import FleetEvent
from .executor import FOOTPRINT_HALF, ActionDependencyGraph, Executor
from .faults import Faults
from .planning import (
    GridPlan,
    execution_bound,
    plan_for_fleet,
    time_limit_for,
)
from .runlog.layout import layout_data_json
from .runlog.recorder import BATCH_S, REALTIME_BATCH_S, NullRecorder, Recorder
from .safety import Safety, SafetyEvents, SafetyLimits
from .scenario import Scenario
from .spacing import DEFAULT_MARGIN, SpacingRule
from .summary import describe
from .tracker import CentreTracker, EnvelopeTracker, make_tracker

if TYPE_CHECKING:
    from .runlog.live import LiveView
    from .video import VideoWriter


@dataclass
class _Outcome:
    """What the run's clean-up needs to know once the run is over."""

    summary: dict | None = None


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
    outcome: _Outcome
    execution_bound: float = 0.0
    video_path: str | None = None
    layout_path: str | None = None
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
    track_err: np.ndarray = field(default_factory=lambda: np.zeros(0))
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


@dataclass
class _Now:
    """What one tick knows, stage by stage."""

    t: float
    reading: PoseReading
    events: list[FleetEvent]
    watch: SafetyEvents | None = None
    granted: list[int] = field(default_factory=list)
    """Robots whose granted cells changed."""
    targets: np.ndarray | None = None
    """(n, 2) where the tracker would stop each robot."""


def run_fleet(scenario: Scenario, out_dir: str | Path, emit: Callable[[str], None] = print,
              progress: bool = True, params: RobotParams | None = None,
              record: bool = True, backend: BackendFactory | None = None,
              estop: threading.Event | None = None, live: LiveView | None = None,
              pace: float | None = None) -> dict:
    """Run a scenario end to end; returns the summary (also written into the MCAP file).

    `backend` builds the robots once the instance is known (default: MuJoCo's,
    `MujocoBackend.for_scenario`; `sigma.fleet_sim` picks one by name). `record=False` writes
    no log (to measure what logging costs). Setting `estop` (from a key press, say) stops every
    robot at once and ends the run. `live` (a `sigma.fleet.runlog.live.LiveView`) also serves
    every channel of the log to Foxglove while the run goes; `pace` holds the run to that many
    of its seconds per wall second (1: real time, for watching a simulated run live)."""
    t_wall = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    params = params or RobotParams.load()
    # Whatever ends the run (the last robot arriving, an error in a tick, Ctrl-C), the stack
    # closes what was opened, last first: the log (with the summary where there is one), the
    # video, the robots' links.
    with contextlib.ExitStack() as stack:
        run = _prepare(scenario, out_dir, emit, params, record,
                       backend or MujocoBackend.for_scenario, estop, live, pace, stack)
        interrupted = _loop(run, progress, pace)
        run.outcome.summary = _summarize(run, time.perf_counter() - t_wall, interrupted,
                                         str(out_dir / "run.mcap") if record else None)
        return run.outcome.summary


def _loop(run: _Run, progress: bool, pace: float | None) -> bool:
    """Tick until the run is over; True where Ctrl-C ended it. Every robot gets zero twist at
    the end, whatever ended it. `progress`: `_Progress`'s display."""
    shown = _Progress(run) if progress else None
    # What setup built (the policy, torch, the scene) stays: out of the collector's sight, so
    # that a full collection in the loop scans only the loop's own objects. Measured on the
    # bridge's demo: a full collection took 200 to 260 ms, a control tick 0.3 s late.
    gc.collect()
    gc.freeze()
    t_start = time.perf_counter()
    ended = "done"
    stops = _StopRequests()
    try:
        with stops:
            while not stops.asked and _tick(run):
                if pace or shown:
                    wall = time.perf_counter()
                    if pace:
                        ahead = run.backend.clock.now() / pace - (wall - t_start)
                        if ahead > 0:
                            time.sleep(ahead)
                    if shown and wall >= shown.next_at:
                        shown.show(run.backend.clock.now(), wall - t_start)
        if not stops.asked:
            return False
        raise KeyboardInterrupt(stops.asked)
    except KeyboardInterrupt:
        ended = "interrupted"
        run.emit("interrupted: stopping the robots and closing the log")
        return True
    finally:
        if shown:
            with contextlib.suppress(Exception):  # a display never hides how the run ended
                shown.show(run.backend.clock.now(), time.perf_counter() - t_start, final=ended)
            shown.close()
        gc.unfreeze()
        run.backend.stop()


class _StopRequests:
    """Ctrl-C, SIGTERM and SIGHUP during the control loop: the tick under way ends, then the
    loop stops as for Ctrl-C. An exception raised in the middle of a tick would land wherever
    the tick is: half the robots commanded, or inside numba while it compiles or loads a
    kernel, which turns it into a SystemError and crashes the run. A second signal, where a
    tick itself hangs (a link that does not answer), interrupts at once. Outside the main
    thread (no handlers there) signals are left as they are."""

    NAMES = ("SIGINT", "SIGTERM", "SIGHUP")

    def __init__(self) -> None:
        self.asked = ""  # the first signal's name, once one came
        self._saved: dict[int, object] = {}

    def _handle(self, signum: int, frame) -> None:
        if self.asked:
            raise KeyboardInterrupt(signal.Signals(signum).name)
        self.asked = signal.Signals(signum).name

    def __enter__(self) -> _StopRequests:
        if threading.current_thread() is threading.main_thread():
            for name in self.NAMES:
                num = getattr(signal, name, None)
                # an ignored signal stays ignored (a run started with nohup, or in the
                # background of a shell without job control)
                if num is not None and signal.getsignal(num) is not signal.SIG_IGN:
                    self._saved[num] = signal.signal(num, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for num, handler in self._saved.items():
            signal.signal(num, handler)


class _Progress:
    """Progress against the plan's expected end, the execution bound (the least time any
    execution needs; a run takes 1.1 to 1.3 times it), never the time limit: on a terminal a
    bar to the bound that says so once a run is past it, with the robots arrived; elsewhere (a
    log, a pipe) a plain line every 10 s of wall time and one at the end. Refreshed a few
    times a second at most, not every tick."""

    def __init__(self, run: _Run) -> None:
        self.run = run
        self.bound = run.execution_bound if run.execution_bound > 0 else run.time_limit
        tty = sys.stderr is not None and sys.stderr.isatty()
        self.every = 0.25 if tty else 10.0  # wall seconds between updates of the display
        self.bar = tqdm(total=round(self.bound, 1), unit="sim s", leave=True,
                        bar_format="{bar}| {percentage:3.0f}%{postfix}") if tty else None
        self.next_at = time.perf_counter() + (0.0 if tty else self.every)

    def show(self, t: float, wall: float, final: str = "") -> None:
        bound, n = self.bound, self.run.inst.n_agents
        arrived = int(self.run.executor.arrived.sum())
        rate = t / wall if wall > 0 else 0.0
        rtf = f"{rate:.1f}x real time" if rate > 0 else "real time n/a"
        if t <= bound:
            where = f"{t:.1f}/{bound:.1f} sim s of the expected end"
            eta = f", ETA {max((bound - t) / rate, 1):.0f} s" if rate > 0 and not final else ""
        else:
            where = f"{t:.1f} sim s, {t - bound:.1f} s past the expected end ({bound:.1f} s)"
            eta = ""
        self.next_at = time.perf_counter() + self.every
        if self.bar is not None:
            self.bar.n = round(min(t, bound), 1)
            self.bar.set_postfix_str(f"{where}, robots arrived {arrived}/{n}, {rtf}{eta}",
                                     refresh=True)
            return
        head = f"progress: {final}, " if final else "progress: "
        print(f"{head}{where}, robots arrived {arrived}/{n}, {rtf}{eta}"
              + (f", {wall:.1f} s wall" if final else ""), file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# -- setting a run up ---------------------------------------------------------------------


def _prepare(scenario: Scenario, out_dir: Path, emit: Callable[[str], None],
             params: RobotParams, record: bool, factory: BackendFactory,
             estop: threading.Event | None, live: LiveView | None, pace: float | None,
             stack: contextlib.ExitStack) -> _Run:
    """Plan, start the backend, the safety layer, the executor, the tracker and the log; each
    part that needs closing goes on `stack` as it opens."""
    inst = scenario.instance()
    n = inst.n_agents
    faults = Faults(scenario.faults, n)  # a fault naming a robot not there: before anything opens
    grid_plan = plan_for_fleet(scenario, inst, emit)
    adg = ActionDependencyGraph.from_paths(grid_plan.plan.paths)
    follow = scenario.handoff == "follow" and scenario.tracking == "envelope"
    if scenario.handoff == "follow" and not follow:
        emit(f"note: tracking {scenario.tracking} keeps whole-cell hand-offs only")
    bound = execution_bound(adg, scenario.cell_size, params, follow)
    time_limit = scenario.time_limit_s or time_limit_for(bound, scenario.faults)
    backend, scene = _start_backend(factory, inst, scenario, params, emit, stack)
    rule = _spacing_rule(backend, params, scenario)
    colors = np.array([robot_color(i) for i in range(n)])
    video = _open_video(scenario, inst, grid_plan, colors, params, scene, out_dir, stack)
    outcome = _Outcome()
    recorder = _open_log(out_dir / "run.mcap" if record else None, live,
                         _metadata(scenario, backend, grid_plan, time_limit, bound, rule, follow),
                         backend, real_time=backend.tuning.real_time or pace is not None
                         or live is not None, outcome=outcome, stack=stack)
    _write_start(recorder, inst, scenario, grid_plan, colors, params, backend)
    layout_path = _write_layout(out_dir / "layout.json", inst, scenario) if record else None
    executor = Executor(adg, inst.shape[0], scenario.cell_size,
                        footprint_half=max(FOOTPRINT_HALF, rule.footprint_half), follow=follow)
    tuning = backend.tuning
    tracker = make_tracker(scenario.tracking, executor, params.controller,
                           turn_speed=tuning.turn_speed, brake_share=tuning.brake_share,
                           rule=rule if follow else None)
    run = _Run(scenario, inst, grid_plan, backend, Safety(_limits(backend, inst, scenario), n),
               adg, executor, tracker, rule, PoseController(params.controller, n),
               faults, recorder, video, time_limit, estop, emit, outcome,
               execution_bound=bound,
               video_path=str(out_dir / "video.mp4") if video is not None else None,
               layout_path=layout_path)
    recorder.set_visit_centres(executor.centres, colors, scenario.cell_size)
    _write_granted(run, 0.0, range(n))
    return run


def _start_backend(factory: BackendFactory, inst: Instance, scenario: Scenario,
                   params: RobotParams, emit: Callable[[str], None],
                   stack: contextlib.ExitStack):
    """The backend, started (every robot on its start), and its scene to render (None)."""
    backend = factory(inst, scenario, params)
    stack.callback(backend.close)
    scene = backend.scene()
    if scenario.video and scenario.video_view != "plan" and scene is None:
        raise ValueError(f"video: the {backend.name} backend has no scene to render MuJoCo's "
                         f"view of (--video-view plan draws the robots' poses); or re-render "
                         f"the run from its log with `python -m sigma.fleet.review RUN.mcap "
                         f"--video OUT.mp4 --video-view both`")
    started = backend.start(cell_to_world(inst.starts, inst.shape[0], scenario.cell_size))
    if started:
        emit(started)
    return backend, scene


def _spacing_rule(backend: Backend, params: RobotParams, scenario: Scenario) -> SpacingRule:
    """The run's spacing rule: the robots' footprint, braking and reaction time, with what the
    backend says of its robots (`Backend.tuning`, `pose_latency_s`)."""
    tuning = backend.tuning
    brake = None if tuning.stops_measured else \
        tuning.brake_share * params.controller.max_linear_acceleration
    return SpacingRule.for_robot(params, scenario.control_hz,
                                 margin=DEFAULT_MARGIN + tuning.footprint_margin,
                                 pose_latency_s=backend.pose_latency_s, brake=brake)


def _limits(backend: Backend, inst: Instance, scenario: Scenario) -> SafetyLimits:
    """The backend's safety limits; a geofence of None becomes the map's bounds widened by
    the backend's margin."""
    limits, margin = backend.safety_limits, backend.geofence_margin
    if limits.geofence is not None:
        return limits
    h, w = inst.shape
    half = 0.5 * scenario.cell_size
    return replace(limits, geofence=(-half - margin, -half - margin,
                                     (w - 0.5) * scenario.cell_size + margin,
                                     (h - 0.5) * scenario.cell_size + margin))


def _metadata(scenario: Scenario, backend: Backend, grid_plan: GridPlan, time_limit: float,
              bound: float, rule: SpacingRule, follow: bool) -> dict[str, dict]:
    """The log's metadata records: the scenario, the backend, versions, the plan, the rule."""
    return {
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


def _open_video(scenario: Scenario, inst: Instance, grid_plan: GridPlan, colors: np.ndarray,
                params: RobotParams, scene, out_dir: Path,
                stack: contextlib.ExitStack) -> VideoWriter | None:
    """The run's video writer, where the scenario asks for one. Opened before the log: a
    renderer that cannot start leaves no broken run.mcap."""
    if not scenario.video:
        return None
    from .video import VideoWorld, VideoWriter

    world = VideoWorld(inst.map, scenario.cell_size, grid_plan.plan.paths, colors,
                       (params.chassis.length, params.chassis.width))
    model, data = scene if scene is not None else (None, None)
    video = VideoWriter(out_dir / "video.mp4", model, data, world, fps=scenario.video_hz,
                        view=scenario.video_view)
    stack.callback(video.close)
    return video


def _open_log(path: Path | None, live: LiveView | None, metadata: dict[str, dict],
              backend: Backend, real_time: bool, outcome: _Outcome,
              stack: contextlib.ExitStack) -> Recorder | NullRecorder:
    """The run's recorder: the MCAP file at `path` and the live view, if any (a run at real
    time logs in short batches); closed with the run's summary (`outcome`)."""
    if path is None and live is None:
        return NullRecorder()
    recorder = Recorder.to_file(path, metadata, start_ns=backend.clock.epoch_ns, live=live,
                                batch_s=REALTIME_BATCH_S if real_time else BATCH_S)
    stack.callback(lambda: recorder.close(outcome.summary))
    return recorder


def _write_layout(path: Path, inst: Instance, scenario: Scenario) -> str:
    """The viewer layout of this run beside its log (`layout_data`: the camera on its room,
    a line for each of its first robots); the run's own path to it."""
    h, w = inst.map.shape
    write_output(path, layout_data_json(h, w, scenario.cell_size, inst.n_agents), "--out")
    return str(path)


def _write_start(recorder: Recorder | NullRecorder, inst: Instance, scenario: Scenario,
                 grid_plan: GridPlan, colors: np.ndarray, params: RobotParams,
                 backend: Backend) -> None:
    """The log's static parts (map, walls, goals, plan, robot models) and its first line."""
    recorder.write_world(0.0, inst.map, scenario.cell_size, merge_rectangles(inst.map),
                         inst.goals, grid_plan.plan.paths, colors, WALL_HEIGHT,
                         grid_plan.planner, grid_plan.grid_success)
    recorder.write_robot_markers(0.0, colors, params.chassis, params.wheels)
    recorder.log(0.0, f"start: {inst.n_agents} robots, planner {grid_plan.planner}, backend "
                      f"{backend.name}"
                      + (f", fidelity {backend.fidelity}" if backend.fidelity else ""))


# -- one control tick -----------------------------------------------------------------------


def _tick(run: _Run) -> bool:
    """One control tick, stage by stage; False once the run is over (every robot arrived, the
    time limit, an e-stop)."""
    now = _sense(run)
    _guard(run, now)
    _advance(run, now)
    going = not (run.executor.arrived.all() or now.t >= run.time_limit
                 or run.safety.estopped)
    if going:
        _drive(run, now)
    _record(run, now, going)
    if going:
        run.backend.advance(run.dt)
        run.tick += 1
    return going


def _sense(run: _Run) -> _Now:
    """The clock, every robot's pose, and what the backend reports since the last tick: the
    traffic with the robots (into the log) and contacts (as events)."""
    backend, recorder = run.backend, run.recorder
    now = _Now(backend.clock.now(), backend.poses(), [])
    for when, topic, fields in backend.traffic():
        recorder.traffic(when, topic, fields)
    for contact in backend.take_contacts():
        now.events.append(FleetEvent(contact.t, "contact", contact.robot, other=contact.other,
                                     detail=contact.kind))
        recorder.log(contact.t, f"contact {contact.kind}: robot {contact.robot}"
                     + (f" and robot {contact.other}" if contact.other >= 0 else ""), "warning")
    return now


def _guard(run: _Run, now: _Now) -> None:
    """The safety layer on the poses (watchdog, limits, geofence) and an e-stop request; an
    e-stop stops every robot by the backend's strongest means, at once."""
    t, reading, recorder = now.t, now.reading, run.recorder
    watch = now.watch = run.safety.check(t, reading.xyyaw, reading.stamp, reading.valid)
    alarm = run.backend.alarm()
    if alarm:
        run.safety.estop(alarm)
    if run.estop is not None and run.estop.is_set():
        run.safety.estop("e-stop requested")
    watch.estop = watch.estop or run.safety.take_estop()
    for r in watch.stale:
        now.events.append(FleetEvent(t, "fault", r, detail="tracking lost"))
        recorder.log(t, f"watchdog: robot {r} pose stale or invalid: robot stopped, fleet held",
                     "warning")
    for r in watch.recovered:
        now.events.append(FleetEvent(t, "fault", r, detail="tracking back"))
        recorder.log(t, f"watchdog: robot {r} tracked again", "info")
    if watch.estop:
        run.backend.command(np.zeros((run.inst.n_agents, 3)))
        run.backend.estop()
        now.events.append(FleetEvent(t, "fault", detail=f"e-stop: {watch.estop}"))
        recorder.log(t, f"E-STOP: {watch.estop}", "error")
        run.emit(f"E-STOP: {watch.estop}")


def _advance(run: _Run, now: _Now) -> None:
    """The executor on the measured positions (robots the safety layer holds count as
    stopped): the cells it grants and releases, who waits for whom, who arrived."""
    t, adg, recorder = now.t, run.adg, run.recorder
    changes = run.executor.update(now.reading.xyyaw[:, :2],
                                  stopped=~now.reading.valid | run.safety.hold)
    now.events += [FleetEvent(t, "allowed", r, k, _cell(adg, r, k)) for r, k in changes.allowed]
    now.events += [FleetEvent(t, "released", r, k, _cell(adg, r, k))
                   for r, k in changes.released]
    now.events += [FleetEvent(t, "waiting", r, k, _cell(adg, r, k), other)
                   for r, k, other in changes.waiting]
    if changes.waiting:
        recorder.log(t, "; ".join(f"robot {r} waits for robot {other} to clear cell "
                                  f"{_cell(adg, r, k)}" for r, k, other in changes.waiting),
                     "debug")
    for r in changes.arrived:
        run.arrival[r] = t
        last = int(adg.lengths[r] - 1)
        now.events.append(FleetEvent(t, "arrived", r, last, _cell(adg, r, last)))
        recorder.log(t, f"robot {r} arrived at t = {t:.2f} s")
    now.granted = [r for r, _ in changes.allowed] + [r for r, _ in changes.released]


def _drive(run: _Run, now: _Now) -> None:
    """Velocities from the tracker, twists from the pose controller, the injected faults,
    followers' hard stops, the safety layer's limits: the robots' commands."""
    t, reading, recorder = now.t, now.reading, run.recorder
    velocity = run.tracker(reading.xyyaw[:, :2], reading.xyyaw[:, 2])
    now.targets = run.tracker.stop_points
    twists = run.controller.track(reading.xyyaw, velocity, 0.0, run.dt)
    twists, faults, halted = run.faults.apply(t, twists)
    for r, what in faults:
        now.events.append(FleetEvent(t, "fault", r, detail=what))
        recorder.log(t, f"fault: robot {r} {what}", "warning")
    emergency = run.tracker.emergency
    if emergency.any() or run.braking.any():  # the usual tick: nobody stops hard, then or now
        hard = emergency & ~run.braking  # a follower too close behind a hard stop
        for r in np.flatnonzero(hard):
            recorder.log(t, f"robot {r} stops hard: its leader is closer than its planned "
                         "braking needs", "warning")
        run.emergency_stops += int(hard.sum())
        run.braking = emergency.copy()
        halted = halted | emergency
        twists[emergency] = 0.0
    any_halted = bool(halted.any())
    if any_halted:
        run.controller.twist[halted] = 0.0  # a halted robot starts again from rest
    run.backend.command(run.safety.limit(twists, run.dt,
                                         immediate=halted if any_halted else None))
    if any_halted:
        run.backend.halt(halted)
    err = run.track_err = run.tracker.cross_track  # distance from the path's centre line
    run.track_err_sum += float(err.sum())
    run.track_err_max = max(run.track_err_max, float(err.max()))
    run.track_samples += len(err)


def _record(run: _Run, now: _Now, going: bool) -> None:
    """The tick into the log: poses, robot states and video frames at their rates (while the
    run goes), events, granted cells, alerts."""
    t, recorder, executor = now.t, run.recorder, run.executor
    if going:
        xyyaw = now.reading.xyyaw
        if run.tick % run.log_every == 0:
            recorder.write_transforms(t, xyyaw)
        if run.video is not None and run.tick % run.video_every == 0:
            run.video.frame(t, xyyaw, run.video.progress(executor))
        if run.tick % run.state_every == 0:
            t_log = time.perf_counter()
            state = (run.backend.measured_twists(), run.backend.wheel_speeds())
            run.gather_s += time.perf_counter() - t_log  # the recorder times its own writes
            recorder.write_state(t, xyyaw, state[0], state[1], now.targets, executor.released,
                                 executor.allowed, executor.arrived, run.track_err,
                                 run.safety.stale | run.safety.estopped)
    recorder.events(t, now.events)
    _write_granted(run, t, now.granted)
    watch = now.watch
    if watch.stale or watch.recovered or watch.estop:
        safety = run.safety
        recorder.write_alerts(t, safety.stale | safety.estopped,
                              "e-stop" if safety.estopped else "tracking lost")
    if going:
        recorder.tick(t)


def _write_granted(run: _Run, t: float, robots: Iterable[int]) -> None:
    """The cells the executor grants these robots now: visits released..allowed."""
    robots = sorted(set(robots))
    if robots:
        run.recorder.write_granted(t, robots, run.executor.released, run.executor.allowed)


def _cell(adg: ActionDependencyGraph, robot: int, visit: int) -> tuple[int, int]:
    row, col = adg.cells[robot, visit]
    return int(row), int(col)


# -- the run's summary ----------------------------------------------------------------------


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
    report = backend.report()
    if report:
        summary["backend_report"] = report
    if run.video_path is not None:
        summary["video"] = run.video_path
    if run.layout_path is not None:
        summary["layout"] = run.layout_path
    run.recorder.log(t_end, "stop: " + (
        "interrupted" if interrupted else f"e-stop ({safety.estop_reason})" if safety.estopped
        else "all robots arrived" if arrived.all() else "time limit"))
    return summary


__all__ = ["describe", "run_fleet"]
