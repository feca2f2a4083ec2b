import json
import subprocess
import sys

import numpy as np

from sigma.grid import Instance
from sigma.grid.formats import write_movingai_map, write_movingai_scen, write_sigma_pickle
from sigma.grid.testsets import Setting
from sigma.planners import Plan, validate_plan


def run(*args):
    return subprocess.run([sys.executable, "-m", "sigma.planners", *args], capture_output=True,
                          text=True, timeout=120)


def test_json_report_and_saved_plan(tmp_path):
    path = Setting(20, 8).path
    out = run("--planner", "lacam", "--instance", str(path), "--index", "5", "--json",
              "--plan-out", str(tmp_path / "plan.npy"))
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    for key in ("success", "makespan", "sum_of_costs", "makespan_lower_bound", "time_s"):
        assert key in report
    assert report["success"] and report["makespan"] >= report["makespan_lower_bound"]
    paths = np.load(tmp_path / "plan.npy")
    assert paths.shape == (report["makespan"] + 1, 8, 2) and paths.dtype.kind == "i"
    from sigma.grid.testsets import load_testset
    validate_plan(load_testset(20, 8)[5], Plan(paths))


def test_text_report_for_a_scen_and_a_pickle(tmp_path):
    grid = np.zeros((3, 4), dtype=np.uint8)
    inst = Instance(grid, [(0, 0), (2, 3)], [(2, 3), (0, 0)])
    write_movingai_map(tmp_path / "m.map", grid)
    write_movingai_scen(tmp_path / "m.scen", inst, "m.map")
    out = run("--planner", "pibt", "--instance", str(tmp_path / "m.scen"))
    assert out.returncode == 0, out.stderr
    assert "success        True" in out.stdout and "lower bound 5" in out.stdout
    write_sigma_pickle(tmp_path / "t.pth", [inst, inst])
    out = run("--instance", str(tmp_path / "t.pth"), "--index", "1", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["planner"] == "lacam" and report["success"]  # LaCAM: the default planner
    assert report["makespan"] == report["makespan_lower_bound"] == 5


def test_unsolvable_exits_1_and_bad_input_exits_2(tmp_path):
    grid = np.zeros((1, 5), dtype=np.uint8)
    write_sigma_pickle(tmp_path / "dead.pth", [Instance(grid, [(0, 1), (0, 3)], [(0, 3), (0, 1)])])
    out = run("--instance", str(tmp_path / "dead.pth"), "--json")
    assert out.returncode == 1 and json.loads(out.stdout)["status"] == "unsolvable"
    out = run("--instance", str(tmp_path / "dead.pth"), "--index", "4")
    assert out.returncode == 2 and "out of range" in out.stderr
    out = run("--instance", str(tmp_path / "missing.npz"))
    assert out.returncode == 2 and "no such file" in out.stderr


def test_bad_options_are_refused_before_planning(tmp_path):
    grid = np.zeros((3, 4), dtype=np.uint8)
    inst = Instance(grid, [(0, 0), (2, 3)], [(2, 3), (0, 0)])
    write_movingai_map(tmp_path / "m.map", grid)
    write_movingai_scen(tmp_path / "m.scen", inst, "m.map")
    cases = [
        (("--plan-out", str(tmp_path / "missing" / "p.npy")), "--plan-out", "does not exist"),
        (("--plan-out", str(tmp_path)), "--plan-out", "is a folder"),
        (("--agents", "3"), "asked for 3 agents", "the file has 2"),
        (("--agents", "0"), "asked for 0 agents", "the file has 2"),
        (("--seed", "-1"), "--seed", ">= 0"),
        (("--time-limit", "0"), "--time-limit", "positive"),
    ]
    for extra, *needles in cases:
        out = run("--planner", "pibt", "--instance", str(tmp_path / "m.scen"), *extra)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), \
            (extra, out.stderr)
        assert all(n in lines[0] for n in needles), (extra, lines[0])
    assert not (tmp_path / "missing").exists()
