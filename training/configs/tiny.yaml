# A seconds-long run for the tests: a tiny network on a few tiny synthetic pairs (cache folder set by the test).
seed_everything: 0
trainer:
  accelerator: cpu
  max_steps: 6
  val_check_interval: 3
  check_val_every_n_epoch: null
  log_every_n_steps: 1
  use_distributed_sampler: false
  enable_progress_bar: false
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/tiny
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/mAP@20
        mode: max
        save_last: true
        every_n_train_steps: 1
        filename: best-{step}
model:
  class_path: kornia_fn_training.module.FNNetModule
  init_args:
    net:
      class_path: kornia_fn.FNNet
      init_args:
        side_channels: 2
        channels: 16
        clusters: 8
        depth: 2
        level2_blocks: 1
    loss:
      class_path: kornia_fn.losses.FNNetLoss
      init_args:
        essential_warmup_steps: 2
    side_info: [ratios, mutuals]
    lr: 0.003
    test_robust: [guided, ransac]
data:
  class_path: kornia_fn_training.data.SyntheticDataModule
  init_args:
    train_pairs: 24
    val_pairs: 8
    test_pairs: 8
    config:
      num_correspondences: 128
    batch_size: 4
    num_workers: 0
    side_info: [ratios, mutuals]
    progress: false
