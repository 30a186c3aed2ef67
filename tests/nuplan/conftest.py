"""Shared fixtures of the devkit tests: a few generated scenarios, as files and as devkit objects.

Generation takes about a second per scenario, so everything is session-scoped and small.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import pytest

DEVKIT_REASON = "nuplan-devkit is not installed (see docs/nuplan.md); the devkit adapter tests need it"

# (type, seed): two of one type (per-type filters), a road, intersections with lights.
SCENARIO_RECIPES = (
    ("following_lane_with_lead", 0),
    ("following_lane_with_lead", 1),
    ("starting_left_turn", 0),
    ("stopping_with_lead", 0),
)


@pytest.fixture(scope="session")
def generated():
    """The recipes' scenarios in the project schema, generated once."""
    pytest.importorskip("nuplan", reason=DEVKIT_REASON)
    from polaris_planner.worlds import generate_scenario

    return [generate_scenario(scenario_type, seed) for scenario_type, seed in SCENARIO_RECIPES]


@pytest.fixture(scope="session")
def scenario_dir(generated, tmp_path_factory) -> Path:
    """The generated scenarios written as scenario files."""
    from polaris_planner.scene import save_scenario

    folder = tmp_path_factory.mktemp("scenarios")
    for scenario in generated:
        save_scenario(scenario, folder / f"{scenario.metadata.token}.polaris.npz")
    return folder


@pytest.fixture(scope="session")
def devkit_scenarios(scenario_dir) -> Dict[str, "object"]:
    """PolarisScenario objects by scenario type + seed index ('following_lane_with_lead/0', ...)."""
    from nuplan.planning.utils.multithreading.worker_sequential import Sequential

    from polaris_planner.nuplan.scenario_builder.builder import PolarisScenarioBuilder

    scenarios = PolarisScenarioBuilder(path=scenario_dir).get_scenarios(make_filter(), Sequential())
    by_token = {scenario.token: scenario for scenario in scenarios}
    result = {}
    from polaris_planner.worlds.generator import scenario_token

    for scenario_type, seed in SCENARIO_RECIPES:
        result[f"{scenario_type}/{seed}"] = by_token[scenario_token(scenario_type, seed)]
    return result


def make_filter(**settings):
    """A devkit ScenarioFilter that selects everything unless told otherwise."""
    from nuplan.planning.scenario_builder.scenario_filter import ScenarioFilter

    fields = dict(
        scenario_types=None,
        scenario_tokens=None,
        log_names=None,
        map_names=None,
        num_scenarios_per_type=None,
        limit_total_scenarios=None,
        timestamp_threshold_s=None,
        ego_displacement_minimum_m=None,
        expand_scenarios=False,
        remove_invalid_goals=True,
        shuffle=False,
    )
    fields.update(settings)
    return ScenarioFilter(**fields)


def compose_simulation(*overrides: str):
    """The devkit's default_simulation composed with our search path, as nuplan_run_simulation does."""
    import nuplan.planning.script as devkit_script
    from hydra import compose, initialize_config_dir

    from polaris_planner.nuplan.script.launcher import SIMULATION, build_overrides

    config_dir = Path(devkit_script.__file__).parent / "config" / "simulation"
    args = build_overrides(["+simulation=closed_loop_nonreactive_agents", "planner=log_future_planner", *overrides], SIMULATION, False)
    with initialize_config_dir(config_dir=str(config_dir), version_base=None):
        return compose(config_name="default_simulation", overrides=args)


def run_nonreactive_simulation(group: Path, scenario_dir: Path, tokens: List[str], experiment: str, *overrides: str) -> Path:
    """One NR-CLS run of the devkit's run_simulation on the given scenario files, with the metric file
    and aggregator callbacks, the launcher's environment defaults and `group` as the experiment root;
    returns the run's output folder."""
    from nuplan.planning.script.run_simulation import run_simulation

    from polaris_planner.nuplan.script.launcher import environment_defaults

    quoted = ",".join(f"'{token}'" for token in tokens)
    cfg = compose_simulation(
        *overrides,
        "scenario_builder=polaris_synthetic",
        f"scenario_builder.path={scenario_dir}",
        "scenario_filter=all_scenarios",
        f"scenario_filter.scenario_tokens=[{quoted}]",
        "worker=sequential",
        "exit_on_failure=true",
        f"group={group}",
        f"experiment_name={experiment}",
        "experiment_uid=run",
        "main_callback=[metric_file_callback,metric_aggregator_callback]",
    )
    with pytest.MonkeyPatch.context() as patch:
        for key, value in environment_defaults().items():
            patch.setenv(key, value)
        patch.setenv("NUPLAN_EXP_ROOT", str(group))
        run_simulation(cfg)
    return Path(cfg.output_dir)


def tokens_of(scenarios: List) -> List[str]:
    return sorted(scenario.token for scenario in scenarios)
