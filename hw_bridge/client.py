"""A NatNet client for Motive (or the emulator): connects on the command port, learns the
server's bitstream version, receives frames of data (multicast on the data port, or unicast on
the command socket, kept alive), and keeps every frame it receives, newest last, for the
backend to read. A background thread does the receiving; nothing it receives can crash or
block it: a malformed datagram is dropped, counted by reason and logged.

NatNet is not authenticated: anyone who can send a datagram to this client can send it a frame.
The client takes what it can check (docs/threats.md):

- Source: frames only from the server's data port (Motive sends them, unicast and multicast,
  from its data port: the one its server info announces, `source_port` overriding it), replies
  only from its command port, both from the server's address (`source` overrides that where a
  multicast stream comes from another interface). A frame from anywhere else is dropped, and
  a few of them are a second stream: the alarm.
- Frame numbers: a frame numbered further ahead than time allows (at most
  `MAX_FRAME_RATE_HZ`) is dropped and raises the alarm; frame numbers going back more than
  `REGRESSIONS` times within `REGRESSION_WINDOW_S` (two streams interleaved, or a server that
  restarted) raise it; a frame number repeated with other contents (two streams) raises it.
  Nothing a frame number says can hold the real stream back: an odd number is dropped, never
  followed.
- Liveness: `drained_at` (when the receiving thread last found its sockets empty) and
  `last_frame_at` (when the newest accepted frame came) tell the backend whether the stream
  froze.

`alarm` holds the first of these findings ('' for none), for `HardwareBackend.alarm()`. The
drop counters have a bounded set of keys, whatever arrives.
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

from . import natnet
from .natnet import MocapFrame, NatNetError, ServerInfo

log = logging.getLogger(__name__)

DROP_FOREIGN = "not from the configured server"
DROP_REORDERED = "out of order or repeated frame number"
DROP_JUMP = "frame number too far ahead"
SECOND_STREAM_FRAMES = 3
"""Frames from a source other than the server's data port after which the alarm is raised (a
single stray one is only dropped)."""
MAX_FRAME_RATE_HZ = 2000.0
"""Twice the fastest frame rate Motive streams at: a frame number may run ahead of the last one
by at most this many a second since it came (plus `JUMP_SLACK`)."""
JUMP_SLACK = 100
REGRESSIONS = 3
"""Frame numbers going back this many times within `REGRESSION_WINDOW_S` are a second stream
(a single late datagram is ordinary UDP reordering)."""
REGRESSION_WINDOW_S = 1.0
RCVBUF = 1 << 20
"""Receive buffer asked for: frames keep queueing while the receiving thread is held up."""
POLL_S = 0.02
"""The receiving thread's longest wait: how often `drained_at` moves on an idle stream."""
MAX_DROP_KEYS = 24
"""Distinct drop reasons counted by name; any further ones count as 'other'."""
MAX_FOREIGN_SOURCES = 16
KNOWN_MESSAGES = frozenset(v for k, v in vars(natnet).items() if k.startswith("NAT_")
                           and isinstance(v, int))
_FRAME_ID = struct.pack("<H", natnet.NAT_FRAMEOFDATA)


def _looks_like_frame(data: bytes) -> bool:
    """A frame of data's header, its size right (cheap: no parsing)."""
    return len(data) >= 4 and data[:2] == _FRAME_ID \
        and int.from_bytes(data[2:4], "little") == len(data) - 4


@dataclass(frozen=True)
class Received:
    frame: MocapFrame
    received_at: float
    """The client's clock (time.monotonic) when the datagram arrived."""


def _address(host: str) -> str:
    try:
        return socket.gethostbyname(host)
    except OSError as exc:
        raise ValueError(f"natnet: cannot resolve {host!r} ({exc})") from None


class NatNetClient:
    def __init__(self, server: str = "127.0.0.1", command_port: int = natnet.COMMAND_PORT,
                 multicast: bool = False, group: str = natnet.MULTICAST_GROUP,
                 data_port: int = natnet.DATA_PORT, local_ip: str = "127.0.0.1",
                 version: tuple[int, int] | None = None, keepalive_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, queue_size: int = 1024,
                 source: str | None = None, source_port: int | None = None) -> None:
        self.server = (server, command_port)
        self.source = _address(source or server)
        """The IPv4 address every frame must come from (a host name resolved once)."""
        self.replies_from = (_address(server), command_port)
        """Where the command channel's replies come from: the server's command port."""
        self.source_port = source_port or data_port
        """The port every frame must come from: the server's data port (the one its server
        info announces, unless `source_port` was given)."""
        self._fixed_source_port = source_port is not None
        self.multicast, self.group, self.data_port = multicast, group, data_port
        self.local_ip = local_ip
        self.requested_version = version
        self.version: tuple[int, int] | None = None
        self.server_info: ServerInfo | None = None
        self.keepalive_s = keepalive_s
        self.clock = clock
        self.stats: Counter[str] = Counter()
        """'frames', and 'dropped: <reason>' for every datagram thrown away."""
        self.alarm = ""
        """The first reason the stream is not to be trusted ('' for none): a second stream, a
        frame number that jumped, frame numbers going back."""
        self.alerts: Counter[str] = Counter()
        """What raised (or would have raised) the alarm, by kind, counted."""
        self.foreign: Counter[tuple[str, int]] = Counter()
        """Frames from sources other than the server's data port, by source (at most
        MAX_FOREIGN_SOURCES named; the others under ('other', 0))."""
        self.last_frame_at: float | None = None
        """The clock when the newest accepted (new) frame arrived."""
        self.drained_at: float | None = None
        """The clock before the receiving thread's latest look at its sockets, all of whose
        datagrams it has handled: a frame that came before it is in `take()`."""
        self._frames: deque[Received] = deque(maxlen=queue_size)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_frame_number: int | None = None
        self._last_payload = b""
        self._last_timestamp = -float("inf")
        self._regressions: deque[float] = deque(maxlen=REGRESSIONS)
        self.command_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._bigger_buffer(self.command_socket)
        self.command_socket.bind((local_ip if not multicast else "", 0))
        self.command_socket.setblocking(False)
        self.data_socket: socket.socket | None = None
        if multicast:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._bigger_buffer(s)
            s.bind(("", data_port))
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                         socket.inet_aton(group) + socket.inet_aton(local_ip))
            s.setblocking(False)
            self.data_socket = s

    @staticmethod
    def _bigger_buffer(s: socket.socket) -> None:
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        except OSError as exc:  # the kernel's default then
            log.debug("SO_RCVBUF %d refused: %s", RCVBUF, exc)

    @property
    def expected_source(self) -> tuple[str, int]:
        """(address, port) every frame must come from."""
        return self.source, self.source_port

    # -- the command channel ---------------------------------------------------------------

    def connect(self, timeout: float = 3.0) -> ServerInfo:
        """NAT_CONNECT until the server answers with its info (retried every 0.5 s)."""
        deadline = time.monotonic() + timeout
        asked = self.requested_version or (4, 1)
        while time.monotonic() < deadline:
            self.command_socket.sendto(natnet.build_connect(asked), self.server)
            end = min(deadline, time.monotonic() + 0.5)
            while time.monotonic() < end:
                ready, _, _ = select.select([self.command_socket], [], [], 0.05)
                if not ready:
                    continue
                data, sender = self.command_socket.recvfrom(65536)
                if tuple(sender[:2]) != self.replies_from:
                    if not (tuple(sender[:2]) == self.expected_source
                            and _looks_like_frame(data)):
                        self._drop(DROP_FOREIGN)
                    continue  # (a frame: a stream from an earlier session; wait)
                try:
                    msg = natnet.split_message(data)
                except NatNetError as exc:
                    self._drop(str(exc))
                    continue
                if msg.message_id == natnet.NAT_SERVERINFO:
                    try:
                        info = natnet.parse_server_info(msg.payload)
                    except NatNetError as exc:
                        self._drop(f"server info: {exc}")
                        continue
                    return self._use(info)
        raise TimeoutError(f"no NatNet server answered at {self.server[0]}:{self.server[1]} "
                           f"within {timeout:.1f} s (is Motive streaming, and is the "
                           f"command port right?)")

    def _use(self, info: ServerInfo) -> ServerInfo:
        self.server_info = info
        if not self._fixed_source_port and info.data_port:
            self.source_port = int(info.data_port)  # where the server says it streams from
        server_version = tuple(info.natnet_version[:2])
        version = tuple(self.requested_version or server_version)
        natnet.check_version(version)
        if self.requested_version and version != server_version:
            # Motive 3+ switches bitstreams on request (unicast only).
            self.command_socket.sendto(
                natnet.build_request(f"Bitstream,{version[0]}.{version[1]}"), self.server)
        self.version = version
        log.info("NatNet server %s %s, bitstream %d.%d, frames from %s:%d", info.application,
                 ".".join(map(str, info.server_version)), *version, *self.expected_source)
        return info

    # -- receiving ---------------------------------------------------------------------------

    def start(self) -> None:
        if self.version is None:
            raise RuntimeError("connect() first: the bitstream version is not known yet")
        self._thread = threading.Thread(target=self._run, name="natnet-client", daemon=True)
        self._thread.start()

    @property
    def started(self) -> bool:
        """`start()` was called."""
        return self._thread is not None

    @property
    def receiving(self) -> bool:
        """The receiving thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        sockets = [self.command_socket] + ([self.data_socket] if self.data_socket else [])
        last_keepalive = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if not self.multicast and now - last_keepalive >= self.keepalive_s:
                try:
                    self.command_socket.sendto(natnet.build_keepalive(), self.server)
                except OSError as exc:
                    self.stats["keepalive errors"] += 1
                    log.warning("keepalive to %s failed: %s", self.server, exc)
                last_keepalive = now
            looked = self.clock()
            try:
                ready, _, _ = select.select(sockets, [], [], POLL_S)
            except (OSError, ValueError):
                return  # sockets closed under us: shutting down
            for s in ready:
                while True:
                    try:
                        data, sender = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except (ConnectionRefusedError, ConnectionResetError):
                        self.stats["receive errors"] += 1  # an ICMP error: the server restarting
                        break
                    except OSError:
                        return
                    self.handle(data, self.clock(), sender)
            # Whatever came before `looked` was ready at the select, and is handled now.
            self.drained_at = looked

    def handle(self, data: bytes, received_at: float,
               sender: tuple[str, int] | None = None) -> MocapFrame | None:
        """One datagram (from `sender`, where known): a frame from the server's data port is
        checked, parsed and queued; anything else, or anything malformed, is dropped."""
        if sender is not None:
            source = (sender[0], int(sender[1]))
            frame_like = _looks_like_frame(data)
            if source != self.expected_source and (source != self.replies_from or frame_like):
                self._drop(DROP_FOREIGN)
                if frame_like:
                    self._foreign_frame(source)
                return None
        try:
            msg = natnet.split_message(data)
            if msg.message_id != natnet.NAT_FRAMEOFDATA:
                if msg.message_id == natnet.NAT_MESSAGESTRING:
                    log.info("NatNet server says: %s", natnet.parse_request(msg.payload))
                known = msg.message_id in KNOWN_MESSAGES
                self.stats[f"other messages ({msg.message_id if known else 'unknown id'})"] += 1
                return None
            frame = natnet.parse_frame(msg.payload, self.version or (4, 1))
        except NatNetError as exc:
            self._drop(str(exc))
            return None
        if not self._in_sequence(frame, msg.payload, received_at):
            return None
        self._last_frame_number = frame.frame_number
        self._last_payload = msg.payload
        self._last_timestamp = frame.timestamp
        self.last_frame_at = received_at
        with self._lock:
            self._frames.append(Received(frame, received_at))
        self.stats["frames"] += 1
        return frame

    def _in_sequence(self, frame: MocapFrame, payload: bytes, received_at: float) -> bool:
        """Whether a frame follows the newest one as a single stream's next frame can: a frame
        number ahead by no more than time allows, its timestamp not behind. A repeat of the
        newest frame, or a late one, is dropped; two different frames of one number, frame
        numbers going back again and again, or one running ahead of time raise the alarm."""
        last = self._last_frame_number
        n = frame.frame_number
        if last is None:
            return True
        if n == last:
            self._drop(DROP_REORDERED)
            if payload != self._last_payload:
                self.alerts["two frames of one number"] += 1
                self._alarm(f"second NatNet stream: two different frames numbered {n} came "
                            f"from {self.source}:{self.source_port} (a spoofed stream beside "
                            f"the server's)")
            return False
        if n < last:
            self._drop(DROP_REORDERED)
            self._regressions.append(received_at)
            if len(self._regressions) == REGRESSIONS \
                    and received_at - self._regressions[0] <= REGRESSION_WINDOW_S:
                self.alerts["frame numbers going back"] += 1
                self._alarm(f"second NatNet stream: frame numbers went back {REGRESSIONS} times "
                            f"within {received_at - self._regressions[0]:.2f} s (last from "
                            f"{last} to {n}): two streams interleaved, or the server "
                            f"restarted")
            return False
        dt = max(0.0, received_at - (self.last_frame_at if self.last_frame_at is not None
                                     else received_at))
        allowed = JUMP_SLACK + MAX_FRAME_RATE_HZ * dt
        if n - last > allowed:
            self._drop(DROP_JUMP)
            self.alerts["frame number jumps"] += 1
            self._alarm(f"NatNet frame number jumped from {last} to {n} in {dt * 1000:.1f} ms "
                        f"(at most {allowed:.0f} frames possible): a forged or corrupt frame")
            return False
        if frame.timestamp < self._last_timestamp:
            self._drop(DROP_REORDERED)
            self.alerts["timestamps going back"] += 1
            self._alarm(f"NatNet frame {n}: its timestamp {frame.timestamp:.6f} s is behind "
                        f"frame {last}'s {self._last_timestamp:.6f} s: a forged or second "
                        f"stream")
            return False
        return True

    def _foreign_frame(self, source: tuple[str, int]) -> None:
        """A frame-shaped datagram from a source that is not the server's data port."""
        if source not in self.foreign and len(self.foreign) >= MAX_FOREIGN_SOURCES:
            source = ("other", 0)
        self.foreign[source] += 1
        total = sum(self.foreign.values())
        if total >= SECOND_STREAM_FRAMES and not self.alarm:
            (ip, port), count = self.foreign.most_common(1)[0]
            self.alerts["second stream"] += 1
            self._alarm(f"spoofed or second NatNet stream: {total} frames from "
                        f"{ip}:{port}" + (f" and {len(self.foreign) - 1} more sources"
                                          if len(self.foreign) > 1 else "")
                        + f", not the server's {self.source}:{self.source_port}: tracking "
                          f"is not trusted")

    def _alarm(self, reason: str) -> None:
        if not self.alarm:
            self.alarm = reason
            log.error("%s", reason)

    def _drop(self, reason: str) -> None:
        # The key is the reason's first words (no numbers from the datagram); past
        # MAX_DROP_KEYS distinct ones, 'other'.
        key = reason.split(":")[0].strip()
        key = " ".join(w for w in key.split() if not any(c.isdigit() for c in w)) or "other"
        name = f"dropped: {key}"
        if name not in self.stats and sum(k.startswith("dropped: ") for k in self.stats) \
                >= MAX_DROP_KEYS:
            name = "dropped: other"
        self.stats[name] += 1
        log.debug("NatNet datagram dropped: %s", reason)

    def take(self) -> list[Received]:
        """Every frame received since the last call, oldest first."""
        with self._lock:
            out = list(self._frames)
            self._frames.clear()
        return out

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        for s in (self.command_socket, self.data_socket):
            if s is not None:
                s.close()
