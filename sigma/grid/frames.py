"""The one place that converts grid cells to world metres and back.

Cell (row, col) has its centre at x = col * cell, y = (H - 1 - row) * cell, z up, so row 0 is
the far (+y) edge of the map and the map's lower-left cell centre is the world origin.
"""

from __future__ import annotations

import numpy as np

DEFAULT_CELL_SIZE = 0.3
"""Metres per cell: the paper's robots drive in 0.3 m cells."""


def cell_to_world(
    cells: np.ndarray, height: int, cell_size: float = DEFAULT_CELL_SIZE
) -> np.ndarray:
    """(..., 2) row/col -> (..., 2) x/y metres of the cell centres."""
    cells = np.asarray(cells)
    x = cells[..., 1] * cell_size
    y = (height - 1 - cells[..., 0]) * cell_size
    return np.stack((x, y), axis=-1).astype(np.float64)


def world_to_cell(
    xy: np.ndarray, height: int, cell_size: float = DEFAULT_CELL_SIZE
) -> np.ndarray:
    """(..., 2) x/y metres -> (..., 2) row/col of the cell containing each point (int64)."""
    xy = np.asarray(xy, dtype=np.float64)
    col = np.floor(xy[..., 0] / cell_size + 0.5)
    row = height - 1 - np.floor(xy[..., 1] / cell_size + 0.5)
    return np.stack((row, col), axis=-1).astype(np.int64)
