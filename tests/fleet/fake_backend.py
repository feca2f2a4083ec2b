"""A kinematic, exact `Backend` for testing the fleet loop (`sigma.fleet.run_fleet`) in
milliseconds: no MuJoCo, no hardware. Each robot is a point with a heading that moves exactly
as commanded (the body twist, held over `advance(dt)` and integrated in closed form on SE(2));
the clock is simulated and moves only by `advance`. What a test needs is scripted up front
(`Script`): poses that go invalid or stale over a time window, a pose jump, a contact, an
e-stop key pressed, an exception raised from `advance`; and everything the loop asked of the
backend is recorded (`commands`, `halts`, `calls`), so that a test can say which robot was
told what, and when.

    factory = FakeFactory(Script(invalid=[Window(1, 1.0, 1.5)]))
    summary = run_fleet(scenario, tmp_path, backend=factory, progress=False, record=False)
    fake = factory.backend
"""

from __future__ import annotations

import os
import signal
import threading
from dataclasses import dataclass, field

import numpy as np

from robots.mecanum import kinematics
from robots.mecanum.params import RobotParams
from sigma.fleet.backend import SIMULATED, Contact, DriveTuning, PoseReading, SimClock
from sigma.fleet.safety import SafetyLimits
from sigma.grid.frames import cell_to_world


@dataclass(frozen=True)
class Window:
    """Robot `robot` over simulated seconds [start, end)."""

    robot: int
    start: float
    end: float = float("inf")

    def on(self, t: float) -> bool:
        return self.start <= t < self.end


@dataclass(frozen=True)
class Jump:
    """From `t` on (until `end`), robot `robot`'s measured pose is off by (dx, dy) m: a
    tracking glitch or a robot pushed, as the loop sees it."""

    robot: int
    t: float
    dx: float
    dy: float = 0.0
    end: float = float("inf")


@dataclass
class Script:
    """What goes wrong, and when (simulated seconds)."""

    invalid: list[Window] = field(default_factory=list)
    """Poses reported invalid (the last valid pose held, as a tracker would)."""
    stale: list[Window] = field(default_factory=list)
    """Poses stop updating: the pose and its stamp stay those of the window's start."""
    jumps: list[Jump] = field(default_factory=list)
    contacts: list[Contact] = field(default_factory=list)
    """Each counted once `advance` passes its `t`, and reported by the next `take_contacts`."""
    estop_at: float | None = None
    """`estop_event` is set once the clock reaches this time."""
    raise_at: float | None = None
    """`advance` raises `raise_exc` once the clock reaches this time (once)."""
    raise_exc: BaseException = field(default_factory=KeyboardInterrupt)
    signal_at: float | None = None
    """`advance` sends `signum` to this process once the clock reaches this time (once), then
    goes on with its step; `signalled_step_done` says whether the step got to its end."""
    signum: int = signal.SIGINT
    alarm_at: float | None = None
    """`alarm()` says `alarm` from this time on (a backend that no longer trusts its robots)."""
    alarm: str = "tracking stream not trusted"


class FakeBackend:
    """Implements every member of `sigma.fleet.backend.Backend`."""

    name = "fake"

    def __init__(self, starts_xy: np.ndarray, script: Script | None = None,
                 params: RobotParams | None = None, *, fidelity: str | None = "kinematic",
                 safety_limits: SafetyLimits | None = None, geofence_margin: float = 0.3,
                 tuning: DriveTuning = SIMULATED, estop_event: threading.Event | None = None
                 ) -> None:
        starts_xy = np.asarray(starts_xy, dtype=np.float64).reshape(-1, 2)
        self.n_robots = n = len(starts_xy)
        self.script = script or Script()
        self.params = params or RobotParams.load()
        self.fidelity = fidelity
        self.clock = SimClock()  # simulated seconds, moved by `advance` alone
        self.safety_limits = safety_limits or SafetyLimits()
        self.geofence_margin = geofence_margin
        self.pose_latency_s = 0.0
        self.tuning = tuning
        self.robot_robot_contacts = 0
        self.robot_wall_contacts = 0
        self.estop_event = estop_event
        self.xyyaw = np.column_stack((starts_xy, np.zeros(n)))
        """(n, 3) the robots' true poses."""
        self.twists = np.zeros((n, 3))
        """(n, 3) the body twists the robots drive now."""
        self._measured = self.xyyaw.copy()
        self._stamp = np.zeros(n)
        self._frozen: dict[tuple[int, float], tuple[np.ndarray, float]] = {}
        self._pending = sorted(self.script.contacts, key=lambda c: c.t)
        self._contacts: list[Contact] = []
        self._raised = False
        self.signalled_at: float | None = None
        self.signalled_step_done = False
        self.commands: list[tuple[float, np.ndarray]] = []
        """(t, (n, 3) twists) of every `command`."""
        self.halts: list[tuple[float, np.ndarray]] = []
        """(t, (n,) mask) of every `halt`."""
        self.calls: list[tuple[float, str]] = []
        """(t, name) of every call of start, stop, estop and close."""
        self.trajectory: list[tuple[float, np.ndarray]] = [(0.0, self.xyyaw.copy())]
        """(t, (n, 3) true poses) after every `advance`."""

    # -- what tests read --------------------------------------------------------------------

    def called(self, name: str) -> list[float]:
        """The times at which `name` (start, stop, estop, close) was called."""
        return [t for t, what in self.calls if what == name]

    def commanded(self, robot: int, since: float = -np.inf,
                  until: float = np.inf) -> np.ndarray:
        """(m, 3) twists commanded to `robot` at times in [since, until)."""
        rows = [tw[robot] for t, tw in self.commands if since <= t < until]
        return np.array(rows).reshape(-1, 3)

    # -- the Backend protocol ---------------------------------------------------------------

    def start(self, starts_xy: np.ndarray) -> str | None:
        self.calls.append((self.clock.now(), "start"))
        if not np.allclose(np.asarray(starts_xy), self.xyyaw[:, :2]):
            raise ValueError("the loop's starts are not the fake's")
        return None

    def poses(self) -> PoseReading:
        t = self.clock.now()
        n = self.n_robots
        valid = np.ones(n, dtype=bool)
        truth = self.xyyaw.copy()
        for j in self.script.jumps:
            if j.t <= t < j.end:
                truth[j.robot, :2] += (j.dx, j.dy)
        xyyaw, stamp = truth, np.full(n, t)
        for w in self.script.stale:
            if w.on(t):  # the pose and stamp of the window's start, kept
                key = (w.robot, w.start)
                if key not in self._frozen:
                    self._frozen[key] = (truth[w.robot].copy(), t)
                xyyaw[w.robot], stamp[w.robot] = self._frozen[key]
        for w in self.script.invalid:
            if w.on(t):
                valid[w.robot] = False
        # An invalid robot's pose is the last valid one (a tracker's, and hw_bridge's, habit).
        xyyaw[~valid] = self._measured[~valid]
        stamp[~valid] = self._stamp[~valid]
        self._measured[valid], self._stamp[valid] = xyyaw[valid], stamp[valid]
        return PoseReading(xyyaw.copy(), stamp.copy(), valid)

    def command(self, twists: np.ndarray) -> None:
        twists = np.array(twists, dtype=np.float64).reshape(self.n_robots, 3)
        self.commands.append((self.clock.now(), twists.copy()))
        self.twists = twists

    def advance(self, dt: float) -> None:
        self.xyyaw = self._integrate(self.xyyaw, self.twists, dt)
        # Rounded to the nanosecond: ticks land on their times exactly (0.02 * 50 == 1.0).
        self.clock.t = round(self.clock.t + dt, 9)
        t = self.clock.t
        self.trajectory.append((t, self.xyyaw.copy()))
        while self._pending and self._pending[0].t <= t:  # counted as it happens, as MuJoCo's
            contact = self._pending.pop(0)
            self._contacts.append(contact)
            if contact.other >= 0:
                self.robot_robot_contacts += 1
            else:
                self.robot_wall_contacts += 1
        if self.estop_event is not None and self.script.estop_at is not None \
                and t >= self.script.estop_at:
            self.estop_event.set()
        if self.script.signal_at is not None and t >= self.script.signal_at \
                and self.signalled_at is None:
            self.signalled_at = t
            os.kill(os.getpid(), self.script.signum)
            for _ in range(1000):  # bytecodes: where a handler that raises would raise
                pass
            self.signalled_step_done = True
        if self.script.raise_at is not None and t >= self.script.raise_at and not self._raised:
            self._raised = True
            raise self.script.raise_exc

    @staticmethod
    def _integrate(xyyaw: np.ndarray, twists: np.ndarray, dt: float) -> np.ndarray:
        """Exact SE(2) motion under body twists held for `dt`."""
        vx, vy, wz = twists[:, 0], twists[:, 1], twists[:, 2]
        th = wz * dt
        small = np.abs(th) < 1e-9
        safe = np.where(small, 1.0, th)
        a = np.where(small, 1.0 - th**2 / 6, np.sin(safe) / safe)  # sin(th) / th
        b = np.where(small, th / 2, (1.0 - np.cos(safe)) / safe)  # (1 - cos th) / th
        dx_body = (a * vx - b * vy) * dt
        dy_body = (b * vx + a * vy) * dt
        yaw = xyyaw[:, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        out = xyyaw.copy()
        out[:, 0] += c * dx_body - s * dy_body
        out[:, 1] += s * dx_body + c * dy_body
        out[:, 2] = np.arctan2(np.sin(yaw + th), np.cos(yaw + th))
        return out

    def halt(self, robots: np.ndarray) -> None:
        robots = np.asarray(robots, dtype=bool)
        self.halts.append((self.clock.now(), robots.copy()))
        self.twists[robots] = 0.0

    def measured_twists(self) -> np.ndarray:
        return self.twists.copy()

    def wheel_speeds(self) -> np.ndarray:
        w = self.params.wheels
        return kinematics.inverse(self.twists, w.radius, w.base_x, w.base_y)

    def traffic(self) -> list[tuple[float, str, dict]]:
        return []

    def take_contacts(self) -> list[Contact]:
        out, self._contacts = self._contacts, []
        return out

    def stop(self) -> None:
        self.calls.append((self.clock.now(), "stop"))
        self.twists[:] = 0.0

    def estop(self) -> None:
        self.calls.append((self.clock.now(), "estop"))
        self.twists[:] = 0.0

    def scene(self) -> None:
        return None

    def metadata(self) -> dict[str, str]:
        return {"kind": self.name, "fidelity": str(self.fidelity)}

    def stats(self) -> dict:
        return {}

    def report(self) -> list[str]:
        return []

    def alarm(self) -> str:
        at = self.script.alarm_at
        return self.script.alarm if at is not None and self.clock.now() >= at - 1e-9 else ""

    def close(self) -> None:
        self.calls.append((self.clock.now(), "close"))


class FakeFactory:
    """A `BackendFactory` ((instance, scenario, params) -> backend) of `FakeBackend`s; the
    backends it built are kept (`backend`: the last) for the test to inspect."""

    def __init__(self, script: Script | None = None, **options) -> None:
        self.script = script
        self.options = options
        self.backends: list[FakeBackend] = []

    def __call__(self, inst, scenario, params: RobotParams) -> FakeBackend:
        h = inst.shape[0]
        backend = FakeBackend(cell_to_world(inst.starts, h, scenario.cell_size), self.script,
                              params, **self.options)
        self.backends.append(backend)
        return backend

    @property
    def backend(self) -> FakeBackend:
        return self.backends[-1]
