import numpy as np
import pytest

from sigma.grid import Instance, InstanceError, distance_tables, room_map, sample_instance
from sigma.grid.maps import free_components

OPEN = np.zeros((4, 5), dtype=np.uint8)


@pytest.mark.parametrize(
    ("grid", "starts", "goals", "message"),
    [
        (OPEN, [(0, 0)], [(0, 1), (0, 2)], "1 starts but 2 goals"),
        (OPEN, np.zeros((0, 2)), np.zeros((0, 2)), "at least one agent"),
        (OPEN, [(0, 0, 0)], [(0, 1, 0)], r"\(n, 2\)"),
        (OPEN, [(0, 0), (4, 0)], [(0, 1), (0, 2)], r"agent 1: start \(4, 0\) is outside"),
        (OPEN, [(0, 0)], [(0, -1)], r"agent 0: goal \(0, -1\) is outside"),
        (np.array([[0, 1, 0]]), [(0, 1)], [(0, 0)], r"agent 0: start \(0, 1\) is an obstacle"),
        (OPEN, [(0, 0), (1, 1), (0, 0)], [(0, 1), (0, 2), (0, 3)], "agents 0 and 2 share the start"),
        (OPEN, [(0, 0), (1, 1)], [(3, 3), (3, 3)], "agents 0 and 1 share the goal"),
        (np.array([[0, 1, 0]]), [(0, 0)], [(0, 2)], "agent 0: goal .* not reachable"),
        (OPEN, [(0.5, 0)], [(0, 1)], "not an integer cell"),
        (OPEN, [("a", "b")], [(0, 1)], "integer cells"),
        (np.array([[0, 3]]), [(0, 0)], [(0, 0)], r"cell \(0, 1\) holds 3"),
    ],
)
def test_invalid_instances_are_rejected_naming_agent_and_cell(grid, starts, goals, message):
    with pytest.raises(InstanceError, match=message):
        Instance(grid, starts, goals, name="case")


def test_instance_is_normalized_and_read_only():
    inst = Instance(OPEN.astype(float), [(0, 0), (1, 1)], [(3, 4), (0, 0)])
    assert inst.map.dtype == np.uint8 and inst.starts.dtype == np.int64
    assert inst.n_agents == 2 and inst.shape == (4, 5)
    with pytest.raises(ValueError):
        inst.starts[0, 0] = 3
    # One agent's goal may be another's start.
    assert inst.goals[1].tolist() == inst.starts[0].tolist()


def test_lower_bounds_are_the_shortest_paths():
    grid = room_map(40, seed=3)
    inst = sample_instance(grid, 64, seed=5)
    dist = distance_tables(inst.map, inst.goals)
    expected = dist[np.arange(64), inst.starts[:, 0], inst.starts[:, 1]]
    assert inst.path_lengths.tolist() == expected.tolist()
    assert inst.makespan_lower_bound == expected.max()
    assert inst.sum_of_costs_lower_bound == expected.sum()


def test_sampling_is_dhc_style():
    grid = room_map(40, seed=1)
    grid[20, :] = 1  # split the map in two components
    labels, count = free_components(grid)
    assert count >= 2
    for seed in range(20):
        inst = sample_instance(grid, 100, seed=seed)
        cells = np.concatenate((inst.starts, inst.goals))
        assert len({tuple(c) for c in cells.tolist()}) == 200  # all 2n cells distinct
        same = labels[inst.starts[:, 0], inst.starts[:, 1]] == labels[inst.goals[:, 0],
                                                                      inst.goals[:, 1]]
        assert same.all()


def test_sampling_uses_components_by_their_size():
    grid = np.zeros((1, 30), dtype=np.uint8)
    grid[0, 10] = 1  # components of 10 and 19 cells
    left = [int(sample_instance(grid, 1, seed=s).starts[0, 1] < 10) for s in range(3000)]
    assert abs(np.mean(left) - 10 / 29) < 0.03


def test_sampling_is_reproducible_and_checks_capacity():
    grid = room_map(20, seed=0)
    a, b = sample_instance(grid, 16, seed=9), sample_instance(grid, 16, seed=9)
    assert np.array_equal(a.starts, b.starts) and np.array_equal(a.goals, b.goals)
    with pytest.raises(InstanceError, match="room for at most"):
        sample_instance(np.zeros((2, 2), dtype=np.uint8), 3, seed=0)
