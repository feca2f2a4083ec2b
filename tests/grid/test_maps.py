import numpy as np
import pytest

from sigma.grid import MapError, free_components, obstacle_density, random_map, room_map
from sigma.grid.maps import as_map


@pytest.mark.parametrize("size", [10, 20, 40, 60, 80])
def test_room_maps_are_walled_and_connected(size):
    for seed in range(10):
        grid = room_map(size, seed=seed)
        assert grid.shape == (size, size) and grid.dtype == np.uint8
        assert grid[0].all() and grid[-1].all() and grid[:, 0].all() and grid[:, -1].all()
        _, count = free_components(grid)
        assert count == 1, f"seed {seed}: {count} components"


def test_room_maps_have_rooms_split_by_one_cell_walls_with_doors():
    for seed in range(20):
        grid = room_map(40, seed=seed)
        inner = grid[1:-1, 1:-1]
        assert inner.any(), "no interior walls"
        # One-cell walls: never a 2 x 2 block of obstacles inside the outer wall.
        blocks = grid[1:-2, 1:-2] & grid[2:-1, 1:-2] & grid[1:-2, 2:-1] & grid[2:-1, 2:-1]
        assert not blocks.any()
        # Rooms: with the doors shut (interior wall lines filled in), the map falls apart.
        rows = np.flatnonzero(inner.sum(axis=1) >= inner.shape[1] // 3) + 1
        cols = np.flatnonzero(inner.sum(axis=0) >= inner.shape[0] // 3) + 1
        shut = grid.copy()
        shut[rows, 1:-1] = 1
        shut[1:-1, cols] = 1
        assert free_components(shut)[1] > 1


def test_room_map_density_matches_the_papers_40x40_test_maps():
    densities = [obstacle_density(room_map(40, seed=s)) for s in range(100)]
    assert 0.20 <= min(densities) and max(densities) <= 0.30


def test_room_maps_are_reproducible_from_their_seed():
    assert np.array_equal(room_map(40, seed=7), room_map(40, seed=7))
    assert not np.array_equal(room_map(40, seed=7), room_map(40, seed=8))


def test_room_maps_can_be_rectangular():
    grid = room_map((20, 50), seed=1)
    assert grid.shape == (20, 50) and free_components(grid)[1] == 1


def test_room_map_rejects_too_small_sizes():
    with pytest.raises(MapError, match="at least 10 x 10"):
        room_map(8)


def test_random_map_density():
    grid = random_map(100, density=0.3, seed=0)
    assert abs(grid.mean() - 0.3) < 0.02
    with pytest.raises(MapError, match="density"):
        random_map(10, density=1.5)


def test_random_map_draws_density_like_dhc_when_none_given():
    densities = [random_map(30, seed=s).mean() for s in range(200)]
    assert 0.0 <= min(densities) and max(densities) <= 0.52
    assert 0.2 < np.mean(densities) < 0.33  # triangular(0, 0.33, 0.5) has mean 0.277


@pytest.mark.parametrize(
    ("array", "message"),
    [(np.zeros(5), "2-D"), (np.zeros((0, 3)), "empty"), (np.array([[0, 2]]), r"cell \(0, 1\)"),
     (np.array([["a"]]), "dtype"), (np.array([[0.5, 0]]), r"cell \(0, 0\)")],
)
def test_bad_maps_are_rejected_naming_the_problem(array, message):
    with pytest.raises(MapError, match=message):
        as_map(array, where="test")


def test_maps_accept_bool_and_float_zero_one():
    assert as_map(np.array([[True, False]])).tolist() == [[1, 0]]
    assert as_map(np.array([[1.0, 0.0]])).tolist() == [[1, 0]]
