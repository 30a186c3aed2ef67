"""The devkit's two-stage ego controller with the scenario's own ego vehicle in both stages.

The devkit's `two_stage_controller` starts from the scenario's `initial_ego_state` but builds its
kinematic bicycle model with `scenario_builder.vehicle_parameters` (one vehicle for the whole run) and
its LQR tracker with the Pacifica's wheelbase (a default its config never sets), so for a log recorded
with another car the ego changes size and wheelbase after iteration 0. `build_two_stage_controller`
builds the same controller per scenario with `scenario.ego_vehicle_parameters` in the tracker and the
motion model: the file's vehicle with `use_file_vehicle=true`, else `vehicle_parameters` (then it is
the devkit's controller, the LQR's wheelbase included when the vehicle is the Pacifica).
"""

from __future__ import annotations

from hydra.utils import instantiate
from nuplan.common.actor_state.vehicle_parameters import VehicleParameters
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.simulation.controller.motion_model.abstract_motion_model import AbstractMotionModel
from nuplan.planning.simulation.controller.tracker.abstract_tracker import AbstractTracker
from nuplan.planning.simulation.controller.tracker.ilqr_tracker import ILQRTracker
from nuplan.planning.simulation.controller.tracker.lqr import LQRTracker
from nuplan.planning.simulation.controller.two_stage_controller import TwoStageController
from omegaconf import DictConfig, OmegaConf


def build_tracker(config: DictConfig, vehicle: VehicleParameters) -> AbstractTracker:
    """The devkit's LQR or iLQR tracker from its config, with this vehicle's wheelbase."""
    target = config.get("_target_", "")
    if target.endswith(ILQRTracker.__name__):
        wheelbase = {"ilqr_solver": {"solver_params": {"wheelbase": vehicle.wheel_base}}}
        return instantiate(OmegaConf.merge(config, wheelbase))
    if target.endswith(LQRTracker.__name__):
        return instantiate(config, _partial_=True)(vehicle=vehicle)
    raise ValueError(f"polaris_two_stage_controller: tracker {target!r} is neither LQRTracker nor ILQRTracker")


def build_two_stage_controller(
    scenario: AbstractScenario, tracker: DictConfig, motion_model: DictConfig
) -> TwoStageController:
    """Hydra target of `ego_controller=polaris_two_stage_controller` (the devkit passes `scenario`)."""
    vehicle = scenario.ego_vehicle_parameters
    # partial, then called: Hydra would turn a VehicleParameters keyword into a config node
    model: AbstractMotionModel = instantiate(motion_model, _partial_=True)(vehicle=vehicle)
    return TwoStageController(scenario, build_tracker(tracker, vehicle), model)
