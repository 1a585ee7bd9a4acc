# The recipe of the shipped weights `any` (coordinates only; kornia_fn/pretrained/fn_net_any.md):
#   kornia-fn fit -c training/configs/shipped_any.yaml
#   kornia-fn export runs/shipped_any/lightning_logs/version_0/checkpoints/best-step=STEP.ckpt fn_net_any.pt --half
# shipped.yaml (the `sift` weights) with no side inputs: FN-Net's published input, so the weights suit the
# output of every matcher. Same network shape, data, steps and optimizer.
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 2500
  val_check_interval: 250
  check_val_every_n_epoch: null
  log_every_n_steps: 25
  use_distributed_sampler: false
  enable_progress_bar: false
  default_root_dir: runs/shipped_any
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/shipped_any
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
        side_channels: 0      # coordinates only
        channels: 64
        clusters: 250
        depth: 6
        stages: 2
        level2: fn
        level2_blocks: 3
        soft_threshold: linear
    loss:
      class_path: kornia_fn.losses.FNNetLoss
      init_args:
        essential_weight: 0.5
        essential_warmup_steps: 800
    side_info: []
    lr: 0.001
data:
  class_path: kornia_fn_training.data.SyntheticDataModule
  init_args:
    train_pairs: 4000
    val_pairs: 100
    test_pairs: 500
    config:
      num_correspondences: 2000    # generated per pair
    num_correspondences: 1000      # drawn per pair and step by the collate
    batch_size: 16
    num_workers: 0
    side_info: []
    seed: 0
