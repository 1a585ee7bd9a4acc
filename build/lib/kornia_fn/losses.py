"""FN-Net's training losses (OANet's recipe), shared by ``kornia-fn fit`` and end-to-end fine-tuning."""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from .geometry import LABEL_THRESHOLD, essential_from_pose, inlier_labels, symmetric_epipolar_distance

__all__ = ["FNNetLoss", "classification_loss", "essential_loss", "virtual_correspondences"]


def classification_loss(logits: torch.Tensor, labels: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
    r"""Balanced binary cross-entropy: half the mean over inliers plus half the mean over outliers, per pair.

    :math:`\ell_i = -\log\sigma(c_i z_i)` with :math:`c_i = \pm 1`; a pair without inliers (or outliers)
    contributes 0 for that half. Averaged over pairs.

    Shape:
        - logits: :math:`(B, N)`, labels: :math:`(B, N)` bool, mask: :math:`(B, N)` bool
        - Output: scalar

    Example:
        >>> classification_loss(torch.tensor([[4.0, -4.0]]), torch.tensor([[True, False]])) < 0.02
        tensor(True)
    """
    labels = labels.bool()
    valid = torch.ones_like(labels) if mask is None else mask.bool()
    per_match = F.softplus(-torch.where(labels, logits, -logits))
    positives = (labels & valid).to(logits.dtype)
    negatives = (~labels & valid).to(logits.dtype)
    loss_pos = (per_match * positives).sum(1) / positives.sum(1).clamp_min(1)
    loss_neg = (per_match * negatives).sum(1) / negatives.sum(1).clamp_min(1)
    return (0.5 * loss_pos + 0.5 * loss_neg).mean()


def virtual_correspondences(
    R: torch.Tensor, t: torch.Tensor, grid_size: int = 10
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Correspondences that are exact under the ground-truth motion, for the essential loss.

    A ``grid_size`` x ``grid_size`` grid over :math:`[-1, 1]^2` in the first image; each point's partner is the
    foot of the perpendicular from the same coordinates onto its epipolar line :math:`E x_0` in the second
    image, so :math:`x_1^\top E x_0 = 0` holds exactly (OANet moved both points with ``cv2.correctMatches``).

    Shape:
        - R: :math:`(B, 3, 3)`, t: :math:`(B, 3, 1)`
        - Output: two :math:`(B, G^2, 2)` tensors

    Example:
        >>> x0, x1 = virtual_correspondences(torch.eye(3)[None], torch.tensor([[[1.], [0.], [0.]]]), 4)
        >>> x0.shape
        torch.Size([1, 16, 2])
    """
    E = essential_from_pose(R, t)
    axis = torch.linspace(-1, 1, grid_size, dtype=E.dtype, device=E.device)
    gy, gx = torch.meshgrid(axis, axis, indexing="ij")
    x0 = torch.stack([gx.flatten(), gy.flatten()], -1).expand(E.shape[0], -1, -1)
    lines = torch.cat([x0, torch.ones_like(x0[..., :1])], -1) @ E.transpose(1, 2)  # (B, G^2, 3): rows E x0
    normal = lines[..., :2]
    norm2 = normal.square().sum(-1, keepdim=True).clamp_min(torch.finfo(E.dtype).eps)
    offset = (x0 * normal).sum(-1, keepdim=True) + lines[..., 2:]
    x1 = x0 - offset / norm2 * normal
    return x0, x1


def essential_loss(E: torch.Tensor, x0: torch.Tensor, x1: torch.Tensor, clamp: float = 0.1) -> torch.Tensor:
    r"""Mean clamped symmetric epipolar distance of exact (virtual) correspondences under a predicted ``E``.

    Built on :func:`kornia.geometry.epipolar.symmetrical_epipolar_distance` (through
    :func:`kornia_fn.geometry.symmetric_epipolar_distance`); scale-free in ``E``.

    Shape:
        - E: :math:`(B, 3, 3)`, x0, x1: :math:`(B, M, 2)`
        - Output: scalar

    Example:
        >>> R, t = torch.eye(3)[None], torch.tensor([[[1.], [0.], [0.]]])
        >>> x0, x1 = virtual_correspondences(R, t)
        >>> essential_loss(essential_from_pose(R, t), x0, x1) < 1e-12
        tensor(True)
    """
    return symmetric_epipolar_distance(x0, x1, E).clamp(max=clamp).mean()


class FNNetLoss(nn.Module):
    r"""OANet's loss on every stage: classification plus, after a warm-up, the essential loss.

    Args:
        classification_weight: weight of :func:`classification_loss` (OANet: 1.0).
        essential_weight: weight of :func:`essential_loss` (OANet: 0.5).
        essential_warmup_steps: the essential term is on from this global step (OANet: 20 000).
        essential_clamp: clamp of the per-point essential loss (OANet: 0.1).
        label_threshold: inlier rule on the ground-truth residual ``ys``.
        grid_size: virtual correspondences per side.

    Example:
        >>> loss = FNNetLoss(essential_warmup_steps=0)
        >>> out = {"logits": [torch.zeros(1, 8)], "E": [torch.eye(3)[None]]}
        >>> total, parts = loss(out, torch.rand(1, 8), torch.eye(3)[None], torch.ones(1, 3, 1), step=0)
        >>> sorted(parts)
        ['classification', 'essential']
    """

    def __init__(
        self,
        classification_weight: float = 1.0,
        essential_weight: float = 0.5,
        essential_warmup_steps: int = 20_000,
        essential_clamp: float = 0.1,
        label_threshold: float = LABEL_THRESHOLD,
        grid_size: int = 10,
    ) -> None:
        super().__init__()
        self.classification_weight = classification_weight
        self.essential_weight = essential_weight
        self.essential_warmup_steps = essential_warmup_steps
        self.essential_clamp = essential_clamp
        self.label_threshold = label_threshold
        self.grid_size = grid_size

    def forward(
        self,
        outputs: dict[str, list[torch.Tensor]],
        ys: torch.Tensor,
        R: torch.Tensor,
        t: torch.Tensor,
        mask: Optional[torch.Tensor] = None,
        step: int = 0,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Total loss and its parts (summed over stages) for :class:`~kornia_fn.model.FNNet` outputs."""
        labels = inlier_labels(ys, self.label_threshold)
        use_essential = self.essential_weight > 0 and step >= self.essential_warmup_steps
        if use_essential:
            x0, x1 = virtual_correspondences(R.to(torch.float64), t.to(torch.float64), self.grid_size)
        classification = torch.zeros((), dtype=ys.dtype, device=ys.device)
        essential = torch.zeros((), dtype=ys.dtype, device=ys.device)
        for logits, E in zip(outputs["logits"], outputs["E"]):
            classification = classification + classification_loss(logits, labels, mask)
            if use_essential:
                essential = essential + essential_loss(E, x0.to(E.dtype), x1.to(E.dtype), self.essential_clamp)
        total = self.classification_weight * classification + self.essential_weight * essential
        return total, {"classification": classification.detach(), "essential": essential.detach()}
