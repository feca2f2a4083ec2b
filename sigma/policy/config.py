"""The SIGMA network's configuration: sizes (presets) and the paper's ablation variants."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Literal

from sigma.grid.env import obs_channel_count
from sigma.yamlconf import build_strict

Variant = Literal["sigma", "dhc", "es", "wp", "fi"]

VARIANTS: dict[str, tuple[bool, bool]] = {
    # variant: (restriction map M(s) in the advantage stream, section loss in training)
    "sigma": (True, True),
    "dhc": (False, False),
    # Encoded stalk: neither sheaf part. The network is DHC's; the paper's ES row differs from
    # its DHC row by training recipe only (room maps, SIGMA's pipeline), as ours do not.
    "es": (False, False),
    "wp": (True, False),  # weighted penalty ablation: no section loss
    "fi": (False, True),  # feature impact ablation: no M(s) in the advantage
}


LIMITS = {"obs_radius": 16, "cnn_channels": 1024, "res_blocks": 32, "stalk_channels": 256,
          "hidden_dim": 4096, "comm_heads": 64, "comm_head_dim": 1024, "comm_rounds": 16,
          "max_comm_agents": 1024, "restriction_dim": 1024}
"""The largest value of each size a network config may ask for (the paper's preset is far
below: 4, 128, 3, 16, 256, 2, 64, 2, 10, 1)."""


@dataclass(frozen=True)
class NetworkConfig:
    """Every size of the network; the checkpoint stores it whole."""

    variant: Variant = "sigma"
    obs_radius: int = 4
    """Field of view radius r: observations are (C, 2r+1, 2r+1), C = `obs_channels`."""
    priority_channel: bool = False
    """A seventh observation channel: which agents in view outrank this one by PIBT's priority
    rule (`sigma.grid.GridEnv(priority_channel=True)`). A symmetry breaker beside the paper's
    six channels, not the paper's network."""
    stuck_steps: int = 0
    """T > 0: an eighth channel after the priority one (which it needs), which agents in view,
    this one included, have stood still off their goals for T steps or more
    (`sigma.grid.GridEnv(stuck_steps=T)`): what tells a lasting standoff from a passing one.
    0: no such channel."""
    claim_channel: bool = False
    """One more channel, the last: the cells that agents ahead of this one in PIBT's order would
    step into to get one step closer to their goals (`sigma.grid.GridEnv(claim_channel=True)`):
    the intent that tells a blocker coming through from one going elsewhere."""
    cnn_channels: int = 128
    res_blocks: int = 3
    stalk_channels: int = 16
    """Channels of the 1x1 convolution that ends the encoder; stalk = these x (2r-1)^2."""
    hidden_dim: int = 256
    comm_heads: int = 2
    comm_head_dim: int = 64
    comm_rounds: int = 2
    """Communication rounds per step (the same attention and GRU weights each round)."""
    max_comm_agents: int = 10
    """Each agent attends to at most this many agents (itself included), nearest first."""
    restriction_dim: int = 1
    """Dimension of the edge stalk M(s) (the authors' code: 1, through a sigmoid)."""
    section_in_q: bool = False
    """The authors' code: subtract section_weight * l_sec_i from agent i's Q instead of adding
    section_weight * l_sec to the loss (the paper's way, the default)."""
    section_weight: float = 0.001
    """Lambda of L = L_Q + Lambda * l_sec (and the authors' code's lambdas)."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        for f in ("obs_radius", "cnn_channels", "stalk_channels", "hidden_dim", "comm_heads",
                  "comm_head_dim", "max_comm_agents", "restriction_dim"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")
        if self.obs_radius < 2:
            raise ValueError(f"obs_radius must be >= 2 for the 3x3 encoder, got {self.obs_radius}")
        # Bounds, so that a file's config cannot make the network allocate terabytes before
        # anything else is checked (a checkpoint is untrusted input).
        for f, hi in LIMITS.items():
            value = getattr(self, f)
            if isinstance(value, bool) or not isinstance(value, int) or value > hi:
                raise ValueError(f"{f} must be an integer <= {hi}, got {value!r}")
        if not (isinstance(self.section_weight, int | float)
                and math.isfinite(self.section_weight) and self.section_weight >= 0):
            raise ValueError(f"section_weight must be a finite number >= 0, got "
                             f"{self.section_weight!r}")
        for f in ("section_in_q", "priority_channel", "claim_channel"):
            if not isinstance(getattr(self, f), bool):
                raise ValueError(f"{f} must be true or false, got {getattr(self, f)!r}")
        if isinstance(self.stuck_steps, bool) or not isinstance(self.stuck_steps, int) \
                or not 0 <= self.stuck_steps <= 512:
            raise ValueError(f"stuck_steps must be an integer in [0, 512], got "
                             f"{self.stuck_steps!r}")
        if self.stuck_steps and not self.priority_channel:
            raise ValueError("stuck_steps: the stuck channel comes after the priority channel; "
                             "it needs priority_channel: true")

    @property
    def fov(self) -> int:
        return 2 * self.obs_radius + 1

    @property
    def obs_channels(self) -> int:
        """Channels of the observations this network reads: the paper's 6, plus one each for
        the priority, stuck and claim channels it has."""
        return obs_channel_count(self.priority_channel, self.stuck_steps, self.claim_channel)

    def env_options(self) -> dict:
        """The `sigma.grid.GridEnv` keyword arguments whose observations this network reads."""
        return {"obs_radius": self.obs_radius, "priority_channel": self.priority_channel,
                "stuck_steps": self.stuck_steps, "claim_channel": self.claim_channel}

    @property
    def stalk_dim(self) -> int:
        return self.stalk_channels * (self.fov - 2) ** 2

    @property
    def restriction_in_advantage(self) -> bool:
        return VARIANTS[self.variant][0]

    @property
    def uses_section_loss(self) -> bool:
        return VARIANTS[self.variant][1]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config") -> NetworkConfig:
        return build_strict(cls, data, where)


PRESETS: dict[str, NetworkConfig] = {
    # The paper's size (the authors' configs.py): 128 channels, 3 residual blocks, hidden 256.
    "paper": NetworkConfig(),
    # Trainable on a CPU in hours: same structure, a quarter of the widths.
    "small": NetworkConfig(cnn_channels=32, res_blocks=2, hidden_dim=64, comm_head_dim=32),
    # For tests and smoke runs: trains in minutes, not meant to ship.
    "tiny": NetworkConfig(cnn_channels=16, res_blocks=1, hidden_dim=32, comm_head_dim=16),
}


def preset(name: str, variant: Variant = "sigma", **overrides) -> NetworkConfig:
    try:
        base = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})") from None
    return replace(base, variant=variant, **overrides)
