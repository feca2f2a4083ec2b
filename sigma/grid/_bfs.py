"""Breadth-first search on a 4-connected grid, compiled (numba, as `sigma.planners` uses it):
distance fields from many sources and the labelling of connected components. A grid search is
a queue over cells; compiled, a 64 x 64 room's 256 distance fields take about a millisecond,
and nothing heavier than numba is imported for it."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def bfs_distances(free, rows, cols, unreachable):
    """(k, H, W) int32 steps from source cell (rows[s], cols[s]) to every cell over the free
    cells of `free` (H, W) bool, moving up, down, left or right; `unreachable` on obstacles and
    on cells no path reaches. Sources must be free cells."""
    h, w = free.shape
    out = np.full((rows.size, h, w), unreachable, dtype=np.int32)
    queue = np.empty(h * w, dtype=np.int64)
    for s in range(rows.size):
        dist = out[s]
        dist[rows[s], cols[s]] = 0
        queue[0] = rows[s] * w + cols[s]
        head, tail = 0, 1
        while head < tail:
            v = queue[head]
            head += 1
            r, c = v // w, v % w
            step = dist[r, c] + 1
            if r > 0 and free[r - 1, c] and dist[r - 1, c] == unreachable:
                dist[r - 1, c] = step
                queue[tail] = v - w
                tail += 1
            if r + 1 < h and free[r + 1, c] and dist[r + 1, c] == unreachable:
                dist[r + 1, c] = step
                queue[tail] = v + w
                tail += 1
            if c > 0 and free[r, c - 1] and dist[r, c - 1] == unreachable:
                dist[r, c - 1] = step
                queue[tail] = v - 1
                tail += 1
            if c + 1 < w and free[r, c + 1] and dist[r, c + 1] == unreachable:
                dist[r, c + 1] = step
                queue[tail] = v + 1
                tail += 1
    return out


@njit(cache=True)
def component_labels(free):
    """((H, W) int32 labels, count): 0 on obstacles, 1..count on the 4-connected components of
    free cells, numbered in the order a row-by-row scan first meets them."""
    h, w = free.shape
    labels = np.zeros((h, w), dtype=np.int32)
    queue = np.empty(h * w, dtype=np.int64)
    count = 0
    for r0 in range(h):
        for c0 in range(w):
            if not free[r0, c0] or labels[r0, c0] != 0:
                continue
            count += 1
            labels[r0, c0] = count
            queue[0] = r0 * w + c0
            head, tail = 0, 1
            while head < tail:
                v = queue[head]
                head += 1
                r, c = v // w, v % w
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < h and 0 <= cc < w and free[rr, cc] and labels[rr, cc] == 0:
                        labels[rr, cc] = count
                        queue[tail] = rr * w + cc
                        tail += 1
    return labels, count
