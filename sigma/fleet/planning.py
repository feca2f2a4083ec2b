"""The fleet's plan: a grid plan for the scenario's robots (the learned policy in its shield, or
a classical planner), checked for what robots can execute (valid, no rotations), and the least
time its execution can take under the spacing rule.

    scenario -> Instance -> plan_for_fleet -> GridPlan -> execution_bound / time_limit_for
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robots.mecanum.params import RobotParams
from sigma.grid import GridEnv, Instance
from sigma.grid.rules import rotation_members
from sigma.planners import Plan, Shield, make_planner, validate_plan

from .executor import FOOTPRINT_HALF, ActionDependencyGraph
from .faults import Faults
from .scenario import Scenario
from .spacing import DEFAULT_MARGIN
from .tracker import hop_seconds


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
(`ActionDependencyGraph.makespan_bound`): the envelope tracker takes 1.10 to 1.17 times the
bound (BENCHMARKS.md, "Fleet throughput at scale")."""
TIME_SLACK_S = 20.0
"""Seconds the default time limit adds for the start."""


def plan_for_fleet(scenario: Scenario, inst: Instance, emit: Callable[[str], None]) -> GridPlan:
    """`plan_grid`, then checked: a solved plan valid, an unfinished learned rollout valid as
    far as it goes, no step a rotation (robots that can be late cannot execute one)."""
    grid_plan = plan_grid(scenario, inst, emit)
    validate_plan_or_partial(inst, grid_plan)
    cycles = rotations(grid_plan.plan.paths)
    if cycles:
        t, robots = cycles[0]
        raise RuntimeError(f"the {grid_plan.planner} plan moves robots {robots} in a rotation at "
                           f"step {t}; the executor needs plans without rotations")
    emit(f"planned with {grid_plan.planner}"
         + (f" in the {grid_plan.shield} shield" if grid_plan.shield
            and grid_plan.planner not in ("lacam", "pibt") else "")
         + f": {inst.n_agents} robots, makespan {grid_plan.plan.makespan} steps (lower bound "
         f"{inst.makespan_lower_bound}), grid success {grid_plan.grid_success}")
    return grid_plan


def plan_grid(scenario: Scenario, inst: Instance, emit: Callable[[str], None]) -> GridPlan:
    """Plan with the scenario's planner. With planner sigma/dhc and no checkpoint given, the
    shipped policy of that variant is used (a package without it plans with LaCAM, and the
    summary's note says so)."""
    name = scenario.planner
    if name in ("sigma", "dhc"):
        return _plan_learned(scenario, inst, emit)
    # Robots that can be late cannot execute rotations: plan without them.
    result = lacam_for_fleet(scenario, inst, emit) if name == "lacam" else \
        make_planner(name, rotations=False).plan(inst, time_limit=scenario.plan_time_limit_s)
    if not result.success:
        raise RuntimeError(f"{name} found no plan ({result.status}: {result.message})")
    return GridPlan(result.plan, name, True)


def _plan_learned(scenario: Scenario, inst: Instance, emit: Callable[[str], None]) -> GridPlan:
    """The learned policy's greedy rollout in its shield; LaCAM's plan where there is no shipped
    policy, or (`fallback: lacam`) where the rollout does not solve the instance."""
    from sigma.policy import CheckpointError, file_sha256

    name = scenario.planner
    try:
        policy, used = _load_policy(scenario)
    except CheckpointError as exc:
        if scenario.checkpoint is not None:
            raise RuntimeError(str(exc)) from None
        return _lacam_instead(scenario, inst, emit, f"{exc}; planning with LaCAM instead")
    sha = file_sha256(used)
    paths, env, shield, info = _rollout(policy, scenario, inst)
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
    return GridPlan(Plan(paths), name, bool(info.success), checkpoint_sha256=sha, **shielded)


def _load_policy(scenario: Scenario):
    """(policy, checkpoint path) of the scenario's learned planner; CheckpointError where there
    is none to load, RuntimeError where it holds another variant."""
    from sigma.policy import CheckpointError, SigmaPolicy, shipped_checkpoint

    name = scenario.planner
    used = Path(scenario.checkpoint) if scenario.checkpoint else shipped_checkpoint(name)
    if not used.is_file():
        if scenario.checkpoint:
            raise CheckpointError(f"no such checkpoint file: {used} (--checkpoint)")
        raise CheckpointError(f"no shipped {name} checkpoint at {used}")
    policy = SigmaPolicy.load(used, device=scenario.device)
    if policy.config.variant != name:
        raise RuntimeError(f"{used} holds a {policy.config.variant} policy, the scenario's "
                           f"planner is {name}")
    return policy, used


def _rollout(policy, scenario: Scenario, inst: Instance):
    """The policy stepped on the grid env inside its shield until the episode ends: (paths
    (T, n, 2), env, shield, the last step's info)."""
    import torch

    # Robots that can be late cannot execute rotations: the rollout's rules cancel them, and
    # the shield plans none.
    env = GridEnv(inst, max_steps=scenario.max_plan_steps, rotations=False,
                  **policy.env_options())
    shield = Shield(policy, inst, mode=scenario.shield, rotations=False, seed=scenario.seed)
    shield.reset()
    obs, pos = env.observe()
    steps, done, info = [pos], False, None
    # One thread: a fleet's decision step is small, and torch's worker threads stall behind
    # any other busy process (every op then waits a scheduler slice).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        while not done:
            (obs, pos), _, done, info = env.step(shield.act(obs, pos))
            steps.append(pos)
    finally:
        torch.set_num_threads(threads)
    return np.stack(steps), env, shield, info


def _lacam_instead(scenario: Scenario, inst: Instance, emit: Callable[[str], None],
                   note: str) -> GridPlan:
    """LaCAM's plan where the learned planner has no policy to plan with (`note`: why, said
    once, in the summary)."""
    result = lacam_for_fleet(scenario, inst, emit)
    if not result.success:
        raise RuntimeError(f"LaCAM found no plan ({result.status}: {result.message})") from None
    return GridPlan(result.plan, "lacam", True, note)


def lacam_for_fleet(scenario: Scenario, inst: Instance, emit: Callable[[str], None],
                    params: RobotParams | None = None):
    """LaCAM's plan for the fleet: of up to `scenario.plan_candidates` searches (seeds 0, 1,
    ...; each more only while `plan_time_limit_s` is not spent), the plan whose execution bound
    under the scenario's hand-off rule is lowest: LaCAM's seeds differ in how long robots need
    to execute their plans, and a search costs little beside the drive (BENCHMARKS.md, "Robots
    keep the plan's pace"). Seed 0's result where it fails."""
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


def validate_plan_or_partial(inst: Instance, grid_plan: GridPlan) -> None:
    """A solved plan must be valid; a learned policy's unfinished rollout must be valid up to
    where it stopped (it does not end on every goal)."""
    if grid_plan.grid_success:
        validate_plan(inst, grid_plan.plan)
        return
    partial = Instance(inst.map, inst.starts, grid_plan.plan.paths[-1], name=inst.name)
    validate_plan(partial, grid_plan.plan)
