r"""What every calibration reader shares: the pose it returns, its error, and the image-name rule.

Every reader returns, per image, a :class:`CameraPose` of float64 tensors: pixel intrinsics ``K`` :math:`(3, 3)`
and the world-to-camera rotation ``R`` :math:`(3, 3)` and translation ``t`` :math:`(3,)`, so that a world point
:math:`X` lands in the camera at :math:`X_{cam} = R X + t` and in the image at :math:`K X_{cam}`.

A malformed line raises :class:`CalibrationFormatError` naming the file and the line number, and so does an image
name that leaves the image folder (an absolute path, a drive, a ``..`` component): the names of a calibration file
are relative to the folder of its images, and a file from elsewhere must not make a tool read outside it
(:func:`check_image_name`).
"""

from __future__ import annotations

import os
import re
from pathlib import Path, PureWindowsPath
from typing import NamedTuple, Optional, Union

import torch

from ..errors import InputError

__all__ = ["CalibrationFormatError", "CameraPose", "PathLike", "check_image_name", "image_file"]

PathLike = Union[str, os.PathLike]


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
        kornia_fn.io.common.CalibrationFormatError: images.txt, line 3: image name '../a.jpg' leaves the image folder ...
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
    try:
        return path, path.read_text(encoding="utf-8-sig").splitlines()  # a BOM (Windows editors) read as none
    except UnicodeDecodeError as error:
        raise CalibrationFormatError(
            f"{path}: not a text file (byte {error.start} is not UTF-8); expected a text calibration file"
        ) from None
