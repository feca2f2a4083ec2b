"""The robot command link: one 32-byte UDP datagram per robot per fleet tick.

The fleet sends each robot its body twist (vx, vy forward/left in m/s, wz in rad/s); the robot
applies it for the packet's time-to-live and stops when commands stop. The wire format and the
receiver's semantics are specified in ``hw_bridge/PROTOCOL.md``; this module is the reference
implementation of both ends:

- :func:`encode`, :func:`decode`, :func:`encode_many` (vectorized, one fleet tick),
- :class:`CommandSender`, the fleet side (one UDP socket for all robots),
- :class:`RobotReceiver`, the robot side (non-blocking; TTL, sequence numbers, E-STOP latch).

It depends on numpy and the standard library only (nothing from ``sigma``), so that it can be
copied onto a robot's companion computer as is.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

import numpy as np

logger = logging.getLogger(__name__)

MAGIC = b"SGCL"
VERSION = 1
PACKET_SIZE = 32
FLAG_ESTOP = 0x01  # stop now and latch until a RESUME
FLAG_RESUME = 0x02  # clear a latched E-STOP; then an ordinary command
KNOWN_FLAGS = FLAG_ESTOP | FLAG_RESUME
SEQ_MODULUS = 1 << 32
SEQ_HALF = 1 << 31
MAX_ROBOT_ID = 0xFFFF
MAX_TTL_MS = 0xFFFF
DEFAULT_TTL_S = 0.3

# <: little-endian, no padding. magic, version, flags, robot id, seq, ttl_ms, reserved, vx vy wz.
_HEADER = struct.Struct("<4sBBHIHH3f")
_CRC = struct.Struct("<I")
_CRC_OFFSET = _HEADER.size  # 28
assert _CRC_OFFSET + _CRC.size == PACKET_SIZE

#: The same layout as a numpy structured dtype (packed, little-endian): one record per packet.
PACKET_DTYPE = np.dtype(
    [
        ("magic", "S4"),
        ("version", "u1"),
        ("flags", "u1"),
        ("robot_id", "<u2"),
        ("seq", "<u4"),
        ("ttl_ms", "<u2"),
        ("reserved", "<u2"),
        ("twist", "<f4", (3,)),
        ("crc", "<u4"),
    ]
)
assert PACKET_DTYPE.itemsize == PACKET_SIZE


class Reason(StrEnum):
    """Why a datagram was refused: the keys of :attr:`RobotReceiver.rejected`."""

    WRONG_SIZE = "wrong_size"
    BAD_MAGIC = "bad_magic"
    UNSUPPORTED_VERSION = "unsupported_version"
    CRC_MISMATCH = "crc_mismatch"
    ESTOP_AND_RESUME = "estop_and_resume"
    UNKNOWN_FLAGS = "unknown_flags"
    RESERVED_NONZERO = "reserved_nonzero"
    TTL_ZERO = "ttl_zero"
    NON_FINITE_TWIST = "non_finite_twist"
    OUT_OF_RANGE = "out_of_range"  # encoding only: a field does not fit its wire type
    OTHER_ROBOT = "other_robot"
    OLD_SEQ = "old_seq"
    DUPLICATE_SEQ = "duplicate_seq"


class CommandLinkError(ValueError):
    """A packet that cannot be encoded or decoded; ``reason`` says which rule it breaks."""

    def __init__(self, reason: Reason, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class CommandPacket:
    """One decoded packet. Twist in the body frame: x forward, y left, z up."""

    robot_id: int
    seq: int
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    ttl_ms: int = round(DEFAULT_TTL_S * 1000)
    flags: int = 0

    @property
    def twist(self) -> np.ndarray:
        return np.array([self.vx, self.vy, self.wz])

    @property
    def ttl_s(self) -> float:
        return self.ttl_ms / 1000.0

    @property
    def estop(self) -> bool:
        return bool(self.flags & FLAG_ESTOP)

    @property
    def resume(self) -> bool:
        return bool(self.flags & FLAG_RESUME)


def seq_newer(seq: int, last: int) -> bool:
    """Serial-number arithmetic (RFC 1982, 32 bits): is ``seq`` newer than ``last``?"""
    return 0 < (seq - last) % SEQ_MODULUS < SEQ_HALF


# ----------------------------------------------------------------------------- encoding


def _int_array(name: str, values, n: int) -> np.ndarray:
    arr = np.asarray(values)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise CommandLinkError(Reason.OUT_OF_RANGE, f"{name} must be integers, got {arr.dtype}")
    arr = np.broadcast_to(arr.astype(np.int64), (n,))
    return arr


def _validated(robot_ids, seqs, twists, ttl_ms, flags):
    """Check every field against its wire type and the decoder's rules; return the arrays."""
    ids = np.asarray(robot_ids)
    if ids.ndim != 1:
        raise CommandLinkError(Reason.OUT_OF_RANGE, f"robot_ids must be 1-D, got shape {ids.shape}")
    n = len(ids)
    ids = _int_array("robot_ids", ids, n)
    seq = _int_array("seqs", seqs, n)
    ttl = _int_array("ttl_ms", ttl_ms, n)
    flg = _int_array("flags", flags, n)
    tw = np.asarray(twists, dtype=np.float64)
    if tw.shape != (n, 3):
        raise CommandLinkError(Reason.OUT_OF_RANGE, f"twists must be ({n}, 3), got {tw.shape}")

    def first_bad(mask: np.ndarray) -> int:
        return int(ids[int(np.argmax(mask))])

    for name, arr, hi in (("robot id", ids, MAX_ROBOT_ID), ("seq", seq, SEQ_MODULUS - 1),
                          ("ttl_ms", ttl, MAX_TTL_MS), ("flags", flg, 0xFF)):
        bad = (arr < 0) | (arr > hi)
        if bad.any():
            i = int(np.argmax(bad))
            raise CommandLinkError(
                Reason.OUT_OF_RANGE, f"{name} {int(arr[i])} out of range 0..{hi} (robot {ids[i]})"
            )
    if (ttl == 0).any():
        raise CommandLinkError(Reason.TTL_ZERO, f"ttl_ms 0 for robot {first_bad(ttl == 0)}")
    both = (flg & KNOWN_FLAGS) == KNOWN_FLAGS
    if both.any():
        raise CommandLinkError(
            Reason.ESTOP_AND_RESUME, f"both E-STOP and RESUME set for robot {first_bad(both)}"
        )
    unknown = (flg & ~KNOWN_FLAGS) != 0
    if unknown.any():
        raise CommandLinkError(
            Reason.UNKNOWN_FLAGS, f"unknown flag bits for robot {first_bad(unknown)}"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        tw32 = tw.astype(np.float32)  # a value beyond float32's range becomes inf here
    nonfinite = ~np.isfinite(tw32).all(axis=1)
    if nonfinite.any():
        i = int(np.argmax(nonfinite))
        raise CommandLinkError(
            Reason.NON_FINITE_TWIST,
            f"non-finite twist {tw[i].tolist()} for robot {int(ids[i])} (float32 on the wire)",
        )
    return ids, seq, ttl, flg, tw32


def encode(packet: CommandPacket) -> bytes:
    """The 32 bytes on the wire for one packet (raises CommandLinkError if it is invalid)."""
    ids, seq, ttl, flg, tw32 = _validated(
        [packet.robot_id], [packet.seq], [[packet.vx, packet.vy, packet.wz]],
        [packet.ttl_ms], [packet.flags],
    )
    body = _HEADER.pack(
        MAGIC, VERSION, int(flg[0]), int(ids[0]), int(seq[0]), int(ttl[0]), 0,
        *(float(v) for v in tw32[0]),
    )
    return body + _CRC.pack(zlib.crc32(body))


def encode_many(robot_ids, seqs, twists, ttl_ms, flags=0) -> list[bytes]:
    """One packet per robot for a fleet tick, packed through a numpy structured array.

    ``robot_ids`` and ``seqs`` are (n,), ``twists`` (n, 3); ``ttl_ms`` and ``flags`` are scalars
    or (n,). Element i of the result equals ``encode(CommandPacket(robot_ids[i], ...))``.
    """
    ids, seq, ttl, flg, tw32 = _validated(robot_ids, seqs, twists, ttl_ms, flags)
    n = len(ids)
    if n == 0:
        return []
    rec = np.zeros(n, dtype=PACKET_DTYPE)
    rec["magic"] = MAGIC
    rec["version"] = VERSION
    rec["flags"] = flg
    rec["robot_id"] = ids
    rec["seq"] = seq
    rec["ttl_ms"] = ttl
    rec["twist"] = tw32
    raw = rec.view(np.uint8).reshape(n, PACKET_SIZE)
    rec["crc"] = [zlib.crc32(row) for row in raw[:, :_CRC_OFFSET]]
    buf = rec.tobytes()
    return [buf[i : i + PACKET_SIZE] for i in range(0, n * PACKET_SIZE, PACKET_SIZE)]


def decode(data: bytes) -> CommandPacket:
    """Parse and validate one datagram; raises CommandLinkError naming what is wrong.

    Checks, in this order: size, magic, version, CRC, flags, reserved field, ttl, twist.
    """
    n = len(data)
    if n != PACKET_SIZE:
        raise CommandLinkError(Reason.WRONG_SIZE, f"wrong size: {n} bytes, expected {PACKET_SIZE}")
    magic, version, flags, robot_id, seq, ttl_ms, reserved, vx, vy, wz = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise CommandLinkError(Reason.BAD_MAGIC, f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise CommandLinkError(
            Reason.UNSUPPORTED_VERSION, f"unsupported version {version}, expected {VERSION}"
        )
    (crc,) = _CRC.unpack_from(data, _CRC_OFFSET)
    computed = zlib.crc32(memoryview(data)[:_CRC_OFFSET])
    if crc != computed:
        raise CommandLinkError(
            Reason.CRC_MISMATCH,
            f"CRC mismatch: packet says {crc:#010x}, bytes give {computed:#010x}",
        )
    if flags & FLAG_ESTOP and flags & FLAG_RESUME:
        raise CommandLinkError(Reason.ESTOP_AND_RESUME, "both E-STOP and RESUME flags set")
    if flags & ~KNOWN_FLAGS:
        raise CommandLinkError(Reason.UNKNOWN_FLAGS, f"unknown flag bits {flags:#04x}")
    if reserved:
        raise CommandLinkError(Reason.RESERVED_NONZERO, f"reserved field is {reserved}, not 0")
    if ttl_ms == 0:
        raise CommandLinkError(Reason.TTL_ZERO, "ttl 0 ms (must be 1..65535)")
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
        raise CommandLinkError(Reason.NON_FINITE_TWIST, f"non-finite twist {[vx, vy, wz]}")
    return CommandPacket(robot_id, seq, vx, vy, wz, ttl_ms, flags)


# ----------------------------------------------------------------------------- fleet side


class CommandSender:
    """Sends each robot its twist over one UDP socket; never raises on a failed send.

    ``addresses`` maps robot id to (IPv4 address, port). Each robot's sequence numbers start at
    ``first_seq``, by default the wall clock in milliseconds mod 2**32: a restarted fleet then
    continues ahead of its predecessor's numbers (see PROTOCOL.md, "Sequence numbers").
    Thread-safe: ``estop`` may be called from a watchdog thread while a tick calls ``send``.
    """

    def __init__(
        self,
        addresses: Mapping[int, tuple[str, int]],
        ttl_s: float = DEFAULT_TTL_S,
        sock: socket.socket | None = None,
        first_seq: int | None = None,
    ):
        for rid in addresses:
            if not 0 <= int(rid) <= MAX_ROBOT_ID:
                raise ValueError(f"robot id {rid} out of range 0..{MAX_ROBOT_ID}")
        ttl_ms = round(ttl_s * 1000)
        if not 1 <= ttl_ms <= MAX_TTL_MS:
            raise ValueError(f"ttl_s {ttl_s} out of range 0.001..{MAX_TTL_MS / 1000}")
        if first_seq is None:
            first_seq = int(time.time() * 1000)
        self.ttl_ms = ttl_ms
        self._addresses = {int(rid): (str(a[0]), int(a[1])) for rid, a in addresses.items()}
        self._known = np.array(sorted(self._addresses), dtype=np.int64)
        # indexed by robot id: a tick's bookkeeping is one gather and one scatter
        self._next_seq = np.zeros(MAX_ROBOT_ID + 1, dtype=np.int64)
        self._next_seq[self._known] = first_seq % SEQ_MODULUS
        self._owns_sock = sock is None
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)  # a full send buffer is a failed send, not a stalled tick
        self._sock = sock
        self._lock = threading.Lock()
        self._failing: set[int] = set()
        self.sent = 0
        self.send_errors = 0

    @property
    def addresses(self) -> dict[int, tuple[str, int]]:
        return dict(self._addresses)

    def next_seq(self, robot_id: int) -> int:
        """The sequence number the next packet to ``robot_id`` will carry."""
        if robot_id not in self._addresses:
            raise KeyError(f"no address for robot {robot_id}")
        return int(self._next_seq[robot_id])

    def next_seqs(self, robot_ids: np.ndarray) -> np.ndarray:
        """`next_seq` of each robot (ids with an address)."""
        return self._next_seq[np.asarray(robot_ids, dtype=np.int64)].copy()

    def send(self, robot_ids: Iterable[int], twists) -> int:
        """One command per robot (twists (n, 3): vx, vy, wz); returns how many went out."""
        ids = np.asarray(list(robot_ids) if not isinstance(robot_ids, np.ndarray) else robot_ids)
        tw = np.asarray(twists, dtype=np.float64)
        if ids.ndim == 1 and len(ids) == 0 and tw.size == 0:
            return 0
        if ids.ndim != 1 or tw.shape != (len(ids), 3):
            raise ValueError(f"need robot_ids (n,) and twists (n, 3); got {ids.shape}, {tw.shape}")
        if not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"robot_ids must be integers, got {ids.dtype}")
        unknown = ids[~np.isin(ids, self._known)]
        if len(unknown):
            raise ValueError(f"no address for robot(s) {unknown.tolist()}")
        if len(np.unique(ids)) != len(ids):
            raise ValueError(f"robot ids repeated in one send: {ids.tolist()}")
        with np.errstate(over="ignore", invalid="ignore"):
            bad = ~np.isfinite(tw.astype(np.float32)).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"non-finite twist {tw[i].tolist()} for robot {int(ids[i])}")
        return self._send(ids, tw, 0)

    def estop(self, repeat: int = 3) -> int:
        """E-STOP to every robot, ``repeat`` times (UDP may drop one); returns packets sent."""
        return self._broadcast(FLAG_ESTOP, repeat)

    def resume(self, repeat: int = 3) -> int:
        """RESUME (zero twist) to every robot, ``repeat`` times; returns packets sent."""
        return self._broadcast(FLAG_RESUME, repeat)

    def close(self) -> None:
        if self._owns_sock:
            self._sock.close()

    def __enter__(self) -> CommandSender:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _broadcast(self, flags: int, repeat: int) -> int:
        ids = np.array(sorted(self._addresses), dtype=np.int64)
        tw = np.zeros((len(ids), 3))
        return sum(self._send(ids, tw, flags) for _ in range(max(1, repeat)))

    def _send(self, ids: np.ndarray, twists: np.ndarray, flags: int) -> int:
        with self._lock:
            ids = ids.astype(np.int64)
            seqs = self._next_seq[ids]
            packets = encode_many(ids, seqs, twists, self.ttl_ms, flags)
            self._next_seq[ids] = (seqs + 1) % SEQ_MODULUS
            ok = 0
            for rid, packet in zip(ids.tolist(), packets, strict=True):
                address = self._addresses[rid]
                try:
                    self._sock.sendto(packet, address)
                except OSError as e:
                    self.send_errors += 1
                    if rid in self._failing:
                        logger.debug("send to robot %d at %s failed: %s", rid, address, e)
                    else:
                        self._failing.add(rid)
                        logger.warning("send to robot %d at %s failed: %s", rid, address, e)
                    continue
                ok += 1
                if rid in self._failing:
                    self._failing.discard(rid)
                    logger.info("send to robot %d at %s works again", rid, address)
            self.sent += ok
            return ok


# ----------------------------------------------------------------------------- robot side

CommandState = Literal["idle", "active", "expired", "estop"]

_RECV_BUFFER = 65536  # larger than any datagram, so that an oversized one is seen whole
_MAX_DATAGRAMS_PER_POLL = 4096  # a flood cannot keep poll() from returning


@dataclass(frozen=True, eq=False)
class Command:
    """What the robot should apply now.

    ``twist`` (3,): vx, vy (m/s), wz (rad/s), zero unless ``state`` is "active". ``seq`` and
    ``age_s`` describe the newest accepted packet (None and inf before any).
    """

    twist: np.ndarray
    state: CommandState
    seq: int | None = None
    age_s: float = math.inf


class RobotReceiver:
    """The robot end: a non-blocking UDP socket and the TTL / sequence / E-STOP state machine.

    Call :meth:`poll` at the control rate; it never blocks and never raises on bad input.
    Times come from ``clock`` (seconds, monotonic); a packet's reception time is the clock at the
    poll that drained it.
    """

    def __init__(
        self,
        robot_id: int,
        bind: tuple[str, int] = ("0.0.0.0", 0),
        clock: Callable[[], float] = time.monotonic,
    ):
        if not 0 <= robot_id <= MAX_ROBOT_ID:
            raise ValueError(f"robot id {robot_id} out of range 0..{MAX_ROBOT_ID}")
        self.robot_id = robot_id
        self._clock = clock
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(bind)
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self.address: tuple[str, int] = self._sock.getsockname()
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self._last_seq: int | None = None
        self._last_rx: float | None = None  # reception time of the newest accepted packet
        self._command: CommandPacket | None = None  # newest command while not latched
        self._command_rx = 0.0
        self._estop = False

    @property
    def estopped(self) -> bool:
        return self._estop

    def poll(self) -> Command:
        """Drain pending datagrams, then return the twist to apply now."""
        now = self._clock()
        for _ in range(_MAX_DATAGRAMS_PER_POLL):
            try:
                data, source = self._sock.recvfrom(_RECV_BUFFER)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. an ICMP error reported on the socket
                logger.debug("receive error: %s", e)
                break
            self.handle(data, now, source)
        return self.current(now)

    def handle(self, data: bytes, now: float, source: object = None) -> bool:
        """Process one datagram received at ``now``; returns whether it was accepted."""
        try:
            packet = decode(data)
        except CommandLinkError as e:
            return self._reject(e.reason, source, str(e))
        if packet.robot_id != self.robot_id:
            return self._reject(Reason.OTHER_ROBOT, source, f"packet for robot {packet.robot_id}")
        newer = self._last_seq is None or seq_newer(packet.seq, self._last_seq)
        if not newer and not packet.estop:
            reason = Reason.DUPLICATE_SEQ if packet.seq == self._last_seq else Reason.OLD_SEQ
            return self._reject(reason, source, f"seq {packet.seq} after {self._last_seq}")
        # An E-STOP is obeyed even when it arrives late or twice: stopping is always safe.
        self.accepted += 1
        self._last_rx = now
        if newer:
            self._last_seq = packet.seq
        if packet.estop:
            if not self._estop:
                logger.info("E-STOP (seq %d)", packet.seq)
            self._estop = True
            self._command = None
        elif packet.resume or not self._estop:
            if packet.resume and self._estop:
                logger.info("RESUME (seq %d)", packet.seq)
            self._estop = False
            self._command = packet
            self._command_rx = now
        # else: an ordinary command while latched: its seq counts, its twist is discarded.
        return True

    def current(self, now: float | None = None) -> Command:
        """The twist to apply at ``now`` (default: the clock) without reading the socket."""
        if now is None:
            now = self._clock()
        age = math.inf if self._last_rx is None else now - self._last_rx
        zero = np.zeros(3)
        if self._estop:
            return Command(zero, "estop", self._last_seq, age)
        if self._command is None:
            return Command(zero, "idle", self._last_seq, age)
        if now < self._command_rx + self._command.ttl_s:
            return Command(self._command.twist, "active", self._last_seq, age)
        return Command(zero, "expired", self._last_seq, age)

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> RobotReceiver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _reject(self, reason: Reason, source: object, detail: str) -> bool:
        self.rejected[str(reason)] += 1
        logger.debug("robot %d dropped a datagram from %s: %s", self.robot_id, source, detail)
        return False
