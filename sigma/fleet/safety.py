"""Safety between the fleet's controller and any backend, the same in simulation and on
hardware: a pose watchdog, speed / acceleration / geofence limits, and an e-stop.

- Watchdog: a robot whose pose is invalid or older than `stale_after_s` (0.1 s by default) is
  commanded zero twist at once, and the fleet executor is held (no robot is given a new cell)
  until tracking returns; then the fleet resumes by itself.
- Limits: planar speed and yaw rate are clamped; the change of a command per tick is bounded
  by the acceleration limits. Stops (watchdog, e-stop) are never rate-limited.
- Geofence: a robot measured outside the fence (the map's bounds plus a margin, by default)
  e-stops the fleet: something is wrong with the calibration or the robot.
- E-stop: every robot stops at once and stays stopped (latched) until the run ends.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SafetyLimits:
    stale_after_s: float = 0.1
    max_speed: float = 0.5
    """m/s, norm of (vx, vy)."""
    max_yaw_rate: float = 2.5
    """rad/s"""
    max_accel: float = 2.0
    """m/s^2, per axis change of the commanded body velocity."""
    max_yaw_accel: float = 10.0
    """rad/s^2"""
    geofence: tuple[float, float, float, float] | None = None
    """(x_min, y_min, x_max, y_max) in world metres; None: no fence."""

    def __post_init__(self) -> None:
        for key in ("stale_after_s", "max_speed", "max_yaw_rate", "max_accel", "max_yaw_accel"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"safety.{key} = {value}: must be a positive number")
        if self.geofence is not None:
            x0, y0, x1, y1 = self.geofence
            if not (x0 < x1 and y0 < y1):
                raise ValueError(f"safety.geofence = {list(self.geofence)}: expected "
                                 f"[x_min, y_min, x_max, y_max] with min < max")


@dataclass
class SafetyEvents:
    stale: list[int] = field(default_factory=list)
    """Robots whose tracking was just lost."""
    recovered: list[int] = field(default_factory=list)
    estop: str = ""
    """The reason, on the tick the e-stop latched."""


class Safety:
    def __init__(self, limits: SafetyLimits, n_robots: int) -> None:
        self.limits = limits
        self.n = n_robots
        self.stale = np.zeros(n_robots, dtype=bool)
        self.estopped = False
        self.estop_reason = ""
        self.stale_since = np.full(n_robots, np.nan)
        self._last = np.zeros((n_robots, 3))
        self._pending_estop = ""

    def estop(self, reason: str) -> None:
        """Latch the e-stop (from a key press, a command, or the geofence)."""
        if not self.estopped:
            self.estopped = True
            self.estop_reason = reason
            self._pending_estop = reason

    def check(self, now: float, xyyaw: np.ndarray, stamp: np.ndarray,
              valid: np.ndarray) -> SafetyEvents:
        """Update the watchdog from a pose reading; call once per control tick."""
        lim = self.limits
        stale = ~np.asarray(valid, dtype=bool) | (now - np.asarray(stamp) > lim.stale_after_s)
        events = SafetyEvents(stale=np.flatnonzero(stale & ~self.stale).tolist(),
                              recovered=np.flatnonzero(~stale & self.stale).tolist())
        self.stale_since = np.where(stale & ~self.stale, now, self.stale_since)
        self.stale_since = np.where(stale, self.stale_since, np.nan)
        self.stale = stale
        if lim.geofence is not None:
            x0, y0, x1, y1 = lim.geofence
            x, y = xyyaw[:, 0], xyyaw[:, 1]
            out = ~stale & ((x < x0) | (x > x1) | (y < y0) | (y > y1))
            if out.any():
                r = int(np.flatnonzero(out)[0])
                self.estop(f"geofence: robot {r} at ({x[r]:.2f}, {y[r]:.2f}) m is outside "
                           f"[{x0:.2f}, {x1:.2f}] x [{y0:.2f}, {y1:.2f}]")
        events.estop, self._pending_estop = self._pending_estop, ""
        return events

    def take_estop(self) -> str:
        """The reason of an e-stop latched since the last `check` or `take_estop` ('' for
        none): reported once."""
        reason, self._pending_estop = self._pending_estop, ""
        return reason

    @property
    def hold(self) -> bool:
        """Hold the executor: some robot is not tracked, or the e-stop is on."""
        return self.estopped or bool(self.stale.any())

    def limit(self, twists: np.ndarray, dt: float,
              immediate: np.ndarray | None = None) -> np.ndarray:
        """The commands that may go out this tick; robots of the (n,) mask `immediate` (an
        injected hard stop) get zero at once."""
        lim = self.limits
        out = np.array(twists, dtype=np.float64).reshape(self.n, 3)
        out[~np.isfinite(out).all(axis=1)] = 0.0
        speed = np.linalg.norm(out[:, :2], axis=1)
        scale = np.minimum(1.0, lim.max_speed / np.maximum(speed, 1e-12))
        out[:, :2] *= scale[:, None]
        out[:, 2] = np.clip(out[:, 2], -lim.max_yaw_rate, lim.max_yaw_rate)
        step = np.array([lim.max_accel, lim.max_accel, lim.max_yaw_accel]) * dt
        delta = np.clip(out - self._last, -step, step)
        # Each axis's acceleration step can carry a turning robot's speed past the limit (by up
        # to 1 %): shorten the step until it is inside. The last command is (every output is),
        # so both limits hold.
        delta[:, :2] *= _inside_disc(self._last[:, :2], delta[:, :2], lim.max_speed)[:, None]
        out = self._last + delta
        out[self.stale] = 0.0  # stops are immediate
        if immediate is not None:
            out[np.asarray(immediate, dtype=bool)] = 0.0
        if self.estopped:
            out[:] = 0.0
        self._last = out
        return out


def _inside_disc(start: np.ndarray, step: np.ndarray, radius: float) -> np.ndarray:
    """(n,) the largest share a in [0, 1] of each `step` (n, 2) that keeps start + a step
    within `radius` of the origin, for starts within it."""
    end = start + step
    outside = (end * end).sum(axis=1) > radius**2
    if not outside.any():  # the usual tick
        return np.ones(len(step))
    a = (step * step).sum(axis=1)
    b = 2.0 * (start * step).sum(axis=1)
    c = np.minimum((start * start).sum(axis=1) - radius**2, 0.0)
    root = (-b + np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))) / np.maximum(2.0 * a, 1e-300)
    return np.where(outside, np.clip(root, 0.0, 1.0), 1.0)

