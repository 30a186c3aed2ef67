"""The benchmark floor: constant braking along the current heading, the trajectory conversion's safe stop."""

from types import SimpleNamespace

import numpy as np
import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from polaris_planner.nuplan.braking_planner import BrakingPlanner  # noqa: E402
from tests.nuplan.planning.handmade import START_US, ego_state  # noqa: E402


def _plan(planner: BrakingPlanner, speed: float, heading: float = 0.0):
    current = ego_state(100.0, -20.0, heading=heading, speed=speed)
    history = SimpleNamespace(current_state=(current, None))
    return current, planner.compute_planner_trajectory(SimpleNamespace(history=history)).get_sampled_trajectory()


def test_brakes_to_a_stop_straight_ahead():
    current, states = _plan(BrakingPlanner(), speed=10.0, heading=np.pi / 2)
    assert len(states) == 81 and states[0] is current  # 8 s at 0.1 s, the current state first
    assert states[-1].time_us == START_US + 8_000_000
    xy = np.array([[s.rear_axle.x, s.rear_axle.y] for s in states])
    np.testing.assert_allclose(xy[:, 0], 100.0, atol=1e-9)
    np.testing.assert_allclose(xy[-1, 1], -20.0 + 10.0**2 / (2 * 3.0), atol=1e-9)  # v^2 / 2a = 16.7 m
    np.testing.assert_allclose(xy[10, 1], -20.0 + 10.0 * 1.0 - 0.5 * 3.0 * 1.0, atol=1e-9)  # after 1 s
    speed = np.array([s.dynamic_car_state.rear_axle_velocity_2d.x for s in states])
    np.testing.assert_allclose(speed[1:30], 10.0 - 3.0 * 0.1 * np.arange(1, 30), atol=1e-9)
    np.testing.assert_allclose(speed[40:], 0.0, atol=1e-12)


def test_settings_change_the_profile():
    _, states = _plan(BrakingPlanner(deceleration=5.0, horizon_s=4.0, step_s=0.2), speed=10.0)
    assert len(states) == 21 and states[-1].time_us == START_US + 4_000_000
    assert states[-1].rear_axle.x == pytest.approx(100.0 + 10.0**2 / (2 * 5.0))


@pytest.mark.parametrize("bad", [dict(deceleration=0.0), dict(horizon_s=-1.0), dict(step_s=0.0)])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError, match="must be positive"):
        BrakingPlanner(**bad)
