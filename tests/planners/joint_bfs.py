"""Optimal makespan by breadth-first search, and optimal sum of loss by Dijkstra, over joint
configurations: the obviously-correct answers for tiny instances (a few agents, a few cells),
to hold the planners against."""

from __future__ import annotations

import heapq
import itertools
from collections import deque

MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


def _successors(grid, config):
    """Every joint move from `config` without a vertex or a swap conflict."""
    h, w = len(grid), len(grid[0])
    for joint in itertools.product(MOVES, repeat=len(config)):
        nxt = tuple((r + dr, c + dc) for (r, c), (dr, dc) in zip(config, joint, strict=True))
        if any(not (0 <= r < h and 0 <= c < w) or grid[r][c] for r, c in nxt):
            continue
        if len(set(nxt)) < len(nxt):
            continue
        if any(nxt[i] == config[j] and nxt[j] == config[i]
               for i in range(len(config)) for j in range(i + 1, len(config))):
            continue
        yield nxt


def optimal_makespan(grid, starts, goals) -> int | None:
    """None when no solution exists."""
    start = tuple(map(tuple, starts))
    goal = tuple(map(tuple, goals))
    seen = {start: 0}
    queue = deque([start])
    while queue:
        config = queue.popleft()
        if config == goal:
            return seen[config]
        for nxt in _successors(grid, config):
            if nxt not in seen:
                seen[nxt] = seen[config] + 1
                queue.append(nxt)
    return None


def optimal_sum_of_loss(grid, starts, goals) -> int | None:
    """The least total over steps of the agents not resting on their goals (an agent on its goal
    that stays there costs nothing, any other agent 1 a step); None when no solution exists."""
    start = tuple(map(tuple, starts))
    goal = tuple(map(tuple, goals))
    best = {start: 0}
    heap = [(0, start)]
    while heap:
        cost, config = heapq.heappop(heap)
        if config == goal:
            return cost
        if cost > best[config]:
            continue
        for nxt in _successors(grid, config):
            step = sum(not (a == g and b == g) for a, b, g in zip(config, nxt, goal, strict=True))
            if cost + step < best.get(nxt, cost + step + 1):
                best[nxt] = cost + step
                heapq.heappush(heap, (cost + step, nxt))
    return None
