"""Final scores over the same scenarios for every planner, against the devkit's own aggregator.

The issue's case: IDM failed 3 of 15 simulations and the devkit scored it 0.571 over the 12 left;
counting the failures as 0 gives 0.457. Tables come from the devkit's WeightedAverageMetricAggregator.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Sequence

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

import pandas as pd  # noqa: E402  (a devkit dependency)
from nuplan.planning.metrics.aggregator.weighted_average_metric_aggregator import (  # noqa: E402
    WeightedAverageMetricAggregator,
)
from nuplan.planning.metrics.metric_dataframe import MetricStatisticsDataFrame  # noqa: E402

from polaris_planner.nuplan.planning.metrics.run_scores import score_run  # noqa: E402
from polaris_planner.nuplan.planning.simulation.main_callback.failed_simulation_callback import (  # noqa: E402
    zero_score_rows,
)

TYPES = ("following_lane_with_lead", "starting_left_turn", "on_intersection")
SCENARIOS = [(f"s{index:02d}", TYPES[index % 3]) for index in range(15)]


def _idm_failures() -> List[str]:
    return [name for name, scenario_type in SCENARIOS if scenario_type == "on_intersection"][:3]


def _metric_rows(planner: str, scenarios: Sequence[tuple], progress: float) -> List[Dict]:
    """Metric-engine rows: the multiplying collision metric passes, progress scores `progress`."""
    rows = []
    for name, scenario_type in scenarios:
        for metric, score in (("no_ego_at_fault_collisions", 1.0), ("ego_progress_along_expert_route", progress)):
            rows.append(
                dict(
                    log_name=f"log.{name}", scenario_name=name, scenario_type=scenario_type, planner_name=planner,
                    metric_computator=metric, metric_statistics_name=metric, metric_score=score,
                    metric_score_unit="float", metric_category="Planning",
                    **{f"{metric}_stat_type": "VALUE", f"{metric}_stat_unit": "ratio", f"{metric}_stat_value": score},
                    time_series_unit=None, time_series_timestamps=None, time_series_values=None,
                    time_series_selected_frames=None,
                )
            )
    return rows


def _aggregate(rows: List[Dict], folder: Path) -> pd.DataFrame:
    """The devkit's weighted-average table of `rows`, as its MetricAggregatorCallback would write it."""
    frame = pd.DataFrame(rows)
    metric_dataframes = {
        name: MetricStatisticsDataFrame(name, group.reset_index(drop=True))
        for name, group in frame.groupby("metric_statistics_name")
    }
    aggregator = WeightedAverageMetricAggregator(
        name="closed_loop_nonreactive_agents_weighted_average",
        metric_weights={"default": 1.0},
        file_name="table",
        aggregator_save_path=folder,
        multiple_metrics=["no_ego_at_fault_collisions"],
    )
    aggregator(metric_dataframes)
    return aggregator.aggregated_metric_dataframe


def _runner_report(failures: Sequence[str]) -> pd.DataFrame:
    return pd.DataFrame(
        [
            dict(
                scenario_name=name, planner_name=planner, log_name=f"log.{name}",
                succeeded=not (planner == "IDM" and name in failures),
            )
            for name, _ in SCENARIOS
            for planner in ("IDM", "PDM")
        ]
    )


def _issue_rows() -> List[Dict]:
    survived = [scenario for scenario in SCENARIOS if scenario[0] not in _idm_failures()]
    return _metric_rows("IDM", survived, 0.571) + _metric_rows("PDM", SCENARIOS, 0.8)


def test_a_failed_simulation_counts_zero_beside_the_devkits_number(tmp_path):
    scores = score_run(_aggregate(_issue_rows(), tmp_path), _runner_report(_idm_failures()))
    idm, pdm = scores["IDM"], scores["PDM"]
    assert idm.devkit_score == pytest.approx(0.571)  # the devkit averages the 12 it has rows for
    assert idm.score == pytest.approx(0.571 * 12 / 15) and round(idm.score, 3) == 0.457
    assert idm.succeeded_mean == pytest.approx(0.571)
    assert (idm.scenarios, idm.failed, idm.devkit_differs) == (15, 3, True)
    assert pdm.score == pytest.approx(0.8) and pdm.devkit_score == pytest.approx(0.8)
    assert (pdm.scenarios, pdm.failed, pdm.devkit_differs) == (15, 0, False)


def test_zero_score_rows_make_the_devkits_number_agree(tmp_path):
    rows = _issue_rows()
    for name in _idm_failures():  # what FailedSimulationCallback writes, from PDM's rows of the scenario
        rows += zero_score_rows([row for row in rows if row["scenario_name"] == name], "IDM", f"log.{name}")
    aggregate = _aggregate(rows, tmp_path)
    idm = score_run(aggregate, _runner_report(_idm_failures()))["IDM"]
    assert idm.devkit_score == pytest.approx(0.571 * 12 / 15) and not idm.devkit_differs
    assert idm.failed == 3 and idm.succeeded_mean == pytest.approx(0.571)  # the zero rows are not successes
    on_intersection = aggregate[(aggregate["scenario"] == "on_intersection") & (aggregate["planner_name"] == "IDM")]
    assert on_intersection["num_scenarios"].item() == 5 and on_intersection["score"].item() == pytest.approx(0.571 * 2 / 5)


def test_zero_score_rows_keep_the_scenario_and_empty_the_statistics():
    template = _metric_rows("PDM", SCENARIOS[:1], 0.8)
    template.append(dict(template[0], metric_statistics_name="ego_jerk", metric_score=None))  # statistic-only
    rows = zero_score_rows(template, "IDM", "log.s00")
    assert [row["metric_statistics_name"] for row in rows] == ["no_ego_at_fault_collisions", "ego_progress_along_expert_route"]
    for row, source in zip(rows, template):
        assert (row["planner_name"], row["metric_score"], row["scenario_type"]) == ("IDM", 0.0, source["scenario_type"])
        assert row[f"{source['metric_statistics_name']}_stat_value"] is None
        assert row[f"{source['metric_statistics_name']}_stat_type"] == "VALUE"
    assert template[0]["planner_name"] == "PDM" and template[0]["metric_score"] == 1.0  # the template is untouched


def test_a_run_without_scenarios_is_refused():
    empty = pd.DataFrame(columns=["scenario", "log_name", "planner_name", "score"])
    with pytest.raises(ValueError, match="nothing was simulated"):
        score_run(empty, pd.DataFrame(columns=["scenario_name", "planner_name", "succeeded"]))
