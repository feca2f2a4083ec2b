"""Compiled loops of the control tick (numba, like `sigma.planners._pibt_core`).

At fleet sizes the tick's array work is a few hundred rows per operation, and numpy's cost is
its per-call overhead: the follow check alone took some 40 numpy calls a tick (about 0.2 ms at
256 robots). These loops do the same arithmetic in the same order per element, so they give
bit for bit what the array forms give (`tests/fleet/test_kernels.py` holds them to those).
No rule lives here: the spacing rule's speeds stay in `sigma.fleet.spacing`; this module only
finds the gaps that the rule is applied to.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .spacing import FOLLOW_STRAIGHT, FOLLOW_TURN


@njit(cache=True)
def leader_gaps(released, allowed, segment, along, xy, vel, ext, lead_robot, lead_visit,
                lead_kind, entry_dirs, lead_exit, lead_entry, centres, dirs, held, cell,
                cross_track):
    """For every (follower, held visit, earlier visitor) that holds the follower back now:
    (follower, gap along its path to the leader's footprint, the leader's speed along the
    line the gap is measured on), in follower order. `EnvelopeTracker._follow_cap` says what
    the gap is; the tables are the executor's (`Executor.leaders`) and the tracker's."""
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
