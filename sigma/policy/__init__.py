"""The SIGMA policy: sheaf-informed network (stalk encoder, restriction map M, section loss,
dueling Q), its ablation variants, batched inference and checkpoints. Uses `sigma.grid` only.
"""

from .config import PRESETS, VARIANTS, NetworkConfig, preset
from .network import SigmaNetwork, comm_mask, fov_mask, section_loss, section_loss_per_agent
from .policy import (
    PRECISIONS,
    CheckpointError,
    SigmaPolicy,
    auto_precision,
    file_sha256,
    load_checkpoint,
    save_checkpoint,
    shipped_checkpoint,
)

__all__ = [
    "PRECISIONS",
    "PRESETS",
    "VARIANTS",
    "CheckpointError",
    "NetworkConfig",
    "SigmaNetwork",
    "SigmaPolicy",
    "auto_precision",
    "comm_mask",
    "file_sha256",
    "fov_mask",
    "load_checkpoint",
    "preset",
    "save_checkpoint",
    "section_loss",
    "section_loss_per_agent",
    "shipped_checkpoint",
]
