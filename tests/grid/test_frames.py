import numpy as np

from sigma.grid.frames import DEFAULT_CELL_SIZE, cell_to_world, world_to_cell


def test_cell_centres_follow_the_architecture_convention():
    h = 10
    xy = cell_to_world(np.array([[h - 1, 0], [0, 0], [2, 3]]), h)
    np.testing.assert_allclose(xy, [[0.0, 0.0], [0.0, 2.7], [0.9, 2.1]])
    assert DEFAULT_CELL_SIZE == 0.3


def test_world_to_cell_inverts_and_tolerates_offsets_inside_a_cell():
    h = 7
    cells = np.array([[r, c] for r in range(h) for c in range(5)])
    xy = cell_to_world(cells, h) + np.random.default_rng(0).uniform(-0.14, 0.14, cells.shape)
    np.testing.assert_array_equal(world_to_cell(xy, h), cells)
