"""Fixtures for the evaluation tests: checkpoints of the hand-set heuristic agent
(`tests.heuristic`), so episodes solve some instances and not others."""

import pytest

from tests.heuristic import heuristic_policy


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory):
    """{variant: path} of the hand-set heuristic checkpoints, and `memory`: the sigma one
    with memory."""
    folder = tmp_path_factory.mktemp("checkpoints")
    out = {}
    for variant in ("sigma", "dhc"):
        out[variant] = folder / f"{variant}.pt"
        heuristic_policy(variant).save(out[variant])
    out["memory"] = folder / "memory.pt"
    heuristic_policy("sigma", memory=True).save(out["memory"])
    return out
