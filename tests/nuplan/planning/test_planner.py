"""PolarisPlanner with a tiny random checkpoint on the real map adapter (a hand-made road as a `PolarisMap`):
outputs, reports, bad inputs, failures, pickling."""

from __future__ import annotations

import logging
import os
import pickle

import numpy as np
import pytest
import torch

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory  # noqa: E402

from polaris_planner.checkpoints import CheckpointError  # noqa: E402
from polaris_planner.contract import CONTRACT_VERSION, MapElementType  # noqa: E402
from polaris_planner.nuplan.planning.simulation.planner.polaris_planner import (  # noqa: E402
    PolarisPlanner,
    PolarisPlannerReport,
)
from polaris_planner.contract import TrafficLightState  # noqa: E402
from tests.nuplan.planning.handmade import Drive, initialization, red_light, road_map  # noqa: E402
from tests.synthetic import FEATURES, tiny_checkpoint, tiny_model_config  # noqa: E402


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


def _planner(checkpoint, route=("rb1", "rbc", "rb2"), map_api=None):
    planner = PolarisPlanner(checkpoint_path=str(checkpoint))
    planner.initialize(initialization(map_api or road_map(), route))
    return planner


def _run(planner, drive=None, steps=3, first=21):
    drive = drive or Drive()
    return [planner.compute_trajectory(drive.planner_input(first + k)) for k in range(steps)]


def _is_plan(trajectory, drive, last):
    states = trajectory.get_sampled_trajectory()
    assert isinstance(trajectory, InterpolatedTrajectory) and len(states) == FEATURES.future_steps + 1
    assert states[0].time_us == drive.ego(last).time_us
    xy = np.array([[s.rear_axle.x, s.rear_axle.y] for s in states])
    assert np.isfinite(xy).all()
    return xy


def test_planner_plans_in_global_coordinates_and_reports_times(checkpoint):
    planner = _planner(checkpoint)
    drive = Drive()
    trajectories = _run(planner, drive)
    xy = _is_plan(trajectories[-1], drive, 23)
    np.testing.assert_allclose(xy[0], [drive.ego(23).rear_axle.x, 0.0])
    assert planner.name() == "PolarisPlanner" and planner.fallback_count == 0
    report = planner.generate_planner_report()
    assert isinstance(report, PolarisPlannerReport)
    parts = ("feature_building_runtimes", "inference_runtimes", "conversion_runtimes")
    for name in ("compute_trajectory_runtimes",) + parts:
        assert len(getattr(report, name)) == 3 and min(getattr(report, name)) > 0
    # the three parts are timed inside each step (seconds, like the step's own time) and add up to less
    whole = np.array(report.compute_trajectory_runtimes)
    assert (np.sum([getattr(report, name) for name in parts], axis=0) <= whole).all()
    assert report.fallback_steps == [0.0, 0.0, 0.0]
    assert "inference_runtimes_median" in report.compute_summary_statistics()
    assert planner.generate_planner_report().feature_building_runtimes == []  # cleared


@pytest.mark.parametrize("case", ["no lanes", "no agents", "empty route", "unknown route", "nan agent", "standstill",
                                  "red light"])
def test_bad_inputs_do_not_crash(checkpoint, case):
    map_api = road_map(with_lanes=case != "no lanes")
    route = {"empty route": (), "unknown route": ("nope", "never")}.get(case, ("rb1", "rbc", "rb2"))
    drive = {
        "no agents": Drive(agents=()),
        "nan agent": Drive(agents=(("ghost", float("nan"), 0.0, float("nan")), ("lead", 15.0, 0.0, 5.0))),
        "standstill": Drive(speed=0.0, agents=()),
    }.get(case, Drive())
    planner = _planner(checkpoint, route, map_api)
    lights = [red_light()] if case == "red light" else None
    trajectory = planner.compute_trajectory(drive.planner_input(21, lights))
    _is_plan(trajectory, drive, 21)
    assert planner.fallback_count == 0


def _recording(planner, monkeypatch):
    """The batches the planner's network is given, recorded as it runs."""
    seen = []
    real_forward = type(planner._model).forward

    def recording(self, batch):
        seen.append(batch)
        return real_forward(self, batch)

    monkeypatch.setattr(type(planner._model), "forward", recording)
    return seen


def test_a_red_light_reaches_the_network_on_its_connector_only(checkpoint, monkeypatch):
    planner = _planner(checkpoint)
    seen = _recording(planner, monkeypatch)
    drive = Drive(start_x=80.0)  # the lit connector c1 (x 100..110) is 20 m ahead
    planner.compute_trajectory(drive.planner_input(21, [red_light("c1")]))
    planner.compute_trajectory(drive.planner_input(22))  # no light data at the next step
    red, unknown = (batch.map_traffic_light[0][batch.map_valid[0]] for batch in seen)
    lanes = seen[0].map_type[0][seen[0].map_valid[0]]
    connector = lanes == int(MapElementType.LANE_CONNECTOR)
    assert connector.sum() == 1
    assert (red[connector] == int(TrafficLightState.RED)).all() and (red[~connector] == int(TrafficLightState.UNKNOWN)).all()
    assert (unknown == int(TrafficLightState.UNKNOWN)).all()


def test_a_standing_ego_is_planned_from_standstill_at_its_pose(checkpoint, monkeypatch):
    planner = _planner(checkpoint)
    seen = _recording(planner, monkeypatch)
    drive = Drive(speed=0.0, agents=())
    states = planner.compute_trajectory(drive.planner_input(21)).get_sampled_trajectory()
    batch = seen[0]
    assert float(batch.agent_history_velocity[0, 0].abs().max()) == 0.0  # the network sees a standing ego
    np.testing.assert_allclose(batch.agent_history_xy[0, 0].numpy(), 0.0, atol=1e-6)  # at the same pose all along
    assert states[0].dynamic_car_state.rear_axle_velocity_2d.x == 0.0
    assert (states[0].rear_axle.x, states[0].rear_axle.y) == (drive.start_x, 0.0)
    assert all(s.dynamic_car_state.rear_axle_velocity_2d.x >= 0.0 for s in states)  # never reversing from rest


def test_missing_corrupt_and_foreign_checkpoints_fail_clearly(tmp_path, checkpoint):
    missing = tmp_path / "nowhere.pt"
    with pytest.raises(CheckpointError, match="not found: .*nowhere.pt"):
        PolarisPlanner(checkpoint_path=str(missing))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(checkpoint.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="corrupt"):
        PolarisPlanner(checkpoint_path=str(corrupt))
    foreign = tmp_path / "foreign.pt"
    payload = torch.load(checkpoint, weights_only=True)
    payload["contract_version"] = CONTRACT_VERSION + 1
    torch.save(payload, foreign)
    with pytest.raises(CheckpointError, match="input-contract version"):
        PolarisPlanner(checkpoint_path=str(foreign))


def test_mismatched_feature_and_network_configs_are_refused(tmp_path):
    from polaris_planner.checkpoints import save_checkpoint
    from polaris_planner.features.config import FeatureConfig
    from polaris_planner.model.polaris import Polaris

    config = tiny_model_config()
    path = save_checkpoint(tmp_path / "odd.pt", Polaris(config).state_dict(), config, FeatureConfig(history_steps=10))
    with pytest.raises(CheckpointError, match="11 history"):
        PolarisPlanner(checkpoint_path=str(path))


def test_non_finite_output_gives_a_safe_stop(checkpoint, caplog, monkeypatch):
    planner = _planner(checkpoint)
    real_forward = type(planner._model).forward

    def poisoned(self, batch):
        output = real_forward(self, batch)
        for stage in output.stages:
            stage.cartesian.fill_(float("nan"))
        return output

    monkeypatch.setattr(type(planner._model), "forward", poisoned)
    drive = Drive(speed=6.0)
    with caplog.at_level(logging.WARNING):
        trajectory = planner.compute_trajectory(drive.planner_input(21))
    assert "non-finite network output" in caplog.text
    speeds = [s.dynamic_car_state.rear_axle_velocity_2d.x for s in trajectory.get_sampled_trajectory()]
    assert speeds[0] == pytest.approx(6.0) and speeds[-1] == 0.0
    assert planner.fallback_count == 1
    assert planner.generate_planner_report().fallback_steps == [1.0]


def test_feature_failure_gives_a_safe_stop(checkpoint, caplog, monkeypatch):
    def broken(point, radius, layers):
        raise RuntimeError("map database went away")

    map_api = road_map()
    monkeypatch.setattr(map_api, "get_proximal_map_objects", broken)
    planner = _planner(checkpoint, map_api=map_api)
    with caplog.at_level(logging.WARNING):
        trajectory = planner.compute_trajectory(Drive().planner_input(21))
    assert "building features failed" in caplog.text and "map database went away" in caplog.text
    assert isinstance(trajectory, InterpolatedTrajectory) and planner.fallback_count == 1


def test_planner_pickles_and_reloads_its_network_lazily(checkpoint):
    planner = _planner(checkpoint)
    drive = Drive()
    expected = _is_plan(_run(planner, drive, steps=1)[0], drive, 21)
    clone = pickle.loads(pickle.dumps(planner))
    assert clone._model is None  # nothing loaded until it is used
    clone.initialize(initialization(road_map()))
    np.testing.assert_allclose(_is_plan(_run(clone, drive, steps=1)[0], drive, 21), expected, atol=1e-6)
    # a planner pickled before the retain_freed_memory switch existed still unpickles
    arguments = dict(planner.__getstate__()["arguments"])
    del arguments["retain_freed_memory"]
    state = {"arguments": arguments}
    older = PolarisPlanner.__new__(PolarisPlanner)
    older.__setstate__(state)
    assert older.retain_freed_memory is True and older.checkpoint_path == planner.checkpoint_path


def test_planners_share_one_network_per_checkpoint_file(checkpoint, tmp_path):
    first, second = PolarisPlanner(checkpoint_path=str(checkpoint)), PolarisPlanner(checkpoint_path=str(checkpoint))
    assert first._model is second._model  # one network per process, however many scenarios are built
    copy = tmp_path / "copy.pt"
    copy.write_bytes(checkpoint.read_bytes())
    other = PolarisPlanner(checkpoint_path=str(copy))
    assert other._model is not first._model
    os.utime(copy, ns=(copy.stat().st_atime_ns, copy.stat().st_mtime_ns + 10**9))  # the file was replaced
    assert PolarisPlanner(checkpoint_path=str(copy))._model is not other._model


def test_cuda_request_without_cuda_falls_back_to_cpu(checkpoint, caplog):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here: the fallback cannot be observed")
    with caplog.at_level(logging.WARNING):
        planner = PolarisPlanner(checkpoint_path=str(checkpoint), device="cuda")
    assert planner.device.type == "cpu" and "CUDA is not available" in caplog.text


@pytest.mark.parametrize("keep", [None, 0, 4])
def test_ego_history_steps_hide_only_the_egos_older_past(checkpoint, monkeypatch, keep):
    planner = PolarisPlanner(checkpoint_path=str(checkpoint), ego_history_steps=keep)
    planner.initialize(initialization(road_map(), ("rb1", "rbc", "rb2")))
    seen = _recording(planner, monkeypatch)
    drive = Drive()
    _is_plan(planner.compute_trajectory(drive.planner_input(21)), drive, 21)
    valid = seen[0].agent_history_valid[0]
    steps = valid.shape[1]
    visible = steps if keep is None else keep + 1  # the present always stays
    assert valid[0].tolist() == [False] * (steps - visible) + [True] * visible
    assert float(seen[0].agent_history_xy[0, 0, :steps - visible].abs().sum()) == 0.0
    assert bool(valid[1:, 0].any())  # other agents keep their oldest steps
    assert pickle.loads(pickle.dumps(planner)).ego_history_steps == keep


def test_negative_ego_history_steps_are_refused(checkpoint):
    with pytest.raises(ValueError, match="ego_history_steps"):
        PolarisPlanner(checkpoint_path=str(checkpoint), ego_history_steps=-1)
