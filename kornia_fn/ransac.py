r"""Guided RANSAC in torch: a robust essential matrix from FN-Net's weights, batched, on the input's device.

NG-RANSAC's idea (Brachmann and Rother, 2019) on top of :mod:`kornia_fn.geometry`: minimal samples are drawn in
proportion to the network's weights, every sample is solved by Kornia's five-point solver
(:func:`kornia.geometry.epipolar.find_essential`, up to ten candidates) or by the eight-point
(:func:`kornia_fn.geometry.weighted_eight_point`), every candidate is scored on all correspondences with an MSAC
(truncated) Sampson score, and the best few are each refined by rounds of weighted eight-point on their inliers
and a few Levenberg-Marquardt steps (local optimization), each kept only when it scores better. The winner's pose is
refined on the network's inliers and then on the model's own (:func:`refine_pose`, Cauchy loss of the Sampson
residuals). The pose comes from :func:`kornia_fn.geometry.pose_from_essential` with the cheirality test on the
inliers. Autocast is switched off inside: the solvers and the scores need full precision.

Everything runs batched over pairs and hypotheses in torch (no OpenCV, no numpy), on CPU or CUDA. Inputs are
*normalized* camera coordinates (``K`` removed) and ``E`` follows the project's convention
:math:`x_1^\top E x_0 = 0`. The threshold is therefore in normalized units too: a pixel threshold ``t_px`` becomes
``t_px / f`` for a focal length ``f`` in pixels (e.g. the mean focal of the two cameras), as OpenCV's
``findEssentialMat`` threshold on normalized points.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional, Union

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, vector_to_skew_symmetric_matrix
from kornia.geometry.epipolar import find_essential, sampson_epipolar_distance

from .errors import InputError
from .geometry import essential_from_pose, pose_from_essential, weighted_eight_point

__all__ = ["GuidedRansacConfig", "GuidedRansacResult", "SOLVERS", "guided_ransac", "refine_pose"]

#: Minimal sample size of each solver.
SOLVERS = {"five_point": 5, "eight_point": 8}

#: Refinement stops once no pair's step moves its pose by more than this (radians, or unit-translation length).
STEP_TOLERANCE = 1e-8

#: Most Sampson distances (candidates x correspondences) evaluated at once when the candidates are ranked; the local
#: optimization of the best candidates then works on (pairs x ``local_optimization_candidates``) rows at once.
MAX_SCORED_ELEMENTS = 2**23

#: The final refinement (``inlier_refinement_iterations``) fits the pose to every valid correspondence within at most
#: this many thresholds of the refined model (chosen on the synthetic validation split among 1, 2 and 3) ...
INLIER_REFINEMENT_FACTOR = 3.0

#: ... and within at least one threshold: within this many noise scales (:func:`_noise_scale`) where that is less.
NOISE_SCALES = 3.0


class GuidedRansacResult(NamedTuple):
    r"""What :func:`guided_ransac` returns; every field is ``(B, ...)``.

    Attributes:
        E: essential matrices :math:`x_1^\top E x_0 = 0`, unit Frobenius norm, NaN where not ``valid``.
        R: rotations of the motion :math:`X_1 = R X_0 + t`, NaN where not ``valid``.
        t: unit translations ``(B, 3, 1)``, NaN where not ``valid``.
        inliers: ``(B, N)`` bool, Sampson distance at most the threshold (never padding); all False where not valid.
        num_inliers: ``(B,)`` int64.
        score: ``(B,)`` MSAC score :math:`\sum_i \max(0, 1 - d_i^2 / \tau^2)`, higher is better (0 where not valid).
        valid: ``(B,)`` bool.
    """

    E: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    inliers: torch.Tensor
    num_inliers: torch.Tensor
    score: torch.Tensor
    valid: torch.Tensor


def _check_inputs(
    x0: torch.Tensor, x1: torch.Tensor, weights: torch.Tensor, mask: Optional[torch.Tensor]
) -> None:
    if not isinstance(x0, torch.Tensor) or x0.dim() != 3 or x0.shape[-1] != 2:
        raise InputError(f"guided_ransac: x0 must be a (B, N, 2) tensor, got {getattr(x0, 'shape', type(x0))}")
    if not isinstance(x1, torch.Tensor) or x1.shape != x0.shape:
        raise InputError(f"guided_ransac: x1 must have x0's shape {tuple(x0.shape)}, got {getattr(x1, 'shape', type(x1))}")
    if not x0.is_floating_point() or not x1.is_floating_point():
        raise InputError(f"guided_ransac: x0 and x1 must be floating point, got {x0.dtype} and {x1.dtype}")
    if not isinstance(weights, torch.Tensor) or weights.shape != x0.shape[:2]:
        raise InputError(
            f"guided_ransac: weights must be a (B, N) = {tuple(x0.shape[:2])} tensor, "
            f"got {getattr(weights, 'shape', type(weights))}"
        )
    if not weights.is_floating_point():
        raise InputError(f"guided_ransac: weights must be floating point, got {weights.dtype}")
    if mask is not None:
        if not isinstance(mask, torch.Tensor) or mask.shape != x0.shape[:2]:
            raise InputError(
                f"guided_ransac: mask must be a (B, N) = {tuple(x0.shape[:2])} tensor, "
                f"got {getattr(mask, 'shape', type(mask))}"
            )
        if mask.dtype != torch.bool:
            raise InputError(f"guided_ransac: mask must be bool, got {mask.dtype}")


def _threshold_per_pair(threshold: Union[float, torch.Tensor], batch: int, like: torch.Tensor) -> torch.Tensor:
    """``threshold`` as a positive float64 ``(B,)`` tensor on ``like``'s device."""
    thr = torch.as_tensor(threshold, dtype=torch.float64, device=like.device)
    if thr.dim() == 0:
        thr = thr.expand(batch)
    if thr.shape != (batch,):
        raise InputError(f"guided_ransac: threshold must be a float or a ({batch},) tensor, got shape {tuple(thr.shape)}")
    if not bool(torch.isfinite(thr).all()) or not bool((thr > 0).all()):
        raise InputError(f"guided_ransac: threshold must be positive and finite, got {thr.tolist()}")
    return thr


def _check_counts(owner: str, **counts: tuple[int, int]) -> None:
    """Each ``name=(value, minimum)`` must hold ``int(value) >= minimum``."""
    for name, (value, minimum) in counts.items():
        if int(value) < minimum:
            raise InputError(f"{owner}: {name} must be >= {minimum}, got {value}")


def _check_options(
    num_hypotheses: int,
    local_optimization_rounds: int,
    uniform_share: float,
    solver: str,
    sampling_power: float,
    refinement_iterations: int = 0,
    inlier_refinement_iterations: int = 0,
    local_optimization_candidates: int = 1,
    candidate_refinement_iterations: int = 0,
) -> None:
    if not float(sampling_power) > 0:
        raise InputError(f"guided_ransac: sampling_power must be positive, got {sampling_power}")
    if solver not in SOLVERS:
        raise InputError(f"guided_ransac: solver must be one of {sorted(SOLVERS)}, got {solver!r}")
    _check_counts("guided_ransac", num_hypotheses=(num_hypotheses, 1),
                  local_optimization_rounds=(local_optimization_rounds, 0),
                  refinement_iterations=(refinement_iterations, 0),
                  local_optimization_candidates=(local_optimization_candidates, 1),
                  candidate_refinement_iterations=(candidate_refinement_iterations, 0),
                  inlier_refinement_iterations=(inlier_refinement_iterations, 0))
    if not 0.0 < float(uniform_share) <= 1.0:
        raise InputError(f"guided_ransac: uniform_share must lie in (0, 1], got {uniform_share}")


def sampling_probabilities(
    weights: torch.Tensor, valid: torch.Tensor, uniform_share: float, power: float = 1.0
) -> torch.Tensor:
    r"""Per-correspondence sampling probabilities: the weights, raised to ``power``, mixed with a uniform share.

    :math:`p_i = (1 - \epsilon)\, w_i^\gamma / \sum_j w_j^\gamma + \epsilon / M` over the ``M`` valid
    correspondences (negative weights count as zero; a pair whose weights are all zero is sampled uniformly). A
    power :math:`\gamma > 1` sharpens weights that saturate near one, as FN-Net's :math:`\tanh` weights do. The uniform share
    :math:`\epsilon` gives every valid correspondence a positive probability, so a minimal sample without
    replacement exists even when fewer weights than its size are positive.

    Shape:
        - weights, valid: :math:`(B, N)`
        - Output: :math:`(B, N)`, rows sum to one (zero rows where no correspondence is valid)

    Example:
        >>> p = sampling_probabilities(torch.tensor([[1., 0., 0., 0.]]), torch.ones(1, 4, dtype=torch.bool), 0.2)
        >>> p
        tensor([[0.8500, 0.0500, 0.0500, 0.0500]])
    """
    w = torch.where(valid & (weights > 0), weights, torch.zeros_like(weights)) ** power
    total = w.sum(dim=1, keepdim=True)
    count = valid.sum(dim=1, keepdim=True).clamp_min(1).to(w.dtype)
    share = torch.where(total > 0, torch.full_like(total, uniform_share), torch.ones_like(total))
    p = (1 - share) * w / total.clamp_min(torch.finfo(w.dtype).tiny) + share / count
    return torch.where(valid, p, torch.zeros_like(p))


def _draw_samples(
    probs: torch.Tensor, num_hypotheses: int, size: int, generator: torch.Generator
) -> torch.Tensor:
    r"""Indices ``(B, H, size)`` of minimal samples, each without replacement, drawn in proportion to ``probs``.

    Gumbel top-k: the ``size`` largest :math:`\log p_i + g_i` with Gumbel noise :math:`g_i` are a draw without
    replacement in proportion to :math:`p`. The noise is drawn once, ``(N, H)``, and shared by every pair of the
    batch, so a pair's samples do not depend on the other pairs nor (on CPU, where the stream is generated in order)
    on padding appended after its correspondences.
    """
    B, N = probs.shape
    # float32 keys: ties are improbable at 2^-24 and the top-k over (B, H, N) is the costly part of the sampling
    u = torch.rand((N, num_hypotheses), generator=generator, device=probs.device, dtype=torch.float32)
    gumbel = -torch.log(-torch.log(u.clamp(torch.finfo(torch.float32).tiny, 1 - 2**-24))).T
    keys = torch.log(probs).to(torch.float32)[:, None, :] + gumbel[None]  # log first: tiny p stay finite
    return keys.topk(size, dim=-1).indices


def _gather(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``points[b, index[b, h, k]]``: ``(B, N, 2)`` and ``(B, H, k)`` to ``(B, H, k, 2)``."""
    B, H, k = index.shape
    flat = index.reshape(B, H * k, 1).expand(B, H * k, 2)
    return points.gather(1, flat).reshape(B, H, k, 2)


def project_to_essential(E: torch.Tensor) -> torch.Tensor:
    r"""The nearest essential matrix (singular values :math:`(1, 1, 0)`), unit Frobenius norm.

    Shape:
        - E: :math:`(*, 3, 3)`
        - Output: :math:`(*, 3, 3)`

    Example:
        >>> E = project_to_essential(torch.diag(torch.tensor([3., 1., 0.5])))
        >>> torch.linalg.svdvals(E)
        tensor([0.7071, 0.7071, 0.0000])
    """
    finite = torch.isfinite(E).flatten(-2).all(dim=-1)[..., None, None]  # a NaN E stays NaN instead of failing the SVD
    U, _, Vh = torch.linalg.svd(torch.where(finite, E, torch.eye(3, dtype=E.dtype, device=E.device)))
    s = torch.tensor([1.0, 1.0, 0.0], dtype=E.dtype, device=E.device) / math.sqrt(2.0)
    return torch.where(finite, U @ (s[:, None] * Vh), torch.full_like(E, float("nan")))


def _candidates(s0: torch.Tensor, s1: torch.Tensor, solver: str) -> torch.Tensor:
    """Essential candidates ``(B, C, 3, 3)`` of minimal samples ``(B, H, k, 2)``; NaN slots for complex roots."""
    B, H, k, _ = s0.shape
    a, b = s0.reshape(B * H, k, 2), s1.reshape(B * H, k, 2)
    if solver == "five_point":
        E = find_essential(a, b)
    else:
        E = project_to_essential(weighted_eight_point(a, b, torch.ones(B * H, k, dtype=a.dtype, device=a.device)))
    return E.reshape(B, -1, 3, 3)


def _front(keep: torch.Tensor) -> torch.Tensor:
    """Indices ``(B, M)`` that move the kept entries of ``keep`` ``(B, L)`` to the front in order, ``M`` = most kept."""
    order = torch.argsort(keep.to(torch.int8), dim=1, descending=True, stable=True)
    return order[:, : max(int(keep.sum(dim=1).max()), 1)]


def _scoring_set(valid: torch.Tensor, weights: torch.Tensor, size: int) -> torch.Tensor:
    """The correspondences that score models: positive weight and valid; all valid ones where too few are positive."""
    positive = valid & (weights > 0)
    return torch.where((positive.sum(dim=1) >= size)[:, None], positive, valid)


class _Prepared(NamedTuple):
    p0: torch.Tensor  # (B, N, 2) float64, detached, zeros where not valid
    p1: torch.Tensor
    valid: torch.Tensor  # (B, N) finite and in the mask
    enough: torch.Tensor  # (B,) at least a minimal sample of valid correspondences
    sample_valid: torch.Tensor  # (B, N) what sampling may draw
    scoring: torch.Tensor  # (B, N) what scores the models


def _prepared(
    x0: torch.Tensor, x1: torch.Tensor, weights: torch.Tensor, mask: Optional[torch.Tensor], size: int
) -> _Prepared:
    """The valid (finite, ``mask``) correspondences as float64 points, and the sampling and scoring sets."""
    valid = torch.isfinite(x0).all(dim=-1) & torch.isfinite(x1).all(dim=-1)
    if mask is not None:
        valid = valid & mask
    enough = valid.sum(dim=1) >= size
    p0 = torch.where(valid[..., None], x0, torch.zeros_like(x0)).detach().to(torch.float64)
    p1 = torch.where(valid[..., None], x1, torch.zeros_like(x1)).detach().to(torch.float64)
    # Pairs without a minimal sample get a stand-in (all valid) so that the batch solves; they are invalid anyway.
    return _Prepared(p0, p1, valid, enough, valid | ~enough[:, None], _scoring_set(valid, weights, size))


class _Search(NamedTuple):
    q0: torch.Tensor  # (B, M, 2) the scoring set moved to the front, M <= N
    q1: torch.Tensor
    kept: torch.Tensor  # (B, M) which of them exist
    model: torch.Tensor  # (B, 3, 3) the best model, NaN where none
    score: torch.Tensor  # (B,) its MSAC score on the scoring set


def _search(
    prepared: _Prepared,
    weights: torch.Tensor,
    solve: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    size: int,
    thr: torch.Tensor,
    source: torch.Generator,
    *,
    num_hypotheses: int,
    uniform_share: float,
    sampling_power: float,
    rounds: int,
    candidates: int = 1,
    candidate_iterations: int = 0,
    project: Callable[[torch.Tensor], torch.Tensor] = project_to_essential,
) -> _Search:
    """Sampling, solving (``solve``: minimal samples ``(B, H, size, 2)`` twice to models ``(B, C, 3, 3)``), scoring
    and local optimization: the search that the essential and the fundamental guided RANSAC share."""
    p0, p1 = prepared.p0, prepared.p1
    probs = sampling_probabilities(weights.detach().to(torch.float64), prepared.sample_valid, uniform_share,
                                   sampling_power)
    index = _draw_samples(probs, int(num_hypotheses), size, source)
    models = solve(_gather(p0, index), _gather(p1, index))
    # Models are scored and refined on the scoring set only, moved to the front: (B, M) with M <= N.
    front = _front(prepared.scoring)
    q0, q1 = (p.gather(1, front[..., None].expand(-1, -1, 2)) for p in (p0, p1))
    kept = prepared.scoring.gather(1, front)
    model, score = _best_candidates(q0, q1, models, kept, thr**2, candidates)
    model, score = _optimized_best(q0, q1, model, score, kept, thr, int(rounds), int(candidate_iterations), project)
    return _Search(q0, q1, kept, model, score)


def _sampson(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    """Squared Sampson distances ``(B, C, N)`` of every correspondence under every candidate ``(B, C, 3, 3)``."""
    return sampson_epipolar_distance(x0[:, None], x1[:, None], E)


def _msac_score(d2: torch.Tensor, valid: torch.Tensor, thr2: torch.Tensor) -> torch.Tensor:
    """MSAC score ``(B, C)`` of squared distances ``(B, C, N)``: valid correspondences' ``max(0, 1 - d2 / thr2)``."""
    gain = (1 - d2 / thr2[:, None, None]).clamp_min(0)
    gain = torch.where(valid[:, None] & torch.isfinite(d2), gain, torch.zeros_like(gain))
    return gain.sum(dim=-1)


def _best_candidates(
    x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, valid: torch.Tensor, thr2: torch.Tensor, k: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``min(k, C)`` best-ranked candidates of every pair ``(B, k, 3, 3)`` and their float64 scores ``(B, k)``
    (-1 and NaN models where a pair has fewer real candidates). Ranked in float32 on CPU, in chunks; the float64
    rescores may come out of order, callers take their maximum."""
    B = E.shape[0]
    # Complex roots leave NaN slots (most of the five-point's ten): only the real candidates are scored.
    order = _front(torch.isfinite(E.flatten(2)).all(dim=-1))
    E = E.gather(1, order[..., None, None].expand(-1, -1, 3, 3))
    C, N = E.shape[1], x0.shape[1]
    k = max(1, min(int(k), C))
    chunk = max(1, MAX_SCORED_ELEMENTS // max(B * N, 1))
    # On CPU the candidates are ranked in float32, three to four times faster than float64 (coordinates near unit
    # scale, normalized or F mode's image-size normalized, and unit-norm E keep the residuals' relative error near
    # 1e-4); on CUDA in float64, out of reach of TF32 matrix products. The winners are rescored in float64.
    rank = torch.float32 if E.device.type == "cpu" else torch.float64
    y0, y1, thr2_32 = x0.to(rank), x1.to(rank), thr2.to(rank)
    best_score = torch.full((B, 0), -1.0, dtype=rank, device=E.device)
    best_E = E[:, :0]
    for start in range(0, C, chunk):
        Ec = E[:, start:start + chunk]
        finite = torch.isfinite(Ec.flatten(2)).all(dim=-1)
        score = _msac_score(_sampson(y0, y1, torch.nan_to_num(Ec).to(rank)), valid, thr2_32)
        score = torch.where(finite, score, torch.full_like(score, -1.0))
        pool_score, pool_E = torch.cat([best_score, score], dim=1), torch.cat([best_E, Ec], dim=1)
        # a stable sort keeps the earlier of equal scores first, as a running maximum would
        index = torch.sort(pool_score, dim=1, descending=True, stable=True).indices[:, :k]
        best_score = pool_score.gather(1, index)
        best_E = pool_E.gather(1, index[..., None, None].expand(-1, -1, 3, 3))
    real = torch.isfinite(best_E.flatten(2)).all(dim=-1) & (best_score >= 0)
    rescored = _msac_score(_sampson(x0, x1, torch.nan_to_num(best_E)), valid, thr2)
    return best_E, torch.where(real, rescored, torch.full_like(rescored, -1.0))


def _local_optimization(
    x0: torch.Tensor,
    x1: torch.Tensor,
    E: torch.Tensor,
    score: torch.Tensor,
    valid: torch.Tensor,
    thr2: torch.Tensor,
    rounds: int,
    project: Callable[[torch.Tensor], torch.Tensor] = project_to_essential,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rounds of weighted eight-point on the current inliers (weights ``(1 - d2 / thr2)^2``), kept where better.

    Each refit is passed through ``project``: onto the essential manifold here, unchanged for a fundamental matrix
    (:mod:`kornia_fn.fundamental`)."""
    min_inliers = SOLVERS["eight_point"]
    for _ in range(rounds):
        d2 = _sampson(x0, x1, torch.nan_to_num(E)[:, None])[:, 0]
        gain = torch.where(valid & (d2 <= thr2[:, None]), (1 - d2 / thr2[:, None]).clamp_min(0) ** 2, 0 * d2)
        enough = (gain > 0).sum(dim=1) >= min_inliers
        if not bool(enough.any()):
            break
        refit = project(weighted_eight_point(x0, x1, gain, mask=valid))
        refit_score = _msac_score(_sampson(x0, x1, torch.nan_to_num(refit)[:, None]), valid, thr2)[:, 0]
        better = enough & torch.isfinite(refit.flatten(1)).all(dim=1) & (refit_score > score)
        E = torch.where(better[:, None, None], refit, E)
        score = torch.where(better, refit_score, score)
    return E, score


def _sampson_residuals(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    r"""Signed Sampson residuals ``(B, M)``: :math:`x_1^\top E x_0` over the norm of its gradient in the four coordinates."""
    h0 = torch.cat([x0, torch.ones_like(x0[..., :1])], dim=-1)
    h1 = torch.cat([x1, torch.ones_like(x1[..., :1])], dim=-1)
    Ex0, Etx1 = h0 @ E.transpose(-1, -2), h1 @ E
    gradient2 = Ex0[..., 0] ** 2 + Ex0[..., 1] ** 2 + Etx1[..., 0] ** 2 + Etx1[..., 1] ** 2
    return (h1 * Ex0).sum(dim=-1) / gradient2.clamp_min(torch.finfo(E.dtype).tiny).sqrt()


def _tangent_basis(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors ``(B, 3)`` orthogonal to the unit translations ``t`` ``(B, 3)`` and to each other."""
    x_axis = torch.tensor([1.0, 0.0, 0.0], dtype=t.dtype, device=t.device).expand_as(t)
    y_axis = torch.tensor([0.0, 1.0, 0.0], dtype=t.dtype, device=t.device).expand_as(t)
    helper = torch.where(t[:, :1].abs() < 0.9, x_axis, y_axis)
    b1 = torch.nn.functional.normalize(torch.linalg.cross(t, helper), dim=-1)
    return b1, torch.linalg.cross(t, b1)


def _retract(R: torch.Tensor, t: torch.Tensor, step: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pose moved by ``step`` ``(B, 5)``: a rotation vector left of ``R``, two tangent steps of ``t`` on the sphere."""
    b1, b2 = _tangent_basis(t)
    moved = t + b1 * step[:, 3:4] + b2 * step[:, 4:5]
    return axis_angle_to_rotation_matrix(step[:, :3]) @ R, torch.nn.functional.normalize(moved, dim=-1)


def _pose_jacobian(
    h0: torch.Tensor, h1: torch.Tensor, R: torch.Tensor, t: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Sampson residuals ``(B, M)`` of :math:`E = [t]_\times R` and their Jacobian ``(B, M, 5)`` in the steps of
    :func:`_retract` (rotation vector, then the two tangent directions of ``t``), in closed form.

    ``h0``, ``h1`` are the homogeneous points ``(B, M, 3)``. With :math:`n = h_1^\top E h_0`, :math:`a = E h_0`,
    :math:`b = E^\top h_1` and :math:`g = a_1^2 + a_2^2 + b_1^2 + b_2^2`, the residual is :math:`r = n / \sqrt g`
    and, for each direction :math:`k` with :math:`\dot E_k` (:math:`[t]_\times [e_k]_\times R` for the rotation,
    :math:`[b_j]_\times R` for the translation), :math:`\partial_k r = h_1^\top \dot E_k h_0 / \sqrt g -
    n\,(a_{1:2}^\top (\dot E_k h_0)_{1:2} + b_{1:2}^\top (\dot E_k^\top h_1)_{1:2}) / g^{3/2}`. The residual
    does not depend on the scale of ``E``.
    """
    skew_t = vector_to_skew_symmetric_matrix(t)
    E = skew_t @ R
    axes = vector_to_skew_symmetric_matrix(torch.eye(3, dtype=E.dtype, device=E.device))  # [e_k]x, (3, 3, 3)
    b1, b2 = _tangent_basis(t)
    dE = torch.cat([skew_t[:, None] @ axes[None] @ R[:, None],
                    vector_to_skew_symmetric_matrix(torch.cat([b1, b2])).reshape(2, -1, 3, 3).transpose(0, 1)
                    @ R[:, None]], dim=1)  # (B, 5, 3, 3)
    # One product for E and the five directions: rows (B, 6, M, 3) of E h0 and E^T h1.
    stacked = torch.cat([E[:, None], dE], dim=1)
    a_all = h0[:, None] @ stacked.transpose(-1, -2)
    b_all = h1[:, None] @ stacked
    a, b, da, db = a_all[:, 0], b_all[:, 0], a_all[:, 1:], b_all[:, 1:]
    n = (h1 * a).sum(dim=-1)
    g = (a[..., :2].square().sum(dim=-1) + b[..., :2].square().sum(dim=-1)).clamp_min(torch.finfo(E.dtype).tiny)
    dn = (h1[:, None] * da).sum(dim=-1)
    dg = (a[:, None, :, :2] * da[..., :2]).sum(dim=-1) + (b[:, None, :, :2] * db[..., :2]).sum(dim=-1)
    inv_sqrt_g = g.rsqrt()
    r = n * inv_sqrt_g
    J = (dn - (r * inv_sqrt_g)[:, None] * dg) * inv_sqrt_g[:, None]
    return r, J.transpose(1, 2)


def refine_pose(
    x0: torch.Tensor,
    x1: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    valid: torch.Tensor,
    scale: torch.Tensor,
    iterations: int = 20,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Levenberg-Marquardt on the relative pose: Cauchy loss of the Sampson residuals, batched over pairs.

    Minimizes :math:`\sum_i s^2 \log(1 + r_i^2 / s^2)` over the ``valid`` correspondences, with :math:`r_i` the
    signed Sampson residual under :math:`E = [t]_\times R` and the scale :math:`s` of each pair (the inlier
    threshold), on the five degrees of freedom of the pose (PoseLib's final refinement, in torch). The Jacobian is
    in closed form (:func:`_pose_jacobian`); each pair keeps only the steps that lower its cost and stops once its step is below
    :data:`STEP_TOLERANCE` (so its result does not depend on the other pairs of the batch).

    Shape:
        - x0, x1: :math:`(B, M, 2)` normalized coordinates
        - R: :math:`(B, 3, 3)`, t: :math:`(B, 3, 1)` unit
        - valid: :math:`(B, M)` bool, scale: :math:`(B,)`
        - Output: ``R`` :math:`(B, 3, 3)`, ``t`` :math:`(B, 3, 1)`

    Example:
        >>> R, t = torch.eye(3, dtype=torch.float64)[None], torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64)
        >>> x0 = torch.rand(1, 20, 2, dtype=torch.float64)
        >>> x1 = x0 + torch.tensor([0.1, 0.0], dtype=torch.float64)  # a pure x translation
        >>> R2, t2 = refine_pose(x0, x1, R, t, torch.ones(1, 20, dtype=torch.bool), torch.tensor([1e-3]))
        >>> bool(torch.allclose(R2, R) and torch.allclose(t2, t))
        True
    """
    scale2 = scale.to(x0.dtype)[:, None] ** 2
    t = t.reshape(-1, 3)
    x0, x1 = (torch.where(valid[..., None], x, torch.zeros_like(x)) for x in (x0, x1))  # a NaN point would stall J
    damping = torch.full((R.shape[0],), 1e-3, dtype=x0.dtype, device=x0.device)

    h0 = torch.cat([x0, torch.ones_like(x0[..., :1])], dim=-1)
    h1 = torch.cat([x1, torch.ones_like(x1[..., :1])], dim=-1)

    def cost(r: torch.Tensor) -> torch.Tensor:
        return torch.where(valid, scale2 * torch.log1p(r**2 / scale2), torch.zeros_like(r)).sum(dim=-1)

    # Residuals and Jacobian come together at every trial pose: an accepted step has its Jacobian ready.
    r, J = _pose_jacobian(h0, h1, R, t)
    current = cost(r)
    active = torch.ones_like(current, dtype=torch.bool)
    for _ in range(int(iterations)):
        w = torch.where(valid, 1 / (1 + r**2 / scale2), torch.zeros_like(r))
        JtJ = (J * w[..., None]).transpose(1, 2) @ J
        gradient = (J * (w * r)[..., None]).sum(dim=1)
        diagonal = torch.diagonal(JtJ, dim1=-2, dim2=-1).clamp_min(1e-12)
        step = -torch.linalg.solve(JtJ + damping[:, None, None] * torch.diag_embed(diagonal), gradient[..., None])[..., 0]
        R_new, t_new = _retract(R, t, step)
        r_new, J_new = _pose_jacobian(h0, h1, R_new, t_new)
        new = cost(r_new)
        better = active & torch.isfinite(new) & (new < current)
        R = torch.where(better[:, None, None], R_new, R)
        t = torch.where(better[:, None], t_new, t)
        r = torch.where(better[:, None], r_new, r)
        J = torch.where(better[:, None, None], J_new, J)
        current = torch.where(better, new, current)
        damping = torch.where(better, damping / 10, damping * 10).clamp(1e-10, 1e10)
        # A pair stops on its own small step, so its result does not depend on the other pairs of the batch.
        active = active & ~(step.abs().amax(dim=1) < STEP_TOLERANCE)
        if not bool(active.any()):
            break
    return R, t[..., None]


def _noise_scale(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, valid: torch.Tensor,
                 thr: torch.Tensor) -> torch.Tensor:
    """Robust standard deviation ``(B,)`` of the Sampson distances under ``E`` of the ``valid`` correspondences
    within :data:`INLIER_REFINEMENT_FACTOR` thresholds: 1.4826 times their median (NaN where there are none)."""
    E_safe, _ = _with_identity(E)
    d = _sampson(x0, x1, E_safe[:, None])[:, 0].sqrt()
    near = valid & (d <= INLIER_REFINEMENT_FACTOR * thr[:, None])
    return 1.4826 * torch.where(near, d, torch.full_like(d, float("nan"))).nanmedian(dim=1).values


def _support_factor(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, valid: torch.Tensor,
                    thr: torch.Tensor) -> torch.Tensor:
    """How many thresholds ``(B,)`` around ``E`` the final refinement fits: :data:`NOISE_SCALES` noise scales,
    between 1 and :data:`INLIER_REFINEMENT_FACTOR`. With fine keypoints the correspondences a few thresholds away
    are near misses that bias the fit; with coarse ones they are true matches."""
    factor = NOISE_SCALES * _noise_scale(x0, x1, E, valid, thr) / thr
    return torch.nan_to_num(factor, nan=INLIER_REFINEMENT_FACTOR).clamp(1.0, INLIER_REFINEMENT_FACTOR)


def _refined_essential(
    x0: torch.Tensor,
    x1: torch.Tensor,
    E: torch.Tensor,
    valid: torch.Tensor,
    thr: torch.Tensor,
    iterations: int,
    within: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """``E`` refined by :func:`refine_pose` from its pose (cheirality on its inliers), ``E`` itself where that fails.

    The pose is fitted to the ``valid`` correspondences, or, with ``within`` ``(B,)``, to those of them whose
    Sampson distance under ``E`` is at most ``within`` thresholds."""
    thr2 = thr**2
    E_safe, finite = _with_identity(E)
    d2 = _sampson(x0, x1, E_safe[:, None])[:, 0]
    R, t, count = pose_from_essential(E_safe, x0, x1, mask=valid & (d2 <= thr2[:, None]))
    support = valid if within is None else valid & (d2 <= ((within * thr) ** 2)[:, None])
    R, t = refine_pose(x0, x1, R, t, support, thr, iterations)
    refined = essential_from_pose(R, t)
    use = finite & (count > 0) & torch.isfinite(refined.flatten(1)).all(dim=1)
    return torch.where(use[:, None, None], refined, E)


def _optimized_best(
    x0: torch.Tensor,
    x1: torch.Tensor,
    E: torch.Tensor,
    score: torch.Tensor,
    valid: torch.Tensor,
    thr: torch.Tensor,
    rounds: int,
    iterations: int,
    project: Callable[[torch.Tensor], torch.Tensor] = project_to_essential,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The best of ``k`` candidates per pair ``(B, k, 3, 3)`` after local optimization (and, with ``iterations``, a
    short pose refinement: essential matrices only) of each, and its score: the pairs' candidates run as one batch
    of ``B k``."""
    B, k = score.shape
    each = (lambda z: z.repeat_interleave(k, dim=0))
    x0, x1, valid, thr = each(x0), each(x1), each(valid), each(thr)
    E, score = _local_optimization(x0, x1, E.reshape(B * k, 3, 3), score.reshape(B * k), valid, thr**2, rounds,
                                   project=project)
    if iterations > 0:
        E, score = _unless_worse(x0, x1, E, score, _refined_essential(x0, x1, E, valid, thr, iterations), valid,
                                 thr**2)
    best = score.reshape(B, k).argmax(dim=1)
    pick = torch.arange(B, device=E.device) * k + best
    return E[pick], score[pick]


def _unless_worse(
    x0: torch.Tensor,
    x1: torch.Tensor,
    E: torch.Tensor,
    score: torch.Tensor,
    refined: torch.Tensor,
    valid: torch.Tensor,
    thr2: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``refined`` and its MSAC score where that is at least ``score`` (``E``'s), else ``E`` and ``score``; a
    non-finite model scores -1. The Cauchy loss of the refinement on the scoring set can follow the network's false
    positives away from a model that fits more correspondences."""
    new = _msac_score(_sampson(x0, x1, torch.nan_to_num(refined)[:, None]), valid, thr2)[:, 0]
    new = torch.where(torch.isfinite(refined.flatten(1)).all(dim=1), new, torch.full_like(new, -1.0))
    better = new >= score
    return torch.where(better[:, None, None], refined, E), torch.where(better, new, score)


def full_precision(function: Callable) -> Callable:
    """Runs ``function`` with autocast switched off on the device of its first tensor argument."""

    @functools.wraps(function)
    def without_autocast(*args, **kwargs):
        device = next((a.device.type for a in args if isinstance(a, torch.Tensor)), "cpu")
        with torch.autocast(device, enabled=False):
            return function(*args, **kwargs)

    return without_autocast


@full_precision
def guided_ransac(
    x0: torch.Tensor,
    x1: torch.Tensor,
    weights: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    *,
    threshold: Union[float, torch.Tensor],
    num_hypotheses: int = 128,
    local_optimization_rounds: int = 3,
    solver: str = "five_point",
    uniform_share: float = 0.05,
    sampling_power: float = 8.0,
    refinement_iterations: int = 0,
    inlier_refinement_iterations: int = 0,
    local_optimization_candidates: int = 1,
    candidate_refinement_iterations: int = 0,
    seed: int = 0,
    generator: Optional[torch.Generator] = None,
) -> GuidedRansacResult:
    r"""Robust essential matrix and pose of every pair, with minimal samples drawn in proportion to ``weights``.

    1. **Sampling** (NG-RANSAC): ``num_hypotheses`` minimal samples per pair, without replacement within a sample,
       with probabilities :func:`sampling_probabilities` (the weights plus a uniform share ``uniform_share`` over
       the valid correspondences, so that pairs with fewer positive weights than the sample size still sample).
    2. **Solving**: ``"five_point"`` (:func:`kornia.geometry.epipolar.find_essential`, up to ten candidates per
       sample) or ``"eight_point"`` (:func:`kornia_fn.geometry.weighted_eight_point`, projected to an essential
       matrix).
    3. **Scoring**: MSAC on the squared Sampson distance :math:`d^2`
       (:func:`kornia.geometry.epipolar.sampson_epipolar_distance`),
       :math:`\sum_i \max(0, 1 - d_i^2 / \tau^2)`, over the *scoring set*: the valid correspondences with a
       positive weight (the network's inliers), or all valid ones in a pair where fewer than the minimal sample
       have a positive weight. The ``local_optimization_candidates`` best candidates go on. Inliers, their count
       and the score are those of the scoring set.
    4. **Local optimization** of each of them: ``local_optimization_rounds`` rounds of weighted eight-point on its
       inliers, weighted by :math:`(1 - d_i^2 / \tau^2)^2`, each kept only if it scores better, then (with
       ``candidate_refinement_iterations > 0``) a short refinement as in step 5; the best-scoring one wins.
    5. **Refinement** (``refinement_iterations > 0``): :func:`refine_pose`, Levenberg-Marquardt on the pose
       with a Cauchy loss of the Sampson residuals over the whole scoring set, scale :math:`\tau`
       (PoseLib's final refinement), kept only where it does not lower the MSAC score.
    6. **Inlier refinement** (``inlier_refinement_iterations > 0``): :func:`refine_pose` again, now on every valid
       correspondence within :math:`\rho` of the model, whatever its weight: the network's false positives far from
       the model drop out (a Cauchy loss still pulls towards them) and true matches it rejected take part. The
       radius follows the pair's noise: :data:`NOISE_SCALES` times the robust standard deviation :math:`\hat\sigma`
       (1.4826 times the median) of the scoring set's Sampson distances within
       :data:`INLIER_REFINEMENT_FACTOR` thresholds, kept in :math:`[\tau, 3\tau]`.
    7. **Pose**: :func:`kornia_fn.geometry.pose_from_essential`, cheirality on the inliers.

    A pair is not ``valid`` (NaN ``E``, ``R``, ``t``; no inliers; score 0) when it has fewer valid correspondences
    (``mask`` True and finite) than the solver's minimal sample, or when the result is non-finite, has fewer
    inliers than the minimal sample or no inlier in front of both cameras.

    The random source is ``torch.Generator(device).manual_seed(seed)`` (or, with ``generator``, a seed drawn from
    it), used alike for every pair: a pair's result does not depend on the batch it is in.

    Args:
        x0: points of the first image, normalized camera coordinates.
        x1: points of the second image, normalized camera coordinates.
        weights: network weights in ``[0, 1)`` (any non-negative scores work; only their ratios matter).
        mask: ``True`` for the correspondences that exist (padding is ``False``); ``None`` means all.
        threshold: inlier threshold :math:`\tau` on the Sampson distance in normalized units, a float or one per
            pair ``(B,)``: a pixel threshold divided by the focal length in pixels, e.g. ``1 / mean_focal``.
        num_hypotheses: minimal samples per pair.
        local_optimization_rounds: rounds of weighted eight-point refinement (0 turns it off).
        local_optimization_candidates: how many of the best-scoring candidates are locally optimized.
        candidate_refinement_iterations: Levenberg-Marquardt iterations of each such candidate's refinement.
        solver: ``"five_point"`` or ``"eight_point"``.
        uniform_share: :math:`\epsilon` in ``(0, 1]``, the share of the sampling mass spread uniformly.
        sampling_power: :math:`\gamma > 0`, samples are drawn in proportion to :math:`w^\gamma`.
        refinement_iterations: Levenberg-Marquardt iterations of the refinement on the scoring set (0 turns it off).
        inlier_refinement_iterations: Levenberg-Marquardt iterations of the refinement on the model's inliers
            (0 turns it off).
        seed: seed of the sampling.
        generator: if given, the seed is drawn from it instead (and it advances).

    Returns:
        A :class:`GuidedRansacResult` ``(E, R, t, inliers, num_inliers, score, valid)``.

    Raises:
        ValueError: for a wrong shape or dtype of ``x0``, ``x1``, ``weights`` or ``mask``, a non-positive
            ``threshold``, or a bad option.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - weights, mask: :math:`(B, N)`
        - threshold: float or :math:`(B,)`
        - Output: ``E``, ``R`` :math:`(B, 3, 3)`, ``t`` :math:`(B, 3, 1)`, ``inliers`` :math:`(B, N)`, the others
          :math:`(B,)`

    Example:
        >>> x0 = torch.rand(1, 3, 2)
        >>> out = guided_ransac(x0, x0 + 0.1, torch.ones(1, 3), threshold=1e-3)  # three points: too few
        >>> out.valid, out.E.isnan().all().item()
        (tensor([False]), True)
    """
    _check_inputs(x0, x1, weights, mask)
    _check_options(num_hypotheses, local_optimization_rounds, uniform_share, solver, sampling_power,
                   refinement_iterations, inlier_refinement_iterations, local_optimization_candidates,
                   candidate_refinement_iterations)
    B, N = weights.shape
    device = x0.device
    thr = _threshold_per_pair(threshold, B, x0)
    thr2 = thr**2
    size = SOLVERS[solver]

    prepared = _prepared(x0, x1, weights, mask, size)
    p0, p1, valid, enough, scoring = prepared.p0, prepared.p1, prepared.valid, prepared.enough, prepared.scoring

    if generator is not None:
        seed = int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device).item())
    source = torch.Generator(device=device).manual_seed(int(seed))

    E = torch.full((B, 3, 3), float("nan"), dtype=torch.float64, device=device)
    score = torch.zeros(B, dtype=torch.float64, device=device)
    if N >= size and B > 0:
        q0, q1, kept, E, score = _search(
            prepared, weights, lambda s0, s1: _candidates(s0, s1, solver), size, thr, source,
            num_hypotheses=num_hypotheses, uniform_share=uniform_share, sampling_power=sampling_power,
            rounds=local_optimization_rounds, candidates=local_optimization_candidates,
            candidate_iterations=candidate_refinement_iterations)
        if int(refinement_iterations) > 0:
            E, score = _unless_worse(q0, q1, E, score,
                                     _refined_essential(q0, q1, E, kept, thr, int(refinement_iterations)), kept, thr2)
        if int(inlier_refinement_iterations) > 0:
            E = _refined_essential(p0, p1, E, valid, thr, int(inlier_refinement_iterations),
                                   within=_support_factor(q0, q1, E, kept, thr))
            score = _msac_score(_sampson(q0, q1, torch.nan_to_num(E)[:, None]), kept, thr2)[:, 0]
    return _finish(p0, p1, E, score, scoring, enough, thr2, size, x0.dtype)


def _with_identity(M: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``M`` ``(B, 3, 3)`` with its non-finite matrices replaced by the identity, and which were finite ``(B,)``."""
    finite = torch.isfinite(M.flatten(1)).all(dim=1)
    return torch.where(finite[:, None, None], M, torch.eye(3, dtype=M.dtype, device=M.device).expand_as(M)), finite


def _final_inliers(
    p0: torch.Tensor,
    p1: torch.Tensor,
    M: torch.Tensor,
    valid: torch.Tensor,
    enough: torch.Tensor,
    thr2: torch.Tensor,
    size: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The chosen models with the identity for non-finite ones, their ``valid`` correspondences within the
    threshold ``(B, N)``, and whether a pair has a finite model with at least ``size`` of them ``(B,)``."""
    M_safe, finite = _with_identity(M)
    inliers = valid & (_sampson(p0, p1, M_safe[:, None])[:, 0] <= thr2[:, None]) & finite[:, None]
    return M_safe, inliers, enough & finite & (inliers.sum(dim=1) >= size)


def _finish(
    p0: torch.Tensor,
    p1: torch.Tensor,
    E: torch.Tensor,
    score: torch.Tensor,
    valid: torch.Tensor,
    enough: torch.Tensor,
    thr2: torch.Tensor,
    size: int,
    dtype: torch.dtype,
) -> GuidedRansacResult:
    """Inliers, pose and validity of the chosen models; invalid pairs get NaN models, no inliers, score 0."""
    E_safe, inliers, ok = _final_inliers(p0, p1, E, valid, enough, thr2, size)
    R, t, count = pose_from_essential(E_safe, p0, p1, mask=inliers)
    ok = ok & (count > 0) & torch.isfinite(R.flatten(1)).all(dim=1) & torch.isfinite(t.flatten(1)).all(dim=1)
    nan = torch.tensor(float("nan"), dtype=E.dtype, device=E.device)
    inliers = inliers & ok[:, None]
    return GuidedRansacResult(
        E=torch.where(ok[:, None, None], E, nan).to(dtype),
        R=torch.where(ok[:, None, None], R, nan).to(dtype),
        t=torch.where(ok[:, None, None], t, nan).to(dtype),
        inliers=inliers,
        num_inliers=inliers.sum(dim=1),
        score=torch.where(ok, score, torch.zeros_like(score)).to(dtype),
        valid=ok,
    )


@dataclass(frozen=True)
class GuidedRansacConfig:
    r"""The settings of :func:`guided_ransac` with the threshold in pixels; calling it runs the estimator.

    A plain frozen dataclass (no ``nn.Module``), so a filter can hold it and a config file can set it. Calling it
    with the focal lengths converts the threshold: :math:`\tau = \text{threshold\_px} / f`.

    The defaults of this config, FNFilter's robust step (128 hypotheses sampled in proportion to the weights, 1 %
    uniform share; the 4 best candidates each locally optimized by 3 rounds of weighted eight-point and 10
    Levenberg-Marquardt iterations; 40 iterations on the scoring set, then 10 on the model's inliers), were chosen on
    the synthetic validation split (seed 1000, 100 pairs, mean of two or three sampling seeds;
    ``benchmarks/tune_guided.py``): with the shipped ``any`` weights mAP@5 / AUC@5 95.5 / 86.7, against 93.5 / 85.9
    with one candidate and 94.3 / 84.8 for the previous default (256 hypotheses, 10 rounds, 40 iterations, nothing
    else); with ``sift`` 97.5 / 87.6 against 94.5 / 85.1 with one candidate. PoseLib on the network's inliers:
    97.0 / 82.5 (``any``), 100.0 / 85.2 (``sift``). The defaults of :func:`guided_ransac` itself are the first
    ones (128 hypotheses, weights to the power 8, 5 %, one candidate, 3 rounds, no refinement).

    Attributes:
        threshold_px: inlier threshold on the Sampson distance, in pixels.
        num_hypotheses: minimal samples per pair.
        local_optimization_rounds: rounds of weighted eight-point refinement.
        solver: ``"five_point"`` or ``"eight_point"``.
        uniform_share: uniform share of the sampling mass.
        sampling_power: samples are drawn in proportion to the weights to this power.
        refinement_iterations: Levenberg-Marquardt iterations of the pose refinement on the scoring set.
        local_optimization_candidates: how many of the best-scoring candidates are locally optimized.
        candidate_refinement_iterations: Levenberg-Marquardt iterations of each such candidate's refinement.
        inlier_refinement_iterations: Levenberg-Marquardt iterations of the final refinement on the model's inliers.
        fundamental_hypotheses: minimal samples per pair in FNFilter's fundamental-matrix mode
            (:func:`kornia_fn.fundamental.guided_ransac_fundamental`): its eight-point samples are all-inlier less
            often than five-point ones (on the val split, 256 of them raised F mode's median error from 2.15 to
            2.97 px).
        fundamental_local_optimization_rounds: rounds of local optimization in the fundamental-matrix mode (the
            setting its results in docs/results.md were measured with; E mode's were retuned without it).
        seed: seed of the sampling.

    Example:
        >>> x0 = torch.rand(1, 3, 2)
        >>> GuidedRansacConfig()(x0, x0 + 0.1, torch.ones(1, 3), focal=torch.tensor([800.])).valid
        tensor([False])
    """

    threshold_px: float = 1.0
    num_hypotheses: int = 128
    local_optimization_rounds: int = 3
    solver: str = "five_point"
    uniform_share: float = 0.01
    sampling_power: float = 1.0
    refinement_iterations: int = 40
    inlier_refinement_iterations: int = 10
    local_optimization_candidates: int = 4
    candidate_refinement_iterations: int = 10
    fundamental_hypotheses: int = 512
    fundamental_local_optimization_rounds: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.threshold_px > 0:
            raise InputError(f"GuidedRansacConfig: threshold_px must be positive, got {self.threshold_px}")
        _check_counts("GuidedRansacConfig", fundamental_hypotheses=(self.fundamental_hypotheses, 1),
                      fundamental_local_optimization_rounds=(self.fundamental_local_optimization_rounds, 0))
        _check_options(
            self.num_hypotheses, self.local_optimization_rounds, self.uniform_share, self.solver, self.sampling_power,
            self.refinement_iterations, self.inlier_refinement_iterations, self.local_optimization_candidates,
            self.candidate_refinement_iterations,
        )

    def __call__(
        self,
        x0: torch.Tensor,
        x1: torch.Tensor,
        weights: torch.Tensor,
        mask: Optional[torch.Tensor] = None,
        *,
        focal: Union[float, torch.Tensor],
    ) -> GuidedRansacResult:
        """:func:`guided_ransac` with ``threshold = threshold_px / focal`` (``focal`` in pixels, float or ``(B,)``)."""
        focal = torch.as_tensor(focal, dtype=torch.float64, device=x0.device)
        if not bool((focal > 0).all()):
            raise InputError(f"GuidedRansacConfig: focal must be positive, got {focal.tolist()}")
        return guided_ransac(
            x0,
            x1,
            weights,
            mask,
            threshold=self.threshold_px / focal,
            num_hypotheses=self.num_hypotheses,
            local_optimization_rounds=self.local_optimization_rounds,
            solver=self.solver,
            uniform_share=self.uniform_share,
            sampling_power=self.sampling_power,
            refinement_iterations=self.refinement_iterations,
            inlier_refinement_iterations=self.inlier_refinement_iterations,
            local_optimization_candidates=self.local_optimization_candidates,
            candidate_refinement_iterations=self.candidate_refinement_iterations,
            seed=self.seed,
        )
