"""The robot command link, version 2: one signed 48-byte UDP datagram per robot per fleet tick.

The fleet sends each robot its body twist (vx, vy forward/left in m/s, wz in rad/s); the robot
applies it for the packet's time-to-live and stops when commands stop. Every packet carries an
HMAC-SHA256 tag (truncated to 128 bits) under a key the fleet and the robot share, and a
timestamp (microseconds since the Unix epoch on the sender's clock) that must increase per robot
and lie within the robot's acceptance window of its own clock, as MAVLink 2 signs its messages.
So a forged packet is dropped, a captured one replayed later is older than the newest (after a
robot restart: outside the window once older than it; inside, it is at most one more copy of
a command of its TTL, PROTOCOL.md), and only authenticated packets move the robot's newest
timestamp: a forged far-future number locks nobody out. An E-STOP that fails
the signature is still obeyed (fail-safe; PROTOCOL.md says why); a RESUME needs a valid one.

The wire format and the receiver's semantics are specified in ``hw_bridge/PROTOCOL.md``; this
module is the reference implementation of both ends:

- :func:`encode`, :func:`decode`, :func:`encode_many` (vectorized, one fleet tick),
- :class:`CommandSender`, the fleet side (one UDP socket for all robots),
- :class:`RobotReceiver`, the robot side (non-blocking; TTL, timestamps, E-STOP latch),
- :func:`load_key`, :func:`write_key` (``python -m hw_bridge.keygen FILE``).

A link without a key is an explicit choice (``key=INSECURE``, ``--insecure``): its tag is the
HMAC under the empty key (it still catches corrupted packets), and both ends log a warning.

It depends on numpy and the standard library only (nothing from ``sigma``), so that it can be
copied onto a robot's companion computer as is.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import os
import secrets
import select
import socket
import stat
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Literal

import numpy as np

logger = logging.getLogger(__name__)

MAGIC = b"SGCL"
VERSION = 2
BODY_SIZE = 32
TAG_SIZE = 16  # HMAC-SHA256 truncated to its first 128 bits
PACKET_SIZE = BODY_SIZE + TAG_SIZE
KEY_SIZE = 32
INSECURE = b""
"""The key of a link run without one (an explicit choice): the HMAC under the empty key."""
FLAG_ESTOP = 0x01  # stop now and latch until a RESUME
FLAG_RESUME = 0x02  # clear a latched E-STOP; then an ordinary command
KNOWN_FLAGS = FLAG_ESTOP | FLAG_RESUME
MAX_ROBOT_ID = 0xFFFF
MAX_TTL_MS = 1000
"""The longest time-to-live a packet may carry (1 s): what a replayed or last command can cost."""
MAX_STAMP = (1 << 64) - 1
DEFAULT_TTL_S = 0.3
DEFAULT_WINDOW_S = 2.0
"""How far a packet's timestamp may be from the robot's clock (either way). Fleet and robots
keep their clocks within a few ms of each other (NTP / chrony); a captured packet replays after
a robot restart only within this window of its capture, and then only as one more command of
at most its TTL."""

MAX_WINDOW_S = 3600.0
"""The widest acceptance window a receiver takes (a wider one would all but disable it)."""

DEFAULT_START_MARGIN_S = 0.25
"""A receiver accepts no packet (E-STOPs aside) stamped before its own start plus this margin:
a packet captured before a restart is older than that, so it cannot be replayed to the
restarted robot (PROTOCOL.md). It must exceed the fleet clock's largest lead over the robot's
(NTP / chrony: milliseconds)."""

DEFAULT_RCVBUF = 4 << 20
"""Bytes of kernel receive buffer a receiver asks for: at about 830 bytes a queued 48-byte
datagram, 4 MiB hold some 100 ms of a 100k packets/s flood between two reads (Linux caps it at
net.core.rmem_max; `RobotReceiver.rcvbuf` is what was granted)."""

DEFAULT_SOURCE_RATE = 500.0
"""Datagrams per second a receiver takes from one source address and port before it drops
that source's datagrams unread (before the HMAC): the fleet sends one a tick."""
DEFAULT_SOURCE_BURST = 100
MAX_SOURCES = 256
"""Sources with a budget of their own; past that, new sources share one budget."""
SOURCE_IDLE_S = 2.0
"""A source silent this long gives its place in the table up to a new one."""

MAX_KEY_FILE_BYTES = 4096
"""A key file is 65 bytes; a larger one is not a key file (and is never read whole)."""

# <: little-endian, no padding. magic, version, flags, robot id, stamp, ttl_ms, reserved, vx vy wz
_BODY = struct.Struct("<4sBBHQHH3f")
assert _BODY.size == BODY_SIZE

#: The body as a numpy structured dtype (packed, little-endian): one record per packet.
BODY_DTYPE = np.dtype(
    [
        ("magic", "S4"),
        ("version", "u1"),
        ("flags", "u1"),
        ("robot_id", "<u2"),
        ("stamp", "<u8"),
        ("ttl_ms", "<u2"),
        ("reserved", "<u2"),
        ("twist", "<f4", (3,)),
    ]
)
assert BODY_DTYPE.itemsize == BODY_SIZE


class Reason(StrEnum):
    """Why a datagram was refused: the keys of :attr:`RobotReceiver.rejected`."""

    WRONG_SIZE = "wrong_size"
    BAD_MAGIC = "bad_magic"
    UNSUPPORTED_VERSION = "unsupported_version"
    BAD_TAG = "bad_tag"  # unsigned, wrongly signed, or corrupted
    ESTOP_AND_RESUME = "estop_and_resume"
    UNKNOWN_FLAGS = "unknown_flags"
    RESERVED_NONZERO = "reserved_nonzero"
    TTL_ZERO = "ttl_zero"
    TTL_TOO_LONG = "ttl_too_long"  # more than MAX_TTL_MS
    NON_FINITE_TWIST = "non_finite_twist"
    OUT_OF_RANGE = "out_of_range"  # encoding only: a field does not fit its wire type
    OTHER_ROBOT = "other_robot"
    OLD_STAMP = "old_stamp"
    DUPLICATE_STAMP = "duplicate_stamp"
    OUTSIDE_WINDOW = "outside_window"
    BEFORE_START = "before_start"  # stamped before the receiver started (+ its margin)
    RATE_LIMITED = "rate_limited"  # its source sent more than its budget: dropped unread


class CommandLinkError(ValueError):
    """A packet that cannot be encoded or decoded; ``reason`` says which rule it breaks."""

    def __init__(self, reason: Reason, message: str, packet: CommandPacket | None = None):
        super().__init__(message)
        self.reason = reason
        self.packet = packet
        """For a bad tag on an otherwise well-formed packet: what it says (unauthenticated)."""


@dataclass(frozen=True)
class CommandPacket:
    """One decoded packet. Twist in the body frame: x forward, y left, z up."""

    robot_id: int
    stamp: int
    """Microseconds since the Unix epoch on the sender's clock; increases per robot."""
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


def wall_us() -> int:
    """Microseconds since the Unix epoch: the link's clock."""
    return time.time_ns() // 1000


# ----------------------------------------------------------------------------- keys


def _check_key(key: bytes, where: str = "key") -> bytes:
    if not isinstance(key, bytes | bytearray):
        raise TypeError(f"{where} must be bytes, got {type(key).__name__}")
    if len(key) not in (0, KEY_SIZE):
        raise ValueError(f"{where} must be {KEY_SIZE} bytes (or INSECURE), got {len(key)}")
    return bytes(key)


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_key_text(path: str | Path, limit: int = MAX_KEY_FILE_BYTES) -> str:
    """The text of a key file, read safely: a regular file (a symbolic link to one is fine) of
    at most `limit` bytes. A device (/dev/zero), a FIFO, a directory or a socket is refused
    without reading it, or blocking on it; errors are one line naming the file."""
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)  # O_NONBLOCK: opening a FIFO does not wait for a writer
    except FileNotFoundError:
        raise ValueError(f"{path}: no such key file (python -m hw_bridge.keygen {path} "
                         f"writes one)") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot open the key file ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"{path}: not a key file: {_file_kind(info.st_mode)}, not a "
                             f"regular file of {2 * KEY_SIZE} hexadecimal digits")
        if info.st_size > limit:
            raise ValueError(f"{path}: not a key file: {info.st_size} bytes, a key file holds "
                             f"{2 * KEY_SIZE} hexadecimal digits")
        if os.name == "posix" and info.st_mode & 0o077:
            logger.warning("%s: the key file is readable by others (chmod 600 it)", path)
        data = os.read(fd, limit + 1)
    except OSError as exc:
        raise ValueError(f"{path}: not a readable key file ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if len(data) > limit:  # grew while being read
        raise ValueError(f"{path}: not a key file: more than {limit} bytes")
    try:
        return data.decode("ascii")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: a key file holds {2 * KEY_SIZE} hexadecimal digits "
                         f"(python -m hw_bridge.keygen writes one)") from None


def load_key(path: str | Path) -> bytes:
    """A key file: 64 hexadecimal digits (32 bytes), as `write_key` writes it, from a regular
    file (`read_key_text`). Errors name the file and never quote its contents."""
    text = read_key_text(path).strip()
    if len(text) != 2 * KEY_SIZE or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise ValueError(f"{path}: a key file holds {2 * KEY_SIZE} hexadecimal digits "
                         f"(python -m hw_bridge.keygen writes one)")
    return bytes.fromhex(text)


def write_key(path: str | Path, force: bool = False) -> bytes:
    """A new random key in `path` (mode 0600); refuses to overwrite one unless `force`."""
    path = Path(path)
    key = secrets.token_bytes(KEY_SIZE)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL) \
        | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise ValueError(f"{path} exists: a fleet's robots hold its key; pass --force to "
                         f"replace it") from None
    if hasattr(os, "fchmod"):
        os.fchmod(fd, 0o600)  # before the key is written: a replaced file keeps its old mode
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(key.hex() + "\n")
    return key


def tag(key: bytes, body: bytes) -> bytes:
    """The packet's tag: HMAC-SHA256 of the 32-byte body, its first 16 bytes."""
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_SIZE]


# ----------------------------------------------------------------------------- encoding


def _int_array(name: str, values, n: int) -> np.ndarray:
    arr = np.asarray(values)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise CommandLinkError(Reason.OUT_OF_RANGE, f"{name} must be integers, got {arr.dtype}")
    return np.broadcast_to(arr.astype(np.uint64 if name == "stamps" else np.int64), (n,))


def _validated(robot_ids, stamps, twists, ttl_ms, flags):
    """Check every field against its wire type and the decoder's rules; return the arrays."""
    ids = np.asarray(robot_ids)
    if ids.ndim != 1:
        raise CommandLinkError(Reason.OUT_OF_RANGE, f"robot_ids must be 1-D, got shape {ids.shape}")
    n = len(ids)
    if any(int(s) < 0 for s in np.atleast_1d(stamps)):
        raise CommandLinkError(Reason.OUT_OF_RANGE, "stamps must be >= 0")
    if any(int(s) > MAX_STAMP for s in np.atleast_1d(stamps)):
        raise CommandLinkError(Reason.OUT_OF_RANGE, f"stamps must fit 64 bits (<= {MAX_STAMP})")
    ids = _int_array("robot_ids", ids, n)
    stamp = _int_array("stamps", stamps, n)
    ttl = _int_array("ttl_ms", ttl_ms, n)
    flg = _int_array("flags", flags, n)
    tw = np.asarray(twists, dtype=np.float64)
    if tw.shape != (n, 3):
        raise CommandLinkError(Reason.OUT_OF_RANGE, f"twists must be ({n}, 3), got {tw.shape}")

    def first_bad(mask: np.ndarray) -> int:
        return int(ids[int(np.argmax(mask))])

    for name, arr, hi in (("robot id", ids, MAX_ROBOT_ID), ("ttl_ms", ttl, 0xFFFF),
                          ("flags", flg, 0xFF)):
        bad = (arr < 0) | (arr > hi)
        if bad.any():
            i = int(np.argmax(bad))
            raise CommandLinkError(
                Reason.OUT_OF_RANGE, f"{name} {int(arr[i])} out of range 0..{hi} (robot {ids[i]})"
            )
    if (ttl == 0).any():
        raise CommandLinkError(Reason.TTL_ZERO, f"ttl_ms 0 for robot {first_bad(ttl == 0)}")
    if (ttl > MAX_TTL_MS).any():
        i = int(np.argmax(ttl > MAX_TTL_MS))
        raise CommandLinkError(Reason.TTL_TOO_LONG, f"ttl_ms {int(ttl[i])} for robot "
                               f"{int(ids[i])}: at most {MAX_TTL_MS} ms")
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
    return ids, stamp, ttl, flg, tw32


def encode(packet: CommandPacket, key: bytes) -> bytes:
    """The 48 bytes on the wire for one packet (raises CommandLinkError if it is invalid)."""
    key = _check_key(key)
    ids, stamp, ttl, flg, tw32 = _validated(
        [packet.robot_id], [packet.stamp], [[packet.vx, packet.vy, packet.wz]],
        [packet.ttl_ms], [packet.flags],
    )
    body = _BODY.pack(MAGIC, VERSION, int(flg[0]), int(ids[0]), int(stamp[0]), int(ttl[0]), 0,
                      *(float(v) for v in tw32[0]))
    return body + tag(key, body)


def encode_many(robot_ids, stamps, twists, ttl_ms, flags=0,
                keys: bytes | Mapping[int, bytes] = INSECURE) -> list[bytes]:
    """One packet per robot for a fleet tick, the bodies packed through a numpy structured
    array. ``robot_ids`` and ``stamps`` are (n,), ``twists`` (n, 3); ``ttl_ms`` and ``flags``
    are scalars or (n,); ``keys`` one key for all, or one per robot id. Element i of the result
    equals ``encode(CommandPacket(robot_ids[i], ...), key of robot i)``."""
    ids, stamp, ttl, flg, tw32 = _validated(robot_ids, stamps, twists, ttl_ms, flags)
    n = len(ids)
    if n == 0:
        return []
    rec = np.zeros(n, dtype=BODY_DTYPE)
    rec["magic"] = MAGIC
    rec["version"] = VERSION
    rec["flags"] = flg
    rec["robot_id"] = ids
    rec["stamp"] = stamp
    rec["ttl_ms"] = ttl
    rec["twist"] = tw32
    buf = rec.tobytes()
    out = []
    for i, rid in enumerate(ids.tolist()):
        key = keys if isinstance(keys, bytes | bytearray) else keys[rid]
        body = buf[i * BODY_SIZE : (i + 1) * BODY_SIZE]
        out.append(body + tag(bytes(key), body))
    return out


def decode(data: bytes, key: bytes) -> CommandPacket:
    """Parse, authenticate and validate one datagram; raises CommandLinkError naming what is
    wrong. Checks, in this order: size, magic, version, tag, flags, reserved field, ttl (1 to
    MAX_TTL_MS), twist.
    A bad tag on a packet whose fields are otherwise valid carries the unauthenticated packet
    (`CommandLinkError.packet`): the receiver honours an E-STOP even then."""
    n = len(data)
    if n != PACKET_SIZE:
        raise CommandLinkError(Reason.WRONG_SIZE, f"wrong size: {n} bytes, expected {PACKET_SIZE}")
    magic, version, flags, robot_id, stamp, ttl_ms, reserved, vx, vy, wz = _BODY.unpack_from(data)
    if magic != MAGIC:
        raise CommandLinkError(Reason.BAD_MAGIC, f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise CommandLinkError(
            Reason.UNSUPPORTED_VERSION, f"unsupported version {version}, expected {VERSION}"
        )
    authentic = hmac.compare_digest(tag(key, bytes(data[:BODY_SIZE])), bytes(data[BODY_SIZE:]))
    problem = None
    if flags & FLAG_ESTOP and flags & FLAG_RESUME:
        problem = (Reason.ESTOP_AND_RESUME, "both E-STOP and RESUME flags set")
    elif flags & ~KNOWN_FLAGS:
        problem = (Reason.UNKNOWN_FLAGS, f"unknown flag bits {flags:#04x}")
    elif reserved:
        problem = (Reason.RESERVED_NONZERO, f"reserved field is {reserved}, not 0")
    elif ttl_ms == 0:
        problem = (Reason.TTL_ZERO, f"ttl 0 ms (must be 1..{MAX_TTL_MS})")
    elif ttl_ms > MAX_TTL_MS:
        problem = (Reason.TTL_TOO_LONG, f"ttl {ttl_ms} ms (must be 1..{MAX_TTL_MS})")
    elif not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
        problem = (Reason.NON_FINITE_TWIST, f"non-finite twist {[vx, vy, wz]}")
    packet = CommandPacket(robot_id, stamp, vx, vy, wz, ttl_ms, flags)
    if not authentic:
        raise CommandLinkError(Reason.BAD_TAG, "bad tag: unsigned, signed with another key, "
                               "or corrupted", None if problem else packet)
    if problem:
        raise CommandLinkError(*problem)
    return packet


# ----------------------------------------------------------------------------- fleet side


class CommandSender:
    """Sends each robot its twist over one UDP socket; never raises on a failed send.

    ``addresses`` maps robot id to (IPv4 address, port); ``keys`` is one key for the fleet or
    one per robot id (`INSECURE`: an unsigned link, logged as a warning). Each packet's stamp
    is the wall clock in microseconds, and at least one more than the robot's previous one.
    Thread-safe: ``estop`` may be called from a watchdog thread while a tick calls ``send``.
    """

    def __init__(
        self,
        addresses: Mapping[int, tuple[str, int]],
        keys: bytes | Mapping[int, bytes],
        ttl_s: float = DEFAULT_TTL_S,
        sock: socket.socket | None = None,
        clock_us: Callable[[], int] = wall_us,
        window_s: float = DEFAULT_WINDOW_S,
    ):
        self.window_us = round(window_s * 1e6)
        for rid in addresses:
            if not 0 <= int(rid) <= MAX_ROBOT_ID:
                raise ValueError(f"robot id {rid} out of range 0..{MAX_ROBOT_ID}")
        ttl_ms = round(ttl_s * 1000)
        if not 1 <= ttl_ms <= MAX_TTL_MS:
            raise ValueError(f"ttl_s {ttl_s} out of range 0.001..{MAX_TTL_MS / 1000}")
        self.ttl_ms = ttl_ms
        self._addresses = {int(rid): (str(a[0]), int(a[1])) for rid, a in addresses.items()}
        if isinstance(keys, bytes | bytearray):
            self._keys = {rid: _check_key(keys) for rid in self._addresses}
        else:
            missing = sorted(set(self._addresses) - set(keys))
            if missing:
                raise ValueError(f"no key for robot(s) {missing}")
            self._keys = {rid: _check_key(keys[rid], f"key of robot {rid}")
                          for rid in self._addresses}
        unsigned = sorted(rid for rid, k in self._keys.items() if k == INSECURE)
        if unsigned:
            logger.warning("INSECURE command link to robot(s) %s: packets are not signed, "
                           "anyone on the network can drive them", unsigned)
        self._known = np.array(sorted(self._addresses), dtype=np.int64)
        self._clock_us = clock_us
        # indexed by robot id: a tick's bookkeeping is one gather and one scatter
        self._last_stamp = np.zeros(MAX_ROBOT_ID + 1, dtype=np.uint64)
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

    @property
    def signed(self) -> bool:
        """Every robot's packets are signed with a key."""
        return all(k != INSECURE for k in self._keys.values())

    def last_stamps(self, robot_ids: np.ndarray) -> np.ndarray:
        """The stamp of the packet last sent to each robot (0: none yet)."""
        return self._last_stamp[np.asarray(robot_ids, dtype=np.int64)].copy()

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
        try:
            _validated(ids, np.zeros(len(ids), dtype=np.uint64), tw, self.ttl_ms, 0)
        except CommandLinkError as exc:  # a non-finite twist: refused before any stamp moves
            raise ValueError(str(exc)) from None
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
        ids = self._known
        tw = np.zeros((len(ids), 3))
        return sum(self._send(ids, tw, flags) for _ in range(max(1, repeat)))

    def _send(self, ids: np.ndarray, twists: np.ndarray, flags: int) -> int:
        with self._lock:
            ids = ids.astype(np.int64)
            now = np.uint64(self._clock_us())
            last = self._last_stamp[ids]
            # A clock that stepped back by more than a window: robots cannot have accepted the
            # stamps ahead of it, so staying ahead of them would only be refused; start again.
            last = np.where(last > now + np.uint64(self.window_us), np.uint64(0), last)
            stamps = np.maximum(last + np.uint64(1), now)
            packets = encode_many(ids, stamps, twists, self.ttl_ms, flags, self._keys)
            self._last_stamp[ids] = stamps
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
_warned_rcvbuf = False
_MAX_DATAGRAMS_PER_POLL = 8192  # a flood cannot keep poll() from returning


@dataclass(frozen=True, eq=False)
class Command:
    """What the robot should apply now.

    ``twist`` (3,): vx, vy (m/s), wz (rad/s), zero unless ``state`` is "active". ``stamp`` and
    ``age_s`` describe the newest accepted packet (None and inf before any).
    """

    twist: np.ndarray
    state: CommandState
    stamp: int | None = None
    age_s: float = math.inf


class RobotReceiver:
    """The robot end: a non-blocking UDP socket and the TTL / timestamp / E-STOP state machine.

    Call :meth:`poll` at the control rate; it never blocks and never raises on bad input.
    Between polls, :meth:`wait` sleeps on the socket and drains it as datagrams come (what the
    reference receiver does: a flood then never fills the kernel's buffer between two polls).
    ``key`` is the robot's key (`INSECURE`: accept unsigned packets only, logged as a warning).
    Times come from ``clock`` (seconds, monotonic: reception times and TTLs) and ``clock_us``
    (the wall clock in microseconds: the acceptance window of `window_s` around it, and the
    start: no packet but an E-STOP stamped before `start_margin_s` after the receiver started
    is taken, so that nothing captured before a restart replays after it).

    Floods: each source (address, port) has a budget of `source_rate` datagrams a second
    (`source_burst` at once); a source over it has its datagrams dropped unread, before the
    HMAC (``rejected["rate_limited"]``), so a flood costs a receive and a dictionary look-up a
    datagram. The socket asks for `rcvbuf` bytes of kernel buffer (`self.rcvbuf`: granted).
    """

    def __init__(
        self,
        robot_id: int,
        key: bytes,
        bind: tuple[str, int] = ("0.0.0.0", 0),
        clock: Callable[[], float] = time.monotonic,
        clock_us: Callable[[], int] = wall_us,
        window_s: float = DEFAULT_WINDOW_S,
        start_margin_s: float = DEFAULT_START_MARGIN_S,
        source_rate: float = DEFAULT_SOURCE_RATE,
        source_burst: int = DEFAULT_SOURCE_BURST,
        rcvbuf: int = DEFAULT_RCVBUF,
    ):
        if not 0 <= robot_id <= MAX_ROBOT_ID:
            raise ValueError(f"robot id {robot_id} out of range 0..{MAX_ROBOT_ID}")
        if not 0 < window_s <= MAX_WINDOW_S:
            raise ValueError(f"window_s must be in (0, {MAX_WINDOW_S:g}] s, got {window_s}")
        if not 0 <= start_margin_s <= window_s:
            raise ValueError(f"start_margin_s must be in [0, window_s = {window_s:g}] s, got "
                             f"{start_margin_s}")
        if not (source_rate > 0 and source_burst >= 1):
            raise ValueError(f"source_rate ({source_rate}) and source_burst ({source_burst}) "
                             f"must be positive")
        self.robot_id = robot_id
        self._key = _check_key(key)
        if self._key == INSECURE:
            logger.warning("robot %d: INSECURE command link, unsigned packets accepted: "
                           "anyone on the network can drive this robot", robot_id)
        self._clock = clock
        self._clock_us = clock_us
        self._window_us = round(window_s * 1e6)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if rcvbuf:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
            self._sock.bind(bind)
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self.rcvbuf = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        """The kernel's receive buffer, bytes (Linux reports twice what it books for data)."""
        global _warned_rcvbuf
        if rcvbuf and self.rcvbuf < rcvbuf and not _warned_rcvbuf:
            _warned_rcvbuf = True  # once a process: every receiver here gets the same
            logger.warning("robot %d: receive buffer %d bytes, %d asked for (raise "
                           "net.core.rmem_max): a flood between two reads drops real "
                           "commands sooner", robot_id, self.rcvbuf, rcvbuf)
        self.address: tuple[str, int] = self._sock.getsockname()
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.unsigned_estops = 0
        """E-STOPs obeyed although their tag was wrong (fail-safe)."""
        self.started_us = int(self._clock_us())
        self.not_before_us = self.started_us + round(start_margin_s * 1e6)
        """Stamps at or before this are refused (E-STOPs aside) until one is accepted."""
        self._last_stamp: int | None = None
        self._last_rx: float | None = None  # reception time of the newest accepted packet
        self._command: CommandPacket | None = None  # newest command while not latched
        self._command_rx = 0.0
        self._estop = False
        self._source_rate = float(source_rate)
        self._source_burst = float(source_burst)
        self._budgets: dict[object, list[float]] = {}
        """source -> [datagrams it may still send, when its budget was last filled]"""
        self._shared = [self._source_burst, 0.0]  # sources beyond MAX_SOURCES

    @property
    def estopped(self) -> bool:
        return self._estop

    def poll(self) -> Command:
        """Drain pending datagrams (at most a bounded number), then return the twist to apply
        now."""
        now = self._clock()
        self._drain(now)
        return self.current(now)

    def wait(self, timeout: float) -> None:
        """Sleep up to `timeout` s on the socket, handling datagrams as they come: a receiver
        that waits here between polls keeps the kernel's buffer empty under a flood."""
        end = time.monotonic() + max(0.0, timeout)
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                ready, _, _ = select.select([self._sock], [], [], left)
            except (OSError, ValueError):  # closed under us
                return
            if ready:
                self._drain(self._clock())

    def _drain(self, now: float) -> int:
        """Read up to `_MAX_DATAGRAMS_PER_POLL` datagrams; returns how many were read."""
        recv = self._sock.recvfrom
        budgets = self._budgets
        limited = 0
        n = 0
        while n < _MAX_DATAGRAMS_PER_POLL:
            try:
                data, source = recv(_RECV_BUFFER)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. an ICMP error reported on the socket
                logger.debug("receive error: %s", e)
                break
            n += 1
            budget = budgets.get(source)
            if budget is None:
                budget = self._admit(source, now)
            if budget[1] != now:  # refilled once a drain, at the source's rate
                budget[0] = min(self._source_burst,
                                budget[0] + (now - budget[1]) * self._source_rate)
                budget[1] = now
            if budget[0] < 1.0:
                limited += 1  # dropped unread: no HMAC for a source over its budget
                continue
            budget[0] -= 1.0
            self.handle(data, now, source)
        if limited:
            self.rejected[str(Reason.RATE_LIMITED)] += limited
        return n

    def _admit(self, source: object, now: float) -> list[float]:
        """The budget of a source seen for the first time (the shared one when the table is
        full of sources heard from within SOURCE_IDLE_S)."""
        if len(self._budgets) >= MAX_SOURCES:
            idle = [s for s, (_, t) in self._budgets.items() if now - t > SOURCE_IDLE_S]
            for s in idle:
                del self._budgets[s]
            if len(self._budgets) >= MAX_SOURCES:
                return self._shared
        budget = [self._source_burst, now]
        self._budgets[source] = budget
        return budget

    def handle(self, data: bytes, now: float, source: object = None) -> bool:
        """Process one datagram received at ``now``; returns whether it was obeyed."""
        try:
            packet = decode(data, self._key)
        except CommandLinkError as e:
            claimed = e.packet
            if e.reason is Reason.BAD_TAG and claimed is not None and claimed.estop \
                    and claimed.robot_id == self.robot_id:
                # Fail-safe: stopping is always safe, so an E-STOP is obeyed unsigned. It moves
                # no timestamp and counts as a rejection too: it proves nothing about its sender.
                self.unsigned_estops += 1
                self._latch(claimed, "unsigned")
                self.rejected[str(Reason.BAD_TAG)] += 1
                return True
            return self._reject(e.reason, source, str(e))
        if packet.robot_id != self.robot_id:
            return self._reject(Reason.OTHER_ROBOT, source, f"packet for robot {packet.robot_id}")
        newer = packet.stamp > (self.not_before_us if self._last_stamp is None
                                else self._last_stamp)
        if packet.estop:  # authentic: obeyed even when late or repeated
            self.accepted += 1
            self._last_rx = now
            if newer and self._in_window(packet.stamp):
                self._last_stamp = packet.stamp
            self._latch(packet, "signed")
            return True
        if not newer:
            if self._last_stamp is None:
                return self._reject(Reason.BEFORE_START, source,
                                    f"stamp {packet.stamp} not after this receiver's start "
                                    f"{self.started_us} + margin (a replay across a restart, "
                                    f"or a sender's clock behind)")
            reason = Reason.DUPLICATE_STAMP if packet.stamp == self._last_stamp \
                else Reason.OLD_STAMP
            return self._reject(reason, source, f"stamp {packet.stamp} after {self._last_stamp}")
        if not self._in_window(packet.stamp):
            return self._reject(Reason.OUTSIDE_WINDOW, source,
                                f"stamp {packet.stamp} more than {self._window_us} us from "
                                f"this robot's clock")
        self.accepted += 1
        self._last_rx = now
        self._last_stamp = packet.stamp
        if packet.resume or not self._estop:
            if packet.resume and self._estop:
                logger.info("RESUME (stamp %d)", packet.stamp)
            self._estop = False
            self._command = packet
            self._command_rx = now
        # else: an ordinary command while latched: its stamp counts, its twist is discarded.
        return True

    def _in_window(self, stamp: int) -> bool:
        return abs(stamp - self._clock_us()) <= self._window_us

    def _latch(self, packet: CommandPacket, how: str) -> None:
        if not self._estop:
            logger.info("E-STOP (%s, stamp %d)", how, packet.stamp)
        self._estop = True
        self._command = None

    def current(self, now: float | None = None) -> Command:
        """The twist to apply at ``now`` (default: the clock) without reading the socket."""
        if now is None:
            now = self._clock()
        age = math.inf if self._last_rx is None else now - self._last_rx
        zero = np.zeros(3)
        if self._estop:
            return Command(zero, "estop", self._last_stamp, age)
        if self._command is None:
            return Command(zero, "idle", self._last_stamp, age)
        if now < self._command_rx + self._command.ttl_s:
            return Command(self._command.twist, "active", self._last_stamp, age)
        return Command(zero, "expired", self._last_stamp, age)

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
