r"""What :class:`~kornia_fn.filter.FNFilter` reads: the checks at its boundary, once, and the normalized batch.

:func:`prepare_batch` takes the input dict in any of its layouts (a Kornia matching dict with ``batch_indexes``,
keypoint tensors ``(B, N, 2)`` or ``(N, 2)``, KF.LightGlue's raw output with ``matches``; numpy arrays converted),
validates every key once (shapes, dtypes, finiteness, intrinsics, side inputs, misspelled keys), decides the mode
(essential with ``K0``, ``K1``; fundamental without) and returns a :class:`FilterBatch`: padded keypoints, mask,
intrinsics, side inputs and the :class:`PairLayout` that :func:`to_caller_layout` uses to give the outputs back in
the caller's layout.
"""

from __future__ import annotations

import difflib
from typing import Any, Mapping, NamedTuple, Optional

import torch

from .checks import check_batch_indexes, check_intrinsics, check_keypoints, check_side
from .errors import InputError, InputKeyError, InputTypeError
from .intrinsics import extent_intrinsics, image_size_intrinsics

__all__ = ["IMAGE_SIZE_KEYS", "KNOWN_KEYS", "MODES", "SIDE_INFO", "SIDE_INFO_NAMES", "SIDE_INFO_RANGES", "FilterBatch", "PairLayout",
           "checked_mode", "prepare_batch", "to_caller_layout"]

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
SIDE_INFO_RANGES = {"ratio": (0.0, 1.0), "mutual": (0.0, 1.0), "confidence": (0.0, 1.0)}
#: The side inputs that are flags: their only values (the network was trained on nothing in between).
SIDE_INFO_FLAGS = ("mutual",)

#: Scores that matchers write into their dicts and that are none of the side inputs above.
_OTHER_SCORES = {
    "confidence": "a matcher's confidence (KF.LoFTR); from KF.LocalFeatureMatcher with DescriptorMatcher('snn' or "
                  "'smnn') it is 1 - Lowe's ratio: pass data['ratio'] = 1 - data['confidence'] (and, for 'smnn', "
                  "data['mutual'] = torch.ones_like(data['confidence']))",
    "scores": "a matcher's match score (LightGlue), not Lowe's ratio",
    "dists": "descriptor distances, not Lowe's ratio",
}

#: The outputs with one value per correspondence; the others have one per pair.
_PER_MATCH = ("logits", "weights", "inliers", "network_inliers")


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
        side_info: their names, in that order.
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
    side_info: tuple[str, ...] = ()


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


def checked_mode(mode: str) -> str:
    if mode not in MODES:
        raise InputError(f"FNFilter: unknown mode={mode!r}; choose from {list(MODES)}.")
    return mode


def _decide_mode(data: Mapping[str, Any], mode: str) -> str:
    """The mode of this input, ``"essential"`` or ``"fundamental"``; an error when its keys are missing."""
    checked_mode(mode)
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
        if name not in SIDE_INFO_FLAGS and not value.is_floating_point():
            raise InputError(f"FNFilter: side input {name!r} must be floating point, {SIDE_INFO[name]}; got "
                             f"{value.dtype}.")
        low, high = SIDE_INFO_RANGES[name]
        if value.numel() and (float(value.min()) < low or float(value.max()) > high):
            raise InputError(
                f"FNFilter: side input {name!r} must be {SIDE_INFO[name]}; got values in "
                f"[{float(value.min()):.3g}, {float(value.max()):.3g}]."
            )
        if name in SIDE_INFO_FLAGS:
            between = value[(value != 0) & (value != 1)]
            if between.numel():
                raise InputError(
                    f"FNFilter: side input {name!r} is a flag, {SIDE_INFO[name]}; got {between.numel()} value(s) "
                    f"between, e.g. {float(between[0]):.3g}."
                )
        values.append(value.to(torch.float64 if value.dtype == torch.float64 else torch.float32))
    return torch.stack(values, dim=-1)


def _check_unused_side(data: Mapping[str, Any], side_info: tuple[str, ...], shape: torch.Size) -> None:
    """SIFT's ``ratio`` and ``mutual`` checked as side inputs though the network does not take them: the
    verification decision reads them (its distinctive matches, :func:`kornia_fn.sfm.verification.distinct_matches`)."""
    if "ratio" in data and "mutual" in data:
        _side_tensor(data, tuple(name for name in ("ratio", "mutual") if name not in side_info), shape)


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
        _check_unused_side(data, side_info, kp0.shape[:1])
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
        _check_unused_side(data, side_info, kp0.shape[:-1])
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
    return FilterBatch(kp0, kp1, mask, K0, K1, side, mode, layout, out_dtype, tuple(side_info))


def to_caller_layout(out: dict[str, torch.Tensor], layout: PairLayout) -> dict[str, torch.Tensor]:
    """The outputs of a padded batch in the caller's layout: flat matches, the batch, or one pair."""
    if layout.kind == "flat":
        per_match = {key: out[key][layout.batch_indexes, layout.slots] for key in _PER_MATCH}
        return {**out, **per_match}
    if layout.kind == "unbatched":
        return {key: value[0] for key, value in out.items()}
    return out
