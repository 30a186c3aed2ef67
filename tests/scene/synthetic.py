"""A small hand-made scenario with every layer filled, built through the writer API, far from the
origin (~1e5 m plus fractional bits) so that any float32 step in the format would show."""

from __future__ import annotations

import numpy as np

from polaris_planner.scene import ScenarioBuilder
from polaris_planner.scene.schema import LightStatus, Scenario, TrackType

ORIGIN = np.array([123456.789012345678, 234567.890123456789])
LANE_WIDTH = 3.5
SPEED = 10.0
STEPS = 251  # 2 s history + 15 s simulated + 8 s future, both ends included
START_INDEX = 20
NO_SIMULATED_STEP = START_INDEX + 1  # a log ending at its start: nothing to simulate
T0_US = 1_600_000_000_000_000


def _line(x0: float, x1: float, y: float, points: int = 11) -> np.ndarray:
    xs = np.linspace(x0, x1, points)
    return ORIGIN + np.stack([xs, np.full_like(xs, y)], axis=1)


def _box(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return ORIGIN + np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def synthetic_builder(steps: int = STEPS, start_index: int = START_INDEX, token: str = "a1b2c3d4e5f60718") -> ScenarioBuilder:
    """Two eastbound two-lane road sections joined through a signalised junction, ego in the right lane."""
    builder = ScenarioBuilder(token, "following_lane_with_lead", "synthetic_log", "synthetic_map", source="test", seed=7)
    builder.set_timestamps(T0_US + 100_000 * np.arange(steps), start_index)
    times = 0.1 * np.arange(steps)
    ego_x = 10.0 + SPEED * times
    ego = np.stack([ORIGIN[0] + ego_x, np.full(steps, ORIGIN[1] - 1.75), np.zeros(steps)], axis=1)
    builder.set_ego(ego)
    for road, (x0, x1) in (("a", (0.0, 200.0)), ("b", (220.0, 420.0))):
        builder.add_lane(f"{road}1", centerline=_line(x0, x1, 1.75), width=LANE_WIDTH, roadblock_id=f"rb_{road}",
                         speed_limit=15.0, right_neighbor=f"{road}2",
                         predecessors=[] if road == "a" else ["c1"], successors=["c1"] if road == "a" else [])
        builder.add_lane(f"{road}2", centerline=_line(x0, x1, -1.75), width=LANE_WIDTH, roadblock_id=f"rb_{road}",
                         speed_limit=15.0, left_neighbor=f"{road}1",
                         predecessors=[] if road == "a" else ["c2"], successors=["c2"] if road == "a" else [])
    for name, y in (("c1", 1.75), ("c2", -1.75)):
        road = "1" if name == "c1" else "2"
        builder.add_lane(name, centerline=_line(200.0, 220.0, y, 5), width=LANE_WIDTH, roadblock_id="rb_c",
                         speed_limit=None, predecessors=[f"a{road}"], successors=[f"b{road}"], is_connector=True,
                         left_neighbor="c1" if name == "c2" else None, right_neighbor="c2" if name == "c1" else None)
    builder.add_roadblock("rb_a", ["a1", "a2"])
    builder.add_roadblock("rb_c", ["c1", "c2"])
    builder.add_roadblock("rb_b", ["b1", "b2"])
    builder.add_drivable_area("da", _box(-5.0, 425.0, -4.0, 4.0))
    builder.add_crosswalk("cw", _box(205.0, 210.0, -4.0, 4.0), lane_ids=["c1", "c2"])
    builder.add_stop_line("sl", _box(199.0, 200.0, -3.5, 0.0), lane_ids=["c2"])
    builder.add_intersection("ix", _box(200.0, 220.0, -4.0, 4.0))
    builder.add_carpark("cp", _box(50.0, 80.0, 5.0, 20.0))
    builder.add_pickup_dropoff("pd", _box(100.0, 120.0, -7.0, -4.0))
    status = np.where(np.arange(steps) < 120, LightStatus.GREEN, LightStatus.RED)
    builder.set_traffic_light("c2", status)
    builder.set_traffic_light("c1", LightStatus.UNKNOWN)
    lead = ego.copy()
    lead[:, 0] += 20.0
    builder.add_track("lead", TrackType.VEHICLE, (4.8, 2.0, 1.6), lead)
    walker = np.stack([np.full(steps, ORIGIN[0] + 207.0), ORIGIN[1] - 6.0 + 1.2 * times, np.full(steps, np.pi / 2)], axis=1)
    walker[: steps // 3] = np.nan  # appears a third of the way in
    builder.add_track("walker", "pedestrian", None, walker)
    cone = np.tile([ORIGIN[0] + 150.0, ORIGIN[1] + 3.8, 0.3], (steps, 1))
    builder.add_track("cone", TrackType.STATIC_OBJECT, (0.4, 0.4), cone, velocity=np.zeros((steps, 2)))
    builder.set_route(["rb_a", "rb_c", "rb_b"])
    return builder


def synthetic_scenario(**kwargs) -> Scenario:
    return synthetic_builder(**kwargs).build(require_simulation_length=kwargs.get("steps", STEPS) > NO_SIMULATED_STEP)
