"""Devkit planner inputs and scenarios -> `SceneSnapshot`, the input of the one feature extraction.

Two front doors share every conversion:
- `SimulationScene` (one per simulation): the planner input's history buffer, the initialization's
  map and route. It keeps what does not change between steps: a `MapWindow` (the map is fetched again
  only after the ego moved `map_refresh_distance`), the repaired route (worked out at the first step,
  when the ego's roadblock is known) and converted track frames.
- `scenario_snapshot` (training and caching): the scenario's past, its current state and, as training
  targets, the other agents' futures. The ego's own future comes from the target builder.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np
from nuplan.common.maps.abstract_map import AbstractMap
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks
from nuplan.planning.simulation.planner.abstract_planner import PlannerInitialization, PlannerInput

from polaris_planner.features.agents import right_window
from polaris_planner.features.config import FeatureConfig
from polaris_planner.features.map_window import MapWindow
from polaris_planner.features.map_element import MapElement
from polaris_planner.features.snapshot import Futures, SceneSnapshot, SnapshotMap
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.history_grid import (
    TimeGrid,
    agent_histories,
    history_slots,
)
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.map_elements import (
    DevkitRoadblockGraph,
    map_elements_near,
)
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.observations import (
    FrameCache,
    agent_futures,
    ego_history,
    frame_arrays,
    traffic_light_states,
)
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.route import (
    RepairedRoute,
    RouteRepairConfig,
    current_roadblock,
    repair_route,
)

logger = logging.getLogger(__name__)

# A 20 Hz history buffer holds twice the grid's steps; a little more covers the step in flight.
_FRAME_CACHE_PER_STEP = 2
_FRAME_CACHE_SPARE = 4


@dataclass(frozen=True)
class NuplanFeatureConfig:
    """How devkit objects become snapshots (what `FeatureConfig` does not already say); ours."""

    grid: TimeGrid = field(default_factory=TimeGrid)
    map_refresh_distance: float = 20.0  # m the ego may move before the map is fetched again
    route: RouteRepairConfig = field(default_factory=RouteRepairConfig)

    def __post_init__(self) -> None:
        if not self.map_refresh_distance >= 0:
            raise ValueError(f"map_refresh_distance must be >= 0, got {self.map_refresh_distance}")
        if not self.grid.interval_s > 0:
            raise ValueError(f"grid interval must be > 0, got {self.grid.interval_s}")


def resolve_route(route_ids: Sequence[str], map_api: AbstractMap, elements: Sequence[MapElement],
                  ego_pose: np.ndarray, config: RouteRepairConfig) -> RepairedRoute:
    """Repair the route against the map, starting from the roadblock under the ego."""
    route_ids = [str(r) for r in route_ids]
    current = current_roadblock(elements, ego_pose, route_ids, config)
    repaired = repair_route(route_ids, DevkitRoadblockGraph(map_api), current, config)
    if repaired.changed or repaired.unbridged:
        logger.debug("route repaired: %d -> %d roadblocks (dropped %s, bridged %s, start %s, unbridged %s)",
                     len(route_ids), len(repaired.roadblock_ids), repaired.dropped, repaired.bridged,
                     repaired.start, repaired.unbridged)
    if not repaired.roadblock_ids:
        logger.warning("no usable route: %d roadblock ids given, none known to the map and the ego is on no lane",
                       len(route_ids))
    return repaired


class SimulationScene:
    """Snapshots of one simulation, step after step (see the module docstring)."""

    def __init__(self, initialization: PlannerInitialization, features: FeatureConfig,
                 config: NuplanFeatureConfig) -> None:
        self.initialization = initialization
        self.features = features
        self.config = config
        self.window = MapWindow(self._fetch, features.map_radius, config.map_refresh_distance)
        self.frames = FrameCache(_FRAME_CACHE_PER_STEP * features.history_length + _FRAME_CACHE_SPARE)
        self.route: Optional[RepairedRoute] = None

    def _fetch(self, xy: np.ndarray, radius: float) -> List[MapElement]:
        return map_elements_near(self.initialization.map_api, xy, radius)

    def snapshot(self, current_input: PlannerInput) -> SceneSnapshot:
        history = current_input.history
        ego_states, observations = history.ego_states, history.observations
        slots = history_slots([state.time_us for state in ego_states], self.features.history_length, self.config.grid)
        vehicle = ego_states[-1].car_footprint.vehicle_parameters
        ego = ego_history(ego_states, slots, vehicle.length, vehicle.width)
        frames = [self.frames.get(observations[i]) if i >= 0 and isinstance(observations[i], DetectionsTracks)
                  else None for i in slots]
        snapshot_map = self.window.get(ego.pose[-1, :2])
        if self.route is None:
            self.route = resolve_route(self.initialization.route_roadblock_ids, self.initialization.map_api,
                                       snapshot_map.elements, ego.pose[-1], self.config.route)
        return SceneSnapshot(
            ego=ego,
            agents=agent_histories(frames),
            map=snapshot_map,
            route_roadblock_ids=self.route.roadblock_ids,
            traffic_lights=traffic_light_states(current_input.traffic_light_data),
        )


def scenario_snapshot(scenario: AbstractScenario, features: FeatureConfig, config: NuplanFeatureConfig,
                      with_agent_futures: bool = True) -> SceneSnapshot:
    """The scene at the scenario's first iteration, with the other agents' futures as targets."""
    horizon = features.history_steps * config.grid.interval_s
    past_ego = list(scenario.get_ego_past_trajectory(iteration=0, time_horizon=horizon,
                                                     num_samples=features.history_steps)) if horizon else []
    past_tracks = list(scenario.get_past_tracked_objects(iteration=0, time_horizon=horizon,
                                                         num_samples=features.history_steps)) if horizon else []
    ego_states = past_ego + [scenario.initial_ego_state]
    tracks = past_tracks + [scenario.initial_tracked_objects]
    paired = min(len(ego_states), len(tracks))  # the getters may disagree at a log's start: align at the end
    ego_states, tracks = ego_states[-paired:], tracks[-paired:]
    slots = history_slots([state.time_us for state in ego_states], features.history_length, config.grid)
    vehicle = scenario.ego_vehicle_parameters
    ego = ego_history(ego_states, slots, vehicle.length, vehicle.width)
    frames = [frame_arrays(tracks[i]) if i >= 0 else None for i in slots]
    agents = agent_histories(frames)
    snapshot_map = SnapshotMap(map_elements_near(scenario.map_api, ego.pose[-1, :2], features.map_radius))
    route = resolve_route(scenario.get_route_roadblock_ids(), scenario.map_api, snapshot_map.elements,
                          ego.pose[-1], config.route)
    future = _agent_future(scenario, agents.ids, features, config) if with_agent_futures else None
    return SceneSnapshot(
        ego=ego,
        agents=agents,
        map=snapshot_map,
        route_roadblock_ids=route.roadblock_ids,
        traffic_lights=traffic_light_states(scenario.get_traffic_light_status_at_iteration(0)),
        future=future,
    )


def _agent_future(scenario: AbstractScenario, agent_ids: Sequence[str], features: FeatureConfig,
                  config: NuplanFeatureConfig) -> Futures:
    """The other agents' next `future_steps` poses; the ego's part is left unobserved (the target builder's)."""
    steps = features.future_steps
    future = list(scenario.get_future_tracked_objects(
        iteration=0, time_horizon=steps * config.grid.interval_s, num_samples=steps)) if steps else []
    pose, valid = agent_futures(future[:steps], agent_ids)
    return Futures(
        ego_pose=np.zeros((steps, 3)),
        ego_valid=np.zeros(steps, bool),
        agent_pose=right_window(pose, steps, 1, 0.0),
        agent_valid=right_window(valid, steps, 1, False),
    )
