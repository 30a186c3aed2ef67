"""PolarisHybridPlanner: the safe mode is driven when the top one collides, braking along the best
path when none is acceptable, PolarisPlanner's plan when scoring cannot run, report, settings."""

from __future__ import annotations

import logging
import pickle

import numpy as np
import pytest
import torch

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from polaris_planner.contract import collate  # noqa: E402
from polaris_planner.nuplan.planning.simulation.planner.polaris_hybrid_planner import (  # noqa: E402
    PolarisHybridPlanner,
    PolarisHybridPlannerReport,
)
from polaris_planner.nuplan.planning.simulation.planner.polaris_planner import PolarisPlanner  # noqa: E402
from polaris_planner.nuplan.planning.simulation.planner.plan_kinematics import plan_to_local  # noqa: E402
from polaris_planner.nuplan.planning.simulation.planner.trajectory_conversion import (  # noqa: E402
    ConversionConfig,
    plan_to_states,
    stopping_states,
)
from tests.nuplan.planning.handmade import Drive, initialization, road_map  # noqa: E402
from tests.synthetic import FEATURES, tiny_checkpoint  # noqa: E402

F = FEATURES.future_steps
T = np.arange(1, F + 1) * 0.1
LAST = 21  # the planner input's step: the ego's rear axle is then at x = 20 + speed * 2.1


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


def _planner(cls, checkpoint, map_api=None, **settings):
    planner = cls(checkpoint_path=str(checkpoint), **settings)
    planner.initialize(initialization(map_api or road_map(lane_width=8.0)))
    return planner


def _force_network(monkeypatch, planner, modes, logits):
    """The network's last stage returns these modes and logits; other agents are predicted to stand."""
    real_forward = type(planner._model).forward

    def forced(self, batch):
        output = real_forward(self, batch)
        output.stages[-1].cartesian[:] = torch.as_tensor(np.asarray(modes), dtype=torch.float32)[None]
        output.stages[-1].logits[:] = torch.as_tensor(logits, dtype=torch.float32)[None]
        now = batch.agent_history_xy[:, :, -1:, :]
        output.agents_cartesian[:, 1:] = now[:, 1:].expand(-1, -1, F, -1)
        return output

    monkeypatch.setattr(type(planner._model), "forward", forced)


def _xy(trajectory):
    return np.array([[s.rear_axle.x, s.rear_axle.y] for s in trajectory.get_sampled_trajectory()])


def _states_xy(states):
    return np.array([[s.rear_axle.x, s.rear_axle.y] for s in states])


def _straight(speed):
    return np.stack([speed * T, 0 * T], axis=1)


def _stop_within(distance, speed):
    """Brake uniformly from `speed` to a stop after `distance` metres."""
    decel = speed**2 / (2 * distance)
    t = np.minimum(T, speed / decel)
    return np.stack([speed * t - 0.5 * decel * t**2, 0 * T], axis=1)


def test_the_top_mode_collides_so_the_hybrid_drives_the_safe_one(checkpoint, monkeypatch):
    speed = 5.0
    # a vehicle standing 20 m ahead of the ego's rear axle (offsets are from the drive's start)
    drive = Drive(speed=speed, agents=(("stopped", 20.0 + 0.1 * speed * LAST, 0.0, 0.0),))
    modes = [_straight(speed)] * 6
    modes[4] = _stop_within(10.0, speed)  # stops 10 m ahead, short of the vehicle's rear (17.75 m)
    logits = [3.0, 2.0, 1.5, 1.0, 0.0, 0.5]  # the stopping mode is the least likely
    hybrid = _planner(PolarisHybridPlanner, checkpoint, centerline_candidates=False)
    pure = _planner(PolarisPlanner, checkpoint)
    _force_network(monkeypatch, hybrid, modes, logits)
    current = drive.ego(LAST)
    driven = _xy(hybrid.compute_trajectory(drive.planner_input(LAST)))
    np.testing.assert_allclose(driven, _states_xy(plan_to_states(modes[4], current)), atol=1e-6)
    assert driven[-1, 0] - current.rear_axle.x == pytest.approx(10.0, abs=0.3)
    report = hybrid.generate_planner_report()
    assert isinstance(report, PolarisHybridPlannerReport)
    assert (report.driven_modes, report.driven_mode_ranks, report.braking_steps) == ([4.0], [5.0], [0.0])
    assert len(report.scoring_runtimes) == 1 and report.scoring_runtimes[0] > 0
    # the paper's planner drives the top mode into the vehicle
    top = _xy(pure.compute_trajectory(drive.planner_input(LAST)))
    np.testing.assert_allclose(top, _states_xy(plan_to_states(modes[0], current)), atol=1e-9)


def test_every_mode_leaves_the_road_so_it_brakes_along_the_best_path(checkpoint, monkeypatch):
    speed = 8.0
    radii = [15.0, 20.0, 25.0, 30.0, 35.0, 60.0]  # all turn left off the 6 m wide road within 4 s
    modes = [np.stack([r * np.sin(speed * T / r), r * (1 - np.cos(speed * T / r))], axis=1) for r in radii]
    # braking at 3 m/s^2 takes 10.7 m: along the widest turn the ego stays on the road, along the others not
    hybrid = _planner(PolarisHybridPlanner, checkpoint, map_api=road_map(lane_width=6.0), centerline_candidates=False)
    _force_network(monkeypatch, hybrid, modes, [2.0, 1.0, 0.5, 0.0, -0.5, -1.0])
    drive = Drive(speed=speed, agents=())
    current = drive.ego(LAST)
    trajectory = hybrid.compute_trajectory(drive.planner_input(LAST))
    expected = stopping_states(current, F, ConversionConfig(), along=plan_to_local(modes[5]))
    np.testing.assert_allclose(_xy(trajectory), _states_xy(expected), atol=1e-6)  # modes are smoothed together
    speeds = [s.dynamic_car_state.rear_axle_velocity_2d.x for s in trajectory.get_sampled_trajectory()]
    assert speeds[0] == pytest.approx(speed) and speeds[-1] == 0.0 and np.all(np.diff(speeds) <= 1e-9)
    final = _xy(trajectory)[-1] - [current.rear_axle.x, 0.0]
    travelled = speed**2 / (2 * ConversionConfig().stop_deceleration)
    assert final[1] == pytest.approx(60.0 * (1 - np.cos(travelled / 60.0)), abs=0.05)  # on the curve, not straight
    report = hybrid.generate_planner_report()
    assert (report.driven_modes, report.driven_mode_ranks, report.braking_steps) == ([5.0], [5.0], [1.0])
    assert report.centerline_steps == [0.0]


def test_every_mode_leaves_the_road_so_it_drives_along_the_route_lane_with_centerline_candidates(checkpoint, monkeypatch):
    speed = 8.0
    radii = [15.0, 20.0, 25.0, 30.0, 35.0, 60.0]  # all turn left off the 6 m wide road within 4 s
    modes = [np.stack([r * np.sin(speed * T / r), r * (1 - np.cos(speed * T / r))], axis=1) for r in radii]
    hybrid = _planner(PolarisHybridPlanner, checkpoint, map_api=road_map(lane_width=6.0))
    _force_network(monkeypatch, hybrid, modes, [2.0, 1.0, 0.5, 0.0, -0.5, -1.0])
    drive = Drive(speed=speed, agents=())
    current = drive.ego(LAST)
    driven = _xy(hybrid.compute_trajectory(drive.planner_input(LAST))) - [current.rear_axle.x, current.rear_axle.y]
    # not braking: a centerline candidate keeps going straight along the lane (the road's x axis)
    np.testing.assert_allclose(driven[:, 1], 0.0, atol=0.05)
    assert driven[-1, 0] > 8.0 * speed * 0.5
    report = hybrid.generate_planner_report()
    assert report.braking_steps == [0.0] and report.centerline_steps == [1.0]
    assert report.driven_modes[0] >= 6 and report.driven_mode_ranks == [6.0]


def test_without_a_drivable_area_it_drives_exactly_what_polaris_planner_drives(checkpoint, caplog):
    drive = Drive()
    no_area = road_map(with_lanes=False)
    hybrid = _planner(PolarisHybridPlanner, checkpoint, map_api=no_area)
    pure = _planner(PolarisPlanner, checkpoint, map_api=road_map(with_lanes=False))
    with caplog.at_level(logging.WARNING):
        for last in (21, 22):
            np.testing.assert_array_equal(_xy(hybrid.compute_trajectory(drive.planner_input(last))),
                                          _xy(pure.compute_trajectory(drive.planner_input(last))))
    assert "scoring failed" in caplog.text and "no drivable polygons" in caplog.text
    assert hybrid.scoring_failures == 2 and hybrid.fallback_count == 0
    assert hybrid.generate_planner_report().driven_mode_ranks == [0.0, 0.0]


def test_polaris_planner_drives_the_networks_top_mode_as_converted(checkpoint):
    """PolarisPlanner's plan is `plan_to_states` of the network's top mode on the same features."""
    drive = Drive(speed=7.0)
    planner = _planner(PolarisPlanner, checkpoint)
    planner_input = drive.planner_input(LAST)
    trajectory = planner.compute_trajectory(planner_input)

    features = planner._builder.get_features_from_simulation(planner_input, planner._initialization).sample()
    with torch.inference_mode():
        top = planner._model(collate([features])).top_mode().cartesian[0].float().numpy()
    np.testing.assert_array_equal(_xy(trajectory), _states_xy(plan_to_states(top, drive.ego(LAST))))


def test_settings_survive_pickling_and_bad_ones_are_refused(checkpoint):
    planner = PolarisHybridPlanner(checkpoint_path=str(checkpoint), probability_weight=0.3,
                                   agent_motion="predicted", scoring={"horizon_steps": 30},
                                   centerline_candidates=False, centerline={"speed_fractions": [0.4, 0.9]})
    restored = pickle.loads(pickle.dumps(planner))
    assert (restored.probability_weight, restored.agent_motion, restored.scoring.horizon_steps) == \
        (0.3, "predicted", 30)
    assert not restored.centerline_candidates and restored.centerline.speed_fractions == (0.4, 0.9)
    with pytest.raises(ValueError, match="agent_motion"):
        PolarisHybridPlanner(checkpoint_path=str(checkpoint), agent_motion="teleport")
    with pytest.raises(ValueError, match="probability_weight"):
        PolarisHybridPlanner(checkpoint_path=str(checkpoint), probability_weight=-1.0)


def test_the_config_builds_the_planner(checkpoint):
    from pathlib import Path

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    config = OmegaConf.load(Path(__file__).parents[3] / "config" / "planner" / "polaris_hybrid_planner.yaml")
    config.polaris_hybrid_planner.checkpoint_path = str(checkpoint)
    planner = instantiate(config.polaris_hybrid_planner)
    assert isinstance(planner, PolarisHybridPlanner) and planner.agent_motion == "constant_velocity"
    assert planner.centerline_candidates and planner.centerline.speed_fractions == (0.5, 0.8, 1.0)
    assert planner.probability_weight == 0.1 and planner.scoring.horizon_steps == 40


def test_a_new_initialization_reads_the_new_maps_drivable_area(checkpoint):
    hybrid = _planner(PolarisHybridPlanner, checkpoint)
    drive = Drive()
    hybrid.compute_trajectory(drive.planner_input(LAST))
    assert hybrid.scoring_failures == 0
    hybrid.initialize(initialization(road_map(with_lanes=False)))  # same place, a map without polygons
    hybrid.compute_trajectory(drive.planner_input(LAST))
    assert hybrid.scoring_failures == 1
