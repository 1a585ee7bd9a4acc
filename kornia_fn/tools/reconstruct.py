"""``kornia-fn reconstruct --images DIR (--pairs LIST | --exhaustive) --out DIR``: photos to a COLMAP model.

1. The images, the pairs and the cameras: ``--calib`` (a Middlebury ``*_par.txt`` file or a COLMAP model, text or
   binary) gives the true intrinsics, held fixed in bundle adjustment; without it each image's EXIF focal length,
   else approximate intrinsics (:func:`kornia_fn.matching.approximate_intrinsics`), refined by the mapper.
2. SIFT per image (:mod:`kornia_fn.tools.features`' settings, ``--features``, ``--num-features``, ``--max-size``).
3. ``--verifier fn`` (default): every pair's putative matches through FNFilter, ``--batch-size`` pairs per pass,
   and the decision of :mod:`kornia_fn.sfm.verification` (``--score``, ``--min-score``); the verified pairs go into
   the database as two-view geometries (CALIBRATED: E, F, ``cam2_from_cam1``; the inlier matches).
   ``--verifier colmap``: the same features and matches, verified by COLMAP's own geometric verification
   (:func:`pycolmap.verify_matches`): the baseline with one flag.
4. The database ``OUT/database.db`` (:class:`kornia_fn.sfm.database.ColmapDatabase`; an existing one is refused
   unless ``--overwrite``), then ``--mapper incremental`` (:func:`pycolmap.incremental_mapping`) or ``global``.
5. The largest model as a binary COLMAP model in ``OUT/sparse``, ``OUT/summary.json``, and the summary on stdout:
   registered images, points, mean track length, mean reprojection error, seconds per stage.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import torch

from kornia_fn.errors import InputError
from kornia_fn.tools import HelpFormatter, positive_int

__all__ = ["ReconstructError", "load_images", "main", "read_calibration", "run"]

VERIFIERS = ("fn", "colmap")


class ReconstructError(SystemExit):
    """A user error of ``kornia-fn reconstruct`` (a missing folder, an existing database, ...): exits with it."""

    def __init__(self, message: str) -> None:
        super().__init__(f"kornia-fn reconstruct: {message}")


def _parser() -> argparse.ArgumentParser:
    from kornia_fn.sfm.mapping import MAPPERS
    from kornia_fn.sfm.verification import DEFAULT_MIN_SCORE, DEFAULT_SCORE, VERIFICATION_SCORES
    from kornia_fn.tools.features import add_feature_arguments

    parser = argparse.ArgumentParser(prog="kornia-fn reconstruct", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--images", type=Path, required=True, metavar="DIR", help="the image folder")
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--pairs", type=Path, metavar="PAIRS.txt", help="a pair list, 'name0 name1' per line")
    which.add_argument("--exhaustive", action="store_true", help="every pair of the folder's images")
    parser.add_argument("--calib", type=Path, help="true intrinsics: a Middlebury *_par.txt or a COLMAP model folder")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="the output folder: database.db, sparse/ (binary model), summary.json")
    parser.add_argument("--verifier", choices=VERIFIERS, default="fn",
                        help="fn: FNFilter + the verification decision; colmap: COLMAP's own geometric "
                             "verification on the same matches")
    parser.add_argument("--mapper", choices=MAPPERS, default="incremental", help="COLMAP's mapper")
    parser.add_argument("--pretrained", default="auto",
                        help="FNFilter's weights: 'auto' (the 'sift' weights on SIFT's matches), 'any', 'sift' or a "
                             "checkpoint")
    add_feature_arguments(parser)
    parser.add_argument("--max-size", type=positive_int, default=None, help="downscale images to this larger side")
    parser.add_argument("--batch-size", type=positive_int, default=8, help="pairs per FNFilter pass")
    parser.add_argument("--score", choices=tuple(VERIFICATION_SCORES), default=DEFAULT_SCORE,
                        help="the verification score")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE,
                        help="a pair is verified at this score or more")
    parser.add_argument("--num-threads", type=int, default=-1, help="COLMAP's threads (-1: all cores)")
    parser.add_argument("--seed", type=int, default=0, help="COLMAP's random seed")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing OUT/database.db and model")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def read_calibration(path: Path, names: Sequence[str]) -> dict[str, Any]:
    """The camera of each image of ``names`` from a Middlebury ``*_par.txt`` file or a COLMAP model folder.

    Images are found by name, else by file name (a COLMAP model may list ``images/a.jpg``).

    Raises:
        ReconstructError: the file is missing, malformed, or lists no camera for an image.
    """
    from kornia_fn.io import read_colmap_model, read_middlebury_par

    if not path.exists():
        raise ReconstructError(f"--calib: no file or folder {path}")
    try:
        cameras = read_colmap_model(path) if path.is_dir() else read_middlebury_par(path)
    except (ValueError, FileNotFoundError) as error:
        raise ReconstructError(f"--calib {path}: {error}") from None
    by_file = {Path(name).name: camera for name, camera in cameras.items()}
    missing = [name for name in names if name not in cameras and Path(name).name not in by_file]
    if missing:
        raise ReconstructError(f"--calib {path} lists no camera for {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    return {name: cameras.get(name, by_file.get(Path(name).name)) for name in names}


def load_images(folder: Path, names: Sequence[str], cameras: Optional[Mapping[str, Any]], features: str,
                num_features: int, max_size: Optional[int], bar: bool = False) -> tuple[dict, dict[str, str]]:
    """SIFT and intrinsics of every image: ``{name: ImageEntry}`` and where each ``K`` comes from.

    ``K`` is the calibration's (``cameras``), else the EXIF focal length's, else approximate; scaled to the
    resolution the keypoints are found at.

    Raises:
        ReconstructError: an image OpenCV cannot read.
    """
    from kornia_fn.io import exif_intrinsics, read_image, scale_intrinsics
    from kornia_fn.progress import progress
    from kornia_fn.matching import approximate_intrinsics
    from kornia_fn.sfm.pairs import ImageEntry
    from kornia_fn.tools.features import image_features

    images, sources = {}, {}
    for name in progress(names, len(names), "features", enabled=bar, unit="image"):
        try:
            gray, sx, sy = read_image(folder / name, max_size)
        except FileNotFoundError as error:
            raise ReconstructError(str(error)) from None
        height, width = gray.shape[:2]
        full = (round(height / sy), round(width / sx))
        if cameras is not None:
            K, sources[name] = cameras[name].K, "calib"
        else:
            K = exif_intrinsics(folder / name, full[1], full[0])
            sources[name] = "exif" if K is not None else "approximate"
            K = K if K is not None else approximate_intrinsics(*full, dtype=torch.float64)
        keypoints, descriptors = image_features(gray, features, num_features)
        images[name] = ImageEntry(keypoints, descriptors, scale_intrinsics(K.to(torch.float64), sx, sy),
                                  (height, width))
    return images, sources


def _pairs(args: argparse.Namespace, names: Sequence[str]) -> list[tuple[str, str]]:
    from kornia_fn.collection import exhaustive_pairs, read_pairs

    try:
        return exhaustive_pairs(names) if args.exhaustive else read_pairs(args.pairs, args.images)
    except (InputError, FileNotFoundError) as error:
        raise ReconstructError(str(error)) from None


def _check_usage(args: argparse.Namespace) -> list[str]:
    from kornia_fn.collection import list_images

    if not args.images.is_dir():
        raise ReconstructError(f"--images: no folder {args.images}")
    names = list_images(args.images)
    if len(names) < 2:
        raise ReconstructError(f"--images {args.images}: {len(names)} image(s); a reconstruction needs at least two")
    if args.out.exists() and not args.out.is_dir():
        raise ReconstructError(f"--out {args.out} is a file; give a folder")
    if (args.out / "database.db").exists() and not args.overwrite:
        raise ReconstructError(f"{args.out / 'database.db'} exists; pass --overwrite to replace it (and the model)")
    if args.min_score < 0:
        raise ReconstructError(f"--min-score must be >= 0, got {args.min_score}")
    return names


def _write_pairs_file(path: Path, pairs: Sequence[tuple[str, str]]) -> None:
    path.write_text("".join(f"{a} {b}\n" for a, b in pairs))


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The whole reconstruction of parsed arguments; returns the summary (also written to ``OUT/summary.json``)."""
    from kornia_fn.progress import progress
    from kornia_fn.sfm.database import ColmapDatabase, import_pycolmap
    from kornia_fn.sfm.mapping import model_summary, run_mapper
    from kornia_fn.sfm.pairs import filter_pairs
    from kornia_fn.sfm.verification import VerificationConfig
    from kornia_fn.tools.common import load_filter

    names = _check_usage(args)
    try:
        import_pycolmap()
    except ImportError as error:
        raise ReconstructError(str(error)) from None
    pairs = _pairs(args, names)
    used = sorted({name for pair in pairs for name in pair})
    cameras = read_calibration(args.calib, used) if args.calib is not None else None
    config = VerificationConfig(score=args.score, min_score=args.min_score)
    bar = not args.no_progress
    seconds: dict[str, float] = {}

    begin = time.perf_counter()
    images, sources = load_images(args.images, used, cameras, args.features, args.num_features, args.max_size, bar)
    seconds["features"] = time.perf_counter() - begin
    if "approximate" in sources.values():
        print(f"kornia-fn reconstruct: warning: no --calib and no EXIF focal length for "
              f"{sum(s == 'approximate' for s in sources.values())} image(s): approximate intrinsics, refined by "
              "the mapper", file=sys.stderr)

    args.out.mkdir(parents=True, exist_ok=True)
    database = args.out / "database.db"
    verified = 0
    begin = time.perf_counter()
    with ColmapDatabase(database, overwrite=args.overwrite) as db:
        ids = {name: db.add_image(name, images[name].K, images[name].size, images[name].keypoints) for name in used}
        if args.verifier == "fn":
            fn, _ = load_filter(args.pretrained)
            for result in progress(filter_pairs(fn, images, pairs, config, args.batch_size), len(pairs),
                                   "FNFilter", enabled=bar):
                db.add_pair(ids[result.name0], ids[result.name1], result)
                verified += result.verified
        else:
            from kornia_fn.matching import matches_from_features

            for name0, name1 in progress(pairs, len(pairs), "matching", enabled=bar):
                a, b = images[name0], images[name1]
                idxs = matches_from_features(a.keypoints, a.descriptors, b.keypoints, b.descriptors)["idxs"]
                db.add_matches(ids[name0], ids[name1], idxs)
    if args.verifier == "colmap":
        pycolmap = import_pycolmap()
        pairs_file = args.out / "pairs.txt"
        _write_pairs_file(pairs_file, pairs)
        pycolmap.verify_matches(str(database), str(pairs_file), pycolmap.TwoViewGeometryOptions())
        verified = ColmapDatabase.counts(database)["verified_pairs"]
    seconds["matching_and_verification"] = time.perf_counter() - begin

    begin = time.perf_counter()
    model = run_mapper(database, args.images, args.out / "sparse", args.mapper, fixed_intrinsics=cameras is not None,
                       num_threads=args.num_threads, seed=args.seed)
    seconds["mapping"] = time.perf_counter() - begin
    seconds["total"] = sum(seconds.values())
    summary = {"verifier": args.verifier, "mapper": args.mapper, "pairs": len(pairs), "verified_pairs": verified,
               **model_summary(model, len(used)), "model": str(args.out / "sparse") if model is not None else None,
               "seconds": {k: round(v, 2) for k, v in seconds.items()}}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def format_summary(summary: Mapping[str, Any]) -> str:
    """The summary table of a run.

    Example:
        >>> print(format_summary({"verifier": "fn", "mapper": "incremental", "pairs": 3, "verified_pairs": 2,
        ...                       "registered": 3, "images": 3, "points": 100, "mean_track_length": 2.5,
        ...                       "mean_reprojection_error_px": 0.5, "model": "out/sparse",
        ...                       "seconds": {"features": 1.0, "total": 2.0}}))
        verifier fn, incremental mapper: 2 of 3 pairs verified
        registered images      3 of 3
        points                 100
        mean track length      2.50
        mean reprojection err  0.50 px
        model                  out/sparse
        seconds                features 1.0, total 2.0
    """
    error = summary["mean_reprojection_error_px"]
    lines = [
        f"verifier {summary['verifier']}, {summary['mapper']} mapper: {summary['verified_pairs']} of "
        f"{summary['pairs']} pairs verified",
        f"registered images      {summary['registered']} of {summary['images']}",
        f"points                 {summary['points']}",
        f"mean track length      {summary['mean_track_length']:.2f}",
        f"mean reprojection err  {'-' if error is None else f'{error:.2f} px'}",
        f"model                  {summary['model'] or 'none (the mapper made no model)'}",
        "seconds                " + ", ".join(f"{k} {v:.1f}" for k, v in summary["seconds"].items()),
    ]
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``kornia-fn reconstruct``; returns 0, or 1 when the mapper made no model."""
    args = _parser().parse_args(argv)
    summary = run(args)
    print(format_summary(summary))
    return 0 if summary["registered"] else 1
