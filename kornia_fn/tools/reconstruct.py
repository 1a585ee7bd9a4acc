"""``kornia-fn reconstruct --images DIR (--pairs LIST | --exhaustive) --out DIR``: photos to a COLMAP model.

1. The images, the pairs and the cameras: ``--calib`` (a Middlebury ``*_par.txt`` file or a COLMAP model, text or
   binary) gives the true intrinsics, held fixed in bundle adjustment; without it each image's EXIF focal length,
   else approximate intrinsics (:func:`kornia_fn.matching.approximate_intrinsics`), refined by the mapper.
2. SIFT per image (:mod:`kornia_fn.tools.features`' settings, ``--features``, ``--num-features``, ``--max-size``).
3. ``--verifier fn`` (default): every pair's putative matches through FNFilter, ``--batch-size`` pairs per pass,
   its PoseLib step capped at ``--max-iterations`` (COLMAP's own 10,000: unrelated views run to the cap), and the
   decision of :mod:`kornia_fn.sfm.verification` (``--score``, ``--min-score``); the verified pairs go into
   the database as two-view geometries (CALIBRATED: E, F, ``cam2_from_cam1``; the inlier matches).
   ``--verifier colmap``: the same features and matches, verified by COLMAP's own geometric verification
   (:func:`pycolmap.verify_matches`): the baseline with one flag.
4. The database ``OUT/database.db`` (:class:`kornia_fn.sfm.database.ColmapDatabase`), one SQLite transaction per
   pair, then ``--mapper incremental`` (:func:`pycolmap.incremental_mapping`) or ``global``.
5. The largest model as a binary COLMAP model in ``OUT/sparse``, ``OUT/summary.json``, and the summary on stdout:
   registered images, points, mean track length, mean reprojection error, seconds per stage.

**Resume.** ``OUT/reconstruct.json`` holds the settings that decide the database (verifier, features, number of
features, image size, calibration, weights, score, threshold, PoseLib's iteration cap) and ``OUT/features.pt`` every image's features. A
rerun with the same ``--out`` skips what is done: the features of the images it holds, the pairs whose matches are
in the database (a pair's geometry is written before its matches, in one transaction, so a stopped or killed run
resumes at its first unwritten pair), and the mapper when the model exists and nothing was added (another
``--mapper`` or ``--seed`` maps again). Other settings than the stored ones are refused, naming them;
``--overwrite`` starts afresh.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import torch

from kornia_fn.errors import InputError
from kornia_fn.tools import HelpFormatter, positive_int

__all__ = ["ReconstructError", "load_images", "main", "read_calibration", "run", "settings_of"]

VERIFIERS = ("fn", "colmap")

#: What ``OUT`` holds for a rerun: the settings and progress, the features of every image.
STATE_FILE, FEATURES_FILE = "reconstruct.json", "features.pt"
#: Every file a run writes into ``OUT`` (``--overwrite`` removes them; COLMAP's SQLite adds -wal / -shm files).
OUTPUTS = ("database.db", "database.db-wal", "database.db-shm", STATE_FILE, FEATURES_FILE, "summary.json",
           "pairs.txt", "sparse")
_FORMAT = "kornia-fn reconstruct"


class ReconstructError(SystemExit):
    """A user error of ``kornia-fn reconstruct`` (a missing folder, an existing database, ...): exits with it."""

    def __init__(self, message: str) -> None:
        super().__init__(f"kornia-fn reconstruct: {message}")


def _parser() -> argparse.ArgumentParser:
    from kornia_fn.sfm.mapping import MAPPERS
    from kornia_fn.sfm.verification import DEFAULT_MIN_SCORE, DEFAULT_SCORE, VERIFICATION_SCORES
    from kornia_fn.tools.common import SFM_MAX_ITERATIONS, add_max_iterations_argument, add_pretrained_argument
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
    add_pretrained_argument(parser)
    add_max_iterations_argument(parser, SFM_MAX_ITERATIONS)
    add_feature_arguments(parser)
    parser.add_argument("--max-size", type=positive_int, default=None, help="downscale images to this larger side")
    parser.add_argument("--batch-size", type=positive_int, default=8, help="pairs per FNFilter pass")
    parser.add_argument("--score", choices=tuple(VERIFICATION_SCORES), default=DEFAULT_SCORE,
                        help="the verification score")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE,
                        help="a pair is verified at this score or more, for 2000 matches; a pair of N fewer needs "
                             "min_score * sqrt(N / 2000) (inlier_weight, inliers)")
    parser.add_argument("--num-threads", type=int, default=-1, help="COLMAP's threads (-1: all cores)")
    parser.add_argument("--seed", type=int, default=0, help="COLMAP's random seed")
    parser.add_argument("--overwrite", action="store_true",
                        help="start afresh: replace what OUT holds (database, features, model); without it a rerun "
                             "resumes, skipping what is done")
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
    if not (math.isfinite(args.min_score) and args.min_score >= 0):  # NaN would verify nothing, silently
        raise ReconstructError(f"--min-score must be a finite number >= 0, got {args.min_score}")
    return names


def _write_pairs_file(path: Path, pairs: Sequence[tuple[str, str]]) -> None:
    path.write_text("".join(f"{a} {b}\n" for a, b in pairs))


def _sha256(path: Path) -> str:
    """The SHA-256 of a calibration file, or of a COLMAP model folder's two files."""
    import hashlib

    from kornia_fn.io import colmap_model_files

    digest = hashlib.sha256()
    for file in (colmap_model_files(path) if path.is_dir() else [path]):
        digest.update(Path(file).read_bytes())
    return digest.hexdigest()


def settings_of(args: argparse.Namespace, weights: Optional[str]) -> dict[str, Any]:
    """What decides the database of a run (stored in ``OUT/reconstruct.json``, compared on a rerun).

    Args:
        args: the parsed arguments.
        weights: :func:`~kornia_fn.tools.common.load_filter`'s label of FNFilter's weights (``None`` for
            ``--verifier colmap``).
    """
    from kornia_fn.sfm.verification import REFERENCE_MATCHES
    from kornia_fn.tools.common import weights_sha256

    fn = args.verifier == "fn"
    return {"verifier": args.verifier, "features": args.features, "num_features": args.num_features,
            "max_size": args.max_size, "calibration_sha256": _sha256(args.calib) if args.calib is not None else None,
            "weights_sha256": weights_sha256(weights) if fn else None, "score": args.score if fn else None,
            "min_score": args.min_score if fn else None, "max_iterations": args.max_iterations if fn else None,
            "reference_matches": REFERENCE_MATCHES if fn else None}


def _write_state(out: Path, state: Mapping[str, Any]) -> None:
    from kornia_fn.atomic import atomic_output

    with atomic_output(out / STATE_FILE, overwrite=True) as temporary:
        temporary.write_text(json.dumps(state, indent=1) + "\n")


def _remove_outputs(out: Path) -> None:
    import shutil

    for name in OUTPUTS:
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def _open_state(args: argparse.Namespace, settings: dict[str, Any]) -> dict[str, Any]:
    """The state of ``OUT`` for this run: a new one (nothing there, or ``--overwrite``), or the stored one when its
    settings are these.

    Raises:
        ReconstructError: ``OUT`` holds a database without a state file, a damaged state file, or other settings.
    """
    out, path = args.out, args.out / STATE_FILE
    fresh = {"format": _FORMAT, "settings": settings, "model": None}
    if args.overwrite:
        _remove_outputs(out)
        return fresh
    if not path.exists():
        if (out / "database.db").exists():
            raise ReconstructError(f"{out / 'database.db'} exists but {out} holds no {STATE_FILE} (not a kornia-fn "
                                   "reconstruct run, or one of an older version); pass --overwrite to replace it "
                                   "(and the model)")
        return fresh
    try:
        state = json.loads(path.read_text())
        stored = state["settings"]
        if state.get("format") != _FORMAT or not isinstance(stored, dict):
            raise ValueError("not a kornia-fn reconstruct state")
    except (ValueError, KeyError, TypeError) as error:
        raise ReconstructError(f"{path} is damaged or not ours ({error}); pass --overwrite to start afresh") from None
    settings = json.loads(json.dumps(settings))  # as it reads back
    differences = [f"{key}: {stored.get(key)!r} stored, {settings.get(key)!r} now"
                   for key in (*stored, *(k for k in settings if k not in stored)) if stored.get(key) != settings.get(key)]
    if differences:
        raise ReconstructError(f"{out} holds a run of other settings ({'; '.join(differences)}); its database and "
                               "features are not mixed with new ones: pass --overwrite to start afresh, or give "
                               "another --out")
    return state


def _features(args: argparse.Namespace, used: Sequence[str], cameras: Optional[Mapping[str, Any]],
              bar: bool) -> tuple[dict, dict[str, str], int]:
    """Every image's features: those ``OUT/features.pt`` holds, the others computed (and added to it); and how many
    were reused."""
    from kornia_fn.atomic import atomic_output
    from kornia_fn.sfm.pairs import ImageEntry

    path = args.out / FEATURES_FILE
    try:
        stored = torch.load(path, weights_only=True) if path.exists() else {}
    except Exception as error:  # a damaged file: torch's message names the problem
        raise ReconstructError(f"{path} cannot be read ({error}); pass --overwrite to start afresh") from None
    missing = [name for name in used if name not in stored]
    if len(missing) < len(used) and bar:
        print(f"kornia-fn reconstruct: features of {len(used) - len(missing)} of {len(used)} images from {path}",
              file=sys.stderr)
    if missing:
        images, sources = load_images(args.images, missing, cameras, args.features, args.num_features, args.max_size,
                                      bar)
        for name in missing:
            entry = images[name]
            stored[name] = {"keypoints": entry.keypoints, "descriptors": entry.descriptors, "K": entry.K,
                            "size": list(entry.size), "source": sources[name]}
        with atomic_output(path, overwrite=True) as temporary:
            torch.save(stored, temporary)
    images = {name: ImageEntry(stored[name]["keypoints"], stored[name]["descriptors"], stored[name]["K"],
                               tuple(stored[name]["size"])) for name in used}
    return images, {name: stored[name]["source"] for name in used}, len(used) - len(missing)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The whole reconstruction of parsed arguments, resuming what ``OUT`` holds; returns the summary (also
    written to ``OUT/summary.json``)."""
    from kornia_fn.progress import progress
    from kornia_fn.sfm.database import ColmapDatabase, import_pycolmap
    from kornia_fn.sfm.mapping import model_summary, run_mapper
    from kornia_fn.sfm.pairs import filter_pairs
    from kornia_fn.sfm.verification import VerificationConfig
    from kornia_fn.tools.common import load_filter

    names = _check_usage(args)
    try:
        pycolmap = import_pycolmap()
    except ImportError as error:
        raise ReconstructError(str(error)) from None
    pairs = _pairs(args, names)
    used = sorted({name for pair in pairs for name in pair})
    cameras = read_calibration(args.calib, used) if args.calib is not None else None
    config = VerificationConfig(score=args.score, min_score=args.min_score)
    bar = not args.no_progress
    fn, weights = load_filter(args.pretrained, args.max_iterations) if args.verifier == "fn" else (None, None)
    args.out.mkdir(parents=True, exist_ok=True)
    state = _open_state(args, settings_of(args, weights))
    _write_state(args.out, state)
    seconds: dict[str, float] = {}

    begin = time.perf_counter()
    images, sources, reused_images = _features(args, used, cameras, bar)
    seconds["features"] = time.perf_counter() - begin
    if "approximate" in sources.values():
        print(f"kornia-fn reconstruct: warning: no --calib and no EXIF focal length for "
              f"{sum(s == 'approximate' for s in sources.values())} image(s): approximate intrinsics, refined by "
              "the mapper", file=sys.stderr)

    database = args.out / "database.db"
    begin = time.perf_counter()
    with ColmapDatabase(database, append=True) as db:
        ids = db.image_ids()
        for name in used:
            if name not in ids:
                ids[name] = db.add_image(name, images[name].K, images[name].size, images[name].keypoints)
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
        if args.verifier == "fn" and pending:
            for result in progress(filter_pairs(fn, images, pending, config, args.batch_size), len(pending),
                                   "FNFilter", enabled=bar):
                db.add_pair(ids[result.name0], ids[result.name1], result)
        else:
            from kornia_fn.matching import matches_from_features

            for name0, name1 in progress(pending, len(pending), "matching", enabled=bar):
                a, b = images[name0], images[name1]
                idxs = matches_from_features(a.keypoints, a.descriptors, b.keypoints, b.descriptors)["idxs"]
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
    if counts["matched_pairs"] > len(set(map(frozenset, pairs))):
        print(f"kornia-fn reconstruct: warning: {database} holds {counts['matched_pairs']} pairs, more than the "
              f"{len(pairs)} asked for (an earlier run's); the mapper uses them all", file=sys.stderr)
    seconds["matching_and_verification"] = time.perf_counter() - begin

    begin = time.perf_counter()
    mapping = {"mapper": args.mapper, "seed": args.seed}
    done = state.get("model")
    sparse = args.out / "sparse"
    reused_model = (not pending and reused_images == len(used) and not unverified and done is not None
                    and all(done.get(k) == v for k, v in mapping.items())
                    and ((sparse / "images.bin").is_file() if done.get("made") else not sparse.exists()))
    if reused_model:
        if bar:
            print(f"kornia-fn reconstruct: the model in {sparse} is up to date: not mapping again (--overwrite "
                  "starts afresh)", file=sys.stderr)
        model = pycolmap.Reconstruction(str(sparse)) if done["made"] else None
    else:
        if sparse.exists():
            import shutil

            shutil.rmtree(sparse)
        if bar:
            print(f"kornia-fn reconstruct: COLMAP's {args.mapper} mapper on {counts['verified_pairs']} verified pairs "
                  "...", file=sys.stderr)
        model = run_mapper(database, args.images, sparse, args.mapper, fixed_intrinsics=cameras is not None,
                           num_threads=args.num_threads, seed=args.seed)
        state["model"] = {**mapping, "made": model is not None}
        _write_state(args.out, state)
    seconds["mapping"] = time.perf_counter() - begin
    seconds["total"] = sum(seconds.values())
    summary = {"verifier": args.verifier, "mapper": args.mapper, "pairs": len(pairs),
               "verified_pairs": counts["verified_pairs"], **model_summary(model, len(used)),
               "model": str(sparse) if model is not None else None,
               "reused": {"images": reused_images, "pairs": len(pairs) - len(pending), "model": reused_model},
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
    reused = summary.get("reused") or {}
    if any(reused.values()):
        lines.append(f"reused                 features of {reused['images']} images, {reused['pairs']} pairs"
                     + (", the model" if reused["model"] else ""))
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``kornia-fn reconstruct``; returns 0, or 1 when the mapper made no model."""
    args = _parser().parse_args(argv)
    summary = run(args)
    print(format_summary(summary))
    return 0 if summary["registered"] else 1
