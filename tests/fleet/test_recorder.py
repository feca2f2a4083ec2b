"""The recorder and its sinks: every sink gets every message in the same order, a sink that
asks (a viewer subscribed late) gets the static and latched channels again, and the stand-in
that records nothing takes exactly the recorder's calls."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from robots.mecanum.params import RobotParams
from sigma.fleet.events import FleetEvent
from sigma.fleet.runlog.channels import ALERTS, GRANTED, STATIC, TOPICS, make_channel
from sigma.fleet.runlog.reader import read_log
from sigma.fleet.runlog.recorder import NullRecorder, Recorder

START_NS = 1_797_000_000_000_000_000


class ListSink:
    def __init__(self, replay_at: set[int] = frozenset(),
                 topics: set[str] = frozenset(TOPICS)) -> None:
        self.got: list[tuple[str, int, bytes]] = []
        self.asked = 0
        self.replay_at = replay_at
        self.topics = set(topics)  # what it subscribes to at those asks
        self.finished: list[dict | None] = []

    def write(self, topic, log_time_ns, data):
        assert topic in TOPICS
        self.got.append((topic, log_time_ns, data))

    def replay_wanted(self):
        self.asked += 1
        return set(self.topics) if self.asked in self.replay_at else set()

    def flush(self):
        pass

    def finish(self, summary):
        self.finished.append(summary)


def _write_run(rec: Recorder, ticks: int = 30) -> None:
    grid = np.zeros((4, 5), dtype=np.int8)
    paths = np.array([[[0, 0], [3, 4]], [[0, 1], [3, 3]], [[0, 2], [3, 2]]])  # (T, n, 2)
    colors = np.array([(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])
    params = RobotParams.load()
    rec.write_world(0.0, grid, 0.3, [], paths[-1], paths, colors, 0.3, "lacam", True)
    rec.write_robot_markers(0.0, colors, params.chassis, params.wheels)
    rec.set_visit_centres(np.zeros((2, 3, 2)), colors, 0.3)
    for k in range(ticks):
        t = 0.1 * k
        rec.write_transforms(t, np.array([[0.1 * k, 0.0, 0.0], [0.0, 0.1 * k, 0.0]]))
        rec.events(t, [FleetEvent(t, "allowed", 0, 1, (0, 1))])
        rec.write_granted(t, [0], np.array([0, 0]), np.array([1, 0]))
        if k == 5:
            rec.write_alerts(t, np.array([False, True]), "tracking lost")
        rec.tick(t)


def test_every_sink_gets_every_message_in_the_same_order():
    a, b = ListSink(), ListSink()
    rec = Recorder([a, b], start_ns=START_NS, batch_s=1.0)
    _write_run(rec)
    rec.close({"success": True})
    assert a.got == b.got and len(a.got) > 30
    assert [ns for _, ns, _ in a.got if _ not in STATIC] == \
        sorted(ns for _, ns, _ in a.got if _ not in STATIC)  # in time order past the start
    assert a.finished == b.finished == [{"success": True}]


def test_a_sink_that_asks_gets_the_static_and_latched_channels_again():
    plain, late = ListSink(), ListSink(replay_at={2})
    rec = Recorder([plain, late], start_ns=START_NS, batch_s=1.0)
    _write_run(rec)
    rec.close(None)
    extra = late.got[len(plain.got):] if late.got[:len(plain.got)] == plain.got else None
    replayed = [topic for topic, _, _ in late.got]
    for topic in (*STATIC, GRANTED, ALERTS):
        assert replayed.count(topic) == [t for t, _, _ in plain.got].count(topic) + 1, topic
    assert extra is None  # the replay came in the middle of the run, not at its end


def test_a_sink_gets_again_only_the_channels_its_viewer_subscribed_to():
    plain, late = ListSink(), ListSink(replay_at={2}, topics={"/map", GRANTED, "/tf"})
    rec = Recorder([plain, late], start_ns=START_NS, batch_s=1.0)
    _write_run(rec)
    rec.close(None)
    counts = {t: [x for x, _, _ in late.got].count(t) - [x for x, _, _ in plain.got].count(t)
              for t in TOPICS}
    # /tf is neither static nor latched: its next message comes anyway
    assert {t: c for t, c in counts.items() if c} == {"/map": 1, GRANTED: 1}


def test_the_file_sink_writes_a_log_the_reader_takes(tmp_path):
    rec = Recorder.to_file(tmp_path / "run.mcap", {"scenario": {"cell_size": "0.3"}},
                           start_ns=START_NS)
    _write_run(rec)
    rec.close({"success": True})
    log = read_log(tmp_path / "run.mcap")
    assert log.complete and log.plan["planner"] == "lacam"
    assert len(log.states) == 30 and len(log.events) == 30
    assert log.metadata["summary"] == {"success": "true"}


def test_the_null_recorder_takes_exactly_the_recorders_calls():
    not_writes = {"to_file", "ns", "stamp"}  # a constructor and the run's time conversions

    def public(cls):
        return {name: inspect.signature(getattr(cls, name)) for name, v in vars(cls).items()
                if callable(v) and not name.startswith("_") and name not in not_writes}

    assert public(NullRecorder) == public(Recorder)
    with pytest.raises(AttributeError):
        NullRecorder().write_everything  # noqa: B018 - a call it does not take is an error


def test_a_channel_outside_the_log_is_a_clear_error():
    import foxglove

    with pytest.raises(KeyError, match="'/nope' is not a channel of the run log"):
        make_channel("/nope", foxglove.Context())
