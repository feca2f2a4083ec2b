"""The run log's file: an MCAP file written by the Foxglove SDK in its own logging context, one
of the recorder's sinks (`Sink`). zstd chunks; a chunk is closed and pushed to the file at
least every `flush_every_s` of wall time, so that a killed run loses at most that much and its
file stays readable by a streaming reader; `finish` writes the summary and the index.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Protocol

import foxglove
from foxglove import Channel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from .channels import PROFILE, make_channel

CHUNK_SIZE = 256 * 1024
"""Uncompressed bytes per MCAP chunk (the default of `McapFile`)."""


class Sink(Protocol):
    """Where the recorder's encoded messages go: the log file (`McapFile`), a live view
    (`sigma.fleet.runlog.live.LiveView`). A sink knows nothing of the others."""

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One encoded message of `topic` (a channel of `channels.TOPICS`)."""

    def replay_wanted(self) -> bool:
        """True once after a viewer subscribed: the recorder then sends it the static and
        latched channels again."""

    def flush(self) -> None:
        """A batch was written: push what is buffered, if due."""

    def finish(self, summary: dict | None) -> None:
        """The run is over (`summary`: its summary, None where it failed)."""


class McapFile:
    """The run's MCAP file at `path`: the run's start and `metadata` (name -> {key: value})
    first, the summary last."""

    def __init__(self, path: str | Path, metadata: dict[str, dict], start_ns: int,
                 chunk_size: int | None = None, flush_every_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._context = foxglove.Context()
        self._channels: dict[str, Channel] = {}
        self._writer = foxglove.open_mcap(
            self.path, allow_overwrite=True, context=self._context,
            writer_options=MCAPWriteOptions(
                profile=PROFILE, chunk_size=chunk_size or CHUNK_SIZE,
                # level 1: a third faster than the default 3, files as small
                # (BENCHMARKS.md, "Run log encoding")
                compression=MCAPCompression.Zstd, compression_level=1,
                # compress in the caller's thread: its time is then in the recorder's
                # `seconds`, and the control loop keeps the other cores
                compression_threads=0))
        self._writer.write_metadata("run", {
            "start_time_ns": str(start_ns),
            "start_time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(start_ns / 1e9))
            + f".{start_ns % 1_000_000_000 // 1_000_000:03d}Z",
            "log_time": "epoch ns: start_time_ns + the run's clock"})
        for name, values in metadata.items():
            self._writer.write_metadata(name, {k: str(v) for k, v in values.items()})
        self._flush_every = flush_every_s
        self._last_flush = time.perf_counter()
        self._finished = False

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = make_channel(topic, self._context)
        ch.log(data, log_time=log_time_ns)

    def replay_wanted(self) -> bool:
        return False  # a file is read from its start

    def flush(self) -> None:
        now = time.perf_counter()
        if now - self._last_flush >= self._flush_every:
            self._writer.flush()
            self._last_flush = now

    def finish(self, summary: dict | None) -> None:
        if self._finished:
            return
        self._finished = True
        try:
            if summary is not None:
                self._writer.write_metadata(
                    "summary", {k: json.dumps(v) for k, v in summary.items()})
        finally:
            self._writer.close()
            for ch in self._channels.values():
                ch.close()
