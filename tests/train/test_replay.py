import numpy as np
import pytest

from sigma.train import Episode, SequenceReplay, SumTree


def episode(steps=6, n=3, success=True, demo=False, k=9):
    rng = np.random.default_rng(steps * 10 + n)
    return Episode(
        obs=rng.random((steps + 1, n, 6, k, k)) < 0.3,
        pos=np.stack([np.stack([np.full(n, t), np.arange(n)], -1) for t in range(steps + 1)])
        .astype(np.int16),
        actions=rng.integers(0, 5, (steps, n)).astype(np.uint8),
        rewards=np.tile(np.arange(steps, dtype=np.float32)[:, None], (1, n)) + np.arange(n),
        success=success, demo=demo, setting=(n, 10))


def test_sum_tree_samples_in_proportion_to_priority():
    tree = SumTree(5)
    tree.update(np.arange(5), np.array([1.0, 0.0, 3.0, 0.0, 6.0]))
    assert tree.total == pytest.approx(10.0)
    draws = tree.find(np.random.default_rng(0).random(20000) * tree.total)
    freq = np.bincount(draws, minlength=5) / draws.size
    np.testing.assert_allclose(freq, [0.1, 0.0, 0.3, 0.0, 0.6], atol=0.01)


def test_prioritized_sampling_and_importance_weights_follow_alpha_and_beta():
    """After known TD errors, slots are drawn with P(i) = (|td_i| + eps)^alpha / sum, and each
    sample's weight is (N P(i))^-beta over the batch's largest (Schaul et al. 2016)."""
    replay = SequenceReplay(1000, seq_len=2, n_step=1, gamma=0.9, alpha=0.6, beta=0.4,
                            eps=1e-4, seed=0)
    replay.add(episode(steps=4, n=2))  # 8 agent-transitions, slots 0..7
    td = np.array([0.0, 0.5, 1.0, 2.0, 4.0, 0.1, 3.0, 0.0])
    replay.update_priorities(np.arange(8), td)
    prio = (td + 1e-4) ** 0.6
    want = prio / prio.sum()
    assert replay.max_priority == pytest.approx(4.0 + 1e-4)
    counts = np.zeros(8)
    for _ in range(200):
        batch = replay.sample(32, max_agents=2)
        counts += np.bincount(batch.slots, minlength=8)
        p = want[batch.slots]
        w = (p * 8) ** -0.4
        np.testing.assert_allclose(batch.weights, w / w.max(), rtol=1e-9)
    np.testing.assert_allclose(counts / counts.sum(), want, atol=0.01)
    # A new episode enters at the largest priority seen so far.
    replay.add(episode(steps=1, n=2))
    np.testing.assert_allclose(replay.tree.get(np.arange(8, 10)), (4.0 + 1e-4) ** 0.6)


def test_samples_put_the_focus_agent_first_with_its_n_step_return():
    replay = SequenceReplay(1000, seq_len=4, n_step=2, gamma=0.5, seed=0)
    ep = episode(steps=6, n=3, success=True)
    replay.add(ep)
    batch = replay.sample(64, max_agents=4)
    assert batch.obs.shape == (64, 6, 4, 6, 9, 9) and batch.valid[:, :3].all()
    assert batch.obs.dtype == bool  # the learner converts only real agents' steps to float
    assert not batch.valid[:, 3].any() and not batch.obs[:, :, 3].any()
    for b in range(64):
        slot = batch.slots[b]
        t, a = replay.slot_step[slot], replay.slot_agent[slot]
        start = max(0, t - 3)
        assert batch.t_index[b] == t - start
        np.testing.assert_array_equal(batch.obs[b, batch.t_index[b], 0], ep.obs[t, a])
        order = [a, *(i for i in range(3) if i != a)]
        stop = t + min(2, 6 - t) + 1
        np.testing.assert_array_equal(batch.obs[b, : stop - start, :3], ep.obs[start:stop][:, order])
        assert not batch.obs[b, stop - start :].any()
        assert batch.action[b] == ep.actions[t, a]
        ahead = min(2, 6 - t)
        want = sum(ep.rewards[t + i, a] * 0.5**i for i in range(ahead))
        assert batch.ret[b] == pytest.approx(want)
        terminal = t + ahead == 6
        assert batch.discount[b] == pytest.approx(0.0 if terminal else 0.5**ahead)
        assert batch.n_index[b] == batch.t_index[b] + ahead


def test_a_cut_off_episode_bootstraps_at_its_end():
    replay = SequenceReplay(1000, seq_len=2, n_step=2, gamma=0.9, seed=0)
    replay.add(episode(steps=3, n=1, success=False))
    batch = replay.sample(200, max_agents=1)
    last = replay.slot_step[batch.slots] == 2
    assert last.any() and np.allclose(batch.discount[last], 0.9)


def test_old_episodes_are_evicted_and_capacity_holds():
    replay = SequenceReplay(40, seq_len=2, n_step=1, gamma=0.9, seed=0)
    for _ in range(10):
        replay.add(episode(steps=5, n=2))  # 10 transitions each
    assert len(replay) <= 40 and len(replay.episodes) <= 4
    assert replay.tree.total == pytest.approx(np.count_nonzero(replay.slot_episode >= 0))
    batch = replay.sample(16, max_agents=2)
    replay.update_priorities(batch.slots, np.full(16, 5.0))
    assert replay.max_priority == pytest.approx(5.0 + replay.eps)


def test_bad_use_is_reported():
    replay = SequenceReplay(10, seq_len=2, n_step=1, gamma=0.9)
    with pytest.raises(ValueError, match="empty replay"):
        replay.sample(4, max_agents=2)
    with pytest.raises(ValueError, match="exceeds replay capacity"):
        replay.add(episode(steps=6, n=2))
    replay = SequenceReplay(100, seq_len=2, n_step=1, gamma=0.9)
    replay.add(episode(steps=3, n=3))
    with pytest.raises(ValueError, match="3 agents"):
        replay.sample(4, max_agents=2)


def test_expert_labels_travel_with_their_samples_in_the_focus_agents_order():
    replay = SequenceReplay(1000, seq_len=4, n_step=2, gamma=0.5, seed=0)
    plain, dagger, expert = episode(steps=6, n=3), episode(steps=5, n=3), \
        episode(steps=4, n=2, demo=True)
    dagger.expert = (dagger.actions + 1) % 5  # labels that differ from every taken action
    for ep in (plain, dagger, expert):
        replay.add(ep)
    batch = replay.sample(256, max_agents=4)
    seen = set()
    for b in range(256):
        slot = batch.slots[b]
        eid, t, a = replay.slot_episode[slot], replay.slot_step[slot], replay.slot_agent[slot]
        ep = replay.episodes[int(eid)][0]
        seen.add(id(ep))
        n = ep.n_agents
        order = np.concatenate(([a], np.delete(np.arange(n), a)))
        assert batch.demo[b] == ep.labelled
        start = t - batch.t_index[b]
        assert batch.seq_start[b] == start
        # Every step of the sequence carries its labels (imitation trains them all).
        steps = np.arange(start, min(t + 3, ep.steps))
        source = {id(dagger): dagger.expert, id(expert): ep.actions}.get(id(ep))
        if source is None:
            assert (batch.step_labels[b] == -1).all()
        else:
            np.testing.assert_array_equal(batch.step_labels[b, : steps.size, :n],
                                          source[steps][:, order])
            assert (batch.step_labels[b, steps.size :] == -1).all()
            assert (batch.step_labels[b, :, n:] == -1).all()
        if ep is dagger:
            np.testing.assert_array_equal(batch.labels[b, :n], dagger.expert[t, order])
            assert (batch.labels[b, :n] != batch.actions[b, :n]).all()
        elif ep is expert:
            np.testing.assert_array_equal(batch.labels[b, :n], ep.actions[t, order])
        else:
            assert not batch.labels[b].any()
    assert seen == {id(plain), id(dagger), id(expert)}
    assert not plain.labelled and plain.counts_for_curriculum
    assert dagger.labelled and not dagger.counts_for_curriculum and not dagger.demo


def test_tie_masks_travel_with_their_labels_and_are_checked():
    replay = SequenceReplay(1000, seq_len=4, n_step=2, gamma=0.5, seed=0)
    plain, dagger, expert = episode(steps=6, n=3), episode(steps=5, n=3), \
        episode(steps=4, n=2, demo=True)
    dagger.expert = (dagger.actions + 1) % 5
    dagger.ties = ((1 << dagger.expert) | (1 << ((dagger.expert + 2) % 5))).astype(np.uint8)
    expert.ties = ((1 << expert.actions) | 1).astype(np.uint8)
    for ep in (plain, dagger, expert):
        ep.__post_init__()  # the masks hold their labels' bits
        replay.add(ep)
    batch = replay.sample(256, max_agents=4)
    for b in range(256):
        slot = batch.slots[b]
        eid, t, a = replay.slot_episode[slot], replay.slot_step[slot], replay.slot_agent[slot]
        ep = replay.episodes[int(eid)][0]
        n = ep.n_agents
        order = np.concatenate(([a], np.delete(np.arange(n), a)))
        start = t - batch.t_index[b]
        steps = np.arange(start, min(t + 3, ep.steps))
        if ep is plain:
            assert not batch.step_ties[b].any()
            continue
        np.testing.assert_array_equal(batch.step_ties[b, : steps.size, :n],
                                      ep.ties[steps][:, order])
        assert not batch.step_ties[b, steps.size :].any() and not batch.step_ties[b, :, n:].any()
        labels = batch.step_labels[b, : steps.size, :n]
        assert ((batch.step_ties[b, : steps.size, :n] >> labels) & 1).all()
    ep = episode(steps=6, n=3)
    with pytest.raises(ValueError, match="tie masks on an episode without expert labels"):
        Episode(obs=ep.obs, pos=ep.pos, actions=ep.actions, rewards=ep.rewards, success=True,
                ties=np.ones_like(ep.actions))
    with pytest.raises(ValueError, match=r"tie masks \(6, 2\) do not match actions"):
        Episode(obs=ep.obs, pos=ep.pos, actions=ep.actions, rewards=ep.rewards, success=True,
                demo=True, ties=(1 << ep.actions[:, :2]).astype(np.uint8))
    with pytest.raises(ValueError, match="must hold their label's bit"):
        Episode(obs=ep.obs, pos=ep.pos, actions=ep.actions, rewards=ep.rewards, success=True,
                demo=True, ties=(1 << ((ep.actions + 1) % 5)).astype(np.uint8))
    with pytest.raises(ValueError, match="only bits 0..4"):
        Episode(obs=ep.obs, pos=ep.pos, actions=ep.actions, rewards=ep.rewards, success=True,
                demo=True, ties=((1 << ep.actions) | 32).astype(np.uint8))


def test_expert_labels_must_match_the_actions():
    ep = episode(steps=6, n=3)
    with pytest.raises(ValueError, match=r"expert labels \(6, 2\) do not match actions"):
        Episode(obs=ep.obs, pos=ep.pos, actions=ep.actions, rewards=ep.rewards, success=True,
                expert=ep.actions[:, :2])
