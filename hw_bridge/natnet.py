"""The NatNet wire protocol (OptiTrack Motive's streaming), as far as a fleet needs it: the
command channel's connect / server-info / keep-alive / request messages, and the frame of
mocap data with its rigid bodies and timestamps, for bitstreams 3.0, 3.1, 4.0 and 4.1+.

Every message is `u16 message id, u16 payload size, payload`, little-endian. A frame of data
(message 7) is a sequence of sections, each `i32 count` (+ `i32 byte count` from 4.1 on, which
lets a reader skip a section without parsing it) followed by its items:

    frame number | marker sets | legacy markers | rigid bodies | skeletons | assets (4.1+)
    | labeled markers | force plates | devices | suffix (timecode, timestamps, flags)

A rigid body (3.0+) is `i32 id, f32 x y z, f32 qx qy qz qw, f32 mean marker error, i16 flags`
(bit 0: tracking valid); positions in metres in Motive's frame (Y up). A body is valid only if
its flag says so, its numbers are finite and its quaternion is of unit length. Before 3.0 rigid
bodies carried their markers inline; those bitstreams are not supported.

`build_*` functions make messages (for the emulator and the tests); `parse_*` functions read
them and raise `NatNetError` naming what is wrong and where, never anything else, whatever the
bytes. The 4.0 suffix carries the precision timestamp as the NatNet SDK's Python sample client
reads it (from major version 4 on).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"

SUPPORTED_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1))
MAX_PAYLOAD = 65535 - 4
MAX_ITEMS = 10_000
"""More items than this in one section is a corrupt count, not a scene."""
UNIT_TOLERANCE = 0.01
"""How far a rigid body's quaternion may be from unit length (Motive's are unit to float32
precision): an all-zero, a non-unit or a NaN one is no orientation, so no pose."""

_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_RIGID_BODY = struct.Struct("<i3f4ffh")  # 38 bytes
_LABELED_MARKER = struct.Struct("<i3ffhf")  # 26 bytes
_SUFFIX_3 = struct.Struct("<iidqqq")
_PRECISION = struct.Struct("<ii")
_FLAGS = struct.Struct("<h")
_RB_DTYPE = np.dtype([("id", "<i4"), ("pos", "<f4", 3), ("rot", "<f4", 4), ("error", "<f4"),
                      ("flags", "<i2")])
assert _RB_DTYPE.itemsize == _RIGID_BODY.size
_LM_DTYPE = np.dtype([("id", "<i4"), ("pos", "<f4", 3), ("size", "<f4"), ("params", "<i2"),
                      ("residual", "<f4")])
assert _LM_DTYPE.itemsize == _LABELED_MARKER.size


class NatNetError(ValueError):
    """A message that is not what the protocol says: truncated, wrong size, bad count."""


def check_version(version: tuple[int, int]) -> tuple[int, int]:
    major, minor = int(version[0]), int(version[1])
    if major < 3:
        raise NatNetError(f"NatNet {major}.{minor}: bitstreams before 3.0 are not supported")
    return major, minor


def _has_byte_counts(version: tuple[int, int]) -> bool:
    return version >= (4, 1)


# --------------------------------------------------------------------------------------------
# Data


@dataclass(frozen=True)
class RigidBodies:
    """The rigid bodies of one frame, as columns (Motive's frame: Y up, metres)."""

    ids: np.ndarray
    """(m,) int32 rigid-body ids (streaming ids set in Motive)"""
    position: np.ndarray
    """(m, 3) float64"""
    quaternion: np.ndarray
    """(m, 4) float64, (qx, qy, qz, qw)"""
    mean_error: np.ndarray
    """(m,) float64 mean marker error, metres"""
    tracking_valid: np.ndarray
    """(m,) bool: flagged tracked by the server, and a pose (finite, a unit quaternion)"""
    no_pose: np.ndarray | None = None
    """(m,) bool, parsed frames only: flagged tracked, but its numbers are no pose (NaN, a
    quaternion that is not a rotation)."""

    @staticmethod
    def empty() -> RigidBodies:
        return RigidBodies(np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros((0, 4)),
                           np.zeros(0), np.zeros(0, bool))


@dataclass(frozen=True)
class MocapFrame:
    frame_number: int
    rigid_bodies: RigidBodies
    timestamp: float
    """Seconds since Motive started streaming (the suffix's double)."""
    timecode: int = 0
    timecode_sub: int = 0
    stamp_camera_mid_exposure: int = 0
    """High-resolution clock ticks (3.0+); see ServerInfo.clock_frequency."""
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_timestamp_secs: int = 0
    precision_timestamp_frac_secs: int = 0
    is_recording: bool = False
    tracked_models_changed: bool = False
    labeled_markers: int = 0
    marker_sets: int = 0


@dataclass(frozen=True)
class ServerInfo:
    application: str
    server_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency: int = 0
    """High-resolution clock ticks per second (0 if the server did not say)."""
    data_port: int = DATA_PORT
    multicast: bool = True
    multicast_group: str = MULTICAST_GROUP


@dataclass(frozen=True)
class Message:
    message_id: int
    payload: bytes = field(repr=False)


# --------------------------------------------------------------------------------------------
# Building (the server's side: the emulator, and the tests)


def build_message(message_id: int, payload: bytes = b"") -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise NatNetError(f"payload of {len(payload)} bytes exceeds the protocol's "
                          f"{MAX_PAYLOAD}")
    return _HEADER.pack(message_id, len(payload)) + payload


def build_connect(version: tuple[int, int] = (4, 1)) -> bytes:
    """The client's NAT_CONNECT: "Ping", padding, and the bitstream version it asks for."""
    body = bytearray(270)
    body[0:4] = b"Ping"
    body[265:269] = bytes((version[0], version[1], 0, 0))
    return build_message(NAT_CONNECT, bytes(body) + b"\0")


def build_request(command: str) -> bytes:
    return build_message(NAT_REQUEST, command.encode() + b"\0")


def build_keepalive() -> bytes:
    return build_message(NAT_KEEPALIVE)


def build_response(text: str | None = None, code: int = 0) -> bytes:
    """NAT_RESPONSE: a string, or a 4-byte result code."""
    payload = text.encode() + b"\0" if text is not None else _I32.pack(code)
    return build_message(NAT_RESPONSE, payload)


def build_server_info(info: ServerInfo) -> bytes:
    name = info.application.encode()[:255].ljust(256, b"\0")
    group = bytes(int(x) for x in info.multicast_group.split("."))
    payload = (name + bytes(info.server_version) + bytes(info.natnet_version)
               + struct.pack("<QHB4s", info.clock_frequency, info.data_port,
                             int(info.multicast), group))
    return build_message(NAT_SERVERINFO, payload)


def _section(count: int, body: bytes, version: tuple[int, int]) -> bytes:
    head = _I32.pack(count)
    if _has_byte_counts(version):
        head += _I32.pack(len(body))
    return head + body


def build_frame(version: tuple[int, int], frame_number: int, bodies: RigidBodies,
                timestamp: float, *, marker_sets: dict[str, np.ndarray] | None = None,
                labeled_markers: np.ndarray | None = None, clock_ticks: int = 0,
                transmit_ticks: int = 0, timecode: int = 0) -> bytes:
    """A NAT_FRAMEOFDATA message. `marker_sets` maps a model name to its (k, 3) markers;
    `labeled_markers` is (k, 3) positions (ids 1..k)."""
    version = check_version(version)
    out = [_I32.pack(frame_number)]
    sets = marker_sets or {}
    body = b"".join(name.encode() + b"\0" + _I32.pack(len(m))
                    + np.asarray(m, "<f4").reshape(-1, 3).tobytes() for name, m in sets.items())
    out.append(_section(len(sets), body, version))
    out.append(_section(0, b"", version))  # legacy "other" markers
    rb = np.zeros(len(bodies.ids), _RB_DTYPE)
    rb["id"], rb["pos"], rb["rot"] = bodies.ids, bodies.position, bodies.quaternion
    rb["error"], rb["flags"] = bodies.mean_error, bodies.tracking_valid.astype(np.int16)
    out.append(_section(len(rb), rb.tobytes(), version))
    out.append(_section(0, b"", version))  # skeletons
    if version >= (4, 1):
        out.append(_section(0, b"", version))  # assets
    lm_pos = np.zeros((0, 3)) if labeled_markers is None else np.asarray(labeled_markers)
    lm = np.zeros(len(lm_pos), _LM_DTYPE)
    lm["id"], lm["pos"] = np.arange(1, len(lm) + 1), lm_pos
    lm["size"], lm["residual"] = 0.014, 0.0001
    out.append(_section(len(lm), lm.tobytes(), version))
    out.append(_section(0, b"", version))  # force plates
    out.append(_section(0, b"", version))  # devices
    out.append(_SUFFIX_3.pack(timecode, 0, timestamp, clock_ticks, clock_ticks, transmit_ticks))
    if version[0] >= 4:
        secs = int(timestamp)
        out.append(_PRECISION.pack(secs, int((timestamp - secs) * 2**31)))
    out.append(_FLAGS.pack(0))
    return build_message(NAT_FRAMEOFDATA, b"".join(out))


# --------------------------------------------------------------------------------------------
# Parsing (the client's side)


def split_message(data: bytes) -> Message:
    """Header check: the payload size must match the datagram."""
    if len(data) < _HEADER.size:
        raise NatNetError(f"datagram of {len(data)} bytes is shorter than the 4-byte header")
    message_id, size = _HEADER.unpack_from(data)
    if size != len(data) - _HEADER.size:
        raise NatNetError(f"message {message_id}: header says {size} payload bytes, datagram "
                          f"has {len(data) - _HEADER.size}")
    return Message(message_id, bytes(data[_HEADER.size:]))


class _Reader:
    def __init__(self, data: bytes) -> None:
        self.data = memoryview(data)
        self.offset = 0

    def need(self, n: int, what: str) -> None:
        if n < 0 or self.offset + n > len(self.data):
            raise NatNetError(f"truncated at byte {self.offset}: {what} needs {n} bytes, "
                              f"{len(self.data) - self.offset} left")

    def unpack(self, s: struct.Struct, what: str) -> tuple:
        self.need(s.size, what)
        values = s.unpack_from(self.data, self.offset)
        self.offset += s.size
        return values

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def count(self, what: str) -> int:
        n = self.i32(f"{what} count")
        if not 0 <= n <= MAX_ITEMS:
            raise NatNetError(f"{what} count {n} at byte {self.offset - 4} is not plausible")
        return n

    def skip(self, n: int, what: str) -> None:
        self.need(n, what)
        self.offset += n

    def cstring(self, what: str, limit: int = 256) -> str:
        end = bytes(self.data[self.offset:self.offset + limit]).find(b"\0")
        if end < 0:
            raise NatNetError(f"{what} at byte {self.offset}: no terminating NUL within "
                              f"{limit} bytes")
        text = bytes(self.data[self.offset:self.offset + end]).decode("utf-8", "replace")
        self.offset += end + 1
        return text


def _section_start(r: _Reader, what: str, version: tuple[int, int]) -> tuple[int, int]:
    """(count, byte count or -1) of a section."""
    n = r.count(what)
    size = -1
    if _has_byte_counts(version):
        size = r.i32(f"{what} byte count")
        r.need(size, f"{what} ({n} items)")
    return n, size


def _skip_section(r: _Reader, what: str, version: tuple[int, int],
                  skip_item: Callable[[_Reader], None]) -> int:
    """Skip a section whose items the client does not use: by its byte count from 4.1 on,
    item by item before. Returns the item count."""
    n, size = _section_start(r, what, version)
    if size >= 0:
        r.skip(size, what)
    else:
        for _ in range(n):
            skip_item(r)
    return n


def _skip_marker_set(r: _Reader) -> None:
    r.cstring("marker set name")
    r.skip(12 * r.count("marker set markers"), "marker set markers")


def _skip_skeleton(r: _Reader) -> None:
    r.i32("skeleton id")
    r.skip(_RIGID_BODY.size * r.count("skeleton rigid bodies"), "skeleton rigid bodies")


def _skip_device(what: str) -> Callable[[_Reader], None]:
    """A force plate or a device: id, channels, each with its frames of f32."""
    def skip(r: _Reader) -> None:
        r.i32(f"{what} id")
        for _ in range(r.count(f"{what} channels")):
            r.skip(4 * r.count(f"{what} channel frames"), f"{what} channel frames")
    return skip


def parse_frame(payload: bytes, version: tuple[int, int]) -> MocapFrame:
    """A NAT_FRAMEOFDATA payload (after the 4-byte header) of the given bitstream version."""
    version = check_version(version)
    r = _Reader(payload)
    frame_number = r.i32("frame number")

    marker_sets = _skip_section(r, "marker sets", version, _skip_marker_set)

    n, size = _section_start(r, "legacy markers", version)
    r.skip(12 * n if size < 0 else size, "legacy markers")

    n, size = _section_start(r, "rigid bodies", version)
    if size >= 0 and size != n * _RIGID_BODY.size:
        raise NatNetError(f"rigid bodies: byte count {size} does not fit {n} bodies of "
                          f"{_RIGID_BODY.size} bytes")
    r.need(n * _RIGID_BODY.size, f"{n} rigid bodies")
    rb = np.frombuffer(r.data, _RB_DTYPE, count=n, offset=r.offset)
    r.offset += n * _RIGID_BODY.size

    _skip_section(r, "skeletons", version, _skip_skeleton)

    if version >= (4, 1):
        n, size = _section_start(r, "assets", version)
        r.skip(size, "assets")

    n, size = _section_start(r, "labeled markers", version)
    if size >= 0 and size != n * _LABELED_MARKER.size:
        raise NatNetError(f"labeled markers: byte count {size} does not fit {n} markers")
    r.skip(n * _LABELED_MARKER.size, "labeled markers")
    labeled = n

    for what in ("force plates", "devices"):
        _skip_section(r, what, version, _skip_device(what))

    timecode, timecode_sub, timestamp, mid, received, transmit = r.unpack(_SUFFIX_3, "suffix")
    secs = frac = 0
    if version[0] >= 4:
        secs, frac = r.unpack(_PRECISION, "precision timestamp")
    (flags,) = r.unpack(_FLAGS, "frame flags")
    if r.offset != len(r.data):
        raise NatNetError(f"{len(r.data) - r.offset} bytes left over after the frame suffix "
                          f"(wrong NatNet version? parsed as {version[0]}.{version[1]})")
    if not np.isfinite(timestamp):
        raise NatNetError(f"frame {frame_number}: timestamp is {timestamp}")
    with np.errstate(invalid="ignore"):  # signalling NaNs in a corrupt frame
        pos, rot = rb["pos"].astype(np.float64), rb["rot"].astype(np.float64)
        err = rb["error"].astype(np.float64)
    # A body whose pose is not finite numbers, or whose quaternion is not a rotation (all zero,
    # not of unit length), is not tracked, whatever its flag says.
    with np.errstate(invalid="ignore", over="ignore"):
        unit = np.abs(np.linalg.norm(rot, axis=1) - 1.0) <= UNIT_TOLERANCE
    flagged = (rb["flags"] & 1).astype(bool)
    pose = np.isfinite(pos).all(1) & unit
    bodies = RigidBodies(rb["id"].copy(), pos, rot, err, flagged & pose, flagged & ~pose)
    return MocapFrame(frame_number, bodies, float(timestamp), timecode, timecode_sub, mid,
                      received, transmit, secs, frac, bool(flags & 1), bool(flags & 2),
                      labeled, marker_sets)


def parse_server_info(payload: bytes) -> ServerInfo:
    r = _Reader(payload)
    r.need(264, "server info")
    name = bytes(r.data[:256]).split(b"\0", 1)[0].decode("utf-8", "replace")
    server = tuple(r.data[256:260])
    natnet = tuple(r.data[260:264])
    r.offset = 264
    if len(payload) >= 264 + 15:
        freq, port, multicast, group = struct.unpack_from("<QHB4s", payload, 264)
        return ServerInfo(name, server, natnet, freq, port, bool(multicast),
                          ".".join(str(b) for b in group))
    return ServerInfo(name, server, natnet)


def parse_connect(payload: bytes) -> tuple[int, int]:
    """The bitstream version a NAT_CONNECT asks for ((0, 0): the server's own)."""
    if len(payload) < 269:
        return (0, 0)
    return (payload[265], payload[266])


def parse_request(payload: bytes) -> str:
    return bytes(payload).split(b"\0", 1)[0].decode("utf-8", "replace")
