"""The LightningModule that trains FN-Net (or its OANet variant) on OANet-format batches."""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn

from kornia_fn.data.oanet import DEFAULT_SIDE_INFO, filter_side_info
from kornia_fn.losses import FNNetLoss
from kornia_fn.metrics import (
    classification_metrics_per_pair,
    evaluate_poses,
    pose_error,
    pose_errors_from_essential,
    summarize_classification,
)
from kornia_fn.model import FNNet
from kornia_fn.ransac import PAPER_PROTOCOL, relative_pose

__all__ = ["FNNetModule"]


class FNNetModule(L.LightningModule):
    """FN-Net with OANet's losses, metrics and optimizer.

    The network and the loss are given whole (in a config, by ``class_path``), so their arguments are written in
    one place, their own classes::

        model:
          class_path: kornia_fn_training.module.FNNetModule
          init_args:
            net: {class_path: kornia_fn.FNNet, init_args: {side_channels: 2, channels: 64}}
            loss: {class_path: kornia_fn.losses.FNNetLoss, init_args: {essential_warmup_steps: 800}}

    Args:
        net: the network, e.g. :class:`kornia_fn.model.FNNet` (``level2="oa"`` for OANet); its
            ``side_channels`` must equal the number of ``side_info`` channels.
        loss: the training loss (default :class:`kornia_fn.losses.FNNetLoss` with its defaults); its
            ``label_threshold`` is also the inlier rule of the precision / recall metrics.
        side_info: the data's side channels, in order (must equal the datamodule's ``side_info``).
        lr: Adam's learning rate (OANet: 1e-3).
        cheirality_top_fraction: share of correspondences, by logit, for the cheirality test of the pose
            without RANSAC (OANet: 0.1).
        test_robust_method: for ``test``: also report the pose after RANSAC on the predicted inliers with
            this OpenCV method (``"ransac"``, ``"magsac"``), or ``None``.
        test_robust_threshold: RANSAC threshold in normalized coordinates (paper: 1e-3).
    """

    def __init__(
        self,
        net: FNNet,
        loss: Optional[FNNetLoss] = None,
        side_info: Sequence[str] = DEFAULT_SIDE_INFO,
        lr: float = 1e-3,
        cheirality_top_fraction: Optional[float] = 0.1,
        test_robust_method: Optional[str] = "ransac",
        test_robust_threshold: float = PAPER_PROTOCOL.threshold,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["net", "loss"])
        self.side_info = tuple(side_info)
        if net.side_channels != len(self.side_info):
            raise ValueError(
                f"FNNetModule: the network takes {net.side_channels} side channel(s) but side_info lists "
                f"{len(self.side_info)} ({list(self.side_info)}); set net's side_channels to {len(self.side_info)}."
            )
        self.net = net
        self.loss = loss if loss is not None else FNNetLoss()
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
        checkpoint["net_config"] = dict(self.net.config)  # what kornia_fn_training.export_weights rebuilds the net from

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
        per_pair = classification_metrics_per_pair(logits, batch["ys"], mask, self.loss.label_threshold)
        record.update({key: per_pair[key].cpu() for key in ("precision", "recall", "f_score")})
        if robust:
            fit = relative_pose(x0, x1, self.hparams.test_robust_method, (logits > 0) & mask, protocol="paper",
                                threshold=self.hparams.test_robust_threshold)
            record["pose_error_ransac"] = pose_error(fit.R, fit.t, batch["R"], batch["t"]).cpu()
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
        return filter_side_info(self.side_info)
