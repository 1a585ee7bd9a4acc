r"""The search that the guided RANSACs share: sampling, scoring, local optimization (private to the package).

:mod:`kornia_fn.ransac.essential` and :mod:`kornia_fn.ransac.fundamental` each give :func:`_search` their minimal
solver; everything else (the checks, the sampling probabilities and the Gumbel top-k draws, the scoring set, the MSAC
ranking in chunks, the weighted eight-point local optimization, the final inliers) is written here once, together
with :class:`SamplingConfig`, the settings both configs share.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional, Union

import torch
from kornia.geometry.epipolar import sampson_epipolar_distance

from ..errors import InputError
from ..geometry import MIN_CORRESPONDENCES, weighted_eight_point

#: The inlier threshold of FNFilter's robust step and of the strong baselines, in pixels (Sampson distance).
DEFAULT_THRESHOLD_PX = 1.0

#: Minimal sample size of each solver.
SOLVERS = {"five_point": 5, "eight_point": 8}

#: Most Sampson distances (candidates x correspondences) evaluated at once when the candidates are ranked; the local
#: optimization of the best candidates then works on (pairs x ``local_optimization_candidates``) rows at once.
MAX_SCORED_ELEMENTS = 2**23

#: One candidate's refinement inside the search: ``(x0, x1, E, valid, thr)`` to refined models ``(B', 3, 3)``.
Refine = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]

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


#: Counts above this do not fit the int64 of torch and the estimators (an iteration cap of 2**70 overflowed there).
_MAX_COUNT = 2**62


def _check_counts(owner: str, **counts: tuple[int, int]) -> None:
    """Each ``name=(value, minimum)`` must hold ``minimum <= int(value) <= 2**62``."""
    for name, (value, minimum) in counts.items():
        if int(value) < minimum:
            raise InputError(f"{owner}: {name} must be >= {minimum}, got {value}")
        if int(value) > _MAX_COUNT:
            raise InputError(f"{owner}: {name} must be at most 2**62, got {value}")



def _check_sampling(owner: str, uniform_share: float, sampling_power: float) -> None:
    if not float(sampling_power) > 0:
        raise InputError(f"{owner}: sampling_power must be positive, got {sampling_power}")
    if not 0.0 < float(uniform_share) <= 1.0:
        raise InputError(f"{owner}: uniform_share must lie in (0, 1], got {uniform_share}")


@dataclass(frozen=True, kw_only=True)
class SamplingConfig:
    r"""The settings that every guided RANSAC config has: the threshold in pixels, the sampling and its seed.

    :class:`~kornia_fn.ransac.GuidedRansacConfig` (E mode) and :class:`~kornia_fn.ransac.FundamentalRansacConfig`
    (F mode) add their own; FNFilter's F mode takes these from its E config
    (:meth:`~kornia_fn.ransac.FundamentalRansacConfig.like`).

    Attributes:
        threshold_px: inlier threshold on the Sampson distance, in pixels.
        uniform_share: :math:`\epsilon` in ``(0, 1]``, the share of the sampling mass spread uniformly.
        sampling_power: :math:`\gamma > 0`, samples are drawn in proportion to the weights to this power.
        seed: seed of the sampling (``torch.Generator(device).manual_seed(seed)``).

    Example:
        >>> SamplingConfig(uniform_share=0.05)
        SamplingConfig(threshold_px=1.0, uniform_share=0.05, sampling_power=1.0, seed=0)
    """

    threshold_px: float = DEFAULT_THRESHOLD_PX
    uniform_share: float = 0.01
    sampling_power: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not self.threshold_px > 0:
            raise InputError(f"{owner}: threshold_px must be positive, got {self.threshold_px}")
        _check_sampling(owner, self.uniform_share, self.sampling_power)


def _config(config, kind: type, owner: str):
    """``config``, or ``kind()`` for ``None``; anything else is an error naming ``owner``'s ``config``."""
    if config is None:
        return kind()
    if not isinstance(config, kind):
        raise InputError(f"{owner}: config must be a {kind.__name__} (or None for its defaults), "
                         f"got {type(config).__name__}")
    return config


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


def _front(keep: torch.Tensor) -> torch.Tensor:
    """Indices ``(B, M)`` that move the kept entries of ``keep`` ``(B, L)`` to the front in order, ``M`` = most kept."""
    order = torch.argsort(keep.to(torch.int8), dim=1, descending=True, stable=True)
    return order[:, : max(int(keep.sum(dim=1).max()), 1)]


def _scoring_set(valid: torch.Tensor, weights: torch.Tensor, size: int) -> torch.Tensor:
    """The correspondences that score models: positive weight and valid; all valid ones where fewer than
    ``max(size, MIN_CORRESPONDENCES)`` are positive. A scoring set of a minimal sample or barely more cannot tell the
    solver's solutions apart (the five-point's up to 10 all fit their 5 points): a spurious one could win, with a
    support too small to be sound, as 12 and 20 perfect matches were with 5 and 7 positive weights."""
    positive = valid & (weights > 0)
    return torch.where((positive.sum(dim=1) >= max(size, MIN_CORRESPONDENCES))[:, None], positive, valid)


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
    refine: Optional[Refine] = None,
    project: Callable[[torch.Tensor], torch.Tensor] = project_to_essential,
) -> _Search:
    """Sampling, solving (``solve``: minimal samples ``(B, H, size, 2)`` twice to models ``(B, C, 3, 3)``), scoring
    and local optimization (then ``refine`` of each of the ``candidates`` best, where given): the search that the
    essential and the fundamental guided RANSAC share."""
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
    model, score = _optimized_best(q0, q1, model, score, kept, thr, int(rounds), refine, project)
    return _Search(q0, q1, kept, model, score)


def _sampson(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    """Squared Sampson distances ``(B, C, N)`` of every correspondence under every candidate ``(B, C, 3, 3)``."""
    return sampson_epipolar_distance(x0[:, None], x1[:, None], E)


def _msac_score(d2: torch.Tensor, valid: torch.Tensor, thr2: torch.Tensor) -> torch.Tensor:
    """MSAC score ``(B, C)`` of squared distances ``(B, C, N)``: valid correspondences' ``max(0, 1 - d2 / thr2)``."""
    gain = (1 - d2 / thr2[:, None, None]).clamp_min(0)
    gain = torch.where(valid[:, None] & torch.isfinite(d2), gain, torch.zeros_like(gain))
    return gain.sum(dim=-1)


def msac_score(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, mask: Optional[torch.Tensor],
               threshold: Union[float, torch.Tensor]) -> torch.Tensor:
    r"""The MSAC score that ranks the guided RANSAC's models, for given models: the sum over the ``mask``
    correspondences of :math:`\max(0, 1 - d^2 / \tau^2)`, :math:`d` the Sampson distance, :math:`\tau` ``threshold``
    (normalized units, e.g. 1 px over the focal length); 0 for a non-finite model.

    Args:
        x0: normalized keypoints of image 0.
        x1: their matches in image 1.
        E: one essential matrix per pair.
        mask: the correspondences that count (``None``: all).
        threshold: :math:`\tau`, one for all pairs or one per pair.

    Returns:
        :math:`(B,)` scores.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - E: :math:`(B, 3, 3)`
        - mask: :math:`(B, N)`
        - threshold: float or :math:`(B,)`

    Example:
        >>> x0 = torch.tensor([[[0.0, 0.0], [0.1, 0.2]]])
        >>> E = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]])   # t = x, R = I
        >>> msac_score(x0, x0, E, None, 1e-3)   # both on their epipolar lines
        tensor([2.])
    """
    valid = torch.ones(x0.shape[:2], dtype=torch.bool, device=x0.device) if mask is None else mask.bool()
    thr = torch.as_tensor(threshold, dtype=x0.dtype, device=x0.device).expand(x0.shape[0])
    d2 = _sampson(x0, x1, E.to(x0.dtype)[:, None])
    finite = torch.isfinite(E.reshape(E.shape[0], -1)).all(dim=-1)
    return torch.where(finite, _msac_score(d2, valid, thr * thr)[:, 0], torch.zeros_like(thr))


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
    (:mod:`kornia_fn.ransac.fundamental`)."""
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


def _optimized_best(
    x0: torch.Tensor,
    x1: torch.Tensor,
    E: torch.Tensor,
    score: torch.Tensor,
    valid: torch.Tensor,
    thr: torch.Tensor,
    rounds: int,
    refine: Optional[Refine],
    project: Callable[[torch.Tensor], torch.Tensor] = project_to_essential,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The best of ``k`` candidates per pair ``(B, k, 3, 3)`` after local optimization (and, with ``refine``, a
    short refinement: essential matrices only) of each, and its score: the pairs' candidates run as one batch
    of ``B k``."""
    B, k = score.shape
    each = (lambda z: z.repeat_interleave(k, dim=0))
    x0, x1, valid, thr = each(x0), each(x1), each(valid), each(thr)
    E, score = _local_optimization(x0, x1, E.reshape(B * k, 3, 3), score.reshape(B * k), valid, thr**2, rounds,
                                   project=project)
    if refine is not None:
        E, score = _unless_worse(x0, x1, E, score, refine(x0, x1, E, valid, thr), valid, thr**2)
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

