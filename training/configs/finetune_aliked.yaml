# End-to-end fine-tuning of ALIKED's descriptor through FNFilter's weighted eight-point (docs/tutorial.md, section 3):
# ALIKED-N16's keypoints and backbone fixed (pretrained), the last two layers of its descriptor head (sf_conv,
# agg_weights) trained with the pose loss through the frozen keypoints-only FN-Net ("any", robust=None), the soft
# matcher on the hard mutual nearest neighbours (the matches the tools give FNFilter for ALIKED).
#   TORCH_HOME=/path/to/torch_home kornia-fn fit -c training/configs/finetune_aliked.yaml
# ALIKED's weights are read from the torch hub cache only ($TORCH_HOME/hub/checkpoints/aliked-n16.pth).
# Data: real pairs labelled by reconstructions of the shared collections, made from a fresh clone by
#   C=../shared/data/collections
#   kornia-fn label --images $C/statue/images $C/sceaux_castle/images $C/lund/images $C/kitchen/images \
#       --out runs/labels --val statue --min-shared 50 --max-pairs 60 --max-size 1024 --skip-refused
# (replace both lists by your own image folders and COLMAP models, text or binary). docs/tutorial.md's numbers were
# measured on the development machine's models of statue, sceaux_castle, lund and every second fox frame.
# The held-out evaluation is benchmarks/e2e_aliked.py (the fountain; the temple as a report only).
seed_everything: 0
trainer:
  accelerator: cpu
  max_steps: 400
  val_check_interval: 100
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  use_distributed_sampler: false
  default_root_dir: runs/finetune_aliked
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/finetune_aliked
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/loss
        mode: min
        save_top_k: -1              # every validation's checkpoint (last.ckpt: the final one)
        save_last: true
model:
  class_path: kornia_fn_training.finetuning.FinetuneModule
  init_args:
    descriptor: aliked-n16          # ALIKEDDescriptorHead on the pretrained ALIKED-N16 (data.features must match)
    filter_checkpoint: any          # the keypoints-only weights FNFilter(pretrained=True) runs on ALIKED matches
    freeze_filter: true
    freeze_descriptor: false
    mutual_only: true               # the soft matcher on the hard mutual nearest neighbours only
    temperature: 0.01
    lr: 0.00003
    essential_weight: 1.0
    classification_weight: 0.0     # essential loss only: the frozen filter's classification term dominated the gradient
data:
  class_path: kornia_fn_training.finetuning.ImagePairsDataModule
  init_args:
    features: aliked-n16
    images:
      - ../shared/data/collections/statue/images
      - ../shared/data/collections/sceaux_castle/images
      - ../shared/data/collections/lund/images
      - ../shared/data/collections/kitchen/images
    calibration:
      - runs/labels/scenes/statue/reconstruct/sparse
      - runs/labels/scenes/sceaux_castle/reconstruct/sparse
      - runs/labels/scenes/lund/reconstruct/sparse
      - runs/labels/scenes/kitchen/reconstruct/sparse
    cache_dir: ~/.cache/kornia_fn/finetune_aliked   # ALIKED's samples per image, computed once
    min_angle: 3
    max_angle: 60
    max_size: 800                   # the size of the held-out evaluation (the fountain's ALIKED file)
    num_features: 2000
    batch_size: 2
    val_every: 5
