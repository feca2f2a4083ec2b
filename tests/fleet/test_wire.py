"""The log's vectorized protobuf encoder (`sigma.fleet.runlog.wire`) against the libraries' own
encoding: what it writes decodes, with Foxglove's published schema, to the message the SDK and
the protobuf library build from the same values."""

import numpy as np
import pytest
from foxglove import messages as fm
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from hypothesis import given, settings
from hypothesis import strategies as st

from sigma.fleet.runlog import schema as logschema
from sigma.fleet.runlog.channels import frame_names
from sigma.fleet.runlog.recorder import Recorder
from sigma.fleet.runlog.wire import Records, fixed_strings, frame, timestamp_body, unframe, varint


def _transform(v, _flags, s):
    return fm.FrameTransforms(transforms=[fm.FrameTransform(
        timestamp=fm.Timestamp(sec=5, nsec=7), parent_frame_id="world",
        child_frame_id=s["child"], translation=fm.Vector3(x=v["x"], y=v["y"], z=0.0),
        rotation=fm.Quaternion(x=0.0, y=0.0, z=v["qz"], w=v["qw"]))]).encode()


def test_records_decode_to_what_the_sdk_writes_for_the_same_transforms():
    rng = np.random.default_rng(1)
    n = 7
    cols = {k: rng.normal(size=n) for k in ("x", "y", "qz", "qw")}
    cols["x"][2] = 0.0  # a zero: written explicitly, read as the default
    names = [f"robot_{i:02d}" for i in range(n)]
    records = Records(_transform, doubles=("x", "y", "qz", "qw"), strings={"child": 8})
    ours = FrameTransforms.FromString(
        records.encode(n, doubles=cols, strings={"child": fixed_strings(names)}))
    sdk = FrameTransforms.FromString(fm.FrameTransforms(transforms=[fm.FrameTransform(
        timestamp=fm.Timestamp(sec=5, nsec=7), parent_frame_id="world", child_frame_id=names[i],
        translation=fm.Vector3(x=float(cols["x"][i]), y=float(cols["y"][i]), z=0.0),
        rotation=fm.Quaternion(x=0.0, y=0.0, z=float(cols["qz"][i]), w=float(cols["qw"][i])))
        for i in range(n)]).encode())
    assert ours == sdk


def test_robot_states_with_flags_match_the_protobuf_library():
    rng = np.random.default_rng(2)
    rec = Recorder([], start_ns=1_797_000_000_123_456_789)
    n = 5
    poses, twists = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    wheels, targets, err = rng.normal(size=(n, 4)), rng.normal(size=(n, 2)), rng.random(n)
    held_from, held_to = np.array([0, 1, 2, 3, 300]), np.array([1, 1, 4, 3, 70000])
    arrived, stopped = np.array([1, 0, 1, 0, 0], bool), np.array([0, 0, 1, 1, 0], bool)
    rec.write_state(1.25, poses, twists, wheels, targets, held_from, held_to, arrived, err,
                    stopped)
    rec._drain(1.25)
    (ns, topic, data), = rec.sent
    cls = logschema.message_class("RobotStates")
    got = cls.FromString(data)
    want = cls(t=1.25)
    want.timestamp.seconds, want.timestamp.nanos = divmod(rec.ns(1.25), 1_000_000_000)
    for i in range(n):
        want.robots.add(id=i, name=f"robot_{i:02d}", x=poses[i, 0], y=poses[i, 1], yaw=poses[i, 2], vx=twists[i, 0],
                        vy=twists[i, 1], wz=twists[i, 2], speed=np.hypot(*twists[i, :2]),
                        tracking_error=err[i], target_x=targets[i, 0], target_y=targets[i, 1],
                        wheels=wheels[i].tolist(), held_from=held_from[i], held_to=held_to[i],
                        arrived=arrived[i], stopped=stopped[i])
    assert got == want and topic == "/robots/state" and ns == rec.ns(1.25)


@pytest.fixture(autouse=True)
def _capture(monkeypatch):
    """What a drained recorder writes, in `rec.sent` (these recorders have no file)."""

    def emit(self, topic, ns, data):
        self.__dict__.setdefault("sent", []).append((ns, topic, data))

    monkeypatch.setattr(Recorder, "_emit", emit)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(0, 10**9 - 1), min_size=1, max_size=12), st.integers(1, 40))
def test_transforms_batched_across_timestamps_of_every_length(nanos, n):
    rec = Recorder([], start_ns=1_797_000_000_000_000_000)
    poses = np.random.default_rng(n).normal(size=(n, 3))
    times = sorted({k / 1e9 for k in nanos})
    for t in times:
        rec.write_transforms(t, poses + t)
    rec._drain(times[-1])
    sent = [(ns, FrameTransforms.FromString(d)) for ns, topic, d in rec.sent if topic == "/tf"]
    assert [ns for ns, _ in sent] == [rec.ns(t) for t in times]
    names = frame_names(n)
    for (ns, msg), t in zip(sent, times, strict=True):
        assert len(msg.transforms) == n
        for i, tr in enumerate(msg.transforms):
            assert tr.timestamp.seconds * 10**9 + tr.timestamp.nanos == ns
            assert tr.child_frame_id == names[i] and tr.parent_frame_id == "world"
            assert tr.translation.x == pytest.approx(poses[i, 0] + t)
            yaw = 2 * np.arctan2(tr.rotation.z, tr.rotation.w)
            assert np.cos(yaw - poses[i, 2] - t) == pytest.approx(1.0)


def test_granted_cells_decode_as_foxglove_scene_entities():
    rec = Recorder([], start_ns=1_797_000_000_000_000_000)
    centres = np.arange(3 * 4 * 2, dtype=float).reshape(3, 4, 2) * 0.3
    colors = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    rec.set_visit_centres(centres, colors, 0.3)
    rec.write_granted(2.0, [2, 0], np.array([1, 0, 2]), np.array([1, 0, 3]))
    rec._drain(2.0)
    (_, topic, data), = rec.sent
    update = SceneUpdate.FromString(data)
    assert topic == "/robots/granted"
    assert [e.id for e in update.entities] == ["robot_00/granted", "robot_02/granted"]
    e0, e2 = update.entities
    assert e0.frame_id == "world" and e0.timestamp.seconds == 1_797_000_002
    assert [(c.pose.position.x, c.pose.position.y) for c in e0.cubes] == \
        [tuple(centres[0, 1])]
    assert [(c.pose.position.x, c.pose.position.y) for c in e2.cubes] == \
        [tuple(centres[2, 2]), tuple(centres[2, 3])]
    assert e2.cubes[0].color.b == 1.0 and e2.cubes[0].color.a == pytest.approx(0.3)


def test_varint_timestamp_and_framing():
    assert varint(0) == b"\x00" and varint(300) == b"\xac\x02"
    from google.protobuf.timestamp_pb2 import Timestamp

    for ns in (0, 1, 10**9, 1_797_000_000_123_456_789, 1_797_000_000_000_000_000):
        stamp = Timestamp(seconds=ns // 10**9, nanos=ns % 10**9)
        assert timestamp_body(ns) == stamp.SerializeToString()
    tag, body = unframe(frame(b"\x12", b"abc"))
    assert (tag, body) == (b"\x12", b"abc")
    with pytest.raises(ValueError, match="one length-delimited field"):
        unframe(b"\x12\x05abc")


def test_a_layout_that_is_not_fixed_is_refused():
    def make(v, _flags, s):  # the sentinel lands in a varint field: no fixed place for it
        return fm.FrameTransforms(transforms=[fm.FrameTransform(
            child_frame_id=s["child"])]).encode()

    with pytest.raises(ValueError, match="field x: its sentinel is not found"):
        Records(make, doubles=("x",), strings={"child": 3})
    with pytest.raises(ValueError, match="different lengths"):
        fixed_strings(["robot_9", "robot_10"])
    records = Records(_transform, doubles=("x", "y", "qz", "qw"), strings={"child": 8})
    with pytest.raises(ValueError, match="5 slots, 4 columns given"):
        records.encode(1, doubles={"x": [0.0], "y": [0.0], "qz": [0.0], "qw": [1.0]})


def test_a_bool_is_found_where_the_record_crosses_128_bytes():
    from sigma.fleet.runlog.schema import message_class

    frame_cls = message_class("ExecutorEvents")

    def make(v, flags, s):
        msg = frame_cls()
        # detail pads the body so that dropping the 2-byte flag moves it under 128 bytes
        msg.events.add(t=v["t"], kind=s["kind"], detail="d" * 106,
                       robot=1 if flags["flag"] else 0)
        return msg.SerializeToString()

    # robot is an int32 varint: 1 when set, absent when 0, the same shape as a bool; the
    # event's length is 128 with it (a 2-byte length) and 126 without (1 byte)
    with_flag = make({"t": 0.5}, {"flag": True}, {"kind": "x" * 7})
    without = make({"t": 0.5}, {"flag": False}, {"kind": "x" * 7})
    assert (with_flag[1], with_flag[2], without[1]) == (0x80, 0x01, 126)
    records = Records(make, doubles=("t",), bools=("flag",), strings={"kind": 7})
    data = records.encode(2, doubles={"t": [0.5, 1.5]}, bools={"flag": [True, False]},
                          strings={"kind": fixed_strings(["allowed", "arrived"])})
    got = frame_cls.FromString(data).events
    assert [(e.t, e.kind, e.robot) for e in got] == [(0.5, "allowed", 1), (1.5, "arrived", 0)]


def test_wire_helpers_refuse_what_they_cannot_encode():
    with pytest.raises(ValueError, match="negative"):
        varint(-1)
    with pytest.raises(ValueError, match="one length-delimited field"):
        unframe(b"\x81\x02" + b"\x00" * 8)  # field 16, wire type 1 (fixed64)
    assert unframe(frame(b"\x82\x01", b"xy")) == (b"\x82\x01", b"xy")  # field 16, bytes
    records = Records(_transform, doubles=("x", "y", "qz", "qw"), strings={"child": 8})
    assert records.encode(0, doubles=np.zeros((0, 4)),
                          strings={"child": np.zeros((0, 8), np.uint8)}) == b""
    with pytest.raises(ValueError, match="wall-clock epoch"):
        Recorder([], start_ns=0)


def test_a_batch_interrupted_by_ctrl_c_is_written_at_close(tmp_path, monkeypatch):
    from mcap.reader import make_reader

    rec = Recorder.to_file(tmp_path / "run.mcap", {}, batch_s=1.0)
    poses = np.zeros((3, 3))
    for k in range(10):
        rec.write_transforms(k * 0.1, poses)
    calls = {"n": 0}
    monkeypatch.undo()  # the real writer for this test

    original = Recorder._emit

    def flaky(self, topic, ns, data):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        original(self, topic, ns, data)

    monkeypatch.setattr(Recorder, "_emit", flaky)
    with pytest.raises(KeyboardInterrupt):
        rec.tick(1.0)
    rec.close({"sim_s": 1.0})
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        times = [m.log_time for _, _, m in reader.iter_messages(topics=["/tf"])]
        assert "summary" in {m.name for m in reader.iter_metadata()}
    assert times == [rec.ns(k * 0.1) for k in range(10)]


def test_a_failing_last_batch_still_finishes_the_file(tmp_path, monkeypatch):
    from sigma.fleet.review import read_log

    monkeypatch.undo()
    rec = Recorder.to_file(tmp_path / "run.mcap", {})
    rec.log(0.0, "start")
    rec.tick(2.0)
    rec.write_transforms(2.1, np.zeros((3, 3)))
    rec.write_transforms(2.2, np.zeros((4, 3)))  # a new fleet size: the batch is cut there

    def boom(self):
        raise RuntimeError("encoder failure")

    monkeypatch.setattr(Recorder, "_encode_transforms", boom)
    with pytest.raises(RuntimeError, match="encoder failure"):
        rec.close({"sim_s": 2.2})
    log = read_log(tmp_path / "run.mcap")
    assert log.complete and [e["message"] for e in log.logs] == ["start"]


def test_bridge_traffic_that_does_not_fit_its_schema_is_logged_not_raised():
    rec = Recorder([], start_ns=1_797_000_000_000_000_000)
    rec.traffic(0.5, "/bridge/mocap", {"frame": -7, "ids": np.array([1, 2]),
                                       "valid": np.array([True, False])})
    rec.traffic(0.6, "/bridge/commands", {"robots": [-1], "ttl_s": 0.2})  # uint32: no
    rec._drain(0.6)
    topics = [topic for _, topic, _ in rec.sent]
    assert topics == ["/bridge/mocap", "/log"] and rec.traffic_dropped == 1
    frame_msg = logschema.message_class("MocapFrame").FromString(rec.sent[0][2])
    assert frame_msg.frame == -7 and list(frame_msg.valid) == [True, False]
