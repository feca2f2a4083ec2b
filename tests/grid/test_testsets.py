"""The shipped test sets: complete, valid, and exactly what the generator makes from the seed."""

import numpy as np
import pytest

from sigma.grid import obstacle_density
from sigma.grid.formats import read_testset
from sigma.grid.testsets import (
    AGENT_COUNTS,
    INSTANCES_PER_SETTING,
    SEED,
    SIZES,
    Setting,
    generate,
    load_testset,
    settings,
    shipped_path,
)


@pytest.mark.parametrize("setting", settings(), ids=lambda s: s.filename)
def test_every_setting_of_the_protocol_is_shipped(setting):
    instances, header = read_testset(setting.path)
    assert len(instances) == INSTANCES_PER_SETTING == 200
    assert header["seed"] == SEED and header["size"] == setting.size
    assert all(i.shape == (setting.size, setting.size) for i in instances)
    assert all(i.n_agents == setting.n_agents for i in instances)


def test_protocol_covers_the_papers_table():
    assert SIZES == (20, 40, 60) and AGENT_COUNTS == (4, 8, 16, 32, 64, 128)


def test_40x40_test_maps_have_the_papers_obstacle_density():
    densities = [obstacle_density(i.map) for i in load_testset(40, 64)]
    assert 0.20 <= min(densities) and max(densities) <= 0.30


def test_shipped_files_are_what_the_generator_makes():
    setting = Setting(20, 8)
    stored = load_testset(20, 8)
    fresh = list(generate(setting))
    for a, b in zip(stored, fresh, strict=True):
        assert np.array_equal(a.map, b.map)
        assert np.array_equal(a.starts, b.starts) and np.array_equal(a.goals, b.goals)


def test_missing_setting_lists_what_is_there():
    with pytest.raises(FileNotFoundError, match="have: room-"):
        shipped_path(33, 4)
