"""Where the networks run: `--device auto|cpu|cuda|cuda:N` for training, evaluation and the
fleet's policy. `auto` takes the first GPU torch sees, else the CPU. A GPU changes decisions
no more than float rounding does (the same network, the same float32 arithmetic in another
order); asking for one where torch sees none is a one-line error. Torch is imported only to
resolve a spec: configs check theirs without it (`check_device_spec`)."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

DEVICES = ("auto", "cpu", "cuda", "cuda:N")
"""What `--device` accepts (N: a GPU's index)."""

_CUDA = re.compile(r"cuda(?::(\d+))?")


def resolve_device(spec: str | torch.device = "auto") -> torch.device:
    """'auto' -> cuda:0 where torch sees a GPU, else cpu; 'cpu'; 'cuda' / 'cuda:N' where
    that GPU exists. ValueError naming the spec and what this machine has otherwise."""
    import torch  # here: a scenario's check of the spec needs no torch

    if isinstance(spec, torch.device):
        spec = str(spec)
    if not isinstance(spec, str):
        raise ValueError(f"device {spec!r}: must be one of {', '.join(DEVICES)}")
    text = spec.strip().lower()
    if text == "auto":
        return torch.device("cuda:0") if torch.cuda.is_available() else torch.device("cpu")
    if text == "cpu":
        return torch.device("cpu")
    match = _CUDA.fullmatch(text)
    if match is None:
        raise ValueError(f"device {spec!r}: must be one of {', '.join(DEVICES)}")
    if not torch.cuda.is_available():
        why = "this torch is built without CUDA" if torch.version.cuda is None else \
            "no CUDA GPU is visible (driver, CUDA_VISIBLE_DEVICES)"
        raise ValueError(f"device {spec!r}: torch sees no GPU here ({why}); use cpu or auto")
    index = int(match.group(1) or 0)
    count = torch.cuda.device_count()
    if index >= count:
        raise ValueError(f"device {spec!r}: torch sees {count} GPU(s), cuda:0 .. "
                         f"cuda:{count - 1}")
    return torch.device(f"cuda:{index}")


def check_device_spec(spec: object, where: str = "device") -> str:
    """The spec's syntax only (no GPU needed): for config files that are read on one machine
    and run on another. Returns it; ValueError naming `where` otherwise."""
    if not isinstance(spec, str) or not (spec in ("auto", "cpu") or _CUDA.fullmatch(spec)):
        raise ValueError(f"{where} = {spec!r}: must be one of {', '.join(DEVICES)}")
    return spec
