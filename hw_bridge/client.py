"""A NatNet client for Motive (or the emulator): connects on the command port, learns the
server's bitstream version, receives frames of data (multicast on the data port, or unicast on
the command socket, kept alive), and keeps every frame it receives, newest last, for the
backend to read. A background thread does the receiving; nothing it receives can crash or
block it: a malformed datagram is dropped, counted by reason and logged.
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


@dataclass(frozen=True)
class Received:
    frame: MocapFrame
    received_at: float
    """The client's clock (time.monotonic) when the datagram arrived."""


class NatNetClient:
    def __init__(self, server: str = "127.0.0.1", command_port: int = natnet.COMMAND_PORT,
                 multicast: bool = False, group: str = natnet.MULTICAST_GROUP,
                 data_port: int = natnet.DATA_PORT, local_ip: str = "127.0.0.1",
                 version: tuple[int, int] | None = None, keepalive_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, queue_size: int = 1024) -> None:
        self.server = (server, command_port)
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
                data, _ = self.command_socket.recvfrom(65536)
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
                        data, _ = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        return
                    self.handle(data, self.clock())

    def handle(self, data: bytes, received_at: float) -> MocapFrame | None:
        """One datagram: a frame is parsed and queued; anything malformed is dropped."""
        try:
            msg = natnet.split_message(data)
            if msg.message_id != natnet.NAT_FRAMEOFDATA:
                if msg.message_id == natnet.NAT_MESSAGESTRING:
                    log.info("NatNet server says: %s", natnet.parse_request(msg.payload))
                self.stats[f"other messages ({msg.message_id})"] += 1
                return None
            frame = natnet.parse_frame(msg.payload, self.version or (4, 1))
        except NatNetError as exc:
            self._drop(str(exc))
            return None
        if self._last_frame_number is not None and frame.frame_number <= self._last_frame_number \
                and self._last_frame_number - frame.frame_number < 1000:
            self._drop("out of order or repeated frame number")
            return None
        self._last_frame_number = frame.frame_number
        with self._lock:
            self._frames.append(Received(frame, received_at))
        self.stats["frames"] += 1
        return frame

    def _drop(self, reason: str) -> None:
        key = reason.split(":")[0] if reason.startswith("truncated") else reason
        self.stats[f"dropped: {key}"] += 1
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
