"""The bridge's configuration (`bridge.yaml`): where Motive is, how its frame sits in the
grid's world, which rigid body is which robot and where each robot listens for commands, and
the safety limits. Unknown keys and bad values are refused naming the key.

    natnet:      {server: 127.0.0.1, command_port: 1510, multicast: false,
                  group: 239.255.42.99, data_port: 1511, local_ip: 127.0.0.1, version: [4, 1],
                  source: null, source_port: null}
    calibration: {offset: [0.0, 0.0, 0.0], yaw_deg: 0.0, up_axis: y}
    robots:      [{rigid_body: 1, address: [192.168.1.51, 9100], yaw_offset_deg: 0.0,
                   key_file: null}, ...]
    command:     {ttl_s: 0.3, key_file: fleet.key, insecure: false}
    safety:      {stale_after_s: 0.1, max_speed: 0.5, max_yaw_rate: 2.5, max_accel: 2.0,
                  max_yaw_accel: 10.0, geofence: null, geofence_margin: 0.3,
                  pose_latency_s: 0.02, stream_timeout_s: null}
    start_tolerance_m: 0.1
    connect_timeout_s: 5.0

Robot i of the fleet (scenario order) is `robots[i]`. With `geofence: null` the fence is the
map's bounds widened by `geofence_margin`. `pose_latency_s` is how old a pose is when the
fleet acts on it, plus the command link's delay (Motive's latency, the network): it enters the
spacing rule's reaction time (`sigma.fleet.spacing`), so followers keep further back.
`stream_timeout_s` is how long the tracking stream may stay frozen (no new frame) before the
bridge's alarm e-stops the run (null: `stale_after_s`, the watchdog's time; the watchdog stops
the robots meanwhile either way). `natnet.source_port` is the port frames must come from (null:
the data port the server announces, Motive's data port). The command link signs every packet
with
`command.key_file` (a robot's own `key_file` overrides it; `python -m hw_bridge.keygen FILE`
writes one); relative key paths are relative to the YAML file's folder. Running without a key
is an explicit choice: `command.insecure: true`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from sigma.fleet.safety import SafetyLimits
from sigma.yamlconf import build_strict, read_mapping

from .command_link import INSECURE, MAX_TTL_MS, load_key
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
    source_port: int | None = None
    """The port frames must come from; None: the data port the server announces in its server
    info (Motive streams from its data port, unicast and multicast)."""

    def __post_init__(self) -> None:
        for key in ("command_port", "data_port", "source_port"):
            value = getattr(self, key)
            if value is None and key == "source_port":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or not 0 < value < 65536:
                raise ValueError(f"natnet.{key} = {value!r}: not a UDP port")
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
    key_file: str | None = None
    """This robot's command-link key (default: the fleet's, `command.key_file`)."""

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
    pose_latency_s: float = 0.02
    """s from a robot's motion to the fleet's command reaching it: mocap latency plus link."""
    stream_timeout_s: float | None = None
    """s the tracking stream may stay frozen before the alarm; None: `safety.stale_after_s`."""
    ttl_s: float = 0.3
    start_tolerance_m: float = 0.1
    connect_timeout_s: float = 5.0
    key_file: str | None = None
    """The fleet's command-link key file (resolved against the YAML's folder)."""
    insecure: bool = False
    """Run the command link unsigned (an explicit choice, loudly logged)."""

    def __post_init__(self) -> None:
        if not self.robots:
            raise ValueError("robots: at least one robot")
        unkeyed = [k for k, r in enumerate(self.robots) if r.key_file is None]
        if self.insecure and (self.key_file or len(unkeyed) < len(self.robots)):
            raise ValueError("command.insecure: true and a key_file: choose one")
        if not self.insecure and self.key_file is None and unkeyed:
            raise ValueError(f"command.key_file is needed to sign the command link (robots "
                             f"{unkeyed} have no key_file of their own): write one with "
                             f"python -m hw_bridge.keygen FILE, or set command.insecure: true "
                             f"to run it unsigned")
        ids = [r.rigid_body for r in self.robots]
        if len(set(ids)) != len(ids):
            raise ValueError(f"robots: rigid body ids {ids} are not distinct")
        if not 0.0 <= self.pose_latency_s <= 1.0:
            raise ValueError(f"safety.pose_latency_s = {self.pose_latency_s}: between 0 and 1 s")
        if self.stream_timeout_s is not None and not 0.0 < self.stream_timeout_s <= 10.0:
            raise ValueError(f"safety.stream_timeout_s = {self.stream_timeout_s}: between 0 and "
                             f"10 s, or null (the watchdog's stale_after_s)")
        if not 0.02 <= self.ttl_s <= MAX_TTL_MS / 1000:
            raise ValueError(f"command.ttl_s = {self.ttl_s}: between 0.02 and "
                             f"{MAX_TTL_MS / 1000:g} s (a command outlives its sender by its "
                             f"TTL: PROTOCOL.md)")

    @classmethod
    def from_dict(cls, data: dict, where: str = "bridge config",
                  base: Path | None = None) -> BridgeConfig:
        """`base`: the folder relative key paths are resolved against (the YAML's)."""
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
        latency = safety.pop("pose_latency_s", 0.02)
        if not isinstance(latency, int | float) or isinstance(latency, bool):
            raise ValueError(f"{where}: safety.pose_latency_s must be a number, got {latency!r}")
        timeout = safety.pop("stream_timeout_s", None)
        if timeout is not None and (not isinstance(timeout, int | float)
                                    or isinstance(timeout, bool)):
            raise ValueError(f"{where}: safety.stream_timeout_s must be a number or null, got "
                             f"{timeout!r}")
        lim = build_strict(SafetyLimits, safety, f"{where}: safety", tuples)
        command = section("command")
        unknown = sorted(set(command) - {"ttl_s", "key_file", "insecure"})
        if unknown:
            raise ValueError(f"{where}: command: unknown keys {unknown}; allowed: insecure, "
                             f"key_file, ttl_s")
        if not isinstance(command.get("insecure", False), bool):
            raise ValueError(f"{where}: command.insecure must be true or false, got "
                             f"{command['insecure']!r}")

        def resolved(value, what: str) -> str | None:
            if value is None:
                return None
            if not isinstance(value, str) or not value:
                raise ValueError(f"{where}: {what} must be a file name, got {value!r}")
            # Stored absolute: a config written elsewhere (to_dict) still names the same file.
            return str(((base or Path.cwd()) / value).resolve())
        robots = data.get("robots")
        if not isinstance(robots, list):
            raise ValueError(f"{where}: robots must be a list of {{rigid_body, address}}")
        links = []
        for k, r in enumerate(robots):
            if not isinstance(r, dict):
                raise ValueError(f"{where}: robots[{k}] must be a mapping, got {r!r}")
            r = {**r, "key_file": resolved(r.get("key_file"), f"robots[{k}].key_file")}
            links.append(build_strict(RobotLink, r, f"{where}: robots[{k}]", tuples))
        try:
            return cls(robots=tuple(links), natnet=nat, calibration=cal, safety=lim,
                       geofence_margin=margin, pose_latency_s=float(latency),
                       stream_timeout_s=None if timeout is None else float(timeout),
                       ttl_s=float(command.get("ttl_s", 0.3)),
                       start_tolerance_m=float(data.get("start_tolerance_m", 0.1)),
                       connect_timeout_s=float(data.get("connect_timeout_s", 5.0)),
                       key_file=resolved(command.get("key_file"), "command.key_file"),
                       insecure=command.get("insecure", False))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None

    def command_keys(self, n_robots: int | None = None) -> dict[int, bytes]:
        """Robot index -> its command-link key (INSECURE for an unsigned link), read now."""
        links = self.robots[: n_robots if n_robots is not None else len(self.robots)]
        if self.insecure:
            return {i: INSECURE for i in range(len(links))}
        cache: dict[str, bytes] = {}
        keys = {}
        for i, link in enumerate(links):
            path = link.key_file or self.key_file
            if path not in cache:
                cache[path] = load_key(path)
            keys[i] = cache[path]
        return keys

    @classmethod
    def from_yaml(cls, path: str | Path) -> BridgeConfig:
        return cls.from_dict(read_mapping(path, "bridge config"), where=str(path),
                             base=Path(path).parent)

    def to_dict(self) -> dict:
        safety = asdict(self.safety)
        safety["geofence"] = list(self.safety.geofence) if self.safety.geofence else None
        safety["geofence_margin"] = self.geofence_margin
        safety["pose_latency_s"] = self.pose_latency_s
        safety["stream_timeout_s"] = self.stream_timeout_s
        nat = asdict(self.natnet)
        nat["version"] = list(self.natnet.version) if self.natnet.version else None
        return {
            "natnet": nat,
            "calibration": {"offset": list(self.calibration.offset),
                            "yaw_deg": self.calibration.yaw_deg,
                            "up_axis": self.calibration.up_axis},
            "robots": [{"rigid_body": r.rigid_body, "address": list(r.address),
                        "yaw_offset_deg": r.yaw_offset_deg,
                        **({"key_file": r.key_file} if r.key_file else {})}
                       for r in self.robots],
            "command": {"ttl_s": self.ttl_s, "key_file": self.key_file,
                        "insecure": self.insecure},
            "safety": safety,
            "start_tolerance_m": self.start_tolerance_m,
            "connect_timeout_s": self.connect_timeout_s,
        }

