# The embedded default: FN-Net on the project's synthetic YFCC-like pairs, on CPU.
#   kornia-fn fit -c training/configs/synthetic.yaml
# The data (2000 train / 100 val / 100 test pairs of 1000 correspondences) is generated on first use into
# $KORNIA_FN_CACHE/synthetic (default ~/.cache/kornia_fn/synthetic) and reused afterwards. The network is the
# shipped weights' shape (64 channels, 250 clusters; FN-Net's published shape is 128 / 500: drop the two
# overrides below); its 400 steps took 38 minutes (5.6 s a step) on a loaded 2-core machine (issue #32): `make run`
# fits the smaller quick.yaml.
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 400
  val_check_interval: 100
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  use_distributed_sampler: false   # the training loader shards itself (kornia_fn_training.resumable)
  default_root_dir: runs/synthetic
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/synthetic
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
        channels: 64
        clusters: 250
        level2: fn
        soft_threshold: linear
    loss:
      class_path: kornia_fn.losses.FNNetLoss
      init_args:
        essential_warmup_steps: 200
    side_info: [ratios, mutuals]
    lr: 0.001
data:
  class_path: kornia_fn_training.data.SyntheticDataModule
  init_args:
    train_pairs: 2000
    val_pairs: 100
    test_pairs: 100
    config:
      num_correspondences: 1000
    batch_size: 16
    num_workers: 1
    side_info: [ratios, mutuals]
    seed: 0
