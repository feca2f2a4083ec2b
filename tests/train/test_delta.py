"""The DDG loop's delta data (`sigma.train.delta`): the expert's steps from where the policy
loses most, in the same shards the offline learner reads."""

import numpy as np
import pytest

from sigma.grid import GridEnv, Instance, room_map, sample_instance
from sigma.train.config import TrainConfig
from sigma.train.delta import DeltaStats, load_policy, main, run, worst_window
from sigma.train.solutions import RECIPE, list_shards, read_shard, solve

CFG = TrainConfig.from_yaml(RECIPE)
SHIPPED = "sigma/policy/weights/sigma.pt"


def test_the_worst_window_is_the_experts_moves_from_the_policys_own_state():
    from pathlib import Path

    policy = load_policy(CFG, Path(SHIPPED))
    env_options = CFG.network_config.env_options()
    inst = sample_instance(room_map(16, seed=1), 24, seed=1)
    stats = DeltaStats()
    # A threshold below any loss: the worst window is always recorded.
    ep = worst_window(policy, inst, env_options, every=4, horizon=24, window=8,
                      threshold=-100, seed=0, time_limit=2.0, stats=stats)
    assert stats.instances == 1 and stats.windows == 1 and len(stats.losses) == 1
    assert ep is not None and ep.demo and 1 <= ep.steps <= 8 and ep.n_agents == 24
    c = CFG.network_config
    assert ep.obs.shape[2:] == (c.obs_channels, c.fov, c.fov)
    # The labels are one joint LaCAM plan's moves: no two agents in one cell after any step.
    for t in range(1, ep.steps + 1):
        cells = {tuple(p) for p in ep.pos[t]}
        assert len(cells) == ep.n_agents
    # Every view is the one its positions give (agents, obstacles, heuristics): the env copied
    # at the checkpoint observes its agents (a copy cut off from its padded grids saw none).
    for t in range(ep.steps + 1):
        fresh = GridEnv(Instance(inst.map, ep.pos[t].astype(np.int64), inst.goals))
        np.testing.assert_array_equal(ep.obs[t, :, :6], fresh.observe()[0], err_msg=f"step {t}")
    assert ep.obs[:, :, 0].any()
    # The window starts where the policy stood at a checkpoint, not at the instance's start.
    assert stats.losses[0] >= -4
    # A threshold above any loss: nothing recorded.
    none = worst_window(policy, inst, env_options, every=4, horizon=24, window=8,
                        threshold=10_000, seed=0, time_limit=2.0, stats=stats)
    assert none is None and stats.below == 1


def test_run_writes_delta_shards_that_the_learner_reads(tmp_path):
    from pathlib import Path

    written = run(tmp_path, CFG, Path(SHIPPED), ["random-20"], [24], shards=1,
                  cap_bytes=2**30, agent_steps=200, every=8, window=8, threshold=-100,
                  horizon=32, time_limit=1.0, seed=0, reload_s=600, emit=lambda s: None)
    assert written == 1
    (shard,) = list_shards(tmp_path, "delta")
    assert shard.name == "delta-000000.npz"
    episodes = read_shard(shard)
    assert sum(e.steps * e.n_agents for e in episodes) >= 200
    assert all(e.demo and e.steps <= 8 for e in episodes)
    # Resumes after what it has.
    run(tmp_path, CFG, Path(SHIPPED), ["random-20"], [24], shards=2, cap_bytes=2**30,
        agent_steps=100, every=8, window=8, threshold=-100, horizon=32, time_limit=1.0,
        seed=0, reload_s=600, emit=lambda s: None)
    assert [p.name for p in list_shards(tmp_path, "delta")] == ["delta-000000.npz",
                                                                "delta-000001.npz"]


def test_bad_arguments_are_refused_by_name(tmp_path, capsys):
    assert main([str(tmp_path), "--policy", str(tmp_path / "none.pt")]) == 2
    err = capsys.readouterr().err
    assert "--policy" in err and "no such file" in err
    assert main([str(tmp_path), "--policy", SHIPPED, "--every", "0"]) == 2
    assert "every = 0" in capsys.readouterr().err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main([str(tmp_path), "--policy", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err


def test_solve_from_a_state_keeps_the_goals():
    inst = sample_instance(room_map(16, seed=2), 8, seed=2)
    plan = solve(inst, 0)
    assert plan is not None and np.array_equal(plan.paths[-1], inst.goals)


@pytest.mark.parametrize("agents", [[0], []])
def test_agent_counts_must_be_positive(tmp_path, agents):
    from pathlib import Path

    with pytest.raises(ValueError, match="agents"):
        run(tmp_path, CFG, Path(SHIPPED), ["room-40"], agents, 1, 2**30, 10, 4, 4, 3, 8, 1.0,
            0, 600, emit=lambda s: None)
