"""Grid maps: validation, connected components and the two map generators the paper's line of
work uses (ALPHA/SIGMA-style room maps, DHC/PRIMAL random-obstacle maps).

A map is an (H, W) uint8 array, 1 = obstacle, indexed (row, col). Nothing here knows agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._bfs import component_labels


class MapError(ValueError):
    """A map array that is not a valid grid map; the message names what is wrong and where."""


def as_map(array: object, where: str = "map") -> np.ndarray:
    """Validate `array` as a grid map and return it as a read-only (H, W) uint8 copy.

    Accepts bool or numeric arrays whose values are exactly 0 (free) or 1 (obstacle).
    """
    arr = np.asarray(array)
    if arr.ndim != 2:
        raise MapError(f"{where}: expected a 2-D (H, W) array, got shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise MapError(f"{where}: map is empty (shape {arr.shape})")
    if arr.dtype != np.bool_ and not np.issubdtype(arr.dtype, np.number):
        raise MapError(f"{where}: expected a numeric or bool array, got dtype {arr.dtype}")
    if arr.dtype != np.bool_:
        bad = ~((arr == 0) | (arr == 1))
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise MapError(
                f"{where}: cell ({r}, {c}) holds {arr[r, c].item()!r}; a map holds only 0 (free) "
                f"and 1 (obstacle)"
            )
    out = arr.astype(np.uint8, copy=True)
    out.setflags(write=False)
    return out


def free_components(grid: np.ndarray) -> tuple[np.ndarray, int]:
    """Label the 4-connected components of free cells (agents move up, down, left, right).

    Returns (labels, count): labels is (H, W) int32, 0 on obstacles, 1..count on free cells.
    """
    labels, count = component_labels(np.ascontiguousarray(np.asarray(grid) == 0))
    return labels, int(count)


def obstacle_density(grid: np.ndarray) -> float:
    """Fraction of cells that are obstacles (outer walls included)."""
    return float(np.count_nonzero(grid)) / grid.size


def _as_rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def random_map(
    size: int | tuple[int, int],
    density: float | None = None,
    seed: int | np.random.Generator | None = None,
) -> np.ndarray:
    """DHC/PRIMAL random-obstacle map: each cell an obstacle with probability `density`.

    With `density=None` the density is drawn as DHC trains: triangular(0, 0.33, 0.5).
    There is no outer wall; moves off the map are cancelled by the env rules instead.
    """
    h, w = (size, size) if isinstance(size, int) else size
    if h < 1 or w < 1:
        raise MapError(f"random_map: size must be positive, got {(h, w)}")
    rng = _as_rng(seed)
    if density is None:
        density = float(rng.triangular(0.0, 0.33, 0.5))
    if not 0.0 <= density < 1.0:
        raise MapError(f"random_map: density must be in [0, 1), got {density}")
    return (rng.random((h, w)) < density).astype(np.uint8)


@dataclass(frozen=True)
class RoomMapConfig:
    """Parameters of the room generator; defaults give 20-30 % obstacles at 40 x 40."""

    wall_spacing: int = 10
    """One interior wall line per this many cells, in each direction (ALPHA uses 10)."""
    merge_fraction: float = 1 / 6
    """Fraction of wall segments removed outright, merging rooms into halls and L-shapes."""
    door_probability: float = 0.5
    """Chance that a wall segment gets a door even when it is not needed for connectivity."""
    wide_door_probability: float = 0.3
    """Chance that a door on a segment of 4+ cells is two cells wide."""


def room_map(
    size: int | tuple[int, int],
    seed: int | np.random.Generator | None = None,
    config: RoomMapConfig = RoomMapConfig(),
) -> np.ndarray:
    """Room-like map in the spirit of ALPHA's generator, which SIGMA trains and tests on.

    An outer wall; full-length interior wall lines (rows and columns, never adjacent, so every
    gap between two lines is a room or a corridor of width >= 1) split into segments at their
    crossings; some segments removed to merge rooms; segments of one or a few cells removed;
    door gaps opened in the remaining segments until every free cell is reachable.
    """
    h, w = (size, size) if isinstance(size, int) else size
    if min(h, w) < 10:
        raise MapError(f"room_map: size must be at least 10 x 10, got {h} x {w}")
    rng = _as_rng(seed)
    grid = np.zeros((h, w), dtype=np.uint8)
    grid[0, :] = grid[-1, :] = 1
    grid[:, 0] = grid[:, -1] = 1

    rows = _pick_wall_lines(h, max(1, h // config.wall_spacing), rng)
    cols = _pick_wall_lines(w, max(1, w // config.wall_spacing), rng)
    grid[rows, 1:-1] = 1
    grid[1:-1, cols] = 1

    # A segment is a run of wall cells between two crossings (or a crossing and the outer wall).
    segments: list[_Segment] = []
    col_cuts = np.concatenate(([0], cols, [w - 1]))
    row_cuts = np.concatenate(([0], rows, [h - 1]))
    for r in rows:
        for a, b in zip(col_cuts[:-1], col_cuts[1:], strict=True):
            if b - a > 1:
                cc = np.arange(a + 1, b)
                segments.append(_Segment(np.full_like(cc, r), cc, horizontal=True))
    for c in cols:
        for a, b in zip(row_cuts[:-1], row_cuts[1:], strict=True):
            if b - a > 1:
                rr = np.arange(a + 1, b)
                segments.append(_Segment(rr, np.full_like(rr, c), horizontal=False))

    order = rng.permutation(len(segments))
    n_merge = int(len(segments) * config.merge_fraction)
    min_len = max(1, min(h, w) // 20)
    walls: list[_Segment] = []
    for k, idx in enumerate(order):
        seg = segments[idx]
        if k < n_merge or len(seg.rr) <= min_len:
            grid[seg.rr, seg.cc] = 0
        else:
            walls.append(seg)

    for seg in walls:
        if rng.random() < config.door_probability:
            _open_door(grid, seg, rng, config)

    labels, count = free_components(grid)
    while count > 1:
        # Open a door in a wall segment that separates two different components.
        candidates = [seg for seg in walls if seg.joining(grid, labels).size]
        if not candidates:  # cannot happen for walls built above; guard against silent loops
            raise MapError(f"room_map: could not connect the map ({count} components left)")
        seg = candidates[rng.integers(len(candidates))]
        _open_door(grid, seg, rng, config, labels=labels)
        labels, count = free_components(grid)
    return grid


def _pick_wall_lines(length: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """Pick `count` interior line indices in [2, length - 3], no two adjacent."""
    available = np.ones(length, dtype=bool)
    available[:2] = available[length - 2 :] = False
    chosen: list[int] = []
    for _ in range(count):
        idx = np.flatnonzero(available)
        if idx.size == 0:
            break
        pick = int(idx[rng.integers(idx.size)])
        chosen.append(pick)
        available[max(0, pick - 1) : pick + 2] = False
    return np.sort(np.asarray(chosen, dtype=np.int64))


@dataclass(frozen=True)
class _Segment:
    """Wall cells between two crossings; `horizontal` when it lies along a row."""

    rr: np.ndarray
    cc: np.ndarray
    horizontal: bool

    def joining(self, grid: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Indices of the segment's wall cells whose two sides lie in different components."""
        if self.horizontal:
            a, b = (self.rr - 1, self.cc), (self.rr + 1, self.cc)
        else:
            a, b = (self.rr, self.cc - 1), (self.rr, self.cc + 1)
        la, lb = labels[a], labels[b]
        return np.flatnonzero((grid[self.rr, self.cc] == 1) & (la > 0) & (lb > 0) & (la != lb))


def _open_door(
    grid: np.ndarray,
    seg: _Segment,
    rng: np.random.Generator,
    config: RoomMapConfig,
    labels: np.ndarray | None = None,
) -> None:
    """Open a one- or two-cell door in a segment; with `labels`, one that joins two components."""
    if labels is None:
        options = np.flatnonzero(grid[seg.rr, seg.cc] == 1)
    else:
        options = seg.joining(grid, labels)
    if options.size == 0:
        return
    k = int(options[rng.integers(options.size)])
    grid[seg.rr[k], seg.cc[k]] = 0
    if len(seg.rr) >= 4 and rng.random() < config.wide_door_probability:
        k2 = k + 1 if k + 1 < len(seg.rr) else k - 1
        grid[seg.rr[k2], seg.cc[k2]] = 0
