"""`FNFilter`: FN-Net as a drop-in filter for Kornia's matchers, dict in, dict out.

The input is one dict, in one of three layouts, with the pixel intrinsics ``K0``, ``K1`` of both cameras (or,
for uncalibrated images, without them: the fundamental-matrix mode of :mod:`kornia_fn.ransac.fundamental`):

- a matching dict of :class:`kornia.feature.LoFTR` / :class:`kornia.feature.LocalFeatureMatcher` /
  :func:`kornia_fn.matching.sift_matches`: ``keypoints0``, ``keypoints1`` ``(M, 2)`` and ``batch_indexes``
  ``(M,)``: several pairs concatenated without padding;
- keypoint tensors ``(B, N, 2)``;
- keypoint tensors ``(N, 2)`` of one pair;
- :class:`kornia.feature.LightGlue`'s raw output: ``keypoints0``, ``keypoints1`` ``(N, 2)`` or ``(B, N, 2)`` (the
  keypoints LightGlue was given) and ``matches``, index pairs ``(M, 2)`` (a list of ``B`` of them), with ``scores``:
  the keypoints are indexed by the matches, and the outputs follow the matches.

numpy arrays (as read from hloc's HDF5 files) are converted at the boundary; the outputs are tensors.

Side inputs (``ratio``, ``mutual``, ...) are read from the same dict by name, when the network takes them. The
keypoints are normalized by the intrinsics, padded into one batch with a mask (no match is dropped), run
through :class:`~kornia_fn.model.FNNet`, and the per-correspondence outputs come back in the caller's layout.
"""

from __future__ import annotations

import math
import numbers
import warnings
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Optional, Union

import torch
from kornia.geometry.epipolar import sampson_epipolar_distance
from torch import nn

from .checks import check_network_config
from .errors import InputError, InputTypeError
from .geometry import (
    MIN_CORRESPONDENCES,
    NO_PARALLAX_THRESHOLDS,
    eight_point_is_degenerate,
    essential_from_pose,
    fit_rotation,
    normalize_keypoints,
    pose_from_essential,
    rotation_explains,
)
from .model import FNNet, logits_to_weights
from .pretrained import DEFAULT_WEIGHTS, load_checkpoint
from .inputs import (
    SIDE_INFO,
    SIDE_INFO_NAMES,
    FilterBatch,
    checked_mode,
    prepare_batch,
    to_caller_layout,
)
from .intrinsics import mean_focal
from .ransac import (
    DEFAULT_THRESHOLD_PX,
    FundamentalRansacConfig,
    GuidedRansacConfig,
    RobustPose,
    fundamental_from_normalized,
    msac_score,
    near_model_support,
    poselib_available,
    refine_pose_from_pixels,
    relative_pose_from_pixels,
)
from .sfm.verification import (VerificationConfig, decide, distinct_matches, score_thresholds,
                               verification_scores)

__all__ = ["FNFilter", "RANKED_SEARCH", "ROBUST_STEPS", "SIDE_INPUT_WEIGHTS", "fn_filter"]

Pretrained = Union[bool, str, Path]
Robust = Union[str, None, GuidedRansacConfig]

#: The robust steps FNFilter can end with, by name (``robust=None``: the network's own weighted eight-point).
ROBUST_STEPS = ("auto", "guided", "poselib", None)

#: ``FNFilter(pretrained=True)`` holds both shipped networks: these weights for an input dict that carries all of
#: their side inputs (SIFT's ``ratio`` and ``mutual``), :data:`~kornia_fn.pretrained.DEFAULT_WEIGHTS` otherwise.
SIDE_INPUT_WEIGHTS = "sift"

#: ``GuidedRansacConfig.poselib_top_matches="auto"``: how many of the network's top-weighted inliers the PoseLib step
#: searches, by shipped weights (chosen on the validation sets, docs/results.md; ``any``'s ranking lost mAP@5 on the
#: synthetic split at 100 to 300, so it searches every inlier).
RANKED_SEARCH = {"sift": 100}


#: The matrices each mode estimates: F alone without intrinsics, else E, F, R, t.
_MODE_MATRICES = {
    "essential": {"E": (3, 3), "F": (3, 3), "R": (3, 3), "t": (3, 1)},
    "fundamental": {"F": (3, 3)},
}

#: The matrices that must be finite for a valid pair (``R``, ``t`` follow from ``E``).
_CHECKED_MATRICES = ("E", "F")


def _weights_name(pretrained: Pretrained) -> Optional[str]:
    """``"any"`` / ``"sift"`` for shipped weights, the path of a checkpoint, None for random weights."""
    return None if pretrained is False else str(pretrained)


def _resolve_robust(robust: Robust, pretrained: Pretrained) -> tuple[Optional[GuidedRansacConfig], Optional[str]]:
    """The guided step's settings (also the threshold of PoseLib's and the F mode's step) and the rule: ``"auto"``,
    ``"guided"``, ``"poselib"`` or None. ``"auto"`` without pretrained weights is the differentiable eight-point."""
    if isinstance(robust, GuidedRansacConfig):
        return robust, "guided"
    if robust is None or (robust == "auto" and pretrained is False):
        return None, None
    if robust == "poselib" and not poselib_available():
        raise ImportError("FNFilter(robust='poselib') needs the `poselib` package (pip install 'poselib>=2.0.5,<3'); "
                          "robust='guided' needs nothing more.")
    if robust in ("auto", "guided", "poselib"):
        return GuidedRansacConfig(), robust
    raise InputError(
        f"FNFilter: unknown robust={robust!r}; choose from {list(ROBUST_STEPS)} or pass a "
        "kornia_fn.ransac.GuidedRansacConfig."
    )


def _robust_step(rule: Optional[str], device: torch.device) -> Optional[str]:
    """The step that runs for ``rule`` on ``device``: ``"auto"`` is PoseLib on its LO-RANSAC's home, the CPU, when
    it imports, and the guided step elsewhere (CUDA) or without it."""
    if rule == "auto":
        return "poselib" if device.type == "cpu" and poselib_available() else "guided"
    return rule


def _higher_scoring(fit: RobustPose, rival: RobustPose, x0: torch.Tensor, x1: torch.Tensor, mask: torch.Tensor,
                    threshold: torch.Tensor) -> tuple[RobustPose, torch.Tensor]:
    """Per pair, ``rival``'s model where it is valid and its MSAC score on the ``mask`` matches is above ``fit``'s
    (or ``fit`` failed), else ``fit``'s; and where ``rival``'s was taken ``(B,)``."""
    def score(pose: RobustPose) -> torch.Tensor:
        E = torch.where(pose.valid[:, None, None], pose.E.to(x0.dtype), torch.nan)
        return torch.where(pose.valid, msac_score(x0, x1, E, mask, threshold), -torch.inf)

    take = rival.valid & (score(rival) > score(fit))
    return RobustPose(*(torch.where(take.reshape(-1, *[1] * (ours.dim() - 1)), theirs.to(ours.dtype), ours)
                        for ours, theirs in zip(fit, rival))), take


def _without_parallax(net: _NetworkResult, support: torch.Tensor, sound: torch.Tensor, batch: FilterBatch,
                      threshold_px: float) -> tuple[torch.Tensor, Optional[torch.Tensor], Optional[torch.Tensor]]:
    """Per pair of ``net.run``: whether its sound fit's ``support`` is explained by a rotation alone within
    :data:`~kornia_fn.geometry.NO_PARALLAX_THRESHOLDS` inlier thresholds ``(B,)``, then that rotation ``(B, 3, 3)``
    and the matches within one threshold of it ``(B, N)`` (False where the pair has parallax); None, None where no
    pair is without parallax."""
    K0, K1 = batch.K0[net.run], batch.K1[net.run]
    thr = threshold_px / mean_focal(K0, K1)
    x0, x1 = net.x0.detach(), net.x1.detach()
    flat = sound & rotation_explains(x0, x1, support, NO_PARALLAX_THRESHOLDS * thr)
    if not bool(flat.any()):
        return flat, None, None
    R, distance = fit_rotation(x0, x1, support)
    turned = flat[:, None] & batch.mask[net.run] & (distance <= thr.to(distance.dtype)[:, None])
    return flat, R, turned


def _distinct(batch: FilterBatch, net: _NetworkResult) -> Optional[torch.Tensor]:
    """The distinctive matches of the pairs ``net.run`` (:func:`~kornia_fn.sfm.verification.distinct_matches` of
    the side inputs the network ran on), or None where those are not SIFT's ``ratio`` and ``mutual``."""
    if batch.side is None:
        return None
    side = batch.side[net.run]
    distinct = distinct_matches({name: side[..., index] for index, name in enumerate(batch.side_info)})
    return None if distinct is None else distinct & batch.mask[net.run]


def _within_threshold(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, valid: torch.Tensor,
                      offered: torch.Tensor, threshold: torch.Tensor) -> torch.Tensor:
    """The ``offered`` matches within each valid pair's normalized ``threshold`` of its ``E`` (Sampson distance)."""
    return offered & valid[:, None] & (sampson_epipolar_distance(x0, x1, E) <= (threshold**2)[:, None])


def _top_ranked(scores: torch.Tensor, mask: torch.Tensor, k: int) -> torch.Tensor:
    """``mask`` ``(B, N)`` kept only at each row's ``k`` highest ``scores`` among its True entries (ties by index)."""
    ranked = torch.where(mask, scores, -torch.inf)
    order = torch.argsort(ranked, dim=1, descending=True, stable=True)
    rank = torch.empty_like(order).scatter_(1, order, torch.arange(mask.shape[1], device=mask.device).expand_as(order))
    return mask & (rank < k)


class _LaterStages(NamedTuple):
    """What the network's later stages need, for a result of its first stage only: the network, its inputs and the
    first stage's outputs (``FNNet(..., earlier=outputs)``)."""

    model: FNNet
    xs: torch.Tensor
    side: Optional[torch.Tensor]
    mask: Optional[torch.Tensor]
    outputs: dict[str, list[torch.Tensor]]

    def rows(self, rows: torch.Tensor) -> "_LaterStages":
        def pick(value):
            return None if value is None else value[rows]

        return self._replace(xs=self.xs[rows], side=pick(self.side), mask=pick(self.mask),
                             outputs={key: [value[rows] for value in values] for key, values in self.outputs.items()})


class _NetworkResult(NamedTuple):
    """The network on the pairs that have enough matches (``run``): normalized keypoints, last-stage logits and E
    (in the fundamental mode: F of the normalized keypoints). With ``later`` set, the logits and E are the first
    stage's, and ``later`` runs the others."""

    run: torch.Tensor
    x0: torch.Tensor
    x1: torch.Tensor
    logits: torch.Tensor
    E: torch.Tensor
    weights: Optional[str] = None
    later: Optional[_LaterStages] = None


def _network_rows(net: _NetworkResult, rows: torch.Tensor) -> _NetworkResult:
    """The network's result on the pairs ``rows`` (a boolean mask over ``net.run``) only."""
    return net._replace(run=net.run[rows], x0=net.x0[rows], x1=net.x1[rows], logits=net.logits[rows],
                        E=net.E[rows], later=None if net.later is None else net.later.rows(rows))


def _later_stages(net: _NetworkResult) -> _NetworkResult:
    """The network's result after all its stages, from a result of its first stage only."""
    later = net.later
    out = later.model(later.xs, later.side, later.mask, earlier=later.outputs)
    dtype = net.logits.dtype
    return net._replace(logits=out["logits"][-1].to(dtype), E=out["E"][-1].to(dtype), later=None)


def _stops_after_a_stage(model: FNNet) -> bool:
    """FN-Net's own forward (not a subclass's) on more than one stage: it can run the first alone."""
    return type(model).forward is FNNet.forward and len(model.stages) > 1


def _put_network_rows(net: _NetworkResult, rows: torch.Tensor, part: _NetworkResult) -> _NetworkResult:
    """``net`` with the logits and E of its pairs ``rows`` (a boolean mask over ``net.run``) from ``part``."""
    return net._replace(logits=_put_rows(net.logits, rows, part.logits), E=_put_rows(net.E, rows, part.E), later=None)


def _fit_rows(fit: RobustPose, rows: torch.Tensor) -> RobustPose:
    """The fits of the pairs ``rows`` (a boolean mask) only."""
    return RobustPose(*(value[rows] for value in fit))


def _put_fit_rows(fit: RobustPose, rows: torch.Tensor, part: RobustPose) -> RobustPose:
    """``fit`` with its pairs ``rows`` (a boolean mask) from ``part``."""
    return RobustPose(*(_put_rows(value, rows, replacement) for value, replacement in zip(fit, part)))


def _put_rows(values: torch.Tensor, rows: torch.Tensor, replacement: torch.Tensor) -> torch.Tensor:
    """``values`` with its ``rows`` (a boolean mask over the first dimension) replaced by ``replacement``."""
    values = values.clone()
    values[rows] = replacement.to(values.dtype)
    return values



class FNFilter(nn.Module):
    r"""Learned outlier rejection and relative pose for Kornia matches, differentiable end to end.

    Args:
        pretrained: ``False`` for random weights; the name of weights shipped in the package
            (:data:`kornia_fn.pretrained.PRETRAINED_WEIGHTS`: ``"any"`` takes coordinates only and suits every
            matcher, ``"sift"`` also takes SIFT's ``ratio`` and ``mutual``); ``True``: both, chosen per call, the
            ``"sift"`` weights (:data:`SIDE_INPUT_WEIGHTS`) for an input dict that carries ``ratio`` and ``mutual``
            (:func:`~kornia_fn.matching.sift_matches`' output), ``"any"`` otherwise (:attr:`last_weights` says
            which ran); or the path of a checkpoint saved by :func:`kornia_fn.pretrained.save_checkpoint` or
            ``kornia-fn export``. A checkpoint also sets the network's configuration and side inputs, and the
            filter comes back in eval mode.
        side_info: which side inputs the network takes, a sub-sequence of :data:`SIDE_INFO_NAMES`. Ignored when a
            checkpoint says otherwise.
        logit_threshold: a correspondence is an inlier when its final-stage logit exceeds this (0 is OANet's
            rule, i.e. weight > 0).
        model: an :class:`~kornia_fn.model.FNNet` to wrap instead of building one.
        robust: the step that turns the network's weights into the pose. ``"poselib"``: PoseLib's LO-RANSAC
            (:func:`~kornia_fn.ransac.relative_pose_from_pixels`, 1 px) on the network's inliers (on every match of
            a pair where the network keeps fewer than eight); with the ``sift`` weights on their 100 inliers of the
            highest weights, at most 10,000 iterations (:data:`RANKED_SEARCH`; ``poselib_top_matches``,
            ``poselib_top_max_iterations`` of :class:`~kornia_fn.ransac.GuidedRansacConfig`); beside it PoseLib on
            every match of the pair at 1,000 iterations (``poselib_rival_iterations``), whose model is kept where
            its MSAC score on every match is higher (then refined on every match); then two rounds of PoseLib's refinement (:func:`~kornia_fn.ransac.refine_pose_from_pixels`) on every
            match within the guided step's noise-scaled radius of the model
            (:func:`~kornia_fn.ransac.near_model_support`; ``noise_scales``, ``inlier_refinement_factor``,
            ``poselib_refinement_rounds``), pair by pair on the CPU.
            ``"guided"`` (or a :class:`~kornia_fn.ransac.GuidedRansacConfig`): :func:`~kornia_fn.ransac.guided_ransac`,
            minimal samples drawn in proportion to the weights, five-point, MSAC with a threshold of 1 px over the
            mean focal length, local optimization, a final Levenberg-Marquardt refinement of the pose; batched in
            torch, on the network's device, not differentiable. ``None``: the network's own differentiable weighted
            eight-point (training, fine-tuning). ``"auto"`` (default) for pretrained weights: ``"poselib"`` for
            input on the CPU when PoseLib imports (better on real images, docs/results.md), ``"guided"`` on CUDA or
            without PoseLib; ``None`` for random weights. The output's ``"robust"`` (and :attr:`last_robust`) says
            which step ran: ``"poselib"``, ``"guided"`` or ``"none"``. The fundamental mode always runs the guided
            step (or none).
        mode: what to estimate, one of :data:`~kornia_fn.inputs.MODES`. ``"essential"``: ``E``, ``F``, ``R``, ``t`` from the
            intrinsics ``K0``, ``K1`` (an input without them is an error). ``"fundamental"``: uncalibrated images,
            only ``F`` in pixels (:mod:`kornia_fn.ransac.fundamental`; ``K0``, ``K1`` are ignored if given). ``"auto"``
            (default): essential when the input has ``K0`` and ``K1``, fundamental when it has neither.
        verification: the rule of the output's ``verified``
            (:class:`~kornia_fn.sfm.verification.VerificationConfig`; default: the rule ``kornia-fn match --images``
            and ``kornia-fn reconstruct`` use).
        **model_kwargs: passed to :class:`~kornia_fn.model.FNNet` when neither ``model`` nor a checkpoint is
            given.

    Returns:
        A dict with ``logits``, ``weights`` (in [0, 1)) and ``inliers`` (bool), per correspondence in the
        caller's layout (flat and aligned with ``batch_indexes`` for a matching dict); ``E`` :math:`(B, 3, 3)` in
        normalized camera coordinates, ``F`` :math:`(B, 3, 3)` in pixels (both unit Frobenius norm,
        :math:`x_1^\top E x_0 = 0`), ``R`` :math:`(B, 3, 3)` and ``t`` :math:`(B, 3, 1)` with
        :math:`X_1 = R X_0 + t` chosen by the cheirality test on the inliers, and ``valid`` :math:`(B,)`. With a
        robust step, ``E``, ``F``, ``R``, ``t`` and ``inliers`` (Sampson distance within the threshold) are the
        robust fit's and ``network_inliers`` holds the network's own (logit above the threshold); without one
        the two are equal.
        ``valid`` is False for a pair with fewer than 8 correspondences (not run: weights 0, inliers False), a
        pair whose outputs are not finite, one whose inliers are degenerate for the eight-point (identical or
        collinear points), or, for ``E``, one whose inliers a rotation alone explains within the robust
        threshold (:func:`~kornia_fn.geometry.rotation_explains`: no parallax, as of a static camera or one turning on its
        centre, so ``t`` is undetermined); its ``E``, ``F``, ``R``, ``t`` are NaN, except for a pair without
        parallax: ``no_parallax`` :math:`(B,)` (``E`` only) is True for it, its ``R`` is the rotation
        (:func:`~kornia_fn.geometry.fit_rotation`), its ``inliers`` the matches within the threshold of it and
        its weights are kept (COLMAP's panoramic pairs). Unbatched input gives unbatched output, in
        the keypoints' dtype. ``mode`` (a string) says which mode ran: ``"essential"`` or ``"fundamental"``;
        ``robust`` (a string) which robust step.

        ``verified`` :math:`(B,)` bool and ``verification_score`` :math:`(B,)`: the two-view verification decision
        of :func:`~kornia_fn.sfm.verification.verify_pairs` (the same rule as collections and ``reconstruct``):
        ``valid`` and ``verification_score`` (by default the sum of the network's weights over the robust inliers)
        at least 40, lower for a pair of fewer than 2000 matches, with at least 15 robust inliers. ``valid`` only
        says that a fit ran; a pair that is not ``verified`` has matches that do not support one geometry, and its
        pose should not be trusted (a verified pair's pose can still be wrong). In the fundamental mode the rule
        reads the fundamental fit's inliers. Without a robust step (``robust=None``) the two keys are absent: the
        score would sum the network's weights over its own inliers, high for unrelated views too.

        In the **fundamental mode** the output has no ``E``, ``R`` and ``t`` (the keys are absent: without
        intrinsics there is no pose). The keypoints are normalized by pseudo-intrinsics from the image sizes
        ``image_size0``, ``image_size1`` (``(width, height)``, shape ``(2,)`` or ``(B, 2)``) or ``hw0``, ``hw1``
        (``(height, width)``), else from the keypoints' bounding box
        (:func:`~kornia_fn.intrinsics.image_size_intrinsics`, :func:`~kornia_fn.intrinsics.extent_intrinsics`);
        ``F`` is in pixels, unit Frobenius norm, :math:`u_1^\top F u_0 = 0`; the robust step is
        :func:`~kornia_fn.ransac.guided_ransac_fundamental` (the same settings, eight-point samples, Sampson
        distance in pixels) and ``robust=None`` gives the network's own differentiable weighted eight-point on F.

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`, :math:`(N, 2)` or, with ``batch_indexes``, :math:`(M, 2)`
        - K0, K1: :math:`(B, 3, 3)` or :math:`(3, 3)` for every pair
        - image_size0, image_size1 (or hw0, hw1), fundamental mode only: :math:`(B, 2)` or :math:`(2,)` for every pair
        - batch_indexes, ratio, mutual, confidence: :math:`(M,)`; ratio, mutual, confidence otherwise
          :math:`(B, N)` or :math:`(N,)`

    Example:
        >>> fn = FNFilter(channels=16, clusters=4, level2_blocks=1).eval()
        >>> K = torch.tensor([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> out = fn({"keypoints0": torch.rand(2, 100, 2) * 480, "keypoints1": torch.rand(2, 100, 2) * 480,
        ...           "K0": K, "K1": K})
        >>> out["weights"].shape, out["inliers"].dtype, out["R"].shape
        (torch.Size([2, 100]), torch.bool, torch.Size([2, 3, 3]))
        >>> "verified" in out  # random weights: no robust step, no verdict
        False
    """

    def __init__(
        self,
        pretrained: Pretrained = False,
        side_info: tuple[str, ...] = (),
        logit_threshold: float = 0.0,
        model: Optional[FNNet] = None,
        robust: Robust = "auto",
        mode: str = "auto",
        verification: VerificationConfig = VerificationConfig(),
        **model_kwargs: Any,
    ) -> None:
        super().__init__()
        self.mode = checked_mode(mode)
        side_info = tuple(side_info)
        side_model, side_model_info = None, ()
        if pretrained is not False:
            if model is not None or model_kwargs:
                raise InputError("FNFilter: pass either pretrained weights or a model / model arguments, not both.")
            model, side_info = load_checkpoint(DEFAULT_WEIGHTS if pretrained is True else pretrained)
            if pretrained is True:
                side_model, side_model_info = load_checkpoint(SIDE_INPUT_WEIGHTS)
        elif model is None:
            check_network_config(model_kwargs, "FNFilter")
            model = FNNet(side_channels=len(side_info), **model_kwargs)
        elif not isinstance(model, FNNet):
            raise InputTypeError(f"FNFilter: model must be a kornia_fn.FNNet, got {type(model).__name__}.")
        unknown = [name for name in side_info if name not in SIDE_INFO]
        if unknown:
            raise InputError(f"FNFilter: unknown side_info {unknown}; choose from {SIDE_INFO_NAMES}.")
        if len(side_info) != model.side_channels:
            raise InputError(
                f"FNFilter: side_info {side_info} names {len(side_info)} inputs but the network takes "
                f"{model.side_channels} side channels."
            )
        if isinstance(logit_threshold, bool) or not isinstance(logit_threshold, numbers.Real) \
                or not math.isfinite(logit_threshold):
            raise InputError(f"FNFilter: logit_threshold must be a finite number (a logit, 0 for weight > 0), got "
                             f"{logit_threshold!r}.")
        self.model = model
        self.side_info = side_info
        #: ``pretrained=True`` only: the network of :data:`SIDE_INPUT_WEIGHTS`, run for inputs with its side inputs.
        self.side_model = side_model
        self.side_model_info = side_model_info
        self.weights_name = _weights_name(DEFAULT_WEIGHTS if pretrained is True else pretrained)
        self.logit_threshold = float(logit_threshold)
        self.robust, self.robust_rule = _resolve_robust(robust, pretrained)
        if not isinstance(verification, VerificationConfig):
            raise InputTypeError("FNFilter: verification must be a kornia_fn.sfm.verification.VerificationConfig, "
                                 f"got {type(verification).__name__}.")
        self.verification = verification
        #: What the last call ran: the weights' name (``"any"``, ``"sift"``, a checkpoint path, None for random
        #: weights) and the robust step (``"poselib"``, ``"guided"``, None), also the output's ``"robust"``.
        self.last_weights: Optional[str] = None
        self.last_robust: Optional[str] = None
        if pretrained is not False:
            self.eval()

    def forward(self, data: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Filter the matches of ``data``; see the class docstring for its keys and the outputs."""
        self._check_settings()
        name, model, side_info = self._choose_network(data)
        batch = prepare_batch(data, side_info, self.mode)
        step = self.robust_rule and ("guided" if batch.mode == "fundamental"
                                     else _robust_step(self.robust_rule, batch.keypoints0.device))
        if step not in (None, "poselib") and self.robust.poselib_screen_iterations:
            warnings.warn(f"FNFilter: poselib_screen_iterations={self.robust.poselib_screen_iterations} screens "
                          f"PoseLib's step only; this call runs the {step} step, unscreened", stacklevel=2)
        out = self._filter(batch, model, step, name)
        self.last_weights, self.last_robust = name, step
        out = to_caller_layout(out, batch.layout)
        # without a robust fit the rule means nothing
        verdict = {} if step is None else self._verdict(out, batch, distinct_matches(data))
        return {**out, **verdict, "mode": batch.mode, "robust": step or "none"}

    def _check_settings(self) -> None:
        """The attributes a caller may set between calls (``fn.robust = dataclasses.replace(fn.robust, ...)``,
        ``fn.verification``) still of their kinds: an error naming them, not one deep inside the robust step."""
        if self.robust_rule is not None and not isinstance(self.robust, GuidedRansacConfig):
            raise InputTypeError("FNFilter: robust must stay a kornia_fn.ransac.GuidedRansacConfig (set it with "
                                 f"dataclasses.replace(fn.robust, ...)), got {type(self.robust).__name__}; for "
                                 "another step build FNFilter(robust=...).")
        if self.robust_rule is None and self.robust is not None:
            raise InputTypeError("FNFilter: this filter was built without a robust step (robust=None, or 'auto' "
                                 "with random weights), so a robust config set on it would be ignored; build "
                                 "FNFilter(robust='poselib' / 'guided' / a GuidedRansacConfig) instead.")
        if not isinstance(self.verification, VerificationConfig):
            raise InputTypeError("FNFilter: verification must be a kornia_fn.sfm.verification.VerificationConfig, "
                                 f"got {type(self.verification).__name__}.")

    def _verdict(self, out: Mapping[str, torch.Tensor], batch: FilterBatch,
                 distinct: Optional[torch.Tensor] = None) -> dict[str, torch.Tensor]:
        """``verified`` and ``verification_score`` per pair: :func:`~kornia_fn.sfm.verification.verify_pairs`'
        rule (:attr:`verification`) on the output in the caller's layout, so that every pair counts its own
        matches (and, with SIFT's side inputs, its distinctive ones: ``distinct``)."""
        with torch.no_grad():
            flat = batch.layout.batch_indexes if batch.layout.kind == "flat" else None
            scores = verification_scores(out, flat, distinct=distinct)
            verified, score = decide(scores, out["valid"], self.verification)
        if batch.layout.kind == "unbatched":
            verified, score = verified[0], score[0]
        return {"verified": verified, "verification_score": score.to(out["weights"].dtype)}

    def _choose_network(self, data: Mapping[str, Any]) -> tuple[Optional[str], FNNet, tuple[str, ...]]:
        """The weights' name, network and side inputs for ``data``: :attr:`side_model` when it is held and
        ``data`` carries every one of its side inputs, else :attr:`model`."""
        if self.side_model is not None and isinstance(data, Mapping) \
                and all(name in data for name in self.side_model_info):
            return SIDE_INPUT_WEIGHTS, self.side_model, self.side_model_info
        return self.weights_name, self.model, self.side_info

    def _filter(self, batch: FilterBatch, model: FNNet, step: Optional[str],
                name: Optional[str] = None) -> dict[str, torch.Tensor]:
        """Network and robust step on a padded batch; pairs with too few matches are left out and marked invalid."""
        num_pairs, n = batch.mask.shape
        dtype, device = batch.keypoints0.dtype, batch.keypoints0.device
        valid = torch.zeros(num_pairs, dtype=torch.bool, device=device)
        logits = torch.zeros(num_pairs, n, dtype=dtype, device=device)
        matrices = {key: torch.full((num_pairs,) + shape, float("nan"), dtype=dtype, device=device)
                    for key, shape in _MODE_MATRICES[batch.mode].items()}
        robust_inliers = torch.zeros(num_pairs, n, dtype=torch.bool, device=device)
        no_parallax = torch.zeros(num_pairs, dtype=torch.bool, device=device)
        turned_inliers = torch.zeros(num_pairs, n, dtype=torch.bool, device=device)
        # with gradients on the network runs whole: its later stages would otherwise run in the robust step's no_grad
        first_stage_only = (batch.mode == "essential" and step == "poselib" and _stops_after_a_stage(model)
                            and bool(self.robust.poselib_screen_iterations)
                            and self.robust.poselib_screen_first_stage and not torch.is_grad_enabled())
        net = self._network(batch, (batch.mask.sum(dim=1) >= MIN_CORRESPONDENCES).nonzero()[:, 0], model, name,
                            first_stage_only)
        if net is not None:
            run, sub_mask = net.run, batch.mask[net.run]
            with torch.autocast(device.type, enabled=False):  # only the network runs under a caller's autocast
                fit = self._fit_essential if batch.mode == "essential" else self._fit_fundamental
                fitted, support, net = fit(batch, net, step)
                checked = tuple(fitted[key] for key in _CHECKED_MATRICES if key in fitted)
                sub_valid = self._is_sound(net.logits, checked, net.x0, net.x1, support, sub_mask)
                if batch.mode == "essential":  # no parallax: t undetermined, whatever the fit says
                    flat, R, turned = _without_parallax(net, support & sub_mask, sub_valid, batch,
                                                        getattr(self.robust, "threshold_px", DEFAULT_THRESHOLD_PX))
                    sub_valid = sub_valid & ~flat
                    if R is not None:
                        R = torch.where(flat[:, None, None], R.to(fitted["R"].dtype), fitted["R"])
                        fitted = {**fitted, "R": R}
                        no_parallax = no_parallax.index_put((run,), flat)
                        turned_inliers = turned_inliers.index_put((run,), turned)
            if step is not None:
                robust_inliers = robust_inliers.index_put((run,), support)
            valid = valid.index_put((run,), sub_valid)
            logits = logits.index_put((run,), net.logits)
            matrices = {key: value.index_put((run,), fitted[key].to(dtype)) for key, value in matrices.items()}
        kept = valid | no_parallax  # a pair without parallax keeps its weights, its rotation and the rotation's inliers
        matrices = {key: torch.where(~(kept if key == "R" else valid)[:, None, None],
                                     torch.full_like(value, float("nan")), value) for key, value in matrices.items()}
        real = batch.mask & kept[:, None]
        logits = torch.where(real, logits, torch.zeros_like(logits))
        weights = logits_to_weights(logits)
        network_inliers = (logits > self.logit_threshold) & real
        inliers = network_inliers if step is None else robust_inliers & real
        inliers = torch.where(no_parallax[:, None], turned_inliers & batch.mask, inliers)
        out = {key: value.to(batch.out_dtype) for key, value in {"logits": logits, "weights": weights, **matrices}.items()}
        extra = {"no_parallax": no_parallax} if batch.mode == "essential" else {}
        return {**out, "inliers": inliers, "network_inliers": network_inliers, "valid": valid, **extra}

    def _network(self, batch: FilterBatch, run: torch.Tensor, model: FNNet, name: Optional[str] = None,
                 first_stage_only: bool = False) -> Optional[_NetworkResult]:
        """FN-Net (the weights ``name``) on the pairs ``run`` of the batch that the eight-point can solve, or None when
        there is none; with ``first_stage_only`` its first stage, and what the later ones need (``later``).

        A pair whose matches are degenerate (identical or collinear points) cannot give a valid fit from any subset
        of them, and is left out: its first stage's E would give infinite epipolar residuals to the next stage,
        whose NaN activations would poison the gradients (and, in training, the BatchNorm statistics of the whole
        batch)."""
        if not run.numel():
            return None
        dtype = batch.keypoints0.dtype
        x0 = normalize_keypoints(batch.keypoints0[run], batch.K0[run])
        x1 = normalize_keypoints(batch.keypoints1[run], batch.K1[run])
        sub_mask = batch.mask[run]
        solvable = ~eight_point_is_degenerate(x0, x1, sub_mask)
        if not bool(solvable.all()):
            run, x0, x1, sub_mask = run[solvable], x0[solvable], x1[solvable], sub_mask[solvable]
            if not run.numel():
                return None
        net_dtype = next(model.parameters()).dtype
        xs = torch.cat([x0, x1], dim=-1).to(net_dtype)
        side = None if batch.side is None else batch.side[run].to(net_dtype)
        net_mask = None if bool(sub_mask.all()) else sub_mask
        net = model(xs, side, net_mask, stages=1) if first_stage_only else model(xs, side, net_mask)
        later = _LaterStages(model, xs, side, net_mask, net) if first_stage_only else None
        return _NetworkResult(run, x0, x1, net["logits"][-1].to(dtype), net["E"][-1].to(dtype), name, later)

    def _fit_essential(self, batch: FilterBatch, net: _NetworkResult,
                       step: Optional[str]) -> tuple[dict[str, torch.Tensor], torch.Tensor, _NetworkResult]:
        """E, F, R, t and the supporting correspondences: the robust step's, or the network's own E; and the network's
        result, after all its stages for the pairs that the screening did not decide after the first."""
        logits, E, x0, x1 = net.logits, net.E, net.x0, net.x1
        mask, K0, K1 = batch.mask[net.run], batch.K0[net.run], batch.K1[net.run]
        if step is None:
            inliers = (logits > self.logit_threshold) & mask
            # The cheirality vote uses the inliers, or every match of a pair that has none.
            vote = torch.where(inliers.any(dim=1, keepdim=True), inliers, mask)
            R, t, _ = pose_from_essential(E, x0, x1, vote)
            R, t, support = R.to(E.dtype), t.to(E.dtype), logits_to_weights(logits) > 0
        else:
            with torch.no_grad():
                if step == "poselib":
                    fit, net = self._poselib(batch, net)
                else:
                    weights = torch.where(torch.isfinite(logits), logits_to_weights(logits), 0.0)
                    fit = self.robust(x0, x1, weights, mask, focal=mean_focal(K0, K1))
            E, R, t = fit.E.to(E.dtype), fit.R.to(E.dtype), fit.t.to(E.dtype)
            support = fit.inliers & fit.valid[:, None]
        return {"E": E, "F": fundamental_from_normalized(E, K0, K1), "R": R, "t": t}, support, net

    def _offered(self, batch: FilterBatch, net: _NetworkResult) -> torch.Tensor:
        """The matches the PoseLib step searches: the network's inliers, or every match of a pair where they are too
        few for a sound support (the eight-point's rank, as the guided step's scoring set)."""
        mask = batch.mask[net.run]
        offered = (net.logits > self.logit_threshold) & mask
        return torch.where((offered.sum(dim=1) >= MIN_CORRESPONDENCES)[:, None], offered, mask)

    def _poselib(self, batch: FilterBatch, net: _NetworkResult) -> tuple[RobustPose, _NetworkResult]:
        """:meth:`_poselib_search` on every pair, or, with ``poselib_screen_iterations``, on the pairs that
        :meth:`_screen` does not decide (those keep the screening's model); on a result of the network's first stage
        (``net.later``) a screening on it first, then the later stages and this on the pairs it left. Returns the
        fits and the network's result they came from."""
        offered = self._offered(batch, net)
        if not self.robust.poselib_screen_iterations:
            return self._poselib_search(batch, net, offered), net
        screen, decided, accepted = self._screen(batch, net, offered)
        if bool(accepted.any()):  # the screening's model, refined as a full search's, is their pose
            refined = self._refined(batch, _network_rows(net, accepted), _fit_rows(screen, accepted),
                                    offered[accepted])
            screen = _put_fit_rows(screen, accepted, refined)
        searched = ~(decided | accepted)
        if not bool(searched.any()):
            return screen, net._replace(later=None)
        if net.later is not None:
            fit, rest = self._poselib(batch, _later_stages(_network_rows(net, searched)))
            net = _put_network_rows(net, searched, rest)
        elif bool(searched.all()):
            return self._poselib_search(batch, net, offered), net
        else:
            fit = self._poselib_search(batch, _network_rows(net, searched), offered[searched])
        return _put_fit_rows(screen, searched, fit), net

    def _screen(self, batch: FilterBatch, net: _NetworkResult,
                offered: torch.Tensor) -> tuple[RobustPose, torch.Tensor, torch.Tensor]:
        """The screening search (``poselib_screen_*`` of :class:`~kornia_fn.ransac.GuidedRansacConfig`): its model
        per pair, the offered matches within the threshold of it as the inliers, which pairs it decides (a valid
        model whose verification score is below ``poselib_screen_margin`` times the pair's threshold) and, on the
        last stage's weights, which it accepts (a score of at least ``poselib_screen_accept`` times the threshold).
        In this process: a few milliseconds a pair, less than starting ``poselib_workers`` processes."""
        config = self.robust
        kp0, kp1 = batch.keypoints0[net.run], batch.keypoints1[net.run]
        mask, K0, K1 = batch.mask[net.run], batch.K0[net.run], batch.K1[net.run]
        fit = relative_pose_from_pixels(kp0, kp1, K0, K1, "poselib",
                                        _top_ranked(net.logits, offered, config.poselib_screen_matches),
                                        threshold=config.threshold_px, max_iters=config.poselib_screen_iterations,
                                        check_parallax=False)
        x0, x1 = net.x0.detach().to(torch.float64), net.x1.detach().to(torch.float64)
        thr = config.threshold_px / mean_focal(K0, K1).to(torch.float64)
        E = torch.where(fit.valid[:, None, None], fit.E.to(torch.float64), torch.nan)
        inliers = _within_threshold(x0, x1, E, fit.valid, offered, thr)
        weights = torch.where(torch.isfinite(net.logits), logits_to_weights(net.logits), 0.0)
        scores = verification_scores({"weights": weights, "inliers": inliers, "valid": fit.valid}, mask=mask)
        thresholds = score_thresholds(scores["num_matches"], self.verification).to(fit.valid.device)
        score = scores[self.verification.score]
        decided = fit.valid & (score < config.poselib_screen_margin * thresholds)
        accepted = torch.zeros_like(decided)
        if config.poselib_screen_accept and net.later is None:  # on the last stage's weights only
            accepted = fit.valid & (score >= config.poselib_screen_accept * thresholds)
        return fit._replace(inliers=inliers), decided, accepted

    def _poselib_search(self, batch: FilterBatch, net: _NetworkResult, offered: torch.Tensor) -> RobustPose:
        """PoseLib's LO-RANSAC on the ``offered`` matches (on the ``poselib_top_matches`` of them the network weighs
        highest, where set or, for ``"auto"``, where :data:`RANKED_SEARCH` names the weights), then ``poselib_refinement_rounds`` of its refinement on every match near the model
        (within the guided step's noise-scaled radius, :func:`~kornia_fn.ransac.near_model_support`): on keypoints
        noisier than the threshold, the 1 px inliers alone leave the pose short of what the matches support. The
        inliers are then the offered matches within the threshold of the final model."""
        kp0, kp1 = batch.keypoints0[net.run], batch.keypoints1[net.run]
        mask, K0, K1 = batch.mask[net.run], batch.K0[net.run], batch.K1[net.run]
        config = self.robust
        top = RANKED_SEARCH.get(net.weights) if config.poselib_top_matches == "auto" else config.poselib_top_matches
        searched, cap = offered, config.poselib_max_iterations
        if top is not None:
            searched = _top_ranked(net.logits, offered, top)
            cap = min(cap or config.poselib_top_max_iterations, config.poselib_top_max_iterations)
        fit = relative_pose_from_pixels(kp0, kp1, K0, K1, "poselib", searched, threshold=config.threshold_px,
                                        max_iters=cap, workers=config.poselib_workers, check_parallax=False)
        distinct = _distinct(batch, net) if config.poselib_distinct_iterations else None
        rivals = [(matches, iterations) for matches, iterations in ((mask, config.poselib_rival_iterations),
                                                                     (distinct, config.poselib_distinct_iterations))
                  if iterations and matches is not None]
        if rivals:
            x0, x1 = net.x0.detach().to(torch.float64), net.x1.detach().to(torch.float64)
            thr = config.threshold_px / mean_focal(K0, K1).to(torch.float64)
        for searched_by_rival, iterations in rivals:
            rival = relative_pose_from_pixels(kp0, kp1, K0, K1, "poselib", searched_by_rival,
                                              threshold=config.threshold_px, max_iters=iterations,
                                              workers=config.poselib_workers, check_parallax=False)
            fit, taken = _higher_scoring(fit, rival, x0, x1, searched_by_rival, thr)
            if bool(taken.any()):  # a rival's model is refined, and its inliers taken, on the matches it searched too
                offered = torch.where(taken[:, None], offered | searched_by_rival, offered)
        if not bool(fit.valid.any()) or (config.inlier_refinement_iterations <= 0 and searched is offered):
            return fit
        return self._refined(batch, net, fit, offered)

    def _refined(self, batch: FilterBatch, net: _NetworkResult, fit: RobustPose, offered: torch.Tensor) -> RobustPose:
        """``fit`` after ``poselib_refinement_rounds`` of PoseLib's refinement on every match near the model (within
        the guided step's noise-scaled radius, :func:`~kornia_fn.ransac.near_model_support`), its inliers the
        ``offered`` matches within the threshold of the final model."""
        kp0, kp1 = batch.keypoints0[net.run], batch.keypoints1[net.run]
        mask, K0, K1 = batch.mask[net.run], batch.K0[net.run], batch.K1[net.run]
        config = self.robust
        x0, x1 = net.x0.detach().to(torch.float64), net.x1.detach().to(torch.float64)
        thr = config.threshold_px / mean_focal(K0, K1).to(torch.float64)
        refine = config.inlier_refinement_iterations > 0
        R, t = fit.R, fit.t
        E = torch.where(fit.valid[:, None, None], fit.E.to(torch.float64), torch.nan)
        for _ in range(config.poselib_refinement_rounds if refine else 0):
            near = near_model_support(x0, x1, E, offered, mask, thr, config.noise_scales,
                                      config.inlier_refinement_factor)
            R, t = refine_pose_from_pixels(kp0, kp1, K0, K1, R, t, near & fit.valid[:, None],
                                           loss_scale_px=config.threshold_px)
            E = torch.where(fit.valid[:, None, None], essential_from_pose(R, t), torch.nan)
        inliers = _within_threshold(x0, x1, E, fit.valid, offered, thr)
        dtype = fit.E.dtype
        return fit._replace(E=torch.where(fit.valid[:, None, None], E, torch.nan).to(dtype), R=R.to(dtype),
                            t=t.to(dtype), inliers=inliers)

    def _fit_fundamental(self, batch: FilterBatch, net: _NetworkResult,
                         step: Optional[str]) -> tuple[dict[str, torch.Tensor], torch.Tensor, _NetworkResult]:
        """F in pixels and its support, from the guided step or the network's own (differentiable) F."""
        logits, F_normalized = net.logits, net.E
        mask, K0, K1 = batch.mask[net.run], batch.K0[net.run], batch.K1[net.run]
        if step is None:
            return {"F": fundamental_from_normalized(F_normalized, K0, K1)}, logits_to_weights(logits) > 0, net
        with torch.no_grad():
            weights = torch.where(torch.isfinite(logits), logits_to_weights(logits), 0.0)
            fit = FundamentalRansacConfig.like(self.robust)(batch.keypoints0[net.run], batch.keypoints1[net.run],
                                                            weights, mask)
        return {"F": fit.F.to(F_normalized.dtype)}, fit.inliers & fit.valid[:, None], net

    @staticmethod
    def _is_sound(
        logits: torch.Tensor,
        matrices: tuple[torch.Tensor, ...],
        x0: torch.Tensor,
        x1: torch.Tensor,
        support: torch.Tensor,
        mask: torch.Tensor,
    ) -> torch.Tensor:
        """Per pair: finite logits and matrices (``(B, 3, 3)`` each), and a support set the eight-point can solve
        (rank 8)."""
        sound = torch.where(mask, torch.isfinite(logits), torch.ones_like(mask)).all(dim=1)
        for matrix in matrices:
            sound = sound & torch.isfinite(matrix).flatten(1).all(dim=1)
        return sound & ~eight_point_is_degenerate(x0, x1, support & mask)



def fn_filter(model: FNFilter, data: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    r"""Functional form of :class:`FNFilter` for inference: ``fn_filter(fn, data)``.

    Runs ``model`` on ``data`` (the dict :class:`FNFilter` takes) in evaluation mode under
    :func:`torch.inference_mode` (no gradients, BatchNorm statistics untouched); call the module itself to train
    through it. The outputs are the module's, the verification decision ``verified`` / ``verification_score``
    included (with a robust step).

    Example:
        >>> fn = FNFilter(channels=16, clusters=4, level2_blocks=1)
        >>> K = torch.eye(3)
        >>> x0 = torch.rand(100, 2)
        >>> fn_filter(fn, {"keypoints0": x0, "keypoints1": x0 + 0.1, "K0": K, "K1": K})["inliers"].shape
        torch.Size([100])
    """
    if not isinstance(model, FNFilter):
        hint = " (an FNNet: wrap it as FNFilter(model=net))" if isinstance(model, FNNet) else ""
        raise InputTypeError(f"fn_filter: model must be an FNFilter, got {type(model).__name__}{hint}.")
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            return model(data)
    finally:
        model.train(was_training)
