"""The review's checks of a run, from its log alone: cells held by one robot at a time (hand-off
runs and older logs), footprints inside the cells their robots held, and the spacing rule
(`sigma.fleet.spacing`: footprints apart, the plan's order at every cell, followers' stopping
distance) at every recorded pose; the summary recomputed from the recorded events.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from sigma.grid.frames import cell_to_world, world_to_cell

from ..executor import ActionDependencyGraph, Executor
from ..runlog.reader import RunLog
from ..spacing import SpacingRule, footprint_gaps, world_direction


def exclusivity_violations(log: RunLog) -> list[str]:
    """Cells held by two robots at once, from the allowed / released events: a robot holds a
    cell from being allowed in until it has released it."""
    holds: dict[tuple[int, int], list[tuple[float, float, int]]] = defaultdict(list)
    open_: dict[tuple[int, int], tuple[float, tuple[int, int]]] = {}
    end = max((e["t"] for e in log.events), default=0.0)
    paths = log.plan["paths"] if log.plan else []
    for robot, path in enumerate(paths):  # every robot holds its start cell from t = 0
        open_[(robot, 0)] = (0.0, tuple(path[0]))
    for e in sorted(log.events, key=lambda e: e["t"]):
        key = (e["robot"], e["visit"])
        if e["kind"] == "allowed":
            open_[key] = (e["t"], (e["row"], e["col"]))
        elif e["kind"] == "released" and key in open_:
            start, cell = open_.pop(key)
            holds[cell].append((start, e["t"], e["robot"]))
    for (robot, _), (start, cell) in open_.items():
        holds[cell].append((start, end + 1.0, robot))
    problems = []
    for cell, spans in holds.items():
        spans.sort()
        for (_s1, e1, r1), (s2, _e2, r2) in zip(spans, spans[1:], strict=False):
            if r1 != r2 and s2 < e1:
                problems.append(f"cell {cell}: robot {r2} allowed in at {s2:.2f} s while robot "
                                f"{r1} held it until {e1:.2f} s")
    return problems


HELD_AT_MOST = 6
"""Cells a robot holds at once, at most (the executor grants two beyond the one it leaves)."""


def footprint_violations(log: RunLog, half_length: float, half_width: float,
                         limit: int = 20) -> tuple[int, list[str]]:
    """Poses at which a robot's footprint (a `2 half_length` x `2 half_width` rectangle at its
    recorded heading) reached into a cell it did not hold, from the recorded poses and the
    allowed / released events: the physical side of cell exclusivity (the robots stay inside
    what the executor grants them). Returns the count and the first `limit` described."""
    if not log.plan or not log.states or log.grid is None:
        return 0, []
    n = len(log.plan["paths"])
    height = int(np.asarray(log.grid).shape[0])
    cell = _cell_size(log)
    times, pose = _poses(log, n)
    visits = _held_visits(log, n)
    count, problems = 0, []
    for r in range(n):  # a review, once per robot; vectorized over the run's poses
        inside = _footprint_inside(visits[r], times, pose[:, r], half_length, half_width,
                                   height, cell)
        bad = np.flatnonzero(~inside)
        count += bad.size
        for i in bad[: max(0, limit - len(problems))]:
            problems.append(f"robot {r} at t = {times[i]:.2f} s, ({pose[i, r, 0]:.3f}, "
                            f"{pose[i, r, 1]:.3f}) m: its footprint reaches a cell it does "
                            f"not hold")
    return count, problems


def _cell_size(log: RunLog) -> float:
    """The run's cell size (m), from its scenario record; ValueError where it is no positive
    number."""
    raw = log.metadata.get("scenario", {}).get("cell_size", "0.3")
    try:
        value = json.loads(raw) if len(raw) <= 64 else None  # a number is short
    except ValueError:
        value = None
    if isinstance(value, bool) or not isinstance(value, int | float) or \
            not (np.isfinite(value) and value > 0):
        raise ValueError(f"the log's scenario record: cell_size = {raw[:40]!r} is not a "
                         f"positive number")
    return float(value)


def _held_visits(log: RunLog, n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per robot, over the visits it was allowed (in order): when each was allowed, when it
    was released (inf: never) and its cell (row, col); the start cell from -inf."""
    allowed: list[dict[int, float]] = [{0: -np.inf} for _ in range(n)]
    released: list[dict[int, float]] = [{} for _ in range(n)]
    cells: list[dict[int, tuple[int, int]]] = [{0: tuple(p[0])} for p in log.plan["paths"]]
    for e in log.events:
        r = e["robot"]
        if e["kind"] == "allowed" and 0 <= r < n:
            allowed[r][e["visit"]] = e["t"]
            cells[r][e["visit"]] = (e["row"], e["col"])
        elif e["kind"] == "released" and 0 <= r < n:
            released[r][e["visit"]] = e["t"]
    out = []
    for r in range(n):
        visits = sorted(allowed[r])
        out.append((np.array([allowed[r][k] for k in visits]),
                    np.array([released[r].get(k, np.inf) for k in visits]),
                    np.array([cells[r][k] for k in visits])))
    return out


def _footprint_inside(visits: tuple[np.ndarray, np.ndarray, np.ndarray], times: np.ndarray,
                      pose: np.ndarray, half_length: float, half_width: float, height: int,
                      cell: float) -> np.ndarray:
    """(F,) whether one robot's footprint at each of its poses (F, 3) lay inside the cells it
    held then: each of its four corners in one of them."""
    t_allowed, t_released, vcells = visits
    yaw = pose[:, 2]
    c, sn = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
    eps = 1e-3  # a footprint touching a cell's edge is not in it
    hx = half_length * c + half_width * sn - eps
    hy = half_length * sn + half_width * c - eps
    # Visits are allowed and released in order: at each pose, the robot holds visits
    # first..last (a handful).
    last = np.searchsorted(t_allowed, times + 1e-9, side="right") - 1
    first = np.searchsorted(t_released, times - 1e-9, side="right")
    inside = np.ones(len(times), dtype=bool)
    for dx, dy in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
        corner = world_to_cell(np.column_stack((pose[:, 0] + dx * hx, pose[:, 1] + dy * hy)),
                               height, cell)
        found = np.zeros(len(times), dtype=bool)
        for j in range(HELD_AT_MOST):
            k = first + j
            kc = np.minimum(k, len(vcells) - 1)
            found |= (k <= last) & (vcells[kc, 0] == corner[:, 0]) & \
                (vcells[kc, 1] == corner[:, 1])
        inside &= found
    return inside


def footprint_margin(log: RunLog, half_length: float, half_width: float,
                     tolerance: float = 1e-4) -> float | None:
    """How close the recorded footprints came to a cell their robots did not hold: the
    largest growth of every footprint's half-sizes (m) at which `footprint_violations` still
    finds none (negative where the real footprints already reach one), to `tolerance`, within
    +- 0.1 m. None where the log has no poses to check."""
    if not log.plan or not log.states or log.grid is None:
        return None
    lo, hi = -0.1, 0.1
    if footprint_violations(log, half_length + lo, half_width + lo, limit=0)[0]:
        return lo
    if not footprint_violations(log, half_length + hi, half_width + hi, limit=0)[0]:
        return hi
    while hi - lo > tolerance:  # violations only grow with the footprint: bisect
        mid = (lo + hi) / 2
        if footprint_violations(log, half_length + mid, half_width + mid, limit=0)[0]:
            hi = mid
        else:
            lo = mid
    return lo


@dataclass(frozen=True)
class Check:
    """One check of the spacing rule, from the log."""

    name: str
    held: bool
    worst: str
    """The worst case: where the rule came closest to breaking, or broke."""
    count: int = 0
    """Cases that broke it."""
    value: float | None = None
    """The worst case's figure (m; a margin: negative where broken)."""


ON_LINE = 0.04
"""m: a follower this close to its line's centre is on it (the tracker's cross-track error
stays under 3.3 cm)."""
GAP_TOLERANCE = 1e-3
"""m a recorded footprint gap or follower margin may fall short by before the review calls the
rule broken: pose rounding and the recording's sampling, not behaviour."""


def spacing_rule(log: RunLog) -> tuple[SpacingRule, str] | None:
    """The run's spacing rule and hand-off mode (`follow` / `cell`), from its `spacing`
    metadata record; None for a log written before the record existed."""
    record = log.metadata.get("spacing")
    if record is None:
        return None
    handoff = record.get("handoff", "")
    if handoff not in ("follow", "cell"):
        raise ValueError(f"the log's spacing record: handoff = {handoff!r}, expected 'follow' "
                         "or 'cell'")
    return SpacingRule.from_metadata(record), handoff


def _poses(log: RunLog, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The recorded poses (F, n, 3) and their times (F,), frames of the fleet's size only."""
    keep = [(t, robots) for t, robots in log.states if len(robots) == n]
    times = np.array([t for t, _ in keep])
    pose = np.array([[(r["x"], r["y"], r["yaw"]) for r in robots] for _, robots in keep])
    return times, pose.reshape(len(keep), n, 3)


def _visit_times(log: RunLog, n: int, k_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, K) the time each visit was allowed and released (inf: never; a start cell is
    held from -inf)."""
    allowed = np.full((n, k_max), np.inf)
    released = np.full((n, k_max), np.inf)
    allowed[:, 0] = -np.inf
    for e in log.events:
        r, k = e["robot"], e["visit"]
        if not (0 <= r < n and 0 <= k < k_max):
            continue
        if e["kind"] == "allowed":
            allowed[r, k] = min(allowed[r, k], e["t"])
        elif e["kind"] == "released":
            released[r, k] = min(released[r, k], e["t"])
    return allowed, released


def spacing_checks(log: RunLog, rule: SpacingRule, handoff: str) -> list[Check]:
    """The spacing rule (`sigma.fleet.spacing`) checked at every recorded pose: the smallest
    footprint gap, the plan's order at every cell, and every follower's distance against its
    stopping distance (speeds by central differences of the recorded poses)."""
    paths = np.asarray(log.plan["paths"], dtype=np.int64)  # (n, T, 2)
    n = paths.shape[0]
    adg = ActionDependencyGraph.from_paths(paths.transpose(1, 0, 2))
    times, pose = _poses(log, n)
    allowed, released = _visit_times(log, n, adg.cells.shape[1])
    robot, visit, kind = adg.earlier(Executor.DEPTH)
    if handoff != "follow":
        kind = np.zeros_like(kind)
    checks = [_gap_check(rule, times, pose)] if len(times) else []
    checks.append(_order_check(adg, robot, visit, kind, allowed, released))
    if handoff == "follow" and len(times) >= 3:
        height = int(np.asarray(log.grid).shape[0]) if log.grid is not None else \
            int(log.plan.get("height", 0))
        spans = _following_spans(robot, visit, kind, allowed, released)
        checks.append(_follower_check(rule, adg, spans, times, pose, height, _cell_size(log)))
    return checks


def _gap_check(rule: SpacingRule, times: np.ndarray, pose: np.ndarray) -> Check:
    """1. Footprints never overlap."""
    gaps, pairs = footprint_gaps(rule, pose)
    f = int(np.argmin(gaps))
    bad = int((gaps < -GAP_TOLERANCE).sum())
    if np.isfinite(gaps[f]):
        a, b = pairs[f]
        worst = f"smallest gap {1000 * gaps[f]:.1f} mm, robots {a} and {b} at t = {times[f]:.2f} s"
    else:
        worst = "no two robots ever near each other"
    return Check("footprints apart", bad == 0, worst, bad,
                 float(gaps[f]) if np.isfinite(gaps[f]) else None)


def _order_check(adg: ActionDependencyGraph, robot: np.ndarray, visit: np.ndarray,
                 kind: np.ndarray, allowed: np.ndarray, released: np.ndarray) -> Check:
    """2. The plan's order at every cell: each earlier visitor still there had been granted
    its next cell (following) or had left (a hand-off) when a robot was let in."""
    k_max = adg.cells.shape[1]
    ks = np.arange(k_max)[None, :]
    valid = (ks >= 1) & (ks < adg.lengths[:, None]) & np.isfinite(allowed)
    worst_late, where, broken = np.inf, "", 0
    for j in range(robot.shape[0]):  # a handful of depths, each vectorized
        er, ev, ek = robot[j], visit[j], kind[j]
        has = valid & (er >= 0)
        erc, evc = np.maximum(er, 0), np.maximum(ev, 0)
        started = np.where(ek > 0, allowed[erc, np.minimum(evc + 1, k_max - 1)],
                           released[erc, evc])
        # An earlier visitor that had already left the cell when this robot came in is fine
        # whatever its relation.
        ok_by = np.minimum(started, released[erc, evc])
        early = np.where(has, ok_by - allowed, -np.inf)  # > 0: let in before it had started
        broken += int((early > 1e-9).sum())
        r, k = np.unravel_index(np.argmax(early), early.shape)
        if -early[r, k] < worst_late:
            worst_late = float(-early[r, k])
            where = (f"robot {r} into cell {tuple(adg.cells[r, k].tolist())} "
                     f"{'before' if early[r, k] > 0 else 'after'} robot {er[r, k]} "
                     f"{'had started to leave' if ek[r, k] else 'had left'} it, "
                     f"{abs(early[r, k]):.2f} s")
    return Check("order at every cell", broken == 0, where or "no cell visited twice", broken)


def _following_spans(robot: np.ndarray, visit: np.ndarray, kind: np.ndarray,
                     allowed: np.ndarray, released: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every (follower, visit) that shared a cell with an earlier visitor on a following
    relation: follower, leader, visit, and the span from the follower's grant until either of
    them released the cell."""
    f_idx, l_idx, k_idx, t_from, t_to = [], [], [], [], []
    for j in range(robot.shape[0]):  # a handful of depths, each vectorized
        has = (robot[j] >= 0) & (kind[j] > 0) & np.isfinite(allowed)
        r, k = np.nonzero(has)
        er, ev = robot[j][r, k], visit[j][r, k]
        f_idx.append(r)
        k_idx.append(k)
        l_idx.append(er)
        t_from.append(allowed[r, k])
        t_to.append(np.minimum(released[r, k], released[er, ev]))  # the follower or leader gone
    return tuple(np.concatenate(x) for x in (f_idx, l_idx, k_idx, t_from, t_to))


def _follower_check(rule: SpacingRule, adg: ActionDependencyGraph, spans: tuple[np.ndarray, ...],
                    times: np.ndarray, pose: np.ndarray, height: int, cell: float) -> Check:
    """3. Over every recorded pose in a following span (`_following_spans`), the follower on
    its line (entered along d, the leader ahead along d and across it within both
    footprints): the footprint gap along d against the stopping distance at the follower's and
    leader's speeds along d."""
    r, lead, ks, t0, t1 = spans
    entry = np.zeros_like(adg.cells)
    entry[:, 1:] = adg.cells[:, 1:] - adg.cells[:, :-1]
    d = world_direction(entry)[r, ks]
    vel = np.zeros_like(pose[..., :2])
    dt = (times[2:] - times[:-2])[:, None, None]
    vel[1:-1] = (pose[2:, :, :2] - pose[:-2, :, :2]) / np.maximum(dt, 1e-9)
    lo = np.searchsorted(times, t0, side="left")
    hi = np.searchsorted(times, t1, side="left")
    count = np.maximum(hi - lo, 0)
    if count.sum() == 0:
        return Check("followers keep their stopping distance", True,
                     "no robot followed another", 0)
    dep = np.repeat(np.arange(r.size), count)
    frame = lo[dep] + np.arange(dep.size) - np.repeat(np.cumsum(count) - count, count)
    fr, ld, u, kk = r[dep], lead[dep], d[dep], ks[dep]
    pf, pl = pose[frame, fr], pose[frame, ld]
    along = ((pl[:, :2] - pf[:, :2]) * u).sum(axis=1)
    perp = u[:, ::-1] * np.array([-1.0, 1.0])
    across = np.abs(((pl[:, :2] - pf[:, :2]) * perp).sum(axis=1))
    side = rule.extent(pf[:, 2], perp) + rule.extent(pl[:, 2], perp)
    # The follower on its line (within the tracker's cross-track error of it), the leader
    # ahead on it: rule 3 as stated. Off the line (coming round a corner onto it) the tracker
    # keeps a stricter distance along its path, which rule 1 covers.
    centre = cell_to_world(adg.cells[fr, kk], int(height), cell)
    on_line = np.abs(((pf[:, :2] - centre) * perp).sum(axis=1)) < ON_LINE
    behind = on_line & (along > 0) & (across < side)
    gap = rule.gap_along(pf[:, :2], pf[:, 2], pl[:, :2], pl[:, 2], u)
    v_f = (vel[frame, fr] * u).sum(axis=1)
    v_l = (vel[frame, ld] * u).sum(axis=1)
    margin = np.where(behind, gap - rule.stopping_distance(v_f, v_l), np.inf)
    i = int(np.argmin(margin))
    if not np.isfinite(margin[i]):
        return Check("followers keep their stopping distance", True,
                     "no robot followed another on its line", 0)
    bad = int((margin < -GAP_TOLERANCE).sum())
    worst = (f"smallest margin {1000 * margin[i]:.1f} mm (gap {1000 * gap[i]:.1f} mm at "
             f"{v_f[i]:.2f} m/s behind {v_l[i]:.2f} m/s): robot {fr[i]} behind robot {ld[i]} "
             f"at t = {times[frame[i]]:.2f} s")
    return Check("followers keep their stopping distance", bad == 0, worst, bad,
                 float(margin[i]))


def summarize_log(log: RunLog) -> dict:
    """The run's summary recomputed from its log (`read_log` has skipped what does not fit
    the plan; a frame of another fleet size, an event for a robot not there are passed over
    here too)."""
    n = len(log.plan["paths"]) if log.plan else (len(log.states[-1][1]) if log.states else 0)
    arrival = [None] * n
    for e in log.events:
        if e["kind"] == "arrived" and 0 <= e["robot"] < n:
            arrival[e["robot"]] = e["t"]
    contacts = [e for e in log.events if e["kind"] == "contact"]
    rr = sum(1 for e in contacts if e["detail"].startswith("robot-robot"))
    # Real robots' wall contacts are not measured (the poses cannot tell).
    hardware = log.metadata.get("backend", {}).get("kind") == "hardware"
    rw = None if hardware else sum(1 for e in contacts if e["detail"] == "robot-wall")
    # Distance driven per robot, from the recorded states.
    dist = np.zeros(n)
    _, pose = _poses(log, n)
    if len(pose) > 1:
        dist = np.linalg.norm(np.diff(pose[..., :2], axis=0), axis=2).sum(axis=0)
    done = all(a is not None for a in arrival) and n > 0
    return {
        "success": bool(done and log.plan and log.plan["grid_success"]),
        "backend": "hardware" if hardware else "mujoco",
        "robots": n,
        "planner": log.plan["planner"] if log.plan else None,
        "makespan_steps": log.plan["makespan_steps"] if log.plan else None,
        "makespan_s": max(a for a in arrival) if done else None,
        "arrival_s": arrival,
        "distance_m": [round(float(d), 3) for d in dist],
        "robot_robot_contacts": rr,
        "robot_wall_contacts": rw,
        "sim_s": log.states[-1][0] if log.states else 0.0,
        "messages": log.messages,
        "complete_log": log.complete,
    }
