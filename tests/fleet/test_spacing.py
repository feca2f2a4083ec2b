"""The fleet's safety rule (`sigma.fleet.spacing`): its distances, which dependencies follow,
and the review's check of it on a log built to keep or break it."""

import numpy as np
import pytest

from robots.mecanum.params import RobotParams
from sigma.fleet.executor import ActionDependencyGraph
from sigma.fleet.review import RunLog, spacing_checks
from sigma.fleet.spacing import (
    FOLLOW_CLEAR,
    FOLLOW_STRAIGHT,
    FOLLOW_TURN,
    SpacingRule,
    footprint_gaps,
    world_direction,
)

P = RobotParams.load()
RULE = SpacingRule.for_robot(P, 50.0)


def test_the_rule_comes_from_the_robot():
    c = P.controller
    assert RULE.half_length == P.chassis.length / 2 and RULE.half_width == P.chassis.width / 2
    assert RULE.brake == c.emergency_braking and RULE.hardest_brake == c.hardest_braking
    assert RULE.reaction_s == pytest.approx(0.02)
    assert SpacingRule.for_robot(P, 50.0, pose_latency_s=0.03).reaction_s == pytest.approx(0.05)
    assert SpacingRule.from_metadata(RULE.to_metadata()) == RULE


def test_stopping_distance_is_the_rss_longitudinal_distance():
    rho, a, b, bmax = RULE.reaction_s, RULE.accel, RULE.brake, RULE.hardest_brake
    v, vl = 0.4, 0.3
    want = v * rho + a * rho ** 2 / 2 + (v + a * rho) ** 2 / (2 * b) - vl ** 2 / (2 * bmax)
    assert RULE.stopping_distance(np.array(v), np.array(vl)) == pytest.approx(want)
    # A leader moving away at any speed never makes it negative; one coming back gets no
    # credit.
    assert RULE.stopping_distance(np.array(0.0), np.array(5.0)) == 0.0
    assert RULE.stopping_distance(np.array(v), np.array(-vl)) == pytest.approx(
        RULE.stopping_distance(np.array(v), np.array(0.0)))


def test_follow_speed_inverts_the_stopping_distance():
    gaps = np.linspace(0.0, 0.5, 51)
    for vl in (0.0, 0.4):
        v = RULE.follow_speed(gaps, np.full_like(gaps, vl), exact=True)
        need = RULE.stopping_distance(v, np.full_like(gaps, vl))
        inside = v > 0
        assert np.allclose(need[inside], gaps[inside], atol=1e-9)
        slack = RULE.follow_speed(gaps, np.full_like(gaps, vl))
        assert np.all(slack <= v + 1e-12)  # the tracker drives inside the rule
    assert RULE.follow_speed(np.array(-0.01), np.array(0.0), exact=True) == 0.0


def test_bad_rules_are_refused_by_name():
    with pytest.raises(ValueError, match="spacing.margin = -0.01"):
        SpacingRule(0.1, 0.1, margin=-0.01)
    with pytest.raises(ValueError, match="spacing.brake = 0"):
        SpacingRule(0.1, 0.1, brake=0.0)
    with pytest.raises(ValueError, match="spacing record does not describe a rule"):
        SpacingRule.from_metadata({"margin": "not json"})


def kinds(paths) -> np.ndarray:
    adg = ActionDependencyGraph.from_paths(np.array(paths).transpose(1, 0, 2))
    return adg.follows, adg


def test_which_dependencies_follow():
    # A train (both along row 0), then robot 1 comes round a corner after robot 0.
    train = [[(0, 1), (0, 2), (0, 3)], [(0, 0), (0, 1), (0, 2)]]
    follows, adg = kinds(train)
    assert adg.prev_robot[1, 1] == 0 and follows[1, 1] == FOLLOW_STRAIGHT
    corner = [[(0, 1), (1, 1), (2, 1), (2, 1)], [(0, 0), (0, 0), (0, 1), (1, 1)]]
    follows, adg = kinds(corner)
    assert follows[1, 1] == FOLLOW_TURN  # into (0, 1) along +x, the leader turned down
    # Robot 1 goes straight on where robot 0 turned off: it waits until robot 0 is off its
    # line.
    clear = [[(0, 1), (1, 1), (1, 1), (1, 1)], [(0, 0), (0, 0), (0, 1), (0, 2)]]
    follows, _ = kinds(clear)
    assert follows[1, 1] == FOLLOW_CLEAR
    # Head-on: robot 0 came towards robot 1 and turned off: a whole-cell hand-off.
    head_on = [[(0, 2), (0, 1), (1, 1), (1, 1)], [(0, 0), (0, 0), (0, 0), (0, 1)]]
    follows, adg = kinds(head_on)
    assert adg.prev_robot[1, 1] == 0 and follows[1, 1] == 0
    # A leader reversing in the cell: a hand-off.
    back = [[(0, 1), (0, 2), (0, 1), (1, 1), (1, 1)],
            [(0, 0), (0, 0), (0, 0), (0, 0), (0, 1)]]
    follows, adg = kinds(back)
    k = int(np.flatnonzero((adg.cells[1] == (0, 1)).all(axis=1))[0])
    assert follows[1, k] == 0


def test_world_direction():
    assert world_direction(np.array([0, 1])).tolist() == [1.0, 0.0]  # a column right: +x
    assert world_direction(np.array([1, 0])).tolist() == [0.0, -1.0]  # a row down: -y
    assert world_direction(np.array([0, 0])).tolist() == [0.0, 0.0]


def test_footprint_gaps_find_the_closest_pair_in_every_frame():
    rng = np.random.default_rng(0)
    pose = np.zeros((3, 40, 3))
    pose[..., :2] = rng.uniform(0, 6, (3, 40, 2))
    gaps, pairs = footprint_gaps(RULE, pose)
    for f in range(3):  # brute force: every pair
        best = np.inf
        for i in range(40):
            for j in range(i + 1, 40):
                dx, dy = np.abs(pose[f, j, :2] - pose[f, i, :2])
                sep = max(dx - 2 * (RULE.half_length + RULE.margin),
                          dy - 2 * (RULE.half_width + RULE.margin))
                if np.hypot(dx, dy) < 0.45:
                    best = min(best, sep)
        assert gaps[f] == pytest.approx(best)
    # Two robots side by side, 1 cm between the chassis: the margins meet.
    side = np.array([[[0.0, 0.0, 0.0], [0.0, 0.21, 0.0]]])
    assert footprint_gaps(RULE, side)[0][0] == pytest.approx(0.21 - 0.2 - 2 * RULE.margin)


def synthetic_train_log(spacing: float, speed: float = 0.4) -> RunLog:
    """Two robots along row 0 of a 1 x 12 corridor, robot 1 `spacing` m behind robot 0, both
    at `speed`, with the executor's events as a following run writes them."""
    cell, k = 0.3, 8
    paths = [[(0, 2 + t) for t in range(k + 1)], [(0, 1 + t) for t in range(k + 1)]]
    times = np.arange(0.0, k * cell / speed, 0.04)
    x0 = 2 * cell + speed * times
    events = []
    for r, start in ((0, 2), (1, 1)):
        for v in range(1, k + 1):
            events.append({"t": 0.0 if v <= 2 else (v - 2) * cell / speed, "kind": "allowed",
                           "robot": r, "visit": v, "row": 0, "col": start + v})
            x = x0 - (spacing if r else 0.0)
            gone = np.flatnonzero(x >= (start + v - 1) * cell + 0.275)
            if gone.size:
                events.append({"t": float(times[gone[0]]), "kind": "released", "robot": r,
                               "visit": v - 1, "row": 0, "col": start + v - 1})
    events.sort(key=lambda e: e["t"])
    states = [(float(t), [{"x": float(x), "y": 0.0, "yaw": 0.0},
                          {"x": float(x - spacing), "y": 0.0, "yaw": 0.0}])
              for t, x in zip(times, x0, strict=True)]
    return RunLog(plan={"paths": paths, "planner": "test", "grid_success": True,
                        "makespan_steps": k},
                  grid=np.zeros((1, 12), dtype=np.uint8), states=states, events=events,
                  metadata={"scenario": {"cell_size": "0.3"}})


def test_the_review_checks_a_followers_stopping_distance():
    need = float(RULE.stopping_distance(np.array(0.4), np.array(0.4)))
    footprint = 2 * (RULE.half_length + RULE.margin)
    ok = {c.name: c for c in spacing_checks(synthetic_train_log(footprint + need + 0.005),
                                            RULE, "follow")}
    assert all(c.held for c in ok.values()), ok
    assert ok["followers keep their stopping distance"].value == pytest.approx(0.005, abs=1e-3)
    # 5 mm closer than the rule: footprints apart, the stopping distance broken.
    close = {c.name: c for c in spacing_checks(synthetic_train_log(footprint + need - 0.005),
                                               RULE, "follow")}
    assert close["footprints apart"].held
    follower = close["followers keep their stopping distance"]
    assert not follower.held and follower.count > 10
    assert follower.value == pytest.approx(-0.005, abs=1e-3)
    assert "robot 1 behind robot 0" in follower.worst
    # Let in before the leader had been granted its next cell: the order check breaks.
    log = synthetic_train_log(footprint + need + 0.005)
    for e in log.events:
        if e["kind"] == "allowed" and e["robot"] == 0 and e["visit"] == 4:
            e["t"] += 5.0
    order = {c.name: c for c in spacing_checks(log, RULE, "follow")}["order at every cell"]
    assert not order.held and "robot 1 into cell (0, 5) before robot 0" in order.worst
