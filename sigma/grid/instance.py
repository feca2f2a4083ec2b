"""MAPF instances: a map with a start and a goal per agent, validated once at construction,
and DHC-style instance sampling (start and goal of each agent in the same component).

A bad instance never reaches the env: every check here raises `InstanceError` naming the agent
and the cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .distances import heuristic_maps
from .maps import MapError, as_map, free_components


class InstanceError(ValueError):
    """An instance that breaks a MAPF rule; the message says which agent, which cell, where."""


def _as_cells(array: object, name: str, where: str) -> np.ndarray:
    arr = np.asarray(array)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InstanceError(f"{where}: {name} must be an (n, 2) array of (row, col), got shape "
                            f"{arr.shape}")
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
        raise InstanceError(f"{where}: {name} must be integer cells, got dtype {arr.dtype}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            i = int(np.argmax(np.any(~np.isfinite(arr) | (arr != np.round(arr)), axis=1)))
            raise InstanceError(f"{where}: {name}[{i}] = {arr[i].tolist()} is not an integer cell")
    out = arr.astype(np.int64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Instance:
    """A MAPF instance: `map` (H, W) with 1 = obstacle, `starts` and `goals` (n, 2) row/col.

    Valid by construction: cells in bounds and free, starts pairwise distinct, goals pairwise
    distinct, each goal reachable from its start. `name` says where it came from, for errors.
    """

    map: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    name: str = field(default="instance", compare=False)

    def __post_init__(self) -> None:
        where = self.name
        try:
            grid = as_map(self.map, where=f"{where}: map")
        except MapError as exc:
            raise InstanceError(str(exc)) from None
        starts = _as_cells(self.starts, "starts", where)
        goals = _as_cells(self.goals, "goals", where)
        if starts.shape[0] != goals.shape[0]:
            raise InstanceError(f"{where}: {starts.shape[0]} starts but {goals.shape[0]} goals")
        if starts.shape[0] == 0:
            raise InstanceError(f"{where}: an instance needs at least one agent")
        h, w = grid.shape
        for name, cells in (("start", starts), ("goal", goals)):
            rows, cols = cells[:, 0], cells[:, 1]
            outside = (rows < 0) | (rows >= h) | (cols < 0) | (cols >= w)
            if outside.any():
                i = int(np.argmax(outside))
                raise InstanceError(f"{where}: agent {i}: {name} {tuple(cells[i].tolist())} is "
                                    f"outside the {h} x {w} map")
            blocked = grid[cells[:, 0], cells[:, 1]] == 1
            if blocked.any():
                i = int(np.argmax(blocked))
                raise InstanceError(f"{where}: agent {i}: {name} {tuple(cells[i].tolist())} is "
                                    f"an obstacle cell")
            flat = cells[:, 0] * w + cells[:, 1]
            order = np.argsort(flat, kind="stable")
            dup = np.flatnonzero(flat[order][1:] == flat[order][:-1])
            if dup.size:
                i, j = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
                raise InstanceError(f"{where}: agents {i} and {j} share the {name} cell "
                                    f"{tuple(cells[i].tolist())}")
        labels, _ = free_components(grid)
        apart = labels[starts[:, 0], starts[:, 1]] != labels[goals[:, 0], goals[:, 1]]
        if apart.any():
            i = int(np.argmax(apart))
            raise InstanceError(f"{where}: agent {i}: goal {tuple(goals[i].tolist())} is not "
                                f"reachable from start {tuple(starts[i].tolist())}")
        object.__setattr__(self, "map", grid)
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "goals", goals)

    @property
    def n_agents(self) -> int:
        return int(self.starts.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.map.shape[0]), int(self.map.shape[1]))

    @cached_property
    def path_lengths(self) -> np.ndarray:
        """(n,) shortest-path length of each agent from start to goal, ignoring other agents."""
        _, lengths = heuristic_maps(self.map, self.goals, self.starts)
        lengths.setflags(write=False)
        return lengths

    @property
    def makespan_lower_bound(self) -> int:
        """The longest shortest path: no plan can finish in fewer steps."""
        return int(self.path_lengths.max())

    @property
    def sum_of_costs_lower_bound(self) -> int:
        return int(self.path_lengths.sum())

    def __repr__(self) -> str:
        h, w = self.shape
        return f"Instance({self.name!r}, {h}x{w}, {self.n_agents} agents)"


def sample_instance(
    grid: np.ndarray,
    n_agents: int,
    seed: int | np.random.Generator | None = None,
    name: str = "sampled",
) -> Instance:
    """Sample starts and goals as DHC does: each agent's start and goal are distinct free cells
    of one component, chosen with probability proportional to the free cells the component has
    left; all 2n cells are distinct.
    """
    grid = as_map(grid, where=f"{name}: map")
    if n_agents < 1:
        raise InstanceError(f"{name}: n_agents must be >= 1, got {n_agents}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    labels, count = free_components(grid)
    flat_labels = labels.ravel()
    cells = np.flatnonzero(flat_labels)
    cells = cells[rng.permutation(cells.size)]
    # Group the shuffled cells by component: each component's cells are a random order, so
    # taking them front to back is drawing without replacement.
    cells = cells[np.argsort(flat_labels[cells], kind="stable")]
    sizes = np.bincount(flat_labels[cells], minlength=count + 1)[1:]
    offsets = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    capacity = int((sizes // 2).sum())
    if capacity < n_agents:
        raise InstanceError(f"{name}: the map has room for at most {capacity} agents with distinct "
                            f"starts and goals, {n_agents} requested")
    remaining = sizes.copy()
    taken = np.zeros(count, dtype=np.int64)
    picks = np.empty((n_agents, 2), dtype=np.int64)
    # Sequential by nature (each draw changes the next one's odds); O(components) per agent.
    for i in range(n_agents):
        weights = np.where(remaining >= 2, remaining, 0).astype(np.float64)
        c = int(rng.choice(count, p=weights / weights.sum()))
        picks[i] = cells[offsets[c] + taken[c] : offsets[c] + taken[c] + 2]
        taken[c] += 2
        remaining[c] -= 2
    w = grid.shape[1]
    starts = np.stack((picks[:, 0] // w, picks[:, 0] % w), axis=1)
    goals = np.stack((picks[:, 1] // w, picks[:, 1] % w), axis=1)
    return Instance(grid, starts, goals, name=name)
