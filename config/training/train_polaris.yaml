# @package _global_
# nuplan_run_training +training=train_polaris scenario_builder=... py_func=cache|train
job_name: train_polaris
py_func: train
objective_aggregate_mode: mean  # required by the devkit's config; Polaris' objective is its own

defaults:
  - override /model: polaris_model
  - override /lightning: polaris_lightning
  - override /splitter: polaris_log_fraction
  - override /callbacks: []         # the devkit's callbacks need removed Lightning hooks
  - override /objective: []         # the objective lives in PolarisLightningModule
  - override /training_metric: []   # so do the validation metrics (val/minFDE1, ...)
  - override /optimizer: null       # AdamW with warm-up/cosine, configured below
  - override /scenario_filter: all_scenarios

data_loader:
  params:
    batch_size: 16
    num_workers: 2
    drop_last: false

polaris_training:
  warmup_epochs: 2        # linear warm-up, then cosine decay over lightning.trainer.params.max_epochs
  lr: 1.0e-3              # paper
  weight_decay: 1.0e-2    # paper
  min_lr_ratio: 0.0
  grad_clip_norm: 5.0
  trainable: []           # network parts to train, the rest frozen (e.g. [decoder, refinements, agent_head]); []: all
  export_half: false      # store polaris.pt in float16
  trained_on: null        # note recorded in the checkpoint (default: procedural worlds)
