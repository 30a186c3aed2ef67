"""Polaris as a nuPlan planner and as a model trained through the devkit (issue 6).

Laid out like `nuplan.planning`: `training.preprocessing` (feature and target builders, the feature
type), `training.modeling` (the TorchModuleWrapper and the devkit face of the Lightning module),
`training.data_loader` (data module, splitter), `training.data_augmentation` (copycat
counter-measures), `training` (our trainer builder, caching), `simulation.planner` (PolarisPlanner),
`simulation.main_callback` (failed simulations scored 0), `metrics` (run scores over the same
scenarios for every planner), `nuboard` (its server, on loopback by default) and `script` (the Hydra
entry points behind `nuplan_run_simulation`, `nuplan_run_training` and `nuplan_run_nuboard`). See
docs/planner.md and docs/nuplan.md.
"""
