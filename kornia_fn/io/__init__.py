r"""Readers of calibrated cameras and images: Middlebury ``*_par.txt`` files, COLMAP models, EXIF, image files.

Every camera reader returns the same thing per image, a :class:`CameraPose` of float64 tensors (pixel intrinsics
``K`` and the world-to-camera pose ``R``, ``t``, :math:`X_{cam} = R X + t`);
:func:`kornia_fn.geometry.ground_truth_motion` turns two of them into the motion :math:`X_b = R X_a + t` that the
rest of :mod:`kornia_fn` uses (essential matrix :math:`x_b^\top E x_a = 0`).

- :mod:`~kornia_fn.io.common`: :class:`CameraPose`, :class:`CalibrationFormatError` (a malformed line, naming the
  file and the line) and the rule that an image name stays inside the image folder (:func:`check_image_name`);
- :mod:`~kornia_fn.io.middlebury`: :func:`read_middlebury_par`;
- :mod:`~kornia_fn.io.colmap`: COLMAP text and binary models (:func:`read_colmap_model`, ...), one record builder
  for both formats;
- :mod:`~kornia_fn.io.exif`: :func:`exif_intrinsics`, the focal length of uncalibrated photos;
- :mod:`~kornia_fn.io.images`: :func:`read_image` (OpenCV) and :func:`scale_intrinsics` for a resized image.

Pairs of a calibrated folder are selected in :mod:`kornia_fn.collection`.
"""

from typing import TYPE_CHECKING

from .._lazy import lazy_namespace as _lazy_namespace

#: Where each name lives. They are imported on first use (PEP 562): reading an image (:mod:`kornia_fn.io.images`)
#: needs no torch, and ``kornia-fn reconstruct`` reads its images while torch is still being imported.
_LAZY = {
    **dict.fromkeys(("COLMAP_CAMERA_MODELS", "COLMAP_MODEL_IDS", "ColmapCamera", "ColmapImage", "colmap_model_files",
                     "colmap_poses", "read_colmap_cameras", "read_colmap_cameras_any", "read_colmap_cameras_binary",
                     "read_colmap_images", "read_colmap_images_any", "read_colmap_images_binary",
                     "read_colmap_model"), ".colmap"),
    **dict.fromkeys(("CalibrationFormatError", "CameraPose", "check_image_name", "image_file"), ".common"),
    "exif_intrinsics": ".exif",
    **dict.fromkeys(("read_image", "scale_intrinsics"), ".images"),
    "read_middlebury_par": ".middlebury",
}

if TYPE_CHECKING:
    from .colmap import (
        COLMAP_CAMERA_MODELS,
        COLMAP_MODEL_IDS,
        ColmapCamera,
        ColmapImage,
        colmap_model_files,
        colmap_poses,
        read_colmap_cameras,
        read_colmap_cameras_any,
        read_colmap_cameras_binary,
        read_colmap_images,
        read_colmap_images_any,
        read_colmap_images_binary,
        read_colmap_model,
    )
    from .common import CalibrationFormatError, CameraPose, check_image_name, image_file
    from .exif import exif_intrinsics
    from .images import read_image, scale_intrinsics
    from .middlebury import read_middlebury_par


__getattr__, __dir__ = _lazy_namespace(__name__, _LAZY, globals())


__all__ = [
    "COLMAP_CAMERA_MODELS",
    "COLMAP_MODEL_IDS",
    "CalibrationFormatError",
    "CameraPose",
    "ColmapCamera",
    "ColmapImage",
    "check_image_name",
    "colmap_model_files",
    "colmap_poses",
    "exif_intrinsics",
    "image_file",
    "read_colmap_cameras",
    "read_colmap_cameras_any",
    "read_colmap_cameras_binary",
    "read_colmap_images",
    "read_colmap_images_any",
    "read_colmap_images_binary",
    "read_colmap_model",
    "read_middlebury_par",
    "read_image",
    "scale_intrinsics",
]
