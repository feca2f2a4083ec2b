"""The fleet's one safety rule: how close a robot may come to another. The executor (who may
enter a cell), the tracker (how fast a follower may go), the hardware bridge (its reaction
time) and the review (was the rule kept, from the log alone) all take it from here.

The rule, over every pair of robots at every instant:

1. **Footprints never overlap.** A robot's footprint is its chassis rectangle (at its heading)
   grown by `margin` on every side, so two chassis never come closer than `2 * margin`.
2. **The plan's order at every cell is kept.** A robot never enters a cell before the robot the
   plan puts there just before it has started to leave it. Started to leave means:
   - on a *following* dependency, the leader has been granted its next cell. A dependency is
     following where the robot comes into the cell along a line d and the leader leaves it
     along d (`FOLLOW_STRAIGHT`: one train, straight on or after the leader's turn into d), or
     across d (`FOLLOW_CLEAR`; `FOLLOW_TURN` where the robot turns the leader's way after it,
     a train round a corner), having come in along d or across it, the leader not reversing
     in the cell: a leader never moves towards its follower;
   - on every other dependency (the leader comes in or leaves towards the robot, or reverses
     in the cell), the leader's whole footprint has left the cell: the whole-cell hand-off.
3. **A follower keeps its stopping distance.** While a robot holds a cell its leader has not
   left, and until a turning leader's footprint is off the robot's line, the gap between
   their footprints along the robot's line d is at least

       d = v rho + a rho^2 / 2 + (v + a rho)^2 / (2 b) - v_l^2 / (2 b_max)

   (the longitudinal safe distance of "responsibility sensitive safety", Shalev-Shwartz et
   al. 2017): `v` the follower's speed and `v_l` the leader's along d (0 for a leader moving
   across it: no credit), `rho` the
   reaction time (one control period plus the pose source's latency), `a` the follower's
   largest acceleration (it may speed up until it reacts), `b` the braking it is sure to have
   (its emergency stop's least deceleration, measured in MuJoCo: `robots.mecanum.braking`; on
   real robots, until measured there, the envelope's planned braking), `b_max` the hardest the
   leader can brake (an emergency stop's largest deceleration, the same measurement). A
   leader that stops as hard as it can at any moment then still leaves room for its follower
   to stop behind it with `margin` to spare; a follower that finds itself closer than that
   stops as hard as it can (the tracker's `emergency`).
   A follower that turns after its leader (`FOLLOW_TURN`) also keeps that distance along the
   leader's new line e, measured along its own path: from where it is to the cell's centre,
   then along e to the leader's footprint.

Assumptions, stated once:
- Robots hold their heading (the fleet's robots drive at yaw 0); a footprint's extent along a
  line is that of the rectangle at its recorded heading.
- A leader never drives backwards along the line it shares with its follower, nor back
  towards a line it has left (the plan moves it forward; the tracker closes on a stop point
  from behind and stays where it overshoots one), except by the tracker's cross-track error
  right after it turns off the follower's line (`cross_track`, which the tracker allows for).
- Along one line, the rule chains: a follower behind its leader's footprint is behind every
  robot that leader is behind, so two robots on one line are checked pairwise only.
- No robot brakes harder than `hardest_brake` or speeds up faster than `accel`; poses are at
  most `pose_latency_s` old when the controller acts on them, and a command acts within one
  control period.
- Pairs that share no cell are kept apart by the cells themselves (rule 2 and each robot's
  footprint inside the cells the executor grants it, which the review checks too).

The tracker drives a little inside the rule (`standstill_gap`, `planning_slack_s`) so that
measurement and control noise never reach it; the review checks the rule itself.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from numba import njit

from robots.mecanum.params import RobotParams

DEFAULT_MARGIN = 0.003
"""m added to every side of a simulated robot's chassis: 6 mm between two chassis. No more can
be promised while robots in neighbouring cells each keep inside their own: the executor plans
a chassis 1 cm inside its cells, and the tracker's overshoot at a turn (up to 3.1 cm) brings it
to 3.3 mm of a cell it does not hold (the review's footprint margin, BENCHMARKS.md)."""


@dataclass(frozen=True)
class SpacingRule:
    half_length: float
    """m, half the chassis along the robot's x."""
    half_width: float
    """m, half the chassis along its y."""
    margin: float = DEFAULT_MARGIN
    """m added to every side of the chassis: the footprint."""
    control_period_s: float = 0.02
    pose_latency_s: float = 0.0
    """s a pose is old when the controller acts on it (0 in simulation; mocap and link on real
    robots)."""
    brake: float = 5.0
    """m/s^2 a follower is sure to brake with: its emergency stop's least deceleration (the
    tracker stops a follower that way where its own braking would break the rule)."""
    hardest_brake: float = 12.0
    """m/s^2 the hardest any robot brakes (an emergency stop)."""
    accel: float = 1.0
    """m/s^2 the fastest a robot speeds up."""
    standstill_gap: float = 0.01
    """m the tracker keeps beyond the rule (not part of the rule)."""
    cross_track: float = 0.035
    """m a robot may be off its line right after a turn (the envelope tracker's largest
    cross-track error, 3.3 cm, measured on every fleet run): a leader that turns in the cell
    (onto the follower's line or off it) may settle back that far towards it along the line,
    so the tracker keeps that much more behind such a leader (not part of the rule)."""
    planning_slack_s: float = 0.1
    """s the tracker adds to the reaction time (not part of the rule): room for the lag of
    its own braking, so that a follower behind a leader that slows as planned slows as
    planned too, and stops hard only behind a hard stop."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"spacing.{f.name} = {value!r}: expected a non-negative number")
        for key in ("half_length", "half_width", "control_period_s", "brake", "hardest_brake"):
            if getattr(self, key) <= 0:
                raise ValueError(f"spacing.{key} = {getattr(self, key)!r}: must be positive")

    @classmethod
    def for_robot(cls, params: RobotParams, control_hz: float, margin: float = DEFAULT_MARGIN,
                  pose_latency_s: float = 0.0, brake: float | None = None) -> SpacingRule:
        c = params.controller
        return cls(half_length=params.chassis.length / 2, half_width=params.chassis.width / 2,
                   margin=margin, control_period_s=1.0 / control_hz,
                   pose_latency_s=pose_latency_s,
                   brake=c.emergency_braking if brake is None else brake,
                   hardest_brake=c.hardest_braking, accel=c.max_linear_acceleration)

    @property
    def reaction_s(self) -> float:
        """One control period plus the pose source's latency."""
        return self.control_period_s + self.pose_latency_s

    @property
    def footprint_half(self) -> float:
        """m: half the side of the square that holds the footprint at any heading."""
        return max(self.half_length, self.half_width) + self.margin

    def extent(self, yaw: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Half the footprint's size along unit directions `u` (..., 2) at headings `yaw`."""
        c, s = np.cos(yaw), np.sin(yaw)
        along_x = np.abs(c * u[..., 0] + s * u[..., 1])
        along_y = np.abs(-s * u[..., 0] + c * u[..., 1])
        return self.half_length * along_x + self.half_width * along_y + self.margin

    def gap_along(self, xy_f: np.ndarray, yaw_f: np.ndarray, xy_l: np.ndarray,
                  yaw_l: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Footprint gap (m) from a follower to the leader ahead of it along `u`; negative
        where they overlap along the line or the 'leader' is behind."""
        ahead = ((xy_l - xy_f) * u).sum(axis=-1)
        return ahead - self.extent(yaw_f, u) - self.extent(yaw_l, u)

    def stopping_distance(self, v: np.ndarray, v_leader: np.ndarray,
                          reaction_s: float | None = None) -> np.ndarray:
        """The footprint gap a follower at speed `v` needs behind a leader at `v_leader` (both
        along the line, m/s): rule 3. At least 0."""
        rho = self.reaction_s if reaction_s is None else reaction_s
        v = np.maximum(v, 0.0)
        u = v + self.accel * rho
        d = v * rho + 0.5 * self.accel * rho * rho + u * u / (2 * self.brake) \
            - np.square(np.maximum(v_leader, 0.0)) / (2 * self.hardest_brake)
        return np.maximum(d, 0.0)

    def follow_speed(self, gap: np.ndarray, v_leader: np.ndarray,
                     exact: bool = False) -> np.ndarray:
        """The fastest a follower may go with footprint gap `gap` to its leader: the largest v
        whose stopping distance (reaction time plus `planning_slack_s`) fits in the gap less
        `standstill_gap`; 0 where none does. Inverts `stopping_distance` (`exact`: the rule
        itself, no slack: faster than that, the follower must brake now). Element by element
        (`follow_speed_at`, which the tracker's compiled loop calls with `follow_terms`)."""
        gap, v_leader = np.broadcast_arrays(np.asarray(gap, dtype=np.float64),
                                            np.asarray(v_leader, dtype=np.float64))
        out = _follow_speeds(np.ascontiguousarray(gap).ravel(),
                             np.ascontiguousarray(v_leader).ravel(), *self.follow_terms(exact))
        return out.reshape(gap.shape)

    def follow_terms(self, exact: bool = False) -> tuple[float, ...]:
        """The constants of `follow_speed_at` for this rule: (rho, a, b, rho^2, a rho^2 / 2,
        2 x hardest_brake, the standstill gap kept), `exact` without the tracker's slack."""
        rho = self.reaction_s + (0.0 if exact else self.planning_slack_s)
        a, b = self.accel, self.brake
        return (rho, a, b, rho * rho, 0.5 * a * rho * rho, 2 * self.hardest_brake,
                0.0 if exact else self.standstill_gap)

    def to_metadata(self) -> dict[str, str]:
        """The log's `spacing` metadata record (all a review needs to check the rule)."""
        return {k: json.dumps(v) for k, v in asdict(self).items()}

    @classmethod
    def from_metadata(cls, record: dict[str, str]) -> SpacingRule:
        names = {f.name for f in fields(cls)}
        try:
            values = {k: json.loads(v) for k, v in record.items() if k in names}
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"the log's spacing record does not describe a rule ({exc})") \
                from None


@njit(cache=True)
def follow_speed_at(gap, v_leader, rho, a, b, rho2, half_a_rho2, two_hardest, standstill):
    """`SpacingRule.follow_speed` for one follower (the rule's one formula): with room =
    gap - standstill + v_leader+^2 / (2 hardest_brake), the largest v with
    (v + a rho)^2 / 2b + v rho + a rho^2 / 2 <= room, i.e. with w = v + a rho,
    w^2 / 2b + w rho - a rho^2 / 2 <= room; 0 where none."""
    lead = max(v_leader, 0.0)
    room = gap - standstill + lead * lead / two_hardest
    w = b * (-rho + np.sqrt(rho2 + 2 * max(room + half_a_rho2, 0.0) / b))
    return max(w - a * rho, 0.0)


@njit(cache=True)
def _follow_speeds(gap, v_leader, rho, a, b, rho2, half_a_rho2, two_hardest, standstill):
    out = np.empty(gap.size)
    for i in range(gap.size):
        out[i] = follow_speed_at(gap[i], v_leader[i], rho, a, b, rho2, half_a_rho2,
                                 two_hardest, standstill)
    return out


def world_direction(step: np.ndarray) -> np.ndarray:
    """Grid steps (..., 2) as (drow, dcol) -> unit world directions (..., 2): x = col, y up
    (rows grow downwards; `sigma.grid.frames`)."""
    step = np.asarray(step, dtype=np.float64)
    out = np.stack((step[..., 1], -step[..., 0]), axis=-1)
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    return np.where(norm > 0, out / np.maximum(norm, 1e-12), 0.0)


FOLLOW_STRAIGHT = 1
"""The leader leaves the cell along the line the follower comes in on (a train, straight or
after the leader's turn into the line)."""
FOLLOW_CLEAR = 2
"""The leader turns off the follower's line in the cell (and does not reverse there), and the
follower does not turn after it: the follower waits behind the leader's footprint until the
leader is off its line."""
FOLLOW_TURN = 3
"""The leader turns off the follower's line in the cell and the follower turns after it (a
train round a corner): the follower keeps behind the leader's footprint along its line until
the leader is off it, and along the leader's new line, measured along its own path through
the cell's centre, until the leader has left the cell."""


def following(cells: np.ndarray, lengths: np.ndarray, prev_robot: np.ndarray,
              prev_visit: np.ndarray) -> np.ndarray:
    """(n, K) int8: which dependencies are following ones (rule 2; 0: a whole-cell hand-off).
    A robot coming into a cell along line d follows its previous visitor (one that does not
    reverse in the cell) `FOLLOW_STRAIGHT` where that one leaves the cell along d,
    `FOLLOW_CLEAR` where it leaves across d, did not come in towards the robot and the robot
    will not leave the cell in that same direction, `FOLLOW_TURN` where the robot will (it
    turns after the leader). A leader leaving or coming in towards the follower, a robot's
    first cell and every other case: 0."""
    n, k_max = cells.shape[:2]
    ks = np.arange(k_max)[None, :]
    d_in = np.zeros_like(cells)
    d_in[:, 1:] = cells[:, 1:] - cells[:, :-1]
    d_out = np.zeros_like(cells)
    d_out[:, :-1] = cells[:, 1:] - cells[:, :-1]
    d_out[ks >= lengths[:, None] - 1] = 0  # no cell after the last
    has = (prev_robot >= 0) & (ks >= 1) & (ks < lengths[:, None])
    pr, pv = np.maximum(prev_robot, 0), np.maximum(prev_visit, 0)
    lead_out, lead_in = d_out[pr, pv], d_in[pr, pv]
    leaves = np.any(lead_out != 0, axis=-1)
    straight = np.all(lead_out == d_in, axis=-1)
    across = (lead_out * d_in).sum(axis=-1) == 0
    reverses = (pv > 0) & np.all(lead_in == -lead_out, axis=-1)
    after = np.all(d_out == lead_out, axis=-1)  # the follower turns the leader's way
    # A leader that came into the cell towards the follower (head-on, then turning off) moves
    # towards it until it turns: no following there.
    towards = (lead_in * d_in).sum(axis=-1) < 0
    kind = np.where(straight, FOLLOW_STRAIGHT, np.where(
        across & ~towards, np.where(after, FOLLOW_TURN, FOLLOW_CLEAR), 0))
    return np.where(has & leaves & ~reverses, kind, 0).astype(np.int8)


def footprint_gaps(rule: SpacingRule, xyyaw: np.ndarray, reach: float = 0.45,
                   chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Rule 1 at every recorded pose: per frame of `xyyaw` (F, n, 3), the smallest footprint
    gap between any two robots (m; +inf where no two are within `reach` of each other) and
    that pair (F, 2; -1 where none). The gap is the rectangles' separation along their own
    axes (a lower bound on their distance, exact for side-by-side robots); negative: they
    overlap. Pairs are found on a grid of `reach`-sized bins, a frame chunk at a time."""
    xyyaw = np.asarray(xyyaw, dtype=np.float64)
    n_frames, n = xyyaw.shape[:2]
    best = np.full(n_frames, np.inf)
    pair = np.full((n_frames, 2), -1, dtype=np.int64)
    if n < 2:
        return best, pair
    for f0 in range(0, n_frames, chunk):  # bounded memory; each chunk vectorized
        pose = xyyaw[f0:f0 + chunk]
        m = pose.shape[0]
        ix = np.floor(pose[..., 0] / reach).astype(np.int64)
        iy = np.floor(pose[..., 1] / reach).astype(np.int64)
        span = int(max(ix.max() - ix.min(), iy.max() - iy.min())) + 3
        ix, iy = ix - ix.min() + 1, iy - iy.min() + 1
        frame = np.repeat(np.arange(m), n)
        key = (frame * span + iy.ravel()) * span + ix.ravel()
        order = np.argsort(key, kind="stable")
        skey = key[order]
        robot = np.tile(np.arange(n), m)
        a_idx, b_idx = [], []
        for dy, dx in ((0, 0), (0, 1), (1, -1), (1, 0), (1, 1)):  # each pair of bins once
            want = key + dy * span + dx
            lo = np.searchsorted(skey, want, side="left")
            hi = np.searchsorted(skey, want, side="right")
            count = hi - lo
            most = int(count.max()) if count.size else 0
            for j in range(most):  # a handful of robots per bin at most
                has = count > j
                src = np.flatnonzero(has)
                dst = order[lo[has] + j]
                keep = robot[dst] > robot[src] if (dy, dx) == (0, 0) else np.ones(src.size, bool)
                a_idx.append(src[keep])
                b_idx.append(dst[keep])
        if not a_idx:
            continue
        a, b = np.concatenate(a_idx), np.concatenate(b_idx)
        if a.size == 0:
            continue
        pa, pb = pose.reshape(-1, 3)[a], pose.reshape(-1, 3)[b]
        gap = _separation(rule, pa, pb)
        fr = frame[a]
        low = np.full(m, np.inf)
        np.minimum.at(low, fr, gap)
        hit = gap == low[fr]
        first = np.full(m, -1, dtype=np.int64)
        first[fr[hit][::-1]] = np.flatnonzero(hit)[::-1]
        got = first >= 0
        best[f0:f0 + m][got] = low[got]
        pair[f0:f0 + m][got] = np.column_stack((robot[a[first[got]]], robot[b[first[got]]]))
    return best, pair


def _separation(rule: SpacingRule, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Separating-axis gap between the footprints at poses pa, pb (k, 3)."""
    delta = pb[:, :2] - pa[:, :2]
    best = np.full(len(pa), -np.inf)
    for yaw in (pa[:, 2], pb[:, 2]):
        for ang in (yaw, yaw + np.pi / 2):
            u = np.column_stack((np.cos(ang), np.sin(ang)))
            sep = np.abs((delta * u).sum(axis=1)) - rule.extent(pa[:, 2], u) \
                - rule.extent(pb[:, 2], u)
            best = np.maximum(best, sep)
    return best


__all__ = ["FOLLOW_CLEAR", "FOLLOW_STRAIGHT", "FOLLOW_TURN", "SpacingRule", "following",
           "footprint_gaps", "world_direction"]
