# pytorch_lightning 2.x Trainer settings for +training=train_polaris (params go to pl.Trainer as they are).
# DDP: strategy=ddp with devices=N (CPU processes use gloo); GPUs: accelerator=gpu.
trainer:
  checkpoint:
    resume_training: false   # continue from the newest checkpoints/last.ckpt of an earlier run of this job
    save_top_k: 1            # keep the K best checkpoints by `monitor`
    monitor: val/minFDE1     # metric that decides the best checkpoint (exported as polaris.pt)
    mode: min

  params:
    max_epochs: 20
    max_time: null           # e.g. "00:16:00:00"
    max_steps: -1
    check_val_every_n_epoch: 1
    val_check_interval: 1.0
    limit_train_batches: 1.0
    limit_val_batches: 1.0
    limit_test_batches: 1.0
    accelerator: auto
    devices: 1
    strategy: auto
    num_nodes: 1
    precision: 32-true       # bf16-mixed: forward + objective under CPU bf16 autocast (training/optim.py TRAINING_PRECISIONS)
    accumulate_grad_batches: 1
    num_sanity_val_steps: 0
    fast_dev_run: false
    log_every_n_steps: 50
    enable_progress_bar: true
