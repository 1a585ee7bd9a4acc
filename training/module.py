"""The LightningModule that trains FN-Net (or its OANet variant) on OANet-format batches."""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import lightning as L
import torch
from torch import nn
from lightning.pytorch.utilities import rank_zero_warn

from kornia_fn.data.oanet import DEFAULT_SIDE_INFO, data_side_info, filter_side_info
from kornia_fn.errors import InputError
from kornia_fn.evaluation import (
    CLASSIFICATION_KEYS,
    OWN,
    ROBUST_STEPS,
    error_key,
    evaluate_pairs,
    failed_key,
    join_records,
    summarize_pairs,
)
from kornia_fn.layers import Shrinkage
from kornia_fn.losses import FNNetLoss
from kornia_fn.model import FNNet
from kornia_fn.ransac import PROTOCOLS
from kornia_fn.tools import in_percent

__all__ = ["FNNetModule", "validation_line"]

#: :meth:`FNNetModule.training_step` ends a run after this many batches in a row without a step, where an epoch's
#: number of batches is not known.
MAX_BATCHES_WITHOUT_A_STEP = 1000

#: The metrics of the line printed at each validation.
VALIDATION_SHOWN = ("mAP@5", "mAP@20", "AUC@5", "precision", "recall", "f_score")


def validation_line(step: int, metrics: dict[str, float]) -> str:
    """The line printed at a validation: the shares in percent, as the tools' summaries
    (:func:`kornia_fn.tools.in_percent`); the logged metrics stay fractions.

    Example:
        >>> validation_line(100, {"mAP@5": 0.28, "recall": 0.5})
        'step 100 validation (percent): mAP@5 28.0, recall 50.0'
    """
    shares = in_percent(metrics, digits=1)
    return f"step {step} validation (percent): " + ", ".join(f"{k} {shares[k]:.1f}" for k in metrics)


def _load_weights(net: FNNet, weights: str, side_info: Sequence[str]) -> None:
    """``net`` takes the weights of an FNFilter checkpoint (shipped name or path) of the same settings."""
    from kornia_fn.pretrained import load_checkpoint

    source, source_side = load_checkpoint(weights)
    differences = [f"{key}: {value!r} there, {dict(net.config).get(key)!r} here"
                   for key, value in dict(source.config).items() if dict(net.config).get(key) != value]
    # The checkpoint names its side inputs as FNFilter does ("ratio"), the data as the files do ("ratios").
    other_side = tuple(source_side) != filter_side_info(side_info)
    if differences or other_side:
        raise ValueError(
            f"FNNetModule: init_weights {weights!r} are of another network: "
            + "; ".join(differences + ([f"side_info: {list(data_side_info(source_side))} there, {list(side_info)} "
                                        "here"] if other_side else []))
            + "; set the net's init_args (and side_info) to those of the weights")
    net.load_state_dict(source.state_dict())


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
        test_robust: for ``test``: also report the pose after these robust steps
            (:data:`kornia_fn.evaluation.ROBUST_STEPS`: ``"guided"``, FNFilter's; ``"ransac"``, ``"poselib"``, ...
            on the network's inliers), logged as ``test/STEP_mAP@5`` and so on; ``[]`` for none.
        test_protocol: the robust steps' protocol, ``"paper"`` (1e-3 normalized, OANet's "with RANSAC") or
            ``"strong"`` (1 px, OpenCV at 10,000 iterations / 0.99999) (:data:`kornia_fn.ransac.PROTOCOLS`).
        init_weights: start from these weights (fine-tuning): a name of the shipped ones (``"any"``, ``"sift"``) or
            an FNFilter checkpoint path; their network settings and side information must be ``net``'s and
            ``side_info``. ``None``: ``net`` as built (random).
        freeze_norm_statistics: fine-tuning keeps the normalization statistics of ``init_weights`` and normalizes
            with them (batch norms of the features, and of the shrinkage's per-pair MLP, in eval mode while the
            rest trains): a batch of a few pairs, one of them with a wild first-stage E, otherwise moves those
            running variances by orders of magnitude (measured: the second stage's shrinkage from 0.003 to 7e4
            in 300 steps of rolled real pairs).

    Validation logs the pose of the network's own E (``val/mAP@5``, ...) and the precision / recall of its inliers;
    ``test`` adds the robust steps. Both are :func:`kornia_fn.evaluation.evaluate_pairs` per batch; under DDP every
    process evaluates its share of the pairs, the per-pair records are gathered, and the metrics are computed once,
    over every pair of the split, and logged alike on every process.
    """

    def __init__(
        self,
        net: FNNet,
        loss: Optional[FNNetLoss] = None,
        side_info: Sequence[str] = DEFAULT_SIDE_INFO,
        lr: float = 1e-3,
        cheirality_top_fraction: Optional[float] = 0.1,
        test_robust: Sequence[str] = ("guided", "ransac"),
        test_protocol: str = "paper",
        init_weights: Optional[str] = None,
        freeze_norm_statistics: bool = False,
    ) -> None:
        super().__init__()
        unknown = [step for step in test_robust if step not in ROBUST_STEPS or step == OWN]
        if unknown:
            raise InputError(f"FNNetModule: unknown test_robust step {unknown[0]!r}; choose from "
                             f"{[step for step in ROBUST_STEPS if step != OWN]}")
        if test_protocol not in PROTOCOLS:
            raise InputError(f"FNNetModule: unknown test_protocol {test_protocol!r}; choose from {sorted(PROTOCOLS)}")
        if not (isinstance(lr, (int, float)) and 0 < lr < float("inf")):
            raise InputError(f"FNNetModule: lr must be a positive finite learning rate, got {lr!r}")
        if cheirality_top_fraction is not None and not (isinstance(cheirality_top_fraction, (int, float))
                                                        and 0 < cheirality_top_fraction <= 1):
            raise InputError("FNNetModule: cheirality_top_fraction must be in (0, 1] (the share of correspondences "
                             f"by logit) or None, got {cheirality_top_fraction!r}")
        self.save_hyperparameters(ignore=["net", "loss"])
        self.side_info = tuple(side_info)
        if net.side_channels != len(self.side_info):
            raise ValueError(
                f"FNNetModule: the network takes {net.side_channels} side channel(s) but side_info lists "
                f"{len(self.side_info)} ({list(self.side_info)}); set net's side_channels to {len(self.side_info)}."
            )
        if init_weights is not None:
            _load_weights(net, init_weights, self.side_info)
        self.net = net
        self.freeze_norm_statistics = freeze_norm_statistics
        self.loss = loss if loss is not None else FNNetLoss()
        self.skipped_steps = 0
        self._batches_without_a_step = 0  # in a row: every pair skipped as corrupt, or a non-finite loss
        self._buffers_before_step: dict[str, torch.Tensor] = {}  # the network's buffers before this step's forward
        self._eval_records: list[dict[str, torch.Tensor]] = []

    def train(self, mode: bool = True) -> "FNNetModule":
        super().train(mode)
        if mode and self.freeze_norm_statistics:
            for module in self.net.modules():
                if isinstance(module, (nn.modules.batchnorm._BatchNorm, Shrinkage)):
                    module.eval()
        return self

    def on_train_start(self) -> None:
        self.train()  # Lightning keeps each module's own mode and never calls train() itself
        for optimizer in self.trainer.optimizers:  # a resumed optimizer keeps its own lr unless told
            for group in optimizer.param_groups:
                if group["lr"] != self.hparams.lr:
                    rank_zero_warn(f"the checkpoint's learning rate {group['lr']:g} replaced by the config's lr "
                                   f"{self.hparams.lr:g}")
                    group["lr"] = self.hparams.lr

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
            self._no_step("every pair of a batch skipped as corrupt")
            return None
        self._buffers_before_step = {name: buffer.clone() for name, buffer in self.net.named_buffers()}
        outputs = self(batch)
        total, parts = self.loss(outputs, batch["ys"], batch["R"], batch["t"], batch["mask"], step=self.global_step)
        if not torch.isfinite(total):
            self._count_skipped("non-finite loss")
            self._no_step("a non-finite loss")
            return None
        self._batches_without_a_step = 0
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

    def _no_step(self, why: str) -> None:
        """A batch without an optimizer step; a whole epoch's worth of them in a row ends the run (it would never
        take a step, and a run of ``max_steps`` would never end)."""
        self._batches_without_a_step += 1
        per_epoch = self.trainer.num_training_batches if self._trainer is not None else math.inf
        bound = per_epoch if math.isfinite(per_epoch) and per_epoch > 0 else MAX_BATCHES_WITHOUT_A_STEP
        if self._batches_without_a_step >= bound:
            raise InputError(f"FNNetModule: {self._batches_without_a_step} batches in a row without a step (the last: "
                             f"{why}; see the warnings above): the training data gives nothing to learn from "
                             "(all its pairs corrupt under --data.init_args.on_error skip, or weights that give "
                             "non-finite losses)")

    def _count_skipped(self, reason: str) -> None:
        """A skipped step leaves the network as it was: its forward pass had already moved the normalization
        statistics (running means and variances), which a batch of wild values makes infinite for good."""
        saved = getattr(self, "_buffers_before_step", None)
        if saved:
            with torch.no_grad():
                for name, buffer in self.net.named_buffers():
                    buffer.copy_(saved[name])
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
    def _steps(self, prefix: str) -> tuple[str, ...]:
        return (OWN, *self.hparams.test_robust) if prefix == "test" else (OWN,)

    def _evaluate_batch(self, batch: Optional[dict[str, torch.Tensor]], prefix: str) -> None:
        if batch is None:  # every pair of the batch was skipped as corrupt
            return
        self._eval_records.append(evaluate_pairs(
            self.net, batch, self._steps(prefix), protocol=self.hparams.test_protocol,
            top_fraction=self.hparams.cheirality_top_fraction, label_threshold=self.loss.label_threshold,
        ))

    def _all_records(self, prefix: str) -> dict[str, torch.Tensor]:
        """This process's records joined with every other process's, each pair once, in the order of the file.

        All values travel as float64 (exact for the pair indices and the counts), in one process as in several,
        so that the metrics are the same to the last digit however many processes evaluated the split.
        """
        keys = ["index", *CLASSIFICATION_KEYS]
        for step in self._steps(prefix):
            keys += [error_key(step), failed_key(step)]
        local = {key: value.double() for key, value in join_records(self._eval_records, keys).items()}
        self._eval_records.clear()
        if self.trainer.world_size == 1:
            return local
        counts = self.all_gather(torch.tensor(len(local["index"]), device=self.device))
        most = int(counts.max())
        # all_gather needs equal shapes: every share is padded to the largest with index -1, dropped after.
        padded = {key: torch.nn.functional.pad(value, (0, most - len(value)), value=-1.0)
                  for key, value in local.items()}
        gathered = {key: value.cpu() for key, value in self.all_gather(padded).items()}
        shares = [{key: value[rank] for key, value in gathered.items()} for rank in range(self.trainer.world_size)]
        return join_records([{key: value[share["index"] >= 0] for key, value in share.items()} for share in shares],
                            keys)

    def _log_evaluation(self, prefix: str) -> dict[str, float]:
        records = self._all_records(prefix)
        if not len(records["index"]):
            if self.trainer.sanity_checking:  # its few batches only
                return {}
            split = {"val": "validation", "test": "test"}[prefix]
            raise InputError(f"FNNetModule: every pair of the {split} split was skipped as corrupt "
                             "(--data.init_args.on_error skip; see the warnings above): nothing to score")
        summary = summarize_pairs(records, self._steps(prefix))
        not_pose = {*CLASSIFICATION_KEYS, "f_score_per_pair", "failed"}
        metrics = {f"{prefix}/{'' if step == OWN else step + '_'}{k}": v
                   for step, values in summary.items() for k, v in values.items() if k not in not_pose}
        metrics.update({f"{prefix}/{k}": summary[OWN][k] for k in CLASSIFICATION_KEYS})
        metrics = {k: (v if math.isfinite(v) else 0.0) for k, v in metrics.items()}
        # The values are already those of the whole split, equal on every process: "max" keeps them exact (a mean
        # would round) and tells Lightning they are synchronized.
        self.log_dict(metrics, sync_dist=True, reduce_fx="max")
        if prefix == "val" and not self.trainer.sanity_checking:
            self.print(validation_line(self.global_step, {k: metrics[f"{prefix}/{k}"] for k in VALIDATION_SHOWN}))
        return metrics

    def validation_step(self, batch: Optional[dict[str, torch.Tensor]], batch_idx: int) -> None:
        self._evaluate_batch(batch, "val")

    def on_validation_epoch_end(self) -> None:
        self._log_evaluation("val")

    def test_step(self, batch: Optional[dict[str, torch.Tensor]], batch_idx: int) -> None:
        self._evaluate_batch(batch, "test")

    def on_test_epoch_end(self) -> None:
        self._log_evaluation("test")

    def predict_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> dict[str, torch.Tensor]:
        outputs = self(batch)
        mask = batch.get("mask")
        if mask is None:
            mask = torch.ones(batch["xs"].shape[:2], dtype=torch.bool, device=batch["xs"].device)
        return {"logits": outputs["logits"][-1], "E": outputs["E"][-1], "index": batch["index"], "mask": mask}

    def filter_side_info(self) -> tuple[str, ...]:
        """The side information names :class:`kornia_fn.FNFilter` uses for this model's inputs."""
        return filter_side_info(self.side_info)
