"""``kornia-fn evaluate-reconstruction MODEL --gt GT [--baseline colmap --images DIR --work DIR]``: a model scored.

``MODEL`` is a COLMAP model folder (binary or text, e.g. ``OUT/sparse`` of ``kornia-fn reconstruct``); ``--gt`` the
true cameras, a Middlebury ``*_par.txt`` file or a COLMAP model. Printed (and with ``--json`` written): registered
images of total, the median rotation and camera-centre errors after a similarity alignment of the centres (centre
errors in percent of the scene's extent, the largest distance between two true centres) and the relative-pose
AUC@5/10/20 over all pairs of true images, an unregistered image a failed pose
(:func:`kornia_fn.sfm.evaluation.evaluate_reconstruction`).

``--baseline colmap`` also runs COLMAP's own pipeline (its SIFT, exhaustive matching and geometric verification,
the mapper; the true intrinsics of ``--gt`` held fixed) on ``--images`` in ``--work``, and prints it on the next
line of the same table.

``--picture PATH.png`` draws the model's cameras from above against the true ones, after the similarity alignment
(:func:`kornia_fn.sfm.pictures.draw_model`, the picture ``kornia-fn reconstruct`` writes). COLMAP's own log shows
with ``--verbose`` only.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

__all__ = ["EvaluateError", "format_table", "main"]


class EvaluateError(SystemExit):
    """A user error of ``kornia-fn evaluate-reconstruction``: exits with the message."""

    def __init__(self, message: str) -> None:
        super().__init__(f"kornia-fn evaluate-reconstruction: {message}")


def _parser() -> argparse.ArgumentParser:
    from kornia_fn.sfm.mapping import MAPPERS
    from kornia_fn.tools import HelpFormatter

    parser = argparse.ArgumentParser(prog="kornia-fn evaluate-reconstruction", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("model", type=Path, help="a COLMAP model folder (binary or text)")
    parser.add_argument("--gt", type=Path, required=True, help="true cameras: a Middlebury *_par.txt or a COLMAP model")
    parser.add_argument("--baseline", choices=("colmap",), help="also run COLMAP's own pipeline on --images")
    parser.add_argument("--images", type=Path, help="the image folder (for --baseline)")
    parser.add_argument("--work", type=Path, help="the baseline's folder (database.db, sparse/)")
    parser.add_argument("--mapper", choices=MAPPERS, default="incremental", help="the baseline's mapper")
    from kornia_fn.tools.reconstruct import num_threads_argument

    parser.add_argument("--num-threads", type=num_threads_argument, default=-1,
                        help="COLMAP's threads for the baseline; -1: every core")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the baseline's existing database and an existing --json or --picture file")
    parser.add_argument("--json", type=Path, help="also write the numbers (per image too) to this JSON file (a new "
                        "file unless --overwrite; written whole or not at all)")
    parser.add_argument("--picture", type=Path, metavar="PICTURE.png",
                        help="also draw the model's cameras from above against --gt's, after the similarity "
                             "alignment (a new file unless --overwrite)")
    parser.add_argument("--verbose", action="store_true",
                        help="COLMAP's own log on stderr (reading the model, the baseline's every step); without it "
                             "only COLMAP's errors")
    return parser


def _truth(path: Path) -> dict[str, Any]:
    from kornia_fn.io import read_colmap_model, read_middlebury_par

    if not path.exists():
        raise EvaluateError(f"--gt: no file or folder {path}")
    try:
        return read_colmap_model(path) if path.is_dir() else read_middlebury_par(path)
    except (ValueError, FileNotFoundError) as error:
        raise EvaluateError(f"--gt {path}: {error}") from None


def _score(model: Any, truth: Mapping[str, Any], gt: Optional[Path] = None) -> dict[str, Any]:
    """The scores of ``model`` against ``truth``; with ``gt`` (the --gt path), a model none of whose registered
    images ``truth`` names (the ground truth of another scene) is an error."""
    from kornia_fn.sfm.evaluation import by_truth_name, evaluate_reconstruction, reconstruction_cameras

    cameras = {} if model is None else reconstruction_cameras(model)
    estimated = by_truth_name(cameras, truth)
    if gt is not None and cameras and not estimated:
        raise EvaluateError(
            f"none of the model's {len(cameras)} images are in --gt {gt} (the model: {_some(cameras)}; --gt: "
            f"{_some(truth)}): give the ground truth of the model's scene (names match exactly, by file name or by "
            "stem)")
    return evaluate_reconstruction(estimated, truth)


def _some(names: Sequence[str] | Mapping[str, Any], count: int = 3) -> str:
    ordered = sorted(names)
    return ", ".join(ordered[:count]) + (f", ... ({len(ordered)} in all)" if len(ordered) > count else "")


#: The files of a COLMAP model folder, one of each (binary or text); rigs and frames are optional.
MODEL_FILES = ("cameras", "images", "points3D")


def _check_paths(args: argparse.Namespace) -> None:
    """The usage and output checks, before any model is read or COLMAP runs."""
    from kornia_fn.atomic import check_output_path
    from kornia_fn.collection import IMAGE_EXTENSIONS, list_images
    from kornia_fn.errors import OutputPathError

    if not args.model.is_dir():
        raise EvaluateError(f"no model folder {args.model}")
    if args.baseline is None:
        ignored = [flag for flag, value in (("--images", args.images), ("--work", args.work)) if value is not None]
        if ignored:
            print(f"kornia-fn evaluate-reconstruction: warning: {' and '.join(ignored)} ignored: "
                  f"{'they are' if len(ignored) > 1 else 'it is'} for --baseline colmap only", file=sys.stderr)
    else:
        if args.images is None or args.work is None:
            raise EvaluateError("--baseline colmap needs --images DIR (the photos) and --work DIR (its database, "
                                "model)")
        if not args.images.is_dir():
            raise EvaluateError(f"--images: no folder {args.images}")
        count = len(list_images(args.images))
        if count < 2:
            raise EvaluateError(f"--images {args.images} holds {count} image(s); the baseline needs at least 2 "
                                f"(images are files ending in {', '.join(IMAGE_EXTENSIONS)})")
        if args.work.exists() and not args.work.is_dir():
            raise EvaluateError(f"--work {args.work} is a file; give a folder (new or existing) for the baseline's "
                                "database.db and sparse/")
        _check_work_spares_the_model(args)
    if args.json is not None:
        try:
            check_output_path(args.json, overwrite=args.overwrite)
        except OutputPathError as error:
            raise EvaluateError(f"--json: {error}") from None
    if args.picture is not None:
        from kornia_fn.viz import check_picture_path

        try:
            check_picture_path(args.picture, overwrite=args.overwrite)
        except OutputPathError as error:
            raise EvaluateError(f"--picture: {error}") from None


def _check_work_spares_the_model(args: argparse.Namespace) -> None:
    """The baseline writes ``WORK/database.db`` and ``WORK/sparse``: never where the model evaluated lies (it was
    replaced by COLMAP's, silently), and a model already in ``WORK/sparse`` only with ``--overwrite``."""
    model, work = args.model.resolve(), args.work.resolve()
    written = (work / "database.db", work / "sparse")
    if any(model == path or path in model.parents or model in path.parents for path in written):
        raise EvaluateError(f"--work {args.work} would hold the baseline's database.db and sparse/ where the model "
                            f"{args.model} lies: give the baseline a folder of its own (e.g. {args.work / 'colmap'})")
    sparse = args.work / "sparse"
    if sparse.is_dir() and any(sparse.iterdir()) and not args.overwrite:
        raise EvaluateError(f"--work {args.work}: {sparse} holds a model; pass --overwrite to replace it with the "
                            "baseline's, or give another --work")


def format_table(rows: Mapping[str, Mapping[str, Any]]) -> str:
    """The table of :func:`~kornia_fn.sfm.evaluation.evaluate_reconstruction` results, one line per model.

    Example:
        >>> print(format_table({"fn": {"registered": 3, "images": 4, "median_rotation_error_deg": 0.25,
        ...                            "median_centre_error": 0.004, "AUC@5": 0.3, "AUC@10": 0.4, "AUC@20": 0.45}}))
        model   registered  rot. err. (deg)  centre err. (% extent)  AUC@5  AUC@10  AUC@20
        fn           3 / 4            0.250                    0.40   30.0    40.0    45.0
    """
    columns = ("registered", "rot. err. (deg)", "centre err. (% extent)", "AUC@5", "AUC@10", "AUC@20")
    width = max([7, *map(len, rows)]) + 1
    lines = ["model".ljust(width) + "  ".join(columns)]
    for name, r in rows.items():
        rot, centre = r["median_rotation_error_deg"], r["median_centre_error"]
        cells = (f"{r['registered']} / {r['images']}", "-" if rot is None else f"{rot:.3f}",
                 "-" if centre is None else f"{100 * centre:.2f}", *(f"{100 * r[f'AUC@{k}']:.1f}" for k in (5, 10, 20)))
        lines.append(name.ljust(width) + "  ".join(cell.rjust(len(column)) for cell, column in zip(cells, columns)))
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``kornia-fn evaluate-reconstruction``; returns 0."""
    from kornia_fn.sfm.database import colmap_log

    args = _parser().parse_args(argv)
    with colmap_log(args.verbose):
        return _main(args)


def _main(args: argparse.Namespace) -> int:
    from kornia_fn.sfm.database import import_pycolmap

    try:
        pycolmap = import_pycolmap()
    except ImportError as error:
        raise EvaluateError(str(error)) from None
    _check_paths(args)
    truth = _truth(args.gt)
    from kornia_fn.io import CalibrationFormatError
    from kornia_fn.io.colmap import check_colmap_model

    try:
        check_colmap_model(args.model)
        model = pycolmap.Reconstruction(str(args.model))
    except CalibrationFormatError as error:  # names the truncated or damaged file
        raise EvaluateError(f"cannot read the COLMAP model {args.model}: {error}") from None
    except Exception as error:  # pycolmap raises its own error types for unreadable models
        missing = [name for name in MODEL_FILES
                   if not any((args.model / f"{name}{ext}").is_file() for ext in (".bin", ".txt"))]
        hint = (f"no {', '.join(missing)} file (.bin or .txt); give a model folder such as OUT/sparse of kornia-fn "
                "reconstruct" if missing else "damaged or truncated?")
        raise EvaluateError(f"cannot read the COLMAP model {args.model}: {error} ({hint})") from None
    rows = {"model": _score(model, truth, args.gt)}
    if args.baseline:
        from kornia_fn.collection import list_images
        from kornia_fn.errors import OutputPathError
        from kornia_fn.sfm.evaluation import by_truth_name
        from kornia_fn.sfm.mapping import colmap_pipeline

        names = list_images(args.images)
        cameras = by_truth_name({name: name for name in names}, truth)
        cameras = {name: truth[key] for key, name in cameras.items()}
        if len(cameras) < len(names):
            raise EvaluateError(f"--gt {args.gt} lists no camera for {sorted(set(names) - set(cameras))[:5]}")
        try:
            baseline, seconds = colmap_pipeline(args.images, args.work, cameras, args.mapper, args.num_threads,
                                                overwrite=args.overwrite)
        except OutputPathError as error:
            raise EvaluateError(str(error)) from None
        rows["colmap"] = dict(_score(baseline, truth), seconds=seconds)
    print(format_table(rows))
    if args.picture is not None:
        from kornia_fn.errors import InputError, OutputPathError
        from kornia_fn.sfm.pictures import draw_model

        try:
            draw_model(model, args.picture, truth, title=f"{args.model}: the registered cameras from above, against "
                       f"--gt {args.gt.name}", overwrite=args.overwrite)
        except (InputError, OutputPathError) as error:  # no registered image; a file appeared at --picture meanwhile
            raise EvaluateError(f"--picture: {error}") from None
    if args.json is not None:
        from kornia_fn.atomic import atomic_output
        from kornia_fn.errors import OutputPathError

        try:
            with atomic_output(args.json, overwrite=args.overwrite) as temporary:
                temporary.write_text(json.dumps(rows, indent=1) + "\n")
        except OutputPathError as error:  # a file appeared at --json meanwhile
            raise EvaluateError(f"--json: {error}") from None
    return 0
