"""SIGMA in the field's environments: a PettingZoo `ParallelEnv` over the grid world
(`sigma.interop.pettingzoo_env`, extra `pettingzoo`) and POGEMA interop
(`sigma.interop.pogema_env`, extra `pogema`): instances to and from POGEMA's `GridConfig`, a
shipped policy acting in a POGEMA env, and POGEMA's evaluation map families.

Neither module is imported here: each needs its own extra, and says which when it is missing.
"""

from __future__ import annotations

from importlib import import_module
from types import ModuleType


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that brings it."""


def require(module: str, extra: str, then: str = "") -> ModuleType:
    """Import `module`, or raise `MissingExtraError` saying how to install it (`then`: a command
    to run after the extra's install)."""
    try:
        return import_module(module)
    except ImportError as exc:
        how = f"pip install -e \".[{extra}]\"" + (f" && {then}" if then else "")
        raise MissingExtraError(f"{module} is not installed ({exc}); install it: {how}") from exc
