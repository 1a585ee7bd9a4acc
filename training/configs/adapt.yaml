# Fine-tune the shipped `sift` weights on one collection of your own photos (docs/training.md, "Adapt to your own
# collection"):
#   kornia-fn fit -c adapt --data.init_args.images DIR [--data.init_args.model COLMAP_MODEL]
# The folder is reconstructed (or the model read) and its covisible pairs labelled as `kornia-fn label` does, into a
# cache keyed by the photos and the settings (--data.init_args.work_dir to choose the folder); a seeded share of the
# registered images (holdout) is held out, and the pairs with a held-out image are never trained on. The pose metrics
# of the held-out pairs are printed before the first step and after the last (HeldOutReport); "after" is the last
# step's network, not a checkpoint chosen on the held-out pairs (the checkpoints monitor nothing).
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 200
  val_check_interval: 50
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  use_distributed_sampler: false
  enable_progress_bar: false
  num_sanity_val_steps: 0
  default_root_dir: runs/adapt
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/adapt
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        every_n_train_steps: 50
        filename: "{step}"
    - class_path: kornia_fn_training.adapt.HeldOutReport
      init_args:
        steps: [own, poselib]
        protocol: strong
model:
  class_path: kornia_fn_training.module.FNNetModule
  init_args:
    net:
      class_path: kornia_fn.FNNet
      init_args:
        side_channels: 2      # the `sift` weights: coordinates, Lowe ratio, mutual flag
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
        essential_warmup_steps: 0
    side_info: [ratios, mutuals]
    lr: 0.0001
    init_weights: sift
data:
  class_path: kornia_fn_training.adapt.AdaptDataModule
  init_args:
    images: null          # required: --data.init_args.images DIR
    holdout: 0.3
    min_shared: 100
    max_size: 1024
    batch_size: 8
    num_workers: 0
    collate_mode: pad
    num_correspondences: 1000
    side_info: [ratios, mutuals]
