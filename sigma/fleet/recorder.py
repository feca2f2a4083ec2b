"""The run log: one MCAP file per run, JSON messages on Foxglove's well-known schemas (the 3D
panel shows walls, robots, goals and planned paths as they are) and on the project's own
(plan, per-robot state, executor events). zstd chunks, closed and flushed to the file at least
every second of wall time, so a killed run loses at most about a second and its file stays
readable by a streaming reader; `close()` (also on Ctrl-C) writes the summary and index.
"""

from __future__ import annotations

import base64
import json
import math
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from sigma.grid.frames import cell_to_world

from .events import FleetEvent
from .schemas import SCHEMAS

LOG_LEVEL = {"debug": 1, "info": 2, "warning": 3, "error": 4}
TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/robots/markers": "foxglove.SceneUpdate",
    "/map": "foxglove.Grid",
    "/log": "foxglove.Log",
    "/plan": "sigma.Plan",
    "/robots/state": "sigma.RobotStates",
    "/executor/events": "sigma.ExecutorEvents",
    "/bridge/mocap": "sigma.MocapFrame",
    "/bridge/commands": "sigma.RobotCommands",
}


def _timed(method):
    """Count the wall time of a public write call (outermost only) in `self.seconds`."""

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

    wrapper.__name__, wrapper.__doc__ = method.__name__, method.__doc__
    return wrapper


def stamp(t: float) -> dict:
    sec = int(math.floor(t))
    return {"sec": sec, "nsec": min(int(round((t - sec) * 1e9)), 999_999_999)}


def _quat_z(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> dict:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": _quat_z(yaw)}


def _color(rgb, a: float = 1.0) -> dict:
    return {"r": float(rgb[0]), "g": float(rgb[1]), "b": float(rgb[2]), "a": float(a)}


CHUNK_SIZE = 256 * 1024
"""Uncompressed bytes per MCAP chunk (the default of `Recorder`)."""


class Recorder:
    """Writes a run to `path`; every write takes the simulated (or wall) time in seconds."""

    def __init__(self, path: str | Path, metadata: dict[str, dict], chunk_size: int | None = None,
                 flush_every_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=chunk_size or CHUNK_SIZE,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="sigma-fleet")
        self._channels: dict[str, int] = {}
        schema_ids = {}
        for topic, name in TOPICS.items():
            if name not in schema_ids:
                schema_ids[name] = self._writer.register_schema(
                    name=name, encoding="jsonschema",
                    data=json.dumps(SCHEMAS[name]).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[name])
        for name, values in metadata.items():
            self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})
        self._sequence = 0
        self._flush_every = flush_every_s
        self._last_flush = time.perf_counter()
        self.seconds = 0.0
        """Wall time spent serializing and writing messages."""
        self._timing = False
        self._tf_template: tuple[int, str] | None = None
        self._closed = False
        self.bytes_written_at_close = 0

    @_timed
    def write(self, topic: str, t: float, message: dict) -> None:
        self.write_bytes(topic, t, json.dumps(message, separators=(",", ":")).encode())

    @_timed
    def write_bytes(self, topic: str, t: float, data: bytes) -> None:
        ns = int(round(t * 1e9))
        self._writer.add_message(self._channels[topic], log_time=ns, publish_time=ns,
                                 data=data, sequence=self._sequence)
        self._sequence += 1
        now = time.perf_counter()
        if now - self._last_flush >= self._flush_every:
            # Close the chunk and push it to the file: a killed run loses at most this much.
            self._writer.flush()
            self._last_flush = now

    def log(self, t: float, message: str, level: str = "info") -> None:
        self.write("/log", t, {"timestamp": stamp(t), "level": LOG_LEVEL[level],
                               "message": message, "name": "fleet_sim"})

    @_timed
    def events(self, t: float, events: list[FleetEvent]) -> None:
        """A control tick's events as one message."""
        if not events:
            return
        body = ",".join(
            f'{{"t":{round(e.t, 4)},"kind":"{e.kind}","robot":{int(e.robot)},'
            f'"visit":{int(e.visit)},"row":{int(e.cell[0])},"col":{int(e.cell[1])},'
            f'"other":{int(e.other)},"detail":{json.dumps(e.detail)}}}' for e in events)
        self.write_bytes("/executor/events", t, f'{{"t":{round(t, 4)},"events":[{body}]}}'.encode())

    def event(self, t: float, kind: str, robot: int, visit: int = -1, cell=(-1, -1),
              other: int = -1, detail: str = "") -> None:
        """One event on its own (outside the control loop)."""
        self.events(t, [FleetEvent(t, kind, robot, visit, (int(cell[0]), int(cell[1])), other,
                                   detail)])

    # -- the static parts of a run ----------------------------------------------------------

    def write_world(self, t: float, grid: np.ndarray, cell_size: float, walls: list,
                    goals: np.ndarray, paths: np.ndarray, colors: np.ndarray,
                    wall_height: float, planner: str, grid_success: bool) -> None:
        h, w = grid.shape
        # Grid rows run along +y from the pose: map row h-1 first.
        data = np.ascontiguousarray(grid[::-1].astype(np.uint8) * 100)
        self.write("/map", t, {
            "timestamp": stamp(t), "frame_id": "world",
            "pose": _pose(-cell_size / 2, -cell_size / 2, 0.0), "column_count": w,
            "cell_size": {"x": cell_size, "y": cell_size}, "row_stride": w, "cell_stride": 1,
            "fields": [{"name": "occupancy", "offset": 0, "type": 1}],
            "data": base64.b64encode(data.tobytes()).decode()})
        cubes = []
        for r, c, rh, rw in walls:
            centre = cell_to_world(np.array([r + (rh - 1) / 2, c + (rw - 1) / 2]), h, cell_size)
            cubes.append({"pose": _pose(float(centre[0]), float(centre[1]), wall_height / 2),
                          "size": {"x": rw * cell_size, "y": rh * cell_size, "z": wall_height},
                          "color": _color((0.55, 0.57, 0.62))})
        entities = [{"timestamp": stamp(t), "frame_id": "world", "id": "walls",
                     "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
                     "cubes": cubes, "cylinders": [], "lines": [], "texts": []}]
        goal_xy = cell_to_world(goals, h, cell_size)
        for i, (x, y) in enumerate(goal_xy):
            path_xy = cell_to_world(paths[:, i], h, cell_size)
            entities.append({
                "timestamp": stamp(t), "frame_id": "world", "id": f"robot_{i:02d}/goal",
                "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
                "metadata": [{"key": "robot", "value": str(i)}],
                "cubes": [],
                "cylinders": [{"pose": _pose(float(x), float(y), 0.002),
                               "size": {"x": cell_size * 0.6, "y": cell_size * 0.6, "z": 0.004},
                               "bottom_scale": 1.0, "top_scale": 1.0,
                               "color": _color(colors[i], 0.5)}],
                "lines": [{"type": 0, "pose": _pose(0.0, 0.0, 0.01), "thickness": 0.015,
                           "scale_invariant": False,
                           "points": [{"x": float(px), "y": float(py), "z": 0.0}
                                      for px, py in path_xy],
                           "color": _color(colors[i], 0.8), "colors": [], "indices": []}],
                "texts": []})
        self.write("/scene", t, {"deletions": [], "entities": entities})
        self.write("/plan", t, {"cell_size": cell_size, "height": h, "width": w,
                                "paths": paths.transpose(1, 0, 2).tolist(), "planner": planner,
                                "grid_success": bool(grid_success),
                                "makespan_steps": int(paths.shape[0] - 1)})

    def write_robot_markers(self, t: float, n: int, colors: np.ndarray, size_xyz) -> None:
        """One entity per robot in its own frame (moved by /tf)."""
        entities = [{
            "timestamp": stamp(t), "frame_id": f"robot_{i:02d}", "id": f"robot_{i:02d}",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [],
            "cubes": [{"pose": _pose(0.0, 0.0, size_xyz[2] / 2), "color": _color(colors[i]),
                       "size": {"x": size_xyz[0], "y": size_xyz[1], "z": size_xyz[2]}}],
            "cylinders": [], "lines": [],
            "texts": [{"pose": _pose(0.0, 0.0, size_xyz[2] + 0.05), "billboard": True,
                       "font_size": 14.0, "scale_invariant": True,
                       "color": _color((0.1, 0.1, 0.1)), "text": str(i)}]}
            for i in range(n)]
        self.write("/robots/markers", t, {"deletions": [], "entities": entities})

    # -- the moving parts --------------------------------------------------------------------

    def write_raw(self, topic: str, t: float, text: str) -> None:
        """A message already serialized as JSON text (the hot per-tick path)."""
        self.write_bytes(topic, t, text.encode())

    @_timed
    def write_transforms(self, t: float, poses: np.ndarray) -> None:
        """world -> robot_NN for every robot: what moves the robots in Foxglove's 3D panel."""
        # The hot path: one %-format of a template built once per fleet size (json.dumps of
        # nested dicts, or an f-string per robot, costs several times more). Millimetres.
        n = poses.shape[0]
        if self._tf_template is None or self._tf_template[0] != n:
            one = ('{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"world",'
                   '"child_frame_id":"robot_%s","translation":{"x":%.3f,"y":%.3f,"z":0.0},'
                   '"rotation":{"x":0.0,"y":0.0,"z":%.4f,"w":%.4f}}')
            parts = [one.replace("%s", f"{i:02d}") for i in range(n)]
            self._tf_template = (n, '{"transforms":[' + ",".join(parts) + "]}")
        sec = int(math.floor(t))
        nsec = min(int(round((t - sec) * 1e9)), 999_999_999)
        values = np.empty((n, 6))
        values[:, 0], values[:, 1] = sec, nsec
        values[:, 2:4] = poses[:, :2]
        values[:, 4], values[:, 5] = np.sin(poses[:, 2] / 2), np.cos(poses[:, 2] / 2)
        text = self._tf_template[1] % tuple(values.ravel().tolist())
        self.write_bytes("/tf", t, text.encode())

    @_timed
    def write_state(self, t: float, poses: np.ndarray, twists: np.ndarray, wheels: np.ndarray,
                    targets: np.ndarray, held_from: np.ndarray, held_to: np.ndarray,
                    arrived: np.ndarray) -> None:
        """Per robot, as columns: pose, twist, wheel speeds, target point, and the visits of
        its plan path it holds (held_from..held_to)."""
        p, v, g = np.round(poses, 4), np.round(twists, 4), np.round(targets, 4)
        state = {"t": round(t, 4), "x": p[:, 0].tolist(), "y": p[:, 1].tolist(),
                 "yaw": p[:, 2].tolist(), "vx": v[:, 0].tolist(), "vy": v[:, 1].tolist(),
                 "wz": v[:, 2].tolist(), "wheels": np.round(wheels, 3).tolist(),
                 "target_x": g[:, 0].tolist(), "target_y": g[:, 1].tolist(),
                 "held_from": held_from.tolist(), "held_to": held_to.tolist(),
                 "arrived": arrived.tolist()}
        self.write_raw("/robots/state", t, json.dumps(state, separators=(",", ":")))

    def close(self, summary: dict | None = None) -> None:
        if self._closed:
            return
        if summary is not None:
            self._writer.add_metadata("summary", {k: json.dumps(v) for k, v in summary.items()})
        self._writer.finish()
        self._file.close()
        self._closed = True


class NullRecorder:
    """Takes every call a Recorder takes and keeps nothing: for measuring what logging costs."""

    seconds = 0.0

    def __init__(self, *args, **kwargs) -> None:
        pass

    def __getattr__(self, name: str):
        return lambda *args, **kwargs: None

