"""Decisions in bfloat16: `precision="auto"` picks it where the CPU runs it natively, and it
counts as the same decisions because the shipped policy's greedy actions in bfloat16 equal
float32's on at least 99.9 % of a recorded set of agent-steps (the project's rule)."""

import numpy as np
import pytest
import torch

from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.planners import Shield
from sigma.policy import PRECISIONS, SigmaPolicy, auto_precision


def recorded_agent_steps():
    """Observations of shielded rollouts of the shipped policy (float32) on crowded 40 x 40
    and 20 x 20 rooms: (instance, [(obs, pos) of every step])."""
    policy = SigmaPolicy.load(precision="float32")
    episodes = []
    for size, agents, count in ((40, 32, 2), (20, 16, 2), (40, 64, 1)):
        for inst in load_testset(size, agents)[:count]:
            env = GridEnv(inst, max_steps=120, **policy.env_options())
            shield = Shield(policy, inst)
            obs, pos = env.observe()
            steps, done = [], False
            while not done:
                steps.append((obs, pos))
                (obs, pos), _, done, _ = env.step(shield.act(obs, pos))
            episodes.append((inst, steps))
    return episodes


def test_bfloat16_decides_as_float32_on_at_least_99_9_percent_of_agent_steps():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        f32 = SigmaPolicy.load(precision="float32")
        bf16 = SigmaPolicy.load(precision="bfloat16")
        same = total = 0
        for _, steps in recorded_agent_steps():
            f32.reset()
            bf16.reset()
            for obs, pos in steps:  # both see the same states, each with its own memory
                a, b = f32.act(obs, pos), bf16.act(obs, pos)
                same += int((a == b).sum())
                total += a.size
    finally:
        torch.set_num_threads(threads)
    assert total > 12_000
    assert same / total >= 0.999, f"{total - same} of {total} agent-steps differ"


def test_auto_resolves_to_a_precision_this_cpu_runs_natively():
    policy = SigmaPolicy.load()
    assert policy.precision == auto_precision() in ("float32", "bfloat16")
    native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert auto_precision() == ("bfloat16" if native and torch.backends.mkldnn.is_available()
                                else "float32")
    assert SigmaPolicy.load(precision="float32").precision == "float32"
    assert PRECISIONS == ("auto", "float32", "bfloat16")
    with pytest.raises(ValueError, match="precision must be one of auto, float32, bfloat16"):
        SigmaPolicy.load(precision="half")
    assert np.isfinite(policy.network.config.section_weight)
