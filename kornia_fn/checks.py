"""Input checks at the library's boundary: a bad input fails here, with a message that names it."""

from __future__ import annotations

from typing import Any, Mapping, Optional

import torch

from .errors import InputError, InputTypeError

__all__ = [
    "MAX_KEYPOINT_COORDINATE",
    "MAX_SKEW_PX",
    "ROTATION_TOLERANCE",
    "check_batch_indexes",
    "check_eight_point_inputs",
    "check_intrinsics",
    "check_keypoints",
    "check_network_config",
    "check_rotation",
    "check_side",
    "check_translation",
]

#: How far a rotation may be from orthonormal (largest entry of ``|R R^T - I|``) and its determinant from 1: loose
#: enough for float32 files and poses from other tools, far below what a zero or scaled matrix gives.
ROTATION_TOLERANCE = 1e-2

#: The largest keypoint coordinate (in absolute value) the filter takes: far beyond any image. One coordinate far
#: outside the image dominates the network's context normalization (its variance over the pair), and from about
#: 1e17 px the squares overflow float32, so the whole pair's features collapse and the pose comes out wrong.
MAX_KEYPOINT_COORDINATE = 1e6

#: The largest skew ``K[0, 1]`` (and ``K[1, 0]``, zero in any pinhole camera) taken, in pixels, as zero. Keypoints are
#: normalized by ``fx, fy, cx, cy`` only (as Kornia's ``normalize_points_with_intrinsics`` and COLMAP's camera
#: models do): a skew ``s`` moves a normalized point by ``s * y / fx``, at most ``s`` pixels within the field of
#: view, far below the 1 px threshold at this bound.
MAX_SKEW_PX = 1e-2


def _check_tensor(x: Any, name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise InputTypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}.")
    if x.is_meta:
        raise InputTypeError(f"{name} is a meta tensor (a shape without values): pass a tensor on the CPU or a GPU.")


def _check_float(x: torch.Tensor, name: str) -> None:
    _check_tensor(x, name)
    if not x.is_floating_point():
        raise InputTypeError(f"{name} must be a floating-point tensor (float16/32/64), got {x.dtype}.")


def _check_finite(x: torch.Tensor, name: str) -> None:
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise InputError(f"{name} contains {bad} NaN or inf value(s).")


def check_keypoints(x: torch.Tensor, name: str, flat: bool = False) -> None:
    """Float, finite keypoints ``(M, 2)`` when ``flat``, else ``(N, 2)`` or ``(B, N, 2)``, within
    :data:`MAX_KEYPOINT_COORDINATE` pixels.

    Example:
        >>> check_keypoints(torch.tensor([[320.0, 1e5]]), "keypoints0")
        >>> check_keypoints(torch.tensor([[320.0, 1e30]]), "keypoints0")
        Traceback (most recent call last):
        ...
        kornia_fn.errors.InputError: keypoints0 holds a coordinate of 1e+30 px; keypoints must lie within +-1e+06 px ...
    """
    _check_float(x, name)
    if flat:
        if x.ndim != 2 or x.shape[-1] != 2:
            raise InputError(f"{name} must have shape (M, 2) beside batch_indexes, got {tuple(x.shape)}.")
    elif x.ndim not in (2, 3) or x.shape[-1] != 2:
        raise InputError(f"{name} must have shape (B, N, 2) or (N, 2), got {tuple(x.shape)}.")
    _check_finite(x, name)
    largest = float(x.detach().abs().amax()) if x.numel() else 0.0
    if largest > MAX_KEYPOINT_COORDINATE:
        raise InputError(
            f"{name} holds a coordinate of {largest:.3g} px; keypoints must lie within +-{MAX_KEYPOINT_COORDINATE:.0e} "
            "px (far beyond any image: such a point would dominate the network's normalization and, from about "
            "1e17 px, overflow float32 and give a wrong pose)."
        )


def check_intrinsics(K: torch.Tensor, name: str) -> None:
    """Float, finite pinhole intrinsics ``(3, 3)`` or ``(B, 3, 3)`` with positive focal lengths, no skew (within
    :data:`MAX_SKEW_PX`) and last row 0 0 1.

    Example:
        >>> check_intrinsics(torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]), "K0")
        >>> check_intrinsics(torch.tensor([[500.0, 3.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]), "K0")
        Traceback (most recent call last):
        ...
        kornia_fn.errors.InputError: K0 has a skew K[0, 1] of 3 px; ...
    """
    _check_float(K, name)
    if K.ndim not in (2, 3) or K.shape[-2:] != (3, 3):
        raise InputError(f"{name} must have shape (B, 3, 3) or (3, 3), got {tuple(K.shape)}.")
    _check_finite(K, name)
    focal = torch.stack([K[..., 0, 0], K[..., 1, 1]], dim=-1)
    if bool((focal <= 0).any()):
        raise InputError(f"{name} is singular or invalid: focal lengths K[0, 0], K[1, 1] must be > 0, got {focal.tolist()}.")
    last_row = K[..., 2, :]
    expected = torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device)
    if not bool(torch.isclose(last_row, expected.expand_as(last_row)).all()):
        raise InputError(f"{name} must be pinhole intrinsics with last row [0, 0, 1], got {last_row.tolist()}.")
    _check_no_skew(K, name)


def _check_no_skew(K: torch.Tensor, name: str) -> None:
    if not K.numel():  # a batch of no pairs
        return
    below = float(K[..., 1, 0].detach().abs().amax())
    if below > MAX_SKEW_PX:
        raise InputError(f"{name} has K[1, 0] = {below:.3g}; pinhole intrinsics are upper triangular (K[1, 0] = 0).")
    skew = float(K[..., 0, 1].detach().abs().amax())
    if skew > MAX_SKEW_PX:
        raise InputError(
            f"{name} has a skew K[0, 1] of {skew:.3g} px; kornia_fn normalizes keypoints by fx, fy, cx, cy only (the "
            f"skew would be ignored and the pose come out wrong), so it must be 0 (within {MAX_SKEW_PX} px). For a "
            "skewed camera pass the keypoints mapped through K' K^-1, with K' = K without its skew, and K'."
        )


def check_side(x: torch.Tensor, name: str, shape: torch.Size) -> None:
    """Side information with one finite value per match."""
    _check_tensor(x, f"side information {name!r}")
    if x.is_complex():
        raise InputTypeError(f"side information {name!r} must be real (bool, integer or float), got {x.dtype}.")
    if x.shape != shape:
        raise InputError(f"side information {name!r} must have shape {tuple(shape)} (one per match), got {tuple(x.shape)}.")
    _check_finite(x.float(), f"side information {name!r}")


def check_eight_point_inputs(
    x0: torch.Tensor, x1: torch.Tensor, weights: torch.Tensor, mask: Optional[torch.Tensor], min_correspondences: int
) -> None:
    """Float points ``x0``, ``x1`` ``(B, N, 2)`` with ``N >= min_correspondences``, real ``weights`` and an optional
    bool ``mask`` ``(B, N)``: shapes and dtypes only (values are not read, so nothing waits for the device)."""
    for name, x in (("x0", x0), ("x1", x1)):
        _check_float(x, name)
        if x.ndim != 3 or x.shape[-1] != 2 or x.shape[1] < min_correspondences:
            raise InputError(f"{name} must have shape (B, N, 2) with N >= {min_correspondences}, got {tuple(x.shape)}.")
    if x1.shape != x0.shape:
        raise InputError(f"x0 {tuple(x0.shape)} and x1 {tuple(x1.shape)} must have the same shape (one row per match).")
    for name, x in (("weights", weights), ("mask", mask)):
        if name == "mask" and x is None:
            continue
        if not isinstance(x, torch.Tensor):
            raise InputTypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}.")
        if x.shape != x0.shape[:2]:
            raise InputError(f"{name} must have shape (B, N) = {tuple(x0.shape[:2])} (one per match), got {tuple(x.shape)}.")
    if weights.is_complex():
        raise InputTypeError(f"weights must be real, got {weights.dtype}.")
    if mask is not None and mask.dtype != torch.bool:
        raise InputTypeError(f"mask must be a bool tensor (True for the matches that exist), got {mask.dtype}.")


def check_batch_indexes(batch_indexes: torch.Tensor, num_matches: int, num_pairs: Optional[int]) -> torch.Tensor:
    """Integer pair indices ``(M,)`` in ``[0, num_pairs)``, returned as int64.

    Any integer dtype is accepted (bool is not: it would read as a mask). With ``num_pairs=None`` (one pair of
    intrinsics for every pair) the pairs are ``0 .. max``, and each of them must hold a match: a gap means the
    indexes and the intrinsics disagree, so pass ``(B, 3, 3)`` intrinsics to state the number of pairs.
    """
    if not isinstance(batch_indexes, torch.Tensor):
        raise InputTypeError(f"batch_indexes must be an integer torch.Tensor, got {type(batch_indexes).__name__}.")
    _check_tensor(batch_indexes, "batch_indexes")
    if batch_indexes.dtype == torch.bool or batch_indexes.is_floating_point() or batch_indexes.is_complex():
        raise InputTypeError(f"batch_indexes must be an integer tensor (one pair index per match), got {batch_indexes.dtype}.")
    if batch_indexes.shape != (num_matches,):
        raise InputError(f"batch_indexes must have shape ({num_matches},) (one per match), got {tuple(batch_indexes.shape)}.")
    indexes = batch_indexes.long()
    if not num_matches:
        return indexes
    low, high = int(indexes.min()), int(indexes.max())
    if low < 0 or (num_pairs is not None and high >= num_pairs):
        bound = f"[0, {num_pairs}) for {num_pairs} pair(s) of intrinsics" if num_pairs is not None else "[0, inf)"
        raise InputError(f"batch_indexes must lie in {bound}, got values in [{low}, {high}].")
    if num_pairs is None:
        present = torch.unique(indexes)
        # The first pairs without a match lie among the first len(present) + 10 indexes: never count up to `high`.
        candidates = torch.arange(min(high + 1, present.numel() + 10), device=indexes.device)
        empty = candidates[~torch.isin(candidates, present)].tolist()
        if empty:
            raise InputError(
                f"batch_indexes run up to {high} but pair(s) {empty[:10]} have no match; with one (3, 3) intrinsics "
                "for every pair the number of pairs is unknown: pass K0, K1 as (B, 3, 3)."
            )
    return indexes


def check_rotation(R: torch.Tensor, name: str) -> None:
    """A finite rotation matrix ``(3, 3)`` or ``(B, 3, 3)``: orthonormal with determinant +1, within
    :data:`ROTATION_TOLERANCE`.

    Example:
        >>> check_rotation(torch.eye(3), "R")
        >>> check_rotation(torch.zeros(3, 3), "R")
        Traceback (most recent call last):
        ...
        kornia_fn.errors.InputError: R is not a rotation: R R^T differs from the identity by 1 and det R is 0 ...
    """
    _check_float(R, name)
    if R.ndim not in (2, 3) or R.shape[-2:] != (3, 3):
        raise InputError(f"{name} must have shape (3, 3) or (B, 3, 3), got {tuple(R.shape)}.")
    _check_finite(R, name)
    R = R.double()
    gap = float((R @ R.transpose(-1, -2) - torch.eye(3, dtype=R.dtype, device=R.device)).abs().amax())
    determinant = torch.linalg.det(R)
    if gap > ROTATION_TOLERANCE or float((determinant - 1).abs().amax()) > ROTATION_TOLERANCE:
        shown = f"{float(determinant):.3g}" if not determinant.ndim else str([round(d, 3) for d in determinant.tolist()])
        raise InputError(
            f"{name} is not a rotation: R R^T differs from the identity by {gap:.3g} and det R is {shown} "
            f"(a rotation has R R^T = I and det R = 1, within {ROTATION_TOLERANCE})."
        )


def check_translation(t: torch.Tensor, name: str) -> None:
    """A finite, non-zero translation ``(3,)``, ``(3, 1)``, ``(B, 3)`` or ``(B, 3, 1)``: a zero translation has
    no direction, so the essential matrix and the translation error are undefined.

    Example:
        >>> check_translation(torch.tensor([0.0, 0.0, 1.0]), "t")
        >>> check_translation(torch.zeros(3, 1), "t")
        Traceback (most recent call last):
        ...
        kornia_fn.errors.InputError: t is zero: a translation without length has no direction (the essential matrix is undefined).
    """
    _check_float(t, name)
    if t.ndim > 3 or (t.shape[-1:] != (3,) and t.shape[-2:] != (3, 1)):
        raise InputError(f"{name} must have shape (3,), (3, 1), (B, 3) or (B, 3, 1), got {tuple(t.shape)}.")
    _check_finite(t, name)
    if not bool((t.reshape(-1, 3).norm(dim=-1) > 0).all()):
        raise InputError(f"{name} is zero: a translation without length has no direction (the essential matrix is "
                         "undefined).")


#: The network's size arguments and the least value each may take.
_NETWORK_SIZES = {"side_channels": 0, "channels": 1, "clusters": 1, "depth": 2, "stages": 1, "level2_blocks": 0}


def check_network_config(config: Mapping[str, Any], where: str) -> None:
    """The size arguments of :class:`~kornia_fn.model.FNNet` in ``config`` are integers in range (``None`` or a
    positive integer for ``shrinkage_hidden``); ``where`` names the source in the message.

    Example:
        >>> check_network_config({"channels": 16, "clusters": 4}, "FNFilter")
        >>> check_network_config({"channels": 0}, "FNFilter")
        Traceback (most recent call last):
        ...
        kornia_fn.errors.InputError: FNFilter: channels must be an integer >= 1, got 0.
    """
    for key, least in _NETWORK_SIZES.items():
        if key in config:
            value = config[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise InputError(f"{where}: {key} must be an integer >= {least}, got {value!r}.")
    hidden = config.get("shrinkage_hidden")
    if hidden is not None and (isinstance(hidden, bool) or not isinstance(hidden, int) or hidden < 1):
        raise InputError(f"{where}: shrinkage_hidden must be None or an integer >= 1, got {hidden!r}.")
