"""Replay of whole episodes, sampled as fixed-length sequences with prioritized replay
(Schaul et al. 2016) over agent-transitions, as DHC and SIGMA train.

A sample is (episode, step t, focus agent a): the sequence of every agent's observations from
t - seq_len + 1 (clipped to the episode start) to t + n, with the focus agent moved to index 0,
its action and n-step return. Observations are stored bit-packed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Episode:
    """One episode as an actor played it. T steps, n agents."""

    obs: np.ndarray
    """(T+1, n, C, k, k) bool, observations before each step and after the last (C = 6, or 7
    with the priority channel)."""
    pos: np.ndarray
    """(T+1, n, 2) int16 positions."""
    actions: np.ndarray
    """(T, n) uint8."""
    rewards: np.ndarray
    """(T, n) float32."""
    success: bool
    """All agents on their goals at the end (terminal); otherwise cut at the step limit."""
    demo: bool = False
    """Played by the expert: its actions get the large-margin loss."""
    setting: tuple[int, int] = (0, 0)
    """(agents, map size), for the curriculum."""
    actor: int = -1
    expert: np.ndarray | None = None
    """(T, n) uint8: the expert's action in each visited state (DAgger actors), else None."""
    ties: np.ndarray | None = None
    """(T, n) uint8 bit masks (bit a: action a) of the actions as right as the expert's label
    (`PIBT.tied_actions`; the label's own bit included), where the recipe asks for them."""

    def __post_init__(self) -> None:
        if self.expert is not None and self.expert.shape != self.actions.shape:
            raise ValueError(f"expert labels {self.expert.shape} do not match actions "
                             f"{self.actions.shape}")
        if self.ties is not None:
            if not self.labelled:
                raise ValueError("tie masks on an episode without expert labels")
            if self.ties.shape != self.actions.shape:
                raise ValueError(f"tie masks {self.ties.shape} do not match actions "
                                 f"{self.actions.shape}")
            label = self.actions if self.expert is None else self.expert
            if ((self.ties >> np.minimum(label, 7)) & 1 == 0).any() or (self.ties >= 32).any():
                raise ValueError("tie masks must hold their label's bit and only bits 0..4 "
                                 "(the five actions)")

    @property
    def labelled(self) -> bool:
        """Its transitions get the large-margin term (expert episodes and DAgger labels)."""
        return self.demo or self.expert is not None

    @property
    def counts_for_curriculum(self) -> bool:
        """Only the exploring actors' episodes measure the policy's pass rate."""
        return not self.labelled

    @property
    def steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def n_agents(self) -> int:
        return int(self.actions.shape[1])


@dataclass
class Batch:
    obs: np.ndarray
    """(B, L, N, C, k, k) bool: L = seq_len + n_step steps, N agents (padded). The learner
    converts only the real agents' steps to float: padding is most of a curriculum batch."""
    pos: np.ndarray
    """(B, L, N, 2) int64."""
    valid: np.ndarray
    """(B, N) bool: real agents."""
    t_index: np.ndarray
    """(B,) index of the trained step within the sequence."""
    n_index: np.ndarray
    """(B,) index of the bootstrap step (t + n', n' = steps actually available)."""
    action: np.ndarray
    """(B,) the focus agent's action at t."""
    ret: np.ndarray
    """(B,) discounted n'-step return of the focus agent."""
    discount: np.ndarray
    """(B,) gamma^n' times (1 - terminal)."""
    demo: np.ndarray
    """(B,) bool: the sample's transitions carry expert labels."""
    labels: np.ndarray
    """(B, N) the expert's action at t for every agent (the taken action in expert episodes;
    padding and unlabelled samples 0)."""
    weights: np.ndarray
    """(B,) importance-sampling weights."""
    actions: np.ndarray
    """(B, N) every agent's action at t (in the sequence's agent order; padding 0)."""
    returns: np.ndarray
    """(B, N) every agent's discounted n'-step return."""
    slots: np.ndarray
    """(B,) replay slots, to update priorities."""
    step_labels: np.ndarray | None = None
    """(B, L, N) the expert's action at every step of the sequence for every agent, -1 where
    there is none (unlabelled episodes, padding, steps past the episode's end)."""
    seq_start: np.ndarray | None = None
    """(B,) the episode step at sequence index 0 (0: the GRU's zero start is the episode's)."""
    step_ties: np.ndarray | None = None
    """(B, L, N) bit masks of the actions as right as `step_labels` (`Episode.ties`); 0 where
    there are none (episodes without tie masks included: their label stands alone)."""


class SumTree:
    """Binary sum tree over `capacity` priorities: O(log n) updates and proportional sampling,
    both vectorized over many slots at once."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.size = 1
        while self.size < capacity:
            self.size *= 2
        self.tree = np.zeros(2 * self.size, dtype=np.float64)

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def update(self, slots: np.ndarray, values: np.ndarray) -> None:
        idx = np.asarray(slots, dtype=np.int64) + self.size
        self.tree[idx] = values
        idx = np.unique(idx // 2)
        while idx[0] >= 1:
            self.tree[idx] = self.tree[2 * idx] + self.tree[2 * idx + 1]
            if idx[0] == 1:
                break
            idx = np.unique(idx // 2)

    def get(self, slots: np.ndarray) -> np.ndarray:
        return self.tree[np.asarray(slots, dtype=np.int64) + self.size]

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Slots whose cumulative-priority interval contains each mass value."""
        idx = np.ones(mass.shape[0], dtype=np.int64)
        mass = mass.copy()
        while idx[0] < self.size:
            left = self.tree[2 * idx]
            go_right = mass >= left
            mass = np.where(go_right, mass - left, mass)
            idx = 2 * idx + go_right
        return idx - self.size


class SequenceReplay:
    """Prioritized replay of agent-transitions stored as whole episodes (FIFO eviction)."""

    def __init__(self, capacity: int, seq_len: int, n_step: int, gamma: float,
                 alpha: float = 0.6, beta: float = 0.4, eps: float = 1e-4,
                 seed: int = 0) -> None:
        self.capacity = capacity
        self.seq_len, self.n_step, self.gamma = seq_len, n_step, gamma
        self.alpha, self.beta, self.eps = alpha, beta, eps
        self.rng = np.random.default_rng(seed)
        self.tree = SumTree(capacity)
        self.slot_episode = np.full(capacity, -1, dtype=np.int64)
        self.slot_step = np.zeros(capacity, dtype=np.int32)
        self.slot_agent = np.zeros(capacity, dtype=np.int32)
        self.episodes: dict[int, tuple[Episode, np.ndarray, range]] = {}
        self.next_id = 0
        self.write = 0
        self.max_priority = 1.0
        self.transitions = 0
        self.added_transitions = 0

    def __len__(self) -> int:
        return self.transitions

    def add(self, ep: Episode) -> None:
        m = ep.steps * ep.n_agents
        if m == 0:
            return
        shape = ep.obs.shape[2:]
        if self.episodes and shape != next(iter(self.episodes.values()))[0].obs.shape[2:]:
            held = next(iter(self.episodes.values()))[0].obs.shape[2:]
            raise ValueError(f"episode observations {shape} do not match the replay's {held}")
        if m > self.capacity:
            raise ValueError(f"episode of {m} agent-transitions exceeds replay capacity "
                             f"{self.capacity}")
        if self.write + m > self.capacity:
            self._evict(range(self.write, self.capacity))
            self.write = 0
        slots = range(self.write, self.write + m)
        self._evict(slots)
        eid = self.next_id
        self.next_id += 1
        packed = np.packbits(ep.obs, axis=-1)  # (T+1, n, C, k, ceil(k/8))
        self.episodes[eid] = (ep, packed, slots)
        steps, agents = np.divmod(np.arange(m), ep.n_agents)
        s = np.arange(slots.start, slots.stop)
        self.slot_episode[s] = eid
        self.slot_step[s] = steps
        self.slot_agent[s] = agents
        self.tree.update(s, np.full(m, self.max_priority**self.alpha))
        self.write += m
        self.transitions += m
        self.added_transitions += m

    def _evict(self, slots: range) -> None:
        if len(slots) == 0:
            return
        s = np.arange(slots.start, slots.stop)
        for eid in np.unique(self.slot_episode[s]):
            if eid < 0 or eid not in self.episodes:
                continue
            _, _, old = self.episodes.pop(int(eid))
            o = np.arange(old.start, old.stop)
            self.tree.update(o, np.zeros(o.size))
            self.slot_episode[o] = -1
            self.transitions -= o.size

    def sample(self, batch_size: int, max_agents: int) -> Batch:
        if self.transitions == 0:
            raise ValueError("sample() on an empty replay")
        total = self.tree.total
        # Stratified: one draw per equal slice of the total priority mass.
        mass = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)
        slots = self.tree.find(np.minimum(mass, np.nextafter(total, 0)))
        # A draw that lands on an evicted slot (rounding at its edge; rare) takes a live slot
        # at random instead. The replacement draw is made every time, so that the random
        # stream does not depend on whether one was needed; the live slots are only listed
        # when one is.
        spare = self.rng.integers(self.transitions, size=batch_size)
        dead = self.slot_episode[slots] < 0
        if dead.any():
            slots = np.where(dead, np.flatnonzero(self.slot_episode >= 0)[spare], slots)
        p = self.tree.get(slots) / total
        weights = (p * self.transitions) ** -self.beta
        weights = weights / weights.max()
        length = self.seq_len + self.n_step
        channels, k = next(iter(self.episodes.values()))[0].obs.shape[-3:-1]
        obs = np.zeros((batch_size, length, max_agents, channels, k, k), dtype=bool)
        pos = np.zeros((batch_size, length, max_agents, 2), dtype=np.int64)
        valid = np.zeros((batch_size, max_agents), dtype=bool)
        t_index = np.zeros(batch_size, dtype=np.int64)
        n_index = np.zeros(batch_size, dtype=np.int64)
        action = np.zeros(batch_size, dtype=np.int64)
        ret = np.zeros(batch_size, dtype=np.float32)
        discount = np.zeros(batch_size, dtype=np.float32)
        demo = np.zeros(batch_size, dtype=bool)
        actions = np.zeros((batch_size, max_agents), dtype=np.int64)
        returns = np.zeros((batch_size, max_agents), dtype=np.float32)
        labels = np.zeros((batch_size, max_agents), dtype=np.int64)
        step_labels = np.full((batch_size, length, max_agents), -1, dtype=np.int64)
        step_ties = np.zeros((batch_size, length, max_agents), dtype=np.int64)
        seq_start = np.zeros(batch_size, dtype=np.int64)
        for b, slot in enumerate(slots):  # one small copy per sequence, not per agent
            ep, packed, _ = self.episodes[int(self.slot_episode[slot])]
            t, a = int(self.slot_step[slot]), int(self.slot_agent[slot])
            n = ep.n_agents
            if n > max_agents:
                raise ValueError(f"episode has {n} agents, batches hold {max_agents}")
            order = np.concatenate(([a], np.delete(np.arange(n), a)))  # focus agent first
            start = max(0, t - self.seq_len + 1)
            ahead = min(self.n_step, ep.steps - t)
            stop = t + ahead + 1
            seq = np.unpackbits(packed[start:stop][:, order], axis=-1, count=k)
            obs[b, : stop - start, :n] = seq  # 0 / 1 into bool
            pos[b, : stop - start, :n] = ep.pos[start:stop][:, order]
            valid[b, :n] = True
            t_index[b] = t - start
            n_index[b] = t - start + ahead
            actions[b, :n] = ep.actions[t, order]
            action[b] = actions[b, 0]
            r = ep.rewards[t : t + ahead][:, order]
            returns[b, :n] = (r * (self.gamma ** np.arange(ahead))[:, None]).sum(0)
            ret[b] = returns[b, 0]
            terminal = ep.success and t + ahead == ep.steps
            discount[b] = 0.0 if terminal else self.gamma**ahead
            demo[b] = ep.labelled
            seq_start[b] = start
            if ep.labelled:
                expert = ep.actions if ep.expert is None else ep.expert
                labels[b, :n] = expert[t, order]
                acted = min(stop, ep.steps)  # the last observation has no action
                step_labels[b, : acted - start, :n] = expert[start:acted][:, order]
                if ep.ties is not None:
                    step_ties[b, : acted - start, :n] = ep.ties[start:acted][:, order]
        return Batch(obs=obs, pos=pos, valid=valid, t_index=t_index, n_index=n_index,
                     action=action, ret=ret, discount=discount, demo=demo, weights=weights,
                     labels=labels, actions=actions, returns=returns, slots=slots,
                     step_labels=step_labels, seq_start=seq_start, step_ties=step_ties)

    def update_priorities(self, slots: np.ndarray, td_errors: np.ndarray) -> None:
        slots = np.asarray(slots)
        keep = self.slot_episode[slots] >= 0  # evicted since sampling: leave at zero
        priorities = np.abs(td_errors[keep]) + self.eps
        if priorities.size:
            self.max_priority = max(self.max_priority, float(priorities.max()))
            self.tree.update(slots[keep], priorities**self.alpha)
