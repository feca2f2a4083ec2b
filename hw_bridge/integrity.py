"""What the bridge checks of each robot's tracked motion before the fleet acts on it: motion
the robot cannot make, and motion that does not follow what it was commanded. NatNet is not
authenticated (docs/threats.md), so these checks are what stands between a forged or corrupt
pose and the fleet's controller: a pose that fails them is not used, and the backend raises
its alarm (`HardwareBackend.alarm()`), which e-stops the fleet naming the cause.

Every check is vectorized over the robots of a frame, with generous margins over the robot's
own limits (`robots/mecanum/params.yaml`), so that noise, latency and a late frame never trip
them:

- step: between two poses of a robot, it moves at most `SPEED_MARGIN` x its top speed (the
  wheels' rim speed) x the time between them, plus `POSE_JUMP_M` (tracking noise, a marker
  swap's jitter); it turns at most `SPEED_MARGIN` x its top yaw rate, plus `YAW_JUMP_RAD`. The
  time is Motive's (the frames' timestamps), bounded by the time between their arrivals plus
  `RX_SLACK_S` (so that a forged timestamp buys no distance).
- speed and acceleration: over windows of at least `ACCEL_WINDOW_S`, its speed is at most
  `SPEED_MARGIN` x its top speed plus `ACCEL_NOISE_MPS`, and grows by at most `ACCEL_MARGIN` x
  its drive's acceleration (wheel acceleration x radius) x the time, plus `ACCEL_NOISE_MPS`
  (braking is not bounded: an e-stop brakes harder than the drive speeds up).
- against the command sent: over windows of at least `COMMAND_WINDOW_S`, a robot commanded
  to drive at `MIN_COMMANDED_MPS` or more the whole window moves at least `SLOW_SHARE` of the
  commanded path (a robot whose E-STOP someone latched, a robot dead or stuck, a frozen or
  replayed stream: the command link has no replies, so this is how the fleet learns that
  robots stopped obeying; every robot failing in one window is named), and
  no robot moves further than `FAST_MARGIN` x the fastest it was commanded in this window and
  the one before, plus `FAST_SLACK_MPS` x the time and `FAST_NOISE_M` (a forged pose, a robot
  pushed or running away).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robots.mecanum.params import RobotParams

SPEED_MARGIN = 2.0
POSE_JUMP_M = 0.03
YAW_JUMP_RAD = 0.15
RX_SLACK_S = 0.05
ACCEL_WINDOW_S = 0.1
ACCEL_MARGIN = 2.0
ACCEL_NOISE_MPS = 0.1
COMMAND_WINDOW_S = 0.5
MIN_COMMANDED_MPS = 0.05
SLOW_SHARE = 0.25
FAST_MARGIN = 1.5
FAST_SLACK_MPS = 0.1
FAST_NOISE_M = 0.02


@dataclass(frozen=True)
class MotionLimits:
    """What a robot's drive can do at most."""

    speed: float
    """m/s: the wheels' rim speed (a mecanum robot is no faster in any direction)."""
    yaw_rate: float
    """rad/s: rim speed over the wheel base's half length plus half width."""
    accel: float
    """m/s^2: the wheels' acceleration at the rim."""

    @classmethod
    def of(cls, params: RobotParams) -> MotionLimits:
        w, m = params.wheels, params.motors
        rim = m.max_speed * w.radius
        return cls(rim, rim / (w.base_x + w.base_y), m.max_acceleration * w.radius)


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


class MotionCheck:
    """Per robot: the last accepted pose, the windows of the acceleration and command checks,
    and the commands sent. `frame` vets one frame's poses; `command` records what was sent."""

    def __init__(self, n: int, limits: MotionLimits, rigid_bodies: np.ndarray) -> None:
        self.n, self.limits = n, limits
        self.rigid_bodies = np.asarray(rigid_bodies)
        self.xyyaw = np.zeros((n, 3))
        self.ts = np.full(n, -np.inf)  # Motive's timestamp of the last accepted pose
        self.t = np.full(n, -np.inf)  # its arrival (the backend's clock)
        # acceleration windows
        self._win_xy = np.zeros((n, 2))
        self._win_ts = np.full(n, -np.inf)
        self._win_t = np.full(n, -np.inf)
        self._win_v = np.full(n, np.nan)
        self._win_dt = np.full(n, np.nan)
        # command windows (the backend's clock)
        self._anchor_xy = np.zeros((n, 2))
        self._anchor_t = np.full(n, -np.inf)
        self._path = np.zeros(n)  # commanded path since the anchor, up to the last command
        self._cmd_min = np.zeros(n)
        self._cmd_max = np.zeros(n)
        self._prev_cmd_max = np.zeros(n)
        self._speed = np.zeros(n)  # the planar speed last commanded
        self._cmd_t = -np.inf
        self.rejected = 0
        """Poses refused (their robot kept its last pose)."""

    def command(self, twists: np.ndarray, t: float) -> None:
        """The twists (n, 3) sent at time t."""
        speed = np.linalg.norm(np.asarray(twists, dtype=np.float64)[:, :2], axis=1)
        if np.isfinite(self._cmd_t):
            self._path += self._speed * (t - self._cmd_t)
        self._speed, self._cmd_t = speed, t
        self._cmd_min = np.minimum(self._cmd_min, speed)
        self._cmd_max = np.maximum(self._cmd_max, speed)

    def _name(self, r: int) -> str:
        return f"robot {r} (rigid body {int(self.rigid_bodies[r])})"

    def frame(self, idx: np.ndarray, world: np.ndarray, ts: float,
              t: float) -> tuple[np.ndarray, str]:
        """Vet the poses `world` (k, 3: x, y, yaw) of robots `idx` (k,) from one frame (Motive's
        timestamp `ts`, arrived at `t`): which to accept (k,) bool, and the first finding ('' for
        none). Accepted poses become the robots' last ones."""
        known = np.isfinite(self.t[idx])
        dt_ts = ts - self.ts[idx]
        dt_rx = t - self.t[idx] + RX_SLACK_S
        dt = np.maximum(np.where(dt_ts > 0, np.minimum(dt_ts, dt_rx), dt_rx), 0.0)
        dt = np.where(known, dt, 0.0)
        step = np.linalg.norm(world[:, :2] - self.xyyaw[idx, :2], axis=1)
        turn = np.abs(_wrap(world[:, 2] - self.xyyaw[idx, 2]))
        reach = SPEED_MARGIN * self.limits.speed * dt + POSE_JUMP_M
        swing = SPEED_MARGIN * self.limits.yaw_rate * dt + YAW_JUMP_RAD
        jumped = known & (step > reach)
        spun = known & ~jumped & (turn > swing)
        ok = ~(jumped | spun)
        reason = ""
        if jumped.any():
            k = int(np.argmax(jumped))
            reason = (f"implausible tracking: {self._name(int(idx[k]))} moved {step[k]:.2f} m in "
                      f"{dt[k] * 1000:.0f} ms, it can move {reach[k]:.2f} m at most (a forged "
                      f"or corrupt pose)")
        elif spun.any():
            k = int(np.argmax(spun))
            reason = (f"implausible tracking: {self._name(int(idx[k]))} turned "
                      f"{np.degrees(turn[k]):.0f} degrees in {dt[k] * 1000:.0f} ms, it can turn "
                      f"{np.degrees(swing[k]):.0f} at most (a forged or corrupt pose)")
        self.rejected += int((~ok).sum())
        idx, world = idx[ok], world[ok]
        self.xyyaw[idx], self.ts[idx], self.t[idx] = world, ts, t
        found = self._accelerations(idx, world[:, :2], ts, t)
        found2 = self._against_commands(idx, world[:, :2], t)
        return ok, reason or found or found2

    def _accelerations(self, idx: np.ndarray, xy: np.ndarray, ts: float, t: float) -> str:
        first = ~np.isfinite(self._win_t[idx])
        dt = np.minimum(ts - self._win_ts[idx], t - self._win_t[idx] + RX_SLACK_S)
        due = first | (dt >= ACCEL_WINDOW_S)
        if not due.any():
            return ""
        i, first = idx[due], first[due]
        dt = np.where(first, np.nan, dt[due])
        with np.errstate(invalid="ignore"):
            v = np.linalg.norm(xy[due] - self._win_xy[i], axis=1) / dt  # NaN: no window yet
            before, before_dt = self._win_v[i], self._win_dt[i]
            allowed = ACCEL_MARGIN * self.limits.accel * 0.5 * (dt + before_dt) \
                + ACCEL_NOISE_MPS
            bad = (v - before) > allowed  # NaN (no window before): False
            fast = v > SPEED_MARGIN * self.limits.speed + ACCEL_NOISE_MPS
        self._win_xy[i], self._win_ts[i], self._win_t[i] = xy[due], ts, t
        self._win_v[i], self._win_dt[i] = v, dt
        if fast.any():
            k = int(np.argmax(fast))
            return (f"implausible tracking: {self._name(int(i[k]))} moves at {v[k]:.2f} m/s, "
                    f"its drive manages {self.limits.speed:.2f} m/s (a forged or corrupt pose)")
        if not bad.any():
            return ""
        k = int(np.argmax(bad))
        return (f"implausible tracking: {self._name(int(i[k]))} sped up from {before[k]:.2f} "
                f"to {v[k]:.2f} m/s within {dt[k]:.2f} s, more than its drive's "
                f"{self.limits.accel:.1f} m/s^2 allows (a forged or corrupt pose, or the robot "
                f"was hit)")

    def _not_following(self, robots: np.ndarray, moved: np.ndarray, span: np.ndarray,
                       path: np.ndarray) -> str:
        """The alarm for robots that stand (or crawl) while commanded to drive: each of them
        named, and what stops a robot without a word to the fleet (the command link has no
        replies): its E-STOP latched (anyone on the network can send one unsigned, and robots
        obey it, fail-safe), the robot dead or stuck, or tracking that no longer shows it."""
        order = np.argsort(robots, kind="stable")
        robots, moved, span, path = robots[order], moved[order], span[order], path[order]
        parts = [f"{self._name(int(robots[0]))} moved {moved[0]:.3f} m in {span[0]:.2f} s "
                 f"while commanded {path[0]:.2f} m"]
        parts += [f"{self._name(int(r))} {m:.3f} of {c:.2f} m"
                  for r, m, c in zip(robots[1:], moved[1:], path[1:], strict=True)]
        if len(robots) > 1:
            cause = (f"{len(robots)} robots stopped together: most likely an E-STOP latched on "
                     f"them, which anyone on the network can send unsigned; else robots dead or "
                     f"stuck, or a frozen or replayed tracking stream")
        else:
            cause = (f"robot {int(robots[0])} dead, stuck or its E-STOP latched, or a frozen or "
                     f"replayed tracking stream")
        return (f"robots do not follow their commands: {'; '.join(parts)} ({cause}. Check the "
                f"robots; if latched: python -m hw_bridge.estop --config bridge.yaml --resume, "
                f"then run again)")

    def _against_commands(self, idx: np.ndarray, xy: np.ndarray, t: float) -> str:
        first = ~np.isfinite(self._anchor_t[idx])
        span = t - self._anchor_t[idx]
        due = first | (span >= COMMAND_WINDOW_S)
        if not due.any():
            return ""
        i, span, first = idx[due], span[due], first[due]
        since_cmd = t - self._cmd_t if np.isfinite(self._cmd_t) else 0.0
        path = self._path[i] + self._speed[i] * since_cmd
        moved = np.linalg.norm(xy[due] - self._anchor_xy[i], axis=1)
        fastest = np.maximum(self._cmd_max[i], self._prev_cmd_max[i])
        slow = ~first & (self._cmd_min[i] >= MIN_COMMANDED_MPS) & (moved < SLOW_SHARE * path)
        fast = ~first & (moved > (FAST_MARGIN * fastest + FAST_SLACK_MPS) * span + FAST_NOISE_M)
        reason = ""
        if slow.any():
            reason = self._not_following(i[slow], moved[slow], span[slow], path[slow])
        elif fast.any():
            k = int(np.argmax(fast))
            reason = (f"tracking does not follow the commands: {self._name(int(i[k]))} moved "
                      f"{moved[k]:.2f} m in {span[k]:.2f} s, commanded {fastest[k]:.2f} m/s at "
                      f"most (a forged pose, or the robot pushed or running away)")
        # The next window starts here; its path counts from now.
        self._anchor_xy[i], self._anchor_t[i] = xy[due], t
        self._prev_cmd_max[i] = np.where(first, self._speed[i], self._cmd_max[i])
        self._path[i] = -self._speed[i] * since_cmd
        self._cmd_min[i] = self._cmd_max[i] = self._speed[i]
        return reason
