"""The time grid: what every module imports instead of writing 0.1, 20 or 80 itself."""

import pytest

from polaris_planner.features.config import FeatureConfig
from polaris_planner.nuplan.planning.simulation.planner.plan_kinematics import ConversionConfig
from polaris_planner.time_sampling import (
    DT,
    FUTURE,
    FUTURE_STEPS,
    HISTORY,
    HISTORY_STEPS,
    SIMULATION,
    STEP_US,
    US_PER_S,
    TimeSampling,
)
from tests.nuplan.conftest import DEVKIT_REASON


def test_the_nuplan_grid():
    assert (DT, US_PER_S, STEP_US) == (0.1, 1_000_000, 100_000)
    assert (HISTORY.horizon_s, FUTURE.horizon_s, SIMULATION.horizon_s) == (2.0, 8.0, 15.0)
    assert TimeSampling(21, 0.05).step_us == 50_000


def test_defaults_elsewhere_are_the_grid():
    features = FeatureConfig()
    assert (features.history_steps, features.future_steps) == (HISTORY_STEPS, FUTURE_STEPS)
    assert ConversionConfig().step_s == DT


@pytest.mark.parametrize("steps, step_s", [(-1, 0.1), (10, 0.0), (10, -0.1)])
def test_bad_grids_are_refused(steps, step_s):
    with pytest.raises(ValueError, match="num_steps >= 0 and step_s > 0"):
        TimeSampling(steps, step_s)


def test_matches_the_devkit_trajectory_sampling():
    pytest.importorskip("nuplan", reason=DEVKIT_REASON)
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    devkit = TrajectorySampling(num_poses=FUTURE.num_steps, interval_length=FUTURE.step_s)
    assert devkit.time_horizon == FUTURE.horizon_s
    assert TrajectorySampling(time_horizon=FUTURE.horizon_s, interval_length=DT).num_poses == FUTURE_STEPS
