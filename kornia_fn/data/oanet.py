"""OANet's HDF5 correspondence format: its keys, its errors, a lazy reader, an atomic writer and a summary.

The format is the one OANet (zjhthu/OANet) published for YFCC100M and SUN3D, read exactly as released: one HDF5
group per key, one float32 dataset per pair inside it, named ``"0"``, ``"1"``, ... (see ``docs/data.md``).

* :class:`OANetPairs` is a map-style dataset over one such file. It validates the layout when it is built (cheap:
  it only counts datasets), opens the file lazily in every process that reads it, and reads one pair at a time,
  so a tens-of-GB training file costs no memory.
* :func:`write_oanet_hdf5` writes pairs (synthetic ones from :mod:`kornia_fn.data.synthetic`, or dumped from
  images by ``kornia-fn dump``) in the published shapes, atomically.
* :func:`summarize_oanet_file` gives the statistics of a file, real or synthetic.
* :data:`SIDE_INFO_NAMES` is the one translation between the file's side-information keys (``ratios``,
  ``mutuals``) and the names :class:`kornia_fn.FNFilter` takes (``ratio``, ``mutual``).

h5py is imported where a file is opened, so importing this module needs only numpy and torch.
"""

from __future__ import annotations

import logging
import math
import operator
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Union

import numpy as np
import torch
from torch.utils.data import Dataset

from kornia_fn.atomic import atomic_output
from kornia_fn.checks import check_rotation, check_translation
from kornia_fn.errors import InputError
from kornia_fn.geometry import LABEL_THRESHOLD, inlier_labels
from kornia_fn.inputs import SIDE_INFO_FLAGS, SIDE_INFO_RANGES
from kornia_fn.progress import progress as progress_bar
from kornia_fn.metrics import rotation_angle

if TYPE_CHECKING:
    import h5py

__all__ = [
    "CorruptPairError",
    "DEFAULT_SIDE_INFO",
    "GEOMETRY_KEYS",
    "INTRINSICS_KEYS",
    "NoPairsError",
    "OANET_KEYS",
    "OANetFormatError",
    "OANetPairs",
    "SIDE_INFO_KEYS",
    "SIDE_INFO_NAMES",
    "UnreadableFileError",
    "concatenate_oanet_files",
    "data_side_info",
    "filter_side_info",
    "format_summary",
    "summarize_oanet_file",
    "write_oanet_hdf5",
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
#: The file's side-information keys and the names :class:`kornia_fn.FNFilter` gives the same inputs.
SIDE_INFO_NAMES: dict[str, str] = {"ratios": "ratio", "mutuals": "mutual"}
#: Keys whose datasets may also be stored as bool or integers (a 0 / 1 flag); every other key must be floating point.
FLAG_KEYS: tuple[str, ...] = ("mutuals",)
#: What ``on_error`` accepts.
ON_ERROR_CHOICES: tuple[str, ...] = ("raise", "skip")

PathLike = Union[str, os.PathLike]
Pair = dict[str, Any]
#: What h5py raises on a damaged file, depending on which part of HDF5 notices (flipped or cut bytes).
_HDF5_ERRORS: tuple[type[Exception], ...] = (OSError, RuntimeError, KeyError, TypeError, ValueError)


def filter_side_info(keys: Sequence[str]) -> tuple[str, ...]:
    """The :class:`kornia_fn.FNFilter` names of the file's side-information keys, in order.

    Example:
        >>> filter_side_info(["ratios", "mutuals"])
        ('ratio', 'mutual')
    """
    return tuple(SIDE_INFO_NAMES.get(key, key) for key in keys)


def data_side_info(names: Sequence[str]) -> tuple[str, ...]:
    """The file's keys of :class:`kornia_fn.FNFilter` side-information names, in order (inverse of
    :func:`filter_side_info`).

    Example:
        >>> data_side_info(["ratio", "mutual"])
        ('ratios', 'mutuals')
    """
    inverse = {name: key for key, name in SIDE_INFO_NAMES.items()}
    return tuple(inverse.get(name, name) for name in names)


class OANetFormatError(InputError):
    """A file does not follow OANet's HDF5 layout (missing group, counts that disagree, bad argument)."""


class CorruptPairError(OANetFormatError):
    """One pair of a file is unusable: a dtype that is not floating point, a wrong shape, non-finite values, no
    correspondence, a rotation that is not one, a zero translation, or an unreadable dataset.

    Attributes:
        path: the file.
        index: the pair index.
        key: the group (``"xs"``, ``"ys"``, ...) whose dataset is at fault.

    The three are None for an error rebuilt from its message alone (as torch rebuilds a DataLoader worker's).
    """

    def __init__(self, path: PathLike, index: Optional[int] = None, key: Optional[str] = None,
                 problem: Optional[str] = None) -> None:
        if index is None:  # the message alone: the error rebuilt in another process (a DataLoader's worker's)
            self.path, self.index, self.key = None, None, None
            super().__init__(str(path))
            return
        self.path = str(path)
        self.index = index
        self.key = key
        super().__init__(f"{self.path}: pair {index}, key {key!r}: {problem}")


class NoPairsError(InputError):
    """:func:`write_oanet_hdf5` was given no pair: no file is written (an existing one is left as it was)."""


class UnreadableFileError(OSError):
    """HDF5 could not open a file or read its groups (truncated or damaged download, not HDF5 at all, permissions)."""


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
    import h5py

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
        UnreadableFileError: HDF5 cannot read a group (damaged bytes).
    """
    import h5py

    counts = {}
    for key in keys:
        try:
            if key not in file:
                present = ", ".join(sorted(str(name) for name in file.keys())) or "none"
                raise OANetFormatError(
                    f"{path}: missing key {key!r}: an OANet file has one HDF5 group per key (groups present: {present})"
                )
            group = file[key]
            if not isinstance(group, h5py.Group):
                raise OANetFormatError(f"{path}: key {key!r} is a {type(group).__name__}, expected a group of datasets")
            counts[key] = len(group)
        except OANetFormatError:
            raise
        except _HDF5_ERRORS as err:
            raise UnreadableFileError(
                f"{path}: key {key!r}: HDF5 cannot read the group ({type(err).__name__}: {err}); the file is corrupt "
                "(damaged in a download or copy): fetch or generate it again."
            ) from err
    num_pairs = counts["xs"]
    for key, count in counts.items():
        if count != num_pairs:
            raise OANetFormatError(
                f"{path}: key {key!r} holds {count} pairs but key 'xs' holds {num_pairs}: every group must have "
                f"one dataset per pair"
            )
    return num_pairs


def _num_correspondences(xs: np.ndarray, path: Path, index: int, minimum: int = 1) -> int:
    """Number of correspondences ``N`` of a pair from its ``xs`` array, ``(1, N, 4)`` or ``(N, 4)``, at least
    ``minimum``."""
    shape = xs.shape
    if not (len(shape) == 3 and shape[0] == 1 and shape[2] == 4) and not (len(shape) == 2 and shape[1] == 4):
        raise CorruptPairError(path, index, "xs", f"expected shape (1, N, 4), got {shape}")
    n = shape[-2]
    if n < 1:
        raise CorruptPairError(path, index, "xs", "the pair has no correspondence (N=0)")
    if n < minimum:
        raise CorruptPairError(path, index, "xs", f"the pair has {n} correspondences, fewer than the {minimum} this "
                               "reader needs (the eight-point of training takes 8)")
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
    if not (fx > 0 and fy > 0):
        raise CorruptPairError(path, index, f_key, f"the focal length must be positive pixels, got {focal.reshape(-1)}")
    return np.array([[fx, 0.0, cx.reshape(())], [0.0, fy, cy.reshape(())], [0.0, 0.0, 1.0]], dtype=np.float32)


#: How far past the image's half-extent (``max(cx, cy) / f``) a normalized coordinate may lie before ``xs`` is taken
#: for pixels: real and synthetic files reach 1.0 to 1.1 of it, pixel coordinates about ``f`` (hundreds or more).
NORMALIZED_EXTENT_FACTOR = 20.0


def _check_normalized(points: np.ndarray, K: np.ndarray, view: int, path: Path, index: int) -> None:
    """Refuses one view's ``xs`` that cannot be coordinates normalized by ``K`` (OANet's ``K^-1 [u, v, 1]``): pixels
    written where normalized coordinates belong would train and score silently on nonsense. No check without a
    principal point (``cx = cy = 0``: the extent is unknown)."""
    half_extent = max(float(K[0, 2]), float(K[1, 2])) / min(float(K[0, 0]), float(K[1, 1]))
    largest = float(np.abs(points).max()) if points.size else 0.0
    if half_extent > 0 and largest > NORMALIZED_EXTENT_FACTOR * half_extent:
        raise CorruptPairError(
            path, index, "xs", f"image {view + 1}'s coordinates reach {largest:.4g}, {largest / half_extent:.0f}x the "
            f"image's half-extent in normalized coordinates (max(cx, cy) / f = {half_extent:.3g}): they look like "
            "pixels; OANet's xs are normalized by the intrinsics (K^-1 [u, v, 1]; kornia-fn dump writes them so)")


class OANetPairs(Dataset):
    """One OANet-format HDF5 file as a map-style dataset of correspondence sets, read lazily.

    The layout is validated when the dataset is built: every required group exists and all hold the same number
    of pairs (only counted, never read). The file is then closed; each process (the main one, every DataLoader
    worker, forked or spawned) opens its own handle at its first ``__getitem__``, and pickling drops the handle.
    Each item reads only the twelve small datasets of one pair, so the size of the file does not matter.

    Every pair is validated when read: floating-point datasets of real numbers (``mutuals`` may also be bool or integer flags; an
    integer, complex or string dataset is refused, not cast), shapes consistent with ``N`` of ``xs``, finite values,
    ``N >= min_correspondences``, ``Rs`` a rotation (:func:`kornia_fn.checks.check_rotation`) and ``ts`` non-zero. A bad
    pair raises :class:`CorruptPairError` naming file, pair and key, or with ``on_error="skip"`` is logged,
    counted in :attr:`num_skipped` (per process) and returned as ``None``, which :func:`collate_pairs` drops.

    Args:
        path: the ``.hdf5`` file, e.g. ``yfcc-sift-2000-train.hdf5``.
        side_info: side channels to return in ``side``, in this order; any of ``"ratios"``, ``"mutuals"``, or
            ``()`` for files without them.
        on_error: ``"raise"`` or ``"skip"`` for a corrupt pair.
        max_pairs: read only the first ``max_pairs`` pairs (``None``: all).
        label_threshold: ``labels = ys < label_threshold`` (OANet: 1e-4).
        min_correspondences: a pair of fewer correspondences is corrupt (training's data modules: 8, what the
            eight-point needs; a batch subsampled to its smallest pair could not be trained on).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        UnreadableFileError: HDF5 cannot open it or read a required group (e.g. truncated or damaged bytes).
        OANetFormatError: a required group is missing or the groups' pair counts disagree.

    Example:
        >>> import tempfile
        >>> from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split
        >>> path = Path(tempfile.mkdtemp()) / "pairs.hdf5"
        >>> _ = generate_synthetic_split(path, 2, SyntheticConfig(num_correspondences=50), progress=False)
        >>> item = OANetPairs(path)[0]
        >>> item["xs"].shape, item["side"].shape
        (torch.Size([50, 4]), torch.Size([50, 2]))
    """

    def __init__(
        self,
        path: PathLike,
        side_info: Sequence[str] = DEFAULT_SIDE_INFO,
        on_error: str = "raise",
        max_pairs: Optional[int] = None,
        label_threshold: float = LABEL_THRESHOLD,
        min_correspondences: int = 1,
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
        if not min_correspondences >= 1:
            raise ValueError(f"min_correspondences must be >= 1, got {min_correspondences}")
        self.on_error = on_error
        self.min_correspondences = int(min_correspondences)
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
        """Reads the dataset of pair ``index`` in group ``key`` as float32; refuses a dtype that would be cast."""
        import h5py

        kinds = "fbiu" if key in FLAG_KEYS else "f"
        file = self._handle()
        try:
            dataset = file[key][str(index)]
            if isinstance(dataset, h5py.Dataset) and dataset.dtype.kind in kinds:
                return np.asarray(dataset[()], dtype=np.float32)
        except KeyError as err:
            raise CorruptPairError(self.path, index, key, f"dataset {str(index)!r} not found or unreadable ({err})") from err
        except _HDF5_ERRORS as err:
            raise CorruptPairError(self.path, index, key, f"cannot read ({type(err).__name__}: {err})") from err
        if isinstance(dataset, h5py.Dataset):
            expected = "floating point" if kinds == "f" else "floating point, bool or integer"
            raise CorruptPairError(
                self.path, index, key,
                f"stored as {dataset.dtype} ({expected} expected, OANet writes float32); it is not cast silently: "
                "rewrite the file",
            )
        raise CorruptPairError(self.path, index, key, f"expected a dataset of real numbers, got a {type(dataset).__name__}")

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
        n = _num_correspondences(raw["xs"], self.path, index, self.min_correspondences)
        xs = raw["xs"].reshape(n, 4)
        ys = _per_correspondence(raw["ys"], n, "ys", self.path, index)
        side = [_per_correspondence(raw[key], n, key, self.path, index) for key in self.side_info]
        for key, values in zip(self.side_info, side):
            low, high = SIDE_INFO_RANGES[SIDE_INFO_NAMES[key]]  # FNFilter's ranges of the same inputs
            if values.size and (values.min() < low or values.max() > high):
                raise CorruptPairError(self.path, index, key, f"values must lie in [{low:g}, {high:g}], got "
                                       f"{values.min():g} to {values.max():g}")
            between = values[(values != 0) & (values != 1)] if SIDE_INFO_NAMES[key] in SIDE_INFO_FLAGS else []
            if len(between):
                raise CorruptPairError(self.path, index, key, f"flags must be 0 or 1, got {len(between)} value(s) "
                                       f"between, e.g. {float(between[0]):g}")
        if ys.size and ys.min() < 0:
            raise CorruptPairError(self.path, index, "ys", f"epipolar distances cannot be negative, got {ys.min():g} "
                                   "(OANet's ys are squared distances, >= 0)")
        if raw["Rs"].shape != (3, 3):
            raise CorruptPairError(self.path, index, "Rs", f"expected shape (3, 3), got {raw['Rs'].shape}")
        if raw["ts"].size != 3 or raw["ts"].ndim > 2:
            raise CorruptPairError(self.path, index, "ts", f"expected shape (3, 1), got {raw['ts'].shape}")
        for key, check, name in (("Rs", check_rotation, "the matrix"), ("ts", check_translation, "the translation")):
            try:
                check(torch.from_numpy(raw[key].reshape(3, 3) if key == "Rs" else raw[key].reshape(3)), name)
            except InputError as err:
                raise CorruptPairError(self.path, index, key, str(err)) from None
        intrinsics = {
            name: _intrinsics(raw[f], raw[cx], raw[cy], (f, cx, cy), self.path, index)
            for name, (f, cx, cy) in INTRINSICS_KEYS.items()
        }
        for view, K in enumerate(intrinsics.values()):
            _check_normalized(xs[:, 2 * view:2 * view + 2], K, view, self.path, index)
        ys_tensor = torch.from_numpy(ys.copy())
        return {
            "xs": torch.from_numpy(xs.copy()),
            "ys": ys_tensor,
            "labels": inlier_labels(ys_tensor, self.label_threshold),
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
            TypeError: ``index`` is not an integer (a float, a slice, a bool).
            IndexError: ``index`` is out of range.
            CorruptPairError: the pair is corrupt and ``on_error="raise"``.
        """
        if isinstance(index, bool) or (isinstance(index, torch.Tensor) and index.is_floating_point()):
            raise TypeError(f"{self.path}: a pair index is an integer, got {index!r}")
        try:
            index = operator.index(index)  # int, NumPy and one-element integer tensors (a sampler's)
        except TypeError:
            raise TypeError(f"{self.path}: a pair index is an integer, got {type(index).__name__} {index!r}") from None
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


# ----------------------------------------------------------------------------- writer
def _canonical(key: str, value: Any, index: int) -> np.ndarray:
    """One pair's array of ``key`` as float32 in OANet's published shape."""
    array = np.asarray(value, dtype=np.float32)
    if key == "xs":
        if array.size % 4 or array.shape[-1] != 4:
            raise ValueError(f"pair {index}, key 'xs': expected (1, N, 4) or (N, 4), got {array.shape}")
        return array.reshape(1, -1, 4)
    shapes = {"ys": (-1, 1), "ratios": (-1,), "mutuals": (-1,), "Rs": (3, 3), "ts": (3, 1)}
    if key in ("f1s", "f2s"):
        if array.size not in (1, 2):
            raise ValueError(f"pair {index}, key {key!r}: expected [fx, fy] or one focal, got {array.shape}")
        return np.broadcast_to(array.reshape(-1), (2,)).reshape(1, 2).copy()
    if key in ("cx1s", "cy1s", "cx2s", "cy2s"):
        if array.size != 1:
            raise ValueError(f"pair {index}, key {key!r}: expected one value, got {array.shape}")
        return array.reshape(1)
    try:
        return array.reshape(shapes[key])
    except ValueError as err:
        raise ValueError(f"pair {index}, key {key!r}: cannot store shape {array.shape} as {shapes[key]}") from err


def write_oanet_hdf5(path: PathLike, pairs: Iterable[Mapping[str, Any]], keys: Sequence[str] = OANET_KEYS,
                     num_pairs: Optional[int] = None, progress: bool = False,
                     description: Optional[str] = None, overwrite: bool = False) -> int:
    """Writes pairs in OANet's HDF5 layout: one group per key, datasets ``"0"``, ``"1"``, ... in float32.

    Shapes follow the published table (``xs`` (1, N, 4), ``ys`` (N, 1), ``Rs`` (3, 3), ``ts`` (3, 1), ``ratios``
    and ``mutuals`` (N,), ``cx1s`` ... (1,), ``f1s`` and ``f2s`` (1, 2)); other entries of a pair dict are ignored.
    The file appears atomically (:mod:`kornia_fn.atomic`): written under a temporary name in the same folder,
    synced, then renamed, so an interrupted run leaves no half file at ``path``, and a failed one (or one with no
    pair) leaves an existing file as it was.

    Args:
        path: the ``.hdf5`` file to write.
        pairs: dicts holding at least ``keys``, e.g. from :func:`kornia_fn.data.synthetic.iter_synthetic_pairs`.
        keys: the groups to write (default: all twelve).
        num_pairs: the number of pairs, for the progress bar only.
        progress: show a progress bar.
        description: the progress bar's label.
        overwrite: replace an existing file at ``path``.

    Returns:
        The number of pairs written (at least one).

    Raises:
        OutputPathError: ``path`` is a folder, or exists and ``overwrite`` is False (before any pair is read).
        NoPairsError: ``pairs`` yields no pair: no file is written.
    """
    import h5py

    path = Path(path)
    written = 0
    with atomic_output(path, overwrite) as temporary:
        with h5py.File(temporary, "w") as file:
            groups = {key: file.create_group(key) for key in keys}
            for index, pair in enumerate(progress_bar(pairs, num_pairs, description or path.name, progress)):
                missing = [key for key in keys if key not in pair]
                if missing:
                    raise KeyError(f"pair {index} lacks key(s) {missing} needed by the OANet layout")
                for key in keys:
                    groups[key].create_dataset(str(index), data=_canonical(key, pair[key], index))
                written += 1
        if not written:
            raise NoPairsError(f"{path}: no pair to write, so no file was written (an existing one is left as it was)")
    return written


def concatenate_oanet_files(path: PathLike, files: Sequence[PathLike], max_pairs: Optional[Sequence[Optional[int]]] = None,
                            progress: bool = False, overwrite: bool = False) -> int:
    """Writes the pairs of several OANet files (with ratios and mutuals) into one, in order, atomically: e.g. the
    pairs of ``kornia-fn label``'s scenes, or real pairs beside synthetic ones for fine-tuning.

    Args:
        path: the ``.hdf5`` file to write.
        files: the OANet files to read, each with the side information ``ratios`` and ``mutuals``.
        max_pairs: per file, at most its first this many pairs (``None``: all); ``None``: all of every file.
        progress: show a progress bar.
        overwrite: replace an existing file at ``path``.

    Returns:
        The number of pairs written.

    Raises:
        InputError: ``max_pairs`` does not give one entry per file, or an entry is not a positive integer.
        OutputPathError: ``path`` is a folder, or exists and ``overwrite`` is False.
        NoPairsError: the files hold no pair.
    """
    files = [Path(file) for file in files]
    limits = [None] * len(files) if max_pairs is None else list(max_pairs)
    if len(limits) != len(files):
        raise InputError(f"max_pairs: {len(limits)} entries for {len(files)} files; give one per file")
    bad = [limit for limit in limits if limit is not None and (isinstance(limit, bool) or not isinstance(
        limit, (int, np.integer)) or limit < 1)]
    if bad:
        raise InputError(f"max_pairs: {bad[0]!r} is not a positive integer (or None for all pairs)")

    def pairs() -> Iterator[dict[str, np.ndarray]]:
        for file, limit in zip(files, limits):
            data = OANetPairs(file, side_info=SIDE_INFO_KEYS, max_pairs=limit)
            try:
                for index in range(len(data)):
                    yield data.read_raw(index)
            finally:
                data.close()

    return write_oanet_hdf5(path, pairs(), progress=progress, description=Path(path).name, overwrite=overwrite)


# ----------------------------------------------------------------------------- summary
def _quantiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {}
    q = np.percentile(values, [5, 25, 50, 75, 95])
    return {"mean": float(values.mean()), "min": float(values.min()), "p5": float(q[0]), "p25": float(q[1]),
            "median": float(q[2]), "p75": float(q[3]), "p95": float(q[4]), "max": float(values.max())}


def summarize_oanet_file(path: PathLike, label_threshold: float = LABEL_THRESHOLD,
                         max_pairs: Optional[int] = None) -> dict[str, Any]:
    """Statistics of an OANet-format file (synthetic or real), read with :class:`OANetPairs`.

    Args:
        path: the file.
        label_threshold: the label rule, ``ys < label_threshold``.
        max_pairs: look at the first pairs only.

    Returns:
        A dict: ``num_pairs``; ``correspondences``, ``inlier_ratio`` (by the label rule, per pair),
        ``rotation_deg`` and ``focal_px`` (image 0) as quantile dicts; ``share_of_pairs_with_inlier_ratio_below``
        for 5 %, 10 % and 20 %; ``ratio_mean`` and ``mutual_rate`` for labelled inliers and outliers.
    """
    pairs = OANetPairs(path, side_info=("ratios", "mutuals"), max_pairs=max_pairs, label_threshold=label_threshold)
    sizes, inlier_ratios, rotations, focals = [], [], [], []
    ratio_sums, mutual_sums, counts = np.zeros(2), np.zeros(2), np.zeros(2)
    for i in range(len(pairs)):
        item = pairs[i]
        labels = item["labels"].numpy()
        side = item["side"].numpy()
        sizes.append(len(labels))
        inlier_ratios.append(labels.mean())
        rotations.append(float(rotation_angle(item["R"].to(torch.float64)[None])[0]))
        focals.append(float(item["K0"][0, 0]))
        for slot, selection in ((0, labels), (1, ~labels)):
            ratio_sums[slot] += side[selection, 0].sum()
            mutual_sums[slot] += side[selection, 1].sum()
            counts[slot] += selection.sum()
    pairs.close()
    ratios = np.asarray(inlier_ratios)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio_mean, mutual_rate = ratio_sums / counts, mutual_sums / counts
    return {
        "num_pairs": len(sizes),
        "correspondences": _quantiles(np.asarray(sizes, dtype=float)),
        "inlier_ratio": _quantiles(ratios),
        "share_of_pairs_with_inlier_ratio_below": {str(x): float((ratios < x).mean()) if ratios.size else math.nan
                                                   for x in (0.05, 0.1, 0.2)},
        "ratio_mean": {"inlier": float(ratio_mean[0]), "outlier": float(ratio_mean[1])},
        "mutual_rate": {"inlier": float(mutual_rate[0]), "outlier": float(mutual_rate[1])},
        "rotation_deg": _quantiles(np.asarray(rotations)),
        "focal_px": _quantiles(np.asarray(focals)),
    }


def format_summary(summary: Mapping[str, Any]) -> str:
    """:func:`summarize_oanet_file`'s dict as readable lines."""
    lines = [f"pairs: {summary['num_pairs']}"]
    for name in ("correspondences", "inlier_ratio", "rotation_deg", "focal_px"):
        stats = summary[name]
        lines.append(f"{name}: " + ", ".join(f"{k} {v:.4g}" for k, v in stats.items()))
    below = summary["share_of_pairs_with_inlier_ratio_below"]
    lines.append("share of pairs with inlier ratio below: " + ", ".join(f"{k}: {v:.3f}" for k, v in below.items()))
    lines.append("mean Lowe ratio: inliers {inlier:.3f}, outliers {outlier:.3f}".format(**summary["ratio_mean"]))
    lines.append("mutual rate: inliers {inlier:.3f}, outliers {outlier:.3f}".format(**summary["mutual_rate"]))
    return "\n".join(lines)
