"""Cell tracking inside a braking envelope: robots drive along their planned cells as fast as
they can while always able to stop inside the cells the executor has granted them.

A robot's path is the polyline through the centres of its cells (`ActionDependencyGraph`).
Its stop point is the furthest its footprint stays inside its granted cells: `edge` (2.5 cm)
beyond its last granted cell's centre towards the next cell, or its goal's centre. Its speed
along the path is the largest from which it can still stop there, braking at `brake` m/s^2,
and still slow to the speed a turn allows at the next turn it is granted through:

    v = min(v_max, sqrt(2 b d_stop), sqrt(v_turn^2 + 2 b d_turn))

so a robot whose next cells are granted before it reaches its braking point never slows down,
and one whose next cell is not granted waits as close to it as its footprint allows: it never
leaves the cells it holds (cell exclusivity is the executor's; the envelope keeps the robot
inside it, and the review checks every recorded footprint). A turn of 90 degrees is taken at
`turn_speed`, a reversal at rest. Sideways, a proportional term holds the robot on its
segment's centre line.

A robot that shares a cell with the robot ahead of it on its line (a following dependency,
`Executor.leaders`) also keeps its stopping distance behind that robot (`sigma.fleet.spacing`,
rule 3): its speed is capped by `SpacingRule.follow_speed` of the footprint gap and the
leader's measured speed, so its stop point is the leader's rear less the safe distance, moved
continuously as the leader moves, and a train moves as one.

The stop-and-go tracker it replaced (`CentreTracker`: drive to the furthest granted cell of
the straight run with a proportional controller, which slows down on approach) is kept for
side-by-side benchmarks (`benchmarks/bench_fleet.py --scaling`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from robots.mecanum.params import Controller

from ._kernels import envelope_tick
from .executor import Executor
from .spacing import SpacingRule


@dataclass(frozen=True)
class EnvelopeLimits:
    max_speed: float
    """m/s along the path."""
    brake: float
    """m/s^2 the envelope assumes for braking: a share of the robot's acceleration limit, so
    that the rate limiter can always deliver it."""
    turn_speed: float = 0.15
    """m/s through a 90-degree turn: slow enough that the robot's footprint stays in the turn's
    cells while its velocity swings round at the acceleration limit (measured: the footprint
    stays inside the held cells, tests/fleet/test_tracker.py)."""
    stop_gain: float = 8.0
    """1/s: the last centimetres to a stop point are closed proportionally (the square-root
    profile alone would chatter at the stop point)."""
    lateral_gain: float = 4.0
    """1/s, sideways correction towards the segment's centre line."""

    BRAKE_SHARE = 0.7
    """Share of the acceleration limit a simulated robot's envelope plans its braking with."""

    @classmethod
    def for_robot(cls, gains: Controller, brake_share: float = BRAKE_SHARE) -> EnvelopeLimits:
        return cls(max_speed=gains.max_linear_speed,
                   brake=brake_share * gains.max_linear_acceleration)


class EnvelopeTracker:
    """World velocities (n, 2) for the robots of an executor, from their measured positions.

    Each robot tracks which segment of its path it is on (from its k-th cell's centre to the
    next one); it moves on to the next segment once past the segment's end and allowed onto it
    (granted its end, or short of its goal: the edge of its last granted cell)."""

    CREEP = 0.01
    """m/s below which a follower is not stopped hard: its planned braking stops it within a
    tick and 0.1 mm, as the hard stop would."""

    def __init__(self, executor: Executor, limits: EnvelopeLimits,
                 rule: SpacingRule | None = None) -> None:
        if executor.follow and rule is None:
            raise ValueError("an executor with following dependencies needs the tracker to "
                             "keep the spacing rule: pass rule=")
        self.executor = executor
        self.limits = limits
        self.rule = rule
        # Without a rule, terms of the same types (the compiled call is typed, never uses them)
        self._terms = rule.follow_terms() if rule is not None else (1.0,) * 7
        self._exact_terms = rule.follow_terms(exact=True) if rule is not None else (1.0,) * 7
        self._prev_xy: np.ndarray | None = None
        n_robots = executor.adg.n_robots
        self._no_yaw = np.zeros(n_robots)
        self._rule_terms = (rule.control_period_s, rule.half_length, rule.half_width,
                            rule.margin, executor.HELD, rule.cross_track, self.CREEP) \
            if rule is not None else (1.0, 0.0, 0.0, 0.0, executor.HELD, 0.0, self.CREEP)
        """`envelope_tick`'s last arguments: the rule's constants, the executor's HELD."""
        self.leader_gap = np.full(executor.adg.n_robots, np.inf)
        """(n,) m footprint gap to the leader each robot follows (inf: none), last call."""
        self.emergency = np.zeros(executor.adg.n_robots, dtype=bool)
        """(n,) robots that must stop as hard as they can now (last call): they go faster than
        the rule allows behind their leader (`SpacingRule.follow_speed(exact=True)`: a leader
        that stopped hard); the rule counts on their emergency braking (`SpacingRule.brake`)."""
        adg = executor.adg
        n, k_max = adg.cells.shape[:2]
        self.cell = executor.cell_size
        self.rows = np.arange(n)
        self.segment = np.zeros(n, dtype=np.int64)
        centres = executor.centres
        self.dirs = np.zeros((n, k_max, 2))
        step = centres[:, 1:] - centres[:, :-1]
        self.dirs[:, :-1] = step / np.maximum(np.linalg.norm(step, axis=2, keepdims=True), 1e-12)
        # Turn speed at each cell (where the direction changes), +inf where it does not:
        # a 90-degree turn at turn_speed, a reversal at rest.
        cos_turn = np.ones((n, k_max))
        cos_turn[:, 1:] = (self.dirs[:, :-1] * self.dirs[:, 1:]).sum(axis=2)
        inner = (np.arange(k_max)[None, :] >= 1) & \
                (np.arange(k_max)[None, :] < adg.lengths[:, None] - 1)
        turn = inner & (cos_turn < 0.999)
        self.turn_speed = np.where(turn, np.where(cos_turn < -0.5, 0.0, limits.turn_speed),
                                   np.inf)
        # next_turn[r, k]: the first turn cell after k (k_max where none).
        nxt = np.full((n, k_max + 1), k_max, dtype=np.int64)
        for k in range(k_max - 1, -1, -1):  # once per plan, over the path's length
            nxt[:, k] = np.where(turn[:, k], k, nxt[:, k + 1])
        self.next_turn = np.ascontiguousarray(nxt[:, 1:])
        self.edge = max(0.0, self.cell / 2 - executor.release_distance + self.cell / 2)
        """m a robot may go beyond its last granted cell's centre with its footprint inside it:
        half a cell less the footprint's half (`FOOTPRINT_HALF`, which has a 1 cm margin)."""
        self.cross_track = np.zeros(n)
        """(n,) m from the current segment's centre line, at the last call."""
        self.stop_points = centres[:, 0].copy()
        """(n, 2) the centre of each robot's last granted cell: where it would stop."""

    def __call__(self, xy: np.ndarray, yaw: np.ndarray | None = None) -> np.ndarray:
        """World velocities (n, 2) for measured positions `xy` (n, 2) and headings `yaw`.

        Along its segment a robot goes no faster than it can brake at `limits.brake` to its
        stop point (its last granted cell's centre; short of its goal, `edge` beyond it towards
        the next cell, where its footprint just stays inside: it waits closest) and to the
        turn speed of the next turn before it, and steers back onto the segment's centre line.
        Past the stop point (an overshoot of a few mm) it stays where it is: backing up would
        drive it towards the robot following it (`sigma.fleet.spacing`: a leader never moves
        towards its follower). With a rule, no faster than the rule allows behind the robots it
        follows (the gaps: `sigma.fleet._kernels.leader_gaps`). One compiled call
        (`sigma.fleet._kernels.envelope_tick`)."""
        lim, ex, rule = self.limits, self.executor, self.rule
        xy = np.ascontiguousarray(xy, dtype=np.float64)
        follow = rule is not None
        moved = follow and self._prev_xy is not None
        yaw = self._no_yaw if yaw is None else np.ascontiguousarray(yaw, dtype=np.float64)
        v, self.cross_track, self.stop_points, leader_gap, emergency = envelope_tick(
            xy, yaw, self._prev_xy if moved else xy,
            ex.released, ex.allowed, ex.last, self.segment, ex.centres, self.dirs,
            self.next_turn, self.turn_speed, ex.lead_robot, ex.lead_visit, ex.lead_kind,
            ex.entry_dirs, ex.lead_exit, ex.lead_entry, self._terms, self._exact_terms,
            self.cell, self.edge, lim.max_speed, lim.brake, lim.stop_gain, lim.lateral_gain,
            follow, moved, *self._rule_terms)
        if follow:
            self._prev_xy = xy.copy()
            self.leader_gap, self.emergency = leader_gap, emergency
        return v


class CentreTracker:
    """The stop-and-go tracker before the envelope: the target is the furthest granted cell
    of the straight run the robot is on (`Executor.targets`), reached by proportional control
    that slows down on approach. Kept to benchmark against."""

    def __init__(self, executor: Executor, gains: Controller) -> None:
        self.executor = executor
        self.gains = gains
        n = executor.adg.n_robots
        self.rows = np.arange(n)
        self.cross_track = np.zeros(n)
        self.stop_points = executor.centres[:, 0].copy()
        self.emergency = np.zeros(n, dtype=bool)
        """Never set: this tracker keeps whole-cell hand-offs, nobody follows."""

    def __call__(self, xy: np.ndarray, yaw: np.ndarray | None = None) -> np.ndarray:
        ex, g, rows = self.executor, self.gains, self.rows
        targets = ex.targets()
        v = g.position_gain * (targets - xy)
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        v *= np.minimum(1.0, g.max_linear_speed / np.maximum(norm, 1e-12))
        a = ex.centres[rows, ex.released]
        ab = targets - a
        s = np.clip(((xy - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        self.cross_track = np.linalg.norm(xy - (a + s[:, None] * ab), axis=1)
        self.stop_points = targets
        return v


def hop_seconds(footprint_half: float, gains: Controller) -> float:
    """The least time from the moment a cell's previous visitor has left it (its centre a
    footprint half beyond the cell's edge, so at most `cell / 2 - footprint_half` short of its
    next cell's centre) to the moment the next visitor reaches the cell's centre: that robot
    was outside the cell, able to stop before it, so it covers `2 * footprint_half` more than
    the leader's shortfall from rest or its equivalent, at the acceleration and speed limits.
    """
    v, a = gains.max_linear_speed, gains.max_linear_acceleration
    d = 2 * footprint_half
    return d / v + v / (2 * a) if d >= v * v / (2 * a) else float(np.sqrt(2 * d / a))


TRACKERS = ("envelope", "centre")


def make_tracker(name: str, executor: Executor, gains: Controller,
                 turn_speed: float | None = None, brake_share: float | None = None,
                 rule: SpacingRule | None = None):
    """The tracker `name` (`TRACKERS`); `turn_speed` and `brake_share` replace the envelope's
    defaults; `rule` is the spacing rule a follower keeps (its braking is the envelope's)."""
    if name == "envelope":
        limits = EnvelopeLimits.for_robot(gains) if brake_share is None else \
            EnvelopeLimits.for_robot(gains, brake_share)
        if turn_speed is not None:
            limits = replace(limits, turn_speed=turn_speed)
        if rule is not None and rule.brake + 1e-9 < limits.brake:
            raise ValueError(f"the spacing rule counts on {rule.brake} m/s^2 of braking, less "
                             f"than the envelope plans with ({limits.brake}): a follower "
                             "would stop short of where the rule lets it")
        return EnvelopeTracker(executor, limits, rule)
    if name == "centre":
        if executor.follow:
            raise ValueError("tracking = 'centre' keeps whole-cell hand-offs only: build the "
                             "executor with follow=False")
        return CentreTracker(executor, gains)
    raise ValueError(f"tracking = {name!r}: allowed {list(TRACKERS)}")
