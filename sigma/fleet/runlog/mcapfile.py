"""The run log's file: an MCAP file written by the Foxglove SDK in its own logging context, one
of the recorder's sinks (`Sink`). zstd chunks; a chunk is closed and pushed to the file at
least every `flush_every_s` of wall time, so that a killed run loses at most that much and its
file stays readable by a streaming reader; `finish` writes the summary and the index.

The file is opened here, never through a symbolic link (O_NOFOLLOW), and handed to the SDK as
a file object, so that a failing write (a full disk, the file size limit) is known by its
cause. A log that cannot be written does not stop the run: the failure is said once on stderr,
the run goes on (its robots are stopped as usual and its summary made), and the summary says
the log is missing (`log` None, `log_error` why), as it does where the file was removed
during the run.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Protocol

import foxglove
from foxglove import Channel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from sigma.paths import write_error_reason

from .channels import PROFILE, make_channel

CHUNK_SIZE = 256 * 1024
"""Uncompressed bytes per MCAP chunk (the default of `McapFile`)."""


class Sink(Protocol):
    """Where the recorder's encoded messages go: the log file (`McapFile`), a live view
    (`sigma.fleet.runlog.live.LiveView`). A sink knows nothing of the others."""

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One encoded message of `topic` (a channel of `channels.TOPICS`)."""

    def replay_wanted(self) -> set[str]:
        """The topics a viewer subscribed to since the last call (empty: none): the recorder
        then sends what it has of them among the static and latched channels again."""

    def flush(self) -> None:
        """A batch was written: push what is buffered, if due."""

    def finish(self, summary: dict | None) -> None:
        """The run is over (`summary`: its summary, None where it failed)."""


class _File:
    """The log's file as the SDK writes it: the first OSError of a write is kept (the SDK's own
    error says only "I/O error")."""

    def __init__(self, fd: int) -> None:
        self.file = os.fdopen(fd, "wb", buffering=2**16)
        self.error: OSError | None = None

    def _call(self, method, *args):
        try:
            return method(*args)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def write(self, data) -> int:
        return self._call(self.file.write, data)

    def seek(self, *args) -> int:
        return self._call(self.file.seek, *args)

    def flush(self) -> None:
        self._call(self.file.flush)


class McapFile:
    """The run's MCAP file at `path`: the run's start and `metadata` (name -> {key: value})
    first, the summary last. ValueError where the file cannot be opened (a symbolic link, a
    folder that does not exist); a write that fails later is `error`."""

    def __init__(self, path: str | Path, metadata: dict[str, dict], start_ns: int,
                 chunk_size: int | None = None, flush_every_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.error: str | None = None
        """Why the log could not be written (None while it is)."""
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC
                         | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0), 0o666)
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot write the run log "
                             f"({write_error_reason(exc)})") from None
        self._file = _File(fd)
        self._identity = _identity(os.fstat(fd))
        self._context = foxglove.Context()
        self._channels: dict[str, Channel] = {}
        self._writer = foxglove.open_mcap(
            self._file, context=self._context,
            writer_options=MCAPWriteOptions(
                profile=PROFILE, chunk_size=chunk_size or CHUNK_SIZE,
                # level 1: a third faster than the default 3, files as small
                # (BENCHMARKS.md, "Run log encoding")
                compression=MCAPCompression.Zstd, compression_level=1,
                # compress in the caller's thread: its time is then in the recorder's
                # `seconds`, and the control loop keeps the other cores
                compression_threads=0))
        self._flush_every = flush_every_s
        self._last_flush = time.perf_counter()
        self._finished = False
        self._guarded(self._writer.write_metadata, "run", {
            "start_time_ns": str(start_ns),
            "start_time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(start_ns / 1e9))
            + f".{start_ns % 1_000_000_000 // 1_000_000:03d}Z",
            "log_time": "epoch ns: start_time_ns + the run's clock"})
        for name, values in metadata.items():
            self._guarded(self._writer.write_metadata, name,
                          {k: str(v) for k, v in values.items()})

    def _guarded(self, method, *args) -> None:
        """A call into the writer; the first failure is kept and said, and ends the writing
        (the SDK refuses every write after a failed one)."""
        if self.error is not None:
            return
        try:
            method(*args)
        except (RuntimeError, OSError) as exc:
            self._failed(exc)

    def _failed(self, exc: Exception) -> None:
        if self.error is not None:
            return
        cause = self._file.error
        self.error = write_error_reason(cause) if cause is not None else str(exc)
        print(f"error: {self.path}: the run log cannot be written ({self.error}); the run "
              f"goes on without it", file=sys.stderr, flush=True)

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        if self.error is not None:
            return
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = make_channel(topic, self._context)
        try:
            ch.log(data, log_time=log_time_ns)
        except (RuntimeError, OSError) as exc:
            self._failed(exc)

    def replay_wanted(self) -> set[str]:
        return set()  # a file is read from its start

    def flush(self) -> None:
        now = time.perf_counter()
        if now - self._last_flush >= self._flush_every:
            self._guarded(self._writer.flush)
            self._last_flush = now

    def finish(self, summary: dict | None) -> None:
        """Write `summary` and close the file; where the log could not be written, or is no
        longer at its path, `summary` says so (`log` None, `log_error` why)."""
        if self._finished:
            return
        self._finished = True
        try:
            if summary is not None:
                self._guarded(self._writer.write_metadata, "summary",
                              {k: json.dumps(v) for k, v in summary.items()})
        finally:
            for close in (self._writer.close, *(ch.close for ch in self._channels.values()),
                          self._file.file.close):
                try:  # each, whatever the one before did
                    close()
                except (RuntimeError, OSError) as exc:
                    self._failed(exc)
        if self.error is None:
            self.error = self._moved()
        if summary is not None and self.error is not None and summary.get("log"):
            summary["log_error"] = f"{summary['log']}: {self.error}"
            summary["log"] = None

    def _moved(self) -> str | None:
        """Why the log is not at its path any more (None where it is)."""
        try:
            here = _identity(os.stat(self.path, follow_symlinks=False))
        except FileNotFoundError:
            return "the file was removed during the run (its folder too?)"
        except OSError as exc:
            return f"the file cannot be found again ({exc.strerror})"
        return None if here == self._identity else \
            "another file took its place during the run"


def _identity(st: os.stat_result) -> tuple[int, int]:
    return st.st_dev, st.st_ino
