"""Final scores of one simulation run with every planner scored over the same scenarios.

The devkit's weighted-average aggregator averages the scenarios that have metric rows, and a failed
simulation leaves none: a planner that crashes on hard scenarios is scored over fewer, easier ones and
comes out higher. Here every planner is scored over all scenarios of the run (the runner report's),
a simulation that failed or left no score counting 0, beside the aggregator's own final score.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Optional

import pandas as pd

FINAL_SCORE_ROW = "final_score"  # the aggregator's `scenario` value of each planner's final row
# Scores closer than this print the same at four decimals: the two numbers agree.
SAME_SCORE_TOLERANCE = 5e-5


@dataclass(frozen=True)
class PlannerRunScore:
    """One planner's final score in one run, and what the devkit's aggregator made of it."""

    score: float  # mean scenario score over all scenarios of the run, failed simulations 0
    devkit_score: Optional[float]  # the aggregator file's final_score row (what nuBoard shows)
    succeeded_mean: Optional[float]  # mean over the planner's succeeded simulations alone
    scenarios: int  # scenarios of the run, the same for every planner
    failed: int  # the planner's simulations that failed or left no score

    @property
    def devkit_differs(self) -> bool:
        """Whether the devkit's number must be printed beside ours."""
        return self.devkit_score is None or math.fabs(self.devkit_score - self.score) > SAME_SCORE_TOLERANCE


def per_scenario_rows(aggregate: pd.DataFrame) -> pd.DataFrame:
    """The aggregator's rows of single scenarios (its per-type and final rows have no log name)."""
    return aggregate[aggregate["log_name"].notna()]


def succeeded_simulations(runner_report: pd.DataFrame) -> set:
    """(scenario name, planner name) of every simulation the runner report marks succeeded."""
    succeeded = runner_report[runner_report["succeeded"].astype(bool)]
    return set(zip(succeeded["scenario_name"], succeeded["planner_name"]))


def score_run(aggregate: pd.DataFrame, runner_report: pd.DataFrame) -> Dict[str, PlannerRunScore]:
    """Scores by planner name from a run's weighted-average aggregator table and its runner report.

    A scenario's score counts only when its simulation succeeded: rows written for failed
    simulations (scored 0) and rows of simulations the runner marked failed afterwards are left out.
    """
    rows = per_scenario_rows(aggregate)
    scenarios = set(runner_report["scenario_name"]) | set(rows["scenario"])
    if not scenarios:
        raise ValueError("the runner report and the aggregator table name no scenario: nothing was simulated")
    succeeded = succeeded_simulations(runner_report)
    finals = aggregate[aggregate["scenario"] == FINAL_SCORE_ROW]
    devkit_scores = {str(row.planner_name): float(row.score) for row in finals.itertuples()}
    planners = sorted(set(runner_report["planner_name"]) | set(rows["planner_name"]))
    scores = {}
    for planner in planners:
        own = rows[rows["planner_name"] == planner]
        scored = [float(row.score) for row in own.itertuples() if (row.scenario, planner) in succeeded]
        scores[planner] = PlannerRunScore(
            score=sum(scored) / len(scenarios),
            devkit_score=devkit_scores.get(planner),
            succeeded_mean=sum(scored) / len(scored) if scored else None,
            scenarios=len(scenarios),
            failed=len(scenarios) - len(scored),
        )
    return scores
