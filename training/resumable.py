"""Exact resume: a training DataLoader whose order is a function of (seed, epoch) and that resumes mid-epoch
exactly, and checkpoints written atomically, so a killed run resumes from a whole ``last.ckpt``.

Lightning saves a loader's ``state_dict`` in every checkpoint when the loader has one, and hands it back on
``--ckpt_path``. The state is the epoch and the number of batches already delivered in it, so a resumed run
sees the same remaining batches in the same order as the uninterrupted run. Under DDP every process takes its
own strided share of the epoch's permutation (set ``trainer.use_distributed_sampler: false``; the configs do).
"""

from __future__ import annotations

from typing import Any, Iterator, Optional

import torch
import torch.distributed as dist
from lightning.fabric.plugins import TorchCheckpointIO
from torch.utils.data import DataLoader, Dataset, Sampler

from kornia_fn.atomic import atomic_output

__all__ = ["AtomicCheckpointIO", "EpochShuffleSampler", "ResumableDataLoader", "replica"]


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer through :mod:`kornia_fn.atomic`: a temporary file beside the checkpoint,
    synced, then renamed over it, so a checkpoint file is always the previous one or the new one, whole.

    Lightning's own writer stages the file in the system's temporary folder and moves it, which is a copy (not
    atomic, not synced) when that folder is on another filesystem. ``kornia-fn fit`` uses this writer unless a
    config sets another ``checkpoint_io`` plugin. Remote paths (``s3://`` ...) go to Lightning's writer.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Optional[Any] = None) -> None:
        if storage_options is not None or "://" in str(path):
            super().save_checkpoint(checkpoint, path, storage_options)
            return
        with atomic_output(path, overwrite=True) as temporary:
            torch.save(checkpoint, temporary)


def replica() -> tuple[int, int]:
    """This process's rank and the number of processes (``(0, 1)`` outside ``torch.distributed``)."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


class EpochShuffleSampler(Sampler[int]):
    """Indices of a permutation seeded by ``(seed, epoch)``, this process's share under DDP, from ``start``."""

    def __init__(self, num_items: int, seed: int = 0, shuffle: bool = True) -> None:
        self.num_items = num_items
        self.seed = seed
        self.shuffle = shuffle
        self.epoch = 0
        self.start = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _indices(self) -> list[int]:
        if self.shuffle:
            generator = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
            order = torch.randperm(self.num_items, generator=generator).tolist()
        else:
            order = list(range(self.num_items))
        rank, world = replica()
        if world > 1:
            per_replica = -(-self.num_items // world)
            order = (order * world)[: per_replica * world]  # pad by wrapping so every process gets as many
            order = order[rank::world]
        return order

    def __iter__(self) -> Iterator[int]:
        return iter(self._indices()[self.start :])

    def __len__(self) -> int:
        _, world = replica()
        return -(-self.num_items // world)


class ResumableDataLoader(DataLoader):
    """A shuffling :class:`~torch.utils.data.DataLoader` with ``state_dict`` / ``load_state_dict``.

    Args:
        dataset: a map-style dataset.
        batch_size: items per batch.
        seed: seed of the per-epoch permutation.
        shuffle: permute each epoch (``False``: dataset order).
        **kwargs: other DataLoader arguments (``collate_fn``, ``num_workers``, ...), not ``sampler``.
    """

    def __init__(self, dataset: Dataset, batch_size: int = 1, seed: int = 0, shuffle: bool = True, **kwargs: Any) -> None:
        self.epoch_sampler = EpochShuffleSampler(len(dataset), seed, shuffle)  # type: ignore[arg-type]
        super().__init__(dataset, batch_size=batch_size, sampler=self.epoch_sampler, **kwargs)
        self.batches_delivered = 0
        self._skip_items = 0

    def __iter__(self) -> Iterator[Any]:
        size = self.batch_size or 1
        self.epoch_sampler.start = self._skip_items
        self.batches_delivered = -(-self._skip_items // size)
        self._skip_items = 0
        for batch in super().__iter__():
            self.batches_delivered += 1
            yield batch
        self.epoch_sampler.start = 0

    def state_dict(self) -> dict[str, int]:
        return {"epoch": self.epoch_sampler.epoch, "batches_delivered": self.batches_delivered,
                "batch_size": self.batch_size or 1}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """The epoch and the place in it: the items the batches delivered held (a state written before the batch
        size was stored: batches of this loader's size), so a resume with another ``batch_size`` neither repeats
        nor skips a pair."""
        self.epoch_sampler.set_epoch(int(state["epoch"]))
        size = int(state.get("batch_size", self.batch_size or 1))
        items = int(state["batches_delivered"]) * size
        self._skip_items = items if items < len(self.epoch_sampler) else 0
