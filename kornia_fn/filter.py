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

import difflib
import math
import numbers
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Optional, Union

import torch
from torch import nn

from .checks import check_batch_indexes, check_intrinsics, check_keypoints, check_network_config, check_side
from .errors import InputError, InputKeyError, InputTypeError
from .geometry import (
    MIN_CORRESPONDENCES,
    eight_point_is_degenerate,
    normalize_keypoints,
    pose_from_essential,
)
from .model import FNNet, logits_to_weights
from .pretrained import DEFAULT_WEIGHTS, load_checkpoint
from .intrinsics import extent_intrinsics, image_size_intrinsics, mean_focal
from .ransac import (
    MIN_POINTS,
    FundamentalRansacConfig,
    GuidedRansacConfig,
    fundamental_from_normalized,
    poselib_available,
    relative_pose_from_pixels,
)

__all__ = ["FNFilter", "FilterBatch", "MODES", "PairLayout", "ROBUST_STEPS", "SIDE_INFO", "SIDE_INPUT_WEIGHTS", "SIDE_INFO_NAMES", "fn_filter", "prepare_batch"]

#: What FNFilter estimates: ``"essential"`` (E, F, R, t; needs K0, K1), ``"fundamental"`` (F in pixels only, no
#: intrinsics), or ``"auto"``: essential when the input has K0 and K1, fundamental when it has neither.
MODES = ("auto", "essential", "fundamental")

#: The image-size keys of F mode: ``image_size0/1`` hold ``(width, height)``, ``hw0/hw1`` hold ``(height, width)``.
IMAGE_SIZE_KEYS = {"image_size": "(width, height)", "hw": "(height, width)"}

#: The side inputs FNFilter can feed the network, and what each one must hold.
SIDE_INFO = {
    "ratio": "Lowe's ratio d1 / d2 in [0, 1] of the two nearest descriptors (SIFT + match_snn / match_smnn)",
    "mutual": "1 for a mutual nearest neighbour, else 0",
    "confidence": "a matcher's own confidence in [0, 1] (e.g. KF.LoFTR's 'confidence')",
}
SIDE_INFO_NAMES = tuple(SIDE_INFO)

#: Value range of each side input; a value outside it means the input holds something else.
_SIDE_RANGE = {"ratio": (0.0, 1.0), "mutual": (0.0, 1.0), "confidence": (0.0, 1.0)}

#: Scores that matchers write into their dicts and that are none of the side inputs above.
_OTHER_SCORES = {
    "confidence": "a matcher's confidence (KF.LoFTR); from KF.LocalFeatureMatcher with DescriptorMatcher('snn' or "
                  "'smnn') it is 1 - Lowe's ratio: pass data['ratio'] = 1 - data['confidence'] (and, for 'smnn', "
                  "data['mutual'] = torch.ones_like(data['confidence']))",
    "scores": "a matcher's match score (LightGlue), not Lowe's ratio",
    "dists": "descriptor distances, not Lowe's ratio",
}

Pretrained = Union[bool, str, Path]
Robust = Union[str, None, GuidedRansacConfig]

#: The robust steps FNFilter can end with, by name (``robust=None``: the network's own weighted eight-point).
ROBUST_STEPS = ("auto", "guided", "poselib", None)

#: ``FNFilter(pretrained=True)`` holds both shipped networks: these weights for an input dict that carries all of
#: their side inputs (SIFT's ``ratio`` and ``mutual``), :data:`~kornia_fn.pretrained.DEFAULT_WEIGHTS` otherwise.
SIDE_INPUT_WEIGHTS = "sift"

#: The outputs with one value per correspondence; the others have one per pair.
_PER_MATCH = ("logits", "weights", "inliers", "network_inliers")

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


class PairLayout(NamedTuple):
    """How the caller laid out the pairs, to give the per-correspondence outputs back in that layout.

    ``kind`` is ``"flat"`` (a matching dict: match ``i`` sits at ``(batch_indexes[i], slots[i])`` of the padded
    batch), ``"batched"`` (``(B, N, 2)``: the batch as given) or ``"unbatched"`` (``(N, 2)``: one pair, batch
    dimension added).
    """

    kind: str
    batch_indexes: Optional[torch.Tensor] = None
    slots: Optional[torch.Tensor] = None


class FilterBatch(NamedTuple):
    """The input of :class:`FNFilter`, validated and normalized by :func:`prepare_batch`.

    Attributes:
        keypoints0, keypoints1: pixel keypoints padded into one batch, in the geometry dtype (float64 for float64
            input, else float32).
        mask: True for the matches that exist.
        K0, K1: the intrinsics that normalize the keypoints, one per pair: the caller's in the essential mode, the
            pseudo-intrinsics of the image sizes or of the keypoints' extent in the fundamental mode.
        side: the side inputs the network takes, stacked on the last dimension, or None.
        mode: ``"essential"`` or ``"fundamental"``, decided once.
        layout: the caller's pair layout.
        out_dtype: the keypoints' dtype, which the outputs come back in.

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)`
        - K0, K1: :math:`(B, 3, 3)`
        - side: :math:`(B, N, S)`
    """

    keypoints0: torch.Tensor
    keypoints1: torch.Tensor
    mask: torch.Tensor
    K0: torch.Tensor
    K1: torch.Tensor
    side: Optional[torch.Tensor]
    mode: str
    layout: PairLayout
    out_dtype: torch.dtype


#: Every key FNFilter reads from its input dict.
#: LightGlue's keys that FNFilter reads; its dict also holds ``matches0``, ``matching_scores0``, ..., which are
#: no misspellings of them.
_INDEX_MATCH_KEYS = ("matches", "scores")
KNOWN_KEYS = ("keypoints0", "keypoints1", "K0", "K1", "batch_indexes", *_INDEX_MATCH_KEYS,
              *(f"{prefix}{index}" for prefix in IMAGE_SIZE_KEYS for index in (0, 1)), *SIDE_INFO)


def _from_numpy(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with its numpy arrays as tensors (hloc's HDF5 files, OpenCV): the rest of the checks see tensors."""
    import numpy as np

    return {key: torch.from_numpy(np.ascontiguousarray(value)) if isinstance(value, np.ndarray) else value
            for key, value in data.items()}


def _index_pairs(matches: Any, name: str, sizes: tuple[int, int]) -> torch.Tensor:
    """Checked index pairs ``(M, 2)`` into keypoint sets of ``sizes``."""
    if not isinstance(matches, torch.Tensor) or matches.ndim != 2 or matches.shape[-1] != 2:
        shape = tuple(matches.shape) if isinstance(matches, torch.Tensor) else type(matches).__name__
        raise InputError(f"FNFilter: {name} must be index pairs (M, 2) into keypoints0, keypoints1 (LightGlue's "
                         f"'matches'), got {shape}.")
    if matches.dtype.is_floating_point or matches.dtype.is_complex or matches.dtype == torch.bool:
        raise InputTypeError(f"FNFilter: {name} must hold integer indexes, got {matches.dtype}.")
    for column, size in enumerate(sizes):
        if matches.numel() and (int(matches[:, column].min()) < 0 or int(matches[:, column].max()) >= size):
            raise InputError(f"FNFilter: {name}[:, {column}] indexes keypoints{column}, which holds {size} keypoints; "
                             f"got indexes in [{int(matches[:, column].min())}, {int(matches[:, column].max())}].")
    return matches.long()


def _from_index_matches(data: Mapping[str, Any]) -> dict[str, Any]:
    """LightGlue's layout (keypoints and ``matches`` index pairs) as matched keypoints: ``(M, 2)`` for one pair,
    the flat layout with ``batch_indexes`` for a batch; ``scores`` concatenated alike."""
    if "batch_indexes" in data:
        raise InputError("FNFilter: give either 'matches' (index pairs into keypoints0/1, LightGlue) or "
                         "'batch_indexes' (matched keypoints, LoFTR / LocalFeatureMatcher), not both.")
    kp0, kp1, matches = data["keypoints0"], data["keypoints1"], data["matches"]
    for name, kp in (("keypoints0", kp0), ("keypoints1", kp1)):
        if not isinstance(kp, torch.Tensor) or kp.ndim not in (2, 3) or kp.shape[-1] != 2:
            shape = tuple(kp.shape) if isinstance(kp, torch.Tensor) else type(kp).__name__
            raise InputError(f"FNFilter: with 'matches', {name} must be the keypoints (N, 2) or (B, N, 2) the "
                             f"matcher was given, got {shape}.")
    if kp0.ndim != kp1.ndim or (kp0.ndim == 3 and kp0.shape[0] != kp1.shape[0]):
        raise InputError(f"FNFilter: keypoints0 {tuple(kp0.shape)} and keypoints1 {tuple(kp1.shape)} hold different "
                         "numbers of pairs.")
    out = {key: value for key, value in data.items() if key != "matches"}
    scores = data.get("scores")
    if isinstance(scores, (list, tuple)):
        out["scores"] = torch.cat(list(scores))
    if kp0.ndim == 2:
        if isinstance(matches, (list, tuple)) and len(matches) == 1:  # LightGlue's list of one pair
            matches = matches[0]
        pairs = _index_pairs(matches, "matches", (kp0.shape[0], kp1.shape[0]))
        out["keypoints0"], out["keypoints1"] = kp0[pairs[:, 0]], kp1[pairs[:, 1]]
        return out
    per_pair = list(matches) if isinstance(matches, (list, tuple)) else [matches]
    if len(per_pair) != kp0.shape[0]:
        raise InputError(f"FNFilter: 'matches' holds the index pairs of {len(per_pair)} pairs for keypoints of "
                         f"{kp0.shape[0]} pairs; give a list of B tensors (M_b, 2), as LightGlue's 'matches'.")
    pairs = [_index_pairs(m, f"matches[{b}]", (kp0.shape[1], kp1.shape[1])) for b, m in enumerate(per_pair)]
    out["keypoints0"] = torch.cat([kp0[b, m[:, 0]] for b, m in enumerate(pairs)])
    out["keypoints1"] = torch.cat([kp1[b, m[:, 1]] for b, m in enumerate(pairs)])
    out["batch_indexes"] = torch.cat([torch.full((m.shape[0],), b, dtype=torch.long, device=kp0.device)
                                      for b, m in enumerate(pairs)])
    return out


def _check_ratio_source(data: Mapping[str, Any], side_info: tuple[str, ...]) -> None:
    """LightGlue's ``scores`` beside a ``ratio`` are most likely the same numbers: in [0, 1], and no Lowe ratio."""
    if "ratio" in side_info and "ratio" in data and "scores" in data:
        raise InputError("FNFilter: the input holds 'ratio' and a matcher's 'scores' (LightGlue); LightGlue gives no "
                         "Lowe ratio, and its scores taken as one mislead the 'sift' network. For LightGlue use "
                         "FNFilter(pretrained='any'), which takes coordinates only; for SIFT ratios drop 'scores'.")


def _check_misspelled_keys(data: Mapping[str, Any]) -> None:
    """An unknown key that looks like a known one (``batch_index``, ``ratios``, ``k0``) is an error: read as
    absent, it would silently change the result (two concatenated pairs read as one)."""
    known_lower = {key.lower(): key for key in KNOWN_KEYS if key not in _INDEX_MATCH_KEYS}
    for key in data:
        if not isinstance(key, str) or key in KNOWN_KEYS:
            continue
        close = difflib.get_close_matches(key.lower(), known_lower, n=1, cutoff=0.85)
        if close and known_lower[close[0]] not in data:
            raise InputKeyError(f"FNFilter: unknown input key {key!r}; did you mean {known_lower[close[0]]!r}? "
                                f"The keys FNFilter reads are {list(KNOWN_KEYS)}.")


def _checked_mode(mode: str) -> str:
    if mode not in MODES:
        raise InputError(f"FNFilter: unknown mode={mode!r}; choose from {list(MODES)}.")
    return mode


def _decide_mode(data: Mapping[str, Any], mode: str) -> str:
    """The mode of this input, ``"essential"`` or ``"fundamental"``; an error when its keys are missing."""
    _checked_mode(mode)
    fundamental = mode == "fundamental" or (mode == "auto" and not any(key in data for key in ("K0", "K1")))
    needed = ("keypoints0", "keypoints1") if fundamental else ("keypoints0", "keypoints1", "K0", "K1")
    missing = [key for key in needed if key not in data]
    if missing:
        uncalibrated = (" For uncalibrated images leave out both K0 and K1 (mode='auto') or use "
                        "FNFilter(mode='fundamental'): F only, no pose.") if mode != "fundamental" else ""
        raise InputKeyError(
            f"FNFilter(mode={mode!r}): the input dict has no {missing} (keys: {sorted(data)}); it needs "
            "'keypoints0', 'keypoints1'" + ("" if fundamental else " and the pixel intrinsics 'K0', 'K1' (add "
                                            "them to a matcher's output dict).") + uncalibrated
        )
    return "fundamental" if fundamental else "essential"


def _image_sizes(data: Mapping[str, Any], num_pairs: Optional[int]) -> Optional[tuple[torch.Tensor, torch.Tensor]]:
    """F mode's ``(width, height)`` of both images from ``image_size0/1`` or ``hw0/hw1``, float64 ``(B, 2)`` (a
    ``(2,)`` size is repeated for the ``num_pairs`` pairs, or kept ``(1, 2)`` when ``num_pairs`` is None), or
    ``None`` when the input has neither (the keypoints' extent is used)."""
    given = [prefix for prefix in IMAGE_SIZE_KEYS if f"{prefix}0" in data or f"{prefix}1" in data]
    if not given:
        return None
    if len(given) > 1:
        raise InputError("FNFilter: give the image sizes as image_size0/1 (width, height) or as hw0/hw1 "
                         "(height, width), not both.")
    prefix = given[0]
    sizes = []
    for index in (0, 1):
        key = f"{prefix}{index}"
        if key not in data:
            raise InputKeyError(f"FNFilter: the input has {prefix}{1 - index} but no {key}; give both images' sizes "
                                f"{IMAGE_SIZE_KEYS[prefix]}.")
        raw = data[key]
        if isinstance(raw, str) or (isinstance(raw, torch.Tensor) and (raw.is_complex() or raw.is_meta)):
            raise InputTypeError(f"FNFilter: {key} must hold {IMAGE_SIZE_KEYS[prefix]} as numbers, shape (2,) or "
                                 f"(B, 2), got {raw!r}.")
        try:
            value = torch.as_tensor(raw, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as error:
            raise InputTypeError(f"FNFilter: {key} must hold {IMAGE_SIZE_KEYS[prefix]} as numbers, shape (2,) or "
                                 f"(B, 2), got {type(raw).__name__} ({error}).") from None
        if value.ndim not in (1, 2) or value.shape[-1] != 2:
            raise InputError(f"FNFilter: {key} must hold {IMAGE_SIZE_KEYS[prefix]} per pair, shape (2,) or (B, 2); "
                             f"got {tuple(value.shape)}.")
        if not bool(torch.isfinite(value).all()) or not bool((value > 0).all()):
            raise InputError(f"FNFilter: {key} must be positive image sizes in pixels, got {value.tolist()}.")
        value = value if prefix == "image_size" else value.flip(-1)
        if value.ndim == 1:
            value = value[None] if num_pairs is None else value.expand(num_pairs, 2)  # 0 pairs: (0, 2)
        if num_pairs is not None and value.shape[0] != num_pairs:
            raise InputError(f"FNFilter: {key} holds {value.shape[0]} sizes for {num_pairs} pairs.")
        sizes.append(value)
    return sizes[0], sizes[1]


def _side_tensor(data: Mapping[str, Any], side_info: tuple[str, ...], shape: torch.Size) -> Optional[torch.Tensor]:
    """The side inputs ``side_info``, read by name and stacked ``shape + (S,)``, or None when there are none."""
    missing = [name for name in side_info if name not in data]
    if missing:
        raise InputKeyError(_missing_side_message(side_info, missing, data))
    if not side_info:
        return None
    values = []
    for name in side_info:
        value = data[name]
        check_side(value, name, shape)
        low, high = _SIDE_RANGE[name]
        if value.numel() and (float(value.min()) < low or float(value.max()) > high):
            raise InputError(
                f"FNFilter: side input {name!r} must be {SIDE_INFO[name]}; got values in "
                f"[{float(value.min()):.3g}, {float(value.max()):.3g}]."
            )
        values.append(value.to(torch.float64 if value.dtype == torch.float64 else torch.float32))
    return torch.stack(values, dim=-1)


def _missing_side_message(side_info: tuple[str, ...], missing: list[str], data: Mapping[str, Any]) -> str:
    wanted = "; ".join(f"{name!r}: {SIDE_INFO[name]}" for name in side_info)
    others = [f"{key!r} is {meaning}" for key, meaning in _OTHER_SCORES.items() if key in data and key not in side_info]
    return (
        f"FNFilter: this network takes the side inputs {side_info} ({wanted}) and the input has no {missing}"
        + (f"; {', '.join(others)}" if others else "")
        + ". For matches without them (LoFTR, LightGlue, ORB, ...) use FNFilter(pretrained='any'), which takes "
        "coordinates only."
    )


def _batched_intrinsics(K: torch.Tensor, name: str, num_pairs: int, dtype: torch.dtype) -> torch.Tensor:
    """Checked intrinsics ``(3, 3)`` or ``(B, 3, 3)`` as ``(num_pairs, 3, 3)`` in ``dtype``."""
    if K.ndim == 2:
        K = K.expand(num_pairs, 3, 3)
    if K.shape[0] != num_pairs:
        raise InputError(f"FNFilter: {name} holds {K.shape[0]} cameras for {num_pairs} pairs.")
    return K.to(dtype)


def _geometry_dtype(dtype: torch.dtype) -> torch.dtype:
    """float64 input stays float64; every other float (16-bit included) runs the geometry in float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def _flat_slots(batch_indexes: torch.Tensor, num_pairs: int) -> tuple[torch.Tensor, int]:
    """The slot of each flat match in a padded ``(num_pairs, n_max)`` batch (its rank within its pair), and
    ``n_max``."""
    counts = torch.bincount(batch_indexes, minlength=num_pairs)
    n_max = max(int(counts.max()) if counts.numel() else 0, 1)
    order = torch.argsort(batch_indexes, stable=True)
    starts = torch.cumsum(counts, 0) - counts
    slots = torch.empty_like(batch_indexes)
    slots[order] = torch.arange(batch_indexes.numel(), device=batch_indexes.device) - starts[batch_indexes[order]]
    return slots, n_max


def prepare_batch(data: Mapping[str, Any], side_info: tuple[str, ...] = (), mode: str = "auto") -> FilterBatch:
    r"""Validate :class:`FNFilter`'s input dict once and normalize it into one padded batch.

    Every check of the input runs here, and every error names the key at fault. The mode is decided here, once:
    ``"essential"`` with ``K0``, ``K1``, ``"fundamental"`` without them (or as ``mode`` forces).

    Args:
        data: the dict :class:`FNFilter` takes (keypoints, intrinsics or image sizes, side inputs).
        side_info: the side inputs to read, a sub-sequence of :data:`SIDE_INFO_NAMES`.
        mode: one of :data:`MODES`.

    Returns:
        The normalized batch.

    Raises:
        InputError: a key is missing or a value is wrong (its subclasses :class:`~kornia_fn.errors.InputKeyError`
            and :class:`~kornia_fn.errors.InputTypeError` for a missing key or a wrong type).

    Shape:
        - the input: as :class:`FNFilter` takes it
        - the output: see :class:`FilterBatch`

    Example:
        >>> K = torch.tensor([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> batch = prepare_batch({"keypoints0": torch.rand(5, 2) * 480, "keypoints1": torch.rand(5, 2) * 480,
        ...                        "batch_indexes": torch.tensor([0, 0, 1, 1, 1]), "K0": K, "K1": K})
        >>> batch.keypoints0.shape, batch.mask.tolist(), batch.mode, batch.layout.kind
        (torch.Size([2, 3, 2]), [[True, True, False], [True, True, True]], 'essential', 'flat')
    """
    if not isinstance(data, Mapping):
        raise InputTypeError(
            f"FNFilter takes one dict {{'keypoints0', 'keypoints1', 'K0', 'K1', ...}}, got {type(data).__name__}: "
            "call fn({'keypoints0': kp0, 'keypoints1': kp1, 'K0': K0, 'K1': K1})."
        )
    _check_misspelled_keys(data)
    data = _from_numpy(data)
    if "matches" in data and "keypoints0" in data and "keypoints1" in data:
        data = _from_index_matches(data)
    _check_ratio_source(data, side_info)
    mode = _decide_mode(data, mode)
    fundamental = mode == "fundamental"
    kp0, kp1 = data["keypoints0"], data["keypoints1"]
    flat = "batch_indexes" in data
    check_keypoints(kp0, "keypoints0", flat=flat)
    check_keypoints(kp1, "keypoints1", flat=flat)
    K0 = K1 = sizes = None
    if flat:
        if kp0.shape != kp1.shape:
            raise InputError(f"FNFilter: keypoints0 {tuple(kp0.shape)} and keypoints1 {tuple(kp1.shape)} differ.")
        if fundamental:
            sizes = _image_sizes(data, None)  # (B, 2) sizes state the number of pairs, like (B, 3, 3) intrinsics
            per_pair = sizes is not None and any(torch.as_tensor(data[f"{prefix}0"]).ndim == 2
                                                 for prefix in IMAGE_SIZE_KEYS if f"{prefix}0" in data)
            if sizes is not None and sizes[0].shape[0] != sizes[1].shape[0]:
                raise InputError(f"FNFilter: the image sizes of image 0 and 1 hold {sizes[0].shape[0]} and "
                                 f"{sizes[1].shape[0]} pairs.")
            stated = sizes[0].shape[0] if per_pair else None
        else:
            K0 = data["K0"]
            check_intrinsics(K0, "K0")
            stated = K0.shape[0] if K0.ndim == 3 else None
        batch_indexes = check_batch_indexes(data["batch_indexes"], kp0.shape[0], stated)
        num_pairs = stated if stated is not None else (int(batch_indexes.max()) + 1 if batch_indexes.numel() else 1)
        if sizes is not None and sizes[0].shape[0] != num_pairs:
            sizes = tuple(size[:1].expand(num_pairs, 2) for size in sizes)
        flat_side = _side_tensor(data, side_info, kp0.shape[:1])
        slots, n_max = _flat_slots(batch_indexes, num_pairs)

        def to_padded(values: torch.Tensor) -> torch.Tensor:
            padded = values.new_zeros((num_pairs, n_max) + values.shape[1:])
            return padded.index_put((batch_indexes, slots), values)

        mask = to_padded(torch.ones_like(batch_indexes, dtype=torch.bool))
        side = None if flat_side is None else to_padded(flat_side)
        kp0, kp1 = to_padded(kp0), to_padded(kp1)
        layout = PairLayout("flat", batch_indexes, slots)
    else:
        if kp0.shape != kp1.shape:
            raise InputError(
                f"FNFilter: keypoints0 {tuple(kp0.shape)} and keypoints1 {tuple(kp1.shape)} "
                "must have the same shape (one row per match)."
            )
        unbatched = kp0.ndim == 2
        side = _side_tensor(data, side_info, kp0.shape[:-1])
        sizes = _image_sizes(data, 1 if unbatched else kp0.shape[0]) if fundamental else None
        if unbatched:
            if not fundamental:
                for name in ("K0", "K1"):
                    if isinstance(data[name], torch.Tensor) and data[name].ndim == 3:
                        raise InputError(f"FNFilter: unbatched keypoints (N, 2) take unbatched intrinsics (3, 3); "
                                         f"{name} is {tuple(data[name].shape)}.")
            if sizes is not None and any(torch.as_tensor(data[key]).ndim == 2 for key in data
                                         if key[:-1] in IMAGE_SIZE_KEYS and key[-1:] in "01"):
                raise InputError("FNFilter: unbatched keypoints (N, 2) take one image size (2,) per image.")
            kp0, kp1 = kp0[None], kp1[None]
            side = None if side is None else side[None]
        if not fundamental:
            K0 = data["K0"]
            check_intrinsics(K0, "K0")
        mask = torch.ones(kp0.shape[:2], dtype=torch.bool, device=kp0.device)
        layout = PairLayout("unbatched" if unbatched else "batched")
    num_pairs = kp0.shape[0]
    out_dtype, device = kp0.dtype, kp0.device
    dtype = _geometry_dtype(out_dtype)
    kp0, kp1 = kp0.to(dtype), kp1.to(dtype)
    if fundamental:
        if sizes is not None:
            K0, K1 = (image_size_intrinsics(size.to(device)).to(dtype) for size in sizes)
        else:
            K0, K1 = extent_intrinsics(kp0, mask), extent_intrinsics(kp1, mask)
    else:
        K1 = data["K1"]
        check_intrinsics(K1, "K1")
    K0 = _batched_intrinsics(K0, "K0", num_pairs, dtype)
    K1 = _batched_intrinsics(K1, "K1", num_pairs, dtype)
    return FilterBatch(kp0, kp1, mask, K0, K1, side, mode, layout, out_dtype)


def _to_caller_layout(out: dict[str, torch.Tensor], layout: PairLayout) -> dict[str, torch.Tensor]:
    """The outputs of a padded batch in the caller's layout: flat matches, the batch, or one pair."""
    if layout.kind == "flat":
        per_match = {key: out[key][layout.batch_indexes, layout.slots] for key in _PER_MATCH}
        return {**out, **per_match}
    if layout.kind == "unbatched":
        return {key: value[0] for key, value in out.items()}
    return out


class _NetworkResult(NamedTuple):
    """The network on the pairs that have enough matches (``run``): normalized keypoints, last-stage logits and E
    (in the fundamental mode: F of the normalized keypoints)."""

    run: torch.Tensor
    x0: torch.Tensor
    x1: torch.Tensor
    logits: torch.Tensor
    E: torch.Tensor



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
            (:func:`~kornia_fn.ransac.relative_pose_from_pixels`, 1 px, the ``"strong"`` protocol's settings) on the
            network's inliers (on every match of a pair with fewer than five), pair by pair on the CPU.
            ``"guided"`` (or a :class:`~kornia_fn.ransac.GuidedRansacConfig`): :func:`~kornia_fn.ransac.guided_ransac`,
            minimal samples drawn in proportion to the weights, five-point, MSAC with a threshold of 1 px over the
            mean focal length, local optimization, a final Levenberg-Marquardt refinement of the pose; batched in
            torch, on the network's device, not differentiable. ``None``: the network's own differentiable weighted
            eight-point (training, fine-tuning). ``"auto"`` (default) for pretrained weights: ``"poselib"`` for
            input on the CPU when PoseLib imports (better on real images, docs/results.md), ``"guided"`` on CUDA or
            without PoseLib; ``None`` for random weights. The output's ``"robust"`` (and :attr:`last_robust`) says
            which step ran: ``"poselib"``, ``"guided"`` or ``"none"``. The fundamental mode always runs the guided
            step (or none).
        mode: what to estimate, one of :data:`MODES`. ``"essential"``: ``E``, ``F``, ``R``, ``t`` from the
            intrinsics ``K0``, ``K1`` (an input without them is an error). ``"fundamental"``: uncalibrated images,
            only ``F`` in pixels (:mod:`kornia_fn.ransac.fundamental`; ``K0``, ``K1`` are ignored if given). ``"auto"``
            (default): essential when the input has ``K0`` and ``K1``, fundamental when it has neither.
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
        pair whose outputs are not finite, or one whose inliers are degenerate for the eight-point (identical or
        collinear points); its ``E``, ``F``, ``R``, ``t`` are NaN. Unbatched input gives unbatched output, in
        the keypoints' dtype. ``mode`` (a string) says which mode ran: ``"essential"`` or ``"fundamental"``;
        ``robust`` (a string) which robust step.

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
    """

    def __init__(
        self,
        pretrained: Pretrained = False,
        side_info: tuple[str, ...] = (),
        logit_threshold: float = 0.0,
        model: Optional[FNNet] = None,
        robust: Robust = "auto",
        mode: str = "auto",
        **model_kwargs: Any,
    ) -> None:
        super().__init__()
        self.mode = _checked_mode(mode)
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
        #: What the last call ran: the weights' name (``"any"``, ``"sift"``, a checkpoint path, None for random
        #: weights) and the robust step (``"poselib"``, ``"guided"``, None), also the output's ``"robust"``.
        self.last_weights: Optional[str] = None
        self.last_robust: Optional[str] = None
        if pretrained is not False:
            self.eval()

    def forward(self, data: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Filter the matches of ``data``; see the class docstring for its keys and the outputs."""
        name, model, side_info = self._choose_network(data)
        batch = prepare_batch(data, side_info, self.mode)
        step = self.robust_rule and ("guided" if batch.mode == "fundamental"
                                     else _robust_step(self.robust_rule, batch.keypoints0.device))
        out = self._filter(batch, model, step)
        self.last_weights, self.last_robust = name, step
        return {**_to_caller_layout(out, batch.layout), "mode": batch.mode, "robust": step or "none"}

    def _choose_network(self, data: Mapping[str, Any]) -> tuple[Optional[str], FNNet, tuple[str, ...]]:
        """The weights' name, network and side inputs for ``data``: :attr:`side_model` when it is held and
        ``data`` carries every one of its side inputs, else :attr:`model`."""
        if self.side_model is not None and isinstance(data, Mapping) \
                and all(name in data for name in self.side_model_info):
            return SIDE_INPUT_WEIGHTS, self.side_model, self.side_model_info
        return self.weights_name, self.model, self.side_info

    def _filter(self, batch: FilterBatch, model: FNNet, step: Optional[str]) -> dict[str, torch.Tensor]:
        """Network and robust step on a padded batch; pairs with too few matches are left out and marked invalid."""
        num_pairs, n = batch.mask.shape
        dtype, device = batch.keypoints0.dtype, batch.keypoints0.device
        valid = torch.zeros(num_pairs, dtype=torch.bool, device=device)
        logits = torch.zeros(num_pairs, n, dtype=dtype, device=device)
        matrices = {key: torch.full((num_pairs,) + shape, float("nan"), dtype=dtype, device=device)
                    for key, shape in _MODE_MATRICES[batch.mode].items()}
        robust_inliers = torch.zeros(num_pairs, n, dtype=torch.bool, device=device)
        net = self._network(batch, (batch.mask.sum(dim=1) >= MIN_CORRESPONDENCES).nonzero()[:, 0], model)
        if net is not None:
            run, sub_mask = net.run, batch.mask[net.run]
            with torch.autocast(device.type, enabled=False):  # only the network runs under a caller's autocast
                fit = self._fit_essential if batch.mode == "essential" else self._fit_fundamental
                fitted, support = fit(batch, net, step)
                checked = tuple(fitted[key] for key in _CHECKED_MATRICES if key in fitted)
                sub_valid = self._is_sound(net.logits, checked, net.x0, net.x1, support, sub_mask)
            if step is not None:
                robust_inliers = robust_inliers.index_put((run,), support)
            valid = valid.index_put((run,), sub_valid)
            logits = logits.index_put((run,), net.logits)
            matrices = {key: value.index_put((run,), fitted[key].to(dtype)) for key, value in matrices.items()}
        bad = ~valid[:, None, None]
        matrices = {key: torch.where(bad, torch.full_like(value, float("nan")), value)
                    for key, value in matrices.items()}
        real = batch.mask & valid[:, None]
        logits = torch.where(real, logits, torch.zeros_like(logits))
        weights = logits_to_weights(logits)
        network_inliers = (logits > self.logit_threshold) & real
        inliers = network_inliers if step is None else robust_inliers & real
        out = {key: value.to(batch.out_dtype) for key, value in {"logits": logits, "weights": weights, **matrices}.items()}
        return {**out, "inliers": inliers, "network_inliers": network_inliers, "valid": valid}

    def _network(self, batch: FilterBatch, run: torch.Tensor, model: FNNet) -> Optional[_NetworkResult]:
        """FN-Net on the pairs ``run`` of the batch that the eight-point can solve, or None when there is none.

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
        net = model(xs, side, None if bool(sub_mask.all()) else sub_mask)
        return _NetworkResult(run, x0, x1, net["logits"][-1].to(dtype), net["E"][-1].to(dtype))

    def _fit_essential(self, batch: FilterBatch, net: _NetworkResult,
                       step: Optional[str]) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """E, F, R, t and the supporting correspondences: the robust step's, or the network's own E."""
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
                    # the network's inliers, or every match of a pair with fewer than the five-point needs
                    offered = (logits > self.logit_threshold) & mask
                    offered = torch.where((offered.sum(dim=1) >= MIN_POINTS)[:, None], offered, mask)
                    fit = relative_pose_from_pixels(batch.keypoints0[net.run], batch.keypoints1[net.run], K0, K1,
                                                    "poselib", offered, threshold=self.robust.threshold_px)
                else:
                    weights = torch.where(torch.isfinite(logits), logits_to_weights(logits), 0.0)
                    fit = self.robust(x0, x1, weights, mask, focal=mean_focal(K0, K1))
            E, R, t = fit.E.to(E.dtype), fit.R.to(E.dtype), fit.t.to(E.dtype)
            support = fit.inliers & fit.valid[:, None]
        return {"E": E, "F": fundamental_from_normalized(E, K0, K1), "R": R, "t": t}, support

    def _fit_fundamental(self, batch: FilterBatch, net: _NetworkResult,
                         step: Optional[str]) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """F in pixels and its support, from the guided step or the network's own (differentiable) F."""
        logits, F_normalized = net.logits, net.E
        mask, K0, K1 = batch.mask[net.run], batch.K0[net.run], batch.K1[net.run]
        if step is None:
            return {"F": fundamental_from_normalized(F_normalized, K0, K1)}, logits_to_weights(logits) > 0
        with torch.no_grad():
            weights = torch.where(torch.isfinite(logits), logits_to_weights(logits), 0.0)
            fit = FundamentalRansacConfig.like(self.robust)(batch.keypoints0[net.run], batch.keypoints1[net.run],
                                                            weights, mask)
        return {"F": fit.F.to(F_normalized.dtype)}, fit.inliers & fit.valid[:, None]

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
    through it.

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
