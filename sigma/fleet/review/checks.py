"""`python -m sigma.fleet.review RUN.mcap [--plot OUT.png] [--video OUT.mp4] [--json OUT]`

Reviews a run from its log alone (protobuf logs, and the JSON logs written before December
2026): the summary recomputed from the recorded events, a check
that no cell was ever held by two robots at once over the whole run and that every recorded
footprint stayed inside the cells its robot held, a per-robot table, a plot
of the trajectories over the map, and a video re-rendered from the recorded poses (no
re-simulation). A truncated log (a killed run) is read as far as it goes, and the review says
what it recovered.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import json
import math
import struct
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError
from mcap.exceptions import EndOfFile, McapError
from mcap.stream_reader import StreamReader

from sigma.grid.frames import cell_to_world
from sigma.paths import check_output_file

from .executor import ActionDependencyGraph, Executor
from .spacing import SpacingRule, footprint_gaps, world_direction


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
    import io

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
    if topic == "/plan":
        log.plan = msg
    elif topic == "/map":
        raw = np.frombuffer(base64.b64decode(msg["data"]), dtype=np.uint8)
        w = msg["column_count"]
        log.grid = (raw.reshape(-1, w)[::-1] > 0).astype(np.uint8)
    elif topic == "/tf":
        # The poses, at the log's full rate: one record per robot.
        t = msg["transforms"][0]["timestamp"] if msg["transforms"] else {"sec": 0, "nsec": 0}
        robots = []
        for tr in msg["transforms"]:
            q = tr["rotation"]
            robots.append({"x": tr["translation"]["x"], "y": tr["translation"]["y"],
                           "yaw": 2.0 * np.arctan2(q["z"], q["w"])})
        log.states.append((t["sec"] + t["nsec"] * 1e-9, robots))
    elif topic == "/executor/events":
        # One message per control tick; logs of an older version held one event each.
        log.events.extend(msg["events"] if "events" in msg else [msg])
    elif topic == "/log":
        log.logs.append(msg)


EXPECTED = {"/plan": "sigma.Plan", "/map": "foxglove.Grid", "/tf": "foxglove.FrameTransforms",
            "/executor/events": "sigma.ExecutorEvents", "/log": "foxglove.Log"}
"""The channels the review reads, and the type each must have."""


def _take_protobuf(log: RunLog, channel: _Channel, data: bytes) -> None:
    topic = channel.topic
    log.epoch_states = True  # a protobuf log: wall-clock stamps
    if topic not in EXPECTED:
        return  # decoded only where the review needs it
    if channel.schema != EXPECTED[topic]:
        raise ValueError(f"channel {topic}: schema {channel.schema!r}, expected "
                         f"{EXPECTED[topic]!r}")
    try:
        msg = channel.message_class().FromString(data)
    except DecodeError as exc:
        raise ValueError(f"{topic}: a message does not decode as {channel.schema} "
                         f"({exc})") from None
    if topic == "/plan":
        log.plan = {"cell_size": msg.cell_size, "height": msg.height, "width": msg.width,
                    "planner": msg.planner, "grid_success": msg.grid_success,
                    "makespan_steps": msg.makespan_steps,
                    "paths": [np.column_stack((p.rows, p.cols)).tolist() for p in msg.paths]}
    elif topic == "/map":
        raw = np.frombuffer(msg.data, dtype=np.uint8)
        log.grid = (raw.reshape(-1, msg.column_count)[::-1] > 0).astype(np.uint8)
    elif topic == "/tf":
        if not msg.transforms:
            return
        stamp = msg.transforms[0].timestamp
        robots = [{"x": tr.translation.x, "y": tr.translation.y,
                   "yaw": 2.0 * math.atan2(tr.rotation.z, tr.rotation.w)}
                  for tr in msg.transforms]
        log.states.append(((stamp.seconds * 1_000_000_000 + stamp.nanos) * 1e-9, robots))
    elif topic == "/executor/events":
        log.events.extend({"t": e.t, "kind": e.kind, "robot": e.robot, "visit": e.visit,
                           "row": e.row, "col": e.col, "other": e.other, "detail": e.detail}
                          for e in msg.events)
    elif topic == "/log":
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


def exclusivity_violations(log: RunLog) -> list[str]:
    """Cells held by two robots at once, from the allowed / released events: a robot holds a
    cell from being allowed in until it has released it."""
    holds: dict[tuple[int, int], list[tuple[float, float, int]]] = defaultdict(list)
    open_: dict[tuple[int, int], tuple[float, tuple[int, int]]] = {}
    end = max((e["t"] for e in log.events), default=0.0)
    paths = log.plan["paths"] if log.plan else []
    for robot, path in enumerate(paths):  # every robot holds its start cell from t = 0
        open_[(robot, 0)] = (0.0, tuple(path[0]))
    for e in sorted(log.events, key=lambda e: e["t"]):
        key = (e["robot"], e["visit"])
        if e["kind"] == "allowed":
            open_[key] = (e["t"], (e["row"], e["col"]))
        elif e["kind"] == "released" and key in open_:
            start, cell = open_.pop(key)
            holds[cell].append((start, e["t"], e["robot"]))
    for (robot, _), (start, cell) in open_.items():
        holds[cell].append((start, end + 1.0, robot))
    problems = []
    for cell, spans in holds.items():
        spans.sort()
        for (_s1, e1, r1), (s2, _e2, r2) in zip(spans, spans[1:], strict=False):
            if r1 != r2 and s2 < e1:
                problems.append(f"cell {cell}: robot {r2} allowed in at {s2:.2f} s while robot "
                                f"{r1} held it until {e1:.2f} s")
    return problems


HELD_AT_MOST = 6
"""Cells a robot holds at once, at most (the executor grants two beyond the one it leaves)."""


def footprint_violations(log: RunLog, half_length: float, half_width: float,
                         limit: int = 20) -> tuple[int, list[str]]:
    """Poses at which a robot's footprint (a `2 half_length` x `2 half_width` rectangle at its
    recorded heading) reached into a cell it did not hold, from the recorded poses and the
    allowed / released events: the physical side of cell exclusivity (the robots stay inside
    what the executor grants them). Returns the count and the first `limit` described."""
    if not log.plan or not log.states:
        return 0, []
    paths = log.plan["paths"]
    n = len(paths)
    height = int(np.asarray(log.grid).shape[0]) if log.grid is not None else None
    cell = float(json.loads(log.metadata.get("scenario", {}).get("cell_size", "0.3")))
    if height is None:
        return 0, []
    times = np.array([t for t, _ in log.states])
    pose = np.array([[(r["x"], r["y"], r["yaw"]) for r in robots] for _, robots in log.states
                     if len(robots) == n])
    times = times[: len(pose)]
    # Per robot: its visits' cells and the times each visit was allowed and released.
    allowed: list[dict[int, float]] = [{0: -np.inf} for _ in range(n)]
    released: list[dict[int, float]] = [{} for _ in range(n)]
    cells: list[dict[int, tuple[int, int]]] = [{0: tuple(p[0])} for p in paths]
    for e in log.events:
        r = e["robot"]
        if e["kind"] == "allowed" and 0 <= r < n:
            allowed[r][e["visit"]] = e["t"]
            cells[r][e["visit"]] = (e["row"], e["col"])
        elif e["kind"] == "released" and 0 <= r < n:
            released[r][e["visit"]] = e["t"]
    count, problems = 0, []
    eps = 1e-3  # a footprint touching a cell's edge is not in it
    for r in range(n):  # a review, once per robot; vectorized over the run's poses
        visits = sorted(allowed[r])
        t_allowed = np.array([allowed[r][k] for k in visits])
        t_released = np.array([released[r].get(k, np.inf) for k in visits])
        vcells = np.array([cells[r][k] for k in visits])
        x, y, yaw = pose[:, r, 0], pose[:, r, 1], pose[:, r, 2]
        c, sn = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
        hx = half_length * c + half_width * sn - eps
        hy = half_length * sn + half_width * c - eps
        # Visits are allowed and released in order: at each pose, the robot holds visits
        # first..last (a handful).
        last = np.searchsorted(t_allowed, times + 1e-9, side="right") - 1
        first = np.searchsorted(t_released, times - 1e-9, side="right")
        inside = np.ones(len(times), dtype=bool)
        for dx, dy in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
            col = np.floor((x + dx * hx) / cell + 0.5).astype(np.int64)
            row = height - 1 - np.floor((y + dy * hy) / cell + 0.5).astype(np.int64)
            found = np.zeros(len(times), dtype=bool)
            for j in range(HELD_AT_MOST):
                k = first + j
                ok = k <= last
                kc = np.minimum(k, len(visits) - 1)
                found |= ok & (vcells[kc, 0] == row) & (vcells[kc, 1] == col)
            inside &= found
        bad = np.flatnonzero(~inside)
        count += bad.size
        for i in bad[: max(0, limit - len(problems))]:
            problems.append(f"robot {r} at t = {times[i]:.2f} s, ({x[i]:.3f}, {y[i]:.3f}) m: "
                            f"its footprint reaches a cell it does not hold")
    return count, problems


def footprint_margin(log: RunLog, half_length: float, half_width: float,
                     tolerance: float = 1e-4) -> float | None:
    """How close the recorded footprints came to a cell their robots did not hold: the
    largest growth of every footprint's half-sizes (m) at which `footprint_violations` still
    finds none (negative where the real footprints already reach one), to `tolerance`, within
    +- 0.1 m. None where the log has no poses to check."""
    if not log.plan or not log.states or log.grid is None:
        return None
    lo, hi = -0.1, 0.1
    if footprint_violations(log, half_length + lo, half_width + lo, limit=0)[0]:
        return lo
    if not footprint_violations(log, half_length + hi, half_width + hi, limit=0)[0]:
        return hi
    while hi - lo > tolerance:  # violations only grow with the footprint: bisect
        mid = (lo + hi) / 2
        if footprint_violations(log, half_length + mid, half_width + mid, limit=0)[0]:
            hi = mid
        else:
            lo = mid
    return lo


@dataclass(frozen=True)
class Check:
    """One check of the spacing rule, from the log."""

    name: str
    held: bool
    worst: str
    """The worst case: where the rule came closest to breaking, or broke."""
    count: int = 0
    """Cases that broke it."""
    value: float | None = None
    """The worst case's figure (m; a margin: negative where broken)."""


ON_LINE = 0.04
"""m: a follower this close to its line's centre is on it (the tracker's cross-track error
stays under 3.3 cm)."""
GAP_TOLERANCE = 1e-3
"""m a recorded footprint gap or follower margin may fall short by before the review calls the
rule broken: pose rounding and the recording's sampling, not behaviour."""


def spacing_rule(log: RunLog) -> tuple[SpacingRule, str] | None:
    """The run's spacing rule and hand-off mode (`follow` / `cell`), from its `spacing`
    metadata record; None for a log written before the record existed."""
    record = log.metadata.get("spacing")
    if record is None:
        return None
    handoff = record.get("handoff", "")
    if handoff not in ("follow", "cell"):
        raise ValueError(f"the log's spacing record: handoff = {handoff!r}, expected 'follow' "
                         "or 'cell'")
    return SpacingRule.from_metadata(record), handoff


def _poses(log: RunLog, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The recorded poses (F, n, 3) and their times (F,), frames of the fleet's size only."""
    keep = [(t, robots) for t, robots in log.states if len(robots) == n]
    times = np.array([t for t, _ in keep])
    pose = np.array([[(r["x"], r["y"], r["yaw"]) for r in robots] for _, robots in keep])
    return times, pose.reshape(len(keep), n, 3)


def _visit_times(log: RunLog, n: int, k_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, K) the time each visit was allowed and released (inf: never; a start cell is
    held from -inf)."""
    allowed = np.full((n, k_max), np.inf)
    released = np.full((n, k_max), np.inf)
    allowed[:, 0] = -np.inf
    for e in log.events:
        r, k = e["robot"], e["visit"]
        if not (0 <= r < n and 0 <= k < k_max):
            continue
        if e["kind"] == "allowed":
            allowed[r, k] = min(allowed[r, k], e["t"])
        elif e["kind"] == "released":
            released[r, k] = min(released[r, k], e["t"])
    return allowed, released


def spacing_checks(log: RunLog, rule: SpacingRule, handoff: str) -> list[Check]:
    """The spacing rule (`sigma.fleet.spacing`) checked at every recorded pose: the smallest
    footprint gap, the plan's order at every cell, and every follower's distance against its
    stopping distance (speeds by central differences of the recorded poses)."""
    paths = np.asarray(log.plan["paths"], dtype=np.int64)  # (n, T, 2)
    n = paths.shape[0]
    adg = ActionDependencyGraph.from_paths(paths.transpose(1, 0, 2))
    k_max = adg.cells.shape[1]
    times, pose = _poses(log, n)
    checks = []
    # 1. Footprints never overlap.
    if len(times):
        gaps, pairs = footprint_gaps(rule, pose)
        f = int(np.argmin(gaps))
        bad = int((gaps < -GAP_TOLERANCE).sum())
        if np.isfinite(gaps[f]):
            a, b = pairs[f]
            worst = (f"smallest gap {1000 * gaps[f]:.1f} mm, robots {a} and {b} at t = "
                     f"{times[f]:.2f} s")
        else:
            worst = "no two robots ever near each other"
        checks.append(Check("footprints apart", bad == 0, worst, bad,
                            float(gaps[f]) if np.isfinite(gaps[f]) else None))
    # 2. The plan's order at every cell: each earlier visitor still there had been granted
    # its next cell (following) or had left (a hand-off) when a robot was let in.
    allowed, released = _visit_times(log, n, k_max)
    robot, visit, kind = adg.earlier(Executor.DEPTH)
    if handoff != "follow":
        kind = np.zeros_like(kind)
    ks = np.arange(k_max)[None, :]
    valid = (ks >= 1) & (ks < adg.lengths[:, None]) & np.isfinite(allowed)
    worst_late, where, broken = np.inf, "", 0
    for j in range(Executor.DEPTH):  # a handful of depths, each vectorized
        er, ev, ek = robot[j], visit[j], kind[j]
        has = valid & (er >= 0)
        erc, evc = np.maximum(er, 0), np.maximum(ev, 0)
        started = np.where(ek > 0, allowed[erc, np.minimum(evc + 1, k_max - 1)],
                           released[erc, evc])
        # An earlier visitor that had already left the cell when this robot came in is fine
        # whatever its relation.
        ok_by = np.minimum(started, released[erc, evc])
        early = np.where(has, ok_by - allowed, -np.inf)  # > 0: let in before it had started
        broken += int((early > 1e-9).sum())
        r, k = np.unravel_index(np.argmax(early), early.shape)
        if -early[r, k] < worst_late:
            worst_late = float(-early[r, k])
            where = (f"robot {r} into cell {tuple(adg.cells[r, k].tolist())} "
                     f"{'before' if early[r, k] > 0 else 'after'} robot {er[r, k]} "
                     f"{'had started to leave' if ek[r, k] else 'had left'} it, "
                     f"{abs(early[r, k]):.2f} s")
    checks.append(Check("order at every cell", broken == 0,
                        where or "no cell visited twice", broken))
    # 3. Followers keep their stopping distance.
    if handoff == "follow" and len(times) >= 3:
        height = int(np.asarray(log.grid).shape[0]) if log.grid is not None else \
            int(log.plan.get("height", 0))
        cell = float(json.loads(log.metadata.get("scenario", {}).get("cell_size", "0.3")))
        checks.append(_follower_check(rule, adg, robot, visit, kind, allowed, released,
                                      times, pose, height, cell))
    return checks


def _follower_check(rule: SpacingRule, adg: ActionDependencyGraph, robot: np.ndarray,
                    visit: np.ndarray, kind: np.ndarray, allowed: np.ndarray,
                    released: np.ndarray, times: np.ndarray, pose: np.ndarray, height: int,
                    cell: float) -> Check:
    """Rule 3 over every recorded pose at which a robot held a cell that an earlier visitor
    on a following relation had not left, the follower behind it on its line (entered along
    d, the leader ahead along d and across it within both footprints): the footprint gap
    along d against the stopping distance at the follower's and leader's speeds along d."""
    entry = np.zeros_like(adg.cells)
    entry[:, 1:] = adg.cells[:, 1:] - adg.cells[:, :-1]
    dirs = world_direction(entry)
    vel = np.zeros_like(pose[..., :2])
    dt = (times[2:] - times[:-2])[:, None, None]
    vel[1:-1] = (pose[2:, :, :2] - pose[:-2, :, :2]) / np.maximum(dt, 1e-9)
    f_idx, l_idx, k_idx, d_all, t_from, t_to = [], [], [], [], [], []
    for j in range(robot.shape[0]):
        has = (robot[j] >= 0) & (kind[j] > 0) & np.isfinite(allowed)
        r, k = np.nonzero(has)
        er, ev = robot[j][r, k], visit[j][r, k]
        start = allowed[r, k]
        end = np.minimum(released[r, k], released[er, ev])  # the follower or leader gone
        f_idx.append(r)
        k_idx.append(k)
        l_idx.append(er)
        d_all.append(dirs[r, k])
        t_from.append(start)
        t_to.append(end)
    r, lead, ks = np.concatenate(f_idx), np.concatenate(l_idx), np.concatenate(k_idx)
    d, t0, t1 = np.concatenate(d_all), np.concatenate(t_from), np.concatenate(t_to)
    lo = np.searchsorted(times, t0, side="left")
    hi = np.searchsorted(times, t1, side="left")
    count = np.maximum(hi - lo, 0)
    if count.sum() == 0:
        return Check("followers keep their stopping distance", True,
                     "no robot followed another", 0)
    dep = np.repeat(np.arange(r.size), count)
    frame = lo[dep] + np.arange(dep.size) - np.repeat(np.cumsum(count) - count, count)
    fr, ld, u, kk = r[dep], lead[dep], d[dep], ks[dep]
    pf, pl = pose[frame, fr], pose[frame, ld]
    along = ((pl[:, :2] - pf[:, :2]) * u).sum(axis=1)
    perp = u[:, ::-1] * np.array([-1.0, 1.0])
    across = np.abs(((pl[:, :2] - pf[:, :2]) * perp).sum(axis=1))
    side = rule.extent(pf[:, 2], perp) + rule.extent(pl[:, 2], perp)
    # The follower on its line (within the tracker's cross-track error of it), the leader
    # ahead on it: rule 3 as stated. Off the line (coming round a corner onto it) the tracker
    # keeps a stricter distance along its path, which rule 1 covers.
    centre = cell_to_world(adg.cells[fr, kk], int(height), cell)
    on_line = np.abs(((pf[:, :2] - centre) * perp).sum(axis=1)) < ON_LINE
    behind = on_line & (along > 0) & (across < side)
    gap = rule.gap_along(pf[:, :2], pf[:, 2], pl[:, :2], pl[:, 2], u)
    v_f = (vel[frame, fr] * u).sum(axis=1)
    v_l = (vel[frame, ld] * u).sum(axis=1)
    margin = np.where(behind, gap - rule.stopping_distance(v_f, v_l), np.inf)
    i = int(np.argmin(margin))
    if not np.isfinite(margin[i]):
        return Check("followers keep their stopping distance", True,
                     "no robot followed another on its line", 0)
    bad = int((margin < -GAP_TOLERANCE).sum())
    worst = (f"smallest margin {1000 * margin[i]:.1f} mm (gap {1000 * gap[i]:.1f} mm at "
             f"{v_f[i]:.2f} m/s behind {v_l[i]:.2f} m/s): robot {fr[i]} behind robot {ld[i]} "
             f"at t = {times[frame[i]]:.2f} s")
    return Check("followers keep their stopping distance", bad == 0, worst, bad,
                 float(margin[i]))


def summarize_log(log: RunLog) -> dict:
    n = len(log.plan["paths"]) if log.plan else (len(log.states[-1][1]) if log.states else 0)
    arrival = [None] * n
    for e in log.events:
        if e["kind"] == "arrived":
            arrival[e["robot"]] = e["t"]
    contacts = [e for e in log.events if e["kind"] == "contact"]
    rr = sum(1 for e in contacts if e["detail"].startswith("robot-robot"))
    # Real robots' wall contacts are not measured (the poses cannot tell).
    hardware = log.metadata.get("backend", {}).get("kind") == "hardware"
    rw = None if hardware else sum(1 for e in contacts if e["detail"] == "robot-wall")
    # Distance driven per robot, from the recorded states.
    dist = np.zeros(n)
    if len(log.states) > 1:
        xy = np.array([[(r["x"], r["y"]) for r in robots] for _, robots in log.states])
        dist = np.linalg.norm(np.diff(xy, axis=0), axis=2).sum(axis=0)
    done = all(a is not None for a in arrival) and n > 0
    return {
        "success": bool(done and log.plan and log.plan["grid_success"]),
        "backend": "hardware" if hardware else "mujoco",
        "robots": n,
        "planner": log.plan["planner"] if log.plan else None,
        "makespan_steps": log.plan["makespan_steps"] if log.plan else None,
        "makespan_s": max(a for a in arrival) if done else None,
        "arrival_s": arrival,
        "distance_m": [round(float(d), 3) for d in dist],
        "robot_robot_contacts": rr,
        "robot_wall_contacts": rw,
        "sim_s": log.states[-1][0] if log.states else 0.0,
        "messages": log.messages,
        "complete_log": log.complete,
    }


def plot(log: RunLog, path: Path, px: int | None = None) -> None:
    """PNG of the run over its map: each robot's plan (thin) and driven trajectory (thick) in
    the robot's colour (the video's and the scene's), its start (dot) and its numbered goal
    (square), a title with the run's outcome and a legend of every robot."""
    import cv2

    from scenes import robot_color

    if log.grid is None or log.plan is None:
        raise ValueError("the log has no map or plan to plot")
    h, w = log.grid.shape
    cell = log.plan["cell_size"]
    px = px or max(24, 1000 // max(h, w))
    n = len(log.plan["paths"])
    title_h, row_h = 34, 18
    per_column = max(1, (h * px - 10) // row_h)
    legend_w = 70 * ((n + per_column - 1) // per_column) + 10
    img = np.full((title_h + h * px, w * px + legend_w, 3), 255, dtype=np.uint8)
    grid = img[title_h:, : w * px]
    grid[:] = 245
    grid[np.repeat(np.repeat(log.grid, px, 0), px, 1) == 1] = (95, 90, 85)
    for k in range(h + 1):
        grid[min(k * px, h * px - 1), :][log.grid.repeat(px, 1)[min(k, h - 1)] == 0] = (225,) * 3
    for k in range(w + 1):
        grid[:, min(k * px, w * px - 1)][log.grid.repeat(px, 0)[:, min(k, w - 1)] == 0] = (225,) * 3
    colors = [tuple(int(255 * c) for c in robot_color(i)[::-1]) for i in range(n)]  # BGR

    def to_px(xy: np.ndarray) -> np.ndarray:
        col = xy[..., 0] / cell
        row = h - 1 - xy[..., 1] / cell
        return np.stack(((col + 0.5) * px, (row + 0.5) * px), -1).astype(np.int32)

    xy = np.array([[(r["x"], r["y"]) for r in robots] for _, robots in log.states]) \
        if log.states else np.zeros((0, 0, 2))
    font = min(0.5, px / 48)
    thick = max(2, px // 10)
    for i, cells in enumerate(log.plan["paths"]):
        color = colors[i]
        plan_px = to_px(cell_to_world(np.array(cells), h, cell))
        cv2.polylines(grid, [plan_px], False, tuple(int(c * 0.4 + 150) for c in color), 1,
                      cv2.LINE_AA)
        if xy.size:
            cv2.polylines(grid, [to_px(xy[:, i])], False, color, thick, cv2.LINE_AA)
        start, goal = plan_px[0], plan_px[-1]
        cv2.circle(grid, tuple(int(v) for v in start), max(3, px // 6), color, -1, cv2.LINE_AA)
        half = int(px * 0.42)
        cv2.rectangle(grid, tuple(int(v) - half for v in goal), tuple(int(v) + half for v in goal),
                      (255, 255, 255), -1)
        cv2.rectangle(grid, tuple(int(v) - half for v in goal), tuple(int(v) + half for v in goal),
                      color, 2)
        (tw, th), _ = cv2.getTextSize(str(i), cv2.FONT_HERSHEY_SIMPLEX, font, 1)
        cv2.putText(grid, str(i), (int(goal[0] - tw / 2), int(goal[1] + th / 2)),
                    cv2.FONT_HERSHEY_SIMPLEX, font, (20, 20, 20), 1, cv2.LINE_AA)
    for i, color in enumerate(colors):  # the legend: one swatch per robot, in columns
        col, row = divmod(i, per_column)
        x, y = w * px + 10 + 70 * col, title_h + 8 + row * row_h
        cv2.line(img, (x, y + 6), (x + 22, y + 6), color, 4, cv2.LINE_AA)
        cv2.putText(img, f"robot {i}", (x + 26, y + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                    (40, 40, 40), 1, cv2.LINE_AA)
    summary = summarize_log(log)
    made = summary.get("makespan_s")
    title = (f"{log.plan.get('planner', '?')}: {n} robots on {h} x {w}, "
             + ("all arrived" if summary.get("success") else "not all arrived")
             + (f" in {made:.1f} s" if made else "")
             + "   (thin: plan, thick: driven; dot: start, square: goal)")
    cv2.putText(img, title, (10, 23), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (30, 30, 30), 1,
                cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def rerender(log: RunLog, path: Path) -> int:
    """Re-render the run from its recorded poses (planar robots placed, not simulated)."""
    import mujoco

    from robots.mecanum.fleet import MecanumFleet
    from robots.mecanum.params import RobotParams
    from scenes import build_room_scene, robot_color

    from .video import VideoWorld, VideoWriter

    if log.grid is None or log.plan is None or not log.states:
        raise ValueError("the log has no map, plan or states to render")
    paths = np.array(log.plan["paths"])  # (n, T, 2)
    starts, goals = paths[:, 0], paths[:, -1]
    cell_size = log.plan["cell_size"]
    spec, info = build_room_scene(log.grid, starts, goals, "planar", cell_size)
    model = spec.compile()
    data = mujoco.MjData(model)
    fleet = MecanumFleet(model, info.prefixes, "planar")
    chassis = RobotParams.load().chassis
    world = VideoWorld(log.grid, cell_size, paths.transpose(1, 0, 2),
                       np.array([robot_color(i) for i in range(len(paths))]),
                       (chassis.length, chassis.width))
    times = np.array([t for t, _ in log.states])
    step = float(np.median(np.diff(times))) if times.size > 1 else 1.0
    if not step > 0:
        raise ValueError("the log's poses are not in time order")
    rate = 1.0 / step  # poses per second of the run
    if rate >= 20.0:  # a frame per pose (every other above 30 Hz), in real time
        every = math.ceil(rate / 30.0)
        fps, speed = rate / every, 1.0
    else:  # the logs before December 2026: 5 poses a second, played faster
        every, fps = 1, 20.0
        speed = fps * step
    states = log.states[::every]
    video = VideoWriter(path, model, data, world, fps=fps, speed=speed)
    origin = model.body_pos[fleet.base_bodies, :2]
    for t, robots in states:
        pose = np.array([(r["x"], r["y"], r["yaw"]) for r in robots])
        data.qpos[fleet._qpos[:, 0]] = pose[:, 0] - origin[:, 0]
        data.qpos[fleet._qpos[:, 1]] = pose[:, 1] - origin[:, 1]
        data.qpos[fleet._qpos[:, 2]] = pose[:, 2]
        mujoco.mj_forward(model, data)
        video.frame(t, pose)
    video.close()
    return len(states)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.fleet.review", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path)
    p.add_argument("--plot", type=Path, help="PNG of the trajectories over the map")
    p.add_argument("--video", type=Path, help="MP4 re-rendered from the log")
    p.add_argument("--json", type=Path, help="write the recomputed summary as JSON")
    args = p.parse_args(argv)
    try:
        for option, out in (("--plot", args.plot), ("--video", args.video), ("--json", args.json)):
            check_output_file(out, option)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        log = read_log(args.log)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {args.log}: cannot read ({exc.strerror})", file=sys.stderr)
        return 2
    if log.plan is None:
        print(f"error: {args.log}: no plan in the log ({log.messages} messages read"
              + (f"; {log.problem}" if log.problem else "") + ")", file=sys.stderr)
        return 2
    if not log.complete:
        print(f"warning: {args.log} is incomplete ({log.problem}); recovered {log.messages} "
              f"messages up to t = {log.states[-1][0] if log.states else 0:.2f} s")
    summary = summarize_log(log)
    try:
        spacing = spacing_rule(log)
    except ValueError as exc:
        print(f"error: {args.log}: {exc}", file=sys.stderr)
        return 2
    following = spacing is not None and spacing[1] == "follow"
    # Following robots share cells by design: exclusivity is the rule of the older logs and
    # of hand-off runs only.
    violations = [] if following else exclusivity_violations(log)
    summary["cell_exclusivity_violations"] = None if following else len(violations)
    print(f"{args.log}: {summary['robots']} robots, planner {summary['planner']}, "
          f"{summary['sim_s']:.1f} sim s, {summary['messages']} messages")
    print(f"success {summary['success']}, makespan {summary['makespan_steps']} steps / "
          + (f"{summary['makespan_s']:.2f} s" if summary["makespan_s"] is not None
             else "not finished")
          + f", contacts robot-robot {summary['robot_robot_contacts']} robot-wall "
            f"{summary['robot_wall_contacts']}")
    if following:
        print("cell exclusivity: not the rule of this run (robots follow at a safe distance)")
    else:
        print("cell exclusivity: " + ("held over the whole run" if not violations else
                                      f"{len(violations)} violations"))
    for v in violations[:10]:
        print(f"  {v}")
    from robots.mecanum.params import RobotParams

    chassis = RobotParams.load().chassis
    outside, where = footprint_violations(log, chassis.length / 2, chassis.width / 2)
    summary["footprint_outside_held_cells"] = outside
    margin = footprint_margin(log, chassis.length / 2, chassis.width / 2)
    summary["footprint_margin_m"] = margin
    print("footprints: " + (f"inside the held cells at all {len(log.states)} recorded poses"
                            if not outside else f"{outside} poses outside the held cells")
          + ("" if margin is None else
             f" (closest: {margin * 1000:.1f} mm from a cell not held)" if margin >= 0 else
             f" (deepest: {-margin * 1000:.1f} mm into a cell not held)"))
    for v in where[:10]:
        print(f"  {v}")
    broken = 0
    if spacing is not None:
        checks = spacing_checks(log, *spacing)
        summary["spacing_checks"] = [dataclasses.asdict(c) for c in checks]
        print(f"spacing rule ({spacing[1]} hand-offs, margin {1000 * spacing[0].margin:.0f} mm, "
              f"reaction {1000 * spacing[0].reaction_s:.0f} ms, braking "
              f"{spacing[0].brake:g} / {spacing[0].hardest_brake:g} m/s^2):")
        for c in checks:
            print(f"  {c.name}: " + ("held" if c.held else f"BROKEN ({c.count} cases)")
                  + f"; {c.worst}")
            broken += not c.held
    print(" robot  arrival (s)  distance (m)")
    for i, (a, d) in enumerate(zip(summary["arrival_s"], summary["distance_m"], strict=True)):
        print(f" {i:5d}  {'-' if a is None else f'{a:10.2f}':>11}  {d:12.2f}")
    try:
        if args.plot:
            plot(log, args.plot)
            print(f"wrote {args.plot}")
        if args.video:
            frames = rerender(log, args.video)
            print(f"wrote {args.video} ({frames} frames)")
    except ValueError as exc:
        print(f"error: {args.log}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0 if not violations and not outside and not broken else 1


if __name__ == "__main__":
    sys.exit(main())
