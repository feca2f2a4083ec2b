"""What the classical planners know of an instance: the grid as a graph of flat cell ids and
every agent's BFS distance table, computed once per instance."""

from __future__ import annotations

import numpy as np

from sigma.grid import Instance, distance_tables
from sigma.grid.rules import N_ACTIONS, neighbour_table

from ._pibt_core import configure


class SearchSpace:
    """Neighbour table, distance tables and the scratch buffers of the compiled PIBT step."""

    def __init__(self, instance: Instance, swap: bool = True, rotations: bool = True) -> None:
        self.instance = instance
        self.swap = swap
        self.rotations = rotations
        h, w = instance.shape
        self.width = w
        self.neighbours = neighbour_table(instance.map)
        self.dist = distance_tables(instance.map, instance.goals).reshape(instance.n_agents, h * w)
        self.starts = self.to_vertices(instance.starts)
        self.goals = self.to_vertices(instance.goals)
        self.degree = (self.neighbours >= 0).sum(axis=1).astype(np.int32)
        n = instance.n_agents
        self._occ_now = np.full(h * w, -1, dtype=np.int32)
        self._occ_next = np.full(h * w, -1, dtype=np.int32)
        self._cand = np.empty((n, N_ACTIONS), dtype=np.int32)
        self._no_agents = np.empty(0, dtype=np.int32)
        self._no_prefs = np.empty((0, N_ACTIONS), dtype=np.int32)
        self._all_swap = np.empty(0, dtype=np.bool_)

    def to_vertices(self, cells: np.ndarray) -> np.ndarray:
        cells = np.asarray(cells)
        return (cells[..., 0] * self.width + cells[..., 1]).astype(np.int32)

    def to_cells(self, vertices: np.ndarray) -> np.ndarray:
        vertices = np.asarray(vertices, dtype=np.int64)
        return np.stack((vertices // self.width, vertices % self.width), axis=-1)

    def step(self, q_from: np.ndarray, order: np.ndarray, seed: int,
             fixed_agents: np.ndarray | None = None,
             fixed_vertices: np.ndarray | None = None,
             prefs: np.ndarray | None = None,
             swap_agents: np.ndarray | None = None) -> np.ndarray | None:
        """One PIBT configuration step; None if the constraints make it impossible.

        `prefs` (n, 5) int32: each agent's candidate vertices in order of preference (-1 after
        the last) instead of PIBT's distance order; `swap_agents` (n,) bool: the agents the
        swap operation applies to (default: all, when the space has `swap`)."""
        q_to = np.empty_like(q_from)
        if fixed_agents is None:
            fixed_agents = fixed_vertices = self._no_agents
        ok = configure(q_from, order, fixed_agents, fixed_vertices, self.neighbours, self.dist,
                       seed, q_to, self._occ_now, self._occ_next, self._cand, self.degree,
                       self.goals, self.swap, self.rotations,
                       self._no_prefs if prefs is None else prefs,
                       self._all_swap if swap_agents is None else swap_agents)
        return q_to if ok else None
