# The recipe of the shipped weights `any`, stage 2 (kornia_fn/pretrained/fn_net_any.md): the stage-1 weights
# (training/configs/shipped_any.yaml, exported with --half: the `any` file shipped until 2026-12-24) fine-tuned on
# synthetic pairs whose share of true matches is drawn uniformly from 0.03 to 0.95 (stage 1 saw at most 0.5; learned
# matchers such as ALIKED's mutual neighbours give 0.8), at a tenth of the learning rate:
#   git show 6db9fc5:kornia_fn/pretrained/fn_net_any.pt > fn_net_any_stage1.pt   # or stage 1's own export
#   kornia-fn fit -c training/configs/shipped_any_wide.yaml --model.init_args.init_weights fn_net_any_stage1.pt
#   kornia-fn export runs/shipped_any_wide/lightning_logs/version_0/checkpoints/step-step=STEP.ckpt fn_net_any.pt --half
# Its validation split is of the same wide generator; the step shipped was chosen on the real validation data
# (the fountain's matches and the synthetic validation split, keypoints only; docs/results.md).
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 800
  val_check_interval: 100
  check_val_every_n_epoch: null
  log_every_n_steps: 25
  use_distributed_sampler: false
  enable_progress_bar: false
  default_root_dir: runs/shipped_any_wide
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/shipped_any_wide
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        every_n_train_steps: 100
        save_top_k: -1
        save_last: true
        filename: step-{step}
model:
  class_path: kornia_fn_training.module.FNNetModule
  init_args:
    net:
      class_path: kornia_fn.FNNet
      init_args:
        side_channels: 0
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
    side_info: []
    lr: 0.0001
    init_weights: fn_net_any_stage1.pt   # the stage-1 weights (see above)
data:
  class_path: kornia_fn_training.data.SyntheticDataModule
  init_args:
    train_pairs: 800
    val_pairs: 50
    test_pairs: 50
    config:
      num_correspondences: 2000
      min_inlier_ratio: 0.03
      max_inlier_ratio: 0.95
      inlier_ratio_distribution: uniform
    num_correspondences: 1000
    batch_size: 16
    num_workers: 0
    side_info: []
    seed: 7
