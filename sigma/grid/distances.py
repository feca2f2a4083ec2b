"""Shortest-path distance tables on a 4-connected grid (BFS from many sources at once).

The tables feed the heuristic observation channels, the makespan lower bound and the
classical planners. Computed by scipy's C breadth-first search over the free-cell graph.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

UNREACHABLE = np.iinfo(np.int32).max
"""Distance of an obstacle cell, or of a free cell not connected to the source."""


def free_cell_graph(grid: np.ndarray) -> tuple[csr_matrix, np.ndarray]:
    """The free cells as an undirected graph: (adjacency, index) with index[r, c] the node id
    of a free cell, -1 on obstacles."""
    free = grid == 0
    index = np.full(grid.shape, -1, dtype=np.int64)
    index[free] = np.arange(np.count_nonzero(free))
    horizontal = free[:, :-1] & free[:, 1:]
    vertical = free[:-1, :] & free[1:, :]
    src = np.concatenate((index[:, :-1][horizontal], index[:-1, :][vertical]))
    dst = np.concatenate((index[:, 1:][horizontal], index[1:, :][vertical]))
    n = int(free.sum())
    adjacency = csr_matrix((np.ones(src.size, dtype=np.int8), (src, dst)), shape=(n, n))
    return adjacency, index


def distance_tables(grid: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """BFS distance from each source cell to every cell: (k, H, W) int32.

    `sources` is (k, 2) row/col of free cells. Obstacles and cells in other components hold
    `UNREACHABLE`.
    """
    sources = np.asarray(sources, dtype=np.int64).reshape(-1, 2)
    adjacency, index = free_cell_graph(grid)
    out = np.full((sources.shape[0], *grid.shape), UNREACHABLE, dtype=np.int32)
    if sources.shape[0] == 0:
        return out
    nodes = index[sources[:, 0], sources[:, 1]]
    if np.any(nodes < 0):
        bad = sources[np.argmax(nodes < 0)]
        raise ValueError(f"distance source ({bad[0]}, {bad[1]}) is an obstacle cell")
    dist = shortest_path(adjacency, directed=False, unweighted=True, indices=nodes)
    dist = np.where(np.isfinite(dist), dist, UNREACHABLE).astype(np.int32)
    out[:, grid == 0] = dist
    return out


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
