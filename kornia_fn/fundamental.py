r"""Fundamental-matrix mode for uncalibrated images: normalization by the image size and a guided RANSAC on F.

Without intrinsics there is no essential matrix and no pose, only the fundamental matrix :math:`F` in pixels,
:math:`u_1^\top F u_0 = 0`. :class:`kornia_fn.FNFilter` runs this mode when the input has no ``K0`` / ``K1``
(``mode="auto"``) or with ``mode="fundamental"``:

1. **Normalization.** The keypoints are normalized by a *pseudo-intrinsics* matrix built from the image size
   (:func:`image_size_intrinsics`): principal point at the image centre :math:`((W - 1) / 2, (H - 1) / 2)` and a
   focal length of :data:`NORMALIZATION_FOCAL_FACTOR` :math:`\times \max(W, H)`, the same guess as
   :func:`kornia_fn.matching.approximate_intrinsics`. FN-Net was trained on coordinates normalized by the true
   intrinsics; this scale gives the coordinates the spread they would have for a typical camera (a ~45 degree field
   of view), closer to what the network saw than Hartley's :math:`\sqrt 2` spread. Without an image size the
   keypoints' bounding box stands in for the image (:func:`extent_intrinsics`). The eight-point itself does not
   depend on this choice: Kornia's :func:`~kornia.geometry.epipolar.find_fundamental` Hartley-normalizes
   internally.
2. **Network.** FN-Net runs unchanged; its weighted eight-point now estimates the fundamental matrix of the
   normalized coordinates, :math:`F_n`, and :math:`F = T_1^\top F_n T_0` in pixels with :math:`T = K_{pseudo}^{-1}`
   (:func:`kornia.geometry.epipolar.fundamental_from_essential`).
3. **Robust step.** :func:`guided_ransac_fundamental`: minimal samples of eight correspondences drawn in proportion
   to the network's weights (as :func:`kornia_fn.ransac.guided_ransac`), solved by the eight-point (rank 2), MSAC on
   the Sampson distance *in pixels*, local optimization by weighted eight-point on the inliers. No OpenCV.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Union

import torch
from kornia.geometry.epipolar import fundamental_from_essential

from .errors import InputError
from .geometry import MIN_CORRESPONDENCES, unit_frobenius, weighted_eight_point
from .matching import APPROXIMATE_FOCAL_FACTOR
from .ransac import (
    GuidedRansacConfig,
    _check_inputs,
    _check_options,
    _final_inliers,
    _prepared,
    _search,
    _threshold_per_pair,
    full_precision,
)

__all__ = [
    "FundamentalRansacResult",
    "NORMALIZATION_FOCAL_FACTOR",
    "extent_intrinsics",
    "fundamental_from_normalized",
    "guided_ransac_fundamental",
    "image_size_intrinsics",
]

#: The pseudo focal length of F mode's normalization, as a multiple of the larger image side.
NORMALIZATION_FOCAL_FACTOR = APPROXIMATE_FOCAL_FACTOR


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
    K = torch.zeros(size.shape[0], 3, 3, dtype=size.dtype, device=size.device)
    K[:, 0, 0], K[:, 1, 1], K[:, 2, 2] = focal, focal, 1.0
    K[:, :2, 2] = (size - 1) / 2
    return K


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
    K = torch.zeros(keypoints.shape[0], 3, 3, dtype=keypoints.dtype, device=keypoints.device)
    K[:, 0, 0], K[:, 1, 1], K[:, 2, 2] = focal, focal, 1.0
    K[:, :2, 2] = (low + high) / 2
    return K


def fundamental_from_normalized(F_normalized: torch.Tensor, K0: torch.Tensor, K1: torch.Tensor) -> torch.Tensor:
    r"""The pixel fundamental matrix :math:`K_1^{-\top} F_n K_0^{-1}` of one fitted on normalized coordinates, unit norm.

    Shape:
        - F_normalized, K0, K1: :math:`(B, 3, 3)`
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> K = image_size_intrinsics(torch.tensor([[640., 480.]]))
        >>> fundamental_from_normalized(torch.eye(3)[None], K, K).flatten(1).norm(dim=1)
        tensor([1.])
    """
    return unit_frobenius(fundamental_from_essential(F_normalized, K0.to(F_normalized.dtype),
                                                     K1.to(F_normalized.dtype)))


class FundamentalRansacResult(NamedTuple):
    r"""What :func:`guided_ransac_fundamental` returns; every field is ``(B, ...)``.

    Attributes:
        F: fundamental matrices in pixels, :math:`u_1^\top F u_0 = 0`, unit Frobenius norm, NaN where not ``valid``.
        inliers: ``(B, N)`` bool, Sampson distance at most the threshold (pixels); all False where not valid.
        num_inliers: ``(B,)`` int64.
        score: ``(B,)`` MSAC score, higher is better (0 where not valid).
        valid: ``(B,)`` bool.
    """

    F: torch.Tensor
    inliers: torch.Tensor
    num_inliers: torch.Tensor
    score: torch.Tensor
    valid: torch.Tensor


def _as_is(F: torch.Tensor) -> torch.Tensor:
    """A fundamental matrix needs no projection: the eight-point's rank-2 result is one."""
    return F


def _eight_point_candidates(s0: torch.Tensor, s1: torch.Tensor) -> torch.Tensor:
    """One fundamental matrix ``(B, H, 3, 3)`` per minimal sample of eight ``(B, H, 8, 2)``, unweighted."""
    B, H, size, _ = s0.shape
    ones = torch.ones(B * H, size, dtype=s0.dtype, device=s0.device)
    return weighted_eight_point(s0.reshape(B * H, size, 2), s1.reshape(B * H, size, 2), ones).reshape(B, H, 3, 3)


@full_precision
def guided_ransac_fundamental(
    keypoints0: torch.Tensor,
    keypoints1: torch.Tensor,
    weights: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    *,
    threshold_px: Union[float, torch.Tensor] = 1.0,
    num_hypotheses: int = 512,
    local_optimization_rounds: int = 10,
    uniform_share: float = 0.01,
    sampling_power: float = 1.0,
    seed: int = 0,
) -> FundamentalRansacResult:
    r"""Robust fundamental matrix of every pair in pixels, minimal samples drawn in proportion to ``weights``.

    The fundamental-matrix counterpart of :func:`kornia_fn.ransac.guided_ransac`, with the same sampling
    (:func:`~kornia_fn.ransac.sampling_probabilities`, Gumbel top-k without replacement, one noise stream shared by
    the batch), scoring set (the valid correspondences with a positive weight, or all valid ones when fewer than
    eight have one) and MSAC score :math:`\sum_i \max(0, 1 - d_i^2 / \tau^2)`. The differences: every minimal
    sample has eight correspondences, solved by :func:`kornia_fn.geometry.weighted_eight_point` directly on the
    pixels (Kornia Hartley-normalizes them; the result has rank 2), and :math:`d_i` is the Sampson distance in
    pixels, so ``threshold_px`` is in pixels whatever the image size. Local optimization refits by weighted
    eight-point on the best model's inliers, each round kept only if it scores better.

    A pair is not ``valid`` (NaN ``F``, no inliers, score 0) with fewer than eight valid correspondences, a
    non-finite result or fewer than eight inliers.

    Args:
        keypoints0: pixel keypoints of the first image.
        keypoints1: their matches in the second image.
        weights: network weights (any non-negative scores; only their ratios matter).
        mask: ``True`` for the correspondences that exist (padding is ``False``); ``None`` means all.
        threshold_px: inlier threshold on the Sampson distance in pixels, a float or one per pair ``(B,)``.
        num_hypotheses: minimal samples per pair.
        local_optimization_rounds: rounds of weighted eight-point refinement (0 turns it off).
        uniform_share: share in ``(0, 1]`` of the sampling mass spread uniformly.
        sampling_power: samples are drawn in proportion to the weights to this power.
        seed: seed of the sampling (``torch.Generator(device).manual_seed(seed)``).

    Returns:
        A :class:`FundamentalRansacResult` ``(F, inliers, num_inliers, score, valid)``.

    Raises:
        InputError: a wrong shape or dtype, a non-positive threshold, or a bad option.

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`
        - weights, mask: :math:`(B, N)`
        - Output: ``F`` :math:`(B, 3, 3)`, ``inliers`` :math:`(B, N)`, the others :math:`(B,)`

    Example:
        >>> kp0 = torch.rand(1, 5, 2) * 100
        >>> guided_ransac_fundamental(kp0, kp0 + 3, torch.ones(1, 5)).valid  # five matches: too few
        tensor([False])
    """
    _check_inputs(keypoints0, keypoints1, weights, mask)
    _check_options(num_hypotheses, local_optimization_rounds, uniform_share, "eight_point", sampling_power)
    B, N = weights.shape
    device, size = keypoints0.device, MIN_CORRESPONDENCES
    thr = _threshold_per_pair(threshold_px, B, keypoints0)
    thr2 = thr**2
    prepared = _prepared(keypoints0, keypoints1, weights, mask, size)
    p0, p1, enough, scoring = prepared.p0, prepared.p1, prepared.enough, prepared.scoring
    source = torch.Generator(device=device).manual_seed(int(seed))
    F = torch.full((B, 3, 3), float("nan"), dtype=torch.float64, device=device)
    score = torch.zeros(B, dtype=torch.float64, device=device)
    if N >= size and B > 0:
        F, score = _search(prepared, weights, _eight_point_candidates, size, thr, source,
                           num_hypotheses=num_hypotheses, uniform_share=uniform_share, sampling_power=sampling_power,
                           rounds=local_optimization_rounds, project=_as_is)[3:]
    F_safe, inliers, ok = _final_inliers(p0, p1, F, scoring, enough, thr2, size)
    inliers = inliers & ok[:, None]
    dtype = keypoints0.dtype
    return FundamentalRansacResult(
        F=torch.where(ok[:, None, None], unit_frobenius(F_safe), torch.full_like(F, float("nan"))).to(dtype),
        inliers=inliers,
        num_inliers=inliers.sum(dim=1),
        score=torch.where(ok, score, torch.zeros_like(score)).to(dtype),
        valid=ok,
    )


def guided_ransac_fundamental_from_config(
    config: GuidedRansacConfig, keypoints0: torch.Tensor, keypoints1: torch.Tensor, weights: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
) -> FundamentalRansacResult:
    """:func:`guided_ransac_fundamental` with the settings of a :class:`~kornia_fn.ransac.GuidedRansacConfig`
    (its ``threshold_px`` in pixels, ``fundamental_hypotheses``, ``fundamental_local_optimization_rounds``, sampling
    and seed; its ``solver``, candidates and pose refinements do not apply: F mode always samples eight
    correspondences)."""
    if not isinstance(config, GuidedRansacConfig):
        raise InputError(f"F mode's robust step takes a GuidedRansacConfig, got {type(config).__name__}")
    return guided_ransac_fundamental(
        keypoints0, keypoints1, weights, mask, threshold_px=config.threshold_px,
        num_hypotheses=config.fundamental_hypotheses,
        local_optimization_rounds=config.fundamental_local_optimization_rounds, uniform_share=config.uniform_share,
        sampling_power=config.sampling_power, seed=config.seed,
    )
