import numpy as np
import pytest

from sigma.grid import Instance
from sigma.planners import Plan, PlanViolation, validate_plan

GRID = np.array([[0, 0, 0],
                 [0, 1, 0],
                 [0, 0, 0]], dtype=np.uint8)
INST = Instance(GRID, [(0, 0), (2, 2)], [(0, 2), (2, 0)])


def plan(*steps):
    return Plan(np.array(steps))


def test_a_valid_plan_passes_and_reports_its_costs():
    p = plan([(0, 0), (2, 2)], [(0, 1), (2, 1)], [(0, 2), (2, 0)], [(0, 2), (2, 0)])
    validate_plan(INST, p)
    assert p.makespan == 3 and p.arrival_times().tolist() == [2, 2] and p.sum_of_costs == 4
    assert p.actions().tolist() == [[4, 3], [4, 3], [0, 0]]


def test_following_into_a_cell_being_left_is_allowed():
    inst = Instance(np.zeros((1, 3), dtype=np.uint8), [(0, 0), (0, 1)], [(0, 1), (0, 2)])
    validate_plan(inst, plan([(0, 0), (0, 1)], [(0, 1), (0, 2)]))


@pytest.mark.parametrize(
    ("steps", "kind", "step", "agents"),
    [
        ([[(0, 1), (2, 2)]], "not at start", 0, (0,)),
        ([[(0, 0), (2, 2)], [(0, 2), (2, 1)]], "illegal move", 1, (0,)),
        ([[(0, 0), (2, 2)], [(1, 0), (1, 2)], [(1, 1), (0, 2)]], "obstacle entry", 2, (0,)),
        ([[(0, 0), (2, 2)], [(0, 1), (2, 1)], [(0, 1), (2, 0)]], "not at goal", 2, (0,)),
    ],
)
def test_violations_are_reported_with_kind_step_and_agents(steps, kind, step, agents):
    with pytest.raises(PlanViolation) as err:
        validate_plan(INST, Plan(np.array(steps)))
    assert (err.value.kind, err.value.step, err.value.agents) == (kind, step, agents)


def test_vertex_conflicts_and_swaps_are_caught():
    inst = Instance(np.zeros((1, 4), dtype=np.uint8), [(0, 0), (0, 2), (0, 3)],
                    [(0, 2), (0, 0), (0, 1)])
    with pytest.raises(PlanViolation, match=r"vertex conflict at step 1: agents 0, 1 at \(0, 1\)"):
        validate_plan(inst, plan([(0, 0), (0, 2), (0, 3)], [(0, 1), (0, 1), (0, 3)]))
    with pytest.raises(PlanViolation, match=r"swap at step 2: agents 0, 1"):
        validate_plan(inst, plan([(0, 0), (0, 2), (0, 3)], [(0, 1), (0, 2), (0, 3)],
                                 [(0, 2), (0, 1), (0, 3)]))


def test_plan_shape_is_checked():
    with pytest.raises(ValueError, match=r"\(T\+1, n, 2\)"):
        Plan(np.zeros((3, 2)))
    with pytest.raises(PlanViolation, match="wrong agent count"):
        validate_plan(INST, Plan(np.zeros((1, 3, 2), dtype=int)))
