"""WorldExpertPlanner in the devkit's closed loop (NR-CLS, LQR tracker) from a perturbed start."""

from __future__ import annotations

from pathlib import Path

import math

import numpy as np
import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

import pandas as pd  # noqa: E402  (a devkit dependency)

import shapely  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from nuplan.common.actor_state.ego_state import EgoState  # noqa: E402
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint  # noqa: E402
from nuplan.planning.simulation.controller.motion_model.kinematic_bicycle import KinematicBicycleModel  # noqa: E402
from nuplan.planning.simulation.simulation_log import SimulationLog  # noqa: E402
from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import SimulationIteration  # noqa: E402
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from polaris_planner.nuplan.planning.simulation.planner.world_expert_planner import (  # noqa: E402
    TRACKING_LEAD_S,
    WorldExpertPlanner,
    expert_states,
    tracked_expert_config,
)
from polaris_planner.nuplan.scenario_builder.conversions import to_vehicle_parameters  # noqa: E402
from polaris_planner.worlds import generate_scenario  # noqa: E402
from polaris_planner.worlds.expert import WorldExpert  # noqa: E402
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


TIGHT_TURN = ("starting_right_turn", 2323488977)  # seed 0's second right turn (run_benchmark --per-type 2)
DRIVABLE_TOLERANCE = 0.3  # m a corner may be outside the drivable area before the devkit's metric fails


def _worst_corner_outside(scenario, tracking_lead_s: float, first: int, steps: int) -> float:
    """The ego driven from the logged state at row `first` by the devkit's LQR tracker and kinematic
    bicycle (the experiments' two-stage controller) along the expert's plans, replanned every step:
    how far its farthest corner got outside the drivable area (m)."""
    import nuplan.planning.script as devkit_script

    vehicle = to_vehicle_parameters(scenario.ego.vehicle)
    tracker = instantiate(OmegaConf.load(Path(devkit_script.__file__).parent / "config/simulation/ego_controller/tracker/lqr_tracker.yaml"))
    bicycle = KinematicBicycleModel(vehicle)
    expert = WorldExpert(scenario, tracked_expert_config(tracking_lead_s))
    pose, ego_log = scenario.ego.pose, scenario.ego
    turning = math.remainder(pose[first + 1, 2] - pose[first - 1, 2], math.tau) / np.linalg.norm(pose[first + 1, :2] - pose[first - 1, :2])
    ego = EgoState.build_from_rear_axle(StateSE2(*pose[first]), StateVector2D(ego_log.velocity[first, 0], 0.0),
                                        StateVector2D(ego_log.acceleration[first, 0], 0.0), math.atan(vehicle.wheel_base * turning),
                                        TimePoint(0), vehicle)
    drivable = shapely.union_all([shapely.Polygon(b.polygon) for b in scenario.map.roadblocks]
                                 + [shapely.Polygon(a.polygon) for a in scenario.map.drivable_areas])
    worst = 0.0
    for k in range(steps):
        now, then = SimulationIteration(ego.time_point, k), SimulationIteration(TimePoint(ego.time_point.time_us + 100_000), k + 1)
        command = tracker.track_trajectory(now, then, ego, InterpolatedTrajectory(expert_states(expert, first + k, ego)))
        ego = bicycle.propagate_state(ego, command, then.time_point - now.time_point)
        corners = shapely.points([[c.x, c.y] for c in ego.car_footprint.all_corners()])
        worst = max(worst, float(shapely.distance(drivable, corners).max()))
    return worst


def test_tracked_through_a_tight_turn_the_ego_stays_on_the_road():
    """The LQR tracker follows the plan's curvature late; planned with the lead, the tracked ego keeps
    its corners on the road out of a tight right turn, and without it the turn's exit is cut."""
    scenario = generate_scenario(*TIGHT_TURN)
    first = scenario.start_index + 60  # the ego has set off and is entering the turn
    assert _worst_corner_outside(scenario, TRACKING_LEAD_S, first, 75) < DRIVABLE_TOLERANCE
    assert _worst_corner_outside(scenario, 0.0, first, 75) > DRIVABLE_TOLERANCE + 0.1


def test_a_negative_tracking_lead_is_refused():
    with pytest.raises(ValueError, match="tracking_lead_s"):
        WorldExpertPlanner(scenario=object(), tracking_lead_s=-1.0)
