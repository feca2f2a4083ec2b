"""The robot's emergency stop, measured in MuJoCo (`robots.mecanum.braking`), and the two
figures params.yaml states from it, which the fleet's spacing rule counts on."""

from robots.mecanum.braking import hardest_braking, measure_stop
from robots.mecanum.params import RobotParams


def test_params_state_the_measured_emergency_stop():
    """`hardest_braking` is at least the largest measured deceleration (a leader brakes no
    harder than the rule assumes) and `emergency_braking` at most the smallest (a follower
    is sure of it), each within 30 % of the measurement (kept in step, not guessed)."""
    c = RobotParams.load().controller
    rows = hardest_braking(speeds=(0.4,))
    most = max(m.deceleration for m in rows)
    least = min(m.deceleration for m in rows)
    assert most <= c.hardest_braking <= 1.3 * most, rows
    assert 0.7 * least <= c.emergency_braking <= least, rows
    assert c.emergency_braking > 0.7 * c.max_linear_acceleration  # harder than planned


def test_a_stop_from_speed_is_short_and_measured_from_the_speed_reached():
    m = measure_stop("planar", "forward", 0.4)
    assert 0.35 < m.speed < 0.45
    assert 0 < m.distance < 0.02 and 0 < m.seconds < 0.2
