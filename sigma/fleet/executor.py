"""Plan execution with an action dependency graph (Hoenig et al., "Persistent and robust
execution of MAPF schedules in warehouses", RA-L 2019).

The grid plan's timing is dropped and its order kept: each robot's path becomes its sequence of
distinct cells, and a robot may move into a cell only after the robot that the plan puts there
just before it has started to leave it (`sigma.fleet.spacing`, rule 2): on a following
dependency (the two robots on one line, a train) once that robot has been granted its next cell,
on every other one once its footprint has left the cell. Robots never wait for the whole fleet,
and no delay of any robot changes the order in which robots pass a cell. Progress is decided from
measured poses: a robot holds every cell from the moment it may move in until its footprint is
clear of it; two robots share a cell only along a following dependency, where the tracker keeps
the follower its stopping distance behind (`Executor.leaders`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sigma.grid.frames import DEFAULT_CELL_SIZE, cell_to_world

from ._kernels import executor_tick
from .spacing import following, world_direction

FOOTPRINT_HALF = 0.125
"""m: half the side of the square a robot's footprint is taken to be (the chassis is 0.23 m
long, so 1 cm of margin): a robot has left a cell once its centre is this far beyond the
cell's edge."""


@dataclass(frozen=True)
class ActionDependencyGraph:
    """Per robot, its cells in order; per visit, the visit of the same cell just before it."""

    cells: np.ndarray
    """(n, K, 2) row/col of each robot's k-th distinct cell (padded with its last cell)."""
    lengths: np.ndarray
    """(n,) number of cells of each robot's sequence (K_r, start included)."""
    plan_step: np.ndarray
    """(n, K) the plan step at which the robot enters each cell."""
    prev_robot: np.ndarray
    """(n, K) the robot that visits this cell just before, in plan order (-1: nobody)."""
    prev_visit: np.ndarray
    """(n, K) which of that robot's visits it is."""
    follows: np.ndarray
    """(n, K) int8: the kind of following dependency (`sigma.fleet.spacing.following`; 0: a
    whole-cell hand-off)."""

    @classmethod
    def from_paths(cls, paths: np.ndarray) -> ActionDependencyGraph:
        """`paths` (T+1, n, 2): a valid plan (see sigma.planners.validate_plan)."""
        paths = np.asarray(paths, dtype=np.int64)
        t_total, n = paths.shape[0], paths.shape[1]
        moved = np.ones((t_total, n), dtype=bool)
        moved[1:] = np.any(paths[1:] != paths[:-1], axis=2)
        lengths = moved.sum(axis=0)
        k_max = int(lengths.max())
        cells = np.empty((n, k_max, 2), dtype=np.int64)
        steps = np.empty((n, k_max), dtype=np.int64)
        for r in range(n):  # once per plan, not per control step
            t = np.flatnonzero(moved[:, r])
            cells[r, : t.size] = paths[t, r]
            cells[r, t.size :] = paths[-1, r]
            steps[r, : t.size] = t
            steps[r, t.size :] = t[-1]
        valid = np.arange(k_max)[None, :] < lengths[:, None]
        # Order every visit of every cell by plan step; within a cell, each visit depends on the
        # one before it.
        w = int(paths[..., 1].max()) + 1
        key = cells[..., 0] * w + cells[..., 1]
        robots, visits = np.nonzero(valid)
        order = np.lexsort((steps[robots, visits], key[robots, visits]))
        robots, visits = robots[order], visits[order]
        same_cell = np.zeros(robots.size, dtype=bool)
        same_cell[1:] = key[robots[1:], visits[1:]] == key[robots[:-1], visits[:-1]]
        prev_robot = np.full((n, k_max), -1, dtype=np.int64)
        prev_visit = np.full((n, k_max), -1, dtype=np.int64)
        idx = np.flatnonzero(same_cell)
        prev_robot[robots[idx], visits[idx]] = robots[idx - 1]
        prev_visit[robots[idx], visits[idx]] = visits[idx - 1]
        return cls(cells, lengths, steps, prev_robot, prev_visit,
                   following(cells, lengths, prev_robot, prev_visit))

    @property
    def n_robots(self) -> int:
        return int(self.cells.shape[0])

    def earlier(self, depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The `depth` visitors of each visit's cell before it, nearest first: robot, visit
        (depth, n, K; -1: nobody) and the kind of following between that visitor and this
        visit (`sigma.fleet.spacing.following`; 0: a whole-cell hand-off). Two robots share a
        cell along a following dependency, so a robot coming in may find more than its
        previous visitor there (one turning out while the next one turns in): it must keep
        clear of each."""
        robot = np.full((depth, *self.prev_robot.shape), -1, dtype=np.int64)
        visit = np.full_like(robot, -1)
        kind = np.zeros(robot.shape, dtype=np.int8)
        pr, pv = self.prev_robot, self.prev_visit
        for j in range(depth):
            robot[j], visit[j] = pr, pv
            kind[j] = following(self.cells, self.lengths, pr, pv)
            has = pr >= 0
            prc, pvc = np.maximum(pr, 0), np.maximum(pv, 0)
            pr = np.where(has, self.prev_robot[prc, pvc], -1)
            pv = np.where(has, self.prev_visit[prc, pvc], -1)
        return robot, visit, kind

    def makespan_bound(self, move_s: float, hop_s: float, follow_s: float | None = None) -> float:
        """A lower bound on how long any execution under the fleet's rule takes: the longest
        path through the graph when a robot needs at least `move_s` to go from one cell's
        centre to the next, and a robot entering a cell reaches its centre at least `hop_s`
        after the previous visitor of that cell reached the centre of its next cell on a
        whole-cell hand-off (the previous visitor's footprint must leave the cell before the
        next one's may enter; see `sigma.fleet.tracker.hop_seconds`), `follow_s` (may be
        negative; default `hop_s`, every dependency a hand-off) on a following one."""
        follow_s = hop_s if follow_s is None else follow_s
        hop = np.where(self.follows > 0, follow_s, hop_s)
        n, k_max = self.cells.shape[:2]
        valid = (np.arange(k_max)[None, :] < self.lengths[:, None]) & \
            (np.arange(k_max)[None, :] > 0)
        prev = np.maximum(self.prev_robot, 0)
        prev_next = np.minimum(self.prev_visit + 1, self.lengths[prev] - 1)
        has_prev = self.prev_robot >= 0
        enter = np.zeros((n, k_max))
        steps = np.where(valid, self.plan_step, -1)
        for t in np.unique(steps[steps > 0]):  # over plan steps; robots are vectorized
            r, k = np.nonzero(steps == t)
            # A robot can depend on one that moves in the same step (a train): relax until
            # the train's times settle (at most its length rounds).
            for _ in range(r.size + 1):
                own = enter[r, k - 1] + move_s
                dep = np.where(has_prev[r, k], enter[prev[r, k], prev_next[r, k]] + hop[r, k],
                               0.0)
                new = np.maximum(own, dep)
                if np.array_equal(new, enter[r, k]):
                    break
                enter[r, k] = new
        return float(enter[np.arange(n), self.lengths - 1].max()) if n else 0.0


@dataclass(frozen=True)
class Leaders:
    """Who follows whom now (`Executor.leaders`), one entry per follower, held visit and
    earlier visitor of its cell still there on a following relation."""

    follower: np.ndarray
    leader: np.ndarray
    kind: np.ndarray
    """`sigma.fleet.spacing.FOLLOW_STRAIGHT`, `FOLLOW_CLEAR` or `FOLLOW_TURN`."""
    visit: np.ndarray
    """The follower's visit."""
    line: np.ndarray
    """(m, 2) world direction the follower comes into the cell along."""
    leader_exit: np.ndarray
    """(m, 2) world direction the leader leaves the cell along."""
    leader_entry: np.ndarray
    """(m, 2) world direction the leader came into the cell along (0: it started there)."""


@dataclass
class ExecutorEvents:
    """What changed in one update, for the log."""

    allowed: list[tuple[int, int]]
    """(robot, visit) pairs newly allowed to move in."""
    released: list[tuple[int, int]]
    """(robot, visit) pairs whose cell the robot has now left."""
    waiting: list[tuple[int, int, int]]
    """(robot, visit, blocking robot) for robots that now wait on another."""
    arrived: list[int]


class Executor:
    """Tracks each robot's progress through its cells and what it may do next.

    allowed[r]: the last of r's cells it may be in or move into; released[r]: how many of its
    cells (from the start) it has left for good. r holds cells released[r]..allowed[r].
    """

    HELD = 3
    """Visits a robot holds at most: the one it leaves and two ahead (see `update`)."""
    DEPTH = 3
    """Earlier visitors of a cell a robot keeps clear of (`ActionDependencyGraph.earlier`);
    one further back that has not left the cell yet makes it wait."""

    def __init__(self, adg: ActionDependencyGraph, height: int,
                 cell_size: float = DEFAULT_CELL_SIZE, footprint_half: float = FOOTPRINT_HALF,
                 arrive_tolerance: float = 0.03, follow: bool = True) -> None:
        self.adg = adg
        self.follow = follow
        """Following dependencies open when the leader is granted its next cell (False: every
        dependency is a whole-cell hand-off, the rule before safe-distance following)."""
        self.earlier_robot, self.earlier_visit, kind = adg.earlier(self.DEPTH + 1)
        kind[self.DEPTH] = 0  # one further back than DEPTH must have left the cell
        self.earlier_kind = kind * follow
        """(DEPTH + 1, n, K): the earlier visitors of each visit's cell and the kind of
        following with each (`ActionDependencyGraph.earlier`; all 0 without following, and
        for the last)."""
        # Per (robot, visit, depth), for `update`: one gather a round.
        self._earlier_robot_t = self.earlier_robot.transpose(1, 2, 0).copy()
        self._earlier_visit_t = self.earlier_visit.transpose(1, 2, 0).copy()
        self._earlier_follow_t = (self.earlier_kind > 0).transpose(1, 2, 0).copy()
        # The same, per (robot, visit, depth), for `leaders`: the earlier visitor where it is
        # followed (else -1), and its entry and exit directions in that cell.
        follows_it = self.earlier_kind[:self.DEPTH] > 0
        # (contiguous: `leaders` gathers from them every tick)
        self.lead_robot = np.ascontiguousarray(np.where(
            follows_it, self.earlier_robot[:self.DEPTH], -1).transpose(1, 2, 0))
        self.lead_visit = np.ascontiguousarray(self.earlier_visit[:self.DEPTH].transpose(1, 2, 0))
        self.lead_kind = np.ascontiguousarray(self.earlier_kind[:self.DEPTH].transpose(1, 2, 0))
        k_max = adg.cells.shape[1]
        entry = np.zeros_like(adg.cells)
        entry[:, 1:] = adg.cells[:, 1:] - adg.cells[:, :-1]
        self.entry_dirs = world_direction(entry)
        """(n, K, 2) world direction in which each visit's cell is entered."""
        er = np.maximum(self.earlier_robot[:self.DEPTH], 0).transpose(1, 2, 0)
        ev = np.maximum(self.earlier_visit[:self.DEPTH], 0).transpose(1, 2, 0)
        self.lead_entry = self.entry_dirs[er, ev]  # (n, K, DEPTH, 2)
        self.lead_exit = self.entry_dirs[er, np.minimum(ev + 1, k_max - 1)]
        self._k_max = k_max
        self.height = height
        self.cell_size = cell_size
        self.release_distance = cell_size / 2 + footprint_half
        self.arrive_tolerance = arrive_tolerance
        n = adg.n_robots
        self.centres = cell_to_world(adg.cells, height, cell_size)  # (n, K, 2)
        self._goal_xy = self.centres[np.arange(n), adg.lengths - 1]
        self.allowed = np.zeros(n, dtype=np.int64)
        self.released = np.zeros(n, dtype=np.int64)
        self.arrived = np.zeros(n, dtype=bool)
        self.waiting_on = np.full(n, -1, dtype=np.int64)
        self._rows = np.arange(n)
        self._last = np.ascontiguousarray(adg.lengths - 1, dtype=np.int64)
        self._none_stopped = np.zeros(n, dtype=np.bool_)

    @property
    def last(self) -> np.ndarray:
        return self.adg.lengths - 1

    def update(self, xy: np.ndarray, stopped: np.ndarray | None = None) -> ExecutorEvents:
        """Advance with the measured positions (n, 2); `stopped` (n,) marks robots that must
        not be given new cells (a stale pose, an e-stop). In one compiled call
        (`sigma.fleet._kernels.executor_tick`), in this order:

        - Releases: cells whose footprint is clear (never the cell a robot may still be in),
          in two rounds, the oldest held cell once the robot's centre is `release_distance`
          from that cell's centre along x or y.
        - Grants: a robot's next cell is allowed where every earlier visitor still in it has
          started to leave it: granted its next cell on a following dependency, its footprint
          out of the cell on a hand-off; one further back than DEPTH must have left. Rounds
          until nothing changes, so that straight runs open up ahead of a moving robot and a
          whole train starts in the tick its head does. Only robots that may take a cell now
          take part: short of their goal, not `stopped`, and holding fewer than the cells
          they look ahead to (at most two cells beyond the one they are leaving). Who waits
          for whom is noted (`waiting_on`; an event where it changes).
        - Arrivals: robots granted their goal and standing on it (`arrive_tolerance`)."""
        xy = np.ascontiguousarray(xy, dtype=np.float64)
        stopped = self._none_stopped if stopped is None else \
            np.ascontiguousarray(stopped, dtype=np.bool_)
        rel_r, rel_k, grant_r, grant_k, wait, arrive = executor_tick(
            xy, stopped, self.released, self.allowed, self._last, self.arrived,
            self.waiting_on, self.centres, self.release_distance, self._earlier_robot_t,
            self._earlier_visit_t, self._earlier_follow_t, self._goal_xy,
            self.arrive_tolerance)
        return ExecutorEvents(
            allowed=list(zip(grant_r.tolist(), grant_k.tolist(), strict=True)),
            released=list(zip(rel_r.tolist(), rel_k.tolist(), strict=True)),
            waiting=[tuple(w) for w in wait.tolist()], arrived=arrive.tolist())

    def leaders(self) -> Leaders:
        """The robots each robot must keep its stopping distance behind (rule 3): for each
        held visit, each earlier visitor of its cell on a following relation that has not yet
        left it."""
        n, K, D = self.adg.n_robots, self._k_max, self.DEPTH
        k = self.released[:, None] + np.arange(self.HELD)[None, :]  # (n, HELD)
        kc = np.minimum(k, K - 1)
        # Gathers by flat row (robot * K + visit): a fraction of a 2-D fancy index's cost.
        at = (self._rows[:, None] * K + kc).ravel()  # (n * HELD,)
        pr = self.lead_robot.reshape(n * K, D)[at]  # (n * HELD, DEPTH)
        pv = self.lead_visit.reshape(n * K, D)[at]
        held = (k <= self.allowed[:, None]).ravel()[:, None]
        active = held & (pr >= 0) & (self.released[np.maximum(pr, 0)] <= pv)
        flat = np.flatnonzero(active)
        row, j = np.divmod(flat, D)  # row: follower * HELD + h
        f = row // self.HELD
        v = kc.ravel()[row]
        lead = pr.ravel()[flat]
        fv = f * K + v
        fvj = fv * D + j
        return Leaders(f, lead, self.lead_kind.reshape(-1)[fvj], v,
                       self.entry_dirs.reshape(-1, 2)[fv],
                       self.lead_exit.reshape(-1, 2)[fvj], self.lead_entry.reshape(-1, 2)[fvj])

    def held_cells(self) -> list[list[tuple[int, int]]]:
        """Per robot, the (row, col) cells it holds now."""
        return [[tuple(self.adg.cells[r, k].tolist()) for k in
                 range(self.released[r], self.allowed[r] + 1)] for r in range(self.adg.n_robots)]

    def targets(self) -> np.ndarray:
        """(n, 2) world point each robot should drive to: its furthest allowed cell along the
        straight run it is on (pass-through), never across a turn."""
        adg, rows = self.adg, self._rows
        k_max = adg.cells.shape[1]
        base = np.minimum(self.released + 1, self.allowed)  # the cell it is heading into
        target = base.copy()
        for _ in range(k_max):
            nxt = target + 1
            ok = nxt <= self.allowed
            if not ok.any():
                break
            nxt_c = np.minimum(nxt, k_max - 1)
            prev_c = np.maximum(target - 1, 0)
            d1 = adg.cells[rows, target] - adg.cells[rows, prev_c]
            d2 = adg.cells[rows, nxt_c] - adg.cells[rows, target]
            straight = np.all(d1 == d2, axis=1) | (target == 0)
            ok &= straight
            if not ok.any():
                break
            target = np.where(ok, nxt, target)
        return self.centres[rows, target]
