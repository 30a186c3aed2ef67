# planner=polaris_planner
polaris_planner:
  _target_: polaris_planner.nuplan.planning.simulation.planner.polaris_planner.PolarisPlanner
  _convert_: all
  checkpoint_path: null       # null: the checkpoint shipped with polaris_planner
  device: cpu                 # cuda when available and wanted
  torch_threads: null         # torch.set_num_threads per simulation worker (null: torch's default)
  retain_freed_memory: true   # keep freed tensor memory for reuse (glibc; ~9,000 fewer page faults per step)
  map_refresh_distance: 20.0  # [m] the ego may move this far before the map is fetched again
  conversion: null            # ConversionConfig overrides: standstill_distance, stop_deceleration, ...
  ego_history_steps: null     # past ego steps the network sees (0: the present only, as history dropout trains; null: all)
