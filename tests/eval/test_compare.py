"""`python -m sigma.eval.compare`: runs paired by instance, the McNemar and bootstrap numbers,
and bad reports refused with one line that names the file and the record."""

import json

import numpy as np
import pytest
from scipy.stats import binomtest

from sigma.eval import EvalError
from sigma.eval.__main__ import main as eval_main
from sigma.eval.compare import (
    bootstrap_means,
    compare,
    load_runs,
    main,
    mcnemar_exact,
    paired_bootstrap_ci,
)


def episode(testset, index, success, el, ar, n_agents=4, size=20, lb=10, max_steps=64):
    return {"testset": testset, "index": index, "instance": f"{testset}[{index}]",
            "group": f"{size} x {size} room", "maps": "room", "height": size, "width": size,
            "n_agents": n_agents, "success": success, "steps": el, "episode_length": el,
            "arrived": round(ar * n_agents), "arrival_rate": ar, "max_steps": max_steps,
            "makespan_lower_bound": lb, "status": "solved" if success else "timeout",
            "makespan": None, "arrived_known": True, "message": "", "wall_s": 0.01}


def write_report(path, label, episodes):
    path.write_text(json.dumps({"format": "sigma-eval/1", "reports": [
        {"label": label, "episodes": episodes}]}))
    return path


def test_mcnemar_exact_against_hand_values():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)  # both all-one-way outcomes of 6
    assert mcnemar_exact(1, 5) == pytest.approx(2 * 7 / 64)  # P(k <= 1) of Bin(6, 1/2) twice
    assert mcnemar_exact(5, 1) == mcnemar_exact(1, 5)
    for b, c in [(10, 30), (0, 1), (7, 9), (55, 28), (400, 700), (1100, 1200)]:
        # scipy's exact binomial test of b successes in b + c at 1/2, an independent computation
        assert mcnemar_exact(b, c) == pytest.approx(binomtest(b, b + c, 0.5).pvalue, rel=1e-9)
    # over 1024 pairs 2 ** n is no float: still the exact value
    assert mcnemar_exact(3000, 3100) == pytest.approx(binomtest(3000, 6100, 0.5).pvalue, rel=1e-9)


def test_bootstrap_interval_brackets_the_mean_and_is_seeded():
    diff = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 10.0])
    lo, hi = paired_bootstrap_ci(diff, 4000, np.random.default_rng(0))
    assert lo < diff.mean() < hi
    # the standard error of the mean is std / sqrt(n): a 95 % interval is about 4 of them wide
    se = diff.std() / np.sqrt(len(diff))
    assert 3.0 * se < hi - lo < 4.5 * se
    assert (lo, hi) == paired_bootstrap_ci(diff, 4000, np.random.default_rng(0))
    assert paired_bootstrap_ci(np.full(5, 2.5), 100, np.random.default_rng(1)) == (2.5, 2.5)


def test_bootstrap_in_chunks_is_one_stream(monkeypatch):
    import sigma.eval.compare as module
    diff = np.random.default_rng(3).normal(size=50)
    whole = bootstrap_means(diff, 300, np.random.default_rng(0))
    monkeypatch.setattr(module, "_CHUNK", 50 * 7)  # 7 resamples a chunk, the last one short
    assert np.array_equal(bootstrap_means(diff, 300, np.random.default_rng(0)), whole)


def test_pairs_on_common_instances_per_setting(tmp_path):
    base_eps = [episode("a.npz", i, i < 8, 20 if i < 8 else 64, 1.0 if i < 8 else 0.5)
                for i in range(10)]
    base_eps += [episode("b.npz", i, True, 30, 1.0, n_agents=8) for i in range(4)]
    # other: instances 0-9 of a.npz (solves 0-3 and 8-9), b.npz 0-1 only, and one of its own
    other_eps = [episode("a.npz", i, i < 4 or i >= 8, 25 if (i < 4 or i >= 8) else 64,
                         1.0 if (i < 4 or i >= 8) else 0.75) for i in range(10)]
    other_eps += [episode("b.npz", i, False, 64, 0.5, n_agents=8) for i in range(2)]
    other_eps += [episode("c.npz", 0, True, 12, 1.0)]
    base, other = load_runs([write_report(tmp_path / "base.json", "sigma", base_eps),
                             write_report(tmp_path / "other.json", "dhc", other_eps)])
    c = compare(base, other, resamples=2000, seed=0)
    assert (c.only_in_base, c.only_in_other) == (2, 1)
    four, eight, total = c.settings
    assert (four.setting.n_agents, eight.setting.n_agents, total.setting) == (4, 8, None)
    assert (four.instances, eight.instances, total.instances) == (10, 2, 12)
    assert (four.base.success_rate, four.other.success_rate) == (0.8, 0.6)
    assert (four.solved_only_by_base, four.solved_only_by_other) == (4, 2)
    assert four.sr_p_value == pytest.approx(mcnemar_exact(4, 2))
    # AR: instances 4-7 drop 1 -> 0.75, 8-9 rise 0.5 -> 1
    assert four.other.arrival_rate - four.base.arrival_rate == pytest.approx(
        (4 * -0.25 + 2 * 0.5) / 10)
    assert four.el_ci[0] <= four.other.episode_length - four.base.episode_length <= four.el_ci[1]
    assert (eight.solved_only_by_base, eight.solved_only_by_other) == (2, 0)
    assert (total.solved_only_by_base, total.solved_only_by_other) == (6, 2)
    again = compare(base, other, resamples=2000, seed=0)
    assert again.settings == c.settings
    # each setting draws from its own stream: dropping one leaves the other's interval alone
    alone = compare(base, load_runs([write_report(tmp_path / "o4.json", "dhc", other_eps[:10])])[0],
                    resamples=2000, seed=0)
    assert alone.settings[0].el_ci == four.el_ci and len(alone.settings) == 1


def test_the_row_over_all_settings_is_stratified(tmp_path):
    # 4 agents: every pair differs by +10 steps; 8 agents: by -10. Resampling within each
    # setting keeps the pooled EL difference at exactly 0; pooled resampling would spread it.
    base = [episode("a.npz", i, True, 20, 1.0) for i in range(6)]
    base += [episode("b.npz", i, True, 30, 1.0, n_agents=8) for i in range(6)]
    other = [episode("a.npz", i, True, 30, 1.0) for i in range(6)]
    other += [episode("b.npz", i, True, 20, 1.0, n_agents=8) for i in range(6)]
    runs = load_runs([write_report(tmp_path / "a.json", "x", base),
                      write_report(tmp_path / "b.json", "y", other)])
    total = compare(*runs, resamples=500).settings[-1]
    assert total.setting is None and total.el_ci == (0.0, 0.0)


def test_a_scenario_played_with_several_agent_counts(tmp_path):
    # a MovingAI .scen is one instance (index 0) evaluated with each --agents count
    eps = [episode("maze.scen", 0, True, 40, 1.0, n_agents=n) for n in (16, 32)]
    runs = load_runs([write_report(tmp_path / "a.json", "pibt", eps),
                      write_report(tmp_path / "b.json", "lacam", eps)])
    c = compare(*runs, resamples=100)
    assert [r.setting.n_agents for r in c.settings[:-1]] == [16, 32]


def test_cli_prints_the_table_and_writes_markdown_and_json(tmp_path, capsys):
    a = write_report(tmp_path / "a.json", "pibt", [episode("a.npz", i, True, 20, 1.0)
                                                   for i in range(5)])
    b = write_report(tmp_path / "b.json", "lacam", [episode("a.npz", i, i != 0, 18, 1.0)
                                                    for i in range(5)])
    md, js = tmp_path / "c.md", tmp_path / "c.json"
    assert main([str(a), str(b), "--markdown", str(md), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "lacam" in out and "against base pibt" in out
    row = next(line for line in out.splitlines() if line.startswith("20 x 20 room, 4 agents"))
    assert "100.0%" in row and "80.0%" in row and "1/0" in row
    assert "| 20 x 20 room, 4 agents | 5 |" in md.read_text()
    doc = json.loads(js.read_text())
    assert doc["format"] == "sigma-eval-compare/1"
    assert doc["comparisons"][0]["settings"][0]["solved_only_by_base"] == 1
    # --base picks the other way round
    assert main([str(a), str(b), "--base", "lacam"]) == 0
    assert "pibt (" in capsys.readouterr().out.splitlines()[0]


def test_two_planners_of_one_real_eval_report(tmp_path, capsys):
    report = tmp_path / "eval.json"
    assert eval_main(["--planner", "pibt", "lacam", "--testset", "room-20-4", "--limit", "3",
                      "--max-steps", "64", "--time-limit", "1", "--quiet",
                      "--json", str(report)]) == 0
    capsys.readouterr()
    assert main([str(report)]) == 0
    out = capsys.readouterr().out
    assert "lacam" in out and "paired on 3 common instances" in out


@pytest.mark.parametrize("content, message", [
    ("{not json", "not JSON (line 1"),
    (json.dumps({"format": "sigma-train/1"}), "not a sigma.eval report (format 'sigma-train/1'"),
    (json.dumps([1, 2]), "not a sigma.eval report (format 'list'"),
    (json.dumps({"format": "sigma-eval/1", "reports": []}), "'reports' should be a non-empty"),
    (json.dumps({"format": "sigma-eval/1", "reports": [{"label": "x"}]}),
     "reports[0] needs a 'label' and an 'episodes' list"),
])
def test_malformed_files_are_refused(tmp_path, capsys, content, message):
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    good = write_report(tmp_path / "good.json", "pibt", [episode("a.npz", 0, True, 9, 1.0)])
    assert main([str(good), str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err and message in err


@pytest.mark.parametrize("change, message", [
    ({"success": 1}, "'success' should be bool, got 1"),
    ({"index": True}, "'index' should be int, got True"),
    ({"arrival_rate": 1.5}, "'arrival_rate' 1.5 is outside [0, 1]"),
    ({"episode_length": "20"}, "'episode_length' should be int or float"),
    ({"testset": None}, "'testset' should be str"),
    ({"episode_length": float("inf")}, "'episode_length' is inf"),
    ({"index": -1}, "'index' is negative (-1)"),
    ({"n_agents": 0}, "'n_agents' should be >= 1, got 0"),
    ({"arrival_rate": 0.5}, "solved ('success' true) with 'arrival_rate' 0.5"),
])
def test_malformed_records_name_the_record(tmp_path, change, message):
    eps = [episode("a.npz", 0, True, 9, 1.0), {**episode("a.npz", 1, True, 9, 1.0), **change}]
    path = write_report(tmp_path / "r.json", "pibt", eps)
    with pytest.raises(EvalError) as exc:
        load_runs([path])
    assert f"{path.as_posix()}: report 'pibt', episodes[1]: {message}" in str(exc.value)


def test_missing_field_and_duplicate_instance(tmp_path):
    record = episode("a.npz", 0, True, 9, 1.0)
    del record["arrival_rate"]
    with pytest.raises(EvalError, match=r"episodes\[0\]: missing 'arrival_rate'"):
        load_runs([write_report(tmp_path / "m.json", "x", [record])])
    twice = [episode("a.npz", 3, True, 9, 1.0)] * 2
    with pytest.raises(EvalError, match=r"episodes\[1\]: instance a.npz\[3\] with 4 agents appears twice"):
        load_runs([write_report(tmp_path / "d.json", "x", twice)])


def test_runs_that_do_not_pair(tmp_path, capsys):
    a = write_report(tmp_path / "a.json", "pibt", [episode("a.npz", 0, True, 9, 1.0)])
    other_set = write_report(tmp_path / "b.json", "lacam", [episode("b.npz", 0, True, 9, 1.0)])
    assert main([str(a), str(other_set)]) == 2
    assert "share no instance" in capsys.readouterr().err
    # same file name and index, but another instance behind it
    moved = write_report(tmp_path / "c.json", "lacam", [episode("a.npz", 0, True, 9, 1.0, lb=11)])
    assert main([str(a), str(moved)]) == 2
    err = capsys.readouterr().err
    assert "instance a.npz[0] with 4 agents differs" in err and "makespan_lower_bound 10" in err
    assert main([str(a)]) == 2
    assert "need two runs" in capsys.readouterr().err
    assert main([str(a), str(a)]) == 2
    assert "both named" in capsys.readouterr().err
    assert main([str(a), str(moved), "--base", "nope"]) == 2
    assert "--base 'nope': no such run" in capsys.readouterr().err
    assert main([str(a), str(tmp_path / "missing.json")]) == 2
    assert "missing.json: no such file" in capsys.readouterr().err
    # another step limit: SR and EL mean something else
    limit = write_report(tmp_path / "e.json", "lacam",
                         [episode("a.npz", 0, True, 9, 1.0, max_steps=512)])
    assert main([str(a), str(limit)]) == 2
    assert "max_steps 64" in capsys.readouterr().err


def test_same_label_in_files_of_the_same_name(tmp_path, capsys):
    (tmp_path / "x").mkdir()
    (tmp_path / "y").mkdir()
    eps = [episode("a.npz", 0, True, 9, 1.0)]
    a = write_report(tmp_path / "x" / "eval.json", "sigma", eps)
    b = write_report(tmp_path / "y" / "eval.json", "sigma", eps)
    assert [r.name for r in load_runs([a, b])] == [f"{a.as_posix()}:sigma", f"{b.as_posix()}:sigma"]
    assert main([str(a), str(b)]) == 0


@pytest.mark.parametrize("option, message", [
    (["--seed", "-1"], "--seed must be >= 0"),
    (["--resamples", "0"], "--resamples must be >= 1"),
    (["--markdown", "no-such-folder/c.md"], "folder no-such-folder does not exist"),
    (["--json", "."], "--json .: is a folder"),
])
def test_bad_options_are_refused_before_any_work(tmp_path, capsys, option, message):
    a = write_report(tmp_path / "a.json", "pibt", [episode("a.npz", 0, True, 9, 1.0)])
    b = write_report(tmp_path / "b.json", "lacam", [episode("a.npz", 0, True, 9, 1.0)])
    assert main([str(a), str(b), *option]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and message in err
