"""Batches of OANet pairs with different numbers of correspondences: padded with a mask, or subsampled.

:func:`collate_pairs` stacks :class:`kornia_fn.data.oanet.OANetPairs` items, either padded with a mask (default:
no match is ever dropped) or randomly subsampled to the batch's smallest count (OANet's way). Training's data
modules and ``kornia-fn evaluate`` batch with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Optional

import torch

__all__ = ["COLLATE_MODES", "collate_pairs"]

#: The two ways :func:`collate_pairs` reconciles pairs of different sizes.
COLLATE_MODES: tuple[str, ...] = ("pad", "subsample")

Pair = dict[str, Any]
Batch = dict[str, torch.Tensor]


def _subsample_indices(n: int, size: int, generator: Optional[torch.Generator]) -> torch.Tensor:
    """``size`` distinct indices out of ``n``, random, in increasing order (all of them when ``size >= n``)."""
    if size >= n:
        return torch.arange(n)
    return torch.randperm(n, generator=generator)[:size].sort().values


def _pair_generator(seed: int, index: int) -> torch.Generator:
    """A generator that depends only on ``(seed, index)``: the same pair is subsampled alike in every epoch."""
    return torch.Generator().manual_seed((int(seed) * 1_000_003 + int(index)) % (2**63))


def _target_length(sizes: Sequence[int], mode: str, num_correspondences: Optional[int]) -> int:
    """The batch's common length: max size (pad) or min size (subsample), capped at ``num_correspondences``."""
    length = max(sizes) if mode == "pad" else min(sizes)
    return length if num_correspondences is None else min(length, num_correspondences)


def collate_pairs(
    items: Sequence[Optional[Pair]],
    mode: str = "pad",
    num_correspondences: Optional[int] = None,
    generator: Optional[torch.Generator] = None,
    seed: Optional[int] = None,
) -> Optional[Batch]:
    """Stacks :class:`OANetPairs` items with different numbers of correspondences into one batch.

    ``None`` items (pairs skipped by ``on_error="skip"``) are dropped; a batch with no item left is ``None``
    (the training module skips it). Use it in a DataLoader through :func:`functools.partial`.

    * ``mode="pad"`` (default): every pair is zero-padded to the batch's largest ``N``; ``mask`` is ``False``
      on padding. Nothing is dropped, unless ``num_correspondences`` is given: then pairs longer than it are
      randomly subsampled to it and the batch is padded to ``min(largest N, num_correspondences)``.
    * ``mode="subsample"``: OANet's behaviour, every pair randomly subsampled to the batch's smallest ``N`` (or
      to ``num_correspondences`` when smaller); ``mask`` is all ``True``.

    Args:
        items: dataset items (dicts) or ``None``.
        mode: ``"pad"`` or ``"subsample"``.
        num_correspondences: optional cap on the correspondences kept per pair.
        generator: random source for the subsampling (``None``: torch's global one, which DataLoader seeds per
            worker).
        seed: if given, each pair is subsampled with a generator seeded by ``(seed, index)`` instead, so the same
            pair gives the same subset every epoch (used for validation); overrides ``generator``.

    Returns:
        ``None`` or a dict: ``xs`` (B, N, 4), ``ys`` (B, N), ``labels`` (B, N) bool, ``side`` (B, N, S),
        ``mask`` (B, N) bool, ``R`` (B, 3, 3), ``t`` (B, 3, 1), ``K0``, ``K1`` (B, 3, 3),
        ``num_correspondences`` (B,) long (real correspondences per pair) and ``index`` (B,) long.

    Example:
        >>> def item(n, index):
        ...     return {"xs": torch.zeros(n, 4), "ys": torch.zeros(n), "labels": torch.ones(n, dtype=torch.bool),
        ...             "side": torch.zeros(n, 0), "R": torch.eye(3), "t": torch.zeros(3, 1), "K0": torch.eye(3),
        ...             "K1": torch.eye(3), "index": index}
        >>> batch = collate_pairs([item(5, 0), None, item(3, 1)])
        >>> batch["xs"].shape, batch["mask"].sum(dim=1).tolist()
        (torch.Size([2, 5, 4]), [5, 3])
    """
    if mode not in COLLATE_MODES:
        raise ValueError(f"collate mode must be one of {COLLATE_MODES}, got {mode!r}")
    if num_correspondences is not None and num_correspondences < 1:
        raise ValueError(f"num_correspondences must be >= 1 or None, got {num_correspondences}")
    kept = [item for item in items if item is not None]
    if not kept:
        return None
    length = _target_length([item["xs"].shape[0] for item in kept], mode, num_correspondences)
    batch_size, side_channels = len(kept), kept[0]["side"].shape[1]
    xs = torch.zeros(batch_size, length, 4)
    ys = torch.zeros(batch_size, length)
    labels = torch.zeros(batch_size, length, dtype=torch.bool)
    side = torch.zeros(batch_size, length, side_channels)
    mask = torch.zeros(batch_size, length, dtype=torch.bool)
    counts = torch.zeros(batch_size, dtype=torch.long)
    for b, item in enumerate(kept):
        rng = _pair_generator(seed, item["index"]) if seed is not None else generator
        keep = _subsample_indices(item["xs"].shape[0], length, rng)
        n = keep.numel()
        xs[b, :n] = item["xs"][keep]
        ys[b, :n] = item["ys"][keep]
        labels[b, :n] = item["labels"][keep]
        side[b, :n] = item["side"][keep]
        mask[b, :n] = True
        counts[b] = n
    return {
        "xs": xs,
        "ys": ys,
        "labels": labels,
        "side": side,
        "mask": mask,
        "R": torch.stack([item["R"] for item in kept]),
        "t": torch.stack([item["t"] for item in kept]),
        "K0": torch.stack([item["K0"] for item in kept]),
        "K1": torch.stack([item["K1"] for item in kept]),
        "num_correspondences": counts,
        "index": torch.tensor([int(item["index"]) for item in kept], dtype=torch.long),
    }
