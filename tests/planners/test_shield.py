"""The collision shield: never a conflict under the grid's rules (property test over random
maps, crowds and Q-values), the policy's greedy action kept where nothing forces a change, the
stuck rule, head-on standoffs resolved, the share of actions changed, bad input refused."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from sigma.grid import GridEnv, Instance, random_map, resolve_moves, room_map, sample_instance
from sigma.grid.rules import ACTION_DELTAS, rotation_members
from sigma.planners import SHIELD_MODES, Shield


class FixedQ:
    """A stand-in policy whose Q-values a test sets: what the shield sees of a learned one."""

    def __init__(self, q: np.ndarray) -> None:
        self.q = np.asarray(q, dtype=np.float64)
        self.last_q = None
        self.resets = 0

    def act(self, obs, pos):
        self.last_q = self.q.copy()
        return self.last_q.argmax(1)

    def reset(self):
        self.resets += 1


def q_preferring(actions, n=None) -> np.ndarray:
    actions = np.asarray(actions)
    q = np.zeros((len(actions), 5))
    q[np.arange(len(actions)), actions] = 1.0
    return q


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), size=st.integers(4, 12), density=st.floats(0.0, 0.35),
       crowd=st.floats(0.05, 0.9), rotations=st.booleans(), stuck_after=st.integers(1, 4),
       rule=st.sampled_from(["progress", "still"]), drop=st.floats(0, 1),
       spread=st.integers(0, 6), ties=st.booleans(), steps=st.integers(1, 25))
def test_never_a_conflict_under_the_grid_rules(seed, size, density, crowd, rotations,
                                               stuck_after, rule, drop, spread, ties, steps):
    rng = np.random.default_rng(seed)
    grid = random_map(size, density, seed=rng)
    free = int((grid == 0).sum())
    n = max(1, int(crowd * free))
    try:
        inst = sample_instance(grid, n, seed=rng)
    except ValueError:
        assume(False)
    shield = Shield(None, inst, rotations=rotations, stuck_after=stuck_after, stuck_rule=rule,
                    swap_drop_after=stuck_after, swap_drop_p=drop, spread_after=spread,
                    random_ties=ties, seed=seed)
    pos = inst.starts.copy()
    q = rng.normal(size=(n, 5))
    for t in range(steps):
        if t % 3 == 0:  # random preferences, kept for a while (so that agents get stuck)
            q = rng.normal(size=(n, 5))
        actions = shield.correct(q, pos)
        nxt, collided = resolve_moves(inst.map, pos, actions, rotations)
        assert not collided.any(), f"step {t}: the rules cancel agents {np.flatnonzero(collided)}"
        np.testing.assert_array_equal(nxt, pos + ACTION_DELTAS[actions])
        if not rotations:
            assert not rotation_members(inst.shape, pos, nxt).any()
        pos = nxt


def test_a_lone_agent_keeps_every_greedy_move_that_stays_on_the_map_and_stays_on_its_goal():
    grid = np.zeros((5, 5), dtype=np.uint8)
    grid[2, 1:4] = 1
    inst = Instance(grid, [(0, 0)], [(4, 4)])
    shield = Shield(None, inst, stuck_after=100, spread_after=0)
    rng = np.random.default_rng(0)
    pos = inst.starts.copy()
    for _ in range(200):
        q = rng.normal(size=(1, 5))
        greedy = int(q.argmax())
        target = pos[0] + ACTION_DELTAS[greedy]
        inside = (0 <= target).all() and (target < 5).all() and grid[tuple(target)] == 0
        action = int(shield.correct(q, pos)[0])
        if (pos[0] == inst.goals[0]).all():
            assert action == 0  # nobody pushes it: PIBT's goal-sitter stays
        elif inside:
            assert action == greedy
        else:  # a move into a wall or off the map: the best move that is not
            legal = [a for a in range(5) if (0 <= pos[0] + ACTION_DELTAS[a]).all()
                     and (pos[0] + ACTION_DELTAS[a] < 5).all()
                     and grid[tuple(pos[0] + ACTION_DELTAS[a])] == 0]
            assert action == max(legal, key=lambda a: q[0, a])
        pos = pos + ACTION_DELTAS[[action]]
    assert shield.decisions == 200
    assert 0 < shield.changed < 1  # the wall moves, and only those


@pytest.mark.parametrize("rule", ["progress", "still"])
def test_the_stuck_rule_moves_an_agent_whose_policy_never_does(rule):
    inst = Instance(np.zeros((1, 8), dtype=np.uint8), [(0, 0)], [(0, 7)])
    env = GridEnv(inst, max_steps=40)
    policy = FixedQ(q_preferring([0]))  # always "stay"
    shield = Shield(policy, inst, stuck_after=3, stuck_rule=rule)
    obs, pos = env.observe()
    done = False
    while not done:
        (obs, pos), _, done, info = env.step(shield.act(obs, pos))
    assert info.success
    assert env.steps <= 7 + 3 * 7  # at worst 3 steps of waiting for every cell
    assert shield.changed > 0


def test_a_head_on_standoff_resolves():
    """Two agents in a corridor with a side pocket, each policy pushing into the other's cell
    forever (the learned policy's failure in crowds): the shield gets both home."""
    grid = np.array([[1, 1, 1, 0, 1, 1, 1],
                     [0, 0, 0, 0, 0, 0, 0]], dtype=np.uint8)
    inst = Instance(grid, [(1, 2), (1, 3)], [(1, 6), (1, 0)])
    env = GridEnv(inst, max_steps=60)

    class Pushers:
        last_q = None

        def act(self, obs, pos):
            goal = np.array([6, 0])
            toward = np.where(pos[:, 1] < goal, 4, np.where(pos[:, 1] > goal, 3, 0))
            self.last_q = q_preferring(toward) + 0.01 * np.arange(5)
            return self.last_q.argmax(1)

        def reset(self):
            pass

    unshielded = GridEnv(inst, max_steps=60)
    obs, pos = unshielded.observe()
    done = False
    while not done:
        (obs, pos), _, done, info = unshielded.step(Pushers().act(obs, pos))
    assert not info.success  # the standoff is real

    shield = Shield(Pushers(), inst)
    obs, pos = env.observe()
    done = False
    while not done:
        actions = shield.act(obs, pos)
        (obs, pos), _, done, info = env.step(actions)
        assert not info.collided.any()
    assert info.success and env.steps <= 20


def test_reset_forgets_the_episode_and_the_policy_memory():
    inst = Instance(np.zeros((1, 5), dtype=np.uint8), [(0, 0)], [(0, 4)])
    policy = FixedQ(q_preferring([0]))
    shield = Shield(policy, inst)
    obs, pos = GridEnv(inst).observe()
    for _ in range(4):
        shield.act(obs, pos)
    assert shield.decisions == 4 and shield.stuck.max() == 3
    shield.reset()
    assert shield.decisions == 0 and shield.changed == 0 and shield.stuck.max() == 0
    assert policy.resets == 2  # at construction and now


def test_mode_none_passes_the_greedy_actions_through():
    grid = room_map(16, seed=1)
    inst = sample_instance(grid, 12, seed=2)
    q = np.random.default_rng(3).normal(size=(12, 5))
    shield = Shield(FixedQ(q), inst, mode="none")
    obs, pos = GridEnv(inst).observe()
    np.testing.assert_array_equal(shield.act(obs, pos), q.argmax(1))
    assert shield.changed == 0 and SHIELD_MODES == ("none", "pibt")


def test_bad_input_is_refused_with_what_is_wrong():
    inst = Instance(np.zeros((2, 2), dtype=np.uint8), [(0, 0)], [(1, 1)])
    with pytest.raises(ValueError, match="shield mode 'lacam'"):
        Shield(None, inst, mode="lacam")
    with pytest.raises(ValueError, match="stuck_after = 0"):
        Shield(None, inst, stuck_after=0)
    with pytest.raises(ValueError, match="stuck_rule 'never'"):
        Shield(None, inst, stuck_rule="never")
    with pytest.raises(ValueError, match="swap_drop_p = 2"):
        Shield(None, inst, swap_drop_p=2)
    with pytest.raises(ValueError, match="spread_after = -1"):
        Shield(None, inst, spread_after=-1)
    with pytest.raises(TypeError, match="sigma.grid.Instance"):
        Shield(None, "room-40-128")
    shield = Shield(None, inst)
    with pytest.raises(ValueError, match=r"Q-values \(1, 5\) and positions \(1, 2\)"):
        shield.correct(np.zeros((2, 5)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="no policy"):
        shield.act(np.zeros((1, 6, 9, 9), dtype=bool), np.zeros((1, 2), dtype=np.int64))


def test_the_progress_rule_catches_an_oscillating_policy_and_the_still_rule_does_not():
    """A policy that steps back and forth between two cells moves every step, so only the
    progress rule (no new closest approach to the goal) hands the agent to PIBT's order."""
    inst = Instance(np.zeros((1, 8), dtype=np.uint8), [(0, 3)], [(0, 7)])

    class Oscillating:
        last_q = None

        def act(self, obs, pos):
            self.last_q = q_preferring([3 if pos[0, 1] == 3 else 4])  # left at 3, else right
            return self.last_q.argmax(1)

        def reset(self):
            pass

    results = {}
    for rule in ("progress", "still"):
        env = GridEnv(inst, max_steps=60)
        shield = Shield(Oscillating(), inst, stuck_rule=rule)
        obs, pos = env.observe()
        done = False
        while not done:
            (obs, pos), _, done, info = env.step(shield.act(obs, pos))
        results[rule] = info.success
    assert results == {"progress": True, "still": False}


def test_agents_near_a_jam_follow_the_distance_order():
    """Agent 0 has been stuck long: agent 1 beside it stops getting its greedy action first,
    agent 2 far away keeps it."""
    grid = np.zeros((3, 12), dtype=np.uint8)
    inst = Instance(grid, [(1, 1), (1, 2), (1, 10)], [(1, 0), (0, 2), (2, 10)])
    shield = Shield(None, inst, spread_after=10, spread_radius=3)
    v = shield.space.to_vertices(inst.starts)
    q = q_preferring([0, 4, 1])  # agent 1 greedy: right (away from its goal), agent 2: up
    shield.stuck = np.array([0, 0, 0])
    free = shield.candidates(q, v)
    assert free[1, 0] == v[1] + 1 and free[2, 0] == v[2] - 12
    shield.stuck = np.array([10, 0, 0])
    jam = shield.candidates(q, v)
    assert jam[1, 0] == v[1] - 12  # up: its goal
    assert jam[2, 0] == v[2] - 12  # greedy kept far from the jam
    assert jam[0, 0] == v[0] - 1  # the stuck one itself: distance order


@pytest.mark.parametrize("yielder", [0, 1])
def test_a_pushed_agent_that_steps_aside_keeps_its_move(yielder):
    """An agent pushed along an open row by one heading for its cell, its policy stepping aside
    (up): the swap operation, meant for agents on a shortest path, must not turn its order
    round and send it along the row ahead of the pusher (the chase that kept a yielding SIGMA
    from its goal in the shield)."""
    grid = np.array([[0] * 8, [0] * 8, [1] * 8], dtype=np.uint8)
    pusher = 1 - yielder
    starts, goals = [None, None], [None, None]
    starts[yielder], goals[yielder] = (1, 4), (1, 5)
    starts[pusher], goals[pusher] = (1, 5), (1, 4)
    shield = Shield(None, Instance(grid, starts, goals))
    wants = np.array([0, 0])
    wants[yielder], wants[pusher] = 1, 3  # up; left, into the yielder's cell
    actions = shield.correct(q_preferring(wants) + 0.01 * np.arange(5), np.array(starts))
    assert actions[yielder] == 1 and actions[pusher] == 3


def test_an_agent_on_its_goal_stays_unless_pushed():
    """A policy that walks an agent off its goal with nobody in its way (a SIGMA trained by
    imitation does, now and then, and comes back: a four-step cycle the stuck rule does not
    see, as the agent is on its goal once in every cycle): the shield keeps it there, as PIBT
    does, and moves it only to make way for another agent."""
    grid = np.zeros((1, 6), dtype=np.uint8)
    shield = Shield(None, Instance(grid, [(0, 2)], [(0, 2)]))
    for _ in range(5):
        assert shield.correct(q_preferring([4]), np.array([[0, 2]]))[0] == 0
    two = Shield(None, Instance(grid, [(0, 2), (0, 3)], [(0, 2), (0, 0)]))
    actions = two.correct(q_preferring([4, 3]), np.array([[0, 2], [0, 3]]))
    assert actions.tolist() == [3, 3]  # pushed along by the agent heading past it
