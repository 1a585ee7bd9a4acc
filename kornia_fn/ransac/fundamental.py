r"""Fundamental-matrix mode for uncalibrated images: normalization by the image size and a guided RANSAC on F.

Without intrinsics there is no essential matrix and no pose, only the fundamental matrix :math:`F` in pixels,
:math:`u_1^\top F u_0 = 0`. :class:`kornia_fn.FNFilter` runs this mode when the input has no ``K0`` / ``K1``
(``mode="auto"``) or with ``mode="fundamental"``:

1. **Normalization.** The keypoints are normalized by a *pseudo-intrinsics* matrix built from the image size
   (:func:`kornia_fn.intrinsics.image_size_intrinsics`): principal point at the image centre
   :math:`((W - 1) / 2, (H - 1) / 2)` and a focal length of :data:`kornia_fn.intrinsics.NORMALIZATION_FOCAL_FACTOR`
   :math:`\times \max(W, H)`, the same guess as :func:`kornia_fn.matching.approximate_intrinsics`. FN-Net was
   trained on coordinates normalized by the true intrinsics; this scale gives the coordinates the spread they would
   have for a typical camera (a ~45 degree field of view), closer to what the network saw than Hartley's
   :math:`\sqrt 2` spread. Without an image size the keypoints' bounding box stands in for the image
   (:func:`kornia_fn.intrinsics.extent_intrinsics`). The eight-point itself does not depend on this choice: Kornia's
   :func:`~kornia.geometry.epipolar.find_fundamental` Hartley-normalizes internally.
2. **Network.** FN-Net runs unchanged; its weighted eight-point now estimates the fundamental matrix of the
   normalized coordinates, :math:`F_n`, and :math:`F = T_1^\top F_n T_0` in pixels with :math:`T = K_{pseudo}^{-1}`
   (:func:`kornia.geometry.epipolar.fundamental_from_essential`).
3. **Robust step.** :func:`guided_ransac_fundamental`: minimal samples of eight correspondences drawn in proportion
   to the network's weights (as :func:`kornia_fn.ransac.guided_ransac`), solved by the eight-point (rank 2), MSAC on
   the Sampson distance *in pixels*, local optimization by weighted eight-point on the inliers. No OpenCV. Its
   settings are a :class:`FundamentalRansacConfig`; FNFilter builds one from its E config
   (:meth:`FundamentalRansacConfig.like`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple, Optional

import torch
from kornia.geometry.epipolar import fundamental_from_essential

from ..geometry import MIN_CORRESPONDENCES, unit_frobenius, weighted_eight_point
from ._core import (
    SamplingConfig,
    _check_counts,
    _check_inputs,
    _config,
    _final_inliers,
    _prepared,
    _search,
    _threshold_per_pair,
    full_precision,
)

__all__ = [
    "FundamentalRansacConfig",
    "FundamentalRansacResult",
    "fundamental_from_normalized",
    "guided_ransac_fundamental",
]


def fundamental_from_normalized(F_normalized: torch.Tensor, K0: torch.Tensor, K1: torch.Tensor) -> torch.Tensor:
    r"""The pixel fundamental matrix :math:`K_1^{-\top} F_n K_0^{-1}` of one fitted on normalized coordinates, unit norm.

    Shape:
        - F_normalized, K0, K1: :math:`(B, 3, 3)`
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> from kornia_fn.intrinsics import image_size_intrinsics
        >>> K = image_size_intrinsics(torch.tensor([[640., 480.]]))
        >>> fundamental_from_normalized(torch.eye(3)[None], K, K).flatten(1).norm(dim=1)
        tensor([1.])
    """
    return unit_frobenius(fundamental_from_essential(F_normalized, K0.to(F_normalized.dtype),
                                                     K1.to(F_normalized.dtype)))


@dataclass(frozen=True, kw_only=True)
class FundamentalRansacConfig(SamplingConfig):
    r"""Every setting of :func:`guided_ransac_fundamental` (F mode's robust step); calling it runs the estimator.

    The threshold is in pixels and needs no focal length: F mode's Sampson distance is in pixels. F mode's eight-point
    samples are all-inlier less often than five-point ones, so it draws more of them (on the val split, 256 raised F
    mode's median error from 2.15 to 2.97 px); 10 rounds of local optimization are the setting its results in
    docs/results.md were measured with.

    Attributes:
        threshold_px: inlier threshold on the Sampson distance, in pixels.
        num_hypotheses: minimal samples (of eight) per pair.
        local_optimization_rounds: rounds of weighted eight-point refinement (0 turns it off).
        uniform_share: share in ``(0, 1]`` of the sampling mass spread uniformly.
        sampling_power: samples are drawn in proportion to the weights to this power.
        seed: seed of the sampling (``torch.Generator(device).manual_seed(seed)``).

    Example:
        >>> kp0 = torch.rand(1, 5, 2) * 100
        >>> FundamentalRansacConfig(num_hypotheses=64)(kp0, kp0 + 3, torch.ones(1, 5)).valid  # five: too few
        tensor([False])
    """

    num_hypotheses: int = 512
    local_optimization_rounds: int = 10

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_counts(type(self).__name__, num_hypotheses=(self.num_hypotheses, 1),
                      local_optimization_rounds=(self.local_optimization_rounds, 0))

    @classmethod
    def like(cls, config: SamplingConfig) -> "FundamentalRansacConfig":
        """F mode's settings beside an E mode ``config``: its threshold, sampling and seed (the fields of
        :class:`~kornia_fn.ransac.SamplingConfig`), F mode's own hypotheses and rounds.

        Example:
            >>> from kornia_fn.ransac import GuidedRansacConfig
            >>> f_config = FundamentalRansacConfig.like(GuidedRansacConfig(seed=3, num_hypotheses=7))
            >>> f_config.seed, f_config.num_hypotheses
            (3, 512)
        """
        return cls(**{field.name: getattr(config, field.name) for field in fields(SamplingConfig)})

    def __call__(
        self,
        keypoints0: torch.Tensor,
        keypoints1: torch.Tensor,
        weights: torch.Tensor,
        mask: Optional[torch.Tensor] = None,
    ) -> "FundamentalRansacResult":
        """:func:`guided_ransac_fundamental` with these settings."""
        return guided_ransac_fundamental(keypoints0, keypoints1, weights, mask, config=self)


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
    config: Optional[FundamentalRansacConfig] = None,
) -> FundamentalRansacResult:
    r"""Robust fundamental matrix of every pair in pixels, minimal samples drawn in proportion to ``weights``.

    The fundamental-matrix counterpart of :func:`kornia_fn.ransac.guided_ransac`, with the same sampling
    (:func:`~kornia_fn.ransac.sampling_probabilities`, Gumbel top-k without replacement, one noise stream shared by
    the batch), scoring set (the valid correspondences with a positive weight, or all valid ones when fewer than
    eight have one) and MSAC score :math:`\sum_i \max(0, 1 - d_i^2 / \tau^2)`. The differences: every minimal
    sample has eight correspondences, solved by :func:`kornia_fn.geometry.weighted_eight_point` directly on the
    pixels (Kornia Hartley-normalizes them; the result has rank 2), and :math:`d_i` is the Sampson distance in
    pixels, so the config's ``threshold_px`` is in pixels whatever the image size. Local optimization refits by weighted
    eight-point on the best model's inliers, each round kept only if it scores better.

    A pair is not ``valid`` (NaN ``F``, no inliers, score 0) with fewer than eight valid correspondences, a
    non-finite result or fewer than eight inliers.

    Args:
        keypoints0: pixel keypoints of the first image.
        keypoints1: their matches in the second image.
        weights: network weights (any non-negative scores; only their ratios matter).
        mask: ``True`` for the correspondences that exist (padding is ``False``); ``None`` means all.
        config: the settings (:class:`FundamentalRansacConfig`; ``None``: its defaults).

    Returns:
        A :class:`FundamentalRansacResult` ``(F, inliers, num_inliers, score, valid)``.

    Raises:
        InputError: a wrong shape or dtype, or a ``config`` that is not a :class:`FundamentalRansacConfig`.

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`
        - weights, mask: :math:`(B, N)`
        - Output: ``F`` :math:`(B, 3, 3)`, ``inliers`` :math:`(B, N)`, the others :math:`(B,)`

    Example:
        >>> kp0 = torch.rand(1, 5, 2) * 100
        >>> guided_ransac_fundamental(kp0, kp0 + 3, torch.ones(1, 5)).valid  # five matches: too few
        tensor([False])
    """
    config = _config(config, FundamentalRansacConfig, "guided_ransac_fundamental")
    _check_inputs(keypoints0, keypoints1, weights, mask)
    B, N = weights.shape
    device, size = keypoints0.device, MIN_CORRESPONDENCES
    thr = _threshold_per_pair(config.threshold_px, B, keypoints0)
    thr2 = thr**2
    prepared = _prepared(keypoints0, keypoints1, weights, mask, size)
    p0, p1, enough, scoring = prepared.p0, prepared.p1, prepared.enough, prepared.scoring
    source = torch.Generator(device=device).manual_seed(int(config.seed))
    F = torch.full((B, 3, 3), float("nan"), dtype=torch.float64, device=device)
    score = torch.zeros(B, dtype=torch.float64, device=device)
    if N >= size and B > 0:
        F, score = _search(prepared, weights, _eight_point_candidates, size, thr, source,
                           num_hypotheses=config.num_hypotheses, uniform_share=config.uniform_share,
                           sampling_power=config.sampling_power, rounds=config.local_optimization_rounds,
                           project=_as_is)[3:]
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

