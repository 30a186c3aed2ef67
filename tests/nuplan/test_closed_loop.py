"""The devkit's own closed-loop simulation and metric engine on synthetic scenarios, and nuBoard on the run.

Faithfulness check: replaying the expert log must score NR-CLS >= 0.95 (the expert is feasible for the
devkit's controller and the builder serves what the metrics read), and a planner that brakes to a
stop must score clearly lower (the scores separate planners).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

import pandas as pd  # noqa: E402  (a devkit dependency)

from tests.nuplan.conftest import run_nonreactive_simulation  # noqa: E402

EXPERT_MIN_SCORE = 0.95
MIN_SEPARATION = 0.3
SCENARIOS = ("following_lane_with_lead/0", "starting_left_turn/0")


@pytest.fixture(scope="module")
def run_dir(devkit_scenarios, scenario_dir, tmp_path_factory) -> Path:
    """One NR-CLS run of the log-replay and braking planners on two scenarios."""
    group = tmp_path_factory.mktemp("closed_loop")
    tokens = [devkit_scenarios[key].token for key in SCENARIOS]
    return run_nonreactive_simulation(
        group, scenario_dir, tokens, "closed_loop_test",
        "+planner.braking_planner._target_=polaris_planner.nuplan.braking_planner.BrakingPlanner",
    )


def _final_scores(run_dir: Path) -> dict:
    (table,) = (run_dir / "aggregator_metric").glob("closed_loop_nonreactive_agents_weighted_average*.parquet")
    frame = pd.read_parquet(table)
    finals = frame[frame["scenario"] == "final_score"]
    return dict(zip(finals["planner_name"], finals["score"]))


def test_every_simulation_succeeds(run_dir):
    report = pd.read_parquet(run_dir / "runner_report.parquet")
    assert len(report) == 2 * len(SCENARIOS)
    assert report["succeeded"].all(), report["error_message"].tolist()


def test_log_replay_is_feasible_and_braking_scores_clearly_lower(run_dir):
    scores = _final_scores(run_dir)
    assert scores["LogFuturePlanner"] >= EXPERT_MIN_SCORE
    assert scores["BrakingPlanner"] <= scores["LogFuturePlanner"] - MIN_SEPARATION


def test_nuboard_main_page_and_scenario_view_build_headless(run_dir, scenario_dir):
    from bokeh.document import Document
    from nuplan.common.actor_state.vehicle_parameters import get_pacifica_parameters
    from nuplan.planning.nuboard.base.data_class import NuBoardFile
    from nuplan.planning.nuboard.base.experiment_file_data import ExperimentFileData
    from nuplan.planning.nuboard.nuboard import NuBoard
    from nuplan.planning.nuboard.tabs.scenario_tab import ScenarioTab

    from polaris_planner.nuplan.scenario_builder.builder import PolarisScenarioBuilder

    (nuboard_file,) = run_dir.glob(f"*{NuBoardFile.extension()}")
    builder = PolarisScenarioBuilder(path=scenario_dir)
    board = NuBoard(
        nuboard_paths=[str(nuboard_file)], scenario_builder=builder, vehicle_parameters=get_pacifica_parameters()
    )
    page = Document()
    board.main_page(page)
    assert len(page.roots) > 20

    data = ExperimentFileData(file_paths=[NuBoardFile.load_nuboard_file(nuboard_file)])
    tab = ScenarioTab(  # with a pathless builder, as nuplan_run_nuboard configures it by default
        experiment_file_data=data,
        scenario_builder=PolarisScenarioBuilder(),
        doc=Document(),
        vehicle_parameters=get_pacifica_parameters(),
        async_rendering=False,
    )
    tab.file_paths_on_change(experiment_file_data=data, experiment_file_active_index=[0])
    tab._scalar_scenario_type_select.value = tab._scalar_scenario_type_select.options[1]
    tab._scalar_log_name_select.value = tab._scalar_log_name_select.options[1]
    tab._scalar_scenario_name_select.value = tab._scalar_scenario_name_select.options[1]
    tab._scenario_modal_query_button_on_click()
    assert len(tab.simulation_tile_layout.children) == 1
    drawn_maps = tab.simulation_tile._maps  # built through our map factory, by name
    assert len(drawn_maps) == 1 and next(iter(drawn_maps)).startswith("polaris-worlds.")
