"""Issue 40, finding 2 (second part): robots that stop obeying the fleet stall the run
silently. Twelve unsigned E-STOP packets (anyone on the network can send them, and robots obey
them, fail-safe) latched every robot; the fleet kept sending signed commands for 90 s and the
run ended 'not finished' at its time limit. The command link has no replies (PROTOCOL.md), so
the fleet learns it from the poses: robots commanded to drive that do not move
(`hw_bridge.integrity`) stop the run with a reason that names them and the likely cause.

Each test runs the whole fleet (`python -m sigma.fleet_sim --backend hardware`, in this process)
against the emulator serving in a thread: the console, the summary and the log as an operator
sees them."""

from __future__ import annotations

import json
import re
import signal
import time

import numpy as np
import yaml

import sigma.fleet_sim as fleet_sim
from hw_bridge.emulator import EmulatorOptions
from sigma.fleet.runlog.reader import read_log
from sigma.fleet.scenario import Scenario
from tests.hw_bridge.test_bridge import Running

SCENARIO = Scenario(map_size=10, robots=4, seed=0, planner="lacam", control_hz=50.0,
                    time_limit_s=90.0)
FAULT_AT_S = 1.5
"""s after the bridge connects: the robots are on their way by then."""


def fleet_run(tmp_path, capsys, options: EmulatorOptions):
    """The fleet against the emulator; returns (exit code, console, summary, log lines (t, wall
    time, text), the emulator after its thread stopped)."""
    out = tmp_path / "run"
    out.mkdir()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    with Running(options, scenario=SCENARIO) as run:
        config = run.config.to_dict()
        # The emulator serves from a thread of this process, beside the fleet's loop: on a busy
        # machine it can fall silent for a few tenths of a second, which the default stream
        # timeout (the watchdog's 0.1 s) rightly calls a frozen stream (tests/hw_bridge/
        # test_tracking.py). Here the robots that stop obeying are under test, not the stream.
        config["safety"]["stream_timeout_s"] = 1.0
        (out / "bridge.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
        (out / "scenario.yaml").write_text(yaml.safe_dump(
            json.loads(json.dumps(SCENARIO.to_dict())), sort_keys=False))
        capsys.readouterr()
        try:
            code = fleet_sim.main(["--backend", "hardware", "--config", str(out / "bridge.yaml"),
                                   "--scenario", str(out / "scenario.yaml"), "--out", str(out),
                                   "--summary-json", str(out / "summary.json"), "--quiet"])
        finally:
            for s, h in handlers.items():  # fleet_sim turns SIGTERM/SIGHUP into Ctrl-C
                signal.signal(s, h)
        console = capsys.readouterr()
        time.sleep(0.05)  # the fleet's last packets reach the receivers
    summary = json.loads((out / "summary.json").read_text())
    log = read_log(out / "run.mcap")
    start = int(log.metadata["run"]["start_time_ns"]) * 1e-9
    lines = [(m["t"], start + m["t"], m.get("message", "")) for m in log.logs]
    return code, console.out + console.err, summary, lines, run.emulator


def estop_line(lines, reason: str) -> tuple[float, float]:
    """(run time, wall time) of the log's E-STOP line, which must carry `reason`."""
    (hit,) = [(t, wall) for t, wall, text in lines if text == f"E-STOP: {reason}"]
    return hit


def test_unsigned_estops_that_latch_every_robot_end_the_run_at_once_naming_them(
        tmp_path, capsys):
    """Mid-run, an attacker with no key sends each of the 4 robots 3 unsigned E-STOPs (as the
    issue's tester did: 12 packets). Every robot latches. The run stops within a second or two
    with an e-stop that says the robots do not follow their commands, names them and says
    that a latched E-STOP is the likely cause, on the console, in the summary and in the log;
    it is not a time-out, and nothing collided."""
    code, console, summary, lines, emulator = fleet_run(
        tmp_path, capsys, EmulatorOptions(estop_unsigned_at=FAULT_AT_S))
    stats = emulator.stats
    assert stats.unsigned_estops_sent == 12 and stats.unsigned_estops_obeyed == 12
    assert all(rx.rejected["bad_tag"] == 3 for rx in emulator.receivers)  # unsigned indeed
    latched = [wall for _, wall in stats.latched_at]
    assert len(latched) == 4 and max(latched) - min(latched) < 0.05  # the attack, all at once
    assert code == 1, console  # stopped: not a success
    reason = summary["estop"]
    assert reason.startswith("robots do not follow their commands: robot "), reason
    named = [int(r) for r in re.findall(r"robot (\d) \(rigid body 10\d\)", reason)]
    assert len(named) >= 2 and named == sorted(set(named)), reason
    assert f"{len(named)} robots stopped together: most likely an E-STOP latched on them" \
        in reason
    assert "dead or stuck" in reason
    assert "python -m hw_bridge.estop --config bridge.yaml --resume" in reason
    assert f"E-STOP: {reason}" in console
    assert summary["link"]["tracking"]["alarm"] == reason
    t_estop, wall_estop = estop_line(lines, reason)
    took = wall_estop - min(latched)
    print(f"latch -> e-stop: {took:.3f} s; e-stop at run time {t_estop:.2f} s")
    assert 0.0 < took < 2.0, took
    assert summary["sim_s"] < summary["time_limit_s"] / 10, summary["sim_s"]
    assert "not finished" not in summary["estop"]
    assert stats.robot_robot_contacts == 0 and stats.robot_wall_contacts == 0


def test_one_dead_robot_ends_the_run_naming_that_robot(tmp_path, capsys):
    """Robot 1's drive stops obeying (its receiver still takes the commands; its wheels do not
    turn: a dead motor controller, a robot stuck); the other three drive on. The run stops
    within a second or two naming robot 1 alone, and the fleet's own (signed) E-STOP then
    reaches every robot."""
    code, console, summary, lines, emulator = fleet_run(
        tmp_path, capsys, EmulatorOptions(dead=((1, FAULT_AT_S),)))
    ((robot, dead_at),) = emulator.dead_at
    assert robot == 1
    assert code == 1, console
    reason = summary["estop"]
    assert reason.startswith("robots do not follow their commands: robot 1 (rigid body 102) "
                             "moved 0.0"), reason
    assert "robot 1 dead, stuck or its E-STOP latched" in reason
    assert not re.search(r"robot [023] \(rigid body", reason), reason
    assert f"E-STOP: {reason}" in console
    estop_line(lines, reason)
    # The fleet's e-stop (signed, after the alarm) latched every receiver, in the firmware's
    # own clock, within a couple of seconds of the robot's death.
    fleet_stop = [t for _, t in emulator.latched_at]
    assert len(fleet_stop) == 4 and np.all(np.array(fleet_stop) > dead_at)
    took = min(fleet_stop) - dead_at
    print(f"dead -> fleet's e-stop at the robots: {took:.3f} s")
    assert took < 2.0, took
    assert emulator.stats.unsigned_estops_obeyed == 0
    assert summary["sim_s"] < summary["time_limit_s"] / 10, summary["sim_s"]
    assert emulator.stats.robot_robot_contacts == 0 and emulator.stats.robot_wall_contacts == 0
