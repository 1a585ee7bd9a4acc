"""Exact augmentations of correspondence pairs: each one moves the keypoints and the ground truth together.

:func:`roll_views` turns each camera about its optical axis (a photo held tilted or sideways): the normalized
keypoints of that view rotate in the image plane and the relative pose follows, so every epipolar residual, and so
every label, is unchanged. FN-Net works on normalized coordinates and is not invariant to it by construction; the
training data modules draw rolls per pair (``roll_probability``, :func:`random_roll_batch`).
"""

from __future__ import annotations

import math
from typing import Optional

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

__all__ = ["random_roll_batch", "roll_matrix", "roll_views"]


def roll_matrix(angle: torch.Tensor) -> torch.Tensor:
    """The rotation about the optical axis (the camera's z) by ``angle`` radians.

    Shape:
        - angle: :math:`(B,)`
        - output: :math:`(B, 3, 3)`

    Example:
        >>> (roll_matrix(torch.tensor([math.pi / 2])) @ torch.tensor([1.0, 0.0, 1.0])).round().tolist()  # x to y
        [[-0.0, 1.0, 1.0]]
    """
    zero = torch.zeros_like(angle)
    return axis_angle_to_rotation_matrix(torch.stack([zero, zero, angle], dim=-1))


def roll_views(xs: torch.Tensor, R: torch.Tensor, t: torch.Tensor, angle0: torch.Tensor,
               angle1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pairs seen by cameras rolled about their optical axes: camera 0 by ``angle0``, camera 1 by ``angle1``.

    A point ``X`` in a camera's frame is ``Rz X`` in the rolled camera's, so its normalized keypoint rotates by the
    same angle in the image plane and the relative pose ``X1 = R X0 + t`` becomes ``R' = Rz1 R Rz0^T``,
    ``t' = Rz1 t``. Epipolar residuals (``x1'^T E' x0' = x1^T E x0``, the lines' normals rotate too) are kept.

    Args:
        xs: normalized correspondences ``[x0, y0, x1, y1]``.
        R: relative rotations, camera 0 to camera 1.
        t: relative translations.
        angle0: roll of camera 0 per pair, radians.
        angle1: roll of camera 1 per pair, radians.

    Returns:
        ``(xs, R, t)`` of the rolled cameras, in the inputs' dtype.

    Shape:
        - xs: :math:`(B, N, 4)`
        - R: :math:`(B, 3, 3)`
        - t: :math:`(B, 3, 1)`
        - angle0, angle1: :math:`(B,)`

    Example:
        >>> xs = torch.tensor([[[1.0, 0.0, 0.5, 0.0]]])
        >>> out, R, t = roll_views(xs, torch.eye(3)[None], torch.ones(1, 3, 1), torch.zeros(1), torch.full((1,), math.pi))
        >>> out.round(decimals=4)
        tensor([[[ 1.0000,  0.0000, -0.5000, -0.0000]]])
    """
    if xs.dim() != 3 or xs.shape[-1] != 4:
        raise ValueError(f"roll_views: xs must be (B, N, 4), got {tuple(xs.shape)}")
    if not xs.is_floating_point():
        raise ValueError(f"roll_views: xs must be floating point (normalized coordinates), got {xs.dtype}")
    batch = xs.shape[0]
    for name, angle in (("angle0", angle0), ("angle1", angle1)):
        if angle.shape != (batch,):
            raise ValueError(f"roll_views: {name} must be ({batch},), one angle per pair, got {tuple(angle.shape)}")
        if not bool(torch.isfinite(angle).all()):
            raise ValueError(f"roll_views: {name} holds NaN or infinite angles")
    Rz0, Rz1 = roll_matrix(angle0.to(xs.dtype)), roll_matrix(angle1.to(xs.dtype))
    x0 = xs[..., :2] @ Rz0[:, :2, :2].transpose(1, 2)
    x1 = xs[..., 2:] @ Rz1[:, :2, :2].transpose(1, 2)
    R_rolled = Rz1.to(R.dtype) @ R @ Rz0.to(R.dtype).transpose(1, 2)
    return torch.cat([x0, x1], dim=-1), R_rolled, Rz1.to(t.dtype) @ t


def random_roll_batch(batch: Optional[dict[str, torch.Tensor]], probability: float, max_roll_deg: float = 180.0,
                      generator: Optional[torch.Generator] = None) -> Optional[dict[str, torch.Tensor]]:
    """A collated batch (:func:`kornia_fn.data.collate.collate_pairs`) with, for a share ``probability`` of its
    pairs, both cameras rolled by independent angles uniform in ``[-max_roll_deg, max_roll_deg]``; the others as
    they were. ``xs``, ``R`` and ``t`` change; labels, side inputs and intrinsics (``fx = fy`` about the principal
    point) stay valid. ``None`` (an empty batch) passes through.

    Example:
        >>> b = {"xs": torch.rand(2, 5, 4), "R": torch.eye(3).expand(2, 3, 3), "t": torch.ones(2, 3, 1)}
        >>> random_roll_batch(b, 0.0)["xs"].equal(b["xs"])
        True
    """
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"roll probability must be in [0, 1], got {probability}")
    if batch is None or probability == 0.0:
        return batch
    num_pairs = batch["xs"].shape[0]
    rolled = torch.rand(num_pairs, generator=generator) < probability
    limit = math.radians(max_roll_deg)
    angles = (2 * torch.rand(2, num_pairs, generator=generator) - 1) * limit * rolled
    xs, R, t = roll_views(batch["xs"], batch["R"], batch["t"], angles[0], angles[1])
    return {**batch, "xs": xs, "R": R, "t": t}
