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
from numba import njit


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
        """Update the watchdog from a pose reading; call once per control tick. The
        per-robot tests are one compiled pass (`_watch`); the lists of who changed are made
        only on a tick where someone did."""
        lim = self.limits
        fence = lim.geofence
        x0, y0, x1, y1 = fence if fence is not None else (0.0, 0.0, 0.0, 0.0)
        stale, changed, outside = _watch(
            float(now), np.ascontiguousarray(stamp, dtype=np.float64),
            np.ascontiguousarray(valid, dtype=np.bool_), lim.stale_after_s, self.stale,
            np.ascontiguousarray(xyyaw, dtype=np.float64), float(x0), float(y0), float(x1),
            float(y1), fence is not None)
        if changed:
            events = SafetyEvents(stale=np.flatnonzero(stale & ~self.stale).tolist(),
                                  recovered=np.flatnonzero(~stale & self.stale).tolist())
            self.stale_since = np.where(stale & ~self.stale, now, self.stale_since)
            self.stale_since = np.where(stale, self.stale_since, np.nan)
        else:
            events = SafetyEvents()  # nobody's tracking came or went: stale_since holds
        self.stale = stale
        if outside >= 0:
            x, y = float(xyyaw[outside][0]), float(xyyaw[outside][1])
            self.estop(f"geofence: robot {outside} at ({x:.2f}, {y:.2f}) m is outside "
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
        # stops (stale, immediate, the e-stop) are immediate: zero, whatever the limits
        out = _limit(np.ascontiguousarray(twists, dtype=np.float64).reshape(self.n, 3),
                     self._last, dt, lim.max_speed, lim.max_speed**2, lim.max_yaw_rate,
                     lim.max_accel, lim.max_yaw_accel, self.stale,
                     self.stale if immediate is None else
                     np.ascontiguousarray(immediate, dtype=np.bool_).reshape(self.n),
                     self.estopped)
        self._last = out
        return out


@njit(cache=True)
def _watch(now, stamp, valid, stale_after, before, xyyaw, x0, y0, x1, y1, fenced):
    """`Safety.check`'s per-robot tests: stale (not valid, or its pose older than
    `stale_after`); whether any robot's staleness differs from `before`; the first tracked
    robot outside the fence [x0, x1] x [y0, y1] where `fenced` (-1: none)."""
    n = valid.shape[0]
    stale = np.empty(n, dtype=np.bool_)
    changed = False
    outside = -1
    for r in range(n):
        s = (not valid[r]) or now - stamp[r] > stale_after
        stale[r] = s
        changed = changed or s != before[r]
        if fenced and outside < 0 and not s:
            x, y = xyyaw[r, 0], xyyaw[r, 1]
            if x < x0 or x > x1 or y < y0 or y > y1:
                outside = r
    return stale, changed, outside


@njit(cache=True)
def _limit(twists, last, dt, max_speed, max_speed_sq, max_yaw_rate, max_accel, max_yaw_accel,
           stale, immediate, estopped):
    """`Safety.limit`'s limits per robot: a command that is not finite is zero; the speed is
    capped as a vector, the yaw rate on its own; the change from the last command is at most
    the acceleration limits times `dt` per axis, and where those per-axis steps would carry a
    turning robot past the speed limit (by up to 1 %), the linear step is shortened until it
    is inside (the largest share of the step that stays within the speed limit's disc: a
    quadratic's root), so that both limits hold. Robots `stale` or `immediate`, or all where
    `estopped`, get zero."""
    n = twists.shape[0]
    out = np.empty((n, 3))
    step_xy, step_w = max_accel * dt, max_yaw_accel * dt
    for r in range(n):
        x, y, w = twists[r, 0], twists[r, 1], twists[r, 2]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(w)):
            x = y = w = 0.0
        scale = min(1.0, max_speed / max(np.sqrt(x * x + y * y), 1e-12))
        x, y = x * scale, y * scale
        w = min(max(w, -max_yaw_rate), max_yaw_rate)
        lx, ly, lw = last[r, 0], last[r, 1], last[r, 2]
        dx = min(max(x - lx, -step_xy), step_xy)
        dy = min(max(y - ly, -step_xy), step_xy)
        dw = min(max(w - lw, -step_w), step_w)
        ex, ey = lx + dx, ly + dy
        if ex * ex + ey * ey > max_speed_sq:
            a = dx * dx + dy * dy
            b = 2.0 * (lx * dx + ly * dy)
            c = min(lx * lx + ly * ly - max_speed_sq, 0.0)
            root = (-b + np.sqrt(max(b * b - 4.0 * a * c, 0.0))) / max(2.0 * a, 1e-300)
            share = min(max(root, 0.0), 1.0)
            dx, dy = dx * share, dy * share
        if estopped or stale[r] or immediate[r]:
            out[r, 0] = out[r, 1] = out[r, 2] = 0.0
        else:
            out[r, 0], out[r, 1], out[r, 2] = lx + dx, ly + dy, lw + dw
    return out

