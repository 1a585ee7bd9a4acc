r"""hloc's feature and match files (``features.h5``, ``matches.h5``), written by ``kornia-fn match --hloc DIR``.

The layout of `hloc <https://github.com/cvg/Hierarchical-Localization>`_ (its ``extract_features`` and
``match_features`` outputs), so that hloc's ``reconstruction`` / ``triangulation`` and its other readers take the
files as they are:

- ``features.h5``: one group per image, named by its path relative to the image folder (a ``/`` in the name makes
  nested groups, as in hloc), holding ``keypoints`` :math:`(N, 2)` float32, pixels of the image file (downscaled
  keypoints are scaled back, as hloc does), pixel centres at integers (hloc adds COLMAP's 0.5 when it imports them),
  and ``image_size`` :math:`(2,)` int, ``(width, height)`` of the image file.
- ``matches.h5``: one group per pair, named :func:`names_to_pair` ``(name0, name1)`` (hloc's current naming,
  ``name0/name1`` with each name's ``/`` as ``-``; hloc's readers also find the older ``name0_name1``), holding
  ``matches0`` :math:`(N_0,)` int32, the index in image 1's keypoints of each keypoint of image 0 or -1, and
  ``matching_scores0`` :math:`(N_0,)` float32, FNFilter's weight of each match kept (0 elsewhere).

**Only FNFilter's verified inlier matches** go into ``matches0``: a pair the decision of
:mod:`kornia_fn.sfm.verification` rejects gets a group of all -1 (so that hloc finds every pair of the pair list,
with no match). Each pair group also carries the attributes ``verified`` and ``score`` (hloc ignores them). hloc's
``triangulation.import_matches(..., skip_geometric_verification=True)`` then takes them as the verified matches.

Each write opens the file, writes one image or pair and closes it, so a killed run leaves whole groups; a run with
``append`` skips the pairs the file holds (:meth:`HlocWriter.has_pair`) and checks the images it holds. Each image
group may carry its file's SHA-256 (attribute ``sha256``): an image whose file changed since is then refused
(:func:`check_hloc_folder`) before anything is written.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch

from kornia_fn.errors import ChangedImagesError, InputError, OutputPathError
from kornia_fn.sfm.database import _numpy

__all__ = ["FEATURES_FILE", "MATCHES_FILE", "HlocWriter", "check_hloc_folder", "names_to_pair", "read_hloc_matches"]

PathLike = Union[str, os.PathLike]

#: The files of an hloc folder, as hloc names them by default.
FEATURES_FILE = "features.h5"
MATCHES_FILE = "matches.h5"


def names_to_pair(name0: str, name1: str, separator: str = "/") -> str:
    """The key of a pair in hloc's ``matches.h5``: both names with ``/`` as ``-``, joined by ``separator``.

    hloc writes ``/`` (nested groups); ``separator="_"`` gives the older naming its readers still accept.

    Example:
        >>> names_to_pair("seq/a.jpg", "b.jpg"), names_to_pair("a.jpg", "b.jpg", "_")
        ('seq-a.jpg/b.jpg', 'a.jpg_b.jpg')
    """
    return separator.join((name0.replace("/", "-"), name1.replace("/", "-")))


def check_hloc_folder(folder: PathLike, overwrite: bool = False, append: bool = False,
                      image_sha256: Optional[Mapping[str, Optional[str]]] = None) -> Path:
    """Fails before any work when ``folder`` cannot take the hloc files; writes nothing.

    Args:
        folder: the folder of ``features.h5`` and ``matches.h5``.
        overwrite: existing files are to be replaced.
        append: existing files are to be added to.
        image_sha256: the SHA-256 of this run's image files by name (``None`` values: unknown), compared with the
            ones ``features.h5`` stores (``append``).

    Raises:
        OutputPathError: ``folder`` is a file or not writable, or holds ``features.h5`` / ``matches.h5`` and
            neither ``overwrite`` nor ``append`` is given (the message names both flags), or (``append``) one of
            them is not an HDF5 file.
        ChangedImagesError: (``append``) an image ``features.h5`` holds changed since (its stored SHA-256 differs).
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputPathError(f"--hloc {folder} is a file; give a folder (features.h5 and matches.h5 go there)")
    nearest = folder
    while not nearest.exists():
        nearest = nearest.parent
    if not nearest.is_dir() or not os.access(nearest, os.W_OK | os.X_OK):
        raise OutputPathError(f"--hloc {folder}: no write permission in {nearest}")
    existing = [name for name in (FEATURES_FILE, MATCHES_FILE) if (folder / name).exists()]
    if existing and not (overwrite or append):
        raise OutputPathError(f"--hloc {folder} holds {' and '.join(existing)} already; pass --overwrite to replace "
                              "them or --append to add to them (resume)")
    if append and existing:
        import h5py

        for name in existing:
            if not h5py.is_hdf5(folder / name):
                raise OutputPathError(f"--hloc: {folder / name} is not an HDF5 file; pass --overwrite to replace it, "
                                      "or give another --hloc folder")
        if image_sha256 is not None and FEATURES_FILE in existing:
            changed = [name for name, sha in _stored_sha256(folder / FEATURES_FILE).items()
                       if name in image_sha256 and image_sha256[name] not in (None, sha)]
            if changed:
                raise ChangedImagesError(f"--hloc {folder / FEATURES_FILE}", changed, "pass --overwrite to replace "
                                         "the files, or give another --hloc folder")
    return folder


def _stored_sha256(features: Path) -> dict[str, str]:
    """The ``sha256`` attribute of each image group of ``features.h5`` that has one, by image name."""
    import h5py

    stored: dict[str, str] = {}

    def visit(name: str, item: Any) -> None:
        if isinstance(item, h5py.Group) and "sha256" in item.attrs:
            stored[name] = str(item.attrs["sha256"])

    try:
        with h5py.File(features, "r") as file:
            file.visititems(visit)
    except OSError as error:
        raise OutputPathError(f"--hloc: {features} cannot be read ({error}); pass --overwrite to replace it, or give "
                              "another --hloc folder") from None
    return stored


class HlocWriter:
    """hloc's ``features.h5`` and ``matches.h5`` in a folder, one image or pair per write.

    Args:
        folder: the folder (made if missing).
        overwrite: replace existing files.
        append: add to existing files.
        image_sha256: the SHA-256 of the image files by name: an image ``features.h5`` holds whose stored hash
            differs is refused (:func:`check_hloc_folder`).

    Raises:
        OutputPathError: see :func:`check_hloc_folder`; or a file that is not HDF5.
        ChangedImagesError: see :func:`check_hloc_folder`.

    Example:
        >>> import tempfile
        >>> from types import SimpleNamespace
        >>> hloc = HlocWriter(Path(tempfile.mkdtemp()))
        >>> hloc.add_image("a.jpg", torch.rand(4, 2) * 60, (48, 64))
        >>> hloc.add_image("b.jpg", torch.rand(3, 2) * 60, (48, 64))
        >>> result = SimpleNamespace(idxs=torch.tensor([[0, 2], [1, 0], [2, 1], [3, 1]]),
        ...                          inliers=torch.tensor([True, False, True, False]), verified=True, score=45.0)
        >>> hloc.add_pair("a.jpg", "b.jpg", result, weights=torch.tensor([0.9, 0.1, 0.8, 0.2]))
        >>> read_hloc_matches(hloc.folder / "matches.h5", "a.jpg", "b.jpg").tolist()
        [[0, 2], [2, 1]]
    """

    def __init__(self, folder: PathLike, overwrite: bool = False, append: bool = False,
                 image_sha256: Optional[Mapping[str, Optional[str]]] = None) -> None:
        import h5py

        self.h5py = h5py
        self.folder = check_hloc_folder(folder, overwrite=overwrite, append=append, image_sha256=image_sha256)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.features, self.matches = self.folder / FEATURES_FILE, self.folder / MATCHES_FILE
        for path in (self.features, self.matches):
            if path.exists() and overwrite:
                path.unlink()
            try:
                with h5py.File(path, "a"):
                    pass
            except OSError as error:
                raise OutputPathError(f"--hloc: {path} is not an HDF5 file ({error}); pass --overwrite to replace "
                                      "it") from None
        self._pairs: set[str] = set()  # the keys of the pairs matches.h5 holds, read once
        with h5py.File(self.matches, "r") as file:
            file.visititems(lambda key, item: self._pairs.add(key.rsplit("/", 1)[0])
                            if key.endswith("/matches0") else None)

    def has_image(self, name: str) -> bool:
        """Whether ``features.h5`` holds the image ``name``."""
        with self.h5py.File(self.features, "r") as file:
            return name in file and "keypoints" in file[name]

    def check_image(self, name: str, keypoints: Union[torch.Tensor, np.ndarray], size: tuple[int, int]) -> None:
        """Fails when the stored keypoints or size of ``name`` are not those given (see :meth:`add_image`).

        Raises:
            InputError: they differ (another ``--features``, ``--num-features`` or ``--max-size``).
        """
        points = _numpy(keypoints, np.float32).reshape(-1, 2)
        with self.h5py.File(self.features, "r") as file:
            held = file[name]["keypoints"][()]
            held_size = tuple(int(v) for v in file[name]["image_size"][()]) if "image_size" in file[name] else None
        if held_size != (int(size[1]), int(size[0])) or held.shape != points.shape or (
                held.size and np.abs(held - points).max() > 1e-3):
            raise InputError(f"--hloc {self.features}: image {name!r} holds {held.shape[0]} keypoints of an image "
                             f"of size {held_size} there, {points.shape[0]} of size {(int(size[1]), int(size[0]))} "
                             "now (other --features, --num-features or --max-size, or an image file changed since): "
                             "pass --overwrite to replace the files, or give another --hloc folder")

    def add_image(self, name: str, keypoints: Union[torch.Tensor, np.ndarray], size: tuple[int, int],
                  sha256: Optional[str] = None) -> None:
        r"""One image's group: ``keypoints`` and ``image_size`` (replaced if the group exists).

        Args:
            name: the image's path relative to the image folder.
            keypoints: pixels of the image file, pixel centres at integers.
            size: ``(height, width)`` of the image file (stored as hloc's ``(width, height)``).
            sha256: the SHA-256 of the image file, stored as the group's ``sha256`` attribute (hloc ignores it).

        Shape:
            - keypoints: :math:`(N, 2)`
        """
        with self.h5py.File(self.features, "a") as file:
            if name in file:
                del file[name]
            group = file.create_group(name)
            group.create_dataset("keypoints", data=_numpy(keypoints, np.float32).reshape(-1, 2))
            group.create_dataset("image_size", data=np.array([int(size[1]), int(size[0])], dtype=np.int64))
            if sha256 is not None:
                group.attrs["sha256"] = sha256

    def has_pair(self, name0: str, name1: str) -> bool:
        """Whether ``matches.h5`` holds the pair, in either order."""
        return any(names_to_pair(a, b, separator) in self._pairs
                   for a, b in ((name0, name1), (name1, name0)) for separator in ("/", "_"))

    def add_pair(self, name0: str, name1: str, result: Any,
                 weights: Optional[Union[torch.Tensor, np.ndarray]] = None) -> None:
        r"""One pair's group: the verified inlier matches as ``matches0`` and ``matching_scores0``.

        Args:
            name0: image 0 (its keypoints are the rows of ``matches0``).
            name1: image 1.
            result: a :class:`~kornia_fn.sfm.pairs.PairResult` (or anything with its ``idxs`` :math:`(M, 2)`,
                ``inliers`` :math:`(M,)`, ``verified`` and ``score``).
            weights: :math:`(M,)` FNFilter's weight of each match, the ``matching_scores0``; ``None``: 1.

        Raises:
            KeyError: ``features.h5`` does not hold image 0.
        """
        with self.h5py.File(self.features, "r") as file:
            num0 = int(file[name0]["keypoints"].shape[0])
        idxs = _numpy(result.idxs, np.int64).reshape(-1, 2)
        keep = _numpy(result.inliers, bool).reshape(-1) if result.verified else np.zeros(len(idxs), bool)
        weights = np.ones(len(idxs), np.float32) if weights is None else _numpy(weights, np.float32).reshape(-1)
        matches0 = np.full(num0, -1, dtype=np.int32)
        scores0 = np.zeros(num0, dtype=np.float32)
        matches0[idxs[keep, 0]] = idxs[keep, 1]
        scores0[idxs[keep, 0]] = weights[keep]
        key = names_to_pair(name0, name1)
        with self.h5py.File(self.matches, "a") as file:
            if key in file:
                del file[key]
            group = file.create_group(key)
            group.create_dataset("matches0", data=matches0)
            group.create_dataset("matching_scores0", data=scores0)
            group.attrs["verified"] = bool(result.verified)
            group.attrs["score"] = float(result.score)
        self._pairs.add(key)


def read_hloc_matches(path: PathLike, name0: str, name1: str) -> np.ndarray:
    r"""The matches of a pair in an hloc ``matches.h5`` as rows ``[index in image 0, index in image 1]``.

    Finds the pair as hloc does: either naming (``/`` or ``_``), either order (a reversed pair's matches are
    swapped back).

    Returns:
        :math:`(M, 2)` int64.

    Raises:
        KeyError: the file does not hold the pair.
    """
    import h5py

    with h5py.File(path, "r") as file:
        for separator in ("/", "_"):
            for a, b, swap in ((name0, name1, False), (name1, name0, True)):
                key = names_to_pair(a, b, separator)
                if f"{key}/matches0" in file:
                    matches0 = file[key]["matches0"][()]
                    rows = np.flatnonzero(matches0 != -1)
                    pairs = np.stack([rows, matches0[rows]], 1).astype(np.int64)
                    return pairs[:, ::-1] if swap else pairs
    raise KeyError(f"{path} holds no pair {name0!r} {name1!r}")
