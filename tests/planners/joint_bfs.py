"""Optimal makespan by breadth-first search over joint configurations: the obviously-correct
answer for tiny instances (a few agents, a few cells), to hold the planners against."""

from __future__ import annotations

import itertools
from collections import deque

MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


def optimal_makespan(grid, starts, goals) -> int | None:
    """None when no solution exists."""
    h, w = len(grid), len(grid[0])
    start = tuple(map(tuple, starts))
    goal = tuple(map(tuple, goals))
    seen = {start: 0}
    queue = deque([start])
    while queue:
        config = queue.popleft()
        if config == goal:
            return seen[config]
        for joint in itertools.product(MOVES, repeat=len(config)):
            nxt = tuple((r + dr, c + dc) for (r, c), (dr, dc) in zip(config, joint, strict=True))
            if any(not (0 <= r < h and 0 <= c < w) or grid[r][c] for r, c in nxt):
                continue
            if len(set(nxt)) < len(nxt):
                continue
            if any(nxt[i] == config[j] and nxt[j] == config[i]
                   for i in range(len(config)) for j in range(i + 1, len(config))):
                continue
            if nxt not in seen:
                seen[nxt] = seen[config] + 1
                queue.append(nxt)
    return None
