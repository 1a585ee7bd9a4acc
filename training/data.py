"""OANet's HDF5 correspondence files, read lazily, batched with a mask, wrapped in Lightning data modules.

The format is the one OANet (zjhthu/OANet) published for YFCC100M and SUN3D, read exactly as released: one HDF5
group per key, one float32 dataset per pair inside it, named ``"0"``, ``"1"``, ... (see ``docs/data.md``).

* :class:`OANetPairs` is a map-style dataset over one such file. It validates the layout when it is built (cheap:
  it only counts datasets), opens the file lazily in every process that reads it, and reads one pair at a time,
  so a tens-of-GB training file costs no memory.
* :func:`collate_pairs` stacks pairs with different numbers of correspondences, either padded with a mask
  (default: no match is ever dropped) or randomly subsampled to the batch's smallest count (OANet's way).
* :class:`OANetDataModule` serves the train / val / test files of one folder; :class:`SyntheticDataModule`
  generates such files with :mod:`training.synthetic` first and then reads them exactly like real data.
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
from typing import Any, Optional, Union

import h5py
import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from training.resumable import ResumableDataLoader

__all__ = [
    "COLLATE_MODES",
    "CorruptPairError",
    "DEFAULT_SIDE_INFO",
    "INTRINSICS_KEYS",
    "LABEL_THRESHOLD",
    "OANET_KEYS",
    "OANetDataModule",
    "OANetFormatError",
    "OANetPairs",
    "SIDE_INFO_KEYS",
    "SyntheticDataModule",
    "UnreadableFileError",
    "collate_pairs",
    "default_cache_dir",
]

logger = logging.getLogger(__name__)

#: Keys every OANet file has, whatever the side information.
GEOMETRY_KEYS: tuple[str, ...] = ("xs", "ys", "Rs", "ts", "cx1s", "cy1s", "cx2s", "cy2s", "f1s", "f2s")
#: Optional per-correspondence side channels that OANet's dumps carry.
SIDE_INFO_KEYS: tuple[str, ...] = ("ratios", "mutuals")
#: Side channels read by default (OANet's ``use_ratio=2, use_mutual=2`` setting feeds both to the network).
DEFAULT_SIDE_INFO: tuple[str, ...] = ("ratios", "mutuals")
#: All twelve groups of a complete OANet file, in the order of the published table.
OANET_KEYS: tuple[str, ...] = ("xs", "ys", "Rs", "ts", "ratios", "mutuals", "cx1s", "cy1s", "cx2s", "cy2s", "f1s", "f2s")
#: The intrinsics groups of image 0 (OANet's image "1") and image 1 (OANet's image "2"): focal, cx, cy.
INTRINSICS_KEYS: dict[str, tuple[str, str, str]] = {"K0": ("f1s", "cx1s", "cy1s"), "K1": ("f2s", "cx2s", "cy2s")}
#: OANet's label rule: an inlier has a squared symmetric epipolar distance (normalized coordinates) below this.
LABEL_THRESHOLD = 1e-4
#: The two ways :func:`collate_pairs` reconciles pairs of different sizes.
COLLATE_MODES: tuple[str, ...] = ("pad", "subsample")
#: What ``on_error`` accepts.
ON_ERROR_CHOICES: tuple[str, ...] = ("raise", "skip")

PathLike = Union[str, os.PathLike]
Pair = dict[str, Any]
Batch = dict[str, torch.Tensor]


class OANetFormatError(ValueError):
    """A file does not follow OANet's HDF5 layout (missing group, counts that disagree, bad argument)."""


class CorruptPairError(OANetFormatError):
    """One pair of a file is unusable: wrong shape, non-finite values, no correspondence, or unreadable.

    Attributes:
        path: the file.
        index: the pair index.
        key: the group (``"xs"``, ``"ys"``, ...) whose dataset is at fault.
    """

    def __init__(self, path: PathLike, index: int, key: str, problem: str) -> None:
        self.path = str(path)
        self.index = index
        self.key = key
        super().__init__(f"{self.path}: pair {index}, key {key!r}: {problem}")


class UnreadableFileError(OSError):
    """HDF5 could not open a file (truncated download, not HDF5 at all, permissions)."""


def _open_hdf5(path: Path) -> h5py.File:
    """Opens ``path`` read-only, turning HDF5's terse errors into one that names the file.

    Args:
        path: the HDF5 file.

    Returns:
        The open file.

    Raises:
        FileNotFoundError: the file does not exist.
        UnreadableFileError: it exists but HDF5 cannot open it (typically a truncated download).
    """
    if not path.is_file():
        raise FileNotFoundError(f"OANet HDF5 file not found: {path}")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise UnreadableFileError(
            f"{path}: cannot open as HDF5 ({err}). The file is probably truncated (an interrupted download or "
            f"copy) or is not an HDF5 file; fetch or generate it again."
        ) from err


def _count_pairs(file: h5py.File, path: Path, keys: Sequence[str]) -> int:
    """Checks that every group in ``keys`` exists and holds the same number of pairs; returns that number.

    Args:
        file: the open file.
        path: its path, for the messages.
        keys: the groups that must be present.

    Returns:
        The number of datasets in group ``xs``.

    Raises:
        OANetFormatError: a group is missing, is not a group, or holds a different number of pairs than ``xs``.
    """
    counts = {}
    for key in keys:
        if key not in file:
            present = ", ".join(sorted(file.keys())) or "none"
            raise OANetFormatError(
                f"{path}: missing key {key!r}: an OANet file has one HDF5 group per key (groups present: {present})"
            )
        group = file[key]
        if not isinstance(group, h5py.Group):
            raise OANetFormatError(f"{path}: key {key!r} is a {type(group).__name__}, expected a group of datasets")
        counts[key] = len(group)
    num_pairs = counts["xs"]
    for key, count in counts.items():
        if count != num_pairs:
            raise OANetFormatError(
                f"{path}: key {key!r} holds {count} pairs but key 'xs' holds {num_pairs}: every group must have "
                f"one dataset per pair"
            )
    return num_pairs


def _num_correspondences(xs: np.ndarray, path: Path, index: int) -> int:
    """Number of correspondences ``N`` of a pair from its ``xs`` array, ``(1, N, 4)`` or ``(N, 4)``."""
    shape = xs.shape
    if not (len(shape) == 3 and shape[0] == 1 and shape[2] == 4) and not (len(shape) == 2 and shape[1] == 4):
        raise CorruptPairError(path, index, "xs", f"expected shape (1, N, 4), got {shape}")
    n = shape[-2]
    if n < 1:
        raise CorruptPairError(path, index, "xs", "the pair has no correspondence (N=0)")
    return n


def _per_correspondence(array: np.ndarray, n: int, key: str, path: Path, index: int) -> np.ndarray:
    """A per-correspondence array ``(N, 1)`` or ``(N,)`` as ``(N,)``, checked against ``N`` from ``xs``."""
    if array.shape not in ((n, 1), (n,)):
        raise CorruptPairError(path, index, key, f"expected shape (N, 1) with N={n} from 'xs', got {array.shape}")
    return array.reshape(n)


def _intrinsics(focal: np.ndarray, cx: np.ndarray, cy: np.ndarray, keys: tuple[str, str, str], path: Path,
                index: int) -> np.ndarray:
    """Pixel intrinsics ``K`` (3, 3) from OANet's focal ``[fx, fy]`` (or one ``f``) and principal point."""
    f_key, cx_key, cy_key = keys
    if focal.size not in (1, 2):
        raise CorruptPairError(path, index, f_key, f"expected shape (1, 2) [fx, fy] or one value, got {focal.shape}")
    for value, key in ((cx, cx_key), (cy, cy_key)):
        if value.size != 1:
            raise CorruptPairError(path, index, key, f"expected shape (1,), got {value.shape}")
    fx, fy = (focal.reshape(-1)[0],) * 2 if focal.size == 1 else focal.reshape(-1)
    return np.array([[fx, 0.0, cx.reshape(())], [0.0, fy, cy.reshape(())], [0.0, 0.0, 1.0]], dtype=np.float32)


class OANetPairs(Dataset):
    """One OANet-format HDF5 file as a map-style dataset of correspondence sets, read lazily.

    The layout is validated when the dataset is built: every required group exists and all hold the same number
    of pairs (only counted, never read). The file is then closed; each process (the main one, every DataLoader
    worker, forked or spawned) opens its own handle at its first ``__getitem__``, and pickling drops the handle.
    Each item reads only the twelve small datasets of one pair, so the size of the file does not matter.

    Every pair is validated when read: shapes consistent with ``N`` of ``xs``, finite values, ``N >= 1``. A bad
    pair raises :class:`CorruptPairError` naming file, pair and key, or with ``on_error="skip"`` is logged,
    counted in :attr:`num_skipped` (per process) and returned as ``None``, which :func:`collate_pairs` drops.

    Args:
        path: the ``.hdf5`` file, e.g. ``yfcc-sift-2000-train.hdf5``.
        side_info: side channels to return in ``side``, in this order; any of ``"ratios"``, ``"mutuals"``, or
            ``()`` for files without them.
        on_error: ``"raise"`` or ``"skip"`` for a corrupt pair.
        max_pairs: read only the first ``max_pairs`` pairs (``None``: all).
        label_threshold: ``labels = ys < label_threshold`` (OANet: 1e-4).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        UnreadableFileError: HDF5 cannot open it (e.g. truncated).
        OANetFormatError: a required group is missing or the groups' pair counts disagree.

    Example:
        >>> pairs = OANetPairs("yfcc-sift-2000-val.hdf5")  # doctest: +SKIP
        >>> item = pairs[0]  # doctest: +SKIP
        >>> item["xs"].shape, item["side"].shape  # doctest: +SKIP
        (torch.Size([2000, 4]), torch.Size([2000, 2]))
    """

    def __init__(
        self,
        path: PathLike,
        side_info: Sequence[str] = DEFAULT_SIDE_INFO,
        on_error: str = "raise",
        max_pairs: Optional[int] = None,
        label_threshold: float = LABEL_THRESHOLD,
    ) -> None:
        self.path = Path(path)
        self.side_info = tuple(side_info)
        unknown = [key for key in self.side_info if key not in SIDE_INFO_KEYS]
        if unknown:
            raise OANetFormatError(f"side_info: unknown key(s) {unknown}; choose among {SIDE_INFO_KEYS}")
        if on_error not in ON_ERROR_CHOICES:
            raise ValueError(f"on_error must be one of {ON_ERROR_CHOICES}, got {on_error!r}")
        if max_pairs is not None and max_pairs < 0:
            raise ValueError(f"max_pairs must be >= 0 or None, got {max_pairs}")
        self.on_error = on_error
        self.label_threshold = float(label_threshold)
        self.keys = GEOMETRY_KEYS + self.side_info
        with _open_hdf5(self.path) as file:
            self.num_pairs_in_file = _count_pairs(file, self.path, self.keys)
        self._length = self.num_pairs_in_file if max_pairs is None else min(max_pairs, self.num_pairs_in_file)
        #: Bad pairs skipped so far by *this* process (each DataLoader worker counts its own).
        self.num_skipped = 0
        self._file: Optional[h5py.File] = None
        self._pid: Optional[int] = None

    def __len__(self) -> int:
        return self._length

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_file"] = None
        state["_pid"] = None
        return state

    def __del__(self) -> None:
        self.close()

    def close(self) -> None:
        """Closes this process's handle (a later ``__getitem__`` reopens it)."""
        file, self._file = getattr(self, "_file", None), None
        if file is not None and self._pid == os.getpid():
            try:
                file.close()
            except Exception:  # noqa: BLE001 - closing at interpreter exit may fail harmlessly
                pass

    def _handle(self) -> h5py.File:
        """This process's open file: opened at first use, reopened after a fork."""
        if self._file is None or self._pid != os.getpid():
            # A handle inherited through fork belongs to the parent: leave it alone and open our own.
            self._file = _open_hdf5(self.path)
            self._pid = os.getpid()
        return self._file

    def _read(self, key: str, index: int) -> np.ndarray:
        """Reads the dataset of pair ``index`` in group ``key`` as float32."""
        file = self._handle()
        try:
            dataset = file[key][str(index)]
            return np.asarray(dataset[()], dtype=np.float32)
        except KeyError as err:
            raise CorruptPairError(self.path, index, key, f"dataset {str(index)!r} not found in the group") from err
        except (OSError, RuntimeError) as err:
            raise CorruptPairError(self.path, index, key, f"cannot read ({type(err).__name__}: {err})") from err

    def read_raw(self, index: int) -> dict[str, np.ndarray]:
        """The pair's arrays exactly as stored (float32), keyed like the file's groups, unvalidated.

        Args:
            index: pair index in ``[0, len(self))``.

        Returns:
            ``{key: array}`` for the geometry keys and the requested side information.
        """
        return {key: self._read(key, index) for key in self.keys}

    def load_pair(self, index: int) -> Pair:
        """Reads and validates pair ``index``, raising on any problem whatever ``on_error`` says.

        Args:
            index: pair index in ``[0, len(self))``.

        Returns:
            The item dict described in :meth:`__getitem__`.

        Raises:
            CorruptPairError: the pair is inconsistent, non-finite, empty or unreadable.
        """
        raw = self.read_raw(index)
        for key, array in raw.items():
            if not np.isfinite(array).all():
                bad = int((~np.isfinite(array)).sum())
                raise CorruptPairError(self.path, index, key, f"{bad} non-finite value(s) (NaN or inf)")
        n = _num_correspondences(raw["xs"], self.path, index)
        xs = raw["xs"].reshape(n, 4)
        ys = _per_correspondence(raw["ys"], n, "ys", self.path, index)
        side = [_per_correspondence(raw[key], n, key, self.path, index) for key in self.side_info]
        if raw["Rs"].shape != (3, 3):
            raise CorruptPairError(self.path, index, "Rs", f"expected shape (3, 3), got {raw['Rs'].shape}")
        if raw["ts"].size != 3 or raw["ts"].ndim > 2:
            raise CorruptPairError(self.path, index, "ts", f"expected shape (3, 1), got {raw['ts'].shape}")
        intrinsics = {
            name: _intrinsics(raw[f], raw[cx], raw[cy], (f, cx, cy), self.path, index)
            for name, (f, cx, cy) in INTRINSICS_KEYS.items()
        }
        ys_tensor = torch.from_numpy(ys.copy())
        return {
            "xs": torch.from_numpy(xs.copy()),
            "ys": ys_tensor,
            "labels": ys_tensor < self.label_threshold,
            "side": torch.from_numpy(np.stack(side, axis=1) if side else np.zeros((n, 0), dtype=np.float32)),
            "R": torch.from_numpy(raw["Rs"].copy()),
            "t": torch.from_numpy(raw["ts"].reshape(3, 1).copy()),
            "K0": torch.from_numpy(intrinsics["K0"]),
            "K1": torch.from_numpy(intrinsics["K1"]),
            "index": index,
        }

    def __getitem__(self, index: int) -> Optional[Pair]:
        """Pair ``index`` as tensors.

        Args:
            index: pair index; negative values count from the end.

        Returns:
            ``None`` for a corrupt pair when ``on_error="skip"``, otherwise a dict with ``xs`` (N, 4) float
            ``[x0, y0, x1, y1]`` normalized, ``ys`` (N,) float, ``labels`` (N,) bool, ``side`` (N, S) float,
            ``R`` (3, 3), ``t`` (3, 1), ``K0``, ``K1`` (3, 3) pixel intrinsics and ``index`` (int).

        Raises:
            IndexError: ``index`` is out of range.
            CorruptPairError: the pair is corrupt and ``on_error="raise"``.
        """
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"{self.path}: pair index {index} out of range for {len(self)} pairs")
        try:
            return self.load_pair(index)
        except CorruptPairError as err:
            if self.on_error == "raise":
                raise
            self.num_skipped += 1
            logger.warning("skipping corrupt pair (%d skipped so far in process %d): %s", self.num_skipped,
                           os.getpid(), err)
            return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, pairs={len(self)}, side_info={self.side_info})"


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
        >>> from functools import partial
        >>> loader = DataLoader(pairs, batch_size=32, collate_fn=partial(collate_pairs, mode="pad"))  # doctest: +SKIP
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


class OANetDataModule(L.LightningDataModule):
    """Train / val / test OANet HDF5 files of one folder (e.g. OANet's YFCC or SUN3D dumps) for Lightning.

    The train loader (a :class:`training.resumable.ResumableDataLoader`) shuffles by ``(seed, epoch)``, resumes
    mid-epoch from a checkpoint and shards itself under DDP; val, test and predict (= test) do not shuffle and,
    in subsample mode, subsample each pair the same way every epoch.

    Args:
        root: folder holding the files.
        train_file: training file name, relative to ``root``.
        val_file: validation file name.
        test_file: test file name (also used by ``predict_dataloader``).
        batch_size: pairs per batch (OANet: 32).
        num_workers: DataLoader worker processes (each opens its own file handle).
        collate_mode: ``"pad"`` (mask, keep all matches) or ``"subsample"`` (OANet: batch-min N).
        num_correspondences: optional cap on correspondences per pair (see :func:`collate_pairs`).
        side_info: side channels to read, ``("ratios", "mutuals")`` or a subset, ``()`` for none.
        on_error: ``"raise"`` or ``"skip"`` for a corrupt pair.
        max_train_pairs: use only the first pairs of the train file (``None``: all).
        max_val_pairs: likewise for the val file.
        max_test_pairs: likewise for the test file.
        seed: seed of the training shuffle and of the val / test subsampling.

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
    ) -> None:
        super().__init__()
        if collate_mode not in COLLATE_MODES:
            raise ValueError(f"collate_mode must be one of {COLLATE_MODES}, got {collate_mode!r}")
        if on_error not in ON_ERROR_CHOICES:
            raise ValueError(f"on_error must be one of {ON_ERROR_CHOICES}, got {on_error!r}")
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
            self.datasets[split] = OANetPairs(path, side_info=self.side_info, on_error=self.on_error,
                                              max_pairs=self.max_pairs[split])
        return self.datasets[split]

    def setup(self, stage: Optional[str] = None) -> None:
        """Validates and indexes the files that ``stage`` needs (``fit``: train + val; ``test`` / ``predict``:
        test; ``validate``: val; ``None``: all three)."""
        splits = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for split in splits.get(stage, ("train", "val", "test")) if stage else ("train", "val", "test"):
            self._dataset(split)

    def _collate(self, seed: Optional[int]) -> functools.partial:
        return functools.partial(collate_pairs, mode=self.collate_mode,
                                 num_correspondences=self.num_correspondences, seed=seed)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        common = dict(
            batch_size=self.batch_size,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            # Training subsamples with torch's global RNG, which DataLoader seeds per worker;
            # evaluation subsamples each pair from (seed, index) so every epoch sees the same subsets.
            collate_fn=self._collate(None if shuffle else self.seed),
        )
        if shuffle:
            # Order from (seed, epoch), resumable mid-epoch, sharded per process under DDP.
            return ResumableDataLoader(self._dataset(split), seed=self.seed, shuffle=True, **common)
        return DataLoader(self._dataset(split), shuffle=False, **common)

    def train_dataloader(self) -> DataLoader:
        """Shuffled (seeded) batches of the train file."""
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        """Batches of the val file, in file order."""
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        """Batches of the test file, in file order."""
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        """Same as :meth:`test_dataloader`."""
        return self._loader("test", shuffle=False)


def default_cache_dir() -> Path:
    """Where synthetic files go: ``$KORNIA_FN_CACHE/synthetic`` if set, else ``~/.cache/kornia_fn/synthetic``."""
    root = os.environ.get("KORNIA_FN_CACHE")
    if root:
        return Path(os.path.expanduser(root)) / "synthetic"
    return Path(os.path.expanduser("~/.cache/kornia_fn/synthetic"))


#: Bump when the generator's output changes for an unchanged config, so cached files are regenerated.
SYNTHETIC_FORMAT_VERSION = 1
#: Seed offsets of the splits: train, val and test never share a pair.
SPLIT_SEED_OFFSETS = {"train": 0, "val": 1000, "test": 2000}


def _config_digest(config: Any, seed: int, num_pairs: int) -> str:
    """A short hash of everything that determines a synthetic file's content."""
    payload = {"version": SYNTHETIC_FORMAT_VERSION, "config": dataclasses.asdict(config), "seed": seed,
               "num_pairs": num_pairs}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:10]


class SyntheticDataModule(OANetDataModule):
    """Synthetic OANet-format files, generated once into a cache folder, then read like real data.

    :meth:`prepare_data` writes the train / val / test files with :func:`training.synthetic.generate_synthetic_split`
    if they are not there yet. A file's name holds its split, size and a hash of the generator config and seed,
    so a changed config generates new files and an unchanged one reuses them; files are written under a
    temporary name and renamed, so an interrupted run never leaves a half file. The splits use the seeds
    ``seed``, ``seed + 1000`` and ``seed + 2000``.

    Args:
        cache_dir: folder of the generated files (default :func:`default_cache_dir`).
        train_pairs: pairs in the train file.
        val_pairs: pairs in the val file.
        test_pairs: pairs in the test file.
        num_correspondences: correspondences generated per pair (``None``: the config's, 2000 by default).
        config: a :class:`training.synthetic.SyntheticConfig` or a mapping of its fields (``None``: defaults).
        batch_size: see :class:`OANetDataModule`.
        num_workers: see :class:`OANetDataModule`.
        collate_mode: see :class:`OANetDataModule`.
        collate_num_correspondences: cap passed to the collate (``OANetDataModule``'s ``num_correspondences``).
        side_info: see :class:`OANetDataModule`.
        on_error: see :class:`OANetDataModule`.
        max_train_pairs: see :class:`OANetDataModule`.
        max_val_pairs: see :class:`OANetDataModule`.
        seed: base seed of the generator and of the loaders.
        progress: show a progress bar while generating.
        **config_overrides: any :class:`~training.synthetic.SyntheticConfig` field, e.g.
            ``min_inlier_ratio=0.1``.

    Example:
        >>> dm = SyntheticDataModule(train_pairs=64, val_pairs=16, test_pairs=16, num_correspondences=500)
        >>> dm.prepare_data(); dm.setup("fit")  # doctest: +SKIP
    """

    def __init__(
        self,
        cache_dir: Optional[str] = None,
        train_pairs: int = 2000,
        val_pairs: int = 200,
        test_pairs: int = 200,
        num_correspondences: Optional[int] = None,
        config: Optional[Any] = None,
        batch_size: int = 32,
        num_workers: int = 0,
        collate_mode: str = "pad",
        collate_num_correspondences: Optional[int] = None,
        side_info: Sequence[str] = DEFAULT_SIDE_INFO,
        on_error: str = "raise",
        max_train_pairs: Optional[int] = None,
        max_val_pairs: Optional[int] = None,
        seed: int = 0,
        progress: bool = True,
        **config_overrides: Any,
    ) -> None:
        from training.synthetic import SyntheticConfig

        if config is None:
            base = SyntheticConfig()
        elif isinstance(config, Mapping):  # e.g. a YAML mapping from a config file
            base = SyntheticConfig(**config)
        else:
            base = config
        if num_correspondences is not None:
            config_overrides["num_correspondences"] = num_correspondences
        unknown = set(config_overrides) - {field.name for field in dataclasses.fields(SyntheticConfig)}
        if unknown:
            raise TypeError(f"SyntheticDataModule: unknown generator knob(s) {sorted(unknown)}")
        self.config = dataclasses.replace(base, **config_overrides)
        self.split_pairs = {"train": train_pairs, "val": val_pairs, "test": test_pairs}
        self.split_seeds = {split: seed + offset for split, offset in SPLIT_SEED_OFFSETS.items()}
        self.progress = progress
        names = {
            split: f"synthetic-{split}-{count}x{self.config.num_correspondences}-"
                   f"{_config_digest(self.config, self.split_seeds[split], count)}.hdf5"
            for split, count in self.split_pairs.items()
        }
        super().__init__(
            root=str(cache_dir) if cache_dir is not None else str(default_cache_dir()),
            train_file=names["train"], val_file=names["val"], test_file=names["test"],
            batch_size=batch_size, num_workers=num_workers, collate_mode=collate_mode,
            num_correspondences=collate_num_correspondences, side_info=side_info, on_error=on_error,
            max_train_pairs=max_train_pairs, max_val_pairs=max_val_pairs, seed=seed,
        )

    def prepare_data(self) -> None:
        """Generates the files that are not in the cache yet (Lightning calls it on one process only)."""
        from training.synthetic import generate_synthetic_split

        self.root.mkdir(parents=True, exist_ok=True)
        for split, count in self.split_pairs.items():
            path = self.split_path(split)
            if path.is_file():
                continue
            logger.info("generating %d synthetic %s pairs into %s", count, split, path)
            generate_synthetic_split(path, count, self.config, self.split_seeds[split], progress=self.progress)
