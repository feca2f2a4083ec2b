"""GridEnv: observations against a naive per-agent construction, trajectories against the
reference rules, and the DHC driving interface."""

import copy

import numpy as np
import pytest

from sigma.grid import (
    STUCK_CHANNEL,
    UNREACHABLE,
    GridEnv,
    Instance,
    blocked,
    distance_tables,
    heuristic_maps,
    outranked,
    random_map,
    room_map,
    sample_instance,
)

from .reference_rules import reference_step


def naive_observation(inst: Instance, positions: np.ndarray, r: int) -> np.ndarray:
    """Field of view built cell by cell from BFS distance tables (a plain BFS, independent of the
    env's bit-parallel search)."""
    h, w = inst.shape
    dist = distance_tables(inst.map, inst.goals)
    n = inst.n_agents
    k = 2 * r + 1
    obs = np.zeros((n, 6, k, k), dtype=bool)
    occupied = {tuple(p) for p in positions.tolist()}
    moves = [(-1, 0), (1, 0), (0, -1), (0, 1)]
    for i, (pr, pc) in enumerate(positions.tolist()):
        for a in range(k):
            for b in range(k):
                rr, cc = pr - r + a, pc - r + b
                inside = 0 <= rr < h and 0 <= cc < w
                if not inside:
                    obs[i, 1, a, b] = True
                    continue
                obs[i, 0, a, b] = (rr, cc) in occupied and (rr, cc) != (pr, pc)
                obs[i, 1, a, b] = inst.map[rr, cc] == 1
                if inst.map[rr, cc] == 1:
                    continue
                for d, (dr, dc) in enumerate(moves):
                    nr, nc = rr + dr, cc + dc
                    if 0 <= nr < h and 0 <= nc < w and dist[i, nr, nc] != UNREACHABLE:
                        obs[i, 2 + d, a, b] = dist[i, nr, nc] == dist[i, rr, cc] - 1
    return obs


@pytest.mark.parametrize("radius", [4, 2])
def test_observation_matches_naive_construction(radius):
    rng = np.random.default_rng(0)
    for trial in range(6):
        grid = room_map(20, seed=trial) if trial % 2 else random_map(15, 0.3, seed=trial)
        inst = sample_instance(grid, int(rng.integers(2, 30)), seed=trial)
        env = GridEnv(inst, obs_radius=radius)
        for _ in range(5):
            obs, pos = env.observe()
            assert obs.shape == (inst.n_agents, 6, 2 * radius + 1, 2 * radius + 1)
            assert obs.dtype == np.bool_
            np.testing.assert_array_equal(obs, naive_observation(inst, pos, radius))
            env.step(rng.integers(0, 5, inst.n_agents))


def descending_channels(grid: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(n, 4, h, w): a free cell's neighbour up / down / left / right is one step nearer the
    goal, from the distance tables."""
    d = dist.astype(np.int64)
    free = grid == 0
    want = np.zeros((d.shape[0], 4, *grid.shape), dtype=bool)
    want[:, 0, 1:] = (d[:, :-1] == d[:, 1:] - 1) & free[1:]
    want[:, 1, :-1] = (d[:, 1:] == d[:, :-1] - 1) & free[:-1]
    want[:, 2, :, 1:] = (d[:, :, :-1] == d[:, :, 1:] - 1) & free[:, 1:]
    want[:, 3, :, :-1] = (d[:, :, 1:] == d[:, :, :-1] - 1) & free[:, :-1]
    return want


def test_heuristic_channels_match_distance_tables_with_unreachable_parts():
    for seed in range(10):
        grid = random_map(25, 0.4, seed=seed)
        free = np.argwhere(grid == 0)
        goals = free[np.random.default_rng(seed).choice(len(free), 20, replace=False)]
        heur, _ = heuristic_maps(grid, goals)
        np.testing.assert_array_equal(heur, descending_channels(grid, distance_tables(grid, goals)))


def test_heuristic_maps_for_more_than_64_agents_use_several_words():
    grid = room_map(40, seed=2)
    inst = sample_instance(grid, 130, seed=1)
    heur, lengths = heuristic_maps(inst.map, inst.goals, inst.starts)
    dist = distance_tables(inst.map, inst.goals)
    assert lengths.tolist() == dist[np.arange(130), inst.starts[:, 0], inst.starts[:, 1]].tolist()
    # Every channel of every agent, past the first 64-bit word included, against the tables.
    np.testing.assert_array_equal(heur, descending_channels(inst.map, dist))
    assert heur[64:].any(axis=(1, 2, 3)).all()  # no agent of the later words is left blank
    # Agent 129's goal cell itself has no descending direction; its neighbours point at it.
    g = inst.goals[129]
    assert not heur[129, :, g[0], g[1]].any()
    # The env's observations of all 130 agents, against the naive construction.
    obs, pos = GridEnv(inst).observe()
    np.testing.assert_array_equal(obs, naive_observation(inst, pos, 4))


def test_trajectories_match_the_reference_rules_step_for_step():
    rng = np.random.default_rng(1)
    for trial in range(4):
        inst = sample_instance(room_map(20, seed=trial), 48, seed=trial)
        env = GridEnv(inst, max_steps=1000)
        pos = inst.starts.copy()
        for _ in range(150):
            actions = rng.integers(0, 5, inst.n_agents)
            (_, got), _, _, info = env.step(actions)
            want, hit = reference_step(inst.map.tolist(), pos.tolist(), actions.tolist())
            assert [tuple(p) for p in got.tolist()] == want
            assert info.collided.tolist() == hit
            pos = got


def test_reset_restores_the_start():
    inst = sample_instance(room_map(20, seed=0), 8, seed=0)
    env = GridEnv(inst)
    first = env.observe()
    for _ in range(10):
        env.step(np.random.default_rng(0).integers(0, 5, 8))
    obs, pos = env.reset()
    assert env.steps == 0 and not env.done
    np.testing.assert_array_equal(obs, first[0])
    np.testing.assert_array_equal(pos, inst.starts)


def test_positions_and_goals_are_n_by_2_and_not_aliases():
    inst = sample_instance(room_map(20, seed=0), 5, seed=0)
    env = GridEnv(inst)
    p = env.positions
    p[0] = (-1, -1)
    assert env.positions.shape == (5, 2) and env.positions[0].tolist() != [-1, -1]
    assert env.goals.shape == (5, 2)


def test_env_rejects_bad_arguments():
    inst = sample_instance(room_map(20, seed=0), 3, seed=0)
    with pytest.raises(TypeError, match="Instance"):
        GridEnv((inst.map, inst.starts, inst.goals))
    with pytest.raises(ValueError, match="max_steps"):
        GridEnv(inst, max_steps=0)
    env = GridEnv(inst)
    with pytest.raises(ValueError, match="expected 3 actions"):
        env.step([0, 0])


def test_priorities_follow_pibts_rule_and_the_priority_channel_shows_who_outranks_whom():
    from sigma.planners import PIBT

    inst = sample_instance(room_map(20, seed=3), 30, seed=3)
    env = GridEnv(inst, priority_channel=True)
    plain = GridEnv(inst)
    expert = PIBT(inst, seed=1)
    rng = np.random.default_rng(0)
    (obs, pos), r = env.observe(), env.obs_radius
    assert obs.shape == (30, 7, 9, 9) and env.obs_channels == 7 and plain.obs_channels == 6
    seen_outranked = 0
    for t in range(120):
        actions = expert.next_actions(pos)  # advances the expert's priorities to this state
        np.testing.assert_array_equal(env.priorities, expert.priorities, err_msg=f"step {t}")
        np.testing.assert_array_equal(obs[:, :6], plain.observe()[0])
        # Naive: agent j in i's view outranks i where it comes first in PIBT's order.
        order = list(np.argsort(-env.priorities, kind="stable"))
        expected = np.zeros((30, 9, 9), dtype=bool)
        for i in range(30):
            for j in range(30):
                d = pos[j] - pos[i]
                if j != i and np.abs(d).max() <= r:
                    expected[i, r + d[0], r + d[1]] = order.index(j) < order.index(i)
        np.testing.assert_array_equal(obs[:, 6], expected, err_msg=f"step {t}")
        seen_outranked += int(expected.sum())
        if rng.random() < 0.5:  # off the expert's path too: the rule is the state's, not PIBT's
            actions = rng.integers(0, 5, 30)
        (obs, pos), _, done, _ = env.step(actions)
        plain.step(actions)
        if done:
            break
    assert seen_outranked > 100
    on_goal = env.on_goal
    np.testing.assert_array_less(env.priorities[on_goal], 1.0)  # eps alone on the goal


# --------------------------------------------------------------------------------------------
# Sum of costs and advance_to (steps decided by another simulator).


def _corridor() -> Instance:
    grid = np.ones((3, 6), dtype=np.int8)
    grid[1, :] = 0
    return Instance(grid, np.array([[1, 0], [1, 5]]), np.array([[1, 2], [1, 5]]))


def test_sum_of_costs_counts_last_arrivals_and_unarrived_agents_at_the_steps_taken():
    env = GridEnv(_corridor(), max_steps=10)
    assert env.sum_of_costs == 0  # agent 1 starts on its goal: costs 0
    env.step([4, 0])
    assert env.sum_of_costs == 1  # agent 0 is not there yet: costs the steps taken
    env.step([4, 3])              # agent 0 arrives at step 2, agent 1 leaves its goal
    assert env.arrival_steps[0] == 2 and env.sum_of_costs == 2 + 2
    env.step([0, 4])              # agent 1 back at step 3: its last arrival counts
    assert env.done and env.sum_of_costs == 2 + 3


def test_advance_to_follows_steps_and_observes_as_step_does():
    inst = sample_instance(room_map(16, seed=3), 6, seed=3)
    stepped, followed = GridEnv(inst, max_steps=30), GridEnv(inst, max_steps=30)
    rng = np.random.default_rng(0)
    while not stepped.done:
        (obs, pos), _, done, _ = stepped.step(rng.integers(0, 5, inst.n_agents))
        obs2, pos2 = followed.advance_to(pos)
        assert np.array_equal(obs, obs2) and np.array_equal(pos, pos2)
        assert followed.done == done and followed.sum_of_costs == stepped.sum_of_costs
    with pytest.raises(RuntimeError, match="finished episode"):
        followed.advance_to(pos)


@pytest.mark.parametrize("change, message", [
    (lambda p: p[:1], r"expected \(2, 2\) integer cells"),
    (lambda p: p.astype(float), "integer cells"),
    (lambda p: np.array([[0, 0], p[1]]), r"agent 0: \(0, 0\) is off the 3 x 6 map or on an obstacle"),
    (lambda p: np.array([[1, 2], p[1]]), r"agent 0: \(1, 2\) is more than one move from \(1, 0\)"),
    (lambda p: np.array([[1, 1], [1, 1]]), r"agent 1: \(1, 1\) is also agent 0's cell"),
])
def test_advance_to_refuses_positions_no_step_reaches(change, message):
    env = GridEnv(_corridor())
    for _ in range(3):
        env.step([0, 3])  # agent 1 to (1, 2)
    with pytest.raises(ValueError, match=message):
        env.advance_to(change(np.array([[1, 0], [1, 2]])))
    assert env.steps == 3  # nothing changed


def test_advance_to_refuses_a_swap():
    env = GridEnv(_corridor())
    for _ in range(3):
        env.step([4, 3])  # agent 0 to (1, 2)... and back: they meet
    pos = env.positions
    assert abs(pos[0, 1] - pos[1, 1]) == 1
    with pytest.raises(ValueError, match="agent 0 and agent 1 swapped cells"):
        env.advance_to(pos[::-1])


def test_blocked_agents_have_another_agent_in_a_cell_closer_to_their_goal():
    import torch

    # One corridor, row 1: agents 0 and 1 head-on (each wants the other's cell), agent 2 on
    # its goal behind agent 1, agent 3 alone at the far end and heading away from everyone.
    grid = np.ones((3, 9), dtype=np.int8)
    grid[1, :] = 0
    starts = np.array([[1, 2], [1, 3], [1, 4], [1, 8]])
    goals = np.array([[1, 6], [1, 0], [1, 4], [1, 7]])
    env = GridEnv(Instance(grid, starts, goals))
    obs, _ = env.observe()
    assert blocked(obs).tolist() == [True, True, False, False]
    # Agent 0 steps back: nobody is in a cell closer to either goal now; the verdict does not
    # depend on who, only on where. Torch tensors give the same answer, batch dimensions too.
    (obs, _), _, _, _ = env.step([3, 0, 0, 0])
    assert blocked(obs).tolist() == [False, False, False, False]
    stacked = np.stack([env.observe()[0], GridEnv(Instance(grid, starts, goals)).observe()[0]])
    assert blocked(torch.from_numpy(stacked)).tolist() == blocked(stacked).tolist() == [
        [False] * 4, [True, True, False, False]]


def test_outranked_agents_are_blocked_only_by_agents_ahead_of_them_in_pibts_order():
    import torch

    # An open 5 x 5 room. Agent 0 in the centre heads for the top-left corner: the cells above
    # and to its left are closer, and agents 1 and 2 stand there. Agent 1's trip (5 steps) is
    # longer than agent 0's (4), so it goes first; agent 2 goes first only with the long goal.
    grid = np.zeros((5, 5), dtype=np.int8)
    starts = np.array([[2, 2], [1, 2], [2, 1]])
    for goal_2, ahead_of_0 in (([2, 0], False), ([0, 4], True)):
        goals = np.array([[0, 0], [4, 4], goal_2])
        env = GridEnv(Instance(grid, starts, goals), priority_channel=True)
        obs, _ = env.observe()
        assert (env.ranks[2] < env.ranks[0]) == ahead_of_0
        # Agent 1 is blocked by agent 0, who comes after it; agent 2, where it is blocked
        # (by agent 0, on its way to the top-right), comes first too.
        assert blocked(obs)[:2].tolist() == [True, True]
        assert outranked(obs).tolist() == [ahead_of_0, False, False]
        assert outranked(torch.from_numpy(obs)).tolist() == outranked(obs).tolist()
    with pytest.raises(ValueError, match="priority channel"):
        outranked(GridEnv(Instance(grid, starts, goals)).observe()[0])


def test_stuck_channel_marks_agents_that_stood_still_off_their_goals_for_t_steps():
    # One corridor: agents 0 and 1 head-on, agent 2 on its goal, agent 3 free at the far end.
    grid = np.ones((3, 9), dtype=np.int8)
    grid[1, :] = 0
    starts = np.array([[1, 2], [1, 3], [1, 4], [1, 8]])
    goals = np.array([[1, 6], [1, 0], [1, 4], [1, 7]])
    env = GridEnv(Instance(grid, starts, goals), priority_channel=True, stuck_steps=2)
    obs, _ = env.observe()
    assert obs.shape[1] == 8 and not obs[:, STUCK_CHANNEL].any()
    # Both push into each other (sent back), agent 3 waits: all three stand still off goal.
    env.step([4, 3, 0, 0])
    assert env.still.tolist() == [1, 1, 0, 1]
    (obs, _), *_ = env.step([4, 3, 0, 0])
    assert env.still.tolist() == [2, 2, 0, 2]
    r = 4
    # Each sees itself at the centre, and agent 0 sees agent 1 one cell right; agent 2, on its
    # goal, is never stuck, and agent 1 sees nothing stuck where agent 2 stands.
    assert obs[:, STUCK_CHANNEL, r, r].tolist() == [True, True, False, True]
    assert obs[0, STUCK_CHANNEL, r, r + 1] and not obs[1, STUCK_CHANNEL, r, r + 1]
    # A move resets the count; so does advance_to's.
    (obs, _), *_ = env.step([0, 0, 0, 3])
    assert env.still.tolist() == [3, 3, 0, 0] and not obs[3, STUCK_CHANNEL, r, r]
    env.advance_to(env.positions + np.array([[0, -1], [0, 0], [0, 0], [0, 0]]))
    assert env.still.tolist() == [0, 4, 0, 0]
    with pytest.raises(ValueError, match="needs priority_channel=True"):
        GridEnv(Instance(grid, starts, goals), stuck_steps=2)
    with pytest.raises(ValueError, match="stuck_steps must be an integer >= 0"):
        GridEnv(Instance(grid, starts, goals), priority_channel=True, stuck_steps=-1)


@pytest.mark.parametrize("options", [{"priority_channel": True, "claim_channel": True},
                                     {"claim_channel": True},
                                     {"priority_channel": True, "stuck_steps": 3,
                                      "claim_channel": True}])
def test_claim_channel_matches_a_naive_construction(options):
    # Naive: cell c in i's view is claimed where an agent j ahead of i in PIBT's order has c
    # one step closer to its goal (the distance tables, independent of the env's heuristics).
    inst = sample_instance(room_map(20, seed=5), 40, seed=5)
    env = GridEnv(inst, **options)
    plain = GridEnv(inst)
    dist = distance_tables(inst.map, inst.goals).astype(np.int64)
    rng = np.random.default_rng(1)
    (obs, pos), r, n = env.observe(), env.obs_radius, inst.n_agents
    assert obs.shape[1] == env.obs_channels == 6 + len(options)
    moves = [(-1, 0), (1, 0), (0, -1), (0, 1)]
    seen = 0
    for t in range(60):
        order = list(np.argsort(-env.priorities, kind="stable"))
        claimed = [set() for _ in range(n)]
        for j, (jr, jc) in enumerate(pos.tolist()):
            for dr, dc in moves:
                cr, cc = jr + dr, jc + dc
                if (0 <= cr < inst.shape[0] and 0 <= cc < inst.shape[1]
                        and inst.map[cr, cc] == 0 and dist[j, cr, cc] == dist[j, jr, jc] - 1):
                    claimed[j].add((cr, cc))
        expected = np.zeros((n, 9, 9), dtype=bool)
        for i in range(n):
            for j in range(n):
                if order.index(j) < order.index(i):
                    for cr, cc in claimed[j]:
                        a, b = cr - pos[i, 0] + r, cc - pos[i, 1] + r
                        if 0 <= a < 9 and 0 <= b < 9:
                            expected[i, a, b] = True
        np.testing.assert_array_equal(obs[:, -1], expected, err_msg=f"step {t}")
        np.testing.assert_array_equal(obs[:, :6], plain.observe()[0])
        seen += int(expected.sum())
        actions = rng.integers(0, 5, n)
        (obs, pos), _, done, _ = env.step(actions)
        plain.step(actions)
    assert seen > 500


def test_a_deep_copy_observes_and_steps_as_the_original_does():
    # numpy's deepcopy makes a view into a copy of what it shows; an env copied that way kept
    # stale windows and saw no agents (the delta data of issue 43 was written from such copies).
    inst = sample_instance(room_map(20, seed=3), 30, seed=3)
    env = GridEnv(inst, priority_channel=True, stuck_steps=2, claim_channel=True)
    rng = np.random.default_rng(2)
    for _ in range(5):
        env.step(rng.integers(0, 5, inst.n_agents))
    twin = copy.deepcopy(env)
    for t in range(20):
        (obs, pos), twin_obs = env.observe(), twin.observe()
        np.testing.assert_array_equal(twin_obs[0], obs, err_msg=f"step {t}")
        np.testing.assert_array_equal(obs[:, :6], naive_observation(inst, pos, env.obs_radius))
        np.testing.assert_array_equal(twin.priorities, env.priorities)
        actions = rng.integers(0, 5, inst.n_agents)
        env.step(actions)
        twin.step(actions)
    assert obs[:, 0].any()
    # Independent: stepping the copy leaves the original where it was.
    before = env.positions
    twin.step(rng.integers(1, 5, inst.n_agents))
    np.testing.assert_array_equal(env.positions, before)


def test_claim_channel_tells_a_blocker_coming_through_from_one_going_elsewhere():
    # One corridor: agents 0 and 1 head-on, agent 0 with the longer trip (it goes first).
    # Agent 0 claims agent 1's cell: agent 1 sees the claim on its own cell; agent 0 sees no
    # claim at all (agent 1, behind it in the order, claims agent 0's cell, which does not count).
    grid = np.ones((3, 9), dtype=np.int8)
    grid[1, :] = 0
    starts = np.array([[1, 2], [1, 3]])
    goals = np.array([[1, 8], [1, 0]])
    env = GridEnv(Instance(grid, starts, goals), priority_channel=True, claim_channel=True)
    obs, _ = env.observe()
    r = 4
    assert env.ranks.tolist() == [0, 1]
    assert obs[1, -1, r, r] and obs[1, -1].sum() == 1 and not obs[0, -1].any()
    # Agent 0 heading left instead, away from agent 1 (equal trips: the lower index goes
    # first): agent 1 sees agent 0's claim two cells to its left, none on its own cell.
    env = GridEnv(Instance(grid, starts, np.array([[1, 0], [1, 1]])), priority_channel=True,
                  claim_channel=True)
    obs, _ = env.observe()
    assert env.ranks.tolist() == [0, 1]
    assert not obs[1, -1, r, r] and obs[1, -1, r, r - 2] and obs[1, -1].sum() == 1
