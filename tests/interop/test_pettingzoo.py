"""The PettingZoo ParallelEnv over GridEnv: PettingZoo's own API and seed tests, the policy
acting through it, and bad input."""

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from sigma.grid import GridEnv, room_map, sample_instance  # noqa: E402
from sigma.interop.pettingzoo_env import SigmaGridParallelEnv, parallel_env  # noqa: E402
from sigma.policy import SigmaPolicy  # noqa: E402


@pytest.mark.parametrize("kwargs", [
    {"map_size": 12, "n_agents": 4, "max_steps": 64},
    {"map_size": 16, "n_agents": 8, "max_steps": 32, "priority_channel": True},
    {"map_size": 16, "n_agents": 8, "max_steps": 32, "priority_channel": True,
     "claim_channel": True},
])
def test_passes_pettingzoos_parallel_api_test(kwargs):
    parallel_api_test(parallel_env(**kwargs), num_cycles=200)


def test_passes_pettingzoos_seed_test():
    parallel_seed_test(lambda: SigmaGridParallelEnv(map_size=12, n_agents=4, max_steps=40),
                       num_cycles=60)


@pytest.mark.parametrize("channels", [{}, {"priority_channel": True, "stuck_steps": 2,
                                          "claim_channel": True}])
def test_observations_lie_in_their_spaces_and_match_gridenv(channels):
    inst = sample_instance(room_map(16, seed=1), 6, seed=1)
    env = SigmaGridParallelEnv(inst, max_steps=20, **channels)
    obs, infos = env.reset(seed=0)
    reference = GridEnv(inst, max_steps=20, **channels)
    assert env.observation_space(env.possible_agents[0])["fov"].shape[0] == 6 + len(channels)
    rng = np.random.default_rng(0)
    while env.agents:
        for agent in env.agents:
            assert env.observation_space(agent).contains(obs[agent])
        fov, pos = env.joint(obs)
        ref_obs, ref_pos = reference.observe()
        assert np.array_equal(fov, ref_obs) and np.array_equal(pos, ref_pos)
        actions = rng.integers(0, 5, inst.n_agents)
        obs, rewards, term, trunc, infos = env.step(
            {a: int(actions[i]) for i, a in enumerate(env.possible_agents)})
        _, ref_rewards, done, info = reference.step(actions)
        assert [rewards[a] for a in env.possible_agents] == pytest.approx(ref_rewards.tolist())
        assert set(term.values()) == {info.success} and set(trunc.values()) == {info.timeout}
        assert [infos[a]["collided"] for a in env.possible_agents] == info.collided.tolist()
    assert env.agents == [] and reference.done


def test_the_shipped_sigma_solves_an_instance_through_the_parallel_api():
    inst = sample_instance(room_map(16, seed=2), 4, seed=2)
    policy = SigmaPolicy.load(precision="float32")
    env = SigmaGridParallelEnv(inst, max_steps=64, render_mode="ansi", **policy.env_options())
    policy.reset()
    obs, _ = env.reset(seed=0)
    assert "#" in env.render() and env.state().shape == (3, 16, 16)
    terminated = {}
    while env.agents:
        actions = policy.act(*env.joint(obs))
        obs, _, terminated, _, infos = env.step(
            {a: int(actions[i]) for i, a in enumerate(env.possible_agents)})
    assert all(terminated.values()) and all(i["on_goal"] for i in infos.values())


def test_seeded_resets_draw_the_same_instances():
    pool = [sample_instance(room_map(12, seed=s), 3, seed=s) for s in range(5)]
    a, b = SigmaGridParallelEnv(pool), SigmaGridParallelEnv(pool)
    for seed in (0, 1, 2):
        oa, _ = a.reset(seed=seed)
        ob, _ = b.reset(seed=seed)
        assert a.env.instance is b.env.instance
        assert all(np.array_equal(oa[k]["fov"], ob[k]["fov"]) for k in oa)


def test_bad_input_is_refused_with_what_and_where():
    inst = sample_instance(room_map(12, seed=0), 3, seed=0)
    with pytest.raises(ValueError, match="same agent count"):
        SigmaGridParallelEnv([inst, sample_instance(room_map(12, seed=0), 4, seed=0)])
    with pytest.raises(TypeError, match=r"instances\[0\]"):
        SigmaGridParallelEnv(["map.txt"])
    with pytest.raises(ValueError, match="render_mode"):
        SigmaGridParallelEnv(inst, render_mode="human")
    env = SigmaGridParallelEnv(inst)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"missing \['agent_2'\]"):
        env.step({"agent_0": 0, "agent_1": 0})
    with pytest.raises(ValueError, match=r"unknown \['robot_9'\]"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_2": 0, "robot_9": 1})
    with pytest.raises(ValueError, match=r"actions\['agent_1'\]: 7 is not an action"):
        env.step({"agent_0": 0, "agent_1": 7, "agent_2": 0})
    with pytest.raises(KeyError, match="unknown agent"):
        env.action_space("agent_3")
    with pytest.raises(ValueError, match="options\\['instance'\\]"):
        env.reset(options={"instance": sample_instance(room_map(12, seed=0), 5, seed=0)})
    with pytest.raises(ValueError, match="at most 12 x 12 cells"):
        env.reset(options={"instance": sample_instance(room_map(16, seed=0), 3, seed=0)})
    assert env.env.steps == 0  # the refused steps changed nothing
