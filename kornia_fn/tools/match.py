"""``kornia-fn match IMG0 IMG1``: FN-Net on two images, the relative pose as JSON, optionally a picture.

SIFT keypoints (OpenCV's by default, as in OANet's training data, or Kornia's), every keypoint of image 0 matched
to its nearest neighbour with Lowe ratio and mutual flag (:mod:`kornia_fn.matching`), then
:class:`~kornia_fn.filter.FNFilter` keeps the inliers and gives ``E`` and ``(R, t)`` with :math:`X_1 = R X_0 + t`.
``--ransac`` adds OpenCV RANSAC on FNFilter's inliers (:func:`kornia_fn.ransac.relative_pose`, paper protocol).

Intrinsics: ``--K0 fx,fy,cx,cy`` (and ``--K1``, which defaults to ``--K0``), or ``--calib FILE``: a Middlebury
``*_par.txt`` file or a COLMAP model folder (text or binary) holding both image names, or a JSON file
``{"K0": 3x3, "K1": 3x3}`` (optionally ``"R": 3x3, "t": 3`` for the ground-truth motion). Without them, the
photos' EXIF focal length (:func:`kornia_fn.io.exif_intrinsics`), else a guess
(:func:`kornia_fn.matching.approximate_intrinsics`, with a warning); ``"intrinsics"`` in the output says which.
``--mode fundamental`` estimates the fundamental matrix only (no intrinsics, no pose); ``--mode auto`` does so
when no calibration is given and no EXIF focal length is found. When the calibration holds
both poses (or ``--gt FILE`` gives them), the rotation, translation and pose errors in degrees
(:mod:`kornia_fn.metrics`) are reported too.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from kornia_fn.checks import check_intrinsics, check_rotation, check_translation
from kornia_fn.errors import InputError
from kornia_fn.io import (
    CameraPose,
    exif_intrinsics,
    read_colmap_model,
    read_image,
    read_middlebury_par,
    relative_pose,
    scale_intrinsics,
)
from kornia_fn.matching import approximate_intrinsics, matches_from_features
from kornia_fn.tools import (
    Stages,
    add_device_arguments,
    device_and_precision,
    network_autocast,
    positive_int,
)
from kornia_fn.tools.features import add_feature_arguments, image_features
from kornia_fn.viz import draw_comparison, draw_matches, ground_truth_inliers
from kornia_fn.viz import check_picture_path as check_picture

__all__ = ["MatchError", "calibration_cameras", "camera_motion", "check_picture_path", "draw_matches",
           "intrinsics_label", "main", "pose_record", "read_calibration", "read_cameras", "uncalibrated_intrinsics"]

#: The smallest image side SIFT (OpenCV's or Kornia's scale pyramid) is run on, in pixels.
MIN_IMAGE_SIDE = 16


class MatchError(SystemExit):
    """A user error of ``kornia-fn match`` (bad path, bad calibration): exits with the message."""

    def __init__(self, message: str) -> None:
        super().__init__(f"kornia-fn match: {message}")


def _checked(check: Callable[[torch.Tensor, str], None], value: torch.Tensor, name: str) -> torch.Tensor:
    """``value`` once ``check`` (from :mod:`kornia_fn.checks`) accepted it; its InputError becomes a MatchError."""
    try:
        check(value, name)
    except InputError as error:
        raise MatchError(str(error)) from None
    return value


def _parse_K(text: str, flag: str) -> torch.Tensor:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise MatchError(f"{flag} must be 'fx,fy,cx,cy' (four numbers), got {text!r}") from None
    if len(values) != 4:
        raise MatchError(f"{flag} must be 'fx,fy,cx,cy' (four numbers), got {len(values)} values")
    fx, fy, cx, cy = values
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return _checked(check_intrinsics, K, flag)


def _matrix(value: Any, shape: tuple[int, ...], key: str, path: Path) -> torch.Tensor:
    try:
        tensor = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError):
        raise MatchError(f"{path}: {key!r} must be a list of numbers of shape {shape}") from None
    if tensor.numel() != int(np.prod(shape)):
        raise MatchError(f"{path}: {key!r} must have shape {shape}, got {tuple(tensor.shape)}")
    return tensor.reshape(shape)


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


def read_calibration(path: Path, name0: str, name1: str) -> dict[str, Optional[torch.Tensor]]:
    """Intrinsics (and, where the file has them, the ground-truth motion) of two images from a calibration file.

    Args:
        path: a Middlebury ``*_par.txt`` file, a COLMAP model folder (text or binary), or a JSON file with ``K0``, ``K1``
            (3x3) and optionally ``R`` (3x3), ``t`` (3) of the motion :math:`X_1 = R X_0 + t`.
        name0: path of image 0; matched against the file's names (Middlebury, COLMAP) exactly, else by its
            trailing path components, else by file name.
        name1: path of image 1.

    Returns:
        ``{"K0", "K1", "R", "t"}``, float64 tensors; ``R`` and ``t`` are ``None`` when the file has no poses.

    Raises:
        MatchError: the file is missing, malformed, does not list the images, or holds intrinsics that are not
            finite pinhole intrinsics with positive focal lengths, a rotation that is not one, or a zero translation.
    """
    if not path.exists():
        raise MatchError(f"--calib/--gt: no file or folder {path}")
    if path.suffix.lower() != ".json":
        cameras = calibration_cameras(path, (name0, name1))
        R, t = camera_motion(cameras, name0, name1, path)
        return {"K0": cameras[name0].K, "K1": cameras[name1].K, "R": R, "t": t}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise MatchError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(data, dict) or "K0" not in data:
        raise MatchError(f"{path}: expected a JSON object with 'K0' (and 'K1', optionally 'R', 't')")
    calibration: dict[str, Optional[torch.Tensor]] = {"R": None, "t": None}
    for key, value in (("K0", data["K0"]), ("K1", data.get("K1", data["K0"]))):
        calibration[key] = _checked(check_intrinsics, _matrix(value, (3, 3), key, path), f"{path}: {key}")
    if "R" in data and "t" in data:
        calibration["R"], calibration["t"] = _checked_motion(
            _matrix(data["R"], (3, 3), "R", path), _matrix(data["t"], (3,), "t", path), f"{path}: the rotation R",
            f"{path}: the translation t")
    return calibration


def read_cameras(path: Path) -> dict[str, CameraPose]:
    """Every camera of a Middlebury ``*_par.txt`` file or a COLMAP model folder (text or binary), by image name.

    Raises:
        MatchError: the file is missing or malformed (the message names the file and line).
    """
    if not path.exists():
        raise MatchError(f"--calib/--gt: no file or folder {path}")
    try:
        return read_colmap_model(path) if path.is_dir() else read_middlebury_par(path)
    except (ValueError, FileNotFoundError) as error:
        raise MatchError(str(error)) from None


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
        _checked(check_intrinsics, camera.K, f"{path}: K of {name}")
    return cameras


def camera_motion(cameras: Mapping[str, CameraPose], name0: str, name1: str,
                  path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """The ground-truth motion :math:`X_1 = R X_0 + t` of the pair ``(name0, name1)`` of :func:`calibration_cameras`,
    checked: a zero baseline has no pose to compare with (the error names ``path`` and the pair)."""
    a, b = cameras[name0], cameras[name1]
    R, t = relative_pose(a.R, a.t, b.R, b.t)
    return _checked_motion(R, t, f"{path}: the rotation of pair '{name0} {name1}'",
                           f"{path}: the translation of pair '{name0} {name1}'")


def _checked_motion(R: torch.Tensor, t: torch.Tensor, rotation: str,
                    translation: str) -> tuple[torch.Tensor, torch.Tensor]:
    return _checked(check_rotation, R, rotation), _checked(check_translation, t, translation)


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


def _load(path: Path, max_size: Optional[int]) -> tuple[np.ndarray, float, float]:
    """The image (downscaled to ``max_size``) and its scale factors; refuses images too small for SIFT."""
    if not path.is_file():
        raise MatchError(f"no image file {path}")
    try:
        image, sx, sy = read_image(path, max_size, color=True)
    except FileNotFoundError as error:
        raise MatchError(str(error)) from error
    (height, width), (full_height, full_width) = image.shape[:2], _full_size(image, sx, sy)
    if min(full_height, full_width) < MIN_IMAGE_SIDE:
        raise MatchError(f"image {path} is {full_width}x{full_height} pixels: kornia-fn match needs at least "
                         f"{MIN_IMAGE_SIDE} pixels on each side")
    if min(height, width) < MIN_IMAGE_SIDE:
        raise MatchError(f"--max-size {max_size} shrinks image {path} to {width}x{height} pixels: SIFT needs at least "
                         f"{MIN_IMAGE_SIDE} pixels on each side, raise --max-size")
    return image, sx, sy


def _full_size(image: np.ndarray, sx: float, sy: float) -> tuple[int, int]:
    """``(height, width)`` of the image file, from the loaded image and its scale factors."""
    return round(image.shape[0] / sy), round(image.shape[1] / sx)


def check_picture_path(path: Path, overwrite: bool = False, flag: str = "--out") -> None:
    """Fails before the work when ``path`` cannot take a picture (:func:`kornia_fn.viz.check_picture_path`)."""
    try:
        check_picture(path, overwrite)
    except InputError as error:
        raise MatchError(f"{flag}: {error}") from None


def _load_filter(pretrained: str):
    from kornia_fn import FNFilter
    from kornia_fn.pretrained import DEFAULT_WEIGHTS, PRETRAINED_WEIGHTS

    choice = pretrained.strip()
    if choice.lower() == "true":
        choice = DEFAULT_WEIGHTS
    if choice in PRETRAINED_WEIGHTS:
        shipped = PRETRAINED_WEIGHTS[choice]
        if not shipped.is_file():
            raise MatchError(
                f"--pretrained {choice}: this build ships no such weights ({shipped} is missing). Pass a checkpoint "
                "path instead, e.g. --pretrained fn.pt from `kornia-fn export runs/.../best.ckpt fn.pt`"
            )
        return FNFilter(pretrained=choice), str(shipped)
    if choice.lower() == "false":
        print("kornia-fn match: warning: --pretrained false: random weights, the result means nothing",
              file=sys.stderr)
        return FNFilter(side_info=("ratio", "mutual")).eval(), "random"
    path = Path(choice)
    if not path.is_file():
        raise MatchError(f"--pretrained: no checkpoint at {path} (pass a name of the shipped weights, "
                         f"{sorted(PRETRAINED_WEIGHTS)}, or a path "
                         "written by `kornia-fn export`)")
    try:
        return FNFilter(pretrained=path).eval(), str(path)
    except (ValueError, FileNotFoundError) as error:
        raise MatchError(str(error)) from None


def _tolist(x: torch.Tensor, digits: int = 6) -> Any:
    """Nested lists of rounded floats; NaN / inf (a pair FNFilter could not solve) become ``null`` in the JSON."""
    array = np.round(x.detach().cpu().to(torch.float64).numpy(), digits)
    return np.where(np.isfinite(array), array, None).tolist()


def _format_json(result: dict[str, Any]) -> str:
    """One key per line, each value (matrices included) compact on its line: readable and valid JSON."""
    return "{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in result.items()) + "\n}"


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
        ``intrinsics`` ("none"), ``num_matches``, ``num_inliers``, ``valid``, ``F``.

    Example:
        >>> out = {"valid": torch.tensor(True), "inliers": torch.tensor([True, False]), "E": torch.zeros(3, 3),
        ...        "F": torch.zeros(3, 3), "R": torch.eye(3), "t": torch.tensor([1.0, 0.0, 0.0])}
        >>> record = pose_record(out, torch.zeros(2, 2), torch.zeros(2, 2), torch.eye(3), torch.eye(3), "exif")
        >>> list(record)[:4], record["num_inliers"], record["t"]
        (['intrinsics', 'K0', 'K1', 'num_matches'], 1, [1.0, 0.0, 0.0])
    """
    counts = {"num_matches": int(kp0.shape[0]), "num_inliers": int(out["inliers"].sum()),
              "valid": bool(out["valid"])}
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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kornia-fn match",
        usage="kornia-fn match IMG0 IMG1 [options]\n"
              "       kornia-fn match --images DIR (--pairs PAIRS.txt | --exhaustive) --results RESULTS.jsonl "
              "[options]",
        description="FN-Net on two images: SIFT nearest-neighbour matches, FNFilter's inliers and relative pose, "
                    "printed as JSON. With --images: every pair of a pair list (or of the folder), one record per "
                    "pair in a resumable results file, and a summary.",
    )
    parser.add_argument("image0", type=Path, nargs="?", help="the first image (any format OpenCV reads)")
    parser.add_argument("image1", type=Path, nargs="?", help="the second image")
    parser.add_argument("--K0", help="intrinsics of image 0 as fx,fy,cx,cy (pixels of the full-size image)")
    parser.add_argument("--K1", help="intrinsics of image 1 (default: --K0)")
    parser.add_argument("--calib", type=Path,
                        help="a Middlebury *_par.txt file or COLMAP model folder (text or binary) listing the images, or (two "
                             "images only) a JSON file {\"K0\": 3x3, \"K1\": 3x3[, \"R\": 3x3, \"t\": 3]}")
    parser.add_argument("--gt", type=Path, help="ground-truth poses from another file (same formats as --calib)")
    parser.add_argument("--pretrained", default="any",
                        help="shipped weights by name: 'any' (coordinates only, the default; 'true' = 'any') or 'sift' "
                             "(+ Lowe ratio and mutual flag); a kornia_fn checkpoint path; or 'false' (random weights)")
    add_feature_arguments(parser)
    parser.add_argument("--max-size", type=positive_int, default=None,
                        help="downscale images so that the larger side is at most this (intrinsics follow)")
    parser.add_argument("--ransac", action="store_true", help="also run OpenCV RANSAC on FNFilter's inliers")
    parser.add_argument("--mode", choices=("essential", "fundamental", "auto"), default="essential",
                        help="essential (default): E, R, t with the calibration, else EXIF, else approximate intrinsics; "
                             "fundamental: F in pixels only, no intrinsics; auto: fundamental when there is neither a "
                             "calibration nor an EXIF focal length")
    parser.add_argument("--out", type=Path, metavar="PICTURE.png", help="write a picture of the matches")
    parser.add_argument("--compare", type=Path, metavar="PICTURE.png",
                        help="write a picture of the network's inliers (above) beside the robust fit's (below)")
    parser.add_argument("--epipolar-lines", type=int, default=0, metavar="N",
                        help="draw the epipolar lines (estimated F) of N kept matches in the pictures")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the --out / --compare pictures if they exist; with --images: start the --results "
                             "file afresh and replace existing --pictures")
    add_device_arguments(parser)
    folder = parser.add_argument_group("a collection of images (kornia_fn.tools.match_pairs)")
    folder.add_argument("--images", type=Path, metavar="DIR", help="the image folder; pair names are relative to it")
    folder.add_argument("--pairs", type=Path, metavar="PAIRS.txt",
                        help="the pairs to match, one 'name0 name1' per line (hloc / COLMAP format; blank lines and "
                             "'#' comments allowed)")
    folder.add_argument("--exhaustive", action="store_true",
                        help="match every unordered pair of the images in --images (sorted names)")
    folder.add_argument("--results", type=Path, metavar="RESULTS.jsonl",
                        help="the results file: a header, then one JSON record per pair; a rerun skips the pairs "
                             "it holds")
    folder.add_argument("--pictures", type=Path, metavar="DIR", help="write a picture of each pair's matches here")
    folder.add_argument("--batch-size", type=positive_int, default=8,
                        help="pairs per forward pass of the network (default 8)")
    folder.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


#: The options that only a collection (``--images``) takes.
COLLECTION_OPTIONS = ("images", "pairs", "exhaustive", "results", "pictures")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn match``; prints the JSON result to stdout and returns 0.

    With ``--images`` it matches a collection instead (:func:`kornia_fn.tools.match_pairs.run`): returns 0, or 1
    when some pairs failed.

    Every user error (a bad path, picture path, image, calibration or intrinsics) exits with one line naming it,
    a :class:`MatchError`, before features are computed.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if args.images is not None:
        from kornia_fn.tools.match_pairs import run

        if args.mode != "essential":
            parser.error(f"--mode {args.mode} is for two images; a collection (--images) runs in essential mode")

        return run(args, parser)
    given = [f"--{name}" for name in COLLECTION_OPTIONS if getattr(args, name) not in (None, False)]
    if given:
        parser.error(f"{', '.join(given)} need(s) --images DIR (a collection of images)")
    if args.image0 is None or args.image1 is None:
        parser.error("give two images (IMG0 IMG1), or a collection: --images DIR with --pairs FILE or --exhaustive")
    try:
        device, amp = device_and_precision(args)
    except InputError as error:
        raise MatchError(str(error)) from None
    if args.calib is not None and (args.K0 or args.K1):
        raise MatchError("give either --calib or --K0/--K1, not both")
    fundamental = args.mode == "fundamental"
    if fundamental and (args.calib or args.K0 or args.K1 or args.gt or args.ransac):
        raise MatchError("--mode fundamental uses no intrinsics and gives no pose: drop --calib/--K0/--K1/--gt/--ransac "
                         "or use --mode essential")
    for flag, picture in (("--out", args.out), ("--compare", args.compare)):
        if picture is not None:
            check_picture_path(picture, args.overwrite, flag)
    if args.epipolar_lines < 0:
        raise MatchError(f"--epipolar-lines must be at least 0, got {args.epipolar_lines}")
    image0, sx0, sy0 = _load(args.image0, args.max_size)
    image1, sx1, sy1 = _load(args.image1, args.max_size)
    size0, size1 = _full_size(image0, sx0, sy0), _full_size(image1, sx1, sy1)
    fn, weights = _load_filter(args.pretrained)
    fn = fn.to(device)
    gt: dict[str, Optional[torch.Tensor]] = {"R": None, "t": None}
    if args.calib is not None:
        gt = read_calibration(args.calib, str(args.image0), str(args.image1))
        K0, K1 = gt["K0"], gt["K1"]
        intrinsics_source = str(args.calib)
    elif args.K0 or args.K1:
        given_flag, missing = ("--K0", "--K1") if args.K0 else ("--K1", "--K0")
        if not (args.K0 and args.K1) and size0 != size1:
            raise MatchError(
                f"the images have different sizes ({size0[1]}x{size0[0]} and {size1[1]}x{size1[0]} pixels): "
                f"{given_flag} alone cannot describe both, pass {missing} too"
            )
        K0 = _parse_K(args.K0 or args.K1, given_flag)
        K1 = _parse_K(args.K1, "--K1") if args.K1 else K0
        intrinsics_source = "--K0/--K1"
    elif not fundamental:
        (K0, source0), (K1, source1) = uncalibrated_intrinsics(args.image0, size0), uncalibrated_intrinsics(args.image1,
                                                                                                           size1)
        fundamental = args.mode == "auto" and source0 == source1 == "approximate"
        intrinsics_source = intrinsics_label(source0, source1)
        guessed = [(path, K) for path, K, source in ((args.image0, K0, source0), (args.image1, K1, source1))
                   if source == "approximate"]
        if guessed and not fundamental:
            warn_approximate("--K0/--K1 or --calib", [path for path, _ in guessed], guessed[0][1],
                             " (--mode fundamental needs no intrinsics)")
    if args.gt is not None:
        gt = read_calibration(args.gt, str(args.image0), str(args.image1))
        if gt["R"] is None:
            raise MatchError(f"--gt {args.gt}: the file holds no poses")
    if fundamental:  # F in the pixels of the (possibly downscaled) images, normalized by their sizes
        cameras = {"image_size0": image0.shape[1::-1], "image_size1": image1.shape[1::-1]}
    else:
        K0 = scale_intrinsics(K0, sx0, sy0)
        K1 = scale_intrinsics(K1, sx1, sy1)
        cameras = {"K0": K0.float(), "K1": K1.float()}

    import cv2

    stages = Stages("kornia-fn match")
    stages(f"{args.features} features ({args.num_features} per image) and nearest-neighbour matches")
    with torch.inference_mode():
        features = [image_features(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), args.features, args.num_features, device)
                    for image in (image0, image1)]
        matches = matches_from_features(*features[0], *features[1])
        # The network runs in float32 (or under --precision's autocast); keypoints, intrinsics and side inputs go
        # in as float32 and the geometry stays in float32, outside autocast (FNFilter sees to it).
        matches = {k: (v.float() if v.is_floating_point() else v).to(device) for k, v in matches.items()}
        kp0, kp1 = matches["keypoints0"].cpu(), matches["keypoints1"].cpu()
        stages(f"FNFilter on {kp0.shape[0]} matches")
        try:
            cameras = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in cameras.items()}
            with network_autocast(device, amp):
                out = fn({**matches, **cameras})
        except InputError as error:
            raise MatchError(str(error)) from None
        out = {k: v[0] if k in ("E", "F", "R", "t", "valid") else v for k, v in out.items()}  # the one pair
        out = {k: v.cpu() if isinstance(v, torch.Tensor) else v for k, v in out.items()}
    inliers = out["inliers"]
    if args.ransac and fundamental:  # --mode auto found no intrinsics
        print("kornia-fn match: warning: --ransac skipped: --mode auto runs in fundamental mode here (no calibration, "
              "no EXIF focal length), with no pose to refine", file=sys.stderr)
    elif args.ransac:
        stages("OpenCV RANSAC on FNFilter's inliers")
    if args.gt is not None and fundamental:
        print(f"kornia-fn match: warning: --gt {args.gt} not compared: --mode auto runs in fundamental mode here (no "
              "calibration, no EXIF focal length), with no pose; pass --calib to use the file's intrinsics",
              file=sys.stderr)
        gt = {"R": None, "t": None}
    truth = None if gt["R"] is None else (gt["R"], gt["t"])
    result: dict[str, Any] = {
        "image0": str(args.image0),
        "image1": str(args.image1),
        "features": args.features,
        "weights": weights,
        "mode": out["mode"],
        **pose_record(out, kp0, kp1, None if fundamental else K0, None if fundamental else K1,
                      "none" if fundamental else intrinsics_source, truth, args.ransac and not fundamental),
    }
    if args.out is not None or args.compare is not None:
        stages("drawing " + " and ".join(str(p) for p in (args.out, args.compare) if p is not None))
        labels = None if gt["R"] is None else ground_truth_inliers(kp0, kp1, K0, K1, gt["R"], gt["t"])
        truth = "" if labels is None else ", colours: ground truth (epipolar rule)"
        options = dict(labels=labels, F=out["F"], epipolar_lines=args.epipolar_lines, overwrite=args.overwrite)
        try:
            if args.out is not None:
                draw_matches(image0, image1, kp0, kp1, inliers, args.out, title="FNFilter inliers" + truth, **options)
                result["picture"] = str(args.out)
            if args.compare is not None:
                draw_comparison(image0, image1, kp0, kp1, out["network_inliers"], inliers, args.compare, **options)
                result["comparison"] = str(args.compare)
        except InputError as error:
            raise MatchError(str(error)) from None
    print(_format_json(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
