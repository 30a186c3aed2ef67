# planner=world_expert_planner: the procedural worlds' expert, replanned from the simulated ego state
# every step (privileged: the devkit passes it the scenario, whose log it reads). Only for
# scenario_builder=polaris_synthetic.
world_expert_planner:
  _target_: polaris_planner.nuplan.planning.simulation.planner.world_expert_planner.WorldExpertPlanner
  _convert_: all
  horizon_steps: 80           # 10 Hz steps of the plan (8 s)
  tracking_lead_s: 1.5        # s: the plan turns as the lane does this far ahead (the LQR tracker lags)
