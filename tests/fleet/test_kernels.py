"""The control tick's compiled loops (`sigma.fleet._kernels`) against the array forms they
replace, bit for bit, on the states of real executions (LaCAM's plans with following, robots
moved kinematically at random speeds and headings)."""

import numpy as np
import pytest

from robots.mecanum import kinematics
from robots.mecanum.controller import PoseController, wrap_angle
from robots.mecanum.params import RobotParams
from sigma.fleet import ActionDependencyGraph, Executor
from sigma.fleet._kernels import leader_gaps
from sigma.fleet._vec import at, norm2
from sigma.fleet.executor import ExecutorEvents
from sigma.fleet.safety import Safety, SafetyEvents, SafetyLimits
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
    along the line the gap is measured on (`sigma.fleet._kernels.leader_gaps` says how)."""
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


def execution(seed: int):
    """(map, LaCAM's plan without rotations, as the fleet plans, its dependency graph) of a
    20 x 20 room with 32 robots."""
    grid = room_map(20, seed=seed)
    inst = sample_instance(grid, 32, seed=seed)
    plan = LaCAMPlanner(seed=seed, rotations=False).plan(inst, time_limit=5.0).plan
    return grid, plan, ActionDependencyGraph.from_paths(plan.paths)


def dot2(a, b):
    """Row-wise dot products of (m, 2) arrays, as the array forms wrote them."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]


class ArrayTracker(EnvelopeTracker):
    """The envelope as it was written in numpy before its loops were compiled."""

    def __call__(self, xy, yaw=None):
        lim, ex, rows, cell = self.limits, self.executor, self.rows, self.cell
        allowed = ex.allowed
        centres = ex.centres
        # Short of its goal, a robot may drive `edge` beyond its last granted cell's centre
        # towards the next cell: its footprint then just stays inside (it waits closest).
        more = allowed < ex.last
        slack = np.where(more, self.edge, 0.0)
        for _ in range(2):  # past a segment's end and allowed onto the next one: move on
            k = self.segment
            along = dot2(xy - at(centres, rows, k), at(self.dirs, rows, k))
            onto = (k + 1 < allowed) | ((k + 1 == allowed) & more)
            self.segment = k + ((along >= cell) & onto)
        k = self.segment
        start, u = at(centres, rows, k), at(self.dirs, rows, k)
        rel = xy - start
        along = dot2(rel, u)
        perp = rel - along[:, None] * u
        d_stop = (allowed - k) * cell - along + slack
        j = at(self.next_turn, rows, k)
        ahead = (j < allowed) | ((j == allowed) & more)  # a turn before the stop point
        v_turn = at(self.turn_speed, rows, np.minimum(j, self.turn_speed.shape[1] - 1))
        d_turn = (j - k) * cell - along
        speed = np.minimum(lim.max_speed, np.sqrt(2 * lim.brake * np.maximum(d_stop, 0.0)))
        speed = np.where(ahead, np.minimum(speed, np.sqrt(
            np.square(np.where(ahead, v_turn, 0.0)) + 2 * lim.brake * np.maximum(d_turn, 0.0))),
            speed)
        # Past the stop point (an overshoot of a few mm) a robot stays where it is: backing up
        # would drive it towards the robot following it (`sigma.fleet.spacing`: a leader never
        # moves towards its follower).
        speed = np.maximum(np.minimum(speed, lim.stop_gain * d_stop), 0.0)
        if self.rule is not None:
            speed = np.minimum(speed, self._follow_cap(
                xy, np.zeros(len(xy)) if yaw is None else yaw, along))
        v = speed[:, None] * u - lim.lateral_gain * perp
        norm = norm2(v)[:, None]
        v *= np.minimum(1.0, lim.max_speed / np.maximum(norm, 1e-12))
        self.cross_track = norm2(perp)
        self.stop_points = at(centres, rows, allowed)
        return v

    def _follow_cap(self, xy, yaw, along):
        rule, ex = self.rule, self.executor
        n = len(xy)
        prev, self._prev_xy = self._prev_xy, np.array(xy, dtype=np.float64)
        vel = np.zeros_like(self._prev_xy) if prev is None else \
            (self._prev_xy - prev) / rule.control_period_s
        lead = ex.leaders()
        cap = np.full(n, np.inf)
        self.leader_gap = np.full(n, np.inf)
        self.emergency = np.zeros(n, dtype=bool)
        if lead.follower.size == 0:
            return cap
        r, gap, v_lead = reference_gaps(self, lead, xy, yaw, along, vel)
        if r.size == 0:
            return cap
        first = np.flatnonzero(np.r_[True, r[1:] != r[:-1]])
        who = r[first]
        cap[who] = np.minimum.reduceat(reference_follow_speed(rule, gap, v_lead), first)
        self.leader_gap[who] = np.minimum.reduceat(gap, first)
        exact = np.full(n, np.inf)
        exact[who] = np.minimum.reduceat(reference_follow_speed(rule, gap, v_lead, True), first)
        speed = norm2(vel)
        self.emergency = (speed > exact) & (speed > self.CREEP)
        return cap


class ArrayExecutor(Executor):
    """The executor's releases, grants and arrivals as they were written in numpy."""

    def update(self, xy: np.ndarray, stopped: np.ndarray | None = None) -> ExecutorEvents:
        events = ExecutorEvents([], [], [], [])
        self._release(xy, events)
        self._grant(stopped, events)
        self._arrive(xy, events)
        return events

    def _arrive(self, xy: np.ndarray, events: ExecutorEvents) -> None:
        """Robots granted their goal and standing on it have arrived."""
        at_end = (self.allowed == self.last) & ~self.arrived
        there = norm2(xy - self._goal_xy) < self.arrive_tolerance
        for r in np.flatnonzero(at_end & there):
            events.arrived.append(int(r))
        self.arrived |= at_end & there

    def _release(self, xy: np.ndarray, events: ExecutorEvents) -> None:
        """Release cells whose footprint is clear (never the cell a robot may still be in)."""
        adg, rows = self.adg, self._rows
        for _ in range(2):
            idx = np.minimum(self.released, adg.cells.shape[1] - 1)
            off = np.abs(xy - at(self.centres, rows, idx))
            far = np.maximum(off[:, 0], off[:, 1]) >= self.release_distance
            can = far & (self.released < self.allowed)
            for r in np.flatnonzero(can):
                events.released.append((int(r), int(self.released[r])))
            self.released += can

    def _grant(self, stopped: np.ndarray | None, events: ExecutorEvents) -> None:
        """Grant the next cell where the previous visitors allow it; note who waits for whom."""
        adg, rows = self.adg, self._rows
        # Allow the next cell where the previous visitor of that cell has started to leave it:
        # granted its next cell on a following dependency, its footprint out of the cell on a
        # hand-off. Rounds until nothing changes, so that straight runs open up ahead of a
        # moving robot and a whole train starts in the tick its head does.
        blocked_by = np.full(rows.size, -1, dtype=np.int64)
        k_last = adg.cells.shape[1] - 1
        # Only robots that may take a cell now: short of their goal, not stopped, and holding
        # fewer than the cells they look ahead to (a robot looks ahead at most two cells beyond
        # the one it is leaving).
        cand = (self.allowed < self.last) & (self.allowed - self.released < 2)
        if stopped is not None:
            cand &= ~stopped
        sub = np.flatnonzero(cand)
        for _ in range(rows.size + 2):
            if sub.size == 0:
                break
            nxt = np.minimum(self.allowed[sub] + 1, k_last)
            # Every earlier visitor still in the cell has started to leave it, on a following
            # relation with this robot, or has left it; one further back than DEPTH must have.
            er = at(self._earlier_robot_t, sub, nxt)  # (m, DEPTH + 1)
            ev = at(self._earlier_visit_t, sub, nxt)
            erc = np.maximum(er, 0)
            gone = (self.released[erc] > ev) | (at(self._earlier_follow_t, sub, nxt) &
                                                (self.allowed[erc] > ev))
            free = ((er < 0) | gone).all(axis=1)
            pr = er[:, 0]
            blocked_by[sub] = np.where(~free & (blocked_by[sub] < 0), pr, blocked_by[sub])
            go = sub[free]
            if go.size == 0:
                break
            for r in go:
                events.allowed.append((int(r), int(self.allowed[r] + 1)))
            self.allowed[go] += 1
            blocked_by[go] = -1
            # Whoever may take a cell now, again: one granted this round may free another.
            sub = sub[(self.allowed[sub] < self.last[sub]) &
                      (self.allowed[sub] - self.released[sub] < 2)]
        newly_waiting = (blocked_by >= 0) & (self.waiting_on != blocked_by)
        for r in np.flatnonzero(newly_waiting):
            events.waiting.append((int(r), int(self.allowed[r] + 1), int(blocked_by[r])))
        self.waiting_on = blocked_by


def reference_follow_speed(rule, gap, v_leader, exact=False):
    """The spacing rule's follow speed as it was written in numpy."""
    rho, a, b = rule.reaction_s + (0.0 if exact else rule.planning_slack_s), rule.accel, \
        rule.brake
    room = gap - (0.0 if exact else rule.standstill_gap) \
        + np.square(np.maximum(v_leader, 0.0)) / (2 * rule.hardest_brake)
    w = b * (-rho + np.sqrt(rho * rho + 2 * np.maximum(room + 0.5 * a * rho * rho, 0.0) / b))
    return np.maximum(w - a * rho, 0.0)


def test_the_rules_follow_speed_is_its_array_form_bit_for_bit():
    rng = np.random.default_rng(3)
    gap = rng.uniform(-0.05, 1.0, 100_000)
    v_leader = rng.uniform(-0.2, 0.6, 100_000)
    for exact in (False, True):
        np.testing.assert_array_equal(RULE.follow_speed(gap, v_leader, exact),
                                      reference_follow_speed(RULE, gap, v_leader, exact))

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
    grid, plan, adg = execution(seed)
    ex = Executor(adg, grid.shape[0], CELL, follow=True)
    tracker = EnvelopeTracker(ex, EnvelopeLimits.for_robot(P.controller), RULE)
    rng = np.random.default_rng(seed)
    xy = cell_to_world(plan.paths[0], grid.shape[0], CELL).astype(float)
    prev = xy.copy()
    kinds, entries = set(), 0
    for _ in range(8000):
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


@pytest.mark.parametrize("seed", [0, 1])
def test_the_envelope_is_the_array_form_bit_for_bit(seed):
    grid, plan, adg = execution(seed)
    limits = EnvelopeLimits.for_robot(P.controller)
    ex = Executor(adg, grid.shape[0], CELL, follow=True)
    compiled, array = EnvelopeTracker(ex, limits, RULE), ArrayTracker(ex, limits, RULE)
    rng = np.random.default_rng(seed)
    xy = cell_to_world(plan.paths[0], grid.shape[0], CELL).astype(float)
    moved = 0
    for _ in range(8000):
        ex.update(xy)
        if ex.arrived.all():
            break
        yaw = rng.uniform(-np.pi, np.pi, len(xy))
        v = array(xy, yaw)
        np.testing.assert_array_equal(compiled(xy, yaw), v)
        for name in ("segment", "cross_track", "stop_points", "leader_gap", "emergency"):
            np.testing.assert_array_equal(getattr(compiled, name), getattr(array, name))
        moved += int((norm2(v) > 0).sum())
        xy = xy + v * DT * rng.uniform(0.3, 1.0, (len(xy), 1)) \
            + rng.normal(0.0, 0.002, xy.shape)  # off the centre lines too
    assert ex.arrived.all() and moved > 5_000


@pytest.mark.parametrize(("seed", "follow"), [(0, True), (1, False), (2, True)])
def test_releases_and_grants_are_the_array_forms(seed, follow):
    grid, plan, adg = execution(seed)
    compiled = Executor(adg, grid.shape[0], CELL, follow=follow)
    array = ArrayExecutor(adg, grid.shape[0], CELL, follow=follow)
    tracker = EnvelopeTracker(array, EnvelopeLimits.for_robot(P.controller),
                              RULE if follow else None)
    rng = np.random.default_rng(seed)
    xy = cell_to_world(plan.paths[0], grid.shape[0], CELL).astype(float)
    waits = grants = 0
    for _ in range(8000):
        stopped = rng.random(len(xy)) < 0.05
        want, got = array.update(xy, stopped), compiled.update(xy, stopped)
        assert got == want
        for name in ("allowed", "released", "waiting_on", "arrived"):
            np.testing.assert_array_equal(getattr(compiled, name), getattr(array, name))
        waits += len(want.waiting)
        grants += len(want.allowed)
        if array.arrived.all():
            break
        xy = xy + tracker(xy) * DT * rng.uniform(0.3, 1.0, (len(xy), 1))
    assert array.arrived.all() and waits > 20 and grants >= adg.lengths.sum() - len(xy)


class ArraySafety(Safety):
    """The safety layer's watchdog and limits as they were written in numpy."""

    def check(self, now, xyyaw, stamp, valid):
        lim = self.limits
        stale = ~np.asarray(valid, dtype=bool) | (now - np.asarray(stamp) > lim.stale_after_s)
        events = SafetyEvents(stale=np.flatnonzero(stale & ~self.stale).tolist(),
                              recovered=np.flatnonzero(~stale & self.stale).tolist())
        self.stale_since = np.where(stale & ~self.stale, now, self.stale_since)
        self.stale_since = np.where(stale, self.stale_since, np.nan)
        self.stale = stale
        if lim.geofence is not None:
            x0, y0, x1, y1 = lim.geofence
            x, y = xyyaw[:, 0], xyyaw[:, 1]
            out = ~stale & ((x < x0) | (x > x1) | (y < y0) | (y > y1))
            if out.any():
                r = int(np.flatnonzero(out)[0])
                self.estop(f"geofence: robot {r} at ({x[r]:.2f}, {y[r]:.2f}) m is outside "
                           f"[{x0:.2f}, {x1:.2f}] x [{y0:.2f}, {y1:.2f}]")
        events.estop, self._pending_estop = self._pending_estop, ""
        return events

    def limit(self, twists, dt, immediate=None):
        """The commands that may go out this tick; robots of the (n,) mask `immediate` (an
        injected hard stop) get zero at once."""
        lim = self.limits
        out = np.array(twists, dtype=np.float64).reshape(self.n, 3)
        out[~np.isfinite(out).all(axis=1)] = 0.0
        speed = np.linalg.norm(out[:, :2], axis=1)
        scale = np.minimum(1.0, lim.max_speed / np.maximum(speed, 1e-12))
        out[:, :2] *= scale[:, None]
        out[:, 2] = np.clip(out[:, 2], -lim.max_yaw_rate, lim.max_yaw_rate)
        step = np.array([lim.max_accel, lim.max_accel, lim.max_yaw_accel]) * dt
        delta = np.clip(out - self._last, -step, step)
        # Each axis's acceleration step can carry a turning robot's speed past the limit (by up
        # to 1 %): shorten the step until it is inside. The last command is (every output is),
        # so both limits hold.
        delta[:, :2] *= _inside_disc_reference(self._last[:, :2], delta[:, :2], lim.max_speed)[:, None]
        out = self._last + delta
        out[self.stale] = 0.0  # stops are immediate
        if immediate is not None:
            out[np.asarray(immediate, dtype=bool)] = 0.0
        if self.estopped:
            out[:] = 0.0
        self._last = out
        return out



def _inside_disc_reference(start: np.ndarray, step: np.ndarray, radius: float) -> np.ndarray:
    """(n,) the largest share a in [0, 1] of each `step` (n, 2) that keeps start + a step
    within `radius` of the origin, for starts within it."""
    end = start + step
    outside = (end * end).sum(axis=1) > radius**2
    if not outside.any():  # the usual tick
        return np.ones(len(step))
    a = (step * step).sum(axis=1)
    b = 2.0 * (start * step).sum(axis=1)
    c = np.minimum((start * start).sum(axis=1) - radius**2, 0.0)
    root = (-b + np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))) / np.maximum(2.0 * a, 1e-300)
    return np.where(outside, np.clip(root, 0.0, 1.0), 1.0)


class ArrayController(PoseController):
    """The pose controller's tracking as it was written in numpy."""

    def track(self, poses, velocity, yaw, dt):
        """Follow (n, 2) world velocities while turning to heading `yaw` -> (n, 3) body
        twists, within the same speed and acceleration limits."""
        g = self.gains
        v = np.asarray(velocity, dtype=np.float64)
        speed = np.linalg.norm(v, axis=1, keepdims=True)
        v = v * np.minimum(1.0, g.max_linear_speed / np.maximum(speed, 1e-12))
        wz = np.clip(g.heading_gain * wrap_angle(yaw - poses[:, 2]),
                     -g.max_angular_speed, g.max_angular_speed)
        wanted = kinematics.world_to_body(np.column_stack((v, wz)), poses[:, 2])
        # Acceleration limits, in the body frame: linear as a vector, angular on its own.
        dv = wanted[:, :2] - self.twist[:, :2]
        dv_norm = np.linalg.norm(dv, axis=1, keepdims=True)
        dv = dv * np.minimum(1.0, g.max_linear_acceleration * dt / np.maximum(dv_norm, 1e-12))
        dw = np.clip(wanted[:, 2] - self.twist[:, 2], -g.max_angular_acceleration * dt,
                     g.max_angular_acceleration * dt)
        self.twist = np.column_stack((self.twist[:, :2] + dv, self.twist[:, 2] + dw))
        return self.twist.copy()


def test_the_safety_limits_are_the_array_forms_bit_for_bit():
    rng = np.random.default_rng(0)
    n = 64
    limits = SafetyLimits(max_speed=0.4, max_yaw_rate=2.0, max_accel=1.5, max_yaw_accel=8.0)
    compiled, array = Safety(limits, n), ArraySafety(limits, n)
    shortened = 0
    for tick in range(3000):
        # wild commands: turning at the speed limit, reversals, spikes, NaN and inf
        # half the robots turn steadily at the speed limit (where the per-axis steps leave
        # its disc), half get random headings and speeds
        turning = np.linspace(0.08, 0.1, n) * max(tick % 300 - 30, 0)  # after a straight run
        heading = np.where(np.arange(n) < n // 2, turning, rng.uniform(-np.pi, np.pi, n))
        speed = np.where(np.arange(n) < n // 2, 0.4, rng.choice([0.0, 0.39, 0.41, 2.0], n))
        twists = np.column_stack((speed * np.cos(heading), speed * np.sin(heading),
                                  rng.normal(0.0, 3.0, n)))
        twists[rng.random(n) < 0.01] = np.nan
        twists[rng.random(n) < 0.01, 1] = np.inf
        stale = rng.random(n) < 0.02
        compiled.stale, array.stale = stale.copy(), stale.copy()
        immediate = rng.random(n) < 0.02 if tick % 3 == 0 else None
        dt = 0.02 if tick % 11 else 0.05
        last = array._last[:, :2].copy()
        want = array.limit(twists, dt, immediate)
        got = compiled.limit(twists, dt, immediate)
        np.testing.assert_array_equal(got, want, err_msg=f"tick {tick}")
        # where the per-axis steps alone would have left the speed limit's disc
        wanted = np.nan_to_num(twists[:, :2], nan=0.0, posinf=0.0)
        norm = np.linalg.norm(wanted, axis=1, keepdims=True)
        wanted = wanted * np.minimum(1.0, limits.max_speed / np.maximum(norm, 1e-12))
        step = np.clip(wanted - last, -limits.max_accel * dt, limits.max_accel * dt)
        shortened += int((((last + step) ** 2).sum(1) > limits.max_speed**2 + 1e-9).sum())
    assert shortened > 100  # the disc's root was taken, often
    compiled.estop("test")
    array.estop("test")
    np.testing.assert_array_equal(compiled.limit(twists, 0.02), array.limit(twists, 0.02))
    assert not compiled._last.any()


@pytest.mark.parametrize("fence", [None, (0.5, 0.5, 9.5, 9.5)])
def test_the_watchdog_is_the_array_form(fence):
    rng = np.random.default_rng(5)
    n = 40
    limits = SafetyLimits(geofence=fence)
    compiled, array = Safety(limits, n), ArraySafety(limits, n)
    changes = escapes = 0
    for tick in range(600):
        now = tick * 0.02
        xyyaw = np.column_stack((rng.uniform(0.0, 10.0, (n, 2)), rng.uniform(-3, 3, n)))
        if tick % 97 == 0:
            xyyaw[rng.integers(n)] = (10.2, 5.0, 0.0)  # outside the fence
        xyyaw[rng.random(n) < 0.01, 0] = np.nan
        stamp = now - rng.choice([0.0, 0.05, 0.15], n, p=[0.9, 0.07, 0.03])
        valid = rng.random(n) > 0.02
        want = array.check(now, xyyaw, stamp, valid)
        got = compiled.check(now, xyyaw, stamp, valid)
        assert got == want, f"tick {tick}"
        np.testing.assert_array_equal(compiled.stale, array.stale)
        np.testing.assert_array_equal(compiled.stale_since, array.stale_since)
        assert (compiled.estopped, compiled.estop_reason) == (array.estopped, array.estop_reason)
        changes += len(want.stale) + len(want.recovered)
        escapes += bool(want.estop)
    assert changes > 100 and escapes == (fence is not None)


def test_the_pose_controller_takes_one_heading_or_one_per_robot():
    ctl = PoseController(P.controller, 3)
    poses, velocity = np.zeros((3, 3)), np.full((3, 2), 0.1)
    np.testing.assert_array_equal(ctl.track(poses, velocity, 0.5, DT),
                                  PoseController(P.controller, 3).track(
                                      poses, velocity, np.full(3, 0.5), DT))
    with pytest.raises(ValueError, match="yaw: expected one heading or 3, got 2"):
        ctl.track(poses, velocity, np.zeros(2), DT)


def test_the_pose_controller_is_the_array_form_bit_for_bit():
    rng = np.random.default_rng(1)
    n = 48
    compiled, array = PoseController(P.controller, n), ArrayController(P.controller, n)
    poses = np.column_stack((rng.uniform(0, 10, (n, 2)), rng.uniform(-4, 4, n)))
    for tick in range(2000):
        velocity = rng.normal(0.0, 0.4, (n, 2)) * (tick % 5 != 0)
        yaw = 0.0 if tick % 2 else rng.uniform(-np.pi, np.pi, n)
        dt = 0.02 if tick % 13 else 0.004
        want = array.track(poses, velocity, yaw, dt)
        got = compiled.track(poses, velocity, yaw, dt)
        np.testing.assert_array_equal(got, want, err_msg=f"tick {tick}")
        np.testing.assert_array_equal(compiled.twist, array.twist)
        poses = poses + np.column_stack((rng.normal(0, 0.01, (n, 2)), rng.normal(0, 0.05, n)))
    assert np.abs(want).max() > 0.1
