"""DHC's movement rules (SIGMA paper, section III-B), vectorized over agents.

Actions: 0 stay, 1 up (row - 1), 2 down (row + 1), 3 left (col - 1), 4 right (col + 1).
A move off the map or into an obstacle is cancelled; two agents swapping cells are both
cancelled; among movers into one cell the lowest-numbered proceeds; a mover into a cell whose
occupant ends the step there is cancelled; cancellation repeats until no conflict remains, so a
train of agents may follow each other and a rotation of three or more agents goes through
(`rotations=False` cancels rotations too: robots that can be late cannot execute them).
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
    grid: np.ndarray, positions: np.ndarray, actions: np.ndarray, rotations: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Apply one joint action under DHC's rules.

    `positions` (n, 2) must be distinct free cells; `actions` (n,) valid action ids.
    Returns (next_positions, collided): collided[i] is True when agent i tried to move and was
    sent back (obstacle, map edge, swap or vertex conflict, or, with `rotations=False`, a
    rotation: a cycle of agents each moving into the cell the next one leaves).
    """
    nxt, collided = _resolve(grid, positions, actions)
    if rotations:
        return nxt, collided
    in_cycle = rotation_members(grid.shape, positions, nxt)
    if not in_cycle.any():
        return nxt, collided
    # Cancelling moves only sends agents back, so no new rotation can appear.
    nxt, collided = _resolve(grid, positions, np.where(in_cycle, 0, actions))
    return nxt, collided | in_cycle


def rotation_members(shape: tuple[int, int], positions: np.ndarray,
                     next_positions: np.ndarray) -> np.ndarray:
    """(n,) bool: agents that are part of a rotation between the two configurations."""
    n = positions.shape[0]
    h, w = shape
    here = positions[:, 0] * w + positions[:, 1]
    there = next_positions[:, 0] * w + next_positions[:, 1]
    occupant = np.full(h * w, -1, dtype=np.int64)
    occupant[here] = np.arange(n)
    # Successor: the agent whose current cell I move into (-1: none, or I stay).
    succ = np.where(there != here, occupant[there], -1)
    # After n steps along successors, a path has either ended or entered a cycle; the agents
    # reached are exactly the cycles' members (pointer doubling: log2(n) rounds).
    jump = succ.copy()
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2))))) + 1):
        jump = np.where(jump >= 0, jump[np.maximum(jump, 0)], -1)
    members = np.zeros(n, dtype=bool)
    members[jump[jump >= 0]] = True
    return members


def _resolve(
    grid: np.ndarray, positions: np.ndarray, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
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

    # Vertex conflicts. An agent that is not moving holds its cell; a mover into a held cell
    # goes back (and then holds its own); among movers into a free cell only the lowest id
    # stays in. All movers into one cell share that cell's fate, so the lowest id is the only
    # one that can ever enter it, and it enters exactly when the agent now in that cell (if
    # any) leaves. That is a chain through "the agent in my target cell": every agent on a
    # chain moves iff all do (a chain ends at an empty cell, or closes into a rotation). The
    # chains are resolved by pointer doubling, log2(n) vectorized rounds however long the
    # queue in a corridor is.
    winner = np.full(h * w, n, dtype=np.int64)
    np.minimum.at(winner, there[ok], agent_ids[ok])
    ok &= winner[there] == agent_ids
    jump = np.where(ok, occupant[there], -1)  # the agent in my target cell (-1: none)
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2))))) + 1):
        follow = jump >= 0
        if not follow.any():  # every chain ended (the usual case after a round or two)
            break
        nxt = np.maximum(jump, 0)
        ok = ok & np.where(follow, ok[nxt], True)  # all of the next 2^k agents on my chain
        jump = np.where(follow, jump[nxt], -1)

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
