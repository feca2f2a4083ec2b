"""The README's Run section, each command pasted as written, on a machine without a display."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"^## Run\n.*?```bash\n(.*?)```", text, re.S | re.M).group(1)
    return [line.split("  #")[0].strip() for line in block.splitlines() if line.strip()]


def test_readme_has_the_main_job_and_the_test_command_near_the_top():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) < 200
    assert run_commands()[0] == "python -m sigma.fleet_sim"
    test_block = re.search(r"^## Test\n.*?```bash\n(.*?)```", text, re.S | re.M).group(1)
    assert test_block.strip() == 'python -m pytest -m "not slow"'
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    # Exactly the README's command, then the slow tests (then the wheel's own checks).
    fast = ci.index('python -m pytest -m "not slow"')
    assert ci[fast + 1] == "python -m pytest -m slow"


@pytest.mark.slow
def test_every_run_command_succeeds_as_written_without_a_display(tmp_path):
    # A user's working copy: the repository's examples, nothing else; no display, no MUJOCO_GL.
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    commands = run_commands()
    assert len(commands) >= 5
    for line in commands:
        argv = shlex.split(line)
        assert argv[:2] == ["python", "-m"], line
        proc = subprocess.run([sys.executable, *argv[1:]], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"{line}\n{proc.stdout[-1500:]}\n{proc.stderr[-1500:]}"
        assert "Traceback" not in proc.stderr, line
    assert (tmp_path / "runs" / "latest" / "run.mcap").is_file()
    assert list((tmp_path / "runs").glob("*/video.mp4"))  # the --video run's
    assert (tmp_path / "traj.png").is_file() and (tmp_path / "replay.mp4").is_file()
