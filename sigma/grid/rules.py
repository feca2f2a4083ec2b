"""DHC's movement rules (SIGMA paper, section III-B), vectorized over agents.

Actions: 0 stay, 1 up (row - 1), 2 down (row + 1), 3 left (col - 1), 4 right (col + 1).
A move off the map or into an obstacle is cancelled; two agents swapping cells are both
cancelled; among movers into one cell the lowest-numbered proceeds; a mover into a cell whose
occupant ends the step there is cancelled; cancellation repeats until no conflict remains, so a
train of agents may follow each other and a rotation of three or more agents goes through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ACTION_DELTAS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)
"""Row/col displacement of each action, indexed by action id."""

ACTION_NAMES = ("stay", "up", "down", "left", "right")


@dataclass(frozen=True)
class RewardConfig:
    """The paper's reward table (Table I), DHC's values."""

    move: float = -0.075
    stay_on_goal: float = 0.0
    stay_off_goal: float = -0.075
    collision: float = -0.5
    finish: float = 3.0


def check_actions(actions: object, n_agents: int) -> np.ndarray:
    """Validate an action vector: n integers in 0..4. Returns it as int64."""
    arr = np.asarray(actions)
    if arr.shape != (n_agents,):
        raise ValueError(f"expected {n_agents} actions (one per agent), got shape {arr.shape}")
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        if not (np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr))):
            raise ValueError(f"actions must be integers 0..4, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    bad = (arr < 0) | (arr > 4)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"agent {i}: action {arr[i]} is not one of 0..4 "
                         f"({', '.join(ACTION_NAMES)})")
    return arr


def resolve_moves(
    grid: np.ndarray, positions: np.ndarray, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Apply one joint action under DHC's rules.

    `positions` (n, 2) must be distinct free cells; `actions` (n,) valid action ids.
    Returns (next_positions, collided): collided[i] is True when agent i tried to move and was
    sent back (obstacle, map edge, swap or vertex conflict).
    """
    n = positions.shape[0]
    h, w = grid.shape
    agent_ids = np.arange(n)
    moving = actions != 0
    target = positions + ACTION_DELTAS[actions]
    inside = (target[:, 0] >= 0) & (target[:, 0] < h) & (target[:, 1] >= 0) & (target[:, 1] < w)
    ok = moving & inside
    ok[ok] = grid[target[ok, 0], target[ok, 1]] == 0
    here = positions[:, 0] * w + positions[:, 1]
    there = np.where(ok, target[:, 0] * w + target[:, 1], here)

    # Swaps: my target is your cell and your target is mine.
    occupant = np.full(h * w, -1, dtype=np.int64)
    occupant[here] = agent_ids
    other = occupant[there]
    swap = ok & (other >= 0) & (other != agent_ids)
    swap[swap] = ok[other[swap]] & (there[other[swap]] == here[swap])
    ok &= ~swap

    # Vertex conflicts, to a fixed point. An agent that is not moving holds its cell; a mover
    # into a held cell goes back (and then holds its own); among movers into a free cell only
    # the lowest id stays in. Each round can only send agents back, so this terminates.
    held = np.zeros(h * w, dtype=bool)
    winner = np.empty(h * w, dtype=np.int64)
    while True:
        held[:] = False
        held[here[~ok]] = True
        movers = agent_ids[ok]
        cells = there[movers]
        winner[cells] = n
        np.minimum.at(winner, cells, movers)
        back = held[cells] | (winner[cells] != movers)
        if not back.any():
            break
        ok[movers[back]] = False

    next_positions = np.where(ok[:, None], target, positions)
    return next_positions, moving & ~ok


def step_rewards(
    actions: np.ndarray,
    collided: np.ndarray,
    was_on_goal: np.ndarray,
    all_on_goal: bool,
    rewards: RewardConfig,
) -> np.ndarray:
    """Per-agent reward of one step from the paper's table."""
    if all_on_goal:
        return np.full(actions.shape[0], rewards.finish, dtype=np.float32)
    r = np.where(
        actions != 0,
        rewards.move,
        np.where(was_on_goal, rewards.stay_on_goal, rewards.stay_off_goal),
    )
    r = np.where(collided, rewards.collision, r)
    return r.astype(np.float32)
