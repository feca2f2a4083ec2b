"""Issue 40 (hostile and faulty surroundings, second round), the tracking side: tracking the
bridge can trust, or a stop that names why. Forged frames (another source, a second stream
interleaved, a frame number that jumps), impossible motion, motion that does not follow the
commands, a frozen stream and poses that are no poses, each against a backend fed frame by
frame; then the emulator's forger and blackout, in process and as the separate-process demo
(`python -m hw_bridge.emulator --demo --forge`)."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from hw_bridge import natnet
from hw_bridge.backend import HardwareBackend
from hw_bridge.client import NatNetClient
from hw_bridge.command_link import CommandSender, RobotReceiver, load_key
from hw_bridge.emulator import MARKER_HEIGHT, EmulatorOptions, demo_config
from sigma.fleet.safety import Safety, SafetyLimits
from tests.hw_bridge.test_bridge import Running, drive

FRAME_S = 1 / 120


class Feed:
    """A HardwareBackend of `n` robots whose NatNet client runs (its receiving thread, with
    nothing to receive) while the test hands it frames as if they came from the server's data
    port; the commands go to real receivers on loopback."""

    def __init__(self, n: int = 2, **config_changes) -> None:
        self.config = dataclasses.replace(demo_config(n), **config_changes)
        nat = self.config.natnet
        self.client = NatNetClient(nat.server, nat.command_port, data_port=nat.data_port,
                                   version=(4, 1))
        self.client.version = (4, 1)
        key = load_key(self.config.key_file)
        self.receivers = [RobotReceiver(i, key, ("127.0.0.1", 0), start_margin_s=0.0)
                          for i in range(n)]
        sender = CommandSender({i: rx.address for i, rx in enumerate(self.receivers)}, key,
                               self.config.ttl_s)
        self.backend = HardwareBackend(self.config, n, client=self.client, sender=sender)
        self.client.start()
        self.n, self.number, self.ts = n, 1000, 100.0
        self.ids = np.array([r.rigid_body for r in self.config.robots[:n]], np.int32)

    def frame(self, world: np.ndarray, *, number: int | None = None, ts: float | None = None,
              quaternion: np.ndarray | None = None, source=None) -> bytes:
        """Robots at `world` (n, 3: x, y, yaw), as Motive would stream them; the frame number
        and timestamp run on by themselves. Returns the datagram."""
        self.number = self.number + 1 if number is None else number
        self.ts = self.ts + FRAME_S if ts is None else ts
        pos, quat = self.mocap(world)
        if quaternion is not None:
            quat = quaternion
        bodies = natnet.RigidBodies(self.ids, pos, quat, np.full(self.n, 2e-4),
                                    np.ones(self.n, bool))
        data = natnet.build_frame((4, 1), self.number, bodies, self.ts)
        self.client.handle(data, self.client.clock(), source or self.client.expected_source)
        return data

    def mocap(self, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World poses (n, 3) -> Motive's positions and quaternions of the robots' bodies."""
        offsets = np.radians([r.yaw_offset_deg for r in self.config.robots[:self.n]])
        return self.config.calibration.to_mocap(np.asarray(world, float), MARKER_HEIGHT,
                                                offsets)

    def stream(self, seconds: float, world, *, command=None, real_time: bool = True) -> None:
        """Frames at 120 Hz for `seconds`: `world(t)` (n, 3) at stream time t; `command(t)`
        (n, 3) sent each 20 ms, as the fleet would."""
        start = time.monotonic()
        k = 0
        next_command = 0.0
        while k * FRAME_S < seconds:
            t = k * FRAME_S
            if real_time:
                delay = start + t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            self.frame(world(t))
            if command is not None and t >= next_command:
                self.backend.alarm()  # as the fleet loop asks, every tick
                self.backend.command(command(t))
                next_command += 0.02
            k += 1

    def close(self) -> None:
        self.backend.close()
        for rx in self.receivers:
            rx.close()


@pytest.fixture
def feed():
    f = Feed()
    yield f
    f.close()


STILL = np.array([[1.0, 1.0, 0.0], [2.0, 1.0, 0.0]])


def still(_t: float) -> np.ndarray:
    return STILL


def fleet_guard(backend: HardwareBackend, safety: Safety) -> str:
    """The fleet loop's guard stage (sigma.fleet.run._guard): the watchdog and geofence on the
    poses first, then the backend's alarm; returns the e-stop reason ('' for none)."""
    reading = backend.poses()
    safety.check(backend.clock.now(), reading.xyyaw, reading.stamp, reading.valid)
    alarm = backend.alarm()
    if alarm:
        safety.estop(alarm)
    return safety.estop_reason


# -- impossible motion ------------------------------------------------------------------------


def test_a_robot_50_m_away_is_a_forged_pose_not_a_geofence_breach(feed):
    """Issue 40, finding 1: three forged frames with one robot 50 m away stopped the fleet as
    a geofence breach, blaming the robot or the calibration. The pose is now refused (the fleet
    never sees it) and the alarm names what it is."""
    feed.stream(0.1, still, real_time=False)
    safety = Safety(SafetyLimits(geofence=(0.0, 0.0, 3.0, 3.0)), 2)
    assert fleet_guard(feed.backend, safety) == ""
    far = STILL.copy()
    far[0, 0] = 51.0
    for _ in range(3):
        feed.frame(far)
    reason = fleet_guard(feed.backend, safety)
    assert reason.startswith("implausible tracking: robot 0 (rigid body 101) moved 50.00 m in "
                             "8 ms, it can move 0.04 m at most"), reason
    np.testing.assert_allclose(feed.backend.poses().xyyaw[0, :2], STILL[0, :2], atol=1e-6)
    assert feed.backend.motion.rejected == 3
    assert feed.backend.link_stats()["tracking"]["implausible_poses"] == 3


@pytest.mark.parametrize("motion, expected", [
    ("spin", "turned"),             # a quarter turn in one frame
    ("sustained", "moves at 1.50 m/s, its drive manages 0.48 m/s"),
    ("sudden", "sped up from 0.00 to 0.90 m/s"),
])
def test_motion_the_drive_cannot_make_raises_the_alarm(feed, motion, expected):
    """Speed, yaw rate and acceleration against the robot's own limits (params.yaml: 0.48 m/s
    at the rim, 1.2 m/s^2), with a margin of 2: a forged stream that moves a robot in small
    steps is caught too."""
    if motion == "spin":
        feed.stream(0.1, still, real_time=False)
        turned = STILL.copy()
        turned[1, 2] = np.pi / 2
        feed.frame(turned)
    else:  # (sustained: moving from the first frame on; sudden: from a standstill)
        speed, still_for = (1.5, 0.0) if motion == "sustained" else (0.9, 0.3)

        def world(t: float) -> np.ndarray:
            out = STILL.copy()
            out[0, 0] += speed * max(0.0, t - still_for)
            return out

        feed.stream(still_for + 0.3, world)
    reason = feed.backend.alarm()
    assert reason.startswith("implausible tracking: robot ") and expected in reason, reason


def test_ordinary_motion_and_noise_raise_nothing(feed):
    """What the fleet does: drive at up to 0.4 m/s, turn, stop, with mocap noise."""
    rng = np.random.default_rng(1)

    def world(t: float) -> np.ndarray:
        out = STILL.copy()  # speeding up at 1 m/s^2 to 0.4 m/s, then steady, turning
        out[:, 0] += 0.5 * t * t if t < 0.4 else 0.08 + 0.4 * (t - 0.4)
        out[:, 2] += 0.5 * t
        return out + rng.normal(0.0, 0.0005, out.shape) * [1, 1, 4]

    def command(t: float) -> np.ndarray:
        return np.tile([min(0.4, 1.0 * t + 0.02), 0.0, 0.5], (2, 1))

    feed.stream(1.6, world, command=command)
    assert feed.backend.alarm() == "" and feed.backend.motion.rejected == 0


# -- against the commands sent ----------------------------------------------------------------


def test_tracking_that_does_not_follow_the_commands_raises_the_alarm(feed):
    """The forged-tracking attack of issue 40 (finding 1) in its quiet form: the stream keeps
    showing the robots where they were (copies of an old frame, noise added so that nothing is
    bit for bit the same) while the fleet drives them on, into walls. A robot commanded at 0.3
    m/s that moves less than a quarter of the commanded path in half a second raises it."""
    rng = np.random.default_rng(2)
    feed.stream(1.2, lambda t: STILL + rng.normal(0, 0.0003, STILL.shape),
                command=lambda t: np.tile([0.3, 0.0, 0.0], (2, 1)))
    reason = feed.backend.alarm()
    assert reason.startswith("robots do not follow their commands: robot 0 (rigid body 101) "
                             "moved 0.00"), reason
    assert "while commanded 0.1" in reason and "; robot 1 (rigid body 102) 0.00" in reason
    assert "2 robots stopped together" in reason
    assert "a frozen or replayed tracking stream" in reason


def test_a_robot_that_moves_without_being_commanded_raises_the_alarm(feed):
    """A forged stream (or a robot pushed) that shows a robot driving at 0.3 m/s while the
    fleet commands it to stand: within the drive's limits, not within its commands."""
    def world(t: float) -> np.ndarray:
        out = STILL.copy()
        out[1, 1] += 0.3 * max(0.0, t - 0.2)
        return out

    feed.stream(1.2, world, command=lambda t: np.zeros((2, 3)))
    reason = feed.backend.alarm()
    assert re.match(r"tracking does not follow the commands: robot 1 \(rigid body 102\) moved "
                    r"0\.\d\d m in 0\.5\d s, commanded 0\.00 m/s at most", reason), reason


# -- a frozen stream -------------------------------------------------------------------------


def test_no_new_frame_for_the_watchdogs_time_stops_the_run_naming_the_frozen_stream(feed):
    """Issue 40, finding 2: a frozen tracking stream ended only as 'not finished' (the time
    limit), the watchdog holding every robot meanwhile. Now no new frame for the watchdog's
    time (safety.stale_after_s, 0.1 s) is the alarm."""
    feed.stream(0.3, still)
    assert feed.backend.alarm() == ""
    stopped = time.monotonic()
    while not feed.backend.alarm() and time.monotonic() - stopped < 1.0:
        time.sleep(0.005)
    took = time.monotonic() - stopped
    reason = feed.backend.alarm()
    assert reason.startswith("tracking stream frozen: no new NatNet frame for 0.1"), reason
    assert reason.endswith("(more than 0.1 s)")
    assert 0.1 <= took <= 0.1 + 0.06, took  # within the watchdog's time and one receive poll


def test_repeated_frames_are_no_new_frames(feed):
    """A stream that repeats one frame (its number does not advance) is frozen too."""
    feed.stream(0.2, still)
    data = feed.frame(STILL)
    start = time.monotonic()
    while time.monotonic() - start < 0.4 and not feed.backend.alarm():
        feed.client.handle(data, feed.client.clock(), feed.client.expected_source)
        time.sleep(FRAME_S)
    assert feed.backend.alarm().startswith("tracking stream frozen: no new NatNet frame for")
    assert feed.client.stats["dropped: out of order or repeated frame number"] >= 10


def test_frames_whose_poses_never_change_while_robots_drive_are_a_frozen_stream(feed):
    """Frame numbers advance but not one rigid body moves, not by a bit, while the fleet drives
    the robots: a replayed frame renumbered. (Standing robots may well show the same pose
    twice in a noiseless emulator: that is no alarm.)"""
    feed.stream(0.4, still)
    assert feed.backend.alarm() == ""
    start = time.monotonic()
    feed.stream(0.6, still, command=lambda t: np.tile([0.0, 0.0, 0.5], (2, 1)))
    reason = feed.backend.alarm()
    assert reason.startswith("tracking stream frozen: NatNet frames come, but no robot's pose "
                             "changed for"), reason
    assert feed.backend.alarm_at - (start - feed.backend.clock.t0) < 0.4


def test_the_stream_timeout_can_be_longer_than_the_watchdog():
    """`safety.stream_timeout_s` (bridge.yaml): a lab that would rather ride out short network
    outages (the watchdog holds the robots meanwhile) sets it longer."""
    f = Feed(stream_timeout_s=0.5)
    try:
        f.stream(0.2, still)
        time.sleep(0.3)
        assert f.backend.alarm() == ""
        time.sleep(0.3)
        assert f.backend.alarm().startswith("tracking stream frozen: no new NatNet frame")
    finally:
        f.close()


# -- poses that are no poses -----------------------------------------------------------------


@pytest.mark.parametrize("quaternion", [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0],
                                        [np.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 0.9, 0.0]])
def test_a_quaternion_that_is_no_rotation_is_no_pose(feed, quaternion):
    """Issue 40, finding 7: an all-zero quaternion was a valid pose (its yaw: 0). A quaternion
    that is not of unit length (zero, twice, NaN) makes that robot untracked in that frame: it
    keeps its last pose, goes stale and the watchdog stops it; the others are tracked."""
    feed.stream(0.1, still, real_time=False)
    before = feed.backend.poses().stamp.copy()
    time.sleep(0.02)
    q = feed.mocap(STILL)[1]
    q[0] = quaternion
    feed.frame(STILL, quaternion=q)
    reading = feed.backend.poses()
    assert reading.stamp[0] == before[0] and reading.stamp[1] > before[1]
    assert feed.backend.invalid_poses == 1 and feed.backend.alarm() == ""
    # parsed: the body is not tracked, whatever its flag says
    parsed = natnet.parse_frame(natnet.split_message(feed.frame(STILL, quaternion=q)).payload,
                                (4, 1))
    assert parsed.rigid_bodies.tracking_valid.tolist() == [False, True]


# -- the emulator's forger and blackout ------------------------------------------------------


def drive_with_alarm(run: Running, seconds: float, twist=(0.0, 0.0, 0.6), **config_changes):
    """The fleet loop's safety path with the backend's alarm (as sigma.fleet.run does)."""
    backend = HardwareBackend(dataclasses.replace(run.config, **config_changes), 3)
    alarms: list[tuple[float, str]] = []

    def on_tick(safety: Safety) -> None:
        alarm = backend.alarm()
        if alarm and not safety.estopped:
            safety.estop(alarm)
            backend.estop()
            alarms.append((time.monotonic(), alarm))

    try:
        backend.connect()
        ticks = drive(backend, Safety(SafetyLimits(), 3), seconds, twist=twist, on_tick=on_tick)
        time.sleep(0.1)
        final = [rx.poll() for rx in run.emulator.receivers]
        stats = backend.link_stats()
    finally:
        backend.close()
    return ticks, alarms, final, stats


@pytest.mark.parametrize("forge_from, ahead, expected", [
    ("port", 1000, "spoofed or second NatNet stream: 3 frames from 127.0.0.1:"),
    ("server", 1000, "NatNet frame number jumped from "),
    ("server", 1, "second NatNet stream: "),
])
def test_the_emulators_forger_is_caught_within_a_few_frames(forge_from, ahead, expected):
    """The tester's attack (issue 40, finding 1) by the emulator: from 0.5 s after the bridge
    connects, copies of one frame at 240 Hz with higher frame numbers, from another port of the
    server's address, or from the server's own data port (far ahead, or just ahead of the real
    numbers). Caught within 50 ms; every robot e-stopped."""
    options = EmulatorOptions(forge_at=0.5, forge_from=forge_from, forge_ahead=ahead)
    with Running(options) as run:
        ticks, alarms, final, _ = drive_with_alarm(run, 1.5)
        connected = run.emulator.t0 + run.emulator.t_connect
        forged = run.emulator.stats.forged_sent
    assert forged > 0 and alarms, (forged, alarms)
    (when, reason), = alarms
    assert reason.startswith(expected), reason
    assert when - (connected + 0.5) < 0.1 + 0.05, when - connected  # a few frames, one tick
    assert all((k["twists"] == 0).all() for k in ticks if k["t"] > when)
    assert all(c.state == "estop" for c in final)


def test_a_blackout_stops_the_run_within_the_watchdogs_time_naming_the_frozen_stream():
    """Issue 40, finding 2 against the emulator: no frame at all from 1 s on. The robots stop
    within 150 ms (the firmware's own log) and the alarm names the frozen stream."""
    with Running(EmulatorOptions(blackout=((1.0, 5.0),))) as run:
        ticks, alarms, final, stats = drive_with_alarm(run, 1.6)
        (t_dark,) = run.emulator.dark_at
        stopped = run.emulator.stopped_at
    (when, reason), = alarms
    assert reason.startswith("tracking stream frozen: no new NatNet frame for 0.1"), reason
    assert 0.1 <= when - t_dark <= 0.1 + 0.1, when - t_dark
    for robot in range(3):
        halts = [t for r, t in stopped if r == robot and t > t_dark]
        assert halts and halts[0] - t_dark <= 0.15, (robot, halts[:1], t_dark)
    assert all(c.state == "estop" for c in final)
    assert stats["tracking"]["alarm"] == reason


def _demo(tmp_path, *flags: str) -> tuple[subprocess.CompletedProcess, dict, dict]:
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "hw_bridge.emulator", "--demo", "--out", str(out), "--robots",
         "4", "--map-size", "10", *flags], capture_output=True, text=True, timeout=240)
    summary = json.loads((out / "summary.json").read_text())
    emulator = json.loads((out / "emulator.json").read_text())
    return proc, summary, emulator


@pytest.mark.slow
def test_the_forged_tracking_run_ends_with_no_contact_and_an_alert_naming_the_spoofed_stream(
        tmp_path):
    """Issue 40's "must show": the fleet against the emulator, as separate processes, while a
    forger on this computer sends copied frames from another port, 240 a second with higher
    frame numbers, from 2 s after the bridge connects. The tester counted 20 robot-robot and
    120 to 428 robot-wall contacts, and the fleet reported nothing. Now: 0 contacts in the
    emulator's own count (MuJoCo's), and an e-stop naming the spoofed stream on the console,
    in the summary and in the log."""
    proc, summary, emulator = _demo(tmp_path, "--forge", "2", "--forge-rate", "240")
    assert proc.returncode == 1, proc.stdout + proc.stderr  # stopped: not a success
    assert emulator["forged_sent"] > 0
    assert emulator["robot_robot_contacts"] == 0 and emulator["robot_wall_contacts"] == 0
    reason = summary["estop"]
    assert reason.startswith("spoofed or second NatNet stream: 3 frames from 127.0.0.1:"), reason
    config = json.loads(json.dumps(__import__("yaml").safe_load(
        (tmp_path / "demo" / "bridge.yaml").read_text())))
    assert f"not the server's 127.0.0.1:{config['natnet']['data_port']}" in reason
    assert f"E-STOP: {reason}" in proc.stdout
    assert "emulator: 0 robot-robot and 0 robot-wall contacts" in proc.stdout
    assert summary["link"]["tracking"]["alarm"] == reason
    from sigma.fleet.review import read_log

    texts = [m.get("message", "") for m in read_log(tmp_path / "demo" / "run.mcap").logs]
    assert f"E-STOP: {reason}" in texts


@pytest.mark.slow
def test_a_frozen_stream_ends_the_run_with_the_reason_in_the_summary(tmp_path):
    """Issue 40, finding 2, end to end: the stream stops 2 s after the bridge connects (and
    stays dark); the run ends at once with the frozen stream as its e-stop, not at the time
    limit as 'not finished'."""
    proc, summary, emulator = _demo(tmp_path, "--blackout", "2:60")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert summary["estop"].startswith("tracking stream frozen: no new NatNet frame for 0.1")
    assert "E-STOP: tracking stream frozen" in proc.stdout
    assert emulator["robot_robot_contacts"] == 0 and emulator["robot_wall_contacts"] == 0
