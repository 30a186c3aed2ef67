# Procedural scenarios served through the devkit's scenario interfaces (see docs/nuplan.md).
# With a path: every .polaris.npz file under it (`polaris-planner generate --out DIR ...` writes them).
# Without: `generate_per_type` scenarios of each type generated on the fly from `seed`.
_target_: polaris_planner.nuplan.scenario_builder.builder.PolarisScenarioBuilder
_convert_: 'all'

path: null                 # folder of scenario files; null generates scenarios instead
seed: 0                    # seed of the generated stream
generate_per_type: 2       # generated scenarios per type
generate_types: null       # types to generate; null = every type the generator supports
use_file_vehicle: true     # simulate each log's own ego geometry; false applies vehicle_parameters to all
skip_invalid_files: false  # skip unreadable files (with a warning) instead of failing
scenario_duration: 15.0    # [s] simulated span from the scenario start (the devkit's default 15 s); shorter logs: what they hold
min_expert_future: 0.5     # [s] log kept after the last simulated step (the devkit's log replay samples every 0.5 s)
start_perturbation: null   # e.g. {lateral: 1.5, heading: 0.2, speed: 0.3, seed: 0}: seeded random start off the log

defaults:
  - vehicle_parameters: nuplan_vehicle_parameters
