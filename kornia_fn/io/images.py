"""Images as the tools read them (OpenCV), and the intrinsics of a resized image.

Nothing here but :func:`scale_intrinsics` needs torch, which it imports when called: ``kornia-fn reconstruct`` reads
its images while torch is still being imported (:mod:`kornia_fn.tools.early_features`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

if TYPE_CHECKING:
    import torch

    from .common import PathLike

__all__ = ["IMAGE_EXTENSIONS", "gray_of", "image_files", "jpeg_is_whole", "read_gray", "read_image", "scale_intrinsics"]

#: The file extensions taken as images in a folder (compared in lower case).
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".pbm")


def image_files(folder: PathLike) -> list[str]:
    """The names of the image files directly inside the folder ``folder`` (by extension, :data:`IMAGE_EXTENSIONS`),
    sorted.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> for name in ("b.png", "a.JPG", "notes.txt"):
        ...     _ = (folder / name).write_bytes(b"")
        >>> image_files(folder)
        ['a.JPG', 'b.png']
    """
    return sorted(p.name for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)

_JPEG_START, _JPEG_SCAN, _JPEG_END = b"\xff\xd8", 0xDA, b"\xff\xd9"


def jpeg_is_whole(data: bytes) -> bool:
    r"""Whether the JPEG ``data`` holds its end-of-image marker after its first scan: libjpeg decodes a truncated file
    to a partly grey picture with only a warning, so a cut-short download would otherwise pass as an image.

    The marker segments before the first scan are skipped by their lengths (an EXIF thumbnail, with its own
    end-of-image marker, lives in one); inside the scan data a ``0xFF`` byte is always followed by ``0x00`` or a
    restart marker, so the first end-of-image marker after it is the image's own, and data after it is allowed.

    Example:
        >>> jpeg_is_whole(b"\xff\xd8\xff\xda\x00\x02\x12\x34\xff\xd9")
        True
        >>> jpeg_is_whole(b"\xff\xd8\xff\xda\x00\x02\x12\x34")
        False
    """
    if not data.startswith(_JPEG_START):
        return False
    at = 2
    while at + 4 <= len(data):
        if data[at] != 0xFF:
            return False
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        length = int.from_bytes(data[at + 2:at + 4], "big")
        if marker == _JPEG_SCAN:
            return data.find(_JPEG_END, at + 2 + length) != -1
        at += 2 + length
    return False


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
        FileNotFoundError: the file is missing, OpenCV cannot decode it, or it would not decode whole (a JPEG without
            its end-of-image marker: :func:`jpeg_is_whole`).
    """
    import cv2

    # OpenCV, not kornia.io.load_image: kornia_rs reads no BMP, and its GRAY8 of a JPEG differs from OpenCV's by up
    # to 4 levels, the grayscale OpenCV SIFT and OANet's dumps use (tests/test_io.py checks both).
    image = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(f"cannot read image {path} (missing, or not an image OpenCV can decode)")
    with open(path, "rb") as file:
        is_jpeg = file.read(2) == _JPEG_START
    if is_jpeg and not jpeg_is_whole(Path(path).read_bytes()):
        raise FileNotFoundError(f"cannot read image {path}: the JPEG is truncated (it ends before its end-of-image "
                                "marker, e.g. an interrupted copy or download); only part of it would decode")
    height, width = image.shape[:2]
    if max_size is not None and max(height, width) > max_size:
        factor = max_size / max(height, width)
        size = (max(1, round(width * factor)), max(1, round(height * factor)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        return image, size[0] / width, size[1] / height
    return image, 1.0, 1.0


def read_gray(path: PathLike, max_size: Optional[int] = None) -> tuple[Any, float, float]:
    """The grayscale image the tools find keypoints in: the colour image downscaled to ``max_size``
    (:func:`read_image`), then OpenCV's BGR to gray, so that ``kornia-fn match`` (which draws the colour image),
    its collections and ``kornia-fn reconstruct`` find the same keypoints. Returns it and the scale factors.

    Raises:
        FileNotFoundError: as :func:`read_image`.
    """
    image, scale_x, scale_y = read_image(path, max_size, color=True)
    return gray_of(image), scale_x, scale_y


def gray_of(image: Any) -> Any:
    """A colour image of :func:`read_image` (BGR) as the grayscale one the tools find keypoints in: OpenCV's BGR to
    gray (:func:`read_gray` reads a file so; ``kornia-fn match``'s two images, which it draws in colour, are
    converted so)."""
    import cv2

    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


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
        >>> import torch
        >>> K = torch.tensor([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
        >>> scale_intrinsics(K, 0.5, 0.5)[:2].tolist()
        [[250.0, 0.0, 159.5], [0.0, 250.0, 119.5]]
    """
    import torch

    K = K.clone()
    scales = torch.tensor([scale_x, scale_y], dtype=K.dtype, device=K.device)
    K[..., 0, 0] = K[..., 0, 0] * scales[0]
    K[..., 0, 1] = K[..., 0, 1] * scales[0]
    K[..., 1, 1] = K[..., 1, 1] * scales[1]
    K[..., :2, 2] = (K[..., :2, 2] + 0.5) * scales - 0.5
    return K
