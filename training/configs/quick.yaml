# The fit of `make run`: a small FN-Net on small synthetic pairs, its validation printed every 50 steps.
#   kornia-fn fit -c quick
# The data (600 train / 50 val / 50 test pairs of 500 correspondences) is generated on first use into
# $KORNIA_FN_CACHE/synthetic (default ~/.cache/kornia_fn/synthetic). 32 channels and 64 clusters on 8 pairs: the
# network's forward and backward take a tenth of synthetic.yaml's (0.12 against 1.16 s of CPU, one thread), whose
# 400 steps took 38 minutes on a loaded 2-core machine (issue #32). `make run` (the demo, then this fit, data
# generated afresh) took 2 min 20 s on the 2-core development machine, nothing else running (2026-12-21); the
# validation of that run: mAP@5 / mAP@20 8.0 / 21.0 % at step 50, 18.0 / 32.5 % at 100, 6.0 / 33.5 % at 150.
# synthetic.yaml is the longer run, shipped.yaml the shipped weights' recipe.
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 150
  val_check_interval: 50
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  use_distributed_sampler: false   # the training loader shards itself (kornia_fn_training.resumable)
  default_root_dir: runs/quick
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/quick
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/mAP@20
        mode: max
        save_last: true
        filename: best-{step}
model:
  class_path: kornia_fn_training.module.FNNetModule
  init_args:
    net:
      class_path: kornia_fn.FNNet
      init_args:
        side_channels: 2      # one per side_info entry
        channels: 32
        clusters: 64
        level2: fn
        soft_threshold: linear
    loss:
      class_path: kornia_fn.losses.FNNetLoss
      init_args:
        essential_warmup_steps: 100
    side_info: [ratios, mutuals]
    lr: 0.001
data:
  class_path: kornia_fn_training.data.SyntheticDataModule
  init_args:
    train_pairs: 600
    val_pairs: 50
    test_pairs: 50
    config:
      num_correspondences: 500
    batch_size: 8
    num_workers: 1
    side_info: [ratios, mutuals]
    seed: 0
