"""`PolarisScenario`: the devkit's AbstractScenario over one synthetic scenario log.

Iteration 0 is the log's `start_index`; iterations cover min(duration, what the log holds), see
`SimulationSpan`: 151 for the 15 s default on a log reaching 15.5 s past its start, fewer on a shorter
recorded log, whose last iteration keeps `min_expert_future` (0.5 s) of log after it, the first sample
of the devkit's log replay; the expert future there shrinks to what exists, as the devkit's getters give
it near a log's end. Past and future
getters follow the devkit's database semantics exactly: samples are picked with the devkit's own
`sample_indices_with_time_horizon` over the log's rows, the current step is excluded, results are
ordered oldest first, and requests reaching past either end of the log return only what the log has.
The whole log (history before the start, future after the end) is reachable, as in a nuPlan log.
The scenario pickles as its source plus header, and loads its data on first use.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any, Generator, List, Optional, Set, Tuple

import numpy as np
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.state_representation import StateSE2, TimePoint
from nuplan.common.actor_state.vehicle_parameters import VehicleParameters
from nuplan.common.maps.abstract_map import AbstractMap
from nuplan.common.maps.maps_datatypes import TrafficLightStatusData, TrafficLightStatuses, Transform
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.scenario_builder.scenario_utils import sample_indices_with_time_horizon
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks, SensorChannel, Sensors
from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

from polaris_planner.nuplan.map.factory import map_key, register_map_source
from polaris_planner.nuplan.map.map_api import map_from_source
from polaris_planner.nuplan.scenario_builder.conversions import LogTables, to_vehicle_parameters
from polaris_planner.nuplan.scenario_builder.source import CACHE_SIZE, ScenarioSource, cached_scenario
from polaris_planner.scene.schema import Scenario
from polaris_planner.time_sampling import DT, US_PER_S

DEFAULT_SCENARIO_DURATION = 15.0  # [s] the devkit's default scenario duration
# [s] log kept after the last simulated step: the devkit's log_future_planner samples the expert every
# 0.5 s (8 s / 16 poses) and fails without one sample ahead of its last planning step.
DEFAULT_MIN_EXPERT_FUTURE = 0.5


@dataclass(frozen=True)
class SimulationSpan:
    """How much of a log is simulated: `duration` [s] from the start (the devkit's scenario duration),
    capped by the log's end less `min_expert_future` [s]."""

    duration: float = DEFAULT_SCENARIO_DURATION
    min_expert_future: float = DEFAULT_MIN_EXPERT_FUTURE

    def __post_init__(self) -> None:
        if self.duration <= 0:
            raise ValueError(f"scenario_duration must be positive, got {self.duration}")
        if self.min_expert_future < 0:
            raise ValueError(f"min_expert_future must be >= 0, got {self.min_expert_future}")

    def iterations(self, num_steps: int, start_index: int) -> int:
        """Simulated iterations (iteration 0 included) of a log; < 2 means nothing to simulate."""
        within_duration = int(round(self.duration / DT)) + 1
        within_log = num_steps - start_index - int(round(self.min_expert_future / DT))
        return max(0, min(within_log, within_duration))


NO_SENSORS_MESSAGE = (
    "synthetic scenarios carry no sensor data (lidar or cameras); use a tracks observation "
    "(observation=box_observation or idm_agents_observation)"
)


@lru_cache(maxsize=CACHE_SIZE)
def _log_tables(source: ScenarioSource) -> LogTables:
    """Derived arrays per source, cached per process rather than per object: thousands of scenario
    objects in the main process must not each keep their log alive."""
    return LogTables(cached_scenario(source))


@dataclass(frozen=True)
class ScenarioHeader:
    """What filters read without loading a log (from a file header or a generated scenario)."""

    token: str
    scenario_type: str
    log_name: str
    map_name: str
    start_timestamp_us: int  # time of iteration 0

    @staticmethod
    def of(scenario: Scenario) -> "ScenarioHeader":
        meta = scenario.metadata
        return ScenarioHeader(
            meta.token, meta.scenario_type, meta.log_name, meta.map_name, int(scenario.timestamps_us[scenario.start_index])
        )


class PolarisScenario(AbstractScenario):
    """One synthetic scenario; `single_frame=True` is the devkit's expanded (one-iteration) scenario and
    `span` sets the simulated span (the devkit's scenario duration, capped by the log)."""

    def __init__(
        self,
        source: ScenarioSource,
        header: ScenarioHeader,
        vehicle_parameters: Optional[VehicleParameters] = None,
        single_frame: bool = False,
        span: SimulationSpan = SimulationSpan(),
    ):
        self._source = source
        self._header = header
        self._vehicle_override = vehicle_parameters
        self._single_frame = single_frame
        self._span = span
        register_map_source(map_key(header.map_name, header.token), source)

    def __reduce__(self) -> Tuple[Any, Tuple[Any, ...]]:
        return self.__class__, (self._source, self._header, self._vehicle_override, self._single_frame, self._span)

    # ---- data ---------------------------------------------------------------------------------------
    @property
    def source(self) -> ScenarioSource:
        return self._source

    @property
    def header(self) -> ScenarioHeader:
        return self._header

    @property
    def scenario_data(self) -> Scenario:
        """The underlying log in the project's own schema (global coordinates, whole log)."""
        return cached_scenario(self._source)

    @property
    def _tables(self) -> LogTables:
        return _log_tables(self._source)

    def log_index(self, iteration: int) -> int:
        """Row of the log at `iteration` (AssertionError outside the scenario, as the devkit's)."""
        assert 0 <= iteration < self.get_number_of_iterations(), f"Iteration is out of scenario: {iteration}!"
        return self.scenario_data.start_index + iteration

    def _sampled_rows(self, iteration: int, time_horizon: float, num_samples: Optional[int], future: bool) -> List[int]:
        """Log rows the devkit's database would return for this query, oldest first."""
        num_samples = num_samples if num_samples else int(time_horizon / self.database_interval)
        offsets = sample_indices_with_time_horizon(num_samples, time_horizon, DT)
        anchor = self.log_index(iteration)
        if future:
            return [anchor + k for k in offsets if anchor + k < self.scenario_data.num_steps]
        return [anchor - k for k in reversed(offsets) if anchor - k >= 0]

    # ---- identity -----------------------------------------------------------------------------------
    @property
    def token(self) -> str:
        return self._header.token

    @property
    def log_name(self) -> str:
        return self._header.log_name

    @property
    def scenario_name(self) -> str:
        return self._header.token

    @property
    def scenario_type(self) -> str:
        return self._header.scenario_type

    @property
    def map_name(self) -> str:
        return self._header.map_name

    @cached_property
    def ego_vehicle_parameters(self) -> VehicleParameters:
        if self._vehicle_override is not None:
            return self._vehicle_override
        return to_vehicle_parameters(self.scenario_data.ego.vehicle)

    @property
    def map_api(self) -> AbstractMap:
        return map_from_source(self._source)

    @property
    def database_interval(self) -> float:
        return DT

    # ---- time ---------------------------------------------------------------------------------------
    def get_number_of_iterations(self) -> int:
        if self._single_frame:
            return 1
        data = self.scenario_data
        return max(1, self._span.iterations(data.num_steps, data.start_index))

    def get_time_point(self, iteration: int) -> TimePoint:
        return TimePoint(int(self.scenario_data.timestamps_us[self.log_index(iteration)]))

    def get_future_timestamps(
        self, iteration: int, time_horizon: float, num_samples: Optional[int] = None
    ) -> Generator[TimePoint, None, None]:
        stamps = self.scenario_data.timestamps_us
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=True):
            yield TimePoint(int(stamps[row]))

    def get_past_timestamps(
        self, iteration: int, time_horizon: float, num_samples: Optional[int] = None
    ) -> Generator[TimePoint, None, None]:
        stamps = self.scenario_data.timestamps_us
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=False):
            yield TimePoint(int(stamps[row]))

    # ---- mission ------------------------------------------------------------------------------------
    def get_lidar_to_ego_transform(self) -> Transform:
        """Identity: a synthetic ego has no lidar mounted anywhere."""
        return np.eye(4, dtype=np.float32)

    def get_mission_goal(self) -> Optional[StateSE2]:
        x, y, heading = self.scenario_data.mission_goal
        return StateSE2(float(x), float(y), float(heading))

    def get_route_roadblock_ids(self) -> List[str]:
        return list(self.scenario_data.route_roadblock_ids)

    def get_expert_goal_state(self) -> StateSE2:
        last = self.log_index(self.get_number_of_iterations() - 1)
        x, y, heading = self.scenario_data.ego.pose[last]
        return StateSE2(float(x), float(y), float(heading))

    # ---- ego ----------------------------------------------------------------------------------------
    def get_ego_state_at_iteration(self, iteration: int) -> EgoState:
        return self._tables.ego_state(self.log_index(iteration), self.ego_vehicle_parameters)

    def get_ego_future_trajectory(
        self, iteration: int, time_horizon: float, num_samples: Optional[int] = None
    ) -> Generator[EgoState, None, None]:
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=True):
            yield self._tables.ego_state(row, self.ego_vehicle_parameters)

    def get_ego_past_trajectory(
        self, iteration: int, time_horizon: float, num_samples: Optional[int] = None
    ) -> Generator[EgoState, None, None]:
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=False):
            yield self._tables.ego_state(row, self.ego_vehicle_parameters)

    # ---- other road users ---------------------------------------------------------------------------
    def get_tracked_objects_at_iteration(
        self, iteration: int, future_trajectory_sampling: Optional[TrajectorySampling] = None
    ) -> DetectionsTracks:
        return DetectionsTracks(self._tables.objects_at(self.log_index(iteration), future_trajectory_sampling))

    def get_tracked_objects_within_time_window_at_iteration(
        self,
        iteration: int,
        past_time_horizon: float,
        future_time_horizon: float,
        filter_track_tokens: Optional[Set[str]] = None,
        future_trajectory_sampling: Optional[TrajectorySampling] = None,
    ) -> DetectionsTracks:
        anchor = self.log_index(iteration)
        stamps = self.scenario_data.timestamps_us
        start_us = int(stamps[anchor] - US_PER_S * past_time_horizon)
        end_us = int(stamps[anchor] + US_PER_S * future_time_horizon)
        rows = np.flatnonzero((stamps >= start_us) & (stamps <= end_us))
        tokens = set(filter_track_tokens) if filter_track_tokens is not None else None
        return DetectionsTracks(self._tables.objects_in_window(rows.tolist(), tokens, future_trajectory_sampling))

    def get_past_tracked_objects(
        self,
        iteration: int,
        time_horizon: float,
        num_samples: Optional[int] = None,
        future_trajectory_sampling: Optional[TrajectorySampling] = None,
    ) -> Generator[DetectionsTracks, None, None]:
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=False):
            yield DetectionsTracks(self._tables.objects_at(row, future_trajectory_sampling))

    def get_future_tracked_objects(
        self,
        iteration: int,
        time_horizon: float,
        num_samples: Optional[int] = None,
        future_trajectory_sampling: Optional[TrajectorySampling] = None,
    ) -> Generator[DetectionsTracks, None, None]:
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=True):
            yield DetectionsTracks(self._tables.objects_at(row, future_trajectory_sampling))

    # ---- traffic lights -----------------------------------------------------------------------------
    def get_traffic_light_status_at_iteration(self, iteration: int) -> Generator[TrafficLightStatusData, None, None]:
        yield from self._tables.traffic_lights(self.log_index(iteration))

    def get_past_traffic_light_status_history(
        self, iteration: int, time_horizon: float, num_samples: Optional[int] = None
    ) -> Generator[TrafficLightStatuses, None, None]:
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=False):
            yield TrafficLightStatuses(self._tables.traffic_lights(row))

    def get_future_traffic_light_status_history(
        self, iteration: int, time_horizon: float, num_samples: Optional[int] = None
    ) -> Generator[TrafficLightStatuses, None, None]:
        for row in self._sampled_rows(iteration, time_horizon, num_samples, future=True):
            yield TrafficLightStatuses(self._tables.traffic_lights(row))

    # ---- sensors ------------------------------------------------------------------------------------
    def get_sensors_at_iteration(self, iteration: int, channels: Optional[List[SensorChannel]] = None) -> Sensors:
        raise ValueError(NO_SENSORS_MESSAGE)

    def get_past_sensors(
        self,
        iteration: int,
        time_horizon: float,
        num_samples: Optional[int] = None,
        channels: Optional[List[SensorChannel]] = None,
    ) -> Generator[Sensors, None, None]:
        raise ValueError(NO_SENSORS_MESSAGE)
