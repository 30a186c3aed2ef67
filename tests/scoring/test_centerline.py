"""Route-following candidates on hand-made lanes: IDM toward the limit, behind a leader, before a red
light, and the stop, against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from polaris_planner.contract import MapElementType, TrafficLightState, empty_sample
from polaris_planner.scoring.centerline import CenterlineConfig, centerline_candidates, route_path
from polaris_planner.scoring.scene import AgentBoxes, EgoShape

DT, STEPS = 0.1, 80
SHAPE = EgoShape(length=5.0, width=2.0, rear_axle_to_center=1.5)  # the front is 4 m ahead of the rear axle
CONFIG = CenterlineConfig(speed_fractions=(0.5, 1.0), stop=True)


def road_sample(limit: float = 10.0, red_connector_from: float | None = None, route_y: float = 0.0,
                merge_at: float | None = None):
    """Lanes along +x in 20 m segments: the route lane at y = `route_y` from x = -20 to 180, and a
    parallel lane 3.5 m left of it, off the route or (`merge_at`) on it, the route lane then ending
    at x = `merge_at`; optionally the route's segment from `red_connector_from` is a red-lit lane
    connector."""
    starts = np.arange(-20.0, 180.0, 20.0)
    own = starts if merge_at is None else starts[starts < merge_at]
    rows = [(x0, route_y, True) for x0 in own] + [(x0, route_y + 3.5, merge_at is not None) for x0 in starts]
    sample = empty_sample(num_agents=1, num_map=len(rows), history=3, future=STEPS, points=20)
    for i, (x0, y, on_route) in enumerate(rows):
        sample.map_points_xy[i] = np.stack([np.linspace(x0, x0 + 20.0, 20), np.full(20, y)], axis=1)
        sample.map_points_valid[i] = True
        sample.map_valid[i] = True
        sample.map_on_route[i] = on_route
        sample.map_speed_limit[i] = limit
        sample.map_has_speed_limit[i] = True
        if on_route and red_connector_from is not None and x0 == red_connector_from:
            sample.map_type[i] = int(MapElementType.LANE_CONNECTOR)
            sample.map_traffic_light[i] = int(TrafficLightState.RED)
    return sample


def boxes(x: float, speed: float = 0.0, y: float = 0.0) -> AgentBoxes:
    """One 4 m x 2 m vehicle centred at (x, y), moving along +x, over the candidates' states."""
    t = np.arange(STEPS + 1) * DT
    xy = np.stack([x + speed * t, np.full(STEPS + 1, y)], axis=1)[None]
    return AgentBoxes(xy=xy, heading=np.zeros((1, STEPS + 1)), length=np.array([4.0]), width=np.array([2.0]),
                      static_object=np.array([False]))


NOBODY = AgentBoxes(np.zeros((0, STEPS + 1, 2)), np.zeros((0, STEPS + 1)), np.zeros(0), np.zeros(0),
                    np.zeros(0, dtype=bool))


def candidates(sample, agents, speed):
    path = route_path(sample, speed, STEPS * DT, CONFIG)
    return path, centerline_candidates(path, agents, SHAPE, speed, DT, STEPS, CONFIG)


def test_on_a_free_road_idm_approaches_each_target_speed_and_the_stop_brakes_at_its_rate():
    path, xy = candidates(road_sample(limit=10.0), NOBODY, speed=5.0)
    assert path.speed_limit == 10.0 and len(path.stops) == 0
    assert xy.shape == (3, STEPS, 2)
    np.testing.assert_allclose(xy[..., 1], 0.0, atol=1e-9)  # on the route lane's centerline
    speeds = np.diff(xy[..., 0], axis=1) / DT
    # target 5 m/s (0.5 x the limit) from 5 m/s: IDM holds it (1 - (v/v0)^4 = 0)
    np.testing.assert_allclose(speeds[0], 5.0, atol=1e-9)
    # target 10 m/s: accelerating, at most 1.5 m/s^2, never past the target
    assert 5.0 < speeds[1, -1] < 10.0 and np.all(np.diff(speeds[1]) <= 1.5 * DT + 1e-9)
    # the stop: 5 m/s at 3 m/s^2 stands after 5^2 / 6 m
    assert xy[2, -1, 0] == pytest.approx(25.0 / 6.0)


def test_it_follows_the_route_lane_not_the_nearer_lane_off_the_route():
    # the ego stands on the lane off the route (3.5 m left of the route lane): the candidates go to the route
    path, xy = candidates(road_sample(route_y=-3.5), NOBODY, speed=5.0)
    assert path.xy[0, 1] == pytest.approx(-3.5)
    np.testing.assert_allclose(xy[:, 10:, 1], -3.5, atol=1e-9)


def test_where_the_route_lane_ends_the_path_changes_into_the_lane_beside_it_before_the_end():
    path, xy = candidates(road_sample(merge_at=40.0), NOBODY, speed=8.0)
    arc = np.arange(len(path.xy)) * path.spacing
    # still on its own lane at first, then blended over 3 s x 8 m/s = 24 m into the lane 3.5 m left
    assert path.xy[0, 1] == pytest.approx(0.0, abs=1e-9) and path.xy[-1, 1] == pytest.approx(3.5, abs=1e-6)
    np.testing.assert_allclose(path.xy[arc >= 24.0, 1], 3.5, atol=1e-3)
    assert 0.0 < path.xy[arc == 12.0, 1][0] < 3.5 and np.all(np.diff(path.xy[:, 1]) >= -1e-9)
    # where its own lane goes on, the path stays in it (the route lane beside it is no reason to change)
    straight, _ = candidates(road_sample(merge_at=500.0), NOBODY, speed=8.0)
    np.testing.assert_allclose(straight.xy[:, 1], 0.0, atol=1e-9)


def test_behind_a_standing_vehicle_every_candidate_stops_short_of_it():
    # its back is at x = 38: the ego's front (rear axle + 4 m) must stay behind it
    _, xy = candidates(road_sample(), boxes(40.0), speed=8.0)
    assert np.all(xy[:, -1, 0] + 4.0 < 38.0)
    # IDM keeps about its standing gap (2 m) once stopped, and does not stop far short
    assert xy[1, -1, 0] + 4.0 == pytest.approx(36.0, abs=1.0)


def test_a_vehicle_in_the_next_lane_is_no_leader():
    _, alone = candidates(road_sample(), NOBODY, speed=8.0)
    _, beside = candidates(road_sample(), boxes(20.0, y=3.5), speed=8.0)
    np.testing.assert_array_equal(alone, beside)


def test_a_red_light_on_the_route_is_a_stop_line():
    path, xy = candidates(road_sample(red_connector_from=40.0), NOBODY, speed=8.0)
    assert path.stops.tolist() == [40.0]
    assert np.all(xy[:2, -1, 0] + 4.0 < 40.0) and xy[1, -1, 0] + 4.0 == pytest.approx(38.0, abs=1.0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="speed_fractions"):
        CenterlineConfig(speed_fractions=(0.5, 0.0))
    with pytest.raises(ValueError, match="cover"):
        centerline_candidates(route_path(road_sample(), 5.0, 8.0, CONFIG), boxes(40.0), SHAPE, 5.0, DT, STEPS + 5, CONFIG)
