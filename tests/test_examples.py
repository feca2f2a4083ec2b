"""The files in examples/ work as their comments say, run exactly as written there."""

import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def commands_in(path: Path) -> list[list[str]]:
    """The `python -m ...` command lines a file's header comments give (with continuations)."""
    lines, current = [], ""
    for raw in path.read_text().splitlines():
        if not raw.startswith("#"):
            break
        text = raw.lstrip("#").strip()
        if current:
            current += " " + text.rstrip("\\").strip()
        elif text.startswith("python -m "):
            current = text.rstrip("\\").strip()
        if current and not text.endswith("\\"):
            lines.append(current)
            current = ""
    return [[sys.executable, *shlex.split(line)[1:]] for line in lines]


def test_the_scenario_example_runs_as_written(tmp_path):
    (command,) = commands_in(EXAMPLES / "scenario.yaml")
    assert command[1:] == ["-m", "sigma.fleet_sim", "--scenario", "examples/scenario.yaml"]
    proc = subprocess.run([*command, "--quiet", "--out", str(tmp_path), "--summary-json",
                           str(tmp_path / "summary.json")], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["success"] and summary["robots"] == 12 and summary["planner"] == "sigma"
    assert summary["robot_robot_contacts"] == 0


@pytest.mark.slow
def test_the_bridge_example_drives_the_emulated_lab_as_written(tmp_path):
    keygen_cmd, emulator_cmd, fleet_cmd = commands_in(EXAMPLES / "bridge.yaml")
    assert keygen_cmd[1:] == ["-m", "hw_bridge.keygen", "examples/lab.key"]
    assert emulator_cmd[1:3] == ["-m", "hw_bridge.emulator"]
    assert fleet_cmd[1:5] == ["-m", "sigma.fleet_sim", "--backend", "hardware"]
    work = tmp_path / "work"  # a user's copy: the key it makes lands there, not in the repo
    shutil.copytree(EXAMPLES, work / "examples", ignore=shutil.ignore_patterns("*.key"))
    keygen = subprocess.run(keygen_cmd, cwd=work, env=ENV, capture_output=True, text=True,
                            timeout=60)
    assert keygen.returncode == 0, keygen.stderr
    log = open(tmp_path / "emulator.log", "w")  # noqa: SIM115 - closed below
    emulator = subprocess.Popen(emulator_cmd, cwd=work, env=ENV, stdout=log,
                                stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 60
        while "streaming" not in (tmp_path / "emulator.log").read_text():
            if emulator.poll() is not None or time.time() > deadline:
                pytest.fail("the emulator did not start: "
                            + (tmp_path / "emulator.log").read_text()[-2000:])
            time.sleep(0.2)
        proc = subprocess.run([*fleet_cmd, "--quiet", "--out", str(tmp_path / "run"),
                               "--summary-json", str(tmp_path / "summary.json")], cwd=work,
                              env=ENV, capture_output=True, text=True, timeout=300)
    finally:
        emulator.terminate()
        emulator.wait(timeout=30)
        log.close()
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["success"] and summary["backend"] == "hardware" and summary["robots"] == 4
    assert summary["link"]["frames_received"] > 100 and summary["estop"] is None
    assert summary["link"]["signed"] is True
