"""Recorded logs through the bridge (hand-built through the writer API, shaped like converted real data):
short logs, the log's own ego vehicle for the whole simulation, lanes that overlap at a merge, and a
city map name shared by scenes that each keep their own geometry."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from tests.nuplan.conftest import DEVKIT_REASON, compose_simulation, make_filter, run_nonreactive_simulation

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

import pandas as pd  # noqa: E402  (a devkit dependency)
from hydra.utils import instantiate  # noqa: E402
from nuplan.common.actor_state.state_representation import Point2D  # noqa: E402
from nuplan.common.maps.maps_datatypes import SemanticMapLayer  # noqa: E402
from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import SimulationIteration  # noqa: E402
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory  # noqa: E402
from nuplan.planning.utils.multithreading.worker_sequential import Sequential  # noqa: E402

from polaris_planner.nuplan.map.factory import PolarisMapFactory, map_key  # noqa: E402
from polaris_planner.nuplan.scenario_builder.builder import PolarisScenarioBuilder  # noqa: E402
from polaris_planner.scene import save_scenario  # noqa: E402
from tests.nuplan.recorded import CITY, ORIGIN, RAMP, SMALL_CAR, recorded_log  # noqa: E402

SHORT_STEPS = 61  # 2 s of history + 4 s: the simulation covers 3.5 s (0.5 s kept for log replay)
CONTROLLED_ITERATIONS = 10


def _serve(folder: Path, **settings):
    return PolarisScenarioBuilder(path=folder, **settings).get_scenarios(make_filter(), Sequential())


@pytest.fixture(scope="module")
def short_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("recorded")
    save_scenario(recorded_log(SHORT_STEPS), folder / "short.polaris.npz")
    return folder


def test_a_17_s_log_is_simulated_for_what_it_holds(tmp_path):
    log = recorded_log(170)  # 2 s of history, 14.9 s after the start
    save_scenario(log, tmp_path / "log.polaris.npz")
    (scenario,) = _serve(tmp_path)
    assert scenario.get_number_of_iterations() == 145  # 150 rows after the start, less 0.5 s of expert future
    stamps = log.timestamps_us
    last = scenario.get_number_of_iterations() - 1
    assert scenario.get_time_point(last).time_us == stamps[164]
    # the expert future near the end is what exists, as the devkit's getters give it near a log's end
    future = [state.time_point.time_us for state in scenario.get_ego_future_trajectory(last, 8.0)]
    assert future == stamps[165:].tolist()
    sampled = [state.time_point.time_us for state in scenario.get_ego_future_trajectory(last, 8.0, 16)]
    assert sampled == [stamps[169]]  # log replay's 0.5 s samples: the one that exists
    assert [s.get_number_of_iterations() for s in _serve(tmp_path, scenario_duration=5.0)] == [51]
    assert [s.get_number_of_iterations() for s in _serve(tmp_path, min_expert_future=8.0)] == [70]


def test_a_log_with_nothing_to_simulate_is_skipped_with_a_warning(tmp_path, caplog):
    save_scenario(recorded_log(24), tmp_path / "tiny.polaris.npz")  # 0.3 s after the start
    with caplog.at_level(logging.WARNING):
        assert _serve(tmp_path) == []
    assert "tiny.polaris.npz" in caplog.text


def test_lane_queries_give_each_point_of_an_overlap_to_one_lane(short_dir):
    (scenario,) = _serve(short_dir)
    map_api = scenario.map_api
    ego = scenario.initial_ego_state.rear_axle  # x = 70 m: inside the main lane and the merging ramp
    assert [lane.id for lane in map_api.get_all_map_objects(ego, SemanticMapLayer.LANE)] == ["main"]
    assert map_api.get_one_map_object(ego, SemanticMapLayer.LANE).id == "main"
    assert map_api.get_one_map_object(ego, SemanticMapLayer.ROADBLOCK).id == "roadblock_main"
    on_ramp = Point2D(*(ORIGIN + [100.0, RAMP[-1, 1] - 0.3]))  # nearer the ramp's centerline, inside both
    assert map_api.get_one_map_object(on_ramp, SemanticMapLayer.LANE).id == "ramp"
    assert map_api.get_map_object("main", SemanticMapLayer.LANE).contains_point(on_ramp)  # geometry unchanged
    assert map_api.is_in_layer(on_ramp, SemanticMapLayer.LANE)


def test_the_file_vehicle_holds_in_the_controller_over_several_iterations(short_dir):
    (scenario,) = _serve(short_dir)
    cfg = compose_simulation("scenario_builder=polaris_synthetic", f"scenario_builder.path={short_dir}")
    assert cfg.ego_controller._target_.endswith("build_two_stage_controller")  # what nuplan_run_simulation picks
    controller = instantiate(cfg.ego_controller, scenario=scenario)  # as the devkit's simulation builder does
    assert controller._tracker._wheel_base == SMALL_CAR.wheelbase  # the devkit's default is the Pacifica's 3.089
    expert = InterpolatedTrajectory(list(scenario.get_expert_ego_trajectory()))
    for index in range(CONTROLLED_ITERATIONS):
        now = SimulationIteration(scenario.get_time_point(index), index)
        later = SimulationIteration(scenario.get_time_point(index + 1), index + 1)
        controller.update_state(now, later, controller.get_state(), expert)
        state = controller.get_state()
        vehicle = state.car_footprint.vehicle_parameters
        assert (vehicle.length, vehicle.width, vehicle.wheel_base) == pytest.approx((4.08, 1.73, 2.55))
    logged = scenario.get_ego_state_at_iteration(CONTROLLED_ITERATIONS).rear_axle
    assert np.hypot(state.rear_axle.x - logged.x, state.rear_axle.y - logged.y) < 0.5  # it tracks the log


def test_the_ilqr_tracker_gets_the_file_vehicle_wheelbase_too(short_dir):
    (scenario,) = _serve(short_dir)
    cfg = compose_simulation("scenario_builder=polaris_synthetic", "ego_controller/tracker=ilqr_tracker")
    controller = instantiate(cfg.ego_controller, scenario=scenario)
    assert controller._tracker._ilqr_solver._solver_params.wheelbase == SMALL_CAR.wheelbase


def test_a_short_log_with_a_merge_and_its_own_car_runs_the_devkit_simulation_and_metrics(short_dir, tmp_path):
    from nuplan.planning.simulation.simulation_log import SimulationLog

    (scenario,) = _serve(short_dir)
    run_dir = run_nonreactive_simulation(tmp_path, short_dir, [scenario.token], "recorded_test")
    report = pd.read_parquet(run_dir / "runner_report.parquet")
    assert report["succeeded"].all(), report["error_message"].tolist()
    (table,) = (run_dir / "aggregator_metric").glob("closed_loop_nonreactive_agents_weighted_average*.parquet")
    scores = pd.read_parquet(table).set_index("scenario").loc[scenario.token]
    assert scores["drivable_area_compliance"] == 1.0 and scores["driving_direction_compliance"] == 1.0
    assert scores["score"] > 0.95
    (log_file,) = run_dir.glob("simulation_log/**/*.msgpack.xz")
    history = SimulationLog.load_data(log_file).simulation_history
    assert len(history.data) == scenario.get_number_of_iterations() - 1 == 35
    widths = {round(sample.ego_state.car_footprint.vehicle_parameters.width, 3) for sample in history.data}
    assert widths == {SMALL_CAR.width}


def test_scenes_of_one_city_share_its_name_and_keep_their_own_geometry(tmp_path):
    save_scenario(recorded_log(SHORT_STEPS, token="000000000000c001"), tmp_path / "first.polaris.npz")
    save_scenario(recorded_log(SHORT_STEPS, token="000000000000c002", shift=500.0), tmp_path / "second.polaris.npz")
    builder = PolarisScenarioBuilder(path=tmp_path)
    scenarios = builder.get_scenarios(make_filter(map_names=[CITY]), Sequential())
    assert sorted(s.token for s in scenarios) == ["000000000000c001", "000000000000c002"]
    factory = builder.get_map_factory()
    for scenario in scenarios:
        assert scenario.map_name == CITY
        assert scenario.map_api.map_name == map_key(CITY, scenario.token)
        drawn = factory.build_map_from_name(scenario.map_api.map_name)  # as nuBoard asks for it
        ego = scenario.initial_ego_state.rear_axle
        assert drawn.get_one_map_object(ego, SemanticMapLayer.LANE).id == "main"
    with pytest.raises(ValueError, match=f"map name '{CITY}' is shared by [0-9]+ scenarios, each with its own geometry"):
        PolarisMapFactory().build_map_from_name(CITY)


def test_a_lane_given_by_its_two_ends_serves_a_discrete_path_as_dense_as_nuplans(short_dir):
    from nuplan.planning.simulation.observation.idm.utils import create_path_from_se2

    (scenario,) = _serve(short_dir)
    baseline = scenario.map_api.get_map_object("main", SemanticMapLayer.LANE).baseline_path
    poses = baseline.discrete_path
    steps = np.hypot(np.diff([p.x for p in poses]), np.diff([p.y for p in poses]))
    assert len(poses) == 131 and steps.max() <= 1.0 + 1e-9  # 130 m from two points
    assert baseline.length == pytest.approx(130.0)
    # the devkit's IDM agents build their path this way (it drops the last pose): two poses would fail
    assert create_path_from_se2(poses).get_end_progress() == pytest.approx(129.0)
