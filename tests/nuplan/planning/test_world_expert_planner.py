"""WorldExpertPlanner in the devkit's closed loop (NR-CLS, LQR tracker) from a perturbed start."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

import pandas as pd  # noqa: E402  (a devkit dependency)

from nuplan.planning.simulation.simulation_log import SimulationLog  # noqa: E402

from polaris_planner.nuplan.planning.simulation.planner.world_expert_planner import WorldExpertPlanner  # noqa: E402
from tests.nuplan.conftest import run_nonreactive_simulation  # noqa: E402

SCENARIO = "following_lane_with_lead/0"
DURATION_S = 6.0
PERTURBATION = "{lateral:1.5,heading:0.2,speed:0.3,seed:1}"  # draws 1.5 m, 0.09 rad, 0.76 x speed here


@pytest.fixture(scope="module")
def run_dir(devkit_scenarios, scenario_dir, tmp_path_factory) -> Path:
    group = tmp_path_factory.mktemp("world_expert")
    return run_nonreactive_simulation(
        group, scenario_dir, [devkit_scenarios[SCENARIO].token], "world_expert_test",
        "planner=world_expert_planner",
        f"scenario_builder.scenario_duration={DURATION_S}",
        f"scenario_builder.start_perturbation={PERTURBATION}",
    )


def test_the_expert_recovers_from_a_perturbed_start(run_dir, devkit_scenarios):
    report = pd.read_parquet(run_dir / "runner_report.parquet")
    assert report["succeeded"].all(), report["error_message"].tolist()
    (path,) = sorted((run_dir / "simulation_log").rglob("*.msgpack.xz"))
    log = SimulationLog.load_data(path)
    assert isinstance(log.planner, WorldExpertPlanner) and log.planner.fallback_count == 0
    states = [sample.ego_state for sample in log.simulation_history.data]
    lanes = devkit_scenarios[SCENARIO].scenario_data.map.lanes
    first = np.array([states[0].rear_axle.x, states[0].rear_axle.y])
    last = np.array([states[-1].rear_axle.x, states[-1].rear_axle.y])
    assert _to_nearest_lane_centre(first, lanes) > 0.5  # it did start off the lane (1.5 m: between two)
    assert _to_nearest_lane_centre(last, lanes) < 0.2  # and drives on a lane's centre again


def _to_nearest_lane_centre(xy: np.ndarray, lanes) -> float:
    best = np.inf
    for lane in lanes:
        a, d = lane.centerline[:-1], np.diff(lane.centerline, axis=0)
        t = np.clip(((xy - a) * d).sum(axis=1) / np.maximum((d * d).sum(axis=1), 1e-12), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(a + t[:, None] * d - xy, axis=1).min()))
    return best


def test_it_needs_a_scenario_that_carries_a_log():
    planner = WorldExpertPlanner(scenario=object())
    with pytest.raises(TypeError, match="scenario builder"):
        planner.initialize(None)
