"""The fleet's LaCAM plan: of several seeds, the one robots execute fastest under the run's
hand-off rule (`sigma.fleet.planning.lacam_for_fleet`)."""

import numpy as np
import pytest

from robots.mecanum.params import RobotParams
from sigma.fleet import ActionDependencyGraph, Scenario
from sigma.fleet.planning import execution_bound, lacam_for_fleet
from sigma.planners import LaCAMPlanner

P = RobotParams.load()


def bound(plan, follow=True) -> float:
    return execution_bound(ActionDependencyGraph.from_paths(plan.paths), 0.3, P, follow)


def test_the_plan_of_the_lowest_execution_bound_is_taken():
    scenario = Scenario(map_size=24, robots=40, seed=1, planner="lacam", plan_candidates=5)
    inst = scenario.instance()
    said = []
    chosen = lacam_for_fleet(scenario, inst, said.append).plan
    bounds = [bound(LaCAMPlanner(seed=s, rotations=False).plan(inst, time_limit=10).plan)
              for s in range(5)]
    assert bound(chosen) == pytest.approx(min(bounds))
    assert bounds[0] > min(bounds)  # seed 0's is not the best here: the choice matters
    assert said == [f"lacam: the plan of the lowest execution bound of 5 ({min(bounds):.1f} s, "
                    f"seed 0's {bounds[0]:.1f} s)"]
    # Hand-offs rank by their own bound.
    cell = lacam_for_fleet(Scenario(map_size=24, robots=40, seed=1, planner="lacam",
                                    plan_candidates=5, handoff="cell"), inst, said.append).plan
    assert bound(cell, follow=False) == pytest.approx(min(
        bound(LaCAMPlanner(seed=s, rotations=False).plan(inst, time_limit=10).plan, False)
        for s in range(5)))


def test_one_candidate_is_lacams_seed_0_plan():
    scenario = Scenario(map_size=16, robots=12, seed=2, planner="lacam", plan_candidates=1)
    inst = scenario.instance()
    said = []
    plan = lacam_for_fleet(scenario, inst, said.append).plan
    assert np.array_equal(plan.paths,
                          LaCAMPlanner(seed=0, rotations=False).plan(inst, time_limit=10)
                          .plan.paths)
    assert said == []


@pytest.mark.parametrize("value", [0, -1, 1.5, True, 65])
def test_plan_candidates_must_be_a_small_positive_integer(value):
    with pytest.raises(ValueError, match="plan_candidates"):
        Scenario(plan_candidates=value)
