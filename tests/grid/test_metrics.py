import numpy as np
import pytest

from sigma.grid import GridEnv, Instance
from sigma.grid.metrics import EpisodeResult, summarize


def test_failed_episodes_count_the_step_limit_as_their_length():
    ok = EpisodeResult(success=True, steps=40, arrived=4, n_agents=4, max_steps=512)
    failed = EpisodeResult(success=False, steps=512, arrived=3, n_agents=4, max_steps=512)
    m = summarize([ok, failed])
    assert m.episode_length == pytest.approx((40 + 512) / 2)
    assert m.arrival_rate == pytest.approx((1 + 0.75) / 2)
    assert m.success_rate == pytest.approx(0.5)
    assert m.episodes == 2


def test_result_from_env():
    grid = np.zeros((1, 5), dtype=np.uint8)
    env = GridEnv(Instance(grid, [(0, 0), (0, 4)], [(0, 2), (0, 4)]), max_steps=3)
    done = False
    while not done:
        _, _, done, _ = env.step([4, 0])
    r = EpisodeResult.from_env(env)
    assert (r.success, r.steps, r.arrived, r.makespan_lower_bound) == (True, 2, 2, 2)
    assert r.episode_length == 2 and r.arrival_rate == 1.0


def test_summarize_needs_episodes():
    with pytest.raises(ValueError, match="no episodes"):
        summarize([])
