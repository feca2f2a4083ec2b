"""A tiny, obviously-correct statement of DHC's rules, one agent at a time, for checking the
vectorized `sigma.grid.rules` against. Slow on purpose: clarity over speed.
"""

from __future__ import annotations

DELTAS = {0: (0, 0), 1: (-1, 0), 2: (1, 0), 3: (0, -1), 4: (0, 1)}


def reference_step(grid, positions, actions):
    """Returns (next_positions as a list of (r, c), collided as a list of bools)."""
    h, w = len(grid), len(grid[0])
    pos = [tuple(int(v) for v in p) for p in positions]
    n = len(pos)
    nxt = list(pos)
    collided = [False] * n
    active = set()  # movers not yet sent back
    for i in range(n):
        a = int(actions[i])
        if a == 0:
            continue
        r, c = pos[i][0] + DELTAS[a][0], pos[i][1] + DELTAS[a][1]
        if 0 <= r < h and 0 <= c < w and grid[r][c] == 0:
            nxt[i] = (r, c)
            active.add(i)
        else:
            collided[i] = True

    def send_back(i):
        nxt[i] = pos[i]
        collided[i] = True
        active.discard(i)

    # Swaps.
    for i in sorted(active):
        for j in sorted(active):
            if i < j and nxt[i] == pos[j] and nxt[j] == pos[i]:
                send_back(i)
                send_back(j)

    # Vertex conflicts until none is left.
    changed = True
    while changed:
        changed = False
        for cell in {nxt[i] for i in active}:
            claimants = [i for i in range(n) if nxt[i] == cell]
            if len(claimants) < 2:
                continue
            if all(i in active for i in claimants):
                losers = [i for i in claimants if i != min(claimants)]
            else:  # someone holds the cell: every mover into it goes back
                losers = [i for i in claimants if i in active]
            for i in losers:
                send_back(i)
            changed = changed or bool(losers)
            if changed:
                break
    return nxt, collided


def reference_rewards(actions, collided, was_on_goal, all_on_goal, table):
    if all_on_goal:
        return [table.finish] * len(actions)
    out = []
    for a, hit, on in zip(actions, collided, was_on_goal, strict=True):
        if hit:
            out.append(table.collision)
        elif a == 0:
            out.append(table.stay_on_goal if on else table.stay_off_goal)
        else:
            out.append(table.move)
    return out
