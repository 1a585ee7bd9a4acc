# The recipe of the weights shipped in kornia_fn/pretrained/ (see kornia_fn/pretrained/README.md):
#   kornia-fn fit -c training/configs/shipped.yaml                                    # FN-Net, linear (shipped)
#   kornia-fn fit -c training/configs/shipped.yaml --model.net.init_args.soft_threshold quadratic   # ablation
#   kornia-fn fit -c training/configs/shipped.yaml --model.net.init_args.level2 oa                  # OANet
# (The ablation that chose the linear form ran this file with quadratic as its default and the linear form as
# the override: the same three runs.)
# A 64-channel, 250-cluster FN-Net (the published shape is 128 / 500) so that 2500 steps fit a 2-core CPU
# in about an hour. Synthetic data: 4000 train pairs of 2000 correspondences, 1000 of them drawn per pair and
# step; validation on 100 pairs of a different seed.
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 2500
  val_check_interval: 250
  check_val_every_n_epoch: null
  log_every_n_steps: 25
  use_distributed_sampler: false
  enable_progress_bar: false
  default_root_dir: runs/shipped
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/shipped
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
    side_info: [ratios, mutuals]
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
    side_info: [ratios, mutuals]
    seed: 0
