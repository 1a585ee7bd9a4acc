# End-to-end fine-tuning on calibrated image pairs: a learned descriptor head + soft matcher upstream of
# FNFilter, trained through FNFilter's weighted eight-point (see docs/tutorial.md, section 3).
#   kornia-fn fit -c training/configs/finetune.yaml
# Defaults: the small copy of the Middlebury temple ring in tests/data/temple (replace images / calibration with your own folder
# and a Middlebury *_par.txt or a COLMAP text model), the shipped FN-Net frozen, the descriptor head trained.
seed_everything: 0
trainer:
  accelerator: auto
  max_steps: 200
  val_check_interval: 50
  check_val_every_n_epoch: null
  log_every_n_steps: 5
  use_distributed_sampler: false
  default_root_dir: runs/finetune
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/finetune
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/loss
        mode: min
        save_last: true
model:
  class_path: kornia_fn_training.finetuning.FinetuneModule
  init_args:
    filter_checkpoint: sift         # or 'any', a kornia_fn checkpoint path, or null for a random FN-Net
    freeze_filter: true             # false: train FN-Net too
    freeze_descriptor: false
    descriptor_dim: 64
    temperature: 0.05
    lr: 0.001
    essential_weight: 1.0
    classification_weight: 0.1
data:
  class_path: kornia_fn_training.finetuning.ImagePairsDataModule
  init_args:
    images: tests/data/temple
    calibration: tests/data/temple/templeSR_par.txt
    min_angle: 5
    max_angle: 40
    max_size: 320
    num_features: 512
    batch_size: 2
    val_every: 5
