r"""Middlebury multi-view ``*_par.txt`` camera files.

The Middlebury multi-view benchmark (Seitz, Curless, Diebel, Scharstein, Szeliski, "A Comparison and Evaluation of
Multi-View Stereo Reconstruction Algorithms", CVPR 2006): ``templeSR_par.txt`` and friends. The first line is the
number of images, then one line ``name k11 ... k33 r11 ... r33 t1 t2 t3`` per image; the projection is
:math:`K [R | t]`.
"""

from __future__ import annotations

import torch

from ..checks import check_intrinsics, check_rotation
from ..errors import InputError
from .common import CalibrationFormatError, CameraPose, PathLike, _floats, _int, _read_lines, check_image_name

__all__ = ["read_middlebury_par"]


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
        CalibrationFormatError: a line has the wrong number of fields or a non-number, a ``K`` that is not finite
            pinhole intrinsics with positive focal lengths (last row ``0 0 1``), an ``R`` that is not a rotation or a
            ``t`` that is not finite (:mod:`kornia_fn.checks`, the checks ``kornia-fn match`` applies), or the count
            on the first line does not match the lines that follow (the message names the file and line).

    Shape:
        - Output values: ``K`` :math:`(3, 3)`, ``R`` :math:`(3, 3)`, ``t`` :math:`(3,)`

    Example:
        >>> import tempfile
        >>> from pathlib import Path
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
        camera = CameraPose(values[:9].reshape(3, 3), values[9:18].reshape(3, 3), values[18:21].clone())
        try:
            check_intrinsics(camera.K, f"K of {name}")
            check_rotation(camera.R, f"R of {name}")
        except InputError as error:
            raise CalibrationFormatError(f"{path}, line {line_no}: {error}") from None
        if not bool(torch.isfinite(camera.t).all()):
            raise CalibrationFormatError(f"{path}, line {line_no}: t of {name} = {camera.t.tolist()} is not finite")
        cameras[name] = camera
    if len(cameras) != count:
        raise CalibrationFormatError(
            f"{path}, line {first_no}: the file announces {count} images but lists {len(cameras)}"
        )
    return cameras
