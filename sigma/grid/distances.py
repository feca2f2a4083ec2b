"""Shortest-path distance tables on a 4-connected grid (BFS from many sources at once).

The tables feed the heuristic observation channels, the makespan lower bound and the
classical planners. A compiled breadth-first search from each source (`sigma.grid._bfs`).
"""

from __future__ import annotations

import numpy as np

from ._bfs import bfs_distances

UNREACHABLE = np.iinfo(np.int32).max
"""Distance of an obstacle cell, or of a free cell not connected to the source."""


def distance_tables(grid: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """BFS distance from each source cell to every cell: (k, H, W) int32.

    `sources` is (k, 2) row/col of free cells. Obstacles and cells in other components hold
    `UNREACHABLE`.
    """
    sources = np.asarray(sources, dtype=np.int64).reshape(-1, 2)
    free = np.ascontiguousarray(np.asarray(grid) == 0)
    rows, cols = sources[:, 0], sources[:, 1]
    inside = (rows >= 0) & (rows < free.shape[0]) & (cols >= 0) & (cols < free.shape[1])
    bad = ~inside | ~free[np.where(inside, rows, 0), np.where(inside, cols, 0)]
    if bad.any():
        r, c = sources[np.argmax(bad)]
        where = "an obstacle cell" if inside[np.argmax(bad)] else "outside the grid"
        raise ValueError(f"distance source ({r}, {c}) is {where}")
    return bfs_distances(free, np.ascontiguousarray(rows), np.ascontiguousarray(cols),
                         UNREACHABLE)


def heuristic_maps(
    grid: np.ndarray, goals: np.ndarray, starts: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """DHC's heuristic channels for every agent at once, and optionally start-goal distances.

    Returns (heuristic, start_distance): heuristic is (n, 4, H, W) bool, where channel d
    (0 up, 1 down, 2 left, 3 right) is 1 on a free cell whose neighbour in direction d is one
    step closer to agent i's goal. start_distance is (n,) int32 BFS distance from each
    agent's start to its goal (UNREACHABLE if none), or None when `starts` is None.

    All n searches run together as one bit-parallel BFS: agent i is bit i of a packed word
    per cell, so one layer of every search is a handful of whole-array operations.
    """
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    n = goals.shape[0]
    h, w = grid.shape
    words = max(1, (n + 63) // 64)
    word_of = np.arange(n) // 64
    bit_of = np.left_shift(np.uint64(1), (np.arange(n) % 64).astype(np.uint64))

    # Layer k of every search lives in the interior of a zero-padded buffer, so the four
    # neighbour shifts are slices.
    layer = np.zeros((h + 2, w + 2, words), dtype=np.uint64)
    layer[goals[:, 0] + 1, goals[:, 1] + 1, word_of] = bit_of
    above, below = layer[:-2, 1:-1], layer[2:, 1:-1]
    left, right = layer[1:-1, :-2], layer[1:-1, 2:]
    interior = layer[1:-1, 1:-1]
    unvisited = np.where((grid == 0)[:, :, None], ~np.uint64(0), np.uint64(0))
    unvisited = np.broadcast_to(unvisited, (h, w, words)).copy()
    unvisited ^= interior  # the goals themselves are visited at layer 0
    toward = np.zeros((4, h, w, words), dtype=np.uint64)
    new = np.empty((h, w, words), dtype=np.uint64)
    tmp = np.empty_like(new)

    start_distance = None
    if starts is not None:
        starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
        start_distance = np.full(n, UNREACHABLE, dtype=np.int32)
        start_distance[np.all(starts == goals, axis=1)] = 0
        pending = start_distance != 0

    depth = 0
    while True:
        np.bitwise_or(above, below, out=new)
        np.bitwise_or(new, left, out=new)
        np.bitwise_or(new, right, out=new)
        np.bitwise_and(new, unvisited, out=new)
        if not new.any():
            break
        depth += 1
        # A cell first reached at depth k is one step from its depth k-1 neighbours: those
        # neighbours' directions are the heuristic ones.
        for channel, shifted in enumerate((above, below, left, right)):
            np.bitwise_and(new, shifted, out=tmp)
            np.bitwise_or(toward[channel], tmp, out=toward[channel])
        np.bitwise_xor(unvisited, new, out=unvisited)
        interior[...] = new
        if start_distance is not None and pending.any():
            reached = pending & (new[starts[:, 0], starts[:, 1], word_of] & bit_of != 0)
            start_distance[reached] = depth
            pending &= ~reached

    bits = np.unpackbits(toward.view(np.uint8), axis=-1, bitorder="little")[..., :n]
    return np.ascontiguousarray(bits.transpose(3, 0, 1, 2)).astype(bool), start_distance
