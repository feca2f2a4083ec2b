"""JSON schemas of the run log's channels: Foxglove's well-known message types (by name and
layout, so that Foxglove's 3D panel shows a run without configuration) and the project's own.
Written as small builders; `validate` checks a message against its schema in the tests."""

from __future__ import annotations

from typing import Any


def _obj(title: str, props: dict[str, Any], required: list[str] | None = None) -> dict:
    out: dict[str, Any] = {"title": title, "type": "object", "properties": props}
    if required:
        out["required"] = required
    return out


def _num() -> dict:
    return {"type": "number"}


def _int(minimum: int | None = None, maximum: int | None = None) -> dict:
    out: dict[str, Any] = {"type": "integer"}
    if minimum is not None:
        out["minimum"] = minimum
    if maximum is not None:
        out["maximum"] = maximum
    return out


def _str() -> dict:
    return {"type": "string"}


def _arr(items: dict) -> dict:
    return {"type": "array", "items": items}


TIME = _obj("time", {"sec": _int(0), "nsec": _int(0, 999_999_999)}, ["sec", "nsec"])
DURATION = _obj("duration", {"sec": _int(), "nsec": _int(0, 999_999_999)}, ["sec", "nsec"])
VECTOR2 = _obj("foxglove.Vector2", {"x": _num(), "y": _num()})
VECTOR3 = _obj("foxglove.Vector3", {"x": _num(), "y": _num(), "z": _num()})
QUATERNION = _obj("foxglove.Quaternion", {"x": _num(), "y": _num(), "z": _num(), "w": _num()})
POSE = _obj("foxglove.Pose", {"position": VECTOR3, "orientation": QUATERNION})
COLOR = _obj("foxglove.Color", {"r": _num(), "g": _num(), "b": _num(), "a": _num()})
CUBE = _obj("foxglove.CubePrimitive", {"pose": POSE, "size": VECTOR3, "color": COLOR})
CYLINDER = _obj("foxglove.CylinderPrimitive", {"pose": POSE, "size": VECTOR3,
                                               "bottom_scale": _num(), "top_scale": _num(),
                                               "color": COLOR})
LINE = _obj("foxglove.LinePrimitive", {
    "type": {"type": "integer", "enum": [0, 1, 2]},  # LINE_STRIP, LINE_LOOP, LINE_LIST
    "pose": POSE, "thickness": _num(), "scale_invariant": {"type": "boolean"},
    "points": _arr(_obj("foxglove.Point3", {"x": _num(), "y": _num(), "z": _num()})),
    "color": COLOR, "colors": _arr(COLOR), "indices": _arr(_int(0))})
TEXT = _obj("foxglove.TextPrimitive", {"pose": POSE, "billboard": {"type": "boolean"},
                                       "font_size": _num(), "scale_invariant": {"type": "boolean"},
                                       "color": COLOR, "text": _str()})
ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": TIME, "frame_id": _str(), "id": _str(), "lifetime": DURATION,
    "frame_locked": {"type": "boolean"},
    "metadata": _arr(_obj("foxglove.KeyValuePair", {"key": _str(), "value": _str()})),
    "cubes": _arr(CUBE), "cylinders": _arr(CYLINDER), "lines": _arr(LINE), "texts": _arr(TEXT)})

SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransforms": _obj("foxglove.FrameTransforms", {"transforms": _arr(_obj(
        "foxglove.FrameTransform", {"timestamp": TIME, "parent_frame_id": _str(),
                                    "child_frame_id": _str(), "translation": VECTOR3,
                                    "rotation": QUATERNION},
        ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]))}),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {
        "deletions": _arr(_obj("foxglove.SceneEntityDeletion", {
            "timestamp": TIME, "type": {"type": "integer", "enum": [0, 1]}, "id": _str()})),
        "entities": _arr(ENTITY)}),
    "foxglove.Grid": _obj("foxglove.Grid", {
        "timestamp": TIME, "frame_id": _str(), "pose": POSE, "column_count": _int(0),
        "cell_size": VECTOR2, "row_stride": _int(0), "cell_stride": _int(0),
        "fields": _arr(_obj("foxglove.PackedElementField", {
            "name": _str(), "offset": _int(0), "type": _int(0, 8)})),
        "data": {"type": "string", "contentEncoding": "base64"}},
        ["timestamp", "frame_id", "pose", "column_count", "cell_size", "row_stride",
         "cell_stride", "fields", "data"]),
    "foxglove.Log": _obj("foxglove.Log", {
        "timestamp": TIME, "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
        "message": _str(), "name": _str(), "file": _str(), "line": _int(0)},
        ["timestamp", "level", "message", "name"]),
    "sigma.Plan": _obj("sigma.Plan", {
        "cell_size": _num(), "height": _int(1), "width": _int(1),
        "paths": _arr(_arr(_arr(_int(0)))), "planner": _str(), "grid_success": {"type": "boolean"},
        "makespan_steps": _int(0)},
        ["cell_size", "height", "width", "paths", "planner", "grid_success", "makespan_steps"]),
    "sigma.RobotStates": _obj("sigma.RobotStates", {
        # Columns: element i of every array is robot i.
        "t": _num(), "x": _arr(_num()), "y": _arr(_num()), "yaw": _arr(_num()),
        "vx": _arr(_num()), "vy": _arr(_num()), "wz": _arr(_num()),
        "wheels": _arr(_arr(_num())), "target_x": _arr(_num()), "target_y": _arr(_num()),
        # Robot i holds the cells of its plan path's visits held_from[i]..held_to[i].
        "held_from": _arr(_int(0)), "held_to": _arr(_int(0)), "arrived": _arr({"type": "boolean"})},
        ["t", "x", "y", "yaw", "vx", "vy", "wz", "wheels", "target_x", "target_y", "held_from",
         "held_to", "arrived"]),
    "sigma.ExecutorEvents": _obj("sigma.ExecutorEvents", {
        # Every executor event of one control tick, in the order they happened.
        "t": _num(),
        "events": _arr(_obj("sigma.ExecutorEvent", {
            "t": _num(),
            "kind": {"type": "string", "enum": ["allowed", "released", "waiting", "arrived",
                                                "fault", "contact", "start", "stop"]},
            "robot": _int(-1), "visit": _int(-1), "row": _int(-1), "col": _int(-1),
            "other": _int(-1), "detail": _str()},
            ["t", "kind", "robot"]))},
        ["t", "events"]),
    # The hardware bridge's traffic: every mocap frame as received (Motive's frame, Y up by
    # default) and every command sent on the robot command link.
    "sigma.MocapFrame": _obj("sigma.MocapFrame", {
        "t": _num(), "frame": _int(), "timestamp": _num(), "ids": _arr(_int()),
        "x": _arr(_num()), "y": _arr(_num()), "z": _arr(_num()), "qx": _arr(_num()),
        "qy": _arr(_num()), "qz": _arr(_num()), "qw": _arr(_num()),
        "valid": _arr({"type": "boolean"}), "error": _arr(_num())},
        ["t", "frame", "timestamp", "ids", "x", "y", "z", "qx", "qy", "qz", "qw", "valid",
         "error"]),
    "sigma.RobotCommands": _obj("sigma.RobotCommands", {
        "t": _num(), "robots": _arr(_int(0)), "stamp_us": _arr(_int(0)), "vx": _arr(_num()),
        "vy": _arr(_num()), "wz": _arr(_num()), "ttl_s": _num(), "flags": _int(0)},
        ["t", "robots", "stamp_us", "vx", "vy", "wz", "ttl_s", "flags"]),
}


def validate(schema_name: str, message: dict) -> None:
    """Raise jsonschema.ValidationError if `message` does not fit the named schema."""
    import jsonschema

    jsonschema.validate(message, SCHEMAS[schema_name])
