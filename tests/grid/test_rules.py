"""The vectorized DHC rules against the reference statement, and hand-made cases from the paper."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sigma.grid import GridEnv, Instance, RewardConfig, resolve_moves
from sigma.grid.rules import check_actions, step_rewards

from .reference_rules import reference_rewards, reference_step

STAY, UP, DOWN, LEFT, RIGHT = range(5)


def step(grid, positions, actions):
    grid = np.asarray(grid, dtype=np.uint8)
    nxt, collided = resolve_moves(grid, np.asarray(positions), np.asarray(actions))
    return [tuple(p) for p in nxt.tolist()], collided.tolist()


def test_moves_off_map_and_into_obstacles_are_cancelled():
    grid = [[0, 1], [0, 0]]
    nxt, hit = step(grid, [(0, 0), (1, 1)], [RIGHT, DOWN])
    assert nxt == [(0, 0), (1, 1)]
    assert hit == [True, True]


def test_swap_cancels_both():
    nxt, hit = step([[0, 0, 0]], [(0, 0), (0, 1)], [RIGHT, LEFT])
    assert nxt == [(0, 0), (0, 1)]
    assert hit == [True, True]


def test_lowest_id_wins_a_vertex_conflict_between_movers():
    grid = [[0, 0, 0]]
    nxt, hit = step(grid, [(0, 2), (0, 0)], [LEFT, RIGHT])
    assert nxt == [(0, 1), (0, 0)]
    assert hit == [False, True]


def test_mover_into_a_staying_agent_is_cancelled():
    nxt, hit = step([[0, 0]], [(0, 0), (0, 1)], [RIGHT, STAY])
    assert nxt == [(0, 0), (0, 1)]
    assert hit == [True, False]


def test_a_train_follows_its_leader():
    nxt, hit = step([[0, 0, 0, 0]], [(0, 0), (0, 1), (0, 2)], [RIGHT, RIGHT, RIGHT])
    assert nxt == [(0, 1), (0, 2), (0, 3)]
    assert hit == [False, False, False]


def test_a_blocked_leader_stops_the_whole_train():
    nxt, hit = step([[0, 0, 0, 1]], [(0, 0), (0, 1), (0, 2)], [RIGHT, RIGHT, RIGHT])
    assert nxt == [(0, 0), (0, 1), (0, 2)]
    assert hit == [True, True, True]


def test_cancellation_cascades_through_a_lost_vertex_conflict():
    # Agent 0 wins cell (1, 1); agent 1 loses it and goes back to (1, 2), so agent 2, which
    # was following agent 1, goes back too.
    grid = np.zeros((3, 4), dtype=np.uint8)
    nxt, hit = step(grid, [(0, 1), (1, 2), (1, 3)], [DOWN, LEFT, LEFT])
    assert nxt == [(1, 1), (1, 2), (1, 3)]
    assert hit == [False, True, True]


def test_a_rotation_of_four_goes_through():
    grid = np.zeros((2, 2), dtype=np.uint8)
    nxt, hit = step(grid, [(0, 0), (0, 1), (1, 1), (1, 0)], [RIGHT, DOWN, LEFT, UP])
    assert nxt == [(0, 1), (1, 1), (1, 0), (0, 0)]
    assert hit == [False] * 4


def test_without_rotations_a_rotation_is_cancelled_and_its_feeders_too():
    grid = np.zeros((3, 3), dtype=np.uint8)
    # A 2 x 2 rotation, and agent 4 at (0, 2) moving left into (0, 1), which agent 1 would
    # leave as part of the rotation.
    pos = np.array([(0, 0), (0, 1), (1, 1), (1, 0), (0, 2)])
    acts = np.array([RIGHT, DOWN, LEFT, UP, LEFT])
    nxt, hit = resolve_moves(grid, pos, acts, rotations=False)
    assert nxt.tolist() == pos.tolist()  # the rotation stays, so the follower is blocked
    assert hit.tolist() == [True] * 5
    # A train (no cycle) still goes through.
    nxt, hit = resolve_moves(grid, np.array([(0, 0), (0, 1)]), np.array([RIGHT, RIGHT]),
                             rotations=False)
    assert nxt.tolist() == [[0, 1], [0, 2]] and not hit.any()


@st.composite
def random_states(draw):
    h = draw(st.integers(1, 7))
    w = draw(st.integers(1, 7))
    grid = np.array(draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w)), dtype=np.uint8)
    grid = grid.reshape(h, w)
    grid[draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))] = 0
    free = np.argwhere(grid == 0)
    n = draw(st.integers(1, len(free)))
    chosen = draw(st.permutations(range(len(free))))[:n]
    # Bias towards crowded corners: dense states are where conflicts chain.
    actions = draw(st.lists(st.integers(0, 4), min_size=n, max_size=n))
    return grid, free[list(chosen)], np.array(actions)


@settings(max_examples=1500, deadline=None)
@given(random_states())
def test_vectorized_rules_match_the_reference(state):
    grid, positions, actions = state
    ref_next, ref_hit = reference_step(grid.tolist(), positions.tolist(), actions.tolist())
    nxt, hit = resolve_moves(grid, positions, actions)
    assert [tuple(p) for p in nxt.tolist()] == ref_next
    assert hit.tolist() == ref_hit
    # The rules never put two agents in one cell, nor into an obstacle.
    assert len(set(ref_next)) == len(ref_next)
    assert all(grid[r, c] == 0 for r, c in ref_next)


@settings(max_examples=800, deadline=None)
@given(random_states())
def test_without_rotations_no_step_contains_one_and_only_rotations_are_cancelled(state):
    from sigma.fleet.planning import rotations

    grid, positions, actions = state
    with_rot, _ = resolve_moves(grid, positions, actions)
    nxt, hit = resolve_moves(grid, positions, actions, rotations=False)
    assert rotations(np.stack([positions, nxt])) == []
    assert len({tuple(p) for p in nxt.tolist()}) == len(nxt)
    if not rotations(np.stack([positions, with_rot])):
        assert nxt.tolist() == with_rot.tolist()  # nothing else changes


@settings(max_examples=300, deadline=None)
@given(random_states(), st.data())
def test_rewards_match_the_reference(state, data):
    grid, positions, actions = state
    _, hit = resolve_moves(grid, positions, actions)
    on_goal = np.array(data.draw(st.lists(st.booleans(), min_size=len(actions),
                                          max_size=len(actions))))
    done = data.draw(st.booleans())
    table = RewardConfig()
    got = step_rewards(actions, hit, on_goal, done, table)
    want = reference_rewards(actions.tolist(), hit.tolist(), on_goal.tolist(), done, table)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)


def test_reward_table_is_the_papers():
    table = RewardConfig()
    assert (table.move, table.stay_on_goal, table.stay_off_goal, table.collision, table.finish) \
        == (-0.075, 0.0, -0.075, -0.5, 3.0)


@pytest.mark.parametrize(
    ("actions", "message"),
    [([0, 5], "agent 1: action 5"), ([0], "expected 2 actions"), ([0.5, 1], "integers"),
     ([-1, 0], "agent 0: action -1")],
)
def test_bad_actions_are_rejected_with_the_agent_named(actions, message):
    with pytest.raises(ValueError, match=message):
        check_actions(actions, 2)


def test_env_episode_rewards_and_done():
    grid = np.zeros((1, 4), dtype=np.uint8)
    inst = Instance(grid, starts=[(0, 0), (0, 3)], goals=[(0, 1), (0, 3)])
    env = GridEnv(inst, max_steps=10)
    (_, pos), rewards, done, info = env.step([RIGHT, STAY])
    assert pos.tolist() == [[0, 1], [0, 3]]
    assert done and info.success and not info.timeout
    assert rewards.tolist() == [3.0, 3.0]
    with pytest.raises(RuntimeError, match="finished episode"):
        env.step([STAY, STAY])


def test_env_times_out_at_the_step_limit():
    grid = np.zeros((1, 4), dtype=np.uint8)
    env = GridEnv(Instance(grid, starts=[(0, 0)], goals=[(0, 3)]), max_steps=2)
    _, r1, done1, _ = env.step([STAY])
    _, r2, done2, info = env.step([LEFT])
    assert (done1, done2) == (False, True)
    assert info.timeout and not info.success
    assert r1.tolist() == pytest.approx([-0.075]) and r2.tolist() == [-0.5]


@pytest.mark.parametrize("head_free", [True, False])
def test_a_long_queue_resolves_like_the_reference(head_free):
    """130 agents in a one-wide corridor, ids shuffled, all pushing east: a train as long as
    the fleet (the chain the rules resolve in log2(n) rounds), with a side entrance where a
    lower id cuts in."""
    rng = np.random.default_rng(int(head_free))
    grid = np.ones((2, 140), dtype=np.uint8)
    grid[0] = 0
    grid[1, 70] = 0  # a side entrance below column 70
    cols = np.arange(130) if head_free else np.arange(10, 140)
    positions = np.stack([np.zeros(130, dtype=np.int64), cols], 1)[rng.permutation(130)]
    actions = np.full(130, RIGHT)
    positions = np.vstack([positions, [(1, 70)]])
    actions = np.append(actions, UP)  # id 130 loses the cell at (0, 70) to the lower id there
    ref_next, ref_hit = reference_step(grid.tolist(), positions.tolist(), actions.tolist())
    nxt, hit = resolve_moves(grid, positions, actions)
    assert [tuple(p) for p in nxt.tolist()] == ref_next and hit.tolist() == ref_hit
    assert hit[:130].sum() == (0 if head_free else 130) and hit[130]
