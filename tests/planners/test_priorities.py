"""One priority rule (`sigma.grid.rules`): stepped side by side from the same states, the
collision shield's priorities equal PIBT's and `GridEnv.priorities` at every step, whichever of
them decides the moves, and all three order the agents alike."""

import numpy as np
import pytest

from sigma.grid import GridEnv, room_map, sample_instance
from sigma.grid.rules import priority_order, priority_ranks
from sigma.planners import PIBT, Shield


def side_by_side(inst, driver: str, seed: int, steps: int, rotations: bool = True,
                 policy=None) -> int:
    """Step the env by the shield's or PIBT's actions; the other two see the same states.
    Returns how often some agent's priority dropped back to its tie-breaker (a goal reached
    again), so that a caller can check the run exercised the reset."""
    options = policy.env_options() if policy is not None else {"priority_channel": True}
    env = GridEnv(inst, max_steps=steps, rotations=rotations, **options)
    shield = Shield(policy, inst, rotations=rotations, seed=seed)
    pibt = PIBT(inst, seed=seed, rotations=rotations)
    rng = np.random.default_rng(seed)
    n = inst.n_agents
    obs, pos = env.observe()
    q = rng.normal(size=(n, 5))
    before, resets = None, 0
    for t in range(steps):
        in_env, env_ranks = env.priorities, env.ranks
        if t % 5 == 0:
            q = rng.normal(size=(n, 5))
        shielded = shield.act(obs, pos) if policy is not None else shield.correct(q, pos)
        expert = pibt.next_actions(pos)  # both advance their priorities to this state
        msg = f"{inst.name}, step {t}"
        np.testing.assert_array_equal(shield.priorities, pibt.priorities, err_msg=msg)
        np.testing.assert_array_equal(shield.priorities, in_env, err_msg=msg)
        np.testing.assert_array_equal(priority_ranks(shield.priorities), env_ranks, err_msg=msg)
        np.testing.assert_array_equal(priority_order(pibt.priorities), np.argsort(env_ranks),
                                      err_msg=msg)
        if before is not None:
            resets += int(((pibt.priorities < 1.0) & (before >= 1.0)).sum())
        before = pibt.priorities.copy()
        (obs, pos), _, done, _ = env.step(shielded if driver == "shield" else expert)
        if done:
            break
    return resets


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("driver", ["shield", "pibt"])
def test_the_shield_pibt_and_the_env_share_one_priority_rule(seed, driver):
    rng = np.random.default_rng(seed)
    inst = sample_instance(room_map(20, seed=seed), int(rng.integers(30, 70)), seed=seed,
                           name=f"room-20-seed{seed}")
    resets = side_by_side(inst, driver, seed, steps=80, rotations=bool(seed % 2))
    assert resets > 0  # agents reached their goals: the reset to eps was compared too


def test_with_the_shipped_policy_the_shields_priorities_are_pibts():
    import torch

    from sigma.policy import SigmaPolicy

    policy = SigmaPolicy.load(precision="float32")
    inst = sample_instance(room_map(20, seed=7), 24, seed=7, name="room-20-seed7")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert side_by_side(inst, "shield", 7, steps=40, policy=policy) > 0
    finally:
        torch.set_num_threads(threads)
