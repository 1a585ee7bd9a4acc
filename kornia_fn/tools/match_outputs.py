"""What ``kornia-fn match --images ... --database DB --hloc DIR`` writes beside its results file: the COLMAP
database (:class:`kornia_fn.sfm.database.ColmapDatabase`) and hloc's files (:class:`kornia_fn.sfm.hloc.HlocWriter`),
in the pixels of the image files, one image and one pair at a time (:class:`MatchOutputs`). One process writes them:
with ``--devices`` it is process 0, from the ranks' spooled pairs (``training/collection.py``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import torch

from kornia_fn.sfm.pairs import PairResult
from kornia_fn.tools.common import UNCALIBRATED_SOURCES, MatchError
from kornia_fn.tools.features import ImageFeatures

__all__ = ["MatchOutputs", "check_outputs", "full_resolution", "fundamental_of_files"]

Pair = tuple[str, str]


def refuse_colliding_names(pairs: Sequence[tuple[str, str]], key: Any, flag: str, both_orders: bool = False) -> None:
    """Refuses two pairs that one output would file under one name (``key(name0, name1)``: ``a.jpg`` with
    ``sub/b.jpg`` and with ``sub-b.jpg``), one written over the other; ``both_orders``: a reader that looks a pair up
    either way round (hloc's) counts ``key(name1, name0)`` too.

    Example:
        >>> refuse_colliding_names([("a.jpg", "sub/b.jpg"), ("a.jpg", "c.jpg")], lambda a, b: f"{a}/{b}", "--x")
    """
    seen: dict[str, tuple[str, str]] = {}
    for pair in pairs:
        for name in {key(*pair), key(pair[1], pair[0])} if both_orders else {key(*pair)}:
            other = seen.setdefault(name, pair)
            if other != pair and other != pair[::-1]:
                raise MatchError(f"{flag}: the pairs {other[0]} / {other[1]} and {pair[0]} / {pair[1]} would both be "
                                 f"{name!r} there (its names write '/' as '-'), one over the other; rename an image")


def check_outputs(args: argparse.Namespace, hashes: Optional[Mapping[str, Optional[str]]] = None,
                  names: Sequence[str] = (), pairs: Sequence[tuple[str, str]] = ()) -> None:
    """Every output checked before any work: no file given to two of them, none that the run reads (``--calib``,
    ``--gt``, ``--pairs``, the images ``names``); ``--database`` and ``--hloc`` (paths, existing files and flags,
    pycolmap, and, with ``--append``, the images they hold whose files changed since: ``hashes``, the SHA-256 of the
    run's images)."""
    _refuse_shared_paths(args)
    _refuse_inputs(args, names)
    if args.database is not None:
        from kornia_fn.sfm.database import check_database_path, import_pycolmap

        try:
            import_pycolmap()
        except ImportError as error:
            raise MatchError(f"--database: {error}") from None
        check_database_path(args.database, overwrite=args.overwrite, append=args.append, image_sha256=hashes)
    if args.hloc is not None:
        from kornia_fn.sfm.hloc import check_hloc_folder, names_to_pair

        refuse_colliding_names(pairs, names_to_pair, "--hloc", both_orders=True)

        check_hloc_folder(args.hloc, overwrite=args.overwrite, append=args.append, image_sha256=hashes)


def _output_files(args: argparse.Namespace) -> list[tuple[str, Path]]:
    """Each flag's output files and folders: ``--results``, the database and SQLite's files beside it, the hloc
    folder and its two files, the pictures' folder."""
    outputs = [("--results", Path(args.results))]
    if args.database is not None:
        outputs += [("--database", Path(f"{args.database}{suffix}")) for suffix in ("", "-wal", "-shm", "-journal")]
    if args.hloc is not None:
        from kornia_fn.sfm.hloc import FEATURES_FILE, MATCHES_FILE

        outputs += [("--hloc", Path(args.hloc) / name) for name in ("", FEATURES_FILE, MATCHES_FILE)]
    if args.pictures is not None:
        outputs.append(("--pictures", Path(args.pictures)))
    return outputs


def _identity(path: Path) -> Any:
    """What makes two paths one file: the device and inode of an existing one (links), else the resolved path."""
    try:
        status = path.stat()
        return status.st_dev, status.st_ino
    except OSError:
        return os.path.realpath(path)


def _refuse_shared_paths(args: argparse.Namespace) -> None:
    """Refuses one path given to two outputs (``--results X --database X``): each would write over the other."""
    seen: dict[Any, tuple[str, Path]] = {}
    for flag, path in _output_files(args):
        key = _identity(path)
        if key in seen and seen[key][0] != flag and {flag, seen[key][0]} != {"--hloc", "--pictures"}:
            other_flag, other = seen[key]
            raise MatchError(f"{other_flag} {other} and {flag} {path} are one file: each output needs a path of its "
                             "own (one would be written over the other); give another path to one of them")
        seen.setdefault(key, (flag, path))


def _input_files(args: argparse.Namespace, names: Sequence[str]) -> list[tuple[str, Path]]:
    """The files the run reads: ``--calib`` / ``--gt`` / ``--pairs`` (a model folder's files) and the images."""
    inputs = []
    for flag in ("calib", "gt", "pairs"):
        path = getattr(args, flag, None)
        if path is None:
            continue
        path = Path(path)
        files = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]
        inputs += [(f"--{flag}", file) for file in files]
    return inputs + [("--images", Path(args.images) / name) for name in names]


def _refuse_inputs(args: argparse.Namespace, names: Sequence[str]) -> None:
    """Refuses an output that is a file the run reads (``--results`` over ``--calib``): it would be lost."""
    inputs = {_identity(path): (flag, path) for flag, path in _input_files(args, names) if path.exists()}
    for flag, path in _output_files(args):
        if path.exists() and _identity(path) in inputs:
            input_flag, input_path = inputs[_identity(path)]
            raise MatchError(f"{flag} {path} is {input_flag} {input_path}, which the run reads: writing it would "
                             "destroy it (even with --overwrite); give the output another path")


def full_resolution(keypoints: torch.Tensor, scale: tuple[float, float]) -> torch.Tensor:
    """Keypoints of the image as loaded (``scale``: loaded over file size) in the pixels of the image file, pixel
    centres aligned as :func:`kornia_fn.io.scale_intrinsics` aligns them."""
    s = torch.tensor(scale, dtype=torch.float64)
    return ((keypoints.cpu().double() + 0.5) / s - 0.5).float()


def fundamental_of_files(F: torch.Tensor, scale0: tuple[float, float], scale1: tuple[float, float]) -> torch.Tensor:
    r"""F of the loaded images to F of the image files: :math:`A_1^\top F A_0`, :math:`A` a file pixel to a loaded
    one, :math:`u \mapsto (u + 0.5) s - 0.5`."""
    def A(scale: tuple[float, float]) -> torch.Tensor:
        sx, sy = scale
        return torch.tensor([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]],
                            dtype=torch.float64)

    return A(scale1).T @ F.double() @ A(scale0)


class MatchOutputs:
    """``--database`` and ``--hloc`` of a run: opened after the results file, written per image and pair.

    Each image's file SHA-256 (``hashes``) is stored with its keypoints, and an output that holds an image whose
    file changed since is refused when opened. A run that fails before it added a pair (a refused image) removes
    the files it made: nothing half-made is left.

    Args:
        args: the options of ``kornia-fn match``.
        hashes: the SHA-256 of the image files by name (:class:`~kornia_fn.tools.common.ImageHashes`); ``None``:
            none stored or checked.
    """

    def __init__(self, args: argparse.Namespace, hashes: Optional[Mapping[str, Optional[str]]] = None) -> None:
        self.db = self.hloc = None
        self.hashes = hashes
        self.names: list[str] = []
        self.images: dict[str, tuple[int, Any]] = {}  # written or checked this run: (database id or -1, scale)
        self.pairs_added = 0
        self.new = [path for flag, path in reversed(_output_files(args))  # a folder after its files
                    if flag in ("--database", "--hloc") and not (path.exists() or path.is_symlink())]
        try:
            if args.database is not None:
                from kornia_fn.sfm.database import ColmapDatabase

                self.db = ColmapDatabase(args.database, overwrite=args.overwrite, append=args.append,
                                         image_sha256=hashes)
                self.names.append(str(args.database))
            if args.hloc is not None:
                from kornia_fn.sfm.hloc import HlocWriter

                self.hloc = HlocWriter(args.hloc, overwrite=args.overwrite, append=args.append, image_sha256=hashes)
                self.names.append(str(args.hloc))
        except BaseException:
            self.discard_new()
            raise

    def __enter__(self) -> "MatchOutputs":
        return self

    def __exit__(self, kind: Any, *exc: Any) -> None:
        if kind is not None and not self.pairs_added:
            self.discard_new()
        self.close()

    def close(self) -> None:
        if self.db is not None:
            self.db.close()

    def discard_new(self) -> None:
        """Closes the outputs and removes the files (and the hloc folder) this run made; for a run that added no
        pair (refused before its first pair)."""
        self.close()
        for path in self.new:
            if path.is_dir():
                with contextlib.suppress(OSError):  # not empty: a file of the user's is there
                    path.rmdir()
            else:
                path.unlink(missing_ok=True)

    def has_pair(self, pair: Pair) -> bool:
        """Whether every output holds the pair (True with none)."""
        if self.db is not None:
            ids = [self.db.image_id(name) for name in pair]
            if None in ids or not self.db.has_pair(*ids):
                return False
        return self.hloc is None or self.hloc.has_pair(*pair)

    def add_image(self, name: str, image: ImageFeatures, K: torch.Tensor, source: str) -> None:
        """An image (once a run): added to each output, or, if the output holds it, checked against it.

        Args:
            name: the image.
            image: its features at the resolution loaded.
            K: its intrinsics for the image file.
            source: where ``K`` comes from (``"approximate"``: a guess, no prior focal length).
        """
        if name in self.images or (self.db is None and self.hloc is None):
            return
        keypoints = full_resolution(image.keypoints, image.scale)
        refined = source in UNCALIBRATED_SOURCES  # the mapper refines EXIF or guessed intrinsics
        image_id = -1
        if self.db is not None:
            image_id = self.db.image_id(name)
            if image_id is None:
                image_id = self.db.add_image(name, K, image.size, keypoints,
                                             prior_focal_length=source != "approximate", refined=refined)
            else:
                self.db.check_image(name, K, image.size, keypoints, refined=refined)
        if self.hloc is not None:
            if self.hloc.has_image(name):
                self.hloc.check_image(name, keypoints, image.size)
            else:
                self.hloc.add_image(name, keypoints, image.size,
                                    sha256=self.hashes[name] if self.hashes is not None else None)
        self.images[name] = (image_id, image.scale)

    def add_pair(self, result: PairResult, weights: torch.Tensor, calibrated: bool) -> None:
        """A pair's verdict into each output that lacks it (its images added first, :meth:`add_image`)."""
        pair = (result.name0, result.name1)
        (id0, scale0), (id1, scale1) = self.images[pair[0]], self.images[pair[1]]
        if self.db is not None and not self.db.has_pair(id0, id1):
            F = fundamental_of_files(result.F, scale0, scale1) if result.verified else result.F
            self.db.add_pair(id0, id1, result._replace(F=F), calibrated=calibrated)
            self.pairs_added += 1
        if self.hloc is not None and not self.hloc.has_pair(*pair):
            self.hloc.add_pair(*pair, result, weights=weights)
            self.pairs_added += 1
