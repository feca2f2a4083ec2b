"""Honest output (issue 41, item 4): progress against the plan's expected end, plain lines
where stderr is not a terminal, help and defaults on every flag, the checkpoint message, the
review of a run folder, and review outputs that cannot be written said in one line."""

import os

import pytest

from sigma.fleet import Scenario, run_fleet
from sigma.fleet.review import cli as review_cli
from sigma.fleet_sim import build_parser
from sigma.fleet_sim import main as fleet_sim

TINY = {"map_size": 12, "robots": 3, "seed": 4, "planner": "lacam"}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny run with progress on, stderr captured (not a terminal): (folder, summary,
    stderr)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("tiny")
    err = io.StringIO()  # isatty() is False, as for a log or a pipe
    with contextlib.redirect_stderr(err):
        summary = run_fleet(Scenario(**TINY), out, emit=lambda line: None, progress=True)
    return out, summary, err.getvalue()


def test_progress_when_not_a_terminal_is_plain_lines_against_the_expected_end(tiny_run):
    _, summary, err = tiny_run
    assert summary["success"]
    assert "\r" not in err  # no bar redrawn into a log
    lines = [line for line in err.splitlines() if line.startswith("progress:")]
    assert lines, err
    last = lines[-1]
    # The last line: the run's end, against the execution bound (not the time limit), with
    # the arrivals; past the bound said so, never a percentage over 100.
    assert last.startswith("progress: done, ")
    assert "expected end" in last and "robots arrived 3/3" in last and "real time" in last
    bound = summary["execution_bound_s"]
    assert bound < summary["time_limit_s"]
    assert f"({bound:.1f} s)" in last or f"/{bound:.1f} sim s" in last
    assert f"{summary['sim_s']:.1f} sim s" in last
    assert "%" not in err


def test_quiet_shows_no_progress(tmp_path, capsys):
    run_fleet(Scenario(**TINY), tmp_path, emit=lambda line: None, progress=False, record=False)
    assert "progress" not in capsys.readouterr().err


def test_every_fleet_sim_flag_has_help_and_a_default():
    parser = build_parser()
    flags = [a for a in parser._actions if a.option_strings and a.dest != "help"]
    assert len(flags) >= 20
    for action in flags:
        assert action.help and "default" in action.help, action.option_strings
    helps = {a.option_strings[0]: a.help for a in flags}
    defaults = Scenario()
    # the defaults come from Scenario(), not repeated literals
    assert f"(default {defaults.map_size})" in helps["--map-size"]
    assert f"(default {defaults.robots})" in helps["--robots"]
    assert f"(default {defaults.seed})" in helps["--seed"]
    assert f"(default {defaults.instance_index})" in helps["--index"]
    assert f"(default {defaults.fidelity})" in helps["--fidelity"]


def test_a_missing_checkpoint_file_is_named_with_its_flag(tmp_path, capsys):
    from sigma.fleet.planning import _load_policy
    from sigma.policy import CheckpointError

    message = r"no such checkpoint file: nosuch\.pt \(--checkpoint\)"
    with pytest.raises(CheckpointError, match=message):
        _load_policy(Scenario(planner="sigma", checkpoint="nosuch.pt"))
    missing = tmp_path / "nosuch.pt"
    code = fleet_sim(["--planner", "sigma", "--checkpoint", str(missing), "--quiet",
                      "--map-size", "12", "--robots", "3", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err == f"error: no such checkpoint file: {missing} (--checkpoint)\n"
    assert "shipped" not in err


def test_review_takes_a_run_folder(tiny_run, capsys):
    out, summary, _ = tiny_run
    assert review_cli.main([str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"{out / 'run.mcap'}: 3 robots, planner lacam")


def test_review_of_a_folder_without_a_log_says_so(tmp_path, capsys):
    assert review_cli.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no run.mcap" in err and str(tmp_path) in err


def _unwritable_folder(tmp_path):
    """A folder a write into fails, for the user running the tests (root writes anywhere a
    mode forbids: /proc/self takes no new files, whoever asks)."""
    if os.geteuid() == 0:
        return "/proc/self", None
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return str(ro), ro


@pytest.mark.parametrize("option, name", [("--plot", "t.png"), ("--json", "t.json")])
def test_review_output_that_cannot_be_written_is_an_error_naming_the_flag(
        tiny_run, tmp_path, capsys, option, name):
    out, _, _ = tiny_run
    folder, ro = _unwritable_folder(tmp_path)
    target = os.path.join(folder, name)
    try:
        code = review_cli.main([str(out), option, target])
    finally:
        if ro is not None:
            ro.chmod(0o755)
    captured = capsys.readouterr()
    assert code == 2
    assert f"wrote {target}" not in captured.out
    assert captured.err.count("\n") == 1 and captured.err.startswith(f"error: {option} {target}")
    assert not os.path.exists(target)


def test_review_video_that_cannot_be_written_is_an_error_naming_the_flag(tiny_run, tmp_path,
                                                                          capsys):
    pytest.importorskip("imageio_ffmpeg")
    out, _, _ = tiny_run
    folder, ro = _unwritable_folder(tmp_path)
    target = os.path.join(folder, "v.mp4")
    try:
        code = review_cli.main([str(out), "--video", target])
    finally:
        if ro is not None:
            ro.chmod(0o755)
    err = capsys.readouterr().err
    if "video: " in err and "render" in err.lower():
        pytest.skip(f"no renderer here: {err.strip()}")
    assert code == 2 and "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith(f"error: --video {target}")


def test_an_output_writer_that_writes_nothing_is_caught(tmp_path):
    """cv2.imwrite says a failure only in its result: a writer that leaves no file, or an
    existing file as it was, is an error naming the flag, never 'wrote'."""
    with pytest.raises(ValueError, match=r"^--plot .*t\.png: cannot write it \(nothing was"):
        review_cli._written(tmp_path / "t.png", "--plot", lambda: False)
    old = tmp_path / "old.png"
    old.write_bytes(b"png")
    os.utime(old, (0, 0))
    with pytest.raises(ValueError, match=r"^--plot .*old\.png: cannot write it"):
        review_cli._written(old, "--plot", lambda: False)
    assert old.read_bytes() == b"png"
    assert review_cli._written(tmp_path / "n.png", "--plot",
                               lambda: (tmp_path / "n.png").write_bytes(b"x")) == 1
