"""``kornia-fn dump``: your own calibrated images to an OANet-format HDF5 file that ``kornia-fn fit`` trains on.

Pipeline, OANet's protocol:

1. cameras from a Middlebury ``*_par.txt`` file or a COLMAP model (text or binary) (:mod:`kornia_fn.io`);
2. image pairs by relative rotation angle (``--pairs-by rotation``, between ``--min-angle`` and ``--max-angle``
   degrees) or, for COLMAP, by the number of 3D points both images observe (``--pairs-by covisibility``);
3. SIFT, 2000 keypoints per image (OpenCV's with ``contrastThreshold=1e-5`` by default, as OANet's dumps, or
   Kornia's :class:`~kornia.feature.SIFTFeature`), every keypoint of image 0 matched to its nearest neighbour in
   image 1, Lowe ratio and mutual flag kept, nothing filtered (:mod:`kornia_fn.matching`); or ALIKED
   (``--features aliked`` / ``aliked-t16``), matched by mutual nearest neighbours or, ``--matcher lightglue``
   (ALIKED-N16), by Kornia's LightGlue, whose ``ratios`` are the Lowe ratios of the matches' descriptors and
   ``mutuals`` all 1 (both matchers keep mutual matches only);
4. normalized coordinates with the intrinsics, ground-truth labels ``ys`` = squared symmetric epipolar distance
   under the ground-truth essential matrix (:func:`kornia_fn.geometry.essential_from_pose`,
   :func:`kornia_fn.geometry.symmetric_epipolar_distance`);
5. written with :func:`kornia_fn.data.oanet.write_oanet_hdf5` in OANet's exact layout.

Example (the Middlebury temple ring, Seitz et al., CVPR 2006)::

    kornia-fn dump --images tests/data/temple --middlebury tests/data/temple/templeSR_par.txt --out temple.hdf5

A summary (pairs written and skipped, correspondences and inlier ratios) is printed as JSON to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from kornia_fn.atomic import check_output_path
from kornia_fn.collection import ImagePair, select_pairs_by_covisibility, select_pairs_by_rotation
from kornia_fn.data.oanet import SIDE_INFO_NAMES, NoPairsError, write_oanet_hdf5
from kornia_fn.errors import InputError, OutputPathError
from kornia_fn.geometry import (
    MIN_CORRESPONDENCES,
    essential_from_pose,
    ground_truth_motion,
    inlier_labels,
    normalize_keypoints,
    symmetric_epipolar_distance,
)
from kornia_fn.io import (
    CameraPose,
    colmap_model_files,
    colmap_poses,
    image_file,
    read_colmap_cameras_any,
    read_colmap_images_any,
    read_image,
    read_middlebury_par,
    scale_intrinsics,
)
from kornia_fn.matching import match_features, match_nn_ratio
from kornia_fn.tools import HelpFormatter, positive_int
from kornia_fn.tools.common import image_sizes
from kornia_fn.tools.features import (FeatureCache, Loader, add_feature_arguments, check_feature_arguments,
                                      load_matcher, matcher_name)

__all__ = ["colmap_model_pairs", "dump", "main", "make_oanet_pair"]

#: The most images whose features are kept in memory while dumping (pairs share images; an image also goes once
#: its last pair is written).
FEATURE_CACHE_SIZE = 64


def make_oanet_pair(
    matches: Mapping[str, torch.Tensor], K0: torch.Tensor, K1: torch.Tensor, R: torch.Tensor, t: torch.Tensor
) -> dict[str, np.ndarray]:
    """One pair in OANet's layout from pixel matches, intrinsics and the ground-truth motion ``X1 = R X0 + t``.

    Args:
        matches: ``keypoints0``, ``keypoints1`` (N, 2) pixels, ``ratio`` and ``mutual`` (N,).
        K0: (3, 3) intrinsics of image 0 at the resolution the keypoints were found in.
        K1: (3, 3) intrinsics of image 1.
        R: (3, 3) ground-truth rotation.
        t: (3,) or (3, 1) ground-truth translation (any length; stored unit).

    Returns:
        ``xs`` (1, N, 4), ``ys`` (N, 1), ``Rs`` (3, 3), ``ts`` (3, 1), ``ratios``, ``mutuals`` (N,), ``cx1s``,
        ``cy1s``, ``cx2s``, ``cy2s`` (1,), ``f1s``, ``f2s`` (1, 2), float32 numpy arrays.
    """
    K0, K1, R = K0.to(torch.float64), K1.to(torch.float64), R.to(torch.float64)
    t = t.to(torch.float64).reshape(3)
    t = t / t.norm()
    x0 = normalize_keypoints(matches["keypoints0"].to(torch.float64)[None], K0[None])
    x1 = normalize_keypoints(matches["keypoints1"].to(torch.float64)[None], K1[None])
    ys = symmetric_epipolar_distance(x0, x1, essential_from_pose(R[None], t[None]))[0]

    def f32(x: Any) -> np.ndarray:
        return np.asarray(x.detach().cpu().numpy() if torch.is_tensor(x) else x, dtype=np.float32)

    return {
        "xs": f32(torch.cat([x0, x1], dim=-1)),
        "ys": f32(ys[:, None]),
        "Rs": f32(R),
        "ts": f32(t[:, None]),
        **{key: f32(matches[name]) for key, name in SIDE_INFO_NAMES.items()},
        "cx1s": f32([K0[0, 2]]),
        "cy1s": f32([K0[1, 2]]),
        "cx2s": f32([K1[0, 2]]),
        "cy2s": f32([K1[1, 2]]),
        "f1s": f32([[K0[0, 0], K0[1, 1]]]),
        "f2s": f32([[K1[0, 0], K1[1, 1]]]),
    }


def _loader(image_dir: Path, max_size: Optional[int], sizes: Mapping[str, tuple[int, int]]) -> Loader:
    """How dump reads an image for :class:`~kornia_fn.tools.features.FeatureCache`: OpenCV's grayscale (as OANet's
    dumps), the scale to the size the intrinsics belong to (the calibration's where it gives one)."""

    def load(name: str) -> tuple[np.ndarray, tuple[float, float], tuple[int, int]]:
        image, sx, sy = read_image(image_dir / name, max_size)  # names checked by dump()
        if name in sizes:  # the calibration's image size: K belongs to it, whatever the file's size
            width, height = sizes[name]
            return image, (image.shape[1] / width, image.shape[0] / height), (height, width)
        return image, (sx, sy), (round(image.shape[0] / sy), round(image.shape[1] / sx))

    return load


def _iter_pairs(pairs: Sequence[ImagePair], poses: Mapping[str, CameraPose], cache: FeatureCache,
                records: list[dict[str, Any]], skipped: list[dict[str, Any]],
                lightglue: Optional[torch.nn.Module] = None) -> Iterator[dict[str, np.ndarray]]:
    for pair in pairs:
        (image0, _), (image1, _) = cache.get(pair.name0), cache.get(pair.name1)
        cache.release((pair.name0, pair.name1))
        with torch.inference_mode():
            matches = match_features(cache.features, image0.keypoints, image0.descriptors, image1.keypoints,
                                     image1.descriptors, lightglue, image0.hw, image1.hw)
            if "ratio" not in matches:  # ALIKED's mutual (or LightGlue's) matches: OANet's layout holds a ratio and
                # a flag each
                _, matches["ratio"], _ = match_nn_ratio(image0.descriptors[matches["idxs"][:, 0]], image1.descriptors)
                matches["mutual"] = torch.ones_like(matches["ratio"])
        n = int(matches["keypoints0"].shape[0])
        if n < MIN_CORRESPONDENCES:
            skipped.append({"pair": [pair.name0, pair.name1], "reason": f"{n} matches (< {MIN_CORRESPONDENCES})"})
            continue
        cam0, cam1 = poses[pair.name0], poses[pair.name1]
        R, t = ground_truth_motion(cam0.R, cam0.t, cam1.R, cam1.t)
        K0, K1 = scale_intrinsics(cam0.K, *image0.scale), scale_intrinsics(cam1.K, *image1.scale)
        item = make_oanet_pair(matches, K0, K1, R, t)
        record = {"pair": [pair.name0, pair.name1], "angle_deg": round(pair.angle_deg, 2), "matches": n,
                  "inlier_ratio": round(float(inlier_labels(item["ys"]).mean()), 4)}
        if pair.shared_points is not None:
            record["shared_points"] = pair.shared_points
        records.append(record)
        yield item


def dump(
    image_dir: Path,
    poses: Mapping[str, CameraPose],
    pairs: Sequence[ImagePair],
    out: Path,
    features: str = "opencv-sift",
    num_features: int = 2000,
    max_size: Optional[int] = None,
    progress: bool = True,
    sizes: Optional[Mapping[str, tuple[int, int]]] = None,
    overwrite: bool = False,
    matcher: Optional[str] = None,
) -> dict[str, Any]:
    """Extract, match, label and write ``pairs`` to ``out`` in OANet's layout.

    Args:
        image_dir: the folder the image names are relative to.
        poses: cameras by image name.
        pairs: the pairs to write, e.g. from :func:`select_pairs_by_rotation`.
        out: the ``.hdf5`` file to write (atomically: whole or not at all, see :mod:`kornia_fn.atomic`).
        features: one of :data:`kornia_fn.matching.FEATURES`.
        num_features: keypoints per image.
        max_size: downscale images so that their larger side is at most this (intrinsics follow).
        progress: show a progress bar.
        sizes: ``{name: (width, height)}`` the intrinsics were calibrated at (COLMAP's ``WIDTH HEIGHT``); an image
            file of another size (e.g. resized after reconstruction) gets its intrinsics scaled to its size.
            ``None``: the intrinsics belong to the files as they are.
        overwrite: replace an existing file at ``out``.
        matcher: how ALIKED features are matched, one of :data:`kornia_fn.matching.MATCHERS` (``None``:
            ``"mnn"``); ``"lightglue"`` for ``features="aliked"`` only.

    Returns:
        A summary: ``out``, ``pairs_written``, ``pairs_skipped`` (with reasons), per-pair records and the mean
        inlier ratio (share of inliers by :func:`kornia_fn.geometry.inlier_labels`).

    Raises:
        OutputPathError: ``out`` is a folder, or exists and ``overwrite`` is False (before any image is read).
        CalibrationFormatError: an image name leaves ``image_dir`` (absolute, or with ``..``).
        FileNotFoundError: images of ``pairs`` are missing from ``image_dir``.
        InputError: no pair has enough matches to be written; ``out`` is not written.
        MissingWeightsError: ALIKED's or LightGlue's weights are not in the torch hub cache (before any image is
            read).
    """
    check_output_path(out, overwrite)
    names = {name for pair in pairs for name in (pair.name0, pair.name1)}
    missing = sorted(name for name in names if not image_file(image_dir, name, "the pairs to dump").is_file())
    if missing:
        raise FileNotFoundError(
            f"{len(missing)} image(s) of the selected pairs are not in {image_dir}: {missing[:5]}"
            + (" ..." if len(missing) > 5 else "")
        )
    lightglue = load_matcher(features, matcher)
    uses = Counter(name for pair in pairs for name in (pair.name0, pair.name1))
    cache = FeatureCache(_loader(image_dir, max_size, sizes or {}), features, num_features, uses=uses,
                         max_images=FEATURE_CACHE_SIZE)
    records: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    try:
        written = write_oanet_hdf5(out, _iter_pairs(pairs, poses, cache, records, skipped, lightglue),
                                   num_pairs=len(pairs), progress=progress, description=f"dump {out.name}",
                                   overwrite=overwrite)
    except NoPairsError:
        reasons = "; ".join(f"{' / '.join(s['pair'])}: {s['reason']}" for s in skipped[:3])
        raise InputError(
            f"none of the {len(pairs)} pair(s) has enough matches to be written ({reasons}"
            f"{' ...' if len(skipped) > 3 else ''}); {out} is not written (an existing file is left as it was)"
        ) from None
    ratios = [r["inlier_ratio"] for r in records]
    return {
        "out": str(out),
        "features": features,
        "matcher": matcher_name(features, matcher),
        "num_features": num_features,
        "pairs_written": written,
        "pairs_skipped": skipped,
        "mean_inlier_ratio": round(float(np.mean(ratios)), 4) if ratios else None,
        "mean_matches": round(float(np.mean([r["matches"] for r in records])), 1) if records else None,
        "pairs": records,
    }


def colmap_model_pairs(
    model: Path, pairs_by: str = "covisibility", min_shared: int = 100, min_angle: float = 0.0,
    max_angle: float = 180.0,
) -> tuple[dict[str, CameraPose], list[ImagePair], dict[str, tuple[int, int]]]:
    """The cameras, the selected pairs and the calibrated image sizes of a COLMAP model (text or binary).

    Args:
        model: the model folder.
        pairs_by: ``"covisibility"`` (at least ``min_shared`` shared 3D points) or ``"rotation"``.
        min_shared: covisibility: the least number of shared 3D points.
        min_angle: the least relative rotation in degrees.
        max_angle: the largest relative rotation in degrees.

    Returns:
        ``poses`` by image name, the pairs (:func:`select_pairs_by_covisibility` or
        :func:`select_pairs_by_rotation`), and ``sizes`` ``{name: (width, height)}`` for :func:`dump`.

    Raises:
        FileNotFoundError: the folder holds no complete model.
        CalibrationFormatError: the model is malformed.
    """
    cameras_file, images_file = colmap_model_files(model)  # text or binary
    cameras = read_colmap_cameras_any(cameras_file)
    images = read_colmap_images_any(images_file)
    poses = colmap_poses(cameras, images, images_file, cameras_file)
    sizes = image_sizes(cameras, images)
    if pairs_by == "rotation":
        return poses, select_pairs_by_rotation(poses, min_angle, max_angle), sizes
    return poses, select_pairs_by_covisibility(images, poses, min_shared, min_angle, max_angle), sizes


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kornia-fn dump", formatter_class=HelpFormatter,
        description="Calibrated images to an OANet-format HDF5 file (SIFT nearest-neighbour matches with "
                    "ground-truth labels) that `kornia-fn fit` trains on.",
    )
    parser.add_argument("--images", type=Path, required=True, help="folder the image names are relative to")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--middlebury", type=Path, metavar="PAR.txt", help="a Middlebury *_par.txt camera file")
    source.add_argument("--colmap", type=Path, metavar="DIR", help="a COLMAP model folder, text (cameras.txt, images.txt) or binary (.bin)")
    parser.add_argument("--out", type=Path, required=True, help="the .hdf5 file to write")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    parser.add_argument("--pairs-by", choices=("rotation", "covisibility"), default="rotation",
                        help="pair selection: relative rotation angle, or shared 3D points (COLMAP only)")
    parser.add_argument("--min-angle", type=float, default=None,
                        help="least relative rotation in degrees (unset: 5 for rotation, 0 for covisibility)")
    parser.add_argument("--max-angle", type=float, default=None,
                        help="largest relative rotation in degrees (unset: 40 for rotation, 180 for covisibility)")
    parser.add_argument("--min-shared", type=int, default=100, help="covisibility: least shared 3D points")
    add_feature_arguments(parser)
    parser.add_argument("--max-pairs", type=positive_int, default=None,
                        help="write at most this many pairs (random subset)")
    parser.add_argument("--max-size", type=positive_int, default=None,
                        help="downscale images so that the larger side is at most this many pixels")
    parser.add_argument("--seed", type=int, default=0, help="seed of the --max-pairs subset")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn dump``; returns 0, or 1 when no pair matches the selection; exits with a message on bad input.

    ``--out`` and the angles are checked first (a folder, an existing file without ``--overwrite``, an angle outside
    [0, 180] or NaN, ``--min-angle`` above ``--max-angle``: usage errors before any image is read); a missing or
    malformed calibration (a camera that is not one included), missing images, or a run where no pair has enough
    matches exits with one line and writes nothing.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    check_feature_arguments(parser, args)
    calibration = args.middlebury if args.middlebury is not None else args.colmap
    read = ([] if calibration is None else sorted(p for p in Path(calibration).iterdir() if p.is_file())
            if Path(calibration).is_dir() else [calibration])
    if args.images.is_dir():
        read += [path for path in args.images.iterdir() if path.is_file()]
    try:
        check_output_path(args.out, args.overwrite, inputs=read)  # never over the calibration or an image
    except OutputPathError as error:
        parser.error(f"--out: {error}")
    if not args.images.is_dir():
        parser.error(f"--images: no folder {args.images}")
    for flag, value in (("--min-angle", args.min_angle), ("--max-angle", args.max_angle)):
        if value is not None and not 0.0 <= value <= 180.0:  # NaN fails too
            parser.error(f"{flag}: an angle in degrees between 0 and 180, got {value}")
    min_angle, max_angle = _angles(args)
    if min_angle > max_angle:
        unset = "--max-angle" if args.max_angle is None else "--min-angle" if args.min_angle is None else None
        default = f" ({unset} defaults to {max_angle if unset == '--max-angle' else min_angle} with --pairs-by " \
                  f"{args.pairs_by})" if unset else ""
        parser.error(f"--min-angle {min_angle} is above --max-angle {max_angle}{default}: no pair could be selected")
    try:
        return _dump_command(args, parser)
    except (InputError, FileNotFoundError) as error:  # a missing or malformed calibration, missing images, ...
        raise SystemExit(f"kornia-fn dump: {error}") from None


def _angles(args: argparse.Namespace) -> tuple[float, float]:
    """``--min-angle`` and ``--max-angle``, each defaulting by ``--pairs-by``: rotation 5 / 40, covisibility 0 / 180."""
    by_rotation = args.pairs_by == "rotation"
    min_angle = args.min_angle if args.min_angle is not None else (5.0 if by_rotation else 0.0)
    max_angle = args.max_angle if args.max_angle is not None else (40.0 if by_rotation else 180.0)
    return min_angle, max_angle


def _dump_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    by_rotation = args.pairs_by == "rotation"
    min_angle, max_angle = _angles(args)
    sizes = None
    if args.middlebury is not None:
        if not by_rotation:
            parser.error("--pairs-by covisibility needs a COLMAP model (--colmap): a par file has no 3D points")
        if Path(args.middlebury).suffix.lower() == ".json":
            parser.error(f"--middlebury {args.middlebury} is a JSON calibration, which describes two images "
                         "(kornia-fn match IMG0 IMG1 --calib FILE.json); dump takes a Middlebury *_par.txt file or "
                         "a COLMAP model folder (--colmap)")
        poses = read_middlebury_par(args.middlebury)
        pairs = select_pairs_by_rotation(poses, min_angle, max_angle)
    else:
        poses, pairs, sizes = colmap_model_pairs(args.colmap, args.pairs_by, args.min_shared, min_angle, max_angle)
    selected = len(pairs)
    if args.max_pairs is not None and len(pairs) > args.max_pairs:
        keep = np.sort(np.random.default_rng(args.seed).choice(len(pairs), args.max_pairs, replace=False))
        pairs = [pairs[i] for i in keep]
    if not pairs:
        print(f"kornia-fn dump: no pair matches the selection ({args.pairs_by}, angles [{min_angle}, {max_angle}]"
              + (f", >= {args.min_shared} shared points" if not by_rotation else "") + ")", file=sys.stderr)
        return 1
    print(f"kornia-fn dump: {len(pairs)} of {selected} selected pairs, {args.features} x {args.num_features}",
          file=sys.stderr)
    summary = dump(args.images, poses, pairs, args.out, args.features, args.num_features, args.max_size,
                   progress=not args.no_progress, sizes=sizes, overwrite=args.overwrite, matcher=args.matcher)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
