"""Configuration of the world generator: drivers, the expert, traffic, perception noise, checks.

Defaults are chosen so that the expert stays well inside nuPlan's comfort bounds (which the sanity
checks then verify with nuPlan's own numbers, `ComfortBounds`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Tuple

import numpy as np


@dataclass(frozen=True)
class ComfortBounds:
    """nuPlan's `ego_is_comfortable` bounds (see docs/worlds.md and the metrics reference)."""

    min_lon_accel: float = -4.05
    max_lon_accel: float = 2.40
    max_abs_lat_accel: float = 4.89
    max_abs_jerk: float = 8.37
    max_abs_lon_jerk: float = 4.13
    max_abs_yaw_rate: float = 0.95
    max_abs_yaw_accel: float = 1.93


@dataclass(frozen=True)
class DriverParams:
    """A longitudinal controller (IDM+: min of free-road and interaction terms) and curve-speed model."""

    max_accel: float = 1.5  # m/s^2, IDM a
    comfort_decel: float = 2.0  # m/s^2, IDM b
    max_decel: float = 6.0  # m/s^2, hard floor of the command
    time_headway: float = 1.4  # s, IDM T
    min_gap: float = 2.5  # m, IDM s0 (to vehicles)
    stop_gap: float = 1.0  # m, IDM s0 to stop lines, crosswalk edges and lane ends
    exponent: float = 4.0  # IDM delta
    speed_factor: float = 0.95  # desired fraction of the speed limit
    max_jerk: float = 50.0  # m/s^3 (effectively none for traffic)
    lat_accel: float = 2.5  # m/s^2, curve speed bound
    yaw_rate: float = 0.7  # rad/s, curve speed bound
    yaw_accel: float = 1.2  # rad/s^2, bound on v^2 |dkappa/ds|
    profile_decel: float = 1.2  # m/s^2, deceleration assumed when slowing for limits and curves ahead
    overspeed_gain: float = 1.5  # 1/s, braking per m/s above the desired speed
    yellow_decel: float = 2.5  # m/s^2: stop at yellow when this suffices, else go on


@dataclass(frozen=True)
class LaneChangeParams:
    duration: float = 4.0  # s of a lane change at the current speed
    min_duration: float = 2.0  # s: never shorter, even where the lane is about to end
    min_length: float = 14.0  # m
    max_length: float = 70.0  # m
    front_headway: float = 0.8  # s to the new leader
    rear_headway: float = 1.0  # s from the new follower
    forced_front_headway: float = 0.5  # s: the same when the lane ends or leaves the route (zipper merging)
    forced_rear_headway: float = 0.6  # s (never less than rear_headway in front of the ego)
    min_gap: float = 6.0  # m, both ways
    closing_horizon: float = 3.0  # s over which a faster follower's closing speed must still leave the gap
    blocked_distance: float = 45.0  # m: a stationary object nearer than this ahead blocks the lane
    required_distance: float = 200.0  # m before a lane ends (or leaves the route) where drivers move over
    required_time: float = 12.0  # s: ... or this long before it at the current speed, if farther
    decision_period: int = 2  # steps between decisions


@dataclass(frozen=True)
class LaneReturnParams:
    """How the expert rejoins its lane from off it (only the any-state expert, worlds/expert.py): a
    blend like a lane change's, over `duration` seconds at the current speed."""

    duration: float = 3.0  # s
    min_length: float = 8.0  # m (from standstill)
    max_length: float = 60.0  # m
    # s: the plan turns as the path does this long ahead (0: with the path). A tracked plan lags: the
    # devkit's LQR tracker follows a change of curvature about a second late (WorldExpertPlanner).
    tracking_lead: float = 0.0


@dataclass(frozen=True)
class ExpertConfig:
    """The ego: a cautious, smooth driver; its jerk limit keeps nuPlan's comfort bounds."""

    driver: DriverParams = field(
        default_factory=lambda: DriverParams(
            max_accel=1.4,
            comfort_decel=1.8,
            max_decel=3.6,
            time_headway=1.5,
            min_gap=3.0,
            stop_gap=1.2,
            speed_factor=0.97,
            max_jerk=3.0,
            lat_accel=2.6,
            yaw_rate=0.7,
            yaw_accel=1.1,
            profile_decel=1.0,
            overspeed_gain=1.2,
            yellow_decel=2.2,
        )
    )
    # The ego merges politely (its own headway to a new leader stays at the comfortable value)
    # and never squeezes a lane change into less than 3.7 s (lateral jerk and acceleration bounds).
    lane_change: LaneChangeParams = field(default_factory=lambda: LaneChangeParams(forced_front_headway=0.8, min_duration=3.7))
    lane_return: LaneReturnParams = field(default_factory=LaneReturnParams)
    prediction_horizons: Tuple[float, ...] = (1.0, 2.0, 3.0)  # s ahead at which crossing conflicts are checked
    yield_margin: float = 1.5  # s: a conflict counts if the ego would arrive within this of the other


@dataclass(frozen=True)
class TrafficConfig:
    """Other road users."""

    speed_factor_range: Tuple[float, float] = (0.75, 0.98)
    headway_range: Tuple[float, float] = (1.1, 1.8)
    max_accel_range: Tuple[float, float] = (1.0, 2.0)
    lane_change: LaneChangeParams = field(default_factory=lambda: LaneChangeParams(decision_period=5))
    wish_share: float = 0.15  # of vehicles placed on multi-lane roads that want to change lanes at some point
    wish_time: Tuple[float, float] = (0.0, 20.0)  # s: when that wish arises
    lookahead: float = 80.0  # m along the path within which obstacles are considered
    placement_radius: float = 400.0  # m from the ego beyond which no traffic is placed (it would never meet it)
    lateral_margin: float = 0.4  # m added to half widths when deciding whether a box is in a path's way
    pedestrian_speed_range: Tuple[float, float] = (1.1, 1.6)
    pedestrian_clearance: float = 1.0  # s: vehicles must be able to stop this early for a pedestrian to step out
    pedestrian_assumed_decel: float = 2.5  # m/s^2 pedestrians expect vehicles to be able to stop with
    pedestrian_margin: float = 3.0  # m more that they leave

    def pedestrian_stopping_distance(self, speed: np.ndarray) -> np.ndarray:
        """Distance a vehicle at `speed` must still be from a crosswalk for a pedestrian to step out."""
        return speed**2 / (2.0 * self.pedestrian_assumed_decel) + speed * self.pedestrian_clearance + self.pedestrian_margin


@dataclass(frozen=True)
class PerceptionConfig:
    """Optional perception-like imperfections applied to the logged tracks (not to the simulation)."""

    position_noise: float = 0.0  # m, std of per-step box-centre noise
    heading_noise: float = 0.0  # rad, std
    velocity_noise: float = 0.0  # m/s, std
    dropout_rate: float = 0.0  # per track and second: rate of short disappearances
    dropout_duration: Tuple[float, float] = (0.3, 1.5)  # s
    perception_range: Optional[float] = None  # m: tracks farther from the ego are not observed


@dataclass(frozen=True)
class RealismConfig:
    """What recorded logs look like and our worlds do not (docs/worlds.md, "Log realism").

    Applied to the finished, checked scenario as observation-side changes (`worlds/observation.py`):
    the simulation, the expert and the checks run on the true world. Each `*_share` is the chance per
    scenario of that property; all are 0 (off) by default, so default worlds stay what they were.
    """

    unknown_speed_limit_share: float = 0.0  # every lane's speed limit is unknown (None)
    hidden_light_share: float = 0.0  # light states UNKNOWN in the log; traffic still obeys them
    light_reveal_steps: int = 80  # steps before an unexplained red-light stop of the ego whose states stay visible
    light_stop_reach: float = 3.0  # m from the front bumper to a red stop line: the ego is first in line
    resample_share: float = 0.0  # lane polylines stored at a spacing drawn from `spacing_range`
    spacing_range: Tuple[float, float] = (0.5, 3.0)  # m between stored points
    split_share: float = 0.0  # lanes cut into serial pieces (new lanes and roadblocks) of `split_length_range`
    split_length_range: Tuple[float, float] = (5.0, 60.0)  # m per piece
    width_variation_share: float = 0.0  # roadblocks' outer boundaries move inward along the lane
    max_narrowing: float = 0.5  # m, the most an outer boundary moves in
    width_wavelength_range: Tuple[float, float] = (20.0, 120.0)  # m of one narrowing and widening
    clutter_share: float = 0.0  # static objects (cones, bollards, parked cars) just off the kerb
    clutter_per_100m: float = 6.0  # per 100 m of road edge, within `realism_radius` of the ego's start
    crowd_share: float = 0.0  # extra pedestrians standing and walking on the sidewalks
    crowd_per_100m: float = 8.0  # per 100 m of road edge, within `realism_radius` of the ego's start
    realism_radius: float = 120.0  # m
    short_track_share: float = 0.0  # tracks observed only over part of the log (they appear and vanish)
    short_track_fraction: float = 0.3  # of the tracks of such a scenario
    short_track_duration: Tuple[float, float] = (2.0, 12.0)  # s a short track is observed

    def __post_init__(self) -> None:
        for name in ("unknown_speed_limit_share", "hidden_light_share", "resample_share", "split_share",
                     "width_variation_share", "clutter_share", "crowd_share", "short_track_share", "short_track_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"RealismConfig.{name} must lie in [0, 1], got {value}")
        for name in ("spacing_range", "split_length_range", "width_wavelength_range", "short_track_duration"):
            low, high = getattr(self, name)
            if not 0.0 < low <= high:
                raise ValueError(f"RealismConfig.{name} must be 0 < low <= high, got {(low, high)}")

    @property
    def enabled(self) -> bool:
        return any(getattr(self, name) > 0.0 for name in (
            "unknown_speed_limit_share", "hidden_light_share", "resample_share", "split_share",
            "width_variation_share", "clutter_share", "crowd_share", "short_track_share"))


@dataclass(frozen=True)
class BehaviourThresholds:
    """What counts as each scenario type's defining behaviour (tested on every generated scenario)."""

    stopped_speed: float = 0.3  # m/s
    moving_speed: float = 2.0  # m/s
    lead_distance: float = 40.0  # m ahead within the ego's lane corridor
    lane_corridor: float = 1.8  # m half width of that corridor
    turn_angle: float = 1.05  # rad (60 deg) of heading change for a turn
    straight_angle: float = 0.5  # rad of heading change allowed for a straight traversal
    high_lateral_accel: float = 1.5  # m/s^2
    high_speed: float = 15.0  # m/s
    low_speed: float = 4.0  # m/s: slow but moving
    near_vehicles: int = 6
    near_radius: float = 20.0  # m
    stationary_duration: float = 5.0  # s
    long_vehicle_length: float = 10.0  # m
    long_vehicle_duration: float = 3.0  # s
    pedestrian_distance: float = 20.0  # m from the ego to a pedestrian on a crosswalk


@dataclass(frozen=True)
class WorldConfig:
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    realism: RealismConfig = field(default_factory=RealismConfig)
    comfort: ComfortBounds = field(default_factory=ComfortBounds)
    behaviour: BehaviourThresholds = field(default_factory=BehaviourThresholds)
    max_attempts: int = 12  # sub-seeds tried before giving up on a scenario
    offset_range: Tuple[float, float] = (5.0e4, 1.5e5)  # m, |global offset| per axis
    map_spacing: float = 1.0  # m between stored polyline points
    max_curvature: float = 0.22  # 1/m the ego path may reach (Pacifica steering lock ~ 0.2-0.25)
    max_curvature_rate: float = 0.4  # 1/(m s) the ego path may reach
    min_progress: float = 5.0  # m the ego must travel over the whole log
