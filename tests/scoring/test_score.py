"""The mode scorer on simple geometries, against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import box

from polaris_planner.scoring.scene import AgentBoxes, DrivableArea, EgoRollouts, EgoShape, LanePoints
from polaris_planner.scoring.score import score_modes
from polaris_planner.scoring.selection import choose_mode, network_rank

DT, STEPS = 0.1, 41  # 4 s
SHAPE = EgoShape(length=5.0, width=2.0, rear_axle_to_center=1.5)  # the front is 4 m ahead of the rear axle
ROAD = DrivableArea(box(-50.0, -4.0, 200.0, 4.0), np.zeros(3))


def straight(speeds, y_rate=0.0) -> EgoRollouts:
    """Rollouts along +x at constant speeds (K,), optionally drifting sideways at `y_rate` m/s."""
    speeds = np.asarray(speeds, dtype=float)[:, None]
    t = np.arange(STEPS) * DT
    zeros = np.zeros((len(speeds), STEPS))
    return EgoRollouts(x=speeds * t, y=zeros + y_rate * t, heading=zeros, speed=zeros + speeds,
                       acceleration=zeros, yaw_rate=zeros, dt=DT)


def lane(direction: float = 1.0, limit: float = 10.0) -> LanePoints:
    """A lane on the x axis, a point every metre, travelling towards +x (or -x)."""
    xy = np.stack([np.arange(-20.0, 150.0), np.zeros(170)], axis=1)
    return LanePoints(xy=xy, direction=np.tile([direction, 0.0], (170, 1)), speed_limit=np.full(170, limit),
                      on_route=np.ones(170, dtype=bool))


def agents(x, speed=0.0, static_object=False) -> AgentBoxes:
    """One 4 m x 2 m box on the lane centred at `x`, moving along +x."""
    t = np.arange(STEPS) * DT
    xy = np.stack([x + speed * t, np.zeros(STEPS)], axis=1)[None]
    return AgentBoxes(xy=xy, heading=np.zeros((1, STEPS)), length=np.array([4.0]), width=np.array([2.0]),
                      static_object=np.array([static_object]))


NOBODY = AgentBoxes(np.zeros((0, STEPS, 2)), np.zeros((0, STEPS)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))


def test_free_road_scores_progress_relative_to_the_best_mode():
    scores = score_modes(straight([8.0, 4.0]), SHAPE, NOBODY, lane(), ROAD)
    np.testing.assert_allclose(scores.progress, [1.0, 0.5])
    # the slower mode loses half its progress term: (5 * 0.5 + 5 + 4 + 2) / 16
    np.testing.assert_allclose(scores.score, [1.0, 13.5 / 16])
    assert scores.acceptable.all() and (scores.first_failure == STEPS).all()


def test_speeding_costs_the_integral_over_the_limit():
    scores = score_modes(straight([12.0]), SHAPE, NOBODY, lane(limit=10.0), ROAD)
    # 2 m/s over for 4 s: 1 - 8 / (2.23 * 4)
    assert scores.speed_limit[0] == pytest.approx(1 - 8 / (2.23 * 4))
    assert scores.score[0] == pytest.approx((5 + 5 + 4 * (1 - 8 / 8.92) + 2) / 16)


def test_hitting_a_standing_vehicle_zeroes_the_score_at_the_step_of_contact():
    # its rear is at x = 18; the ego's front (rear axle + 4 m) passes 18 at x = 14, reached at step 18
    scores = score_modes(straight([8.0, 2.0]), SHAPE, agents(20.0), lane(), ROAD)
    assert scores.collision.tolist() == [0.0, 1.0]
    assert scores.first_failure.tolist() == [18, STEPS]
    assert scores.score[0] == 0.0 and scores.score[1] > 0.0


def test_a_static_object_costs_half():
    scores = score_modes(straight([8.0]), SHAPE, agents(20.0, static_object=True), lane(), ROAD)
    assert scores.collision[0] == 0.5
    assert scores.score[0] == pytest.approx(0.5 * (5 + 0 + 4 + 2) / 16)  # and it breaks the TTC bound


def test_being_hit_from_behind_is_not_at_fault():
    # a faster agent starts behind the ego's rear axle and runs into it
    scores = score_modes(straight([2.0]), SHAPE, agents(-5.0, speed=8.0), lane(), ROAD)
    assert scores.collision[0] == 1.0


def side_swiper(ego_speed: float) -> AgentBoxes:
    """A 4 m x 2 m vehicle level with the ego's centre, 3 m to its left, closing in at 0.5 m/s: its side
    touches the ego's (2 m wide) after 2 s."""
    t = np.arange(STEPS) * DT
    xy = np.stack([1.5 + ego_speed * t, 3.0 - 0.5 * t], axis=1)[None]
    return AgentBoxes(xy=xy, heading=np.zeros((1, STEPS)), length=np.array([4.0]), width=np.array([2.0]),
                      static_object=np.array([False]))


def test_a_side_contact_is_at_fault_only_where_the_ego_is_not_within_its_lane():
    in_lane = score_modes(straight([5.0]), SHAPE, side_swiper(5.0), lane(), ROAD)
    assert in_lane.collision[0] == 1.0  # the devkit's lateral collision, ego in its lane: not at fault
    shifted = lane()
    off_lane = LanePoints(shifted.xy - [0.0, 1.0], shifted.direction, shifted.speed_limit, shifted.on_route)
    out = score_modes(straight([5.0]), SHAPE, side_swiper(5.0), off_lane, ROAD)  # 1 m off its lane's centre
    assert out.collision[0] == 0.0 and out.first_failure[0] == 20  # the sides meet after 2 s (step 20)


def test_a_head_on_contact_at_the_front_bumper_is_at_fault():
    # an oncoming vehicle in the ego's lane, 30 m ahead, at 5 m/s: the front bumpers meet
    t = np.arange(STEPS) * DT
    oncoming = AgentBoxes(xy=np.stack([30.0 - 5.0 * t, np.zeros(STEPS)], axis=1)[None], heading=np.full((1, STEPS), np.pi),
                          length=np.array([4.0]), width=np.array([2.0]), static_object=np.array([False]))
    scores = score_modes(straight([5.0]), SHAPE, oncoming, lane(), ROAD)
    # the ego's front (rear axle + 4 m) meets the agent's front (x = 28 - 5 t) when 5 t + 4 = 28 - 5 t: 2.4 s
    assert scores.collision[0] == 0.0 and scores.first_failure[0] == 24


def test_ttc_counts_an_agent_beside_the_ego_only_where_the_ego_is_not_within_its_lane():
    # level with the ego (its centre 2 m ahead of the ego's, 3.5 m ahead of the rear axle), moving
    # along with it and closing in sideways at 2 m/s for 0.5 s: its projection at 0.3 s reaches the ego,
    # but it stays more than 30 degrees off the ego's heading (35-45) and never touches it
    t = np.arange(STEPS) * DT
    xy = np.stack([3.5 + 5.0 * t, np.maximum(3.5 - 2.0 * t, 2.5)], axis=1)[None]
    beside = AgentBoxes(xy=xy, heading=np.zeros((1, STEPS)), length=np.array([4.0]), width=np.array([2.0]),
                        static_object=np.array([False]))
    in_lane = score_modes(straight([5.0]), SHAPE, beside, lane(), ROAD)
    assert (in_lane.ttc[0], in_lane.collision[0]) == (1.0, 1.0)
    shifted = lane()
    off_lane = LanePoints(shifted.xy - [0.0, 1.0], shifted.direction, shifted.speed_limit, shifted.on_route)
    assert score_modes(straight([5.0]), SHAPE, beside, off_lane, ROAD).ttc[0] == 0.0


@pytest.mark.parametrize("gap, ttc", [(9.0, 0.0), (12.0, 1.0)])
def test_time_to_collision_uses_constant_velocity_probes(gap, ttc):
    # the ego at 8 m/s closes on an agent at 6 m/s by 2 m/s: from a 9 m gap 1 m is left after 4 s, and
    # the 0.9 s probe (7.2 m against 5.4 m) closes 1.8 m; from 12 m, 4 m are left
    scores = score_modes(straight([8.0]), SHAPE, agents(4.0 + gap + 2.0, speed=6.0), lane(), ROAD)
    assert scores.collision[0] == 1.0 and scores.ttc[0] == ttc
    assert scores.score[0] == pytest.approx((5 + 5 * ttc + 4 + 2) / 16)


def test_leaving_the_road_and_driving_against_the_lane_are_multipliers():
    # drifting left at 2 m/s: the left corners (y + 1) pass 4.3 m when y = 3.3, i.e. after 1.65 s (step 17)
    scores = score_modes(straight([8.0, 8.0], y_rate=2.0), SHAPE, NOBODY, lane(), ROAD)
    assert scores.drivable.tolist() == [0.0, 0.0] and scores.first_failure.tolist() == [17, 17]
    backwards = score_modes(straight([1.5, 8.0]), SHAPE, NOBODY, lane(direction=-1.0), ROAD)
    # 1.5 m against the lane per second still counts as 1; 8 m as 0
    assert backwards.direction.tolist() == [1.0, 0.0]


def test_harsh_braking_is_uncomfortable():
    rollouts = straight([8.0, 8.0])
    acceleration = rollouts.acceleration.copy()
    acceleration[0, 5:] = -5.0  # beyond -4.05 m/s^2
    harsh = EgoRollouts(rollouts.x, rollouts.y, rollouts.heading, rollouts.speed, acceleration, rollouts.yaw_rate, DT)
    assert score_modes(harsh, SHAPE, NOBODY, lane(), ROAD).comfort.tolist() == [0.0, 1.0]


def test_choice_by_score_with_the_probability_breaking_ties():
    scores = score_modes(straight([8.0, 8.0, 2.0]), SHAPE, NOBODY, lane(), ROAD)
    probabilities = np.array([0.2, 0.5, 0.3])
    assert choose_mode(scores, probabilities, 0.1).index == 1  # modes 0 and 1 score alike
    assert choose_mode(scores, probabilities, 0.0).index == 0  # score only: the first best
    # a weight as large as the score lets the network's top mode win against a better score
    assert choose_mode(scores, np.array([0.1, 0.1, 0.8]), 1.0).index == 2
    assert network_rank(probabilities, 0) == 2 and network_rank(probabilities, 1) == 0


def test_when_no_mode_is_acceptable_the_one_that_fails_last_is_chosen():
    scores = score_modes(straight([8.0, 4.0, 6.0]), SHAPE, agents(20.0), lane(), ROAD)
    assert not scores.acceptable.any()
    choice = choose_mode(scores, np.array([0.6, 0.1, 0.3]), 0.1)
    assert choice.index == 1 and not choice.acceptable  # the slowest reaches the vehicle last


def test_drivable_area_reads_ego_frame_points_through_the_origin_pose():
    area = DrivableArea(box(100.0, 0.0, 110.0, 10.0), np.array([100.0, 0.0, np.pi / 2]))  # ego faces +y
    # ego-frame (5, -5) is global (105, 5): inside; (5, 5) is global (95, 5): 5 m outside
    np.testing.assert_allclose(area.outside_distance(np.array([[5.0, -5.0], [5.0, 5.0]])), [0.0, 5.0])
