"""The control tick's compiled loops (`sigma.fleet._kernels`) against the array forms they
replace, bit for bit, on the states of real executions (LaCAM's plans with following, robots
moved kinematically at random speeds and headings)."""

import numpy as np
import pytest

from robots.mecanum.params import RobotParams
from sigma.fleet import ActionDependencyGraph, Executor
from sigma.fleet._kernels import leader_gaps
from sigma.fleet._vec import at, dot2
from sigma.fleet.spacing import FOLLOW_CLEAR, FOLLOW_STRAIGHT, FOLLOW_TURN, SpacingRule
from sigma.fleet.tracker import EnvelopeLimits, EnvelopeTracker
from sigma.grid import room_map, sample_instance
from sigma.grid.frames import cell_to_world
from sigma.planners import LaCAMPlanner

CELL, DT = 0.3, 0.02
P = RobotParams.load()
RULE = SpacingRule.for_robot(P, 1.0 / DT)


def reference_gaps(self, lead, xy, yaw, along, vel):
    """For every (follower, leader) entry of `lead` that holds the follower back now: the
    follower, the gap along its path to the leader's footprint, and the leader's speed
    along the line the gap is measured on (`_follow_cap` says how)."""
    rule, ex = self.rule, self.executor
    r, leader, visit, kind = lead.follower, lead.leader, lead.visit, lead.kind
    d, e = lead.line, lead.leader_exit
    # Per robot, its footprint's half-extent along x and along y (margin included).
    c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
    ext = np.column_stack((rule.half_length * c + rule.half_width * s,
                           rule.half_length * s + rule.half_width * c)) + rule.margin
    ad, ae = np.abs(d), np.abs(e)
    ext_fd = dot2(ext[r], ad) + dot2(ext[leader], ad)
    ext_fe = dot2(ext[r], ae) + dot2(ext[leader], ae)
    seg = self.segment[r]
    xr, xl = xy[r], xy[leader]
    # Off the robot's line: measured from the robot once it is on line d, else from cell
    # v - 1's centre (on d), where its path joins the line.
    on_d = seg >= visit - 1
    corner_d = at(ex.centres, r, np.maximum(visit - 1, 0))
    origin_d = np.where(on_d[:, None], xr, corner_d)
    straight = kind == FOLLOW_STRAIGHT
    gone = ~straight & (dot2(xl - origin_d, e) >= ext_fe)
    through = (seg == visit) & (dot2(at(self.dirs, r, visit), d) > 0.999)
    # Along d (every kind; a turning leader until it is off the line): from the robot on
    # line d, else from cell v - 1's centre plus the path there. A leader that came into
    # the cell across d (turning onto d, or off it) may settle back towards the robot
    # along d by its cross-track error: that much more room.
    keep = ((seg < visit) | through) & ~gone
    across_d = dot2(lead.leader_entry, d) < 0.999
    to_d = np.maximum((visit - 1 - seg) * self.cell - along[r], 0.0)
    gap_d = dot2(xl - origin_d, d) - ext_fd + np.where(on_d, 0.0, to_d) \
        - np.where(across_d | ~straight, rule.cross_track, 0.0)
    # Along e (a train round a corner), from the line into the cell on: from cell v's
    # centre plus the path there, or from the robot once it has turned onto e. Before
    # that, the gap along d holds the robot back until the leader is off d, and from then
    # on it is at least a cell along e: no jump where this one starts.
    turn = (kind == FOLLOW_TURN) & on_d & (seg <= visit)
    on_e = seg >= visit
    origin_e = np.where(on_e[:, None], xr, at(ex.centres, r, visit))
    to_e = np.maximum((visit - seg) * self.cell - along[r], 0.0)
    gap_e = dot2(xl - origin_e, e) - ext_fe + np.where(on_e, 0.0, to_e)
    gap_d = np.where(keep, gap_d, np.inf)
    gap_e = np.where(turn, gap_e, np.inf)
    use = keep | turn
    by_d = gap_d <= gap_e
    gap = np.where(by_d, gap_d, gap_e)
    v_lead = dot2(vel[leader], np.where(by_d[:, None], d, e))
    return r[use], gap[use], v_lead[use]


def kernel_gaps(tracker, xy, yaw, along, vel):
    rule, ex = tracker.rule, tracker.executor
    c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
    ext = np.column_stack((rule.half_length * c + rule.half_width * s,
                           rule.half_length * s + rule.half_width * c)) + rule.margin
    return leader_gaps(ex.released, ex.allowed, tracker.segment, along, xy, vel, ext,
                       ex.lead_robot, ex.lead_visit, ex.lead_kind, ex.entry_dirs, ex.lead_exit,
                       ex.lead_entry, ex.centres, tracker.dirs, ex.HELD, tracker.cell,
                       rule.cross_track)


@pytest.mark.parametrize("seed", [0, 1])
def test_leader_gaps_are_the_array_forms_bit_for_bit(seed):
    grid = room_map(24, seed=seed)
    inst = sample_instance(grid, 48, seed=seed)
    plan = LaCAMPlanner(seed=seed).plan(inst, time_limit=5.0).plan
    adg = ActionDependencyGraph.from_paths(plan.paths)
    ex = Executor(adg, grid.shape[0], CELL, follow=True)
    tracker = EnvelopeTracker(ex, EnvelopeLimits.for_robot(P.controller), RULE)
    rng = np.random.default_rng(seed)
    xy = cell_to_world(plan.paths[0], grid.shape[0], CELL).astype(float)
    prev = xy.copy()
    kinds, entries = set(), 0
    for _ in range(3000):
        ex.update(xy)
        if ex.arrived.all():
            break
        yaw = rng.uniform(-np.pi, np.pi, len(xy))
        vel = (xy - prev) / DT
        v = tracker(xy, yaw)  # moves the segments on, as a tick does
        k = tracker.segment
        along = dot2(xy - at(ex.centres, tracker.rows, k), at(tracker.dirs, tracker.rows, k))
        lead = ex.leaders()
        want = reference_gaps(tracker, lead, xy, yaw, along, vel)
        got = kernel_gaps(tracker, xy, yaw, along, vel)
        for w, g in zip(want, got, strict=True):
            np.testing.assert_array_equal(g, w)
        kinds |= set(lead.kind.tolist())
        entries += want[0].size
        prev = xy.copy()
        xy = xy + v * DT * rng.uniform(0.3, 1.0, (len(xy), 1))
    assert entries > 1000
    assert {FOLLOW_STRAIGHT, FOLLOW_TURN, FOLLOW_CLEAR} <= kinds
