r"""COLMAP models, text or binary: cameras, images and their poses.

Text: ``cameras.txt`` (``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``) and ``images.txt`` (two lines per image:
``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``, then ``X Y POINT3D_ID`` triples). Binary: ``cameras.bin`` and
``images.bin`` in COLMAP's documented little-endian layout (:func:`read_colmap_cameras_binary`,
:func:`read_colmap_images_binary`). The quaternion and translation are world-to-camera. Lens distortion is dropped
(with a warning): ``K`` is the pinhole part.

Both formats hand their records to one builder (``_ColmapRecords``), so a text line and a binary record are checked
by the same rules, in the same words; a text error names the line, a binary one the byte offset of the record.
"""

from __future__ import annotations

import math
import struct
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Optional

import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix

from .common import (
    CalibrationFormatError,
    CameraPose,
    PathLike,
    _floats,
    _int,
    _intrinsics,
    _read_lines,
    check_image_name,
)

__all__ = [
    "COLMAP_CAMERA_MODELS",
    "COLMAP_MODEL_IDS",
    "ColmapCamera",
    "ColmapImage",
    "check_colmap_model",
    "colmap_model_files",
    "colmap_poses",
    "read_colmap_cameras",
    "read_colmap_cameras_any",
    "read_colmap_cameras_binary",
    "read_colmap_images",
    "read_colmap_images_any",
    "read_colmap_images_binary",
    "read_colmap_model",
]

#: COLMAP camera models this reader understands: model name -> parameter names. ``K`` keeps the pinhole part.
COLMAP_CAMERA_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
}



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


def _check_points3d_binary(path: Path) -> None:
    """The record structure of a binary ``points3D.bin``: a truncated or damaged file raises, naming it."""
    reader = _BinaryReader(path, "points3D.bin")
    number = reader.count(8 + 24 + 3 + 8 + 8, "3D points")
    for _ in range(number):
        point_id = reader.read("Q3d3Bd", "a 3D point record")[0]
        length = reader.count(8, f"track elements of 3D point {point_id}")
        reader.offset += 8 * length
    reader.finish()


def check_colmap_model(folder: PathLike) -> None:
    """Reads the images and 3D points files of a COLMAP model folder with this module's readers, before pycolmap
    reads the model: a truncated or damaged file fails here, naming the file and the byte. pycolmap's own messages
    name no file ("unordered_map::at", "Check failed: ...") and some truncated files it reads without a word.

    The cameras file is left to pycolmap: its camera models are more than :data:`COLMAP_CAMERA_MODELS`.

    Raises:
        FileNotFoundError: the folder holds neither model complete.
        CalibrationFormatError: a truncated or malformed images or points file (naming it).

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     for name in ("cameras.bin", "images.bin"):
        ...         _ = (Path(folder) / name).write_bytes(b"\x02")
        ...     check_colmap_model(folder)
        Traceback (most recent call last):
        ...
        kornia_fn.io.common.CalibrationFormatError: .../images.bin, byte 0: the file ends inside the number of images: ...
    """
    _, images = colmap_model_files(folder)
    read_colmap_images_any(images)
    points = images.with_name(f"points3D{images.suffix}")
    if _is_binary_path(points) and points.is_file():
        _check_points3d_binary(points)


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
