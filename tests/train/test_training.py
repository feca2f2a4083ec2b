"""Config, curriculum, the loss terms, and short seeded training runs."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from sigma.grid import ACTION_DELTAS, GridEnv
from sigma.planners.plan import PlanResult
from sigma.policy import SigmaPolicy
from sigma.train import (
    Actor,
    Curriculum,
    Learner,
    SequenceReplay,
    TrainConfig,
    actor_epsilon,
    actor_roles,
    build_network,
    train_inline,
)
from sigma.train.runner import evaluate

SMOKE = dict(preset="tiny", start_agents=2, max_agents=3, start_size=10, max_size=10,
             num_actors=1, demo_actors=1, batch_size=16, seq_len=4, max_episode_steps=64,
             log_every_s=1e9, lr=1e-3, target_update_every=200)


def test_defaults_are_the_authors_values():
    cfg = TrainConfig()
    assert (cfg.gamma, cfg.n_step, cfg.seq_len, cfg.target_update_every, cfg.grad_clip) == \
        (0.99, 2, 16, 2000, 40.0)
    assert (cfg.priority_alpha, cfg.priority_beta, cfg.pass_rate) == (0.6, 0.4, 0.9)
    assert (cfg.start_agents, cfg.start_size, cfg.max_agents, cfg.max_size) == (3, 10, 5, 40)
    assert cfg.network_config.section_weight == 0.001 and cfg.actor_sync_every == 400


def test_yaml_config_rejects_unknown_keys_and_bad_values(tmp_path):
    (tmp_path / "a.yaml").write_text("gamma: 0.9\nlearning_rate: 3\n")
    with pytest.raises(ValueError, match=r"a.yaml: unknown keys \['learning_rate'\]"):
        TrainConfig.from_yaml(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text("variant: foo\n")
    with pytest.raises(ValueError, match=r"b.yaml: variant = 'foo': allowed"):
        TrainConfig.from_yaml(tmp_path / "b.yaml")
    (tmp_path / "c.yaml").write_text("lr_milestones: [10, 20]\nseq_len: 8\n")
    cfg = TrainConfig.from_yaml(tmp_path / "c.yaml")
    assert cfg.lr_milestones == (10, 20) and cfg.seq_len == 8
    for key, value, message in [("snapshot_every", -1, "must be >= 0"),
                                ("checkpoint_every", 0, "must be >= 1"),
                                ("eval_every", 0, "must be >= 1")]:
        (tmp_path / "d.yaml").write_text(f"{key}: {value}\n")
        with pytest.raises(ValueError, match=f"{key} = {value}: {message}"):
            TrainConfig.from_yaml(tmp_path / "d.yaml")


def test_ape_x_epsilons():
    cfg = TrainConfig(num_actors=8)
    eps = [actor_epsilon(cfg, i) for i in range(8)]
    assert eps[0] == pytest.approx(0.4) and eps[-1] == pytest.approx(0.4**8)
    assert all(a > b for a, b in zip(eps, eps[1:], strict=False))


def test_curriculum_unlocks_more_agents_and_larger_maps_at_the_pass_rate():
    cfg = TrainConfig(start_agents=2, max_agents=3, start_size=10, max_size=15, pass_window=10)
    below = Curriculum(cfg)
    for k in range(10):
        below.record((2, 10), k > 1)  # 80 %: short of 0.9
    assert below.settings == [(2, 10)]
    cur = Curriculum(cfg)
    for _ in range(9):
        cur.record((2, 10), True)
    assert cur.settings == [(2, 10)]  # a window not yet full does not count
    cur = Curriculum(cfg)
    for k in range(10):
        cur.record((2, 10), k != 0)  # 90 %
    assert cur.settings == [(2, 10), (2, 15), (3, 10)]
    assert not cur.finished
    for setting in [(2, 15), (3, 15)]:
        cur.results.setdefault(setting, type(cur.results[(2, 10)])(maxlen=10))
        for _ in range(10):
            cur.record(setting, True)
    assert cur.finished
    restored = Curriculum(cfg)
    restored.load_state_dict(cur.state_dict())
    assert restored.settings == cur.settings


def _batch(cfg, demo: bool, setting: tuple[int, int] = (2, 10)):
    actor = Actor(cfg, 0, None, role="expert", seed=0)
    replay = SequenceReplay(10_000, cfg.seq_len, cfg.n_step, cfg.gamma, seed=0)
    for _ in range(3):
        ep = actor.play(setting)
        ep.demo = demo
        replay.add(ep)
    return replay.sample(cfg.batch_size, cfg.max_agents)


def test_learner_update_reports_the_loss_terms_and_learns_a_fixed_batch():
    cfg = TrainConfig(**SMOKE)
    learner = Learner(cfg)
    batch = _batch(cfg, demo=True)
    td0, s0 = learner.update(batch)
    for _ in range(30):
        _, s = learner.update(batch)
    assert set(s0) >= {"loss", "loss_q", "l_sec", "loss_demo"}
    assert s0["loss_demo"] > 0 and td0.shape == (cfg.batch_size,)
    assert s["loss"] < s0["loss"]


def test_margin_loss_only_on_demonstrations_and_section_loss_only_for_sheaf_variants():
    cfg = TrainConfig(**{**SMOKE, "variant": "dhc"})
    _, stats = Learner(cfg).update(_batch(cfg, demo=False))
    assert stats["loss_demo"] == 0.0
    # DHC has no section loss term: the total is the Q loss alone.
    assert stats["loss"] == pytest.approx(stats["loss_q"])


@pytest.mark.parametrize("all_agents", [False, True], ids=["focus-agent", "all-agents"])
def test_sigma_loss_is_double_dqn_huber_plus_section_and_margin_terms(all_agents):
    """The loss assembled by hand from the networks' outputs before the step: the n-step double
    DQN target (online argmax, target value), the importance weights, the trained agents, plus
    Lambda * l_sec and the margin term; and the target network follows the online one every
    `target_update_every` updates."""
    import dataclasses

    from sigma.policy import fov_mask, section_loss
    from sigma.train.learner import unroll

    cfg = TrainConfig(**{**SMOKE, "network": {"section_weight": 0.5}, "target_update_every": 2,
                         "train_all_agents": all_agents})
    torch.manual_seed(0)
    learner = Learner(cfg)
    with torch.no_grad():  # a target network that disagrees with the online one
        for p in learner.target.parameters():
            p.add_(0.3 * torch.randn_like(p))
    batch = _batch(cfg, demo=True)
    rng = np.random.default_rng(0)
    batch = dataclasses.replace(batch, weights=rng.uniform(0.2, 1.0, cfg.batch_size)
                                .astype(np.float32))
    obs, pos, valid = (torch.from_numpy(x) for x in (batch.obs, batch.pos, batch.valid))
    t, n = torch.from_numpy(batch.t_index), torch.from_numpy(batch.n_index)
    with torch.no_grad():
        q_on, m_on = unroll(learner.net, obs, pos, valid, n, bf16_encoder=False)
        q_tg, _ = unroll(learner.target, obs, pos, valid, n, bf16_encoder=False)
    rows = torch.arange(cfg.batch_size)
    if all_agents:
        trained, act = valid, torch.from_numpy(batch.actions)
        ret, label = torch.from_numpy(batch.returns), torch.from_numpy(batch.labels)
    else:
        trained = torch.zeros_like(valid)
        trained[:, 0] = True
        act = torch.from_numpy(batch.action)[:, None].expand_as(valid)
        ret = torch.from_numpy(batch.ret)[:, None].expand_as(valid)
        label = torch.from_numpy(batch.labels)[:, :1].expand_as(valid)
    q = q_on[rows, t]
    q_next = q_tg[rows, n].gather(2, q_on[rows, n].argmax(-1, keepdim=True))[..., 0]
    y = ret + torch.from_numpy(batch.discount)[:, None] * q_next
    err = (q.gather(2, act[..., None])[..., 0] - y).abs()
    huber = torch.where(err < 1.0, 0.5 * err**2, err - 0.5)  # kappa 1
    w = torch.from_numpy(batch.weights)[:, None].expand_as(err)
    loss_q = (w * huber)[trained].mean()
    l_sec = section_loss(m_on[rows, t], fov_mask(pos[rows, t], cfg.network_config.obs_radius, valid), valid)
    margin = torch.full_like(q, cfg.demo_margin).scatter(2, label[..., None], 0.0)
    loss_e = ((q + margin).max(-1).values - q.gather(2, label[..., None])[..., 0])[trained].mean()

    td, stats = learner.update(batch)
    assert stats["loss_q"] == pytest.approx(loss_q.item(), rel=1e-4)
    assert stats["l_sec"] == pytest.approx(l_sec.item(), rel=1e-4) and stats["l_sec"] > 0
    assert stats["loss_demo"] == pytest.approx(loss_e.item(), rel=1e-4) and stats["loss_demo"] > 0
    assert stats["loss"] == pytest.approx(
        loss_q.item() + 0.5 * l_sec.item() + cfg.demo_weight * loss_e.item(), rel=1e-4)
    np.testing.assert_allclose(td, err[:, 0].numpy(), rtol=1e-4, atol=1e-6)
    # The target network: still the perturbed one after update 1, the online one after 2.
    differs = any((a != b).any() for a, b in zip(learner.net.parameters(),
                                                 learner.target.parameters(), strict=True))
    assert differs
    learner.update(batch)
    for a, b in zip(learner.net.parameters(), learner.target.parameters(), strict=True):
        assert torch.equal(a, b)


def test_train_all_agents_trains_every_real_agent_and_no_padding():
    import dataclasses

    cfg = TrainConfig(**SMOKE, train_all_agents=True)
    batch = _batch(cfg, demo=True)
    assert batch.valid.sum(1).min() >= 2  # every sample has agents beside its focus agent
    torch.manual_seed(0)
    initial = Learner(cfg).state_dict()

    def loss_q(batch, all_agents=True):
        learner = Learner(dataclasses.replace(cfg, train_all_agents=all_agents))
        learner.load_state_dict(initial)
        return learner.update(batch)[1]["loss_q"]

    base = loss_q(batch)
    # The other agents' returns change the all-agents loss, and not the focus-only loss.
    shifted = batch.returns.copy()
    shifted[:, 1:] += 5.0
    other = dataclasses.replace(batch, returns=shifted)
    assert loss_q(other) > base + 1.0
    assert loss_q(other, all_agents=False) == pytest.approx(loss_q(batch, all_agents=False))
    # Padded agents never count, whatever their slots hold.
    padded = dataclasses.replace(batch, returns=np.where(batch.valid, batch.returns, 1e6)
                                 .astype(np.float32))
    assert loss_q(padded) == pytest.approx(base)


def test_burn_in_without_gradient_and_bf16_keep_the_forward_values():
    import dataclasses

    cfg = TrainConfig(**SMOKE)
    batch = _batch(cfg, demo=True)
    torch.manual_seed(0)
    base = Learner(cfg)
    losses = {}
    for name, change in {"plain": {}, "burn-in": {"burn_in_no_grad": True},
                         "bf16": {"train_precision": "bfloat16"}}.items():
        learner = Learner(dataclasses.replace(cfg, **change))
        learner.net.load_state_dict(base.net.state_dict())
        learner.target.load_state_dict(base.target.state_dict())
        losses[name] = learner.update(batch)[1]["loss"]
    assert losses["burn-in"] == pytest.approx(losses["plain"], rel=1e-5)
    assert losses["bf16"] == pytest.approx(losses["plain"], rel=0.05)


def test_dqfd_pretraining_comes_before_any_actor(tmp_path):
    cfg = TrainConfig(**SMOKE, learning_starts=10**9, total_updates=6, pretrain_updates=6,
                      pretrain_episodes=4, pretrain_settings=((3, 10), (2, 12)),
                      checkpoint_every=3, eval_every=10**9)
    lines: list[str] = []
    result = train_inline(cfg, tmp_path, emit=lines.append)
    assert result["updates"] == 6
    assert result["env_steps"] == 0  # no actor played: all six updates were on demonstrations
    assert any("pre-training: expert episodes 4/4" in line for line in lines)
    with pytest.raises(ValueError, match="pretrain/demo_settings"):
        TrainConfig(**SMOKE, pretrain_settings=((9, 10),))


def test_expert_actors_play_the_demo_settings():
    from sigma.train.runner import _settings_for

    cfg = TrainConfig(**SMOKE, demo_settings=((3, 12), (2, 14)))
    expert, explorer = Actor(cfg, 1, None, role="expert"), Actor(cfg, 0, build_network(cfg))
    assert _settings_for(expert, cfg, [(2, 10)]) == [(3, 12), (2, 14)]
    assert _settings_for(explorer, cfg, [(2, 10)]) == [(2, 10)]
    plain = TrainConfig(**SMOKE)
    assert _settings_for(expert, plain, [(2, 10)]) == [(2, 10)]
    assert TrainConfig.from_dict({**SMOKE, "demo_settings": [[3, 12]]}).demo_settings == \
        ((3, 12),)


@pytest.mark.slow
def test_a_short_training_run_clearly_beats_the_random_policy(tmp_path):
    cfg = TrainConfig(**SMOKE, learning_starts=1000, total_updates=800, eval_setting=(2, 10),
                      eval_every=10**9, eval_episodes=30, checkpoint_every=400, seed=0)
    torch.manual_seed(0)
    result = train_inline(cfg, tmp_path, updates_per_episode=8, emit=lambda line: None)
    assert result["updates"] == 800
    policy = SigmaPolicy.load(tmp_path / "policy.pt")
    trained = evaluate(cfg, policy.network)

    rng = np.random.default_rng(1)
    actor = Actor(cfg, -1, None, seed=cfg.seed + 12345)  # the same evaluation instances
    random_wins = 0
    for _ in range(30):
        env = actor.new_env((2, 10))
        done = False
        while not done:
            _, _, done, info = env.step(rng.integers(0, 5, env.n_agents))
        random_wins += info.success
    assert trained >= 0.5 and trained >= random_wins / 30 + 0.3, (trained, random_wins)


def test_training_resumes_from_its_checkpoint(tmp_path):
    cfg = TrainConfig(**SMOKE, learning_starts=200, total_updates=10, checkpoint_every=5,
                      eval_every=10**9, snapshot_every=4)
    first = train_inline(cfg, tmp_path, emit=lambda line: None)
    cfg2 = TrainConfig(**{**cfg.to_dict(), "total_updates": 14})
    second = train_inline(cfg2, tmp_path, resume=True, emit=lambda line: None)
    assert first["updates"] == 10 and second["updates"] == 14
    # policy snapshots every 4 updates, across the resume, each loadable with its update count
    snaps = sorted((tmp_path / "snapshots").glob("policy-*.pt"), key=lambda p: int(p.stem[7:]))
    assert [p.name for p in snaps] == ["policy-4.pt", "policy-8.pt", "policy-12.pt"]
    assert [SigmaPolicy.load(p).meta["updates"] for p in snaps] == [4, 8, 12]
    assert not list(tmp_path.rglob("*.tmp"))
    assert second["env_steps"] > first["env_steps"]
    assert "updates 14/14" in (tmp_path / "train.log").read_text()
    bad = TrainConfig(**{**cfg.to_dict(), "variant": "dhc"})
    with pytest.raises(ValueError, match="variant"):
        train_inline(bad, tmp_path, resume=True, emit=lambda line: None)


def test_cli_rejects_a_bad_config_in_one_line(tmp_path):
    (tmp_path / "bad.yaml").write_text("colour: red\n")
    out = subprocess.run([sys.executable, "-m", "sigma.train", "--config",
                          str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=60)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and "Traceback" not in out.stderr
    assert "unknown keys ['colour']" in lines[0] and not (tmp_path / "o").exists()


@pytest.mark.parametrize("case", ["config is a folder", "out is a file"])
def test_cli_refuses_unusable_paths_in_one_line(tmp_path, case):
    (tmp_path / "file").write_text("x")
    args = (["--config", str(tmp_path), "--out", str(tmp_path / "o")] if case == "config is a folder"
            else ["--updates", "1", "--out", str(tmp_path / "file")])
    out = subprocess.run([sys.executable, "-m", "sigma.train", *args],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert ("is a folder, expected a config file" if case == "config is a folder"
            else "is a file, expected a run folder") in out.stderr


def test_cli_variant_overrides_the_recipe_and_resume_keeps_it(tmp_path):
    from sigma.train.__main__ import main
    (tmp_path / "c.yaml").write_text("\n".join(f"{k}: {v}" for k, v in {
        **SMOKE, "variant": "sigma", "learning_starts": 200, "total_updates": 2,
        "eval_every": 10**9}.items()))
    run = ["--config", str(tmp_path / "c.yaml"), "--backend", "inline", "--out", str(tmp_path / "r")]
    assert main([*run, "--variant", "wp"]) == 0
    policy = SigmaPolicy.load(tmp_path / "r" / "policy.pt")
    assert policy.network.config.variant == "wp" and policy.meta["variant"] == "wp"
    # the recipe's own variant (sigma) cannot resume the wp run, nor can another ablation
    for variant in ([], ["--variant", "fi"]):
        assert main([*run, "--resume", "--updates", "3", *variant]) == 2
    assert main([*run, "--resume", "--updates", "3", "--variant", "wp"]) == 0
    assert SigmaPolicy.load(tmp_path / "r" / "policy.pt").meta["updates"] == 3


@pytest.mark.slow
def test_local_processes_train_end_to_end(tmp_path):
    (tmp_path / "c.yaml").write_text("\n".join(f"{k}: {v}" for k, v in {
        **SMOKE, "learning_starts": 200, "total_updates": 6, "checkpoint_every": 3,
        "eval_every": 10**9, "log_every_s": 1}.items()))
    out = subprocess.run([sys.executable, "-m", "sigma.train", "--config", str(tmp_path / "c.yaml"),
                          "--backend", "local", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "done: 6 updates" in out.stdout
    policy = SigmaPolicy.load(tmp_path / "run" / "policy.pt")
    assert policy.meta["updates"] == 6


@pytest.mark.slow
def test_ray_backend_trains_end_to_end(tmp_path):
    pytest.importorskip("ray", reason="the ray extra is not installed")
    from sigma.train.runner import train_ray

    cfg = TrainConfig(**SMOKE, learning_starts=200, total_updates=5, checkpoint_every=5,
                      eval_every=10**9)
    result = train_ray(cfg, tmp_path, emit=lambda line: None)
    assert result["updates"] == 5 and (tmp_path / "policy.pt").is_file()


def test_policy_from_training_drives_the_env(tmp_path):
    cfg = TrainConfig(**SMOKE, learning_starts=200, total_updates=2, eval_every=10**9)
    train_inline(cfg, tmp_path, emit=lambda line: None)
    policy = SigmaPolicy.load(tmp_path / "policy.pt")
    env = Actor(cfg, 0, None, seed=3).new_env((2, 10))
    obs, pos = env.observe()
    assert isinstance(env, GridEnv) and policy.act(obs, pos).shape == (2,)


def test_sigterm_stops_training_with_a_final_checkpoint(tmp_path):
    import signal
    import time

    (tmp_path / "c.yaml").write_text("\n".join(f"{k}: {v}" for k, v in {
        **SMOKE, "learning_starts": 200, "total_updates": 10**6, "checkpoint_every": 10**6,
        "eval_every": 10**9, "log_every_s": 0.5}.items()))
    proc = subprocess.Popen([sys.executable, "-m", "sigma.train", "--config",
                             str(tmp_path / "c.yaml"), "--backend", "inline", "--out",
                             str(tmp_path / "run")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    log = tmp_path / "run" / "train.log"
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until it has made some updates
        if log.exists() and any(" updates " in ln and not ln.split("updates ")[1].startswith("0/")
                                for ln in log.read_text().splitlines()):
            break
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    policy = SigmaPolicy.load(tmp_path / "run" / "policy.pt")
    assert policy.meta["updates"] > 0  # saved at the stop, not only at checkpoint_every


def test_dagger_actor_plays_the_policy_and_records_the_experts_action_in_each_state(monkeypatch):
    import sigma.train.actor as actor_module

    calls: list[tuple[np.ndarray, np.ndarray]] = []

    class RecordingPIBT(actor_module.PIBT):
        def next_actions(self, positions):
            out = super().next_actions(positions)
            calls.append((np.array(positions), out))
            return out

    monkeypatch.setattr(actor_module, "PIBT", RecordingPIBT)
    cfg = TrainConfig(**{**SMOKE, "max_episode_steps": 40}, dagger_actors=1)
    torch.manual_seed(0)
    actor = Actor(cfg, 2, build_network(cfg), role="dagger", seed=3)
    ep = actor.play((3, 10))
    assert not ep.demo and ep.labelled and not ep.counts_for_curriculum
    assert ep.expert.shape == ep.actions.shape == (ep.steps, 3)
    # One expert query per step, from the state the policy reached, in order.
    assert len(calls) == ep.steps
    for t, (positions, labels) in enumerate(calls):
        np.testing.assert_array_equal(positions, ep.pos[t])
        np.testing.assert_array_equal(labels, ep.expert[t])
    # An untrained network does not act like the expert: the labels carry information.
    assert (ep.expert != ep.actions).mean() > 0.3
    with pytest.raises(ValueError, match="actor role 'student'"):
        Actor(cfg, 0, None, role="student")
    with pytest.raises(ValueError, match=r"actor 0 \(dagger\) has no network"):
        Actor(cfg, 0, None, role="dagger").play((2, 10))


def test_dagger_actor_with_lacam_labels_each_state_with_the_first_move_of_its_plan(monkeypatch):
    import sigma.train.actor as actor_module

    plans: list[tuple[np.ndarray, np.ndarray]] = []

    class RecordingLaCAM(actor_module.LaCAMPlanner):
        def plan(self, instance, time_limit=None):
            result = super().plan(instance, time_limit)
            plans.append((instance.starts.copy(), result.plan.paths[:2].copy()))
            return result

    monkeypatch.setattr(actor_module, "LaCAMPlanner", RecordingLaCAM)
    cfg = TrainConfig(**{**SMOKE, "max_episode_steps": 30, "objective": "imitation",
                         "num_actors": 0, "imitation_ties": True}, dagger_actors=1,
                      dagger_expert="lacam")
    torch.manual_seed(0)
    ep = Actor(cfg, 1, build_network(cfg), role="dagger", seed=3).play((3, 10))
    # One plan per step, from the state the policy reached, to the same goals.
    assert len(plans) == ep.steps
    for t, (starts, first_two) in enumerate(plans):
        np.testing.assert_array_equal(starts, ep.pos[t])
        moved = first_two[-1] - first_two[0]  # a plan of makespan 0 has one row: no move
        np.testing.assert_array_equal(moved, ACTION_DELTAS[ep.expert[t]])
    # LaCAM's labels are single moves: the tied set is the label alone.
    np.testing.assert_array_equal(ep.ties, (1 << ep.expert.astype(np.int64)).astype(np.uint8))

    # Where LaCAM finds no plan, PIBT's label stands.
    class Failing(actor_module.LaCAMPlanner):
        def plan(self, instance, time_limit=None):
            return PlanResult("timeout", None, 0.0, "lacam")

    monkeypatch.setattr(actor_module, "LaCAMPlanner", Failing)
    torch.manual_seed(0)
    lacam_failing = Actor(cfg, 1, build_network(cfg), role="dagger", seed=3).play((3, 10))
    torch.manual_seed(0)
    pibt_cfg = TrainConfig(**{**cfg.to_dict(), "dagger_expert": "pibt"})
    pibt = Actor(pibt_cfg, 1, build_network(pibt_cfg), role="dagger", seed=3).play((3, 10))
    np.testing.assert_array_equal(lacam_failing.expert, pibt.expert)
    np.testing.assert_array_equal(lacam_failing.ties, pibt.ties)


def test_dagger_expert_is_checked():
    with pytest.raises(ValueError, match=r"dagger_expert = 'cbs': allowed \['lacam', 'pibt'\]"):
        TrainConfig(**SMOKE, dagger_actors=1, dagger_expert="cbs")
    with pytest.raises(ValueError, match="dagger_expert = 'lacam' labels the DAgger actors"):
        TrainConfig(**SMOKE, dagger_expert="lacam")


def test_margin_loss_pulls_towards_the_labels_not_the_taken_actions():
    import dataclasses

    from sigma.train.learner import unroll

    cfg = TrainConfig(**SMOKE, train_all_agents=True)
    batch = _batch(cfg, demo=True)
    torch.manual_seed(0)
    initial = Learner(cfg).state_dict()

    def loss_demo(batch):
        learner = Learner(cfg)
        learner.load_state_dict(initial)
        return learner.update(batch)[1]["loss_demo"]

    def expected(batch):
        learner = Learner(cfg)
        learner.load_state_dict(initial)
        with torch.no_grad():
            q_seq, _ = unroll(learner.net, torch.from_numpy(batch.obs),
                              torch.from_numpy(batch.pos), torch.from_numpy(batch.valid),
                              torch.from_numpy(batch.n_index))
        q = q_seq[torch.arange(len(batch.t_index)), torch.from_numpy(batch.t_index)].numpy()
        labels = batch.labels
        margin = np.where(np.arange(5) == labels[..., None], 0.0, cfg.demo_margin)
        per = (q + margin).max(-1) - np.take_along_axis(q, labels[..., None], -1)[..., 0]
        return per[batch.valid & batch.demo[:, None]].mean()

    # Expert episodes: the labels are the taken actions.
    np.testing.assert_array_equal(batch.labels[batch.valid], batch.actions[batch.valid])
    assert loss_demo(batch) == pytest.approx(expected(batch), rel=1e-4)
    relabelled = dataclasses.replace(batch, labels=np.where(
        batch.valid, (batch.labels + 2) % 5, 0))
    assert loss_demo(relabelled) == pytest.approx(expected(relabelled), rel=1e-4)
    assert loss_demo(relabelled) != pytest.approx(loss_demo(batch), rel=1e-3)


def test_actor_roles_and_a_short_run_with_a_dagger_actor(tmp_path):
    cfg = TrainConfig(**SMOKE, dagger_actors=1, demo_settings=((2, 10),), learning_starts=100,
                      total_updates=4, checkpoint_every=10**9, eval_every=10**9)
    assert actor_roles(cfg) == [(0, "explore"), (1, "expert"), (2, "dagger")]
    result = train_inline(cfg, tmp_path, emit=lambda line: None)
    assert result["updates"] == 4
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    # Every actor played 2 agents on 10 x 10 in turn; only the exploring actor's episodes
    # count towards the curriculum's pass rate.
    episodes = state["counters"]["episodes"]
    assert episodes % 3 == 0 and len(state["curriculum"]["2x10"]) == episodes // 3
    with pytest.raises(ValueError, match="dagger_actors must be >= 0"):
        TrainConfig(**SMOKE, dagger_actors=-1)
    with pytest.raises(ValueError, match="dagger_epsilon"):
        TrainConfig(**SMOKE, dagger_epsilon=1.5)


def test_every_shipped_recipe_is_a_valid_config():
    from pathlib import Path

    import sigma.train

    recipes = sorted((Path(sigma.train.__file__).parent / "recipes").glob("*.yaml"))
    assert len(recipes) >= 8
    root = Path(sigma.train.__file__).resolve().parents[2]
    for path in recipes:
        cfg = TrainConfig.from_yaml(path)
        assert cfg.variant in path.name.split("-")[0], path.name
        # a warm start names a file the repository keeps, not one that later moves under it
        assert not cfg.init_policy or (root / cfg.init_policy).is_file(), path.name
        assert cfg.init_policy != "sigma/policy/weights/sigma.pt", path.name
    dagger = TrainConfig.from_yaml(recipes[0].parent / "sigma-small-dagger.yaml")
    assert dagger.dagger_actors == 1 and dagger.total_updates == 17000
    crowd = TrainConfig.from_yaml(recipes[0].parent / "sigma-small-crowd.yaml")
    assert crowd.max_agents == 32 and [32, 40] in map(list, crowd.demo_settings)
    assert crowd.total_updates == 22000


def test_imitation_objective_is_cross_entropy_on_the_labels_and_learns_them():
    import dataclasses

    import torch.nn.functional as F

    from sigma.train.learner import unroll

    cfg = TrainConfig(**{**SMOKE, "objective": "imitation", "train_all_agents": True,
                         "lr": 3e-3, "seq_len": 6, "imitation_burn_in": 2, "num_actors": 0})
    batch = _batch(cfg, demo=True)
    # Expert episodes: each step's label is the action taken there.
    for b in range(cfg.batch_size):
        n = int(batch.valid[b].sum())
        assert (batch.step_labels[b, batch.t_index[b], :n] == batch.actions[b, :n]).all()
        assert (batch.step_labels[b, :, n:] == -1).all()
    assert (batch.seq_start == 0).any() and (batch.seq_start > 0).any()
    torch.manual_seed(0)
    learner = Learner(cfg)
    with torch.no_grad():
        q_seq, _ = unroll(learner.net, torch.from_numpy(batch.obs), torch.from_numpy(batch.pos),
                          torch.from_numpy(batch.valid), torch.from_numpy(batch.t_index))
    # Naive: every labelled agent-step from the first trained step to the sampled one; a
    # sequence cut from inside an episode spends its first 2 steps warming up the GRU.
    terms = []
    for b in range(cfg.batch_size):
        first = 0 if batch.seq_start[b] == 0 else min(2, int(batch.t_index[b]))
        for s in range(first, int(batch.t_index[b]) + 1):
            for a in np.flatnonzero(batch.valid[b]):
                if batch.step_labels[b, s, a] >= 0:
                    terms.append(F.cross_entropy(q_seq[b, s, a][None],
                                                 torch.tensor([batch.step_labels[b, s, a]])))
    priorities, first_stats = learner.update(batch)
    assert first_stats["labels"] == len(terms) > 2 * int(batch.valid.sum())
    assert first_stats["loss_demo"] == pytest.approx(float(torch.stack(terms).mean()), rel=1e-4)
    assert set(first_stats) >= {"loss", "loss_demo", "l_sec", "agree"}
    assert "loss_q" not in first_stats
    assert priorities.shape == (cfg.batch_size,) and (priorities > 0).all()
    for _ in range(60):
        _, stats = learner.update(batch)
    assert stats["loss_demo"] < 0.5 * first_stats["loss_demo"]
    assert stats["agree"] > first_stats["agree"]
    # Unlabelled samples (exploring actors' episodes) teach nothing under imitation.
    unlabelled = dataclasses.replace(batch, step_labels=np.full_like(batch.step_labels, -1))
    assert Learner(cfg).update(unlabelled)[1]["loss_demo"] == 0.0
    with pytest.raises(ValueError, match="objective"):
        TrainConfig(**{**SMOKE, "objective": "bc", "num_actors": 0})
    with pytest.raises(ValueError, match="needs demo_actors or dagger_actors"):
        TrainConfig(**{**SMOKE, "objective": "imitation", "demo_actors": 0})
    with pytest.raises(ValueError, match="no exploring actors"):
        TrainConfig(**{**SMOKE, "objective": "imitation"})  # SMOKE has an exploring actor


def test_tied_labels_make_the_loss_the_sets_probability():
    import dataclasses

    import torch.nn.functional as F

    from sigma.train.learner import unroll

    base = {**SMOKE, "objective": "imitation", "train_all_agents": True, "seq_len": 6,
            "imitation_burn_in": 2, "num_actors": 0}
    cfg = TrainConfig(**base, imitation_ties=True)
    batch = _batch(cfg, demo=True)
    labels = batch.step_labels.clip(min=0)
    alone = dataclasses.replace(batch, step_ties=np.where(batch.step_labels >= 0, 1 << labels, 0))
    # With every tie set only its label, the loss is the plain cross-entropy's.
    torch.manual_seed(0)
    plain = Learner(TrainConfig(**base)).update(batch)[1]
    torch.manual_seed(0)
    single = Learner(cfg).update(alone)[1]
    assert single["loss_demo"] == pytest.approx(plain["loss_demo"], rel=1e-5)
    assert single["agree_ties"] == pytest.approx(single["agree"])
    # Every action accepted: nothing to learn, and the greedy action always agrees.
    everything = dataclasses.replace(batch, step_ties=np.where(batch.step_labels >= 0, 31, 0))
    stats = Learner(cfg).update(everything)[1]
    assert abs(stats["loss_demo"]) < 1e-5 and stats["agree_ties"] == 1.0
    # Label and one other: -log(p(label) + p(other)), agent-step by agent-step.
    other = (labels + 1) % 5
    pair = dataclasses.replace(batch, step_ties=np.where(batch.step_labels >= 0,
                                                         (1 << labels) | (1 << other), 0))
    torch.manual_seed(0)
    learner = Learner(cfg)
    with torch.no_grad():
        q_seq, _ = unroll(learner.net, torch.from_numpy(pair.obs), torch.from_numpy(pair.pos),
                          torch.from_numpy(pair.valid), torch.from_numpy(pair.t_index))
    p = F.softmax(q_seq, dim=-1)
    terms = []
    for b in range(cfg.batch_size):
        first = 0 if pair.seq_start[b] == 0 else min(2, int(pair.t_index[b]))
        for s in range(first, int(pair.t_index[b]) + 1):
            for a in np.flatnonzero(pair.valid[b]):
                if pair.step_labels[b, s, a] >= 0:
                    terms.append(-torch.log(p[b, s, a, labels[b, s, a]]
                                            + p[b, s, a, other[b, s, a]]))
    assert learner.update(pair)[1]["loss_demo"] == pytest.approx(
        float(torch.stack(terms).mean()), rel=1e-4)
    with pytest.raises(ValueError, match="imitation_ties: true is a loss of objective"):
        TrainConfig(**SMOKE, imitation_ties=True)


@pytest.mark.parametrize("outranked_weight", [1.0, 3.0], ids=["blocked", "blocked+outranked"])
def test_blocked_weight_weighs_the_cross_entropy_where_an_agent_is_blocked(outranked_weight):
    import torch.nn.functional as F

    from sigma.train.learner import unroll

    base = {**SMOKE, "objective": "imitation", "train_all_agents": True, "seq_len": 6,
            "imitation_burn_in": 2, "num_actors": 0, "max_agents": 8,
            "network": {"priority_channel": outranked_weight != 1}}
    cfg = TrainConfig(**base, imitation_blocked_weight=4.0,
                      imitation_outranked_weight=outranked_weight)
    batch = _batch(cfg, demo=True, setting=(8, 10))
    torch.manual_seed(0)
    learner = Learner(cfg)
    with torch.no_grad():
        q_seq, _ = unroll(learner.net, torch.from_numpy(batch.obs), torch.from_numpy(batch.pos),
                          torch.from_numpy(batch.valid), torch.from_numpy(batch.t_index))
    # Naive: blocked when one of the four neighbour cells holds an agent and is closer to goal;
    # outranked when every such agent is marked in the priority channel.
    r = batch.obs.shape[-1] // 2
    terms, weights, n_blocked, n_outranked = [], [], 0, 0
    for b in range(cfg.batch_size):
        first = 0 if batch.seq_start[b] == 0 else min(2, int(batch.t_index[b]))
        for s in range(first, int(batch.t_index[b]) + 1):
            for a in np.flatnonzero(batch.valid[b]):
                if batch.step_labels[b, s, a] < 0:
                    continue
                o = batch.obs[b, s, a]
                blockers = [(r + dr, r + dc) for d, (dr, dc)
                            in enumerate([(-1, 0), (1, 0), (0, -1), (0, 1)])
                            if o[2 + d, r, r] and o[0, r + dr, r + dc]]
                stuck = bool(blockers)
                ahead = stuck and outranked_weight != 1 and all(o[6, i, j] for i, j in blockers)
                n_blocked += stuck
                n_outranked += ahead
                weights.append((4.0 if stuck else 1.0) * (outranked_weight if ahead else 1.0))
                terms.append(F.cross_entropy(q_seq[b, s, a][None],
                                             torch.tensor([batch.step_labels[b, s, a]])))
    assert 0 < n_blocked < len(terms)  # the smoke batch has both kinds
    w = torch.tensor(weights)
    stats = learner.update(batch)[1]
    assert stats["loss_demo"] == pytest.approx(float((torch.stack(terms) * w).sum() / w.sum()),
                                               rel=1e-4)
    assert stats["blocked"] == pytest.approx(n_blocked / len(terms))
    assert 0.0 <= stats["agree_blocked"] <= 1.0
    if outranked_weight != 1:
        assert 0 < n_outranked < n_blocked  # both kinds of blocked states
        assert stats["outranked"] == pytest.approx(n_outranked / len(terms))
        assert 0.0 <= stats["agree_outranked"] <= 1.0
    else:
        assert "outranked" not in stats
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match="imitation_blocked_weight"):
            TrainConfig(**base, imitation_blocked_weight=bad)
        with pytest.raises(ValueError, match="imitation_outranked_weight"):
            TrainConfig(**base, imitation_outranked_weight=bad)
    with pytest.raises(ValueError, match="imitation_blocked_weight is a weight of objective"):
        TrainConfig(**SMOKE, imitation_blocked_weight=2.0)
    with pytest.raises(ValueError, match="imitation_outranked_weight reads the priority channel"):
        TrainConfig(**{**base, "network": {}}, imitation_outranked_weight=2.0)


def test_actors_label_ties_where_the_recipe_asks():
    cfg = TrainConfig(**{**SMOKE, "max_episode_steps": 40, "objective": "imitation",
                         "num_actors": 0, "imitation_ties": True}, dagger_actors=1)
    torch.manual_seed(0)
    dagger = Actor(cfg, 1, build_network(cfg), role="dagger", seed=3).play((3, 10))
    demo = Actor(cfg, 0, None, role="expert", seed=4).play((3, 10))
    for ep, label in ((dagger, dagger.expert), (demo, demo.actions)):
        assert ep.ties is not None and ep.ties.shape == ep.actions.shape
        assert ((ep.ties >> label) & 1).all()
    assert not Actor(TrainConfig(**SMOKE), 0, None, role="expert", seed=4).play((3, 10)).ties


def test_priority_channel_recipe_widens_a_six_channel_policy_and_trains_on_seven(tmp_path):
    from sigma.grid import room_map, sample_instance
    from sigma.policy import load_checkpoint

    six = SigmaPolicy.from_preset("tiny", seed=3)
    six.save(tmp_path / "six.pt")
    cfg = TrainConfig(**{**SMOKE, "network": {"priority_channel": True}, "objective": "imitation",
                         "num_actors": 0, "dagger_actors": 1, "demo_settings": ((3, 10),),
                         "init_policy": str(tmp_path / "six.pt"), "learning_starts": 50,
                         "total_updates": 3, "checkpoint_every": 10**9, "eval_every": 10**9})
    learner = Learner(cfg)
    from sigma.train.runner import init_from_policy
    init_from_policy(cfg, learner)
    # Zero weights on the new channel: the widened network decides as the six-channel one.
    inst = sample_instance(room_map(12, seed=1), 5, seed=1)
    obs7, pos = GridEnv(inst, priority_channel=True).observe()
    wide = SigmaPolicy(learner.net)
    np.testing.assert_array_equal(wide.act(obs7, pos), six.act(obs7[:, :6], pos))
    np.testing.assert_allclose(wide.last_q, six.last_q, atol=1e-5)
    assert wide.env_options() == {"obs_radius": 4, "priority_channel": True, "stuck_steps": 0,
                                  "claim_channel": False}
    result = train_inline(cfg, tmp_path / "run", emit=lambda line: None)
    assert result["updates"] == 3
    network, _ = load_checkpoint(tmp_path / "run" / "policy.pt")
    assert network.config.priority_channel and network.encoder[0].in_channels == 7
    # A resumed run must keep the input it was trained on.
    with pytest.raises(ValueError, match="different network: priority_channel = True"):
        train_inline(TrainConfig(**{**SMOKE, "total_updates": 4}), tmp_path / "run",
                     resume=True, emit=lambda line: None)


def test_stuck_channel_recipe_widens_a_seven_channel_policy_and_its_actors_see_eight(tmp_path):
    from sigma.grid import STUCK_CHANNEL, room_map, sample_instance
    from sigma.policy import SigmaNetwork, preset

    torch.manual_seed(3)
    seven = SigmaPolicy(SigmaNetwork(preset("tiny", "sigma", priority_channel=True)))
    seven.save(tmp_path / "seven.pt")
    network = {"priority_channel": True, "stuck_steps": 4}
    cfg = TrainConfig(**{**SMOKE, "network": network, "objective": "imitation",
                         "num_actors": 0, "dagger_actors": 1, "demo_settings": ((3, 10),),
                         "init_policy": str(tmp_path / "seven.pt")})
    learner = Learner(cfg)
    from sigma.train.runner import init_from_policy
    init_from_policy(cfg, learner)
    inst = sample_instance(room_map(12, seed=1), 5, seed=1)
    env = GridEnv(inst, priority_channel=True, stuck_steps=4)
    for _ in range(5):  # everyone waits: the stuck channel lights up after 4 steps
        (obs8, pos), *_ = env.step(np.zeros(5, dtype=np.int64))
    off = ~env.on_goal
    assert off.any() and obs8[off, STUCK_CHANNEL, 4, 4].all()
    wide = SigmaPolicy(learner.net)
    np.testing.assert_array_equal(wide.act(obs8, pos), seven.act(obs8[:, :7], pos))
    np.testing.assert_allclose(wide.last_q, seven.last_q, atol=1e-5)
    assert wide.env_options()["stuck_steps"] == 4
    actor_env = Actor(cfg, 0, learner.net, role="dagger", seed=0).new_env((3, 10))
    assert actor_env.stuck_steps == 4 and actor_env.observe()[0].shape[1] == 8
    with pytest.raises(ValueError, match="stuck_steps: the stuck channel comes after"):
        TrainConfig(**{**SMOKE, "network": {"stuck_steps": 4}})


def test_claim_channel_recipe_widens_a_seven_channel_policy_and_its_actors_see_claims(tmp_path):
    from sigma.grid import room_map, sample_instance
    from sigma.policy import SigmaNetwork, preset

    torch.manual_seed(4)
    seven = SigmaPolicy(SigmaNetwork(preset("tiny", "sigma", priority_channel=True)))
    seven.save(tmp_path / "seven.pt")
    cfg = TrainConfig(**{**SMOKE, "network": {"priority_channel": True, "claim_channel": True},
                         "objective": "imitation", "num_actors": 0, "dagger_actors": 1,
                         "demo_settings": ((3, 10),), "init_policy": str(tmp_path / "seven.pt")})
    learner = Learner(cfg)
    from sigma.train.runner import init_from_policy
    init_from_policy(cfg, learner)
    inst = sample_instance(room_map(12, seed=2), 6, seed=2)
    obs8, pos = GridEnv(inst, priority_channel=True, claim_channel=True).observe()
    assert obs8.shape[1] == 8 and obs8[:, -1].any()
    wide = SigmaPolicy(learner.net)
    np.testing.assert_array_equal(wide.act(obs8, pos), seven.act(obs8[:, :7], pos))
    np.testing.assert_allclose(wide.last_q, seven.last_q, atol=1e-5)
    assert wide.env_options()["claim_channel"] is True
    actor_env = Actor(cfg, 0, learner.net, role="dagger", seed=0).new_env((3, 10))
    assert actor_env.claim_channel and actor_env.observe()[0].shape[1] == 8
    with pytest.raises(ValueError, match="claim_channel must be true or false"):
        TrainConfig(**{**SMOKE, "network": {"claim_channel": 1}})


def test_network_keys_live_in_the_network_config_once(tmp_path):
    cfg = TrainConfig(**{**SMOKE, "network": {"obs_radius": 3, "section_weight": 0.01}})
    net = build_network(cfg)
    assert net.config == cfg.network_config
    assert (net.config.obs_radius, net.config.section_weight, net.config.cnn_channels) == \
        (3, 0.01, 16)  # the tiny preset's width, the recipe's overrides
    env = Actor(cfg, 0, net, role="explore", seed=0).new_env((2, 10))
    assert env.obs_radius == 3
    with pytest.raises(ValueError, match="network: unknown keys \\['obs_radious'\\]"):
        TrainConfig(**{**SMOKE, "network": {"obs_radious": 3}})
    (tmp_path / "old.yaml").write_text("preset: tiny\nobs_radius: 3\nsection_weight: 0.01\n")
    with pytest.raises(ValueError, match=r"obs_radius, section_weight moved under network: .*"
                                         r"network: \{obs_radius: 3, section_weight: 0.01\}"):
        TrainConfig.from_yaml(tmp_path / "old.yaml")


def test_cli_init_warm_starts_from_an_earlier_runs_policy(tmp_path, capsys):
    from sigma.train.__main__ import main
    (tmp_path / "c.yaml").write_text("\n".join(f"{k}: {v}" for k, v in {
        **SMOKE, "variant": "sigma", "learning_starts": 200, "total_updates": 2,
        "eval_every": 10**9}.items()))
    first = ["--config", str(tmp_path / "c.yaml"), "--backend", "inline"]
    assert main([*first, "--out", str(tmp_path / "a")]) == 0
    earlier = SigmaPolicy.load(tmp_path / "a" / "policy.pt")
    # a new run (its folder gone, say) starts from the policy the earlier one left
    assert main([*first, "--out", str(tmp_path / "b"), "--updates", "1",
                 "--init", str(tmp_path / "a" / "policy.pt")]) == 0
    again = SigmaPolicy.load(tmp_path / "b" / "policy.pt")
    assert again.meta["recipe"]["init_policy"] == str(tmp_path / "a" / "policy.pt")
    # one Adam step away from the earlier weights (a fresh network is nowhere near them)
    fresh = type(earlier.network)(earlier.network.config).state_dict()
    for key, value in earlier.network.state_dict().items():
        if value.is_floating_point() and value.ndim >= 2 and value.numel() > 16:  # weights
            step = (value - again.network.state_dict()[key]).abs().max()
            assert step < 0.01 < (value - fresh[key]).abs().max(), key
    capsys.readouterr()
    assert main([*first, "--out", str(tmp_path / "c"), "--init", str(tmp_path / "none.pt")]) == 2
    assert "init_policy: " in capsys.readouterr().err


def test_auto_precision_is_bfloat16_only_where_the_cpu_has_it():
    from sigma.policy.packed import onednn_available
    from sigma.train.learner import uses_bf16

    assert uses_bf16("bfloat16") and not uses_bf16("float32")
    assert uses_bf16("auto") == onednn_available(torch.bfloat16)
    assert Learner(TrainConfig(**SMOKE, train_precision="auto")).bf16 == uses_bf16("auto")
    with pytest.raises(ValueError, match=r"train_precision = 'half': allowed \['auto'"):
        TrainConfig(**SMOKE, train_precision="half")
    from pathlib import Path

    import sigma.train

    recipes = sorted((Path(sigma.train.__file__).parent / "recipes").glob("*.yaml"))
    assert recipes
    for recipe in recipes:
        TrainConfig.from_yaml(recipe)  # every shipped recipe still reads


def test_policy_for_recipe_checks_the_observation_channels(tmp_path):
    from sigma.train import policy_for_recipe

    prio = TrainConfig(**SMOKE, network={"priority_channel": True})
    shipped = policy_for_recipe(prio)  # the shipped SIGMA reads the priority channel
    assert shipped.config.obs_channels == prio.network_config.obs_channels
    with pytest.raises(ValueError, match=r"reads 7 observation channels, the recipe's "
                                         r"observations have 6"):
        policy_for_recipe(TrainConfig(**SMOKE))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.pt"):
        policy_for_recipe(prio, bad)
