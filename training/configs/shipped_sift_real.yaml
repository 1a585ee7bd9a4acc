# The recipe of the shipped `sift` weights (kornia_fn/pretrained/fn_net_sift.md, docs/training.md "Rolled cameras"):
# labels_sift.yaml (the former, synthetic-only `sift` weights fine-tuned, Adam 1e-4, batch 8, 1000 matches drawn per
# pair) with half of the training pairs' cameras rolled about their optical axes (roll_probability) and the
# normalization statistics of the starting weights kept (freeze_norm_statistics), seed 1, on mix5.hdf5: 199 real
# pairs labelled by `kornia-fn label` (statue, sceaux_castle, fox_half, kitchen, lund) and the first 300 pairs of the
# synthetic training split (the data's commands: docs/training.md); a checkpoint every 50 steps, judged afterwards
# by benchmarks/real_pose.py on the fountain and the synthetic validation split, unrolled and rolled (step 300 ships):
#   git show 12fe177:kornia_fn/pretrained/fn_net_sift.pt > fn_net_sift_synthetic.pt   # the former weights
#   kornia-fn fit -c shipped_sift_real
#   kornia-fn export runs/shipped_sift_real/lightning_logs/version_0/checkpoints/step-step=300.ckpt fn_net_sift.pt --half
seed_everything: 1
trainer:
  accelerator: auto
  max_steps: 500
  val_check_interval: 50
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  use_distributed_sampler: false
  enable_progress_bar: false
  default_root_dir: runs/shipped_sift_real
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/shipped_sift_real
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/mAP@20
        mode: max
        save_last: true
        save_top_k: -1        # every validated step: the candidates are judged with their robust step afterwards
        filename: step-{step}
model:
  class_path: kornia_fn_training.module.FNNetModule
  init_args:
    net:
      class_path: kornia_fn.FNNet
      init_args:
        side_channels: 2      # the `sift` weights: ratio and mutual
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
    init_weights: fn_net_sift_synthetic.pt   # the former `sift` file (above), not today's
    freeze_norm_statistics: true
data:
  class_path: kornia_fn_training.data.OANetDataModule
  init_args:
    root: work/ft
    train_file: mix5.hdf5
    val_file: ../fountain.hdf5      # work/fountain.hdf5, the fountain's `kornia-fn dump`
    test_file: ../fountain.hdf5
    batch_size: 8
    num_workers: 0
    collate_mode: pad
    num_correspondences: 1000
    side_info: [ratios, mutuals]
    seed: 1
    roll_probability: 0.5
