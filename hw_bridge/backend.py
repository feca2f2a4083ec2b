"""`HardwareBackend`: the fleet's Backend protocol on real robots. Poses come from OptiTrack
(NatNet, converted to the grid's z-up world at this edge), commands go out on the robot command
link, and time is the wall clock. The fleet code drives it exactly as it drives MuJoCo.

Robot i of the fleet is `config.robots[i]`: its rigid body id in Motive and the address its
command receiver listens on; the command link's robot id is i. Everything the bridge receives
(every mocap frame, raw, in Motive's frame) and sends (every command) is kept for the run log
(`traffic()`).

Tracking is not authenticated (docs/threats.md); what the bridge can check, it checks, and
`alarm()` names the first thing it no longer trusts, which the fleet's safety layer turns into
an e-stop of every robot (and the backend itself sends only zero twists from then on):

- the stream (`client.NatNetClient`): frames from a source other than the server's data port,
  two streams interleaved, a frame number that jumps;
- a frozen stream: no new frame for `stream_timeout_s` (default: the watchdog's
  `safety.stale_after_s`), or frames whose poses do not change at all for as long while robots
  are commanded to move;
- each robot's motion (`integrity.MotionCheck`): steps, turns and accelerations its drive
  cannot make, and motion that does not follow the commands sent. A pose that fails is not
  used.

A rigid body whose quaternion is not a rotation (all zero, not of unit length, NaN) has no
pose: its robot is not tracked in that frame (the watchdog stops it).
"""

from __future__ import annotations

import json
import logging
import threading
import time

import numpy as np

from robots.mecanum import kinematics
from robots.mecanum.params import RobotParams
from sigma.fleet.backend import BackendFactory, Contact, DriveTuning, PoseReading
from sigma.fleet.runlog.channels import COMMANDS, MOCAP

from .client import NatNetClient, Received
from .command_link import CommandSender
from .config import BridgeConfig
from .integrity import MotionCheck, MotionLimits
from .natnet import UNIT_TOLERANCE

log = logging.getLogger(__name__)

RECEIVER_STALL_S = 2.0
"""The NatNet receiving thread not running for this long is a frozen stream too."""
MOVING_MPS = 0.01
MOVING_RAD_S = 0.05
"""A commanded twist above these counts as 'commanded to move' (for the frozen-poses check)."""


class WallClock:
    """Seconds since the backend started (time.monotonic)."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.epoch_ns = time.time_ns()

    def now(self) -> float:
        return time.monotonic() - self.t0


class HardwareBackend:
    """`sigma.fleet.Backend` on real robots: poses from NatNet, twists on the command link."""

    name = "hardware"
    fidelity = None  # real robots
    TUNING = DriveTuning(
        # Poses come late (tracking, the link) and stops overshoot by up to 2 cm or so
        # (measured on the emulator's robots: without it, a few of 300 recorded footprints per
        # run reached 1 to 5 mm into a cell not held).
        footprint_margin=0.02,
        turn_speed=0.1,
        # Real robots' stops were not measured: a follower counts on the envelope's planned
        # braking only, at this share of the acceleration limit.
        brake_share=0.4, stops_measured=False,
        real_time=True)
    """How the fleet drives real robots (`sigma.fleet.backend.DriveTuning`): a wider
    footprint, slower turns, softer planned braking."""

    def __init__(self, config: BridgeConfig, n_robots: int, params: RobotParams | None = None,
                 client: NatNetClient | None = None,
                 sender: CommandSender | None = None) -> None:
        if len(config.robots) < n_robots:
            raise ValueError(f"the bridge config lists {len(config.robots)} robots, the "
                             f"scenario has {n_robots}")
        self.config = config
        self.n_robots = n_robots
        self.params = params or RobotParams.load()
        self.clock = WallClock()
        self.safety_limits = config.safety
        self.geofence_margin = config.geofence_margin
        self.pose_latency_s = config.pose_latency_s
        self.tuning = self.TUNING
        links = config.robots[:n_robots]
        nat = config.natnet
        self.client = client or NatNetClient(
            nat.server, nat.command_port, nat.multicast, nat.group, nat.data_port, nat.local_ip,
            nat.version, source=nat.source, source_port=nat.source_port)
        self.sender = sender or CommandSender({i: tuple(link.address)
                                               for i, link in enumerate(links)},
                                              config.command_keys(n_robots), config.ttl_s)
        self.rigid_bodies = np.array([link.rigid_body for link in links], dtype=np.int64)
        self.yaw_offset = np.radians([link.yaw_offset_deg for link in links])
        self._order = np.argsort(self.rigid_bodies)
        self._sorted_ids = self.rigid_bodies[self._order]
        self._xyyaw = np.zeros((n_robots, 3))
        self._stamp = np.full(n_robots, -np.inf)
        self._prev_xyyaw = np.zeros((n_robots, 3))
        self._prev_stamp = np.full(n_robots, -np.inf)
        self._twists = np.zeros((n_robots, 3))
        self._next_tick: float | None = None
        self._traffic: list[tuple[float, str, dict]] = []
        self._near: set[tuple[int, int]] = set()
        self._contacts: list[Contact] = []
        self.robot_robot_contacts = 0
        self.robot_wall_contacts = None  # not measurable from poses
        self.frames_received = 0
        self.commands_sent = 0
        self.guard_stops = 0
        """Robots the guard thread stopped before the fleet loop did."""
        self.ticks = 0
        self.late_ticks = 0
        """Control ticks whose work ended past the next tick's time: the robots kept their last
        twist meanwhile (a busy CPU, a slow planner step). Real robots' margins pay for it."""
        self.max_late_s = 0.0
        self.max_late_at = float("nan")
        """Run time (s, the backend's clock) at which the worst of the late ticks ended."""
        self.stream_timeout_s = config.stream_timeout_s or config.safety.stale_after_s
        """s without a new frame (or with frozen poses while robots are commanded to move)
        after which the stream counts as frozen: the alarm."""
        self.motion = MotionCheck(n_robots, MotionLimits.of(self.params), self.rigid_bodies)
        self.invalid_poses = 0
        """Rigid bodies of ours flagged tracked whose pose was no pose (a quaternion that is not
        a rotation, a NaN): not used."""
        self._raw = np.full((n_robots, 7), np.nan)  # the last frame's raw pose of each robot
        self._poses_moved_at = -np.inf  # the last frame in which a robot's raw pose changed
        self._moving_since: float | None = None  # commanded to move since (None: all still)
        self._alarm = ""
        self.alarm_at: float | None = None
        """The backend's clock when the alarm was raised."""
        self._lock = threading.RLock()
        self._guard_stop = threading.Event()
        self._guard: threading.Thread | None = None

    @classmethod
    def factory(cls, config: BridgeConfig) -> BackendFactory:
        """The `BackendFactory` `run_fleet` takes: real robots as `config` describes them."""
        def build(inst, scenario, params: RobotParams) -> HardwareBackend:
            return cls(config, inst.n_agents, params)

        return build

    # -- start-up ----------------------------------------------------------------------------

    def start(self, starts_xy: np.ndarray) -> str:
        """Connect to Motive, wait until every robot is tracked, and check that each stands on
        its start cell; the line says what it connected to."""
        connected = self.connect()
        self.check_starts(starts_xy)
        return f"connected to {connected}"

    def connect(self) -> str:
        info = self.client.connect(self.config.connect_timeout_s)
        self.client.start()
        deadline = time.monotonic() + self.config.connect_timeout_s
        while time.monotonic() < deadline:
            self.poses()
            if np.isfinite(self._stamp).all():
                break
            time.sleep(0.02)
        else:
            missing = self.rigid_bodies[~np.isfinite(self._stamp)].tolist()
            raise RuntimeError(f"rigid bodies {missing} were not tracked within "
                               f"{self.config.connect_timeout_s:.1f} s of connecting to "
                               f"{info.application} (are they defined and visible in Motive?)")
        self._guard = threading.Thread(target=self._guard_loop, name="bridge-guard", daemon=True)
        self._guard.start()
        v = self.client.version
        return f"{info.application} {'.'.join(map(str, info.server_version))}, NatNet {v[0]}.{v[1]}"

    def check_starts(self, starts_xy: np.ndarray) -> None:
        """Every robot must stand on its start cell before anything moves."""
        reading = self.poses()
        err = np.linalg.norm(reading.xyyaw[:, :2] - starts_xy, axis=1)
        far = np.flatnonzero(err > self.config.start_tolerance_m)
        if far.size:
            r = int(far[0])
            raise RuntimeError(
                f"robot {r} (rigid body {self.rigid_bodies[r]}) is at "
                f"({reading.xyyaw[r, 0]:.3f}, {reading.xyyaw[r, 1]:.3f}) m, {err[r]:.3f} m from "
                f"its start cell's centre ({starts_xy[r, 0]:.3f}, {starts_xy[r, 1]:.3f}); "
                f"{far.size} robot(s) off their starts by more than "
                f"{self.config.start_tolerance_m} m (place them, or check the calibration)")

    # -- the Backend protocol ----------------------------------------------------------------

    def poses(self) -> PoseReading:
        with self._lock:
            self._pump()
            now = self.clock.now()
            valid = np.isfinite(self._stamp)
            self._proximity(now, valid)
            return PoseReading(self._xyyaw.copy(), self._stamp.copy(), valid)

    def _pump(self) -> None:
        for rec in self.client.take():
            self._ingest(rec)

    def _guard_loop(self, period: float = 0.01) -> None:
        """Defence in depth beside the fleet's watchdog: every 10 ms, a robot whose pose is
        stale but which is still commanded to move gets zero twist at once, even if the fleet
        loop is late (a slow planner step, a stalled log write); once the alarm is raised,
        every robot does."""
        limit = self.config.safety.stale_after_s
        while not self._guard_stop.wait(period):
            with self._lock:
                self._pump()
                self._check_stream()
                stale = self.clock.now() - self._stamp > limit
                moving = np.abs(self._twists).max(axis=1) > 0
                hit = (stale | bool(self._alarm)) & moving
                if hit.any():
                    self.guard_stops += int(hit.sum())
                    self._twists[hit] = 0.0
                    self._send(self._twists)

    def _ingest(self, rec: Received) -> None:
        bodies = rec.frame.rigid_bodies
        t = rec.received_at - self.clock.t0
        self.frames_received += 1
        self._traffic.append((t, MOCAP, _mocap_fields(rec)))
        # Rigid body id -> robot index (-1: a body that is not ours), vectorized.
        at = np.minimum(np.searchsorted(self._sorted_ids, bodies.ids), self.n_robots - 1)
        robots = np.where(self._sorted_ids[at] == bodies.ids, self._order[at], -1)
        with np.errstate(invalid="ignore", over="ignore"):
            unit = np.abs(np.linalg.norm(bodies.quaternion, axis=1) - 1.0) <= UNIT_TOLERANCE
        pose = np.isfinite(bodies.position).all(axis=1) & unit
        ok = (robots >= 0) & bodies.tracking_valid & pose
        no_pose = (bodies.tracking_valid & ~pose) if bodies.no_pose is None \
            else (bodies.no_pose | (bodies.tracking_valid & ~pose))
        self.invalid_poses += int(((robots >= 0) & no_pose).sum())
        if not ok.any():
            self._poses_moved_at = t  # none of ours tracked: lost (the watchdog), not frozen
            return
        idx = robots[ok]
        raw = np.concatenate([bodies.position[ok], bodies.quaternion[ok]], axis=1)
        if not np.array_equal(raw, self._raw[idx]):
            self._poses_moved_at = t
        self._raw[idx] = raw
        world = self.config.calibration.to_world(bodies.position[ok], bodies.quaternion[ok],
                                                 self.yaw_offset[idx])
        accept, finding = self.motion.frame(idx, world, rec.frame.timestamp, t)
        if finding:
            self._raise(finding)
        idx, world = idx[accept], world[accept]
        self._prev_xyyaw[idx], self._prev_stamp[idx] = self._xyyaw[idx], self._stamp[idx]
        self._xyyaw[idx], self._stamp[idx] = world, t

    def _check_stream(self) -> None:
        """The stream's own findings, and whether it froze (no new frame, its receiver not
        running, or no pose changing while robots are commanded to move)."""
        client = self.client
        if client.alarm:
            self._raise(client.alarm)
        if self._alarm or not client.receiving:
            if client.started and not client.receiving and not self._guard_stop.is_set():
                self._raise("tracking stream frozen: the NatNet receiving thread stopped")
            return
        limit = self.stream_timeout_s
        drained, last = client.drained_at, client.last_frame_at
        if drained is not None and last is not None and drained - last > limit:
            self._raise(f"tracking stream frozen: no new NatNet frame for {drained - last:.3f} "
                        f"s (more than {limit:g} s)")
            return
        if drained is not None and client.clock() - drained > RECEIVER_STALL_S:
            self._raise(f"tracking stream frozen: the NatNet receiver has not run for "
                        f"{client.clock() - drained:.1f} s")
            return
        now = self.clock.now()
        if self._moving_since is not None and np.isfinite(self._poses_moved_at):
            frozen = now - max(self._poses_moved_at, self._moving_since)
            if frozen > limit + self.config.pose_latency_s:
                self._raise(f"tracking stream frozen: NatNet frames come, but no robot's pose "
                            f"changed for {now - self._poses_moved_at:.2f} s while robots were "
                            f"commanded to move (a replayed frame?)")

    def _raise(self, reason: str) -> None:
        """The alarm (the first reason stays): from now on every robot gets zero twist."""
        if self._alarm:
            return
        self._alarm = reason
        self.alarm_at = self.clock.now()
        log.error("bridge alarm: %s", reason)
        if np.abs(self._twists).max(initial=0.0) > 0:
            self._twists[:] = 0.0
            self._send(self._twists)

    def _proximity(self, now: float, valid: np.ndarray) -> None:
        """Robots closer than a chassis width: a contact as far as poses can tell."""
        xy = self._xyyaw[:, :2]
        d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
        close = (d < self.params.chassis.width) & valid[:, None] & valid[None]
        pairs = {(int(a), int(b)) for a, b in zip(*np.nonzero(np.triu(close, 1)), strict=True)}
        for a, b in sorted(pairs - self._near):
            self.robot_robot_contacts += 1
            self._contacts.append(Contact(now, "robot-robot (poses)", a, b))
        self._near = pairs

    def command(self, twists: np.ndarray) -> None:
        with self._lock:
            self._twists = np.asarray(twists, dtype=np.float64).reshape(self.n_robots, 3).copy()
            self._send(self._twists)

    def _send(self, twists: np.ndarray) -> None:
        if self._alarm:  # tracking not trusted: nothing moves any more
            twists = np.zeros_like(twists)
        ids = np.arange(self.n_robots)
        self.commands_sent += self.sender.send(ids, twists)
        stamps = self.sender.last_stamps(ids).tolist()
        t = self.clock.now()
        self.motion.command(twists, t)
        moving = (np.linalg.norm(twists[:, :2], axis=1) > MOVING_MPS) \
            | (np.abs(twists[:, 2]) > MOVING_RAD_S)
        if not moving.any():
            self._moving_since = None
        elif self._moving_since is None:
            self._moving_since = t
        self._traffic.append((t, COMMANDS, {
            "robots": ids, "stamp_us": stamps, "vx": twists[:, 0], "vy": twists[:, 1],
            "wz": twists[:, 2], "ttl_s": self.config.ttl_s, "flags": 0}))

    def advance(self, dt: float) -> None:
        """Wait for the next control tick (drift-free; a late tick does not pile up)."""
        now = time.monotonic()
        if self._next_tick is not None:
            self.ticks += 1
            late = now - (self._next_tick + dt)
            if late > 0:
                self.late_ticks += 1
                if late > self.max_late_s:
                    self.max_late_s, self.max_late_at = late, self.clock.now()
        self._next_tick = now + dt if self._next_tick is None else \
            max(self._next_tick + dt, now)
        delay = self._next_tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def measured_twists(self) -> np.ndarray:
        """Body-frame twists from the last two poses of each robot."""
        dt = self._stamp - self._prev_stamp
        ok = np.isfinite(dt) & (dt > 1e-4)
        d = self._xyyaw - self._prev_xyyaw
        d[:, 2] = np.arctan2(np.sin(d[:, 2]), np.cos(d[:, 2]))
        world = np.where(ok[:, None], d / np.where(ok, dt, 1.0)[:, None], 0.0)
        return kinematics.world_to_body(world, self._xyyaw[:, 2])

    def wheel_speeds(self) -> np.ndarray:
        """The wheel speeds the commanded twists ask for (what the robots' firmware runs)."""
        w = self.params.wheels
        return kinematics.inverse(self._twists, w.radius, w.base_x, w.base_y,
                                  self.params.motors.max_speed)

    def traffic(self) -> list[tuple[float, str, dict]]:
        """What was received and sent since the last call: (t, topic, message fields)."""
        with self._lock:
            out, self._traffic = self._traffic, []
        return out

    def halt(self, robots: np.ndarray) -> None:
        """Zero twist to these robots now (their firmware brakes as hard as it can)."""
        with self._lock:
            self._twists[np.asarray(robots, dtype=bool)] = 0.0
            self._send(self._twists)

    def estop(self) -> None:
        with self._lock:
            self._twists[:] = 0.0
            self.sender.estop()
            self._log_estop()

    def _log_estop(self) -> None:
        t = self.clock.now()
        zeros = np.zeros(self.n_robots)
        self._traffic.append((t, COMMANDS, {
            "robots": np.arange(self.n_robots),
            "stamp_us": self.sender.last_stamps(np.arange(self.n_robots)), "vx": zeros,
            "vy": zeros, "wz": zeros, "ttl_s": self.config.ttl_s, "flags": 1}))

    def stop(self) -> None:
        """Zero twist to every robot, a few times (UDP may drop one)."""
        for _ in range(3):
            self.command(np.zeros((self.n_robots, 3)))

    def take_contacts(self) -> list[Contact]:
        with self._lock:
            out, self._contacts = self._contacts, []
        return out

    def scene(self) -> None:
        return None  # real robots: re-render a run from its log instead

    def metadata(self) -> dict[str, str]:
        return {"kind": self.name, "bridge": json.dumps(self.config.to_dict())}

    def stats(self) -> dict:
        return {"link": self.link_stats()}

    def alarm(self) -> str:
        """Why the run must stop ('' for nothing): the first finding of the stream, of a
        robot's motion, or of a frozen stream (see the module's docstring)."""
        with self._lock:
            self._pump()
            self._check_stream()
            return self._alarm

    def report(self) -> list[str]:
        """What the link carried, and how late the control loop ran, for the printed summary."""
        link = self.link_stats()
        natnet = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in link["natnet"].items())
        signed = "signed" if link["signed"] else "UNSIGNED (insecure)"
        lines = [f"bridge             {link['frames_received']} mocap frames in, "
                 f"{link['commands_sent']} {signed} commands out, "
                 f"{link['send_errors']} send errors" + (f"; NatNet: {natnet}" if natnet else "")]
        track = link["tracking"]
        lines.append(f"tracking           {track['implausible_poses']} implausible poses, "
                     f"{track['invalid_poses']} invalid (no rotation), "
                     f"{track['foreign_frames']} frames from other sources"
                     + (f"; ALARM: {track['alarm']}" if track["alarm"] else ""))
        loop = link["loop"]
        lines.append(f"control loop       {loop['late_ticks']} of {loop['ticks']} ticks late"
                     + (f" (at most {loop['max_late_ms']:.1f} ms, at t = "
                        f"{loop['max_late_at_s']:.2f} s): the robots kept their last command "
                        f"meanwhile" if loop["late_ticks"] else ""))
        return lines

    def link_stats(self) -> dict:
        return {"frames_received": self.frames_received, "commands_sent": self.commands_sent,
                "signed": self.sender.signed,
                "guard_stops": self.guard_stops,
                "send_errors": self.sender.send_errors,
                "natnet": dict(self.client.stats),
                "tracking": {"alarm": self._alarm or None,
                             "alarm_at_s": None if self.alarm_at is None
                             else round(self.alarm_at, 3),
                             "implausible_poses": self.motion.rejected,
                             "invalid_poses": self.invalid_poses,
                             "foreign_frames": sum(self.client.foreign.values()),
                             "alerts": dict(self.client.alerts),
                             "stream_timeout_s": self.stream_timeout_s},
                "loop": {"ticks": self.ticks, "late_ticks": self.late_ticks,
                         "max_late_ms": round(self.max_late_s * 1000, 1),
                         "max_late_at_s": None if self.late_ticks == 0
                         else round(self.max_late_at, 2)}}

    def close(self) -> None:
        self._guard_stop.set()
        if self._guard is not None:
            self._guard.join(timeout=1.0)
        try:
            self.stop()
        finally:
            self.client.close()
            self.sender.close()


def _mocap_fields(rec: Received) -> dict:
    """A NatNet frame as `sigma.MocapFrame` fields (Motive's frame, Y up by default)."""
    f, b = rec.frame, rec.frame.rigid_bodies
    p, q = b.position, b.quaternion
    return {"frame": f.frame_number, "motive_timestamp": f.timestamp, "ids": b.ids,
            "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "qx": q[:, 0], "qy": q[:, 1],
            "qz": q[:, 2], "qw": q[:, 3], "valid": b.tracking_valid, "error": b.mean_error}
