"""The discrete world SIGMA is trained, evaluated and planned in: maps, instances, the shared
rules (`rules`: actions, DHC's movement rules, each agent's next cells, PIBT's priority rule),
the environment, observations, metrics and instance files. Uses nothing else of the project.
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
)
from .formats import FormatError, load_instances
from .instance import Instance, InstanceError, sample_instance
from .maps import MapError, RoomMapConfig, free_components, obstacle_density, random_map, room_map
from .metrics import EpisodeResult, Metrics, summarize
from .rules import (
    ACTION_DELTAS,
    ACTION_NAMES,
    N_ACTIONS,
    RewardConfig,
    advance_priorities,
    candidate_vertices,
    move_actions,
    neighbour_table,
    priority_order,
    priority_ranks,
    priority_tiebreaks,
    resolve_moves,
)

__all__ = [
    "ACTION_DELTAS",
    "ACTION_NAMES",
    "N_ACTIONS",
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
    "advance_priorities",
    "blocked",
    "candidate_vertices",
    "outranked",
    "distance_tables",
    "free_components",
    "heuristic_maps",
    "load_instances",
    "move_actions",
    "neighbour_table",
    "obstacle_density",
    "priority_order",
    "priority_ranks",
    "priority_tiebreaks",
    "random_map",
    "resolve_moves",
    "room_map",
    "sample_instance",
    "summarize",
]
