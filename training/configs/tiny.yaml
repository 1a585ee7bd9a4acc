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
  class_path: training.module.FNNetModule
  init_args:
    side_info: [ratios, mutuals]
    channels: 16
    clusters: 8
    depth: 2
    level2_blocks: 1
    lr: 0.003
    essential_warmup_steps: 2
    test_robust_method: ransac
data:
  class_path: training.data.SyntheticDataModule
  init_args:
    train_pairs: 24
    val_pairs: 8
    test_pairs: 8
    num_correspondences: 128
    batch_size: 4
    num_workers: 0
    side_info: [ratios, mutuals]
    progress: false
