"""``kornia-fn label --images DIR [DIR ...] --out OUT``: folders of photos to training pairs, labelled by their
reconstructions, in the OANet layout that ``kornia-fn fit`` reads.

Per folder (a *scene*, named after the folder, or after its parent when the folder is called ``images``):

1. ``kornia-fn reconstruct --exhaustive`` into ``OUT/scenes/SCENE/reconstruct`` (its own resume, refusals and
   lock; EXIF focal lengths, else guessed intrinsics, refined by the mapper), or the COLMAP model given by
   ``--model``;
2. a scene whose model registers fewer than ``--min-registered`` images (or none: the folder does not
   reconstruct) is refused, naming it;
3. the model's covisible pairs (``--min-shared`` 3D points, :func:`kornia_fn.tools.dump.colmap_model_pairs`), new
   SIFT (or ``--features`` / ``--matcher``) matches of every pair labelled by their epipolar residual under the
   model's refined cameras and intrinsics (:func:`kornia_fn.tools.dump.dump`, OANet's YFCC protocol) into
   ``OUT/scenes/SCENE/pairs.hdf5``;
4. the scenes' pairs into ``OUT/train.hdf5`` and ``OUT/val.hdf5``, split by scene (``--val``).

**Resume.** ``OUT/label.json`` holds the settings; a rerun with the same ``--out`` reuses every scene's
reconstruction (``kornia-fn reconstruct``'s resume) and its pairs while they are of its model and of this run's
``--min-shared`` and ``--max-pairs`` (``pairs.json`` holds the model's SHA-256 and those), and adds new folders.
Other settings of the reconstructions or the features (verifier, features, matcher, image size, seed) are refused,
naming them, and so is an ``OUT`` that holds the outputs of this tool without ``label.json``; ``--overwrite`` starts
afresh. A run holds a lock on ``OUT/.label.lock``: a second run on the same ``OUT`` is refused.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from kornia_fn.atomic import atomic_output
from kornia_fn.errors import InputError
from kornia_fn.tools import HelpFormatter, positive_int
from kornia_fn.tools.reconstruct_folder import locked

__all__ = ["LabelError", "OUTPUTS", "SceneRefused", "STATE_FILE", "label", "label_quality", "main", "parse_arguments",
           "scene_names"]

STATE_FILE = "label.json"
#: The file in ``OUT`` a run holds an exclusive lock on: one run per ``OUT``.
LOCK_FILE = ".label.lock"
TRAIN_FILE, VAL_FILE = "train.hdf5", "val.hdf5"
#: What ``OUT`` holds (``--overwrite`` removes exactly these).
OUTPUTS = (STATE_FILE, TRAIN_FILE, VAL_FILE, "summary.json", "scenes")
_FORMAT = "kornia-fn label"
#: The verifier whose models make the labels (docs/data.md, "Labels from reconstructions": the fountain's pairs).
DEFAULT_VERIFIER = "fn"
#: The share of the scenes that go to the validation file when ``--val`` is not given (at least one).
VAL_SHARE = 0.2


class LabelError(SystemExit):
    """A user error of ``kornia-fn label``: exits with its message."""

    def __init__(self, message: str) -> None:
        super().__init__(f"kornia-fn label: {message}")


class SceneRefused(LabelError):
    """A scene that gives no training pairs: it does not reconstruct, registers too few images, or no pair of its
    model is covisible enough (``--skip-refused`` leaves it out instead)."""


def scene_names(folders: Sequence[Path]) -> list[str]:
    """Each folder's scene name: its own name, or its parent's when it is called ``images``.

    Raises:
        LabelError: two folders of one name.

    Example:
        >>> scene_names([Path("data/lund/images"), Path("data/fountain")])
        ['lund', 'fountain']
    """
    names = [(folder.resolve().parent if folder.resolve().name == "images" else folder.resolve()).name
             for folder in folders]
    seen: dict[str, Path] = {}
    for name, folder in zip(names, folders):
        if name in seen:
            raise LabelError(f"--images {seen[name]} and {folder} are both scene {name!r}: give folders of "
                             "different names")
        seen[name] = folder
    return names


def _val_scenes(names: Sequence[str], val: Optional[Sequence[str]], seed: int) -> list[str]:
    """The scenes of the validation file: ``--val``, else a seeded :data:`VAL_SHARE` of them (none of one)."""
    if val is not None:
        unknown = [name for name in val if name not in names]
        if unknown:
            raise LabelError(f"--val {unknown}: no such scene; the scenes are {list(names)}")
        if set(val) >= set(names):
            raise LabelError(f"--val {list(val)} takes every scene: none is left for the training file")
        return list(val)
    if len(names) < 2:
        return []
    count = max(1, round(VAL_SHARE * len(names)))
    order = np.random.default_rng(seed).permutation(len(names))
    return sorted(sorted(names)[i] for i in order[:count])


#: The smallest ``--max-size``: ``reconstruct`` refuses an image under 16 pixels a side.
MIN_MAX_SIZE = 16


def _max_size(text: str) -> int:
    """``--max-size``: pixels of the larger side, at least :data:`MIN_MAX_SIZE`.

    Example:
        >>> _max_size("800")
        800
    """
    value = positive_int(text)
    if value < MIN_MAX_SIZE:
        raise argparse.ArgumentTypeError(f"must be at least {MIN_MAX_SIZE} (pixels of the larger side), got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    from kornia_fn.tools.features import add_feature_arguments
    from kornia_fn.tools.reconstruct import seed_argument

    parser = argparse.ArgumentParser(prog="kornia-fn label", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--images", type=Path, nargs="+", required=True, metavar="DIR",
                        help="image folders, one scene each")
    parser.add_argument("--model", type=Path, nargs="+", metavar="MODEL",
                        help="a COLMAP model (text or binary) per --images folder, in order: not reconstructed")
    parser.add_argument("--out", type=Path, required=True, metavar="OUT",
                        help="the output folder: train.hdf5, val.hdf5, scenes/, label.json, summary.json")
    parser.add_argument("--val", nargs="+", metavar="SCENE",
                        help=f"the scenes of val.hdf5 (unset: a seeded share of {VAL_SHARE} of the scenes, at least "
                             "one of two or more)")
    parser.add_argument("--verifier", choices=("fn", "colmap"), default=DEFAULT_VERIFIER,
                        help="the two-view verifier of the reconstructions (kornia-fn reconstruct --verifier)")
    parser.add_argument("--min-registered", type=positive_int, default=3,
                        help="refuse a scene whose model registers fewer images")
    parser.add_argument("--min-shared", type=positive_int, default=100, help="a pair's least shared 3D points")
    parser.add_argument("--max-pairs", type=positive_int, default=None,
                        help="at most this many pairs per scene (a seeded random subset)")
    add_feature_arguments(parser)
    parser.add_argument("--max-size", type=_max_size, default=None,
                        help="downscale images so that the larger side is at most this many pixels")
    parser.add_argument("--seed", type=seed_argument, default=0,
                        help="seed of COLMAP, the --max-pairs subsets, the split")
    parser.add_argument("--shared-cameras", action="store_true",
                        help="the reconstructions' images of one size and EXIF focal length (or guess) share one "
                             "camera (kornia-fn reconstruct --shared-cameras)")
    parser.add_argument("--skip-refused", action="store_true",
                        help="leave out, with a warning, a folder that does not reconstruct, registers fewer than "
                             "--min-registered images or has no covisible pair (default: refuse the run)")
    parser.add_argument("--overwrite", action="store_true", help="start afresh: remove what OUT holds of this tool")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def parse_arguments(argv: Sequence[str]) -> argparse.Namespace:
    """``kornia-fn label``'s command line as the arguments :func:`label` takes (another tool's runs of it)."""
    from kornia_fn.tools.features import check_feature_arguments

    parser = _parser()
    args = parser.parse_args(argv)
    check_feature_arguments(parser, args)
    return args


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    """What decides the reconstructions (and the features of the pairs): a rerun must give the same (``matcher``:
    None for the features' own matching, as in the states written before ``--matcher``)."""
    from kornia_fn.tools.features import matcher_setting

    settings = {key: getattr(args, key) for key in ("verifier", "features", "num_features", "max_size", "seed")}
    return {**settings, "matcher": matcher_setting(args.matcher),
            "shared_cameras": True if args.shared_cameras else None}  # None: as the states written before the flag


def _pair_settings(args: argparse.Namespace) -> dict[str, Any]:
    """What decides a scene's pairs besides its model: another value makes them again."""
    return {key: getattr(args, key) for key in ("min_shared", "max_pairs")}


def _open_state(args: argparse.Namespace) -> dict[str, Any]:
    """The state of ``OUT``: new, or the stored one when its settings are this run's."""
    out, path = args.out, args.out / STATE_FILE
    fresh = {"format": _FORMAT, "settings": _settings(args), "scenes": {}}
    if args.overwrite:
        _start_afresh(args)
        return fresh
    if not path.exists():
        present = [name for name in OUTPUTS if (out / name).exists()]
        if present:
            raise LabelError(f"{out} holds {', '.join(present)} but no {STATE_FILE} (not a kornia-fn label run's): "
                             "a run would write over them. Pass --overwrite to replace them, or give another --out")
        return fresh
    try:
        state = json.loads(path.read_text())
        if state.get("format") != _FORMAT or not isinstance(state.get("settings"), dict):
            raise ValueError("not a kornia-fn label state")
    except (ValueError, AttributeError) as error:
        raise LabelError(f"{path} is damaged or not ours ({error}); pass --overwrite to start afresh") from None
    stored, now = state["settings"], json.loads(json.dumps(_settings(args)))
    differences = [f"{key}: {stored.get(key)!r} stored, {now.get(key)!r} now"
                   for key in now if stored.get(key) != now.get(key)]
    if differences and not state.get("scenes"):  # a run that finished no scene (a refused flag): nothing to keep
        print(f"kornia-fn label: {out} holds a run of other settings ({'; '.join(differences)}) that finished no "
              "scene: starting afresh", file=sys.stderr)
        _start_afresh(args)
        return fresh
    if differences:
        raise LabelError(f"{out} holds a run of other settings ({'; '.join(differences)}): pass --overwrite to start "
                         "afresh, or give another --out")
    return state


def _start_afresh(args: argparse.Namespace) -> None:
    """Removes what ``OUT`` holds of this tool (:data:`OUTPUTS`), after refusing ``--images`` / ``--model`` folders
    inside it (the user's photos went with ``OUT/scenes``)."""
    from kornia_fn.tools.reconstruct_folder import remove_path

    removed = [(args.out / name).resolve() for name in OUTPUTS]
    for flag, paths in (("--images", args.images), ("--model", args.model or [])):
        for path in paths:
            resolved = Path(path).resolve()
            inside = next((r for r in removed if resolved == r or r in resolved.parents), None)
            if inside is not None:
                raise LabelError(f"{flag} {path} lies inside {inside}, which a fresh start of {args.out} removes: move "
                                 "the folder out of OUT, or give another --out")
    for name in OUTPUTS:
        remove_path(args.out / name)


def _read_json(path: Path) -> Optional[dict[str, Any]]:
    """A JSON object written by :func:`_write_json`; ``None`` when missing or unreadable (made again)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def _write_json(path: Path, value: Any) -> None:
    with atomic_output(path, overwrite=True) as temporary:
        temporary.write_text(json.dumps(value, indent=1) + "\n")


def _reconstruct(args: argparse.Namespace, folder: Path, out: Path) -> tuple[Path, dict[str, Any]]:
    """``kornia-fn reconstruct`` of one folder (resuming what ``out`` holds): the model folder and the summary."""
    from kornia_fn.tools import reconstruct

    argv = ["--images", str(folder), "--exhaustive", "--out", str(out), "--verifier", args.verifier,
            "--features", args.features, "--num-features", str(args.num_features), "--seed", str(args.seed)]
    argv += ["--max-size", str(args.max_size)] if args.max_size is not None else []
    argv += ["--matcher", args.matcher] if args.matcher is not None else []
    argv += ["--shared-cameras"] if args.shared_cameras else []
    argv += ["--no-progress"] if args.no_progress else []
    summary = reconstruct.run(reconstruct.parse_arguments(argv))
    return out / "sparse", summary


def _scene(args: argparse.Namespace, name: str, folder: Path, model: Optional[Path],
           state: dict[str, Any]) -> dict[str, Any]:
    """One scene's model and labelled pairs (both resumed); its summary."""
    from kornia_fn.tools.common import files_sha256
    from kornia_fn.tools.dump import colmap_model_pairs, dump

    stored = state["scenes"].get(name)
    if stored is not None and stored["images"] != str(folder.resolve()):
        raise LabelError(f"scene {name!r} of {args.out} was made from {stored['images']}, not {folder.resolve()}: "
                         "give another --out, or --overwrite")
    scene = args.out / "scenes" / name
    scene.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"images": str(folder.resolve())}
    if model is None:
        try:
            model, reconstruction = _reconstruct(args, folder, scene / "reconstruct")
        except SystemExit as error:  # reconstruct's own refusals, named for this scene
            raise LabelError(f"scene {name!r} ({folder}): {str(error.code).removeprefix('kornia-fn ')}") from None
        summary["reconstruction"] = {key: reconstruction[key] for key in
                                     ("pairs", "verified_pairs", "registered", "images", "points",
                                      "mean_reprojection_error_px")}
        if reconstruction["model"] is None:
            raise SceneRefused(f"scene {name!r}: {folder} does not reconstruct (COLMAP's mapper made no model from "
                               f"its {reconstruction['images']} images, {reconstruction['verified_pairs']} of "
                               f"{reconstruction['pairs']} pairs verified); leave the folder out")
    summary["model"] = str(model)
    try:
        poses, pairs, sizes = colmap_model_pairs(model, "covisibility", args.min_shared)
    except (InputError, FileNotFoundError) as error:
        if "reconstruction" in summary:  # this run's own model: a scene to leave out, not a user's broken file
            raise SceneRefused(f"scene {name!r}: the model reconstructed from {folder} cannot be used ({error}); "
                               "leave the folder out, or give more or other images") from None
        raise LabelError(f"scene {name!r}, --model {model}: {error}") from None
    summary["registered"] = len(poses)
    if len(poses) < args.min_registered:
        raise SceneRefused(f"scene {name!r}: the model {model} registers {len(poses)} image(s) of {folder}, fewer "
                           f"than --min-registered {args.min_registered}; leave the folder out")
    if not pairs:
        raise SceneRefused(f"scene {name!r}: no pair of the model {model} shares --min-shared {args.min_shared} "
                           "3D points; lower it, or leave the folder out")
    selected = len(pairs)
    if args.max_pairs is not None and len(pairs) > args.max_pairs:
        keep = np.sort(np.random.default_rng(args.seed).choice(len(pairs), args.max_pairs, replace=False))
        pairs = [pairs[i] for i in keep]
    model_files = sorted(path for path in model.iterdir() if path.suffix in (".bin", ".txt"))
    digest = files_sha256(model_files)
    pairs_json, pairs_file = scene / "pairs.json", scene / "pairs.hdf5"
    done = _read_json(pairs_json)
    made_from = {"model_sha256": digest, "settings": _pair_settings(args)}
    if done is None or any(done.get(key) != value for key, value in made_from.items()) or not _readable(pairs_file):
        try:
            dumped = dump(folder, poses, pairs, pairs_file, args.features, args.num_features, args.max_size,
                          progress=not args.no_progress, sizes=sizes, overwrite=True, matcher=args.matcher)
        except (InputError, FileNotFoundError) as error:
            raise LabelError(f"scene {name!r}: {error}") from None
        done = {**made_from, "selected_pairs": selected, **dumped}
        _write_json(pairs_json, done)
    summary.update({"selected_pairs": done["selected_pairs"], "pairs": done["pairs_written"],
                    "pairs_skipped": len(done["pairs_skipped"]), "mean_matches": done["mean_matches"],
                    "mean_inlier_ratio": done["mean_inlier_ratio"], "file": str(pairs_file)})
    return summary


def _readable(path: Path) -> bool:
    """Whether ``path`` is an OANet file that opens and has its groups (a damaged one is made again)."""
    from kornia_fn.data.oanet import OANetFormatError, OANetPairs, UnreadableFileError

    if not path.is_file():
        return False
    try:
        OANetPairs(path).close()
    except (OANetFormatError, UnreadableFileError, OSError):
        return False
    return True


def _write_split(path: Path, files: Sequence[Path], progress: bool) -> int:
    from kornia_fn.data.oanet import concatenate_oanet_files

    if not files:
        path.unlink(missing_ok=True)
        return 0
    return concatenate_oanet_files(path, files, progress=progress, overwrite=True)


def label(args: argparse.Namespace, warn_without_val: bool = True) -> dict[str, Any]:
    """The whole run of parsed arguments, resuming what ``OUT`` holds; returns the summary (also in
    ``OUT/summary.json``).

    Args:
        args: :func:`parse_arguments`'s.
        warn_without_val: warn on stderr when no scene goes to ``val.hdf5`` (``False``: a caller that splits the
            pairs itself, as ``kornia-fn fit -c adapt``).
    """
    missing = [str(folder) for folder in args.images if not folder.is_dir()]
    if missing:
        raise LabelError(f"--images: no folder {', '.join(missing)}")
    if args.model is not None and len(args.model) != len(args.images):
        raise LabelError(f"--model: {len(args.model)} model(s) for {len(args.images)} --images folder(s); give one "
                         "per folder, in the same order")
    names = scene_names(args.images)
    val = _val_scenes(names, args.val, args.seed)
    if args.out.exists() and not args.out.is_dir():
        raise LabelError(f"--out {args.out} is a file; give a folder")
    args.out.mkdir(parents=True, exist_ok=True)
    with locked(args.out, LOCK_FILE, _FORMAT, LabelError):
        return _label(args, names, val, warn_without_val)


def _label(args: argparse.Namespace, names: Sequence[str], val: list[str], warn_without_val: bool) -> dict[str, Any]:
    """What :func:`label` does once ``OUT`` is locked."""
    state = _open_state(args)
    _write_json(args.out / STATE_FILE, state)
    scenes: dict[str, dict[str, Any]] = {}
    left_out: dict[str, str] = {}
    for index, (name, folder) in enumerate(zip(names, args.images)):
        if not args.no_progress:
            print(f"kornia-fn label: scene {name} ({index + 1} of {len(names)})", file=sys.stderr)
        model = args.model[index] if args.model is not None else None
        try:
            scenes[name] = _scene(args, name, folder, model, state)
        except SceneRefused as refusal:
            if not args.skip_refused:
                raise
            print(f"{refusal.code} (--skip-refused: left out)", file=sys.stderr)
            left_out[name] = str(refusal.code).removeprefix("kornia-fn label: ")
            continue
        state["scenes"][name] = {"images": scenes[name]["images"], "model": scenes[name]["model"]}
        _write_json(args.out / STATE_FILE, state)
    if args.val is None:  # the share of the scenes kept
        val = _val_scenes(list(scenes), None, args.seed)
    for name, scene in scenes.items():
        scene["split"] = "val" if name in val else "train"
    if not any(scene["split"] == "train" for scene in scenes.values()):
        raise LabelError(f"no training scene is left (left out: {'; '.join(left_out.values()) or 'none'})")
    written = {split: _write_split(args.out / file, [Path(s["file"]) for s in scenes.values() if s["split"] == split],
                                   not args.no_progress)
               for split, file in (("train", TRAIN_FILE), ("val", VAL_FILE))}
    if not written["val"] and warn_without_val:
        print(f"kornia-fn label: warning: no validation scene, {VAL_FILE} is not written (validate on another "
              "scene's file)", file=sys.stderr)
    summary = {"out": str(args.out), "train": {"file": str(args.out / TRAIN_FILE), "pairs": written["train"]},
               "val": {"file": str(args.out / VAL_FILE) if written["val"] else None, "pairs": written["val"]},
               "scenes": scenes, "left_out": left_out}
    _write_json(args.out / "summary.json", summary)
    return summary


def label_quality(pairs_file: Path, records: Sequence[Mapping[str, Any]], truth: Mapping[str, Any]) -> dict[str, Any]:
    """The labels of a scene's ``pairs.hdf5`` against true cameras: each pair's rotation and translation errors
    (degrees, :func:`kornia_fn.metrics.rotation_error`, :func:`~kornia_fn.metrics.translation_error`) and the share
    of its matches whose label (:func:`kornia_fn.geometry.inlier_labels`) differs under the true pose and intrinsics.

    Args:
        pairs_file: the file (``xs`` in the model's normalized coordinates, its intrinsics in ``f1s`` ... ``cy2s``).
        records: its pairs in file order (``pairs.json``'s ``pairs``: ``{"pair": [name0, name1], ...}``).
        truth: ``{name: CameraPose}`` whose intrinsics belong to the keypoints' resolution (the image files as they
            are: a run without ``--max-size``).

    Returns:
        ``pairs`` (per pair: names, ``rotation_deg``, ``translation_deg``, ``pose_deg`` (the larger of the two,
        :func:`~kornia_fn.metrics.pose_error`), ``label_flips``, ``inliers_model``, ``inliers_truth``) and their
        medians, means and largest values.
    """
    from kornia_fn.data.oanet import SIDE_INFO_KEYS, OANetPairs
    from kornia_fn.geometry import (essential_from_pose, ground_truth_motion, inlier_labels, normalize_keypoints,
                                    symmetric_epipolar_distance)
    from kornia_fn.metrics import pose_error, rotation_error, translation_error

    data = OANetPairs(pairs_file, side_info=SIDE_INFO_KEYS)
    if len(data) != len(records):
        raise InputError(f"{pairs_file} holds {len(data)} pairs, the records {len(records)}")
    rows = []
    for index, record in enumerate(records):
        raw = {key: torch.from_numpy(value).to(torch.float64) for key, value in data.read_raw(index).items()}
        name0, name1 = record["pair"]
        R_gt, t_gt = ground_truth_motion(truth[name0].R, truth[name0].t, truth[name1].R, truth[name1].t)
        R_gt, t_gt = R_gt.to(torch.float64), t_gt.to(torch.float64).reshape(3)
        pixels = []
        for side, (f, cx, cy) in enumerate((("f1s", "cx1s", "cy1s"), ("f2s", "cx2s", "cy2s"))):
            x = raw["xs"][0, :, 2 * side:2 * side + 2]
            pixels.append(x * raw[f].reshape(2) + torch.cat([raw[cx], raw[cy]]))
        x0 = normalize_keypoints(pixels[0][None], truth[name0].K.to(torch.float64)[None])
        x1 = normalize_keypoints(pixels[1][None], truth[name1].K.to(torch.float64)[None])
        ys_truth = symmetric_epipolar_distance(x0, x1, essential_from_pose(R_gt[None], (t_gt / t_gt.norm())[None]))[0]
        model_labels, true_labels = inlier_labels(raw["ys"].reshape(-1)), inlier_labels(ys_truth)
        rows.append({"pair": [name0, name1],
                     "rotation_deg": float(rotation_error(raw["Rs"][None], R_gt[None])[0]),
                     "translation_deg": float(translation_error(raw["ts"].reshape(1, 3), t_gt[None])[0]),
                     "pose_deg": float(pose_error(raw["Rs"][None], raw["ts"].reshape(1, 3), R_gt[None], t_gt[None])[0]),
                     "label_flips": float((model_labels != true_labels).double().mean()),
                     "inliers_model": int(model_labels.sum()), "inliers_truth": int(true_labels.sum())})
    data.close()

    def stats(key: str) -> dict[str, float]:
        values = [row[key] for row in rows]
        return {"median": float(np.median(values)), "mean": float(np.mean(values)), "max": float(np.max(values))}

    return {"pairs": rows, **{key: stats(key) for key in ("rotation_deg", "translation_deg", "pose_deg", "label_flips")}}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``kornia-fn label``; returns 0; exits with one line on a refusal; 130 when interrupted (Ctrl-C)."""
    args = parse_arguments(argv)
    try:
        summary = label(args)
    except KeyboardInterrupt:
        print(f"\nkornia-fn label: interrupted; what is done is in {args.out}, a rerun with the same --out goes on "
              "from there", file=sys.stderr)
        return 130
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
