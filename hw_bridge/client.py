"""A NatNet client for Motive (or the emulator): connects on the command port, learns the
server's bitstream version, receives frames of data (multicast on the data port, or unicast on
the command socket, kept alive), and keeps every frame it receives, newest last, for the
backend to read. A background thread does the receiving; nothing it receives can crash or
block it: a malformed datagram is dropped, counted by reason and logged.

Only the configured server is listened to: a datagram from any other address is dropped
(unicast and multicast alike; Motive sends both from its own address, `source` overrides that
where a multicast stream comes from another interface). No frame number can hold the stream
back: a frame older than the newest is dropped as reordered, but a few in a row mean the
newest was the odd one (a stream restarted, or a forged number) and the client follows them.
The drop counters have a bounded set of keys, whatever arrives.
"""

from __future__ import annotations

import logging
import select
import socket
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
RESYNC_AFTER = 3
"""Frames older than the newest, in a row, after which the client follows them."""
MAX_DROP_KEYS = 24
"""Distinct drop reasons counted by name; any further ones count as 'other'."""
KNOWN_MESSAGES = frozenset(v for k, v in vars(natnet).items() if k.startswith("NAT_")
                           and isinstance(v, int))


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
                 source: str | None = None) -> None:
        self.server = (server, command_port)
        self.source = _address(source or server)
        """The IPv4 address every datagram must come from (a host name resolved once)."""
        self.multicast, self.group, self.data_port = multicast, group, data_port
        self.local_ip = local_ip
        self.requested_version = version
        self.version: tuple[int, int] | None = None
        self.server_info: ServerInfo | None = None
        self.keepalive_s = keepalive_s
        self.clock = clock
        self.stats: Counter[str] = Counter()
        """'frames', and 'dropped: <reason>' for every datagram thrown away."""
        self._frames: deque[Received] = deque(maxlen=queue_size)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_frame_number: int | None = None
        self._older_in_a_row = 0
        self.command_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command_socket.bind((local_ip if not multicast else "", 0))
        self.command_socket.setblocking(False)
        self.data_socket: socket.socket | None = None
        if multicast:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("", data_port))
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                         socket.inet_aton(group) + socket.inet_aton(local_ip))
            s.setblocking(False)
            self.data_socket = s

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
                if sender[0] != self.source:
                    self._drop(DROP_FOREIGN)
                    continue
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
                if msg.message_id == natnet.NAT_FRAMEOFDATA:
                    continue  # a stream from an earlier session; wait for the answer
        raise TimeoutError(f"no NatNet server answered at {self.server[0]}:{self.server[1]} "
                           f"within {timeout:.1f} s (is Motive streaming, and is the "
                           f"command port right?)")

    def _use(self, info: ServerInfo) -> ServerInfo:
        self.server_info = info
        server_version = tuple(info.natnet_version[:2])
        version = tuple(self.requested_version or server_version)
        natnet.check_version(version)
        if self.requested_version and version != server_version:
            # Motive 3+ switches bitstreams on request (unicast only).
            self.command_socket.sendto(
                natnet.build_request(f"Bitstream,{version[0]}.{version[1]}"), self.server)
        self.version = version
        log.info("NatNet server %s %s, bitstream %d.%d", info.application,
                 ".".join(map(str, info.server_version)), *version)
        return info

    # -- receiving ---------------------------------------------------------------------------

    def start(self) -> None:
        if self.version is None:
            raise RuntimeError("connect() first: the bitstream version is not known yet")
        self._thread = threading.Thread(target=self._run, name="natnet-client", daemon=True)
        self._thread.start()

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
            try:
                ready, _, _ = select.select(sockets, [], [], 0.05)
            except (OSError, ValueError):
                return  # sockets closed under us: shutting down
            for s in ready:
                while True:
                    try:
                        data, sender = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        return
                    self.handle(data, self.clock(), sender)

    def handle(self, data: bytes, received_at: float,
               sender: tuple[str, int] | None = None) -> MocapFrame | None:
        """One datagram (from `sender`, where known): a frame from the configured server is
        parsed and queued; anything else, or anything malformed, is dropped."""
        if sender is not None and sender[0] != self.source:
            self._drop(DROP_FOREIGN)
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
        last = self._last_frame_number
        if last is not None and frame.frame_number <= last:
            self._older_in_a_row += 1
            if self._older_in_a_row < RESYNC_AFTER:
                self._drop(DROP_REORDERED)
                return None
            log.warning("NatNet frame numbers went back from %d to %d for %d frames in a row: "
                        "following the stream", last, frame.frame_number, RESYNC_AFTER)
            self.stats["resynchronized"] += 1
        self._older_in_a_row = 0
        self._last_frame_number = frame.frame_number
        with self._lock:
            self._frames.append(Received(frame, received_at))
        self.stats["frames"] += 1
        return frame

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
