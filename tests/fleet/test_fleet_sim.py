"""`python -m sigma.fleet_sim` end to end: the default run, faults, the MCAP log (every message
fits its schema), Ctrl-C, truncated logs, review from the log alone, bad scenarios."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from robots.mecanum.params import RobotParams
from sigma.fleet import Scenario, describe, run_fleet
from sigma.fleet.review import (
    exclusivity_violations,
    footprint_margin,
    footprint_violations,
    read_log,
    spacing_checks,
    spacing_rule,
    summarize_log,
)
from sigma.fleet.spacing import SpacingRule

from .logcheck import check_log


def fleet_sim(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", *args],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "MUJOCO_GL": "egl"})


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("default")
    proc = fleet_sim("--out", str(out), "--summary-json", str(out / "summary.json"))
    return out, proc


def test_default_run_succeeds_without_contacts_and_writes_its_log(default_run):
    out, proc = default_run
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("success", "makespan_steps", "makespan_s", "robot_robot_contacts", "wall_s",
                "realtime_factor", "arrival_s", "tracking_error_mean_m"):
        assert key in summary
    assert summary["success"] and summary["robot_robot_contacts"] == 0
    # the main job shows the shipped policy itself: its rollout solves the default instance,
    # so the robots execute it and not the fallback's plan
    assert summary["planner"] == "sigma" and summary["learned_planner_failed"] is None
    assert summary["grid_success"]
    assert (out / "run.mcap").is_file()
    assert "success            True" in proc.stdout


def test_every_logged_message_fits_the_published_schema_of_its_type(default_run):
    out, _ = default_run
    counts = check_log(out / "run.mcap")
    assert {"/tf", "/scene", "/map", "/log", "/plan", "/robots/state", "/executor/events",
            "/robots/markers", "/robots/granted"} <= set(counts)
    assert "/bridge/mocap" not in counts  # a simulated run declares no bridge channels
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        names = {m.name for m in reader.iter_metadata()}
        summary = reader.get_summary()
    assert {"run", "scenario", "versions", "planner", "summary"} <= names
    # poses at 25 Hz: the run's duration in /tf messages
    sim_s = json.loads((out / "summary.json").read_text())["sim_s"]
    assert counts["/tf"] >= 24 * sim_s
    assert summary.statistics.message_count == sum(counts.values())


def test_the_3d_scene_shows_each_robot_as_the_mecanum_robot_with_goal_path_and_cells(
        default_run):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    out, _ = default_run
    scenes: dict[str, list] = {}
    with open(out / "run.mcap", "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(
                topics=["/scene", "/robots/markers", "/robots/granted"]):
            scenes.setdefault(channel.topic, []).append(SceneUpdate.FromString(message.data))
    robots = scenes["/robots/markers"][0].entities
    assert [e.id for e in robots] == [f"robot_{i:02d}" for i in range(6)]
    for i, e in enumerate(robots):
        assert e.frame_id == e.id and e.frame_locked
        assert len(e.cylinders) == 4 and len(e.cubes) == 2  # wheels; chassis, front band
        assert [t.text for t in e.texts] == [str(i)]
    ids = {e.id for e in scenes["/scene"][0].entities}
    assert "walls" in ids and all({f"robot_{i:02d}/goal", f"robot_{i:02d}/path"} <= ids
                                  for i in range(6))
    granted = [e for u in scenes["/robots/granted"] for e in u.entities]
    assert {e.id for e in granted} == {f"robot_{i:02d}/granted" for i in range(6)}
    assert all(e.cubes for e in granted[:6])  # at the start each holds its start cell


def test_review_recomputes_the_summary_from_the_log(default_run, tmp_path):
    out, _ = default_run
    summary = json.loads((out / "summary.json").read_text())
    log = read_log(out / "run.mcap")
    assert log.complete
    again = summarize_log(log)
    assert again["success"] == summary["success"]
    assert again["robot_robot_contacts"] == summary["robot_robot_contacts"]
    assert again["arrival_s"] == pytest.approx(summary["arrival_s"], abs=1e-6)
    rule, handoff = spacing_rule(log)
    assert handoff == "follow" and rule == SpacingRule.for_robot(RobotParams.load(), 50.0)
    checks = spacing_checks(log, rule, handoff)
    assert [c.name for c in checks] == ["footprints apart", "order at every cell",
                                        "followers keep their stopping distance"]
    assert all(c.held for c in checks), checks
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(out / "run.mcap"),
                           "--plot", str(tmp_path / "plot.png"), "--json",
                           str(tmp_path / "review.json")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "plot.png").stat().st_size
    assert "footprints: inside the held cells at all" in proc.stdout
    assert "cell exclusivity: not the rule of this run" in proc.stdout
    for name in ("footprints apart: held", "order at every cell: held",
                 "followers keep their stopping distance: held"):
        assert name in proc.stdout
    review = json.loads((tmp_path / "review.json").read_text())
    assert [c["held"] for c in review["spacing_checks"]] == [True, True, True]


def test_review_serves_a_recorded_run_as_if_live(default_run, tmp_path):
    from .test_live import _until, _Viewer

    out, _ = default_run
    log = read_log(out / "run.mcap")
    proc = subprocess.Popen([sys.executable, "-m", "sigma.fleet.review", str(out), "--live", "0",
                             "--pace", "20", "--live-linger", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        while not line.startswith("live: ws://"):  # the review's report comes first
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
        viewer = _Viewer(line.split()[1], {"/map", "/scene", "/plan", "/tf", "/robots/state"})
        try:
            assert proc.wait(timeout=60) == 0, proc.stderr.read()
            # every pose of the run (the log's poses are its /tf messages), at 20 x its pace
            assert _until(lambda: viewer.got.get("/tf", 0) == len(log.states)), viewer.got
        finally:
            viewer.close()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert viewer.got["/map"] == viewer.got["/scene"] == viewer.got["/plan"] == 1
    assert viewer.got["/robots/state"] > 10
    # the run's clock, published: from its start to its end
    span = (viewer.clock[-1] - viewer.clock[0]) * 1e-9
    assert viewer.clock == sorted(viewer.clock) and span == pytest.approx(
        log.states[-1][0] - log.states[0][0], abs=0.2)


def test_review_live_refuses_what_it_cannot_serve(tmp_path, default_run):
    out, _ = default_run
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(out), "--live", "0",
                           "--pace", "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--pace 0.0: must be a positive number" in proc.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    from sigma.fleet.review.serve import served_messages
    with pytest.raises(ValueError, match="no message to serve"):
        next(served_messages(junk))


def test_review_live_serves_a_cut_log_up_to_the_cut(tmp_path, monkeypatch):
    from sigma.fleet.review.serve import served_messages
    from sigma.fleet.runlog import mcapfile

    monkeypatch.setattr(mcapfile, "CHUNK_SIZE", 32 * 1024)  # a short run, several chunks
    out = tmp_path / "run"
    run_fleet(Scenario(robots=3, seed=4, map_size=12, planner="lacam"), out,
              emit=lambda line: None, progress=False)
    whole = list(served_messages(out / "run.mcap"))
    data = (out / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])  # a killed run's log
    served = list(served_messages(cut))
    assert 0 < len(served) < len(whole) and served == whole[: len(served)]
    assert {"/map", "/scene", "/plan", "/tf"} <= {topic for topic, _, _ in served}


def test_review_flags_a_log_whose_robots_came_too_close(default_run, tmp_path):
    """The same run's log with one robot moved next to another for a few poses: the review
    says which rule broke, between whom and when, and exits 1."""
    out, _ = default_run
    log = read_log(out / "run.mcap")
    rule, handoff = spacing_rule(log)
    frame = len(log.states) // 3
    t, robots = log.states[frame]
    robots[1]["x"], robots[1]["y"] = robots[0]["x"] + 0.2, robots[0]["y"]  # 3 cm of chassis
    checks = {c.name: c for c in spacing_checks(log, rule, handoff)}
    apart = checks["footprints apart"]
    assert not apart.held and apart.count == 1
    assert apart.value == pytest.approx(0.2 - 0.23 - 2 * rule.margin, abs=1e-6)
    assert "robots 0 and 1" in apart.worst and f"t = {t:.2f} s" in apart.worst
    assert checks["order at every cell"].held


def test_review_refuses_a_spacing_record_it_cannot_read(tmp_path):
    from mcap.writer import Writer

    for record, problem in (({"margin": "0.01", "handoff": "sideways"}, "handoff = 'sideways'"),
                            ({"margin": "-1", "half_length": "0.1", "half_width": "0.1",
                              "handoff": "follow"}, "spacing.margin = -1")):
        path = tmp_path / "bad.mcap"
        with open(path, "wb") as f:
            writer = Writer(f)
            writer.start(profile="sigma-fleet")
            writer.add_metadata("spacing", record)
            writer.add_metadata("summary", {})
            writer.finish()
        with pytest.raises(ValueError, match=problem):
            spacing_rule(read_log(path))


@pytest.mark.slow
def test_review_video_without_mujoco_gl_on_a_machine_without_a_display(default_run, tmp_path):
    out, _ = default_run
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(out / "run.mcap"),
                           "--video", str(tmp_path / "replay.mp4"), "--video-view", "both"],
                          capture_output=True, text=True, timeout=240, env=_no_display_env())
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "replay.mp4").stat().st_size > 1000


def test_review_reads_a_truncated_log_and_says_so(default_run, tmp_path):
    out, _ = default_run
    data = (out / "run.mcap").read_bytes()
    # Cut inside the second chunk: the first chunk's messages are all there, the rest is not.
    with open(out / "run.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 2
    cut = chunks[1].chunk_start_offset + chunks[1].chunk_length // 2
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    log = read_log(tmp_path / "cut.mcap")
    assert not log.complete and log.messages > 0 and log.plan is not None
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(tmp_path / "cut.mcap")],
                          capture_output=True, text=True, timeout=120)
    assert "incomplete" in proc.stdout and "recovered" in proc.stdout


def test_review_reads_the_json_logs_written_before_the_protobuf_log(tmp_path):
    """A log of the JSON recorder (December 2026, times from 0): still reviewed in full."""
    from pathlib import Path

    old = Path(__file__).parent / "data" / "run-json-v0.mcap"
    log = read_log(old)
    assert log.complete and not log.epoch_states and log.plan["planner"] == "lacam"
    summary = summarize_log(log)
    assert summary["success"] and summary["robots"] == 3
    assert summary["arrival_s"] == pytest.approx([6.88, 7.24, 8.58], abs=0.01)
    assert exclusivity_violations(log) == []
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(old), "--plot",
                           str(tmp_path / "old.png")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "held over the whole run" in proc.stdout


@pytest.mark.parametrize("topic, encoding, data, start, problem", [
    ("/tf", "protobuf", b"\xff\xff\xff", "0",
     "/tf: a message does not decode as foxglove.FrameTransforms"),
    ("/tf", "cbor", b"\xa0", "0", "message encoding 'cbor' is neither protobuf nor json"),
    ("/plan", "protobuf", b"", "0",
     "channel /plan: schema 'foxglove.FrameTransforms', expected 'sigma.Plan'"),
    ("/tf", "protobuf", b"", "soon", "start_time_ns = 'soon' is not an integer"),
])
def test_review_says_where_a_log_does_not_decode(tmp_path, topic, encoding, data, start,
                                                 problem):
    from foxglove.messages import FrameTransforms
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="sigma-fleet")
        writer.add_metadata("run", {"start_time_ns": start})
        schema = writer.register_schema("foxglove.FrameTransforms", "protobuf",
                                        FrameTransforms.get_schema().data)
        channel = writer.register_channel(topic, encoding, schema)
        writer.add_message(channel, log_time=1, publish_time=1, data=data)
        writer.add_metadata("summary", {})
        writer.finish()
    log = read_log(path)
    assert not log.complete and problem in log.problem


def test_a_footprint_outside_its_cells_is_caught(default_run):
    out, _ = default_run
    log = read_log(out / "run.mcap")
    assert footprint_violations(log, 0.115, 0.10) == (0, [])
    for _, robots in log.states[40:45]:
        robots[1]["x"] += 0.9  # three cells over and up: never among the (at most three)
        robots[1]["y"] += 0.9  # consecutive cells it holds
    count, where = footprint_violations(log, 0.115, 0.10)
    assert count == 5 and where[0].startswith("robot 1 at t = ")


def test_the_footprint_margin_is_how_far_the_footprints_could_grow_without_a_violation(
        default_run):
    out, _ = default_run
    log = read_log(out / "run.mcap")
    margin = footprint_margin(log, 0.115, 0.10)
    assert 0 < margin < 0.1  # simulated robots: inside, and within a few cm somewhere
    assert footprint_violations(log, 0.115 + margin, 0.10 + margin)[0] == 0
    assert footprint_violations(log, 0.115 + margin + 2e-4, 0.10 + margin + 2e-4)[0] > 0
    # the margin is measured on the footprint given: 1 cm larger, 1 cm less margin
    assert footprint_margin(log, 0.125, 0.11) == pytest.approx(margin - 0.01, abs=2e-4)
    for _, robots in log.states[40:45]:  # far outside its cells: the margin is negative
        robots[1]["x"] += 0.9
        robots[1]["y"] += 0.9
    assert footprint_margin(log, 0.115, 0.10) < 0


def test_a_manufactured_double_booking_is_caught(default_run):
    out, _ = default_run
    log = read_log(out / "run.mcap")
    r0 = log.plan["paths"][0][0]
    log.events.append({"t": 0.5, "kind": "allowed", "robot": 1, "visit": 99,
                       "row": r0[0], "col": r0[1], "other": -1, "detail": ""})
    assert exclusivity_violations(log)


@pytest.mark.parametrize("handoff", ["follow", "cell"])
def test_faults_delay_stop_slip_brake_and_stall_still_complete_without_contacts(tmp_path,
                                                                                handoff):
    scenario = Scenario(robots=6, seed=3, map_size=12, handoff=handoff, faults=(
        {"kind": "delay", "robot": 0, "start_s": 0.0, "duration_s": 4.0},
        {"kind": "stop", "robot": 1, "start_s": 2.0, "duration_s": 3.0},
        {"kind": "slip", "robot": 2, "start_s": 1.0, "duration_s": 6.0, "factor": 0.4},
        {"kind": "brake", "robot": 3, "start_s": 1.5},
        {"kind": "stall", "robot": 4, "start_s": 2.5, "duration_s": 2.0}))
    summary = run_fleet(scenario, tmp_path, emit=lambda s: None, progress=False)
    assert summary["success"] and summary["robot_robot_contacts"] == 0
    log = read_log(tmp_path / "run.mcap")
    rule, logged = spacing_rule(log)
    assert logged == handoff
    checks = spacing_checks(log, rule, logged)
    assert all(c.held for c in checks), checks
    if handoff == "cell":
        assert exclusivity_violations(log) == []
    assert sum(e["kind"] == "fault" for e in log.events) == 10  # begin and end of each


def test_a_packed_train_of_robots_in_a_corridor_starts_as_one_and_survives_its_head_stopping(
        tmp_path):
    """Five robots nose to tail in a corridor, all driving the same way (MuJoCo): with
    safe-distance following they start together; the head's emergency stop at speed stops
    the train behind it without a contact, and the review finds the rule kept."""
    corridor = tmp_path / "corridor.map"
    corridor.write_text("type octile\nheight 3\nwidth 16\nmap\n" + "@" * 16 + "\n@"
                        + "." * 14 + "@\n" + "@" * 16 + "\n")
    scen = tmp_path / "corridor.scen"
    rows = [f"0\tcorridor.map\t16\t3\t{5 - i}\t1\t{13 - i}\t1\t8" for i in range(5)]
    scen.write_text("version 1\n" + "\n".join(rows) + "\n")
    for faults in ((), ({"kind": "brake", "robot": 0, "start_s": 2.0, "duration_s": 1.0},)):
        out = tmp_path / ("stop" if faults else "free")
        summary = run_fleet(Scenario(map=str(scen), robots=5, planner="lacam",
                                     faults=faults), out, emit=lambda s: None, progress=False)
        assert summary["success"] and summary["robot_robot_contacts"] == 0
        log = read_log(out / "run.mcap")
        checks = spacing_checks(log, *spacing_rule(log))
        assert all(c.held for c in checks), checks
        if not faults:
            # Everyone creeps to the edge of its cell at once (in either mode); with following
            # the whole train is on its way (5 cm) within half a second of its head, where
            # whole-cell hand-offs start it robot by robot (3.4 s, measured).
            t = np.array([t for t, _ in log.states])
            x = np.array([[r["x"] for r in robots] for _, robots in log.states])
            creep = t[np.argmax(np.abs(x - x[0]) > 1e-3, axis=0)]
            away = t[np.argmax(np.abs(x - x[0]) > 0.05, axis=0)]
            assert creep.max() - creep.min() < 0.05, creep
            assert away.max() - away.min() < 0.5, away


def _default_signals() -> None:
    """The child's Ctrl-C, SIGTERM and SIGHUP at their defaults, as in a terminal (pytest's
    own process may have them ignored: under nohup, SIGHUP is)."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP],
                         ids=["ctrl-c", "sigterm", "sighup"])
def test_ctrl_c_sigterm_and_sighup_leave_a_finished_log(tmp_path, signum):
    proc = subprocess.Popen([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--out",
                             str(tmp_path), "--fidelity", "rollers", "--robots", "8",
                             "--map-size", "20"],  # a run of half a minute or more
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # A suite started in the background (`pytest &`) inherits an
                            # ignored SIGINT, and Python then installs no Ctrl-C handler.
                            preexec_fn=_default_signals)
    # Interrupt once the control loop is writing (the log has grown past its first chunk),
    # not after a fixed delay: on a loaded machine planning alone can take longer than that.
    log_file, deadline = tmp_path / "run.mcap", time.time() + 120
    while time.time() < deadline and proc.poll() is None and \
            (not log_file.exists() or log_file.stat().st_size < 8000):
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    assert "interrupted" in stderr + stdout and "success            False" in stdout
    log = read_log(tmp_path / "run.mcap")
    assert log.complete and json.loads(log.metadata["summary"]["interrupted"]) is True


def _numba_interrupted(*args, **kwargs):
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as exc:  # what numba's dispatcher makes of a Ctrl-C in a compile
        raise SystemError("CPUDispatcher(<function pibt_step>) returned a result with an "
                          "exception set") from exc


def _a_bug(*args, **kwargs):
    raise SystemError("a bug")


def test_ctrl_c_before_the_loop_even_inside_numba_ends_in_one_line(tmp_path, monkeypatch,
                                                                   capsys):
    import sigma.fleet_sim as fleet_sim_module
    monkeypatch.setattr(fleet_sim_module, "_stop_like_ctrl_c", lambda: None)  # pytest's own
    monkeypatch.setattr(fleet_sim_module, "run_fleet", _numba_interrupted)
    assert fleet_sim_module.main(["--quiet", "--out", str(tmp_path / "o")]) == 130
    assert capsys.readouterr().err == "interrupted before the robots started\n"
    monkeypatch.setattr(fleet_sim_module, "run_fleet", _a_bug)
    with pytest.raises(SystemError, match="a bug"):  # not taken for a Ctrl-C
        fleet_sim_module.main(["--quiet", "--out", str(tmp_path / "o")])


@pytest.mark.parametrize(("text", "message"), [
    ("robots: 4\ncolour: red\n", r"unknown keys \['colour'\]"),
    ("planner: astar\n", "planner = 'astar': allowed"),
    ("faults: [{kind: explode}]\n", r"faults\[0\]"),
    ("faults: 5\n", "faults = 5: "),
    ("seed: x\n", "seed = 'x': must be an integer >= 0"),
    ("seed: -3\n", "seed = -3: must be an integer >= 0"),
    ("robots: four\n", "robots = 'four': "),
    ("shield: always\n", r"shield = 'always': allowed \['pibt', 'none'\]"),
    ("time_limit_s: soon\n", "time_limit_s = 'soon': must be a finite number"),
    ('video: "no"\n', "video = 'no': must be true or false"),
    ("cell_size: .nan\n", "cell_size = nan: must be a finite number"),
    ("tracking: fast\n", r"tracking = 'fast': allowed \['envelope', 'centre'\]"),
    ("control_hz: 1.0e+9\n", r"control_hz = 1000000000.0: at most 1000"),
    ("log_hz: 100\ncontrol_hz: 50\n", r"log_hz = 100: at most control_hz \(50\)"),
    ("faults: [{kind: stop, robot: 0, duraton_s: 2}]\n",
     r"faults\[0\]: unknown keys \['duraton_s'\]"),
    ("faults: [{kind: slip, robot: 0, factor: .inf}]\n", r"faults\[0\].factor = inf"),
    ("map: [1, 2]\n", r"map = \[1, 2\]: must be a string"),
    ("starts: [[0, 1e30]]\ngoals: [[1, 1]]\n", "starts: expected at most"),
    # a "billion laughs": a few hundred bytes that expand to ~10^9 nodes
    ("a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
     "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
     "e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]\nf: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]\n"
     "checkpoint: [*f, *f, *f, *f, *f, *f, *f, *f, *f]\n",
     "expands to more than 100000 nodes"),
    ("checkpoint: &a [*a]\n", "a recursive alias"),  # a node that contains itself
])
def test_bad_scenarios_are_rejected_naming_the_key(tmp_path, text, message):
    (tmp_path / "s.yaml").write_text(text)
    with pytest.raises(ValueError, match=message):
        Scenario.from_yaml(tmp_path / "s.yaml")
    proc = fleet_sim("--scenario", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "o"))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert re.search(message, lines[0]) and not (tmp_path / "o").exists()


def test_a_scenario_path_that_is_a_folder_or_binary(tmp_path):
    with pytest.raises(ValueError, match="is a folder, expected a scenario file"):
        Scenario.from_yaml(tmp_path)
    (tmp_path / "s.yaml").write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ValueError, match="not a text file"):
        Scenario.from_yaml(tmp_path / "s.yaml")


def test_summary_json_into_a_missing_folder_is_refused_before_the_run(tmp_path):
    proc = fleet_sim("--out", str(tmp_path / "o"), "--summary-json",
                     str(tmp_path / "no" / "s.json"), timeout=60)
    assert proc.returncode == 2 and "--summary-json" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()


def test_review_of_a_log_with_a_corrupt_chunk(tmp_path, monkeypatch):
    from sigma.fleet.runlog import mcapfile

    monkeypatch.setattr(mcapfile, "CHUNK_SIZE", 32 * 1024)  # a short run, several chunks
    out = tmp_path / "run"
    run_fleet(Scenario(robots=3, seed=4, map_size=12, planner="lacam"), out,
              emit=lambda line: None, progress=False)
    data = bytearray((out / "run.mcap").read_bytes())
    with open(out / "run.mcap", "rb") as f:  # the compressed bytes of the second chunk
        chunks = [c for c in make_reader(f).get_summary().chunk_indexes]
    assert len(chunks) >= 3
    second = chunks[1]
    start = second.chunk_start_offset + second.chunk_length // 2
    data[start:start + 32] = bytes(32)
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    log = read_log(tmp_path / "bad.mcap")
    assert not log.complete and log.plan is not None
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(tmp_path / "bad.mcap"),
                           "--json", str(tmp_path / "r.json")],
                          capture_output=True, text=True, timeout=120)
    assert "incomplete" in proc.stdout and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(out / "run.mcap"),
                           "--plot", str(tmp_path / "no" / "p.png")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--plot" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(("view", "size"), [("plan", (800, 800)), ("both", (1280, 480))])
def test_video_is_h264(tmp_path, view, size):
    import imageio_ffmpeg

    summary = run_fleet(Scenario(robots=2, map_size=10, seed=1, video=True, video_view=view),
                        tmp_path, emit=lambda s: None, progress=False)
    reader = imageio_ffmpeg.read_frames(summary["video"])
    meta = next(reader)
    assert meta["codec"] == "h264" and meta["size"] == size
    assert sum(1 for _ in reader) > 10


def test_the_plan_view_video_needs_no_gl(tmp_path):
    """The default video is drawn, not rendered: it runs where no offscreen GL can start."""
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--robots", "2",
                           "--map-size", "10", "--video", "--out", str(tmp_path / "v")],
                          capture_output=True, text=True, timeout=240,
                          env=_no_display_env(MUJOCO_GL="glfw"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "v" / "video.mp4").stat().st_size > 1000


def _no_display_env(**extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    return {**env, **extra}


@pytest.mark.slow
def test_video_without_mujoco_gl_on_a_machine_without_a_display_picks_egl_or_osmesa(tmp_path):
    """The README's video command, pasted as written on a server: no MUJOCO_GL set."""
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--robots", "2",
                           "--map-size", "10", "--video", "--video-view", "both", "--out",
                           str(tmp_path / "v")],
                          capture_output=True, text=True, timeout=240, env=_no_display_env())
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "v" / "video.mp4").stat().st_size > 1000
    assert "Traceback" not in proc.stderr


def test_a_renderer_that_cannot_start_fails_in_one_line_before_the_run(tmp_path):
    # GLFW needs a display: here there is none.
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--robots", "2",
                           "--map-size", "10", "--video", "--video-view", "both", "--out",
                           str(tmp_path / "v")],
                          capture_output=True, text=True, timeout=240,
                          env=_no_display_env(MUJOCO_GL="glfw"))
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: video: cannot render offscreen with MUJOCO_GL=glfw")
    assert "MUJOCO_GL=egl" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "v" / "run.mcap").exists()  # no unreadable half log left behind


def test_a_run_without_out_goes_to_a_timestamped_folder_and_runs_latest(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--robots", "2",
                           "--map-size", "10"], capture_output=True, text=True, timeout=240,
                          cwd=tmp_path, env={**os.environ, "MUJOCO_GL": "egl"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    latest = tmp_path / "runs" / "latest"
    assert latest.is_symlink() and (latest / "run.mcap").is_file()
    printed = re.search(r"^log\s+(\S+)$", proc.stdout, re.M).group(1)
    assert (tmp_path / printed).resolve() == (latest / "run.mcap").resolve()


@pytest.mark.slow
def test_a_killed_run_leaves_a_log_readable_up_to_its_last_second(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--out",
                             str(tmp_path), "--fidelity", "rollers", "--robots", "8",
                             "--map-size", "20"],  # a run of half a minute or more
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while not (tmp_path / "run.mcap").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(4.0)
    proc.kill()  # no chance to close the file
    proc.wait(timeout=30)
    log = read_log(tmp_path / "run.mcap")
    assert not log.complete and log.plan is not None and log.grid is not None
    # simulated seconds recovered, on the run's clock (not the wall clock's epoch)
    assert log.states and 0.5 < log.states[-1][0] < 120 and log.events


@pytest.mark.parametrize("fraction", [0.1, 0.35, 0.5, 0.8, 0.97])
def test_logs_cut_anywhere_are_read_as_far_as_they_go(default_run, tmp_path, fraction):
    out, _ = default_run
    data = (out / "run.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: int(len(data) * fraction)])
    log = read_log(tmp_path / "cut.mcap")
    assert not log.complete and log.problem


def test_a_failed_learned_rollout_falls_back_to_lacam_and_says_so(tmp_path):
    from sigma.policy import SigmaPolicy

    ckpt = tmp_path / "untrained.pt"
    SigmaPolicy.from_preset("tiny", seed=0).save(ckpt)  # random weights: fails on the grid
    scenario = Scenario(robots=4, seed=2, map_size=12, planner="sigma", checkpoint=str(ckpt),
                        max_plan_steps=64, shield="none")
    lines: list[str] = []
    summary = run_fleet(scenario, tmp_path / "a", emit=lines.append, progress=False)
    assert summary["planner"] == "lacam" and summary["learned_planner_failed"] == "sigma"
    assert summary["success"] and "sigma did not solve this instance" in summary["note"]
    # Said once while it runs, and in full once, in the summary (not the same note twice).
    assert any(line.startswith("sigma did not solve the instance on the grid: falling back")
               for line in lines)
    assert not any(summary["note"] in line for line in lines)
    assert describe(summary).count(summary["note"]) == 1
    log = read_log(tmp_path / "a" / "run.mcap")
    assert log.metadata["planner"]["tried"] == "sigma"

    kept = run_fleet(Scenario(**{**scenario.to_dict(), "fallback": "none"}), tmp_path / "b",
                     emit=lambda line: None, progress=False)
    assert kept["planner"] == "sigma" and not kept["grid_success"] and not kept["success"]


def test_a_solved_learned_rollout_is_what_the_robots_execute(tmp_path):
    import hashlib

    from tests.heuristic import heuristic_policy

    ckpt = tmp_path / "heuristic.pt"
    heuristic_policy("sigma").save(ckpt)  # solves this 3-robot instance in 10 steps
    scenario = Scenario(robots=3, seed=5, map_size=10, planner="sigma", checkpoint=str(ckpt),
                        max_plan_steps=64)
    lines: list[str] = []
    summary = run_fleet(scenario, tmp_path / "run", emit=lines.append, progress=False)
    assert summary["planner"] == "sigma" and summary["grid_success"] and summary["success"]
    assert not summary.get("learned_planner_failed") and not any("note:" in x for x in lines)
    assert summary["makespan_steps"] == 10
    log = read_log(tmp_path / "run" / "run.mcap")
    assert log.metadata["planner"]["name"] == "sigma"
    assert log.metadata["planner"]["checkpoint_sha256"] == \
        hashlib.sha256(ckpt.read_bytes()).hexdigest()


def test_no_shipped_checkpoint_plans_with_lacam_and_a_wrong_variant_is_refused(tmp_path,
                                                                              monkeypatch):
    from sigma.fleet.planning import plan_grid
    from sigma.policy import policy as policy_module
    from tests.heuristic import heuristic_policy

    monkeypatch.setattr(policy_module, "SHIPPED_CHECKPOINT", tmp_path / "weights" / "sigma.pt")
    scenario = Scenario(robots=3, seed=5, map_size=10, planner="dhc")
    lines: list[str] = []
    plan = plan_grid(scenario, scenario.instance(), lines.append)
    assert plan.planner == "lacam" and plan.grid_success
    # Said once, in the plan's note (the run's summary prints it), not also while planning.
    assert plan.note == (f"no shipped dhc checkpoint at {tmp_path / 'weights' / 'dhc.pt'}; "
                         "planning with LaCAM instead") and lines == []

    ckpt = tmp_path / "dhc.pt"
    heuristic_policy("dhc").save(ckpt)
    wrong = Scenario(robots=3, seed=5, map_size=10, planner="sigma", checkpoint=str(ckpt))
    with pytest.raises(RuntimeError, match="holds a dhc policy, the scenario's planner is sigma"):
        plan_grid(wrong, wrong.instance(), lines.append)
    missing = Scenario(robots=3, seed=5, map_size=10, planner="sigma",
                       checkpoint=str(tmp_path / "nope.pt"))
    with pytest.raises(RuntimeError, match="nope.pt"):
        plan_grid(missing, missing.instance(), lines.append)


def test_the_shield_keeps_a_crowd_moving_and_the_run_says_so(tmp_path):
    """14 robots in a 12 x 12 room: the hand-set agent alone pushes into its neighbours and
    never finishes; in the PIBT shield its rollout solves, and that is what the robots drive."""
    from sigma.fleet.planning import time_limit_for
    from tests.heuristic import heuristic_policy

    ckpt = tmp_path / "heuristic.pt"
    heuristic_policy("sigma").save(ckpt)
    crowd = dict(robots=14, seed=1, map_size=12, planner="sigma", checkpoint=str(ckpt),
                 fallback="none", max_plan_steps=96)
    alone = run_fleet(Scenario(**crowd, shield="none"), tmp_path / "none",
                      emit=lambda line: None, progress=False)
    assert not alone["grid_success"] and alone["shield"] == "none"
    lines: list[str] = []
    summary = run_fleet(Scenario(**crowd), tmp_path / "pibt", emit=lines.append, progress=False)
    assert summary["planner"] == "sigma" and summary["shield"] == "pibt"
    assert summary["grid_success"] and summary["success"]
    assert summary["robot_robot_contacts"] == 0
    assert 0 < summary["shield_changed"] < 0.5
    assert any(line.startswith("sigma planned in the pibt shield, which changed") for line in lines)
    # the default time limit follows the plan
    assert summary["time_limit_s"] == time_limit_for(summary["execution_bound_s"])
    assert 0 < summary["execution_bound_s"] < summary["makespan_s"]
    assert summary["makespan_s"] < summary["time_limit_s"]
    meta = read_log(tmp_path / "pibt" / "run.mcap").metadata["planner"]
    assert meta["shield"] == "pibt" and float(meta["shield_changed"]) == pytest.approx(
        summary["shield_changed"], abs=1e-6)
    assert "in the pibt shield (" in describe(summary)


def test_a_tiny_log_whose_chunk_claims_a_terabyte_is_refused_not_allocated(tmp_path):
    import struct

    import zstandard

    def record(opcode: int, content: bytes) -> bytes:
        return struct.pack("<BQ", opcode, len(content)) + content

    def string(text: str) -> bytes:
        return struct.pack("<I", len(text)) + text.encode()

    # A frame that does not say its size: a decompressor trusting the chunk allocates 1 TiB.
    payload = zstandard.ZstdCompressor(write_content_size=False).compress(b"\x00" * 64)
    chunk = (struct.pack("<QQQI", 0, 0, 2**40, 0) + string("zstd")
             + struct.pack("<Q", len(payload)) + payload)
    data = b"\x89MCAP0\r\n" + record(0x01, string("") + string("x")) + record(0x06, chunk)
    assert len(data) < 200
    (tmp_path / "bomb.mcap").write_bytes(data)
    log = read_log(tmp_path / "bomb.mcap")
    assert not log.complete and "claims 1099511627776 bytes uncompressed" in log.problem
    proc = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(tmp_path / "bomb.mcap")],
                          capture_output=True, text=True, timeout=120)
    assert "Traceback" not in proc.stderr and "MemoryError" not in proc.stderr + proc.stdout


def _lichtblick_accepts(layout: dict) -> None:
    """What Lichtblick (v1.28) checks when it imports a layout (`validateLayoutData`), and what
    its panels need to show anything: every mosaic leaf a configured panel of a known type,
    3D topics visible, plot series enabled and timed."""
    assert all(isinstance(layout[k], dict) for k in ("configById", "globalVariables",
                                                     "userNodes", "playbackConfig"))
    assert isinstance(layout["playbackConfig"]["speed"], float) and layout["version"] <= 1

    def leaves(node):
        if isinstance(node, str):
            return [node]
        assert node["direction"] in ("row", "column") and 0 < node.get("splitPercentage",
                                                                         50) < 100
        return leaves(node["first"]) + leaves(node["second"])

    ids = leaves(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"])
    assert {i.split("!")[0] for i in ids} <= {"3D", "Plot", "RosOut", "Table"}
    for panel_id, config in layout["configById"].items():
        if panel_id.startswith("Plot!"):
            assert all(p["enabled"] and p["timestampMethod"] == "receiveTime"
                       for p in config["paths"])
        if panel_id.startswith("3D!"):
            assert config["followTf"] == "world" and config["followMode"] == "follow-none"
            assert not config["scene"]["transforms"]["showLabel"]


def test_the_lichtblick_layout_frames_the_room_and_plots_fields_the_log_has(default_run):
    from sigma.fleet.runlog import schema as logschema
    from sigma.fleet.runlog.channels import SCENE_TOPICS, frame_names
    from sigma.fleet.runlog.layout import (
        LAYOUT_DATA_FILE,
        default_layout_data_json,
        layout_data,
        room_camera,
    )

    assert LAYOUT_DATA_FILE.read_text() == default_layout_data_json(), \
        "stale layout: python -m sigma.fleet.runlog.layout"
    out, _ = default_run
    summary = json.loads((out / "summary.json").read_text())
    shipped = json.loads(LAYOUT_DATA_FILE.read_text())
    # the run wrote its own, beside its log, and said so; for the default run it is the
    # shipped one
    assert summary["layout"] == str(out / "layout.json")
    assert json.loads((out / "layout.json").read_text()) == shipped
    _lichtblick_accepts(shipped)
    three_d = shipped["configById"]["3D!run"]
    assert all(three_d["topics"][t]["visible"] for t in SCENE_TOPICS)
    log = read_log(out / "run.mcap")
    n = summary["robots"]
    # every frame the log's /tf moves hidden (labels, axes, the lines from the world), which
    # leaves the robots' markers shown: they are entities in those frames
    assert set(three_d["transforms"]) == {f"frame:{f}" for f in ["world", *frame_names(n)]}
    fields = {f.name for f in logschema.message_class("RobotState").DESCRIPTOR.fields}
    for panel in ("Plot!speed", "Plot!tracking"):
        values = [p["value"] for p in shipped["configById"][panel]["paths"]]
        field = values[0].rsplit(".", 1)[1]
        assert field in fields
        assert values == [f"/robots/state.robots[{i}].{field}" for i in range(4)] + \
            [f"/robots/state.robots[:].{field}"]
    # the camera holds the room: its centre straight ahead, the far corners inside the view
    h, w = np.asarray(log.grid).shape
    cam = three_d["cameraState"]
    assert cam["targetOffset"][:2] == pytest.approx([(w - 1) * 0.15, (h - 1) * 0.15], abs=1e-3)
    half_fov = np.radians(cam["fovy"]) / 2
    assert np.degrees(np.arctan(h * 0.3 / 2 / cam["distance"])) < np.degrees(half_fov)
    # a bigger room: the camera further away, in proportion
    big = layout_data(80, 80, 0.3, 256)
    assert big["configById"]["3D!run"]["cameraState"]["distance"] == pytest.approx(
        room_camera(80, 80, 0.3)["distance"]) and \
        room_camera(80, 80, 0.3)["distance"] > 4 * cam["distance"]
    assert len(big["configById"]["3D!run"]["transforms"]) == 257


def test_the_shipped_foxglove_layout_is_current_and_shows_what_a_run_logs(default_run):
    from sigma.fleet.runlog import schema as logschema
    from sigma.fleet.runlog.layout import LAYOUT_FILE, SCENE_TOPICS, layout_json

    assert LAYOUT_FILE.read_text() == layout_json(), \
        "stale layout: python -m sigma.fleet.runlog.layout"
    layout = json.loads(LAYOUT_FILE.read_text())
    text = json.dumps(layout)
    out, _ = default_run
    with open(out / "run.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert set(SCENE_TOPICS) - {"/robots/alerts"} <= topics  # alerts: only when stopped
    for path in ("/robots/state.robots", "/log", "/executor/events.events"):
        assert f'"{path}"' in text and path.split(".")[0] in topics
    fields = {f.name for f in logschema.message_class("RobotState").DESCRIPTOR.fields}
    assert {"name", "tracking_error", "speed"} <= fields
    for field in ("tracking_error", "speed"):
        assert f'"dynamicValueField": "{field}"' in text
