"""The run log's recorder: every message of a run encoded as protobuf and written, in time
order, to its sinks: the MCAP file (`mcapfile.McapFile`) and, where a run is watched, a live
view (`live.LiveView`); the sinks know nothing of each other, the channels are
`channels.TOPICS`.

Foxglove's well-known types (`foxglove.FrameTransforms`, `SceneUpdate`, `Grid`, `Log`) are
the SDK's own, with the SDK's schemas; the project's channels (`sigma.Plan`, robot states,
executor events, the hardware bridge's traffic) have theirs in `schema`. Times are real:
wall-clock epoch nanoseconds at the run's start plus the run's clock (simulated time for a
simulated run, elapsed wall time for a hardware one); the start is in the `run` metadata.

Channels are declared when first written, so a log declares only what it holds. The per-tick
channels (poses, states, events, granted cells) are gathered over 2 s of the run (0.2 s in a
run at real time) and then encoded together, in one numpy pass each (`tick`, `wire`), and
written in time order; `close()` (also on Ctrl-C) writes what is left and ends every sink. A
sink that asks for it (a viewer that subscribed late) is sent the static parts (map, walls,
plan, robot models) and each robot's granted cells and alert again.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from foxglove import messages as fm

from sigma.grid.frames import cell_to_world

from ..events import FleetEvent
from . import schema
from .channels import (
    ALERTS,
    EVENTS,
    GRANTED,
    LATCHED,
    LOG,
    MAP,
    MARKERS,
    PLAN,
    SCENE,
    STATE,
    STATIC,
    TF,
    TOPICS,
    frame_names,
)
from .mcapfile import McapFile, Sink
from .wire import Records, fixed_strings, frame, timestamp_body, unframe

LOG_LEVEL = {"debug": fm.LogLevel.Debug, "info": fm.LogLevel.Info,
             "warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}
BATCH_S = 2.0
"""Run seconds of per-tick messages gathered before they are encoded together (`tick`), in a
run faster than real time (2 s of a simulated run are a tenth of a second of wall time at its
usual pace): what keeps logging under 3 % of its wall time (BENCHMARKS.md, "Run log
encoding")."""
MIN_START_NS = 10**18
"""The earliest start a log takes: its times are the wall clock's (and the recorder's
encoder finds a timestamp in its prototype by its bytes, which needs a real epoch time)."""
REALTIME_BATCH_S = 0.2
"""The same for a run in real time (real robots, a paced or live run): a live viewer sees
the robots at most this late, and logging costs little at that pace."""


def _timed(method):
    """Count the wall time of a public write call (outermost only) in `self.seconds`."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if self._timing:
            return method(self, *args, **kwargs)
        self._timing = True
        t0 = time.perf_counter()
        try:
            return method(self, *args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0
            self._timing = False

    return wrapper


def _quat_z(yaw: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _pose(x: float, y: float, z: float, q: fm.Quaternion | None = None) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=q or _quat_z(0.0))


def _color(rgb, a: float = 1.0) -> fm.Color:
    return fm.Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


_WHEEL_AXIS = fm.Quaternion(x=math.sqrt(0.5), y=0.0, z=0.0, w=math.sqrt(0.5))
"""A cylinder's axis (z) turned onto the robot's y axis: a wheel."""


class Recorder:
    """Encodes a run's messages and writes them to its sinks (`McapFile`, `LiveView`); every
    write takes the run's time in seconds since its start, `start_ns` (epoch nanoseconds,
    default now). `batch_s`: run seconds between the batches of per-tick messages
    (`BATCH_S`, `REALTIME_BATCH_S`). `Recorder.to_file` opens the usual one."""

    def __init__(self, sinks: Sequence[Sink], start_ns: int | None = None,
                 batch_s: float = BATCH_S) -> None:
        self.start_ns = check_start_ns(time.time_ns() if start_ns is None else int(start_ns))
        self.sinks = list(sinks)
        self._static: dict[str, tuple[int, bytes]] = {}
        self._latched: dict[str, dict] = {topic: {} for topic in LATCHED}
        """What a late live viewer is sent again: each robot's granted cells (encoded) and
        alert (an entity)."""
        self._batch_s = batch_s
        self.seconds = 0.0
        """Wall time spent building, serializing, compressing and writing messages."""
        self._timing = False
        self._tf: dict[int, Records] = {}
        self._queue: list[tuple[int, str, bytes]] = []
        self._tf_buf: list[tuple[int, np.ndarray]] = []
        self._state_buf: list[tuple[float, np.ndarray]] = []
        self._events: list[FleetEvent] = []
        self._events_t = 0.0
        self._granted: dict[int, tuple[int, int]] = {}
        self._granted_t = 0.0
        self._batch_t = 0.0
        self._names: list[str] = []
        self._names_u8: np.ndarray | None = None
        self._states: Records | None = None
        self._stopped = np.zeros(0, dtype=bool)
        self._closed = False
        self.traffic_dropped = 0
        """Bridge messages that did not fit their schema (`traffic`)."""

    @classmethod
    def to_file(cls, path: str | Path | None, metadata: dict[str, dict],
                start_ns: int | None = None, live: Sink | None = None,
                batch_s: float = BATCH_S, chunk_size: int | None = None,
                flush_every_s: float = 1.0) -> Recorder:
        """A recorder writing the MCAP file `path` (none where None) and `live`, if given."""
        start_ns = check_start_ns(time.time_ns() if start_ns is None else int(start_ns))
        sinks: list[Sink] = [] if path is None else [
            McapFile(path, metadata, start_ns, chunk_size, flush_every_s)]
        if live is not None:
            sinks.append(live)
        return cls(sinks, start_ns, batch_s)

    # -- plumbing -----------------------------------------------------------------------------

    def ns(self, t: float) -> int:
        """Epoch nanoseconds of run time `t` (seconds)."""
        return self.start_ns + int(round(t * 1e9))

    def stamp(self, t: float) -> fm.Timestamp:
        sec, nsec = divmod(self.ns(t), 1_000_000_000)
        return fm.Timestamp(sec=sec, nsec=nsec)

    def _pb_stamp(self, msg, t: float) -> None:
        sec, nsec = divmod(self.ns(t), 1_000_000_000)
        msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec

    @_timed
    def write_bytes(self, topic: str, t: float, data: bytes) -> None:
        """A message already encoded for `topic`'s schema. The static parts go out at once;
        the rest waits for the next batch (`tick`), to be written in time order."""
        ns = self.start_ns + int(round(t * 1e9))
        if topic in STATIC:
            self._static[topic] = (ns, data)
            self._emit(topic, ns, data)
        else:
            self._queue.append((ns, topic, data))

    def _emit(self, topic: str, ns: int, data: bytes) -> None:
        for sink in self.sinks:
            sink.write(topic, ns, data)

    def tick(self, t: float) -> None:
        """Once per control tick: every BATCH_S of run time, encode what the ticks gathered
        (poses, states, events, granted cells: each kind in one numpy pass) and write it,
        in time order; every `flush_every_s` of wall time, close the chunk and push it to
        the file (a killed run loses at most that much)."""
        if t - self._batch_t >= self._batch_s:
            self._batch(t)

    @_timed
    def _batch(self, t: float) -> None:
        self._drain(t)
        for sink in self.sinks:
            sink.flush()

    def _drain(self, t: float) -> None:
        self._batch_t = t
        for sink in self.sinks:
            wanted = sink.replay_wanted()
            if wanted:
                self._replay(sink, wanted)
        self._encode_transforms()
        self._encode_states()
        if self._events:
            msg = schema.message_class("ExecutorEvents")(t=self._events_t)
            self._pb_stamp(msg, self._events_t)
            for e in self._events:
                msg.events.add(t=e.t, kind=e.kind, robot=int(e.robot), visit=int(e.visit),
                               row=int(e.cell[0]), col=int(e.cell[1]), other=int(e.other),
                               detail=e.detail)
            self._queue.append((self.ns(self._events_t), EVENTS,
                                msg.SerializeToString()))
            self._events = []
        if self._granted:
            self._encode_granted()
        # Written in time order; what a Ctrl-C here leaves unwritten stays queued for close().
        self._queue.sort(key=lambda item: item[0])
        done = 0
        try:
            for ns, topic, data in self._queue:
                self._emit(topic, ns, data)
                done += 1
        finally:
            del self._queue[:done]

    def _replay(self, sink: Sink, topics: set[str]) -> None:
        """A viewer subscribed to `topics` since the last batch: give it what was written once
        of them, and each robot's latest granted cells and alert where it asked for those."""
        for topic, (ns, data) in self._static.items():
            if topic in topics:
                sink.write(topic, ns, data)
        granted = self._latched[GRANTED]
        if granted and GRANTED in topics:
            sink.write(GRANTED, self.ns(self._batch_t),
                       b"".join(frame(tag, body) for tag, body in granted.values()))
        alerts = self._latched[ALERTS]
        if alerts and ALERTS in topics:
            sink.write(ALERTS, self.ns(self._batch_t),
                       fm.SceneUpdate(entities=list(alerts.values())).encode())

    # -- occasional messages --------------------------------------------------------------

    @_timed
    def log(self, t: float, message: str, level: str = "info") -> None:
        self.write_bytes(LOG, t, fm.Log(timestamp=self.stamp(t), level=LOG_LEVEL[level],
                                           message=message, name="fleet_sim").encode())

    @_timed
    def events(self, t: float, events: list[FleetEvent]) -> None:
        """A control tick's events; a batch's events go out as one message, each event with
        its own time."""
        if events:
            self._events.extend(events)
            self._events_t = t

    @_timed
    def traffic(self, t: float, topic: str, fields: dict) -> None:
        """The hardware bridge's traffic: `fields` of `sigma.MocapFrame` (/bridge/mocap) or
        `sigma.RobotCommands` (/bridge/commands), arrays as lists or numpy arrays."""
        msg = schema.message_class(TOPICS[topic])(t=t)
        self._pb_stamp(msg, t)
        try:
            for key, value in fields.items():
                if isinstance(value, np.ndarray | list | tuple):
                    getattr(msg, key).extend(np.asarray(value).tolist())
                else:
                    setattr(msg, key, value)
        except (ValueError, TypeError, AttributeError) as exc:
            # What the robots sent or were sent does not fit its schema (a value out of
            # range, say): the run goes on, the log says what it could not keep.
            self.traffic_dropped += 1
            if self.traffic_dropped <= 10:
                self.log(t, f"{topic}: a message not logged ({type(exc).__name__}: {exc})",
                         "warning")
            return
        self.write_bytes(topic, t, msg.SerializeToString())

    # -- the static parts of a run --------------------------------------------------------

    @_timed
    def write_world(self, t: float, grid: np.ndarray, cell_size: float, walls: list,
                    goals: np.ndarray, paths: np.ndarray, colors: np.ndarray,
                    wall_height: float, planner: str, grid_success: bool) -> None:
        h, w = grid.shape
        stamp = self.stamp(t)
        # Grid rows run along +y from the pose: map row h-1 first.
        data = np.ascontiguousarray(grid[::-1].astype(np.uint8) * 100)
        self.write_bytes(MAP, t, fm.Grid(
            timestamp=stamp, frame_id="world", pose=_pose(-cell_size / 2, -cell_size / 2, 0.0),
            column_count=w, cell_size=fm.Vector2(x=cell_size, y=cell_size), row_stride=w,
            cell_stride=1, fields=[fm.PackedElementField(
                name="occupancy", offset=0, type=fm.PackedElementFieldNumericType.Uint8)],
            data=data.tobytes()).encode())
        cubes = []
        for r, c, rh, rw in walls:
            centre = cell_to_world(np.array([r + (rh - 1) / 2, c + (rw - 1) / 2]), h, cell_size)
            cubes.append(fm.CubePrimitive(
                pose=_pose(float(centre[0]), float(centre[1]), wall_height / 2),
                size=fm.Vector3(x=rw * cell_size, y=rh * cell_size, z=wall_height),
                color=_color((0.55, 0.57, 0.62))))
        entities = [fm.SceneEntity(timestamp=stamp, frame_id="world", id="walls", cubes=cubes)]
        names = frame_names(len(goals))
        goal_xy = cell_to_world(goals, h, cell_size)
        for i, (x, y) in enumerate(goal_xy):
            path_xy = cell_to_world(paths[:, i], h, cell_size)
            meta = [fm.KeyValuePair(key="robot", value=str(i))]
            entities.append(fm.SceneEntity(
                timestamp=stamp, frame_id="world", id=f"{names[i]}/goal", metadata=meta,
                cylinders=[fm.CylinderPrimitive(
                    pose=_pose(float(x), float(y), 0.002),
                    size=fm.Vector3(x=cell_size * 0.7, y=cell_size * 0.7, z=0.004),
                    bottom_scale=1.0, top_scale=1.0, color=_color(colors[i], 0.55))],
                texts=[fm.TextPrimitive(pose=_pose(float(x), float(y), 0.02), billboard=True,
                                        font_size=12.0, scale_invariant=True,
                                        color=_color(colors[i]), text=f"goal {i}")]))
            entities.append(fm.SceneEntity(
                timestamp=stamp, frame_id="world", id=f"{names[i]}/path", metadata=meta,
                lines=[fm.LinePrimitive(
                    type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(0.0, 0.0, 0.01),
                    thickness=0.015, scale_invariant=False,
                    points=[fm.Point3(x=float(px), y=float(py), z=0.0) for px, py in path_xy],
                    color=_color(colors[i], 0.8))]))
        self.write_bytes(SCENE, t, fm.SceneUpdate(entities=entities).encode())
        plan = schema.message_class("Plan")(
            cell_size=cell_size, height=h, width=w, planner=planner,
            grid_success=bool(grid_success), makespan_steps=int(paths.shape[0] - 1))
        self._pb_stamp(plan, t)
        for i in range(paths.shape[1]):
            plan.paths.add(robot=i, rows=paths[:, i, 0].tolist(), cols=paths[:, i, 1].tolist())
        self.write_bytes(PLAN, t, plan.SerializeToString())

    @_timed
    def write_robot_markers(self, t: float, colors: np.ndarray, chassis, wheels) -> None:
        """Each robot as the mecanum robot, in its own frame (moved by /tf): the chassis in
        its colour with a light band at the front, four wheels, its number above."""
        stamp = self.stamp(t)
        z0 = chassis.clearance + chassis.height / 2
        wheel_size = fm.Vector3(x=2 * wheels.radius, y=2 * wheels.radius, z=wheels.width)
        dark = _color((0.15, 0.15, 0.17))
        wheel_list = [fm.CylinderPrimitive(
            pose=_pose(sx * wheels.base_x, sy * wheels.base_y, wheels.radius, _WHEEL_AXIS),
            size=wheel_size, bottom_scale=1.0, top_scale=1.0, color=dark)
            for sx in (1, -1) for sy in (1, -1)]
        entities = []
        for i, name in enumerate(frame_names(len(colors))):
            entities.append(fm.SceneEntity(
                timestamp=stamp, frame_id=name, id=name, frame_locked=True,
                metadata=[fm.KeyValuePair(key="robot", value=str(i))],
                cubes=[fm.CubePrimitive(pose=_pose(0.0, 0.0, z0), color=_color(colors[i]),
                                        size=fm.Vector3(x=chassis.length, y=chassis.width,
                                                        z=chassis.height)),
                       fm.CubePrimitive(
                           pose=_pose(chassis.length * 0.42, 0.0, z0 + chassis.height / 2),
                           size=fm.Vector3(x=chassis.length * 0.12, y=chassis.width * 0.8,
                                           z=0.004),
                           color=_color((0.95, 0.95, 0.95)))],
                cylinders=wheel_list,
                texts=[fm.TextPrimitive(
                    pose=_pose(0.0, 0.0, chassis.clearance + chassis.height + 0.05),
                    billboard=True, font_size=14.0, scale_invariant=True,
                    color=_color((0.1, 0.1, 0.1)), text=str(i))]))
        self.write_bytes(MARKERS, t, fm.SceneUpdate(entities=entities).encode())

    # -- the moving parts -----------------------------------------------------------------

    def _robot_names(self, n: int) -> None:
        if len(self._names) != n:
            self._names = frame_names(n)
            self._names_u8 = fixed_strings(self._names)
            self._tf.clear()
            self._states = None
            self._stopped = np.zeros(n, dtype=bool)

    @_timed
    def write_transforms(self, t: float, poses: np.ndarray) -> None:
        """world -> robot_NN for every robot: what moves the robots in Foxglove's 3D panel."""
        if self._tf_buf and len(poses) != len(self._tf_buf[0][1]):
            self._drain(self._batch_t)  # a batch holds one fleet size
        self._tf_buf.append((self.start_ns + int(round(t * 1e9)), poses[:, :3].copy()))

    def _encode_transforms(self) -> None:
        """The gathered poses, one `foxglove.FrameTransforms` each, encoded by `Records`
        (`sigma.fleet.runlog.wire`) in one pass per length of the timestamps' encoding."""
        if not self._tf_buf:
            return
        n = self._tf_buf[0][1].shape[0]
        self._robot_names(n)
        groups: dict[int, list[tuple[int, bytes, np.ndarray]]] = {}
        for ns, poses in self._tf_buf:
            ts = timestamp_body(ns)
            group = groups.get(len(ts))
            if group is None:
                group = groups[len(ts)] = []
            group.append((ns, ts, poses))
        out = []
        for length, items in groups.items():
            records = self._tf.get(length)
            if records is None:
                records = self._tf[length] = self._transform_records(items[0][0], items[0][1])
            m = len(items)
            poses = np.concatenate([p for _, _, p in items])
            half = poses[:, 2] * 0.5
            xyzw = np.column_stack((poses[:, :2], np.sin(half), np.cos(half)))
            stamps = np.frombuffer(b"".join(ts for _, ts, _ in items), dtype=np.uint8)
            data = records.encode(
                m * n, doubles=xyzw,
                strings={"child": np.broadcast_to(self._names_u8, (m, *self._names_u8.shape))
                         .reshape(m * n, -1),
                         "stamp": np.repeat(stamps.reshape(m, length), n, axis=0)})
            size = n * records.size
            out += [(ns, TF, data[k * size:(k + 1) * size])
                    for k, (ns, _, _) in enumerate(items)]
        self._queue += out  # the buffer is emptied only with its messages queued
        self._tf_buf = []

    def _transform_records(self, ns: int, ts: bytes) -> Records:
        sec, nsec = divmod(ns, 1_000_000_000)
        stamp = fm.Timestamp(sec=sec, nsec=nsec)

        def make(v, _flags, s):
            return fm.FrameTransforms(transforms=[fm.FrameTransform(
                timestamp=stamp, parent_frame_id="world", child_frame_id=s["child"],
                translation=fm.Vector3(x=v["x"], y=v["y"], z=0.0),
                rotation=fm.Quaternion(x=0.0, y=0.0, z=v["qz"], w=v["qw"]))]).encode()

        records = Records(make, doubles=("x", "y", "qz", "qw"),
                          strings={"child": self._names_u8.shape[1]})
        at = records.prototype.find(ts)
        if at < 0 or records.prototype.find(ts, at + 1) >= 0:
            raise RuntimeError("FrameTransform: the timestamp is not where expected")
        records.add_bytes_slot("stamp", at, len(ts))
        return records

    _STATE_DOUBLES = ("x", "y", "yaw", "vx", "vy", "wz", "speed", "tracking_error",
                      "target_x", "target_y", "w0", "w1", "w2", "w3")
    """RobotState's doubles, in its field order: the first 14 columns of a state row."""

    @_timed
    def write_state(self, t: float, poses: np.ndarray, twists: np.ndarray, wheels: np.ndarray,
                    targets: np.ndarray, held_from: np.ndarray, held_to: np.ndarray,
                    arrived: np.ndarray, tracking_error: np.ndarray,
                    stopped: np.ndarray) -> None:
        """`sigma.RobotStates`: per robot its pose, body twist, speed, cross-track error,
        wheel speeds, target point, the visits of its plan path it holds
        (held_from..held_to), and whether it has arrived or is stopped by the safety layer."""
        n = poses.shape[0]
        if self._state_buf and n != len(self._state_buf[0][1]):
            self._drain(self._batch_t)  # a batch holds one fleet size
        row = np.column_stack((poses[:, :3], twists, np.hypot(twists[:, 0], twists[:, 1]),
                               tracking_error, targets, np.asarray(wheels).reshape(n, 4),
                               held_from, held_to, np.arange(n), arrived, stopped))
        self._state_buf.append((t, row))

    def _encode_states(self) -> None:
        if not self._state_buf:
            return
        rows = np.concatenate([row for _, row in self._state_buf])
        n = self._state_buf[0][1].shape[0]
        self._robot_names(n)
        if self._states is None:
            self._states = self._state_records()
        data = self._states.encode(
            len(rows), doubles=rows[:, :14],
            strings={"name": np.broadcast_to(self._names_u8, (len(rows) // n, n,
                                                             self._names_u8.shape[1]))
                     .reshape(len(rows), -1)},
            fixed32={"held_from": rows[:, 14].astype(np.uint32),
                     "held_to": rows[:, 15].astype(np.uint32),
                     "id": rows[:, 16].astype(np.uint32)},
            bools={"arrived": rows[:, 17] != 0, "stopped": rows[:, 18] != 0})
        size, cls = n * self._states.size, schema.message_class("RobotStates")
        out = []
        for k, (t, _) in enumerate(self._state_buf):
            head = cls(t=t)
            self._pb_stamp(head, t)
            out.append((self.ns(t), STATE,
                        head.SerializeToString() + data[k * size:(k + 1) * size]))
        self._queue += out
        self._state_buf = []

    def _state_records(self) -> Records:
        cls = schema.message_class("RobotStates")

        def make(v, flags, s):
            msg = cls()
            msg.robots.add(
                id=v["id"], name=s["name"], x=v["x"], y=v["y"], yaw=v["yaw"], vx=v["vx"],
                vy=v["vy"],
                wz=v["wz"], speed=v["speed"], tracking_error=v["tracking_error"],
                target_x=v["target_x"], target_y=v["target_y"],
                wheels=[v["w0"], v["w1"], v["w2"], v["w3"]], held_from=v["held_from"],
                held_to=v["held_to"], arrived=flags["arrived"], stopped=flags["stopped"])
            return msg.SerializeToString()

        return Records(make, doubles=self._STATE_DOUBLES, fixed32=("id", "held_from", "held_to"),
                       bools=("arrived", "stopped"),
                       strings={"name": self._names_u8.shape[1]})

    @_timed
    def set_visit_centres(self, centres: np.ndarray, colors: np.ndarray,
                          cell_size: float) -> None:
        """World x, y of every visit of every robot's path, (robots, visits, 2): the cells
        `write_granted` draws, each a flat tile in its robot's colour, all encoded here at
        once (as the `cubes` field of a SceneEntity)."""
        centres = np.asarray(centres, dtype=float)
        n, k = centres.shape[:2]
        self._robot_names(n)
        tile = fm.Vector3(x=cell_size * 0.92, y=cell_size * 0.92, z=0.004)

        def make(v, _flags, _s):
            return unframe(fm.SceneUpdate(entities=[fm.SceneEntity(cubes=[fm.CubePrimitive(
                pose=_pose(v["x"], v["y"], 0.003), size=tile,
                color=fm.Color(r=v["r"], g=v["g"], b=v["b"], a=0.3))])]).encode())[1]

        records = Records(make, doubles=("x", "y", "r", "g", "b"))
        rgb = np.repeat(np.asarray(colors, dtype=float)[:, :3], k, axis=0)
        data = records.encode(n * k, doubles={"x": centres[..., 0].ravel(),
                                              "y": centres[..., 1].ravel(), "r": rgb[:, 0],
                                              "g": rgb[:, 1], "b": rgb[:, 2]})
        self._cube_size, self._visits = records.size, k
        self._cubes = data

    @_timed
    def write_granted(self, t: float, robots: Sequence[int], held_from: np.ndarray,
                      held_to: np.ndarray) -> None:
        """The cells the executor has granted these robots, visits held_from[r] to
        held_to[r] of their paths (`set_visit_centres`): flat tiles in the robot's colour.
        A batch writes each robot's latest set once."""
        for r in robots:
            self._granted[int(r)] = (int(held_from[r]), int(held_to[r]))
        self._granted_t = t

    def _encode_granted(self) -> None:
        """One SceneUpdate with each changed robot's entity: its head (time, frame, id) from
        the SDK, once per batch, its tiles from `set_visit_centres` (a SceneEntity's repeated
        `cubes` field is the concatenation of its cubes)."""
        t = self._granted_t
        latched = self._latched[GRANTED]
        name0 = f"{self._names[0]}/granted".encode()
        tag, head0 = unframe(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=self.stamp(t), frame_id="world", id=name0.decode())]).encode())
        if head0.count(name0) != 1:
            raise RuntimeError("SceneEntity: the id is not where expected")
        parts, size, cubes = [], self._cube_size, self._cubes
        for r, (first, last) in sorted(self._granted.items()):
            key = f"{self._names[r]}/granted"
            start = (r * self._visits + first) * size
            body = head0.replace(name0, key.encode()) + \
                cubes[start:start + (last - first + 1) * size]
            latched[key] = (tag, body)
            parts.append(frame(tag, body))
        self._granted = {}
        self._queue.append((self.ns(t), GRANTED, b"".join(parts)))

    @_timed
    def write_alerts(self, t: float, stopped: np.ndarray, reason: str) -> None:
        """Mark the robots the safety layer stops (a red ring and what stopped them); clear
        the mark when they go again. Writes only when the set changes."""
        if len(stopped) == len(self._stopped) and not (stopped.any() or self._stopped.any()):
            return  # nobody stopped, before or now: the usual tick
        stopped = np.asarray(stopped, dtype=bool)
        self._robot_names(len(stopped))
        changed = stopped != self._stopped
        if not changed.any():
            return
        stamp = self.stamp(t)
        entities, deletions = [], []
        latched = self._latched[ALERTS]
        for r in np.flatnonzero(changed):
            name = self._names[r]
            key = f"{name}/stopped"
            if stopped[r]:
                entity = fm.SceneEntity(
                    timestamp=stamp, frame_id=name, id=key, frame_locked=True,
                    metadata=[fm.KeyValuePair(key="robot", value=str(int(r))),
                              fm.KeyValuePair(key="reason", value=reason)],
                    cylinders=[fm.CylinderPrimitive(
                        pose=_pose(0.0, 0.0, 0.003), size=fm.Vector3(x=0.5, y=0.5, z=0.006),
                        bottom_scale=1.0, top_scale=1.0, color=_color((0.9, 0.1, 0.1), 0.6))],
                    texts=[fm.TextPrimitive(pose=_pose(0.0, 0.0, 0.35), billboard=True,
                                            font_size=13.0, scale_invariant=True,
                                            color=_color((0.85, 0.05, 0.05)),
                                            text=f"STOPPED: {reason}")])
                latched[key] = entity
                entities.append(entity)
            else:
                latched.pop(key, None)
                deletions.append(fm.SceneEntityDeletion(
                    timestamp=stamp, type=fm.SceneEntityDeletionType.MatchingId, id=key))
        self._stopped = stopped.copy()
        self.write_bytes(ALERTS, t, fm.SceneUpdate(deletions=deletions,
                                                             entities=entities).encode())

    def close(self, summary: dict | None = None) -> None:
        """Write what is gathered, then end every sink (the file gets `summary` and its
        index, whatever the last batch did)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._drain(self._batch_t)
        finally:
            for sink in self.sinks:
                sink.finish(summary)


def check_start_ns(start_ns: int) -> int:
    if start_ns < MIN_START_NS:
        raise ValueError(f"start_ns = {start_ns}: log times are wall-clock epoch "
                         f"nanoseconds (at least {MIN_START_NS}, 2001-09-09)")
    return start_ns


class NullRecorder:
    """Takes every write a Recorder takes and keeps nothing: for measuring what logging costs
    (a test holds its methods to the Recorder's)."""

    seconds = 0.0
    traffic_dropped = 0

    def log(self, t: float, message: str, level: str = "info") -> None: ...

    def events(self, t: float, events: list[FleetEvent]) -> None: ...

    def traffic(self, t: float, topic: str, fields: dict) -> None: ...

    def write_world(self, t: float, grid: np.ndarray, cell_size: float, walls: list,
                    goals: np.ndarray, paths: np.ndarray, colors: np.ndarray,
                    wall_height: float, planner: str, grid_success: bool) -> None: ...

    def write_robot_markers(self, t: float, colors: np.ndarray, chassis, wheels) -> None: ...

    def write_transforms(self, t: float, poses: np.ndarray) -> None: ...

    def write_state(self, t: float, poses: np.ndarray, twists: np.ndarray, wheels: np.ndarray,
                    targets: np.ndarray, held_from: np.ndarray, held_to: np.ndarray,
                    arrived: np.ndarray, tracking_error: np.ndarray,
                    stopped: np.ndarray) -> None: ...

    def set_visit_centres(self, centres: np.ndarray, colors: np.ndarray,
                          cell_size: float) -> None: ...

    def write_granted(self, t: float, robots: Sequence[int], held_from: np.ndarray,
                      held_to: np.ndarray) -> None: ...

    def write_alerts(self, t: float, stopped: np.ndarray, reason: str) -> None: ...

    def write_bytes(self, topic: str, t: float, data: bytes) -> None: ...

    def tick(self, t: float) -> None: ...

    def close(self, summary: dict | None = None) -> None: ...
