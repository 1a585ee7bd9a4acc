# OANet's recipe on OANet's YFCC100M dump (yfcc-sift-2000-{train,val,test}.hdf5), see docs/training.md:
#   kornia-fn fit -c training/configs/yfcc.yaml --data.root /path/to/data_dump
# Adam 1e-3, batch 32, 2000 correspondences (subsampled to the batch minimum as OANet does), 500 k steps,
# the essential loss on after 20 k steps, the best checkpoint by validation mAP@20 without RANSAC.
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 500000
  val_check_interval: 10000
  check_val_every_n_epoch: null
  log_every_n_steps: 100
  use_distributed_sampler: false   # the training loader shards itself (kornia_fn_training.resumable)
  default_root_dir: runs/yfcc
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: runs/yfcc
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/mAP@20
        mode: max
        save_last: true
        filename: best-{step}
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        every_n_train_steps: 2000
        save_top_k: 1
        filename: latest-{step}
model:
  class_path: kornia_fn_training.module.FNNetModule
  init_args:
    net:
      class_path: kornia_fn.FNNet
      init_args:
        side_channels: 2      # one per side_info entry
        level2: fn
    loss:
      class_path: kornia_fn.losses.FNNetLoss
      init_args:
        essential_weight: 0.5
        essential_warmup_steps: 20000
    side_info: [ratios, mutuals]
    lr: 0.001
data:
  class_path: kornia_fn_training.data.OANetDataModule
  init_args:
    root: data_dump
    train_file: yfcc-sift-2000-train.hdf5
    val_file: yfcc-sift-2000-val.hdf5
    test_file: yfcc-sift-2000-test.hdf5
    batch_size: 32
    num_workers: 4
    collate_mode: subsample
    num_correspondences: 2000
    side_info: [ratios, mutuals]
    max_val_pairs: 1000
