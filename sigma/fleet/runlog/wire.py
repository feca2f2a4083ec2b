"""Protobuf encoding of many records at once, for the log's per-tick channels.

A message whose only variable part is a repeated field of fixed-size records (the transforms of
`foxglove.FrameTransforms`, the robots of `sigma.RobotStates`) is a concatenation of one
framed record per element: `tag, length, body`. `Records` encodes a single prototype record
with the protobuf library (or the Foxglove SDK), with a distinct sentinel in every variable
field, finds where each sentinel landed, and then writes N records as one numpy array: the
prototype tiled N times, each column copied into its slot. The bytes decode, with the official
schema, to the same message the library would write (zeros are written explicitly, which
proto3 readers take as the default); `tests/fleet/test_wire.py` checks that against the
libraries' own encoding.

About 20 us for 32 transforms where building the SDK's message objects takes about 110 us
(BENCHMARKS.md, "Run log encoding").
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable, Mapping, Sequence

import numpy as np

Prototype = Callable[[Mapping[str, float], Mapping[str, bool], Mapping[str, str]], bytes]
"""Encodes one framed record given a value for every double/fixed32 slot, bool and string."""


def _double_sentinel(k: int) -> float:
    return math.ldexp(1.0 + (k + 1) / 4096.0, -987)


def _fixed32_sentinel(k: int) -> int:
    return 0xA5C30000 + 7 * k + 1


class Records:
    """Encoder of N framed records of one layout: doubles, fixed32s, bools and fixed-length
    strings at fixed offsets.

    `make(values, flags, strings)` must encode ONE framed record (the outer message holding
    just that record) from `values` (a float for every name in `doubles` and an int for every
    name in `fixed32`), `flags` (every name in `bools`) and `strings` (every name in
    `strings`, with the length given there). Every record must have that size whatever the
    values: only fixed-width fields vary."""

    def __init__(self, make: Prototype, doubles: Sequence[str] = (),
                 fixed32: Sequence[str] = (), bools: Sequence[str] = (),
                 strings: Mapping[str, int] | None = None) -> None:
        strings = dict(strings or {})
        values: dict[str, float] = {n: _double_sentinel(k) for k, n in enumerate(doubles)}
        values.update({n: _fixed32_sentinel(k) for k, n in enumerate(fixed32)})
        texts = {n: chr(1 + k) * length for k, (n, length) in enumerate(strings.items())}
        flags = dict.fromkeys(bools, True)
        proto = make(values, flags, texts)
        self.size = len(proto)
        self.prototype = proto
        """The sentinel record (to find a constant part, such as a timestamp, in it)."""
        self._proto = np.frombuffer(proto, dtype=np.uint8)
        self._doubles = {n: self._find(proto, struct.pack("<d", values[n]), n) for n in doubles}
        self._fixed32 = {n: self._find(proto, struct.pack("<I", values[n]), n) for n in fixed32}
        self._strings = {n: (self._find(proto, texts[n].encode(), n), strings[n])
                         for n in strings}
        # A bool is written only when true: where it lands is where the record without it
        # first differs, past the frame's tag and length (the length differs); its value is
        # the last byte of what is missing there.
        self._bools = {}
        head = _frame_header(proto)
        for n in bools:
            other = make(values, {**flags, n: False}, texts)
            skip = _frame_header(other)
            body, other_body = proto[head:], other[skip:]
            at = head + next((i for i, (a, b) in enumerate(zip(body, other_body, strict=False))
                              if a != b), len(other_body))
            removed = len(body) - len(other_body)  # its tag and its value, 1
            if not 2 <= removed <= 6 or proto[at + removed - 1] != 1:
                raise ValueError(f"bool {n}: not a one-byte varint at a fixed place")
            self._bools[n] = at + removed - 1
        self._dtype = self._layout()
        self._runs = self._runs()

    @staticmethod
    def _find(proto: bytes, needle: bytes, name: str) -> int:
        at = proto.find(needle)
        if at < 0 or proto.find(needle, at + 1) >= 0:
            raise ValueError(f"field {name}: its sentinel is not found exactly once")
        return at

    def add_bytes_slot(self, name: str, at: int, length: int) -> None:
        """A slot of `length` bytes at `at` (found in `prototype` by the caller, say a
        timestamp's encoding), given per record to `encode` under `strings`."""
        self._strings[name] = (at, length)
        self._dtype = self._layout()

    def _layout(self) -> np.dtype:
        """The record as a numpy structured type: every slot a field at its offset."""
        names, formats, offsets = [], [], []
        for table, fmt in ((self._doubles, "<f8"), (self._fixed32, "<u4"),
                           (self._bools, "u1")):
            for name, at in table.items():
                names.append(name), formats.append(fmt), offsets.append(at)
        for name, (at, length) in self._strings.items():
            names.append(name), formats.append(("u1", (length,))), offsets.append(at)
        return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                         "itemsize": self.size})

    def _runs(self) -> list[tuple[int, int, int, int]]:
        """The double slots, in their declared order, as runs evenly spaced in the record
        (consecutive fields: tag and value each): (first column, columns, offset, step)."""
        runs: list[tuple[int, int, int, int]] = []
        for k, at in enumerate(self._doubles.values()):
            if runs:
                first, count, start, step = runs[-1]
                if count == 1 and at > start:
                    runs[-1] = (first, 2, start, at - start)
                    continue
                if count > 1 and at == start + count * step:
                    runs[-1] = (first, count + 1, start, step)
                    continue
            runs.append((k, 1, at, 8))
        return runs

    def encode(self, n: int, doubles: Mapping[str, np.ndarray] | np.ndarray | None = None,
               fixed32: Mapping[str, np.ndarray] | None = None,
               bools: Mapping[str, np.ndarray] | None = None,
               strings: Mapping[str, np.ndarray] | None = None) -> bytes:
        """N records; every column has N entries (`strings`: an (N, length) uint8 array, or
        one (length,) row for every record). Every slot must be given. `doubles` may be an
        (N, doubles) array, its columns in the order the doubles were declared: each run of
        evenly spaced slots is then written in one strided copy."""
        if n == 0:
            return b""
        raw = np.empty((n, self.size), dtype=np.uint8)
        raw[:] = self._proto
        rec = raw.reshape(-1).view(self._dtype)
        given = 0
        if isinstance(doubles, np.ndarray):
            if doubles.shape != (n, len(self._doubles)):
                raise ValueError(f"doubles: shape {doubles.shape}, expected "
                                 f"{(n, len(self._doubles))}")
            for first, count, at, step in self._runs:
                np.ndarray((n, count), dtype="<f8", buffer=raw, offset=at,
                           strides=(self.size, step))[:] = doubles[:, first:first + count]
            given, doubles = len(self._doubles), None
        for table in (doubles, fixed32, bools, strings):
            for name, column in (table or {}).items():
                rec[name] = column
        given += sum(len(t or {}) for t in (doubles, fixed32, bools, strings))
        if given != len(self._dtype.names):
            raise ValueError(f"{len(self._dtype.names)} slots, {given} columns given")
        return raw.tobytes()


def _frame_header(record: bytes) -> int:
    """Bytes of a framed record's tag and length varints."""
    at = 0
    for _ in range(2):
        while record[at] & 0x80:
            at += 1
        at += 1
    return at


def unframe(data: bytes) -> tuple[bytes, bytes]:
    """A message that holds one length-delimited field and nothing else: (the field's tag,
    its body)."""
    head = _frame_header(data)
    tag_end = 0
    while data[tag_end] & 0x80:
        tag_end += 1
    tag = data[:tag_end + 1]
    if len(data) - head != _read_varint(data, tag_end + 1) or tag[0] & 7 != 2:
        raise ValueError("not one length-delimited field")
    return tag, data[head:]


def frame(tag: bytes, body: bytes) -> bytes:
    """A length-delimited field: tag, length, body."""
    return tag + varint(len(body)) + body


def _read_varint(data: bytes, at: int) -> int:
    value = shift = 0
    while True:
        byte = data[at]
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value
        at, shift = at + 1, shift + 7


def varint(value: int) -> bytes:
    """Protobuf's base-128 varint of a non-negative integer."""
    if value < 0:
        raise ValueError(f"varint of {value}: negative")
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


@functools.lru_cache(maxsize=4)
def _seconds_field(sec: int) -> bytes:
    return b"\x08" + varint(sec) if sec else b""


def timestamp_body(ns: int) -> bytes:
    """The fields of a `google.protobuf.Timestamp` of `ns` epoch nanoseconds as protobuf
    writes them (a zero field is left out)."""
    sec, nsec = divmod(ns, 1_000_000_000)
    return _seconds_field(sec) + (b"\x10" + varint(nsec) if nsec else b"")


def fixed_strings(texts: Sequence[str]) -> np.ndarray:
    """Equal-length ASCII strings as an (N, length) uint8 array, for `Records.encode`."""
    lengths = {len(s) for s in texts}
    if not texts:
        return np.zeros((0, 0), dtype=np.uint8)
    if len(lengths) > 1:
        raise ValueError(f"strings of different lengths: {sorted(lengths)}")
    return np.frombuffer("".join(texts).encode("ascii"), dtype=np.uint8).reshape(
        len(texts), -1)
