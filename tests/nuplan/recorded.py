"""Small hand-built "recorded" logs through the writer API, shaped like converted real data: short,
their own ego vehicle, an on-ramp whose lane overlaps the main lane where it merges, a city map name
that several logs share while each has its own geometry."""

from __future__ import annotations

import numpy as np

from polaris_planner.scene import ScenarioBuilder
from polaris_planner.scene.schema import Scenario, TrackType, VehicleParameters

ORIGIN = np.array([512345.25, 4412345.75])
LANE_WIDTH = 3.5
SPEED = 10.0  # [m/s] the ego's constant speed along the main lane
HISTORY = 20
CITY = "city-a"
# A small car (4.08 x 1.73 m), not the devkit's Pacifica (5.18 x 2.30 m).
SMALL_CAR = VehicleParameters(
    length=4.08, width=1.73, height=1.5, wheelbase=2.55, rear_axle_to_center=1.29,
    front_length=3.33, rear_length=0.75, cog_position_from_rear_axle=1.2,
)
# The ramp's centerline: beside the main lane, then merging onto it (its polygon overlaps the main lane
# from x ~ 67 m on, where the ego starts: x = 70 m at the start).
RAMP = np.array([[0.0, -8.0], [40.0, -8.0], [70.0, -1.0], [130.0, -1.0]])


def _line(points: np.ndarray, offset: np.ndarray) -> np.ndarray:
    return ORIGIN + offset + np.asarray(points, dtype=np.float64)


def recorded_builder(
    steps: int, token: str = "0000000000000a01", map_name: str = CITY, shift: float = 0.0, ramp: bool = True
) -> ScenarioBuilder:
    """A log of `steps` steps (2 s of history) on an eastbound main lane; `shift` [m] moves the whole
    scene north (another scene of the same city, with its own geometry)."""
    offset = np.array([0.0, shift])
    builder = ScenarioBuilder(token, "unknown", f"log-{token}", map_name, source="recorded-test")
    builder.set_timestamps(1_700_000_000_000_000 + 100_000 * np.arange(steps), HISTORY)
    times = 0.1 * np.arange(steps)
    ego = np.stack([ORIGIN[0] + 50.0 + SPEED * times, np.full(steps, ORIGIN[1] + shift), np.zeros(steps)], axis=1)
    builder.set_ego(ego, vehicle=SMALL_CAR)
    # lanes given by their two ends, as converted maps often give straight ones
    builder.add_lane("main", centerline=_line([[0.0, 0.0], [130.0, 0.0]], offset), width=LANE_WIDTH, speed_limit=15.0,
                     successors=["main2"])
    builder.add_lane("main2", centerline=_line([[130.0, 0.0], [260.0, 0.0]], offset), width=LANE_WIDTH, speed_limit=15.0,
                     predecessors=["main", "ramp"] if ramp else ["main"])
    if ramp:
        builder.add_lane("ramp", centerline=_line(RAMP, offset), width=LANE_WIDTH, speed_limit=15.0, successors=["main2"])
    lead = ego.copy()
    lead[:, 0] += 25.0
    builder.add_track("lead", TrackType.VEHICLE, (4.5, 1.8, 1.5), lead)
    builder.set_route(["roadblock_main", "roadblock_main2"])  # the devkit's IDM planner needs >= 2
    return builder


def recorded_log(steps: int, **kwargs) -> Scenario:
    return recorded_builder(steps, **kwargs).build()
