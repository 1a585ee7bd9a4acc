r"""A COLMAP database written through :class:`pycolmap.Database`: cameras, images, keypoints, matches, geometries.

What ``colmap mapper`` and :func:`pycolmap.incremental_mapping` read: one camera, rig and frame per image (as
COLMAP's own feature extraction writes them), each image's keypoints, the raw matches of every pair, and, for the
pairs the verifier accepts, a two-view geometry with its inlier matches.

Coordinates: kornia_fn puts pixel centres at integers (OpenCV); COLMAP puts them at ``+0.5`` (the image's corner
is ``(0, 0)``). :class:`ColmapDatabase` shifts keypoints, principal points and fundamental matrices by half a
pixel on the way in, so the caller passes everything in kornia_fn's convention. Relative poses are those of
:class:`~kornia_fn.filter.FNFilter`, :math:`X_1 = R X_0 + t`, which is COLMAP's ``cam2_from_cam1``.

pycolmap is imported here only (the ``sfm`` extra): ``pip install kornia_fn[sfm]``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch

from kornia_fn.errors import InputError, OutputPathError

__all__ = ["COLMAP_PIXEL_OFFSET", "ColmapDatabase", "import_pycolmap"]

PathLike = Union[str, os.PathLike]

#: COLMAP's pixel coordinates minus kornia_fn's (OpenCV's): pixel centres at 0.5 instead of 0.
COLMAP_PIXEL_OFFSET = 0.5


def import_pycolmap() -> Any:
    """``import pycolmap``, or an error that says how to install it.

    Raises:
        ImportError: pycolmap is not installed.
    """
    try:
        import pycolmap
    except ImportError as error:
        raise ImportError("kornia_fn.sfm needs pycolmap: pip install 'kornia_fn[sfm]' (or pip install pycolmap)") \
            from error
    return pycolmap


def _numpy(x: Union[torch.Tensor, np.ndarray], dtype: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.ascontiguousarray(np.asarray(x, dtype=dtype))


def _fundamental_to_colmap(F: np.ndarray) -> np.ndarray:
    """F of pixel centres at integers to F of COLMAP's pixel centres at 0.5: :math:`S^\top F S`, S the shift."""
    shift = np.array([[1.0, 0.0, -COLMAP_PIXEL_OFFSET], [0.0, 1.0, -COLMAP_PIXEL_OFFSET], [0.0, 0.0, 1.0]])
    out = shift.T @ F @ shift
    return out / np.linalg.norm(out)


def _matches(idxs: Union[torch.Tensor, np.ndarray], num0: int, num1: int, what: str) -> np.ndarray:
    array = _numpy(idxs, np.int64).reshape(-1, 2)
    if array.size and (array.min() < 0 or array[:, 0].max() >= num0 or array[:, 1].max() >= num1):
        raise InputError(f"ColmapDatabase: {what} point outside the keypoints ({num0} and {num1} keypoints)")
    return array.astype(np.uint32)


class ColmapDatabase:
    r"""A COLMAP database file, new (or, with ``append``, an existing one), written through :class:`pycolmap.Database`.

    Args:
        path: the database file (``*.db``).
        overwrite: replace an existing file; without it an existing file is refused (before anything is written).
        append: open an existing file to add to it (what it holds is kept: :meth:`image_ids`, :meth:`has_matches`);
            a missing file is created as without it.

    Raises:
        OutputPathError: ``path`` exists (and neither ``overwrite`` nor ``append``), is a folder, or its folder does
            not exist.
        ImportError: pycolmap is not installed.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> K = torch.tensor([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
        >>> with ColmapDatabase(folder / "a.db") as db:
        ...     a = db.add_image("a.jpg", K, (480, 640), torch.rand(20, 2) * 400)
        ...     b = db.add_image("b.jpg", K, (480, 640), torch.rand(30, 2) * 400)
        ...     db.add_matches(a, b, torch.stack([torch.arange(20), torch.arange(20)], 1))
        ...     db.add_two_view_geometry(a, b, torch.stack([torch.arange(16), torch.arange(16)], 1), F=torch.eye(3))
        >>> ColmapDatabase.counts(folder / "a.db")
        {'cameras': 2, 'images': 2, 'keypoints': 50, 'matched_pairs': 1, 'matches': 20, 'verified_pairs': 1, 'inlier_matches': 16}
    """

    def __init__(self, path: PathLike, overwrite: bool = False, append: bool = False) -> None:
        self.pycolmap = import_pycolmap()
        self.path = Path(path)
        if self.path.is_dir():
            raise OutputPathError(f"the database {self.path} is a folder; give a file name such as database.db")
        if not self.path.parent.is_dir():
            raise OutputPathError(f"the database {self.path}: no folder {self.path.parent}")
        if self.path.exists() and (overwrite or not append):
            if not overwrite:
                raise OutputPathError(f"the database {self.path} exists; pass --overwrite to replace it")
            self.path.unlink()
        self.db = self.pycolmap.Database.open(str(self.path))
        self.num_keypoints: dict[int, int] = {image.image_id: self.db.num_keypoints_for_image(image.image_id)
                                              for image in self.db.read_all_images()}

    def image_ids(self) -> dict[str, int]:
        """The images the database holds: ``{name: image id}``."""
        return {image.name: image.image_id for image in self.db.read_all_images()}

    def has_matches(self, image_id0: int, image_id1: int) -> bool:
        """Whether the pair's raw matches are written (in either order)."""
        return bool(self.db.exists_matches(image_id0, image_id1))

    def transaction(self) -> Any:
        """A context in which the writes are one SQLite transaction: a process killed inside it leaves none of them
        in the file (an exception inside it still commits what was written)."""
        return self.pycolmap.DatabaseTransaction(self.db)

    def __enter__(self) -> "ColmapDatabase":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Closes the file (what :func:`pycolmap.incremental_mapping` then opens)."""
        if self.db is not None:
            self.db.close()
            self.db = None

    def add_image(self, name: str, K: torch.Tensor, size: tuple[int, int], keypoints: torch.Tensor) -> int:
        r"""One image: its PINHOLE camera, rig and frame, the image and its keypoints.

        Args:
            name: the image's path relative to the image folder.
            K: its pixel intrinsics at the resolution of ``keypoints`` (pixel centres at integers).
            size: ``(height, width)`` at that resolution.
            keypoints: pixels, pixel centres at integers.

        Returns:
            COLMAP's image id.

        Shape:
            - K: :math:`(3, 3)`
            - keypoints: :math:`(N, 2)`
        """
        pycolmap = self.pycolmap
        K = _numpy(K, np.float64)
        height, width = int(size[0]), int(size[1])
        params = [K[0, 0], K[1, 1], K[0, 2] + COLMAP_PIXEL_OFFSET, K[1, 2] + COLMAP_PIXEL_OFFSET]
        camera = pycolmap.Camera.create_from_model_name(0, "PINHOLE", float(K[0, 0]), width, height)
        camera.params = np.asarray(params, dtype=np.float64)
        camera.has_prior_focal_length = True
        camera_id = self.db.write_camera(camera)
        rig = pycolmap.Rig()
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id))
        rig_id = self.db.write_rig(rig)
        frame = pycolmap.Frame()
        frame.rig_id = rig_id
        image_id = self.db.write_image(pycolmap.Image(name=name, camera_id=camera_id))
        frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id), image_id))
        frame_id = self.db.write_frame(frame)
        image = self.db.read_image(image_id)
        image.frame_id = frame_id
        self.db.update_image(image)
        points = _numpy(keypoints, np.float32).reshape(-1, 2) + COLMAP_PIXEL_OFFSET
        self.db.write_keypoints(image_id, points)
        self.num_keypoints[image_id] = points.shape[0]
        return image_id

    def add_matches(self, image_id0: int, image_id1: int, idxs: Union[torch.Tensor, np.ndarray]) -> None:
        r"""The raw (putative) matches of a pair, ``[index in image 0, index in image 1]``.

        Shape:
            - idxs: :math:`(M, 2)`
        """
        self.db.write_matches(image_id0, image_id1, _matches(idxs, self.num_keypoints[image_id0],
                                                            self.num_keypoints[image_id1], "matches"))

    def add_two_view_geometry(
        self,
        image_id0: int,
        image_id1: int,
        inlier_idxs: Union[torch.Tensor, np.ndarray],
        F: torch.Tensor,
        E: Optional[torch.Tensor] = None,
        R: Optional[torch.Tensor] = None,
        t: Optional[torch.Tensor] = None,
    ) -> None:
        r"""A verified pair: CALIBRATED with ``E``, ``F`` and ``cam2_from_cam1 = (R, t)``, else UNCALIBRATED with F.

        Args:
            image_id0: image 0's id.
            image_id1: image 1's id.
            inlier_idxs: the verified matches, ``[index in image 0, index in image 1]``.
            F: pixel fundamental matrix, :math:`u_1^\top F u_0 = 0`, pixel centres at integers.
            E: essential matrix of normalized coordinates, :math:`x_1^\top E x_0 = 0`.
            R: rotation of :math:`X_1 = R X_0 + t`.
            t: its translation.

        Shape:
            - inlier_idxs: :math:`(M, 2)`
            - F, E, R: :math:`(3, 3)`
            - t: :math:`(3,)` or :math:`(3, 1)`
        """
        pycolmap = self.pycolmap
        geometry = pycolmap.TwoViewGeometry()
        geometry.inlier_matches = _matches(inlier_idxs, self.num_keypoints[image_id0], self.num_keypoints[image_id1],
                                           "inlier matches")
        geometry.F = _fundamental_to_colmap(_numpy(F, np.float64))
        calibrated = E is not None and R is not None and t is not None
        if calibrated:
            geometry.E = _numpy(E, np.float64)
            geometry.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(_numpy(R, np.float64)),
                                                       _numpy(t, np.float64).reshape(3))
        geometry.config = (pycolmap.TwoViewGeometryConfiguration.CALIBRATED if calibrated
                           else pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED)
        self.db.write_two_view_geometry(image_id0, image_id1, geometry)

    @staticmethod
    def counts(path: PathLike) -> dict[str, int]:
        """What a database holds, read back by pycolmap: cameras, images, keypoints, matched pairs, matches,
        verified pairs and inlier matches."""
        pycolmap = import_pycolmap()
        db = pycolmap.Database.open(str(path))
        try:
            return {"cameras": db.num_cameras(), "images": db.num_images(), "keypoints": db.num_keypoints(),
                    "matched_pairs": db.num_matched_image_pairs(), "matches": db.num_matches(),
                    "verified_pairs": db.num_verified_image_pairs(), "inlier_matches": db.num_inlier_matches()}
        finally:
            db.close()
