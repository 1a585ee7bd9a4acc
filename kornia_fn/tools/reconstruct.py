"""``kornia-fn reconstruct --images DIR (--pairs LIST | --exhaustive) --out DIR``: photos to a COLMAP model.

1. The images, the pairs and the cameras: ``--calib`` (a Middlebury ``*_par.txt`` file or a COLMAP model, text or
   binary) gives the true intrinsics, held fixed in bundle adjustment; without it each image's EXIF focal length,
   else approximate intrinsics (:func:`kornia_fn.matching.approximate_intrinsics`), refined by the mapper.
2. SIFT, or ALIKED (``--features aliked``), per image (:mod:`kornia_fn.tools.features`' settings, ``--features``,
   ``--num-features``, ``--max-size``), the images read as ``kornia-fn match`` reads them: downscaled to
   ``--max-size 1600`` px unless given (``none``: full size, with match's warning); ALIKED's matched by mutual
   nearest neighbours, or by Kornia's LightGlue with ``--matcher lightglue``. A fresh ``--exhaustive`` run begins
   OpenCV's SIFT in a thread while torch is being imported (:mod:`kornia_fn.tools.early_features`; the same
   keypoints).
3. ``--verifier fn`` (default): every pair's putative matches through FNFilter, ``--batch-size`` pairs per pass,
   the batches in ``--workers`` processes (default: every core), a screening search first that rejects the clear
   pairs and, with ``--calib``, accepts the clearest (``--no-early-decision``: none), its PoseLib step capped at
   ``--max-iterations`` (COLMAP's own 10,000: unrelated views run to the cap), and the decision of
   :mod:`kornia_fn.sfm.verification` (``--score``, ``--min-score``); the verified pairs go into the database as
   two-view geometries (CALIBRATED: E, F, ``cam2_from_cam1``; the inlier matches).
   ``--verifier colmap``: the same features and matches, verified by COLMAP's own geometric verification
   (:func:`pycolmap.verify_matches`): the baseline with one flag.
4. The database ``OUT/database.db`` (:class:`kornia_fn.sfm.database.ColmapDatabase`), the one ``kornia-fn match
   --database`` writes of the same images and settings (cameras, keypoints and ``F`` in the image files' pixels),
   one SQLite transaction per pair, then ``--mapper incremental`` (:func:`pycolmap.incremental_mapping`) or ``global``.
5. The largest model as a binary COLMAP model in ``OUT/sparse``, ``OUT/summary.json``, and the summary on stdout:
   registered images, points, mean track length, mean reprojection error, seconds per stage.
6. ``OUT/cameras.png`` (:func:`kornia_fn.sfm.pictures.draw_cameras`): the registered cameras from above (centres,
   viewing directions, names) over the sparse points; with ``--gt`` (true poses, the formats of ``--calib``) against
   the true cameras of the run's images after the similarity alignment of
   :func:`kornia_fn.sfm.evaluation.evaluate_reconstruction`, whose median errors the legend gives.

COLMAP's own log (every step of its verification and mapper, on stderr) is shown with ``--verbose`` only; its
errors always.

**Resume.** ``OUT/reconstruct.json`` holds the settings that decide the database (verifier, features, matcher,
number of features, image size, calibration, weights, score, threshold, PoseLib's iteration cap) and
``OUT/features.pt`` every image's features. A rerun with the same ``--out`` skips what is done: the features of the
images it holds, the pairs whose matches are in the database (a pair's geometry is written before its matches, in
one transaction, so a stopped or killed run resumes at its first unwritten pair), and the mapper when the model
exists for the same images and nothing was added (another ``--mapper``, ``--seed`` or set of images maps again, and
the mapper maps only this run's images: one removed from the folder stays in the database, warned of, but not in the
model; a model whose files differ from the SHA-256 stored with it, damaged, is made again without being read; the
mapper works in ``OUT/.sparse.new``, and an earlier model is replaced only by a model made: a run that makes none, or
is stopped while mapping, leaves it, and its picture, as they were, and says so). Other
settings than the stored ones are refused, naming them, and so is an image file changed since (``features.pt`` holds
each file's SHA-256); ``--overwrite`` starts afresh. An ``OUT`` that holds any of :data:`OUTPUTS` but no
``reconstruct.json`` (another tool's files, a COLMAP model of one's own) is refused, never written over, unless
``--overwrite``. While a run works on ``OUT`` it holds a lock on ``OUT/.reconstruct.lock``: a second run on the same
``OUT`` is refused.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Optional

from kornia_fn.errors import InputError
from kornia_fn.tools import HelpFormatter, parse_int, positive_int
from kornia_fn.tools import reconstruct_folder as run_folder
from kornia_fn.tools.reconstruct_folder import (FEATURES_FILE, LOCK_FILE, OUTPUTS, PICTURE_FILE, STATE_FILE,
                                                ReconstructError)

if TYPE_CHECKING:  # torch is imported once the images are being read (kornia_fn.tools.early_features)
    import torch

    from kornia_fn.tools.early_features import EarlyFeatures

__all__ = ["FEATURES_FILE", "LOCK_FILE", "OUTPUTS", "PICTURE_FILE", "STATE_FILE", "ReconstructError",
           "load_images", "main", "parse_arguments", "read_calibration", "read_truth", "run", "settings_of",
           "write_picture"]

VERIFIERS = ("fn", "colmap")

#: COLMAP's random seed is a C ``int``; -1 (COLMAP's "seed from the clock") is refused: a rerun could not tell
#: whether its model is up to date.
MAX_SEED = 2**31 - 1
#: What the database's cameras and keypoints are in (a setting: an ``OUT`` of an earlier version, whose database
#: held them at the resolution SIFT ran at, is not mixed with this one's).
DATABASE_PIXELS = "image files"
#: An image with fewer keypoints than this is warned of: it can hardly be registered.
FEW_KEYPOINTS = 50

def _from_match_error(error: SystemExit) -> ReconstructError:
    """A :class:`~kornia_fn.tools.common.MatchError` of the shared helpers as this command's error."""
    message = str(error.code)
    return ReconstructError(message[len("kornia-fn match: "):] if message.startswith("kornia-fn match: ") else message)


def _warn(message: str) -> None:
    print(f"kornia-fn reconstruct: warning: {message}", file=sys.stderr)


def _say(message: str) -> None:
    print(f"kornia-fn reconstruct: {message}", file=sys.stderr)


def num_threads_argument(text: str) -> int:
    """``--num-threads``: -1 (all cores) or a count of at least 1.

    Example:
        >>> num_threads_argument("-1"), num_threads_argument("4")
        (-1, 4)
    """
    value = parse_int(text, "-1 (all cores) or a count >= 1")
    if value != -1 and not 1 <= value <= 4096:
        raise argparse.ArgumentTypeError(f"must be -1 (all cores) or a count from 1 to 4096, got {value}")
    return value


def seed_argument(text: str) -> int:
    """``--seed``: COLMAP's random seed, 0 to :data:`MAX_SEED` (a C ``int``; -1, COLMAP's seed from the clock,
    is refused: the model would not be repeatable and a rerun could not tell it is up to date).

    Example:
        >>> seed_argument("7")
        7
    """
    value = parse_int(text, f"an integer from 0 to {MAX_SEED}")
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be from 0 to {MAX_SEED} (COLMAP's seed is a C int; -1, a seed from "
                                         f"the clock, is not taken: runs would not be repeatable), got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    from kornia_fn.sfm.mapping import MAPPERS
    from kornia_fn.sfm.verification import DEFAULT_MIN_SCORE, DEFAULT_SCORE, VERIFICATION_SCORES
    from kornia_fn.tools.common import (DEFAULT_MAX_SIZE, SFM_MAX_ITERATIONS, add_max_iterations_argument,
                                        add_pretrained_argument, max_size_argument)
    from kornia_fn.tools.features import add_feature_arguments

    parser = argparse.ArgumentParser(prog="kornia-fn reconstruct", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--images", type=Path, required=True, metavar="DIR", help="the image folder")
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--pairs", type=Path, metavar="PAIRS.txt", help="a pair list, 'name0 name1' per line")
    which.add_argument("--exhaustive", action="store_true", help="every pair of the folder's images")
    parser.add_argument("--calib", type=Path, help="true intrinsics: a Middlebury *_par.txt or a COLMAP model folder")
    parser.add_argument("--gt", type=Path, help="true poses (a Middlebury *_par.txt or a COLMAP model folder): "
                        f"{PICTURE_FILE} shows the registered cameras against them")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help=f"the output folder: database.db, sparse/ (binary model), summary.json, {PICTURE_FILE}")
    parser.add_argument("--verifier", choices=VERIFIERS, default="fn",
                        help="fn: FNFilter + the verification decision; colmap: COLMAP's own geometric "
                             "verification on the same matches")
    parser.add_argument("--mapper", choices=MAPPERS, default="incremental", help="COLMAP's mapper")
    parser.add_argument("--shared-cameras", action="store_true",
                        help="without --calib: images of the same size and EXIF focal length (or guess) share one "
                             "camera, refined once, principal point included (COLMAP's single_camera, for the photos "
                             "or video frames of one device); default: a camera per image, as COLMAP's")
    add_pretrained_argument(parser)
    add_max_iterations_argument(parser, SFM_MAX_ITERATIONS)
    parser.add_argument("--no-early-decision", action="store_true",
                        help="search every pair in full: no screening search first (by default a pair whose "
                             "distinctive matches (Lowe's ratio test and the mutual check) hold fewer than the 10 "
                             "distinctive inliers a verified pair needs within 2 px of one geometry (100 "
                             "iterations) is rejected before the network, and one that scores "
                             "under half its verification threshold after 300 iterations on its 100 best-weighted "
                             "network inliers, after the network's first stage or its last, is rejected there, "
                             "and, with --calib, one scoring twice its threshold after the last keeps that model, "
                             "refined; "
                             "docs/sfm.md, 'Deciding early')")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, metavar="N",
                        help="processes for the pair stage (default: every core): each matches its batches, runs "
                             "FNFilter on them with its share of torch's threads and its own PoseLib step; the "
                             "database is the one of one process; also the threads OpenCV's SIFT runs the images in "
                             "(the same keypoints as one at a time)")
    add_feature_arguments(parser)
    parser.add_argument("--max-size", type=max_size_argument, default=DEFAULT_MAX_SIZE,
                        help="downscale images to this larger side (px), as kornia-fn match; 'none': full size "
                             "(time and memory grow with the pixels)")
    parser.add_argument("--batch-size", type=positive_int, default=8, help="pairs per FNFilter pass")
    parser.add_argument("--score", choices=tuple(VERIFICATION_SCORES), default=DEFAULT_SCORE,
                        help="the verification score")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE,
                        help="a pair is verified at this score or more, for 2000 matches; a pair of N fewer needs "
                             "min_score * sqrt(N / 2000) (inlier_weight, inliers)")
    parser.add_argument("--num-threads", type=num_threads_argument, default=-1,
                        help="COLMAP's threads (-1: all cores, or 1 or more)")
    parser.add_argument("--seed", type=seed_argument, default=0, help=f"COLMAP's random seed, 0 to {MAX_SEED}")
    parser.add_argument("--overwrite", action="store_true",
                        help="start afresh: replace what OUT holds (database, features, model); without it a rerun "
                             "resumes, skipping what is done")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--verbose", action="store_true",
                        help="COLMAP's own log on stderr (every step of its verification and mapper); without it "
                             "only COLMAP's errors")
    return parser


def parse_arguments(argv: Sequence[str]) -> argparse.Namespace:
    """``kornia-fn reconstruct``'s command line as the arguments :func:`run` takes (another tool's runs of it)."""
    from kornia_fn.tools.features import check_feature_arguments

    parser = _parser()
    args = parser.parse_args(argv)
    check_feature_arguments(parser, args)
    return args


def read_calibration(path: Path, names: Sequence[str]) -> dict[str, Any]:
    """The camera of each image of ``names`` from a Middlebury ``*_par.txt`` file or a COLMAP model folder.

    Images are found by name, else by file name (a COLMAP model may list ``images/a.jpg``).

    Raises:
        ReconstructError: the file is missing, malformed, or lists no camera for an image.
    """
    from kornia_fn.tools.common import MatchError, read_cameras

    try:
        cameras = read_cameras(path, "--calib")
    except MatchError as error:
        converted = _from_match_error(error)
        message = str(converted.code)[len("kornia-fn reconstruct: "):]
        raise (converted if message.startswith("--calib") else ReconstructError(f"--calib {path}: {message}")) \
            from None
    by_file = {Path(name).name: camera for name, camera in cameras.items()}
    missing = [name for name in names if name not in cameras and Path(name).name not in by_file]
    if missing:
        raise ReconstructError(f"--calib {path} lists no camera for {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    return {name: cameras.get(name, by_file.get(Path(name).name)) for name in names}


def read_truth(path: Path, names: Sequence[str]) -> dict[str, Any]:
    """``--gt``: the true cameras of the images of ``names`` (matched by name, file name or stem), by the truth's
    names.

    Raises:
        ReconstructError: the file is missing or malformed, or names fewer than 3 of the images (the comparison
            aligns the centres by a similarity).
    """
    from kornia_fn.sfm.evaluation import by_truth_name
    from kornia_fn.tools.common import MatchError, read_cameras

    try:
        cameras = read_cameras(path, "--gt")
    except MatchError as error:
        raise _from_match_error(error) from None
    found = by_truth_name({name: name for name in names}, cameras)
    if len(found) < 3:
        raise ReconstructError(f"--gt {path} names {len(found)} of the {len(names)} images (by name, file name or "
                               "stem); comparing the cameras needs 3 or more")
    return {name: cameras[name] for name in found}


def load_images(folder: Path, names: Sequence[str], cameras: Optional[Mapping[str, Any]], features: str,
                num_features: int, max_size: Optional[int], bar: bool = False,
                threads: int = 1, calibration: Optional[Path] = None,
                early: Optional[EarlyFeatures] = None) -> tuple[dict, dict[str, str], dict]:
    """SIFT and intrinsics of every image: ``{name: ImageEntry}`` (at the resolution SIFT ran at), where each ``K``
    comes from, and each image's scale ``(sx, sy)``, loaded over file size.

    The images are read as ``kornia-fn match`` reads them (:func:`kornia_fn.tools.match_collection.image_loader`:
    the colour image downscaled to ``max_size``, then OpenCV's BGR to gray), so that both find the same keypoints.
    ``K`` is the calibration's (``cameras``), else the EXIF focal length's, else approximate; scaled to the
    resolution the keypoints are found at. With ``threads > 1`` OpenCV's SIFT reads and describes that many images
    at once (OpenCV releases Python's lock; the same keypoints as one at a time); torch's features (Kornia's SIFT,
    ALIKED) run one image at a time on torch's own threads. ``early``: the images OpenCV's SIFT read and described
    while torch was imported (:mod:`kornia_fn.tools.early_features`), the same keypoints; it is closed here.

    Raises:
        ReconstructError: an image OpenCV cannot read, or one under 16 pixels a side (also after ``max_size``).
    """
    import torch

    from kornia_fn.io import exif_intrinsics, scale_intrinsics
    from kornia_fn.matching import approximate_intrinsics
    from kornia_fn.progress import progress
    from kornia_fn.sfm.pairs import ImageEntry
    from kornia_fn.tools.common import MatchError, check_image_sides, full_size, in_file_pixels
    from kornia_fn.tools.features import image_features, image_threads, load_detector
    from kornia_fn.tools.match_collection import image_loader

    load = image_loader(folder, max_size)
    try:
        detector = load_detector(features, num_features)
    except InputError as error:  # ALIKED's weights missing
        raise ReconstructError(str(error)) from None

    def described(name: str) -> tuple[torch.Tensor, torch.Tensor, tuple[float, float], tuple[int, int],
                                       tuple[int, int]]:
        done = early.take(folder, name, max_size, num_features) if early is not None and features == "opencv-sift" \
            else None
        try:
            if done is not None:
                check_image_sides(folder / name, done.size, *done.scale, max_size)
                return (torch.from_numpy(done.keypoints), torch.from_numpy(done.descriptors), done.scale,
                        full_size(done.size, *done.scale), done.size)
            gray, scale, full = load(name)
        except MatchError as error:
            raise _from_match_error(error) from None
        keypoints, descriptors = image_features(gray, features, num_features, detector=detector)
        return keypoints, descriptors, scale, full, gray.shape[:2]

    if early is not None:
        early.release()  # the images not begun go to this stage's own threads
    images, sources, scales = {}, {}, {}
    with image_threads(threads, features) as pool:
        for name, (keypoints, descriptors, (sx, sy), full, size) in progress(
                zip(names, pool.map(described, names)), len(names), "features", enabled=bar, unit="image"):
            if cameras is not None:  # in the file's pixels (a COLMAP model states the size it belongs to)
                K, sources[name] = in_file_pixels(cameras[name].K, calibration, name, full), "calib"
            else:
                K = exif_intrinsics(folder / name, full[1], full[0])
                sources[name] = "exif" if K is not None else "approximate"
                K = K if K is not None else approximate_intrinsics(*full, dtype=torch.float64)
            images[name] = ImageEntry(keypoints, descriptors, scale_intrinsics(K.to(torch.float64), sx, sy), size)
            scales[name] = (sx, sy)
    if early is not None:
        early.close()
    return images, sources, scales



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
    if args.out.exists() and os.path.samefile(args.out, args.images):
        raise ReconstructError(f"--out {args.out} is the --images folder: the next run would read its pictures "
                               "(cameras.png) as photos; give another folder, e.g. a subfolder of it")
    run_folder.check_out_can_be_made(args.out)
    if not (math.isfinite(args.min_score) and args.min_score >= 0):  # NaN would verify nothing, silently
        raise ReconstructError(f"--min-score must be a finite number >= 0, got {args.min_score}")
    if not args.overwrite and args.out.is_dir():
        run_folder.refuse_foreign_outputs(args.out)
    if args.verifier == "colmap":
        _warn_unused_flags(args)
    from kornia_fn.tools.common import warn_max_size

    warn_max_size(args.max_size, "reconstruct")
    return names


def _warn_unused_flags(args: argparse.Namespace) -> None:
    """``--verifier colmap`` with flags of FNFilter's verification given (other than their defaults): no-ops."""
    from kornia_fn.sfm.verification import DEFAULT_MIN_SCORE, DEFAULT_SCORE
    from kornia_fn.tools.common import AUTO_WEIGHTS, SFM_MAX_ITERATIONS

    defaults = {"min_score": DEFAULT_MIN_SCORE, "score": DEFAULT_SCORE, "max_iterations": SFM_MAX_ITERATIONS,
                "pretrained": AUTO_WEIGHTS, "batch_size": 8, "no_early_decision": False}
    given = ["--" + key.replace("_", "-") for key, default in defaults.items() if getattr(args, key) != default]
    if given:
        _warn(f"--verifier colmap: {', '.join(given)} {'applies' if len(given) == 1 else 'apply'} to --verifier fn "
              f"only (FNFilter's verification) and {'is' if len(given) == 1 else 'are'} not used")


def _write_pairs_file(path: Path, pairs: Sequence[tuple[str, str]]) -> None:
    path.write_text("".join(f"{a} {b}\n" for a, b in pairs))


def _screen_iterations(args: argparse.Namespace) -> int:
    """The screening search's iterations: on unless ``--no-early-decision``."""
    from kornia_fn.tools.common import SFM_SCREEN_ITERATIONS

    return 0 if args.no_early_decision else SFM_SCREEN_ITERATIONS


def _screen_accept(args: argparse.Namespace) -> float:
    """The screening's acceptance: with the screening and ``--calib`` (which names every image's camera)."""
    from kornia_fn.tools.common import screen_accept

    return screen_accept(_screen_iterations(args), args.calib is not None)


def settings_of(args: argparse.Namespace, weights: Optional[str]) -> dict[str, Any]:
    """What decides the database of a run (stored in ``OUT/reconstruct.json``, compared on a rerun).

    Args:
        args: the parsed arguments.
        weights: :func:`~kornia_fn.tools.common.load_filter`'s label of FNFilter's weights (``None`` for
            ``--verifier colmap``).
    """
    from kornia_fn.sfm.verification import REFERENCE_MATCHES, VerificationConfig
    from kornia_fn.tools.common import (SFM_DISTINCT_ITERATIONS, calibration_sha256, distinct_support_setting,
                                        weights_sha256)
    from kornia_fn.tools.features import matcher_setting

    fn = args.verifier == "fn"
    # "matcher": None (the features' own) as in the files written before --matcher
    return {"verifier": args.verifier, "features": args.features, "matcher": matcher_setting(args.matcher),
            "shared_cameras": True if args.shared_cameras else None,  # None: as the files written before the flag
            "num_features": args.num_features,
            "max_size": args.max_size, "calibration_sha256": calibration_sha256(args.calib) if args.calib is not None else None,
            "weights_sha256": weights_sha256(weights) if fn else None, "score": args.score if fn else None,
            "min_score": args.min_score if fn else None, "max_iterations": args.max_iterations if fn else None,
            "reference_matches": REFERENCE_MATCHES if fn else None,
            "screen_iterations": (_screen_iterations(args) or None) if fn else None,  # None: off, as older files
            "screen_accept": (_screen_accept(args) or None) if fn else None,
            # None: as the files written before the search of the distinctive matches and its bound
            "distinct_iterations": SFM_DISTINCT_ITERATIONS if fn else None,
            "min_distinct_inliers": VerificationConfig().min_distinct_inliers if fn else None,
            "distinct_support": distinct_support_setting(fn and not args.no_early_decision),
            "database_pixels": DATABASE_PIXELS}


def _features(args: argparse.Namespace, used: Sequence[str], cameras: Optional[Mapping[str, Any]],
              bar: bool, early: Optional[EarlyFeatures] = None) -> tuple[dict, dict[str, str], dict, int, dict[str, str]]:
    """Every image's features: those ``OUT/features.pt`` holds, the others computed (and added to it, ``early``'s
    taken where they are done); where each ``K`` comes from, each image's scale (loaded over file size), how many
    were reused, and the files' SHA-256."""
    import torch

    from kornia_fn.atomic import atomic_output
    from kornia_fn.sfm.pairs import ImageEntry

    path = args.out / FEATURES_FILE
    try:
        stored = torch.load(path, weights_only=True) if path.exists() else {}
        if not isinstance(stored, dict) or not all(isinstance(entry, dict) and {"keypoints", "scale"} <= entry.keys()
                                                   for entry in stored.values()):
            raise ValueError("not a dictionary of image features")
    except Exception as error:  # torch's messages of a damaged file are cryptic ("PytorchStreamReader ... (174812789)")
        detail = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        raise ReconstructError(f"{path} is damaged or not a features file of kornia-fn reconstruct ({detail}); pass "
                               "--overwrite to start afresh") from None
    hashes = {name: run_folder.file_sha256(args.images / name) for name in used}
    run_folder.refuse_changed_images(args, path, {name: stored[name] for name in used if name in stored}, hashes)
    missing = [name for name in used if name not in stored]
    if len(missing) < len(used) and bar:
        print(f"kornia-fn reconstruct: features of {len(used) - len(missing)} of {len(used)} images from {path}",
              file=sys.stderr)
    if missing:
        images, sources, scales = load_images(args.images, missing, cameras, args.features, args.num_features,
                                              args.max_size, bar, threads=args.workers, calibration=args.calib,
                                              early=early)
        for name in missing:
            entry = images[name]
            stored[name] = {"keypoints": entry.keypoints, "descriptors": entry.descriptors, "K": entry.K,
                            "size": list(entry.size), "scale": list(scales[name]), "source": sources[name],
                            "sha256": hashes[name]}
        with atomic_output(path, overwrite=True) as temporary:
            torch.save(stored, temporary)
    images = {name: ImageEntry(stored[name]["keypoints"], stored[name]["descriptors"], stored[name]["K"],
                               tuple(stored[name]["size"])) for name in used}
    sources = {name: stored[name]["source"] for name in used}
    scales = {name: tuple(stored[name]["scale"]) for name in used}
    return images, sources, scales, len(used) - len(missing), hashes


def _in_file_pixels(name: str, entry: Any, scale: tuple[float, float]) -> tuple[str, torch.Tensor, tuple[int, int],
                                                                            torch.Tensor]:
    """``(name, K, (height, width), keypoints)`` of an image in the pixels of its file, as ``kornia-fn match
    --database`` writes them (``--max-size`` only changes where SIFT runs, as COLMAP's own extractor does)."""
    from kornia_fn.io import scale_intrinsics
    from kornia_fn.tools.match_outputs import full_resolution

    sx, sy = scale
    height, width = entry.size
    return (name, scale_intrinsics(entry.K, 1.0 / sx, 1.0 / sy), (round(height / sy), round(width / sx)),
            full_resolution(entry.keypoints, scale))


def _pair_in_file_pixels(result: Any, scale0: tuple[float, float], scale1: tuple[float, float]) -> Any:
    """A pair's result with its ``F`` in the pixels of the image files (``E``, ``R``, ``t`` do not depend on them)."""
    from kornia_fn.tools.match_outputs import fundamental_of_files

    return result._replace(F=fundamental_of_files(result.F, scale0, scale1)) if result.verified else result


def _check_starved(images: Mapping[str, Any], hashes: Mapping[str, str]) -> None:
    """Warns of images with few keypoints (flat, blank, tiny) and notes byte-identical image files."""
    few = [(name, entry.keypoints.shape[0]) for name, entry in images.items()
           if entry.keypoints.shape[0] < FEW_KEYPOINTS]
    for name, count in few[:10]:
        _warn(f"image {name} has {count} keypoint(s), fewer than {FEW_KEYPOINTS}: it can hardly be matched or "
              "registered (a blank or flat image?)")
    if len(few) > 10:
        _warn(f"and {len(few) - 10} more images with fewer than {FEW_KEYPOINTS} keypoints")
    same: dict[str, list[str]] = {}
    for name, digest in hashes.items():
        same.setdefault(digest, []).append(name)
    copies = [names for names in same.values() if len(names) > 1]
    for names in copies[:10]:
        print(f"kornia-fn reconstruct: note: {', '.join(names)} are the same file (byte-identical): no baseline "
              "between them, their pair gives no geometry", file=sys.stderr)


def run(args: argparse.Namespace, early: Optional[EarlyFeatures] = None) -> dict[str, Any]:
    """The whole reconstruction of parsed arguments, resuming what ``OUT`` holds; returns the summary (also
    written to ``OUT/summary.json``). ``early``: the images already being described
    (:func:`kornia_fn.tools.early_features.start`), taken where they fit these arguments."""
    from kornia_fn.sfm.database import import_pycolmap
    from kornia_fn.sfm.verification import VerificationConfig
    from kornia_fn.tools.common import MatchError, load_filter

    names = _check_usage(args)
    try:
        pycolmap = import_pycolmap()
    except ImportError as error:
        raise ReconstructError(str(error)) from None
    pairs = _pairs(args, names)
    used = sorted({name for pair in pairs for name in pair})
    cameras = read_calibration(args.calib, used) if args.calib is not None else None
    truth = read_truth(args.gt, used) if args.gt is not None else None
    config = VerificationConfig(score=args.score, min_score=args.min_score)
    try:
        fn, weights = (load_filter(args.pretrained, args.max_iterations, args.workers, _screen_iterations(args),
                                   _screen_accept(args))
                       if args.verifier == "fn" else (None, None))
    except MatchError as error:
        raise _from_match_error(error) from None
    if fn is not None:
        fn.verification = config  # the screening decides by the rule of the full decision
    from kornia_fn.tools.features import load_detector, load_matcher

    try:  # ALIKED's or LightGlue's weights missing: told before OUT is made
        lightglue = load_matcher(args.features, args.matcher)
        load_detector(args.features, args.num_features)
    except InputError as error:
        raise ReconstructError(str(error)) from None
    run_folder.make_out(args.out)
    with run_folder.locked(args.out):
        state = run_folder.open_state(args, settings_of(args, weights))
        run_folder.write_state(args.out, state)
        summary = _run(args, pycolmap, pairs, used, cameras, config, fn, state, lightglue, early)
        summary["picture"] = write_picture(args, summary["model"], used, truth)
        (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
        return summary


def write_picture(args: argparse.Namespace, model: Optional[str], used: Sequence[str],
                  truth: Optional[Mapping[str, Any]]) -> Optional[str]:
    """``OUT/cameras.png``: the model's cameras from above (:func:`kornia_fn.sfm.pictures.draw_model`), against
    ``truth`` (:func:`read_truth`); none (an earlier one removed) without a model. Returns its path."""
    from kornia_fn.sfm.pictures import draw_model

    path = args.out / PICTURE_FILE
    if model is None:
        if not (args.out / "sparse").exists():  # else an earlier run's model, kept with its picture
            run_folder.remove_path(path)
        return None
    draw_model(model, path, truth, title=f"{args.images.name} ({len(used)} images): the registered cameras from above"
               + (f", against --gt {args.gt.name}" if truth is not None else ""), overwrite=True)
    return str(path)


def _run(args: argparse.Namespace, pycolmap: Any, pairs: Sequence[tuple[str, str]], used: Sequence[str],
         cameras: Optional[Mapping[str, Any]], config: Any, fn: Any, state: dict[str, Any],
         lightglue: Optional[torch.nn.Module] = None, early: Optional[EarlyFeatures] = None) -> dict[str, Any]:
    """What :func:`run` does once ``OUT`` is locked and its state opened (``lightglue``: ``--matcher lightglue``'s
    network, else ``None``; ``early``: as :func:`run`'s)."""
    from kornia_fn.progress import progress
    from kornia_fn.sfm.database import ColmapDatabase
    from kornia_fn.sfm.mapping import model_summary, run_mapper
    from kornia_fn.sfm.pairs import filter_pairs
    from kornia_fn.tools.common import UNCALIBRATED_SOURCES, warn_off_centre

    bar = not args.no_progress
    seconds: dict[str, float] = {}
    database = args.out / "database.db"
    if database.exists():  # a damaged database is told before the features are computed
        run_folder.open_database(database).close()

    begin = time.perf_counter()
    images, sources, scales, reused_images, hashes = _features(args, used, cameras, bar, early)
    seconds["features"] = time.perf_counter() - begin
    if "approximate" in sources.values():
        print(f"kornia-fn reconstruct: warning: no --calib and no EXIF focal length for "
              f"{sum(s == 'approximate' for s in sources.values())} image(s): approximate intrinsics, refined by "
              "the mapper", file=sys.stderr)
    warn_off_centre("reconstruct", "--calib", [(name, entry.K, entry.size) for name, entry in images.items()
                                               if sources[name] == "calib"])
    _check_starved(images, hashes)

    begin = time.perf_counter()
    with run_folder.open_database(database) as db:
        ids = db.image_ids()
        for name in used:
            if name not in ids:
                ids[name] = db.add_image(*_in_file_pixels(name, images[name], scales[name]),
                                         prior_focal_length=sources[name] != "approximate",
                                         refined=sources[name] in UNCALIBRATED_SOURCES,
                                         shared=args.shared_cameras and sources[name] in UNCALIBRATED_SOURCES)
            elif db.num_keypoints[ids[name]] != images[name].keypoints.shape[0]:
                raise ReconstructError(f"{database} holds {db.num_keypoints[ids[name]]} keypoints of {name}, "
                                       f"{args.out / FEATURES_FILE} {images[name].keypoints.shape[0]}: pass "
                                       "--overwrite to start afresh")
        pending = [pair for pair in pairs if not db.has_pair(ids[pair[0]], ids[pair[1]])]
        for name0, name1 in pending:  # a geometry without its matches: a run stopped between the two writes
            if db.db.exists_two_view_geometry(ids[name0], ids[name1]):
                db.db.delete_two_view_geometry(ids[name0], ids[name1])
        if len(pending) < len(pairs) and bar:
            print(f"kornia-fn reconstruct: {len(pairs) - len(pending)} of the {len(pairs)} pairs are in {database} "
                  f"already: skipping them, {len(pending)} to go (--overwrite starts afresh)", file=sys.stderr)
        early = 0  # the pairs of this run rejected before the network
        if args.verifier == "fn" and pending:
            for result in progress(filter_pairs(fn, images, pending, config, args.batch_size,
                                                features=args.features, lightglue=lightglue,
                                                processes=args.workers,
                                                decide_before_network=not args.no_early_decision), len(pending),
                                   "FNFilter", enabled=bar):
                db.add_pair(ids[result.name0], ids[result.name1],
                            _pair_in_file_pixels(result, scales[result.name0], scales[result.name1]),
                            calibrated="approximate" not in (sources[result.name0], sources[result.name1]))
                early += result.before_network
        else:
            from kornia_fn.matching import match_features

            for name0, name1 in progress(pending, len(pending), "matching", enabled=bar):
                a, b = images[name0], images[name1]
                idxs = match_features(args.features, a.keypoints, a.descriptors, b.keypoints, b.descriptors,
                                      lightglue, a.size, b.size)["idxs"]
                with db.transaction():
                    db.add_matches(ids[name0], ids[name1], idxs)
        unverified = args.verifier == "colmap" and any(
            not db.db.exists_two_view_geometry(ids[a], ids[b]) for a, b in pairs)
    if unverified:
        if bar:
            print("kornia-fn reconstruct: COLMAP's geometric verification ...", file=sys.stderr)
        pairs_file = args.out / "pairs.txt"
        _write_pairs_file(pairs_file, pairs)
        pycolmap.verify_matches(str(database), str(pairs_file), pycolmap.TwoViewGeometryOptions())
    counts = ColmapDatabase.counts(database)
    asked = {frozenset((ids[a], ids[b])) for a, b in pairs}
    left_out = sorted(set(ids) - set(used))
    if counts["matched_pairs"] > len(asked):
        print(f"kornia-fn reconstruct: warning: {database} holds {counts['matched_pairs']} pairs, more than the "
              f"{len(asked)} asked for (an earlier run's); the mapper uses those between this run's images",
              file=sys.stderr)
    if left_out:
        print(f"kornia-fn reconstruct: warning: {database} holds {len(left_out)} image(s) that are not in this run "
              f"({', '.join(left_out[:5])}{' ...' if len(left_out) > 5 else ''}: removed from --images, or in no "
              "pair): the mapper leaves them out", file=sys.stderr)
    verified = _verified_among(pycolmap, database, asked)
    seconds["matching_and_verification"] = time.perf_counter() - begin

    begin = time.perf_counter()
    mapping = {"mapper": args.mapper, "seed": args.seed, "images": list(used)}  # another set of images: map again
    done = state.get("model")
    sparse = args.out / "sparse"
    up_to_date = (not pending and reused_images == len(used) and not unverified and done is not None
                  and all(done.get(k) == v for k, v in mapping.items())
                  and ((sparse / "images.bin").is_file() if done.get("made") else not sparse.exists()))
    model, reused_model = None, False
    if up_to_date and done["made"] and done.get("sha256") != _model_sha256(sparse):
        # Checked before pycolmap reads it: a truncated points3D.bin holds minutes of reading and gigabytes of memory
        _warn(f"the model in {sparse} is damaged and cannot be read (its files differ from those the mapper wrote"
              f"{'' if done.get('sha256') else ', or an older version wrote no hash of them'}): mapping again")
    elif up_to_date and done["made"]:
        from kornia_fn.io.colmap import check_colmap_model

        try:
            check_colmap_model(sparse)  # names a truncated file; pycolmap's messages name none
            model, reused_model = pycolmap.Reconstruction(str(sparse)), True
        except Exception as error:  # pycolmap: MemoryError (bad_alloc), IndexError, ValueError of a damaged file
            detail = (str(error).strip().splitlines() or [""])[0][:300]
            _warn(f"the model in {sparse} is damaged and cannot be read ({type(error).__name__}: {detail}): "
                  "mapping again")
    elif up_to_date:
        reused_model = True
    if reused_model:
        if bar:
            print(f"kornia-fn reconstruct: the model in {sparse} is up to date: not mapping again (--overwrite "
                  "starts afresh)", file=sys.stderr)
    else:
        if bar:
            print(f"kornia-fn reconstruct: COLMAP's {args.mapper} mapper on {counts['verified_pairs']} verified pairs "
                  "...", file=sys.stderr)
        model = _map_beside(sparse, lambda folder: run_mapper(
            database, args.images, folder, args.mapper, fixed_intrinsics=cameras is not None,
            num_threads=args.num_threads, seed=args.seed, image_names=used, refine_principal_point=args.shared_cameras,
            note=_say))
        state["model"] = {**mapping, "made": model is not None}
        if model is not None:
            state["model"]["sha256"] = _model_sha256(sparse)
        run_folder.write_state(args.out, state)
    seconds["mapping"] = time.perf_counter() - begin
    seconds["total"] = sum(seconds.values())
    summary = {"verifier": args.verifier, "mapper": args.mapper, "pairs": len(pairs),
               "verified_pairs": verified, "rejected_before_network": early, **model_summary(model, used),
               "model": str(sparse) if model is not None else None,
               "reused": {"images": reused_images, "pairs": len(pairs) - len(pending), "model": reused_model},
               "seconds": {k: round(v, 2) for k, v in seconds.items()}}
    return summary


def _map_beside(sparse: Path, mapper: Callable[[Path], Any]) -> Any:
    """``mapper(folder)``'s model, made in a folder beside ``sparse`` and put in its place only once made: a run
    that makes no model (or is stopped while mapping) leaves an earlier run's model where it was, and says so."""
    fresh = sparse.with_name(".sparse.new")
    run_folder.remove_path(fresh)  # a killed run's
    try:
        model = mapper(fresh)
    finally:
        if not (fresh / "cameras.bin").exists():
            run_folder.remove_path(fresh)
    if model is None:
        if sparse.exists():
            _warn(f"the mapper made no model of these images and pairs; the earlier run's model in {sparse} (and "
                  f"its {PICTURE_FILE}) are kept as they were")
        return None
    run_folder.remove_path(sparse)
    fresh.rename(sparse)
    return model


def _model_sha256(sparse: Path) -> Optional[str]:
    """The SHA-256 of the files of the model folder ``sparse`` (by name), None where it holds none."""
    from kornia_fn.tools.common import files_sha256

    files = sorted(path for path in sparse.glob("*") if path.is_file()) if sparse.is_dir() else []
    return files_sha256(files) if files else None


def _verified_among(pycolmap: Any, database: Path, pairs: set) -> int:
    """How many of ``pairs`` (frozensets of two image ids) have a verified geometry (inlier matches) in the
    database: the pairs of this run, not an earlier run's that the database holds too."""
    db = pycolmap.Database.open(str(database))
    try:
        pair_ids, inliers = db.read_two_view_geometry_num_inliers()
    finally:
        db.close()
    verified = {pair_id for pair_id, count in zip(pair_ids, inliers) if count > 0}
    return sum(pycolmap.image_pair_to_pair_id(*sorted(pair)) in verified for pair in pairs)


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
        f"{summary['pairs']} pairs verified"
        + (f" ({summary['rejected_before_network']} rejected before the network)"
           if summary.get("rejected_before_network") else ""),
        f"registered images      {summary['registered']} of {summary['images']}",
        f"points                 {summary['points']}",
        f"mean track length      {summary['mean_track_length']:.2f}",
        f"mean reprojection err  {'-' if error is None else f'{error:.2f} px'}",
        f"model                  {summary['model'] or 'none (the mapper made no model)'}",
        *([f"picture                {summary['picture']}"] if summary.get("picture") else []),
        "seconds                " + ", ".join(f"{k} {v:.1f}" for k, v in summary["seconds"].items()),
    ]
    reused = summary.get("reused") or {}
    if any(reused.values()):
        lines.append(f"reused                 features of {reused['images']} images, {reused['pairs']} pairs"
                     + (", the model" if reused["model"] else ""))
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``kornia-fn reconstruct``; returns 0, 1 when the mapper made no model, 130 when interrupted (Ctrl-C)."""
    from kornia_fn.tools import early_features

    argv = list(sys.argv[1:] if argv is None else argv)
    early = early_features.start(argv)  # before torch's import, which the parser's modules make
    try:
        args = parse_arguments(argv)
        from kornia_fn.sfm.database import colmap_log

        try:
            with colmap_log(args.verbose):
                summary = run(args, early)
        except KeyboardInterrupt:
            print(f"\nkornia-fn reconstruct: interrupted; what is done (features, pairs, the model once made) is "
                  f"in {args.out}, a rerun with the same --out goes on from there", file=sys.stderr)
            return 130
    finally:
        if early is not None:
            early.close()
    print(format_summary(summary))
    return 0 if summary["registered"] else 1
