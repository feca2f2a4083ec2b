"""Compiled loops of the control tick (numba, like `sigma.planners._pibt_core`).

At fleet sizes the tick's array work is a few hundred rows per operation, and numpy's cost is
its per-call overhead: the follow check alone took some 40 numpy calls a tick (about 0.2 ms at
256 robots). These loops do the same arithmetic in the same order per element, so they give
bit for bit what the array forms give (`tests/fleet/test_kernels.py` holds them to those).
No rule lives here: the spacing rule's speed is `sigma.fleet.spacing.follow_speed_at`; this
module finds the gaps it is applied to and keeps the least per robot.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .spacing import FOLLOW_STRAIGHT, FOLLOW_TURN, follow_speed_at


@njit(cache=True)
def leader_gaps(released, allowed, segment, along, xy, vel, ext, lead_robot, lead_visit,
                lead_kind, entry_dirs, lead_exit, lead_entry, centres, dirs, held, cell,
                cross_track):
    """For every (follower, held visit, earlier visitor) that holds the follower back now:
    (follower, gap along its path to the leader's footprint, the leader's speed along the
    line the gap is measured on), in follower order; the tables are the executor's
    (`Executor.leaders`) and the tracker's, `along` each robot's progress along its current
    segment, `ext` its footprint's half-extents along x and y (margin included).

    For a held visit v whose cell the robot enters along line d from cell v - 1, the gap is
    measured along the robot's path: from where it is to cell v - 1's centre along its
    segments, then from there along d to the leader's footprint (the leader's rear is a stop
    point on the path; on line d already, the plain gap along d). A leader counts until the
    robot is past cell v's centre onto another line, and a turning leader along d until its
    footprint is off the robot's line; a `FOLLOW_TURN` leader also along its exit line e,
    from cell v's centre (plus the path there), until the robot is past the cell. Lines are
    the grid's axes, so a footprint's extent along one is a per-robot sum of its two
    half-sides (`SpacingRule.extent`, for axis directions)."""
    n, k_max, depth = lead_robot.shape
    size = n * held * depth
    out_r = np.empty(size, dtype=np.int64)
    out_gap = np.empty(size)
    out_v = np.empty(size)
    m = 0
    inf = np.inf
    for r in range(n):
        seg = segment[r]
        xr0, xr1 = xy[r, 0], xy[r, 1]
        for h in range(held):
            k = released[r] + h
            if k > allowed[r]:
                break
            visit = min(k, k_max - 1)
            d0, d1 = entry_dirs[r, visit, 0], entry_dirs[r, visit, 1]
            for j in range(depth):
                leader = lead_robot[r, visit, j]
                if leader < 0 or released[leader] > lead_visit[r, visit, j]:
                    continue
                kind = lead_kind[r, visit, j]
                e0, e1 = lead_exit[r, visit, j, 0], lead_exit[r, visit, j, 1]
                ad0, ad1, ae0, ae1 = abs(d0), abs(d1), abs(e0), abs(e1)
                ext_fd = (ext[r, 0] * ad0 + ext[r, 1] * ad1) + \
                    (ext[leader, 0] * ad0 + ext[leader, 1] * ad1)
                ext_fe = (ext[r, 0] * ae0 + ext[r, 1] * ae1) + \
                    (ext[leader, 0] * ae0 + ext[leader, 1] * ae1)
                xl0, xl1 = xy[leader, 0], xy[leader, 1]
                on_d = seg >= visit - 1
                if on_d:
                    od0, od1 = xr0, xr1
                else:
                    corner = max(visit - 1, 0)
                    od0, od1 = centres[r, corner, 0], centres[r, corner, 1]
                straight = kind == FOLLOW_STRAIGHT
                gone = (not straight) and ((xl0 - od0) * e0 + (xl1 - od1) * e1 >= ext_fe)
                through = seg == visit and \
                    dirs[r, visit, 0] * d0 + dirs[r, visit, 1] * d1 > 0.999
                keep = (seg < visit or through) and not gone
                across_d = lead_entry[r, visit, j, 0] * d0 + lead_entry[r, visit, j, 1] * d1 \
                    < 0.999
                to_d = max((visit - 1 - seg) * cell - along[r], 0.0)
                gap_d = (xl0 - od0) * d0 + (xl1 - od1) * d1 - ext_fd + \
                    (0.0 if on_d else to_d) - (cross_track if across_d or not straight else 0.0)
                turn = kind == FOLLOW_TURN and on_d and seg <= visit
                on_e = seg >= visit
                if on_e:
                    oe0, oe1 = xr0, xr1
                else:
                    oe0, oe1 = centres[r, visit, 0], centres[r, visit, 1]
                to_e = max((visit - seg) * cell - along[r], 0.0)
                gap_e = (xl0 - oe0) * e0 + (xl1 - oe1) * e1 - ext_fe + (0.0 if on_e else to_e)
                if not keep:
                    gap_d = inf
                if not turn:
                    gap_e = inf
                if not (keep or turn):
                    continue
                if gap_d <= gap_e:
                    out_gap[m] = gap_d
                    out_v[m] = vel[leader, 0] * d0 + vel[leader, 1] * d1
                else:
                    out_gap[m] = gap_e
                    out_v[m] = vel[leader, 0] * e0 + vel[leader, 1] * e1
                out_r[m] = r
                m += 1
    return out_r[:m], out_gap[:m], out_v[:m]


@njit(cache=True)
def envelope_speeds(xy, allowed, last, segment, centres, dirs, next_turn, turn_speed, cell,
                    edge, max_speed, brake, stop_gain):
    """The braking envelope of `EnvelopeTracker.__call__` for every robot: moves `segment` on
    (in place) past a segment's end where the robot is allowed onto the next, then returns
    (speed along the segment, its direction u (n, 2), the offset from its centre line (n, 2),
    the progress along it)."""
    n = xy.shape[0]
    k_turns = turn_speed.shape[1]
    speed = np.empty(n)
    u = np.empty((n, 2))
    perp = np.empty((n, 2))
    along = np.empty(n)
    for r in range(n):
        a, more = allowed[r], allowed[r] < last[r]
        slack = edge if more else 0.0
        k = segment[r]
        for _ in range(2):  # past a segment's end and allowed onto the next one: move on
            s = (xy[r, 0] - centres[r, k, 0]) * dirs[r, k, 0] + \
                (xy[r, 1] - centres[r, k, 1]) * dirs[r, k, 1]
            if s >= cell and (k + 1 < a or (k + 1 == a and more)):
                k += 1
        segment[r] = k
        u0, u1 = dirs[r, k, 0], dirs[r, k, 1]
        rel0, rel1 = xy[r, 0] - centres[r, k, 0], xy[r, 1] - centres[r, k, 1]
        s = rel0 * u0 + rel1 * u1
        perp[r, 0], perp[r, 1] = rel0 - s * u0, rel1 - s * u1
        u[r, 0], u[r, 1] = u0, u1
        along[r] = s
        d_stop = (a - k) * cell - s + slack
        j = next_turn[r, k]
        v = min(max_speed, np.sqrt(2 * brake * max(d_stop, 0.0)))
        if j < a or (j == a and more):  # a turn before the stop point
            v_turn = turn_speed[r, min(j, k_turns - 1)]
            d_turn = (j - k) * cell - s
            v = min(v, np.sqrt(v_turn * v_turn + 2 * brake * max(d_turn, 0.0)))
        # Past the stop point (an overshoot of a few mm) a robot stays where it is.
        speed[r] = max(min(v, stop_gain * d_stop), 0.0)
    return speed, u, perp, along


@njit(cache=True)
def envelope_velocities(speed, u, perp, lateral_gain, max_speed):
    """World velocities (n, 2) along the segments at `speed`, steering back onto their centre
    lines, no faster than `max_speed`; and each robot's distance from its line."""
    n = speed.shape[0]
    v = np.empty((n, 2))
    cross = np.empty(n)
    for r in range(n):
        v0 = speed[r] * u[r, 0] - lateral_gain * perp[r, 0]
        v1 = speed[r] * u[r, 1] - lateral_gain * perp[r, 1]
        scale = min(1.0, max_speed / max(np.sqrt(v0 * v0 + v1 * v1), 1e-12))
        v[r, 0], v[r, 1] = v0 * scale, v1 * scale
        cross[r] = np.sqrt(perp[r, 0] * perp[r, 0] + perp[r, 1] * perp[r, 1])
    return v, cross


@njit(cache=True)
def release_cells(xy, released, allowed, centres, release_distance):
    """`Executor.update`'s releases: in two rounds, each robot leaves the oldest cell it
    holds (not the one it may still be in) once its centre is `release_distance` from that
    cell's centre along x or y. `released` moves on in place; returns the (robot, visit)
    releases in the order the rounds make them."""
    n, k_max = centres.shape[0], centres.shape[1]
    out_r = np.empty(2 * n, dtype=np.int64)
    out_k = np.empty(2 * n, dtype=np.int64)
    m = 0
    for _ in range(2):
        for r in range(n):
            k = min(released[r], k_max - 1)
            off = max(abs(xy[r, 0] - centres[r, k, 0]), abs(xy[r, 1] - centres[r, k, 1]))
            if off >= release_distance and released[r] < allowed[r]:
                out_r[m], out_k[m] = r, released[r]
                m += 1
                released[r] += 1
    return out_r[:m], out_k[:m]


@njit(cache=True)
def grant_rounds(allowed, released, last, candidate, earlier_robot, earlier_visit,
                 earlier_follow):
    """`Executor.update`'s grant rounds: every candidate whose next cell's earlier visitors have all
    left it (or, following it, been granted their next cell) gets that cell; all candidates
    of a round are judged on the state the round starts from, as the array form does, and the
    rounds go on until none is granted. `allowed` moves on in place; returns the (robot, visit)
    grants in the order made, and per robot the earlier visitor it waits for (-1: none)."""
    n, k_max, depth = earlier_robot.shape
    k_last = k_max - 1
    blocked_by = np.full(n, -1, dtype=np.int64)
    sub = np.flatnonzero(candidate)
    free = np.empty(n, dtype=np.bool_)
    out_r = np.empty(16, dtype=np.int64)
    out_k = np.empty(16, dtype=np.int64)
    m = 0
    for _ in range(n + 2):
        if sub.size == 0:
            break
        any_free = False
        for i in range(sub.size):
            r = sub[i]
            nxt = min(allowed[r] + 1, k_last)
            ok = True
            for j in range(depth):
                er, ev = earlier_robot[r, nxt, j], earlier_visit[r, nxt, j]
                if er < 0:
                    continue
                if not (released[er] > ev or (earlier_follow[r, nxt, j] and allowed[er] > ev)):
                    ok = False
                    break
            free[i] = ok
            any_free |= ok
            if not ok and blocked_by[r] < 0:
                blocked_by[r] = earlier_robot[r, nxt, 0]
        if not any_free:
            break
        for i in range(sub.size):
            if free[i]:
                r = sub[i]
                if m == out_r.size:
                    out_r, out_k = _grown(out_r), _grown(out_k)
                out_r[m], out_k[m] = r, allowed[r] + 1
                m += 1
                allowed[r] += 1
                blocked_by[r] = -1
        keep = 0
        for i in range(sub.size):  # whoever may take a cell now, again
            r = sub[i]
            if allowed[r] < last[r] and allowed[r] - released[r] < 2:
                sub[keep] = r
                keep += 1
        sub = sub[:keep]
    return out_r[:m], out_k[:m], blocked_by


@njit(cache=True)
def _grown(a):
    b = np.empty(2 * a.size, dtype=a.dtype)
    b[:a.size] = a
    return b


@njit(cache=True)
def follow_caps(n, follower, gap, v_lead, vel, terms, exact_terms, creep):
    """Per robot, from `leader_gaps`' entries: (the fastest the spacing rule lets it go behind
    the leaders it follows, with the tracker's slack (inf: none); the least gap to them (inf:
    none); whether it goes faster than the rule itself allows and faster than `creep`: it must
    stop hard). The rule's speed is `sigma.fleet.spacing.follow_speed_at`."""
    cap = np.full(n, np.inf)
    least = np.full(n, np.inf)
    exact = np.full(n, np.inf)
    for i in range(follower.size):
        r = follower[i]
        cap[r] = min(cap[r], follow_speed_at(gap[i], v_lead[i], *terms))
        least[r] = min(least[r], gap[i])
        exact[r] = min(exact[r], follow_speed_at(gap[i], v_lead[i], *exact_terms))
    emergency = np.zeros(n, dtype=np.bool_)
    for r in range(n):
        speed = np.sqrt(vel[r, 0] * vel[r, 0] + vel[r, 1] * vel[r, 1])
        emergency[r] = speed > exact[r] and speed > creep
    return cap, least, emergency


@njit(cache=True)
def envelope_tick(xy, yaw, prev_xy, released, allowed, last, segment, centres, dirs,
                  next_turn, turn_speed, lead_robot, lead_visit, lead_kind, entry_dirs,
                  lead_exit, lead_entry, terms, exact_terms, cell, edge, max_speed, brake,
                  stop_gain, lateral_gain, follow, moved, period, half_length, half_width,
                  margin, held, cross_track, creep):
    """`EnvelopeTracker.__call__` in one call: the braking envelope (`envelope_speeds`,
    which moves `segment` on in place), with `follow` the spacing rule's cap behind the
    leaders (`leader_gaps`, `follow_caps`: the velocities from `prev_xy` over `period` where
    `moved`, zero before; the footprints' extents along x and y from the headings `yaw`),
    then `envelope_velocities`. Returns (world velocities (n, 2), distances from the centre
    lines, the stop points (each robot's last granted cell's centre), the least gap to a
    leader (inf: none), who must stop hard): the same numbers as those steps one by one."""
    n = xy.shape[0]
    speed, u, perp, along = envelope_speeds(xy, allowed, last, segment, centres, dirs,
                                            next_turn, turn_speed, cell, edge, max_speed,
                                            brake, stop_gain)
    if follow:
        vel = np.zeros((n, 2))
        ext = np.empty((n, 2))
        for r in range(n):
            if moved:
                vel[r, 0] = (xy[r, 0] - prev_xy[r, 0]) / period
                vel[r, 1] = (xy[r, 1] - prev_xy[r, 1]) / period
            c, s = abs(np.cos(yaw[r])), abs(np.sin(yaw[r]))
            ext[r, 0] = (half_length * c + half_width * s) + margin
            ext[r, 1] = (half_length * s + half_width * c) + margin
        follower, gap, v_lead = leader_gaps(released, allowed, segment, along, xy, vel, ext,
                                            lead_robot, lead_visit, lead_kind, entry_dirs,
                                            lead_exit, lead_entry, centres, dirs, held, cell,
                                            cross_track)
        cap, least, emergency = follow_caps(n, follower, gap, v_lead, vel, terms, exact_terms,
                                            creep)
        for r in range(n):  # np.minimum's: a NaN on either side wins
            if cap[r] < speed[r] or cap[r] != cap[r]:
                speed[r] = cap[r]
    else:
        least = np.full(n, np.inf)
        emergency = np.zeros(n, dtype=np.bool_)
    v, cross = envelope_velocities(speed, u, perp, lateral_gain, max_speed)
    stop = np.empty((n, 2))
    for r in range(n):
        stop[r, 0], stop[r, 1] = centres[r, allowed[r], 0], centres[r, allowed[r], 1]
    return v, cross, stop, least, emergency


@njit(cache=True)
def executor_tick(xy, stopped, released, allowed, last, arrived, waiting_on, centres,
                  release_distance, earlier_robot, earlier_visit, earlier_follow, goal_xy,
                  tolerance):
    """`Executor.update` in one call: the releases (`release_cells`), the grants to every
    robot that may take a cell now (short of its goal, not `stopped`, holding fewer than
    two cells ahead: `grant_rounds`), who waits for whom (in place in `waiting_on`), and who
    arrived (granted its goal and within `tolerance` of it: in place in `arrived`). Returns
    the (robot, visit) releases and grants in the order made, the newly waiting (robot, the
    visit it waits to enter, the robot it waits for), and the newly arrived, by robot."""
    n = xy.shape[0]
    rel_r, rel_k = release_cells(xy, released, allowed, centres, release_distance)
    candidate = np.empty(n, dtype=np.bool_)
    for r in range(n):
        candidate[r] = allowed[r] < last[r] and allowed[r] - released[r] < 2 and not stopped[r]
    grant_r, grant_k, blocked_by = grant_rounds(allowed, released, last, candidate,
                                                earlier_robot, earlier_visit, earlier_follow)
    wait = np.empty((n, 3), dtype=np.int64)
    arrive = np.empty(n, dtype=np.int64)
    m = a = 0
    for r in range(n):
        if blocked_by[r] >= 0 and waiting_on[r] != blocked_by[r]:
            wait[m, 0], wait[m, 1], wait[m, 2] = r, allowed[r] + 1, blocked_by[r]
            m += 1
        waiting_on[r] = blocked_by[r]
        if allowed[r] == last[r] and not arrived[r]:
            dx, dy = xy[r, 0] - goal_xy[r, 0], xy[r, 1] - goal_xy[r, 1]
            if np.sqrt(dx * dx + dy * dy) < tolerance:
                arrived[r] = True
                arrive[a] = r
                a += 1
    return rel_r, rel_k, grant_r, grant_k, wait[:m], arrive[:a]
