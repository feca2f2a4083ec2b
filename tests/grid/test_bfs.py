"""The grid's compiled breadth-first search against scipy's (an independent implementation:
csgraph's BFS over the free-cell graph, ndimage's component labelling), on room and random
maps with walls, islands and unreachable pockets."""

import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from sigma.grid import UNREACHABLE, distance_tables, random_map, room_map
from sigma.grid.maps import free_components


def scipy_distances(grid, sources):
    free = grid == 0
    index = np.full(grid.shape, -1, dtype=np.int64)
    index[free] = np.arange(np.count_nonzero(free))
    right, down = free[:, :-1] & free[:, 1:], free[:-1, :] & free[1:, :]
    src = np.concatenate((index[:, :-1][right], index[:-1, :][down]))
    dst = np.concatenate((index[:, 1:][right], index[1:, :][down]))
    n = int(free.sum())
    graph = csr_matrix((np.ones(src.size), (src, dst)), shape=(n, n))
    dist = shortest_path(graph, directed=False, unweighted=True,
                         indices=index[sources[:, 0], sources[:, 1]])
    out = np.full((len(sources), *grid.shape), UNREACHABLE, dtype=np.int32)
    out[:, free] = np.where(np.isfinite(dist), dist, UNREACHABLE).astype(np.int32)
    return out


MAPS = [room_map(20, seed=s) for s in range(3)] + \
       [random_map((17, 23), 0.4, seed=s) for s in range(4)] + [random_map(1, 0.0, seed=0)]


@pytest.mark.parametrize("grid", MAPS)
def test_distances_and_components_are_scipys(grid):
    rng = np.random.default_rng(0)
    free_cells = np.argwhere(grid == 0)
    sources = free_cells[rng.choice(len(free_cells), min(30, len(free_cells)), replace=False)]
    np.testing.assert_array_equal(distance_tables(grid, sources), scipy_distances(grid, sources))
    labels, count = free_components(grid)
    want, want_count = ndimage.label(grid == 0, structure=ndimage.generate_binary_structure(2, 1))
    assert count == want_count
    np.testing.assert_array_equal(labels, want)
    assert labels.dtype == np.int32


def test_sources_on_obstacles_or_off_the_grid_are_refused():
    grid = room_map(20, seed=0)
    wall = np.argwhere(grid == 1)[0]
    with pytest.raises(ValueError, match=rf"\({wall[0]}, {wall[1]}\) is an obstacle cell"):
        distance_tables(grid, np.array([wall]))
    with pytest.raises(ValueError, match=r"\(20, 3\) is outside the grid"):
        distance_tables(grid, np.array([[20, 3]]))
    assert distance_tables(grid, np.zeros((0, 2), dtype=np.int64)).shape == (0, 20, 20)
