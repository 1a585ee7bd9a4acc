r"""The two-view verification decision: do a pair's matches support one geometry?

:class:`~kornia_fn.filter.FNFilter`'s ``valid`` says that a fit ran; it is True for almost every pair, related or
not, because a robust fit always finds *some* support among 2000 random matches. Structure from motion needs a
decision per pair (COLMAP's "verified" edge), and that decision is :func:`verify_pairs`: a score per pair from
FNFilter's output, compared with a threshold.

The scores (:data:`VERIFICATION_SCORES`), per pair:

- ``"inlier_weight"`` (the default): the sum of the network's weights over the robust fit's inliers. A match
  counts only when the network believes it *and* it fits the geometry; between unrelated images the network's
  weights stay near 0, so the random support of the robust fit adds little.
- ``"inliers"``: the robust fit's inlier count (COLMAP's rule, ``min_num_inliers = 15``).
- ``"inlier_ratio"``: that count over the pair's matches.

Whatever the score, a verified pair needs ``min_inliers`` robust inliers (COLMAP's ``min_num_inliers``) and, where
its matches carry SIFT's ``ratio`` and ``mutual`` (:func:`distinct_matches`), ``min_distinct_inliers`` of them that
pass Lowe's ratio test and the mutual check: the matches COLMAP's own matcher would keep. On a repeated pattern the
nearest-neighbour matches hold wrong matches that agree with one wrong geometry and outnumber the right ones; few
of them are distinctive (docs/sfm.md, "Repeated texture").

The default score and threshold (:data:`DEFAULT_SCORE`, :data:`DEFAULT_MIN_SCORE`) were chosen on validation data
only (synthetic related and unrelated pairs, Strecha's fountain): ``benchmarks/verification.py`` prints the
numbers and docs/sfm.md states them. The threshold is for :data:`REFERENCE_MATCHES` matches per pair; a pair with
fewer has a lower one, :math:`\text{min\_score} \sqrt{N / 2000}` (:func:`score_thresholds`): the sums and counts
of true pairs shrink with their matches, and on validation data from 250 to 2000 matches per pair the square root
kept the most correct less wrong pairs of the three laws tried (constant, square root, linear).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import torch

from kornia_fn.errors import InputError, InputKeyError

__all__ = ["DEFAULT_MIN_SCORE", "DEFAULT_SCORE", "DISTINCT_SUPPORT_ITERATIONS", "DISTINCT_SUPPORT_THRESHOLD_PX",
           "REFERENCE_MATCHES", "VERIFICATION_SCORES", "VerificationConfig", "decide", "distinct_matches",
           "distinct_support", "distinct_support_of_matches", "panoramic_pairs", "score_thresholds", "verification_scores", "verify_pairs"]

#: The scores :func:`verify_pairs` can decide by, and what each one is.
VERIFICATION_SCORES = {
    "inlier_weight": "sum of the network's weights over the robust fit's inliers",
    "inliers": "the robust fit's inlier count",
    "inlier_ratio": "the robust fit's inlier count over the pair's matches",
}
#: The score of :class:`VerificationConfig` by default.
DEFAULT_SCORE = "inlier_weight"
#: A pair is verified when its ``inlier_weight`` is at least this: chosen on validation data (``benchmarks/verification.py``:
#: 100 synthetic related and 100 unrelated pairs, the fountain's 55 pairs), the middle of the thresholds 35-45 that
#: kept the most correct pairs less wrong ones with the ``any`` weights; with today's default (``auto`` weights,
#: PoseLib capped at 10,000 then its refinement) 30-45 tie, and 40 stays; for 2000 matches per pair
#: (:data:`REFERENCE_MATCHES`; docs/sfm.md).
DEFAULT_MIN_SCORE = 40.0
#: The matches per pair :attr:`VerificationConfig.min_score` is for (SIFT 2000); fewer lower the threshold.
REFERENCE_MATCHES = 2000
#: :func:`distinct_support`'s search: PoseLib's LO-RANSAC iterations on a pair's distinctive matches, and its inlier
#: threshold in pixels, twice the decision's 1 px: the model of a few distinctive matches holds the ones that the
#: full decision's refined model holds at 1 px. Chosen on the validation pairs (docs/sfm.md, "Deciding before the
#: network"): at 2 px and from 100 iterations none of those the full decision verifies has a support under
#: ``min_distinct_inliers`` (at 1 px or 50 iterations some do); each iteration costs the unrelated pairs time.
DISTINCT_SUPPORT_ITERATIONS = 100
DISTINCT_SUPPORT_THRESHOLD_PX = 2.0


@dataclass(frozen=True)
class VerificationConfig:
    """The verification rule: a pair is verified when FNFilter's fit is ``valid`` and ``score >= min_score``.

    Attributes:
        score: one of :data:`VERIFICATION_SCORES`.
        min_score: the threshold (an inlier count, a sum of weights, or a ratio in [0, 1], by ``score``).
        min_inliers: a verified pair also needs this many robust inliers (COLMAP's own ``min_num_inliers``:
            fewer cannot make a two-view geometry COLMAP uses).
        min_distinct_inliers: and, where the scores count them (matches with SIFT's ``ratio`` and ``mutual``:
            :func:`distinct_matches`), this many robust inliers that pass Lowe's ratio test and the mutual check
            (COLMAP's ``min_num_inliers`` on the matches its own matcher keeps). 0: off.
        reference_matches: ``min_score`` is the threshold of a pair of this many matches; a pair of :math:`N <`
            ``reference_matches`` has ``min_score * sqrt(N / reference_matches)`` for the ``inlier_weight`` and
            ``inliers`` scores (:func:`score_thresholds`; validated from 250 to 2000 matches, so more matches keep
            ``min_score``). ``None``: ``min_score`` for every pair.

    Example:
        >>> VerificationConfig().score
        'inlier_weight'
        >>> VerificationConfig(score="votes")
        Traceback (most recent call last):
        ...
        kornia_fn.errors.InputError: VerificationConfig: unknown score 'votes'; choose from ['inlier_weight', 'inliers', 'inlier_ratio']
    """

    score: str = DEFAULT_SCORE
    min_score: float = DEFAULT_MIN_SCORE
    min_inliers: int = 15
    reference_matches: Optional[int] = REFERENCE_MATCHES
    min_distinct_inliers: int = 10

    def __post_init__(self) -> None:
        if self.score not in VERIFICATION_SCORES:
            raise InputError(f"VerificationConfig: unknown score {self.score!r}; choose from "
                             f"{list(VERIFICATION_SCORES)}")
        if not self.min_score >= 0:
            raise InputError(f"VerificationConfig: min_score must be >= 0, got {self.min_score}")
        for name in ("min_inliers", "min_distinct_inliers"):
            if not getattr(self, name) >= 0:
                raise InputError(f"VerificationConfig: {name} must be >= 0, got {getattr(self, name)}")
        if self.reference_matches is not None and not self.reference_matches >= 1:
            raise InputError(f"VerificationConfig: reference_matches must be >= 1 or None, got {self.reference_matches}")


def _per_pair_sum(values: torch.Tensor, batch_indexes: Optional[torch.Tensor], num_pairs: int) -> torch.Tensor:
    values = values.to(torch.float64)
    if batch_indexes is None:
        return values.sum(dim=-1)
    return torch.zeros(num_pairs, dtype=torch.float64, device=values.device).index_add_(0, batch_indexes, values)


def distinct_matches(data: Mapping[str, torch.Tensor]) -> Optional[torch.Tensor]:
    r"""Which matches of a FNFilter input pass Lowe's ratio test and the mutual check
    (:func:`kornia_fn.ransac.ratio_test_mask` at :data:`kornia_fn.ransac.LOWE_RATIO`): those COLMAP's own matcher
    keeps; ``None`` for matches without SIFT's ``ratio`` and ``mutual`` (a learned matcher's).

    Shape:
        - data's ``ratio`` and ``mutual``: :math:`(M,)` (a matching dict) or :math:`(B, N)`
        - Output: their shape, bool

    Example:
        >>> distinct_matches({"ratio": torch.tensor([0.5, 0.9, 0.7]), "mutual": torch.tensor([1.0, 1.0, 0.0])})
        tensor([ True, False, False])
        >>> distinct_matches({"similarity": torch.tensor([0.9])}) is None
        True
    """
    if "ratio" not in data or "mutual" not in data:
        return None
    from kornia_fn.ransac import ratio_test_mask

    return ratio_test_mask(torch.as_tensor(data["ratio"]), torch.as_tensor(data["mutual"]))


def distinct_support(keypoints0: torch.Tensor, keypoints1: torch.Tensor, K0: torch.Tensor, K1: torch.Tensor,
                     distinct: torch.Tensor, iterations: int = DISTINCT_SUPPORT_ITERATIONS,
                     threshold_px: float = DISTINCT_SUPPORT_THRESHOLD_PX, enough: Optional[int] = None) -> torch.Tensor:
    r"""Per pair, how many of its distinctive matches one essential matrix explains: the inliers, among the
    ``distinct`` matches, of PoseLib's LO-RANSAC on them alone (``iterations``, ``threshold_px``).

    A verified pair needs :attr:`VerificationConfig.min_distinct_inliers` distinctive robust inliers, so a pair whose
    support is lower cannot be verified: :func:`kornia_fn.sfm.pairs.filter_pairs` rejects it before the network runs
    (``decide_before_network``). The search finds a lower bound of the largest such set; its looser threshold
    (:data:`DISTINCT_SUPPORT_THRESHOLD_PX`) covers the full decision's refined model.

    Args:
        keypoints0: pixel keypoints of image 0, padded.
        keypoints1: their matches in image 1.
        K0: intrinsics of image 0.
        K1: intrinsics of image 1.
        distinct: ``True`` for a pair's distinctive matches (:func:`distinct_matches`), ``False`` for the rest and
            for padding.
        iterations: PoseLib's iteration cap.
        threshold_px: its inlier threshold (Sampson, pixels).
        enough: a pair with fewer distinctive matches than this is not searched: its support is their count (an
            upper bound). ``None``: every pair with five or more is searched.

    Returns:
        ``(B,)`` int64: the support, 0 where no model was found.

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`
        - K0, K1: :math:`(B, 3, 3)`
        - distinct: :math:`(B, N)` bool
        - Output: :math:`(B,)`

    Example:
        >>> K = torch.tensor([[[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]])
        >>> kp = torch.rand(1, 30, 2) * 600
        >>> distinct = torch.zeros(1, 30, dtype=torch.bool)
        >>> distinct[0, :4] = True
        >>> distinct_support(kp, kp + 1, K, K, distinct, enough=10).tolist()
        [4]
    """
    from kornia_fn.checks import check_intrinsics, check_keypoints
    from kornia_fn.ransac import relative_pose_from_pixels

    for name, keypoints in (("keypoints0", keypoints0), ("keypoints1", keypoints1)):
        check_keypoints(keypoints, f"distinct_support: {name}")
        if keypoints.ndim != 3:
            raise InputError(f"distinct_support: {name} must be (B, N, 2), got {tuple(keypoints.shape)}")
    for name, K in (("K0", K0), ("K1", K1)):
        check_intrinsics(K, f"distinct_support: {name}")
    batch = tuple(keypoints0.shape[:2])
    if (tuple(keypoints1.shape[:2]) != batch or tuple(distinct.shape) != batch
            or not tuple(K0.shape) == tuple(K1.shape) == (batch[0], 3, 3)):
        raise InputError(f"distinct_support: keypoints0 {tuple(keypoints0.shape)}, keypoints1 "
                         f"{tuple(keypoints1.shape)}, distinct {tuple(distinct.shape)}, K0 {tuple(K0.shape)} and K1 "
                         f"{tuple(K1.shape)} must be (B, N, 2), (B, N, 2), (B, N), (B, 3, 3), (B, 3, 3)")
    distinct = distinct.bool()
    count = distinct.sum(dim=-1)
    searched = count >= max(5, 0 if enough is None else enough)
    support = count.clone()
    if bool(searched.any()):
        rows = searched.nonzero()[:, 0]
        fit = relative_pose_from_pixels(keypoints0[rows], keypoints1[rows], K0[rows], K1[rows], "poselib",
                                        distinct[rows], threshold=threshold_px, max_iters=iterations,
                                        check_parallax=False)
        found = (fit.inliers.to(distinct.device) & distinct[rows]).sum(dim=-1)
        support[rows] = torch.where(fit.valid.to(distinct.device), found, torch.zeros_like(found))
    return support


def distinct_support_of_matches(matches: Sequence[Mapping[str, torch.Tensor]], K0: torch.Tensor, K1: torch.Tensor,
                                config: VerificationConfig = VerificationConfig()) -> Optional[torch.Tensor]:
    r""":func:`distinct_support` of the matching dicts of single pairs (each with ``keypoints0``, ``keypoints1``,
    ``ratio`` and ``mutual``, as :func:`kornia_fn.matching.matches_from_features` gives them), padded into one batch
    on the CPU; a pair with fewer distinctive matches than ``config.min_distinct_inliers`` is not searched.
    ``None`` where a dict lacks the side inputs (a learned matcher's matches): nothing to decide by.

    Shape:
        - matches: each :math:`(M_b, 2)` keypoints and :math:`(M_b,)` ratio and mutual
        - K0, K1: :math:`(B, 3, 3)`
        - Output: :math:`(B,)` int64

    Example:
        >>> K = torch.eye(3).expand(2, 3, 3)
        >>> pair = {"keypoints0": torch.rand(6, 2), "keypoints1": torch.rand(6, 2), "ratio": torch.full((6,), 0.5),
        ...         "mutual": torch.ones(6)}
        >>> distinct_support_of_matches([pair, pair], K, K).tolist()
        [6, 6]
        >>> distinct_support_of_matches([{"keypoints0": torch.rand(6, 2), "keypoints1": torch.rand(6, 2)}], K[:1], K[:1])
    """
    from torch.nn.utils.rnn import pad_sequence

    distinct = [distinct_matches(m) for m in matches]
    if not matches or any(d is None for d in distinct):
        return None
    kp0, kp1 = (pad_sequence([m[key].float().cpu() for m in matches], batch_first=True)
                for key in ("keypoints0", "keypoints1"))
    mask = pad_sequence([d.cpu() for d in distinct], batch_first=True, padding_value=False)
    return distinct_support(kp0, kp1, K0.float().cpu(), K1.float().cpu(), mask, enough=config.min_distinct_inliers)


def verification_scores(out: Mapping[str, torch.Tensor], batch_indexes: Optional[torch.Tensor] = None,
                        mask: Optional[torch.Tensor] = None,
                        distinct: Optional[torch.Tensor] = None) -> dict[str, torch.Tensor]:
    r"""Every score of :data:`VERIFICATION_SCORES` for each pair of one FNFilter output.

    Args:
        out: :class:`~kornia_fn.filter.FNFilter`'s output: ``weights``, ``inliers`` and ``valid``.
        batch_indexes: the pair of each match, for an output in the flat layout of a matching dict; ``None``
            for the batched layout :math:`(B, N)` or one pair :math:`(N,)`.
        mask: the batched layout only: ``True`` for the real matches of a padded batch (``None``: every entry).
        distinct: per match, as ``weights``: whether it passes the ratio test and the mutual check
            (:func:`distinct_matches`); with it the scores hold ``distinct_inliers``, which
            :attr:`VerificationConfig.min_distinct_inliers` bounds.

    Returns:
        ``{name: (B,) float64}`` with the ``num_matches`` of each pair added (and ``distinct_inliers``).

    Raises:
        InputKeyError: ``out`` lacks ``weights``, ``inliers`` or ``valid``.
        InputError: the per-match outputs and ``batch_indexes`` differ in length.

    Shape:
        - weights, inliers: :math:`(M,)` with ``batch_indexes`` :math:`(M,)`, else :math:`(B, N)` or :math:`(N,)`
        - mask: as weights, without ``batch_indexes``
        - valid: :math:`(B,)` or :math:`()`
        - Output values: :math:`(B,)` (:math:`(1,)` for one pair)

    Example:
        >>> out = {"weights": torch.tensor([0.9, 0.8, 0.1, 0.5]), "inliers": torch.tensor([True, True, True, False]),
        ...        "valid": torch.tensor([True, True])}
        >>> scores = verification_scores(out, torch.tensor([0, 0, 1, 1]))
        >>> [round(v, 2) for v in scores["inlier_weight"].tolist()], scores["inliers"].tolist()
        ([1.7, 0.1], [2.0, 1.0])
    """
    missing = [key for key in ("weights", "inliers", "valid") if key not in out]
    if missing:
        raise InputKeyError(f"verification_scores: the FNFilter output has no {missing} (keys: {sorted(out)})")
    weights, inliers, valid = out["weights"], out["inliers"].bool(), out["valid"].reshape(-1)
    num_pairs = valid.shape[0]
    if batch_indexes is not None:
        batch_indexes = batch_indexes.long().to(weights.device)
        if batch_indexes.shape != weights.shape or weights.shape != inliers.shape:
            raise InputError(f"verification_scores: weights {tuple(weights.shape)}, inliers {tuple(inliers.shape)} "
                             f"and batch_indexes {tuple(batch_indexes.shape)} must be the same (M,)")
    if mask is not None:
        mask = mask.bool().to(weights.device)
        if batch_indexes is not None or mask.shape != weights.shape:
            raise InputError(f"verification_scores: a mask {tuple(mask.shape)} is for the batched layout, the shape "
                             f"of weights {tuple(weights.shape)}, without batch_indexes")
        weights, inliers = torch.where(mask, weights, torch.zeros_like(weights)), inliers & mask
    if batch_indexes is None and weights.ndim == 1:
        weights, inliers = weights[None], inliers[None]
        mask = None if mask is None else mask[None]
    count = _per_pair_sum(inliers, batch_indexes, num_pairs)
    matches = _per_pair_sum(torch.ones_like(weights) if mask is None else mask.to(weights.dtype), batch_indexes,
                            num_pairs)
    scores = {
        "inlier_weight": _per_pair_sum(torch.where(inliers, weights, torch.zeros_like(weights)), batch_indexes,
                                       num_pairs),
        "inliers": count,
        "inlier_ratio": count / matches.clamp_min(1),
        "num_matches": matches,
    }
    if distinct is not None:
        distinct = distinct.bool().to(weights.device).reshape(inliers.shape)
        scores["distinct_inliers"] = _per_pair_sum(inliers & distinct, batch_indexes, num_pairs)
    return scores


def verify_pairs(out: Mapping[str, torch.Tensor], config: VerificationConfig = VerificationConfig(),
                 batch_indexes: Optional[torch.Tensor] = None,
                 distinct: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The verification decision of each pair of one FNFilter output, and the score that decides it.

    A pair is verified when FNFilter's fit is ``valid``, its ``config.score`` is at least its threshold
    (:func:`score_thresholds`: ``config.min_score``, lower for a pair of fewer matches than
    ``config.reference_matches``) and it has at least ``config.min_inliers`` robust inliers (and, with ``distinct``,
    ``config.min_distinct_inliers`` distinctive ones).

    Args:
        out: :class:`~kornia_fn.filter.FNFilter`'s output.
        config: the rule.
        batch_indexes: the pair of each match for the flat layout (see :func:`verification_scores`).
        distinct: per match, whether it passes the ratio test and the mutual check (:func:`distinct_matches` of
            FNFilter's input); ``None``: no ``min_distinct_inliers`` bound.

    Returns:
        ``verified`` :math:`(B,)` bool and ``score`` :math:`(B,)` float64.

    Shape:
        - Output: :math:`(B,)`, :math:`(B,)`

    Example:
        >>> out = {"weights": torch.full((2, 200), 0.5), "inliers": torch.arange(200).expand(2, 200) < 90,
        ...        "valid": torch.tensor([True, False])}
        >>> verified, score = verify_pairs(out)
        >>> verified.tolist(), score.tolist()
        ([True, False], [45.0, 45.0])
    """
    return decide(verification_scores(out, batch_indexes, distinct=distinct), out["valid"], config)


def score_thresholds(num_matches: torch.Tensor, config: VerificationConfig = VerificationConfig()) -> torch.Tensor:
    r"""Each pair's threshold on ``config.score``: ``min_score`` for ``reference_matches`` matches or more, and
    :math:`\text{min\_score} \sqrt{N / \text{reference\_matches}}` for a pair of :math:`N` fewer (the
    ``inlier_ratio`` score, already per match, and ``reference_matches=None`` keep ``min_score``).

    Shape:
        - num_matches: :math:`(B,)`
        - Output: :math:`(B,)` float64

    Example:
        >>> score_thresholds(torch.tensor([2000.0, 500.0, 8000.0])).tolist()
        [40.0, 20.0, 40.0]
    """
    num_matches = num_matches.to(torch.float64)
    if config.reference_matches is None or config.score == "inlier_ratio":
        return torch.full_like(num_matches, config.min_score)
    reference = float(config.reference_matches)
    return config.min_score * (num_matches.clamp(0.0, reference) / reference).sqrt()


def decide(scores: Mapping[str, torch.Tensor], valid: torch.Tensor,
           config: VerificationConfig = VerificationConfig()) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The rule of :func:`verify_pairs` on scores already computed (:func:`verification_scores`).

    Raises:
        InputKeyError: ``scores`` lacks ``config.score``, ``inliers`` or ``num_matches``.

    Shape:
        - scores values, valid: :math:`(B,)`
        - Output: :math:`(B,)`, :math:`(B,)`

    Example:
        >>> scores = {"inlier_weight": torch.tensor([52.0, 30.0, 30.0]), "inliers": torch.tensor([60.0, 60.0, 60.0]),
        ...           "num_matches": torch.tensor([2000.0, 2000.0, 500.0])}
        >>> decide(scores, torch.tensor([True, True, True]))[0].tolist()
        [True, False, True]
    """
    missing = [key for key in (config.score, "inliers", "num_matches") if key not in scores]
    if missing:
        raise InputKeyError(f"decide: the scores have no {missing} (keys: {sorted(scores)}); compute them with "
                            "verification_scores")
    valid = valid.reshape(-1).to(scores["inliers"].device)
    score = scores[config.score]
    threshold = score_thresholds(scores["num_matches"], config).to(score.device)
    verified = valid & (score >= threshold) & (scores["inliers"] >= config.min_inliers)
    if "distinct_inliers" in scores:
        verified = verified & (scores["distinct_inliers"] >= config.min_distinct_inliers)
    return verified, score


def panoramic_pairs(scores: Mapping[str, torch.Tensor], out: Mapping[str, torch.Tensor],
                    config: VerificationConfig = VerificationConfig()) -> torch.Tensor:
    r"""The pairs without parallax whose matches :func:`decide`'s rule would verify: COLMAP's PANORAMIC pairs.

    FNFilter gives a pair whose inliers a rotation alone explains ``no_parallax`` (no pose: its ``t`` is
    undetermined) and, as its ``inliers``, the matches within the threshold of that rotation; a pair is panoramic
    when ``no_parallax`` and its ``scores`` (of those inliers) pass the rule. All False for an output without
    ``no_parallax`` (the fundamental mode).

    Shape:
        - scores values, ``out["no_parallax"]``: :math:`(B,)`
        - Output: :math:`(B,)` bool

    Example:
        >>> scores = {"inlier_weight": torch.tensor([900.0, 900.0]), "inliers": torch.tensor([1000.0, 1000.0]),
        ...           "num_matches": torch.tensor([2000.0, 2000.0])}
        >>> panoramic_pairs(scores, {"no_parallax": torch.tensor([True, False])}).tolist()
        [True, False]
    """
    no_parallax = out.get("no_parallax")
    if no_parallax is None:
        return torch.zeros_like(scores["inliers"], dtype=torch.bool)
    no_parallax = no_parallax.reshape(-1).bool().to(scores["inliers"].device)
    return no_parallax & decide(scores, no_parallax, config)[0]
