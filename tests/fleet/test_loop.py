"""The fleet loop's behaviours (`run_fleet`), in process, on the kinematic fake backend
(`fake_backend.FakeBackend`): a clean run, e-stops (requested, geofence), the speed and
acceleration limits, lost and stale poses, each injected fault kind, the time limit,
Ctrl-C, an exception inside a tick, contacts. Three robots on an open 5 x 6 map: a run is a
few hundred ticks, a fraction of a second. The robots move exactly as commanded, so a test can
say where a robot was and what it was told at any tick."""

import json
import signal
import threading
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from robots.mecanum.params import RobotParams
from sigma.fleet import Scenario, run_fleet
from sigma.fleet.backend import Contact
from sigma.fleet.review import read_log
from sigma.fleet.safety import Safety, SafetyLimits

from .fake_backend import FakeFactory, Jump, Script, Window

DT = 0.02  # the scenario's 50 Hz control rate
STARTS = ((0, 0), (4, 0), (2, 5))
GOALS = ((4, 5), (0, 5), (2, 0))
CELL = 0.3
PARAMS = RobotParams.load()  # once: loading it costs a run 20 ms


def goal_xy(robot: int) -> np.ndarray:
    row, col = GOALS[robot]
    return np.array([col * CELL, (4 - row) * CELL])  # map height 5


def start_xy(robot: int) -> np.ndarray:
    row, col = STARTS[robot]
    return np.array([col * CELL, (4 - row) * CELL])


@pytest.fixture(scope="module")
def map_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("map") / "open.map"
    path.write_text("type octile\nheight 5\nwidth 6\nmap\n" + "......\n" * 5)
    return path


def scenario_of(map_file, **changes) -> Scenario:
    return Scenario(map=str(map_file), starts=STARTS, goals=GOALS, planner="lacam",
                    plan_candidates=1, **changes)


def fleet(out, map_file, script=None, *, record=False, estop=None, emit=None, backend=None,
          **changes):
    """One run on the fake; (summary, the fake backend)."""
    factory = FakeFactory(script, **(backend or {}))
    summary = run_fleet(scenario_of(map_file, **changes), out, emit=emit or (lambda line: None),
                        progress=False, params=PARAMS, record=record, backend=factory,
                        estop=estop)
    return summary, factory.backend


@pytest.fixture(scope="module")
def clean(tmp_path_factory, map_file):
    out = tmp_path_factory.mktemp("clean")
    summary, fake = fleet(out, map_file, record=True)
    return SimpleNamespace(summary=summary, fake=fake, log=read_log(out / "run.mcap"))


def speeds(fake, robot, since=-np.inf, until=np.inf) -> np.ndarray:
    """Planar speeds commanded to `robot` at ticks in [since, until)."""
    return np.linalg.norm(fake.commanded(robot, since, until)[:, :2], axis=1)


def poses(fake, robot, since=-np.inf, until=np.inf) -> np.ndarray:
    """(m, 3) true poses of `robot` at times in [since, until]."""
    return np.array([p[robot] for t, p in fake.trajectory if since - 1e-9 <= t <= until + 1e-9])


def faults_of(log) -> list[tuple[float, int, str]]:
    return [(round(e["t"], 2), e["robot"], e["detail"]) for e in log.events
            if e["kind"] == "fault"]


def messages(log, text) -> list[tuple[float, str]]:
    return [(round(m["t"], 2), m["message"]) for m in log.logs if text in m["message"]]


def test_a_clean_run_arrives_every_robot_on_its_goal_and_stops(clean):
    s, fake = clean.summary, clean.fake
    assert s["success"] and not s["interrupted"] and s["estop"] is None
    assert s["backend"] == "fake" and s["fidelity"] == "kinematic" and s["robots"] == 3
    arrival = s["arrival_s"]
    assert None not in arrival
    assert list(np.argsort(arrival)) == [2, 1, 0]  # robot 2 has the shortest path
    assert s["makespan_s"] == pytest.approx(max(arrival), abs=1e-3)
    assert s["sim_s"] == pytest.approx(s["makespan_s"], abs=1e-9)  # ends on the last arrival
    assert s["execution_bound_s"] < s["makespan_s"] < s["time_limit_s"]
    assert s["robot_robot_contacts"] == 0 and s["robot_wall_contacts"] == 0
    assert s["emergency_stops"] == 0
    for r in range(3):
        assert np.linalg.norm(fake.xyyaw[r, :2] - goal_xy(r)) < 0.05
    # one command a tick, every tick; started once, stopped and closed once, at the end
    times = np.array([t for t, _ in fake.commands])
    assert times[0] == 0.0 and np.allclose(np.diff(times), DT)
    assert len(times) == round(s["sim_s"] / DT)
    assert fake.calls == [(0.0, "start"), (s["sim_s"], "stop"), (s["sim_s"], "close")]
    assert speeds(fake, 0).max() == pytest.approx(0.4)  # the controller's top speed
    assert fake.halts == [] and not fake.twists.any()
    # the log says the same
    log = clean.log
    assert log.complete
    arrived = {e["robot"]: e["t"] for e in log.events if e["kind"] == "arrived"}
    assert sorted(arrived) == [0, 1, 2]
    assert [arrived[r] for r in range(3)] == pytest.approx(arrival, abs=1e-3)
    assert messages(log, "arrived at") == [(round(arrival[r], 2),
                                            f"robot {r} arrived at t = {arrival[r]:.2f} s")
                                           for r in (2, 1, 0)]
    assert log.logs[-1]["message"] == "stop: all robots arrived"
    assert json.loads(log.metadata["summary"]["success"]) is True
    assert faults_of(log) == [] and not any(e["kind"] == "contact" for e in log.events)


def test_an_estop_requested_stops_every_robot_at_once_and_ends_the_run(tmp_path, map_file):
    pressed = threading.Event()
    lines: list[str] = []
    s, fake = fleet(tmp_path, map_file, Script(estop_at=2.0), estop=pressed, emit=lines.append,
                    backend={"estop_event": pressed}, record=True)
    assert s["estop"] == "e-stop requested" and not s["success"] and not s["interrupted"]
    assert s["sim_s"] == pytest.approx(2.0, abs=1e-9)
    assert s["arrival_s"] == [None, None, None] and s["makespan_s"] is None
    assert fake.called("estop") == [2.0]
    # moving at speed the tick before, all three get zero at once (not ramped down)
    t_before, before = fake.commands[-2]
    assert t_before == pytest.approx(2.0 - DT) and (np.linalg.norm(before[:, :2], axis=1)
                                                     > 0.1).sum() >= 2
    t_last, last = fake.commands[-1]
    assert t_last == 2.0 and not last.any()
    assert fake.calls[-2:] == [(2.0, "stop"), (2.0, "close")]
    assert fake.trajectory[-1][0] == 2.0  # no time passed after the e-stop
    assert "E-STOP: e-stop requested" in lines
    log = read_log(tmp_path / "run.mcap")
    assert log.complete and faults_of(log) == [(2.0, -1, "e-stop: e-stop requested")]
    assert messages(log, "E-STOP") == [(2.0, "E-STOP: e-stop requested")]
    assert log.logs[-1]["message"] == "stop: e-stop (e-stop requested)"


def test_a_backend_alarm_stops_every_robot_with_its_reason(tmp_path, map_file):
    lines: list[str] = []
    s, fake = fleet(tmp_path, map_file, Script(alarm_at=1.5, alarm="a second NatNet stream"),
                    emit=lines.append, record=True)
    assert s["estop"] == "a second NatNet stream" and not s["success"]
    assert s["sim_s"] == pytest.approx(1.5, abs=1e-9) and fake.called("estop") == [1.5]
    t_last, last = fake.commands[-1]
    assert t_last == 1.5 and not last.any()
    assert "E-STOP: a second NatNet stream" in lines
    log = read_log(tmp_path / "run.mcap")
    assert faults_of(log) == [(1.5, -1, "e-stop: a second NatNet stream")]


def test_a_robot_measured_off_the_map_trips_the_geofence(tmp_path, map_file):
    s, fake = fleet(tmp_path, map_file, Script(jumps=[Jump(0, 1.0, dx=-1.0)]), record=True)
    assert not s["success"] and s["estop"].startswith("geofence: robot 0 at (")
    # the map's bounds (cell edges) widened by the backend's 0.3 m margin
    assert s["estop"].endswith("is outside [-0.45, 1.95] x [-0.45, 1.65]")
    assert s["sim_s"] == pytest.approx(1.0, abs=1e-9)
    assert fake.called("estop") == [1.0]
    t_last, last = fake.commands[-1]
    assert t_last == 1.0 and not last.any()
    assert speeds(fake, 0, 1.0 - DT, 1.0)[0] > 0.1
    log = read_log(tmp_path / "run.mcap")
    assert log.complete and faults_of(log) == [(1.0, -1, f"e-stop: {s['estop']}")]
    assert messages(log, "E-STOP") == [(1.0, f"E-STOP: {s['estop']}")]
    assert log.logs[-1]["message"] == f"stop: e-stop ({s['estop']})"


def test_a_geofence_the_backend_sets_is_kept(tmp_path, map_file):
    """Robot 2 measured 0.35 m right of where it is at 0.5 s: inside the map's fence (x up to
    1.95 m), outside the backend's own (1.6 m)."""
    limits = SafetyLimits(geofence=(-0.2, -0.2, 1.6, 1.4))
    s, fake = fleet(tmp_path, map_file, Script(jumps=[Jump(2, 0.5, dx=0.35)]),
                    backend={"safety_limits": limits})
    measured = poses(fake, 2, 0.5, 0.5)[0, 0] + 0.35
    assert 1.6 < measured < 1.95
    assert s["estop"].startswith(f"geofence: robot 2 at ({measured:.2f}, ")
    assert s["estop"].endswith("is outside [-0.20, 1.60] x [-0.20, 1.40]")
    assert s["sim_s"] == pytest.approx(0.5, abs=1e-9)


@pytest.fixture(scope="module")
def limited(tmp_path_factory, map_file):
    """The first 3 s of a run on a backend whose safety limits are below what the controller
    asks (0.4 m/s, 1 m/s^2)."""
    limits = SafetyLimits(max_speed=0.15, max_accel=0.5)
    summary, fake = fleet(tmp_path_factory.mktemp("limited"), map_file, time_limit_s=3.0,
                          backend={"safety_limits": limits})
    return SimpleNamespace(summary=summary, fake=fake,
                           twists=np.stack([tw for _, tw in fake.commands]))


def test_the_speed_and_acceleration_limits_of_the_backend_bind(limited, clean):
    s = limited.summary
    assert s["estop"] is None and s["sim_s"] == pytest.approx(3.0)  # clamps, no e-stop
    speed = np.linalg.norm(limited.twists[..., :2], axis=2)
    assert speed.max() >= 0.15 - 1e-9  # the limit is reached
    assert speeds(clean.fake, 0).max() > 0.3  # what the controller asks without it
    # per axis, per tick, the command changes by at most max_accel * dt (0.01 m/s)
    assert np.abs(np.diff(limited.twists, axis=0))[..., :2].max() == pytest.approx(0.5 * DT)
    clean_twists = np.stack([tw for _, tw in clean.fake.commands])
    assert np.abs(np.diff(clean_twists, axis=0))[..., :2].max() > 0.5 * DT


def test_no_command_exceeds_the_backend_speed_limit(limited):
    speed = np.linalg.norm(limited.twists[..., :2], axis=2)
    assert speed.max() <= 0.15 + 1e-9


def test_a_lost_pose_stops_that_robot_holds_the_fleet_and_the_run_resumes(
        tmp_path, map_file, clean):
    s, fake = fleet(tmp_path, map_file, Script(invalid=[Window(0, 2.6, 3.6)]), record=True)
    log = read_log(tmp_path / "run.mcap")
    assert faults_of(log) == [(2.6, 0, "tracking lost"), (3.6, 0, "tracking back")]
    assert messages(log, "watchdog") == [
        (2.6, "watchdog: robot 0 pose stale or invalid: robot stopped, fleet held"),
        (3.6, "watchdog: robot 0 tracked again")]
    # robot 0: driving the tick before, zero at once, and still while it is not tracked
    assert speeds(fake, 0, 2.6 - DT, 2.6)[0] > 0.1
    assert not speeds(fake, 0, 2.6, 3.6).any()
    assert np.ptp(poses(fake, 0, 2.6, 3.6), axis=0) == pytest.approx(0.0, abs=1e-12)
    assert speeds(fake, 0, 3.6).max() > 0.1  # and drives on once tracked again
    # The fleet is held: nobody is granted a cell meanwhile (in the clean run robot 0 was, and
    # robot 1, at 3.06 s, on a path robot 0 had left); the others drive on in the cells they
    # hold.
    def allowed(events):
        return [e["robot"] for e in events if e["kind"] == "allowed" and 2.6 <= e["t"] < 3.599]
    assert allowed(clean.log.events) == [0, 1] and allowed(log.events) == []
    assert speeds(fake, 1, 2.6, 3.6).max() > 0.1
    assert s["success"] and None not in s["arrival_s"]  # robot 0 waited later on anyway


def test_a_stale_pose_is_caught_once_it_is_older_than_stale_after_s(tmp_path, map_file):
    """Robot 2's pose stops updating at 1.0 s (its stamp stays 1.0): caught on the first tick
    at which it is more than 0.1 s old, let go when it updates again at 1.6 s."""
    s, fake = fleet(tmp_path, map_file, Script(stale=[Window(2, 1.0, 1.6)]), record=True,
                    time_limit_s=2.5)
    log = read_log(tmp_path / "run.mcap")
    (t_lost, r_lost, what_lost), back = faults_of(log)
    assert r_lost == 2 and what_lost == "tracking lost" and 1.1 <= t_lost <= 1.12
    assert back == (1.6, 2, "tracking back")
    assert speeds(fake, 2, t_lost - DT, t_lost)[0] > 0.1
    assert not speeds(fake, 2, t_lost - 1e-6, 1.6).any()
    assert s["sim_s"] == pytest.approx(2.5) and not s["success"]


def test_a_delay_holds_a_robot_on_its_start_and_it_arrives_later(tmp_path, map_file, clean):
    """A delay holds the robot from the start until start_s + duration_s."""
    s, fake = fleet(tmp_path, map_file, record=True,
                    faults=({"kind": "delay", "robot": 2, "start_s": 0.5, "duration_s": 1.5},))
    assert not speeds(fake, 2, 0.0, 2.0).any() and speeds(fake, 2, 2.0).max() > 0.1
    assert np.abs(poses(fake, 2, 0.0, 2.0)[:, :2] - start_xy(2)).max() == 0.0
    assert s["success"] and s["arrival_s"][2] > clean.summary["arrival_s"][2] + 0.25
    # the default time limit makes room for the delay
    assert s["time_limit_s"] == pytest.approx(clean.summary["time_limit_s"] + 2.0)
    log = read_log(tmp_path / "run.mcap")
    assert faults_of(log) == [(0.0, 2, "delay begins"), (2.0, 2, "delay ends")]
    assert messages(log, "fault:") == [(0.0, "fault: robot 2 delay begins"),
                                       (2.0, "fault: robot 2 delay ends")]


def test_a_stop_brakes_a_robot_at_the_acceleration_limit_without_halting_it(tmp_path,
                                                                          map_file):
    s, fake = fleet(tmp_path, map_file, time_limit_s=2.5,
                    faults=({"kind": "stop", "robot": 0, "start_s": 1.0, "duration_s": 1.0},))
    before, during = speeds(fake, 0, 1.0 - DT, 1.0)[0], speeds(fake, 0, 1.0, 2.0)
    assert before == pytest.approx(0.4)
    # Safety's 2 m/s^2: 0.04 m/s less each tick, 0.36 on the first (not zero at once)
    assert during[0] == pytest.approx(before - 2.0 * DT)
    assert np.diff(during).max() <= 1e-12 and -np.diff(during).max() <= 2.0 * DT + 1e-9
    assert not during[during.size // 2:].any()
    assert speeds(fake, 0, 2.0).max() > 0.1  # and drives again after
    assert fake.halts == []


def test_a_slip_scales_what_a_robot_is_commanded(tmp_path, map_file, clean):
    s, fake = fleet(tmp_path, map_file, time_limit_s=3.5, faults=(
        {"kind": "slip", "robot": 2, "start_s": 1.0, "duration_s": 2.0, "factor": 0.25},))
    settled = speeds(fake, 2, 1.2, 3.0)  # after the ramp down from 0.4 m/s
    assert settled.max() == pytest.approx(0.25 * 0.4)
    assert speeds(clean.fake, 2, 1.2, 3.0).max() == pytest.approx(0.4)
    assert speeds(fake, 2, 3.0).max() > 0.25 * 0.4 + 0.05  # full commands again after
    assert fake.halts == []


@pytest.mark.parametrize(("kind", "duration_s"), [("brake", 0.5), ("stall", 5.0)])
def test_a_brake_or_stall_halts_the_robot_at_once_for_its_default_duration(
        tmp_path, map_file, kind, duration_s):
    end = 1.0 + duration_s
    s, fake = fleet(tmp_path, map_file, time_limit_s=end + 0.5,
                    faults=({"kind": kind, "robot": 0, "start_s": 1.0},))
    halted = [t for t, mask in fake.halts]
    assert halted == pytest.approx(list(np.arange(1.0, end - 1e-9, DT)))
    assert all(mask.tolist() == [True, False, False] for _, mask in fake.halts)
    assert speeds(fake, 0, 1.0 - DT, 1.0)[0] == pytest.approx(0.4)
    assert not speeds(fake, 0, 1.0, end).any()  # zero on the first tick, not ramped
    assert np.ptp(poses(fake, 0, 1.0, end), axis=0) == pytest.approx(0.0, abs=1e-12)
    assert speeds(fake, 0, end).max() > 0.1  # and drives again after


def test_the_time_limit_ends_an_unfinished_run(tmp_path, map_file, clean):
    s, fake = fleet(tmp_path, map_file, record=True, time_limit_s=5.5)
    assert s["time_limit_s"] == 5.5 and not s["success"] and s["estop"] is None
    assert s["shield"] is None  # a classical planner's plan
    assert s["sim_s"] == pytest.approx(5.5, abs=1e-9) and not s["interrupted"]
    assert s["makespan_s"] is None
    # robot 2 (5.3 s in the clean run) arrived before the limit, the others did not
    assert s["arrival_s"][:2] == [None, None]
    assert s["arrival_s"][2] == pytest.approx(clean.summary["arrival_s"][2])
    assert s["arrival_s"][2] < 5.5
    assert fake.calls[-2:] == [(5.5, "stop"), (5.5, "close")] and not fake.twists.any()
    log = read_log(tmp_path / "run.mcap")
    assert log.complete and log.logs[-1]["message"] == "stop: time limit"


def test_ctrl_c_inside_the_loop_stops_every_robot_and_closes_the_log(tmp_path, map_file):
    lines: list[str] = []
    s, fake = fleet(tmp_path, map_file, Script(raise_at=2.0), record=True, emit=lines.append)
    assert s["interrupted"] and not s["success"] and s["estop"] is None
    assert s["sim_s"] == pytest.approx(2.0, abs=1e-9)
    # driving when interrupted; then zero twist to every robot, then the links closed
    assert (np.linalg.norm(fake.commands[-1][1][:, :2], axis=1) > 0.1).sum() >= 2
    assert fake.calls[-2:] == [(2.0, "stop"), (2.0, "close")] and not fake.twists.any()
    assert "interrupted: stopping the robots and closing the log" in lines
    log = read_log(tmp_path / "run.mcap")
    assert log.complete, log.problem
    assert json.loads(log.metadata["summary"]["interrupted"]) is True
    assert log.logs[-1]["message"] == "stop: interrupted"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP],
                         ids=["ctrl-c", "sigterm", "sighup"])
def test_a_signal_inside_a_tick_lets_the_tick_finish_then_stops(tmp_path, map_file, signum):
    # Raised where the signal lands (here: inside the backend's step; in a fresh install:
    # inside numba while it compiles a kernel, which turned it into a SystemError) it would
    # cut the tick short. The tick ends; the loop then stops as for Ctrl-C.
    # as in a terminal: under nohup SIGHUP is ignored, and an ignored signal stays ignored
    inherited = signal.signal(signum, signal.SIG_DFL if signum != signal.SIGINT
                              else signal.default_int_handler)
    try:
        before = {n: signal.getsignal(n) for n in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        lines: list[str] = []
        s, fake = fleet(tmp_path, map_file, Script(signal_at=2.0, signum=signum), record=True,
                        emit=lines.append)
        after = {n: signal.getsignal(n) for n in before}
    finally:
        signal.signal(signum, inherited)
    assert fake.signalled_at == pytest.approx(2.0) and fake.signalled_step_done
    assert s["interrupted"] and not s["success"] and s["estop"] is None
    assert s["sim_s"] == pytest.approx(2.0, abs=1e-9)  # the step to 2.0 s ended, then stop
    assert fake.calls[-2:] == [(s["sim_s"], "stop"), (s["sim_s"], "close")]
    assert not fake.twists.any() and "interrupted: stopping the robots and closing the log" in lines
    log = read_log(tmp_path / "run.mcap")
    assert log.complete and log.logs[-1]["message"] == "stop: interrupted"
    assert after == before  # the handlers given back


def test_a_tick_that_raises_still_stops_the_robots_and_closes_the_backend(tmp_path, map_file):
    script = Script(raise_at=1.0, raise_exc=RuntimeError("link lost"))
    factory = FakeFactory(script)
    with pytest.raises(RuntimeError, match="link lost"):
        run_fleet(scenario_of(map_file), tmp_path, emit=lambda line: None, progress=False,
                  params=PARAMS, record=True, backend=factory)
    fake = factory.backend
    assert fake.calls == [(0.0, "start"), (1.0, "stop"), (1.0, "close")]
    assert not fake.twists.any()
    log = read_log(tmp_path / "run.mcap")  # closed: what was logged is there, no summary
    assert log.plan is not None and log.logs[0]["message"].startswith("start: 3 robots")
    assert "summary" not in log.metadata and log.states


def test_contacts_the_backend_reports_are_counted_and_logged(tmp_path, map_file):
    script = Script(contacts=[Contact(1.5, "robot-robot", 0, 2),
                              Contact(2.5, "robot-wall", 1, -1)])
    s, fake = fleet(tmp_path, map_file, script, record=True, time_limit_s=3.0)
    assert s["robot_robot_contacts"] == 1 and s["robot_wall_contacts"] == 1
    assert s["sim_s"] == pytest.approx(3.0) and s["estop"] is None  # a contact ends nothing
    log = read_log(tmp_path / "run.mcap")
    assert [(round(e["t"], 2), e["robot"], e["other"], e["detail"]) for e in log.events
            if e["kind"] == "contact"] == [(1.5, 0, 2, "robot-robot"), (2.5, 1, -1, "robot-wall")]
    assert messages(log, "contact") == [(1.5, "contact robot-robot: robot 0 and robot 2"),
                                        (2.5, "contact robot-wall: robot 1")]


def test_a_fault_naming_a_missing_robot_is_refused_and_the_backend_closed(tmp_path, map_file):
    factory = FakeFactory()
    scenario = scenario_of(map_file, faults=({"kind": "stop", "robot": 5},))
    with pytest.raises(ValueError, match=r"faults\[0\]: robot 5 does not exist \(3 robots\)"):
        run_fleet(scenario, tmp_path, emit=lambda line: None, progress=False, params=PARAMS,
                  record=True, backend=factory)
    assert not factory.backends or factory.backend.called("close")


def test_a_fault_naming_a_missing_robot_leaves_no_unfinished_log(tmp_path, map_file):
    scenario = scenario_of(map_file, faults=({"kind": "stop", "robot": 5},))
    with pytest.raises(ValueError, match="robot 5 does not exist"):
        run_fleet(scenario, tmp_path, emit=lambda line: None, progress=False, params=PARAMS,
                  record=True, backend=FakeFactory())
    log_file = tmp_path / "run.mcap"
    assert not log_file.exists() or read_log(log_file).complete


@given(st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-5, 5)),
                min_size=3, max_size=40))
@example([(1.0, 1.0, 0.0)] * 15 + [(1.0, 0.0, 0.0)] * 3)  # at 45 degrees, then along x
@settings(max_examples=200, deadline=None)
def test_safety_limits_hold_together_for_any_command_sequence(commands):
    limits = SafetyLimits(max_speed=0.15, max_accel=0.5)
    safety = Safety(limits, 1)
    last = np.zeros((1, 3))
    step = np.array([limits.max_accel, limits.max_accel, limits.max_yaw_accel]) * DT
    for cmd in commands:
        out = safety.limit(np.array([cmd]), DT)
        assert np.linalg.norm(out[0, :2]) <= limits.max_speed + 1e-12
        assert abs(out[0, 2]) <= limits.max_yaw_rate + 1e-12
        assert (np.abs(out - last) <= step + 1e-12).all()
        last = out
