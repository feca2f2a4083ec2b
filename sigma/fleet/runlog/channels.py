"""The run log's channels, in one place: every topic, its message type, which are written once
(static) and which a live viewer that subscribes late is sent again; how a channel is made in a
logging context. The recorder writes them, the live view serves them, the review reads them,
the layout shows them and the hardware bridge fills two of them: all by these names.
"""

from __future__ import annotations

from foxglove import Channel, Schema
from foxglove import messages as fm

from . import schema

PROFILE = "sigma-fleet"
"""The MCAP profile: Foxglove's well-known types plus `sigma.*`, protobuf, epoch log times."""

TF = "/tf"
MAP = "/map"
SCENE = "/scene"
"""Walls; every robot's goal and planned path."""
MARKERS = "/robots/markers"
"""The robots: chassis, wheels, number (each in its own frame, moved by /tf)."""
GRANTED = "/robots/granted"
"""The cells the executor has granted each robot."""
ALERTS = "/robots/alerts"
"""Robots the safety layer has stopped."""
LOG = "/log"
PLAN = "/plan"
STATE = "/robots/state"
EVENTS = "/executor/events"
MOCAP = "/bridge/mocap"
"""A motion-capture frame as the hardware bridge received it."""
COMMANDS = "/bridge/commands"
"""The twists the hardware bridge sent on the command link."""

TOPICS: dict[str, str] = {
    TF: "foxglove.FrameTransforms",
    MAP: "foxglove.Grid",
    SCENE: "foxglove.SceneUpdate",
    MARKERS: "foxglove.SceneUpdate",
    GRANTED: "foxglove.SceneUpdate",
    ALERTS: "foxglove.SceneUpdate",
    LOG: "foxglove.Log",
    PLAN: "sigma.Plan",
    STATE: "sigma.RobotStates",
    EVENTS: "sigma.ExecutorEvents",
    MOCAP: "sigma.MocapFrame",
    COMMANDS: "sigma.RobotCommands",
}
"""Every channel a run log may hold, with its message type."""
STATIC = (MAP, SCENE, MARKERS, PLAN)
"""Written once at the start; sent again to a live viewer that subscribes later."""
LATCHED = (GRANTED, ALERTS)
"""Changed now and then, per robot: a live viewer that subscribes later is sent each robot's
latest."""
BRIDGE = (MOCAP, COMMANDS)
"""The hardware bridge's traffic (`Backend.traffic`)."""
LIVE_TOPICS = tuple(t for t in TOPICS if t not in BRIDGE)
"""What a live view declares before a viewer can connect (`LiveView`); the bridge's channels
are declared when a hardware run first writes them."""
SCENE_TOPICS = (SCENE, MARKERS, GRANTED, ALERTS)
"""The scene updates the layout's 3D panel shows."""


def frame_names(n: int) -> list[str]:
    """The robots' frame ids: robot_00 .. robot_NN, zero-padded to one width."""
    width = max(2, len(str(max(n - 1, 0))))
    return [f"robot_{i:0{width}d}" for i in range(n)]


def make_channel(topic: str, context) -> Channel:
    """A protobuf channel of `topic`'s type in a logging context (the file's, or a live
    view's)."""
    if topic not in TOPICS:
        raise KeyError(f"{topic!r} is not a channel of the run log ({', '.join(TOPICS)})")
    return Channel(topic, message_encoding="protobuf", schema=channel_schema(TOPICS[topic]),
                   context=context)


def channel_schema(name: str) -> Schema:
    """The schema record of message type `name` (foxglove.* from the SDK, sigma.* ours)."""
    if name.startswith("foxglove."):
        return getattr(fm, name.removeprefix("foxglove.")).get_schema()
    return Schema(name=name, encoding="protobuf", data=schema.descriptor_set())
