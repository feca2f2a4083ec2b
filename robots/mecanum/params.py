"""The robot's parameters: one YAML (params.yaml beside this file, SI units), loaded into
frozen dataclasses with unknown or missing keys reported by section and key."""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from sigma.yamlconf import read_mapping

DEFAULT_PARAMS = Path(__file__).resolve().parent / "params.yaml"


@dataclass(frozen=True)
class Chassis:
    length: float
    width: float
    height: float
    clearance: float
    mass: float


@dataclass(frozen=True)
class Wheels:
    radius: float
    width: float
    base_x: float
    base_y: float
    hub_mass: float


@dataclass(frozen=True)
class Rollers:
    count: int
    max_radius: float
    half_length: float
    mass: float
    damping: float
    armature: float


@dataclass(frozen=True)
class Motors:
    max_speed: float
    max_torque: float
    velocity_gain: float
    max_acceleration: float
    reflected_inertia: float


@dataclass(frozen=True)
class Contact:
    friction: float
    timeconst: float


@dataclass(frozen=True)
class Controller:
    position_gain: float
    heading_gain: float
    max_linear_speed: float
    max_angular_speed: float
    max_linear_acceleration: float
    max_angular_acceleration: float
    hardest_braking: float
    """m/s^2: the largest deceleration an emergency stop gives (robots.mecanum.braking)."""
    emergency_braking: float
    """m/s^2: the least deceleration an emergency stop gives (the same measurement): what a
    robot is sure to brake with when it must."""


@dataclass(frozen=True)
class Planar:
    efficiency_x: float
    efficiency_y: float
    efficiency_yaw: float
    velocity_gain: float
    max_force: float
    max_torque: float


@dataclass(frozen=True)
class Simulation:
    timestep_rollers: float
    timestep_planar: float


@dataclass(frozen=True)
class RobotParams:
    chassis: Chassis
    wheels: Wheels
    rollers: Rollers
    motors: Motors
    contact: Contact
    controller: Controller
    planar: Planar
    simulation: Simulation

    @classmethod
    def load(cls, path: str | Path = DEFAULT_PARAMS) -> RobotParams:
        path = Path(path)
        data = read_mapping(path, "robot parameter")
        sections = {}
        for f in fields(cls):
            section_cls = f.type if isinstance(f.type, type) else globals()[f.type]
            raw = data.get(f.name)
            if not isinstance(raw, dict):
                raise ValueError(f"{path}: missing section '{f.name}'")
            names = {g.name for g in fields(section_cls)}
            unknown, missing = sorted(set(raw) - names), sorted(names - set(raw))
            if unknown or missing:
                raise ValueError(f"{path}: section '{f.name}': unknown keys {unknown}, missing "
                                 f"keys {missing} (expected {sorted(names)})")
            for key, value in raw.items():
                if not isinstance(value, int | float) or isinstance(value, bool) or value < 0:
                    raise ValueError(f"{path}: {f.name}.{key} = {value!r}: expected a "
                                     f"non-negative number")
            sections[f.name] = section_cls(**raw)
        extra = sorted(set(data) - {f.name for f in fields(cls)})
        if extra:
            raise ValueError(f"{path}: unknown sections {extra}")
        return cls(**sections)
