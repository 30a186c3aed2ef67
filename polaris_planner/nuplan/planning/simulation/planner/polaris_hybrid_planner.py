"""`PolarisHybridPlanner` (`planner=polaris_hybrid_planner`): Polaris' six modes scored before one is driven.

An option beside `PolarisPlanner`, which drives the top mode as the paper does. Same checkpoint,
features, network call and conversion (it is a `PolarisPlanner`); then per step:
1. every mode of the last refinement is converted as `PolarisPlanner` converts its top mode;
2. each is tracked for the scorer's horizon by the experiment's controller (`tracking_rollout`);
3. each simulated future is scored with the structure of nuPlan's closed-loop score
   (`polaris_planner.scoring`), other agents moving as the network's agent head predicts them
   (or at constant velocity, `agent_motion: constant_velocity`);
4. the best score wins, the network's probability weighted in (`probability_weight`,
   `scoring.selection.choose_mode`); when no mode is acceptable it brakes along the best one's path.
With `centerline_candidates`, route-following candidates (`scoring.centerline`: the route lane's
centerline driven with IDM speed profiles and a stop, as PDM-Closed proposes) join the six modes in
steps 1-4 with probability 0, so a network mode wins every tie; the report says per step which kind
was driven (`centerline_steps`), so the share of network-driven steps is known beside the score.
A failure inside the scoring is logged and answered with the network's top mode, as `PolarisPlanner`
would drive it; the report counts the modes driven, their network ranks and the scorer's time.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import shapely
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.state_representation import Point2D
from nuplan.common.actor_state.vehicle_parameters import VehicleParameters
from nuplan.common.maps.abstract_map import AbstractMap
from nuplan.common.maps.maps_datatypes import SemanticMapLayer
from nuplan.planning.simulation.planner.abstract_planner import PlannerInitialization, PlannerReport
from shapely.geometry import Polygon

from polaris_planner.contract import PolarisSample
from polaris_planner.model.outputs import PolarisOutput
from polaris_planner.nuplan.planning.simulation.planner.polaris_planner import PolarisPlanner, PolarisPlannerReport
from polaris_planner.nuplan.planning.simulation.planner.tracking_rollout import (
    InitialMotion,
    TrackerModel,
    simulate_tracking,
)
from polaris_planner.nuplan.planning.simulation.planner.plan_kinematics import (
    LocalPlan,
    NonFiniteTrajectoryError,
    braking_poses,
    local_poses,
    plans_to_local,
)
from polaris_planner.nuplan.planning.simulation.planner.trajectory_conversion import local_plan_states, stopping_states
from polaris_planner.scoring.centerline import CenterlineConfig, centerline_candidates, route_path
from polaris_planner.scoring.scene import AgentBoxes, DrivableArea, EgoShape, agent_boxes, lane_points
from polaris_planner.scoring.score import ModeScores, ScoringConfig, score_modes
from polaris_planner.scoring.selection import Choice, choose_mode, network_rank

logger = logging.getLogger(__name__)

AGENT_MOTIONS = ("predicted", "constant_velocity")
# Map layers whose polygons make up the drivable area (the devkit's DRIVABLE_AREA joins the same kinds).
DRIVABLE_LAYERS = (SemanticMapLayer.ROADBLOCK, SemanticMapLayer.ROADBLOCK_CONNECTOR, SemanticMapLayer.INTERSECTION,
                   SemanticMapLayer.CARPARK_AREA, SemanticMapLayer.LANE, SemanticMapLayer.LANE_CONNECTOR)


@dataclass(frozen=True)
class PolarisHybridPlannerReport(PolarisPlannerReport):
    """Per scored step: the candidate driven (0-5: the network's mode index; 6 on: a centerline
    candidate), its network rank (0: the top mode; 6 for a centerline candidate, probability 0), the
    scorer's time (building and converting all candidates, tracking and scoring), 1.0 where it braked
    and 1.0 where a centerline candidate (or braking along its path) was driven."""

    driven_modes: List[float]
    driven_mode_ranks: List[float]
    scoring_runtimes: List[float]
    braking_steps: List[float]
    centerline_steps: List[float]


@dataclass(frozen=True)
class NetworkModes:
    """The last stage's modes (K, F, 2) and probabilities (K,), and the agents' futures (A, F, 2)."""

    modes: np.ndarray
    probabilities: np.ndarray
    agents: np.ndarray


class DrivableAreaCache:
    """The drivable polygons around the ego, fetched again once it moved `refresh` metres."""

    def __init__(self, radius: float, refresh: float) -> None:
        self.radius, self.refresh = radius, refresh
        self._centre: Optional[np.ndarray] = None
        self._geometry: Any = None

    def around(self, map_api: AbstractMap, pose: np.ndarray) -> DrivableArea:
        if self._centre is None or np.hypot(*(pose[:2] - self._centre)) > self.refresh:
            self._geometry = _drivable_geometry(map_api, pose[:2], self.radius + self.refresh)
            self._centre = pose[:2].copy()
        return DrivableArea(self._geometry, pose)


def _drivable_geometry(map_api: AbstractMap, xy: np.ndarray, radius: float) -> Any:
    polygons: List[Polygon] = []
    for layer in DRIVABLE_LAYERS:
        try:
            found = map_api.get_proximal_map_objects(Point2D(float(xy[0]), float(xy[1])), radius, [layer])
        except ValueError:  # a map without this layer
            continue
        polygons += [obj.polygon for obj in found.get(layer, []) if getattr(obj, "polygon", None) is not None]
    if not polygons:
        raise ValueError(f"the map has no drivable polygons within {radius:.0f} m of ({xy[0]:.1f}, {xy[1]:.1f})")
    return shapely.union_all(polygons)


class PolarisHybridPlanner(PolarisPlanner):
    """See the module docstring. `scoring`: `ScoringConfig` overrides; the rest as `PolarisPlanner`."""

    def __init__(self, scoring: Optional[Dict[str, Any]] = None, probability_weight: float = 0.1,
                 agent_motion: str = "constant_velocity", centerline_candidates: bool = True,
                 centerline: Optional[Dict[str, Any]] = None, **planner_arguments: Any) -> None:
        self._hybrid_arguments = dict(scoring=dict(scoring or {}), probability_weight=probability_weight,
                                      agent_motion=agent_motion, centerline_candidates=bool(centerline_candidates),
                                      centerline=dict(centerline or {}))
        super().__init__(**planner_arguments)

    def _configure(self, arguments: Dict[str, Any]) -> None:
        if "hybrid" not in arguments:  # construction; unpickling brings its own
            arguments = {**arguments, "hybrid": self._hybrid_arguments}
        super()._configure(arguments)
        hybrid = arguments["hybrid"]
        if hybrid["agent_motion"] not in AGENT_MOTIONS:
            raise ValueError(f"PolarisHybridPlanner: agent_motion must be one of {AGENT_MOTIONS}, "
                             f"got {hybrid['agent_motion']!r}")
        if not float(hybrid["probability_weight"]) >= 0:
            raise ValueError(f"PolarisHybridPlanner: probability_weight must be >= 0, got {hybrid['probability_weight']}")
        scoring = dict(hybrid["scoring"])
        if "ttc_probe_s" in scoring:
            scoring["ttc_probe_s"] = tuple(scoring["ttc_probe_s"])
        if "weights" in scoring:
            scoring["weights"] = tuple(scoring["weights"])
        self.scoring = ScoringConfig(**scoring)
        self.probability_weight = float(hybrid["probability_weight"])
        self.agent_motion = hybrid["agent_motion"]
        # absent from planners pickled before centerline candidates existed: they had none
        self.centerline_candidates = bool(hybrid.get("centerline_candidates", False))
        centerline = dict(hybrid.get("centerline", {}))
        if "speed_fractions" in centerline:
            centerline["speed_fractions"] = tuple(centerline["speed_fractions"])
        self.centerline = CenterlineConfig(**centerline)
        self._drivable = self._new_drivable_cache()
        self._tracker: Optional[Tuple[float, TrackerModel]] = None  # (wheel base, model)

    def initialize(self, initialization: PlannerInitialization) -> None:
        super().initialize(initialization)
        self._drivable = self._new_drivable_cache()  # maybe another map

    def _new_drivable_cache(self) -> DrivableAreaCache:
        return DrivableAreaCache(radius=self.scoring.drivable_radius, refresh=self.nuplan_config.map_refresh_distance)

    def _reset_stats(self) -> None:
        super()._reset_stats()
        self._driven_modes: List[float] = []
        self._driven_ranks: List[float] = []
        self._scoring_runtimes: List[float] = []
        self._braking_steps: List[float] = []
        self._centerline_steps: List[float] = []
        self._scoring_failures = 0

    def _read_output(self, output: PolarisOutput) -> NetworkModes:
        final = output.final
        return NetworkModes(modes=final.cartesian[0].float().cpu().numpy(),
                            probabilities=final.probabilities[0].float().cpu().numpy(),
                            agents=output.agents_cartesian[0].float().cpu().numpy())

    def _plan_states(self, network: NetworkModes, sample: PolarisSample, current: EgoState) -> List[EgoState]:
        started = time.perf_counter()
        count = network.modes.shape[1]
        finite = np.isfinite(network.modes).all(axis=(1, 2))  # a mode with non-finite points is no candidate
        if not finite.any():
            raise NonFiniteTrajectoryError(f"all {len(network.modes)} modes have non-finite positions")
        indices = np.flatnonzero(finite)
        plans = dict(zip(indices.tolist(), plans_to_local(network.modes[indices], self.conversion)))
        modes = len(network.probabilities)
        try:
            if self.centerline_candidates:
                extra = plans_to_local(self._centerline_positions(sample, network, current), self.conversion)
                plans.update({modes + j: plan for j, plan in enumerate(extra)})
            choice = self._choose(plans, network, sample, current)
        except Exception as error:  # the scorer must never take the planner down: drive the top mode
            self._scoring_failures += 1
            logger.warning("PolarisHybridPlanner: scoring failed (%s: %s); driving the network's top mode",
                           type(error).__name__, error, exc_info=self._scoring_failures == 1)
            choice = Choice(index=int(indices[np.argmax(network.probabilities[indices])]), acceptable=True)
        self._driven_modes.append(float(choice.index))
        self._driven_ranks.append(float(network_rank(_padded(network.probabilities, max(plans) + 1), choice.index)))
        self._braking_steps.append(0.0 if choice.acceptable else 1.0)
        self._centerline_steps.append(1.0 if choice.index >= modes else 0.0)
        self._scoring_runtimes.append(time.perf_counter() - started)
        plan = plans[choice.index]
        if choice.acceptable:
            return local_plan_states(plan, count, current, self.conversion)
        return stopping_states(current, count, self.conversion, along=plan)

    def _centerline_positions(self, sample: PolarisSample, network: NetworkModes, current: EgoState) -> np.ndarray:
        """The centerline candidates' rear-axle positions (J, F, 2), ego frame, the agents moving as the
        scorer moves them."""
        count, dt = network.modes.shape[1], self.conversion.step_s
        speed = current.dynamic_car_state.rear_axle_velocity_2d.x
        vehicle = current.car_footprint.vehicle_parameters
        path = route_path(sample, speed, count * dt, self.centerline)
        return centerline_candidates(path, self._agent_boxes(sample, network, count + 1, dt),
                                     EgoShape(vehicle.length, vehicle.width, vehicle.rear_axle_to_center),
                                     speed, dt, count, self.centerline)

    def _agent_boxes(self, sample: PolarisSample, network: NetworkModes, steps: int, dt: float) -> AgentBoxes:
        return agent_boxes(sample, network.agents if self.agent_motion == "predicted" else None, steps, dt)

    def _choose(self, plans: Dict[int, Optional[LocalPlan]], network: NetworkModes, sample: PolarisSample,
                current: EgoState) -> Choice:
        """The best acceptable candidate (`plans`: by candidate index; centerline candidates after the
        network's modes, probability 0); when there is none, the one whose path is best to brake along
        (braking along each path is scored the same way): `acceptable` is then False."""
        count = network.modes.shape[1]
        indices = np.array(sorted(plans))
        probabilities = _padded(network.probabilities, int(indices[-1]) + 1)[indices]
        references = np.stack([_reference(local_poses(plans[i], count)) for i in indices])
        choice = choose_mode(self.score_references(references, network, sample, current), probabilities,
                             self.probability_weight)
        if choice.acceptable:
            return Choice(index=int(indices[choice.index]), acceptable=True)
        speed = current.dynamic_car_state.rear_axle_velocity_2d.x
        braking = np.stack([_reference(braking_poses(speed, count, self.conversion, along=plans[i])[0])
                            for i in indices])
        along = choose_mode(self.score_references(braking, network, sample, current), probabilities,
                            self.probability_weight)
        return Choice(index=int(indices[along.index]), acceptable=False)

    def score_references(self, references: np.ndarray, network: NetworkModes, sample: PolarisSample,
                         current: EgoState) -> ModeScores:
        """Track each reference (K, F + 1, 3; ego frame, pose 0 the current one) with the experiment's
        controller and score the simulated futures."""
        vehicle = current.car_footprint.vehicle_parameters
        steps = self.scoring.horizon_steps
        dynamics = current.dynamic_car_state
        initial = InitialMotion(speed=dynamics.rear_axle_velocity_2d.x, acceleration=dynamics.rear_axle_acceleration_2d.x,
                                steering_angle=current.tire_steering_angle, yaw_rate=dynamics.angular_velocity)
        rollouts = simulate_tracking(references, initial, steps, self._tracker_model(vehicle))
        agents = self._agent_boxes(sample, network, steps + 1, rollouts.dt)
        axle = current.rear_axle
        drivable = self._drivable.around(self._initialization.map_api, np.array([axle.x, axle.y, axle.heading]))
        shape = EgoShape(vehicle.length, vehicle.width, vehicle.rear_axle_to_center)
        return score_modes(rollouts, shape, agents, lane_points(sample), drivable, self.scoring)

    def _tracker_model(self, vehicle: VehicleParameters) -> TrackerModel:
        if self._tracker is None or self._tracker[0] != vehicle.wheel_base:  # built once per vehicle
            self._tracker = (vehicle.wheel_base, TrackerModel.from_devkit(vehicle))
        return self._tracker[1]

    def generate_planner_report(self, clear_stats: bool = True) -> PlannerReport:
        base = super().generate_planner_report(clear_stats=False)
        report = PolarisHybridPlannerReport(
            **{name: getattr(base, name) for name in PolarisPlannerReport.__dataclass_fields__},
            driven_modes=list(self._driven_modes), driven_mode_ranks=list(self._driven_ranks),
            scoring_runtimes=list(self._scoring_runtimes), braking_steps=list(self._braking_steps),
            centerline_steps=list(self._centerline_steps),
        )
        if clear_stats:
            self._compute_trajectory_runtimes = []
            self._reset_stats()
        return report

    @property
    def scoring_failures(self) -> int:
        """Steps since the last report whose scoring failed (the top mode was driven)."""
        return self._scoring_failures


def _padded(probabilities: np.ndarray, count: int) -> np.ndarray:
    """The network's mode probabilities followed by zeros for the candidates it did not propose."""
    return np.concatenate([probabilities, np.zeros(count - len(probabilities))])


def _reference(poses: np.ndarray) -> np.ndarray:
    """A trajectory's ego-frame poses (F, 3) with the current pose (the origin) in front."""
    return np.vstack([np.zeros(3), poses])
