"""PolarisFeatureBuilder on hand-made devkit inputs and the real map adapter (a hand-made road as a
`PolarisMap`): frames, map, route, lights, cache form, collate."""

from __future__ import annotations

import gzip
import pickle

import numpy as np
import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from polaris_planner.contract import CONTRACT_VERSION, ContractError, MapElementType, TrafficLightState  # noqa: E402
from polaris_planner.features.config import FeatureConfig  # noqa: E402
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.polaris_feature_builder import (  # noqa: E402
    PolarisFeatureBuilder,
)
from polaris_planner.nuplan.planning.training.preprocessing.features.polaris_feature import PolarisFeature  # noqa: E402
from tests.nuplan.planning.handmade import Drive, initialization, red_light, road_map  # noqa: E402

FEATURES = FeatureConfig()


def _features(drive: Drive, last: int, builder=None, init=None, lights=None):
    builder = builder or PolarisFeatureBuilder(FEATURES)
    init = init or initialization(road_map())
    return builder.get_features_from_simulation(drive.planner_input(last, lights), init).sample()


def test_simulation_features_are_in_the_ego_frame():
    drive = Drive(speed=5.0)
    sample = _features(drive, last=30)
    assert sample.agent_valid.tolist() == [True, True]
    np.testing.assert_allclose(sample.agent_history_xy[0, -1], 0.0, atol=1e-5)
    np.testing.assert_allclose(sample.agent_history_xy[0, 0], [-10.0, 0.0], atol=1e-4)  # 2 s back at 5 m/s
    np.testing.assert_allclose(sample.agent_history_velocity[0, -1], [5.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(sample.agent_keypoint_xy[1], [15.0, 0.0], atol=1e-4)
    assert sample.agent_history_valid.all()
    assert not sample.target_valid.any()  # no futures at inference


def test_map_route_and_lights_reach_the_sample():
    sample = _features(Drive(start_x=80.0), last=21, lights=[red_light("c1")])
    types = set(sample.map_type[sample.map_valid].tolist())
    assert types == {int(MapElementType.LANE), int(MapElementType.LANE_CONNECTOR), int(MapElementType.CROSSWALK)}
    lanes = sample.map_valid & (sample.map_type != int(MapElementType.CROSSWALK))
    assert sample.map_on_route[lanes].all()
    connector = sample.map_type == int(MapElementType.LANE_CONNECTOR)
    assert (sample.map_traffic_light[connector] == int(TrafficLightState.RED)).all()
    assert (sample.map_traffic_light[~connector] == int(TrafficLightState.UNKNOWN)).all()
    assert not sample.map_has_speed_limit[connector].any()  # the connector has no limit
    np.testing.assert_allclose(sample.map_speed_limit[sample.map_type == int(MapElementType.LANE)], 15.0)


def test_broken_route_is_repaired_once_per_simulation():
    init = initialization(road_map(), route=("rb2", "unknown"))  # starts a block ahead, with an id the map lacks
    builder = PolarisFeatureBuilder(FEATURES)
    sample = _features(Drive(start_x=50.0), last=21, builder=builder, init=init)
    lanes = sample.map_valid & (sample.map_type != int(MapElementType.CROSSWALK))
    assert sample.map_on_route[lanes].all()  # rb1 and rbc were put in front of rb2
    assert builder._scene.route.roadblock_ids == ("rb1", "rbc", "rb2")
    assert builder._scene.route.dropped == ["unknown"]


def test_map_is_fetched_again_only_after_the_ego_moved():
    map_api = road_map()
    calls = []
    fetch = map_api.get_proximal_map_objects
    map_api.get_proximal_map_objects = lambda *args: calls.append(args) or fetch(*args)
    init = initialization(map_api)
    builder = PolarisFeatureBuilder(FEATURES)
    drive = Drive(speed=10.0)
    for last in range(21, 31):  # 10 steps at 10 m/s: 10 m, within the 20 m refresh distance
        _features(drive, last, builder=builder, init=init)
    assert len(calls) == 1
    _features(drive, 45, builder=builder, init=init)  # 24 m from where it was fetched
    assert len(calls) == 2
    _features(drive, 45, builder=builder, init=initialization(map_api))  # a new simulation starts afresh
    assert len(calls) == 3


def test_no_lanes_no_agents_and_nan_agents_do_not_fail():
    empty_map = initialization(road_map(with_lanes=False), route=())
    sample = _features(Drive(agents=()), last=21, init=empty_map)
    assert sample.agent_valid.tolist() == [True]
    assert set(sample.map_type[sample.map_valid].tolist()) <= {int(MapElementType.CROSSWALK)}
    nan_drive = Drive(agents=(("ghost", float("nan"), 0.0, 5.0), ("lead", 15.0, 0.0, 5.0)))
    sample = _features(nan_drive, last=21)
    assert sample.agent_valid.sum() == 2  # the NaN track is unobserved, the other one kept
    assert np.isfinite(sample.agent_history_xy).all()


def test_feature_round_trips_through_the_devkit_cache_form(tmp_path):
    feature = PolarisFeature.from_sample(_features(Drive(), last=25))
    path = tmp_path / "polaris.gz"
    with gzip.open(path, "wb") as handle:  # what the devkit's FeatureCachePickle does
        pickle.dump(feature.serialize(), handle)
    with gzip.open(path, "rb") as handle:
        loaded = PolarisFeature.deserialize(pickle.load(handle))
    for name, value in feature.sample().as_dict().items():
        np.testing.assert_array_equal(loaded.sample().as_dict()[name], value)
    stale = feature.serialize()
    stale["contract_version"] = CONTRACT_VERSION + 1
    with pytest.raises(ContractError, match="rebuild the feature cache"):
        PolarisFeature.deserialize(stale)


def test_features_collate_with_padding_and_unpack():
    one = PolarisFeature.from_sample(_features(Drive(agents=()), last=21)).to_feature_tensor()
    two = PolarisFeature.from_sample(_features(Drive(), last=21)).to_feature_tensor()
    batch = PolarisFeature.collate([one, two])
    assert batch.batched and batch.batch().batch_size == 2
    assert batch.batch().agent_valid.tolist() == [[True, False], [True, True]]
    unpacked = batch.unpack()
    assert len(unpacked) == 2 and not unpacked[0].batched
    assert batch.is_valid and one.is_valid


def test_builder_pickles_without_its_simulation_state():
    builder = PolarisFeatureBuilder(FEATURES)
    _features(Drive(), last=21, builder=builder)
    clone = pickle.loads(pickle.dumps(builder))
    assert clone._scene is None and clone.features == FEATURES


def test_scenario_features_and_targets_from_a_procedural_scenario(devkit_scenarios):
    from polaris_planner.nuplan.planning.training.preprocessing.target_builders.ego_future_target_builder import (
        EgoFutureTargetBuilder,
    )

    scenario = devkit_scenarios["starting_left_turn/0"]
    sample = PolarisFeatureBuilder(FEATURES).get_features_from_scenario(scenario).sample()
    assert sample.agent_history_valid[0].all()  # 2 s of ego history exist before every scenario start
    np.testing.assert_allclose(sample.agent_history_xy[0, -1], 0.0, atol=1e-4)
    assert sample.map_on_route[sample.map_valid].any()
    assert not sample.target_valid[0].any()  # the ego's future is the target builder's
    others = sample.agent_valid[1:]
    assert others.sum() >= 3  # the turn has cross traffic
    assert sample.target_valid[1:][others].any(axis=1).all()  # every other agent carries its future as targets
    trajectory = EgoFutureTargetBuilder().get_targets(scenario).data
    assert trajectory.shape == (80, 3) and np.isfinite(trajectory).all()
    expected = scenario.get_ego_future_trajectory(iteration=0, time_horizon=8.0, num_samples=80)
    last = list(expected)[-1].rear_axle
    start = scenario.initial_ego_state.rear_axle
    assert np.hypot(*trajectory[-1, :2]) == pytest.approx(np.hypot(last.x - start.x, last.y - start.y), abs=1e-3)


@pytest.mark.parametrize("key", ["starting_left_turn/0", "stopping_with_lead/0"])
def test_training_and_simulation_features_agree_at_the_first_iteration(devkit_scenarios, key):
    from nuplan.planning.simulation.controller.perfect_tracking import PerfectTrackingController
    from nuplan.planning.simulation.observation.tracks_observation import TracksObservation
    from nuplan.planning.simulation.simulation import Simulation
    from nuplan.planning.simulation.simulation_setup import SimulationSetup
    from nuplan.planning.simulation.simulation_time_controller.step_simulation_time_controller import (
        StepSimulationTimeController,
    )

    scenario = devkit_scenarios[key]
    builder = PolarisFeatureBuilder(FEATURES)
    setup = SimulationSetup(time_controller=StepSimulationTimeController(scenario),
                            observations=TracksObservation(scenario),
                            ego_controller=PerfectTrackingController(scenario), scenario=scenario)
    simulation = Simulation(setup, simulation_history_buffer_duration=2.0)
    init = simulation.initialize()
    planning = builder.get_features_from_simulation(simulation.get_planner_input(), init).sample().as_dict()
    training = builder.get_features_from_scenario(scenario).sample().as_dict()
    for name, value in training.items():
        if name.startswith("target") or name == "agent_scored":
            continue  # only the scenario side has futures
        np.testing.assert_allclose(planning[name].astype(float), value.astype(float), atol=1e-4, err_msg=name)
