"""The project's own test sets, as the paper's protocol asks: room maps of 20, 40 and 60 cells
with 4 to 128 agents, 200 instances each, generated from a seed and shipped in this folder.

`python -m sigma.grid.testsets` regenerates them (same seed, same files).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..formats import read_testset
from ..instance import Instance, InstanceError, sample_instance
from ..maps import room_map

TESTSET_DIR = Path(__file__).resolve().parent
SIZES = (20, 40, 60)
AGENT_COUNTS = (4, 8, 16, 32, 64, 128)
INSTANCES_PER_SETTING = 200
SEED = 2025
GENERATOR = "room_map/1"


@dataclass(frozen=True)
class Setting:
    size: int
    n_agents: int

    @property
    def filename(self) -> str:
        return f"room-{self.size}-{self.n_agents}.npz"

    @property
    def path(self) -> Path:
        return TESTSET_DIR / self.filename


def settings(sizes=SIZES, agent_counts=AGENT_COUNTS) -> list[Setting]:
    return [Setting(s, n) for s in sizes for n in agent_counts]


def shipped_path(size: int, n_agents: int) -> Path:
    """Path of a shipped test set; raises with the available settings if there is none."""
    path = Setting(size, n_agents).path
    if not path.is_file():
        have = ", ".join(p.stem for p in sorted(TESTSET_DIR.glob("room-*.npz"))) or "none"
        raise FileNotFoundError(f"no test set for {size} x {size} with {n_agents} agents "
                                f"(have: {have})")
    return path


def load_testset(size: int, n_agents: int) -> list[Instance]:
    return read_testset(shipped_path(size, n_agents))[0]


def generate(setting: Setting, count: int = INSTANCES_PER_SETTING, seed: int = SEED,
             max_map_tries: int = 100) -> Iterator[Instance]:
    """The instances of one setting, reproducible from (seed, size, n_agents).

    A map too small for the agent count (the room generator's 20 x 20 maps hold about 270 free
    cells, and 128 agents need 256 distinct ones) is redrawn, at most `max_map_tries` times in
    a row, as DHC redraws maps without room.
    """
    rng = np.random.default_rng([seed, setting.size, setting.n_agents])
    for i in range(count):
        for _ in range(max_map_tries):
            grid = room_map(setting.size, seed=rng)
            try:
                yield sample_instance(grid, setting.n_agents, seed=rng,
                                      name=f"{setting.filename}[{i}]")
                break
            except InstanceError:
                continue
        else:
            raise InstanceError(f"{setting.filename}: no map with room for {setting.n_agents} "
                                f"agents in {max_map_tries} tries")
