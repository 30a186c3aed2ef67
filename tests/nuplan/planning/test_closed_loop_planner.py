"""PolarisPlanner inside the devkit's own closed-loop simulation (NR-CLS, two-stage LQR controller, the
metric engine and the simulation log) on two procedural scenarios, with a tiny random checkpoint."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

import pandas as pd  # noqa: E402  (a devkit dependency)

from nuplan.planning.simulation.simulation_log import SimulationLog  # noqa: E402

from polaris_planner.nuplan.planning.simulation.planner.polaris_planner import PolarisPlanner  # noqa: E402
from tests.nuplan.conftest import run_nonreactive_simulation  # noqa: E402
from tests.synthetic import tiny_checkpoint  # noqa: E402

SCENARIOS = ("following_lane_with_lead/0", "starting_left_turn/0")
DURATION_S = 6.0  # 60 planner steps per scenario keep the test short; the benchmark script runs 15 s scenarios


@pytest.fixture(scope="module")
def run_dir(devkit_scenarios, scenario_dir, tmp_path_factory) -> Path:
    group = tmp_path_factory.mktemp("polaris_closed_loop")
    checkpoint = tiny_checkpoint(group / "tiny.pt")
    tokens = [devkit_scenarios[key].token for key in SCENARIOS]
    return run_nonreactive_simulation(
        group, scenario_dir, tokens, "polaris_closed_loop_test",
        "planner=polaris_planner",
        f"planner.polaris_planner.checkpoint_path={checkpoint}",
        "planner.polaris_planner.torch_threads=1",
        f"scenario_builder.scenario_duration={DURATION_S}",
    )


def test_every_simulation_succeeds_without_fallbacks(run_dir):
    report = pd.read_parquet(run_dir / "runner_report.parquet")
    assert len(report) == len(SCENARIOS)
    assert report["succeeded"].all(), report["error_message"].tolist()
    assert (report["planner_name"] == "PolarisPlanner").all()
    assert (report["fallback_steps_mean"] == 0.0).all()
    parts = ("feature_building_runtimes", "inference_runtimes", "conversion_runtimes")
    for part in parts:  # each part is timed inside the step, so its median cannot exceed the step's
        assert ((report[f"{part}_median"] > 0) & (report[f"{part}_median"] <= report["compute_trajectory_runtimes_median"])).all()
    assert (sum(report[f"{part}_mean"] for part in parts) <= report["compute_trajectory_runtimes_mean"]).all()


def test_metrics_are_aggregated_for_the_planner(run_dir, devkit_scenarios):
    (table,) = (run_dir / "aggregator_metric").glob("closed_loop_nonreactive_agents_weighted_average*.parquet")
    frame = pd.read_parquet(table)
    ours = frame[frame["planner_name"] == "PolarisPlanner"]
    final = ours[ours["scenario"] == "final_score"]
    tokens = sorted(devkit_scenarios[key].token for key in SCENARIOS)
    per_scenario = ours[ours["scenario"].isin(tokens)]
    assert len(final) == 1 and sorted(per_scenario["scenario"]) == tokens
    assert float(final["score"].iloc[0]) == pytest.approx(per_scenario["score"].mean())
    # even the tiny random network drives forward along its route, on the road and without causing a collision
    assert (per_scenario["drivable_area_compliance"] == 1.0).all()
    assert (per_scenario["no_ego_at_fault_collisions"] == 1.0).all()
    assert (per_scenario["ego_progress_along_expert_route"] > 0.05).all()


def test_simulation_logs_unpickle_the_planner_without_loading_the_network(run_dir):
    logs = sorted((run_dir / "simulation_log").rglob("*.msgpack.xz"))
    assert len(logs) == len(SCENARIOS)
    log = SimulationLog.load_data(logs[0])
    assert isinstance(log.planner, PolarisPlanner) and log.planner._model is None
    assert len(log.simulation_history) == round(DURATION_S * 10)  # the whole scenario was driven
