r"""Readers of calibrated cameras: Middlebury ``*_par.txt`` files and COLMAP text models.

Every reader returns the same thing per image, a :class:`CameraPose` of float64 tensors: pixel intrinsics ``K``
:math:`(3, 3)` and the world-to-camera rotation ``R`` :math:`(3, 3)` and translation ``t`` :math:`(3,)`, so that a
world point :math:`X` lands in the camera at :math:`X_{cam} = R X + t` and in the image at :math:`K X_{cam}`.
:func:`relative_pose` turns two of them into the motion :math:`X_b = R X_a + t` that the rest of
:mod:`kornia_fn` uses (essential matrix :math:`x_b^\top E x_a = 0`).

- **Middlebury** multi-view benchmark (Seitz, Curless, Diebel, Scharstein, Szeliski, "A Comparison and Evaluation of
  Multi-View Stereo Reconstruction Algorithms", CVPR 2006): ``templeSR_par.txt`` and friends. The first line is the
  number of images, then one line ``name k11 ... k33 r11 ... r33 t1 t2 t3`` per image; the projection is
  :math:`K [R | t]`.
- **COLMAP** models, text or binary. Text: ``cameras.txt`` (``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``) and
  ``images.txt`` (two lines per image: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``, then ``X Y POINT3D_ID``
  triples). Binary: ``cameras.bin`` and ``images.bin`` in COLMAP's documented little-endian layout
  (:func:`read_colmap_cameras_binary`, :func:`read_colmap_images_binary`). The quaternion and translation are
  world-to-camera. Lens distortion is dropped (with a warning): ``K`` is the pinhole part.
- **EXIF** focal lengths of uncalibrated photos (:func:`exif_intrinsics`).

A malformed line raises :class:`CalibrationFormatError` naming the file and the line number (in a binary COLMAP
file, the byte offset of the record: its records are checked by the same rules as the text ones, in the same
words), and so does an image name that leaves the image folder (an absolute path, a drive, a ``..`` component): the
names of a calibration file are relative to the folder of its images, and a file from elsewhere must not make a
tool read outside it.
"""

from __future__ import annotations

import math
import os
import re
import struct
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PureWindowsPath
from typing import Any, NamedTuple, Optional, Union

import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix
from kornia.geometry.epipolar import relative_camera_motion

from .errors import InputError
from .metrics import rotation_angle

__all__ = [
    "COLMAP_CAMERA_MODELS",
    "COLMAP_MODEL_IDS",
    "CalibrationFormatError",
    "CameraPose",
    "ColmapCamera",
    "ColmapImage",
    "ImagePair",
    "check_image_name",
    "colmap_model_files",
    "colmap_poses",
    "exif_intrinsics",
    "image_file",
    "progress",
    "read_colmap_cameras",
    "read_colmap_cameras_any",
    "read_colmap_cameras_binary",
    "read_colmap_images",
    "read_colmap_images_any",
    "read_colmap_images_binary",
    "read_colmap_model",
    "read_middlebury_par",
    "relative_pose",
    "read_image",
    "scale_intrinsics",
    "select_pairs_by_covisibility",
    "select_pairs_by_rotation",
]

PathLike = Union[str, os.PathLike]

#: COLMAP camera models this reader understands: model name -> parameter names. ``K`` keeps the pinhole part.
COLMAP_CAMERA_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
}


#: A pair whose camera centres are closer than this share of their mean distance to the world origin has no
#: usable baseline (the essential matrix is undefined) and is never selected.
MIN_RELATIVE_BASELINE = 1e-6


class CalibrationFormatError(InputError):
    """A calibration file does not follow its format, or names an image outside the image folder; the message names
    the file and the line."""


def check_image_name(name: str, source: PathLike, line_no: Optional[int] = None) -> str:
    """Refuses an image name that leaves the image folder: absolute, with a drive, or with a ``..`` component.

    Args:
        name: the image name, relative to the image folder.
        source: where the name comes from (the calibration file), for the message.
        line_no: its line in ``source``, if any.

    Returns:
        ``name``.

    Raises:
        CalibrationFormatError: ``name`` leaves the folder (the message names it and ``source``).

    Example:
        >>> check_image_name("seq/a.jpg", "images.txt")
        'seq/a.jpg'
        >>> check_image_name("../a.jpg", "images.txt", 3)
        Traceback (most recent call last):
        ...
        kornia_fn.io.CalibrationFormatError: images.txt, line 3: image name '../a.jpg' leaves the image folder ...
    """
    if name.startswith(("/", "\\")) or PureWindowsPath(name).drive or ".." in re.split(r"[\\/]", name):
        where = f"{source}, line {line_no}" if line_no is not None else str(source)
        raise CalibrationFormatError(
            f"{where}: image name {name!r} leaves the image folder (an absolute path or '..'); image names must be "
            "paths inside the image folder (--images)"
        )
    return name


def image_file(folder: PathLike, name: str, source: PathLike) -> Path:
    """The file of image ``name`` inside ``folder``, once :func:`check_image_name` accepted it.

    Example:
        >>> image_file("images", "a.jpg", "templeSR_par.txt").as_posix()
        'images/a.jpg'
    """
    return Path(folder) / check_image_name(name, source)


class CameraPose(NamedTuple):
    """One calibrated image: pixel intrinsics and world-to-camera pose, float64 tensors.

    Attributes:
        K: :math:`(3, 3)` pixel intrinsics.
        R: :math:`(3, 3)` world-to-camera rotation.
        t: :math:`(3,)` world-to-camera translation, :math:`X_{cam} = R X + t`.
    """

    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor


class ColmapCamera(NamedTuple):
    """One line of COLMAP's ``cameras.txt``.

    Attributes:
        camera_id: COLMAP's camera id.
        model: the camera model name, one of :data:`COLMAP_CAMERA_MODELS`.
        width: image width in pixels.
        height: image height in pixels.
        params: the model's parameters as written.
        K: :math:`(3, 3)` float64 pinhole intrinsics (distortion dropped).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]
    K: torch.Tensor


class ColmapImage(NamedTuple):
    """One image (two lines) of COLMAP's ``images.txt``.

    Attributes:
        image_id: COLMAP's image id.
        name: the image file name, relative to the image folder.
        camera_id: the id of its camera in ``cameras.txt``.
        R: :math:`(3, 3)` float64 world-to-camera rotation from the quaternion ``QW QX QY QZ``.
        t: :math:`(3,)` float64 world-to-camera translation.
        point3d_ids: ids of the 3D points the image observes (``-1``, unmatched, left out), for covisibility.
    """

    image_id: int
    name: str
    camera_id: int
    R: torch.Tensor
    t: torch.Tensor
    point3d_ids: frozenset[int]


def _intrinsics(fx: float, fy: float, cx: float, cy: float) -> torch.Tensor:
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _floats(fields: list[str], path: Path, line_no: int, what: str) -> list[float]:
    try:
        return [float(value) for value in fields]
    except ValueError as error:
        raise CalibrationFormatError(f"{path}, line {line_no}: {what} must be numbers ({error})") from None


def _int(value: str, path: Path, line_no: int, what: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise CalibrationFormatError(f"{path}, line {line_no}: {what} must be an integer, got {value!r}") from None


def _read_lines(path: PathLike) -> tuple[Path, list[str]]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calibration file not found: {path}")
    return path, path.read_text().splitlines()


def read_middlebury_par(path: PathLike) -> dict[str, CameraPose]:
    r"""Cameras of a Middlebury multi-view ``*_par.txt`` file, by image name.

    The Middlebury multi-view benchmark (Seitz, Curless, Diebel, Scharstein, Szeliski, CVPR 2006) writes one line
    ``name k11 k12 k13 k21 k22 k23 k31 k32 k33 r11 r12 r13 r21 r22 r23 r31 r32 r33 t1 t2 t3`` per image after a
    first line holding the number of images; the projection of a world point is :math:`K [R | t]`.

    Args:
        path: the ``*_par.txt`` file, e.g. ``templeSR_par.txt``.

    Returns:
        ``{name: CameraPose(K, R, t)}`` in file order, float64.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CalibrationFormatError: a line has the wrong number of fields or a non-number, or the count on the first
            line does not match the lines that follow (the message names the file and line).

    Shape:
        - Output values: ``K`` :math:`(3, 3)`, ``R`` :math:`(3, 3)`, ``t`` :math:`(3,)`

    Example:
        >>> import tempfile
        >>> line = "a.png 500 0 320 0 500 240 0 0 1 1 0 0 0 1 0 0 0 1 0.1 0 0"
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     path = Path(folder) / "x_par.txt"
        ...     _ = path.write_text("1\n" + line + "\n")
        ...     cams = read_middlebury_par(path)
        >>> cams["a.png"].K[0, 0].item(), cams["a.png"].t.tolist()
        (500.0, [0.1, 0.0, 0.0])
    """
    path, lines = _read_lines(path)
    numbered = [(no, line.split()) for no, line in enumerate(lines, 1) if line.strip()]
    if not numbered:
        raise CalibrationFormatError(f"{path}: empty file, expected the number of images on the first line")
    first_no, first = numbered[0]
    if len(first) != 1:
        raise CalibrationFormatError(
            f"{path}, line {first_no}: expected the number of images alone, got {len(first)} fields"
        )
    count = _int(first[0], path, first_no, "the number of images")
    cameras: dict[str, CameraPose] = {}
    for line_no, fields in numbered[1:]:
        if len(fields) != 22:
            raise CalibrationFormatError(
                f"{path}, line {line_no}: expected 22 fields 'name k11..k33 r11..r33 t1 t2 t3', got {len(fields)}"
            )
        values = torch.tensor(_floats(fields[1:], path, line_no, "K, R and t"), dtype=torch.float64)
        name = check_image_name(fields[0], path, line_no)
        if name in cameras:
            raise CalibrationFormatError(f"{path}, line {line_no}: image {name!r} appears twice")
        cameras[name] = CameraPose(values[:9].reshape(3, 3), values[9:18].reshape(3, 3), values[18:21].clone())
    if len(cameras) != count:
        raise CalibrationFormatError(
            f"{path}, line {first_no}: the file announces {count} images but lists {len(cameras)}"
        )
    return cameras


def _colmap_intrinsics(model: str, params: list[float]) -> torch.Tensor:
    names = COLMAP_CAMERA_MODELS[model]
    p = dict(zip(names, params))
    if "f" in p:
        return _intrinsics(p["f"], p["f"], p["cx"], p["cy"])
    return _intrinsics(p["fx"], p["fy"], p["cx"], p["cy"])


def read_colmap_cameras(path: PathLike) -> dict[int, ColmapCamera]:
    r"""Cameras of a COLMAP text model's ``cameras.txt``, by camera id.

    Each non-comment line is ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``. The models of :data:`COLMAP_CAMERA_MODELS`
    are read (``SIMPLE_PINHOLE``, ``PINHOLE``, ``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``); ``K`` is their pinhole part
    and a non-zero distortion parameter is dropped with a :class:`UserWarning` (undistort the images first for
    exact geometry, e.g. with ``colmap image_undistorter``).

    Args:
        path: the ``cameras.txt`` file.

    Returns:
        ``{camera_id: ColmapCamera}``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CalibrationFormatError: a malformed line, a non-number, or a camera that breaks the rules of both formats
            (a supported model with its number of parameters, a positive image size, finite
            parameters, positive focal lengths, a camera id not seen before); the message names file and line.

    Shape:
        - Output values: ``K`` :math:`(3, 3)`

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     path = Path(folder) / "cameras.txt"
        ...     _ = path.write_text("# comment\n1 PINHOLE 640 480 500 510 320 240\n")
        ...     cams = read_colmap_cameras(path)
        >>> cams[1].model, cams[1].K[1, 1].item(), cams[1].width
        ('PINHOLE', 510.0, 640)
    """
    path, lines = _read_lines(path)
    records = _ColmapRecords(path)
    for line_no, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) < 4:
            raise CalibrationFormatError(
                f"{path}, line {line_no}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]', got {len(fields)} fields"
            )
        camera_id = _int(fields[0], path, line_no, "CAMERA_ID")
        width = _int(fields[2], path, line_no, "WIDTH")
        height = _int(fields[3], path, line_no, "HEIGHT")
        params = _floats(fields[4:], path, line_no, "the camera parameters")
        records.camera(f"line {line_no}", camera_id, fields[1], width, height, params)
    return records.finish_cameras()


class _ColmapRecords:
    """The records of one COLMAP model file, built and checked by the same rules whether it is text or binary.

    The readers parse a record (a line of ``cameras.txt``, a record of ``cameras.bin``, ...) and hand its values
    here with ``at``, where it stands in the file (``"line 3"``, ``"byte 8"``): every error names the file and that
    place, with the same words for both formats.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.cameras: dict[int, ColmapCamera] = {}
        self.images: dict[str, ColmapImage] = {}
        self.distorted: list[int] = []
        self._camera_at: dict[int, str] = {}
        self._image_id_at: dict[int, tuple[str, str]] = {}
        self._name_at: dict[str, str] = {}

    def error(self, at: str, message: str) -> CalibrationFormatError:
        return CalibrationFormatError(f"{self.path}, {at}: {message}")

    def unsupported_model(self, at: str, camera_id: int, model: str) -> CalibrationFormatError:
        return self.error(at, f"camera {camera_id}: camera model {model!r} is not supported; use one of "
                              f"{sorted(COLMAP_CAMERA_MODELS)} (or undistort the model with "
                              "`colmap image_undistorter`)")

    def camera(self, at: str, camera_id: int, model: str, width: int, height: int,
               params: Sequence[float]) -> ColmapCamera:
        """Checks and keeps one camera: a supported model with its number of parameters, a positive image size,
        finite parameters, positive focal lengths, an id not seen before."""
        if model not in COLMAP_CAMERA_MODELS:
            raise self.unsupported_model(at, camera_id, model)
        names = COLMAP_CAMERA_MODELS[model]
        if len(params) != len(names):
            raise self.error(at, f"camera {camera_id}: model {model} takes {len(names)} parameters {names}, "
                                 f"got {len(params)}")
        if width <= 0 or height <= 0:
            raise self.error(at, f"camera {camera_id}: the image size {width} x {height} must be positive")
        if not all(math.isfinite(value) for value in params):
            raise self.error(at, f"camera {camera_id}: the parameters {list(params)} must be finite")
        focal = {name: value for name, value in zip(names, params) if name in ("f", "fx", "fy")}
        if not all(value > 0 for value in focal.values()):
            raise self.error(at, f"camera {camera_id}: the focal length must be positive, got "
                                 + ", ".join(f"{name} = {value}" for name, value in focal.items()))
        if camera_id in self._camera_at:
            raise self.error(at, f"camera id {camera_id} appears twice (first at {self._camera_at[camera_id]})")
        if any(value != 0.0 for name, value in zip(names, params) if name[0] in "kp"):
            self.distorted.append(camera_id)
        self._camera_at[camera_id] = at
        camera = ColmapCamera(camera_id, model, int(width), int(height), tuple(float(v) for v in params),
                              _colmap_intrinsics(model, list(params)))
        self.cameras[camera_id] = camera
        return camera

    def image(self, at: str, image_id: int, qvec: Sequence[float], tvec: Sequence[float], camera_id: int,
              name: str, point3d_ids: Iterable[int]) -> ColmapImage:
        """Checks and keeps one image: a name inside the image folder, a finite non-zero quaternion, a finite
        translation, an image id and a name not seen before."""
        check_image_name(name, f"{self.path}, {at}")
        quaternion = torch.tensor(list(qvec), dtype=torch.float64)
        if not bool(torch.isfinite(quaternion).all()) or not bool(quaternion.norm() > 0):
            raise self.error(at, f"image {name!r}: the quaternion QW QX QY QZ = {list(qvec)} is zero or not finite")
        translation = torch.tensor(list(tvec), dtype=torch.float64)
        if not bool(torch.isfinite(translation).all()):
            raise self.error(at, f"image {name!r}: the translation TX TY TZ = {list(tvec)} is not finite")
        if image_id in self._image_id_at:
            first, first_name = self._image_id_at[image_id]
            raise self.error(at, f"image id {image_id} appears twice (first at {first}, image {first_name!r})")
        if name in self._name_at:
            raise self.error(at, f"image {name!r} appears twice (first at {self._name_at[name]})")
        self._image_id_at[image_id], self._name_at[name] = (at, name), at
        image = ColmapImage(int(image_id), name, int(camera_id), quaternion_to_rotation_matrix(quaternion),
                            translation, frozenset(point3d_ids) - {-1})
        self.images[name] = image
        return image

    def finish_cameras(self) -> dict[int, ColmapCamera]:
        """The cameras, once the distortion that ``K`` drops is warned about (on behalf of the reader's caller)."""
        if self.distorted:
            warnings.warn(
                f"{self.path}: lens distortion of camera(s) {self.distorted} is ignored; K keeps the pinhole part "
                "only (undistort the images for exact epipolar geometry)",
                UserWarning,
                stacklevel=3,
            )
        return self.cameras


def read_colmap_images(path: PathLike) -> dict[str, ColmapImage]:
    r"""Images of a COLMAP text model's ``images.txt``, by image name.

    Every image takes two lines: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``, then its 2D points as
    ``X Y POINT3D_ID`` triples (an empty line when it has none). Comment lines start with ``#``. The quaternion
    (real part first) and translation are world to camera.

    Args:
        path: the ``images.txt`` file.

    Returns:
        ``{name: ColmapImage}`` in file order.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CalibrationFormatError: a malformed image or points line, or an image that breaks the rules of both formats
            (an image name inside the image folder, a finite non-zero quaternion, a finite translation, an image id
            and a name not seen before); the message names file and line.

    Shape:
        - Output values: ``R`` :math:`(3, 3)`, ``t`` :math:`(3,)`

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     path = Path(folder) / "images.txt"
        ...     _ = path.write_text("1 1 0 0 0 0.5 0 0 1 a.jpg\n10 20 7 30 40 -1\n")
        ...     images = read_colmap_images(path)
        >>> images["a.jpg"].R.diagonal().tolist(), images["a.jpg"].point3d_ids
        ([1.0, 1.0, 1.0], frozenset({7}))
    """
    path, lines = _read_lines(path)
    records = _ColmapRecords(path)
    index = 0
    while index < len(lines):
        line_no, line = index + 1, lines[index]
        index += 1
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) < 10:
            raise CalibrationFormatError(
                f"{path}, line {line_no}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', "
                f"got {len(fields)} fields"
            )
        image_id = _int(fields[0], path, line_no, "IMAGE_ID")
        pose = _floats(fields[1:8], path, line_no, "QW QX QY QZ TX TY TZ")
        camera_id = _int(fields[8], path, line_no, "CAMERA_ID")
        name = " ".join(fields[9:])  # a name may hold spaces
        # The next line, whatever it holds (even nothing), is this image's points line.
        points_no, points = index + 1, (lines[index] if index < len(lines) else "")
        index += 1
        values = points.split()
        if len(values) % 3:
            raise CalibrationFormatError(
                f"{path}, line {points_no}: the points line of image {name!r} must hold 'X Y POINT3D_ID' triples, "
                f"got {len(values)} values"
            )
        ids = [_int(v, path, points_no, "POINT3D_ID") for v in values[2::3]]
        records.image(f"line {line_no}", image_id, pose[:4], pose[4:], camera_id, name, ids)
    return records.images


# ----------------------------------------------------------------------------- COLMAP binary models
#: COLMAP's camera model ids (``colmap/src/colmap/sensor/models.h``) -> (name, number of parameters). Only the
#: models of :data:`COLMAP_CAMERA_MODELS` are read; the others are known so that the error can name them.
COLMAP_MODEL_IDS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}

#: The longest image name a binary ``images.bin`` may hold; a longer one means the file is not one.
MAX_COLMAP_NAME_BYTES = 4096


class _BinaryReader:
    """Little-endian reads from the bytes of one file; a short read raises a CalibrationFormatError naming it."""

    def __init__(self, path: Path, what: str) -> None:
        self.path, self.what = path, what
        self.data = path.read_bytes()
        self.offset = 0

    def remaining(self) -> int:
        return len(self.data) - self.offset

    def fail(self, message: str, at: Optional[int] = None) -> "CalibrationFormatError":
        """The error at byte ``at`` (default: the current offset), naming the file and the expected format."""
        return CalibrationFormatError(f"{self.path}, byte {self.offset if at is None else at}: {message} (expected "
                                      f"COLMAP's binary {self.what} format)")

    def read(self, fmt: str, what: str) -> tuple[Any, ...]:
        size = struct.calcsize("<" + fmt)
        if self.remaining() < size:
            raise self.fail(f"the file ends inside {what}: {size} bytes needed, {self.remaining()} left "
                            "(a truncated file?)")
        values = struct.unpack_from("<" + fmt, self.data, self.offset)
        self.offset += size
        return values

    def count(self, record_bytes: int, what: str) -> int:
        """A uint64 count, checked against the bytes left (each record takes at least ``record_bytes``)."""
        (number,) = self.read("Q", f"the number of {what}")
        if number * record_bytes > self.remaining():
            text = self.data[:64].lstrip().startswith(b"#") or all(32 <= b < 127 or b in (9, 10, 13)
                                                                 for b in self.data[:64])
            raise self.fail(f"the file announces {number} {what} but holds only {self.remaining()} more bytes"
                            + ("; it looks like text: read a text model with read_colmap_cameras / "
                               "read_colmap_images (cameras.txt, images.txt)" if text else
                               "; a truncated file, or another format or version"))
        return number

    def point3d_ids(self, number: int) -> Any:
        """The ``point3D_id`` column of ``number`` ``(float64 x, float64 y, int64 point3D_id)`` records."""
        import numpy as np

        records = np.frombuffer(self.data, dtype=np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")]),
                                count=number, offset=self.offset)
        self.offset += 24 * number
        return records["id"]

    def name(self) -> str:
        end = self.data.find(b"\x00", self.offset, self.offset + MAX_COLMAP_NAME_BYTES)
        if end < 0:
            raise self.fail("an image name without its terminating null byte")
        raw = self.data[self.offset:end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self.fail(f"the image name {raw[:40]!r} is not UTF-8") from None

    def finish(self) -> None:
        if self.remaining():
            raise self.fail(f"{self.remaining()} bytes left after the last record: another format or version")


def _is_binary_path(path: Path) -> bool:
    return path.suffix.lower() == ".bin"


def read_colmap_cameras_binary(path: PathLike) -> dict[int, ColmapCamera]:
    r"""Cameras of a COLMAP binary model's ``cameras.bin``, by camera id (the same result as :func:`read_colmap_cameras`).

    COLMAP's binary layout, little-endian: ``uint64`` number of cameras, then per camera ``int32 camera_id``,
    ``int32 model_id`` (:data:`COLMAP_MODEL_IDS`), ``uint64 width``, ``uint64 height`` and the model's ``float64``
    parameters. The models of :data:`COLMAP_CAMERA_MODELS` are read; lens distortion is dropped with a warning, as
    for text models.

    Args:
        path: the ``cameras.bin`` file.

    Returns:
        ``{camera_id: ColmapCamera}``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CalibrationFormatError: a truncated file, an unknown camera model id, bytes left over, a file of another
            format (a text model, say), or a camera that breaks the rules of :func:`read_colmap_cameras` (the same
            checks and words); the message names the file and the byte offset of the record.

    Shape:
        - Output values: ``K`` :math:`(3, 3)`

    Example:
        >>> import struct, tempfile
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     path = Path(folder) / "cameras.bin"
        ...     _ = path.write_bytes(struct.pack("<QiiQQ4d", 1, 7, 1, 640, 480, 500, 510, 320, 240))
        ...     cams = read_colmap_cameras_binary(path)
        >>> cams[7].model, cams[7].K[1, 1].item(), cams[7].height
        ('PINHOLE', 510.0, 480)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calibration file not found: {path}")
    reader = _BinaryReader(path, "cameras.bin")
    number = reader.count(24, "cameras")
    records = _ColmapRecords(path)
    for _ in range(number):
        start = reader.offset
        camera_id, model_id, width, height = reader.read("iiQQ", "a camera record")
        if model_id not in COLMAP_MODEL_IDS:
            raise reader.fail(f"camera {camera_id} has the unknown model id {model_id} (COLMAP's ids are "
                              f"0..{max(COLMAP_MODEL_IDS)}); a corrupt file, or another format or version", start)
        model, count = COLMAP_MODEL_IDS[model_id]
        if model not in COLMAP_CAMERA_MODELS:  # its parameters cannot be read: their count may differ
            raise records.unsupported_model(f"byte {start}", camera_id, model)
        params = reader.read(f"{count}d", f"the {count} parameters of camera {camera_id}")
        records.camera(f"byte {start}", camera_id, model, width, height, params)
    reader.finish()
    return records.finish_cameras()


def read_colmap_images_binary(path: PathLike) -> dict[str, ColmapImage]:
    r"""Images of a COLMAP binary model's ``images.bin``, by image name (the same result as :func:`read_colmap_images`).

    COLMAP's binary layout, little-endian: ``uint64`` number of images, then per image ``int32 image_id``,
    ``float64 qvec[4]`` (QW QX QY QZ), ``float64 tvec[3]``, ``int32 camera_id``, the name as null-terminated UTF-8,
    ``uint64`` number of 2D points and that many ``(float64 x, float64 y, int64 point3D_id)``.

    Args:
        path: the ``images.bin`` file.

    Returns:
        ``{name: ColmapImage}`` in file order.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CalibrationFormatError: a truncated file, bytes left over, a file of another format, or an image that
            breaks the rules of :func:`read_colmap_images` (the same checks and words); the message names the file
            and the byte offset of the record.

    Shape:
        - Output values: ``R`` :math:`(3, 3)`, ``t`` :math:`(3,)`

    Example:
        >>> import struct, tempfile
        >>> record = struct.pack("<i4d3di", 1, 1, 0, 0, 0, 0.5, 0, 0, 3) + b"a.jpg\x00"
        >>> points = struct.pack("<Q", 2) + struct.pack("<ddq", 10, 20, 7) + struct.pack("<ddq", 30, 40, -1)
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     path = Path(folder) / "images.bin"
        ...     _ = path.write_bytes(struct.pack("<Q", 1) + record + points)
        ...     images = read_colmap_images_binary(path)
        >>> images["a.jpg"].t.tolist(), images["a.jpg"].camera_id, images["a.jpg"].point3d_ids
        ([0.5, 0.0, 0.0], 3, frozenset({7}))
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calibration file not found: {path}")
    reader = _BinaryReader(path, "images.bin")
    number = reader.count(4 + 56 + 4 + 1 + 8, "images")
    records = _ColmapRecords(path)
    for _ in range(number):
        start = reader.offset
        image_id, *pose, camera_id = reader.read("i4d3di", "an image record")
        name = reader.name()
        num_points = reader.count(24, f"2D points of image {name!r}")
        ids = reader.point3d_ids(num_points).tolist()
        records.image(f"byte {start}", image_id, pose[:4], pose[4:], camera_id, name, ids)
    reader.finish()
    return records.images


def colmap_model_files(folder: PathLike) -> tuple[Path, Path]:
    """The ``(cameras, images)`` files of a COLMAP model folder: the text model where ``cameras.txt`` and
    ``images.txt`` exist, else the binary ``cameras.bin`` and ``images.bin``.

    Raises:
        FileNotFoundError: the folder holds neither model complete (the message says which file is missing).

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     for name in ("cameras.bin", "images.bin"):
        ...         _ = (Path(folder) / name).write_bytes(b"")
        ...     [path.name for path in colmap_model_files(folder)]
        ['cameras.bin', 'images.bin']
    """
    folder = Path(folder)
    for suffix in (".txt", ".bin"):
        cameras, images = folder / f"cameras{suffix}", folder / f"images{suffix}"
        if cameras.is_file() and images.is_file():
            return cameras, images
    found = sorted(p.name for p in folder.glob("*") if p.name in {"cameras.txt", "images.txt", "cameras.bin",
                                                                 "images.bin"}) if folder.is_dir() else []
    raise FileNotFoundError(
        f"COLMAP model: {folder} holds neither a text model (cameras.txt + images.txt) nor a binary one "
        f"(cameras.bin + images.bin); found {found or 'none of them'}"
    )


def read_colmap_cameras_any(path: PathLike) -> dict[int, ColmapCamera]:
    """:func:`read_colmap_cameras_binary` for a ``.bin`` file, :func:`read_colmap_cameras` otherwise."""
    return read_colmap_cameras_binary(path) if _is_binary_path(Path(path)) else read_colmap_cameras(path)


def read_colmap_images_any(path: PathLike) -> dict[str, ColmapImage]:
    """:func:`read_colmap_images_binary` for a ``.bin`` file, :func:`read_colmap_images` otherwise."""
    return read_colmap_images_binary(path) if _is_binary_path(Path(path)) else read_colmap_images(path)


def read_colmap_model(folder: PathLike) -> dict[str, CameraPose]:
    r"""The calibrated images of a COLMAP model folder, text or binary, by image name.

    The text model (``cameras.txt`` + ``images.txt``) is read where both files exist, else the binary one
    (``cameras.bin`` + ``images.bin``, what ``colmap mapper`` writes): :func:`colmap_model_files`.

    Args:
        folder: the model folder (e.g. ``sparse/0``).

    Returns:
        ``{name: CameraPose(K, R, t)}``, float64, world to camera.

    Raises:
        FileNotFoundError: the folder holds neither model complete.
        CalibrationFormatError: a malformed line or record (naming the file), or an image whose camera id the
            cameras file does not define.

    Shape:
        - Output values: ``K`` :math:`(3, 3)`, ``R`` :math:`(3, 3)`, ``t`` :math:`(3,)`

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     _ = (Path(folder) / "cameras.txt").write_text("3 SIMPLE_PINHOLE 640 480 500 320 240\n")
        ...     _ = (Path(folder) / "images.txt").write_text("1 1 0 0 0 0 0 0 3 a.jpg\n\n")
        ...     poses = read_colmap_model(folder)
        >>> poses["a.jpg"].K[0].tolist()
        [500.0, 0.0, 320.0]
    """
    cameras_path, images_path = colmap_model_files(folder)
    return colmap_poses(read_colmap_cameras_any(cameras_path), read_colmap_images_any(images_path), images_path,
                        cameras_path)


def colmap_poses(
    cameras: dict[int, ColmapCamera],
    images: dict[str, ColmapImage],
    images_path: PathLike = "images",
    cameras_path: PathLike = "the cameras file",
) -> dict[str, CameraPose]:
    """``{name: CameraPose(K, R, t)}`` of COLMAP images and their cameras (what :func:`read_colmap_model` returns).

    Raises:
        CalibrationFormatError: an image whose camera id ``cameras`` does not define (naming both files).
    """
    poses = {}
    for name, image in images.items():
        if image.camera_id not in cameras:
            raise CalibrationFormatError(
                f"{images_path}: image {name!r} uses camera {image.camera_id}, which {cameras_path} does not define"
            )
        poses[name] = CameraPose(cameras[image.camera_id].K.clone(), image.R, image.t)
    return poses


def relative_pose(
    R_a: torch.Tensor, t_a: torch.Tensor, R_b: torch.Tensor, t_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Motion from camera ``a`` to camera ``b``, :math:`X_b = R X_a + t`, from their world-to-camera poses.

    :math:`R = R_b R_a^\top`, :math:`t = t_b - R t_a`, by :func:`kornia.geometry.epipolar.relative_camera_motion`.
    Its essential matrix :math:`[t]_\times R` (:func:`kornia_fn.geometry.essential_from_pose`) satisfies
    :math:`x_b^\top E x_a = 0`: image ``a`` is image 0 and image ``b`` image 1 of FNFilter and OANet's files.

    Args:
        R_a: world-to-camera rotation of camera ``a``.
        t_a: world-to-camera translation of camera ``a``.
        R_b: world-to-camera rotation of camera ``b``.
        t_b: world-to-camera translation of camera ``b``.

    Returns:
        ``R`` and ``t``, with ``t`` in the layout of ``t_a`` (not normalized).

    Shape:
        - R_a, R_b: :math:`(*, 3, 3)`
        - t_a, t_b: :math:`(*, 3)` or :math:`(*, 3, 1)`
        - Output: :math:`(*, 3, 3)` and the shape of ``t_a``

    Example:
        >>> R, t = relative_pose(torch.eye(3), torch.zeros(3), torch.eye(3), torch.tensor([1.0, 0.0, 0.0]))
        >>> R.tolist() == torch.eye(3).tolist(), t.tolist()
        (True, [1.0, 0.0, 0.0])
    """
    vector = t_a.shape[-1] == 3  # (*, 3) rather than (*, 3, 1)
    ta = t_a[..., None] if vector else t_a
    tb = t_b[..., None] if t_b.shape[-1] == 3 else t_b
    R, t = relative_camera_motion(R_a, ta, R_b.to(R_a.dtype), tb.to(ta.dtype))
    return R, (t[..., 0] if vector else t)


def read_image(path: PathLike, max_size: Optional[int] = None, color: bool = False) -> tuple[Any, float, float]:
    r"""An image as a ``uint8`` numpy array (OpenCV), downscaled so that its larger side is at most ``max_size``.

    Args:
        path: the image file.
        max_size: the largest side after downscaling (``cv2.INTER_AREA``); ``None`` keeps the size.
        color: BGR :math:`(H, W, 3)` instead of grayscale :math:`(H, W)`.

    Returns:
        The image and the scale factors ``(new width / old width, new height / old height)`` for
        :func:`scale_intrinsics`.

    Raises:
        FileNotFoundError: the file is missing or OpenCV cannot decode it.
    """
    import cv2

    # OpenCV, not kornia.io.load_image: kornia_rs reads no BMP, and its GRAY8 of a JPEG differs from OpenCV's by up
    # to 4 levels, the grayscale OpenCV SIFT and OANet's dumps use (tests/test_io.py checks both).
    image = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(f"cannot read image {path} (missing, or not an image OpenCV can decode)")
    height, width = image.shape[:2]
    if max_size is not None and max(height, width) > max_size:
        factor = max_size / max(height, width)
        size = (max(1, round(width * factor)), max(1, round(height * factor)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        return image, size[0] / width, size[1] / height
    return image, 1.0, 1.0


def scale_intrinsics(K: torch.Tensor, scale_x: float, scale_y: float) -> torch.Tensor:
    r"""Intrinsics of an image resized by ``(scale_x, scale_y)`` (e.g. ``cv2.resize``), pixel centres aligned.

    With pixel centres at integer coordinates, a resize maps :math:`u \mapsto (u + 0.5) s - 0.5`, so
    :math:`f_x' = s_x f_x`, :math:`c_x' = (c_x + 0.5) s_x - 0.5` (and likewise in y).

    Args:
        K: pixel intrinsics.
        scale_x: new width / old width.
        scale_y: new height / old height.

    Returns:
        The intrinsics of the resized image, same dtype.

    Shape:
        - K: :math:`(*, 3, 3)`
        - Output: :math:`(*, 3, 3)`

    Example:
        >>> K = torch.tensor([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
        >>> scale_intrinsics(K, 0.5, 0.5)[:2].tolist()
        [[250.0, 0.0, 159.5], [0.0, 250.0, 119.5]]
    """
    K = K.clone()
    scales = torch.tensor([scale_x, scale_y], dtype=K.dtype, device=K.device)
    K[..., 0, 0] = K[..., 0, 0] * scales[0]
    K[..., 0, 1] = K[..., 0, 1] * scales[0]
    K[..., 1, 1] = K[..., 1, 1] * scales[1]
    K[..., :2, 2] = (K[..., :2, 2] + 0.5) * scales - 0.5
    return K


# ----------------------------------------------------------------------------- pairs of a calibrated folder
@dataclass(frozen=True)
class ImagePair:
    """A selected pair: image names (relative to the image folder) and why it was selected.

    Attributes:
        name0: image 0 (OANet's image 1).
        name1: image 1 (OANet's image 2).
        angle_deg: relative rotation angle in degrees.
        shared_points: 3D points seen by both (COLMAP covisibility), or ``None``.
    """

    name0: str
    name1: str
    angle_deg: float
    shared_points: Optional[int] = None


def _rotation_angle(pose_a: CameraPose, pose_b: CameraPose) -> float:
    """Relative rotation angle of two cameras in degrees."""
    R, _ = relative_pose(pose_a.R, pose_a.t, pose_b.R, pose_b.t)
    return float(rotation_angle(R[None])[0])


def _baseline_ok(pose_a: CameraPose, pose_b: CameraPose) -> bool:
    """Whether the camera centres are apart (see :data:`MIN_RELATIVE_BASELINE`)."""
    centre_a, centre_b = -pose_a.R.T @ pose_a.t, -pose_b.R.T @ pose_b.t
    scale = max(float(centre_a.norm() + centre_b.norm()) / 2, 1e-12)
    return float((centre_a - centre_b).norm()) > MIN_RELATIVE_BASELINE * scale


def select_pairs_by_rotation(
    poses: Mapping[str, CameraPose], min_angle: float = 5.0, max_angle: float = 40.0
) -> list[ImagePair]:
    """Every pair of images whose relative rotation lies in ``[min_angle, max_angle]`` degrees, in file order.

    Args:
        poses: cameras by image name.
        min_angle: smallest relative rotation in degrees (near-identical views teach nothing).
        max_angle: largest relative rotation in degrees (SIFT rarely matches beyond ~40 degrees).

    Returns:
        The pairs ``(a, b)`` with ``a`` before ``b`` in ``poses``; pairs without a baseline are left out.
    """
    if not 0 <= min_angle <= max_angle:
        raise ValueError(f"need 0 <= min_angle <= max_angle, got {min_angle}, {max_angle}")
    names = list(poses)
    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            angle = _rotation_angle(poses[a], poses[b])
            if min_angle <= angle <= max_angle and _baseline_ok(poses[a], poses[b]):
                pairs.append(ImagePair(a, b, angle))
    return pairs


def select_pairs_by_covisibility(
    images: Mapping[str, ColmapImage], poses: Mapping[str, CameraPose], min_shared: int = 100,
    min_angle: float = 0.0, max_angle: float = 180.0,
) -> list[ImagePair]:
    """Pairs of a COLMAP model that observe at least ``min_shared`` common 3D points, most shared first.

    Args:
        images: ``images.txt`` by name (:func:`kornia_fn.io.read_colmap_images`), for the observed point ids.
        poses: cameras by name (:func:`kornia_fn.io.read_colmap_model`).
        min_shared: the least number of shared 3D points.
        min_angle: also require this relative rotation at least (degrees).
        max_angle: and at most this.

    Returns:
        The pairs, sorted by decreasing number of shared points (ties in file order).
    """
    names = [name for name in images if name in poses]
    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            shared = len(images[a].point3d_ids & images[b].point3d_ids)
            if shared < min_shared or not _baseline_ok(poses[a], poses[b]):
                continue
            angle = _rotation_angle(poses[a], poses[b])
            if min_angle <= angle <= max_angle:
                pairs.append(ImagePair(a, b, angle, shared))
    pairs.sort(key=lambda pair: -(pair.shared_points or 0))
    return pairs


def progress(iterable: Iterable[Any], total: Optional[int], description: str, enabled: bool = True,
             unit: str = "pair") -> Iterable[Any]:
    """Wraps ``iterable`` in a tqdm bar (or a plain stderr counter without tqdm) when ``enabled``.

    Args:
        iterable: what to iterate over.
        total: its length, if known.
        description: the bar's label.
        enabled: ``False`` returns ``iterable`` unchanged.
        unit: what one item is called.

    Returns:
        An iterable over the same items.

    Example:
        >>> list(progress(range(3), 3, "counting", enabled=False))
        [0, 1, 2]
    """
    if not enabled:
        return iterable
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with lightning
        import sys

        def counter() -> Iterator[Any]:
            for done, item in enumerate(iterable, 1):
                if done % 100 == 0 or done == total:
                    print(f"\r{description}: {done}/{total or '?'}", end="", file=sys.stderr, flush=True)
                yield item
            print(file=sys.stderr)

        return counter()
    return tqdm(iterable, total=total, desc=description, unit=unit)


# ----------------------------------------------------------------------------- EXIF intrinsics
#: The long side of a 35 mm film frame in millimetres: ``FocalLengthIn35mmFilm`` is relative to it.
FILM_35MM_LONG_SIDE_MM = 36.0

#: EXIF tags read by :func:`exif_intrinsics` (in the Exif sub-IFD 0x8769).
_EXIF_IFD = 0x8769
_FOCAL_LENGTH = 0x920A
_FOCAL_LENGTH_35MM = 0xA405
_FOCAL_PLANE_X_RESOLUTION = 0xA20E
_FOCAL_PLANE_RESOLUTION_UNIT = 0xA210
_PIXEL_X_DIMENSION = 0xA002
_PIXEL_Y_DIMENSION = 0xA003
#: FocalPlaneResolutionUnit -> millimetres per unit (2: inch, 3: centimetre, 4: millimetre, 5: micrometre).
_RESOLUTION_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}


def _positive(value: Any) -> Optional[float]:
    try:
        number = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return number if math.isfinite(number) and number > 0 else None


def exif_intrinsics(path: PathLike, width: int, height: int, dtype: torch.dtype = torch.float64) -> Optional[torch.Tensor]:
    r"""Pinhole intrinsics of a photo from its EXIF focal length, or ``None`` when its EXIF holds none.

    The focal length in pixels comes, in this order, from

    1. ``FocalLengthIn35mmFilm`` :math:`f_{35}`: :math:`f = f_{35} / 36 \cdot \max(W, H)` (36 mm is the long side
       of a 35 mm frame);
    2. ``FocalLength`` in mm with ``FocalPlaneXResolution`` and ``FocalPlaneResolutionUnit`` (pixels per unit on
       the sensor): :math:`f = f_{mm} \cdot 	ext{pixels per mm}`, rescaled from the sensor's pixel size
       (``PixelXDimension`` / ``PixelYDimension``, or the file's size) to ``max(width, height)``.

    ``FocalLength`` alone (no sensor size) gives nothing. The principal point is the image centre
    :math:`((W - 1) / 2, (H - 1) / 2)`, square pixels, no distortion: an approximation, better than a guess
    (:func:`kornia_fn.matching.approximate_intrinsics`), worse than a calibration.

    Args:
        path: the image file (JPEG, TIFF, ... whatever Pillow reads EXIF from).
        width: width in pixels of the image the intrinsics are for (after any resize).
        height: its height in pixels.
        dtype: the output dtype.

    Returns:
        ``K`` :math:`(3, 3)`, or ``None`` (no EXIF, no usable focal length, a zero or non-finite value, or a file
        Pillow cannot read; Pillow missing gives ``None`` with a warning).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: ``width`` or ``height`` is not positive.

    Shape:
        - Output: :math:`(3, 3)`

    Example:
        >>> import tempfile
        >>> from PIL import Image
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     exif = Image.Exif()
        ...     exif.get_ifd(0x8769)[0xA405] = 27  # FocalLengthIn35mmFilm: 27 mm
        ...     Image.new("RGB", (64, 48)).save(Path(folder) / "a.jpg", exif=exif)
        ...     K = exif_intrinsics(Path(folder) / "a.jpg", 64, 48)
        >>> K[0].tolist()
        [48.0, 0.0, 31.5]
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no image file {path}")
    if width <= 0 or height <= 0:
        raise ValueError(f"exif_intrinsics: image size must be positive, got {width} x {height}")
    try:
        from PIL import Image, UnidentifiedImageError
    except ImportError:  # pragma: no cover - Pillow comes with the train extra
        warnings.warn("exif_intrinsics: Pillow is not installed (pip install pillow); no EXIF read", UserWarning,
                      stacklevel=2)
        return None
    try:
        with Image.open(path) as image:
            file_size = image.size
            exif = image.getexif().get_ifd(_EXIF_IFD)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return None
    side = max(width, height)
    focal = None
    f35 = _positive(exif.get(_FOCAL_LENGTH_35MM))
    if f35 is not None:
        focal = f35 / FILM_35MM_LONG_SIDE_MM * side
    else:
        f_mm = _positive(exif.get(_FOCAL_LENGTH))
        resolution = _positive(exif.get(_FOCAL_PLANE_X_RESOLUTION))
        unit_mm = _RESOLUTION_UNIT_MM.get(exif.get(_FOCAL_PLANE_RESOLUTION_UNIT, 2))
        if f_mm is not None and resolution is not None and unit_mm is not None:
            sensor_side = max(_positive(exif.get(_PIXEL_X_DIMENSION)) or 0.0,
                              _positive(exif.get(_PIXEL_Y_DIMENSION)) or 0.0) or float(max(file_size))
            focal = f_mm * resolution / unit_mm * side / sensor_side
    if focal is None or not math.isfinite(focal):
        return None
    return _intrinsics(focal, focal, (width - 1) / 2, (height - 1) / 2).to(dtype)
