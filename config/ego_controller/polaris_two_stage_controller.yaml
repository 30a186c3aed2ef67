# The devkit's two_stage_controller (LQR tracker + kinematic bicycle model, same settings) built per
# scenario with the scenario's own ego vehicle, so a log's vehicle holds for the whole simulation
# (docs/nuplan.md). nuplan_run_simulation picks it for closed-loop runs with scenario_builder=polaris_synthetic.
_target_: polaris_planner.nuplan.planning.simulation.controller.build_two_stage_controller
_recursive_: false

defaults:
  - tracker: lqr_tracker
  - motion_model: kinematic_bicycle_model
