"""The SIGMA authors' checkpoints (marmotlab/SIGMA: `models/save_model/model_house/84000_house.pth`,
`model_maze/48000.pth`, `82000.pth`) as this project's networks.

Their files are plain `state_dict`s of their `model.Network`, built with their `configs.py`:
6 observation channels, a 9 x 9 view, `cnn_channel = 128`, `hidden_dim = 256`, 2 attention
heads of 64, 2 communication rounds, at most 10 agents talked to, a one-dimensional section
("mlp": Linear -> Linear -> Sigmoid) in the advantage stream (`Advantage_all`), and
`lambdas = 0.001` times each agent's mean disagreement with the agents it talks to subtracted
from its Q-values (`Sec_cons`). That is the project's paper-size SIGMA with `section_in_q`
(`PAPER_CONFIG`); the weights map one to one (`KEY_MAP`). A file is recognised by its keys;
anything else their format might hold (another size, `Advantage_all = False`) is refused with
the keys that are missing, unexpected or of another shape: their network is taken exactly or
not at all.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from .config import NetworkConfig, preset
from .network import SigmaNetwork

AUTHORS_FORMAT = "sigma-authors-state-dict"
"""What `load_checkpoint`'s meta calls a file of the authors' format (`meta["source"]`)."""

PAPER_CONFIG: NetworkConfig = replace(preset("paper", "sigma"), section_in_q=True,
                                      section_weight=0.001)
"""Their `configs.py` as this project's network config."""

KEY_MAP: dict[str, str] = {
    # the encoder: conv 3x3, ReLU, three residual blocks, conv 1x1, ReLU, flatten
    "obs_encoder.0": "encoder.0",
    **{f"obs_encoder.{i}.block{j}": f"encoder.{i}.conv{j}" for i in (2, 3, 4) for j in (1, 2)},
    "obs_encoder.5": "encoder.5",
    "recurrent": "recurrent",
    # the communication block: one attention and one GRU cell, used every round
    "comm.self_attn.W_Q": "communication.query",
    "comm.self_attn.W_K": "communication.key",
    "comm.self_attn.W_V": "communication.value",
    "comm.self_attn.W_O": "communication.out",
    "comm.update_cell": "communication.update",
    # the section ("mlp") and the dueling head
    "mlp.0": "restriction_map.0",
    "mlp.1": "restriction_map.1",
    "adv": "advantage",
    "state": "value",
}
"""Their module names -> ours; parameter names (weight, bias, weight_ih, ...) are the same."""

_MARKERS = ("obs_encoder.0.weight", "comm.self_attn.W_Q.weight", "adv.weight")


def looks_like_authors(data: object) -> bool:
    """Whether a loaded file is a plain state_dict in the authors' naming (their format has no
    header: it is recognised by its keys)."""
    return (isinstance(data, dict) and all(isinstance(k, str) for k in data)
            and any(k in data for k in _MARKERS)
            and all(isinstance(v, torch.Tensor) for v in data.values()))


def _theirs(keys) -> dict[str, str]:
    """Our state_dict keys -> theirs."""
    inverse = {ours: theirs for theirs, ours in KEY_MAP.items()}
    out = {}
    for key in keys:
        module, _, param = key.rpartition(".")
        out[key] = f"{inverse[module]}.{param}"
    return out


def network_from_authors(state: dict[str, torch.Tensor], where: str) -> SigmaNetwork:
    """Their state_dict as the project's paper-size network (`PAPER_CONFIG`, float32); a
    ValueError naming `where` and every missing, unexpected or misshapen key otherwise."""
    network = SigmaNetwork(PAPER_CONFIG)
    expected = network.state_dict()
    theirs = _theirs(expected)
    wanted = set(theirs.values())
    missing = sorted(k for k in wanted if k not in state)
    unexpected = sorted(k for k in state if k not in wanted)
    misshapen = [f"{theirs[ours]} {tuple(state[theirs[ours]].shape)} (expected "
                 f"{tuple(t.shape)})" for ours, t in expected.items()
                 if theirs[ours] in state and state[theirs[ours]].shape != t.shape]
    bad_type = [theirs[ours] for ours in expected if theirs[ours] in state
                and not state[theirs[ours]].is_floating_point()]
    problems = [f"{label}: {', '.join(items[:6])}" + (f" and {len(items) - 6} more"
                                                      if len(items) > 6 else "")
                for label, items in (("missing", missing), ("unexpected", unexpected),
                                     ("misshapen", misshapen), ("not floating point", bad_type))
                if items]
    if problems:
        raise ValueError(f"{where}: a state_dict in the SIGMA authors' naming, but not of their "
                         f"published network (6 channels, 9x9 view, cnn_channel 128, hidden 256, "
                         f"Advantage_all, Sec_cons): " + "; ".join(problems))
    network.load_state_dict({ours: state[theirs[ours]].to(torch.float32)
                             for ours in expected}, strict=True)
    return network


def authors_state_dict(network: SigmaNetwork) -> dict[str, torch.Tensor]:
    """The inverse: a paper-size `section_in_q` network as a state_dict their `Network` loads
    (for checking both ways, and for users who take a fine-tuned policy back to their code)."""
    if network.config != PAPER_CONFIG:
        raise ValueError("only the authors' configuration maps onto their network "
                         f"({PAPER_CONFIG}); this network is {network.config}")
    state = network.state_dict()
    theirs = _theirs(state)
    return {theirs[k]: v.detach().clone() for k, v in state.items()}
