"""The grid world's shared rules, vectorized over agents: the actions, DHC's movement rules (SIGMA
paper, section III-B), the table of each agent's next cells, and PIBT's priority rule. The grid
env, PIBT, LaCAM and the collision shield take them from here.

Actions: 0 stay, 1 up (row - 1), 2 down (row + 1), 3 left (col - 1), 4 right (col + 1).
A move off the map or into an obstacle is cancelled; two agents swapping cells are both
cancelled; among movers into one cell the lowest-numbered proceeds; a mover into a cell whose
occupant ends the step there is cancelled; cancellation repeats until no conflict remains, so a
train of agents may follow each other and a rotation of three or more agents goes through
(`rotations=False` cancels rotations too: robots that can be late cannot execute them).

Cells are also named by flat vertex ids, r * W + c on an H x W map (-1: none).

PIBT's priority rule (Okumura et al., AIJ 2022): agent i's priority in a state is its tie-breaker
eps_i in [0, 1) (`priority_tiebreaks`) plus the number of states, this one included, since it
last stood on its goal (so 1 + eps_i at a start off the goal); on its goal it is eps_i. Higher
goes first; equal priorities go by agent index (`priority_order`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STAY, UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3, 4
"""The action ids."""
N_ACTIONS = 5
"""Actions per agent: stay and the four moves."""
N_MOVES = N_ACTIONS - 1
"""The moves, actions 1..4: the columns of `neighbour_table` and DHC's heuristic channels
(`sigma.grid.heuristic_maps`), in that order (column d is action d + 1)."""

ACTION_DELTAS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)
"""Row/col displacement of each action, indexed by action id."""
MOVE_DELTAS = ACTION_DELTAS[1:]
"""(4, 2) row/col displacement of the moves, actions 1..4 in order."""

ACTION_NAMES = ("stay", "up", "down", "left", "right")

_ACTION_OF_CODE = np.full(9, -1, dtype=np.int64)
_ACTION_OF_CODE[(ACTION_DELTAS[:, 0] + 1) * 3 + (ACTION_DELTAS[:, 1] + 1)] = np.arange(N_ACTIONS)


def move_actions(delta: object) -> np.ndarray:
    """(..., 2) row/col displacements of one step -> (...) int64 action ids, -1 where the
    displacement is no action (a jump: more than one cell, or diagonal)."""
    d = np.asarray(delta)
    if d.shape[-1:] != (2,) or not np.issubdtype(d.dtype, np.integer):
        raise ValueError(f"move_actions: expected (..., 2) integer row/col displacements, got "
                         f"shape {d.shape} dtype {d.dtype}")
    one = (np.abs(d) <= 1).all(axis=-1)
    code = np.where(one, (d[..., 0] + 1) * 3 + (d[..., 1] + 1), 0)
    return np.where(one, _ACTION_OF_CODE[code], -1)


def neighbour_table(grid: np.ndarray) -> np.ndarray:
    """(H*W, 4) int32: for each vertex, the vertex each move (actions 1..4, in order) leads to,
    -1 where the move leaves the map or enters an obstacle (an obstacle's row is all -1)."""
    h, w = grid.shape
    free = (np.asarray(grid) == 0).reshape(-1)
    rows, cols = np.divmod(np.arange(h * w, dtype=np.int64), w)
    r = rows[:, None] + MOVE_DELTAS[:, 0]
    c = cols[:, None] + MOVE_DELTAS[:, 1]
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    there = np.where(inside, r * w + c, 0)
    legal = inside & free[there] & free[:, None]
    return np.where(legal, there, -1).astype(np.int32)


def candidate_vertices(neighbours: np.ndarray,
                       vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each agent's next cells by action: ((n, 5) int32 vertex ids, (n, 5) bool legal). Column
    a is the vertex that action a leads to from `vertices` (n,) (column 0: the agent's own),
    -1 where the move is illegal; `neighbours` is `neighbour_table`'s."""
    table = np.empty((len(vertices), N_ACTIONS), dtype=np.int32)
    table[:, STAY] = vertices
    table[:, 1:] = neighbours[vertices]  # the moves, actions 1..4
    return table, table >= 0


def priority_tiebreaks(start_distance: np.ndarray) -> np.ndarray:
    """PIBT's tie-breakers eps_i in [0, 1): each agent's start-goal distance over the largest
    one plus one, so that of two agents equally long off their goals the one with the longer
    trip goes first (Okumura et al., AIJ 2022)."""
    d = np.asarray(start_distance, dtype=np.float64)
    return d / (d.max() + 1.0) if d.size else d


def advance_priorities(tiebreaks: np.ndarray, since_goal: np.ndarray,
                       on_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PIBT's priority rule, advanced to a state where `on_goal` (n,) bool holds: (since_goal,
    priorities), the states since each agent was last on its goal, this one included (0 on
    it), and `tiebreaks` plus that. `since_goal` is zeros before the first state."""
    since_goal = np.where(on_goal, 0, since_goal + 1)
    return since_goal, tiebreaks + since_goal


def priority_order(priorities: np.ndarray) -> np.ndarray:
    """(n,) int64 agents in PIBT's order: highest priority first, equal ones by index."""
    return np.argsort(-priorities, kind="stable")


def priority_ranks(priorities: np.ndarray) -> np.ndarray:
    """(n,) int64 each agent's place in `priority_order` (0 goes first)."""
    order = priority_order(priorities)
    ranks = np.empty_like(order)
    ranks[order] = np.arange(order.size)
    return ranks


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
    bad = (arr < 0) | (arr >= N_ACTIONS)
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
    nxt, collided = _resolve(grid, positions, np.where(in_cycle, STAY, actions))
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
    moving = actions != STAY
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
        actions != STAY,
        rewards.move,
        np.where(was_on_goal, rewards.stay_on_goal, rewards.stay_off_goal),
    )
    r = np.where(collided, rewards.collision, r)
    return r.astype(np.float32)
