"""sigma.eval as a library: test-set resolution, the protocol's accounting for learned and
classical planners, checkpoint checks and the results table."""

import shutil

import numpy as np
import pytest
import torch

from sigma.eval import (
    EpisodeRunner,
    EvalError,
    SettingKey,
    evaluate,
    format_table,
    load_suite,
    prepare_planner,
    suite_paths,
    to_markdown,
)
from sigma.grid import GridEnv, Instance
from sigma.grid.formats import write_sigma_pickle
from sigma.grid.metrics import EpisodeResult, summarize
from sigma.grid.testsets import load_testset
from sigma.planners import make_planner
from sigma.policy import SigmaPolicy

ROOM_20_4 = SettingKey(20, 20, "room", 4)


def test_load_suite_short_names_suite_and_limit():
    cases = load_suite(["room-20-4"], limit=2)
    assert list(cases) == [ROOM_20_4]
    assert [(c.source, c.index) for c in cases[ROOM_20_4]] == [
        ("sigma/grid/testsets/room-20-4.npz", 0), ("sigma/grid/testsets/room-20-4.npz", 1)]
    assert cases[ROOM_20_4][1].name == "sigma/grid/testsets/room-20-4.npz[1]"
    expected = load_testset(20, 4)[:2]
    for case, inst in zip(cases[ROOM_20_4], expected, strict=True):
        assert np.array_equal(case.instance.starts, inst.starts)
        assert np.array_equal(case.instance.map, inst.map)
    assert [p.name for p in suite_paths([20])] == [
        f"room-20-{n}.npz" for n in (4, 8, 16, 32, 64, 128)]
    both = load_suite(["room-40-8"], suite=[20], agents=[8, 4], limit=1)
    assert list(both) == [ROOM_20_4, SettingKey(20, 20, "room", 8), SettingKey(40, 40, "room", 8)]
    assert all(len(c) == 1 for c in both.values())
    with pytest.raises(EvalError, match="--suite 80"):
        suite_paths([80])
    with pytest.raises(EvalError, match="room-20-5"):
        load_suite(["room-20-5"])


def test_learned_episodes_match_a_direct_rollout(checkpoints):
    cases = load_suite(["room-20-4"], limit=2)
    report = evaluate(prepare_planner("sigma", checkpoints["sigma"]), cases, max_steps=64)
    policy = SigmaPolicy.load(checkpoints["sigma"], precision="float32")
    expected = []
    for inst in load_testset(20, 4)[:2]:
        env = GridEnv(inst, obs_radius=policy.config.obs_radius, max_steps=64)
        policy.reset()
        obs, pos = env.observe()
        done = False
        while not done:
            (obs, pos), _, done, _ = env.step(policy.act(obs, pos))
        expected.append(EpisodeResult.from_env(env))
    assert [e.result for e in report.episodes] == expected
    # The hand-set heuristic agent solves the first instance and not the second: a real mix.
    assert [e.success for e in report.episodes] == [True, False]
    assert report.episodes[0].status == "solved" and report.episodes[1].status == "step_limit"
    assert report.episodes[1].steps == 64 and 0 < report.episodes[1].arrived < 4
    assert report.summary() == {ROOM_20_4: summarize(expected)}
    assert report.planner.checkpoint_info.variant == "sigma"


@pytest.mark.parametrize("name", ["pibt", "lacam"])
def test_classical_plans_counted_within_the_step_limit(name):
    cases = load_suite(["room-20-4"], limit=2)
    insts = load_testset(20, 4)[:2]
    # a generous limit: the first plan includes compiling PIBT (seconds on a loaded machine)
    plans = [make_planner(name).plan(inst, time_limit=120).plan for inst in insts]
    full = evaluate(prepare_planner(name), cases)
    assert [e.steps for e in full.episodes] == [p.makespan for p in plans]
    assert all(e.success and e.arrived == 4 and e.status == "solved" for e in full.episodes)
    # A limit below the makespan: unsolved, EL = the limit, AR read at that step of the plan.
    limit = min(p.makespan for p in plans) - 3
    short = evaluate(prepare_planner(name), cases, max_steps=limit)
    for e, plan, inst in zip(short.episodes, plans, insts, strict=True):
        if name == "pibt":  # PIBT itself stops at the limit and reports its arrivals
            assert e.status == "failed" and e.makespan is None
        else:
            assert e.status == "step_limit" and e.makespan == plan.makespan
        assert not e.success and e.steps == limit and e.episode_length == limit
        assert e.arrived_known
        assert e.arrived == int(np.all(plan.paths[limit] == inst.goals, axis=1).sum())


def test_no_plan_no_arrivals_is_flagged(tmp_path):
    grid = np.zeros((1, 5), dtype=np.uint8)  # a corridor two agents must swap in: unsolvable
    write_sigma_pickle(tmp_path / "dead.pth", [Instance(grid, [(0, 1), (0, 3)], [(0, 3), (0, 1)])])
    cases = load_suite([tmp_path / "dead.pth"])
    assert list(cases) == [SettingKey(1, 5, "SIGMA/DHC pickle", 2)]
    lacam = evaluate(prepare_planner("lacam"), cases, max_steps=20)
    (e,) = lacam.episodes
    assert (e.status, e.success, e.arrived, e.arrived_known) == ("unsolvable", False, 0, False)
    assert "AR counts 0 agents arrived" in format_table([lacam])
    pibt = evaluate(prepare_planner("pibt"), cases, max_steps=20)
    (e,) = pibt.episodes
    assert e.status == "failed" and e.arrived_known and e.steps == 20


def test_variant_and_checkpoint_checks(checkpoints, tmp_path):
    with pytest.raises(EvalError, match="holds a 'sigma' policy.*asked for is 'dhc'"):
        prepare_planner("dhc", checkpoints["sigma"])
    with pytest.raises(EvalError, match="holds a 'dhc' policy.*asked for is 'sigma'"):
        prepare_planner("sigma", checkpoints["dhc"])
    broken = tmp_path / "broken.pt"
    broken.write_bytes(checkpoints["sigma"].read_bytes()[:300])
    with pytest.raises(EvalError, match="broken.pt: not a readable checkpoint"):
        prepare_planner("sigma", broken)
    with pytest.raises(EvalError, match="unknown planner 'astar'"):
        prepare_planner("astar")
    with pytest.raises(EvalError, match="takes no checkpoint"):
        prepare_planner("pibt", checkpoints["sigma"])


def test_shipped_checkpoints(checkpoints, tmp_path, monkeypatch):
    weights = tmp_path / "weights"
    monkeypatch.setattr("sigma.policy.policy.SHIPPED_CHECKPOINT", weights / "sigma.pt")
    with pytest.raises(EvalError, match="no shipped checkpoint"):
        prepare_planner("sigma")
    with pytest.raises(EvalError, match="no shipped dhc checkpoint.*--checkpoint"):
        prepare_planner("dhc")
    weights.mkdir()
    shutil.copy(checkpoints["sigma"], weights / "sigma.pt")
    shutil.copy(checkpoints["dhc"], weights / "dhc.pt")
    for name in ("sigma", "dhc"):
        spec = prepare_planner(name)
        assert spec.checkpoint == weights / f"{name}.pt" and spec.checkpoint_info.shipped
    shutil.copy(checkpoints["sigma"], weights / "fi.pt")
    with pytest.raises(EvalError, match="holds a 'sigma' policy"):
        prepare_planner("fi")


def test_precision_reaches_the_policy(checkpoints):
    spec = prepare_planner("sigma", checkpoints["sigma"], precision="bfloat16")
    assert EpisodeRunner(spec, 64, 0).policy.precision == "bfloat16"
    with pytest.raises(EvalError, match="precision"):
        prepare_planner("sigma", checkpoints["sigma"], precision="float16")


def test_in_process_run_restores_torch_threads(checkpoints):
    threads = torch.get_num_threads()
    evaluate(prepare_planner("sigma", checkpoints["sigma"]), load_suite(["room-20-4"], limit=1),
             max_steps=8)
    assert torch.get_num_threads() == threads


def test_table_layout(checkpoints):
    cases = load_suite(["room-20-4", "room-40-8"], limit=2)
    reports = [evaluate(prepare_planner("sigma", checkpoints["sigma"]), cases, max_steps=64),
               evaluate(prepare_planner("pibt"), cases, max_steps=64)]
    text = format_table(reports)
    lines = text.splitlines()
    header = lines[1].split("|", 1)[1].split("||")
    assert [h.split() for h in header] == [["4", "8"]] * 3
    assert lines[0].split() == ["|", "EL", "||", "AR", "||", "SR"]
    blocks = [i for i, ln in enumerate(lines) if "maps with" in ln]
    assert lines[blocks[0]].startswith("20 x 20 room maps with 4 agents (2 instances each)")
    assert lines[blocks[1]].startswith("40 x 40 room maps with 8 agents")
    rows = {}
    for ln in lines[blocks[0]:blocks[1]]:
        if "|" in ln:
            name, rest = ln.split("|", 1)
            rows[name.strip()] = [g.split() for g in rest.split("||")]
    assert list(rows) == ["sigma", "pibt", "makespan LB"]
    m = reports[0].summary()[ROOM_20_4]
    assert rows["sigma"] == [[f"{m.episode_length:.2f}", "-"],
                             [f"{100 * m.arrival_rate:.2f}%", "-"],
                             [f"{100 * m.success_rate:.0f}%", "-"]]
    assert rows["pibt"][1] == ["100%", "-"] and rows["pibt"][2] == ["100%", "-"]
    assert rows["makespan LB"] == [[f"{m.makespan_lower_bound:.2f}", "-"], ["-", "-"], ["-", "-"]]
    md = to_markdown(reports).splitlines()
    assert md[0] == "| Method | EL 4 | EL 8 | AR 4 | AR 8 | SR 4 | SR 8 |"
    assert md[2].startswith("| **20 x 20 room maps with 4 agents")
    assert md[3].startswith(f"| sigma | {m.episode_length:.2f} | - |")
    assert sum(ln.startswith("| makespan LB |") for ln in md) == 2
