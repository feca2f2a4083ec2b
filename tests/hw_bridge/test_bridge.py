"""The bridge against the emulator over real loopback sockets: connect, poses in the world
frame, the watchdog (lost rigid body, dropped frames), the e-stop, the official SDK sample
client against the emulator, config errors, and the whole demo as separate processes."""

from __future__ import annotations

import contextlib
import io
import json
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from hw_bridge import natnet
from hw_bridge.backend import HardwareBackend
from hw_bridge.config import BridgeConfig
from hw_bridge.emulator import EmulatorOptions, MotiveEmulator, demo_config, free_ports
from sigma.fleet.safety import Safety, SafetyLimits
from sigma.fleet.scenario import Scenario
from sigma.grid.frames import cell_to_world
from tests.fleet.logcheck import check_log

SCENARIO = Scenario(map_size=10, robots=3, seed=1, planner="lacam", control_hz=50.0)


class Running:
    """An emulator serving in a background thread."""

    def __init__(self, options: EmulatorOptions, scenario: Scenario = SCENARIO,
                 multicast: bool = False) -> None:
        self.config = demo_config(scenario.instance().n_agents)
        if multicast:
            data = self.config.to_dict()
            data["natnet"].update(multicast=True, data_port=free_ports(1)[0])
            self.config = BridgeConfig.from_dict(data)
        self.emulator = MotiveEmulator(scenario, self.config, options)
        self.thread = threading.Thread(target=self.emulator.serve, kwargs={"duration_s": 30},
                                       daemon=True)

    def __enter__(self) -> Running:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.emulator.stop()
        self.thread.join(timeout=5)
        self.emulator.close()


def drive(backend: HardwareBackend, safety: Safety, seconds: float, twist=(0.0, 0.0, 0.6),
          hz: float = 50.0, on_tick=None) -> list[dict]:
    """The fleet loop's safety path at `hz`: poses -> watchdog -> limits -> command."""
    n = backend.n_robots
    ticks = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        reading = backend.poses()
        events = safety.check(backend.clock.now(), reading.xyyaw, reading.stamp, reading.valid)
        if on_tick is not None:
            on_tick(safety)
        out = safety.limit(np.tile(twist, (n, 1)), 1.0 / hz)
        backend.command(out)
        ticks.append({"t": time.monotonic(), "twists": out.copy(), "stale": safety.stale.copy(),
                      "hold": safety.hold, "events": events, "xyyaw": reading.xyyaw.copy()})
        backend.advance(1.0 / hz)
    return ticks


def drive_emulated(options: EmulatorOptions, seconds: float, on_tick=None, **config_changes):
    """Connect a bridge to a fresh emulator and drive it; returns (running emulator, ticks)."""
    import dataclasses

    with Running(options) as run:
        backend = HardwareBackend(dataclasses.replace(run.config, **config_changes), 3)
        try:
            backend.connect()
            safety = Safety(SafetyLimits(), 3)
            hook = None if on_tick is None else (lambda s: on_tick(s, run, backend))
            ticks = drive(backend, safety, seconds, on_tick=hook)
            time.sleep(0.1)
            run.final_commands = [rx.poll() for rx in run.emulator.receivers]
        finally:
            backend.close()
    return run, ticks


def test_poses_arrive_in_the_grid_world_frame():
    with Running(EmulatorOptions(version=(3, 0), noise_m=0.0, noise_rad=0.0)) as run:
        backend = HardwareBackend(run.config, 3)
        try:
            assert "NatNet 3.0" in backend.connect()
            inst = SCENARIO.instance()
            starts = cell_to_world(inst.starts, inst.shape[0], SCENARIO.cell_size)
            backend.check_starts(starts)
            reading = backend.poses()
            # the demo's calibration is a 30 degree turn and an offset: undone exactly
            np.testing.assert_allclose(reading.xyyaw[:, :2], starts, atol=2e-3)
            np.testing.assert_allclose(reading.xyyaw[:, 2], 0.0, atol=2e-3)
            assert reading.valid.all()
            assert backend.clock.now() - reading.stamp.max() < 0.1
            with pytest.raises(RuntimeError, match="from its start cell"):
                backend.check_starts(starts + np.array([0.5, 0.0]))
        finally:
            backend.close()


def test_multicast_streaming():
    try:
        run = Running(EmulatorOptions(version=(4, 1)), multicast=True)
    except OSError as exc:
        pytest.skip(f"no multicast on this host's loopback: {exc}")
    with run:
        backend = HardwareBackend(run.config, 3)
        try:
            backend.connect()  # raises unless every robot's rigid body arrived by multicast
            assert backend.poses().valid.all() and backend.client.multicast
        finally:
            backend.close()


def test_garbage_datagrams_do_not_stop_the_client_receiving():
    with Running(EmulatorOptions()) as run:
        backend = HardwareBackend(run.config, 3)
        try:
            backend.connect()
            port = backend.client.command_socket.getsockname()[1]
            junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            rng = np.random.default_rng(0)
            for _ in range(200):
                junk.sendto(rng.bytes(int(rng.integers(0, 300))), ("127.0.0.1", port))
            junk.sendto(b"\x07\x00\xff\xff" + bytes(20), ("127.0.0.1", port))  # lying size
            junk.close()
            before = backend.frames_received
            time.sleep(0.5)
            backend.poses()
            assert backend.frames_received - before > 30  # 120 Hz kept flowing
            dropped = sum(v for k, v in backend.client.stats.items() if k.startswith("dropped"))
            assert dropped >= 150  # (random bytes can look like another message type)
        finally:
            backend.close()


def test_a_forged_frame_moves_no_robot_and_holds_back_no_real_frame():
    """An attacker on the network sends Motive-like frames: from another address, or from the
    server's own address on another port (issue 40, finding 1: that one used to be taken).
    Both are dropped and the real frames flow on; a third such frame is a second stream: the
    alarm names it, and the backend commands nothing but zero from then on."""
    with Running(EmulatorOptions(noise_m=0.0, noise_rad=0.0)) as run:
        backend = HardwareBackend(run.config, 3)
        try:
            backend.connect()
            inst = SCENARIO.instance()
            starts = cell_to_world(inst.starts, inst.shape[0], SCENARIO.cell_size)
            port = backend.client.command_socket.getsockname()[1]
            body = int(run.config.robots[0].rigid_body)
            forged = natnet.build_frame(backend.client.version, 10**9, natnet.RigidBodies(
                np.array([body], np.int32), np.array([[5.0, 0.0, 5.0]]),
                np.array([[0.0, 0.0, 0.0, 1.0]]), np.zeros(1), np.ones(1, bool)), 0.0)
            sources = []
            for source in ("127.0.0.2", "127.0.0.1"):  # a stranger, then the server's address
                attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                attacker.bind((source, 0))
                sources.append(attacker.getsockname())
                before = backend.frames_received
                attacker.sendto(forged, ("127.0.0.1", port))
                attacker.close()
                time.sleep(0.4)
                reading = backend.poses()
                assert backend.frames_received - before > 30, source  # 120 Hz kept flowing
                np.testing.assert_allclose(reading.xyyaw[:, :2], starts, atol=5e-3)
            assert backend.client.stats["dropped: not from the configured server"] == 2
            assert backend.alarm() == ""  # two strays: dropped, no stream yet
            backend.command(np.tile([0.1, 0.0, 0.0], (3, 1)))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
                attacker.bind(("127.0.0.1", 0))
                attacker.sendto(forged, ("127.0.0.1", port))
                time.sleep(0.1)
            alarm = backend.alarm()
            data_port = run.config.natnet.data_port
            assert alarm.startswith(f"spoofed or second NatNet stream: 3 frames from "
                                    f"{sources[0][0]}:{sources[0][1]} and 2 more sources, not "
                                    f"the server's 127.0.0.1:{data_port}"), alarm
            assert (backend._twists == 0).all()  # the robots were stopped at once
            backend.command(np.tile([0.1, 0.0, 0.0], (3, 1)))
            time.sleep(0.05)
            assert all((rx.poll().twist == 0).all() for rx in run.emulator.receivers)
            assert "ALARM: spoofed or second NatNet stream" in backend.report()[1]
        finally:
            backend.close()


def test_lost_rigid_body_stops_that_robot_within_150_ms_and_the_fleet_resumes():
    lose_at, lost_for = 1.0, 0.6
    run, ticks = drive_emulated(EmulatorOptions(lose=((1, lose_at, lost_for),)), 2.6)
    # From the emulator's first frame that reported the loss (its wall time, not its
    # simulated time, which may lag on a loaded machine); lose_at counts from the connection.
    (robot, t_lost), = run.emulator.lost_at
    connected = run.emulator.t0 + run.emulator.t_connect
    assert robot == 1 and abs(t_lost - (connected + lose_at)) < 0.1
    # The robot's side: its firmware (the emulator's receiver) applies zero twist.
    halts = [t for r, t in run.emulator.stopped_at if r == 1 and t > t_lost]
    assert halts, "robot 1 was never stopped"
    assert halts[0] - t_lost <= 0.15, f"robot 1 stopped {1000 * (halts[0] - t_lost):.0f} ms late"
    during = [k for k in ticks if t_lost + 0.15 < k["t"] < t_lost + lost_for]
    assert during and all(k["twists"][1, 2] == 0.0 and k["hold"] for k in during)
    assert all(k["twists"][0, 2] > 0 for k in during)  # the others keep their own motion
    # It resumes when tracking returns (a loaded machine may trip the watchdog again later:
    # that is the watchdog doing its job, so only the resumption is asserted).
    after = [k for k in ticks if k["t"] > t_lost + lost_for]
    resumed = [k for k in after if k["twists"][1, 2] > 0 and not k["hold"]]
    assert resumed and resumed[0]["t"] - (t_lost + lost_for) < 0.3
    assert any(1 in k["events"].stale for k in ticks)
    assert any(1 in k["events"].recovered for k in ticks)
    # the emulated robot obeyed: it turned less than the others
    assert ticks[-1]["xyyaw"][1, 2] != pytest.approx(ticks[-1]["xyyaw"][0, 2], abs=0.1)


def test_faults_count_from_the_bridge_connection_not_from_the_emulator_start():
    """A fleet side that takes long to start (imports, planning on a loaded machine) still
    meets the fault it asked for: --lose and --blackout count from the first NAT_CONNECT."""
    emulator = MotiveEmulator(SCENARIO, demo_config(3), EmulatorOptions(
        lose=((1, 2.0, 0.6),), blackout=((1.0, 0.5),)))
    try:
        assert not emulator._lost(2.2).any()  # no client yet: nothing is lost
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.bind(("127.0.0.1", 0))
        try:  # the connect arrives 5 s into the emulator's run
            emulator._handle_command(natnet.build_connect(), client.getsockname(), 5.0)
        finally:
            client.close()
        assert emulator.t_connect == 5.0
        assert not emulator._lost(6.9).any() and not emulator._lost(7.7).any()
        assert emulator._lost(7.2).tolist() == [False, True, False]
        assert emulator._since_connect(6.2) == pytest.approx(1.2)
    finally:
        emulator.close()


def test_the_guard_thread_stops_a_lost_robot_while_the_fleet_loop_is_stalled():
    """Defence in depth: one command (with the longest time-to-live, 1 s), then no fleet loop.
    The backend's own guard thread must still stop the robot whose rigid body is lost, within
    150 ms, and leave the others moving."""
    import dataclasses

    lose_at = 0.8
    with Running(EmulatorOptions(lose=((1, lose_at, 1.0),))) as run:
        backend = HardwareBackend(dataclasses.replace(run.config, ttl_s=1.0), 3)
        try:
            backend.connect()
            backend.command(np.tile([0.0, 0.0, 0.6], (3, 1)))
            time.sleep(lose_at + 0.5)  # the fleet loop "stalls": no poses(), no command()
            guard_stops = backend.guard_stops
        finally:
            backend.close()
        (robot, t_lost), = run.emulator.lost_at
        stopped = run.emulator.stopped_at
    assert robot == 1 and guard_stops == 1
    halts = [t for r, t in stopped if r == 1 and t > t_lost]
    assert halts and halts[0] - t_lost <= 0.15, (halts[:1], t_lost)
    assert not [r for r, t in stopped if r != 1 and t < t_lost + 0.4]  # the others kept going


def test_late_control_ticks_are_counted_with_how_late_the_worst_was():
    with Running(EmulatorOptions()) as run:
        backend = HardwareBackend(run.config, 3)
        try:
            backend.connect()
            for _ in range(5):  # on time
                backend.advance(0.02)
            stalled = time.monotonic()
            time.sleep(0.07)  # one tick's work takes 70 ms: it ends 50 ms past the next tick
            backend.advance(0.02)
            backend.advance(0.02)
            loop = backend.link_stats()["loop"]
        finally:
            backend.close()
    assert loop["ticks"] == 6 and 1 <= loop["late_ticks"] <= 6  # more where the CPU is busy
    assert 40 <= loop["max_late_ms"] <= (time.monotonic() - stalled) * 1000


def test_dropped_frames_stop_every_robot_within_150_ms_and_they_resume():
    """With `safety.stream_timeout_s` longer than the outage (1 s for 0.5 s dark): the watchdog
    holds the robots, and they go on once frames come again. (With the default, the watchdog's
    0.1 s, the outage is a frozen stream and ends the run: tests/hw_bridge/test_tracking.py.)"""
    dark_at, dark_for = 1.0, 0.5
    run, ticks = drive_emulated(
        EmulatorOptions(drop_rate=0.1, blackout=((dark_at, dark_for),)), 2.4,
        stream_timeout_s=1.0)
    (t_dark,) = run.emulator.dark_at
    assert abs(t_dark - (run.emulator.t0 + run.emulator.t_connect + dark_at)) < 0.1
    for robot in range(3):
        halts = [t for r, t in run.emulator.stopped_at if r == robot and t > t_dark]
        assert halts and halts[0] - t_dark <= 0.15, (robot, halts[:1], t_dark)
    after = [k for k in ticks if k["t"] > t_dark + dark_for]
    resumed = [k for k in after if (k["twists"][:, 2] > 0).all() and not k["hold"]]
    assert resumed and resumed[0]["t"] - (t_dark + dark_for) < 0.3
    assert all(c.state == "active" and c.twist[2] > 0 for c in run.final_commands)  # obeyed


def test_watchdog_trips_on_gaps_over_the_threshold_only():
    # 120 Hz frames with 30 % dropped at random: gaps of a few frames (< 0.1 s) never trip
    # the watchdog; a gap over 0.1 s does, for that robot only, and it recovers.
    rng = np.random.default_rng(0)
    safety = Safety(SafetyLimits(stale_after_s=0.1), 2)
    frames = np.arange(0.0, 3.0, 1 / 120)
    kept = frames[rng.random(frames.size) > 0.3]
    stamp = np.full(2, -np.inf)
    k, tripped = 0, []
    for now in np.arange(0.05, 3.0, 0.02):
        while k < kept.size and kept[k] <= now:
            stamp[0] = kept[k]
            stamp[1] = kept[k] if not 1.0 <= kept[k] < 1.3 else stamp[1]
            k += 1
        events = safety.check(now, np.zeros((2, 3)), stamp, np.ones(2, bool))
        tripped += [(round(now, 2), r) for r in events.stale]
        out = safety.limit(np.full((2, 3), 0.1), 0.02)
        assert (out[1] == 0).all() == bool(safety.stale[1])
    assert len(tripped) == 1 and tripped[0][1] == 1 and 1.05 <= tripped[0][0] <= 1.14
    assert not safety.stale.any() and not safety.hold


def test_limits_clamp_speed_and_acceleration_but_never_delay_a_stop():
    lim = SafetyLimits(max_speed=0.3, max_yaw_rate=1.0, max_accel=1.0, max_yaw_accel=5.0,
                       geofence=(0.0, 0.0, 3.0, 3.0))
    safety = Safety(lim, 2)
    out = safety.limit(np.array([[1.0, 1.0, 5.0], [np.nan, 0.0, 0.0]]), 0.02)
    np.testing.assert_allclose(out[0], [0.02, 0.02, 0.1])  # acceleration-limited first step
    assert (out[1] == 0).all()  # a non-finite command is no command
    for _ in range(100):
        out = safety.limit(np.array([[1.0, 1.0, 5.0], [0.0, 0.0, 0.0]]), 0.02)
    assert np.hypot(*out[0, :2]) == pytest.approx(0.3) and out[0, 2] == pytest.approx(1.0)
    events = safety.check(0.0, np.array([[1.0, 1.0, 0.0], [3.5, 1.0, 0.0]]), np.zeros(2),
                          np.ones(2, bool))
    assert "geofence: robot 1" in events.estop and safety.estopped
    assert (safety.limit(np.ones((2, 3)), 0.02) == 0).all()  # at once, not ramped down


def test_estop_stops_every_robot_at_once():
    pressed: list[float] = []

    def press(safety: Safety, run: Running, backend: HardwareBackend) -> None:
        if not pressed and time.monotonic() > run.emulator.t0 + 1.2:
            safety.estop("test")
            backend.estop()
            pressed.append(time.monotonic())

    run, ticks = drive_emulated(EmulatorOptions(), 1.8, on_tick=press)
    assert pressed
    assert all((k["twists"] == 0).all() for k in ticks if k["t"] >= pressed[0])
    assert all(c.state == "estop" for c in run.final_commands)  # latched on the robots too


def test_estop_command_latches_every_robot_and_resume_clears_it(tmp_path):
    import yaml

    from hw_bridge.command_link import RobotReceiver, load_key
    from hw_bridge.estop import main as estop_main

    demo = demo_config(3, key_file=tmp_path / "fleet.key")
    key = load_key(tmp_path / "fleet.key")
    # (this computer's clock on both ends: no start margin needed to send at once)
    receivers = [RobotReceiver(i, key, bind=("127.0.0.1", 0), start_margin_s=0.0)
                 for i in range(3)]
    try:
        config = demo.to_dict()
        for i, rx in enumerate(receivers):
            config["robots"][i]["address"] = list(rx.address)
        (tmp_path / "bridge.yaml").write_text(yaml.safe_dump(config))
        assert estop_main(["--config", str(tmp_path / "bridge.yaml")]) == 0
        time.sleep(0.05)
        assert [rx.poll().state for rx in receivers] == ["estop"] * 3
        assert estop_main(["--config", str(tmp_path / "bridge.yaml"), "--resume"]) == 0
        time.sleep(0.05)
        after = [rx.poll() for rx in receivers]
        # Cleared by a zero-twist command: active again, and nothing moves until the fleet
        # commands a motion.
        assert [c.state for c in after] == ["active"] * 3
        assert all((c.twist == 0).all() for c in after)
        # Without the fleet's key, an E-STOP still stops every robot (fail-safe) but no RESUME
        # gets through: the key decides who may make robots move.
        config["command"]["key_file"] = str(tmp_path / "attacker.key")
        from hw_bridge.command_link import write_key

        write_key(tmp_path / "attacker.key")
        (tmp_path / "attacker.yaml").write_text(yaml.safe_dump(config))
        assert estop_main(["--config", str(tmp_path / "attacker.yaml")]) == 0
        time.sleep(0.05)
        assert [rx.poll().state for rx in receivers] == ["estop"] * 3
        assert estop_main(["--config", str(tmp_path / "attacker.yaml"), "--resume"]) == 0
        time.sleep(0.05)
        assert [rx.poll().state for rx in receivers] == ["estop"] * 3
        assert all(rx.unsigned_estops > 0 and rx.rejected["bad_tag"] >= 5 for rx in receivers)
        # A lost key file must not stop the stop: the E-STOP goes out unsigned, RESUME refuses.
        config["command"]["key_file"] = str(tmp_path / "gone.key")
        (tmp_path / "lost.yaml").write_text(yaml.safe_dump(config))
        before = [rx.unsigned_estops for rx in receivers]
        assert estop_main(["--config", str(tmp_path / "lost.yaml")]) == 0
        time.sleep(0.05)
        for rx in receivers:
            rx.poll()
        assert all(rx.unsigned_estops > b for rx, b in zip(receivers, before, strict=True))
        assert estop_main(["--config", str(tmp_path / "lost.yaml"), "--resume"]) == 2
    finally:
        for rx in receivers:
            rx.close()


def test_the_command_key_is_an_explicit_part_of_the_config(tmp_path):
    from hw_bridge.command_link import INSECURE, load_key, write_key

    base = {"robots": [{"rigid_body": 1, "address": ["127.0.0.1", 9101]},
                       {"rigid_body": 2, "address": ["127.0.0.1", 9102],
                        "key_file": "robot2.key"}]}
    (tmp_path / "no-key.yaml").write_text(json.dumps(base))
    with pytest.raises(ValueError, match=r"command.key_file is needed .*robots \[0\] .* "
                                         r"hw_bridge.keygen .* command.insecure: true"):
        BridgeConfig.from_yaml(tmp_path / "no-key.yaml")
    write_key(tmp_path / "fleet.key")
    write_key(tmp_path / "robot2.key")
    (tmp_path / "keyed.yaml").write_text(json.dumps({**base, "command": {"key_file": "fleet.key"}}))
    keys = BridgeConfig.from_yaml(tmp_path / "keyed.yaml").command_keys()
    assert keys == {0: load_key(tmp_path / "fleet.key"), 1: load_key(tmp_path / "robot2.key")}
    (tmp_path / "both.yaml").write_text(json.dumps({**base, "command": {"insecure": True}}))
    with pytest.raises(ValueError, match="insecure: true and a key_file: choose one"):
        BridgeConfig.from_yaml(tmp_path / "both.yaml")
    plain = {"robots": base["robots"][:1], "command": {"insecure": True}}
    (tmp_path / "insecure.yaml").write_text(json.dumps(plain))
    assert BridgeConfig.from_yaml(tmp_path / "insecure.yaml").command_keys() == {0: INSECURE}
    (tmp_path / "typo.yaml").write_text(json.dumps({**plain, "command": {"insecure": "yes"}}))
    with pytest.raises(ValueError, match="insecure must be true or false"):
        BridgeConfig.from_yaml(tmp_path / "typo.yaml")
    (tmp_path / "gone.yaml").write_text(json.dumps({**base, "command": {"key_file": "x.key"}}))
    with pytest.raises(ValueError, match="no such key file"):
        BridgeConfig.from_yaml(tmp_path / "gone.yaml").command_keys()


def test_the_sdk_sample_client_talks_to_the_emulator():
    sdk = pytest.importorskip("natnetsdk.NatNetClient")
    with Running(EmulatorOptions(version=(4, 0))) as run:
        client = sdk.NatNetClient()
        client.set_server_address("127.0.0.1")
        client.set_client_address("127.0.0.1")
        client.set_use_multicast(False)
        client.command_port = run.config.natnet.command_port
        seen: dict[int, tuple] = {}
        client.rigid_body_listener = lambda i, pos, rot: seen.__setitem__(i, pos)
        client.set_print_level(0)
        with contextlib.redirect_stdout(io.StringIO()):
            assert client.run()
            deadline = time.monotonic() + 5
            while len(seen) < 3 and time.monotonic() < deadline:
                time.sleep(0.05)
            # The sample's threads block in recvfrom, which closing a socket does not wake
            # on Linux: stop them, then wake each socket with a keep-alive datagram.
            client.stop_threads = True
            poke = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for s in (client.command_socket, client.data_socket):
                poke.sendto(natnet.build_keepalive(), ("127.0.0.1", s.getsockname()[1]))
            poke.close()
            # Let both threads end before shutdown() closes their sockets: the command thread
            # may be past its stop check and about to send one more keep-alive.
            client.command_thread.join(timeout=5)
            client.data_thread.join(timeout=5)
            client.shutdown()
    assert sorted(seen) == [101, 102, 103]
    assert client.get_nat_net_version_server()[:2] == [4, 0]


def test_bridge_config_errors_name_the_key(tmp_path):
    good = demo_config(2).to_dict()
    assert BridgeConfig.from_dict(good).robots[1].rigid_body == 102
    latency = {**good, "safety": {**good["safety"], "pose_latency_s": 0.05}}
    assert BridgeConfig.from_dict(latency).pose_latency_s == 0.05
    assert BridgeConfig.from_dict(latency).to_dict()["safety"]["pose_latency_s"] == 0.05
    timeout = {**good, "safety": {**good["safety"], "stream_timeout_s": 0.5},
               "natnet": {**good["natnet"], "source_port": 1999}}
    assert BridgeConfig.from_dict(timeout).stream_timeout_s == 0.5
    assert BridgeConfig.from_dict(timeout).to_dict()["natnet"]["source_port"] == 1999
    assert BridgeConfig.from_dict(good).stream_timeout_s is None  # the watchdog's time
    cases = [
        ({**good, "natnett": {}}, "unknown keys \\['natnett'\\]"),
        ({**good, "natnet": {**good["natnet"], "command_port": 70000}}, "natnet.command_port"),
        ({**good, "robots": [good["robots"][0], good["robots"][0]]}, "not distinct"),
        ({**good, "robots": [{"rigid_body": 1}]}, "robots\\[0\\]"),
        ({**good, "safety": {"stale_after_s": -1}}, "safety.stale_after_s"),
        ({**good, "calibration": {"up_axis": "x"}}, "up_axis"),
        ({**good, "command": {"ttl": 1}}, "command: unknown keys"),
        ({**good, "safety": {**good["safety"], "pose_latency_s": 2.0}},
         "safety.pose_latency_s = 2.0: between 0 and 1 s"),
        ({**good, "safety": {**good["safety"], "pose_latency_s": "fast"}},
         "safety.pose_latency_s must be a number, got 'fast'"),
        ({**good, "safety": {**good["safety"], "stream_timeout_s": 0}},
         "safety.stream_timeout_s = 0.0: between 0 and 10 s"),
        ({**good, "safety": {**good["safety"], "stream_timeout_s": "soon"}},
         "safety.stream_timeout_s must be a number or null"),
        ({**good, "natnet": {**good["natnet"], "source_port": 70000}},
         "natnet.source_port = 70000: not a UDP port"),
        ({**good, "command": {**good["command"], "ttl_s": 5.0}},
         "command.ttl_s = 5.0: between 0.02 and 1 s"),
    ]
    for data, pattern in cases:
        with pytest.raises(ValueError, match=pattern):
            BridgeConfig.from_dict(data)
    bad = tmp_path / "bridge.yaml"
    bad.write_text("robots: [\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        BridgeConfig.from_yaml(bad)


def test_fleet_sim_hardware_flags_are_checked(capsys, tmp_path):
    from sigma.fleet_sim import main

    assert main(["--backend", "hardware", "--out", str(tmp_path)]) == 2
    assert "--backend hardware needs --config bridge.yaml" in capsys.readouterr().err
    (tmp_path / "bridge.yaml").write_text("robots: []\n")
    assert main(["--config", str(tmp_path / "bridge.yaml"), "--out", str(tmp_path)]) == 2
    assert "add --backend hardware" in capsys.readouterr().err
    assert main(["--backend", "hardware", "--config", str(tmp_path / "bridge.yaml"),
                 "--out", str(tmp_path)]) == 2
    assert "at least one robot" in capsys.readouterr().err


def test_connect_to_nothing_times_out_with_a_clear_message():
    config = demo_config(1)
    backend = HardwareBackend(BridgeConfig.from_dict(
        {**config.to_dict(), "connect_timeout_s": 0.5}), 1)
    try:
        with pytest.raises(TimeoutError, match="no NatNet server answered"):
            backend.connect()
    finally:
        backend.close()


@pytest.mark.slow
def test_demo_runs_both_sides_as_processes_survives_a_lost_body_and_logs_like_a_simulated_run(
        tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "hw_bridge.emulator", "--demo", "--out", str(out), "--robots",
         "3", "--map-size", "10", "--natnet", "3.1", "--drop", "0.05", "--lose", "1:2:0.6"],
        capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "success            True" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and summary["backend"] == "hardware"
    # The demo drives the product's planner: the shipped SIGMA in its shield, not LaCAM.
    assert summary["planner"] == "sigma" and summary["shield"] == "pibt"
    assert summary["fidelity"] is None and summary["robot_wall_contacts"] is None
    assert "real robots" in proc.stdout and "robot-wall not measured (poses only)" in proc.stdout
    assert "{" not in proc.stdout.split("bridge ", 1)[1].splitlines()[0]  # no raw dict
    assert summary["robot_robot_contacts"] == 0 and summary["estop"] is None
    assert summary["link"]["frames_received"] > 100
    assert summary["link"]["signed"] is True  # the demo's link runs signed end to end
    assert summary["link"]["loop"]["ticks"] > 100 and "control loop " in proc.stdout
    # every message against the published schema of its type, as for a simulated run
    by_topic = check_log(out / "run.mcap")
    assert {"/tf", "/scene", "/map", "/log", "/plan", "/robots/state", "/executor/events",
            "/bridge/mocap", "/bridge/commands", "/robots/alerts"} <= set(by_topic)
    assert by_topic["/bridge/mocap"] > 100 and by_topic["/bridge/commands"] > 100
    # Robot 1's rigid body was lost for 0.6 s from 2 s on: the fleet held and went on.
    from sigma.fleet.review import read_log

    texts = [m.get("message", "") for m in read_log(out / "run.mcap").logs]
    assert any(t.startswith("watchdog: robot 1 pose stale") for t in texts), texts[:20]
    assert any(t == "watchdog: robot 1 tracked again" for t in texts)
    review = subprocess.run([sys.executable, "-m", "sigma.fleet.review", str(out / "run.mcap")],
                            capture_output=True, text=True, timeout=120)
    assert review.returncode == 0, review.stderr
    # The bridge's pose latency is in the rule the review checks (2 cm more margin too).
    assert "spacing rule (follow hand-offs, margin 23 mm" in review.stdout
    for check in ("footprints apart: held", "order at every cell: held",
                  "followers keep their stopping distance: held"):
        assert check in review.stdout, review.stdout


def test_emulator_fault_options_are_checked_before_anything_runs(tmp_path, capsys):
    from hw_bridge.emulator import main as emulator_main

    for flag, value, message in [("--lose", "1:2", "expected ROBOT:START_S:DURATION_S"),
                                 ("--blackout", "x:1", "expected START_S:DURATION_S")]:
        with pytest.raises(SystemExit) as exit_info:
            emulator_main(["--demo", "--out", str(tmp_path / "o"), flag, value])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    for flag, value, message in [("--lose", "7:1:1", "lose 7:1.0:1.0: the scenario has robots 0..3"),
                                 ("--lose", "0:1:-1", "duration > 0 s"),
                                 ("--blackout", "-1:1", "start >= 0 s")]:
        assert emulator_main(["--demo", "--out", str(tmp_path / "o"), f"{flag}={value}"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"error: {err[0][7:]}"] and message in err[0], err
    assert not (tmp_path / "o").exists()
