"""Lightning wrappers of end-to-end fine-tuning (:mod:`kornia_fn.pipeline`) on calibrated image pairs.

    kornia-fn fit -c training/configs/finetune.yaml

    kornia-fn fit -c training/configs/finetune_aliked.yaml

Data: folders of images with known cameras (a Middlebury ``*_par.txt`` file or a COLMAP model, text or binary, e.g.
one ``kornia-fn reconstruct`` made), pairs selected by their relative rotation angle
(:func:`kornia_fn.collection.select_pairs_by_rotation`). Keypoints come from Kornia's SIFT or from ALIKED
(``features``), computed once per image; for ALIKED an image is represented by its keypoints' frozen samples
(:meth:`kornia_fn.pipeline.ALIKEDDescriptorHead.samples`), which a ``cache_dir`` keeps on disk between runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Union

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from kornia_fn import FNFilter
from kornia_fn.collection import select_pairs_by_rotation
from kornia_fn.geometry import ground_truth_motion
from kornia_fn.errors import InputError
from kornia_fn.io import read_colmap_model, read_image, read_middlebury_par, scale_intrinsics
from kornia_fn.matching import ALIKED_MODELS, load_aliked
from kornia_fn.metrics import evaluate_poses, pose_error
from kornia_fn.pipeline import ALIKEDDescriptorHead, DescriptorHead, MatchAndFilter, SoftMatcher, pipeline_loss
from kornia_fn_training.data import json_digest
from kornia_fn_training.resumable import ResumableDataLoader

#: The keypoints of :class:`CalibratedPairs`: Kornia's SIFT, or Kornia's ALIKED by its model name.
FINETUNE_FEATURES = ("kornia-sift", *ALIKED_MODELS.values())
#: Bumped when what a :class:`CalibratedPairs` cache file holds changes.
VIEW_CACHE_VERSION = 1

__all__ = ["CalibratedPairs", "FinetuneModule", "ImagePairsDataModule", "build_descriptor", "build_filter"]


class CalibratedPairs(Dataset):
    """Image pairs of one calibrated folder with their relative poses, resized to at most ``max_size`` pixels.

    Args:
        images: the image folder.
        calibration: a Middlebury ``*_par.txt`` file or a COLMAP model folder (text or binary).
        min_angle: smallest relative rotation of a pair, degrees.
        max_angle: largest relative rotation of a pair, degrees.
        max_size: longest image side after resizing.
        num_features: keypoints per image (at most).
        names: use only these images (e.g. a split); ``None``: all.
        features: ``"kornia-sift"`` (an item's ``image0`` / ``image1`` are the gray images) or an ALIKED model
            (``"aliked-n16"``, ``"aliked-t16"``; they are the keypoints' samples of
            :meth:`~kornia_fn.pipeline.ALIKEDDescriptorHead.samples`, what :class:`ALIKEDDescriptorHead` reads).
        cache_dir: where the views of ALIKED are kept between runs (one file per image and setting); ``None``: in
            memory only.
    """

    def __init__(self, images: str, calibration: str, min_angle: float = 5.0, max_angle: float = 40.0,
                 max_size: int = 320, num_features: int = 512, names: Optional[list[str]] = None,
                 features: str = "kornia-sift", cache_dir: Optional[str] = None) -> None:
        if features not in FINETUNE_FEATURES:
            raise InputError(f"CalibratedPairs: unknown features {features!r}; choose from {FINETUNE_FEATURES}.")
        self.folder = Path(images)
        path = Path(calibration)
        if not path.exists():
            raise FileNotFoundError(f"CalibratedPairs: calibration {path} does not exist (a *_par.txt file or a "
                                    "COLMAP model folder).")
        cameras = read_colmap_model(path) if path.is_dir() else read_middlebury_par(path)
        self.cameras = {k: v for k, v in cameras.items() if names is None or k in names}
        missing = [name for name in self.cameras if not (self.folder / name).is_file()]
        if missing:
            raise FileNotFoundError(f"CalibratedPairs: images missing in {self.folder}: {missing[:5]}")
        self.max_size = max_size
        self.num_features = num_features
        self.features = features
        self.cache_dir = Path(cache_dir).expanduser() if cache_dir else None
        self.pairs = [(pair.name0, pair.name1) for pair in select_pairs_by_rotation(self.cameras, min_angle, max_angle)]
        if not self.pairs:
            raise ValueError(f"CalibratedPairs: no pair of {calibration} lies {min_angle}-{max_angle} degrees apart.")
        self._views: dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        self._aliked: Optional[ALIKEDDescriptorHead] = None

    def __len__(self) -> int:
        return len(self.pairs)

    def view(self, name: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """What the descriptor reads (the resized gray image (1, 1, H, W), or ALIKED's samples (N, n_pos, C)), the
        intrinsics (3, 3) and the keypoints (N, 2), cached."""
        if name not in self._views:
            gray, scale_x, scale_y = read_image(self.folder / name, self.max_size)
            image = torch.from_numpy(gray).float()[None, None] / 255
            K = scale_intrinsics(self.cameras[name].K, scale_x, scale_y).float()
            if self.features == "kornia-sift":
                from kornia_fn.matching import sift_features

                with torch.no_grad():
                    keypoints, _ = sift_features(image, num_features=self.num_features)
                self._views[name] = (image, K, keypoints)
            else:
                samples, keypoints = self._aliked_view(name, image)
                self._views[name] = (samples, K, keypoints)
        return self._views[name]

    def _aliked_view(self, name: str, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ALIKED's keypoints of one image and their samples, from ``cache_dir`` when it holds them."""
        key = json_digest({"version": VIEW_CACHE_VERSION, "image": str((self.folder / name).resolve()),
                           "features": self.features, "max_size": self.max_size,
                           "num_features": self.num_features}, 16)
        file = self.cache_dir / f"{key}.pt" if self.cache_dir else None
        if file is not None and file.is_file():
            stored = torch.load(file, weights_only=True)
            return stored["samples"], stored["keypoints"]
        if self._aliked is None:
            self._aliked = ALIKEDDescriptorHead(load_aliked(self.features, self.num_features))
        with torch.no_grad():
            keypoints = self._aliked.backbone(image)[0].keypoints
            samples = self._aliked.samples(image, keypoints)
        if file is not None:
            file.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"samples": samples, "keypoints": keypoints}, file)
        return samples, keypoints

    def __getitem__(self, index: int) -> dict[str, Any]:
        a, b = self.pairs[index]
        image0, K0, kp0 = self.view(a)
        image1, K1, kp1 = self.view(b)
        R, t = ground_truth_motion(self.cameras[a].R, self.cameras[a].t, self.cameras[b].R, self.cameras[b].t)
        t = t / t.norm()
        return {"image0": image0, "image1": image1, "keypoints0": kp0, "keypoints1": kp1, "K0": K0, "K1": K1,
                "R": R.float(), "t": t.float().reshape(3, 1), "names": (a, b)}


def collate_image_pairs(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Lists of images and keypoints (sizes differ), stacked cameras and poses."""
    batch: dict[str, Any] = {k: [item[k] for item in items] for k in ("image0", "image1", "keypoints0", "keypoints1", "names")}
    batch.update({k: torch.stack([item[k] for item in items]) for k in ("K0", "K1", "R", "t")})
    return batch


def _as_list(value: Union[str, list[str]]) -> list[str]:
    return [value] if isinstance(value, str) else list(value)


class ImagePairsDataModule(L.LightningDataModule):
    """Calibrated image pairs for fine-tuning; every ``val_every``-th pair of each scene is held out for validation.

    Args:
        images: image folder, or a list of them (one scene each).
        calibration: Middlebury ``*_par.txt`` or COLMAP model folder, or a list of them, one per image folder.
        min_angle: see :class:`CalibratedPairs`.
        max_angle: see :class:`CalibratedPairs`.
        max_size: see :class:`CalibratedPairs`.
        num_features: see :class:`CalibratedPairs`.
        batch_size: pairs per step.
        val_every: every this-many-th pair goes to validation (0: validate on the training pairs).
        seed: shuffle seed.
        features: see :class:`CalibratedPairs`.
        cache_dir: see :class:`CalibratedPairs`.
    """

    def __init__(self, images: Union[str, list[str]], calibration: Union[str, list[str]], min_angle: float = 5.0,
                 max_angle: float = 40.0, max_size: int = 320, num_features: int = 512, batch_size: int = 2,
                 val_every: int = 5, seed: int = 0, features: str = "kornia-sift",
                 cache_dir: Optional[str] = None) -> None:
        super().__init__()
        if len(_as_list(images)) != len(_as_list(calibration)):
            raise InputError(f"ImagePairsDataModule: {len(_as_list(images))} image folders but "
                             f"{len(_as_list(calibration))} calibrations; give one calibration per folder.")
        self.save_hyperparameters()
        self.pairs: Optional[torch.utils.data.ConcatDataset] = None

    def setup(self, stage: Optional[str] = None) -> None:
        h = self.hparams
        if self.pairs is None:
            self.pairs = torch.utils.data.ConcatDataset([
                CalibratedPairs(images, calibration, h.min_angle, h.max_angle, h.max_size, h.num_features,
                                features=h.features, cache_dir=h.cache_dir)
                for images, calibration in zip(_as_list(h.images), _as_list(h.calibration))])
        self.val_indices, self.train_indices = [], []
        for start, end in zip([0, *self.pairs.cumulative_sizes[:-1]], self.pairs.cumulative_sizes):
            indices = list(range(start, end))
            val = indices[:: h.val_every] if h.val_every else indices
            self.val_indices += val
            self.train_indices += [i for i in indices if i not in val] if h.val_every else indices

    def train_dataloader(self) -> DataLoader:
        subset = torch.utils.data.Subset(self.pairs, self.train_indices)
        return ResumableDataLoader(subset, batch_size=self.hparams.batch_size, seed=self.hparams.seed,
                                   collate_fn=collate_image_pairs)

    def val_dataloader(self) -> DataLoader:
        subset = torch.utils.data.Subset(self.pairs, self.val_indices)
        return DataLoader(subset, batch_size=self.hparams.batch_size, collate_fn=collate_image_pairs)


def build_filter(filter_checkpoint: Optional[str], filter_kwargs: Optional[dict[str, Any]] = None) -> FNFilter:
    """The filter a :class:`FinetuneModule` starts from: shipped or exported weights, or a new FN-Net.

    Args:
        filter_checkpoint: a name of the shipped weights (``"sift"``, ``"any"``), a kornia_fn checkpoint path, or
            ``None`` for a randomly initialised FN-Net with ``("ratio", "mutual")`` side inputs.
        filter_kwargs: FNNet arguments when ``filter_checkpoint`` is ``None``.

    Example:
        >>> build_filter(None, {"channels": 16, "clusters": 4, "depth": 2, "level2_blocks": 1}).side_info
        ('ratio', 'mutual')
    """
    if filter_checkpoint is None:
        return FNFilter(side_info=("ratio", "mutual"), **(filter_kwargs or {}))
    return FNFilter(pretrained=filter_checkpoint, robust=None)  # the differentiable eight-point


def build_descriptor(descriptor: str, descriptor_dim: int = 64) -> torch.nn.Module:
    """The descriptor a :class:`FinetuneModule` trains: a new :class:`DescriptorHead` (``"head"``) or pretrained
    ALIKED's (``"aliked-n16"``, ``"aliked-t16"``), read from the torch hub cache."""
    if descriptor == "head":
        return DescriptorHead(descriptor_dim)
    if descriptor not in ALIKED_MODELS.values():
        raise InputError(f"FinetuneModule: unknown descriptor {descriptor!r}; choose 'head' or one of "
                         f"{sorted(ALIKED_MODELS.values())}.")
    return ALIKEDDescriptorHead(load_aliked(descriptor))


class FinetuneModule(L.LightningModule):
    """A descriptor head + soft matcher + FNFilter trained together from image pairs with known poses.

    Args:
        filter_checkpoint: a name of the shipped FN-Net weights (``"sift"``, ``"any"``), a kornia_fn checkpoint path, or
            ``None`` for a randomly initialised FN-Net with ``("ratio", "mutual")`` side inputs.
        freeze_filter: keep FN-Net fixed (train the matcher through it).
        freeze_descriptor: keep the descriptor head fixed.
        descriptor_dim: descriptor length of the head.
        temperature: soft matcher temperature.
        descriptor: ``"head"`` (:class:`~kornia_fn.pipeline.DescriptorHead`) or an ALIKED model (``"aliked-n16"``,
            ``"aliked-t16"``: :class:`~kornia_fn.pipeline.ALIKEDDescriptorHead` on its pretrained weights from the
            torch hub cache; the data's ``features`` must be the same model).
        mutual_only: the soft matcher keeps only the hard mutual nearest neighbours (ALIKED's matches).
        lr: Adam learning rate.
        essential_weight: weight of the essential loss.
        classification_weight: weight of the classification loss.
        filter_kwargs: FNNet arguments when ``filter_checkpoint`` is ``None``.
    """

    def __init__(self, filter_checkpoint: Optional[str] = "sift", freeze_filter: bool = True,
                 freeze_descriptor: bool = False, descriptor_dim: int = 64, temperature: float = 0.05,
                 lr: float = 1e-3, essential_weight: float = 1.0, classification_weight: float = 0.1,
                 filter_kwargs: Optional[dict[str, Any]] = None, descriptor: str = "head",
                 mutual_only: bool = False) -> None:
        super().__init__()
        self.save_hyperparameters()
        fn = build_filter(filter_checkpoint, filter_kwargs)
        self.pipeline = MatchAndFilter(fn, build_descriptor(descriptor, descriptor_dim),
                                       SoftMatcher(temperature, mutual_only),
                                       freeze_filter=freeze_filter, freeze_descriptor=freeze_descriptor)
        self._val_errors: list[torch.Tensor] = []

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # What kornia_fn_training.export_weights rebuilds the filter's network from (weights: pipeline.fn_filter.model.*).
        checkpoint["net_config"] = dict(self.pipeline.fn_filter.model.config)
        checkpoint["filter_side_info"] = list(self.pipeline.fn_filter.side_info)

    def forward(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        return self.pipeline(batch["image0"], batch["image1"], batch["keypoints0"], batch["keypoints1"],
                             batch["K0"], batch["K1"])

    def _loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        out = self(batch)
        total, parts = pipeline_loss(out, batch["K0"], batch["K1"], batch["R"], batch["t"],
                                     self.hparams.essential_weight, self.hparams.classification_weight)
        return total, parts, out

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Optional[torch.Tensor]:
        total, parts, _ = self._loss(batch)
        if not torch.isfinite(total) or not total.requires_grad:  # no pair with 8 matches: nothing to learn from
            return None
        size = len(batch["image0"])
        self.log("train/loss", total, prog_bar=True, batch_size=size)
        for key, value in parts.items():
            self.log(f"train/{key}", value, batch_size=size)
        return total

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        total, _, out = self._loss(batch)
        self.log("val/loss", total, batch_size=len(batch["image0"]))
        self._val_errors.append(pose_error(out["R"], out["t"], batch["R"], batch["t"]).cpu())

    def on_validation_epoch_end(self) -> None:
        if self._val_errors:
            metrics = evaluate_poses(torch.cat(self._val_errors))
            self._val_errors.clear()
            self.log_dict({f"val/{k}": v for k, v in metrics.items()})

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam([p for p in self.parameters() if p.requires_grad], lr=self.hparams.lr)
