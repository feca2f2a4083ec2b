"""The SIGMA network (paper, section IV; DHC's backbone), batched over scenes and agents.

stalk s = encoder(observation)                 convolutional encoder with residual blocks
h       = GRU(s, h_prev)                       memory over time
h       = communicate(h, neighbours)           multi-head attention among nearby agents, rounds
M(s)    = restriction_map(s)                   the "section FC", shared by all agents
Q       = V(h) + A([M(s), h]) - mean_a A       dueling head; the advantage sees s' = [M(s), h]
l_sec   = mean_i sum_{j in FOV(i)} |M(s_j) - M(s_i)|^2

Every operation is over whole (batch, agent) tensors with masks; nothing loops over agents.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import NetworkConfig


def fov_mask(pos: torch.Tensor, radius: int, valid: torch.Tensor | None = None) -> torch.Tensor:
    """(B, n, n) bool: agent j is in agent i's field of view (Chebyshev distance <= radius),
    j != i. `pos` is (B, n, 2); `valid` (B, n) marks real agents in padded batches."""
    d = pos[:, :, None, :] - pos[:, None, :, :]
    mask = (d.abs() <= radius).all(-1)
    if valid is not None:
        mask &= valid[:, :, None] & valid[:, None, :]
    eye = torch.eye(pos.shape[1], dtype=torch.bool, device=pos.device)
    return mask & ~eye


def comm_mask(pos: torch.Tensor, radius: int, max_agents: int,
              valid: torch.Tensor | None = None) -> torch.Tensor:
    """(B, n, n) bool: i attends to j. j in i's field of view and among the `max_agents`
    nearest to i (Euclidean, nearest first, ties by index), i itself always included."""
    n = pos.shape[1]
    eye = torch.eye(n, dtype=torch.bool, device=pos.device)
    mask = fov_mask(pos, radius, valid) | eye
    if valid is not None:
        mask &= valid[:, :, None] | eye
    if max_agents < n:
        d = (pos[:, :, None, :] - pos[:, None, :, :]).to(torch.float32)
        dist = (d * d).sum(-1).masked_fill(~mask, float("inf"))
        nearest = torch.argsort(dist, dim=-1, stable=True)[..., :max_agents]
        keep = torch.zeros_like(mask).scatter_(-1, nearest, True)
        mask &= keep
    return mask


def section_loss_per_agent(restriction: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """(B, n): sum over i's neighbours j of |M(s_j) - M(s_i)|^2. restriction (B, n, R)."""
    diff = restriction[:, :, None, :] - restriction[:, None, :, :]
    return ((diff * diff).sum(-1) * neighbours).sum(-1)


def section_loss(restriction: torch.Tensor, neighbours: torch.Tensor,
                 valid: torch.Tensor | None = None) -> torch.Tensor:
    """The paper's global-section loss, averaged over (valid) agents: a scalar."""
    per_agent = section_loss_per_agent(restriction, neighbours)
    if valid is None:
        return per_agent.mean()
    return (per_agent * valid).sum() / valid.sum().clamp(min=1)


class ResBlock(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.conv2(F.relu(self.conv1(x))))


class Communication(nn.Module):
    """Multi-head attention over neighbours, then a GRU update of each talking agent's memory;
    repeated `rounds` times with the same weights (DHC's communication block)."""

    def __init__(self, hidden: int, heads: int, head_dim: int, rounds: int) -> None:
        super().__init__()
        self.heads, self.head_dim, self.rounds = heads, head_dim, rounds
        self.query = nn.Linear(hidden, heads * head_dim)
        self.key = nn.Linear(hidden, heads * head_dim)
        self.value = nn.Linear(hidden, heads * head_dim)
        self.out = nn.Linear(heads * head_dim, head_dim, bias=False)
        self.update = nn.GRUCell(head_dim, hidden)

    def attend(self, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, n, _ = h.shape
        split = (b, n, self.heads, self.head_dim)
        q = self.query(h).view(split).transpose(1, 2)
        k = self.key(h).view(split).transpose(1, 2)
        v = self.value(h).view(split).transpose(1, 2)
        scores = q @ k.transpose(-1, -2) / self.head_dim**0.5
        scores = scores.masked_fill(~mask[:, None], float("-inf"))
        context = torch.softmax(scores, dim=-1) @ v
        return self.out(context.transpose(1, 2).reshape(b, n, -1))

    def forward(self, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, n, hidden = h.shape
        talking = (mask.sum(-1) > 1)[..., None]  # agents with at least one neighbour
        for _ in range(self.rounds):
            message = self.attend(h, mask)
            updated = self.update(message.reshape(b * n, -1), h.reshape(b * n, hidden))
            h = torch.where(talking, updated.view(b, n, hidden), h)
        return h


class SigmaNetwork(nn.Module):
    """The whole network; `step` advances every agent of a batch of scenes by one time step."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = nn.Sequential(
            nn.Conv2d(c.obs_channels, c.cnn_channels, 3),
            nn.ReLU(),
            *[ResBlock(c.cnn_channels) for _ in range(c.res_blocks)],
            nn.Conv2d(c.cnn_channels, c.stalk_channels, 1),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.recurrent = nn.GRUCell(c.stalk_dim, c.hidden_dim)
        self.communication = Communication(c.hidden_dim, c.comm_heads, c.comm_head_dim,
                                           c.comm_rounds)
        # The restriction map: a linear map of the stalk (factored through hidden_dim, as the
        # authors' "section FC") squashed to (0, 1).
        self.restriction_map = nn.Sequential(
            nn.Linear(c.stalk_dim, c.hidden_dim),
            nn.Linear(c.hidden_dim, c.restriction_dim),
            nn.Sigmoid(),
        )
        extra = c.restriction_dim if c.restriction_in_advantage else 0
        self.advantage = nn.Linear(c.hidden_dim + extra, 5)
        self.value = nn.Linear(c.hidden_dim, 1)
        for m in self.modules():
            if isinstance(m, nn.Linear | nn.Conv2d):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        # oneDNN's convolutions run about twice as fast on channels-last tensors (4x to 8x in
        # bfloat16); values, state dicts and checkpoints are the same in either layout.
        self.encoder.to(memory_format=torch.channels_last)

    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """(M, C, k, k) observations (C = config.obs_channels) -> (M, stalk_dim) stalks."""
        return self.encoder(images.contiguous(memory_format=torch.channels_last))

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, n, C, k, k) -> stalks (B, n, stalk_dim)."""
        b, n = obs.shape[:2]
        return self.encode_images(obs.reshape(b * n, *obs.shape[2:])).view(b, n, -1)

    def step(self, obs: torch.Tensor, pos: torch.Tensor, hidden: torch.Tensor | None = None,
             valid: torch.Tensor | None = None, stalk: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step for every agent.

        obs (B, n, C, k, k) float (C = config.obs_channels), pos (B, n, 2), hidden (B, n, H)
        or None (zeros), valid (B, n) bool for padded batches; `stalk` skips the encoder when
        given.
        Returns q (B, n, 5), hidden (B, n, H), restriction M(s) (B, n, R), comm mask (B, n, n).
        """
        c = self.config
        b, n = obs.shape[:2]
        if stalk is None:
            stalk = self.encode(obs)
        stalk = stalk.to(torch.float32)
        h_prev = None if hidden is None else hidden.reshape(b * n, -1)
        h = self.recurrent(stalk.reshape(b * n, -1), h_prev).view(b, n, -1)
        mask = comm_mask(pos, c.obs_radius, c.max_comm_agents, valid)
        h = self.communication(h, mask)
        restriction = self.restriction_map(stalk)
        q = self.q_values(h, restriction, mask)
        return q, h, restriction, mask

    def q_values(self, h: torch.Tensor, restriction: torch.Tensor,
                 mask: torch.Tensor) -> torch.Tensor:
        c = self.config
        adv_in = torch.cat((h, restriction), -1) if c.restriction_in_advantage else h
        adv = self.advantage(adv_in)
        q = self.value(h) + adv - adv.mean(-1, keepdim=True)
        if c.section_in_q and c.uses_section_loss:
            # The authors' code: agent i's Q is lowered by lambda times the mean squared
            # disagreement with the agents it talks to (itself included).
            per_agent = section_loss_per_agent(restriction, mask) / mask.sum(-1).clamp(min=1)
            q = q - c.section_weight * per_agent[..., None]
        return q
