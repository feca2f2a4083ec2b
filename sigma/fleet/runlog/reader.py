"""Reading a run log back: every message the review needs (plan, map, poses, executor events,
log lines) and the metadata, from protobuf logs and the JSON logs written before December 2026.
A truncated or damaged log (a killed run, a bad disk) is read as far as it goes, and
`RunLog.problem` says what stopped it; nothing is unpickled, and a chunk may not claim more
than `MAX_CHUNK_BYTES`.
"""

from __future__ import annotations

import base64
import io
import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError
from mcap.exceptions import EndOfFile, McapError
from mcap.stream_reader import StreamReader

from .channels import EVENTS, LOG, MAP, PLAN, TF, TOPICS


@dataclass
class RunLog:
    plan: dict | None = None
    grid: np.ndarray | None = None
    states: list[tuple[float, list[dict]]] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    logs: list[dict] = field(default_factory=list)
    metadata: dict[str, dict] = field(default_factory=dict)
    messages: int = 0
    complete: bool = True
    problem: str = ""
    epoch_states: bool = False
    """The poses and log lines carry wall-clock stamps (protobuf logs, since December 2026),
    not the run's clock."""


def read_log(path: str | Path) -> RunLog:
    """Every message of a run log; a truncated file yields what came before the cut."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such run log")
    log = RunLog()
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, _Channel] = {}
    with open(path, "rb") as f:
        try:
            # Chunks come to _decompress, which bounds them (mcap's own reader allocates what
            # a chunk claims).
            _records(log, StreamReader(f, skip_magic=False, emit_chunks=True,
                                       record_size_limit=MAX_CHUNK_BYTES).records,
                     schemas, channels)
        except (McapError, EOFError, ValueError, KeyError, TypeError, IndexError,
                AttributeError, struct.error, zstandard.ZstdError) as exc:
            # a damaged or foreign log: what came before is kept, the problem is named
            log.complete = False
            log.problem = f"{type(exc).__name__}: {exc}"
    if log.complete and "summary" not in log.metadata:
        log.complete = False
        log.problem = "no summary record: the run did not finish writing its log"
    if log.epoch_states:  # wall-clock stamps: back to the run's clock
        raw = log.metadata.get("run", {}).get("start_time_ns", "0")
        try:
            start = int(raw) * 1e-9
        except ValueError:
            start = 0.0
            log.complete = False
            log.problem = f"run metadata: start_time_ns = {raw!r} is not an integer"
        log.states = [(t - start, robots) for t, robots in log.states]
        for entry in log.logs:
            entry["t"] -= start
    return log


def _records(log: RunLog, records, schemas: dict, channels: dict) -> None:
    """Take schemas, channels, metadata and messages, chunks opened on the way."""
    for record in records:
        kind = type(record).__name__
        if kind == "Schema":
            schemas[record.id] = (record.name, record.encoding, bytes(record.data))
        elif kind == "Channel":
            name, encoding, data = schemas.get(record.schema_id, ("", "", b""))
            channels[record.id] = _Channel(record.topic, record.message_encoding, name,
                                           encoding, data)
        elif kind == "Metadata":
            log.metadata[record.name] = dict(record.metadata)
        elif kind == "Message":
            channel = channels.get(record.channel_id)
            if channel is None:
                raise ValueError(f"a message on channel {record.channel_id}, which the log "
                                 f"never declared")
            _take(log, channel, record)
        elif kind == "Chunk":
            buffer = io.BytesIO(_decompress(record))
            try:
                _records(log, StreamReader(buffer, skip_magic=True,
                                           record_size_limit=MAX_CHUNK_BYTES).records,
                         schemas, channels)
            except EndOfFile:  # a chunk ends without a footer: fine where its bytes end
                if buffer.tell() != len(buffer.getbuffer()):
                    raise


MAX_CHUNK_BYTES = 256 * 2**20
"""The largest uncompressed chunk a log may claim (the recorder writes chunks of about a MB):
a damaged or hostile header must not make the review allocate a terabyte."""


def _decompress(chunk) -> bytes:
    """A chunk's records; a chunk that does not decompress, or claims more than
    `MAX_CHUNK_BYTES`, is a ValueError (a damaged log)."""
    if chunk.uncompressed_size > MAX_CHUNK_BYTES:
        raise ValueError(f"a chunk claims {chunk.uncompressed_size} bytes uncompressed, more "
                         f"than a run log's chunk may ({MAX_CHUNK_BYTES})")
    if chunk.compression == "zstd":
        try:
            return zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"corrupt zstd chunk ({exc})") from None
    if chunk.compression == "lz4":
        import lz4.frame

        try:
            data = lz4.frame.LZ4FrameDecompressor().decompress(
                chunk.data, max_length=chunk.uncompressed_size)
        except RuntimeError as exc:
            raise ValueError(f"corrupt lz4 chunk ({exc})") from None
        if len(data) != chunk.uncompressed_size:
            raise ValueError("an lz4 chunk does not hold the size it claims")
        return data
    if chunk.compression:
        raise ValueError(f"chunk compression {chunk.compression!r} is not zstd, lz4 or none")
    return chunk.data


def _take(log: RunLog, channel: _Channel, record) -> None:
    if channel.encoding == "protobuf":
        _take_protobuf(log, channel, record.data)
    elif channel.encoding == "json":
        _take_json(log, channel.topic, json.loads(record.data))
    else:
        raise ValueError(f"channel {channel.topic}: message encoding {channel.encoding!r} is "
                         f"neither protobuf nor json")
    log.messages += 1


def _take_json(log: RunLog, topic: str, msg: dict) -> None:
    """A message of the logs written before December 2026 (JSON, times from 0)."""
    if topic == PLAN:
        log.plan = msg
    elif topic == MAP:
        raw = np.frombuffer(base64.b64decode(msg["data"]), dtype=np.uint8)
        w = msg["column_count"]
        log.grid = (raw.reshape(-1, w)[::-1] > 0).astype(np.uint8)
    elif topic == TF:
        # The poses, at the log's full rate: one record per robot.
        t = msg["transforms"][0]["timestamp"] if msg["transforms"] else {"sec": 0, "nsec": 0}
        robots = []
        for tr in msg["transforms"]:
            q = tr["rotation"]
            robots.append({"x": tr["translation"]["x"], "y": tr["translation"]["y"],
                           "yaw": 2.0 * np.arctan2(q["z"], q["w"])})
        log.states.append((t["sec"] + t["nsec"] * 1e-9, robots))
    elif topic == EVENTS:
        # One message per control tick; logs of an older version held one event each.
        log.events.extend(msg["events"] if "events" in msg else [msg])
    elif topic == LOG:
        log.logs.append(msg)


READ = (PLAN, MAP, TF, EVENTS, LOG)
"""The channels the reader decodes (each must have its type of `channels.TOPICS`)."""


def _take_protobuf(log: RunLog, channel: _Channel, data: bytes) -> None:
    topic = channel.topic
    log.epoch_states = True  # a protobuf log: wall-clock stamps
    if topic not in READ:
        return  # decoded only where the review needs it
    if channel.schema != TOPICS[topic]:
        raise ValueError(f"channel {topic}: schema {channel.schema!r}, expected "
                         f"{TOPICS[topic]!r}")
    try:
        msg = channel.message_class().FromString(data)
    except DecodeError as exc:
        raise ValueError(f"{topic}: a message does not decode as {channel.schema} "
                         f"({exc})") from None
    if topic == PLAN:
        log.plan = {"cell_size": msg.cell_size, "height": msg.height, "width": msg.width,
                    "planner": msg.planner, "grid_success": msg.grid_success,
                    "makespan_steps": msg.makespan_steps,
                    "paths": [np.column_stack((p.rows, p.cols)).tolist() for p in msg.paths]}
    elif topic == MAP:
        raw = np.frombuffer(msg.data, dtype=np.uint8)
        log.grid = (raw.reshape(-1, msg.column_count)[::-1] > 0).astype(np.uint8)
    elif topic == TF:
        if not msg.transforms:
            return
        stamp = msg.transforms[0].timestamp
        robots = [{"x": tr.translation.x, "y": tr.translation.y,
                   "yaw": 2.0 * math.atan2(tr.rotation.z, tr.rotation.w)}
                  for tr in msg.transforms]
        log.states.append(((stamp.seconds * 1_000_000_000 + stamp.nanos) * 1e-9, robots))
    elif topic == EVENTS:
        log.events.extend({"t": e.t, "kind": e.kind, "robot": e.robot, "visit": e.visit,
                           "row": e.row, "col": e.col, "other": e.other, "detail": e.detail}
                          for e in msg.events)
    elif topic == LOG:
        log.logs.append({"t": _stamp_s(msg.timestamp), "level": int(msg.level),
                         "message": msg.message, "name": msg.name})


def _stamp_s(stamp) -> float:
    return stamp.seconds + stamp.nanos * 1e-9


@dataclass
class _Channel:
    topic: str
    encoding: str
    schema: str
    schema_encoding: str
    schema_data: bytes
    _cls: type | None = None

    def message_class(self):
        """The channel's message type, from the schema the log itself carries."""
        if self._cls is None:
            if self.schema_encoding != "protobuf":
                raise ValueError(f"channel {self.topic}: protobuf messages with a "
                                 f"{self.schema_encoding!r} schema")
            try:
                fds = descriptor_pb2.FileDescriptorSet.FromString(self.schema_data)
                pool = descriptor_pool.DescriptorPool()
                for f in fds.file:
                    pool.Add(f)
                self._cls = message_factory.GetMessageClass(
                    pool.FindMessageTypeByName(self.schema))
            except (DecodeError, TypeError, KeyError) as exc:
                raise ValueError(f"channel {self.topic}: its schema {self.schema!r} does not "
                                 f"load ({exc})") from None
        return self._cls
