"""The public API: determinism, inputs, global coordinates, file round trip, perception options."""

import dataclasses
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from polaris_planner.scene import load_scenario, save_scenario, validate_scenario
from polaris_planner.worlds import WorldConfig, check_scenario, generate_scenario, generate_scenarios
from polaris_planner.worlds.config import PerceptionConfig
from polaris_planner.worlds.generator import GenerationError, attempt_scenario, scenario_token

from tests.worlds.conftest import SEEDS, generated, same_world, world_fingerprint

ROOT = Path(__file__).resolve().parents[2]


def _arrays(scenario):
    return {
        "timestamps": scenario.timestamps_us,
        "ego_pose": scenario.ego.pose,
        "ego_velocity": scenario.ego.velocity,
        "ego_acceleration": scenario.ego.acceleration,
        "tracks_pose": scenario.tracks.pose,
        "tracks_velocity": scenario.tracks.velocity,
        "tracks_valid": scenario.tracks.valid,
        "lights": scenario.traffic_lights.status,
        "lane0": scenario.map.lanes[0].centerline,
        "goal": scenario.mission_goal,
    }


def test_same_seed_gives_bit_identical_arrays():
    a = generated("starting_left_turn", SEEDS[0])
    b = generate_scenario("starting_left_turn", SEEDS[0])
    for name, array in _arrays(a).items():
        assert np.array_equal(array, _arrays(b)[name]), name
    assert a.route_roadblock_ids == b.route_roadblock_ids and a.metadata == b.metadata


def _digest(scenario) -> str:
    hasher = hashlib.sha256()
    for array in _arrays(scenario).values():
        hasher.update(np.ascontiguousarray(array).tobytes())
    return hasher.hexdigest()


def test_same_seed_gives_the_same_bits_in_another_process():
    code = (
        "import hashlib, numpy as np; from polaris_planner.worlds import generate_scenario; "
        "from tests.worlds.test_generator import _digest; "
        "print(_digest(generate_scenario('starting_right_turn', 0)))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "123"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True, cwd=ROOT)
    assert out.stdout.strip() == _digest(generated("starting_right_turn", SEEDS[0]))


def test_different_seeds_give_different_worlds():
    a, b = generated("following_lane_with_lead", SEEDS[0]), generated("following_lane_with_lead", SEEDS[1])
    assert not np.array_equal(a.ego.pose, b.ego.pose)
    assert a.metadata.token != b.metadata.token


def test_token_and_names_follow_type_and_seed():
    s = generated("behind_long_vehicle", SEEDS[0])
    assert s.metadata.token == scenario_token("behind_long_vehicle", SEEDS[0])
    assert int(s.metadata.token, 16) >= 0 and len(s.metadata.token) == 16
    assert str(SEEDS[0]) in s.metadata.log_name and s.metadata.map_name.startswith("polaris-worlds.")


def test_world_is_far_from_the_origin_and_rotated():
    a, b = generated("high_magnitude_speed", SEEDS[0]), generated("high_magnitude_speed", SEEDS[1])
    for s in (a, b):
        assert np.abs(s.ego.pose[:, :2]).min() > 4.0e4
    assert abs(a.ego.pose[0, 2] - b.ego.pose[0, 2]) > 1e-3


def test_generated_scenarios_validate_and_round_trip(tmp_path):
    s = generated("traversing_pickup_dropoff", SEEDS[0])
    validate_scenario(s)
    path = save_scenario(s, tmp_path / f"{s.metadata.token}.polaris.npz")
    back = load_scenario(path)
    assert np.array_equal(back.ego.pose, s.ego.pose) and back.metadata.scenario_type == s.metadata.scenario_type
    assert [l.id for l in back.map.lanes] == [l.id for l in s.map.lanes]


def test_bad_requests_name_the_problem():
    with pytest.raises(ValueError, match="unknown scenario type 'parking'"):
        generate_scenario("parking", 0)
    with pytest.raises(ValueError, match="seed"):
        generate_scenario("changing_lane", -3)
    with pytest.raises(ValueError, match="workers"):
        list(generate_scenarios(1, 0, workers=0))


def test_stream_cycles_through_the_requested_types():
    types = ["high_lateral_acceleration", "low_magnitude_speed"]
    stream = list(generate_scenarios(3, seed=5, types=types))
    assert [s.metadata.scenario_type for s in stream] == types + types[:1]
    assert len({s.metadata.token for s in stream}) == 3


def test_perception_imperfections_only_touch_the_logged_tracks():
    clean = generated("following_lane_with_lead", SEEDS[0])
    noisy_config = WorldConfig(
        perception=PerceptionConfig(position_noise=0.1, heading_noise=0.02, velocity_noise=0.2, dropout_rate=0.2, perception_range=60.0)
    )
    noisy = generate_scenario("following_lane_with_lead", SEEDS[0], noisy_config)
    assert np.array_equal(noisy.ego.pose, clean.ego.pose)  # the simulation itself is unchanged
    both = clean.tracks.valid & noisy.tracks.valid
    offset = np.linalg.norm(noisy.tracks.pose[..., :2] - clean.tracks.pose[..., :2], axis=-1)[both]
    assert 0.05 < offset.mean() < 0.3
    assert noisy.tracks.valid.sum() < clean.tracks.valid.sum()  # dropouts and the sensing range
    far = np.linalg.norm(clean.tracks.pose[..., :2] - clean.ego.pose[None, :, :2], axis=-1) > 70.0
    assert not (noisy.tracks.valid & far).any()
    assert check_scenario(noisy, noisy_config) == []


def test_configuration_is_frozen_and_max_attempts_bounds_the_search():
    config = WorldConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.max_attempts = 3
    # changing_lane seed 2 needs a second attempt (its first keeps its lane: tests/worlds/test_checks.py)
    with pytest.raises(GenerationError, match="in 1 attempts; last problems: .*never moves into a neighbouring lane"):
        generate_scenario("changing_lane", 2, dataclasses.replace(config, max_attempts=1))
    assert generate_scenario("changing_lane", 2, dataclasses.replace(config, max_attempts=2)).metadata.seed == 2


def test_lane_drop_on_a_road_whose_traced_length_carries_float_noise():
    # This seed's changing_lane world is a 720 m lane-drop road whose traced length came out a hair
    # above 720 m; it used to gain a tenth roadblock and fail ("lane counts must have one entry per roadblock").
    # The first attempt, unfiltered, builds with its nine roadblocks and passes every check.
    scenario = attempt_scenario("changing_lane", 1919402247, 0)
    assert len(scenario.map.roadblocks) == 9 and check_scenario(scenario) == []


def test_a_drivable_area_whose_outline_closes_on_a_rounding_error_saves(tmp_path):
    # This seed's drivable-area union left two vertices 1e-12 m apart at the ring's seam; in global
    # coordinates they became equal and the file format rejected the ring as closed.
    scenario = generate_scenario("changing_lane", 278103387)
    save_scenario(scenario, tmp_path / "s.polaris.npz")
    (before,), (after,) = scenario.map.drivable_areas, load_scenario(tmp_path / "s.polaris.npz").map.drivable_areas
    assert np.array_equal(after.polygon, before.polygon)  # saved exactly, still an open ring
    assert not np.array_equal(after.polygon[0], after.polygon[-1])


# Fingerprints of default worlds made by the generator before the ego's driving was shared with the
# any-state expert (worlds/expert.py) and before the realism properties existed (3659b2c); the
# benchmarks and tests rely on default seeds staying the same worlds. A refactor keeps them; a change
# meant to alter the worlds updates them and says so. Compared to float rounding (`same_world`), since
# numpy builds differ by an ulp.
REFERENCE_WORLDS = {
    ('changing_lane', 0): ('f3dc0c4937f6ef07', (4186553097.7786174, 24709.5537834228, 172663.07532582092, -647047.2494957908)),
    ('waiting_for_pedestrian_to_cross', 0): ('a1ec10ed5f471d7f', (2150869335.6934767, 100510.96506746457, 38231.76810951842, -71505.0663500068)),
    ('traversing_pickup_dropoff', 1): ('98866bdcd409a5d4', (2341963405.6428857, -381546.54045912105, 81688.11820491534, -193170.7712316558)),
    ('starting_left_turn', 0): ('d7028e65a66ac465', (6261740360.831135, -345846.1856219339, -702366.7332823987, -94378.28634103213)),
    ('stationary_in_traffic', 1000): ('79eb7ce4b739796b', (7909571242.766964, -11996.397043843237, 278966.7252280545, -85241.53350306374)),
    ('changing_lane', 1000): ('cc8b06bd258a1a13', (3549207225.6386876, 29523.047344747494, -108288.2431655707, 45308.33705589474)),
}


@pytest.mark.parametrize("scenario_type,seed", sorted(REFERENCE_WORLDS))
def test_generated_scenarios_are_the_reference_worlds(scenario_type, seed):
    assert same_world(generate_scenario(scenario_type, seed), REFERENCE_WORLDS[(scenario_type, seed)])


def test_the_fingerprint_sees_a_hundredth_of_a_millimetre():
    scenario = generated("changing_lane", 0)
    reference = world_fingerprint(scenario)
    moved = dataclasses.replace(scenario, ego=dataclasses.replace(scenario.ego, pose=scenario.ego.pose.copy()))
    moved.ego.pose[40, 1] += 1e-5
    assert same_world(scenario, reference) and not same_world(moved, reference)
