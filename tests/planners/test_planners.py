"""PIBT and LaCAM(*): hand-made instances with known optimal makespans, an unsolvable one,
randomized instances whose plans are validated and replayed under the env's DHC rules."""

import numpy as np
import pytest

from sigma.grid import GridEnv, Instance, random_map, resolve_moves, room_map, sample_instance
from sigma.planners import (
    PIBT,
    LaCAMPlanner,
    PIBTPlanner,
    Planner,
    make_planner,
    validate_plan,
)

from .joint_bfs import optimal_makespan, optimal_sum_of_loss

# A one-wide corridor with a side pocket above its middle: the agents swap ends.
POCKET = (np.array([[1, 1, 0, 1, 1],
                    [0, 0, 0, 0, 0]], dtype=np.uint8), [(1, 0), (1, 4)], [(1, 4), (1, 0)])
# Two 2 x 2 rooms joined by a one-cell door (top middle); two agents cross one way, one the other.
DOOR = (np.array([[0, 0, 0, 0, 0],
                  [0, 0, 1, 0, 0]], dtype=np.uint8),
        [(1, 0), (0, 0), (1, 4)], [(1, 4), (0, 4), (1, 0)])
# A closed one-wide corridor: the two agents would have to pass each other. No solution.
DEAD_END = (np.zeros((1, 5), dtype=np.uint8), [(0, 1), (0, 3)], [(0, 3), (0, 1)])


def replay_in_env(inst: Instance, plan) -> None:
    """The plan's actions, executed by the grid env, reproduce the plan: no move is cancelled."""
    env = GridEnv(inst, max_steps=max(plan.makespan, 1))
    for t, actions in enumerate(plan.actions(), start=1):
        (_, pos), _, _, info = env.step(actions)
        assert not info.collided.any(), f"step {t}: env cancelled agents {np.flatnonzero(info.collided)}"
        np.testing.assert_array_equal(pos, plan.paths[t])


@pytest.mark.parametrize(("case", "optimum"), [(POCKET, 6), (DOOR, 9)], ids=["pocket", "door"])
def test_known_optimal_makespans(case, optimum):
    grid, starts, goals = case
    assert optimal_makespan(grid.tolist(), starts, goals) == optimum
    inst = Instance(grid, starts, goals)
    first = LaCAMPlanner().plan(inst, time_limit=10)
    assert first.success
    validate_plan(inst, first.plan)
    assert first.plan.makespan >= optimum
    best = LaCAMPlanner(anytime=True).plan(inst, time_limit=30)
    assert best.success and best.stats["optimal"]
    assert best.plan.makespan == optimum
    validate_plan(inst, best.plan)
    replay_in_env(inst, best.plan)


def test_lacam_proves_a_dead_end_pass_unsolvable():
    grid, starts, goals = DEAD_END
    assert optimal_makespan(grid.tolist(), starts, goals) is None
    result = LaCAMPlanner().plan(Instance(grid, starts, goals), time_limit=10)
    assert result.status == "unsolvable" and result.plan is None
    assert "no solution exists" in result.message


def test_pibt_fails_cleanly_where_it_cannot_solve():
    grid, starts, goals = DEAD_END
    result = PIBTPlanner(max_steps=50).plan(Instance(grid, starts, goals))
    assert result.status == "failed" and result.plan is None


def test_lacam_star_minimizes_sum_of_loss_too():
    for grid, starts, goals in (DOOR, POCKET):
        optimum = optimal_sum_of_loss(grid.tolist(), starts, goals)
        inst = Instance(grid, starts, goals)
        result = LaCAMPlanner(anytime=True, objective="sum_of_loss").plan(inst, time_limit=30)
        assert result.success and result.stats["optimal"]
        assert result.stats["cost"] == optimum <= result.stats["first_solution_cost"]
        validate_plan(inst, result.plan)
        paths, target = result.plan.paths, np.asarray(goals)
        resting = (paths[1:] == target).all(-1) & (paths[:-1] == target).all(-1)
        assert int((~resting).sum()) == optimum


@pytest.mark.parametrize("seed", range(12))
def test_random_instances_are_solved_with_valid_plans(seed):
    rng = np.random.default_rng(seed)
    grid = room_map(20, seed=seed) if seed % 2 else random_map(12, 0.2, seed=seed)
    inst = sample_instance(grid, int(rng.integers(2, 40)), seed=seed)
    for planner in (LaCAMPlanner(seed=seed), PIBTPlanner(seed=seed)):
        result = planner.plan(inst, time_limit=10)
        # These seeds are all solvable and both planners solve them (PIBT is not complete in
        # general: a seed it cannot solve would show here as a regression to look at).
        assert result.success, (planner.name, result.status, result.message)
        validate_plan(inst, result.plan)
        assert result.plan.makespan >= inst.makespan_lower_bound
        assert result.plan.sum_of_costs >= inst.sum_of_costs_lower_bound
        replay_in_env(inst, result.plan)


def test_lacam_solves_a_dense_room_instance():
    inst = sample_instance(room_map(20, seed=3), 100, seed=3)
    result = LaCAMPlanner().plan(inst, time_limit=30)
    assert result.success
    validate_plan(inst, result.plan)


def test_pibt_acts_from_any_state_with_moves_the_env_accepts():
    rng = np.random.default_rng(0)
    inst = sample_instance(room_map(20, seed=0), 60, seed=0)
    pibt = PIBT(inst, seed=0)
    free = np.argwhere(inst.map == 0)
    for _ in range(30):
        state = free[rng.choice(len(free), inst.n_agents, replace=False)]
        actions = pibt.next_actions(state)
        nxt, collided = resolve_moves(inst.map, state, actions)
        assert not collided.any()
        # Agents that can move toward their goal mostly do.
        assert (actions != 0).mean() > 0.3


def test_pibt_ties_are_moves_as_good_as_its_own_that_break_no_rule_beside_the_others():
    rng = np.random.default_rng(1)
    inst = sample_instance(room_map(20, seed=1), 60, seed=1)
    pibt = PIBT(inst, seed=0)
    free = np.argwhere(inst.map == 0)
    dist = pibt.space.dist
    alternatives = 0
    for _ in range(30):
        state = free[rng.choice(len(free), inst.n_agents, replace=False)]
        actions, ties = pibt.next_actions_and_ties(state)
        assert ties.dtype == np.uint8 and ties.shape == actions.shape
        assert ((ties >> actions) & 1).all()  # PIBT's own move is always in the set
        chosen, _ = resolve_moves(inst.map, state, actions)
        for i, a in zip(*np.nonzero((ties[:, None] >> np.arange(5)) & 1), strict=True):
            if a == actions[i]:
                continue
            alternatives += 1
            other = actions.copy()
            other[i] = a
            moved, collided = resolve_moves(inst.map, state, other)
            assert not collided.any()  # the others' moves stand, and so does this one
            assert (moved != state).any(axis=1).sum() == (other != 0).sum()
            v = pibt.space.to_vertices(np.stack([moved[i], chosen[i]]))
            assert dist[i, v[0]] == dist[i, v[1]]  # as close to the goal as PIBT's
    assert alternatives > 20  # ties are common in a crowd
    # the labelled actions are next_actions' own, from the same random stream
    labelled, plain = PIBT(inst, seed=0), PIBT(inst, seed=0)
    for _ in range(5):
        state = free[rng.choice(len(free), inst.n_agents, replace=False)]
        a, _ = labelled.next_actions_and_ties(state)
        assert np.array_equal(a, plain.next_actions(state))


def test_planners_follow_the_protocol_and_registry():
    assert isinstance(make_planner("lacam"), Planner)
    assert isinstance(make_planner("pibt", max_steps=10), Planner)
    with pytest.raises(ValueError, match="unknown planner 'cbs'"):
        make_planner("cbs")


def test_rotation_free_planning():
    from sigma.fleet import rotations

    # Four agents filling a 2 x 2 block, each goal one step clockwise: only a rotation solves it.
    grid = np.zeros((2, 2), dtype=np.uint8)
    inst = Instance(grid, [(0, 0), (0, 1), (1, 1), (1, 0)], [(0, 1), (1, 1), (1, 0), (0, 0)])
    assert LaCAMPlanner().plan(inst, time_limit=10).success
    no_rotation = LaCAMPlanner(rotations=False).plan(inst, time_limit=10)
    assert no_rotation.status == "unsolvable"
    for seed in range(4):
        dense = sample_instance(room_map(16, seed=seed), 60, seed=seed)
        result = LaCAMPlanner(seed=seed, rotations=False).plan(dense, time_limit=10)
        assert result.success
        validate_plan(dense, result.plan)
        assert rotations(result.plan.paths) == []


def test_pibt_with_fixed_ties_decides_by_the_state_alone_and_breaks_no_rule():
    inst = sample_instance(room_map(20, np.random.default_rng(3)), 24, np.random.default_rng(4))
    runs = []
    for seed in (0, 1, 2):
        pibt = PIBT(inst, seed=seed, fixed_ties=True)
        positions, actions = inst.starts.copy(), []
        for _ in range(30):
            a = pibt.next_actions(positions)
            moved, _ = resolve_moves(inst.map, positions, a)
            assert (moved != positions).any(axis=1).sum() == (a != 0).sum()  # every move legal
            positions = moved
            actions.append(a)
        runs.append(np.array(actions))
    # the seed does not enter the labels: the same state, the same actions
    assert all(np.array_equal(runs[0], r) for r in runs[1:])
    random = [PIBT(inst, seed=s).next_actions(inst.starts) for s in range(8)]
    assert any(not np.array_equal(random[0], r) for r in random[1:])  # random ties differ


def test_a_pibt_rollout_that_runs_out_of_steps_reports_its_sum_of_costs_as_executed():
    from sigma.grid.formats import read_testset
    from sigma.grid.testsets import shipped_path

    inst = read_testset(shipped_path(20, 32))[0][0]
    full = PIBTPlanner(max_steps=512).plan(inst).plan
    cut = PIBTPlanner(max_steps=6).plan(inst)
    assert cut.status == "failed" and full.makespan > 6
    env = GridEnv(inst, max_steps=6)  # PIBT's first six steps, followed in GridEnv
    for t in range(6):
        env.advance_to(full.paths[t + 1])
    assert cut.stats["sum_of_costs"] == env.sum_of_costs
