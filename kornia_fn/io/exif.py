"""Pinhole intrinsics of uncalibrated photos from their EXIF focal length (Pillow)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any, Optional

import torch

from .common import PathLike, _intrinsics

__all__ = ["FILM_35MM_DIAGONAL_MM", "exif_intrinsics"]

#: The diagonal of a 35 mm film frame (36 x 24 mm) in millimetres, rounded as COLMAP rounds it (43.27; the exact
#: value is 43.267): ``FocalLengthIn35mmFilm`` keeps the diagonal field of view (EXIF 2.3, CIPA DC-008), as
#: ``pycolmap.infer_camera_from_image`` reads it.
FILM_35MM_DIAGONAL_MM = 43.27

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

    1. ``FocalLengthIn35mmFilm`` :math:`f_{35}`: :math:`f = f_{35} \cdot \sqrt{W^2 + H^2} / 43.27`, the same
       diagonal field of view as on a 36 x 24 mm frame (diagonal 43.27 mm), COLMAP's definition: 27 mm on a
       640 x 480 image gives 499.19 px;
    2. ``FocalLength`` in mm with ``FocalPlaneXResolution`` and ``FocalPlaneResolutionUnit`` (pixels per unit on
       the sensor): :math:`f = f_{mm} \cdot \text{pixels per mm}`, rescaled from the sensor's pixel size
       (``PixelXDimension`` / ``PixelYDimension``, or the file's size) to ``max(width, height)``.

    ``FocalLength`` alone (no sensor size) gives nothing. The principal point is COLMAP's
    :math:`(W / 2, H / 2)`, square pixels, no distortion: an approximation, better than a guess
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
        >>> [round(v, 2) for v in K[0].tolist()]
        [49.92, 0.0, 32.0]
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
        focal = f35 * math.hypot(width, height) / FILM_35MM_DIAGONAL_MM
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
    return _intrinsics(focal, focal, width / 2, height / 2).to(dtype)
