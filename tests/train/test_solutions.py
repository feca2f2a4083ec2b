"""sigma.train.solutions and sigma.train.offline: followed-along LaCAM solutions as shards
(shapes, labels that are the plan's moves, the recipe's observations), a generator that resumes
with the same data, bad shards refused naming the file, and the offline trainer reading them."""

from pathlib import Path

import numpy as np
import pytest

from sigma.grid import GridEnv, room_map, sample_instance
from sigma.train import TrainConfig
from sigma.train.offline import ShardPool, concat, train_offline
from sigma.train.solutions import (
    RECIPE,
    follow,
    generate,
    list_shards,
    main,
    read_shard,
    solve,
    write_shard,
)

SHIPPED = Path(__file__).resolve().parents[2] / "sigma/policy/weights/sigma.pt"


def small_cfg(**over) -> TrainConfig:
    base = TrainConfig.from_yaml(RECIPE).to_dict()
    base.update(init_policy="", learning_starts=50, replay_transitions=20_000, batch_size=4,
                total_updates=3, checkpoint_every=2, snapshot_every=2, eval_every=1000,
                eval_episodes=1, eval_setting=(2, 10), threads_per_process=1, log_every_s=0.0,
                train_precision="float32", max_agents=8, data_reload_every=2)
    base.update(over)
    return TrainConfig.from_dict(base)


@pytest.fixture(scope="module")
def instance():
    rng = np.random.default_rng(3)
    return sample_instance(room_map(14, seed=rng), 5, seed=rng)


def test_followed_episode_records_the_plans_moves_and_the_recipes_views(instance):
    cfg = small_cfg()
    plan = solve(instance, seed=1, tries=2)
    ep = follow(instance, plan, cfg.network_config.env_options())
    assert ep.steps == plan.makespan and ep.n_agents == 5 and ep.demo and ep.success
    assert np.array_equal(ep.actions, plan.actions())  # the labels are the plan's moves
    assert np.array_equal(ep.pos, plan.paths)
    assert ep.obs.shape == (plan.makespan + 1, 5, cfg.network_config.obs_channels, 9, 9)
    env = GridEnv(instance, **cfg.network_config.env_options())  # the same views, step by step
    assert np.array_equal(env.observe()[0], ep.obs[0])
    env.step(plan.actions()[0])
    assert np.array_equal(env.observe()[0], ep.obs[1])
    cut = follow(instance, plan, cfg.network_config.env_options(), steps=3)
    assert cut.steps == 3 and not cut.success


def test_shards_round_trip_and_the_generator_resumes_with_the_same_data(tmp_path):
    cfg = small_cfg()
    kw = dict(families=["room-40", "random-20"], agents=[4, 8], cap_bytes=2**30,
              agent_steps=300, tries=1, time_limit=5.0, seed=7, emit=lambda line: None)
    assert generate(tmp_path / "a", cfg, shards=2, **kw) == 2
    assert generate(tmp_path / "a", cfg, shards=3, **kw) == 1  # resumes at shard 2
    assert generate(tmp_path / "b", cfg, shards=3, **kw) == 3
    names = [p.name for p in list_shards(tmp_path / "a")]
    assert names == ["shard-000000.npz", "shard-000001.npz", "shard-000002.npz"]
    for name in names:
        ours, again = read_shard(tmp_path / "a" / name), read_shard(tmp_path / "b" / name)
        assert sum(ep.steps * ep.n_agents for ep in ours) >= 300
        for x, y in zip(ours, again, strict=True):
            assert np.array_equal(x.obs, y.obs) and np.array_equal(x.actions, y.actions)
            assert x.obs.dtype == bool and x.obs.shape[1:] == (x.n_agents, 7, 9, 9)
            assert x.setting[0] in (4, 8) and x.demo and x.success
    # a cap the folder already holds writes nothing
    assert generate(tmp_path / "a", cfg, shards=None, **{**kw, "cap_bytes": 1}) == 0


def test_bad_shards_are_refused_naming_the_file(tmp_path, instance):
    ep = follow(instance, solve(instance, seed=1), small_cfg().network_config.env_options())
    write_shard(good := tmp_path / "shard-000000.npz", [ep, ep])
    assert [e.steps for e in read_shard(good)] == [ep.steps, ep.steps]
    (junk := tmp_path / "shard-000001.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="shard-000001.npz: not a solution shard"):
        read_shard(junk)
    (cut := tmp_path / "shard-000002.npz").write_bytes(good.read_bytes()[:-200])
    with pytest.raises(ValueError, match="shard-000002.npz"):
        read_shard(cut)
    with np.load(good) as data:
        arrays = {k: data[k] for k in data.files}
    np.savez(short := tmp_path / "short.npz", **{**arrays, "actions": arrays["actions"][:-1]})
    with pytest.raises(ValueError, match="short.npz: arrays do not match its episode table"):
        read_shard(short)
    np.savez(old := tmp_path / "old.npz", **{**arrays, "format": np.array("other/0")})
    with pytest.raises(ValueError, match="old.npz: format 'other/0'"):
        read_shard(old)
    del arrays["pos"]
    np.savez(nopos := tmp_path / "nopos.npz", **arrays)
    with pytest.raises(ValueError, match="nopos.npz: lacks pos"):
        read_shard(nopos)


def test_the_pool_keeps_agent_counts_apart_and_skips_bad_shards(tmp_path, instance):
    cfg = small_cfg()
    ep = follow(instance, solve(instance, seed=1), cfg.network_config.env_options())
    rng = np.random.default_rng(4)
    other = sample_instance(room_map(14, seed=rng), 3, seed=rng)
    ep3 = follow(other, solve(other, seed=1), cfg.network_config.env_options())
    write_shard(tmp_path / "shard-000000.npz", [ep, ep3])
    (tmp_path / "shard-000001.npz").write_bytes(b"junk")
    said = []
    pool = ShardPool(cfg, tmp_path, "solution", 100_000, seed=0, emit=said.append)
    assert pool.fill() == 2 and len(pool) == ep.steps * 5 + ep3.steps * 3
    assert "shard-000001.npz" in said[0] and pool.pick() is None
    assert pool.mass == {5: ep.steps * 5, 3: ep3.steps * 3}
    drawn = [pool.sample(2).valid.shape[1] for _ in range(40)]
    assert set(drawn) == {3, 5}  # one agent count a batch, no padding
    batch = concat([pool.buckets[5].sample(3, 5), pool.buckets[3].sample(2, 3)])
    assert batch.obs.shape[:3] == (5, cfg.seq_len + cfg.n_step, 5)
    assert batch.valid.sum(1).tolist() == [5, 5, 5, 3, 3]
    assert (batch.step_labels[3:, :, 3:] == -1).all()  # padded agents carry no label
    labelled = batch.step_labels[batch.step_labels >= 0]
    assert labelled.size and labelled.max() <= 4


def test_offline_training_reads_the_folder_and_resumes(tmp_path):
    cfg = small_cfg(expert_data=str(tmp_path / "data"))
    assert main(["generate", str(tmp_path / "data"), "--families", "room-40", "--agents", "4",
                 "8", "--shards", "2", "--shard-agent-steps", "300", "--tries", "1"]) == 0
    out = tmp_path / "run"
    result = train_offline(cfg, out, emit=lambda line: None)
    assert result["updates"] == 3 and result["env_steps"] > 0
    assert (out / "checkpoint.pt").is_file() and (out / "snapshots/policy-2.pt").is_file()
    log = (out / "train.log").read_text()
    assert "solution shards" in log and "labels/s" in log
    more = TrainConfig.from_dict({**cfg.to_dict(), "total_updates": 5})
    assert train_offline(more, out, resume=True, emit=lambda line: None)["updates"] == 5


def test_offline_recipes_are_checked():
    with pytest.raises(ValueError, match="expert_data .* needs objective: imitation"):
        small_cfg(expert_data="x", objective="dqn", imitation_blocked_weight=1.0,
                  imitation_outranked_weight=1.0)
    with pytest.raises(ValueError, match="expert_delta_share"):
        small_cfg(expert_data="x", expert_delta_share=1.0)
    with pytest.raises(ValueError, match="no such folder"):
        train_offline(small_cfg(expert_data="/nonexistent/data"), "unused")


def test_the_shipped_policy_reads_the_recipes_observations():
    from sigma.train import policy_for_recipe

    assert policy_for_recipe(TrainConfig.from_yaml(RECIPE), SHIPPED) is not None
