"""The braking-envelope tracker: robots flow along their granted cells, never leave them, and
the plan's execution bound holds. Robots are moved kinematically here (the commanded velocity,
through the robot's acceleration limits), at random slowdowns and stops."""

import numpy as np
import pytest

from robots.mecanum.controller import PoseController
from robots.mecanum.params import RobotParams
from sigma.fleet import ActionDependencyGraph, Executor
from sigma.fleet.planning import execution_times
from sigma.fleet.spacing import SpacingRule, footprint_gaps
from sigma.fleet.tracker import CentreTracker, EnvelopeLimits, EnvelopeTracker, hop_seconds
from sigma.grid import room_map, sample_instance
from sigma.grid.frames import cell_to_world, world_to_cell
from sigma.planners import LaCAMPlanner

CELL = 0.3
P = RobotParams.load()
HALF = (P.chassis.length / 2, P.chassis.width / 2)  # yaw stays 0
DT = 0.02


def outside_held(ex: Executor, xy: np.ndarray, height: int) -> list[int]:
    """Robots whose footprint reaches into a cell they do not hold (vectorized over robots:
    a robot holds visits released..allowed, a few cells)."""
    cells, rows = ex.adg.cells, np.arange(len(xy))
    inside = np.ones(len(xy), dtype=bool)
    for sx in (-1, 1):
        for sy in (-1, 1):
            corner = world_to_cell(xy + [sx * (HALF[0] - 1e-6), sy * (HALF[1] - 1e-6)], height)
            found = np.zeros(len(xy), dtype=bool)
            for j in range(6):
                k = np.minimum(ex.released + j, cells.shape[1] - 1)
                found |= (ex.released + j <= ex.allowed) & (cells[rows, k] == corner).all(1)
            inside &= found
    return np.flatnonzero(~inside).tolist()


def exclusive(ex: Executor) -> bool:
    """No cell held by two robots."""
    held = [tuple(c) for cells in ex.held_cells() for c in cells]
    return len(held) == len(set(held))


RULE = SpacingRule.for_robot(P, 1.0 / DT)


def drive(paths, height, tracker_cls=EnvelopeTracker, slow=None, rng=None, ticks=40000,
          check=True, follow=False, stops=None, watch=None):
    """Execute a plan kinematically; returns (seconds, speeds per tick, executor).

    `follow`: following dependencies and the spacing rule (`RULE`); a follower the tracker
    stops hard brakes at the rule's `brake`. `stops` {robot: (tick, ticks)}: that robot
    brakes at the rule's `hardest_brake` from that tick and stays stopped that long (an
    emergency stop). `watch(tick, xy, velocity)` sees every tick's poses."""
    adg = ActionDependencyGraph.from_paths(paths)
    ex = Executor(adg, height, CELL, follow=follow)
    limits = EnvelopeLimits.for_robot(P.controller)
    tracker = tracker_cls(ex, limits, RULE if follow else None) \
        if tracker_cls is EnvelopeTracker else tracker_cls(ex, P.controller)
    ctl = PoseController(P.controller, adg.n_robots)
    xy = cell_to_world(paths[0], height, CELL).astype(float)
    vel = np.zeros_like(xy)
    speeds = []
    drive.arrival = np.full(adg.n_robots, -1)
    for tick in range(ticks):
        ex.update(xy)
        drive.arrival[ex.arrived & (drive.arrival < 0)] = tick
        if ex.arrived.all():
            return tick * DT, np.array(speeds), ex
        v = tracker(xy, np.zeros(len(xy)))
        twist = ctl.track(np.column_stack((xy, np.zeros(len(xy)))), v, 0.0, DT)
        factor = np.ones(len(xy)) if slow is None else slow(tick)
        new = twist[:, :2] * factor[:, None]
        # Hard stops: the tracker's (at the braking the rule counts on) and injected ones (at
        # the hardest any robot brakes); the robot starts again from rest.
        decel = np.where(tracker.emergency, RULE.brake, 0.0)
        for r, (start, length) in (stops or {}).items():
            if start <= tick < start + length:
                decel[r] = RULE.hardest_brake
        hard = decel > 0
        speed = np.linalg.norm(vel, axis=1, keepdims=True)
        slowed = vel * np.maximum(0.0, 1 - decel[:, None] * DT / np.maximum(speed, 1e-12))
        vel = np.where(hard[:, None], slowed, new)
        ctl.twist[hard] = 0.0
        xy = xy + vel * DT
        speeds.append(np.linalg.norm(vel, axis=1))
        if watch is not None:
            watch(tick, xy, vel)
        if check:
            assert outside_held(ex, xy, height) == [], f"tick {tick}: outside held cells"
            if not follow:
                assert exclusive(ex), f"tick {tick}: a cell held by two robots"
    raise AssertionError("deadlock: not everyone arrived")


@pytest.mark.parametrize("seed", range(3))
def test_footprints_stay_inside_held_cells_under_random_slowdowns_and_stops(seed):
    rng = np.random.default_rng(seed)
    inst = sample_instance(room_map(16, seed=seed), 24, seed=seed)
    plan = LaCAMPlanner(seed=seed, rotations=False).plan(inst, time_limit=10).plan
    speed = rng.uniform(0.25, 1.0, inst.n_agents)  # some robots much slower than commanded

    def slow(tick):
        return np.where(rng.random(inst.n_agents) < 0.2, 0.0, speed)

    drive(plan.paths, inst.shape[0], slow=slow)


def train(robots: int, gap: int, length: int = 14) -> tuple[np.ndarray, int]:
    """`robots` in one row, `gap` cells apart, all driving right `length` cells in step."""
    starts = np.array([[0, (robots - 1 - i) * gap] for i in range(robots)])
    paths = np.stack([starts + [0, t] for t in range(length + 1)])
    return paths, 1


def test_a_spaced_train_flows_at_top_speed_and_a_packed_one_goes_robot_by_robot():
    vmax = P.controller.max_linear_speed
    # Three cells apart (0.9 m: more than a footprint's 0.55 m plus braking), every robot
    # reaches top speed and holds it until it brakes for its goal.
    paths, h = train(4, gap=3)
    seconds, speeds, _ = drive(paths, h)
    cruise = speeds[int(1.0 / DT): int((seconds - 1.5) / DT)]
    assert cruise.min() > 0.97 * vmax
    # Packed (one cell apart, as plans put trains), each robot waits for the one ahead to
    # leave its cell: the tail starts a hop per robot later, and no sooner than the bound.
    packed, h = train(4, gap=1)
    adg = ActionDependencyGraph.from_paths(packed)
    move_s, hop_s, _ = execution_times(CELL, P, follow=False)
    bound = adg.makespan_bound(move_s, hop_s)
    assert bound == pytest.approx(14 * move_s + 3 * hop_s)
    t_packed, _, _ = drive(packed, h)
    assert bound < t_packed < 1.15 * bound
    assert t_packed > seconds + 2 * hop_s


def test_the_envelope_is_faster_than_stop_and_go_and_no_faster_than_the_bound():
    inst = sample_instance(room_map(16, seed=3), 24, seed=3)
    plan = LaCAMPlanner(seed=3, rotations=False).plan(inst, time_limit=10).plan
    h = inst.shape[0]
    t_env, _, _ = drive(plan.paths, h, check=False)
    t_centre, _, _ = drive(plan.paths, h, tracker_cls=CentreTracker, check=False)
    bound = ActionDependencyGraph.from_paths(plan.paths).makespan_bound(
        *execution_times(CELL, P, follow=False))
    assert bound < t_env < 0.97 * t_centre


def test_hop_seconds():
    g = P.controller  # 0.4 m/s, 1 m/s^2: 0.25 m from rest takes 0.2 s + 0.625 s
    assert hop_seconds(0.125, g) == pytest.approx(0.25 / 0.4 + 0.4 / 2)
    assert hop_seconds(0.01, g) == pytest.approx(np.sqrt(2 * 0.02 / 1.0))


def dependents(adg: ActionDependencyGraph, robot: int) -> set[int]:
    """Robots with a visit that waits, directly or through others, on one of `robot`'s."""
    n, k_max = adg.cells.shape[:2]
    hit = np.zeros((n, k_max), dtype=bool)
    hit[robot] = True
    valid = np.arange(k_max)[None, :] < adg.lengths[:, None]
    prev = np.maximum(adg.prev_robot, 0)
    nxt = np.minimum(adg.prev_visit + 1, adg.lengths[prev] - 1)
    while True:  # to a fixed point: along each robot's own visits, and across cells
        new = hit.copy()
        new[:, 1:] |= hit[:, :-1]
        new |= (adg.prev_robot >= 0) & hit[prev, np.maximum(nxt, 0)]
        new &= valid
        if np.array_equal(new, hit):
            return set(np.flatnonzero(hit.any(axis=1)).tolist()) - {robot}
        hit = new


def test_a_stopped_robot_delays_only_the_robots_that_depend_on_it():
    inst = sample_instance(room_map(16, seed=5), 16, seed=5)
    plan = LaCAMPlanner(seed=5, rotations=False).plan(inst, time_limit=10).plan
    h = inst.shape[0]
    drive(plan.paths, h, check=False)
    free_run = drive.arrival.copy()
    adg = ActionDependencyGraph.from_paths(plan.paths)
    # The robot most others wait on, stopped for 8 s from t = 1 s.
    robot = max(range(inst.n_agents), key=lambda r: len(dependents(adg, r)))
    waiting = dependents(adg, robot)
    assert 0 < len(waiting) < inst.n_agents - 1

    def stop(tick):
        factor = np.ones(inst.n_agents)
        factor[robot] = 0.0 if 1.0 / DT <= tick < 9.0 / DT else 1.0
        return factor

    drive(plan.paths, h, slow=stop, check=False)
    late = set(np.flatnonzero(drive.arrival > free_run).tolist())
    assert robot in late
    assert late - {robot} <= waiting  # nobody else waits for it
    assert late & waiting  # and some of those who do are late
    for r in set(range(inst.n_agents)) - waiting - {robot}:
        assert drive.arrival[r] == free_run[r]


def footprints_apart(ticks: list) -> float:
    """The smallest footprint gap (m) over the watched ticks' poses."""
    pose = np.array([np.column_stack((xy, np.zeros(len(xy)))) for xy in ticks])
    return float(footprint_gaps(RULE, pose)[0].min())


@pytest.mark.parametrize("seed", range(3))
def test_following_keeps_footprints_apart_and_inside_held_cells_under_slowdowns(seed):
    rng = np.random.default_rng(seed)
    inst = sample_instance(room_map(16, seed=seed), 24, seed=seed)
    plan = LaCAMPlanner(seed=seed, rotations=False).plan(inst, time_limit=10).plan
    speed = rng.uniform(0.25, 1.0, inst.n_agents)
    seen = []

    def slow(tick):
        return np.where(rng.random(inst.n_agents) < 0.2, 0.0, speed)

    drive(plan.paths, inst.shape[0], slow=slow, follow=True,
          watch=lambda tick, xy, vel: seen.append(xy.copy()))
    assert footprints_apart(seen) > -1e-3


def test_a_packed_train_starts_as_one_and_keeps_its_stopping_distance():
    packed, h = train(5, gap=1)
    starts, gaps = {}, []
    u = np.array([1.0, 0.0])

    def watch(tick, xy, vel):
        for r in np.flatnonzero(np.linalg.norm(vel, axis=1) > 1e-6):
            starts.setdefault(int(r), tick)
        # Robot i follows robot i - 1 (the head is robot 0, at the right).
        gap = RULE.gap_along(xy[1:], np.zeros(4), xy[:-1], np.zeros(4), u)
        need = RULE.stopping_distance(vel[1:, 0], vel[:-1, 0])
        gaps.append(gap - need)

    t_follow, _, _ = drive(packed, h, follow=True, watch=watch)
    assert sorted(starts) == list(range(5))
    assert max(starts.values()) <= 1  # all moving within one control period of the head
    assert np.min(gaps) > -1e-6  # never closer than the rule
    t_cell, _, _ = drive(packed, h)
    move_s, hop_s, _ = execution_times(CELL, P, follow=False)
    assert t_follow < t_cell - 2 * hop_s  # the hand-off tail starts a hop per robot later


def test_a_leader_that_stops_as_hard_as_it_can_is_not_hit():
    """A train at speed; its head brakes at the hardest any robot brakes: the followers stop
    behind it (the tracker stops them hard where their planned braking would not do), with
    their footprints apart, and the train goes on once it moves again."""
    packed, h = train(5, gap=1, length=20)
    seen = []
    for when in (1.2, 2.0, 2.6):  # cruising, at different spacings
        seen.clear()
        drive(packed, h, follow=True, stops={0: (round(when / DT), round(1.0 / DT))},
              watch=lambda tick, xy, vel: seen.append(xy.copy()))
        assert footprints_apart(seen) > -1e-6
    # A follower's own stop: the robots behind it stop too.
    drive(packed, h, follow=True, stops={2: (round(2.0 / DT), round(1.0 / DT))},
          watch=lambda tick, xy, vel: seen.append(xy.copy()))
    assert footprints_apart(seen) > -1e-6
