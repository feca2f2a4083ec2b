"""Batched rollouts of learned planners: the same episodes, action for action, as one-episode
rollouts through `SigmaPolicy.act` in float32, for any batch and any split into slices; finished
episodes leave the batch and the next case takes their place; bfloat16 runs the same path."""

import numpy as np
import pytest

import sigma.eval.runner as runner_module
from sigma.eval import EpisodeRunner, EvalError, SettingKey, evaluate, load_suite, prepare_planner
from sigma.eval.runner import _tasks
from sigma.grid import GridEnv
from sigma.grid.metrics import EpisodeResult
from sigma.grid.testsets import load_testset
from sigma.policy import SigmaPolicy

ROOM_20_4 = SettingKey(20, 20, "room", 4)
ROOM_20_8 = SettingKey(20, 20, "room", 8)


@pytest.fixture(scope="module")
def small_random(tmp_path_factory):
    """A checkpoint of the small preset with random weights: Q-values without exact ties."""
    path = tmp_path_factory.mktemp("small") / "small.pt"
    SigmaPolicy.from_preset("small", seed=1).save(path)
    return path


def direct_rollouts(checkpoint, instances, max_steps):
    """EpisodeResults and per-step actions of one-episode rollouts through `act`."""
    policy = SigmaPolicy.load(checkpoint, precision="float32")
    results, actions = [], []
    for inst in instances:
        env = GridEnv(inst, obs_radius=policy.config.obs_radius, max_steps=max_steps)
        policy.reset()
        obs, pos = env.observe()
        done, taken = bool(env.on_goal.all()), []
        while not done:
            a = policy.act(obs, pos)
            taken.append(a)
            (obs, pos), _, done, _ = env.step(a)
        results.append(EpisodeResult.from_env(env))
        actions.append(np.array(taken).reshape(len(taken), inst.n_agents))
    return results, actions


@pytest.fixture
def recorded_actions(monkeypatch):
    """{id(instance): [actions of each step]} of every env the runner builds."""
    log: dict[int, list[np.ndarray]] = {}

    class RecordingEnv(GridEnv):
        def step(self, actions):
            log.setdefault(id(self.instance), []).append(np.array(actions))
            return super().step(actions)

    monkeypatch.setattr(runner_module, "GridEnv", RecordingEnv)
    return log


@pytest.mark.parametrize("agent", ["sigma", "memory"])
def test_batched_episodes_match_one_episode_rollouts(checkpoints, recorded_actions, agent):
    # The heuristic agent solves some of these at different steps and not others: rows leave
    # the batch at different times and later cases join a batch already under way. With
    # memory, a row of the recurrent state that went to the wrong episode changes its moves.
    cases = load_suite(["room-20-4"], limit=8)
    insts = [c.instance for c in cases[ROOM_20_4]]
    expected, actions = direct_rollouts(checkpoints[agent], insts, 48)
    finish = sorted({r.steps for r in expected})
    assert len(finish) >= 3 and any(r.success for r in expected)
    assert not all(r.success for r in expected)
    spec = prepare_planner("sigma", checkpoints[agent])
    for batch in (3, 16):
        recorded_actions.clear()
        report = evaluate(spec, cases, batch=batch, max_steps=48)
        assert report.batch == batch
        assert [e.result for e in report.episodes] == expected
        assert [e.index for e in report.episodes] == list(range(8))
        for inst, a in zip(insts, actions, strict=True):
            assert np.array_equal(np.array(recorded_actions[id(inst)]), a)


@pytest.mark.parametrize("testset,limit,batch", [("room-20-8", 3, 2), ("room-40-32", 2, 2)])
def test_random_small_policy_same_actions_batched(small_random, recorded_actions, testset,
                                                   limit, batch):
    # Random weights: every decision rests on float32 arithmetic, none on exact ties.
    cases = load_suite([testset], limit=limit)
    (setting,) = cases
    insts = [c.instance for c in cases[setting]]
    expected, actions = direct_rollouts(small_random, insts, 24)
    assert any(len(np.unique(a)) > 1 for a in actions)  # the agents do move about
    report = evaluate(prepare_planner("sigma", small_random), cases, batch=batch, max_steps=24)
    assert [e.result for e in report.episodes] == expected
    for inst, a in zip(insts, actions, strict=True):
        assert np.array_equal(np.array(recorded_actions[id(inst)]), a)


def test_batch_one_is_the_act_path_and_results_do_not_depend_on_batch(checkpoints,
                                                                      monkeypatch):
    spec = prepare_planner("sigma", checkpoints["sigma"])
    cases = load_suite(["room-20-4", "room-20-8"], limit=3)
    batched = evaluate(spec, cases, batch=2, max_steps=40)
    calls = []
    act = SigmaPolicy.act
    monkeypatch.setattr(SigmaPolicy, "act", lambda self, *a: calls.append(1) or act(self, *a))
    single = evaluate(spec, cases, batch=1, max_steps=40)
    assert len(calls) == sum(e.steps for e in single.episodes) > 0
    assert [e.comparable() for e in batched.episodes] == [e.comparable() for e in single.episodes]
    # Each episode's wall time is its share of its batch's steps: all together within the run.
    assert all(e.wall_s > 0 for e in batched.episodes)
    assert sum(e.wall_s for e in batched.episodes) <= batched.wall_s
    with pytest.raises(EvalError, match="batch must be >= 1"):
        evaluate(spec, cases, batch=0)


def test_mixed_agent_counts_in_one_setting(checkpoints):
    # Plain instances under one key: each agent count is batched on its own.
    insts = load_testset(20, 4)[:2] + load_testset(20, 8)[:2] + load_testset(20, 4)[2:3]
    key = SettingKey(20, 20, "mixed", 0)
    spec = prepare_planner("sigma", checkpoints["sigma"])
    expected, _ = direct_rollouts(checkpoints["sigma"], insts, 40)
    report = evaluate(spec, {key: insts}, batch=4, max_steps=40)
    assert [e.result for e in report.episodes] == expected
    assert [e.index for e in report.episodes] == [0, 1, 2, 3, 4]
    runner = EpisodeRunner(spec, 40, 0)
    with pytest.raises(EvalError, match="one agent count"):
        list(runner.batched_rollouts(insts, 4))


def test_bfloat16_batches_run_the_bfloat16_encoder(checkpoints, monkeypatch):
    spec = prepare_planner("sigma", checkpoints["sigma"], precision="bfloat16")
    cases = load_suite(["room-20-8"], limit=3)
    calls = []
    encode = SigmaPolicy.encode
    monkeypatch.setattr(SigmaPolicy, "encode",
                        lambda self, obs, previous=None: calls.append(obs.shape[0])
                        or encode(self, obs, previous))
    report = evaluate(spec, cases, batch=3, max_steps=40)
    assert calls and max(calls) == 3  # all three episodes in one encoder call
    # The heuristic agent's weights and inputs are exact in bfloat16: same episodes as float32.
    expected, _ = direct_rollouts(checkpoints["sigma"], [c.instance for c in cases[ROOM_20_8]],
                                  40)
    assert [e.result for e in report.episodes] == expected


def test_slices_for_workers():
    insts = load_testset(20, 4)[:20] + load_testset(20, 8)[:5]
    by_setting = [(ROOM_20_4, list(enumerate(insts[:20]))),
                  (ROOM_20_8, [(20 + i, x) for i, x in enumerate(insts[20:])])]
    by_setting = [(s, [(t, runner_module.Case(x, "t", t)) for t, x in items])
                  for s, items in by_setting]
    # in-process: one slice per setting (and agent count), in order
    tasks = _tasks(by_setting, learned=True, batch=4, workers=1)
    assert [t[0] for t in tasks] == [list(range(20)), list(range(20, 25))]
    # two workers: slices of max(batch, ceil(cases / 4)) cases, largest (agents x cases) first
    tasks = _tasks(by_setting, learned=True, batch=4, workers=2)
    assert [(len(t[0]), t[2][0].instance.n_agents) for t in tasks] == [
        (4, 8), (5, 4), (5, 4), (5, 4), (5, 4), (1, 8)]
    assert sorted(t for task in tasks for t in task[0]) == list(range(25))
    tasks = _tasks(by_setting, learned=True, batch=8, workers=2)
    assert [len(t[0]) for t in tasks] == [5, 8, 8, 4]
    assert tasks[1][0] == list(range(8)) and tasks[2][0] == list(range(8, 16))
    # classical planners and batch 1: one case a task, in order
    for learned, batch in ((False, 16), (True, 1)):
        tasks = _tasks(by_setting, learned=learned, batch=batch, workers=2)
        assert [t[0] for t in tasks] == [[i] for i in range(25)]


def test_batches_play_the_same_episodes_with_and_without_reusing_stalks(checkpoints):
    spec = prepare_planner("sigma", checkpoints["memory"])
    insts = load_testset(20, 8)[:5]
    played = []
    for skip in (True, False):
        runner = EpisodeRunner(spec, 40, 0)
        runner.policy = SigmaPolicy(runner.policy.network, skip_unchanged=skip)
        played.append(sorted((i, f) for i, f, _ in runner.batched_rollouts(insts, 2)))
    assert played[0] == played[1] and len(played[0]) == 5
