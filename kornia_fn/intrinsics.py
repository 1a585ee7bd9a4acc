r"""Camera intrinsics as pinhole matrices: built from focal lengths and a principal point, guessed, averaged.

- :func:`intrinsics_matrix`: ``K`` from ``fx, fy, cx, cy`` per pair.
- :func:`mean_focal`: the focal length that turns a pixel threshold into normalized units.
- :func:`image_size_intrinsics` / :func:`extent_intrinsics`: the pseudo-intrinsics of FNFilter's fundamental-matrix
  mode, from the image size or, without one, from the keypoints' bounding box
  (:mod:`kornia_fn.ransac.fundamental` says why this normalization).

Pure torch functions on batches, differentiable where the arithmetic is.
"""

from __future__ import annotations

from typing import Optional

import torch
from kornia.core.check import KORNIA_CHECK_SHAPE

from .matching import APPROXIMATE_FOCAL_FACTOR

__all__ = [
    "NORMALIZATION_FOCAL_FACTOR",
    "extent_intrinsics",
    "image_size_intrinsics",
    "intrinsics_matrix",
    "mean_focal",
]

#: The pseudo focal length of F mode's normalization, as a multiple of the larger image side.
NORMALIZATION_FOCAL_FACTOR = APPROXIMATE_FOCAL_FACTOR


def intrinsics_matrix(fx: torch.Tensor, fy: torch.Tensor, cx: torch.Tensor, cy: torch.Tensor) -> torch.Tensor:
    r"""Pinhole intrinsics :math:`K = [[f_x, 0, c_x], [0, f_y, c_y], [0, 0, 1]]` of every pair.

    Args:
        fx: focal length along x, in pixels.
        fy: focal length along y, in pixels.
        cx: principal point x, in pixels.
        cy: principal point y, in pixels.

    Returns:
        ``K`` in the inputs' (broadcast) dtype and device.

    Shape:
        - fx, fy, cx, cy: :math:`(B,)` (broadcastable to one another)
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> intrinsics_matrix(torch.tensor([500.]), torch.tensor([510.]), torch.tensor([320.]), torch.tensor([240.]))
        tensor([[[500.,   0., 320.],
                 [  0., 510., 240.],
                 [  0.,   0.,   1.]]])
    """
    fx, fy, cx, cy = torch.broadcast_tensors(fx, fy, cx, cy)
    zero, one = torch.zeros_like(fx), torch.ones_like(fx)
    rows = (fx, zero, cx), (zero, fy, cy), (zero, zero, one)
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


def mean_focal(K0: torch.Tensor, K1: torch.Tensor) -> torch.Tensor:
    r"""The mean of ``fx`` and ``fy`` of both cameras: the scale of a pixel threshold in normalized units.

    Shape:
        - K0, K1: :math:`(B, 3, 3)`
        - Output: :math:`(B,)`

    Example:
        >>> K = torch.tensor([[[500., 0., 320.], [0., 700., 240.], [0., 0., 1.]]])
        >>> mean_focal(K, K)
        tensor([600.])
    """
    KORNIA_CHECK_SHAPE(K0, ["B", "3", "3"])
    KORNIA_CHECK_SHAPE(K1, ["B", "3", "3"])
    return (K0[:, 0, 0] + K0[:, 1, 1] + K1[:, 0, 0] + K1[:, 1, 1]) / 4


def image_size_intrinsics(image_size: torch.Tensor, focal_factor: Optional[float] = None) -> torch.Tensor:
    r"""Pseudo-intrinsics of images of size ``(W, H)``: centre principal point, focal ``focal_factor * max(W, H)``.

    Args:
        image_size: ``(width, height)`` in pixels per pair.
        focal_factor: the focal length as a multiple of the larger side (default
            :data:`NORMALIZATION_FOCAL_FACTOR`, read at call time).

    Returns:
        ``K`` per pair, in ``image_size``'s dtype (at least float32).

    Shape:
        - image_size: :math:`(B, 2)`
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> image_size_intrinsics(torch.tensor([[640., 480.]]))[0]
        tensor([[768.0000,   0.0000, 319.5000],
                [  0.0000, 768.0000, 239.5000],
                [  0.0000,   0.0000,   1.0000]])
    """
    size = image_size.to(torch.promote_types(image_size.dtype, torch.float32))
    focal = (NORMALIZATION_FOCAL_FACTOR if focal_factor is None else focal_factor) * size.amax(dim=-1)
    centre = (size - 1) / 2
    return intrinsics_matrix(focal, focal, centre[:, 0], centre[:, 1])


def extent_intrinsics(
    keypoints: torch.Tensor, mask: Optional[torch.Tensor] = None, focal_factor: Optional[float] = None
) -> torch.Tensor:
    r"""Pseudo-intrinsics from the keypoints' bounding box, where the image size is not known.

    The box of the valid keypoints of each pair stands in for the image: principal point at its centre, focal
    ``focal_factor`` times its larger side (at least one pixel). Equivariant to scaling and shifting the keypoints.

    Shape:
        - keypoints: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> extent_intrinsics(torch.tensor([[[0., 0.], [639., 479.], [100., 50.]]]))[0, :2]
        tensor([[766.8000,   0.0000, 319.5000],
                [  0.0000, 766.8000, 239.5000]])
    """
    valid = torch.isfinite(keypoints).all(dim=-1)
    if mask is not None:
        valid = valid & mask
    big = torch.finfo(keypoints.dtype).max
    low = torch.where(valid[..., None], keypoints, torch.full_like(keypoints, big)).amin(dim=1)
    high = torch.where(valid[..., None], keypoints, torch.full_like(keypoints, -big)).amax(dim=1)
    none = ~valid.any(dim=1, keepdim=True)
    low, high = torch.where(none, 0.0, low), torch.where(none, 1.0, high)
    factor = NORMALIZATION_FOCAL_FACTOR if focal_factor is None else focal_factor
    focal = factor * (high - low).amax(dim=-1).clamp_min(1.0)
    centre = (low + high) / 2
    return intrinsics_matrix(focal, focal, centre[:, 0], centre[:, 1])
