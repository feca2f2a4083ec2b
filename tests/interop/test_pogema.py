"""POGEMA interop: our instances as GridConfigs and back, the same actions giving the same
positions in both environments step for step on the shipped test sets, the shipped SIGMA acting
in a POGEMA env as in ours, POGEMA's metrics against ours, and its map families."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sigma.grid import GridEnv, Instance, InstanceError
from sigma.grid.formats import read_testset
from sigma.grid.rules import ACTION_DELTAS
from sigma.grid.testsets import AGENT_COUNTS
from sigma.grid.testsets import settings as shipped_settings
from sigma.interop.pogema_env import (
    FAMILIES,
    PogemaSigmaAgent,
    family_instances,
    family_maps,
    from_grid_config,
    instance_of_env,
    load_pogema,
    make_env,
    positions,
    to_grid_config,
)
from sigma.planners import Shield, make_planner
from sigma.policy import SigmaPolicy

try:  # pogema through the adapter's loader (pydantic 2's v1 API where pydantic 2 is installed)
    pogema = load_pogema()
except ImportError as exc:
    pytest.skip(f"pogema is not installed ({exc})", allow_module_level=True)
GridConfig = pogema.GridConfig

# pogema 1.4 reads attributes through gymnasium wrappers, which gymnasium 0.29 warns about
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning",
                                        "ignore:.*to get variables from other wrappers")

SHIPPED = [s.path for s in shipped_settings([20, 40, 60], AGENT_COUNTS) if s.path.is_file()]
_SETS: dict = {}


def shipped(path):
    if path not in _SETS:
        _SETS[path] = read_testset(path)[0]
    return _SETS[path]


def joint_actions(env: GridEnv, rng: np.random.Generator, greedy: float) -> np.ndarray:
    """Each agent moves along its heuristic (towards its goal) with probability `greedy`,
    otherwise at random: crowds that queue, follow, swap and contend for cells."""
    obs, _ = env.observe()
    r = env.obs_radius
    helpful = obs[:, 2:6, r, r]  # (n, 4): which moves lower the distance to the goal
    n = env.n_agents
    towards = np.where(helpful.any(axis=1),
                       1 + np.argmax(helpful * rng.random((n, 4)), axis=1), 0)
    return np.where(rng.random(n) < greedy, towards, rng.integers(0, 5, n))


def run_both(inst, steps: int, seed: int, greedy: float) -> int:
    """Step our env and POGEMA's with the same actions; returns the steps compared."""
    ours = GridEnv(inst, max_steps=steps)
    theirs = make_env(inst, max_episode_steps=steps)
    theirs.reset()
    assert np.array_equal(positions(theirs), ours.positions)
    rng = np.random.default_rng(seed)
    for t in range(steps):
        actions = joint_actions(ours, rng, greedy)
        _, _, done, _ = ours.step(actions)
        _, _, terminated, truncated, _ = theirs.step(actions.tolist())
        assert np.array_equal(positions(theirs), ours.positions), \
            f"{inst.name}: positions differ after step {t + 1} (actions {actions.tolist()})"
        assert (all(terminated) or all(truncated)) == done, f"{inst.name}: step {t + 1}"
        if done:
            return t + 1
    return steps


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_the_same_actions_give_the_same_positions_on_instances_of_every_shipped_test_set(path):
    for index, greedy in ((0, 0.8), (1, 1.0), (2, 0.3)):
        assert run_both(shipped(path)[index], steps=96, seed=index, greedy=greedy) > 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(SHIPPED), index=st.integers(0, 199), seed=st.integers(0, 2**32 - 1),
       greedy=st.sampled_from([0.0, 0.5, 0.9, 1.0]), steps=st.integers(1, 64))
def test_random_action_sequences_agree_step_for_step(path, index, seed, greedy, steps):
    instances = shipped(path)
    run_both(instances[index % len(instances)], steps, seed, greedy)


def test_contention_cases_resolve_alike():
    """Hand-made cases where the rules have most to decide, each one step in both envs."""
    grid = np.zeros((5, 5), dtype=np.int8)
    cases = {
        # two movers into one free cell: the lower-numbered goes
        "contest": ([[2, 1], [2, 3]], [4, 3]),
        # a swap: both stay
        "swap": ([[2, 1], [2, 2]], [4, 3]),
        # a train whose head is blocked by a contest it loses
        "train": ([[2, 4], [2, 0], [2, 1], [2, 2]], [3, 4, 4, 4]),
        # a rotation of four: it goes through
        "rotation": ([[1, 1], [1, 2], [2, 2], [2, 1]], [4, 2, 3, 1]),
        # three movers into one cell
        "three": ([[1, 2], [2, 1], [2, 3]], [2, 4, 3]),
    }
    for name, (starts, actions) in cases.items():
        starts = np.array(starts)
        goals = np.array([[4, i] for i in range(len(starts))])
        inst = Instance(grid, starts, goals, name=name)
        ours = GridEnv(inst)
        theirs = make_env(inst)
        theirs.reset()
        ours.step(np.array(actions))
        theirs.step(list(actions))
        assert np.array_equal(positions(theirs), ours.positions), name


def test_instances_round_trip_through_gridconfig():
    for path in SHIPPED[:6]:
        inst = shipped(path)[3]
        back = from_grid_config(to_grid_config(inst, max_episode_steps=64), inst.name)
        assert np.array_equal(back.map, inst.map)
        assert np.array_equal(back.starts, inst.starts)
        assert np.array_equal(back.goals, inst.goals)
        env = make_env(inst)
        env.reset()
        assert np.array_equal(instance_of_env(env).goals, inst.goals)


def test_the_shipped_sigma_acts_in_pogema_as_in_our_env_and_pogemas_metrics_match_ours():
    """The adapter builds our observation from POGEMA's state: the greedy policy then takes the
    same actions in POGEMA as in GridEnv, and POGEMA's CSR / ISR / SoC / makespan are our SR /
    AR / sum of costs / steps."""
    policy = SigmaPolicy.load(precision="float32")
    for n, shield in ((8, "none"), (16, "pibt")):
        inst = next(c.instance for c in family_instances("mazes", n, limit=12)
                    if not np.all(c.instance.starts == c.instance.goals, axis=1).any())
        env = make_env(inst, max_episode_steps=64)
        env.reset()
        agent = PogemaSigmaAgent(policy, shield=shield)
        agent.reset(env)
        # the same network acting in our env, as sigma.eval rolls it out
        ours_policy = SigmaPolicy(policy.network, precision="float32")
        ours_policy.reset()
        ours = GridEnv(inst, max_steps=64, **policy.env_options())
        guard = None if shield == "none" else Shield(None, inst, mode=shield, seed=0)
        (obs, pos), done, metrics = ours.observe(), False, {}
        while not done:
            actions = ours_policy.act(obs, pos)
            if guard is not None:
                actions = guard.correct(ours_policy.last_q, pos)
            theirs = agent.act(env)
            assert theirs == actions.tolist(), f"step {ours.steps}"
            (obs, pos), _, done, _ = ours.step(actions)
            _, _, terminated, truncated, infos = env.step(theirs)
            assert np.array_equal(positions(env), ours.positions)
            assert (all(terminated) or all(truncated)) == done
            metrics = infos[0].get("metrics", metrics)
        success = bool(ours.on_goal.all())
        assert metrics["CSR"] == float(success)
        assert metrics["ISR"] == pytest.approx(ours.on_goal.mean())
        assert metrics["SoC"] == ours.sum_of_costs
        assert metrics["makespan"] == ours.steps or not success


def test_pogemas_soc_counts_an_agent_that_starts_on_its_goal_1_where_ours_counts_0():
    grid = np.zeros((3, 4), dtype=np.int8)
    inst = Instance(grid, np.array([[0, 0], [2, 3]]), np.array([[0, 2], [2, 3]]))
    ours, theirs = GridEnv(inst), make_env(inst)
    theirs.reset()
    for _ in range(2):
        ours.step(np.array([4, 0]))
        _, _, terminated, _, infos = theirs.step([4, 0])
    assert ours.done and all(terminated)
    assert ours.sum_of_costs == 2 and infos[0]["metrics"]["SoC"] == 2 + 1


def test_the_agent_refuses_an_env_under_other_rules():
    inst = family_instances("random", 4, limit=1)[0].instance
    for rules in ({"collision_system": "priority"}, {"on_target": "finish"}):
        env = make_env(inst, **rules)
        env.reset()
        with pytest.raises(ValueError, match="PogemaSigmaAgent acts under POGEMA_RULES"):
            PogemaSigmaAgent(SigmaPolicy.from_preset("tiny")).reset(env)


def test_compare_pairs_runs_on_pogema_families(tmp_path, capsys):
    from sigma.eval.__main__ import main
    from sigma.eval.compare import main as compare_main

    for name in ("pibt", "lacam"):
        assert main(["--planner", name, "--testset", "pogema-mazes", "--agents", "8",
                     "--limit", "4", "--quiet", "--json", str(tmp_path / f"{name}.json")]) == 0
    capsys.readouterr()
    assert compare_main([str(tmp_path / "pibt.json"), str(tmp_path / "lacam.json")]) == 0
    assert "paired on 4 common instances" in capsys.readouterr().out


def test_pogema_families_and_other_test_sets_need_one_step_limit(capsys):
    from sigma.eval.__main__ import main

    assert main(["--planner", "pibt", "--testset", "pogema-mazes", "room-20-8",
                 "--agents", "8"]) == 2
    assert "pogema-mazes runs 128 steps" in capsys.readouterr().err
    # A set of another agent count beside a family is refused, not silently run at its own
    assert main(["--planner", "pibt", "--testset", "pogema-mazes", "room-20-16",
                 "--agents", "8", "--max-steps", "128"]) == 2
    assert ("--agents 8 leaves out the instances of room-20-16.npz (16 agents)"
            in capsys.readouterr().err)


def test_map_families_are_pogemas_validation_maps_with_pogemas_agent_placement():
    for family in FAMILIES:
        maps = family_maps(family)
        assert len(maps) == 128 and all(f"validation-{family}-seed-" in k for k in maps)
        cases = family_instances(family, 32, limit=4)
        for case in cases:
            h, w = case.instance.shape
            assert 17 <= h <= 21 and 17 <= w <= 21 and case.instance.n_agents == 32
            config = GridConfig(map=maps[case.map_name], num_agents=32, seed=0,
                                on_target="nothing", collision_system="soft")
            env = pogema.pogema_v0(grid_config=config)
            env.reset()
            assert np.array_equal(positions(env), case.instance.starts)


def test_malformed_gridconfigs_are_refused_with_what_and_where():
    grid = [[0, 0, 0], [0, 1, 0], [0, 0, 0]]
    on_obstacle = GridConfig(map=grid, agents_xy=[[0, 0], [1, 1]], targets_xy=[[2, 2], [0, 2]])
    with pytest.raises(InstanceError, match=r"bad.yaml: agent 1's start \(1, 1\) is on an obstacle"):
        from_grid_config(on_obstacle, "bad.yaml")
    crowded = GridConfig(map=grid, num_agents=20, seed=0)
    with pytest.raises(InstanceError, match="POGEMA cannot place the agents"):
        from_grid_config(crowded)
    with pytest.raises(TypeError, match="pogema.GridConfig"):
        from_grid_config({"map": grid})
    with pytest.raises(TypeError, match="sigma.grid.Instance"):
        to_grid_config(grid)
    with pytest.raises(ValueError, match="unknown POGEMA map family 'warehouse'"):
        family_maps("warehouse")
    with pytest.raises(ValueError, match="shield"):
        PogemaSigmaAgent(shield="lacam")


def test_sigma_eval_takes_pogemas_families_with_pogemas_step_limit_and_sum_of_costs(
        tmp_path, capsys):
    import json

    from sigma.eval.__main__ import main

    out_json = tmp_path / "eval.json"
    assert main(["--planner", "pibt", "lacam", "--testset", "pogema-random", "pogema-mazes",
                 "--agents", "8", "16", "--limit", "3", "--json", str(out_json),
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "SoC" in out and "POGEMA random (17-21 x 17-21) maps with 8, 16 agents" in out
    data = json.loads(out_json.read_text())
    assert data["config"]["max_steps"] == 128
    for report in data["reports"]:
        assert len(report["episodes"]) == 2 * 2 * 3
        for e in report["episodes"]:
            assert e["testset"] in ("pogema-random", "pogema-mazes")
            assert e["success"] and isinstance(e["sum_of_costs"], int)
    # the planners' SoC as POGEMA counts it: replay PIBT's plan in POGEMA
    case = family_instances("random", 8, limit=1)[0]
    plan = make_planner("pibt").plan(case.instance, time_limit=10).plan
    env = make_env(case.instance, max_episode_steps=128)
    env.reset()
    deltas = {tuple(d): a for a, d in enumerate(ACTION_DELTAS.tolist())}
    for t in range(plan.makespan):
        step = plan.paths[t + 1] - plan.paths[t]
        _, _, terminated, _, infos = env.step([deltas[tuple(d)] for d in step.tolist()])
    assert all(terminated)
    first = next(e for e in data["reports"][0]["episodes"]
                 if e["testset"] == "pogema-random" and e["index"] == 0 and e["n_agents"] == 8)
    assert infos[0]["metrics"]["SoC"] == first["sum_of_costs"] == plan.sum_of_costs
