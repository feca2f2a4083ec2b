"""Reading a run log back: every message the review needs (plan, map, poses, executor events,
log lines) and the metadata, from protobuf logs and the JSON logs written before December 2026.
A truncated or damaged log (a killed run, a bad disk) is read as far as it goes, and
`RunLog.problem` says what stopped it; content that does not fit the run's plan (an event for a
robot the plan does not have, pose frames of another fleet size) is skipped and said in
`RunLog.warnings`. Nothing is unpickled.

The work is bounded whatever the file holds (a hostile log is refused, not obeyed): a record or
chunk may not claim more than `MAX_CHUNK_BYTES`; the whole log may not decompress to more than
`MAX_LOG_BYTES`, nor to more than `EXPANSION` times its size on disk (beyond one chunk's
worth); it may hold at most `MAX_RECORDS` records, and one per byte on disk (beyond
`RECORD_ALLOWANCE`); at most `MAX_CHANNELS` channels and schemas; JSON nests at most
`MAX_JSON_DEPTH` deep, checked before it is decoded. Chunks are decompressed as a stream, so
memory is bounded by the largest message the review decodes, not by what a chunk claims.
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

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
    warnings: list[str] = field(default_factory=list)
    """Content the reader skipped because it does not fit the run (events naming robots the
    plan does not have, pose frames of another fleet size), one line each."""
    limited: bool = False
    """The reading stopped at one of the reader's limits (`LogLimitError`: a bomb, or a log
    bigger than allowed), not at the end of the file or its damage."""


MAX_CHUNK_BYTES = 64 * 2**20
"""The most one record may hold on disk, and one chunk claim uncompressed (the recorder writes
chunks of 256 KiB; a message larger than that, a big map or plan, gets a chunk of its own)."""
MAX_LOG_BYTES = 2**30
"""The most a whole log may decompress to (a 128-robot run of 10 simulated minutes is about
300 MB uncompressed); `read_log(max_bytes=)` and the review's `--max-log-mb` take more."""
EXPANSION = 1000
"""A log may decompress to at most this many times its size on disk, beyond `MAX_CHUNK_BYTES`
(run logs compress about 3 x; a map of an empty room, the most compressible message, fits in
the allowance): a few KB of a compressed run of zeros must not cost a GB of work."""
MAX_RECORDS = 20_000_000
"""Records a log may hold (a run writes about 30 a simulated second, whatever its size)."""
RECORD_ALLOWANCE = 100_000
"""Records a log may hold beyond one per byte of its file (a compressed record of a real run
takes 20 bytes or more)."""
MAX_CHANNELS = 1024
"""Channels, and schemas, a log may declare (a run declares about 14)."""
MAX_JSON_DEPTH = 32
"""How deep a JSON message or metadata value may nest (the JSON logs nest 6 deep)."""

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_METADATA = 0x0C
_SKIP_PIECE = 2**20
"""Bytes read at a time where a message is skipped (a channel the review does not decode)."""


class LogLimitError(ValueError):
    """A log past one of the reader's limits (a bomb, or a log bigger than it may be)."""


def read_log(path: str | Path, max_bytes: int = MAX_LOG_BYTES) -> RunLog:
    """Every message of a run log; a truncated or damaged file yields what came before the
    damage (`RunLog.problem` says what), a log past the limits what came before the limit."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such run log")
    log = RunLog()
    with open(path, "rb") as f:
        reader = _Reader(log, os.fstat(f.fileno()).st_size, max_bytes)
        try:
            reader.read_file(f)
        except (ValueError, KeyError, TypeError, IndexError, AttributeError, EOFError,
                struct.error, zstandard.ZstdError) as exc:
            # a damaged or foreign log: what came before is kept, the problem is named
            log.complete = False
            log.limited = isinstance(exc, LogLimitError)
            log.problem = str(exc) if isinstance(exc, ValueError) and str(exc) else \
                f"{type(exc).__name__}: {exc}"
    if log.complete and "summary" not in log.metadata:
        log.complete = False
        log.problem = "no summary record: the run did not finish writing its log"
    if log.epoch_states:  # wall-clock stamps: back to the run's clock
        raw = log.metadata.get("run", {}).get("start_time_ns", "0")
        try:
            start = int(raw) * 1e-9
        except ValueError:
            start = 0.0
            _fail(log, f"run metadata: start_time_ns = {raw[:40]!r} is not an integer")
        log.states = [(t - start, robots) for t, robots in log.states]
        for entry in log.logs:
            entry["t"] -= start
    _check_content(log)
    return log


def _fail(log: RunLog, problem: str) -> None:
    """The log is incomplete or damaged: the first problem found is the one said."""
    if log.complete:
        log.complete = False
        log.problem = problem


# -- the file's records -------------------------------------------------------------------


@dataclass
class _Channel:
    topic: str
    encoding: str
    schema: str
    schema_encoding: str
    schema_data: bytes
    _cls: type | None = None

    def message_class(self, cache: dict) -> type:
        """The channel's message type, from the schema the log itself carries (built once
        per distinct schema: `cache`)."""
        if self._cls is None:
            if self.schema_encoding != "protobuf":
                raise ValueError(f"channel {self.topic}: protobuf messages with a "
                                 f"{self.schema_encoding!r} schema")
            key = (self.schema, self.schema_data)
            if key not in cache:
                try:
                    fds = descriptor_pb2.FileDescriptorSet.FromString(self.schema_data)
                    pool = descriptor_pool.DescriptorPool()
                    for f in fds.file:
                        pool.Add(f)
                    cache[key] = message_factory.GetMessageClass(
                        pool.FindMessageTypeByName(self.schema))
                except (DecodeError, TypeError, KeyError) as exc:
                    raise ValueError(f"channel {self.topic}: its schema {self.schema!r} does "
                                     f"not load ({exc})") from None
            self._cls = cache[key]
        return self._cls


class _Reader:
    """One log's records into a `RunLog`, every limit counted as it goes."""

    def __init__(self, log: RunLog, file_bytes: int, max_bytes: int) -> None:
        self.log = log
        self.file_bytes = file_bytes
        self.byte_limit = min(max_bytes, MAX_CHUNK_BYTES + EXPANSION * file_bytes)
        self.record_limit = min(MAX_RECORDS, RECORD_ALLOWANCE + file_bytes)
        self.decompressed = 0
        self.records = 0
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, _Channel] = {}
        self.classes: dict[tuple[str, bytes], type] = {}

    def _count_record(self) -> None:
        self.records += 1
        if self.records > self.record_limit:
            raise LogLimitError(
                f"more than {self.record_limit} records in a file of {self.file_bytes} bytes, "
                f"more than a run log may hold (at most {MAX_RECORDS}, and one per byte on "
                f"disk beyond {RECORD_ALLOWANCE}): a crafted or damaged log")

    def read_file(self, f: BinaryIO) -> None:
        """The file, record by record, up to its footer (or the damage): the data section,
        then the summary section, which repeats the schemas and channels (a file cut there has
        lost its index: incomplete, as a streaming reader sees it)."""
        if f.read(len(MAGIC)) != MAGIC:
            raise ValueError("not an MCAP file (it does not begin with MCAP's magic bytes)")
        while True:
            head = f.read(_HEAD.size)
            if len(head) < _HEAD.size:
                raise ValueError(f"the file ends after {self.records} records, without the "
                                 f"end of its data (a cut log)" if not head else
                                 "the file ends inside a record's header (a cut log)")
            opcode, length = _HEAD.unpack(head)
            if length > MAX_CHUNK_BYTES:
                raise LogLimitError(f"a record claims {length} bytes, more than a run log's "
                                    f"record may ({MAX_CHUNK_BYTES})")
            if length > self.file_bytes - f.tell():
                raise ValueError(f"the file ends inside a record of {length} bytes (a cut log)")
            self._count_record()
            if opcode == _FOOTER:  # the end: the closing magic must follow
                f.seek(length, io.SEEK_CUR)
                if f.read(len(MAGIC)) != MAGIC:
                    raise ValueError("the file ends without MCAP's closing magic bytes (a cut "
                                     "log)")
                return
            if opcode == 0:
                raise ValueError("a record of opcode 0x00 (zeros where a record should be: a "
                                 "damaged file)")
            if opcode in (_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _METADATA):
                self._record(opcode, f.read(length))
            else:  # the header, data end, indexes, statistics, attachments, records of later
                f.seek(length, io.SEEK_CUR)  # versions: not needed

    def _record(self, opcode: int, body: bytes) -> None:
        if opcode == _CHUNK:
            self._chunk(body)
        elif opcode == _METADATA:
            name, pos = _string(body, 0)
            self.log.metadata[name] = _string_map(body, pos)
        else:
            self._chunk_record(opcode, body)

    def _chunk_record(self, opcode: int, body: bytes | memoryview) -> None:
        """A schema, a channel or a message (in a chunk or not)."""
        if opcode == _MESSAGE:
            if len(body) < _MESSAGE_HEAD.size:
                raise ValueError(f"a message record of {len(body)} bytes, shorter than its "
                                 f"header")
            channel = self._channel(_MESSAGE_HEAD.unpack_from(body, 0)[0])
            self._take(channel, bytes(body[_MESSAGE_HEAD.size:]))
        elif opcode == _SCHEMA:
            (sid,) = _U16.unpack_from(body, 0)
            name, pos = _string(body, 2)
            encoding, pos = _string(body, pos)
            data, _ = _bytes(body, pos)
            if sid not in self.schemas and len(self.schemas) >= MAX_CHANNELS:
                raise LogLimitError(f"more than {MAX_CHANNELS} schemas, more than a run log "
                                    f"declares")
            self.schemas[sid] = (name, encoding, data)
        elif opcode == _CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, pos = _string(body, 4)
            encoding, pos = _string(body, pos)
            _string_map(body, pos)
            if cid not in self.channels and len(self.channels) >= MAX_CHANNELS:
                raise LogLimitError(f"more than {MAX_CHANNELS} channels, more than a run log "
                                    f"declares")
            name, schema_encoding, data = self.schemas.get(sid, ("", "", b""))
            self.channels[cid] = _Channel(topic, encoding, name, schema_encoding, data)
        else:
            raise ValueError(f"a chunk holds a record of opcode 0x{opcode:02x}, not a schema, "
                             f"channel or message (a damaged chunk)")

    def _channel(self, cid: int) -> _Channel:
        channel = self.channels.get(cid)
        if channel is None:
            raise ValueError(f"a message on channel {cid}, which the log never declared")
        return channel

    def _chunk(self, body: bytes) -> None:
        """A chunk's records, decompressed as they are read, within the log's byte budget."""
        _, _, size, _ = struct.unpack_from("<QQQI", body, 0)
        compression, pos = _string(body, 28)
        (length,) = _U64.unpack_from(body, pos)
        pos += 8
        if length > len(body) - pos:
            raise ValueError(f"a chunk claims {length} compressed bytes, more than its record "
                             f"holds ({len(body) - pos})")
        if size > MAX_CHUNK_BYTES:
            raise LogLimitError(f"a chunk claims {size} bytes uncompressed, more than a run "
                                f"log's chunk may ({MAX_CHUNK_BYTES})")
        self.decompressed += size
        if self.decompressed > self.byte_limit:
            raise LogLimitError(
                f"the log decompresses to more than {self.byte_limit} bytes (its file has "
                f"{self.file_bytes}): more than a run log may (at most {MAX_LOG_BYTES} bytes "
                f"unless asked for more, and {EXPANSION} x its size on disk beyond "
                f"{MAX_CHUNK_BYTES}): a decompression bomb, or a log bigger than the review "
                f"takes by default")
        stream = _chunk_stream(compression, memoryview(body)[pos:pos + length])
        try:
            self._chunk_records(stream, size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"corrupt zstd chunk ({exc})") from None
        except RuntimeError as exc:  # lz4's
            raise ValueError(f"corrupt {compression} chunk ({exc})") from None

    def _chunk_records(self, stream: BinaryIO, size: int) -> None:
        read = stream.read
        left = size
        while left > 0:
            head = read(_HEAD.size)
            if len(head) < _HEAD.size:
                raise ValueError(f"a chunk holds fewer bytes than it claims ({size})"
                                 if len(head) < left else
                                 "a chunk ends inside a record's header")
            opcode, length = _HEAD.unpack(head)
            left -= _HEAD.size
            if length > left:
                raise ValueError(f"a record in a chunk claims {length} bytes, past the chunk's "
                                 f"end")
            left -= length
            self._count_record()
            if opcode == _MESSAGE and length >= _MESSAGE_HEAD.size:
                # only the messages the review decodes are read into memory
                channel = self._channel(_MESSAGE_HEAD.unpack(read(_MESSAGE_HEAD.size))[0])
                if channel.topic in READ:
                    data = read(length - _MESSAGE_HEAD.size)
                    if len(data) < length - _MESSAGE_HEAD.size:
                        raise ValueError(f"a chunk holds fewer bytes than it claims ({size})")
                    self._take(channel, data)
                else:
                    _skip(stream, length - _MESSAGE_HEAD.size, size)
                    self._count_message(channel)
            elif opcode in (_SCHEMA, _CHANNEL, _MESSAGE):
                body = read(length)
                if len(body) < length:
                    raise ValueError(f"a chunk holds fewer bytes than it claims ({size})")
                self._chunk_record(opcode, body)
            else:
                raise ValueError(f"a chunk holds a record of opcode 0x{opcode:02x}, not a "
                                 f"schema, channel or message (a damaged chunk)")

    def _count_message(self, channel: _Channel) -> None:
        if channel.encoding == "protobuf":
            self.log.epoch_states = True
        self.log.messages += 1

    def _take(self, channel: _Channel, data: bytes) -> None:
        topic = channel.topic
        if channel.encoding == "protobuf":
            self.log.epoch_states = True  # a protobuf log: wall-clock stamps
            if topic in READ:
                _take_protobuf(self.log, channel, channel.message_class(self.classes)
                               if channel.schema == TOPICS[topic] else None, data)
        elif channel.encoding == "json":
            if topic in READ:
                try:
                    _take_json(self.log, topic, _json(data, f"{topic}: a message"))
                except (KeyError, TypeError, IndexError, AttributeError) as exc:
                    raise ValueError(f"{topic}: a JSON message is not a {channel.schema or topic}"
                                     f" ({type(exc).__name__}: {exc})") from None
        else:
            raise ValueError(f"channel {topic}: message encoding {channel.encoding!r} is "
                             f"neither protobuf nor json")
        self.log.messages += 1


def _string(body: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    if n > len(body) - pos:
        raise ValueError(f"a string of {n} bytes runs past its record's end")
    return str(body[pos:pos + n], "utf-8"), pos + n


def _bytes(body: bytes | memoryview, pos: int) -> tuple[bytes, int]:
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    if n > len(body) - pos:
        raise ValueError(f"a field of {n} bytes runs past its record's end")
    return bytes(body[pos:pos + n]), pos + n


def _string_map(body: bytes | memoryview, pos: int) -> dict[str, str]:
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    end = pos + n
    if end > len(body):
        raise ValueError(f"a map of {n} bytes runs past its record's end")
    out = {}
    while pos < end:
        key, pos = _string(body, pos)
        out[key], pos = _string(body, pos)
    return out


class _ViewReader:
    """`read` over an uncompressed chunk's bytes, copying only what is read."""

    def __init__(self, view: memoryview) -> None:
        self.view, self.pos = view, 0

    def read(self, n: int) -> bytes:
        out = bytes(self.view[self.pos:self.pos + n])
        self.pos += len(out)
        return out


def _chunk_stream(compression: str, data: memoryview) -> BinaryIO:
    """A chunk's records as a stream, decompressed as read (never all at once)."""
    if compression == "zstd":
        raw = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
        return io.BufferedReader(raw, buffer_size=2**16)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameFile(io.BytesIO(data), "rb")
    if compression:
        raise ValueError(f"chunk compression {compression!r} is not zstd, lz4 or none")
    return _ViewReader(data)


def _skip(stream: BinaryIO, n: int, size: int) -> None:
    """Read past `n` bytes of a chunk, a piece at a time."""
    while n > 0:
        got = len(stream.read(min(n, _SKIP_PIECE)))
        if got == 0:
            raise ValueError(f"a chunk holds fewer bytes than it claims ({size})")
        n -= got


# -- messages -----------------------------------------------------------------------------


_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)
_OPEN = np.zeros(256, dtype=np.int8)
_OPEN[[ord("["), ord("{")]] = 1
_OPEN[[ord("]"), ord("}")]] = -1


def json_depth(text: bytes | str) -> int:
    """How deep JSON `text` nests (brackets outside strings), without decoding it: linear in C
    (a regex and numpy), so a hostile document is measured before `json` recurses into it."""
    raw = text.encode() if isinstance(text, str) else text
    bare = _JSON_STRING.sub(b"", raw)
    steps = _OPEN[np.frombuffer(bare, dtype=np.uint8)]
    return int(np.cumsum(steps, dtype=np.int64).max(initial=0))


def _json(data: bytes | str, what: str):
    """`json.loads(data)`, refused where it nests more than `MAX_JSON_DEPTH` deep."""
    if len(data) > MAX_JSON_DEPTH:  # shorter, it cannot nest deeper
        depth = json_depth(data)
        if depth > MAX_JSON_DEPTH:
            raise LogLimitError(f"{what} nests {depth} deep, more than a run log's JSON may "
                                f"({MAX_JSON_DEPTH})")
    try:
        return json.loads(data)
    except ValueError as exc:
        raise ValueError(f"{what} is not JSON ({exc})") from None


def _take_json(log: RunLog, topic: str, msg) -> None:
    """A message of the logs written before December 2026 (JSON, times from 0)."""
    if not isinstance(msg, dict):
        raise ValueError(f"{topic}: a JSON message is a {type(msg).__name__}, not an object")
    if topic == PLAN:
        log.plan = msg  # checked once the log is read (`_check_plan`)
    elif topic == MAP:
        raw = np.frombuffer(base64.b64decode(msg["data"]), dtype=np.uint8)
        w = int(msg["column_count"])
        log.grid = (raw.reshape(-1, w)[::-1] > 0).astype(np.uint8)
    elif topic == TF:
        # The poses, at the log's full rate: one record per robot.
        transforms = msg["transforms"]
        t = transforms[0]["timestamp"] if transforms else {"sec": 0, "nsec": 0}
        robots = []
        for tr in transforms:
            q = tr["rotation"]
            robots.append({"x": float(tr["translation"]["x"]),
                           "y": float(tr["translation"]["y"]),
                           "yaw": 2.0 * math.atan2(float(q["z"]), float(q["w"]))})
        log.states.append((float(t["sec"]) + float(t["nsec"]) * 1e-9, robots))
    elif topic == EVENTS:
        # One message per control tick; logs of an older version held one event each.
        events = msg["events"] if "events" in msg else [msg]
        if not isinstance(events, list):
            raise ValueError(f"{topic}: 'events' is a {type(events).__name__}, not a list")
        log.events.extend(events)  # checked once the log is read (`_check_events`)
    elif topic == LOG:
        stamp = msg.get("timestamp", {})
        log.logs.append({"t": float(stamp.get("sec", 0)) + float(stamp.get("nsec", 0)) * 1e-9,
                         "level": int(msg.get("level", 0)), "message": str(msg.get("message", "")),
                         "name": str(msg.get("name", ""))})


READ = (PLAN, MAP, TF, EVENTS, LOG)
"""The channels the reader decodes (each must have its type of `channels.TOPICS`)."""


def _take_protobuf(log: RunLog, channel: _Channel, cls: type | None, data: bytes) -> None:
    topic = channel.topic
    if cls is None:
        raise ValueError(f"channel {topic}: schema {channel.schema!r}, expected "
                         f"{TOPICS[topic]!r}")
    try:
        msg = cls.FromString(data)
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


# -- what the log holds, against the run's plan ---------------------------------------------


PLAN_KEYS = ("paths", "planner", "grid_success", "makespan_steps", "cell_size")
"""What the review takes from the plan."""
JSON_METADATA = ("scenario", "spacing", "summary")
"""Metadata records whose values the review decodes as JSON."""


def _check_content(log: RunLog) -> None:
    """Refuse a plan the review cannot use, and skip, with a warning, what does not fit it:
    events naming robots it does not have or fields of the wrong type, pose frames of another
    fleet size. After this the review's checks can index by robot without looking."""
    for name in JSON_METADATA:
        record = log.metadata.get(name, {})
        deep = [k for k, v in record.items()
                if len(v) > MAX_JSON_DEPTH and json_depth(v) > MAX_JSON_DEPTH]
        if deep:
            del log.metadata[name]
            log.warnings.append(f"the {name} record: {deep[0]} nests more than "
                                f"{MAX_JSON_DEPTH} deep; the record was skipped")
    if log.states:
        _check_poses(log)
    if log.plan is not None:
        problem = _check_plan(log.plan, log.grid)
        if problem:
            log.plan = None
            _fail(log, f"the plan: {problem}")
    n = len(log.plan["paths"]) if log.plan is not None else None
    _check_events(log, n)
    if n is not None and log.states:
        counts = np.fromiter((len(robots) for _, robots in log.states), dtype=np.int64,
                             count=len(log.states))
        other = counts != n
        if other.any():
            sizes = sorted({int(c) for c in np.unique(counts[other])})
            first = int(np.argmax(other))
            log.warnings.append(
                f"the robot count changes mid-log: {int(other.sum())} of {counts.size} pose "
                f"frames hold {', '.join(map(str, sizes[:5]))} robots, not the plan's {n} "
                f"(the first at t = {log.states[first][0]:.2f} s); those frames were skipped")
            log.states = [s for s, keep in zip(log.states, ~other, strict=True) if keep]


MAX_POSITION_M = 1e6
"""m from the map's origin a recorded pose may be (further, or not finite, is not a pose)."""


def _check_poses(log: RunLog) -> None:
    """Skip, with a warning, pose frames holding a position or time that is not a finite
    number within `MAX_POSITION_M` (the review would draw and grid them)."""
    counts = np.fromiter((len(robots) for _, robots in log.states), dtype=np.int64,
                         count=len(log.states))
    values = np.fromiter((v for _, robots in log.states for r in robots
                          for v in (r["x"], r["y"], r["yaw"])), dtype=np.float64,
                         count=3 * int(counts.sum()))
    bad_value = ~(np.abs(values) <= MAX_POSITION_M)  # NaN too
    bad = np.zeros(len(log.states), dtype=bool)
    bad[np.repeat(np.arange(len(log.states)), 3 * counts)[bad_value]] = True
    times = np.fromiter((t for t, _ in log.states), dtype=np.float64, count=len(log.states))
    bad |= ~np.isfinite(times)
    if bad.any():
        first = int(np.argmax(bad))
        log.warnings.append(f"{int(bad.sum())} of {bad.size} pose frames hold a position or "
                            f"time that is not a finite number within {MAX_POSITION_M:g} m "
                            f"(the first at t = {times[first]:.2f} s); they were skipped")
        log.states = [s for s, keep in zip(log.states, ~bad, strict=True) if keep]


def _check_plan(plan, grid: np.ndarray | None) -> str:
    """What makes `plan` unusable ('' where nothing)."""
    if not isinstance(plan, dict):
        return f"a {type(plan).__name__}, not a mapping"
    missing = [k for k in PLAN_KEYS if k not in plan]
    if missing:
        return f"missing keys {missing} (a plan holds {', '.join(PLAN_KEYS)})"
    if not isinstance(plan["planner"], str) or not isinstance(plan["grid_success"], bool):
        return "planner must be a string and grid_success true or false"
    if isinstance(plan["makespan_steps"], bool) or not isinstance(plan["makespan_steps"], int):
        return f"makespan_steps = {plan['makespan_steps']!r:.40} is not an integer"
    cell = plan["cell_size"]
    if isinstance(cell, bool) or not isinstance(cell, int | float) or \
            not (math.isfinite(cell) and cell > 0):
        return f"cell_size = {cell!r:.40} is not a positive number"
    paths = plan["paths"]
    if not isinstance(paths, list) or not paths:
        return "paths must be a list of every robot's path, and the plan has no robot"
    try:
        arr = np.asarray(paths)
    except ValueError:
        arr = None
    if arr is None or arr.ndim != 3 or arr.shape[1] == 0 or arr.shape[2] != 2 or \
            arr.dtype.kind not in "iu":
        return ("paths must be (robots, steps, 2) integer cells, every path as long "
                f"(got {'ragged paths' if arr is None else f'shape {arr.shape}, {arr.dtype}'})")
    if (arr < 0).any() or (grid is not None and
                           ((arr[..., 0] >= grid.shape[0]) | (arr[..., 1] >= grid.shape[1])).any()):
        where = "" if grid is None else f" {grid.shape[0]} x {grid.shape[1]}"
        return f"a path leaves the{where} map"
    return ""


_EVENT_FIELDS = {"t": (int, float), "kind": (str,), "robot": (int,), "visit": (int,),
                 "row": (int,), "col": (int,), "other": (int,), "detail": (str,)}
_ROBOT_EVENTS = ("allowed", "released", "arrived", "waiting")
"""Event kinds about one robot (the others may name none: -1)."""


def _check_events(log: RunLog, n: int | None) -> None:
    """Skip, with a warning, events whose fields are missing or of the wrong type, or that
    name a robot the plan does not have (`n` robots; None: no plan to check against)."""
    kept, bad, outside = [], [], []
    for e in log.events:
        if not isinstance(e, dict) or any(
                not isinstance(e.get(k), types) or isinstance(e.get(k), bool)
                for k, types in _EVENT_FIELDS.items()):
            bad.append(e)
        elif n is not None and not (0 if e["kind"] in _ROBOT_EVENTS else -1) <= e["robot"] < n:
            outside.append(e)
        else:
            kept.append(e)
    if bad:
        missing = sorted(k for k, types in _EVENT_FIELDS.items()
                         if not isinstance(bad[0], dict) or not isinstance(bad[0].get(k), types))
        log.warnings.append(f"{len(bad)} executor events lack fields or have the wrong types "
                            f"(the first: {', '.join(missing) or 'not an object'}); they were "
                            f"skipped")
    if outside:
        e = outside[0]
        log.warnings.append(f"{len(outside)} executor events name a robot the plan does not "
                            f"have (the first: {e['kind']} of robot {e['robot']} of {n}, at "
                            f"t = {e['t']:.2f} s); they were skipped")
    log.events = kept
