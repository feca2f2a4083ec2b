"""The project's own channels of the run log, as protobuf messages beside Foxglove's well-known
ones (which come from `foxglove-sdk`, not from here).

One proto3 file, package `sigma`, built here as a descriptor (no protoc, no generated code):
every log carries it in its schema records, so Foxglove, `mcap` tooling and any protobuf
reader decode the channels without this package. Times: `timestamp` is wall-clock time
(epoch; for a simulated run, the run's start plus simulated time) and `t` seconds since the
run's start, the clock of the executor's events.

    sigma.Plan             /plan              the grid plan the robots execute
    sigma.RobotStates      /robots/state      per robot: pose, twist, speed, tracking error,
                                              wheel speeds, target, held visits, flags
    sigma.ExecutorEvents   /executor/events   every executor event of one control tick
    sigma.MocapFrame       /bridge/mocap      a motion-capture frame as received (hardware)
    sigma.RobotCommands    /bridge/commands   the twists sent on the command link (hardware)
"""

from __future__ import annotations

from functools import cache

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {"double": _F.TYPE_DOUBLE, "fixed32": _F.TYPE_FIXED32, "uint32": _F.TYPE_UINT32,
            "int32": _F.TYPE_INT32, "int64": _F.TYPE_INT64, "uint64": _F.TYPE_UINT64,
            "bool": _F.TYPE_BOOL,
            "string": _F.TYPE_STRING}
TIMESTAMP = "google.protobuf.Timestamp"

# message: [(field, type, repeated)], numbered in order from 1. Fixed-width types (double,
# fixed32; `name` is the robot's frame, robot_NN, one length in a run) in RobotState keep
# every record the same size, which the recorder's vectorized encoder needs
# (`sigma.fleet.runlog.wire`); its flags come last.
MESSAGES: dict[str, list[tuple[str, str, bool]]] = {
    "RobotPath": [("robot", "uint32", False), ("rows", "int32", True), ("cols", "int32", True)],
    "Plan": [("timestamp", TIMESTAMP, False), ("cell_size", "double", False),
             ("height", "uint32", False), ("width", "uint32", False),
             ("planner", "string", False), ("grid_success", "bool", False),
             ("makespan_steps", "uint32", False), ("paths", "sigma.RobotPath", True)],
    "RobotState": [("id", "fixed32", False), ("name", "string", False),
                   ("x", "double", False), ("y", "double", False),
                   ("yaw", "double", False), ("vx", "double", False), ("vy", "double", False),
                   ("wz", "double", False), ("speed", "double", False),
                   ("tracking_error", "double", False), ("target_x", "double", False),
                   ("target_y", "double", False), ("wheels", "double", True),
                   ("held_from", "fixed32", False), ("held_to", "fixed32", False),
                   ("arrived", "bool", False), ("stopped", "bool", False)],
    "RobotStates": [("timestamp", TIMESTAMP, False), ("t", "double", False),
                    ("robots", "sigma.RobotState", True)],
    "ExecutorEvent": [("t", "double", False), ("kind", "string", False),
                      ("robot", "int32", False), ("visit", "int32", False),
                      ("row", "int32", False), ("col", "int32", False),
                      ("other", "int32", False), ("detail", "string", False)],
    "ExecutorEvents": [("timestamp", TIMESTAMP, False), ("t", "double", False),
                       ("events", "sigma.ExecutorEvent", True)],
    "MocapFrame": [("timestamp", TIMESTAMP, False), ("t", "double", False),
                   ("frame", "int64", False), ("motive_timestamp", "double", False),
                   ("ids", "int32", True), ("x", "double", True), ("y", "double", True),
                   ("z", "double", True), ("qx", "double", True), ("qy", "double", True),
                   ("qz", "double", True), ("qw", "double", True), ("valid", "bool", True),
                   ("error", "double", True)],
    "RobotCommands": [("timestamp", TIMESTAMP, False), ("t", "double", False),
                      ("robots", "uint32", True), ("stamp_us", "uint64", True),
                      ("vx", "double", True), ("vy", "double", True), ("wz", "double", True),
                      ("ttl_s", "double", False), ("flags", "uint32", False)],
}
EVENT_KINDS = ("allowed", "released", "waiting", "arrived", "fault", "contact", "start", "stop")
"""What `ExecutorEvent.kind` says."""


def _file() -> descriptor_pb2.FileDescriptorProto:
    f = descriptor_pb2.FileDescriptorProto(name="sigma/fleet.proto", package="sigma",
                                           syntax="proto3",
                                           dependency=["google/protobuf/timestamp.proto"])
    for name, fields in MESSAGES.items():
        m = f.message_type.add(name=name)
        for number, (field, kind, repeated) in enumerate(fields, start=1):
            d = m.field.add(name=field, number=number, json_name=_camel(field),
                            label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
            if kind in _SCALARS:
                d.type = _SCALARS[kind]
            else:
                d.type, d.type_name = _F.TYPE_MESSAGE, "." + kind
    return f


def _camel(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(part.title() for part in rest)


@cache
def descriptor_set() -> bytes:
    """The schema data of every `sigma.*` channel: a FileDescriptorSet (its dependency first)."""
    fds = descriptor_pb2.FileDescriptorSet()
    timestamp_pb2.DESCRIPTOR.CopyToProto(fds.file.add())
    fds.file.append(_file())
    return fds.SerializeToString()


@cache
def _pool() -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set()).file:
        pool.Add(f)
    return pool


@cache
def message_class(name: str):
    """The protobuf class of `sigma.<name>` (name with or without the package)."""
    full = name if name.startswith("sigma.") else f"sigma.{name}"
    return message_factory.GetMessageClass(_pool().FindMessageTypeByName(full))
