"""What both forms of ``kornia-fn match`` share: two images (:mod:`~kornia_fn.tools.match`) and a collection
(:mod:`~kornia_fn.tools.match_collection`).

- :class:`MatchError`, the one-line user error of the command, and :func:`checked`, which turns the
  :class:`~kornia_fn.errors.InputError` of a :mod:`kornia_fn.checks` function into one;
- the cameras of ``--calib`` / ``--gt`` (:func:`calibration_cameras`, :func:`camera_motion`) and, without them, the
  EXIF or approximate intrinsics (:func:`uncalibrated_intrinsics`, :func:`intrinsics_label`,
  :func:`warn_approximate`);
- images as both read them (:func:`load_image`, :func:`full_size`), the weights (:func:`load_filter`), the picture
  path check (:func:`check_picture_path`);
- what is reported of one pair (:func:`pose_record`); the SHA-256 of files (:func:`files_sha256`) and of a
  collection's images (:class:`ImageHashes`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from kornia_fn.checks import check_intrinsics, check_rotation, check_translation
from kornia_fn.errors import InputError
from kornia_fn.geometry import ground_truth_motion
from kornia_fn.io import (CameraPose, colmap_model_files, exif_intrinsics, read_colmap_cameras_any,
                          read_colmap_images_any, read_colmap_model, read_image, read_middlebury_par, scale_intrinsics)
from kornia_fn.io.images import read_gray
from kornia_fn.matching import approximate_intrinsics
from kornia_fn.tools import DEFAULT_MAX_SIZE, max_size_argument  # noqa: F401 (the tools' names for them)
from kornia_fn.viz import check_picture_path as check_picture

__all__ = ["DEFAULT_MAX_SIZE", "MIN_IMAGE_SIDE", "UNCALIBRATED_SOURCES", "ImageHashes", "MatchError", "calibration_cameras", "camera_motion", "image_sizes", "in_file_pixels",
           "check_image_sides", "check_picture_path", "checked", "checked_motion", "full_size", "intrinsics_label", "load_filter",
           "load_image", "max_size_argument", "picture_title", "pose_record", "read_cameras", "screen_accept",
           "uncalibrated_intrinsics", "warn_approximate", "warn_max_size"]

#: The smallest image side SIFT (OpenCV's or Kornia's scale pyramid) is run on, in pixels.
MIN_IMAGE_SIDE = 16

def warn_max_size(max_size: Optional[int], tool: str = "match") -> None:
    """The warning of a run whose ``--max-size`` is lifted or above :data:`DEFAULT_MAX_SIZE` (``kornia-fn match``
    and ``reconstruct``: ``tool`` names the command)."""
    if max_size is None or max_size > DEFAULT_MAX_SIZE:
        size = "full size" if max_size is None else f"up to {max_size} px"
        print(f"kornia-fn {tool}: warning: --max-size {max_size if max_size else 'none'}: images are matched at {size} "
              f"(the default is {DEFAULT_MAX_SIZE} px); time and memory grow with the pixels (an 8000 x 8000 pair "
              "took 3 min and 15.5 GB)", file=sys.stderr)


class MatchError(SystemExit):
    """A user error of ``kornia-fn match`` (bad path, bad calibration): exits with the message."""

    def __init__(self, message: str) -> None:
        super().__init__(f"kornia-fn match: {message}")


def checked(check: Callable[[torch.Tensor, str], None], value: torch.Tensor, name: str) -> torch.Tensor:
    """``value`` once ``check`` (from :mod:`kornia_fn.checks`) accepted it; its InputError becomes a MatchError."""
    try:
        check(value, name)
    except InputError as error:
        raise MatchError(str(error)) from None
    return value


def _lookup(poses: dict, image: str, path: Path) -> str:
    """The calibration's name of an image given by path: exact, else the unique entry with a matching tail."""
    if image in poses:
        return image
    parts = Path(image).parts
    hits = [name for name in poses if parts[-len(Path(name).parts):] == Path(name).parts]
    if not hits:
        hits = [name for name in poses if Path(name).name == Path(image).name]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise MatchError(f"{path}: image {image!r} is ambiguous, it could be any of {hits[:4]}")
    raise MatchError(f"{path} does not list image {Path(image).name!r} (it lists {list(poses)[:4]} ...)")


def picture_title(name0: str, name1: str, ground_truth: Optional[Mapping[str, float]]) -> str:
    """The legend title of a pair's picture: its names, and with the ground truth its pose error and colours.

    Example:
        >>> picture_title("a.png", "b.png", {"pose_error_deg": 2.345})
        'a.png - b.png: pose error 2.3 deg, colours: ground truth (epipolar rule)'
    """
    if ground_truth is None:
        return f"{name0} - {name1}: FNFilter inliers"
    return f"{name0} - {name1}: pose error {ground_truth['pose_error_deg']:.1f} deg, colours: ground truth (epipolar rule)"


#: The files of a COLMAP model (text and binary): ``--calib`` takes their folder.
_COLMAP_MODEL_FILES = {f"{stem}.{ext}" for stem in ("cameras", "images", "points3D") for ext in ("txt", "bin")}


def read_cameras(path: Path, flag: str = "--calib/--gt") -> dict[str, CameraPose]:
    """Every camera of a Middlebury ``*_par.txt`` file or a COLMAP model folder (text or binary), by image name.

    ``flag`` names the option in the messages (``kornia-fn reconstruct`` passes ``--calib``).

    Raises:
        MatchError: the file is missing or malformed (the message names the file and line).
    """
    if not path.exists():
        raise MatchError(f"{flag}: no file or folder {path}")
    if path.is_file() and path.name in _COLMAP_MODEL_FILES:
        raise MatchError(f"{flag}: {path} is a file of a COLMAP model: pass the model's folder, {path.parent}")
    if path.is_file() and path.suffix.lower() == ".json":
        raise MatchError(f"{flag}: {path} is a JSON calibration, which describes two images (kornia-fn match IMG0 "
                         "IMG1 --calib FILE.json); a collection's is a Middlebury *_par.txt file or a COLMAP model "
                         "folder")
    try:
        return read_colmap_model(path) if path.is_dir() else read_middlebury_par(path)
    except (ValueError, FileNotFoundError) as error:
        raise MatchError(str(error)) from None


def image_sizes(cameras: Mapping[int, Any], images: Mapping[str, Any]) -> dict[str, tuple[int, int]]:
    """``{image name: (width, height)}`` of a COLMAP model's images: the size each one's camera was calibrated at
    (``read_colmap_cameras_any`` / ``read_colmap_images_any``'s records)."""
    return {name: (cameras[image.camera_id].width, cameras[image.camera_id].height) for name, image in images.items()
            if image.camera_id in cameras}


@functools.lru_cache(maxsize=4)
def _model_image_sizes(cameras_file: str, images_file: str, *modified: int) -> dict[str, tuple[int, int]]:
    return image_sizes(read_colmap_cameras_any(Path(cameras_file)), read_colmap_images_any(Path(images_file)))


def _calibrated_sizes(path: Path) -> dict[str, tuple[int, int]]:
    """:func:`image_sizes` of the model in ``path``, read once per version of its files (a tool asks per image)."""
    files = colmap_model_files(path)
    return _model_image_sizes(*map(str, files), *(file.stat().st_mtime_ns for file in files))


def in_file_pixels(K: torch.Tensor, path: Optional[Path], name: str, file_size: tuple[int, int]) -> torch.Tensor:
    """``K`` of the image ``name`` of the calibration ``path``, in the pixels of its file of ``file_size``
    ``(height, width)``: a COLMAP model's camera states the size it was calibrated at (``WIDTH HEIGHT``), and an
    image resized since gets its ``K`` scaled to the file, as ``kornia-fn dump`` does (a pose from the calibrated
    ``K`` on a resized image was 11 degrees off, verified). A Middlebury par file (or a JSON one) states no size:
    ``K`` as given."""
    if path is None or not Path(path).is_dir():
        return K
    try:
        sizes = _calibrated_sizes(Path(path))
        width, height = sizes[_lookup(sizes, name, Path(path))]
    except (ValueError, OSError, MatchError):
        return K  # read_cameras named what is wrong with the model already, or the caller found the camera itself
    file_height, file_width = file_size
    if (file_width, file_height) == (width, height):
        return K
    return scale_intrinsics(K, file_width / width, file_height / height).to(K.dtype)


def calibration_cameras(path: Path, names: Sequence[str]) -> dict[str, CameraPose]:
    """The camera of each image of ``names`` in a Middlebury ``*_par.txt`` file or a COLMAP model folder.

    What both ``kornia-fn match`` forms read from ``--calib`` / ``--gt`` (a JSON file, for two images only, is read
    by :func:`read_calibration`).

    Args:
        path: the calibration file or folder.
        names: the images, by path or name: found in the file exactly, else by their trailing path components,
            else by file name.

    Returns:
        ``{name: CameraPose}`` for each of ``names``, its intrinsics checked.

    Raises:
        MatchError: the file is missing or malformed, does not list an image or lists it ambiguously, or holds
            intrinsics that are not finite pinhole intrinsics with positive focal lengths.
    """
    poses = read_cameras(path)
    cameras = {name: poses[_lookup(poses, name, path)] for name in names}
    for name, camera in cameras.items():
        checked(check_intrinsics, camera.K, f"{path}: K of {name}")
    return cameras


def camera_motion(cameras: Mapping[str, CameraPose], name0: str, name1: str,
                  path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """The ground-truth motion :math:`X_1 = R X_0 + t` of the pair ``(name0, name1)`` of :func:`calibration_cameras`,
    checked: a zero baseline has no pose to compare with (the error names ``path`` and the pair)."""
    a, b = cameras[name0], cameras[name1]
    R, t = ground_truth_motion(a.R, a.t, b.R, b.t)
    return checked_motion(R, t, f"{path}: the rotation of pair '{name0} {name1}'",
                           f"{path}: the translation of pair '{name0} {name1}'")


def checked_motion(R: torch.Tensor, t: torch.Tensor, rotation: str,
                    translation: str) -> tuple[torch.Tensor, torch.Tensor]:
    return checked(check_rotation, R, rotation), checked(check_translation, t, translation)


#: The sources of :func:`uncalibrated_intrinsics`: intrinsics that a mapper refines (not a calibration).
UNCALIBRATED_SOURCES = ("exif", "approximate")


def uncalibrated_intrinsics(path: Path, size: tuple[int, int]) -> tuple[torch.Tensor, str]:
    """Intrinsics of an image without a calibration: from its EXIF focal length, else the guess of
    :func:`kornia_fn.matching.approximate_intrinsics`.

    Args:
        path: the image file.
        size: ``(height, width)`` of the image file (the intrinsics are for it; scale them for a resized copy).

    Returns:
        ``K`` (3, 3) float64 and where it comes from, ``"exif"`` or ``"approximate"``.

    Example:
        >>> import tempfile
        >>> from PIL import Image
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     Image.new("RGB", (64, 48)).save(Path(folder) / "a.jpg")  # no EXIF
        ...     K, source = uncalibrated_intrinsics(Path(folder) / "a.jpg", (48, 64))
        >>> source, K[0, 0].item()
        ('approximate', 76.8)
    """
    K = exif_intrinsics(path, size[1], size[0])
    if K is not None:
        return K, "exif"
    return approximate_intrinsics(*size, dtype=torch.float64), "approximate"


def intrinsics_label(source0: str, source1: str) -> str:
    """The ``"intrinsics"`` of a record: where the two images' intrinsics come from.

    Example:
        >>> intrinsics_label("exif", "exif"), intrinsics_label("exif", "approximate")
        ('exif', 'exif (image0), approximate (image1)')
    """
    return source0 if source0 == source1 else f"{source0} (image0), {source1} (image1)"


def warn_approximate(given: str, images: Sequence[Any], K: torch.Tensor, what: str = "") -> None:
    """The warning of a run that guesses intrinsics (:func:`kornia_fn.matching.approximate_intrinsics`) for
    ``images``: no calibration (``given`` names the options) and no EXIF focal length."""
    print(f"kornia-fn match: warning: no intrinsics given ({given}) and no EXIF focal length in "
          f"{', '.join(map(str, images))}; using approximate intrinsics (focal = 1.2 x the larger image side, "
          f"principal point at the centre): f = {K[0, 0].item():.1f} px{what}. The pose will be biased.",
          file=sys.stderr)


def load_image(path: Path, max_size: Optional[int], gray: bool = False) -> tuple[np.ndarray, float, float]:
    """The colour image (``gray``: the grayscale one the features are found in,
    :func:`kornia_fn.io.images.read_gray`) downscaled to ``max_size``, and its scale factors; refuses images too small
    for SIFT (:func:`check_image_sides`)."""
    if not path.is_file():
        raise MatchError(f"no image file {path}")
    try:
        image, sx, sy = read_gray(path, max_size) if gray else read_image(path, max_size, color=True)
    except FileNotFoundError as error:
        raise MatchError(str(error)) from error
    check_image_sides(path, image.shape[:2], sx, sy, max_size)
    return image, sx, sy


def check_image_sides(path: Path, size: tuple[int, int], sx: float, sy: float, max_size: Optional[int]) -> None:
    """Refuses an image (read as ``(height, width)`` ``size`` with scale factors ``sx``, ``sy`` under ``max_size``)
    whose file, or whose loaded image, is under :data:`MIN_IMAGE_SIDE` pixels a side."""
    (height, width), (full_height, full_width) = size, full_size(size, sx, sy)
    if min(full_height, full_width) < MIN_IMAGE_SIDE:
        raise MatchError(f"image {path} is {full_width}x{full_height} pixels: kornia-fn match needs at least "
                         f"{MIN_IMAGE_SIDE} pixels on each side")
    if min(height, width) < MIN_IMAGE_SIDE:
        raise MatchError(f"--max-size {max_size} shrinks image {path} to {width}x{height} pixels: the features need at "
                         f"least {MIN_IMAGE_SIDE} pixels on each side, raise --max-size")


#: A calibrated principal point farther than this share of the image's width (height) from its centre is warned of:
#: a calibration of another image size (the images downscaled since, say) gives wrong poses silently.
PRINCIPAL_POINT_OFF_CENTRE = 0.25


def warn_off_centre(tool: str, flag: str, cameras: Sequence[tuple[str, torch.Tensor, tuple[int, int]]]) -> None:
    """Warns (on stderr, as ``kornia-fn TOOL: warning: FLAG: ...``) of the ``(name, K, (height, width))`` whose
    principal point is far from the image centre (:data:`PRINCIPAL_POINT_OFF_CENTRE`), ``K`` in the pixels of that
    size."""
    off = []
    for name, K, (height, width) in cameras:
        cx, cy = float(K[0, 2]), float(K[1, 2])
        if max(abs(cx / width - 0.5), abs(cy / height - 0.5)) > PRINCIPAL_POINT_OFF_CENTRE:
            off.append(f"{name} (principal point ({cx:.1f}, {cy:.1f}) px, image {width}x{height})")
    if off:
        print(f"kornia-fn {tool}: warning: {flag}: the principal point of {len(off)} image(s) is far from the image centre: "
              f"{'; '.join(off[:5])}{' ...' if len(off) > 5 else ''}. Is {flag} for another image size? (intrinsics "
              "are of the image files as they are now)", file=sys.stderr)


def full_size(size: tuple[int, int], sx: float, sy: float) -> tuple[int, int]:
    """``(height, width)`` of the image file, from the loaded image's ``(height, width)`` and its scale factors."""
    return round(size[0] / sy), round(size[1] / sx)


def check_picture_path(path: Path, overwrite: bool = False, flag: str = "--out", inputs: Sequence[Path] = ()) -> None:
    """Fails before the work when ``path`` cannot take a picture (:func:`kornia_fn.viz.check_picture_path`), or is one
    of ``inputs`` (the images it is drawn from)."""
    try:
        check_picture(path, overwrite, inputs)
    except InputError as error:
        raise MatchError(f"{flag}: {error}") from None


#: ``--pretrained`` of the tools by default: ``FNFilter(pretrained=True)``, both shipped networks, the ``sift`` weights
#: for matches that carry Lowe's ratio and the mutual flag (every SIFT route of the tools), ``any`` otherwise.
AUTO_WEIGHTS = "auto"


def add_pretrained_argument(parser: Any) -> None:
    """The ``--pretrained`` flag of the tools that filter matches (read by :func:`load_filter`)."""
    parser.add_argument("--pretrained", default=AUTO_WEIGHTS,
                        help="'auto' (= 'true': both shipped networks, the 'sift' weights for matches with Lowe's ratio "
                             "and the mutual flag, as every SIFT route here has, else 'any'), a shipped name: 'any' "
                             "(coordinates only) or 'sift'; a kornia_fn checkpoint path; or 'false' (random weights)")


#: ``kornia-fn reconstruct``'s iteration cap of FNFilter's PoseLib step: COLMAP's own two-view verification's
#: (``max_num_trials``). Unrelated views run to the cap; on the fountain (validation) 10,000 kept the verified pairs of
#: PoseLib's own 100,000 but one, at a fifth of the time (docs/sfm.md).
SFM_MAX_ITERATIONS = 10_000


#: The tools' search of each pair's distinctive matches (``GuidedRansacConfig.poselib_distinct_iterations``: Lowe's
#: ratio test and the mutual check, SIFT only), beside the search of the network's inliers; the higher-scoring model
#: on those matches is the pair's (docs/sfm.md, "Repeated texture").
SFM_DISTINCT_ITERATIONS = 1_000
#: ``kornia-fn reconstruct``'s screening search (``GuidedRansacConfig.poselib_screen_iterations``: 300 iterations on
#: the 100 highest-weighted network inliers; a pair scoring under half its verification threshold there is decided
#: unverified without the full search), after the network's first stage and again after its last. On the validation
#: pairs the lowest such score of a pair the full decision verifies is 0.95 (first stage) and 1.08 (last) times its
#: threshold (docs/sfm.md, "Deciding early"); ``--no-early-decision`` turns it off.
SFM_SCREEN_ITERATIONS = 300
#: With the screening, a pair scoring at least twice its verification threshold on the network's last stage keeps the
#: screening's model, refined as a full search's, without the full search
#: (``GuidedRansacConfig.poselib_screen_accept``). On the validation pairs every decision stays the full search's and
#: the verified fountain pairs' pose AUC@5 is 90.6 against 90.0 (docs/sfm.md, "Deciding early").
SFM_SCREEN_ACCEPT = 2.0


def screen_accept(screen_iterations: int, calibrated: bool) -> float:
    """A tool's early acceptance (``GuidedRansacConfig.poselib_screen_accept``): :data:`SFM_SCREEN_ACCEPT` with the
    screening on intrinsics from a calibration, else 0 (off).

    On EXIF focal lengths and on guessed intrinsics the accepted pairs kept fewer inliers than the full search gives
    them (docs/sfm.md, "Accepting early"), where on the calibrated fountain and temple they kept the same.

    Example:
        >>> screen_accept(SFM_SCREEN_ITERATIONS, calibrated=True), screen_accept(SFM_SCREEN_ITERATIONS, False)
        (2.0, 0.0)
    """
    return SFM_SCREEN_ACCEPT if screen_iterations and calibrated else 0.0


def distinct_support_setting(on: bool) -> Optional[list]:
    """The decision before the network as a run's stored setting (``reconstruct.json``, match's results file):
    its search's ``[iterations, threshold in px]`` (:func:`kornia_fn.sfm.verification.distinct_support`), ``None``
    when off, as in the files written before it.

    Example:
        >>> distinct_support_setting(True), distinct_support_setting(False)
        ([100, 2.0], None)
    """
    from kornia_fn.sfm.verification import DISTINCT_SUPPORT_ITERATIONS, DISTINCT_SUPPORT_THRESHOLD_PX

    return [DISTINCT_SUPPORT_ITERATIONS, DISTINCT_SUPPORT_THRESHOLD_PX] if on else None


def early_decision_iterations(args: Any) -> int:
    """``kornia-fn match``'s screening search: :data:`SFM_SCREEN_ITERATIONS` with ``--early-decision``, else 0."""
    return SFM_SCREEN_ITERATIONS if args.early_decision else 0


def max_iterations_argument(text: str) -> Optional[int]:
    """``--max-iterations``: a count >= 1, or ``none`` for PoseLib's own cap."""
    from kornia_fn.tools import positive_int

    return None if text.strip().lower() == "none" else positive_int(text)


def add_max_iterations_argument(parser: Any, default: Optional[int]) -> None:
    """The ``--max-iterations`` flag: the cap of FNFilter's PoseLib step (read by :func:`load_filter`)."""
    told = "" if default is None else f"; {default:,} is COLMAP's own verification's"
    parser.add_argument("--max-iterations", type=max_iterations_argument, default=default, metavar="N",
                        help=f"iteration cap of FNFilter's PoseLib step, or 'none': PoseLib's own, 100,000 (pairs "
                             f"whose matches fit no geometry run to it{told})")


def add_workers_argument(parser: Any, default: int) -> None:
    """The ``--workers`` flag: the processes of FNFilter's PoseLib step (read by :func:`load_filter`), and with
    ``--images`` the threads OpenCV's SIFT describes a batch's images in."""
    from kornia_fn.tools import positive_int

    parser.add_argument("--workers", type=positive_int, default=default, metavar="N",
                        help="processes for FNFilter's PoseLib step, a batch's pairs at once (PoseLib holds "
                             "Python's GIL, so threads cannot; the results do not change); with --images also the "
                             "threads OpenCV's SIFT describes a batch's images in (the same keypoints)")


def load_filter(pretrained: str, max_iterations: Optional[int] = None, workers: int = 1, screen_iterations: int = 0,
                screen_accept: float = 0.0):
    """FNFilter for ``--pretrained`` with its PoseLib step capped at ``max_iterations`` (``--max-iterations``;
    ``None``: PoseLib's own cap), run in ``workers`` processes (``--workers``) and screening pairs with
    ``screen_iterations`` (``GuidedRansacConfig.poselib_screen_iterations``; 0: off), accepting those that score at
    least ``screen_accept`` times their threshold there (``poselib_screen_accept``, :func:`screen_accept`; 0: off),
    and the label of its weights: ``auto`` (or ``true``), a shipped name's file, a checkpoint path, or ``random``
    (``false``).

    The tools' PoseLib step searches every network inlier (``poselib_top_matches=None``), not FNFilter's default
    search on the top-weighted ones: the inliers of the tools' pairs feed COLMAP's mapper, and with the ranked search
    a three-view temple reconstruction ended 2.23 degrees off in median rotation against 0.30 with every inlier
    (tests/sfm/test_reconstruct.py, 2026-12-21). Nor do they run the rival search on every match
    (``poselib_rival_iterations=0``): the tools' reconstructions (docs/sfm.md) were measured without it, and it
    would search each of a collection's pairs twice. They do search the pair's distinctive matches (Lowe's ratio
    test and the mutual check, SIFT's: :data:`SFM_DISTINCT_ITERATIONS`), whose model replaces the network's where it
    scores higher on them: on a repeated pattern the network's inliers can agree with a wrong geometry (docs/sfm.md,
    "Repeated texture")."""
    fn, label = _load_filter(pretrained)
    if fn.robust is not None:
        fn.robust = dataclasses.replace(fn.robust, poselib_max_iterations=max_iterations, poselib_workers=workers,
                                        poselib_top_matches=None, poselib_rival_iterations=0,
                                        poselib_distinct_iterations=SFM_DISTINCT_ITERATIONS,
                                        poselib_screen_iterations=screen_iterations,
                                        poselib_screen_accept=screen_accept)
    return fn, label


def _load_filter(pretrained: str):
    from kornia_fn import FNFilter
    from kornia_fn.pretrained import PRETRAINED_WEIGHTS

    choice = pretrained.strip()
    if choice.lower() in (AUTO_WEIGHTS, "true"):
        missing = [str(path) for path in PRETRAINED_WEIGHTS.values() if not path.is_file()]
        if missing:
            raise MatchError(f"--pretrained {choice}: this build ships no weights at {', '.join(missing)}. Pass a "
                             "checkpoint path instead, e.g. --pretrained fn.pt from `kornia-fn export ...`")
        return FNFilter(pretrained=True), AUTO_WEIGHTS
    if choice in PRETRAINED_WEIGHTS:
        shipped = PRETRAINED_WEIGHTS[choice]
        if not shipped.is_file():
            raise MatchError(
                f"--pretrained {choice}: this build ships no such weights ({shipped} is missing). Pass a checkpoint "
                "path instead, e.g. --pretrained fn.pt from `kornia-fn export runs/.../best.ckpt fn.pt`"
            )
        return FNFilter(pretrained=choice), str(shipped)
    if choice.lower() == "false":
        print("kornia-fn: warning: --pretrained false: random weights, the result means nothing", file=sys.stderr)
        return FNFilter(side_info=("ratio", "mutual")).eval(), "random"
    path = Path(choice)
    if not path.is_file() and not path.is_dir():  # a folder: FNFilter says what it holds
        raise MatchError(f"--pretrained: no checkpoint at {path} (pass 'auto', a name of the shipped weights, "
                         f"{sorted(PRETRAINED_WEIGHTS)}, or a path "
                         "written by `kornia-fn export`)")
    try:
        return FNFilter(pretrained=path).eval(), str(path)
    except (ValueError, FileNotFoundError) as error:
        raise MatchError(str(error)) from None


def files_sha256(files: Sequence[Path]) -> str:
    """The SHA-256 of the files' bytes, one after the other (read in blocks: an image or a model of any size).

    Raises:
        OSError: a file cannot be read.
    """
    digest = hashlib.sha256()
    for file in files:
        with open(file, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


class ImageHashes(Mapping):
    """The SHA-256 of each image file of a collection (:func:`files_sha256`), read when first asked for, once.

    What ``kornia-fn match --images`` keeps beside each image's keypoints and records, so that a rerun or
    ``--append`` after an image file changed is refused. An image that cannot be read has ``None`` (its pairs fail
    as they would without the hash).

    Args:
        folder: the image folder.
        names: the run's images, relative to ``folder`` (what the mapping iterates over; any other image of the
            folder is hashed too when asked for).
    """

    def __init__(self, folder: Path, names: Sequence[str] = ()) -> None:
        self.folder = Path(folder)
        self.names = list(dict.fromkeys(names))
        self._hashes: dict[str, Optional[str]] = {}

    def __getitem__(self, name: str) -> Optional[str]:
        if name not in self._hashes:
            try:
                self._hashes[name] = files_sha256([self.folder / name])
            except OSError:
                self._hashes[name] = None
        return self._hashes[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


def calibration_sha256(path: Path) -> str:
    """The SHA-256 of a calibration: a file, or a COLMAP model folder's two files (text or binary, as the reader
    picks them), so that a resumed run notices another calibration."""
    return files_sha256(list(colmap_model_files(path)) if path.is_dir() else [path])


def weights_sha256(label: str) -> str:
    """The SHA-256 of the weights :func:`load_filter` labelled ``label`` (both shipped files for ``auto``), so that a
    resumed run notices other weights; ``random`` for random weights."""
    from kornia_fn.pretrained import PRETRAINED_WEIGHTS

    if label == "random":
        return label
    return files_sha256([PRETRAINED_WEIGHTS[name] for name in sorted(PRETRAINED_WEIGHTS)] if label == AUTO_WEIGHTS
                        else [Path(label)])


def _tolist(x: torch.Tensor, digits: int = 6) -> Any:
    """Nested lists of rounded floats; NaN / inf (a pair FNFilter could not solve) become ``null`` in the JSON."""
    array = np.round(x.detach().cpu().to(torch.float64).numpy(), digits)
    return np.where(np.isfinite(array), array, None).tolist()


def _errors(R: torch.Tensor, t: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor) -> dict[str, float]:
    from kornia_fn.metrics import pose_error, rotation_error, translation_error

    R, t = R.to(torch.float64)[None], t.to(torch.float64).reshape(1, 3)
    R_gt, t_gt = R_gt.to(torch.float64)[None], t_gt.to(torch.float64).reshape(1, 3)
    return {
        "rotation_error_deg": round(float(rotation_error(R, R_gt)[0]), 4),
        "translation_error_deg": round(float(translation_error(t, t_gt)[0]), 4),
        "pose_error_deg": round(float(pose_error(R, t, R_gt, t_gt)[0]), 4),
    }


def _ransac(kp0: torch.Tensor, kp1: torch.Tensor, K0: torch.Tensor, K1: torch.Tensor, inliers: torch.Tensor,
            truth: Optional[tuple[torch.Tensor, torch.Tensor]]) -> dict[str, Any]:
    """OpenCV RANSAC on FNFilter's inliers (``--ransac``), with its pose errors when the ground truth is known."""
    from kornia_fn.geometry import normalize_keypoints
    from kornia_fn.ransac import relative_pose as robust_relative_pose

    x0 = normalize_keypoints(kp0.double()[None], K0[None])
    x1 = normalize_keypoints(kp1.double()[None], K1[None])
    fit = robust_relative_pose(x0, x1, "ransac", inliers[None], protocol="paper")
    R, t, ransac_inliers, success = fit.R, fit.t, fit.inliers, fit.valid
    ransac = {"success": bool(success[0]), "num_inliers": int(ransac_inliers.sum()),
              "R": _tolist(R[0]), "t": _tolist(t[0].reshape(3))}
    if truth is not None:
        ransac["ground_truth"] = _errors(R[0], t[0], *truth)
    return ransac


def pose_record(out: Mapping[str, torch.Tensor], kp0: torch.Tensor, kp1: torch.Tensor, K0: Optional[torch.Tensor],
                K1: Optional[torch.Tensor], intrinsics: str,
                truth: Optional[tuple[torch.Tensor, torch.Tensor]] = None, ransac: bool = False) -> dict[str, Any]:
    """What ``kornia-fn match`` reports of one pair, two images or a collection's record alike.

    Args:
        out: FNFilter's output for the pair: ``valid``, ``inliers`` (M,), ``E``, ``F``, ``R``, ``t``.
        kp0: (M, 2) keypoints of image 0 of the matches, pixels of the images as matched.
        kp1: (M, 2) keypoints of image 1.
        K0: (3, 3) intrinsics of image 0 at the resolution matched; ``None`` in fundamental mode (no pose).
        K1: (3, 3) intrinsics of image 1.
        intrinsics: where the intrinsics come from (the calibration, ``--K0/--K1``, :func:`intrinsics_label`).
        truth: the ground-truth ``(R, t)``: adds ``ground_truth``, the rotation / translation / pose errors (deg).
        ransac: add ``ransac``, OpenCV RANSAC on FNFilter's inliers (``--ransac``).

    Returns:
        ``intrinsics``, ``K0``, ``K1``, ``num_matches``, ``num_inliers``, ``valid``, ``R``, ``t``, ``E``, ``F``
        (nested lists, ``null`` for NaN), and ``ground_truth``, ``ransac`` as asked; in fundamental mode
        ``intrinsics`` ("none"), ``num_matches``, ``num_inliers``, ``valid``, ``F``. ``verified`` and
        ``verification_score`` follow ``valid`` when ``out`` has them (FNFilter's verdict), then ``no_parallax``
        (essential mode: a rotation explains the inliers, ``R`` is it and ``t`` null).

    Example:
        >>> out = {"valid": torch.tensor(True), "inliers": torch.tensor([True, False]), "E": torch.zeros(3, 3),
        ...        "F": torch.zeros(3, 3), "R": torch.eye(3), "t": torch.tensor([1.0, 0.0, 0.0])}
        >>> record = pose_record(out, torch.zeros(2, 2), torch.zeros(2, 2), torch.eye(3), torch.eye(3), "exif")
        >>> list(record)[:4], record["num_inliers"], record["t"]
        (['intrinsics', 'K0', 'K1', 'num_matches'], 1, [1.0, 0.0, 0.0])
    """
    counts = {"num_matches": int(kp0.shape[0]), "num_inliers": int(out["inliers"].sum()),
              "valid": bool(out["valid"])}
    if "verified" in out:
        counts.update(verified=bool(out["verified"]), verification_score=round(float(out["verification_score"]), 4))
    if "no_parallax" in out:  # a rotation explains the inliers: R is it, t is undetermined
        counts["no_parallax"] = bool(out["no_parallax"])
    if K0 is None or K1 is None:
        return {"intrinsics": "none", **counts, "F": _tolist(out["F"], 10)}
    record: dict[str, Any] = {
        "intrinsics": intrinsics, "K0": _tolist(K0, 4), "K1": _tolist(K1, 4), **counts,
        "R": _tolist(out["R"]), "t": _tolist(out["t"].reshape(3)), "E": _tolist(out["E"]), "F": _tolist(out["F"], 10),
    }
    if truth is not None:
        record["ground_truth"] = _errors(out["R"], out["t"], *truth)
    if ransac:
        record["ransac"] = _ransac(kp0, kp1, K0, K1, out["inliers"], truth)
    return record
