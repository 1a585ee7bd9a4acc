"""`FNFilter`: FN-Net as a drop-in filter for Kornia's matchers.

Input, in one of three layouts, plus the pixel intrinsics of both cameras:

- a matching dict of :class:`kornia.feature.LoFTR` / :class:`kornia.feature.LocalFeatureMatcher`: ``keypoints0``,
  ``keypoints1`` ``(M, 2)``, ``batch_indexes`` ``(M,)`` and optionally ``confidence`` ``(M,)``: several pairs
  concatenated without padding;
- keypoint tensors ``(B, N, 2)``;
- keypoint tensors ``(N, 2)`` of one pair.

The keypoints are normalized by the intrinsics, padded into one batch with a mask (no match is dropped), run
through :class:`~kornia_fn.model.FNNet`, and the per-correspondence outputs come back in the caller's layout.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Optional, Union

import torch
from torch import nn

from .checks import check_intrinsics, check_keypoints, check_side, check_batch_indexes
from .geometry import MIN_CORRESPONDENCES, normalize_keypoints, pose_from_essential
from .model import FNNet, logits_to_weights
from .pretrained import load_checkpoint

__all__ = ["FNFilter", "SIDE_INFO_NAMES", "fn_filter"]

#: Side information FNFilter can feed the network, in the order of the network's side channels.
SIDE_INFO_NAMES = ("ratio", "mutual", "confidence")

Pretrained = Union[bool, str, Path]


def _as_batched_intrinsics(K: torch.Tensor, name: str, num_pairs: int) -> torch.Tensor:
    check_intrinsics(K, name)
    if K.ndim == 2:
        K = K.expand(num_pairs, 3, 3)
    if K.shape[0] != num_pairs:
        raise ValueError(f"FNFilter: {name} holds {K.shape[0]} cameras for {num_pairs} pairs.")
    return K


def _fundamental_from_essential(E: torch.Tensor, K0: torch.Tensor, K1: torch.Tensor) -> torch.Tensor:
    F = torch.linalg.inv(K1).transpose(1, 2) @ E @ torch.linalg.inv(K0)
    return F / F.flatten(1).norm(dim=1).clamp_min(torch.finfo(F.dtype).tiny)[:, None, None]


class FNFilter(nn.Module):
    r"""Learned outlier rejection and relative pose for Kornia matches, differentiable end to end.

    Args:
        pretrained: ``False`` for random weights, ``True`` for the weights shipped in the package, or a path to
            a checkpoint saved by :func:`kornia_fn.pretrained.save_checkpoint` or by ``kornia-fn fit``. A
            checkpoint also sets the network's configuration and side information.
        side_info: which side inputs the network takes, a sub-sequence of :data:`SIDE_INFO_NAMES`. Ignored when a
            checkpoint says otherwise.
        logit_threshold: a correspondence is an inlier when its final-stage logit exceeds this (0 is OANet's
            rule, i.e. weight > 0).
        model: an :class:`~kornia_fn.model.FNNet` to wrap instead of building one.
        **model_kwargs: passed to :class:`~kornia_fn.model.FNNet` when neither ``model`` nor a checkpoint is
            given.

    Returns:
        A dict with ``logits``, ``weights`` (in [0, 1)) and ``inliers`` (bool), per correspondence in the
        caller's layout (flat and aligned with ``batch_indexes`` for dict input); ``E`` :math:`(B, 3, 3)` in
        normalized camera coordinates, ``F`` :math:`(B, 3, 3)` in pixels (both unit Frobenius norm,
        :math:`x_1^\top E x_0 = 0`), ``R`` :math:`(B, 3, 3)` and ``t`` :math:`(B, 3, 1)` with
        :math:`X_1 = R X_0 + t` chosen by the cheirality test on the inliers, and ``valid`` :math:`(B,)`. A
        pair with fewer than 8 correspondences is not run: its ``valid`` is False, its weights are 0, its
        inliers False and its ``E``, ``F``, ``R``, ``t`` NaN. Unbatched input gives unbatched output.

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`, :math:`(N, 2)` or, in a dict, :math:`(M, 2)`
        - K0, K1: :math:`(B, 3, 3)` or :math:`(3, 3)` for every pair
        - ratio, mutual, confidence: :math:`(B, N)`, :math:`(N,)` or :math:`(M,)`

    Example:
        >>> fn = FNFilter(channels=16, clusters=4, level2_blocks=1).eval()
        >>> K = torch.tensor([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> out = fn(torch.rand(2, 100, 2) * 480, torch.rand(2, 100, 2) * 480, K, K)
        >>> out["weights"].shape, out["inliers"].dtype, out["R"].shape
        (torch.Size([2, 100]), torch.bool, torch.Size([2, 3, 3]))
    """

    def __init__(
        self,
        pretrained: Pretrained = False,
        side_info: tuple[str, ...] = (),
        logit_threshold: float = 0.0,
        model: Optional[FNNet] = None,
        **model_kwargs: Any,
    ) -> None:
        super().__init__()
        side_info = tuple(side_info)
        if pretrained is not False:
            if model is not None or model_kwargs:
                raise ValueError("FNFilter: pass either pretrained weights or a model / model arguments, not both.")
            model, side_info = load_checkpoint(pretrained)
        elif model is None:
            model = FNNet(side_channels=len(side_info), **model_kwargs)
        unknown = [name for name in side_info if name not in SIDE_INFO_NAMES]
        if unknown:
            raise ValueError(f"FNFilter: unknown side_info {unknown}; choose from {SIDE_INFO_NAMES}.")
        if len(side_info) != model.side_channels:
            raise ValueError(
                f"FNFilter: side_info {side_info} names {len(side_info)} inputs but the network takes "
                f"{model.side_channels} side channels."
            )
        self.model = model
        self.side_info = side_info
        self.logit_threshold = logit_threshold

    def forward(
        self,
        keypoints0: Union[torch.Tensor, Mapping[str, torch.Tensor]],
        keypoints1: Optional[torch.Tensor] = None,
        K0: Optional[torch.Tensor] = None,
        K1: Optional[torch.Tensor] = None,
        *,
        ratio: Optional[torch.Tensor] = None,
        mutual: Optional[torch.Tensor] = None,
        confidence: Optional[torch.Tensor] = None,
    ) -> dict[str, torch.Tensor]:
        """Filter matches; see the class docstring. A dict input is ``fn(matches, K0, K1)``."""
        if isinstance(keypoints0, Mapping):
            if keypoints1 is not None:  # fn(matches, K0, K1): the intrinsics arrive one slot early
                if K0 is not None and K1 is not None:
                    raise ValueError("FNFilter: a matching dict takes two intrinsics, fn(matches, K0, K1).")
                K0, K1 = (keypoints1, K0) if K1 is None else (keypoints1, K1)
            return self._forward_dict(keypoints0, K0, K1, ratio, mutual, confidence)
        if keypoints1 is None or K0 is None or K1 is None:
            raise ValueError("FNFilter: keypoint input needs keypoints0, keypoints1, K0 and K1.")
        sides = {"ratio": ratio, "mutual": mutual, "confidence": confidence}
        return self._forward_tensors(keypoints0, keypoints1, K0, K1, sides)

    def _side_tensor(self, sides: Mapping[str, Optional[torch.Tensor]], shape: torch.Size) -> Optional[torch.Tensor]:
        """Side inputs the network takes, stacked ``shape + (S,)``; others given (e.g. LoFTR's confidence) are unused."""
        missing = [name for name in self.side_info if sides.get(name) is None]
        if missing:
            raise ValueError(f"FNFilter: the network takes side information {self.side_info}; missing {missing}.")
        if not self.side_info:
            return None
        values = []
        for name in self.side_info:
            value = sides[name]
            check_side(value, name, shape)
            values.append(value)
        return torch.stack(values, dim=-1)

    def _forward_tensors(
        self,
        keypoints0: torch.Tensor,
        keypoints1: torch.Tensor,
        K0: torch.Tensor,
        K1: torch.Tensor,
        sides: Mapping[str, Optional[torch.Tensor]],
    ) -> dict[str, torch.Tensor]:
        check_keypoints(keypoints0, "keypoints0")
        check_keypoints(keypoints1, "keypoints1")
        if keypoints0.shape != keypoints1.shape:
            raise ValueError(
                f"FNFilter: keypoints0 {tuple(keypoints0.shape)} and keypoints1 {tuple(keypoints1.shape)} "
                "must have the same shape (one row per match)."
            )
        unbatched = keypoints0.ndim == 2
        if unbatched:
            if K0.ndim == 3 or K1.ndim == 3:
                raise ValueError("FNFilter: unbatched keypoints (N, 2) take unbatched intrinsics (3, 3).")
            keypoints0, keypoints1 = keypoints0[None], keypoints1[None]
            sides = {k: (None if v is None else v[None]) for k, v in sides.items()}
        side = self._side_tensor(sides, keypoints0.shape[:2])
        num_pairs, n = keypoints0.shape[:2]
        K0 = _as_batched_intrinsics(K0, "K0", num_pairs).to(keypoints0.dtype)
        K1 = _as_batched_intrinsics(K1, "K1", num_pairs).to(keypoints0.dtype)
        mask = torch.ones(num_pairs, n, dtype=torch.bool, device=keypoints0.device)
        out = self._run(keypoints0, keypoints1, K0, K1, side, mask)
        if unbatched:
            out = {key: value[0] for key, value in out.items()}
        return out

    def _forward_dict(
        self,
        matches: Mapping[str, torch.Tensor],
        K0: Optional[torch.Tensor],
        K1: Optional[torch.Tensor],
        ratio: Optional[torch.Tensor],
        mutual: Optional[torch.Tensor],
        confidence: Optional[torch.Tensor],
    ) -> dict[str, torch.Tensor]:
        for key in ("keypoints0", "keypoints1", "batch_indexes"):
            if key not in matches:
                raise KeyError(
                    f"FNFilter: the matching dict has no {key!r} (keys: {sorted(matches)}); expected the output of "
                    "kornia.feature.LoFTR or LocalFeatureMatcher."
                )
        if K0 is None or K1 is None:
            raise ValueError("FNFilter: a matching dict needs the intrinsics: fn(matches, K0, K1).")
        kp0, kp1, batch_indexes = matches["keypoints0"], matches["keypoints1"], matches["batch_indexes"]
        check_keypoints(kp0, "keypoints0", flat=True)
        check_keypoints(kp1, "keypoints1", flat=True)
        if kp0.shape != kp1.shape:
            raise ValueError(f"FNFilter: keypoints0 {tuple(kp0.shape)} and keypoints1 {tuple(kp1.shape)} differ.")
        num_pairs = K0.shape[0] if K0.ndim == 3 else (int(batch_indexes.max()) + 1 if batch_indexes.numel() else 1)
        check_batch_indexes(batch_indexes, kp0.shape[0], num_pairs)
        if confidence is None:
            confidence = matches.get("confidence")
        flat_side = self._side_tensor(
            {"ratio": ratio, "mutual": mutual, "confidence": confidence}, kp0.shape[:1]
        )
        # Scatter the flat matches into a padded (B, N_max) batch: slot = rank of the match within its pair.
        counts = torch.bincount(batch_indexes, minlength=num_pairs)
        n_max = max(int(counts.max()) if counts.numel() else 0, 1)
        order = torch.argsort(batch_indexes, stable=True)
        starts = torch.cumsum(counts, 0) - counts
        slots = torch.empty_like(batch_indexes)
        slots[order] = torch.arange(batch_indexes.numel(), device=kp0.device) - starts[batch_indexes[order]]

        def to_padded(values: torch.Tensor) -> torch.Tensor:
            padded = values.new_zeros((num_pairs, n_max) + values.shape[1:])
            return padded.index_put((batch_indexes, slots), values)

        mask = to_padded(torch.ones_like(batch_indexes, dtype=torch.bool))
        side = None if flat_side is None else to_padded(flat_side)
        K0 = _as_batched_intrinsics(K0, "K0", num_pairs).to(kp0.dtype)
        K1 = _as_batched_intrinsics(K1, "K1", num_pairs).to(kp0.dtype)
        out = self._run(to_padded(kp0), to_padded(kp1), K0, K1, side, mask)
        for key in ("logits", "weights", "inliers"):
            out[key] = out[key][batch_indexes, slots]
        return out

    def _run(
        self,
        keypoints0: torch.Tensor,
        keypoints1: torch.Tensor,
        K0: torch.Tensor,
        K1: torch.Tensor,
        side: Optional[torch.Tensor],
        mask: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """Network and pose on a padded batch; pairs with too few matches are left out and marked invalid."""
        num_pairs, n = keypoints0.shape[:2]
        dtype, device = keypoints0.dtype, keypoints0.device
        valid = mask.sum(dim=1) >= MIN_CORRESPONDENCES
        logits = torch.zeros(num_pairs, n, dtype=dtype, device=device)
        nan = torch.full((num_pairs, 3, 3), float("nan"), dtype=dtype, device=device)
        E, F, R = nan.clone(), nan.clone(), nan.clone()
        t = torch.full((num_pairs, 3, 1), float("nan"), dtype=dtype, device=device)
        run = valid.nonzero()[:, 0]
        if run.numel():
            x0 = normalize_keypoints(keypoints0[run], K0[run])
            x1 = normalize_keypoints(keypoints1[run], K1[run])
            sub_mask = mask[run]
            net_mask = None if bool(sub_mask.all()) else sub_mask
            sub_side = None if side is None else side[run]
            net_dtype = next(self.model.parameters()).dtype
            xs = torch.cat([x0, x1], dim=-1).to(net_dtype)
            net = self.model(xs, None if sub_side is None else sub_side.to(net_dtype), net_mask)
            sub_logits = net["logits"][-1].to(dtype)
            sub_E = net["E"][-1].to(dtype)
            inliers = (sub_logits > self.logit_threshold) & sub_mask
            # The cheirality vote uses the inliers, or every match of a pair that has none.
            vote = torch.where(inliers.any(dim=1, keepdim=True), inliers, sub_mask)
            sub_R, sub_t, _ = pose_from_essential(sub_E, x0, x1, vote)
            logits = logits.index_put((run,), sub_logits)
            E = E.index_put((run,), sub_E)
            F = F.index_put((run,), _fundamental_from_essential(sub_E, K0[run], K1[run]))
            R = R.index_put((run,), sub_R.to(dtype))
            t = t.index_put((run,), sub_t.to(dtype))
        real = mask & valid[:, None]
        weights = torch.where(real, logits_to_weights(logits), torch.zeros_like(logits))
        inliers = (logits > self.logit_threshold) & real
        return {"logits": logits, "weights": weights, "inliers": inliers, "E": E, "F": F, "R": R, "t": t, "valid": valid}


def fn_filter(
    model: FNFilter,
    keypoints0: Union[torch.Tensor, Mapping[str, torch.Tensor]],
    keypoints1: Optional[torch.Tensor] = None,
    K0: Optional[torch.Tensor] = None,
    K1: Optional[torch.Tensor] = None,
    **side: Optional[torch.Tensor],
) -> dict[str, torch.Tensor]:
    r"""Functional form of :class:`FNFilter`: ``fn_filter(filter, keypoints0, keypoints1, K0, K1, ratio=...)``.

    Runs ``model`` in evaluation mode under :func:`torch.inference_mode` (no gradients); call the module itself
    to train through it.

    Example:
        >>> fn = FNFilter(channels=16, clusters=4, level2_blocks=1)
        >>> K = torch.eye(3)
        >>> fn_filter(fn, torch.rand(100, 2), torch.rand(100, 2), K, K)["inliers"].shape
        torch.Size([100])
    """
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            return model(keypoints0, keypoints1, K0, K1, **side)
    finally:
        model.train(was_training)
