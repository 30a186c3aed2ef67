"""Our Hydra groups compose inside the devkit's simulation config: builder and benchmark filters."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from hydra.utils import instantiate  # noqa: E402
from nuplan.planning.script.builders.scenario_filter_builder import build_scenario_filter  # noqa: E402

from polaris_planner.nuplan.scenario_builder.builder import PolarisScenarioBuilder  # noqa: E402
from tests.nuplan.conftest import compose_simulation  # noqa: E402

BENCHMARKS = Path(__file__).resolve().parents[3] / "shared" / "benchmarks"
EXPECTED_TOKENS = {"test14_hard": 272, "test14_random": 0, "test14_random_frozen": 249, "val14": 1118}


@pytest.mark.parametrize("name", sorted(EXPECTED_TOKENS))
def test_benchmark_filters_compose_inside_a_synthetic_simulation(name, tmp_path):
    cfg = compose_simulation(f"scenario_filter={name}", "scenario_builder=polaris_synthetic", f"scenario_builder.path={tmp_path}")
    scenario_filter = build_scenario_filter(cfg.scenario_filter)  # also checks every token is 16 hex digits
    tokens = scenario_filter.scenario_tokens or []
    assert len(tokens) == len(set(tokens)) == EXPECTED_TOKENS[name]
    assert len(scenario_filter.scenario_types) == 14
    assert scenario_filter.timestamp_threshold_s == 15 and scenario_filter.remove_invalid_goals
    if name == "test14_random":
        assert scenario_filter.num_scenarios_per_type == 20
    if name == "val14":
        assert scenario_filter.num_scenarios_per_type == 100
        assert scenario_filter.log_names == list(cfg.splitter.log_splits.val) and scenario_filter.log_names
    builder = instantiate(cfg.scenario_builder)
    assert isinstance(builder, PolarisScenarioBuilder)
    assert instantiate(cfg.scenario_builder.vehicle_parameters).wheel_base == pytest.approx(3.089)


@pytest.mark.parametrize("name", sorted(EXPECTED_TOKENS))
def test_benchmark_filters_match_their_published_definitions(name, tmp_path):
    source = BENCHMARKS / f"{name}.json"  # the published definition each yaml was copied from
    if not source.is_file():
        pytest.skip(f"{source} not found (../shared/benchmarks is absent: the shared data is not beside the repo)")
    cfg = compose_simulation(f"scenario_filter={name}", "scenario_builder=polaris_synthetic", f"scenario_builder.path={tmp_path}")
    scenario_filter = build_scenario_filter(cfg.scenario_filter)
    definition = json.loads(source.read_text())
    assert (scenario_filter.scenario_tokens or []) == definition["scenario_tokens"]
    assert scenario_filter.scenario_types == definition["scenario_types"]
