"""The discrete world SIGMA is trained, evaluated and planned in: maps, instances, the DHC-rule
environment, observations, metrics and instance files. Uses nothing else of the project.
"""

from .distances import UNREACHABLE, distance_tables, heuristic_maps
from .env import (
    OBS_CHANNELS,
    PRIORITY_CHANNEL,
    STUCK_CHANNEL,
    GridEnv,
    StepInfo,
    blocked,
    obs_channel_count,
    outranked,
    priority_tiebreaks,
)
from .formats import FormatError, load_instances
from .instance import Instance, InstanceError, sample_instance
from .maps import MapError, RoomMapConfig, free_components, obstacle_density, random_map, room_map
from .metrics import EpisodeResult, Metrics, summarize
from .rules import ACTION_DELTAS, ACTION_NAMES, RewardConfig, resolve_moves

__all__ = [
    "ACTION_DELTAS",
    "ACTION_NAMES",
    "EpisodeResult",
    "Metrics",
    "OBS_CHANNELS",
    "PRIORITY_CHANNEL",
    "STUCK_CHANNEL",
    "obs_channel_count",
    "UNREACHABLE",
    "FormatError",
    "GridEnv",
    "Instance",
    "InstanceError",
    "MapError",
    "RewardConfig",
    "RoomMapConfig",
    "StepInfo",
    "blocked",
    "outranked",
    "distance_tables",
    "free_components",
    "heuristic_maps",
    "load_instances",
    "obstacle_density",
    "priority_tiebreaks",
    "random_map",
    "resolve_moves",
    "room_map",
    "sample_instance",
    "summarize",
]
