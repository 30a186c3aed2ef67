"""The feature extraction on procedurally generated scenarios."""

import numpy as np
import pytest

from polaris_planner.contract import FIELDS, MapElementType
from polaris_planner.features import FeatureConfig, build_sample, snapshot_from_scenario
from polaris_planner.geometry.polar import from_local_frame, wrap_angle
from polaris_planner.worlds import generator
from tests.features.scenes import transform_scenario


MAX_TYPES = 4  # a few types keep this test quick; every type goes through the same code path


@pytest.fixture(scope="module", params=generator.supported_types()[:MAX_TYPES])
def scenario(request):
    return generator.generate_scenario(request.param, seed=11)


def test_generated_scenarios_give_valid_frame_invariant_samples(scenario):
    moved = transform_scenario(scenario, -2.5e5, 1.5e5, -1.3)
    first, last = scenario.simulation_range
    config = FeatureConfig()
    for step in np.linspace(first, last, 4).astype(int):
        snapshot = snapshot_from_scenario(scenario, int(step))
        sample = build_sample(snapshot, config)
        dims = sample.dims()
        assert dims["A"] <= 1 + config.max_agents and dims["M"] <= config.max_map_elements
        assert sample.map_valid.any() and sample.map_on_route.any()
        lanes = sample.map_type != MapElementType.CROSSWALK
        assert (sample.map_speed_limit[lanes & sample.map_has_speed_limit] > 0).all()
        ego_future = from_local_frame(sample.target_xy[0].astype(np.float64), snapshot.ego.pose[-1])
        np.testing.assert_allclose(ego_future, scenario.ego.pose[step + 1:step + 81, :2], atol=2e-4)
        other = build_sample(snapshot_from_scenario(moved, int(step)), config)
        for name, spec in FIELDS.items():
            a, b = getattr(sample, name), getattr(other, name)
            if spec.dtype.kind != "f":
                np.testing.assert_array_equal(a, b, err_msg=name)
            elif "heading" in name:
                np.testing.assert_allclose(wrap_angle(a.astype(np.float64) - b), 0.0, atol=2e-6, err_msg=name)
            else:
                np.testing.assert_allclose(a, b, rtol=1e-6, atol=2e-5, err_msg=name)
