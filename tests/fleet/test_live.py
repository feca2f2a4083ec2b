"""`python -m sigma.fleet_sim --live`: the run served over the Foxglove WebSocket protocol
while it runs, read by a plain WebSocket client (the `websockets` package), not by the SDK."""

import json
import os
import signal
import struct
import subprocess
import sys
import time

import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from sigma.fleet.runlog.live import LiveView

from .logcheck import check_log

SUBPROTOCOL = "foxglove.sdk.v1"  # what the SDK's server speaks (Foxglove's WebSocket protocol)
MESSAGE_DATA = 0x01  # server -> client binary opcodes
TIME = 0x02


def test_live_serves_the_channels_of_the_log_while_the_run_goes(tmp_path):
    out = tmp_path / "live"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--live", "0", "--out", str(out),
         "--robots", "4", "--map-size", "12", "--planner", "lacam"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = proc.stdout.readline()
        assert line.startswith("live: ws://127.0.0.1:"), line + proc.stderr.read()
        url = line.split()[1]
        advertised: dict[int, dict] = {}
        subscriptions: dict[int, str] = {}
        received: dict[str, bytes] = {}
        info: dict = {}
        clock: list[int] = []
        with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=20,
                     close_timeout=2) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            deadline = time.time() + 60
            while time.time() < deadline and not {"/tf", "/scene"} <= set(received):
                message = ws.recv(timeout=30)
                if isinstance(message, str):
                    op = json.loads(message)
                    if op["op"] == "serverInfo":
                        info = op
                    if op["op"] == "advertise":
                        for channel in op["channels"]:
                            advertised[channel["id"]] = channel
                            sid = len(subscriptions) + 1
                            subscriptions[sid] = channel["topic"]
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": sid, "channelId": channel["id"]}]}))
                elif message[0] == MESSAGE_DATA:
                    sid, log_time = struct.unpack_from("<IQ", message, 1)
                    received.setdefault(subscriptions[sid], message[13:])
                elif message[0] == TIME:
                    clock.append(struct.unpack_from("<Q", message, 1)[0])
            assert proc.poll() is None, "the run ended before the viewer saw it"
            proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    topics = {c["topic"]: c for c in advertised.values()}
    # the run's simulated clock, published: a viewer keeps the run's pace, not its own
    assert "time" in info.get("capabilities", []), info
    assert clock and clock == sorted(clock) and clock[-1] > 0
    assert {"/tf", "/scene", "/map", "/plan", "/robots/markers", "/robots/state"} <= set(topics)
    assert all(c["encoding"] == "protobuf" and c["schemaEncoding"] == "protobuf"
               for c in topics.values())
    assert topics["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    tf = FrameTransforms.FromString(received["/tf"])
    assert [t.child_frame_id for t in tf.transforms] == [f"robot_{i:02d}" for i in range(4)]
    # /scene was written before the viewer connected: it is sent again on subscription
    assert "walls" in {e.id for e in SceneUpdate.FromString(received["/scene"]).entities}
    assert "interrupted" in stdout + stderr
    check_log(out / "run.mcap")  # the file holds the same channels, and is finished


def test_a_bad_or_busy_port_is_a_clear_error():
    with pytest.raises(ValueError, match="port 70000 is not in 0..65535"):
        LiveView(70000)
    first = LiveView(0)
    try:
        with pytest.raises(OSError, match=f"cannot serve on 127.0.0.1:{first.port}"):
            LiveView(first.port)
    finally:
        first.close()


def test_the_live_listener_answers_every_callback_the_server_makes():
    """The SDK calls each of its listener callbacks; one missing was a "Callback failed" line
    on every unsubscription (issue 41)."""
    import inspect

    from foxglove.websocket import ServerListener

    from sigma.fleet.runlog.live import _Listener

    listener = _Listener()
    for name, _ in inspect.getmembers(ServerListener, inspect.isfunction):
        if name.startswith("on_"):
            assert callable(getattr(listener, name)), name
    listener.on_unsubscribe(None, None)  # a no-op, not an AttributeError


class _Viewer:
    """A plain WebSocket viewer in a thread: subscribes to `topics` as they are advertised
    and counts the messages of each."""

    def __init__(self, url: str, topics: set[str]) -> None:
        import threading

        self.got: dict[str, int] = {}
        self.clock: list[int] = []
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(url, topics), daemon=True)
        self._thread.start()

    def _run(self, url: str, topics: set[str]) -> None:
        names: dict[int, str] = {}
        with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=20, close_timeout=2) as ws:
            while not self._stop.is_set():
                try:
                    message = ws.recv(timeout=0.1)
                except TimeoutError:
                    continue
                except ConnectionClosed:  # the server is done
                    return
                if isinstance(message, str):
                    op = json.loads(message)
                    if op["op"] == "advertise":
                        wanted = [c for c in op["channels"] if c["topic"] in topics]
                        for channel in wanted:
                            names[len(names) + 1] = channel["topic"]
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": len(names), "channelId": channel["id"]}]}))
                        self.subscribed.set()
                elif message[0] == MESSAGE_DATA:
                    topic = names[struct.unpack_from("<I", message, 1)[0]]
                    self.got[topic] = self.got.get(topic, 0) + 1
                elif message[0] == TIME:
                    self.clock.append(struct.unpack_from("<Q", message, 1)[0])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def _until(condition, seconds: float = 10.0) -> bool:
    deadline = time.time() + seconds
    while time.time() < deadline and not condition():
        time.sleep(0.02)
    return condition()


def test_a_viewer_that_subscribes_gets_again_what_it_asked_for_and_the_others_nothing_more():
    """One viewer's subscription used to make the server send map, scene and plan again to
    every viewer (54 MB each for one re-subscribing client, issue 41); now a subscription
    resends its own channel only."""
    live = LiveView(0)
    viewers = []
    try:
        for topic in ("/map", "/scene", "/plan", "/tf"):
            live.write(topic, 1_000, b"x" * 10)
        first = _Viewer(live.url, {"/map", "/scene", "/plan", "/tf"})
        viewers.append(first)
        assert first.subscribed.wait(10) and _until(
            lambda: live._listener._topics >= {"/map", "/scene", "/plan", "/tf"})
        live.resend_last(live.replay_wanted())
        assert _until(lambda: first.got.get("/plan") == 1)
        second = _Viewer(live.url, {"/map"})  # a viewer with one panel, on the map
        viewers.append(second)
        assert second.subscribed.wait(10) and _until(lambda: "/map" in live._listener._topics)
        wanted = live.replay_wanted()
        assert wanted == {"/map"}
        live.resend_last(wanted)
        assert _until(lambda: second.got.get("/map") == 1)
        time.sleep(0.3)
        assert first.got == {"/map": 2, "/scene": 1, "/plan": 1, "/tf": 1}
        assert live.replay_wanted() == set()
    finally:
        for viewer in viewers:
            viewer.close()
        live.close()


def test_the_server_lingers_after_the_run_for_a_viewer_that_comes_late(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--live", "0", "--live-linger", "30",
         "--pace", "1000", "--out", str(tmp_path / "late"), "--robots", "3", "--map-size", "10",
         "--planner", "lacam"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        url = proc.stdout.readline().split()[1]
        lines = []
        while not lines or not lines[-1].startswith("live: the run is over"):
            line = proc.stdout.readline()
            assert line, "".join(lines) + proc.stderr.read()
            lines.append(line)
        assert any(line.startswith("success            True") for line in lines)
        assert f"{url} serves its last state for 30 s (or until Ctrl-C)" in lines[-1]
        topics: dict[int, str] = {}
        got: set[str] = set()
        with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=20, close_timeout=2) as ws:
            deadline = time.time() + 30
            while time.time() < deadline and not {"/map", "/scene", "/plan"} <= got:
                message = ws.recv(timeout=20)
                if isinstance(message, str):
                    op = json.loads(message)
                    if op["op"] == "advertise":
                        for channel in op["channels"]:
                            sid = len(topics) + 1
                            topics[sid] = channel["topic"]
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": sid, "channelId": channel["id"]}]}))
                elif message[0] == MESSAGE_DATA:
                    got.add(topics[struct.unpack_from("<I", message, 1)[0]])
        assert {"/map", "/scene", "/plan"} <= got  # the finished run, to a viewer that came late
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0  # the run's own exit code: it succeeded
    finally:
        if proc.poll() is None:
            proc.kill()
