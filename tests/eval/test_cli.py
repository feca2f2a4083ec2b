"""`python -m sigma.eval`, run in-process: the JSON and markdown reports, workers, progress,
MovingAI scenarios, and bad input refused with one line and exit status 2."""

import hashlib
import json

import numpy as np
import pytest

from sigma.eval.__main__ import main
from sigma.grid import Instance
from sigma.grid.formats import write_movingai_map, write_movingai_scen, write_sigma_pickle
from sigma.grid.metrics import EpisodeResult, summarize

EPISODE_KEYS = {"testset", "index", "instance", "group", "maps", "height", "width", "n_agents",
                "success", "steps", "episode_length", "arrived", "arrival_rate", "max_steps",
                "makespan_lower_bound", "status", "makespan", "arrived_known", "message",
                "shield_changed", "sum_of_costs", "wall_s"}
SETTING_KEYS = ("maps", "height", "width", "n_agents")


def run(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def summaries_from_episodes(report):
    groups = {}
    for e in report["episodes"]:
        groups.setdefault(tuple(e[k] for k in SETTING_KEYS), []).append(
            EpisodeResult(e["success"], e["steps"], e["arrived"], e["n_agents"], e["max_steps"],
                          e["makespan_lower_bound"]))
    return {key: summarize(rs) for key, rs in groups.items()}


def test_json_and_markdown_reports(checkpoints, tmp_path, capsys):
    out_json, out_md = tmp_path / "eval.json", tmp_path / "eval.md"
    rc, out, err = run(capsys, "--planner", "sigma", "pibt", "--checkpoint", checkpoints["sigma"],
                       "--testset", "room-20-4", "room-20-8", "--limit", 2, "--max-steps", 64,
                       "--seed", 3, "--json", out_json, "--markdown", out_md, "--quiet")
    assert rc == 0, err
    assert err == ""
    assert "20 x 20 room maps with 4, 8 agents (2 instances each)" in out
    assert "| EL" not in out and "makespan LB" in out
    data = json.loads(out_json.read_text())
    assert data["format"] == "sigma-eval/1"
    assert data["config"]["limit"] == 2 and data["config"]["max_steps"] == 64
    assert data["config"]["seed"] == 3 and data["config"]["planners"] == ["sigma", "pibt"]
    assert data["config"]["testsets"] == ["sigma/grid/testsets/room-20-4.npz",
                                          "sigma/grid/testsets/room-20-8.npz"]
    assert {"python", "numpy", "torch", "sigma-fleet"} <= set(data["versions"])
    sigma, pibt = data["reports"]
    ckpt = sigma["checkpoint"]
    assert ckpt["sha256"] == hashlib.sha256(checkpoints["sigma"].read_bytes()).hexdigest()
    assert ckpt["variant"] == "sigma" and not ckpt["shipped"] and isinstance(ckpt["meta"], dict)
    assert ckpt["config"]["cnn_channels"] == 16
    assert pibt["checkpoint"] is None and pibt["time_limit_s"] == 10.0
    for report in (sigma, pibt):
        assert len(report["episodes"]) == 4
        assert all(set(e) == EPISODE_KEYS for e in report["episodes"])
        assert [(e["testset"].rsplit("/", 1)[1], e["index"]) for e in report["episodes"]] == [
            ("room-20-4.npz", 0), ("room-20-4.npz", 1), ("room-20-8.npz", 0), ("room-20-8.npz", 1)]
        recomputed = summaries_from_episodes(report)
        assert len(report["summary"]) == len(recomputed) == 2
        for s in report["summary"]:
            m = recomputed[tuple(s[k] for k in SETTING_KEYS)]
            assert (s["episode_length"], s["arrival_rate"], s["success_rate"],
                    s["makespan_lower_bound"], s["episodes"]) == (
                m.episode_length, m.arrival_rate, m.success_rate, m.makespan_lower_bound,
                m.episodes)
    # the heuristic agent solves some episodes and not others; PIBT solves these
    assert {e["success"] for e in sigma["episodes"]} == {True, False}
    assert all(e["success"] and e["episode_length"] == e["makespan"] for e in pibt["episodes"])
    md = out_md.read_text().splitlines()
    assert md[0] == "| Method | EL 4 | EL 8 | AR 4 | AR 8 | SR 4 | SR 8 |"
    rows = [ln.split(" | ")[0].lstrip("| ") for ln in md[3:6]]
    assert rows == ["sigma", "pibt", "makespan LB"]
    el4 = sigma["summary"][0]["episode_length"]
    assert md[3].startswith(f"| sigma | {el4:.2f} |")


def test_workers_and_batches_give_the_same_episodes(checkpoints, tmp_path, capsys):
    records = {}
    for workers, batch in ((1, None), (1, 1), (2, 2)):
        path = tmp_path / f"w{workers}-b{batch}.json"
        rc, out, err = run(capsys, "--planner", "sigma", "lacam", "--checkpoint",
                           checkpoints["memory"], "--testset", "room-20-4", "room-20-8",
                           "--limit", 3, "--max-steps", 64, "--workers", workers,
                           *(["--batch", batch] if batch else []), "--json", path)
        assert rc == 0, err
        assert "6/6 episodes" in err and "ep/s" in err and "ETA" in err
        data = json.loads(path.read_text())
        assert data["config"]["batch"] == (batch or 16)
        assert f"{workers} worker(s), batch {batch or 16}\n" in out
        reports = data["reports"]
        assert [r["workers"] for r in reports] == [workers, workers]
        records[workers, batch] = [[{k: v for k, v in e.items() if k != "wall_s"}
                                    for e in r["episodes"]] for r in reports]
    assert records[1, None] == records[1, 1] == records[2, 2]
    assert len(records[1, 1][0]) == 6
    assert {e["success"] for e in records[1, 1][0]} == {True, False}


def test_movingai_scenarios_with_several_agent_counts(tmp_path, capsys):
    grid = np.zeros((6, 6), dtype=np.uint8)
    grid[2, 1:5] = 1
    inst = Instance(grid, [(0, 0), (5, 5), (0, 5)], [(5, 0), (0, 5), (5, 3)])
    write_movingai_map(tmp_path / "box.map", grid)
    for k in (1, 2):
        write_movingai_scen(tmp_path / f"box-random-{k}.scen", inst, "box.map")
    rc, out, err = run(capsys, "--planner", "lacam", "--testset", tmp_path / "box-random-1.scen",
                       tmp_path / "box-random-2.scen", "--agents", 2, 3, "--json",
                       tmp_path / "s.json", "--quiet")
    assert rc == 0, err
    assert "6 x 6 box maps with 2, 3 agents (2 instances each)" in out
    (report,) = json.loads((tmp_path / "s.json").read_text())["reports"]
    assert [(s["n_agents"], s["episodes"], s["success_rate"]) for s in report["summary"]] == [
        (2, 2, 1.0), (3, 2, 1.0)]


def test_suite_agents_and_precision(checkpoints, tmp_path, capsys):
    rc, out, err = run(capsys, "--planner", "sigma", "--checkpoint", checkpoints["sigma"],
                       "--suite", 20, 40, "--agents", 4, "--limit", 1, "--max-steps", 32,
                       "--precision", "bfloat16", "--json", tmp_path / "s.json", "--quiet")
    assert rc == 0, err
    assert "20 x 20 room maps with 4 agents (1 instance each)" in out
    assert "40 x 40 room maps with 4 agents" in out
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["config"]["suite"] == [20, 40] and data["config"]["precision"] == "bfloat16"
    (report,) = data["reports"]
    assert report["precision"] == "bfloat16"
    assert [(e["testset"], e["index"]) for e in report["episodes"]] == [
        ("sigma/grid/testsets/room-20-4.npz", 0), ("sigma/grid/testsets/room-40-4.npz", 0)]


def test_shipped_checkpoint_missing_is_a_clean_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("sigma.policy.policy.SHIPPED_CHECKPOINT", tmp_path / "sigma.pt")
    rc, out, err = run(capsys, "--testset", "room-20-4", "--limit", 1)
    assert rc == 2 and out == ""
    assert err.startswith("error: no shipped checkpoint at") and err.count("\n") == 1
    rc, _, err = run(capsys, "--planner", "wp", "--testset", "room-20-4")
    assert rc == 2 and "no shipped wp checkpoint" in err


def _bad_inputs(tmp_path, checkpoints):
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    (tmp_path / "junk.pth").write_bytes(b"\x80\x04garbage")
    (tmp_path / "junk.pt").write_bytes(b"nothing")
    grid = np.zeros((3, 3), dtype=np.uint8)
    write_movingai_map(tmp_path / "m.map", grid)
    write_movingai_scen(tmp_path / "m.scen", Instance(grid, [(0, 0)], [(2, 2)]), "m.map")
    write_sigma_pickle(tmp_path / "ok.pth", [Instance(grid, [(0, 0)], [(2, 2)])])
    t = str(tmp_path)
    return {
        "missing file": (["--testset", f"{t}/missing.npz"], "missing.npz: no such test-set file"),
        "malformed npz": (["--testset", f"{t}/junk.npz"], "junk.npz: unreadable test set"),
        "malformed pickle": (["--testset", f"{t}/junk.pth"], "junk.pth: pickle data was truncated"),
        "scen without agents": (["--testset", f"{t}/m.scen"], "m.scen: a MovingAI scenario needs --agents"),
        "scen too few agents": (["--testset", f"{t}/m.scen", "--agents", "5"], "asked for 5 agents"),
        "agents without scen": (["--testset", f"{t}/ok.pth", "--agents", "2"], "--agents applies to .scen"),
        "unknown planner": (["--planner", "astar", "--testset", f"{t}/ok.pth"], "unknown planner 'astar'"),
        "variant mismatch": (["--planner", "dhc", "--checkpoint", str(checkpoints["sigma"]),
                              "--testset", f"{t}/ok.pth"], "holds a 'sigma' policy, but the planner asked for is 'dhc'"),
        "corrupt checkpoint": (["--checkpoint", f"{t}/junk.pt", "--testset", f"{t}/ok.pth"], "junk.pt: not a readable checkpoint"),
        "checkpoint count": (["--planner", "sigma", "pibt", "--checkpoint", str(checkpoints["sigma"]),
                              str(checkpoints["sigma"]), "--testset", f"{t}/ok.pth"], "2 checkpoint(s) for 1 learned"),
        "default suite, unknown count": (["--planner", "pibt", "--agents", "5"], "5"),
        "unknown size": (["--planner", "pibt", "--suite", "80"], "--suite 80: no shipped test set"),
        "folder": (["--planner", "pibt", "--testset", t], "is a folder"),
        "bad option value": (["--planner", "pibt", "--testset", f"{t}/ok.pth", "--limit", "x"], "--limit: invalid int value"),
        "bad limit": (["--planner", "pibt", "--testset", f"{t}/ok.pth", "--limit", "0"], "--limit must be >= 1"),
        "bad batch": (["--planner", "pibt", "--testset", f"{t}/ok.pth", "--batch", "0"], "--batch must be >= 1"),
        "json folder missing": (["--planner", "pibt", "--testset", f"{t}/ok.pth", "--json", f"{t}/no/x.json"], "does not exist"),
        "negative seed": (["--planner", "pibt", "--testset", f"{t}/ok.pth", "--seed", "-1"], "--seed must be >= 0"),
        "pogema without agents": (["--planner", "pibt", "--testset", "pogema-mazes"], "pogema-mazes: a POGEMA map family needs --agents"),
    }


BAD = ["missing file", "malformed npz", "malformed pickle", "scen without agents",
       "scen too few agents", "agents without scen", "unknown planner", "variant mismatch",
       "corrupt checkpoint", "checkpoint count", "default suite, unknown count", "unknown size",
       "folder",
       "bad option value", "bad limit", "bad batch", "json folder missing", "negative seed",
       "pogema without agents"]


@pytest.mark.parametrize("case", BAD)
def test_bad_input_exits_2_with_one_line(case, tmp_path, checkpoints, capsys):
    args, message = _bad_inputs(tmp_path, checkpoints)[case]
    rc, out, err = run(capsys, *args)
    assert rc == 2
    assert out == ""
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err
    assert "Traceback" not in err


def test_precision_auto_is_resolved_in_the_report(checkpoints, tmp_path, capsys):
    from sigma.policy import auto_precision

    rc, out, err = run(capsys, "--planner", "sigma", "--checkpoint", checkpoints["sigma"],
                       "--testset", "room-20-4", "--limit", 1, "--max-steps", 32,
                       "--precision", "auto", "--json", tmp_path / "a.json", "--quiet")
    assert rc == 0, err
    data = json.loads((tmp_path / "a.json").read_text())
    assert data["config"]["precision"] == "auto"
    assert data["reports"][0]["precision"] == auto_precision() in ("float32", "bfloat16")
