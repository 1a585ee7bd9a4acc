"""The LightningModule that trains FN-Net (or its OANet variant) on OANet-format batches."""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn

from kornia_fn.losses import LABEL_THRESHOLD, FNNetLoss
from kornia_fn.metrics import (
    classification_metrics_per_pair,
    evaluate_poses,
    pose_error,
    pose_errors_from_essential,
    summarize_classification,
)
from kornia_fn.model import FNNet

__all__ = ["FNNetModule", "DATA_TO_FILTER_SIDE_INFO"]

#: OANet's HDF5 side-information keys and the names FNFilter gives the same inputs.
DATA_TO_FILTER_SIDE_INFO = {"ratios": "ratio", "mutuals": "mutual"}


class FNNetModule(L.LightningModule):
    """FN-Net with OANet's losses, metrics and optimizer.

    Args:
        side_info: the data's side channels, in order (must equal the datamodule's ``side_info``).
        channels: see :class:`kornia_fn.model.FNNet`.
        clusters: see :class:`kornia_fn.model.FNNet`.
        depth: see :class:`kornia_fn.model.FNNet`.
        stages: see :class:`kornia_fn.model.FNNet`.
        level2: ``"fn"`` (FN-Net) or ``"oa"`` (OANet).
        level2_blocks: see :class:`kornia_fn.model.FNNet`.
        soft_threshold: ``"linear"`` or ``"quadratic"``.
        shrinkage_hidden: see :class:`kornia_fn.model.FNNet`.
        lr: Adam's learning rate (OANet: 1e-3).
        classification_weight: see :class:`kornia_fn.losses.FNNetLoss`.
        essential_weight: see :class:`kornia_fn.losses.FNNetLoss`.
        essential_warmup_steps: see :class:`kornia_fn.losses.FNNetLoss` (OANet: 20 000).
        label_threshold: inlier rule on ``ys`` for the loss and the precision / recall metrics.
        cheirality_top_fraction: share of correspondences, by logit, for the cheirality test of the pose
            without RANSAC (OANet: 0.1).
        test_robust_method: for ``test``: also report the pose after RANSAC on the predicted inliers with
            this OpenCV method (``"ransac"``, ``"magsac"``), or ``None``.
        test_robust_threshold: RANSAC threshold in normalized coordinates (paper: 1e-3).
    """

    def __init__(
        self,
        side_info: Sequence[str] = ("ratios", "mutuals"),
        channels: int = 128,
        clusters: int = 500,
        depth: int = 6,
        stages: int = 2,
        level2: str = "fn",
        level2_blocks: int = 3,
        soft_threshold: str = "linear",
        shrinkage_hidden: Optional[int] = None,
        lr: float = 1e-3,
        classification_weight: float = 1.0,
        essential_weight: float = 0.5,
        essential_warmup_steps: int = 20_000,
        label_threshold: float = LABEL_THRESHOLD,
        cheirality_top_fraction: Optional[float] = 0.1,
        test_robust_method: Optional[str] = "ransac",
        test_robust_threshold: float = 1e-3,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.side_info = tuple(side_info)
        self.net = FNNet(
            side_channels=len(self.side_info), channels=channels, clusters=clusters, depth=depth, stages=stages,
            level2=level2, level2_blocks=level2_blocks, soft_threshold=soft_threshold,  # type: ignore[arg-type]
            shrinkage_hidden=shrinkage_hidden,
        )
        self.loss = FNNetLoss(classification_weight, essential_weight, essential_warmup_steps,
                              label_threshold=label_threshold)
        self.skipped_steps = 0
        self._eval_records: list[dict[str, torch.Tensor]] = []

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, list[torch.Tensor]]:
        side = batch["side"] if self.side_info else None
        mask = batch.get("mask")
        if mask is not None and bool(mask.all()):
            mask = None
        return self.net(batch["xs"], side, mask)

    def setup(self, stage: str) -> None:
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        data_side = getattr(datamodule, "side_info", None)
        if data_side is not None and tuple(data_side) != self.side_info:
            raise ValueError(
                f"FNNetModule: the model was built for side_info {list(self.side_info)} but the data gives "
                f"{list(data_side)}; set --model.side_info to match --data.side_info."
            )

    # ---------------------------------------------------------------- training
    def training_step(self, batch: Optional[dict[str, torch.Tensor]], batch_idx: int) -> Optional[torch.Tensor]:
        if batch is None:  # every pair of the batch was skipped as corrupt
            return None
        outputs = self(batch)
        total, parts = self.loss(outputs, batch["ys"], batch["R"], batch["t"], batch["mask"], step=self.global_step)
        if not torch.isfinite(total):
            self._count_skipped("non-finite loss")
            return None
        size = batch["xs"].shape[0]
        self.log("train/loss", total, prog_bar=True, batch_size=size)
        self.log("train/classification", parts["classification"], batch_size=size)
        self.log("train/essential", parts["essential"], batch_size=size)
        return total

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if grads and not all(bool(torch.isfinite(g).all()) for g in grads):
            # Parameters without a gradient are left alone by Adam: the step is skipped, its state untouched.
            for p in self.parameters():
                p.grad = None
            self._count_skipped("non-finite gradient")

    def _count_skipped(self, reason: str) -> None:
        self.skipped_steps += 1
        rank_zero_warn(f"step {self.global_step} skipped: {reason} (skipped so far: {self.skipped_steps})")
        self.log("train/skipped_steps", float(self.skipped_steps), prog_bar=True)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["skipped_steps"] = self.skipped_steps

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.skipped_steps = int(checkpoint.get("skipped_steps", 0))

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.hparams.lr)

    # ---------------------------------------------------------------- evaluation
    def _evaluate_batch(self, batch: dict[str, torch.Tensor], robust: bool) -> None:
        outputs = self(batch)
        logits, E = outputs["logits"][-1], outputs["E"][-1]
        mask = batch["mask"]
        x0, x1 = batch["xs"][..., :2], batch["xs"][..., 2:]
        record = {
            "pose_error": pose_errors_from_essential(
                E, x0, x1, batch["R"], batch["t"], mask=mask,
                top_fraction=self.hparams.cheirality_top_fraction, scores=logits,
            ).cpu(),
        }
        per_pair = classification_metrics_per_pair(logits, batch["ys"], mask, self.hparams.label_threshold)
        record.update({key: per_pair[key].cpu() for key in ("precision", "recall", "f_score")})
        if robust:
            from kornia_fn.robust import robust_pose

            R, t, _, _ = robust_pose(x0, x1, mask=(logits > 0) & mask, method=self.hparams.test_robust_method,
                                     threshold=self.hparams.test_robust_threshold)
            record["pose_error_ransac"] = pose_error(R, t, batch["R"], batch["t"]).cpu()
        self._eval_records.append(record)

    def _log_evaluation(self, prefix: str) -> dict[str, float]:
        if not self._eval_records:
            return {}
        gathered = {key: torch.cat([r[key] for r in self._eval_records]) for key in self._eval_records[0]}
        self._eval_records.clear()
        metrics = {f"{prefix}/{k}": v for k, v in evaluate_poses(gathered["pose_error"]).items()}
        if "pose_error_ransac" in gathered:
            metrics.update({f"{prefix}/ransac_{k}": v for k, v in evaluate_poses(gathered["pose_error_ransac"]).items()})
        classification = summarize_classification(gathered)
        metrics.update({f"{prefix}/{k}": float(classification[k]) for k in ("precision", "recall", "f_score")})
        metrics = {k: (v if math.isfinite(v) else 0.0) for k, v in metrics.items()}
        self.log_dict(metrics)
        if prefix == "val" and not self.trainer.sanity_checking:
            shown = ("mAP@5", "mAP@20", "AUC@5", "precision", "recall", "f_score")
            self.print(f"step {self.global_step} validation: " + ", ".join(f"{k} {metrics[f'{prefix}/{k}']:.3f}" for k in shown))
        return metrics

    def validation_step(self, batch: Optional[dict[str, torch.Tensor]], batch_idx: int) -> None:
        if batch is not None:
            self._evaluate_batch(batch, robust=False)

    def on_validation_epoch_end(self) -> None:
        self._log_evaluation("val")

    def test_step(self, batch: Optional[dict[str, torch.Tensor]], batch_idx: int) -> None:
        if batch is not None:
            self._evaluate_batch(batch, robust=self.hparams.test_robust_method is not None)

    def on_test_epoch_end(self) -> None:
        self._log_evaluation("test")

    def predict_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> dict[str, torch.Tensor]:
        outputs = self(batch)
        return {"logits": outputs["logits"][-1], "E": outputs["E"][-1], "index": batch["index"]}

    def filter_side_info(self) -> tuple[str, ...]:
        """The side information names :class:`kornia_fn.FNFilter` uses for this model's inputs."""
        return tuple(DATA_TO_FILTER_SIDE_INFO.get(name, name) for name in self.side_info)
