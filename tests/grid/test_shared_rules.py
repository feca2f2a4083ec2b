"""The shared rules of `sigma.grid.rules` that the env, PIBT, LaCAM and the shield take from one
place: action ids and deltas, the action of a one-cell step, the neighbour table and each
agent's next cells, and PIBT's priority rule (tie-breakers, advancing, the order)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sigma.grid import random_map, resolve_moves
from sigma.grid.rules import (
    ACTION_DELTAS,
    ACTION_NAMES,
    DOWN,
    LEFT,
    MOVE_DELTAS,
    N_ACTIONS,
    N_MOVES,
    RIGHT,
    STAY,
    UP,
    advance_priorities,
    candidate_vertices,
    move_actions,
    neighbour_table,
    priority_order,
    priority_ranks,
    priority_tiebreaks,
)


def test_action_ids_names_and_deltas_agree():
    assert (STAY, UP, DOWN, LEFT, RIGHT) == tuple(range(N_ACTIONS)) == (0, 1, 2, 3, 4)
    assert ACTION_NAMES == ("stay", "up", "down", "left", "right")
    assert ACTION_DELTAS.tolist() == [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]]
    assert MOVE_DELTAS.tolist() == ACTION_DELTAS[1:].tolist() and N_MOVES == len(MOVE_DELTAS)


def test_move_actions_inverts_the_deltas_and_marks_every_other_step_as_no_action():
    np.testing.assert_array_equal(move_actions(ACTION_DELTAS), np.arange(N_ACTIONS))
    grid = np.stack(np.meshgrid(np.arange(-3, 4), np.arange(-3, 4), indexing="ij"), axis=-1)
    actions = move_actions(grid)  # (7, 7, 2) -> (7, 7)
    assert actions.shape == (7, 7) and actions.dtype == np.int64
    for (dr, dc), a in zip(grid.reshape(-1, 2).tolist(), actions.reshape(-1).tolist(),
                           strict=True):
        known = [d.tolist() for d in ACTION_DELTAS]
        assert a == (known.index([dr, dc]) if [dr, dc] in known else -1), (dr, dc)


@pytest.mark.parametrize("bad, why", [(np.zeros(3, dtype=np.int64), r"\(\.\.\., 2\)"),
                                      (np.zeros((4, 3), dtype=np.int64), "shape"),
                                      (np.zeros((4, 2)), "dtype float64")])
def test_move_actions_refuses_what_is_not_integer_row_col_steps(bad, why):
    with pytest.raises(ValueError, match=why):
        move_actions(bad)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), h=st.integers(1, 12), w=st.integers(1, 12),
       density=st.floats(0.0, 0.6))
def test_neighbour_table_and_next_cells_follow_the_deltas_and_the_movement_rules(seed, h, w,
                                                                                 density):
    grid = random_map((h, w), density, seed=seed)
    table = neighbour_table(grid)
    assert table.shape == (h * w, N_MOVES) and table.dtype == np.int32
    cells = np.argwhere(np.ones((h, w), dtype=bool))  # every cell, in vertex order
    for v, (r, c) in enumerate(cells.tolist()):
        for d, (dr, dc) in enumerate(MOVE_DELTAS.tolist()):
            rr, cc = r + dr, c + dc
            legal = grid[r, c] == 0 and 0 <= rr < h and 0 <= cc < w and grid[rr, cc] == 0
            assert table[v, d] == (rr * w + cc if legal else -1), (v, d)
    free = np.flatnonzero(grid.reshape(-1) == 0)
    if free.size == 0:
        return
    targets, valid = candidate_vertices(table, free)
    assert targets.shape == (free.size, N_ACTIONS) and targets.dtype == np.int32
    np.testing.assert_array_equal(targets[:, STAY], free)
    np.testing.assert_array_equal(targets[:, 1:], table[free])
    np.testing.assert_array_equal(valid, targets >= 0)
    # A lone agent: action a goes where the table says, or is cancelled where it says -1.
    for k, v in enumerate(free.tolist()):
        for a in range(N_ACTIONS):
            nxt, collided = resolve_moves(grid, cells[[v]], np.array([a]))
            assert bool(collided[0]) == (not valid[k, a])
            if valid[k, a]:
                assert nxt[0].tolist() == cells[targets[k, a]].tolist()


def test_priority_tiebreaks_are_in_0_1_and_ordered_by_trip_length():
    d = np.array([3, 0, 7, 3, 1], dtype=np.int32)
    eps = priority_tiebreaks(d)
    assert eps.dtype == np.float64 and (eps >= 0).all() and (eps < 1).all()
    np.testing.assert_array_equal(eps, d / 8.0)
    assert priority_tiebreaks(np.zeros(0)).shape == (0,)


def test_advance_priorities_resets_on_the_goal_and_counts_states_off_it():
    rng = np.random.default_rng(0)
    n, steps = 6, 40
    eps = priority_tiebreaks(rng.integers(0, 20, n))
    since = np.zeros(n, dtype=np.int64)
    expected = [0] * n
    for _ in range(steps):
        on_goal = rng.random(n) < 0.3
        since, prio = advance_priorities(eps, since, on_goal)
        for i in range(n):  # the rule, one agent at a time
            expected[i] = 0 if on_goal[i] else expected[i] + 1
        assert since.dtype == np.int64 and prio.dtype == np.float64
        assert since.tolist() == expected
        np.testing.assert_array_equal(prio, eps + np.array(expected))
        np.testing.assert_array_equal(prio[on_goal], eps[on_goal])


def test_priority_order_goes_highest_first_and_equal_priorities_by_index():
    prio = np.array([0.5, 1.5, 0.5, 1.5, 2.25, 0.0])
    order = priority_order(prio)
    assert order.tolist() == [4, 1, 3, 0, 2, 5] and order.dtype == np.int64
    ranks = priority_ranks(prio)
    assert ranks.tolist() == [3, 1, 4, 2, 0, 5]
    np.testing.assert_array_equal(order[ranks], np.arange(prio.size))
