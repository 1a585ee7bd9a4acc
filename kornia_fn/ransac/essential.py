r"""Guided RANSAC in torch: a robust essential matrix from FN-Net's weights, batched, on the input's device.

NG-RANSAC's idea (Brachmann and Rother, 2019) on top of :mod:`kornia_fn.geometry`: minimal samples are drawn in
proportion to the network's weights, every sample is solved by Kornia's five-point solver
(:func:`kornia.geometry.epipolar.find_essential`, up to ten candidates) or by the eight-point
(:func:`kornia_fn.geometry.weighted_eight_point`), every candidate is scored on all correspondences with an MSAC
(truncated) Sampson score, and the best few are each refined by rounds of weighted eight-point on their inliers
and a few Levenberg-Marquardt steps (local optimization), each kept only when it scores better. The winner's pose is
refined on the network's inliers and then on the model's own (:func:`~kornia_fn.ransac.refine_pose`, Cauchy loss of the Sampson
residuals). The pose comes from :func:`kornia_fn.geometry.pose_from_essential` with the cheirality test on the
inliers. Autocast is switched off inside: the solvers and the scores need full precision.

Everything runs batched over pairs and hypotheses in torch (no OpenCV, no numpy), on CPU or CUDA. Inputs are
*normalized* camera coordinates (``K`` removed) and ``E`` follows the project's convention
:math:`x_1^\top E x_0 = 0`. The threshold is therefore in normalized units too: a pixel threshold ``t_px`` becomes
``t_px / f`` for a focal length ``f`` in pixels (e.g. the mean focal of the two cameras), as OpenCV's
``findEssentialMat`` threshold on normalized points.

Every setting has one home, :class:`GuidedRansacConfig` (its defaults are FNFilter's robust step); calling the
config with the pairs' focal lengths converts its pixel threshold and runs :func:`guided_ransac`.
"""

from __future__ import annotations

import math

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple, Optional, Union

import torch
from kornia.geometry.epipolar import find_essential

from ..errors import InputError
from ..geometry import MIN_CORRESPONDENCES, pose_from_essential, weighted_eight_point
from ._core import (
    SOLVERS,
    SamplingConfig,
    _check_counts,
    _check_inputs,
    _config,
    _final_inliers,
    _msac_score,
    _prepared,
    _sampson,
    _search,
    _threshold_per_pair,
    _unless_worse,
    full_precision,
    project_to_essential,
)
from .refine import STEP_TOLERANCE, _refined_essential, near_model_support

__all__ = ["GuidedRansacConfig", "GuidedRansacResult", "guided_ransac"]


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


def _candidates(s0: torch.Tensor, s1: torch.Tensor, solver: str) -> torch.Tensor:
    """Essential candidates ``(B, C, 3, 3)`` of minimal samples ``(B, H, k, 2)``; NaN slots for complex roots."""
    B, H, k, _ = s0.shape
    a, b = s0.reshape(B * H, k, 2), s1.reshape(B * H, k, 2)
    if solver == "five_point":
        E = find_essential(a, b)
    else:
        E = project_to_essential(weighted_eight_point(a, b, torch.ones(B * H, k, dtype=a.dtype, device=a.device)))
    return E.reshape(B, -1, 3, 3)


@full_precision
def guided_ransac(
    x0: torch.Tensor,
    x1: torch.Tensor,
    weights: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    *,
    threshold: Union[float, torch.Tensor],
    config: Optional[GuidedRansacConfig] = None,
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
       positive weight (the network's inliers), or all valid ones in a pair where fewer than 8 (and than the
       minimal sample) have a positive weight: the minimal sample alone cannot tell the solver's solutions apart. The ``local_optimization_candidates`` best candidates go on. Inliers, their count
       and the score are those of the scoring set.
    4. **Local optimization** of each of them: ``local_optimization_rounds`` rounds of weighted eight-point on its
       inliers, weighted by :math:`(1 - d_i^2 / \tau^2)^2`, each kept only if it scores better, then (with
       ``candidate_refinement_iterations > 0``) a short refinement as in step 5; the best-scoring one wins.
    5. **Refinement** (``refinement_iterations > 0``): :func:`~kornia_fn.ransac.refine_pose`, Levenberg-Marquardt on the pose
       with a Cauchy loss of the Sampson residuals over the whole scoring set, scale :math:`\tau`
       (PoseLib's final refinement), kept only where it does not lower the MSAC score.
    6. **Inlier refinement** (``inlier_refinement_iterations > 0``): :func:`~kornia_fn.ransac.refine_pose` again, now on every valid
       correspondence within :math:`\rho` of the model, whatever its weight: the network's false positives far from
       the model drop out (a Cauchy loss still pulls towards them) and true matches it rejected take part. The
       radius follows the pair's noise: ``noise_scales`` times the robust standard deviation :math:`\hat\sigma`
       (1.4826 times the median) of the scoring set's Sampson distances within ``inlier_refinement_factor``
       (:math:`\kappa`) thresholds, kept in :math:`[\tau, \kappa\tau]`.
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
        config: every other setting (:class:`GuidedRansacConfig`; ``None``: its defaults, FNFilter's). Its
            ``threshold_px`` is not used here: ``threshold`` is already normalized.
        generator: if given, the seed is drawn from it instead (and it advances).

    Returns:
        A :class:`GuidedRansacResult` ``(E, R, t, inliers, num_inliers, score, valid)``.

    Raises:
        InputError: for a wrong shape or dtype of ``x0``, ``x1``, ``weights`` or ``mask``, a non-positive
            ``threshold``, or a ``config`` that is not a :class:`GuidedRansacConfig` (its own checks catch a bad
            option when it is made).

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
    config = _config(config, GuidedRansacConfig, "guided_ransac")
    _check_inputs(x0, x1, weights, mask)
    B, N = weights.shape
    device = x0.device
    thr = _threshold_per_pair(threshold, B, x0)
    thr2 = thr**2
    size = SOLVERS[config.solver]

    prepared = _prepared(x0, x1, weights, mask, size)
    p0, p1, valid, enough, scoring = prepared.p0, prepared.p1, prepared.valid, prepared.enough, prepared.scoring

    seed = config.seed
    if generator is not None:
        seed = int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device).item())
    source = torch.Generator(device=device).manual_seed(int(seed))

    tolerance = config.step_tolerance
    E = torch.full((B, 3, 3), float("nan"), dtype=torch.float64, device=device)
    score = torch.zeros(B, dtype=torch.float64, device=device)
    if N >= size and B > 0:
        candidate_iterations = int(config.candidate_refinement_iterations)
        refine = (partial(_refined_essential, iterations=candidate_iterations, step_tolerance=tolerance)
                  if candidate_iterations > 0 else None)
        q0, q1, kept, E, score = _search(
            prepared, weights, lambda s0, s1: _candidates(s0, s1, config.solver), size, thr, source,
            num_hypotheses=config.num_hypotheses, uniform_share=config.uniform_share,
            sampling_power=config.sampling_power, rounds=config.local_optimization_rounds,
            candidates=config.local_optimization_candidates, refine=refine)
        if int(config.refinement_iterations) > 0:
            refined = _refined_essential(q0, q1, E, kept, thr, int(config.refinement_iterations), tolerance)
            E, score = _unless_worse(q0, q1, E, score, refined, kept, thr2)
        if int(config.inlier_refinement_iterations) > 0:
            near = near_model_support(p0, p1, E, scoring, valid, thr, config.noise_scales,
                                      config.inlier_refinement_factor)
            E = _refined_essential(p0, p1, E, valid, thr, int(config.inlier_refinement_iterations), tolerance,
                                   support=near)
            score = _msac_score(_sampson(q0, q1, torch.nan_to_num(E)[:, None]), kept, thr2)[:, 0]
    return _finish(p0, p1, E, score, scoring, enough, thr2, size, x0.dtype)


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


@dataclass(frozen=True, kw_only=True)
class GuidedRansacConfig(SamplingConfig):
    r"""Every setting of :func:`guided_ransac`, with the threshold in pixels; calling it runs the estimator.

    A plain frozen dataclass (no ``nn.Module``), so a filter can hold it and a config file can set it. Calling it
    with the focal lengths converts the threshold: :math:`\tau = \text{threshold\_px} / f`. It is the only source
    of :func:`guided_ransac`'s defaults.

    The defaults, FNFilter's robust step (128 hypotheses sampled in proportion to the weights, 1 % uniform share; the
    4 best candidates each locally optimized by 3 rounds of weighted eight-point and 10 Levenberg-Marquardt
    iterations; 40 iterations on the scoring set, then 10 on the model's inliers, within 3 noise scales), were chosen
    on the synthetic validation split (seed 1000, 100 pairs, mean of two or three sampling seeds;
    ``benchmarks/experiments/tune_guided.py``; the scores are in docs/results.md).

    Attributes:
        threshold_px: inlier threshold on the Sampson distance, in pixels.
        num_hypotheses: minimal samples per pair.
        local_optimization_rounds: rounds of weighted eight-point refinement (0 turns it off).
        solver: ``"five_point"`` or ``"eight_point"``.
        uniform_share: :math:`\epsilon` in ``(0, 1]``, the share of the sampling mass spread uniformly.
        sampling_power: :math:`\gamma > 0`, samples are drawn in proportion to :math:`w^\gamma`.
        refinement_iterations: Levenberg-Marquardt iterations of the pose refinement on the scoring set (0 turns it
            off).
        inlier_refinement_iterations: Levenberg-Marquardt iterations of the final refinement on the model's inliers
            (0 turns it off).
        local_optimization_candidates: how many of the best-scoring candidates are locally optimized.
        candidate_refinement_iterations: Levenberg-Marquardt iterations of each such candidate's refinement.
        noise_scales: the final refinement fits the correspondences within this many robust noise scales of the
            model (``inf``: always ``inlier_refinement_factor`` thresholds) ...
        inlier_refinement_factor: ... and within at most this many thresholds (at least one); chosen on the
            synthetic validation split among 1, 2 and 3.
        step_tolerance: a pair's refinement stops once its step is below this (radians, or unit-translation length).
        poselib_max_iterations: the iteration cap of FNFilter's PoseLib step (PoseLib's ``max_iterations``; ``None``:
            PoseLib's own, 100,000). The guided step draws ``num_hypotheses`` and ignores it. Pairs whose matches
            fit no geometry (unrelated views) run to the cap, so structure from motion sets COLMAP's 10,000
            (``kornia-fn reconstruct --max-iterations``).
        poselib_top_matches: FNFilter's PoseLib step searches (LO-RANSAC) only the offered matches of the
            ``poselib_top_matches`` highest weights (all where fewer), the matches the network trusts most, on
            which PoseLib's stop rule ends the search sooner (docs/performance.md); the refinement and the inliers
            still take every offered match near the model. ``None``: every offered match. ``"auto"``:
            the count :data:`kornia_fn.filter.RANKED_SEARCH` gives the weights that ran (shipped weights whose
            ranking was validated), every match for others. The guided step ignores it.
        poselib_top_max_iterations: the iteration cap of a search on the top matches (the lower of it and
            ``poselib_max_iterations``): pairs whose top matches are mostly wrong stop there.
        poselib_refinement_rounds: rounds of the PoseLib step's refinement, each on the matches near the previous
            round's model (``inlier_refinement_iterations`` 0 turns it off).
        poselib_rival_iterations: FNFilter's PoseLib step also searches *every* match of the pair (not only the
            network's inliers) with this iteration cap, and keeps that model where its MSAC score on every match
            (1 px) is the higher one, before the refinement: where the network drops true matches (a learned
            matcher's mostly right ones), the pose is then no worse than PoseLib on all of them; where the matches
            are mostly wrong, the capped search finds nothing better and the network's model stays. 0 turns it off.
        poselib_distinct_iterations: FNFilter's PoseLib step also searches the pair's *distinctive* matches (those
            that pass Lowe's ratio test and the mutual check, :func:`~kornia_fn.ransac.ratio_test_mask`; inputs with
            SIFT's ``ratio`` and ``mutual`` only) with this iteration cap, and keeps that model where its MSAC score
            on those matches (1 px) is the higher one, before the refinement; its inliers then come from every
            match. On a repeated pattern the nearest-neighbour matches hold wrong matches that agree with one wrong
            geometry and can outnumber the right ones among the network's inliers; the distinctive matches rarely
            do (docs/sfm.md, "Repeated texture"). 0 (FNFilter's default) turns it off.
        poselib_screen_iterations: a first, cheap PoseLib search that decides pairs early (structure from motion:
            most pairs of a collection do not overlap, and their full search runs to its cap): LO-RANSAC with this
            iteration cap on the network inliers of the ``poselib_screen_matches`` highest weights, no refinement.
            A pair whose score from that model (:class:`~kornia_fn.sfm.verification.VerificationConfig`'s score of
            FNFilter's ``verification`` rule, over the network inliers within the threshold) is below
            ``poselib_screen_margin`` times its verification threshold is decided there: not verified, that
            model its pose, no full search, no rival. The other pairs are searched as without it. 0 (FNFilter's
            default): off; ``kornia-fn reconstruct`` sets :data:`kornia_fn.tools.common.SFM_SCREEN_ITERATIONS`
            (docs/sfm.md, "Deciding early").
        poselib_screen_matches: the network inliers the screening search samples from, by weight.
        poselib_screen_accept: a pair whose screening score on the last stage's weights is at least this many times
            its verification threshold gets no full search either: the screening's model, refined as a full
            search's (``poselib_refinement_rounds`` on the matches near it), is its pose. 0 (the default): off;
            else at least 1.
        poselib_screen_first_stage: screen each pair first on the network's first stage, and run its later stages
            only on the pairs that screening leaves (then screened again, on the last stage's weights); the pairs it
            decides keep the first stage's logits and weights in FNFilter's output. ``False``: one screening, after
            every stage. Only without gradients (``torch.no_grad`` / ``inference_mode``, as the tools run): with
            them the network runs whole, so its logits keep their gradient.
        poselib_screen_margin: the screening's cut in ``(0, 1]``, a share of the pair's verification threshold.
        poselib_workers: FNFilter's PoseLib step runs a batch's pairs in this many processes (PoseLib holds
            Python's GIL, so threads cannot; :func:`~kornia_fn.ransac.relative_pose`'s ``workers``); the same
            results as one. The processes end with each call.
        seed: seed of the sampling.

    Example:
        >>> x0 = torch.rand(1, 3, 2)
        >>> GuidedRansacConfig()(x0, x0 + 0.1, torch.ones(1, 3), focal=torch.tensor([800.])).valid
        tensor([False])
    """

    num_hypotheses: int = 128
    local_optimization_rounds: int = 3
    solver: str = "five_point"
    refinement_iterations: int = 40
    inlier_refinement_iterations: int = 10
    local_optimization_candidates: int = 4
    candidate_refinement_iterations: int = 10
    noise_scales: float = 3.0
    inlier_refinement_factor: float = 3.0
    step_tolerance: float = STEP_TOLERANCE
    poselib_max_iterations: Optional[int] = None
    poselib_top_matches: Union[int, str, None] = "auto"
    poselib_top_max_iterations: int = 10_000
    poselib_refinement_rounds: int = 2
    poselib_rival_iterations: int = 1_000
    poselib_distinct_iterations: int = 0
    poselib_screen_iterations: int = 0
    poselib_screen_matches: int = 100
    poselib_screen_margin: float = 0.5
    poselib_screen_accept: float = 0.0
    poselib_screen_first_stage: bool = True
    poselib_workers: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        if self.poselib_max_iterations is not None:
            _check_counts(owner, poselib_max_iterations=(self.poselib_max_iterations, 1))
        if self.poselib_top_matches not in (None, "auto"):
            if isinstance(self.poselib_top_matches, bool) or not isinstance(self.poselib_top_matches, int):
                raise InputError(f"{owner}: poselib_top_matches must be an integer, 'auto' or None, got "
                                 f"{self.poselib_top_matches!r}")
            _check_counts(owner, poselib_top_matches=(self.poselib_top_matches, MIN_CORRESPONDENCES))
        for name in ("poselib_screen_iterations", "poselib_screen_matches"):
            if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), int):
                raise InputError(f"{owner}: {name} must be an integer, got {getattr(self, name)!r}")
        _check_counts(owner, poselib_top_max_iterations=(self.poselib_top_max_iterations, 1),
                      poselib_refinement_rounds=(self.poselib_refinement_rounds, 1),
                      poselib_rival_iterations=(self.poselib_rival_iterations, 0),
                      poselib_distinct_iterations=(self.poselib_distinct_iterations, 0),
                      poselib_screen_iterations=(self.poselib_screen_iterations, 0),
                      poselib_screen_matches=(self.poselib_screen_matches, MIN_CORRESPONDENCES))
        margin = self.poselib_screen_margin
        if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 < margin <= 1.0:
            raise InputError(f"{owner}: poselib_screen_margin must be a number in (0, 1], got "
                             f"{self.poselib_screen_margin!r}")
        accept = self.poselib_screen_accept
        if (isinstance(accept, bool) or not isinstance(accept, (int, float))
                or not (accept == 0 or 1 <= accept < math.inf)):
            raise InputError(f"{owner}: poselib_screen_accept must be 0 (off) or a finite number of at least 1, got "
                             f"{self.poselib_screen_accept!r}")
        if not isinstance(self.poselib_screen_first_stage, bool):
            raise InputError(f"{owner}: poselib_screen_first_stage must be True or False, got "
                             f"{self.poselib_screen_first_stage!r}")
        if isinstance(self.poselib_workers, bool) or not isinstance(self.poselib_workers, int):
            raise InputError(f"{owner}: poselib_workers must be an integer, got {self.poselib_workers!r}")
        _check_counts(owner, poselib_workers=(self.poselib_workers, 1))
        if self.solver not in SOLVERS:
            raise InputError(f"{owner}: solver must be one of {sorted(SOLVERS)}, got {self.solver!r}")
        _check_counts(owner, num_hypotheses=(self.num_hypotheses, 1),
                      local_optimization_rounds=(self.local_optimization_rounds, 0),
                      refinement_iterations=(self.refinement_iterations, 0),
                      local_optimization_candidates=(self.local_optimization_candidates, 1),
                      candidate_refinement_iterations=(self.candidate_refinement_iterations, 0),
                      inlier_refinement_iterations=(self.inlier_refinement_iterations, 0))
        if not self.noise_scales > 0:
            raise InputError(f"{owner}: noise_scales must be positive, got {self.noise_scales}")
        if not 1.0 <= self.inlier_refinement_factor < float("inf"):
            raise InputError(f"{owner}: inlier_refinement_factor must be finite and >= 1, "
                             f"got {self.inlier_refinement_factor}")
        if not self.step_tolerance >= 0:
            raise InputError(f"{owner}: step_tolerance must be >= 0, got {self.step_tolerance}")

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
        return guided_ransac(x0, x1, weights, mask, threshold=self.threshold_px / focal, config=self)
