"""Lightning data modules over OANet's HDF5 correspondence files (:mod:`kornia_fn.data.oanet`).

* :class:`OANetDataModule` serves the train / val / test files of one folder, batched by
  :func:`kornia_fn.data.collate.collate_pairs` (padded with a mask, or subsampled as OANet does); the train
  loader is a :class:`~kornia_fn_training.resumable.ResumableDataLoader`, the others share their batches out
  over the processes with :class:`ShardedBatchSampler`.
* :class:`SyntheticDataModule` generates such files with :mod:`kornia_fn.data.synthetic` first, into a cache
  folder, and then reads them exactly like real data.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import lightning as L
from torch.utils.data import DataLoader, Sampler

from kornia_fn.data.augment import random_roll_batch
from kornia_fn.data.collate import COLLATE_MODES, collate_pairs
from kornia_fn.data.oanet import DEFAULT_SIDE_INFO, ON_ERROR_CHOICES, OANetFormatError, OANetPairs
from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split
from kornia_fn.errors import InputError
from kornia_fn.geometry import MIN_CORRESPONDENCES
from kornia_fn_training.resumable import ResumableDataLoader, replica

__all__ = ["OANetDataModule", "ShardedBatchSampler", "SyntheticDataModule", "cache_root", "default_cache_dir", "json_digest"]

logger = logging.getLogger(__name__)


class ShardedBatchSampler(Sampler[list[int]]):
    """The batches of one process: the items in file order, cut into batches of ``batch_size`` (the last may be
    shorter), batch ``k`` to process ``k % world_size``.

    Every item is in exactly one batch of one process (nothing padded, unlike
    :class:`torch.utils.data.DistributedSampler`), and in the batch a single process would put it in, so a
    network evaluated under DDP sees the same batches as in one process. Processes may hold one batch more than
    others. With fewer batches than processes, a process without a batch of its own repeats batch
    ``rank % num_batches`` (Lightning refuses an empty loader on one process); the gathered records count each
    pair once (:func:`kornia_fn.evaluation.join_records`).

    Args:
        num_items: items in the dataset.
        batch_size: items per batch.
        rank: this process (default: from ``torch.distributed``, read at each iteration).
        world_size: the number of processes (likewise).

    Example:
        >>> [list(ShardedBatchSampler(7, 2, rank, 2)) for rank in (0, 1)]
        [[[0, 1], [4, 5]], [[2, 3], [6]]]
        >>> [list(ShardedBatchSampler(3, 4, rank, 2)) for rank in (0, 1)]  # one batch, two processes
        [[[0, 1, 2]], [[0, 1, 2]]]
    """

    def __init__(self, num_items: int, batch_size: int, rank: Optional[int] = None,
                 world_size: Optional[int] = None) -> None:
        if batch_size < 1:
            raise InputError(f"ShardedBatchSampler: batch_size must be at least 1, got {batch_size}")
        self.num_items = num_items
        self.batch_size = batch_size
        self.rank = rank
        self.world_size = world_size

    def _batches(self) -> range:
        rank, world = replica()
        rank = rank if self.rank is None else self.rank
        world = world if self.world_size is None else self.world_size
        num_batches = -(-self.num_items // self.batch_size)
        if num_batches and rank >= num_batches:
            return range(rank % num_batches, rank % num_batches + 1)
        return range(rank, num_batches, world)

    def __iter__(self) -> Iterator[list[int]]:
        for k in self._batches():
            yield list(range(k * self.batch_size, min((k + 1) * self.batch_size, self.num_items)))

    def __len__(self) -> int:
        return len(self._batches())


class _RolledCollate:
    """``collate`` then :func:`~kornia_fn.data.augment.random_roll_batch` (torch's global RNG, as the training
    subsampling; a class so that DataLoader workers can pickle it)."""

    def __init__(self, collate: Callable, probability: float, max_roll_deg: float) -> None:
        self.collate, self.probability, self.max_roll_deg = collate, probability, max_roll_deg

    def __call__(self, items: list) -> Optional[dict]:
        return random_roll_batch(self.collate(items), self.probability, self.max_roll_deg)


class OANetDataModule(L.LightningDataModule):
    """Train / val / test OANet HDF5 files of one folder (e.g. OANet's YFCC or SUN3D dumps) for Lightning.

    The train loader (a :class:`kornia_fn_training.resumable.ResumableDataLoader`) shuffles by ``(seed, epoch)``, resumes
    mid-epoch from a checkpoint and shards itself under DDP; val, test and predict (= test) do not shuffle, share
    their batches out over the processes under DDP (:class:`ShardedBatchSampler`: each pair once) and, in subsample
    mode, subsample each pair the same way every epoch. Set ``trainer.use_distributed_sampler: false`` (the configs
    do), so that Lightning keeps these samplers.

    Args:
        root: folder holding the files.
        train_file: training file name, relative to ``root``.
        val_file: validation file name.
        test_file: test file name (also used by ``predict_dataloader``).
        batch_size: pairs per batch (OANet: 32).
        num_workers: DataLoader worker processes (each opens its own file handle).
        collate_mode: ``"pad"`` (mask, keep all matches) or ``"subsample"`` (OANet: batch-min N).
        num_correspondences: optional cap on correspondences per pair (see :func:`kornia_fn.data.collate.collate_pairs`).
        side_info: side channels to read, ``("ratios", "mutuals")`` or a subset, ``()`` for none.
        on_error: ``"raise"`` or ``"skip"`` for a corrupt pair.
        max_train_pairs: use only the first pairs of the train file (``None``: all).
        max_val_pairs: likewise for the val file.
        max_test_pairs: likewise for the test file.
        seed: seed of the training shuffle and of the val / test subsampling.
        roll_probability: share of training pairs whose two cameras are rolled about their optical axes by
            independent angles (:func:`kornia_fn.data.augment.random_roll_batch`; labels are unchanged): a network
            on normalized coordinates is otherwise only as roll-invariant as its data. 0: off.
        max_roll_deg: the largest roll, degrees (180: any).

    Raises:
        FileNotFoundError: in :meth:`setup`, a needed file is missing (the message gives its full path).
    """

    def __init__(
        self,
        root: str,
        train_file: str = "yfcc-sift-2000-train.hdf5",
        val_file: str = "yfcc-sift-2000-val.hdf5",
        test_file: str = "yfcc-sift-2000-test.hdf5",
        batch_size: int = 32,
        num_workers: int = 0,
        collate_mode: str = "pad",
        num_correspondences: Optional[int] = None,
        side_info: Sequence[str] = DEFAULT_SIDE_INFO,
        on_error: str = "raise",
        max_train_pairs: Optional[int] = None,
        max_val_pairs: Optional[int] = None,
        max_test_pairs: Optional[int] = None,
        seed: int = 0,
        roll_probability: float = 0.0,
        max_roll_deg: float = 180.0,
    ) -> None:
        super().__init__()
        if not 0.0 <= roll_probability <= 1.0:
            raise ValueError(f"roll_probability must be in [0, 1], got {roll_probability}")
        if not 0.0 < max_roll_deg <= 180.0:
            raise ValueError(f"max_roll_deg must be in (0, 180], got {max_roll_deg}")
        if collate_mode not in COLLATE_MODES:
            raise ValueError(f"collate_mode must be one of {COLLATE_MODES}, got {collate_mode!r}")
        if on_error not in ON_ERROR_CHOICES:
            raise ValueError(f"on_error must be one of {ON_ERROR_CHOICES}, got {on_error!r}")
        if not (isinstance(num_workers, int) and num_workers >= 0):
            raise ValueError(f"num_workers must be an integer >= 0 (0: load in the main process), got {num_workers!r}")
        if not (isinstance(batch_size, int) and not isinstance(batch_size, bool) and batch_size >= 1):
            raise ValueError(f"batch_size must be an integer >= 1 (pairs per batch), got {batch_size!r}")
        if num_correspondences is not None and not (isinstance(num_correspondences, int)
                                                    and num_correspondences >= MIN_CORRESPONDENCES):
            raise ValueError(f"num_correspondences must be None (every correspondence) or an integer >= "
                             f"{MIN_CORRESPONDENCES} (the eight-point's minimum), got {num_correspondences!r}")
        self.root = Path(os.path.expanduser(str(root)))
        self.files = {"train": train_file, "val": val_file, "test": test_file}
        self.max_pairs = {"train": max_train_pairs, "val": max_val_pairs, "test": max_test_pairs}
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.collate_mode = collate_mode
        self.num_correspondences = num_correspondences
        self.side_info = tuple(side_info)
        self.on_error = on_error
        self.seed = seed
        self.roll_probability = roll_probability
        self.max_roll_deg = max_roll_deg
        self.datasets: dict[str, OANetPairs] = {}

    def split_path(self, split: str) -> Path:
        """Full path of the file of ``split`` (``"train"``, ``"val"`` or ``"test"``)."""
        return self.root / self.files[split]

    def _dataset(self, split: str) -> OANetPairs:
        """Opens (validates) the file of ``split`` once."""
        if split not in self.datasets:
            path = self.split_path(split)
            if not path.is_file():
                raise FileNotFoundError(
                    f"{split} file not found: {path.resolve()}. Download OANet's YFCC/SUN3D dumps or generate "
                    f"synthetic data as described in docs/training.md (format: docs/data.md)."
                )
            dataset = OANetPairs(path, side_info=self.side_info, on_error=self.on_error,
                                 max_pairs=self.max_pairs[split], min_correspondences=MIN_CORRESPONDENCES)
            if not len(dataset):
                raise OANetFormatError(f"{split} file {path.resolve()} holds no pair"
                                       + (f" within max_{split}_pairs" if dataset.num_pairs_in_file else ""))
            self.datasets[split] = dataset
        return self.datasets[split]

    def setup(self, stage: Optional[str] = None) -> None:
        """Validates and indexes the files that ``stage`` needs (``fit``: train + val; ``test`` / ``predict``:
        test; ``validate``: val; ``None``: all three)."""
        splits = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for split in splits.get(stage, ("train", "val", "test")) if stage else ("train", "val", "test"):
            self._dataset(split)

    def _collate(self, seed: Optional[int]) -> Callable:
        collate = functools.partial(collate_pairs, mode=self.collate_mode,
                                    num_correspondences=self.num_correspondences, seed=seed)
        if seed is not None or not self.roll_probability:  # evaluation sees the pairs as they are
            return collate
        return _RolledCollate(collate, self.roll_probability, self.max_roll_deg)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        common = dict(
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            # Training subsamples with torch's global RNG, which DataLoader seeds per worker;
            # evaluation subsamples each pair from (seed, index) so every epoch sees the same subsets.
            collate_fn=self._collate(None if shuffle else self.seed),
        )
        if shuffle:
            # Order from (seed, epoch), resumable mid-epoch, sharded per process under DDP.
            return ResumableDataLoader(self._dataset(split), batch_size=self.batch_size, seed=self.seed, shuffle=True,
                                       **common)
        dataset = self._dataset(split)
        return DataLoader(dataset, batch_sampler=ShardedBatchSampler(len(dataset), self.batch_size), **common)

    def train_dataloader(self) -> DataLoader:
        """Shuffled (seeded) batches of the train file."""
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        """Batches of the val file, in file order (this process's share under DDP)."""
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        """Batches of the test file, in file order (this process's share under DDP)."""
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        """Same as :meth:`test_dataloader`."""
        return self._loader("test", shuffle=False)


def cache_root() -> Path:
    """The cache of the generated data: ``$KORNIA_FN_CACHE`` if set, else ``~/.cache/kornia_fn``."""
    return Path(os.path.expanduser(os.environ.get("KORNIA_FN_CACHE") or "~/.cache/kornia_fn"))


def default_cache_dir() -> Path:
    """Where synthetic files go: ``$KORNIA_FN_CACHE/synthetic`` if set, else ``~/.cache/kornia_fn/synthetic``."""
    return cache_root() / "synthetic"


#: Bump when the generator's output changes for an unchanged config, so cached files are regenerated.
SYNTHETIC_FORMAT_VERSION = 1
#: Seed offsets of the splits: train, val and test never share a pair.
SPLIT_SEED_OFFSETS = {"train": 0, "val": 1000, "test": 2000}


def json_digest(value: Any, length: int) -> str:
    """The first ``length`` hex digits of the SHA-256 of ``value`` as sorted JSON: a cache folder's or file's key.

    Example:
        >>> json_digest({"b": 1, "a": 2}, 8) == json_digest({"a": 2, "b": 1}, 8)
        True
    """
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:length]


def _config_digest(config: Any, seed: int, num_pairs: int) -> str:
    """A short hash of everything that determines a synthetic file's content."""
    return json_digest({"version": SYNTHETIC_FORMAT_VERSION, "config": dataclasses.asdict(config), "seed": seed,
                        "num_pairs": num_pairs}, 10)


class SyntheticDataModule(OANetDataModule):
    """Synthetic OANet-format files, generated once into a cache folder, then read like real data.

    :meth:`prepare_data` writes the train / val / test files with
    :func:`kornia_fn.data.synthetic.generate_synthetic_split` if they are not there yet. A file's name holds its
    split, size and a hash of the generator config and seed, so a changed config generates new files and an
    unchanged one reuses them; files are written under a temporary name and renamed, so an interrupted run never
    leaves a half file. The splits use the seeds ``seed``, ``seed + 1000`` and ``seed + 2000``.

    Args:
        cache_dir: folder of the generated files (default :func:`default_cache_dir`).
        train_pairs: pairs in the train file.
        val_pairs: pairs in the val file.
        test_pairs: pairs in the test file.
        config: the generator's knobs, a :class:`kornia_fn.data.synthetic.SyntheticConfig` or a mapping of its
            fields (``None``: defaults), e.g. ``{"num_correspondences": 1000}``; on the command line one knob is
            ``--data.init_args.config.KNOB VALUE``, which keeps the config file's other knobs.
        progress: show a progress bar while generating.
        **loading: how the files are read, any argument of :class:`OANetDataModule` but its file names
            (``batch_size``, ``num_correspondences`` (the collate's cap), ``side_info``, ``seed``, ...).

    Example:
        >>> dm = SyntheticDataModule(train_pairs=64, val_pairs=16, test_pairs=16, config={"num_correspondences": 500})
        >>> dm.prepare_data(); dm.setup("fit")  # doctest: +SKIP
    """

    def __init__(
        self,
        cache_dir: Optional[str] = None,
        train_pairs: int = 2000,
        val_pairs: int = 200,
        test_pairs: int = 200,
        config: Optional[SyntheticConfig] = None,
        progress: bool = True,
        **loading: Any,
    ) -> None:
        super().__init__(root=str(cache_dir) if cache_dir is not None else str(default_cache_dir()), **loading)
        if config is None:
            config = SyntheticConfig()
        elif isinstance(config, Mapping):  # e.g. a YAML mapping from a config file
            unknown = set(config) - {field.name for field in dataclasses.fields(SyntheticConfig)}
            if unknown:
                raise TypeError(f"SyntheticDataModule: unknown generator knob(s) {sorted(unknown)}")
            config = SyntheticConfig(**config)
        self.config = config
        self.split_pairs = {"train": train_pairs, "val": val_pairs, "test": test_pairs}
        self.split_seeds = {split: self.seed + offset for split, offset in SPLIT_SEED_OFFSETS.items()}
        self.progress = progress
        self.files = {
            split: f"synthetic-{split}-{count}x{self.config.num_correspondences}-"
                   f"{_config_digest(self.config, self.split_seeds[split], count)}.hdf5"
            for split, count in self.split_pairs.items()
        }

    def prepare_data(self) -> None:
        """Generates the files that are not in the cache yet (Lightning calls it on one process only)."""
        self.root.mkdir(parents=True, exist_ok=True)
        for split, count in self.split_pairs.items():
            path = self.split_path(split)
            if path.is_file():
                continue
            logger.info("generating %d synthetic %s pairs into %s", count, split, path)
            generate_synthetic_split(path, count, self.config, self.split_seeds[split], progress=self.progress)
