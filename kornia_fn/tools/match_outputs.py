"""What ``kornia-fn match --images ... --database DB --hloc DIR`` writes beside its results file: the COLMAP
database (:class:`kornia_fn.sfm.database.ColmapDatabase`) and hloc's files (:class:`kornia_fn.sfm.hloc.HlocWriter`),
in the pixels of the image files, one image and one pair at a time (:class:`MatchOutputs`). One process writes them:
with ``--devices`` it is process 0, from the ranks' spooled pairs (``training/collection.py``).
"""

from __future__ import annotations

import argparse
from typing import Any

import torch

from kornia_fn.sfm.pairs import PairResult
from kornia_fn.tools.common import MatchError
from kornia_fn.tools.features import ImageFeatures

__all__ = ["MatchOutputs", "check_outputs", "full_resolution", "fundamental_of_files"]

Pair = tuple[str, str]


def check_outputs(args: argparse.Namespace) -> None:
    """``--database`` and ``--hloc`` checked before any work (paths, existing files and flags, pycolmap)."""
    if args.database is not None:
        from kornia_fn.sfm.database import check_database_path, import_pycolmap

        try:
            import_pycolmap()
        except ImportError as error:
            raise MatchError(f"--database: {error}") from None
        check_database_path(args.database, overwrite=args.overwrite, append=args.append)
    if args.hloc is not None:
        from kornia_fn.sfm.hloc import check_hloc_folder

        check_hloc_folder(args.hloc, overwrite=args.overwrite, append=args.append)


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
    """``--database`` and ``--hloc`` of a run: opened after the results file, written per image and pair."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.db = self.hloc = None
        self.names: list[str] = []
        self.images: dict[str, tuple[int, Any]] = {}  # written or checked this run: (database id or -1, scale)
        if args.database is not None:
            from kornia_fn.sfm.database import ColmapDatabase

            self.db = ColmapDatabase(args.database, overwrite=args.overwrite, append=args.append)
            self.names.append(str(args.database))
        if args.hloc is not None:
            from kornia_fn.sfm.hloc import HlocWriter

            try:
                self.hloc = HlocWriter(args.hloc, overwrite=args.overwrite, append=args.append)
            except BaseException:
                self.close()
                raise
            self.names.append(str(args.hloc))

    def __enter__(self) -> "MatchOutputs":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self.db is not None:
            self.db.close()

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
        image_id = -1
        if self.db is not None:
            image_id = self.db.image_id(name)
            if image_id is None:
                image_id = self.db.add_image(name, K, image.size, keypoints,
                                             prior_focal_length=source != "approximate")
            else:
                self.db.check_image(name, K, image.size, keypoints)
        if self.hloc is not None:
            if self.hloc.has_image(name):
                self.hloc.check_image(name, keypoints, image.size)
            else:
                self.hloc.add_image(name, keypoints, image.size)
        self.images[name] = (image_id, image.scale)

    def add_pair(self, result: PairResult, weights: torch.Tensor, calibrated: bool) -> None:
        """A pair's verdict into each output that lacks it (its images added first, :meth:`add_image`)."""
        pair = (result.name0, result.name1)
        (id0, scale0), (id1, scale1) = self.images[pair[0]], self.images[pair[1]]
        if self.db is not None and not self.db.has_pair(id0, id1):
            F = fundamental_of_files(result.F, scale0, scale1) if result.verified else result.F
            self.db.add_pair(id0, id1, result._replace(F=F), calibrated=calibrated)
        if self.hloc is not None and not self.hloc.has_pair(*pair):
            self.hloc.add_pair(*pair, result, weights=weights)
