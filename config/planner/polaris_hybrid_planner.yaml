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
  agent_motion: constant_velocity  # other agents keep their velocity; or predicted (the network's agent head)
  centerline_candidates: true # route-following candidates (IDM speed profiles + a stop) scored beside the modes
  centerline: null            # CenterlineConfig overrides: speed_fractions, stop, default_speed_limit, ...
  probability_weight: 0.1     # choose by score + probability_weight * mode probability (0: score only)
  scoring: null               # ScoringConfig overrides: horizon_steps (40 = 4 s), ttc_probe_s, weights, ...
