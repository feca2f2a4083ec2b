"""`python -m hw_bridge.emulator`: a stand-in for Motive and the robots, so that the bridge is
tested end to end without hardware, over real sockets.

A MuJoCo fleet (the scenario's room, robots on their start cells) runs in real time. Each
robot obeys the command link like firmware would (`RobotReceiver`: signatures, TTL, timestamps,
e-stop) on the address the bridge config gives it. Motive's side answers NatNet's command
channel (connect, keep-alive, bitstream requests) and streams the robots' poses as frames of
the chosen NatNet version, in Motive's Y-up frame (the inverse of the config's calibration),
with configurable noise, latency, dropped frames and lost rigid bodies. Frames leave from the
data port and replies from the command port, as Motive sends them.

It can also stand in for an attacker (issue 40): `--forge START_S` copies the frame it streams
at that time and, from then on, sends the copy again and again to the bridge at `--forge-rate`
Hz with ever higher frame numbers, from another port of the server's address (what any local
process can do), or with `--forge-from server` from the server's own data port (what a forger
who can spoof addresses does); the real stream goes on beside it. `--estop-unsigned START_S`
is an attacker with no key who, at that time, sends every robot three unsigned E-STOPs (which
robots obey, fail-safe: they latch until a signed RESUME); `--dead ROBOT:START_S` makes one
robot's drive stop obeying its commands (a dead motor controller, a robot stuck or unplugged).
Neither sends anything back to the fleet: the command link has no replies, so the bridge sees
only that the poses stop following the commands (`hw_bridge.integrity`).

    python -m hw_bridge.emulator --scenario S.yaml --config bridge.yaml [--natnet 4.1]
        [--rate 120] [--noise 0.0005] [--latency 0.005] [--drop 0.0] [--lose 2:3.0:1.5]
        [--forge 2.0 [--forge-rate 240] [--forge-from port|server]]
        [--estop-unsigned 2.0] [--dead 1:2.0] [--stats-json FILE]
    python -m hw_bridge.emulator --demo --out DIR [--robots 4] [--natnet 3.0] ...

`--demo` starts both sides as separate processes (this emulator, and
`python -m sigma.fleet_sim --backend hardware --config DIR/bridge.yaml`), runs a small scenario
end to end, writes DIR/run.mcap, prints the summary and the emulator's own count of contacts
(DIR/emulator.json), and exits 0 on success.
"""

from __future__ import annotations

import argparse
import heapq
import json
import logging
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from robots.mecanum.params import RobotParams
from scenes import build_room_scene
from sigma.fleet.backend import MujocoBackend
from sigma.fleet.runlog.live import DEFAULT_PORT
from sigma.fleet.scenario import Scenario

from . import natnet
from .command_link import (
    BODY_SIZE,
    FLAG_ESTOP,
    INSECURE,
    TAG_SIZE,
    CommandPacket,
    RobotReceiver,
    encode,
    wall_us,
    write_key,
)
from .config import BridgeConfig, NatNetConfig, RobotLink
from .mocap import Calibration

log = logging.getLogger("hw_bridge.emulator")

MARKER_HEIGHT = 0.07
"""m: where the markers (and so the rigid body's origin) sit above the floor."""


@dataclass(frozen=True)
class EmulatorOptions:
    version: tuple[int, int] = (4, 1)
    rate_hz: float = 120.0
    noise_m: float = 0.0005
    """Standard deviation of the position noise (m) of every rigid body, every frame."""
    noise_rad: float = 0.002
    latency_s: float = 0.005
    """From capture to the frame leaving Motive."""
    drop_rate: float = 0.0
    """Fraction of frames never sent."""
    lose: tuple[tuple[int, float, float], ...] = ()
    """(robot, start_s, duration_s): that robot's rigid body is not tracked for a while.
    start_s counts from the first client's connection (the bridge's NAT_CONNECT), so that a
    fault falls inside the run however long the fleet side takes to start."""
    blackout: tuple[tuple[float, float], ...] = ()
    """(start_s, duration_s): no frame at all is sent for a while (a network outage); start_s
    from the first connection, as for `lose`."""
    control_hz: float = 200.0
    """Rate at which the emulated firmware reads its commands."""
    seed: int = 0
    forge_at: float | None = None
    """s from the first connection at which a forger starts sending copies of the frame
    streamed then (None: no forger)."""
    forge_rate_hz: float = 240.0
    forge_from: str = "port"
    """'port': from another port of the server's address (any local process can); 'server':
    from the server's own data port (a forger who spoofs the source)."""
    forge_ahead: int = 1000
    """How far ahead of the real frame number the forged numbers start."""
    estop_unsigned_at: float | None = None
    """s from the first connection at which an attacker with no key sends every robot
    `estop_repeat` unsigned E-STOPs (None: none). The robots obey them (fail-safe) and latch."""
    estop_repeat: int = 3
    dead: tuple[tuple[int, float], ...] = ()
    """(robot, start_s): from then on that robot's drive applies no command (its twist is zero
    whatever its receiver accepts: a dead motor controller, a robot stuck); from the first
    connection, as for `lose`."""

    def __post_init__(self) -> None:
        natnet.check_version(self.version)
        if not 0.0 <= self.drop_rate < 1.0:
            raise ValueError(f"drop rate {self.drop_rate}: must be in [0, 1)")
        for key in ("rate_hz", "control_hz"):
            if getattr(self, key) <= 0:
                raise ValueError(f"{key} = {getattr(self, key)}: must be positive")
        for key in ("noise_m", "noise_rad", "latency_s"):
            if getattr(self, key) < 0:
                raise ValueError(f"{key} = {getattr(self, key)}: must be >= 0")
        for robot, start, duration in self.lose:
            if robot < 0 or start < 0 or duration <= 0:
                raise ValueError(f"lose {robot}:{start}:{duration}: needs robot >= 0, "
                                 f"start >= 0 s and duration > 0 s")
        for start, duration in self.blackout:
            if start < 0 or duration <= 0:
                raise ValueError(f"blackout {start}:{duration}: needs start >= 0 s and "
                                 f"duration > 0 s")
        if self.forge_at is not None and not (self.forge_at >= 0 and self.forge_rate_hz > 0):
            raise ValueError(f"forge {self.forge_at} at {self.forge_rate_hz} Hz: needs start "
                             f">= 0 s and a positive rate")
        if self.forge_from not in ("port", "server"):
            raise ValueError(f"forge_from {self.forge_from!r}: 'port' or 'server'")
        if self.estop_unsigned_at is not None and not (self.estop_unsigned_at >= 0
                                                       and self.estop_repeat >= 1):
            raise ValueError(f"estop_unsigned {self.estop_unsigned_at} x {self.estop_repeat}: "
                             f"needs start >= 0 s and at least one packet")
        for robot, start in self.dead:
            if robot < 0 or start < 0:
                raise ValueError(f"dead {robot}:{start}: needs robot >= 0 and start >= 0 s")

    def check_robots(self, n: int) -> None:
        """Every robot `lose` names must be one of the scenario's `n`."""
        for robot, start, duration in self.lose:
            if robot >= n:
                raise ValueError(f"lose {robot}:{start}:{duration}: the scenario has robots "
                                 f"0..{n - 1}")
        for robot, start in self.dead:
            if robot >= n:
                raise ValueError(f"dead {robot}:{start}: the scenario has robots 0..{n - 1}")


@dataclass
class _Client:
    address: tuple[str, int]
    last_seen: float
    version: tuple[int, int]


@dataclass
class EmulatorStats:
    frames_sent: int = 0
    frames_dropped: int = 0
    clients: int = 0
    commands_accepted: int = 0
    rejected: dict = field(default_factory=dict)
    forged_sent: int = 0
    unsigned_estops_sent: int = 0
    unsigned_estops_obeyed: int = 0
    latched_at: list = field(default_factory=list)
    """[robot, wall-clock time (time.time())] when each robot's receiver latched an E-STOP."""
    dead_at: list = field(default_factory=list)
    """[robot, wall-clock time] when each dead robot's drive stopped obeying."""
    robot_robot_contacts: int = 0
    robot_wall_contacts: int = 0


class MotiveEmulator:
    def __init__(self, scenario: Scenario, config: BridgeConfig,
                 options: EmulatorOptions = EmulatorOptions(),
                 params: RobotParams | None = None) -> None:
        self.scenario, self.config, self.options = scenario, config, options
        self.params = params or RobotParams.load()
        inst = scenario.instance()
        self.n = inst.n_agents
        options.check_robots(self.n)
        if len(config.robots) < self.n:
            raise ValueError(f"the bridge config lists {len(config.robots)} robots, the "
                             f"scenario has {self.n}")
        spec, info = build_room_scene(inst.map, inst.starts, inst.goals, scenario.fidelity,
                                      scenario.cell_size, self.params)
        self.sim = MujocoBackend(spec.compile(), info.prefixes, scenario.fidelity, self.params)
        links = config.robots[: self.n]
        self.rigid_bodies = np.array([r.rigid_body for r in links], dtype=np.int32)
        self.yaw_offset = np.radians([r.yaw_offset_deg for r in links])
        keys = config.command_keys(self.n)
        # The emulated robots keep the fleet's clock (one computer): no clock lead for the
        # start margin to cover.
        self.receivers = [RobotReceiver(i, keys[i], bind=tuple(r.address), start_margin_s=0.0)
                          for i, r in enumerate(links)]
        nat = config.natnet
        self.command_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command_socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.command_socket.bind((nat.server, nat.command_port))
        self.command_socket.setblocking(False)
        # Motive streams from its data port (unicast and multicast alike); in multicast the
        # port is shared with the receivers on this computer.
        self.data_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if nat.multicast:
            self.data_socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.data_socket.bind((nat.server, nat.data_port))
        self.forge_socket: socket.socket | None = None
        if options.forge_at is not None and options.forge_from == "port":
            self.forge_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.forge_socket.bind((nat.server, 0))  # the server's address, another port
        self._forged: bytearray | None = None
        self._forge_number = 0
        self._next_forge = 0.0
        if nat.multicast:
            self.data_socket.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
            self.data_socket.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self.data_socket.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                        socket.inet_aton(nat.local_ip))
        self.data_socket.setblocking(False)
        if self.forge_socket is not None:
            self.forge_socket.setblocking(False)
            if nat.multicast:
                self.forge_socket.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                self.forge_socket.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                             socket.inet_aton(nat.local_ip))
        self.rng = np.random.default_rng(options.seed)
        self.clients: dict[tuple[str, int], _Client] = {}
        self.version = options.version
        self.stats = EmulatorStats()
        self._queue: list[tuple[float, int, bytes]] = []
        self._frame = 0
        self._was_lost = np.zeros(self.n, dtype=bool)
        self.lost_at: list[tuple[int, float]] = []
        """(robot, time.monotonic()) of the first frame that reported each loss."""
        self.dark_at: list[float] = []
        """time.monotonic() of the first frame each blackout withheld."""
        self._dark = False
        self.stopped_at: list[tuple[int, float]] = []
        """(robot, time.monotonic()) whenever a robot's firmware went from moving to zero."""
        self.latched_at: list[tuple[int, float]] = []
        """(robot, time.monotonic()) when each robot's receiver latched an E-STOP."""
        self.dead_at: list[tuple[int, float]] = []
        """(robot, time.monotonic()) when each dead robot's drive stopped obeying."""
        self._estop_socket: socket.socket | None = None
        self._estops_sent = False
        self._stop = False
        self.t0 = time.monotonic()
        self.t_connect: float | None = None
        """Emulator time (s since t0) of the first client's NAT_CONNECT: `lose` and `blackout`
        count from it."""
        # Marker layout on each robot's top plate (body frame, m): an asymmetric triangle.
        self._markers = np.array([[0.08, 0.0], [-0.06, 0.06], [-0.06, -0.045]])

    # -- NatNet's command channel --------------------------------------------------------

    def server_info(self) -> natnet.ServerInfo:
        nat = self.config.natnet
        return natnet.ServerInfo("Motive (sigma-fleet emulator)", (3, 1, 0, 0),
                                 (*self.version, 0, 0), clock_frequency=1_000_000_000,
                                 data_port=nat.data_port, multicast=nat.multicast,
                                 multicast_group=nat.group)

    def _handle_command(self, data: bytes, addr: tuple[str, int], now: float) -> None:
        try:
            msg = natnet.split_message(data)
        except natnet.NatNetError as exc:
            log.debug("command from %s dropped: %s", addr, exc)
            return
        if msg.message_id == natnet.NAT_CONNECT:
            self.clients[addr] = _Client(addr, now, self.version)
            if self.t_connect is None:
                self.t_connect = now
            self.command_socket.sendto(natnet.build_server_info(self.server_info()), addr)
            log.info("client %s:%d connected", *addr)
        elif msg.message_id == natnet.NAT_KEEPALIVE:
            if addr in self.clients:
                self.clients[addr].last_seen = now
        elif msg.message_id == natnet.NAT_REQUEST:
            text = natnet.parse_request(msg.payload)
            if addr in self.clients:
                self.clients[addr].last_seen = now
            if text == "Bitstream":
                reply = natnet.build_response(f"Bitstream,{self.version[0]}.{self.version[1]}")
            elif text.startswith("Bitstream,"):
                try:
                    major, minor = (int(v) for v in text.split(",")[1].split(".")[:2])
                    self.version = natnet.check_version((major, minor))
                    reply = natnet.build_response(code=0)
                except (ValueError, natnet.NatNetError):
                    reply = natnet.build_response(code=1)
            else:
                reply = natnet.build_message(natnet.NAT_UNRECOGNIZED_REQUEST)
            self.command_socket.sendto(reply, addr)
        elif msg.message_id == natnet.NAT_DISCONNECT:
            self.clients.pop(addr, None)

    # -- frames ------------------------------------------------------------------------------

    def _since_connect(self, t: float) -> float:
        """Emulator time t counted from the first connection (-inf before it)."""
        return -np.inf if self.t_connect is None else t - self.t_connect

    def _lost(self, t: float) -> np.ndarray:
        lost = np.zeros(self.n, dtype=bool)
        since = self._since_connect(t)
        for robot, start, duration in self.options.lose:
            if start <= since < start + duration and 0 <= robot < self.n:
                lost[robot] = True
        return lost

    def capture(self, t: float) -> bytes:
        """One frame of the current poses, as Motive would stream it."""
        o = self.options
        xyyaw = self.sim.poses().xyyaw.copy()
        xyyaw[:, :2] += self.rng.normal(0.0, o.noise_m, (self.n, 2)) if o.noise_m else 0.0
        xyyaw[:, 2] += self.rng.normal(0.0, o.noise_rad, self.n) if o.noise_rad else 0.0
        cal: Calibration = self.config.calibration
        pos, quat = cal.to_mocap(xyyaw, MARKER_HEIGHT, self.yaw_offset)
        lost = self._lost(t)
        for r in np.flatnonzero(lost & ~self._was_lost):
            self.lost_at.append((int(r), time.monotonic()))
        self._was_lost = lost
        pos[lost], quat[lost] = 0.0, np.array([0.0, 0.0, 0.0, 1.0])  # as Motive sends them
        bodies = natnet.RigidBodies(self.rigid_bodies, pos, quat,
                                    np.where(lost, 0.0, 0.0002 + 0.0001 * self.rng.random(self.n)),
                                    ~lost)
        # Markers around each tracked body, for the marker-set and labeled-marker sections.
        c, s = np.cos(xyyaw[:, 2]), np.sin(xyyaw[:, 2])
        mx = xyyaw[:, None, 0] + c[:, None] * self._markers[:, 0] - s[:, None] * self._markers[:, 1]
        my = xyyaw[:, None, 1] + s[:, None] * self._markers[:, 0] + c[:, None] * self._markers[:, 1]
        world = np.stack([mx, my, np.full_like(mx, MARKER_HEIGHT)], axis=-1)[~lost]
        flat = world.reshape(-1, 3)
        mpos, _ = cal.to_mocap(np.column_stack([flat[:, :2], np.zeros(len(flat))]),
                               MARKER_HEIGHT)
        sets = {f"robot_{i:02d}": mpos[3 * k: 3 * k + 3]
                for k, i in enumerate(np.flatnonzero(~lost))}
        sets["all"] = mpos
        self._frame += 1
        ticks = int(t * 1e9)
        return natnet.build_frame(self.version, self._frame, bodies, t, marker_sets=sets,
                                  labeled_markers=mpos, clock_ticks=ticks, transmit_ticks=ticks)

    def _targets(self, now: float) -> list[tuple[str, int]]:
        nat = self.config.natnet
        return [(nat.group, nat.data_port)] if nat.multicast else \
            [c.address for c in self.clients.values() if now - c.last_seen < 10.0]

    def _send_due(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, packet = heapq.heappop(self._queue)
            for target in self._targets(now):
                try:
                    self.data_socket.sendto(packet, target)
                    self.stats.frames_sent += 1
                except OSError as exc:
                    log.debug("frame to %s failed: %s", target, exc)
            o = self.options
            if o.forge_at is not None and self._forged is None \
                    and self._since_connect(now) >= o.forge_at:
                self._forged = bytearray(packet)  # the forger copies the frame streamed now
                self._forge_number = struct.unpack_from("<i", packet, 4)[0] + o.forge_ahead
                self._next_forge = now
                log.info("forger: copying frame %d, sending it as frames %d... at %g Hz from "
                         "%s", self._forge_number - o.forge_ahead, self._forge_number,
                         o.forge_rate_hz, "another port" if self.forge_socket else "the server's "
                         "data port")
        self._forge(now)

    def _forge(self, now: float) -> None:
        """The forger's copies that are due: the same frame, numbered ever higher."""
        if self._forged is None:
            return
        sock = self.forge_socket or self.data_socket
        while self._next_forge <= now:
            struct.pack_into("<i", self._forged, 4, self._forge_number)  # the frame number
            for target in self._targets(now):
                try:
                    sock.sendto(self._forged, target)
                    self.stats.forged_sent += 1
                except OSError as exc:
                    log.debug("forged frame to %s failed: %s", target, exc)
            self._forge_number += 1
            self._next_forge += 1.0 / self.options.forge_rate_hz

    def _attack(self, now: float) -> None:
        """The keyless attacker's unsigned E-STOPs, once, when due: for each robot, packets
        with the E-STOP flag, that robot's id and a tag of zeros (it has no key), sent to the
        robot's address from a socket of its own."""
        o = self.options
        if o.estop_unsigned_at is None or self._estops_sent \
                or self._since_connect(now) < o.estop_unsigned_at:
            return
        self._estops_sent = True
        if self._estop_socket is None:
            self._estop_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i, rx in enumerate(self.receivers):
            for k in range(o.estop_repeat):
                body = encode(CommandPacket(i, wall_us() + k, flags=FLAG_ESTOP),
                              INSECURE)[:BODY_SIZE]
                try:
                    self._estop_socket.sendto(body + bytes(TAG_SIZE), rx.address)
                    self.stats.unsigned_estops_sent += 1
                except OSError as exc:
                    log.debug("unsigned E-STOP to robot %d failed: %s", i, exc)
        log.info("attacker: %d unsigned E-STOPs sent to %d robots",
                 self.stats.unsigned_estops_sent, self.n)

    # -- the loop ----------------------------------------------------------------------------

    def stop(self) -> None:
        self._stop = True

    def serve(self, duration_s: float | None = None) -> EmulatorStats:
        """Run in real time until `stop()`, SIGTERM/SIGINT (from the CLI), or `duration_s`."""
        o = self.options
        frame_dt, control_dt = 1.0 / o.rate_hz, 1.0 / o.control_hz
        self.t0 = time.monotonic()
        sim_t, next_frame = 0.0, 0.0
        twists = np.zeros((self.n, 3))
        latched = np.zeros(self.n, dtype=bool)
        dead = np.zeros(self.n, dtype=bool)
        while not self._stop:
            now = time.monotonic() - self.t0
            if duration_s is not None and now >= duration_s:
                break
            self._attack(now)
            while sim_t <= now:  # catch the simulation up with the wall clock
                was_moving = np.abs(twists).max(axis=1) > 0
                for i, rx in enumerate(self.receivers):
                    twists[i] = rx.poll().twist
                    if rx.estopped and not latched[i]:
                        self.latched_at.append((i, time.monotonic()))
                        self.stats.latched_at.append([i, time.time()])
                    latched[i] = rx.estopped
                since = self._since_connect(sim_t)
                for robot, start in o.dead:
                    if since >= start and not dead[robot]:
                        dead[robot] = True
                        self.dead_at.append((robot, time.monotonic()))
                        self.stats.dead_at.append([robot, time.time()])
                        log.info("robot %d: its drive stops obeying (dead)", robot)
                twists[dead] = 0.0
                halted = was_moving & ~(np.abs(twists).max(axis=1) > 0)
                self.stopped_at += [(int(r), time.monotonic()) for r in np.flatnonzero(halted)]
                self.sim.command(twists)
                self.sim.advance(control_dt)
                sim_t += control_dt
                if sim_t >= next_frame:
                    since = self._since_connect(next_frame)
                    dark = any(a <= since < a + d for a, d in o.blackout)
                    if dark and not self._dark:
                        self.dark_at.append(time.monotonic())
                    self._dark = dark
                    if not dark and self.rng.random() >= o.drop_rate:
                        heapq.heappush(self._queue, (next_frame + o.latency_s, self._frame,
                                                     self.capture(next_frame)))
                    else:
                        self._frame += 1
                        self.stats.frames_dropped += 1
                    next_frame += frame_dt
            self._send_due(time.monotonic() - self.t0)
            wake = min(sim_t, self._queue[0][0] if self._queue else sim_t,
                       self._next_forge if self._forged is not None else sim_t)
            timeout = max(0.0, wake - (time.monotonic() - self.t0))
            ready, _, _ = select.select([self.command_socket], [], [], timeout)
            if ready:
                while True:
                    try:
                        data, addr = self.command_socket.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    self._handle_command(data, addr, time.monotonic() - self.t0)
        self.stats.clients = len(self.clients)
        self.stats.commands_accepted = sum(rx.accepted for rx in self.receivers)
        self.stats.unsigned_estops_obeyed = sum(rx.unsigned_estops for rx in self.receivers)
        rejected: dict[str, int] = {}
        for rx in self.receivers:
            for reason, count in rx.rejected.items():
                rejected[str(reason)] = rejected.get(str(reason), 0) + count
        self.stats.rejected = rejected
        self.stats.robot_robot_contacts = self.sim.robot_robot_contacts
        self.stats.robot_wall_contacts = self.sim.robot_wall_contacts
        return self.stats

    def close(self) -> None:
        for rx in self.receivers:
            rx.close()
        self.command_socket.close()
        self.data_socket.close()
        if self.forge_socket is not None:
            self.forge_socket.close()
        if self._estop_socket is not None:
            self._estop_socket.close()


# --------------------------------------------------------------------------------------------
# The demo: both sides as separate processes.


def free_ports(count: int, host: str = "127.0.0.1") -> list[int]:
    socks = []
    for _ in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((host, 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def demo_config(n_robots: int, host: str = "127.0.0.1",
                key_file: str | Path | None = None) -> BridgeConfig:
    """A loopback bridge config with free ports, a non-trivial calibration and a signed command
    link: `key_file` if given (written if it does not exist), else a new key in a temporary
    folder."""
    if key_file is None:
        key_file = Path(tempfile.mkdtemp(prefix="sigma-demo-key-")) / "fleet.key"
    if not Path(key_file).exists():
        write_key(key_file)
    ports = free_ports(n_robots + 2, host)
    robots = tuple(RobotLink(rigid_body=101 + i, address=(host, ports[2 + i]),
                             yaw_offset_deg=(15.0 * i) % 90) for i in range(n_robots))
    return BridgeConfig(robots=robots,
                        natnet=NatNetConfig(server=host, command_port=ports[0],
                                            data_port=ports[1], local_ip=host),
                        calibration=Calibration(offset=(-1.2, 0.8, 0.0), yaw_deg=30.0),
                        key_file=str(Path(key_file).resolve()))


def run_demo(out: Path, scenario: Scenario, options: EmulatorOptions,
             emit=print, live: int | None = None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    config = demo_config(scenario.instance().n_agents, key_file=out / "fleet.key")
    # The spacing rule's reaction time: a frame's age (its latency and up to a frame period)
    # and the firmware's read of its command.
    config = replace(config, pose_latency_s=options.latency_s + 1.0 / options.rate_hz
                     + 1.0 / options.control_hz)
    written = config.to_dict()
    written["command"]["key_file"] = "fleet.key"  # beside bridge.yaml: the folder can move
    (out / "bridge.yaml").write_text(yaml.safe_dump(written, sort_keys=False))
    (out / "scenario.yaml").write_text(yaml.safe_dump(
        json.loads(json.dumps(scenario.to_dict())), sort_keys=False))
    v = options.version
    emulator_cmd = [sys.executable, "-m", "hw_bridge.emulator", "--scenario",
                    str(out / "scenario.yaml"), "--config", str(out / "bridge.yaml"),
                    "--natnet", f"{v[0]}.{v[1]}", "--rate", str(options.rate_hz),
                    "--noise", str(options.noise_m), "--latency", str(options.latency_s),
                    "--drop", str(options.drop_rate), "--seed", str(options.seed)]
    for robot, start, duration in options.lose:
        emulator_cmd += ["--lose", f"{robot}:{start}:{duration}"]
    for start, duration in options.blackout:
        emulator_cmd += ["--blackout", f"{start}:{duration}"]
    if options.forge_at is not None:
        emulator_cmd += ["--forge", str(options.forge_at), "--forge-rate",
                         str(options.forge_rate_hz), "--forge-from", options.forge_from]
    if options.estop_unsigned_at is not None:
        emulator_cmd += ["--estop-unsigned", str(options.estop_unsigned_at)]
    for robot, start in options.dead:
        emulator_cmd += ["--dead", f"{robot}:{start}"]
    stats_file = out / "emulator.json"
    stats_file.unlink(missing_ok=True)
    emulator_cmd += ["--stats-json", str(stats_file)]
    fleet_cmd = [sys.executable, "-m", "sigma.fleet_sim", "--backend", "hardware", "--config",
                 str(out / "bridge.yaml"), "--scenario", str(out / "scenario.yaml"), "--out",
                 str(out), "--summary-json", str(out / "summary.json"), "--quiet"]
    if live is not None:
        fleet_cmd += ["--live", str(live)]
    emit(f"emulator: {' '.join(emulator_cmd[1:])}")
    emulator = subprocess.Popen(emulator_cmd, stdout=open(out / "emulator.log", "w"),  # noqa: SIM115
                                stderr=subprocess.STDOUT)
    try:
        time.sleep(1.0)  # let it bind its sockets
        if emulator.poll() is not None:
            emit(f"the emulator exited with code {emulator.returncode}; see {out}/emulator.log")
            return 2
        emit(f"fleet:    {' '.join(fleet_cmd[1:])}")
        code = subprocess.call(fleet_cmd)
    finally:
        emulator.send_signal(signal.SIGTERM)
        try:
            emulator.wait(timeout=10)
        except subprocess.TimeoutExpired:
            emulator.kill()
    if stats_file.exists():
        seen = json.loads(stats_file.read_text())
        emit(f"emulator: {seen['robot_robot_contacts']} robot-robot and "
             f"{seen['robot_wall_contacts']} robot-wall contacts (MuJoCo's count), "
             f"{seen['frames_sent']} frames sent"
             + (f", {seen['forged_sent']} forged frames sent" if seen["forged_sent"] else "")
             + (f", {seen['unsigned_estops_sent']} unsigned E-STOPs sent "
                f"({seen['unsigned_estops_obeyed']} obeyed)"
                if seen.get("unsigned_estops_sent") else ""))
    emit(f"log: {out / 'run.mcap'}; emulator's own output: {out / 'emulator.log'}")
    return code


def _lose(text: str) -> tuple[int, float, float]:
    try:
        robot, start, duration = text.split(":")
        return int(robot), float(start), float(duration)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--lose {text!r}: expected ROBOT:START_S:DURATION_S") \
            from None


def _blackout(text: str) -> tuple[float, float]:
    try:
        start, duration = text.split(":")
        return float(start), float(duration)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--blackout {text!r}: expected START_S:DURATION_S") \
            from None


def _dead(text: str) -> tuple[int, float]:
    try:
        robot, start = text.split(":")
        return int(robot), float(start)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--dead {text!r}: expected ROBOT:START_S") from None


def _forge_from(text: str) -> str:
    if text not in ("port", "server"):
        raise argparse.ArgumentTypeError(f"--forge-from {text!r}: 'port' or 'server'")
    return text


def _version(text: str) -> tuple[int, int]:
    try:
        major, minor = (int(v) for v in text.split("."))
        return natnet.check_version((major, minor))
    except (ValueError, natnet.NatNetError):
        raise argparse.ArgumentTypeError(
            f"--natnet {text!r}: one of "
            f"{', '.join(f'{a}.{b}' for a, b in natnet.SUPPORTED_VERSIONS)}") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hw_bridge.emulator", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", type=Path, help="YAML scenario (sigma.fleet.Scenario keys)")
    p.add_argument("--config", type=Path, help="bridge.yaml (not with --demo)")
    p.add_argument("--demo", action="store_true", help="run emulator and fleet end to end")
    p.add_argument("--out", type=Path, default=Path("runs/emulator-demo"))
    p.add_argument("--robots", type=int, default=4, help="--demo without --scenario")
    p.add_argument("--map-size", type=int, default=10, help="--demo without --scenario")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--natnet", type=_version, default=(4, 1), help="3.0, 3.1, 4.0 or 4.1")
    p.add_argument("--rate", type=float, default=120.0, help="frames per second")
    p.add_argument("--noise", type=float, default=0.0005, help="position noise, m")
    p.add_argument("--latency", type=float, default=0.005, help="s")
    p.add_argument("--drop", type=float, default=0.0, help="fraction of frames dropped")
    p.add_argument("--lose", type=_lose, action="append", default=[],
                   help="ROBOT:START_S:DURATION_S, a rigid body not tracked for a while (START_S "
                   "from the bridge's connection)")
    p.add_argument("--blackout", type=_blackout, action="append", default=[],
                   help="START_S:DURATION_S, no frames at all for a while (from the bridge's "
                   "connection)")
    p.add_argument("--forge", type=float, metavar="START_S",
                   help="a forger copies the frame streamed START_S after the bridge's "
                        "connection and sends it again and again, numbered ever higher")
    p.add_argument("--forge-rate", type=float, default=240.0, help="forged frames per second")
    p.add_argument("--forge-from", type=_forge_from, default="port",
                   help="'port': another port of the server's address (any local process); "
                        "'server': the server's own data port (a forger spoofing the source)")
    p.add_argument("--estop-unsigned", type=float, metavar="START_S",
                   help="an attacker with no key sends every robot unsigned E-STOPs START_S "
                        "after the bridge's connection (the robots obey and latch)")
    p.add_argument("--dead", type=_dead, action="append", default=[],
                   help="ROBOT:START_S, that robot's drive stops obeying its commands (START_S "
                        "from the bridge's connection)")
    p.add_argument("--stats-json", type=Path,
                   help="write what the emulator sent and counted (contacts too) here at the end")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, metavar="PORT",
                   help="--demo: serve the fleet's run to Foxglove while it runs (as "
                        "`python -m sigma.fleet_sim --live`)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        options = EmulatorOptions(version=args.natnet, rate_hz=args.rate, noise_m=args.noise,
                                  latency_s=args.latency, drop_rate=args.drop,
                                  lose=tuple(args.lose), blackout=tuple(args.blackout),
                                  seed=args.seed, forge_at=args.forge,
                                  forge_rate_hz=args.forge_rate, forge_from=args.forge_from,
                                  estop_unsigned_at=args.estop_unsigned,
                                  dead=tuple(args.dead))
        scenario = Scenario.from_yaml(args.scenario) if args.scenario else Scenario(
            map_size=args.map_size, robots=args.robots, seed=args.seed,
            time_limit_s=90.0, control_hz=50.0)  # planned by the shielded SIGMA, as simulated
        if args.demo:
            options.check_robots(scenario.instance().n_agents)
            return run_demo(args.out, scenario, options, live=args.live)
        if args.live is not None:
            p.error("--live serves the fleet's run: it goes with --demo")
        if args.config is None:
            p.error("--config bridge.yaml is needed (or --demo)")
        config = BridgeConfig.from_yaml(args.config)
        emulator = MotiveEmulator(scenario, config, options)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: emulator.stop())
    nat = config.natnet
    log.info("streaming %d robots, NatNet %d.%d at %.0f Hz, command port %s:%d (%s)",
             emulator.n, *options.version, options.rate_hz, nat.server, nat.command_port,
             "multicast" if nat.multicast else "unicast")
    try:
        stats = emulator.serve(args.duration)
    except KeyboardInterrupt:
        stats = emulator.stats
    finally:
        emulator.close()
    stats.robot_robot_contacts = emulator.sim.robot_robot_contacts
    stats.robot_wall_contacts = emulator.sim.robot_wall_contacts
    log.info("done: %s; robot-robot contacts %d, robot-wall %d", stats,
             emulator.sim.robot_robot_contacts, emulator.sim.robot_wall_contacts)
    if args.stats_json is not None:
        args.stats_json.write_text(json.dumps(asdict(stats), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
