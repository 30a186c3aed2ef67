"""Failed simulations written as scored rows (score 0) before the devkit integrates the metric files.

A failed simulation leaves no metric file, so the devkit's aggregator averages each planner over the
scenarios it survived, and nuBoard's overview, which lays out every planner's per-type scores in the
rows of the first planner's types, shows them under the wrong types once the planners' scenario
sets differ. With this callback run before `MetricFileCallback`, every planner has every scenario
that any planner simulated: a failure scores 0 in each scored metric, with no statistics.

The rows are copied from another planner's metric file of the same scenario (its type, log and
metric set). A scenario that every planner failed has none to copy: it stays out of every planner's
aggregate alike (the overview stays aligned) and is logged; `run_scores.score_run` still counts it 0.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from pathlib import Path
from typing import Any, Dict, List, Set, Tuple

import pandas as pd
from nuplan.common.utils.io_utils import list_files_in_directory, path_exists, read_pickle, save_object_as_pickle
from nuplan.common.utils.s3_utils import is_s3_path
from nuplan.planning.metrics.metric_engine import JSON_FILE_EXTENSION
from nuplan.planning.simulation.main_callback.abstract_main_callback import AbstractMainCallback

logger = logging.getLogger(__name__)

MetricRow = Dict[str, Any]  # one metric statistic of one simulation, as the metric engine writes it
FAILED_FILE_SUFFIX = "_failed"
STATISTIC_SUFFIX = "_stat_value"
TIME_SERIES_PREFIX = "time_series_"


def zero_score_rows(template: List[MetricRow], planner_name: str, log_name: str) -> List[MetricRow]:
    """`template`'s scored metrics for `planner_name`, each scored 0, its statistics and time series empty."""
    rows = []
    for row in template:
        if row.get("metric_score") is None:  # a statistic-only metric: nothing to score
            continue
        failed = {
            key: None if key.endswith(STATISTIC_SUFFIX) or key.startswith(TIME_SERIES_PREFIX) else value
            for key, value in row.items()
        }
        failed.update(planner_name=planner_name, log_name=log_name, metric_score=0.0)
        rows.append(failed)
    return rows


class FailedSimulationCallback(AbstractMainCallback):
    """Writes a zero-score metric file for each failed simulation that has none."""

    def __init__(self, metric_save_path: str, runner_report_path: str):
        """
        :param metric_save_path: the folder of the metric engine's per-simulation files.
        :param runner_report_path: the runner report the devkit saved before the main callbacks run.
        """
        self._metric_save_path = Path(metric_save_path)
        self._runner_report_path = Path(runner_report_path)

    def on_run_simulation_end(self) -> None:
        """Callback before MetricFileCallback integrates the per-simulation files."""
        if not path_exists(self._runner_report_path):
            logger.warning("no runner report at %s: failed simulations are not scored", self._runner_report_path)
            return
        report = pd.read_parquet(str(self._runner_report_path))
        failed = report[~report["succeeded"].astype(bool)]
        if failed.empty:
            return
        templates, simulated = self._read_metric_rows()
        for simulation in failed.itertuples():
            scenario, planner = str(simulation.scenario_name), str(simulation.planner_name)
            if (scenario, planner) in simulated:  # failed after its metrics were written
                continue
            if scenario not in templates:
                logger.warning(
                    "scenario %s failed for every planner: it stays out of every planner's aggregate", scenario
                )
                continue
            rows = zero_score_rows(templates[scenario], planner, str(simulation.log_name))
            if not rows:  # the scenario's metrics are all statistic-only: no score to give
                continue
            file_name = f"{rows[0]['scenario_type']}_{scenario}_{planner}{FAILED_FILE_SUFFIX}{JSON_FILE_EXTENSION}"
            save_object_as_pickle(self._metric_save_path / file_name, rows)
            logger.info("failed simulation %s / %s written with score 0", planner, scenario)

    def _read_metric_rows(self) -> Tuple[Dict[str, List[MetricRow]], Set[Tuple[str, str]]]:
        """One planner's metric rows per scenario (the first by name), and every simulated (scenario, planner)."""
        by_simulation: Dict[Tuple[str, str], List[MetricRow]] = defaultdict(list)
        if is_s3_path(self._metric_save_path) or path_exists(self._metric_save_path):
            for path in list_files_in_directory(self._metric_save_path):
                if path.name.endswith(JSON_FILE_EXTENSION):
                    for row in read_pickle(path):
                        by_simulation[(row["scenario_name"], row["planner_name"])].append(row)
        templates: Dict[str, List[MetricRow]] = {}
        for (scenario, _planner), rows in sorted(by_simulation.items()):
            templates.setdefault(scenario, rows)
        return templates, set(by_simulation)
