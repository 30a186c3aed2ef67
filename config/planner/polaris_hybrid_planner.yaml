# planner=polaris_hybrid_planner: PolarisPlanner's six modes scored before one is driven (an option;
# planner=polaris_planner, the top mode, is the paper's method). See docs/planner.md.
polaris_hybrid_planner:
  _target_: polaris_planner.nuplan.planning.simulation.planner.polaris_hybrid_planner.PolarisHybridPlanner
  _convert_: all
  checkpoint_path: null       # null: the checkpoint shipped with polaris_planner
  device: cpu
  torch_threads: null
  retain_freed_memory: true
  map_refresh_distance: 20.0  # [m] also how far the ego may move before the drivable area is fetched again
  conversion: null            # ConversionConfig overrides, as polaris_planner
  ego_history_steps: null
  agent_motion: predicted     # other agents move as the network's agent head predicts; or constant_velocity
  probability_weight: 0.1     # choose by score + probability_weight * mode probability (0: score only)
  scoring: null               # ScoringConfig overrides: horizon_steps (40 = 4 s), ttc_probe_s, weights, ...
