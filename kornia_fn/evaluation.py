r"""A network and a robust step scored on pairs: what ``kornia-fn evaluate``, the Lightning test step and the
benchmarks call.

* :func:`network_poses`: the network, then one robust step, on normalized or pixel inputs.
* :func:`evaluate_pairs`: per-pair pose errors of a batch of OANet-format pairs
  (:func:`kornia_fn.data.collate.collate_pairs`) after each of several robust steps, with the per-pair
  precision / recall of the network's inliers: the records that DDP gathers across processes.
* :func:`join_records`: the records of several batches or processes as one, each pair once, in index order.
* :func:`summarize_pairs`: the metrics (:mod:`kornia_fn.metrics`) of such records, computed once over all pairs.

The robust steps (:data:`ROBUST_STEPS`) after one forward pass of the network:

- ``"own"``: the network's own essential matrix, its pose chosen by the cheirality test on the top
  ``top_fraction`` of correspondences by logit (OANet's "without RANSAC",
  :func:`kornia_fn.metrics.pose_errors_from_essential`);
- ``"guided"``: FNFilter's robust step, :class:`kornia_fn.ransac.GuidedRansacConfig` on the network's weights;
- a method of :data:`kornia_fn.ransac.POSE_METHODS` (``"poselib"``, ``"usac"``, ``"ransac"``, ...) on the network's
  inliers (logit > 0), by :func:`kornia_fn.ransac.relative_pose`.

Every robust step runs under one named protocol of :data:`kornia_fn.ransac.PROTOCOLS`: ``"strong"`` (1 px over
each pair's mean focal length; OpenCV at 10,000 iterations / confidence 0.99999) or ``"paper"`` (1e-3 in
normalized units, 1,000 iterations, confidence 0.999). The guided RANSAC takes the protocol's threshold and unit.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Mapping, NamedTuple, Optional

import torch

from .checks import check_intrinsics, check_keypoints
from .errors import InputError, InputKeyError
from .geometry import LABEL_THRESHOLD, normalize_keypoints
from .metrics import (
    classification_metrics_per_pair,
    evaluate_poses,
    pose_error,
    pose_errors_from_essential,
    summarize_classification,
)
from .model import FNNet, logits_to_weights
from .ransac import GuidedRansacConfig
from .intrinsics import mean_focal
from .ransac import POSE_METHODS, PROTOCOLS, relative_pose, relative_pose_from_pixels

__all__ = [
    "CLASSIFICATION_KEYS",
    "OWN",
    "ROBUST_STEPS",
    "NetworkPoses",
    "error_key",
    "evaluate_pairs",
    "failed_key",
    "join_records",
    "network_outputs",
    "network_poses",
    "summarize_pairs",
]

#: The step that keeps the network's own essential matrix (no robust estimator).
OWN = "own"

#: The robust steps after the network: its own E, FNFilter's guided RANSAC, or an estimator on its inliers.
ROBUST_STEPS = (OWN, "guided", *POSE_METHODS)

#: The per-pair classification scores of :func:`evaluate_pairs`.
CLASSIFICATION_KEYS = ("precision", "recall", "f_score")


def error_key(step: str) -> str:
    """The key of ``step``'s per-pair pose errors in :func:`evaluate_pairs`'s records.

    Example:
        >>> error_key("guided")
        'error:guided'
    """
    return f"error:{step}"


def failed_key(step: str) -> str:
    """The key of ``step``'s per-pair failures (no pose) in :func:`evaluate_pairs`'s records."""
    return f"failed:{step}"


class NetworkPoses(NamedTuple):
    r"""What :func:`network_poses` returns for ``B`` pairs of ``N`` correspondences (on the CPU).

    Attributes:
        logits: :math:`(B, N)` float32, the network's last-stage logits (inlier where > 0).
        network_E: :math:`(B, 3, 3)` float32, the network's own essential matrix (its weighted eight-point).
        E: :math:`(B, 3, 3)` the robust step's essential matrix (normalized coordinates), NaN where not ``valid``.
        R: :math:`(B, 3, 3)` rotations of the motion :math:`X_1 = R X_0 + t`, NaN where not ``valid``.
        t: :math:`(B, 3, 1)` unit translations, NaN where not ``valid``.
        inliers: :math:`(B, N)` bool, the robust step's inliers.
        valid: :math:`(B,)` bool, ``False`` for a pair without a pose.
    """

    logits: torch.Tensor
    network_E: torch.Tensor
    E: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    inliers: torch.Tensor
    valid: torch.Tensor


def _check_choices(kind: str, names: Sequence[str], known: Sequence[str]) -> None:
    unknown = [name for name in names if name not in known]
    if unknown:
        raise InputError(f"unknown {kind} {unknown[0]!r}; choose from {sorted(known)}")


def _net_device(net: FNNet) -> torch.device:
    parameter = next(net.parameters(), None)
    return torch.device("cpu") if parameter is None else parameter.device


def network_outputs(
    net: FNNet,
    xs: torch.Tensor,
    side: Optional[torch.Tensor] = None,
    mask: Optional[torch.Tensor] = None,
    *,
    amp: Optional[torch.dtype] = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The network's last-stage logits and essential matrix, in float32 on the CPU.

    The network runs where its parameters are (the inputs are moved there), without gradients, and under
    ``torch.autocast(dtype=amp)`` when ``amp`` is given; its eight-point runs outside autocast (FNNet does that).

    Args:
        net: the network (in eval mode for evaluation).
        xs: normalized correspondences ``[x0, y0, x1, y1]``.
        side: side channels, ``net.side_channels`` of them; ``None`` for a network without.
        mask: ``True`` for the correspondences that exist; ``None`` (or all True) for all.
        amp: autocast dtype of the network (``torch.bfloat16``, ``torch.float16``), or ``None``.

    Returns:
        ``logits`` and ``E``.

    Shape:
        - xs: :math:`(B, N, 4)`
        - side: :math:`(B, N, S)`
        - mask: :math:`(B, N)` bool
        - Output: :math:`(B, N)` and :math:`(B, 3, 3)`

    Example:
        >>> net = FNNet(side_channels=0, channels=8, clusters=4, depth=2, level2_blocks=1).eval()
        >>> logits, E = network_outputs(net, torch.rand(2, 32, 4))
        >>> logits.shape, E.shape, logits.dtype
        (torch.Size([2, 32]), torch.Size([2, 3, 3]), torch.float32)
    """
    device = _net_device(net)
    if mask is not None and bool(mask.all()):
        mask = None
    context = torch.autocast(device.type, dtype=amp) if amp is not None else contextlib.nullcontext()
    with torch.inference_mode(), context:
        out = net(xs.to(device), None if side is None else side.to(device), None if mask is None else mask.to(device))
    return out["logits"][-1].float().cpu(), out["E"][-1].float().cpu()


def _focal(K0: Optional[torch.Tensor], K1: Optional[torch.Tensor], protocol: str) -> Optional[torch.Tensor]:
    """Each pair's mean focal length (float64, CPU), or ``None`` without intrinsics under a normalized protocol."""
    if K0 is None or K1 is None:
        if PROTOCOLS[protocol]["opencv"].unit == "px":
            raise InputError(f"protocol {protocol!r} has its thresholds in pixels: pass K0 and K1 (the pairs' "
                             f"intrinsics), or use protocol='paper' (normalized thresholds)")
        return None
    return mean_focal(K0.detach().double().cpu(), K1.detach().double().cpu())


def _guided(x0: torch.Tensor, x1: torch.Tensor, logits: torch.Tensor, mask: Optional[torch.Tensor], protocol: str,
            focal: Optional[torch.Tensor], seed: int, device: torch.device):
    settings = PROTOCOLS[protocol]["opencv"]  # every family shares the protocol's threshold and unit
    config = GuidedRansacConfig(threshold_px=settings.threshold, seed=seed)
    scale = focal.to(device) if settings.unit == "px" else 1.0
    fit = config(x0.to(device), x1.to(device), logits_to_weights(logits).to(device),
                 None if mask is None else mask.to(device), focal=scale)
    return fit.E.cpu(), fit.R.cpu(), fit.t.cpu(), fit.inliers.cpu(), fit.valid.cpu()


def _robust_step(step: str, x0: torch.Tensor, x1: torch.Tensor, logits: torch.Tensor, mask: Optional[torch.Tensor],
                 protocol: str, focal: Optional[torch.Tensor], seed: int, device: torch.device,
                 pixels: Optional[tuple[torch.Tensor, ...]] = None):
    """``(E, R, t, inliers, valid)`` of ``step`` (not :data:`OWN`) on the CPU."""
    if step == "guided":
        return _guided(x0, x1, logits, mask, protocol, focal, seed, device)
    offered = logits > 0
    if mask is not None:
        offered = offered & mask.cpu()
    if pixels is None:
        fit = relative_pose(x0.cpu(), x1.cpu(), step, offered, focal=focal, protocol=protocol, seed=seed)
    else:
        fit = relative_pose_from_pixels(*(p.cpu() for p in pixels), step, offered, protocol=protocol, seed=seed)
    return fit.E, fit.R, fit.t, fit.inliers, fit.valid


def network_poses(
    net: FNNet,
    points0: torch.Tensor,
    points1: torch.Tensor,
    side: Optional[torch.Tensor] = None,
    mask: Optional[torch.Tensor] = None,
    *,
    robust: str = "guided",
    K0: Optional[torch.Tensor] = None,
    K1: Optional[torch.Tensor] = None,
    pixels: bool = False,
    protocol: str = "strong",
    seed: int = 0,
    amp: Optional[torch.dtype] = None,
) -> NetworkPoses:
    r"""The network, then one robust step, on normalized coordinates or on pixel keypoints with intrinsics.

    With ``pixels=True``, ``points0`` / ``points1`` are pixel keypoints, normalized by ``K0`` / ``K1`` for the
    network; PoseLib then gets the pixels and the cameras (:func:`kornia_fn.ransac.relative_pose_from_pixels`).
    Otherwise they are normalized coordinates, and ``K0`` / ``K1`` (optional under the ``"paper"`` protocol) only
    give each pair's focal length for the thresholds in pixels. The network and the guided RANSAC run on the
    network's device; the other estimators on the CPU. Unlike :class:`kornia_fn.FNFilter` this takes the
    network's inputs as they are (e.g. an OANet file's) and any robust step of :data:`ROBUST_STEPS` but ``"own"``.

    Args:
        net: the network, in eval mode.
        points0: points of the first image, normalized (or pixels with ``pixels=True``).
        points1: points of the second image.
        side: side channels, ``net.side_channels`` of them; ``None`` for a network without.
        mask: ``True`` for the correspondences that exist; ``None`` for all.
        robust: ``"guided"`` or a method of :data:`kornia_fn.ransac.POSE_METHODS` (on the network's inliers).
        K0: intrinsics of the first cameras.
        K1: intrinsics of the second cameras.
        pixels: the points are pixel keypoints (``K0`` and ``K1`` needed).
        protocol: ``"strong"`` or ``"paper"`` (:data:`kornia_fn.ransac.PROTOCOLS`).
        seed: seed of the robust step's sampling.
        amp: autocast dtype of the network, or ``None`` (float32).

    Returns:
        A :class:`NetworkPoses`.

    Raises:
        InputError: an unknown robust step or protocol, points not ``(B, N, 2)`` or not finite, bad intrinsics, side
            channels that do not match the network, or thresholds in pixels without intrinsics.

    Shape:
        - points0, points1: :math:`(B, N, 2)`
        - side: :math:`(B, N, S)`
        - mask: :math:`(B, N)` bool
        - K0, K1: :math:`(B, 3, 3)`
        - Output: see :class:`NetworkPoses`

    Example:
        >>> net = FNNet(side_channels=0, channels=8, clusters=4, depth=2, level2_blocks=1).eval()
        >>> K = torch.tensor([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]]).expand(2, 3, 3)
        >>> out = network_poses(net, torch.rand(2, 64, 2) * 600, torch.rand(2, 64, 2) * 400, K0=K, K1=K,
        ...                     pixels=True, robust="usac")
        >>> out.logits.shape, out.R.shape, out.valid.shape
        (torch.Size([2, 64]), torch.Size([2, 3, 3]), torch.Size([2]))
    """
    _check_choices("robust step", [robust], [s for s in ROBUST_STEPS if s != OWN])
    _check_choices("protocol", [protocol], PROTOCOLS)
    for points, name in ((points0, "points0"), (points1, "points1")):
        check_keypoints(points, name)
        if points.ndim != 3:
            raise InputError(f"{name} must have shape (B, N, 2), got {tuple(points.shape)}")
    if points0.shape != points1.shape:
        raise InputError(f"points0 and points1 must have the same shape, got {tuple(points0.shape)} and "
                         f"{tuple(points1.shape)}")
    B, N, _ = points0.shape
    for K, name in ((K0, "K0"), (K1, "K1")):
        if K is not None:
            check_intrinsics(K, name)
            if K.shape != (B, 3, 3):
                raise InputError(f"{name} must have shape ({B}, 3, 3), got {tuple(K.shape)}")
    if pixels and (K0 is None or K1 is None):
        raise InputError("pixels=True needs K0 and K1 to normalize the keypoints")
    expected_side = (B, N, net.side_channels)
    if net.side_channels and (side is None or tuple(side.shape) != expected_side):
        got = None if side is None else tuple(side.shape)
        raise InputError(f"side must have shape {expected_side} for a network of {net.side_channels} side "
                         f"channel(s), got {got}")
    if mask is not None and tuple(mask.shape) != (B, N):
        raise InputError(f"mask must have shape ({B}, {N}), got {tuple(mask.shape)}")
    focal = _focal(K0, K1, protocol)
    if pixels:
        x0, x1 = normalize_keypoints(points0, K0.to(points0)), normalize_keypoints(points1, K1.to(points1))
        pixel_inputs = (points0, points1, K0, K1)
    else:
        x0, x1, pixel_inputs = points0, points1, None
    logits, network_E = network_outputs(net, torch.cat([x0, x1], dim=-1).float(),
                                        side if net.side_channels else None, mask, amp=amp)
    E, R, t, inliers, valid = _robust_step(robust, x0, x1, logits, mask, protocol, focal, seed, _net_device(net),
                                           pixel_inputs)
    return NetworkPoses(logits, network_E, E, R, t, inliers, valid)


def evaluate_pairs(
    net: FNNet,
    batch: Mapping[str, torch.Tensor],
    steps: Sequence[str] = (OWN, "guided"),
    *,
    protocol: str = "strong",
    top_fraction: Optional[float] = 0.1,
    label_threshold: float = LABEL_THRESHOLD,
    seed: int = 0,
    amp: Optional[torch.dtype] = None,
) -> dict[str, torch.Tensor]:
    r"""Per-pair records of a batch of OANet-format pairs: pose errors and failures after each robust step, and the
    precision / recall / F-score of the network's inliers (logit > 0).

    The network runs once; each step of ``steps`` (:data:`ROBUST_STEPS`) then estimates the pose. Every value of the
    records is one number per pair, in the batch's order, so the records of several batches (or processes) are
    joined by concatenation and scored by :func:`summarize_pairs`.

    Args:
        net: the network, in eval mode; it takes ``batch["side"]`` as it is (select its channels first).
        batch: ``xs``, ``mask``, ``ys``, ``R``, ``t``, and ``side`` for a network with side channels; ``K0`` and
            ``K1`` for the ``"strong"`` protocol; ``index`` (the pairs' indices in their file) is carried over.
        steps: the robust steps to score.
        protocol: ``"strong"`` or ``"paper"``.
        top_fraction: share of correspondences (by logit) of the cheirality test of step ``"own"`` (OANet: 0.1).
        label_threshold: ground-truth inlier rule ``ys < label_threshold`` of the classification scores.
        seed: seed of the robust steps' sampling.
        amp: autocast dtype of the network, or ``None`` (float32).

    Returns:
        ``{error_key(step): (B,) degrees, failed_key(step): (B,) bool}`` for every step, ``precision``,
        ``recall``, ``f_score`` ``(B,)``, and ``index`` ``(B,)`` if the batch has one; all on the CPU.

    Raises:
        InputError: an unknown step or protocol.
        InputKeyError: the batch lacks a key the steps need.

    Example:
        >>> net = FNNet(side_channels=0, channels=8, clusters=4, depth=2, level2_blocks=1).eval()
        >>> batch = {"xs": torch.rand(2, 64, 4), "mask": torch.ones(2, 64, dtype=torch.bool), "ys": torch.rand(2, 64),
        ...          "R": torch.eye(3).expand(2, 3, 3), "t": torch.ones(2, 3, 1), "index": torch.tensor([4, 7])}
        >>> records = evaluate_pairs(net, batch, ("own", "ransac"), protocol="paper")
        >>> sorted(records)
        ['error:own', 'error:ransac', 'f_score', 'failed:own', 'failed:ransac', 'index', 'precision', 'recall']
        >>> records["error:ransac"].shape
        torch.Size([2])
    """
    _check_choices("robust step", steps, ROBUST_STEPS)
    _check_choices("protocol", [protocol], PROTOCOLS)
    needed = ["xs", "mask", "ys", "R", "t", *(["side"] if net.side_channels else [])]
    if any(step != OWN for step in steps) and PROTOCOLS[protocol]["opencv"].unit == "px":
        needed += ["K0", "K1"]
    missing = [key for key in needed if key not in batch]
    if missing:
        raise InputKeyError(f"evaluate_pairs: the batch lacks {missing} (protocol {protocol!r}, steps {list(steps)})")
    xs, mask = batch["xs"], batch["mask"]
    R_gt, t_gt = batch["R"], batch["t"]
    logits, E = network_outputs(net, xs, batch["side"] if net.side_channels else None, mask, amp=amp)
    x0, x1 = xs[..., :2], xs[..., 2:]
    records = {key: value.cpu() for key, value in
               classification_metrics_per_pair(logits, batch["ys"].cpu(), mask.cpu(), label_threshold).items()
               if key in CLASSIFICATION_KEYS}
    if "index" in batch:
        records["index"] = torch.as_tensor(batch["index"]).cpu()
    focal = _focal(batch.get("K0"), batch.get("K1"), protocol) if any(step != OWN for step in steps) else None
    for step in steps:
        if step == OWN:
            errors = pose_errors_from_essential(E, x0.cpu(), x1.cpu(), R_gt.cpu(), t_gt.cpu(), mask=mask.cpu(),
                                                top_fraction=top_fraction, scores=logits)
            failed = ~torch.isfinite(E).flatten(1).all(dim=1)
        else:
            _, R, t, _, valid = _robust_step(step, x0, x1, logits, mask, protocol, focal, seed, _net_device(net))
            errors, failed = pose_error(R, t, R_gt.cpu(), t_gt.cpu()), ~valid
        records[error_key(step)], records[failed_key(step)] = errors, failed
    return records


def join_records(shares: Sequence[Mapping[str, torch.Tensor]], keys: Optional[Sequence[str]] = None
                 ) -> dict[str, torch.Tensor]:
    r"""Records of several batches or processes (:func:`evaluate_pairs`) as one: sorted by pair ``index``, each
    pair once (the first of its copies, for a sampler that pads a split by repeating pairs).

    Args:
        shares: records with an ``index`` entry each; a share may be empty (no pairs).
        keys: the keys to join (default: those of the first share).

    Returns:
        One record per pair, ordered by ``index``.

    Raises:
        InputKeyError: a share lacks ``index`` or one of the keys.

    Example:
        >>> shares = [{"index": torch.tensor([0, 2]), "error:own": torch.tensor([1., 3.])},
        ...           {"index": torch.tensor([1, 2]), "error:own": torch.tensor([2., 3.])}]
        >>> join_records(shares)
        {'index': tensor([0, 1, 2]), 'error:own': tensor([1., 2., 3.])}
    """
    keys = list(shares[0] if keys is None else keys) if shares else list(keys or ())
    if "index" not in keys:
        keys.insert(0, "index")
    for share in shares:
        missing = [key for key in keys if key not in share]
        if missing:
            raise InputKeyError(f"join_records: a share lacks {missing}")
    if not shares:
        return {key: torch.zeros(0) for key in keys}
    joined = {key: torch.cat([share[key].reshape(-1) for share in shares]) for key in keys}
    index, order = torch.sort(joined["index"], stable=True)
    first = torch.ones_like(index, dtype=torch.bool)
    first[1:] = index[1:] != index[:-1]
    return {key: value[order][first] for key, value in joined.items()}


def summarize_pairs(records: Mapping[str, torch.Tensor], steps: Optional[Sequence[str]] = None) -> dict[str, dict]:
    r"""The metrics of per-pair records (:func:`evaluate_pairs`, concatenated), each pair counted once.

    For every step: :func:`kornia_fn.metrics.evaluate_poses` of its errors (mAP, AUC, accuracies, median error,
    failure rate), the classification scores of :func:`kornia_fn.metrics.summarize_classification` (``precision``,
    ``recall``, ``f_score``, ``f_score_per_pair``) when the records hold them, and ``failed``, the number of pairs
    without a pose. The metrics are not means of per-batch means: they are computed here, once, over all records.

    Args:
        records: per-pair values, e.g. :func:`evaluate_pairs` of every batch joined with ``torch.cat``.
        steps: the steps to summarize (default: every step in the records, in their order).

    Returns:
        ``{step: {metric: float (failed: int)}}``.

    Example:
        >>> records = {"error:own": torch.tensor([1., 7., 12., 30.]), "failed:own": torch.zeros(4, dtype=torch.bool)}
        >>> summary = summarize_pairs(records)
        >>> summary["own"]["mAP@5"], summary["own"]["failed"]
        (0.25, 0)
    """
    if steps is None:
        steps = [key.split(":", 1)[1] for key in records if key.startswith("error:")]
    classification = {}
    if all(key in records for key in CLASSIFICATION_KEYS):
        classification = {k: float(v) for k, v in summarize_classification(dict(records)).items()}
    summary = {}
    for step in steps:
        if error_key(step) not in records:
            raise InputKeyError(f"summarize_pairs: the records hold no errors of step {step!r}")
        summary[step] = {**evaluate_poses(records[error_key(step)]), **classification,
                         "failed": int(records[failed_key(step)].sum())}
    return summary
