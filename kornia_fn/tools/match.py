"""``kornia-fn match IMG0 IMG1``: FN-Net on two images, the relative pose as JSON, optionally a picture.

SIFT keypoints (OpenCV's by default, as in OANet's training data, or Kornia's), every keypoint of image 0 matched
to its nearest neighbour with Lowe ratio and mutual flag (:mod:`kornia_fn.matching`), or ALIKED keypoints
(``--features aliked``) matched by mutual nearest neighbours or by Kornia's LightGlue (``--matcher lightglue``), then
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
(:mod:`kornia_fn.metrics`) are reported too. ``verified`` and ``verification_score`` are FNFilter's verification
decision (:mod:`kornia_fn.sfm.verification`, the rule of collections and ``reconstruct``; ``null`` without a robust
step); the line after the JSON, on stderr, says it in words: a pair that is NOT VERIFIED has a pose not to trust.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np
import torch

from kornia_fn.checks import check_intrinsics
from kornia_fn.errors import InputError
from kornia_fn.io import scale_intrinsics
from kornia_fn.io.images import gray_of
from kornia_fn.matching import match_features
from kornia_fn.sfm.verification import VerificationConfig, distinct_matches, score_thresholds
from kornia_fn.tools import (
    HelpFormatter,
    Stages,
    add_device_arguments,
    device_and_precision,
    network_autocast,
    positive_int,
)
from kornia_fn.tools.common import (
    DEFAULT_MAX_SIZE,
    MatchError,
    add_max_iterations_argument,
    add_pretrained_argument,
    add_workers_argument,
    calibration_cameras,
    in_file_pixels,
    camera_motion,
    check_picture_path,
    checked,
    checked_motion,
    early_decision_iterations,
    full_size,
    intrinsics_label,
    load_filter,
    load_image,
    max_size_argument,
    picture_title,
    pose_record,
    screen_accept,
    uncalibrated_intrinsics,
    warn_approximate,
    warn_max_size,
    warn_off_centre,
)
from kornia_fn.tools.features import (add_feature_arguments, check_feature_arguments, image_features, load_detector,
                                      load_matcher, matcher_name)
from kornia_fn.viz import DEFAULT_EPIPOLAR_LINES, draw_comparison, draw_matches, ground_truth_inliers

__all__ = ["COLLECTION_OPTIONS", "MatchError", "main", "read_calibration", "verdict_line"]


def _keypoints_note(features: Sequence[tuple[torch.Tensor, torch.Tensor]], asked: int) -> str:
    """Where SIFT gave more keypoints than ``--num-features`` (OpenCV keeps the ties at the last response), a note
    that says so, so that more matches than features asked for read as what they are; else ``""``.

    Example:
        >>> _keypoints_note([(torch.zeros(2001, 2), None), (torch.zeros(1998, 2), None)], 2000)
        ' (2001 and 1998 keypoints for --num-features 2000: SIFT keeps the ties at the last response)'
        >>> _keypoints_note([(torch.zeros(2000, 2), None), (torch.zeros(1998, 2), None)], 2000)
        ''
    """
    counts = [len(keypoints) for keypoints, _ in features]
    if max(counts) <= asked:
        return ""
    return f" ({counts[0]} and {counts[1]} keypoints for --num-features {asked}: SIFT keeps the ties at the last response)"


def _parse_K(text: str, flag: str) -> torch.Tensor:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise MatchError(f"{flag} must be 'fx,fy,cx,cy' (four numbers), got {text!r}") from None
    if len(values) != 4:
        raise MatchError(f"{flag} must be 'fx,fy,cx,cy' (four numbers), got {len(values)} values")
    fx, fy, cx, cy = values
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return checked(check_intrinsics, K, flag)


def _has_flags(value: Any) -> bool:
    """Whether a JSON value holds true / false somewhere (Python's bools are numbers: ``true`` would be 1)."""
    return isinstance(value, bool) or (isinstance(value, list) and any(_has_flags(item) for item in value))


def _matrix(value: Any, shape: tuple[int, ...], key: str, path: Path) -> torch.Tensor:
    try:
        if _has_flags(value):
            raise TypeError
        tensor = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, OverflowError, RuntimeError):
        raise MatchError(f"{path}: {key!r} must be a list of numbers of shape {shape}") from None
    if tensor.numel() != int(np.prod(shape)):
        raise MatchError(f"{path}: {key!r} must have shape {shape}, got {tuple(tensor.shape)}")
    return tensor.reshape(shape)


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
        calibration[key] = checked(check_intrinsics, _matrix(value, (3, 3), key, path), f"{path}: {key}")
    if ("R" in data) != ("t" in data):
        given, missing = ("R", "t") if "R" in data else ("t", "R")
        raise MatchError(f"{path}: {given!r} without {missing!r}: the ground-truth motion needs both (or neither)")
    if "R" in data and "t" in data:
        calibration["R"], calibration["t"] = checked_motion(
            _matrix(data["R"], (3, 3), "R", path), _matrix(data["t"], (3,), "t", path), f"{path}: the rotation R",
            f"{path}: the translation t")
    return calibration


def _format_json(result: dict[str, Any]) -> str:
    """One key per line, each value (matrices included) compact on its line: readable and valid JSON."""
    return "{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in result.items()) + "\n}"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kornia-fn match", formatter_class=HelpFormatter,
        usage="kornia-fn match IMG0 IMG1 [options]\n"
              "       kornia-fn match --images DIR (--pairs PAIRS.txt | --exhaustive) --results RESULTS.jsonl "
              "[options]",
        description="FN-Net on two images: SIFT nearest-neighbour matches, FNFilter's inliers and relative pose, "
                    "printed as JSON. With --images: every pair of a pair list (or of the folder), one record per "
                    "pair in a resumable results file, and a summary.",
    )
    parser.add_argument("image0", type=Path, nargs="?", help="the first image (any format OpenCV reads)")
    parser.add_argument("image1", type=Path, nargs="?", help="the second image")
    parser.add_argument("--K0", help="intrinsics of image 0 as fx,fy,cx,cy (pixels of the full-size image; "
                                     "default: --K1, one camera for both images of one size)")
    parser.add_argument("--K1", help="intrinsics of image 1 (default: --K0)")
    parser.add_argument("--calib", type=Path,
                        help="a Middlebury *_par.txt file or COLMAP model folder (text or binary) listing the images, or (two "
                             "images only) a JSON file {\"K0\": 3x3, \"K1\": 3x3[, \"R\": 3x3, \"t\": 3]}")
    parser.add_argument("--gt", type=Path, help="ground-truth poses from another file (same formats as --calib)")
    add_pretrained_argument(parser)
    add_max_iterations_argument(parser, None)
    parser.add_argument("--early-decision", action="store_true",
                        help="decide early, as kornia-fn reconstruct does: with SIFT, a pair whose distinctive matches "
                             "(Lowe's ratio test and the mutual check) hold fewer than the 10 distinctive inliers a "
                             "verified pair needs within 2 px of one geometry (100 PoseLib iterations) is not "
                             "verified and skips FNFilter (in a collection; recorded with before_network); a pair "
                             "that scores under half its "
                             "verification threshold after 300 PoseLib iterations on its 100 best-weighted network "
                             "inliers is not verified and gets no full search (its pose is the screening's), and, "
                             "with a calibration (--calib, --K0/--K1), one that scores twice its threshold keeps that "
                             "model, refined, without a full search; for "
                             "collections matched for COLMAP (docs/sfm.md, 'Deciding early')")
    add_workers_argument(parser, 1)
    add_feature_arguments(parser)
    parser.add_argument("--max-size", type=max_size_argument, default=DEFAULT_MAX_SIZE,
                        help="downscale images so that the larger side is at most this (intrinsics follow; default "
                             f"{DEFAULT_MAX_SIZE}); 'none': full size, with a warning")
    parser.add_argument("--ransac", action="store_true", help="also run OpenCV RANSAC on FNFilter's inliers")
    parser.add_argument("--mode", choices=("essential", "fundamental", "auto"), default="essential",
                        help="essential: E, R, t with the calibration, else EXIF, else approximate intrinsics; "
                             "fundamental: F in pixels only, no intrinsics; auto: fundamental when there is neither a "
                             "calibration nor an EXIF focal length")
    parser.add_argument("--out", type=Path, metavar="PICTURE.png", help="write a picture of the matches")
    parser.add_argument("--compare", type=Path, metavar="PICTURE.png",
                        help="write a picture of the network's inliers (above) beside the robust fit's (below)")
    parser.add_argument("--epipolar-lines", type=int, nargs="?", const=DEFAULT_EPIPOLAR_LINES, default=0, metavar="N",
                        help="draw the epipolar lines (estimated F) of N kept matches in the pictures, "
                             f"{DEFAULT_EPIPOLAR_LINES} without N (more hide the matches)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the --out / --compare pictures if they exist; with --images: start the --results "
                             "file afresh and replace existing --pictures, --database and --hloc files")
    add_device_arguments(parser)
    folder = parser.add_argument_group("a collection of images (kornia_fn.tools.match_collection)")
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
    folder.add_argument("--no-inlier-indices", action="store_true",
                        help="leave the inlier match indices (inlier_idxs) out of the records")
    folder.add_argument("--database", type=Path, metavar="DB",
                        help="also write a COLMAP database: cameras, images, keypoints, raw matches and the verified "
                             "pairs' two-view geometries (then colmap mapper / pycolmap.incremental_mapping); the "
                             "sfm extra")
    folder.add_argument("--hloc", type=Path, metavar="DIR",
                        help="also write hloc's features.h5 and matches.h5 (the verified inlier matches) to DIR")
    folder.add_argument("--append", action="store_true",
                        help="add to an existing --database / --hloc files, skipping the pairs and images they hold "
                             "(resume); --overwrite replaces them instead")
    folder.add_argument("--batch-size", type=positive_int, default=8,
                        help="pairs per forward pass of the network")
    folder.add_argument("--no-progress", action="store_true", help="no progress bar")
    spread = parser.add_argument_group("a collection over devices and nodes (Lightning's Trainer.predict, the train "
                                       "extra; docs/scaling.md)")
    spread.add_argument("--devices", type=positive_int, help="processes (devices) per node, as Lightning's Trainer")
    spread.add_argument("--num-nodes", type=positive_int, help="nodes (unset: Lightning's 1)")
    spread.add_argument("--strategy", help="Lightning's strategy, e.g. ddp (unset: Lightning's auto)")
    spread.add_argument("--accelerator", help="Lightning's accelerator: cpu, gpu, auto (unset: Lightning's auto)")
    return parser


def _spaced_intrinsics(argv: Sequence[str]) -> Optional[str]:
    """``--K0`` or ``--K1`` when followed by two numbers (``--K0 1520 1520 302 246``), else ``None``."""
    for flag, first, second in zip(argv, argv[1:], argv[2:]):
        if flag in ("--K0", "--K1") and all(_NUMBER.fullmatch(item) for item in (first, second)):
            return flag
    return None


_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?,?")


#: The options that only a collection (``--images``) takes.
COLLECTION_OPTIONS = ("images", "pairs", "exhaustive", "results", "pictures", "no_inlier_indices", "database", "hloc",
                      "append", "devices", "num_nodes", "strategy", "accelerator")


def _same_image(path0: Path, path1: Path) -> Optional[str]:
    """How ``path0`` and ``path1`` are one image ("the same file", "identical files"), or None."""
    try:
        if os.path.samefile(path0, path1):
            return "the same file"
        if os.path.getsize(path0) == os.path.getsize(path1) and Path(path0).read_bytes() == Path(path1).read_bytes():
            return "identical files (the same bytes)"
    except OSError:
        return None
    return None


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn match``; prints the JSON result to stdout and returns 0.

    With ``--images`` it matches a collection instead (:func:`kornia_fn.tools.match_collection.run`): returns 0, or 1
    when some pairs failed.

    Every user error (a bad path, picture path, image, calibration or intrinsics) exits with one line naming it,
    a :class:`MatchError`, before features are computed.
    """
    parser = _parser()
    spaced = _spaced_intrinsics(sys.argv[1:] if argv is None else list(argv))
    if spaced is not None:
        parser.error(f"{spaced} takes fx,fy,cx,cy with commas and no spaces, e.g. {spaced} 1520,1520,302,246")
    args = parser.parse_args(argv)
    check_feature_arguments(parser, args)
    if args.images is not None:
        from kornia_fn.tools.match_collection import run

        if args.mode != "essential":
            parser.error(f"--mode {args.mode} is for two images; a collection (--images) runs in essential mode")

        warn_max_size(args.max_size)
        return run(args, parser)
    given = [f"--{name.replace('_', '-')}" for name in COLLECTION_OPTIONS if getattr(args, name) not in (None, False)]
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
            check_picture_path(picture, args.overwrite, flag, inputs=(args.image0, args.image1))
    if args.out is not None and args.compare is not None and Path(args.out).absolute() == Path(args.compare).absolute():
        raise MatchError(f"--out and --compare are both {args.out}: give each picture its own path")
    if args.epipolar_lines < 0:
        raise MatchError(f"--epipolar-lines must be at least 0, got {args.epipolar_lines}")
    warn_max_size(args.max_size)
    image0, sx0, sy0 = load_image(args.image0, args.max_size)
    image1, sx1, sy1 = load_image(args.image1, args.max_size)
    same = _same_image(args.image0, args.image1)
    if same:
        print(f"kornia-fn match: warning: {args.image0} and {args.image1} are {same}: an image matched with itself has "
              "no baseline, so no relative pose (expect valid: false); give two views of the scene", file=sys.stderr)
    size0, size1 = full_size(image0.shape[:2], sx0, sy0), full_size(image1.shape[:2], sx1, sy1)
    calibrated = args.calib is not None or bool(args.K0 or args.K1)
    fn, weights = load_filter(args.pretrained, args.max_iterations, args.workers, early_decision_iterations(args),
                              screen_accept(early_decision_iterations(args), calibrated))
    fn = fn.to(device)
    gt: dict[str, Optional[torch.Tensor]] = {"R": None, "t": None}
    if args.calib is not None:
        gt = read_calibration(args.calib, str(args.image0), str(args.image1))
        K0 = in_file_pixels(gt["K0"], args.calib, str(args.image0), size0)
        K1 = in_file_pixels(gt["K1"], args.calib, str(args.image1), size1)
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
        if calibrated:
            warn_off_centre("match", intrinsics_source, [(str(args.image0), K0, size0), (str(args.image1), K1, size1)])
        K0 = scale_intrinsics(K0, sx0, sy0)
        K1 = scale_intrinsics(K1, sx1, sy1)
        cameras = {"K0": K0.float(), "K1": K1.float()}

    stages = Stages("kornia-fn match")
    try:
        lightglue = load_matcher(args.features, args.matcher, device)
        detector = load_detector(args.features, args.num_features, device)
    except InputError as error:  # ALIKED's or LightGlue's weights missing
        raise MatchError(str(error)) from None
    matcher = matcher_name(args.features, args.matcher)
    stages(f"{args.features} features ({args.num_features} per image) and "
           + {"lightglue": "LightGlue", "mnn": "mutual nearest-neighbour"}.get(matcher, "nearest-neighbour")
           + " matches")
    with torch.inference_mode():
        features = [image_features(gray_of(image), args.features, args.num_features, device, detector)
                    for image in (image0, image1)]
        matches = match_features(args.features, *features[0], *features[1], lightglue=lightglue,
                                 hw0=image0.shape[:2], hw1=image1.shape[:2])
        # The network runs in float32 (or under --precision's autocast); keypoints, intrinsics and side inputs go
        # in as float32 and the geometry stays in float32, outside autocast (FNFilter sees to it).
        matches = {k: (v.float() if v.is_floating_point() else v).to(device) for k, v in matches.items()}
        kp0, kp1 = matches["keypoints0"].cpu(), matches["keypoints1"].cpu()
        stages(f"FNFilter on {kp0.shape[0]} matches" + _keypoints_note(features, args.num_features))
        try:
            cameras = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in cameras.items()}
            with network_autocast(device, amp):
                out = fn({**matches, **cameras})
        except InputError as error:
            raise MatchError(str(error)) from None
        out = {k: v[0] if k in _PER_PAIR else v for k, v in out.items()}  # the one pair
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
        "matcher": matcher,
        "weights": weights,
        "mode": out["mode"],
        **pose_record(out, kp0, kp1, None if fundamental else K0, None if fundamental else K1,
                      "none" if fundamental else intrinsics_source, truth, args.ransac and not fundamental),
    }
    result.setdefault("verified", None)  # no robust step (random weights): no verdict
    result.setdefault("verification_score", None)
    verdict = verdict_line(out, fn.verification, fundamental, distinct_matches(matches))
    if args.out is not None or args.compare is not None:
        stages("drawing " + " and ".join(str(p) for p in (args.out, args.compare) if p is not None))
        labels = None if gt["R"] is None else ground_truth_inliers(kp0, kp1, K0, K1, gt["R"], gt["t"])
        title = picture_title(args.image0.name, args.image1.name, result.get("ground_truth"))
        options = dict(labels=labels, F=out["F"], epipolar_lines=args.epipolar_lines, overwrite=args.overwrite,
                       notes=[verdict])
        try:
            if args.out is not None:
                draw_matches(image0, image1, kp0, kp1, inliers, args.out, title=title, **options)
                result["picture"] = str(args.out)
            if args.compare is not None:
                draw_comparison(image0, image1, kp0, kp1, out["network_inliers"], inliers, args.compare,
                                network_title=f"{title}; network inliers",
                                robust_title=f"{title}; robust inliers (FNFilter inliers)", **options)
                result["comparison"] = str(args.compare)
        except InputError as error:
            raise MatchError(str(error)) from None
    print(_format_json(result))
    print(f"kornia-fn match: {verdict}", file=sys.stderr)
    return 0


#: FNFilter's outputs of one pair that come batched, ``(1, ...)``.
_PER_PAIR = ("E", "F", "R", "t", "valid", "verified", "verification_score", "no_parallax")


def verdict_line(out: Mapping[str, Any], config: VerificationConfig, fundamental: bool = False,
                 distinct: Optional[torch.Tensor] = None) -> str:
    """What the verification decision of one pair's FNFilter output says, in words, for a tool's summary
    (``distinct``: which matches pass the ratio test and the mutual check, :func:`~kornia_fn.sfm.verification.
    distinct_matches` of FNFilter's input, for the bound on them).

    Example:
        >>> out = {"valid": torch.tensor(True), "verified": torch.tensor(False), "inliers": torch.arange(2000) < 36,
        ...        "verification_score": torch.tensor(28.8)}
        >>> verdict_line(out, VerificationConfig())
        'NOT VERIFIED: verification score 28.8 < 40.0 over 2000 matches; the matches do not support one geometry: do not trust this pose (R, t, E, F)'
    """
    what = "F" if fundamental else "pose (R, t, E, F)"
    if "verified" not in out:
        return f"no verification decision (no robust step: random weights): do not trust this {what}"
    inliers, num = int(out["inliers"].sum()), int(out["inliers"].numel())
    score = float(out["verification_score"])
    threshold = float(score_thresholds(torch.tensor([float(num)]), config)[0])
    if bool(out["verified"]):
        return (f"verified: verification score {score:.1f} >= {threshold:.1f} ({config.score}), {inliers} robust "
                "inliers")
    if "no_parallax" in out and bool(out["no_parallax"]):
        return (f"NOT VERIFIED: no parallax: a rotation alone explains {inliers} matches (the camera turned on its "
                "centre, or did not move): R is that rotation, t is undetermined: do not trust t, E, F")
    if not bool(out["valid"]):
        reason = ("no valid fit (too few matches, degenerate ones, or no parallax: views a rotation alone relates "
                  "have no translation to find)")
    elif inliers < config.min_inliers:
        reason = f"{inliers} robust inliers < {config.min_inliers}"
    elif score >= threshold and distinct is not None:
        kept = int((out["inliers"].reshape(-1).cpu() & distinct.reshape(-1).cpu()).sum())
        reason = (f"{kept} of its {inliers} robust inliers pass the ratio test and the mutual check, < "
                  f"{config.min_distinct_inliers} (a repeated pattern's matches?)")
    else:
        reason = f"verification score {score:.1f} < {threshold:.1f} over {num} matches"
    return f"NOT VERIFIED: {reason}; the matches do not support one geometry: do not trust this {what}"


if __name__ == "__main__":
    raise SystemExit(main())
