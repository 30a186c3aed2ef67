"""The tests' synthetic data, in one module: scenario files, network samples, tiny networks, AV2 files.

- Scenario files (`synthetic_builder`, `synthetic_scenario`): a small hand-made scenario with every layer
  filled, built through the writer API, far from the origin (~1e5 m plus fractional bits) so that any
  float32 step in the format would show.
- Network worlds (`random_world`, `world_to_sample`, `scene_samples`, `tiny_config`): a small world in
  GLOBAL coordinates turned into contract samples exactly as a feature builder would (float64 frame
  change, then float32), for the network tests.
- Training samples (`straight_sample`, `handful`, `tiny_model_config`, `tiny_checkpoint`,
  `write_scenarios`): tiny hand-made samples and a network of a few thousand parameters with the nuPlan
  sequence lengths, for fast training, evaluation and demo tests.
- An Argoverse 2 scenario (`write_av2_scenario`, `av2_scenario_records`) written in the challenge's file
  layout, with known answers. Local layout (before the global offset/rotation): lanes run along +x at
  y = 0 and y = 3.5 (vehicle), y = -3 (bike), one intersection lane at y = 7 and one vehicle lane 400 m
  away; one crosswalk across the road at x = 20. Tracks (current step `AV2_CURRENT_STEP` = 49):
    F      focal vehicle at (0, 0) driving +x at 10 m/s, all 110 steps
    S      scored vehicle on the second lane, all 110 steps
    P      pedestrian at (5, -1.5), observed steps 30..60 only
    STATIC static object at (10, 1), all steps
    FAR    vehicle 200 m away (outside the radius)
    GONE   vehicle observed steps 0..40 only (absent at the current step)
    OFF    vehicle 30 m beside the road (an outlier: > 5 m from every lane point)
    OFFS   scored vehicle 30 m beside the road (kept: scored agents are never dropped)
"""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, Iterator, List, Tuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from polaris_planner.checkpoints import save_checkpoint
from polaris_planner.contract import AgentType, MapElementType, PolarisSample, empty_sample
from polaris_planner.features.config import FeatureConfig
from polaris_planner.geometry.polar import heading_to_local, rotate_vectors, rotation_matrix, to_local_frame, wrap_angle
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.polaris import Polaris
from polaris_planner.scene import ScenarioBuilder
from polaris_planner.scene.schema import LightStatus, Scenario, TrackType
from polaris_planner.scene.storage import save_scenario
from polaris_planner.time_sampling import (
    AV2_FUTURE,
    AV2_HISTORY,
    DT,
    FUTURE_STEPS,
    HISTORY_STEPS,
    SIMULATION_STEPS,
    STEP_US,
)


# ---------------------------------------------------------------------------------- scenario files

ORIGIN = np.array([123456.789012345678, 234567.890123456789])
LANE_WIDTH = 3.5
SPEED = 10.0
STEPS = HISTORY_STEPS + SIMULATION_STEPS + FUTURE_STEPS + 1  # 251: 2 s history, 15 s simulated, 8 s future
START_INDEX = HISTORY_STEPS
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
    builder.set_timestamps(T0_US + STEP_US * np.arange(steps), start_index)
    times = DT * np.arange(steps)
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
    """`synthetic_builder(**kwargs)` built (checked as simulatable unless it ends at its start)."""
    return synthetic_builder(**kwargs).build(require_simulation_length=kwargs.get("steps", STEPS) > NO_SIMULATED_STEP)


# ---------------------------------------------------------------------------------- network worlds

@dataclass
class World:
    """Agents (index 0 = ego) over history + future steps and map polylines, all global float64."""

    pose: np.ndarray  # (A, T + F, 3) x, y, heading
    velocity: np.ndarray  # (A, T + F, 2)
    valid: np.ndarray  # (A, T + F) bool
    agent_type: np.ndarray  # (A,)
    size: np.ndarray  # (A, 2)
    points: np.ndarray  # (M, P, 2)
    points_valid: np.ndarray  # (M, P)
    map_type: np.ndarray  # (M,)
    on_route: np.ndarray  # (M,)
    speed_limit: np.ndarray  # (M,)
    traffic_light: np.ndarray  # (M,)
    history: int

    def transformed(self, dx: float, dy: float, angle: float) -> "World":
        """The same scene with the whole world (ego included) rotated by `angle` and then shifted."""
        rot = rotation_matrix(angle)
        pose = self.pose.copy()
        pose[..., :2] = self.pose[..., :2] @ rot.T + (dx, dy)
        pose[..., 2] = wrap_angle(self.pose[..., 2] + angle)
        return replace(
            self, pose=pose, velocity=self.velocity @ rot.T, points=self.points @ rot.T + (dx, dy)
        )


def random_world(
    rng: np.random.Generator, agents: int, elements: int, history: int, future: int, points: int,
    origin: tuple[float, float] = (0.0, 0.0),
) -> World:
    """Agents on gently curving constant-speed paths around `origin`, straight/curved lane polylines."""
    steps = history + future
    dt = DT
    start = rng.uniform(-40, 40, size=(agents, 2)) + origin
    start[0] = origin
    heading0 = rng.uniform(-np.pi, np.pi, size=agents)
    speed = rng.uniform(0.0, 12.0, size=agents)
    yaw_rate = rng.uniform(-0.3, 0.3, size=agents)
    t = np.arange(steps) * dt
    heading = heading0[:, None] + yaw_rate[:, None] * t
    velocity = speed[:, None, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    xy = start[:, None, :] + np.cumsum(velocity * dt, axis=1)
    pose = np.concatenate([xy, wrap_angle(heading)[..., None]], axis=-1)
    valid = np.ones((agents, steps), dtype=bool)
    if agents > 2:  # a late-appearing agent and one that leaves early
        valid[1, : history // 2] = False
        valid[2, history + future // 2 :] = False
    lane_start = rng.uniform(-60, 60, size=(elements, 2)) + origin
    lane_heading = rng.uniform(-np.pi, np.pi, size=elements)
    curvature = rng.uniform(-0.02, 0.02, size=elements)
    s = np.arange(points) * 2.0
    angles = lane_heading[:, None] + curvature[:, None] * s
    steps_xy = 2.0 * np.stack([np.cos(angles), np.sin(angles)], -1)
    lane_points = lane_start[:, None, :] + np.cumsum(steps_xy, axis=1)
    points_valid = np.ones((elements, points), dtype=bool)
    if elements > 1:
        points_valid[1, points - 3 :] = False  # a shorter polyline
    return World(
        pose=pose,
        velocity=velocity,
        valid=valid,
        agent_type=rng.integers(0, 4, size=agents),
        size=np.tile([4.5, 2.0], (agents, 1)),
        points=lane_points,
        points_valid=points_valid,
        map_type=rng.integers(0, 3, size=elements),
        on_route=rng.random(elements) < 0.5,
        speed_limit=rng.uniform(5, 20, size=elements),
        traffic_light=rng.integers(0, 4, size=elements),
        history=history,
    )


def world_to_sample(world: World) -> PolarisSample:
    """Contract sample in the ego frame at the current (last history) step, float64 then float32."""
    agents, steps, _ = world.pose.shape
    history = world.history
    elements, points, _ = world.points.shape
    sample = empty_sample(agents, elements, history, steps - history, points)
    origin = world.pose[0, history - 1]
    local = to_local_frame(world.pose[..., :2], origin)
    heading = heading_to_local(world.pose[..., 2], float(origin[2]))
    velocity = rotate_vectors(world.velocity, -float(origin[2]))
    hist_valid = world.valid[:, :history]
    sample.agent_history_xy[:] = np.where(hist_valid[..., None], local[:, :history], 0.0)
    sample.agent_history_heading[:] = np.where(hist_valid, heading[:, :history], 0.0)
    sample.agent_history_velocity[:] = np.where(hist_valid[..., None], velocity[:, :history], 0.0)
    sample.agent_history_valid[:] = hist_valid
    sample.agent_type[:] = world.agent_type
    sample.agent_size[:] = world.size
    last = history - 1 - np.argmax(hist_valid[:, ::-1], axis=1)
    rows = np.arange(agents)
    sample.agent_keypoint_xy[:] = local[rows, last]
    sample.agent_keypoint_heading[:] = heading[rows, last]
    sample.agent_valid[:] = hist_valid.any(axis=1)
    map_local = to_local_frame(world.points, origin)
    sample.map_points_xy[:] = np.where(world.points_valid[..., None], map_local, 0.0)
    sample.map_points_valid[:] = world.points_valid
    sample.map_type[:] = world.map_type
    sample.map_on_route[:] = world.on_route
    sample.map_speed_limit[:] = world.speed_limit
    sample.map_has_speed_limit[:] = True
    sample.map_traffic_light[:] = world.traffic_light
    mid = points // 2
    sample.map_keypoint_xy[:] = map_local[:, mid]
    direction = map_local[:, mid + 1] - map_local[:, mid - 1]
    sample.map_keypoint_heading[:] = np.arctan2(direction[:, 1], direction[:, 0])
    sample.map_valid[:] = True
    fut_valid = world.valid[:, history:]
    sample.target_xy[:] = np.where(fut_valid[..., None], local[:, history:], 0.0)
    sample.target_heading[:] = np.where(fut_valid, heading[:, history:], 0.0)
    sample.target_valid[:] = fut_valid
    sample.agent_scored[:] = True
    return sample


def tiny_config(**overrides) -> PolarisConfig:
    """A small, fast nuPlan-style config for the network tests (widths cut, every component kept, short
    sequences: 6 history and 8 future steps; `tiny_model_config` keeps the nuPlan lengths)."""
    values = dict(
        hidden_dim=32, num_heads=4, relative_ff_dim=64, decoder_ff_dim=64, head_hidden_dim=64,
        score_hidden_dim=16, agent_mlp_dim=16, lane_point_dim=32, lane_pool_dim=32, history_steps=6,
        future_steps=8, encoder_layers=2, mamba_layers=1, map_attributes=True,
    )
    values.update(overrides)
    return PolarisConfig(**values)


def scene_samples(config, count: int, agents: int = 5, elements: int = 6, points: int = 7, seed: int = 0):
    """`count` random contract samples matching `config`'s history and future lengths."""
    rng = np.random.default_rng(seed)
    return [
        world_to_sample(random_world(rng, agents, elements, config.history_steps, config.future_steps, points))
        for _ in range(count)
    ]


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one thread: the test models are tiny, and on a shared 2-core machine a second
    OpenMP thread that waits for a busy core makes every small op slower, not faster."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


# -------------------------------------------------------------------------------- training samples

FEATURES = FeatureConfig()  # T = 21, F = 80, as the nuPlan preset


def tiny_model_config(**overrides) -> PolarisConfig:
    """A network a few thousand parameters small, with the nuPlan sequence lengths (training, evaluation and
    demo tests)."""
    small = dict(
        hidden_dim=16, num_heads=2, relative_ff_dim=16, decoder_ff_dim=16, head_hidden_dim=16,
        score_hidden_dim=8, agent_mlp_dim=8, lane_point_dim=8, lane_pool_dim=16, dropout=0.0, drop_path=0.0,
        encoder_layers=1, mamba_layers=1, mamba_d_state=4, decoder_cross_blocks=1, decoder_self_blocks=1,
        refinement_stages=1, refinement_layers=1, refinement_self_blocks=1,
    )
    small.update(overrides)
    return PolarisConfig.nuplan(**small)


def straight_sample(speed: float, lateral: float = 0.0) -> PolarisSample:
    """Ego driving straight along +x at `speed` (m/s) with one lane under it and one agent ahead."""
    t_hist = (np.arange(FEATURES.history_length) - FEATURES.history_steps) * DT
    t_fut = np.arange(1, FEATURES.future_steps + 1) * DT
    sample = empty_sample(2, 2, FEATURES.history_length, FEATURES.future_steps, FEATURES.points_per_element)
    sample.agent_valid[:] = True
    sample.agent_history_valid[:] = True
    sample.agent_type[:] = int(AgentType.VEHICLE)
    sample.agent_size[:] = [4.5, 2.0]
    sample.agent_history_xy[0, :, 0] = speed * t_hist
    sample.agent_history_velocity[0, :, 0] = speed
    sample.agent_history_xy[1, :, 0] = 20.0 + speed * t_hist
    sample.agent_history_xy[1, :, 1] = lateral
    sample.agent_history_velocity[1, :, 0] = speed
    sample.agent_keypoint_xy[:] = sample.agent_history_xy[:, -1]
    sample.target_valid[:] = True
    sample.target_xy[0, :, 0] = speed * t_fut
    sample.target_xy[1, :, 0] = 20.0 + speed * t_fut
    sample.target_xy[1, :, 1] = lateral
    sample.agent_scored[:] = True
    sample.map_valid[:] = True
    sample.map_points_valid[:] = True
    sample.map_type[:] = int(MapElementType.LANE)
    sample.map_points_xy[0, :, 0] = np.linspace(-20.0, 80.0, FEATURES.points_per_element)
    sample.map_points_xy[1, :, 0] = np.linspace(-20.0, 80.0, FEATURES.points_per_element)
    sample.map_points_xy[1, :, 1] = 3.5
    sample.map_on_route[0] = True
    sample.map_keypoint_xy[:] = sample.map_points_xy[:, FEATURES.points_per_element // 2]
    return sample


def handful(count: int = 8) -> List[PolarisSample]:
    """`count` straight-driving samples of different speeds, the other agent alternately left and right."""
    return [straight_sample(2.0 + 1.5 * i, lateral=(-1) ** i * 0.5) for i in range(count)]


def tiny_checkpoint(path: Path, **overrides) -> Path:
    """A randomly initialised tiny network saved as an exported checkpoint."""
    torch.manual_seed(0)
    config = tiny_model_config(**overrides)
    return save_checkpoint(path, Polaris(config).state_dict(), config, FEATURES, {"trained_on": "nothing (random test weights)"})


def tiny_scenario(index: int) -> Scenario:
    """A short valid scenario (straight road, lead vehicle) with a token of its own."""
    return synthetic_builder(token=f"{index + 1:016x}").build()


def write_scenarios(folder: Path, count: int) -> List[Path]:
    """`count` tiny scenarios saved as scenario files in `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    return [save_scenario(tiny_scenario(i), folder / f"tiny{i}.polaris.npz") for i in range(count)]


# ------------------------------------------------------------------------------------- Argoverse 2

AV2_SCENARIO_ID = "00000000-synthetic-scenario"
AV2_STEPS = AV2_HISTORY.num_steps + AV2_FUTURE.num_steps  # 110
AV2_CURRENT_STEP = AV2_HISTORY.num_steps - 1  # 49
AV2_OFFSET = np.array([12345.678, -54321.125])
AV2_ROTATION = 0.7  # rad, the local layout's x axis in the global frame


def av2_to_global(xy: np.ndarray, offset: np.ndarray = AV2_OFFSET, rotation: float = AV2_ROTATION) -> np.ndarray:
    """Local layout points (K, 2) in the global frame: rotated by `rotation`, then shifted by `offset`."""
    c, s = math.cos(rotation), math.sin(rotation)
    xy = np.asarray(xy, dtype=np.float64)
    return xy @ np.array([[c, s], [-s, c]]) + offset


def _av2_track(track_id: str, object_type: str, category: int, start: Tuple[float, float], velocity: Tuple[float, float],
           steps: range) -> List[Dict]:
    rows = []
    for t in steps:
        local = np.array(start) + np.array(velocity) * (t - AV2_CURRENT_STEP) * DT
        heading = math.atan2(velocity[1], velocity[0]) if any(velocity) else 0.3
        rows.append({
            "track_id": track_id, "object_type": object_type, "object_category": category, "timestep": t,
            "local_xy": local, "local_heading": heading, "local_velocity": np.array(velocity, dtype=np.float64),
        })
    return rows


def av2_track_rows() -> List[Dict]:
    """Rows in the local layout; `write_av2_scenario` turns them global."""
    full = range(AV2_STEPS)
    return (
        _av2_track("F", "vehicle", 3, (0.0, 0.0), (10.0, 0.0), full)
        + _av2_track("S", "vehicle", 2, (-8.0, 3.5), (9.0, 0.0), full)
        + _av2_track("P", "pedestrian", 1, (5.0, -1.5), (0.0, 1.2), range(30, 61))
        + _av2_track("STATIC", "static", 0, (10.0, 1.0), (0.0, 0.0), full)
        + _av2_track("FAR", "vehicle", 1, (200.0, 0.0), (5.0, 0.0), full)
        + _av2_track("GONE", "vehicle", 0, (-20.0, 0.0), (5.0, 0.0), range(0, 41))
        + _av2_track("OFF", "vehicle", 1, (0.0, -30.0), (5.0, 0.0), full)
        + _av2_track("OFFS", "bus", 2, (-10.0, -30.0), (5.0, 0.0), full)
    )


def _av2_points(xy: np.ndarray, z: float = 1.0) -> List[Dict[str, float]]:
    return [{"x": float(x), "y": float(y), "z": z} for x, y in xy]


def _av2_lane(lane_id: int, y: float, x0: float, x1: float, lane_type: str = "VEHICLE", intersection: bool = False,
          offset: np.ndarray = AV2_OFFSET, rotation: float = AV2_ROTATION) -> Dict:
    left = av2_to_global(np.array([[x0, y + 1.75], [0.5 * (x0 + x1), y + 1.75], [x1, y + 1.75]]), offset, rotation)
    right = av2_to_global(np.array([[x0, y - 1.75], [x1, y - 1.75]]), offset, rotation)
    return {
        "id": lane_id, "lane_type": lane_type, "is_intersection": intersection,
        "left_lane_boundary": _av2_points(left), "right_lane_boundary": _av2_points(right),
        "left_lane_mark_type": "DASHED_WHITE", "right_lane_mark_type": "SOLID_WHITE",
        "left_neighbor_id": None, "right_neighbor_id": None, "predecessors": [], "successors": [lane_id + 1],
    }


def av2_map_document(offset: np.ndarray = AV2_OFFSET, rotation: float = AV2_ROTATION) -> Dict:
    lanes = [
        _av2_lane(10, 0.0, -100.0, 100.0, offset=offset, rotation=rotation),
        _av2_lane(20, 3.5, -100.0, 100.0, offset=offset, rotation=rotation),
        _av2_lane(30, -3.0, -100.0, 100.0, "BIKE", offset=offset, rotation=rotation),
        _av2_lane(40, 7.0, -20.0, 20.0, intersection=True, offset=offset, rotation=rotation),
        _av2_lane(50, 0.0, 400.0, 450.0, offset=offset, rotation=rotation),
    ]
    edge1 = av2_to_global(np.array([[18.0, -6.0], [18.0, 9.0]]), offset, rotation)
    edge2 = av2_to_global(np.array([[22.0, -6.0], [22.0, 9.0]]), offset, rotation)
    area = av2_to_global(np.array([[-100.0, -6.0], [100.0, -6.0], [100.0, 9.0], [-100.0, 9.0]]), offset, rotation)
    return {
        "lane_segments": {str(lane["id"]): lane for lane in lanes},
        "pedestrian_crossings": {"7": {"id": 7, "edge1": _av2_points(edge1), "edge2": _av2_points(edge2)}},
        "drivable_areas": {"3": {"id": 3, "area_boundary": _av2_points(area)}},
    }


def av2_scenario_records(offset: np.ndarray = AV2_OFFSET, rotation: float = AV2_ROTATION) -> List[Dict]:
    """The scenario table's rows in the challenge's schema (tests may edit them before writing)."""
    records = []
    for row in av2_track_rows():
        xy = av2_to_global(row["local_xy"][None], offset, rotation)[0]
        c, s = math.cos(rotation), math.sin(rotation)
        vx, vy = row["local_velocity"]
        records.append({
            "observed": row["timestep"] <= AV2_CURRENT_STEP,
            "track_id": row["track_id"],
            "object_type": row["object_type"],
            "object_category": row["object_category"],
            "timestep": row["timestep"],
            "position_x": xy[0],
            "position_y": xy[1],
            "heading": math.remainder(row["local_heading"] + rotation, 2 * math.pi),
            "velocity_x": c * vx - s * vy,
            "velocity_y": s * vx + c * vy,
            "scenario_id": AV2_SCENARIO_ID,
            "start_timestamp": 0.0,
            "end_timestamp": 10.9e9,
            "num_timestamps": AV2_STEPS,
            "focal_track_id": "F",
            "city": "synthetic",
        })
    return records


def write_av2_scenario(root: Path, offset: np.ndarray = AV2_OFFSET, rotation: float = AV2_ROTATION,
                   records: List[Dict] | None = None, scenario_id: str = AV2_SCENARIO_ID,
                   drop_columns: Tuple[str, ...] = ()) -> Path:
    """Write the scenario folder `root/<id>/` and return it."""
    folder = Path(root) / scenario_id
    folder.mkdir(parents=True, exist_ok=True)
    rows = av2_scenario_records(offset, rotation) if records is None else records
    columns = {name: [row[name] for row in rows] for name in rows[0] if name not in drop_columns}
    columns["scenario_id"] = [scenario_id] * len(rows)
    pq.write_table(pa.Table.from_pydict(columns), folder / f"scenario_{scenario_id}.parquet")
    with open(folder / f"log_map_archive_{scenario_id}.json", "w", encoding="utf-8") as handle:
        json.dump(av2_map_document(offset, rotation), handle)
    return folder
