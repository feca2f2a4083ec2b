"""Small array operations of the control tick, written for speed at fleet sizes (a few hundred
rows): the per-call overhead of numpy's general reductions and 2-D fancy indexing is most of
what they cost there. Each gives exactly what the general form gives."""

from __future__ import annotations

import numpy as np


def norm2(v: np.ndarray) -> np.ndarray:
    """(m,) lengths of the rows of an (m, 2) array: `np.linalg.norm(v, axis=1)`."""
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])


def at(table: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """`table[rows, cols]` for a table (R, C, ...): one gather of flat rows where the table
    is C-contiguous (a copy of it would cost more than the gather saves)."""
    if not table.flags.c_contiguous:
        return table[rows, cols]
    flat = table.reshape(table.shape[0] * table.shape[1], *table.shape[2:])
    return flat[rows * table.shape[1] + cols]
