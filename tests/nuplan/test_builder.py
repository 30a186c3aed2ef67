"""PolarisScenarioBuilder: the devkit's scenario filter settings, both sources, picklability, map factory."""

from __future__ import annotations

import logging
import pickle

import pytest

from tests.nuplan.conftest import DEVKIT_REASON, SCENARIO_RECIPES, make_filter, tokens_of

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from nuplan.planning.utils.multithreading.worker_sequential import Sequential  # noqa: E402

from polaris_planner.nuplan.map.factory import PolarisMapFactory, map_key  # noqa: E402
from polaris_planner.nuplan.scenario_builder.builder import PolarisScenarioBuilder  # noqa: E402
from polaris_planner.worlds.generator import generate_scenarios, scenario_token  # noqa: E402

FOLLOW = "following_lane_with_lead"


@pytest.fixture(scope="module")
def builder(scenario_dir):
    return PolarisScenarioBuilder(path=scenario_dir)


def _build(builder, **settings):
    return builder.get_scenarios(make_filter(**settings), Sequential())


def test_all_files_are_served(builder, generated):
    assert tokens_of(_build(builder)) == sorted(s.metadata.token for s in generated)


def test_selection_by_type_token_log_and_map(builder, generated):
    assert {s.scenario_type for s in _build(builder, scenario_types=[FOLLOW])} == {FOLLOW}
    token = scenario_token("starting_left_turn", 0)
    assert tokens_of(_build(builder, scenario_tokens=[token])) == [token]
    log_name = generated[3].metadata.log_name
    assert tokens_of(_build(builder, scenario_tokens=[[log_name, generated[3].metadata.token]])) == [generated[3].metadata.token]
    assert [s.log_name for s in _build(builder, log_names=[log_name])] == [log_name]
    map_name, token = generated[2].metadata.map_name, generated[2].metadata.token
    (selected,) = _build(builder, map_names=[map_name])
    assert (selected.map_name, selected.map_api.map_name) == (map_name, map_key(map_name, token))


def test_counts_per_type_and_in_total(builder):
    per_type = _build(builder, num_scenarios_per_type=1)
    assert len(per_type) == len({t for t, _ in SCENARIO_RECIPES})
    assert len(_build(builder, limit_total_scenarios=2)) == 2
    assert len(_build(builder, limit_total_scenarios=0.5)) == 2


def test_timestamp_spacing_applies_within_each_log(builder):
    # every log holds one scenario, so spacing removes nothing (across logs it would keep one per type)
    assert len(_build(builder, timestamp_threshold_s=15)) == len(SCENARIO_RECIPES)


def test_ego_displacement_filter_reads_the_logs(builder):
    moving = _build(builder, ego_displacement_minimum_m=5.0)
    assert FOLLOW in {s.scenario_type for s in moving}
    assert _build(builder, ego_displacement_minimum_m=1e6) == []


def test_expanded_scenarios_have_one_iteration(builder):
    assert {s.get_number_of_iterations() for s in _build(builder, expand_scenarios=True)} == {1}


def test_token_sets_are_refused(builder, tmp_path):
    with pytest.raises(ValueError, match="lidar_pc tokens"):
        _build(builder, token_set_path=tmp_path / "tokens.json", fraction_in_token_set_threshold=0.5)


def test_an_empty_selection_says_why(builder, caplog):
    with caplog.at_level(logging.WARNING):
        assert _build(builder, map_names=["us-nv-las-vegas-strip"]) == []
    assert "map_names" in caplog.text


def test_generated_source_matches_the_generator_stream():
    types = [FOLLOW, "stopping_with_lead"]
    builder = PolarisScenarioBuilder(seed=3, generate_per_type=1, generate_types=types)
    built = builder.get_scenarios(make_filter(), Sequential())
    expected = [s.metadata.token for s in generate_scenarios(num=2, seed=3, types=types)]
    assert tokens_of(built) == sorted(expected)
    only = builder.get_scenarios(make_filter(scenario_types=["stopping_with_lead"]), Sequential())
    assert [s.scenario_type for s in only] == ["stopping_with_lead"]


def test_builder_and_scenarios_pickle(builder):
    copy = pickle.loads(pickle.dumps(builder))
    scenarios = _build(copy, scenario_types=[FOLLOW])
    assert len(scenarios) == 2
    restored = pickle.loads(pickle.dumps(scenarios))
    assert tokens_of(restored) == tokens_of(scenarios)


def test_map_factory_resolves_names_from_the_folder(scenario_dir, generated):
    factory = PolarisScenarioBuilder(path=scenario_dir).get_map_factory()
    name, token = generated[1].metadata.map_name, generated[1].metadata.token
    assert factory.build_map_from_name(map_key(name, token)).map_name == map_key(name, token)
    assert factory.build_map_from_name(name).map_name == map_key(name, token)  # a name only one scenario uses
    with pytest.raises(ValueError, match="scenario_builder.path"):
        PolarisMapFactory().build_map_from_name("no-such-map")


def test_bad_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match="generate_per_type"):
        PolarisScenarioBuilder(generate_per_type=0)
    with pytest.raises(ValueError, match="generate_types"):
        PolarisScenarioBuilder(generate_types=["flying"]).get_scenarios(make_filter(), Sequential())
    with pytest.raises(NotADirectoryError):
        PolarisScenarioBuilder(path=tmp_path / "missing").get_scenarios(make_filter(), Sequential())


def test_route_presence_and_speed_edge_filters_run_on_synthetic_maps(builder):
    assert len(_build(builder, ego_route_radius=30.0)) == len(SCENARIO_RECIPES)
    stopping = _build(builder, ego_stop_speed_threshold=0.5, speed_noise_tolerance=0.1)
    assert "stopping_with_lead" in {s.scenario_type for s in stopping}
