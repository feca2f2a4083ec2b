"""Evaluation in the collision shield: `--shield pibt` names the shield in the rows and the
JSON (per run and per episode), breaks no rule in any step, gives the same episodes batched or
one by one, and `sigma.eval.compare` pairs shielded and unshielded runs."""

import json

import pytest

from sigma.eval import EvalError, evaluate, load_suite, prepare_planner
from sigma.eval import runner as runner_module
from sigma.eval.__main__ import main as eval_main
from sigma.eval.compare import main as compare_main
from sigma.grid import GridEnv


def test_cli_names_the_shield_in_rows_and_json(checkpoints, tmp_path, capsys):
    out = tmp_path / "shielded.json"
    rc = eval_main(["--planner", "sigma", "pibt", "--checkpoint", str(checkpoints["sigma"]),
                    "--testset", "room-20-16", "--limit", "3", "--max-steps", "96",
                    "--shield", "pibt", "--json", str(out), "--quiet"])
    printed = capsys.readouterr().out
    assert rc == 0
    assert "sigma + pibt shield |" in printed and "pibt shield changed" in printed
    data = json.loads(out.read_text())
    assert data["config"]["shield"] == "pibt"
    sigma, pibt = data["reports"]
    assert sigma["label"] == "sigma + pibt shield" and sigma["shield"] == "pibt"
    assert pibt["label"] == "pibt" and pibt["shield"] is None  # classical plans need none
    changed = [e["shield_changed"] for e in sigma["episodes"]]
    assert len(changed) == 3 and all(0 <= c <= 1 for c in changed) and max(changed) > 0
    assert all(e["shield_changed"] is None for e in pibt["episodes"])


def test_no_step_of_a_shielded_rollout_breaks_a_rule(checkpoints, monkeypatch):
    collisions = []

    class CheckedEnv(GridEnv):
        def step(self, actions):
            result = super().step(actions)
            collisions.append(int(result[3].collided.sum()))
            return result

    monkeypatch.setattr(runner_module, "GridEnv", CheckedEnv)
    cases = load_suite(["room-20-32"], limit=4)
    for shield in ("none", "pibt"):
        collisions.clear()
        spec = prepare_planner("sigma", checkpoints["sigma"], shield=shield)
        report = evaluate(spec, cases, max_steps=80, batch=2)
        assert len(collisions) > 100
        if shield == "pibt":
            assert sum(collisions) == 0
            assert report.summary()  # and it ran to the end
        else:  # the hand-set agent pushes into others in a crowd: the check can fail
            assert sum(collisions) > 0


@pytest.mark.parametrize("agent", ["sigma", "memory"])
def test_shielded_episodes_are_the_same_batched_or_one_by_one(checkpoints, agent):
    cases = load_suite(["room-20-16", "room-20-8"], limit=3)
    spec = prepare_planner("sigma", checkpoints[agent], shield="pibt")
    one = evaluate(spec, cases, max_steps=64, batch=1)
    many = evaluate(spec, cases, max_steps=64, batch=3)
    assert [e.comparable() for e in one.episodes] == [e.comparable() for e in many.episodes]
    assert all(e.shield_changed is not None for e in one.episodes)


def test_compare_pairs_shielded_and_unshielded_runs(checkpoints, tmp_path, capsys):
    for shield in ("none", "pibt"):
        assert eval_main(["--planner", "sigma", "--checkpoint", str(checkpoints["sigma"]),
                          "--testset", "room-20-32", "--limit", "4", "--max-steps", "80",
                          "--shield", shield, "--quiet",
                          "--json", str(tmp_path / f"{shield}.json")]) == 0
    capsys.readouterr()
    assert compare_main([str(tmp_path / "none.json"), str(tmp_path / "pibt.json")]) == 0
    out = capsys.readouterr().out
    assert "sigma + pibt shield" in out and "paired on 4 common instances" in out


def test_a_bad_shield_is_refused(capsys):
    with pytest.raises(EvalError, match="shield must be one of none, pibt"):
        prepare_planner("pibt", shield="lacam")
    assert eval_main(["--planner", "sigma", "--shield", "sometimes", "--testset",
                      "room-20-4"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: argument --shield: invalid choice: 'sometimes'")


def test_several_shield_modes_put_each_learned_planner_in_each_side_by_side(
        checkpoints, tmp_path, capsys):
    out_json = tmp_path / "both.json"
    assert eval_main(["--planner", "sigma", "pibt", "--checkpoint", str(checkpoints["sigma"]),
                      "--testset", "room-20-8", "--limit", "2", "--max-steps", "48",
                      "--shield", "none", "pibt", "--quiet", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    data = json.loads(out_json.read_text())
    assert [r["label"] for r in data["reports"]] == ["sigma", "sigma + pibt shield", "pibt"]
    assert [r["shield"] for r in data["reports"]] == ["none", "pibt", None]
    assert data["config"]["shield"] == ["none", "pibt"]
    assert "sigma + pibt shield |" in out and "\nsigma " in out
