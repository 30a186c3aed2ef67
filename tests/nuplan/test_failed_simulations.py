"""A benchmark run where one planner fails: its score, the devkit's, and nuBoard's overview of the run.

`scripts/run_benchmark.py` runs log replay and FailingPlanner (raises on following_lane_with_lead) on
two short scenarios of two types through `nuplan_run_simulation`, which scores the failure 0
(FailedSimulationCallback). nuBoard's overview is built by the devkit's own OverviewTab.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

import pandas as pd  # noqa: E402  (a devkit dependency)

REPO_ROOT = Path(__file__).resolve().parents[2]
SCRIPT = REPO_ROOT / "scripts" / "run_benchmark.py"
SCENARIOS = ("following_lane_with_lead/0", "starting_left_turn/0")
FAILING_TYPE = "following_lane_with_lead"  # sorts first, so the devkit's overview misaligned the others
CHALLENGE = "closed_loop_nonreactive_agents"
FAILING, REPLAY = "FailingPlanner", "LogFuturePlanner"


@pytest.fixture(scope="module")
def failing_run(devkit_scenarios, scenario_dir, tmp_path_factory):
    """The script's JSON summary and the run's output folder (3 s scenarios, one challenge)."""
    folder = tmp_path_factory.mktemp("failed_simulations")
    scenarios = folder / "scenarios"
    scenarios.mkdir()
    for key in SCENARIOS:
        name = f"{devkit_scenarios[key].token}.polaris.npz"
        shutil.copy(scenario_dir / name, scenarios / name)
    overrides = [
        "+planner.failing_planner._target_=tests.nuplan.failing_planner.FailingPlanner",
        f"+planner.failing_planner.fail_types=[{FAILING_TYPE}]",
        "scenario_builder.scenario_duration=3.0",
    ]
    command = [
        sys.executable, str(SCRIPT), "--json", "--planners", "log_future_planner", "--challenges", CHALLENGE,
        "--scenario-dir", str(scenarios), "--out", str(folder / "out"), *(f"--override={o}" for o in overrides),
    ]
    environment = dict(os.environ, OMP_NUM_THREADS="1", NUPLAN_EXP_ROOT=str(folder / "out" / "exp"))
    process = subprocess.run(command, capture_output=True, text=True, env=environment, cwd=REPO_ROOT, timeout=900)
    assert process.returncode == 1, process.stderr[-3000:]  # 1: a simulation failed
    summary = json.loads(process.stdout)
    (challenge,) = summary["challenges"]
    return challenge, Path(challenge["output_dir"])


def _aggregate(output_dir: Path) -> pd.DataFrame:
    (table,) = (output_dir / "aggregator_metric").glob(f"{CHALLENGE}_weighted_average_metrics_*.parquet")
    return pd.read_parquet(table)


def _row_score(aggregate: pd.DataFrame, planner: str, scenario: str) -> float:
    return float(aggregate[(aggregate["planner_name"] == planner) & (aggregate["scenario"] == scenario)]["score"].item())


def test_the_failure_is_reported_and_scored_zero_over_both_scenarios(failing_run, devkit_scenarios):
    challenge, output_dir = failing_run
    (failure,) = challenge["failures"]
    assert failure["planner"] == FAILING and "fails on following_lane_with_lead by design" in failure["error"]
    assert failure["scenario"] == devkit_scenarios["following_lane_with_lead/0"].token
    aggregate = _aggregate(output_dir)
    survived = _row_score(aggregate, FAILING, devkit_scenarios["starting_left_turn/0"].token)
    assert _row_score(aggregate, FAILING, failure["scenario"]) == 0.0  # the failure written as a scored row
    failing, replay = challenge["scores"][FAILING], challenge["scores"][REPLAY]
    assert failing["scenarios"] == replay["scenarios"] == 2
    assert (failing["failed"], replay["failed"]) == (1, 0)
    assert failing["score"] == pytest.approx(survived / 2)
    assert failing["succeeded_mean"] == pytest.approx(survived)
    assert failing["devkit_score"] == pytest.approx(failing["score"])  # with the row, the devkit agrees
    replay_rows = [_row_score(aggregate, REPLAY, devkit_scenarios[key].token) for key in SCENARIOS]
    assert replay["score"] == pytest.approx(sum(replay_rows) / 2) == pytest.approx(replay["devkit_score"])
    assert set(challenge["metric_means"]) == {FAILING, REPLAY}


def test_read_results_prints_the_runs_scores_again_as_markdown(failing_run):
    """`--read-results --markdown` simulates nothing and prints the scores the run's JSON gave."""
    challenge, output_dir = failing_run
    out = output_dir.parents[3]  # <out>/exp/benchmark/<challenge>/<worker>
    command = [sys.executable, str(SCRIPT), "--read-results", "--markdown", "--challenges", CHALLENGE, "--out", str(out)]
    process = subprocess.run(command, capture_output=True, text=True, cwd=REPO_ROOT, timeout=300)
    assert process.returncode == 0, process.stderr[-3000:]
    lines = process.stdout.strip().splitlines()
    assert lines[0] == "| planner | NR-CLS | failed |"
    scores = challenge["scores"]
    assert lines[2:] == [f"| {planner} | {scores[planner]['score']:.4f} | {scores[planner]['failed']}/2 |"
                         for planner in sorted(scores)]


def test_nuboards_overview_shows_each_types_score_under_its_type(failing_run):
    from bokeh.document import Document
    from nuplan.planning.nuboard.base.data_class import NuBoardFile
    from nuplan.planning.nuboard.base.experiment_file_data import ExperimentFileData
    from nuplan.planning.nuboard.tabs.histogram_tab import HistogramTab
    from nuplan.planning.nuboard.tabs.overview_tab import OverviewTab

    _, output_dir = failing_run
    (nuboard_file,) = output_dir.glob(f"*{NuBoardFile.extension()}")
    data = ExperimentFileData(file_paths=[NuBoardFile.load_nuboard_file(nuboard_file)])
    overview = OverviewTab(doc=Document(), experiment_file_data=data)
    overview.file_paths_on_change(experiment_file_data=data, experiment_file_active_index=[0])
    table = overview.table.source.data
    labels = table["scenario_type"]
    assert labels == ["all (2)", "following_lane_with_lead (1)", "starting_left_turn (1)"]
    aggregate = _aggregate(output_dir)
    for planner in (FAILING, REPLAY):
        assert len(table[planner]) == len(labels)
        for label, shown in zip(labels, table[planner]):
            row = "final_score" if label.startswith("all ") else label.split(" ")[0]
            assert shown == round(_row_score(aggregate, planner, row), 4), (planner, label)
    assert table[FAILING][1] == 0.0 and table[REPLAY][1] > 0.9  # the failed type, under its own name

    histogram = HistogramTab(doc=Document(), experiment_file_data=data)  # failure rows carry no statistics
    histogram.file_paths_on_change(experiment_file_data=data, experiment_file_active_index=[0])
    histogram._setting_modal_query_button_on_click()
    assert histogram.histogram_plots.children


def test_the_table_prints_the_devkits_number_only_where_it_differs(monkeypatch):
    from polaris_planner.nuplan.planning.metrics.run_scores import PlannerRunScore

    spec = importlib.util.spec_from_file_location("run_benchmark", SCRIPT)
    script = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, script)  # its dataclasses look their module up
    spec.loader.exec_module(script)
    differing = script.score_cells(PlannerRunScore(0.4568, 0.571, 0.571, 15, 3)).split()
    assert differing == ["0.4568", "0.5710", "3/15"]
    assert script.score_cells(PlannerRunScore(0.8, 0.80001, 0.8, 15, 0)).split() == ["0.8000", "0/15"]


def test_the_callback_runs_right_before_the_metric_files_are_integrated(tmp_path):
    from tests.nuplan.conftest import compose_simulation
    from polaris_planner.nuplan.planning.script.run_simulation import score_failed_simulations

    cfg = compose_simulation(f"group={tmp_path}", "experiment_uid=run")
    assert list(cfg.main_callback)[:2] == ["time_callback", "metric_file_callback"]
    assert score_failed_simulations(cfg)
    names = list(cfg.main_callback)
    assert names[names.index("failed_simulation_callback") + 1] == "metric_file_callback"
    callback = cfg.main_callback.failed_simulation_callback
    assert callback.metric_save_path == f"{cfg.output_dir}/metrics"
    assert callback.runner_report_path == f"{cfg.output_dir}/runner_report.parquet"
    assert not score_failed_simulations(cfg)  # once only

    remote = compose_simulation("main_callback=[time_callback,completion_callback]")
    assert not score_failed_simulations(remote) and "failed_simulation_callback" not in remote.main_callback


def test_a_scenario_every_planner_failed_is_left_out_alike(tmp_path, caplog):
    from nuplan.common.utils.io_utils import save_object_as_pickle

    from polaris_planner.nuplan.planning.simulation.main_callback.failed_simulation_callback import (
        FailedSimulationCallback,
    )

    metrics = tmp_path / "metrics"
    metrics.mkdir()
    row = dict(log_name="log", scenario_name="b", scenario_type="t", planner_name="P", metric_score=1.0)
    save_object_as_pickle(metrics / "t_b_P.pickle.temp", [row])
    report = [("a", "P", False), ("a", "Q", False), ("b", "P", True), ("b", "Q", False)]
    frame = pd.DataFrame(report, columns=["scenario_name", "planner_name", "succeeded"]).assign(log_name="log")
    frame.to_parquet(tmp_path / "report.parquet")
    FailedSimulationCallback(str(metrics), str(tmp_path / "report.parquet")).on_run_simulation_end()
    assert sorted(path.name for path in metrics.iterdir()) == ["t_b_P.pickle.temp", "t_b_Q_failed.pickle.temp"]
    (written,) = pd.read_pickle(metrics / "t_b_Q_failed.pickle.temp")
    assert (written["planner_name"], written["metric_score"], written["scenario_type"]) == ("Q", 0.0, "t")
    assert "scenario a failed for every planner" in caplog.text
