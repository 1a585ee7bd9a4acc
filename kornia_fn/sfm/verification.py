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

The default score and threshold (:data:`DEFAULT_SCORE`, :data:`DEFAULT_MIN_SCORE`) were chosen on validation data
only (synthetic related and unrelated pairs, Strecha's fountain): ``benchmarks/verification.py`` prints the
numbers and docs/sfm.md states them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional

import torch

from kornia_fn.errors import InputError, InputKeyError

__all__ = ["DEFAULT_MIN_SCORE", "DEFAULT_SCORE", "VERIFICATION_SCORES", "VerificationConfig", "decide", "verification_scores",
           "verify_pairs"]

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
#: PoseLib then its refinement) 30-45 tie, and 40 stays; for SIFT 2000 matches per pair (docs/sfm.md).
DEFAULT_MIN_SCORE = 40.0


@dataclass(frozen=True)
class VerificationConfig:
    """The verification rule: a pair is verified when FNFilter's fit is ``valid`` and ``score >= min_score``.

    Attributes:
        score: one of :data:`VERIFICATION_SCORES`.
        min_score: the threshold (an inlier count, a sum of weights, or a ratio in [0, 1], by ``score``).
        min_inliers: a verified pair also needs this many robust inliers (COLMAP's own ``min_num_inliers``:
            fewer cannot make a two-view geometry COLMAP uses).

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

    def __post_init__(self) -> None:
        if self.score not in VERIFICATION_SCORES:
            raise InputError(f"VerificationConfig: unknown score {self.score!r}; choose from "
                             f"{list(VERIFICATION_SCORES)}")
        if not self.min_score >= 0:
            raise InputError(f"VerificationConfig: min_score must be >= 0, got {self.min_score}")
        if self.min_inliers < 0:
            raise InputError(f"VerificationConfig: min_inliers must be >= 0, got {self.min_inliers}")


def _per_pair_sum(values: torch.Tensor, batch_indexes: Optional[torch.Tensor], num_pairs: int) -> torch.Tensor:
    values = values.to(torch.float64)
    if batch_indexes is None:
        return values.sum(dim=-1)
    return torch.zeros(num_pairs, dtype=torch.float64, device=values.device).index_add_(0, batch_indexes, values)


def verification_scores(out: Mapping[str, torch.Tensor],
                        batch_indexes: Optional[torch.Tensor] = None) -> dict[str, torch.Tensor]:
    r"""Every score of :data:`VERIFICATION_SCORES` for each pair of one FNFilter output.

    Args:
        out: :class:`~kornia_fn.filter.FNFilter`'s output: ``weights``, ``inliers`` and ``valid``.
        batch_indexes: the pair of each match, for an output in the flat layout of a matching dict; ``None``
            for the batched layout :math:`(B, N)` or one pair :math:`(N,)`.

    Returns:
        ``{name: (B,) float64}`` with the ``num_matches`` of each pair added.

    Raises:
        InputKeyError: ``out`` lacks ``weights``, ``inliers`` or ``valid``.
        InputError: the per-match outputs and ``batch_indexes`` differ in length.

    Shape:
        - weights, inliers: :math:`(M,)` with ``batch_indexes`` :math:`(M,)`, else :math:`(B, N)` or :math:`(N,)`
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
    elif weights.ndim == 1:
        weights, inliers = weights[None], inliers[None]
    count = _per_pair_sum(inliers, batch_indexes, num_pairs)
    matches = _per_pair_sum(torch.ones_like(weights), batch_indexes, num_pairs)
    return {
        "inlier_weight": _per_pair_sum(torch.where(inliers, weights, torch.zeros_like(weights)), batch_indexes,
                                       num_pairs),
        "inliers": count,
        "inlier_ratio": count / matches.clamp_min(1),
        "num_matches": matches,
    }


def verify_pairs(out: Mapping[str, torch.Tensor], config: VerificationConfig = VerificationConfig(),
                 batch_indexes: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The verification decision of each pair of one FNFilter output, and the score that decides it.

    A pair is verified when FNFilter's fit is ``valid``, its ``config.score`` is at least ``config.min_score``
    and it has at least ``config.min_inliers`` robust inliers.

    Args:
        out: :class:`~kornia_fn.filter.FNFilter`'s output.
        config: the rule.
        batch_indexes: the pair of each match for the flat layout (see :func:`verification_scores`).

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
    return decide(verification_scores(out, batch_indexes), out["valid"], config)


def decide(scores: Mapping[str, torch.Tensor], valid: torch.Tensor,
           config: VerificationConfig = VerificationConfig()) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The rule of :func:`verify_pairs` on scores already computed (:func:`verification_scores`).

    Shape:
        - scores values, valid: :math:`(B,)`
        - Output: :math:`(B,)`, :math:`(B,)`

    Example:
        >>> scores = {"inlier_weight": torch.tensor([52.0, 30.0]), "inliers": torch.tensor([60.0, 60.0])}
        >>> decide(scores, torch.tensor([True, True]))[0].tolist()
        [True, False]
    """
    valid = valid.reshape(-1).to(scores["inliers"].device)
    score = scores[config.score]
    return valid & (score >= config.min_score) & (scores["inliers"] >= config.min_inliers), score
