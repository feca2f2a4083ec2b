import subprocess
import sys

from sigma.grid.formats import read_testset
from sigma.grid.testsets import Setting


def run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120)


def test_show_prints_the_instance_and_its_bounds():
    out = run("-m", "sigma.grid", "show", str(Setting(20, 4).path), "--index", "2")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "@" * 20 and "makespan lower bound" in lines[-1]


def test_bad_input_is_one_clear_line_and_exit_2(tmp_path):
    out = run("-m", "sigma.grid", "show", str(tmp_path / "nope.npz"))
    assert out.returncode == 2 and out.stderr.strip().endswith("no such file")
    out = run("-m", "sigma.grid", "show", str(Setting(20, 4).path), "--index", "999")
    assert out.returncode == 2 and "out of range" in out.stderr


def test_demo_reports_paper_metrics():
    out = run("-m", "sigma.grid", "demo", "--testset", "20", "4", "--limit", "3")
    assert out.returncode == 0, out.stderr
    assert "EL " in out.stdout and "AR " in out.stdout and "SR " in out.stdout


def test_testset_command_writes_loadable_sets(tmp_path):
    out = run("-m", "sigma.grid.testsets", "--out", str(tmp_path), "--sizes", "20",
              "--agents", "4", "--count", "3")
    assert out.returncode == 0, out.stderr
    instances, header = read_testset(tmp_path / "room-20-4.npz")
    assert len(instances) == 3 and header["seed"] == 2025
