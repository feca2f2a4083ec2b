"""The bridge's configuration (`bridge.yaml`): where Motive is, how its frame sits in the
grid's world, which rigid body is which robot and where each robot listens for commands, and
the safety limits. Unknown keys and bad values are refused naming the key.

    natnet:      {server: 127.0.0.1, command_port: 1510, multicast: false,
                  group: 239.255.42.99, data_port: 1511, local_ip: 127.0.0.1, version: [4, 1],
                  source: null}
    calibration: {offset: [0.0, 0.0, 0.0], yaw_deg: 0.0, up_axis: y}
    robots:      [{rigid_body: 1, address: [192.168.1.51, 9100], yaw_offset_deg: 0.0}, ...]
    command:     {ttl_s: 0.3}
    safety:      {stale_after_s: 0.1, max_speed: 0.5, max_yaw_rate: 2.5, max_accel: 2.0,
                  max_yaw_accel: 10.0, geofence: null, geofence_margin: 0.3}
    start_tolerance_m: 0.1
    connect_timeout_s: 5.0

Robot i of the fleet (scenario order) is `robots[i]`. With `geofence: null` the fence is the
map's bounds widened by `geofence_margin`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from sigma.fleet.safety import SafetyLimits
from sigma.yamlconf import build_strict, read_mapping

from .mocap import Calibration


@dataclass(frozen=True)
class NatNetConfig:
    server: str = "127.0.0.1"
    command_port: int = 1510
    multicast: bool = False
    group: str = "239.255.42.99"
    data_port: int = 1511
    local_ip: str = "127.0.0.1"
    version: tuple[int, int] | None = None
    """Bitstream to ask for; None: the server's own."""
    source: str | None = None
    """The address frames must come from; None: `server` (Motive sends unicast and multicast
    from its own address). Datagrams from anywhere else are dropped."""

    def __post_init__(self) -> None:
        for key in ("command_port", "data_port"):
            if not 0 < int(getattr(self, key)) < 65536:
                raise ValueError(f"natnet.{key} = {getattr(self, key)}: not a UDP port")
        if self.version is not None and (len(self.version) != 2 or self.version[0] < 3):
            raise ValueError(f"natnet.version = {list(self.version)}: expected [major, minor] "
                             f"with major >= 3")


@dataclass(frozen=True)
class RobotLink:
    rigid_body: int
    """Motive's streaming id of the robot's rigid body."""
    address: tuple[str, int]
    """Where the robot listens for the command link (host, UDP port)."""
    yaw_offset_deg: float = 0.0
    """Heading of the robot's forward axis in its rigid body's frame."""

    def __post_init__(self) -> None:
        if len(self.address) != 2 or not 0 < int(self.address[1]) < 65536:
            raise ValueError(f"address = {list(self.address)}: expected [host, port]")


@dataclass(frozen=True)
class BridgeConfig:
    robots: tuple[RobotLink, ...]
    natnet: NatNetConfig = NatNetConfig()
    calibration: Calibration = Calibration()
    safety: SafetyLimits = SafetyLimits()
    geofence_margin: float = 0.3
    ttl_s: float = 0.3
    start_tolerance_m: float = 0.1
    connect_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if not self.robots:
            raise ValueError("robots: at least one robot")
        ids = [r.rigid_body for r in self.robots]
        if len(set(ids)) != len(ids):
            raise ValueError(f"robots: rigid body ids {ids} are not distinct")
        if not 0.02 <= self.ttl_s <= 65.0:
            raise ValueError(f"command.ttl_s = {self.ttl_s}: between 0.02 and 65 s")

    @classmethod
    def from_dict(cls, data: dict, where: str = "bridge config") -> BridgeConfig:
        known = {"natnet", "calibration", "robots", "command", "safety", "start_tolerance_m",
                 "connect_timeout_s"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{where}: unknown keys {unknown}; allowed: "
                             f"{', '.join(sorted(known))}")

        def section(name: str) -> dict:
            value = data.get(name) or {}
            if not isinstance(value, dict):
                raise ValueError(f"{where}: {name} must be a mapping, got {value!r}")
            return value

        def tuples(key, value):
            return tuple(value) if isinstance(value, list) else value

        nat = build_strict(NatNetConfig, section("natnet"), f"{where}: natnet", tuples)
        cal = build_strict(Calibration, section("calibration"), f"{where}: calibration", tuples)
        safety = dict(section("safety"))
        margin = float(safety.pop("geofence_margin", 0.3))
        lim = build_strict(SafetyLimits, safety, f"{where}: safety", tuples)
        command = section("command")
        unknown = sorted(set(command) - {"ttl_s"})
        if unknown:
            raise ValueError(f"{where}: command: unknown keys {unknown}; allowed: ttl_s")
        robots = data.get("robots")
        if not isinstance(robots, list):
            raise ValueError(f"{where}: robots must be a list of {{rigid_body, address}}")
        links = []
        for k, r in enumerate(robots):
            if not isinstance(r, dict):
                raise ValueError(f"{where}: robots[{k}] must be a mapping, got {r!r}")
            links.append(build_strict(RobotLink, r, f"{where}: robots[{k}]", tuples))
        try:
            return cls(robots=tuple(links), natnet=nat, calibration=cal, safety=lim,
                       geofence_margin=margin, ttl_s=float(command.get("ttl_s", 0.3)),
                       start_tolerance_m=float(data.get("start_tolerance_m", 0.1)),
                       connect_timeout_s=float(data.get("connect_timeout_s", 5.0)))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None

    @classmethod
    def from_yaml(cls, path: str | Path) -> BridgeConfig:
        return cls.from_dict(read_mapping(path, "bridge config"), where=str(path))

    def to_dict(self) -> dict:
        safety = asdict(self.safety)
        safety["geofence"] = list(self.safety.geofence) if self.safety.geofence else None
        safety["geofence_margin"] = self.geofence_margin
        nat = asdict(self.natnet)
        nat["version"] = list(self.natnet.version) if self.natnet.version else None
        return {
            "natnet": nat,
            "calibration": {"offset": list(self.calibration.offset),
                            "yaw_deg": self.calibration.yaw_deg,
                            "up_axis": self.calibration.up_axis},
            "robots": [{"rigid_body": r.rigid_body, "address": list(r.address),
                        "yaw_offset_deg": r.yaw_offset_deg} for r in self.robots],
            "command": {"ttl_s": self.ttl_s},
            "safety": safety,
            "start_tolerance_m": self.start_tolerance_m,
            "connect_timeout_s": self.connect_timeout_s,
        }

