# Fine-tune the shipped `sift` weights on the pairs of `kornia-fn label` (docs/training.md, "Fine-tuning on real
# pairs"):
#   kornia-fn label --images DIR [DIR ...] --out labels
#   kornia-fn fit -c labels_sift --data.init_args.root labels
# The network of shipped.yaml (side inputs: Lowe ratio and mutual flag, which `kornia-fn label` keeps, as `dump`
# writes them) started from its weights (init_weights), a tenth of its learning rate, the essential loss on from
# the start; validated on val.hdf5 of the same folder (point --data.init_args.val_file at any OANet file with ratios
# and mutuals, e.g. a `kornia-fn dump` of a calibrated scene; an absolute path is read as given), best by
# val/mAP@20.
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 500
  val_check_interval: 50
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  use_distributed_sampler: false
  enable_progress_bar: false
  default_root_dir: runs/labels_sift
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/labels_sift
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
    init_weights: sift
data:
  class_path: kornia_fn_training.data.OANetDataModule
  init_args:
    root: labels
    train_file: train.hdf5
    val_file: val.hdf5
    test_file: val.hdf5
    batch_size: 8
    num_workers: 0
    collate_mode: pad
    num_correspondences: 1000
    side_info: [ratios, mutuals]
