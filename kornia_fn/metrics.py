r"""Evaluation metrics of FN-Net: pose errors, OANet's mAP, SuperGlue's AUC and inlier classification scores.

This is the one metrics implementation of the project: training logs, evaluation and benchmarks all call it.

Conventions (OANet's evaluation protocol, which the FN-Net paper's numbers follow):

- Poses are relative motions :math:`X_1 = R X_0 + t` from image 0 to image 1, as in :mod:`kornia_fn.geometry`.
- Angles are in **degrees**. The rotation error is the angle of :math:`R_{gt}^\top R`; the translation error is the
  sign-free angle between the translation directions, :math:`\arccos(|\langle t, t_{gt}\rangle| / (\|t\|
  \|t_{gt}\|))`, in :math:`[0, 90]`; the pose error is the larger of the two.
- A **failure** (no pose, a zero translation, or a NaN / inf anywhere in ``R`` or ``t``) gets the error
  :data:`FAILURE_ERROR` = 180 degrees, so it counts as a miss at every threshold and never enters an AUC.
- Every summary (accuracy, mAP, AUC, precision, recall, F-score) is a **fraction in [0, 1]**, not a percentage:
  multiply by 100 to compare with the paper's tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Optional, Union

import torch
from kornia.geometry.epipolar import left_to_right_epipolar_distance, right_to_left_epipolar_distance
from kornia.metrics import angle_error_mat, angle_error_vec, auc_from_errors

from .geometry import LABEL_THRESHOLD, essential_from_pose, inlier_labels, pose_from_essential, unit_frobenius
from .errors import InputError, InputTypeError

__all__ = [
    "FAILURE_ERROR",
    "MIN_POSE_POINTS",
    "classification_metrics",
    "classification_metrics_per_pair",
    "epipolar_line_distance",
    "evaluate_poses",
    "fundamental_error",
    "oanet_map",
    "pose_accuracy",
    "pose_auc",
    "pose_error",
    "pose_errors_from_essential",
    "sampson_correction",
    "rotation_angle",
    "rotation_error",
    "summarize_classification",
    "translation_error",
]

#: The error, in degrees, of a pair whose pose could not be recovered (or is not finite): a miss at every threshold.
FAILURE_ERROR = 180.0

#: :func:`pose_errors_from_essential` counts a pair with fewer correspondences than this in its cheirality set as a
#: failure, as OANet does (it needs five points for ``cv2.recoverPose``).
MIN_POSE_POINTS = 5

#: OANet's mAP averages accuracies at thresholds spaced this many degrees apart.
MAP_STEP = 5


def _finite_rows(x: torch.Tensor) -> torch.Tensor:
    """``(B,)`` True where every entry of ``x[b]`` is finite."""
    return torch.isfinite(x.reshape(x.shape[0], -1)).all(dim=1)


def _check_batched(x: Any, name: str, shapes: tuple[tuple[int, ...], ...], owner: str,
                   batch: Optional[int] = None) -> None:
    """``x`` a tensor of shape ``(B,) + shape`` for one of ``shapes`` (with ``batch`` pairs when given)."""
    if not isinstance(x, torch.Tensor):
        raise InputTypeError(f"{owner}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[1:]) not in shapes or (batch is not None and x.shape[0] != batch):
        wanted = " or ".join(str(("B",) + shape).replace("'", "") for shape in shapes)
        raise InputError(f"{owner}: {name} must have shape {wanted}{'' if batch is None else f' with B = {batch}'}, "
                         f"got {tuple(x.shape)}" + ("; for one pair add a batch dimension (x[None])"
                                                    if tuple(x.shape) in shapes else ""))


def rotation_error(R: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    r"""Angle in degrees of the rotation :math:`R_{gt}^\top R`, by :func:`kornia.metrics.angle_error_mat`.

    A rotation with a NaN or inf entry gets :data:`FAILURE_ERROR` (180 degrees).

    Args:
        R: estimated rotations.
        R_gt: ground-truth rotations.

    Returns:
        The rotation error of every pair, in :math:`[0, 180]` degrees.

    Shape:
        - R, R_gt: :math:`(B, 3, 3)`
        - Output: :math:`(B,)`

    Example:
        >>> c, s = 0.5 ** 0.5, 0.5 ** 0.5  # 45 degrees about z
        >>> R = torch.tensor([[[c, -s, 0.], [s, c, 0.], [0., 0., 1.]]])
        >>> rotation_error(R, torch.eye(3)[None]).round()
        tensor([45.])
    """
    _check_batched(R, "R", ((3, 3),), "rotation_error")
    _check_batched(R_gt, "R_gt", ((3, 3),), "rotation_error", R.shape[0])
    err = angle_error_mat(R_gt.to(R.dtype), R)
    ok = _finite_rows(R) & _finite_rows(R_gt) & torch.isfinite(err)
    return torch.where(ok, err, torch.full_like(err, FAILURE_ERROR))


def rotation_angle(R: torch.Tensor) -> torch.Tensor:
    r"""Angle in degrees of every rotation, :func:`rotation_error` against the identity.

    Args:
        R: rotations.

    Returns:
        The angle of every rotation, in :math:`[0, 180]` degrees (:data:`FAILURE_ERROR` for a non-finite one).

    Shape:
        - R: :math:`(B, 3, 3)`
        - Output: :math:`(B,)`

    Example:
        >>> c, s = 0.5 ** 0.5, 0.5 ** 0.5  # 45 degrees about z
        >>> rotation_angle(torch.tensor([[[c, -s, 0.], [s, c, 0.], [0., 0., 1.]]])).round()
        tensor([45.])
    """
    return rotation_error(R, torch.eye(3, dtype=R.dtype, device=R.device).expand_as(R))


def translation_error(t: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    r"""Sign-free angle in degrees between translation directions, :math:`\arccos(|\hat t \cdot \hat t_{gt}|)`.

    An essential matrix fixes the translation only up to sign and scale, so ``t`` and ``-t`` score the same and the
    result lies in :math:`[0, 90]`. It is computed as :func:`kornia.metrics.angle_error_vec` folded by
    :math:`\min(e, 180 - e)`, an ``atan2`` form that equals the arccos formula but keeps small angles accurate and
    needs no clamp. A zero-length translation or one with a NaN / inf entry is a failure and gets
    :data:`FAILURE_ERROR` (180 degrees), so it is a miss at every threshold.

    Args:
        t: estimated translations (any length).
        t_gt: ground-truth translations (any length).

    Returns:
        The translation error of every pair, in :math:`[0, 90]` degrees, or 180 for a failure.

    Shape:
        - t, t_gt: :math:`(B, 3)` or :math:`(B, 3, 1)`
        - Output: :math:`(B,)`

    Example:
        >>> t_gt = torch.tensor([[1., 0., 0.], [1., 0., 0.], [1., 0., 0.]])
        >>> translation_error(torch.tensor([[-2., 0., 0.], [0., 1., 0.], [0., 0., 0.]]), t_gt)
        tensor([  0.,  90., 180.])
    """
    _check_batched(t, "t", ((3,), (3, 1)), "translation_error")
    _check_batched(t_gt, "t_gt", ((3,), (3, 1)), "translation_error", t.shape[0])
    t = t.reshape(t.shape[0], 3)
    t_gt = t_gt.reshape(t_gt.shape[0], 3).to(t.dtype)
    err = angle_error_vec(t, t_gt)
    err = torch.minimum(err, 180.0 - err)
    ok = _finite_rows(t) & _finite_rows(t_gt) & torch.isfinite(err)
    return torch.where(ok, err, torch.full_like(err, FAILURE_ERROR))


def pose_error(R: torch.Tensor, t: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    r"""Pose error in degrees: the larger of :func:`rotation_error` and :func:`translation_error`.

    A failure in either part (NaN / inf, zero translation) gives :data:`FAILURE_ERROR` (180 degrees).

    Args:
        R: estimated rotations.
        t: estimated translations.
        R_gt: ground-truth rotations.
        t_gt: ground-truth translations.

    Returns:
        The pose error of every pair, in degrees.

    Shape:
        - R, R_gt: :math:`(B, 3, 3)`
        - t, t_gt: :math:`(B, 3)` or :math:`(B, 3, 1)`
        - Output: :math:`(B,)`

    Example:
        >>> R = torch.eye(3)[None]
        >>> pose_error(R, torch.tensor([[0., 1., 0.]]), R, torch.tensor([[1., 0., 0.]]))
        tensor([90.])
    """
    return torch.maximum(rotation_error(R, R_gt), translation_error(t, t_gt).to(R.dtype))


def _key(thr: float) -> str:
    """``5`` and ``5.0`` both print as ``"5"``; ``7.5`` as ``"7.5"``."""
    return str(int(thr)) if float(thr).is_integer() else str(thr)


def _clean_errors(errors: torch.Tensor) -> torch.Tensor:
    """Flattened float errors with NaN replaced by :data:`FAILURE_ERROR`."""
    errors = torch.as_tensor(errors).flatten()
    if not errors.is_floating_point():
        errors = errors.to(torch.get_default_dtype())
    if bool((errors < 0).any()):
        raise InputError(f"pose errors are angles in degrees, never negative; got {int((errors < 0).sum())} "
                         f"negative, e.g. {float(errors[errors < 0][0]):g}")
    return torch.where(torch.isnan(errors), torch.full_like(errors, FAILURE_ERROR), errors)


def pose_accuracy(
    errors: torch.Tensor, thresholds: Sequence[float] = (5, 10, 15, 20)
) -> dict[Union[int, float], float]:
    r"""Share of pairs whose pose error is strictly below each threshold (OANet's per-threshold "mAP").

    A NaN error counts as a miss.

    Args:
        errors: pose errors in degrees, e.g. from :func:`pose_error`.
        thresholds: thresholds in degrees.

    Returns:
        ``{threshold: fraction in [0, 1]}``, keyed by the thresholds as given.

    Shape:
        - errors: :math:`(B,)`

    Example:
        >>> pose_accuracy(torch.tensor([1., 7., 12., 18., 30.]), thresholds=(5, 10))
        {5: 0.2, 10: 0.4}
    """
    errors = _clean_errors(errors)
    n = max(errors.numel(), 1)
    return {thr: float((errors < thr).sum().item()) / n for thr in thresholds}


def oanet_map(errors: torch.Tensor, thresholds: Sequence[int] = (5, 10, 20)) -> dict[str, float]:
    r"""OANet's "mAP@k": the mean of the accuracies at 5, 10, ..., k degrees (step 5).

    ``mAP@5 = acc@5``, ``mAP@10 = mean(acc@5, acc@10)``, ``mAP@20 = mean(acc@5, acc@10, acc@15, acc@20)``, where
    ``acc@x`` is the share of pairs with pose error strictly below ``x`` (:func:`pose_accuracy`). This is the number
    the FN-Net and OANet papers report as mAP; it is not an AUC (see :func:`pose_auc`).

    Args:
        errors: pose errors in degrees.
        thresholds: the ``k`` to report, each a positive multiple of 5.

    Returns:
        ``{"mAP@k": fraction in [0, 1]}``.

    Shape:
        - errors: :math:`(B,)`

    Example:
        >>> oanet_map(torch.tensor([1., 7., 12., 18., 30.]))
        {'mAP@5': 0.2, 'mAP@10': 0.3, 'mAP@20': 0.5}
    """
    for k in thresholds:
        if k <= 0 or k % MAP_STEP != 0:
            raise ValueError(f"oanet_map thresholds must be positive multiples of {MAP_STEP}, got {k}")
    errors = _clean_errors(errors)
    n = max(errors.numel(), 1)
    out = {}
    for k in thresholds:
        steps = range(MAP_STEP, int(k) + 1, MAP_STEP)
        # Counted first and divided once, so that e.g. mean(0.2, 0.4) prints as 0.3.
        hits = sum(int((errors < x).sum().item()) for x in steps)
        out[f"mAP@{int(k)}"] = hits / (n * len(steps))
    return out


def pose_auc(errors: torch.Tensor, thresholds: Sequence[float] = (5, 10, 20)) -> dict[str, float]:
    r"""SuperGlue's pose AUC: area under the cumulative error curve up to each threshold, divided by it.

    Computed by :func:`kornia.metrics.auc_from_errors`, whose definition is SuperGlue's ``pose_auc`` line for line
    (errors sorted, recall ``i / n`` joined to ``(0, 0)`` by the trapezoid rule, held flat to the threshold, area
    divided by the threshold); Kornia returns percent, this returns the fraction. A NaN error is a failure
    (:data:`FAILURE_ERROR`) instead of making every AUC NaN. An empty input gives 0.

    Args:
        errors: pose errors in degrees.
        thresholds: thresholds in degrees.

    Returns:
        ``{"AUC@thr": fraction in [0, 1]}``.

    Shape:
        - errors: :math:`(B,)`

    Example:
        >>> pose_auc(torch.tensor([1., 3., 6.]), thresholds=(5,))
        {'AUC@5': 0.5}
    """
    errors = _clean_errors(errors)
    if errors.numel() == 0:
        return {f"AUC@{_key(thr)}": 0.0 for thr in thresholds}
    aucs = auc_from_errors(errors.clamp_min(0), [float(thr) for thr in thresholds])
    return {f"AUC@{_key(thr)}": aucs[float(thr)] / 100.0 for thr in thresholds}


def evaluate_poses(
    errors: torch.Tensor,
    accuracy_thresholds: Sequence[float] = (5, 10, 15, 20),
    map_thresholds: Sequence[int] = (5, 10, 20),
    auc_thresholds: Sequence[float] = (5, 10, 20),
) -> dict[str, float]:
    r"""Every pose summary in one flat dict of floats: the dict training logs and evaluation prints.

    Keys: ``"mAP@k"`` (:func:`oanet_map`), ``"AUC@k"`` (:func:`pose_auc`), ``"acc@k"`` (:func:`pose_accuracy`),
    ``"median_error"`` (degrees; failures count as 180) and ``"failure_rate"`` (share of pairs with error
    >= :data:`FAILURE_ERROR` or NaN). All but the median are fractions in [0, 1].

    Args:
        errors: per-pair pose errors in degrees (:func:`pose_error`, :func:`pose_errors_from_essential`).
        accuracy_thresholds: thresholds of the ``acc@`` entries.
        map_thresholds: ``k`` of the ``mAP@`` entries (multiples of 5).
        auc_thresholds: thresholds of the ``AUC@`` entries.

    Returns:
        A flat ``dict[str, float]``.

    Shape:
        - errors: :math:`(B,)`

    Example:
        >>> res = evaluate_poses(torch.tensor([1., 7., 12., 18., 30.]))
        >>> res["mAP@5"], res["mAP@20"], res["acc@10"]
        (0.2, 0.5, 0.4)
    """
    errors = _clean_errors(errors)
    out: dict[str, float] = {}
    out.update(oanet_map(errors, map_thresholds))
    out.update(pose_auc(errors, auc_thresholds))
    out.update({f"acc@{_key(thr)}": v for thr, v in pose_accuracy(errors, accuracy_thresholds).items()})
    n = errors.numel()
    out["median_error"] = float(errors.median().item()) if n else FAILURE_ERROR
    out["failure_rate"] = float((errors >= FAILURE_ERROR).sum().item()) / max(n, 1)
    return out


def _flat(x: torch.Tensor) -> torch.Tensor:
    """``(B, N, 1)`` to ``(B, N)``; ``(B, N)`` unchanged."""
    return x[..., 0] if x.dim() == 3 else x


def classification_metrics_per_pair(
    logits: torch.Tensor,
    ys: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    label_threshold: float = LABEL_THRESHOLD,
    logit_threshold: float = 0.0,
) -> dict[str, torch.Tensor]:
    r"""Inlier precision, recall and F-score of every pair (OANet's convention).

    A correspondence is predicted an inlier when ``logit > logit_threshold`` and is a ground-truth inlier when its
    symmetric epipolar distance ``ys < label_threshold``. Correspondences with ``mask == False`` (padding) are
    ignored. Per pair: ``precision = TP / max(TP + FP, 1)``, ``recall = TP / max(TP + FN, 1)``,
    ``f_score = 2 P R / (P + R)`` (0 when ``P + R = 0``). So a pair with **no predicted inliers has precision 0** and
    a pair with **no ground-truth inliers has recall 0** (OANet's own code gives NaN there).

    Args:
        logits: predicted inlier logits.
        ys: ground-truth symmetric epipolar distances (OANet's ``ys``), or any score where small means inlier.
        mask: ``True`` for the correspondences that exist; ``None`` means all.
        label_threshold: ground-truth inlier rule ``ys < label_threshold``.
        logit_threshold: prediction rule ``logits > logit_threshold``.

    Returns:
        ``{"precision", "recall", "f_score", "tp", "num_pred", "num_gt"}``, each a ``(B,)`` tensor (float for the
        rates, int64 for the counts).

    Shape:
        - logits, ys, mask: :math:`(B, N)` or :math:`(B, N, 1)`
        - Output values: :math:`(B,)`

    Example:
        >>> logits = torch.tensor([[1., 1., -1., -1.]])
        >>> ys = torch.tensor([[0., 1., 0., 1.]])
        >>> m = classification_metrics_per_pair(logits, ys)
        >>> m["precision"], m["recall"]
        (tensor([0.5000]), tensor([0.5000]))
    """
    logits, ys = _flat(logits), _flat(ys)
    valid = torch.ones_like(logits, dtype=torch.bool) if mask is None else _flat(mask).to(torch.bool)
    pred = (logits > logit_threshold) & valid
    gt = inlier_labels(ys, label_threshold) & valid
    tp = (pred & gt).sum(dim=1)
    num_pred = pred.sum(dim=1)
    num_gt = gt.sum(dim=1)
    dtype = logits.dtype if logits.is_floating_point() else torch.get_default_dtype()
    precision = tp.to(dtype) / num_pred.clamp_min(1).to(dtype)
    recall = tp.to(dtype) / num_gt.clamp_min(1).to(dtype)
    denom = precision + recall
    f_score = torch.where(denom > 0, 2 * precision * recall / denom.clamp_min(torch.finfo(dtype).tiny), 0 * denom)
    return {
        "precision": precision,
        "recall": recall,
        "f_score": f_score,
        "tp": tp,
        "num_pred": num_pred,
        "num_gt": num_gt,
    }


def classification_metrics(
    logits: torch.Tensor,
    ys: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    label_threshold: float = LABEL_THRESHOLD,
    logit_threshold: float = 0.0,
) -> dict[str, torch.Tensor]:
    r"""Inlier precision, recall and F-score, computed per pair and then averaged over pairs (not pooled).

    ``precision`` and ``recall`` are the means over pairs of :func:`classification_metrics_per_pair` (see it for the
    rules and edge cases). Two F-scores are returned:

    - ``"f_score"``: the harmonic mean of the averaged precision and recall, :math:`2 \bar P \bar R / (\bar P +
      \bar R)`. This is what OANet's test script prints and what the FN-Net paper's table reports (its
      54.55 / 86.67 / 66.96 for OANet satisfy exactly this relation).
    - ``"f_score_per_pair"``: the mean over pairs of each pair's F-score.

    Args:
        logits: predicted inlier logits.
        ys: ground-truth symmetric epipolar distances.
        mask: ``True`` for the correspondences that exist; ``None`` means all.
        label_threshold: ground-truth inlier rule ``ys < label_threshold``.
        logit_threshold: prediction rule ``logits > logit_threshold``.

    Returns:
        ``{"precision", "recall", "f_score", "f_score_per_pair"}``, 0-d tensors with values in [0, 1].

    Shape:
        - logits, ys, mask: :math:`(B, N)` or :math:`(B, N, 1)`

    Example:
        >>> logits = torch.tensor([[1., 1., -1., -1.], [1., -1., -1., -1.]])
        >>> ys = torch.tensor([[0., 1., 0., 1.], [0., 1., 1., 1.]])
        >>> m = classification_metrics(logits, ys)
        >>> m["precision"], m["recall"]
        (tensor(0.7500), tensor(0.7500))
    """
    return summarize_classification(classification_metrics_per_pair(logits, ys, mask, label_threshold, logit_threshold))


def summarize_classification(per_pair: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    r"""Averages per-pair ``precision``, ``recall`` and ``f_score`` (e.g. concatenated over batches) as
    :func:`classification_metrics` does.

    Example:
        >>> m = summarize_classification({"precision": torch.tensor([1.0, 0.5]), "recall": torch.tensor([0.5, 0.5]),
        ...                               "f_score": torch.tensor([2 / 3, 0.5])})
        >>> round(float(m["f_score"]), 4)
        0.6
    """
    precision = per_pair["precision"].mean()
    recall = per_pair["recall"].mean()
    denom = precision + recall
    f_score = torch.where(denom > 0, 2 * precision * recall / denom.clamp_min(torch.finfo(denom.dtype).tiny), 0 * denom)
    return {
        "precision": precision,
        "recall": recall,
        "f_score": f_score,
        "f_score_per_pair": per_pair["f_score"].mean(),
    }


def _top_fraction_mask(scores: torch.Tensor, valid: torch.Tensor, top_fraction: float) -> torch.Tensor:
    """``(B, N)`` mask of the ``max(1, floor(top_fraction * n_valid))`` best-scoring valid correspondences per pair."""
    n_valid = valid.sum(dim=1)
    k = torch.clamp((n_valid.to(torch.float64) * top_fraction).floor().to(torch.int64), min=1)
    low = torch.full_like(scores, -torch.inf)
    s = torch.where(valid, torch.nan_to_num(scores, nan=-torch.inf), low)
    order = torch.argsort(s, dim=1, descending=True, stable=True)
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(order.shape[1], device=order.device).expand_as(order))
    return (rank < k[:, None]) & valid


def pose_errors_from_essential(
    E: torch.Tensor,
    x0: torch.Tensor,
    x1: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    top_fraction: Optional[float] = None,
    scores: Optional[torch.Tensor] = None,
    min_points: int = MIN_POSE_POINTS,
) -> torch.Tensor:
    r"""Pose error in degrees of every pair, with the pose recovered from an essential matrix ("without RANSAC").

    The pose is the decomposition of ``E`` that puts most of the chosen correspondences in front of both cameras,
    by :func:`kornia_fn.geometry.pose_from_essential` (in float64). The chosen correspondences are the valid ones
    (``mask``), or, with ``top_fraction``, only the ``max(1, floor(top_fraction * n_valid))`` valid ones with the
    highest ``scores`` (OANet used the top 10 %: ``top_fraction=0.1`` with the logits as scores). A pair is a
    failure and gets :data:`FAILURE_ERROR` (180 degrees) when ``E`` has a NaN / inf entry or is all zero, or when
    fewer than ``min_points`` correspondences are chosen (OANet's rule, five).

    Args:
        E: essential matrices, :math:`x_1^\top E x_0 = 0`, any scale.
        x0: points of the first image, normalized coordinates.
        x1: points of the second image, normalized coordinates.
        R_gt: ground-truth rotations, :math:`X_1 = R X_0 + t`.
        t_gt: ground-truth translations.
        mask: ``True`` for the correspondences that exist; ``None`` means all.
        top_fraction: if given, the share in ``(0, 1]`` of the valid correspondences, by ``scores``, used for the
            cheirality check.
        scores: per-correspondence scores (e.g. logits); required with ``top_fraction``.
        min_points: a pair with fewer chosen correspondences is a failure.

    Returns:
        The pose error of every pair, in degrees, in the dtype of ``E`` (at least float32).

    Shape:
        - E, R_gt: :math:`(B, 3, 3)`
        - x0, x1: :math:`(B, N, 2)`
        - t_gt: :math:`(B, 3)` or :math:`(B, 3, 1)`
        - mask, scores: :math:`(B, N)`
        - Output: :math:`(B,)`

    Example:
        >>> R, t = torch.eye(3)[None], torch.tensor([[1., 0., 0.]])
        >>> X0 = torch.cat([torch.rand(1, 20, 2) - 0.5, torch.ones(1, 20, 1) * 4], dim=-1)
        >>> X1 = X0 + t[:, None]
        >>> x0, x1 = X0[..., :2] / X0[..., 2:], X1[..., :2] / X1[..., 2:]
        >>> err = pose_errors_from_essential(essential_from_pose(R, t), x0, x1, R, t)
        >>> bool(err[0] < 1e-3)
        True
    """
    B = E.shape[0]
    out_dtype = E.dtype if E.dtype in (torch.float32, torch.float64) else torch.float32
    E64 = E.to(torch.float64)
    valid = torch.ones(x0.shape[:2], dtype=torch.bool, device=x0.device) if mask is None else mask.to(torch.bool)
    valid = valid & torch.isfinite(x0).all(dim=-1) & torch.isfinite(x1).all(dim=-1)
    if top_fraction is not None:
        if scores is None:
            raise ValueError("pose_errors_from_essential: top_fraction needs scores")
        if not 0 < top_fraction <= 1:
            raise ValueError(f"top_fraction must be in (0, 1], got {top_fraction}")
        chosen = _top_fraction_mask(_flat(scores), valid, top_fraction)
    else:
        chosen = valid
    ok = _finite_rows(E64) & (E64.flatten(1).abs().amax(dim=1) > 0) & (chosen.sum(dim=1) >= min_points)
    # Failed pairs get a harmless stand-in E (so the SVD cannot fail) and are overwritten below.
    stand_in = essential_from_pose(
        torch.eye(3, dtype=torch.float64, device=E.device).expand(B, 3, 3),
        torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64, device=E.device).expand(B, 3),
    )
    E_safe = torch.where(ok[:, None, None], torch.nan_to_num(E64), stand_in)
    E_safe = unit_frobenius(E_safe)
    p0 = torch.where(valid[..., None], x0, torch.zeros_like(x0)).to(torch.float64)
    p1 = torch.where(valid[..., None], x1, torch.zeros_like(x1)).to(torch.float64)
    R, t, _ = pose_from_essential(E_safe, p0, p1, mask=chosen)
    err = pose_error(R, t, R_gt.to(torch.float64), t_gt.to(torch.float64))
    err = torch.where(ok, err, torch.full_like(err, FAILURE_ERROR))
    return err.to(out_dtype)


# ----------------------------------------------------------------------------- fundamental matrices (pixels)
def _homogeneous(x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x, torch.ones_like(x[..., :1])], dim=-1)


def epipolar_line_distance(kp0: torch.Tensor, kp1: torch.Tensor, F: torch.Tensor) -> torch.Tensor:
    r"""Mean distance in pixels of each correspondence to its two epipolar lines under ``F``.

    :math:`\tfrac12 (d(u_1, F u_0) + d(u_0, F^\top u_1))` with :math:`d` the point-to-line distance, for
    :math:`u_1^\top F u_0 = 0`: the mean of Kornia's one-sided
    :func:`~kornia.geometry.epipolar.left_to_right_epipolar_distance` (in image 1) and
    :func:`~kornia.geometry.epipolar.right_to_left_epipolar_distance` (in image 0). Independent of the scale of
    ``F``; a point whose epipolar line is undefined (:math:`a = b = 0`, e.g. a point at the epipole) is at distance
    ``inf``, as in Kornia.

    Shape:
        - kp0, kp1: :math:`(B, N, 2)` pixels
        - F: :math:`(B, 3, 3)`
        - Output: :math:`(B, N)`

    Example:
        >>> F = torch.tensor([[[0., 0., 0.], [0., 0., -1.], [0., 1., 0.]]])  # a horizontal shift: rows match
        >>> epipolar_line_distance(torch.tensor([[[5., 2.]]]), torch.tensor([[[9., 5.]]]), F)
        tensor([[3.]])
    """
    in_image1 = left_to_right_epipolar_distance(kp0, kp1, F)
    in_image0 = right_to_left_epipolar_distance(kp0, kp1, F)
    return (in_image0 + in_image1) / 2


def sampson_correction(
    kp0: torch.Tensor, kp1: torch.Tensor, F: torch.Tensor, iterations: int = 5
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Correspondences moved onto the epipolar geometry of ``F``: repeated first-order (Sampson) corrections.

    Each step moves :math:`(u_0, u_1)` by :math:`-e J^\top / (J J^\top)`, with :math:`e = u_1^\top F u_0` and
    :math:`J` its gradient in the four coordinates; a few steps put the points on :math:`u_1^\top F u_0 = 0` to
    float64 precision, close to their originals (the Sampson approximation of the optimal correction).

    Shape:
        - kp0, kp1: :math:`(B, N, 2)`
        - F: :math:`(B, 3, 3)`
        - Output: two :math:`(B, N, 2)` tensors

    Example:
        >>> F = torch.tensor([[[0., 0., 0.], [0., 0., -1.], [0., 1., 0.]]], dtype=torch.float64)
        >>> a, b = sampson_correction(torch.tensor([[[5., 2.]]], dtype=torch.float64),
        ...                           torch.tensor([[[9., 4.]]], dtype=torch.float64), F)
        >>> a[0, 0, 1].item(), b[0, 0, 1].item()
        (3.0, 3.0)
    """
    p0, p1 = kp0.clone(), kp1.clone()
    for _ in range(iterations):
        x0, x1 = _homogeneous(p0), _homogeneous(p1)
        lines1 = x0 @ F.transpose(1, 2)
        lines0 = x1 @ F
        e = (x1 * lines1).sum(dim=-1, keepdim=True)
        J0, J1 = lines0[..., :2], lines1[..., :2]
        norm = (J0.square().sum(dim=-1, keepdim=True) + J1.square().sum(dim=-1, keepdim=True))
        step = e / norm.clamp_min(torch.finfo(F.dtype).tiny)
        p0, p1 = p0 - step * J0, p1 - step * J1
    return p0, p1


def fundamental_error(
    F: torch.Tensor,
    F_gt: torch.Tensor,
    kp0: torch.Tensor,
    kp1: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    r"""Error of an estimated fundamental matrix in pixels: the median epipolar distance of true correspondences.

    The correspondences (typically the ground-truth inliers of a pair's matches) are first moved onto the true
    geometry ``F_gt`` (:func:`sampson_correction`), so that they are exact correspondences of ``F_gt`` spread where
    the images really match; the error is the median over them of :func:`epipolar_line_distance` under ``F``, in
    pixels (0 for ``F`` equal to ``F_gt`` up to scale). A pair whose ``F`` is not finite or all zero, or that has no
    correspondence in ``mask``, gets ``inf``.

    Args:
        F: estimated fundamental matrices in pixels, :math:`u_1^\top F u_0 = 0`, any scale.
        F_gt: the true ones.
        kp0: pixel keypoints of the first image.
        kp1: their matches in the second image.
        mask: the correspondences to measure on (e.g. ground-truth inliers); ``None`` means all.

    Returns:
        The error of every pair in pixels, float64.

    Shape:
        - F, F_gt: :math:`(B, 3, 3)`
        - kp0, kp1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: :math:`(B,)`

    Example:
        >>> F = torch.tensor([[[0., 0., 0.], [0., 0., -1.], [0., 1., 0.]]], dtype=torch.float64)
        >>> kp0 = torch.rand(1, 20, 2, dtype=torch.float64) * 100
        >>> fundamental_error(F, F, kp0, kp0 + torch.tensor([4.0, 0.5], dtype=torch.float64)).item() < 1e-9
        True
    """
    F64, G = F.to(torch.float64), F_gt.to(torch.float64)
    p0, p1 = kp0.to(torch.float64), kp1.to(torch.float64)
    valid = torch.isfinite(p0).all(dim=-1) & torch.isfinite(p1).all(dim=-1)
    if mask is not None:
        valid = valid & mask.to(torch.bool)
    ok = _finite_rows(F64) & (F64.flatten(1).abs().amax(dim=1) > 0) & valid.any(dim=1)
    F_safe = torch.where(ok[:, None, None], torch.nan_to_num(F64), G)
    q0, q1 = sampson_correction(torch.where(valid[..., None], p0, 0.0), torch.where(valid[..., None], p1, 0.0), G)
    distance = torch.where(valid, epipolar_line_distance(q0, q1, F_safe), torch.nan)
    error = distance.nanmedian(dim=1).values
    return torch.where(ok, error, torch.full_like(error, float("inf")))
