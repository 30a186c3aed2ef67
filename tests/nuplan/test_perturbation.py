"""Perturbed starts: seeded, within their bounds, on the drivable area, only at the initial state."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from tests.nuplan.conftest import DEVKIT_REASON, make_filter

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from nuplan.common.maps.maps_datatypes import SemanticMapLayer  # noqa: E402
from nuplan.planning.utils.multithreading.worker_sequential import Sequential  # noqa: E402

from polaris_planner.nuplan.scenario_builder.builder import PolarisScenarioBuilder  # noqa: E402
from polaris_planner.nuplan.scenario_builder.perturbation import PerturbedStartScenario, StartPerturbation  # noqa: E402

BOUNDS = dict(lateral=1.5, heading=0.2, speed=0.3, seed=3)


def test_draws_are_seeded_per_token_and_within_bounds():
    perturbation = StartPerturbation(**BOUNDS)
    draws = np.array([perturbation.draw(f"{k:016x}") for k in range(200)])
    assert draws.tolist() == [list(perturbation.draw(f"{k:016x}")) for k in range(200)]
    assert np.abs(draws[:, 0]).max() <= 1.5 and np.abs(draws[:, 0]).max() > 1.3
    assert np.abs(draws[:, 1]).max() <= 0.2 and np.abs(draws[:, 1]).max() > 0.17
    assert 0.7 <= draws[:, 2].min() < 0.75 and 1.25 < draws[:, 2].max() <= 1.3
    other = StartPerturbation(**{**BOUNDS, "seed": 4})
    assert other.draw("0" * 16) != perturbation.draw("0" * 16)


def test_bad_bounds_are_refused():
    with pytest.raises(ValueError):
        StartPerturbation(lateral=-1.0)
    with pytest.raises(ValueError):
        StartPerturbation(speed=1.5)


def test_the_builder_starts_scenarios_off_the_log(scenario_dir):
    scenarios = PolarisScenarioBuilder(path=scenario_dir, start_perturbation=BOUNDS).get_scenarios(make_filter(), Sequential())
    assert scenarios and all(isinstance(s, PerturbedStartScenario) for s in scenarios)
    moved = 0
    for scenario in scenarios:
        logged, start = scenario.get_ego_state_at_iteration(0), scenario.initial_ego_state
        lateral, turn, factor = scenario.perturbation.draw(scenario.token)
        dx, dy = start.rear_axle.x - logged.rear_axle.x, start.rear_axle.y - logged.rear_axle.y
        heading = logged.rear_axle.heading
        assert abs(dx * math.cos(heading) + dy * math.sin(heading)) < 1e-9  # sideways only
        side = -dx * math.sin(heading) + dy * math.cos(heading)
        assert min(abs(side - c) for c in (lateral, -lateral, lateral / 2, -lateral / 2, 0.0)) < 1e-9
        moved += abs(side) > 0.1
        assert start.rear_axle.heading == pytest.approx(heading + turn)
        assert start.dynamic_car_state.rear_axle_velocity_2d.x == pytest.approx(logged.dynamic_car_state.rear_axle_velocity_2d.x * factor)
        for corner in start.car_footprint.all_corners():  # the perturbed box stays on the drivable area
            assert scenario.map_api.is_in_layer(corner, SemanticMapLayer.DRIVABLE_AREA)
        # the log, and so the metrics' expert trajectory, is untouched
        assert next(scenario.get_expert_ego_trajectory()).rear_axle == logged.rear_axle
        copy = pickle.loads(pickle.dumps(scenario))
        assert copy.initial_ego_state.rear_axle == start.rear_axle
    assert moved >= 2


def test_without_the_option_scenarios_start_on_the_log(scenario_dir):
    (scenario, *_) = PolarisScenarioBuilder(path=scenario_dir).get_scenarios(make_filter(), Sequential())
    assert not isinstance(scenario, PerturbedStartScenario)
    assert scenario.initial_ego_state.rear_axle == scenario.get_ego_state_at_iteration(0).rear_axle
