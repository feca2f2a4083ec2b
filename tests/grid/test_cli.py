import re
import subprocess
import sys

import numpy as np

from sigma.grid.formats import read_testset
from sigma.grid.testsets import Setting, load_testset


def run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120)


def test_show_prints_the_instance_and_its_bounds():
    out = run("-m", "sigma.grid", "show", str(Setting(20, 4).path), "--index", "2")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "makespan lower bound" in lines[-1]
    picture = np.array([list(row) for row in lines[:20]])
    inst = load_testset(20, 4)[2]
    np.testing.assert_array_equal(picture == "@", inst.map == 1)
    for i, ((sr, sc), (gr, gc)) in enumerate(zip(inst.starts, inst.goals, strict=True)):
        assert picture[sr, sc] == "ABCD"[i] and picture[gr, gc] == "*"
    assert np.isin(picture, ["@", ".", "*", "A", "B", "C", "D"]).all()
    assert f"makespan lower bound {inst.makespan_lower_bound}," in lines[-1]


def test_bad_input_is_one_clear_line_and_exit_2(tmp_path):
    out = run("-m", "sigma.grid", "show", str(tmp_path / "nope.npz"))
    assert out.returncode == 2 and out.stderr.strip().endswith("no such file")
    out = run("-m", "sigma.grid", "show", str(Setting(20, 4).path), "--index", "999")
    assert out.returncode == 2 and "out of range" in out.stderr


def test_demo_reports_paper_metrics():
    out = run("-m", "sigma.grid", "demo", "--testset", "20", "4", "--limit", "3")
    assert out.returncode == 0, out.stderr
    m = re.search(r"EL ([\d.]+)\s+AR ([\d.]+)%\s+SR (\d+)%\s+\(LB ([\d.]+), 3 episodes\)",
                  out.stdout)
    assert m, out.stdout
    el, ar, sr, lb = map(float, m.groups())
    assert lb <= el <= 512 and 0 <= sr <= ar <= 100
    assert sr in (0, 33, 67, 100)  # 3 episodes


def test_testset_command_writes_loadable_sets(tmp_path):
    out = run("-m", "sigma.grid.testsets", "--out", str(tmp_path), "--sizes", "20",
              "--agents", "4", "--count", "3")
    assert out.returncode == 0, out.stderr
    instances, header = read_testset(tmp_path / "room-20-4.npz")
    assert len(instances) == 3 and header["seed"] == 2025
