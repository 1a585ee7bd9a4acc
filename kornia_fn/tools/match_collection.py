"""``kornia-fn match --images DIR (--pairs PAIRS.txt | --exhaustive) --results RESULTS.jsonl``: a whole collection.

The two-image ``kornia-fn match`` (:mod:`kornia_fn.tools.match`) on every pair of a pair list (hloc / COLMAP
format, :func:`kornia_fn.collection.read_pairs`) or on all unordered pairs of a folder (``--exhaustive``):

1. the pairs, the cameras (``--calib``: a Middlebury ``*_par.txt`` file or a COLMAP model (text or binary) listing
   the images; without it, as for two images, each image's EXIF focal length, else approximate intrinsics with a
   warning) and the output paths are checked before any work;
2. each image's SIFT features are computed once, kept in memory while a pending pair still needs them, and
   matched per pair exactly as the two-image command does (same keypoints, same matches);
3. FNFilter runs on ``--batch-size`` pairs per forward pass, on ``--device`` at ``--precision`` (the network under
   autocast, the geometry outside it);
4. each finished pair becomes one JSON line of the results file (:class:`kornia_fn.collection.ResultsFile`),
   flushed to disk at once: a rerun skips the pairs it holds, a half-written last line from a kill is dropped and
   redone, and a file of other settings (weights, features, ``--matcher``, number of features, image size,
   calibration, precision, ``--ransac``) is refused unless ``--overwrite`` starts it afresh;
5. a summary table on stderr: pairs done / skipped / failed, median inliers and time per pair, and, when the
   poses are known, OANet's mAP@5/10/20 and the pose AUC (:func:`kornia_fn.metrics.evaluate_poses`).

A record holds ``name0``, ``name1``, ``image_sha256`` (the SHA-256 of the two image files) and what the two-image
command reports of the pair (:func:`kornia_fn.tools.common.pose_record`): ``intrinsics`` (the calibration,
``exif``, ``approximate`` or one of each),
``K0``, ``K1`` (at the resolution matched), ``num_matches``, ``num_inliers``, ``valid``, ``R``, ``t``
(``X1 = R X0 + t``), ``E``, ``F``; then ``timings`` in seconds (``features_s``: SIFT on the
images first needed by this pair, ``matching_s``, ``network_s`` and ``robust_s``: the pair's share of its batch,
``total_s``), and ``ground_truth`` (rotation / translation / pose errors in degrees) when the poses are known,
``ransac`` with ``--ransac``, ``picture`` with ``--pictures``. Then the verification decision
(:mod:`kornia_fn.sfm.verification`, the default rule, named in the header's ``info``): ``verified`` and
``verification_score`` (the ``inlier_weight``), and ``inlier_idxs``, FNFilter's robust inliers as rows
``[index in image 0's keypoints, index in image 1's]`` encoded by :func:`kornia_fn.collection.encode_indices`
(``{"dtype", "count", "base64"}``; :func:`kornia_fn.collection.record_inlier_idxs` decodes them), unless
``--no-inlier-indices``. The keypoints are those of ``--features`` / ``--num-features`` on the image at
``--max-size`` (the order SIFT gives them; ``--hloc`` and ``--database`` store them).

Outputs for structure from motion, written as each pair finishes, resumable like the results file:

- ``--database DB``: a COLMAP database (:class:`kornia_fn.sfm.database.ColmapDatabase`, as ``kornia-fn
  reconstruct`` writes it): per image a camera (``--calib``: PINHOLE; EXIF, or the approximate guess marked
  without a prior focal length: SIMPLE_PINHOLE, one focal length for the mapper to refine), its keypoints; per pair the raw matches; per verified pair the two-view geometry
  with the inlier matches, CALIBRATED (E, F, ``cam2_from_cam1``) when both images' intrinsics are known (the
  calibration or EXIF), UNCALIBRATED (F) otherwise. Cameras and keypoints are in the pixels of the image files (as
  COLMAP's extractor stores downscaled features), so that ``colmap mapper --image_path DIR`` and
  :func:`pycolmap.incremental_mapping` read it as it is.
- ``--hloc DIR``: hloc's ``features.h5`` and ``matches.h5`` (:mod:`kornia_fn.sfm.hloc`): the verified inlier
  matches only.

An existing database or hloc file is refused unless ``--overwrite`` (replace it, and start the results file afresh)
or ``--append`` (add to it: the pairs it holds are skipped, the images it holds are checked against this run's
keypoints and camera, and kept). A pair is computed when the results file or an output lacks it; it is recorded
only where it is missing. Before anything is written or deleted (:func:`~kornia_fn.tools.match_outputs.check_outputs`,
:func:`_refuse_changed_records`), a run is refused when one path is given to two outputs, when the database is in
use by another process or (``--append``) is not a COLMAP database, and when an image file changed since the results
file, the database or ``features.h5`` was written (the SHA-256 each keeps of the images, as ``kornia-fn
reconstruct`` does); a run refused at its first image removes the files it made.

With ``--devices`` / ``--num-nodes`` (:mod:`kornia_fn_training.collection`) the same rules hold and the outputs
hold the same values; process 0 writes them: the images before the pair stage, the pairs at the end, from what the
ranks spooled of each (``OutputSpool``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import statistics
import sys
import time
from collections import Counter
from collections.abc import Container, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Optional

import torch

from kornia_fn import __version__
from kornia_fn.collection import ResultsFile, encode_indices, exhaustive_pairs, list_images, read_pairs, read_results
from kornia_fn.errors import ChangedImagesError, InputError
from kornia_fn.io import CameraPose, scale_intrinsics
from kornia_fn.matching import concat_matches, match_features
from kornia_fn.progress import progress
from kornia_fn.ransac import poselib_processes
from kornia_fn.sfm.pairs import PairResult
from kornia_fn.sfm.verification import (VerificationConfig, decide, distinct_matches, distinct_support_of_matches,
                                        panoramic_pairs, verification_scores)
from kornia_fn.tools import device_and_precision, network_autocast
from kornia_fn.tools.common import (
    calibration_sha256,
    ImageHashes,
    MatchError,
    SFM_DISTINCT_ITERATIONS,
    calibration_cameras,
    in_file_pixels,
    camera_motion,
    check_picture_path,
    distinct_support_setting,
    early_decision_iterations,
    full_size,
    intrinsics_label,
    load_filter,
    load_image,
    picture_title,
    pose_record,
    screen_accept,
    uncalibrated_intrinsics,
    warn_approximate,
    warn_off_centre,
    weights_sha256,
)
from kornia_fn.tools.features import (FeatureCache, ImageFeatures, Loader, load_detector, load_matcher,
                                      matcher_setting, synchronize)
from kornia_fn.tools.match_outputs import MatchOutputs, check_outputs, refuse_colliding_names
from kornia_fn.viz import draw_matches, ground_truth_inliers

__all__ = ["format_summary", "picture_name", "run", "summarize"]

Pair = tuple[str, str]

#: The calibration of a run without ``--calib``, in its results file: each image's EXIF focal length, else the guess
#: of :func:`kornia_fn.matching.approximate_intrinsics` (each record's ``intrinsics`` says which).
UNCALIBRATED = "exif, else approximate"


def picture_name(name0: str, name1: str) -> str:
    """The file name of a pair's picture in ``--pictures``: both names without extension, ``/`` as ``-``.

    Example:
        >>> picture_name("seq/a.jpg", "b.png")
        'seq-a__b.png'
    """
    def stem(name: str) -> str:
        return str(Path(name).with_suffix("")).replace("/", "-").replace("\\", "-")

    return f"{stem(name0)}__{stem(name1)}.png"


def image_loader(folder: Path, max_size: Optional[int]) -> Loader:
    """How the collection reads an image for :class:`~kornia_fn.tools.features.FeatureCache`: as the two-image
    command does, then OpenCV's BGR to gray (:func:`kornia_fn.tools.common.load_image` with ``gray``), so that both
    find the same keypoints."""

    def load(name: str) -> tuple[Any, tuple[float, float], tuple[int, int]]:
        gray, sx, sy = load_image(folder / name, max_size, gray=True)
        return gray, (sx, sy), full_size(gray.shape[:2], sx, sy)

    return load


def _networks(fn: torch.nn.Module) -> list[torch.nn.Module]:
    """The networks ``fn`` may run: :class:`FNFilter`'s ``model`` and, ``pretrained=True`` (``auto``), its
    ``side_model`` (one of the two runs per call, chosen by the inputs)."""
    networks = [getattr(fn, name, None) for name in ("model", "side_model")]
    return [network for network in networks if isinstance(network, torch.nn.Module)]


@contextlib.contextmanager
def _network_clock(modules: Sequence[torch.nn.Module], device: torch.device) -> Iterator[list[float]]:
    """Seconds spent in the forward calls of ``modules`` (the networks alone, inside FNFilter), appended to the
    list; every network FNFilter holds is hooked (see :func:`_networks`), whichever one a call picks."""
    spent: list[float] = []
    begin: list[float] = []

    def before(*_: Any) -> None:
        synchronize(device)
        begin.append(time.perf_counter())

    def after(*_: Any) -> None:
        synchronize(device)
        spent.append(time.perf_counter() - begin.pop())

    handles = [hook for module in modules
               for hook in (module.register_forward_pre_hook(before), module.register_forward_hook(after))]
    try:
        yield spent
    finally:
        for handle in handles:
            handle.remove()


def _cameras(path: Path, names: Sequence[str], flag: str) -> dict[str, CameraPose]:
    """The camera of every image in ``names`` from a par file or COLMAP model, intrinsics checked."""
    if path.suffix.lower() == ".json":
        raise MatchError(f"{flag} {path}: a JSON calibration describes two images; for --images give a Middlebury "
                         "*_par.txt file or a COLMAP model folder (text or binary) that lists the images")
    return calibration_cameras(path, names)


def _ground_truth(cameras: Mapping[str, CameraPose], pairs: Sequence[Pair], path: Path) -> dict[Pair, tuple]:
    """The motion ``X1 = R X0 + t`` of every pair, checked (a zero baseline has no pose to compare with)."""
    return {(name0, name1): camera_motion(cameras, name0, name1, path) for name0, name1 in pairs}


def _check_usage(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    if args.image0 is not None:
        parser.error("give either two images (IMG0 IMG1) or a collection (--images DIR), not both")
    if args.pairs is not None and args.exhaustive:
        parser.error("--pairs and --exhaustive exclude each other: give a pair list, or match every pair of --images")
    if args.pairs is None and not args.exhaustive:
        parser.error("--images needs the pairs: --pairs PAIRS.txt (one 'name0 name1' per line) or --exhaustive")
    if args.results is None:
        parser.error("--images needs --results RESULTS.jsonl: the file of one record per pair (a rerun resumes it)")
    if args.out is not None:
        parser.error("--out draws one pair; with --images give --pictures DIR (one picture per pair)")
    if args.K0 or args.K1:
        parser.error("--K0/--K1 describe two images; with --images give --calib (a Middlebury *_par.txt file or a "
                     "COLMAP model, text or binary), or nothing for approximate intrinsics")
    if args.append and args.database is None and args.hloc is None:
        parser.error("--append adds to an existing --database or --hloc folder: give one of them")
    if args.append and args.overwrite:
        parser.error("--append (add to the existing --database / --hloc files) and --overwrite (replace them and "
                     "start --results afresh) exclude each other")


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Match the collection of ``args`` (the options of ``kornia-fn match``); returns 0, or 1 if pairs failed.

    Raises:
        SystemExit: a usage error (exit code 2) or a :class:`~kornia_fn.tools.common.MatchError` naming the file,
            line or setting at fault, before any feature is computed.
    """
    _check_usage(args, parser)
    try:
        return _run(args)
    except InputError as error:  # a pair list, results file, calibration or device the user gave
        raise MatchError(str(error)) from None


def _run(args: argparse.Namespace) -> int:
    began = time.perf_counter()
    device, amp = device_and_precision(args)
    folder: Path = args.images
    if args.exhaustive:
        pairs = exhaustive_pairs(list_images(folder), f"--images {folder}")
    else:
        if not folder.is_dir():
            raise MatchError(f"--images: no folder {folder}")
        pairs = read_pairs(args.pairs, folder)
    names = sorted({name for pair in pairs for name in pair})
    cameras = _cameras(args.calib, names, "--calib") if args.calib is not None else None
    truth_source = args.gt if args.gt is not None else args.calib
    truth = None
    if truth_source is not None:
        truth_cameras = cameras if args.gt is None else _cameras(args.gt, names, "--gt")
        truth = _ground_truth(truth_cameras, pairs, truth_source)
    if args.pictures is not None and args.pictures.exists() and not args.pictures.is_dir():
        raise MatchError(f"--pictures {args.pictures} is a file; give a folder for the pictures")
    if args.pictures is not None and args.pictures.exists() and os.path.samefile(args.pictures, folder):
        raise MatchError(f"--pictures {args.pictures} is the --images folder: the next run would read the pictures "
                         "as photos; give another folder, e.g. a subfolder of it")
    accept = screen_accept(early_decision_iterations(args), args.calib is not None)  # --calib: every image's camera
    fn, weights = load_filter(args.pretrained, args.max_iterations, args.workers, early_decision_iterations(args),
                              accept)
    fn = fn.to(device)
    # LightGlue's or ALIKED's weights missing: told before any file is written
    load_matcher(args.features, args.matcher)
    load_detector(args.features, args.num_features)
    settings = {
        "weights_sha256": weights_sha256(weights),
        "max_iterations": args.max_iterations,  # None (PoseLib's own) as in the files written before the flag
        # None: off, as in the files written before the flags
        "screen_iterations": early_decision_iterations(args) or None,
        "screen_accept": accept or None,
        # None: as the files written before the search of the distinctive matches and its bound
        "distinct_iterations": SFM_DISTINCT_ITERATIONS,
        "min_distinct_inliers": VerificationConfig().min_distinct_inliers,
        "distinct_support": distinct_support_setting(args.early_decision),
        "features": args.features,
        "matcher": matcher_setting(args.matcher),  # None (the features' own) as in the files written before the flag
        "num_features": args.num_features,
        "max_size": args.max_size,
        "calibration_sha256": calibration_sha256(args.calib) if args.calib is not None else UNCALIBRATED,
        "ground_truth_sha256": calibration_sha256(args.gt) if args.gt is not None else None,
        "precision": args.precision,
        "ransac": args.ransac,
    }
    info = {"weights": weights, "calibration": str(args.calib) if args.calib is not None else UNCALIBRATED,
            "ground_truth": str(truth_source) if truth_source is not None else None, "images": str(folder),
            "pairs": str(args.pairs) if args.pairs is not None else "exhaustive", "device": str(device),
            "kornia_fn": __version__, "torch": torch.__version__}
    info["verification"] = _VERIFICATION_RULE
    creating = args.overwrite or not (args.results.exists() or args.results.is_symlink())
    picture_paths(args, pairs, creating)  # every output checked before the results file is written
    hashes = ImageHashes(folder, names)
    check_outputs(args, hashes, names, pairs)
    _refuse_changed_records(args, pairs, hashes)
    if any(getattr(args, name) is not None for name in ("devices", "num_nodes", "strategy", "accelerator")):
        try:  # Lightning: only with these options
            from kornia_fn_training.collection import match_distributed
        except ImportError as error:
            raise MatchError(f"--devices / --num-nodes / --strategy / --accelerator run the pairs in Lightning's "
                             f"Trainer, which does not import here ({error}): pip install 'kornia-fn[train]'") from None

        return match_distributed(args, fn, amp, pairs, settings, info, cameras, truth, began)
    with ResultsFile(args.results, settings, overwrite=args.overwrite, info=info) as results, \
            _discarded_if_refused(results):
        if results.dropped is not None:
            print(f"kornia-fn match: {args.results}: {results.dropped} (a run was killed while writing it): "
                  "dropped, its pair is redone", file=sys.stderr)
        with MatchOutputs(args, hashes) as outputs:
            pending = [pair for pair in pairs if pair not in results.done or not outputs.has_pair(pair)]
            skipped = len(pairs) - len(pending)
            if skipped:
                holders = " and ".join([str(args.results), *outputs.names])
                print(f"kornia-fn match: {holders} {'hold' if outputs.names else 'holds'} {skipped} of the "
                      f"{len(pairs)} pairs already: skipping them, {len(pending)} to go (--overwrite starts afresh)",
                      file=sys.stderr)
            pictures = picture_paths(args, [pair for pair in pending if pair not in results.done], results.created)
            failed: list[tuple[Pair, str]] = []
            job = PairJob(args, fn, device, amp, cameras, truth, results, pictures, failed, outputs, hashes)
            try:
                job.run(pending)
            except KeyboardInterrupt:
                rerun = ("the same command with --append (not --overwrite, which starts afresh) goes on from there"
                         if outputs.names and not args.append else "a rerun goes on from there")
                print(f"\nkornia-fn match: interrupted; {len(results.done)} pair(s) are in {args.results}"
                      f"{' and ' + ' and '.join(outputs.names) if outputs.names else ''}, {rerun}", file=sys.stderr)
                return 130
        records = [results.done[pair] for pair in pairs if pair in results.done]
    summary = summarize(records, done=len(pending) - len(failed), skipped=skipped, failed=len(failed),
                        wall_s=time.perf_counter() - began)
    if failed:
        reasons = "; ".join(f"{a} {b}: {reason}" for (a, b), reason in failed[:5])
        print(f"kornia-fn match: {len(failed)} pair(s) failed and are not recorded (a rerun retries them): {reasons}"
              + (" ..." if len(failed) > 5 else ""), file=sys.stderr)
    print(format_summary(summary, args.results), file=sys.stderr)
    return 1 if failed else 0


@contextlib.contextmanager
def _discarded_if_refused(results: ResultsFile) -> Iterator[None]:
    """A results file this run created is removed when the run fails before its first record (a refused image
    of ``--append``): no header-only file is left behind."""
    try:
        yield
    except BaseException:
        results.discard()
        raise


def _refuse_changed_records(args: argparse.Namespace, pairs: Sequence[Pair], hashes: Mapping[str, Optional[str]]
                            ) -> None:
    """Refuses to resume a results file whose records of this run's pairs are of image files changed since (their
    ``image_sha256``), or of unknown files (records of an older version, without hashes); reads, writes nothing.

    A file that cannot be read as ours is left to :class:`~kornia_fn.collection.ResultsFile`, which names the fault.
    """
    if args.overwrite or not args.results.is_file():
        return
    try:
        _, records = read_results(args.results)
    except (InputError, OSError):
        return
    wanted, changed, unknown = set(pairs), set(), set()
    for record in records:
        pair = (record["name0"], record["name1"])
        stored = record.get("image_sha256")
        if pair not in wanted:
            continue
        if not isinstance(stored, list) or len(stored) != 2:
            unknown.update(pair)
            continue
        changed.update(name for name, sha in zip(pair, stored) if hashes[name] not in (None, sha))
    advice = "pass --overwrite to start it afresh, or give another --results file"
    if changed:
        raise ChangedImagesError(str(args.results), sorted(changed), advice)
    if unknown:
        listed = sorted(unknown)
        raise MatchError(f"{args.results} holds records of {', '.join(listed[:5])}"
                         f"{f' and {len(listed) - 5} more' if len(listed) > 5 else ''} without the images' SHA-256 "
                         f"(written by an older version): whether those images changed since cannot be told: {advice}")


#: The verification decision of the records' ``verified``: :mod:`kornia_fn.sfm.verification`'s default rule.
_VERIFICATION_RULE = dataclasses.asdict(VerificationConfig())


def picture_paths(args: argparse.Namespace, pending: Sequence[Pair], created: bool) -> dict[Pair, Path]:
    """Where each pending pair's picture goes, checked before the work.

    An existing picture is replaced with ``--overwrite``, or when the results file is resumed: a picture of a pair
    the file does not hold yet is then one the killed run drew before it could record the pair.
    """
    if args.pictures is None:
        return {}
    refuse_colliding_names(pending, picture_name, "--pictures")
    paths = {pair: args.pictures / picture_name(*pair) for pair in pending}
    replace = args.overwrite or not created
    existing = [str(path) for path in paths.values() if path.exists()]
    if existing and not replace:
        raise MatchError(f"--pictures: {len(existing)} picture(s) exist already ({', '.join(existing[:3])}"
                         f"{' ...' if len(existing) > 3 else ''}); pass --overwrite to replace them")
    for path in list(paths.values())[:1]:
        check_picture_path(path, overwrite=True, flag="--pictures")
    return paths


class PreparedPair(NamedTuple):
    pair: Pair
    matches: dict[str, torch.Tensor]
    K0: torch.Tensor
    K1: torch.Tensor
    intrinsics: str
    features_s: float
    matching_s: float
    calibrated: bool  # both images' intrinsics known (the calibration or EXIF), not guessed


class ImageCameras:
    """The intrinsics of each image file of a run and where they come from: the calibration, else as the two-image
    command does, EXIF, else approximate (:func:`kornia_fn.tools.common.uncalibrated_intrinsics`; the first guess
    warns, once a run).

    Args:
        args: the options of ``kornia-fn match`` (``--calib``, ``--images``).
        cameras: the calibration's cameras, or ``None``.
    """

    def __init__(self, args: argparse.Namespace, cameras: Optional[Mapping[str, CameraPose]]) -> None:
        self.args, self.cameras = args, cameras
        self.uncalibrated: dict[str, tuple[torch.Tensor, str]] = {}  # by image: EXIF, else approximate intrinsics
        self.warned = False
        self.checked: dict[str, torch.Tensor] = {}  # K in the file's pixels, of the images checked

    def __call__(self, name: str, image: ImageFeatures) -> tuple[torch.Tensor, str]:
        """``K`` of the image file ``name`` (its features give its size) and its source: the ``--calib`` path,
        ``"exif"`` or ``"approximate"``."""
        if self.cameras is not None:
            if name not in self.checked:  # once per image: its features give its size
                self.checked[name] = in_file_pixels(self.cameras[name].K, self.args.calib, name, image.size)
                warn_off_centre("match", "--calib", [(name, self.checked[name], image.size)])
            return self.checked[name], str(self.args.calib)
        if name not in self.uncalibrated:
            K, source = self.uncalibrated[name] = uncalibrated_intrinsics(self.args.images / name, image.size)
            if source == "approximate" and not self.warned:
                self.warned = True
                warn_approximate("--calib", [name], K, " (and for any other image without one: see the records' "
                                 "\"intrinsics\")")
        return self.uncalibrated[name]


class PairJob:
    """The loop over the pending pairs: features once per image, batches through FNFilter, one record per pair."""

    def __init__(self, args: argparse.Namespace, fn: torch.nn.Module, device: torch.device,
                 amp: Optional[torch.dtype], cameras: Optional[Mapping[str, CameraPose]],
                 truth: Optional[Mapping[Pair, tuple]], results: ResultsFile, pictures: Mapping[Pair, Path],
                 failed: list, outputs: Optional[MatchOutputs] = None,
                 hashes: Optional[Mapping[str, Optional[str]]] = None) -> None:
        self.args, self.fn, self.device, self.amp = args, fn, device, amp
        self.outputs = outputs if outputs is not None and outputs.names else None  # --database / --hloc
        self.truth, self.results, self.pictures, self.failed = truth, results, pictures, failed
        self.replace_pictures = args.overwrite or not results.created
        self.recorded: Container[Pair] = results.done  # recorded already: computed for an output only, if pending
        self.camera = ImageCameras(args, cameras)
        self.hashes = hashes if hashes is not None else ImageHashes(args.images)  # each image's file SHA-256
        self.lightglue = load_matcher(args.features, args.matcher, device)  # --matcher lightglue's network, or None

    def run(self, pending: Sequence[Pair]) -> None:
        uses = Counter(name for pair in pending for name in pair)
        self.features = FeatureCache(image_loader(self.args.images, self.args.max_size), self.args.features,
                                     self.args.num_features, self.device, uses)
        batch: list[Pair] = []
        bar = not self.args.no_progress and bool(pending)
        with poselib_processes(self.args.workers):  # one pool for the pair stage, not one per batch
            for pair in progress(pending, len(pending), "kornia-fn match", enabled=bar):
                batch.append(pair)
                if len(batch) == self.args.batch_size:
                    self.batch(batch)
                    batch = []
            if batch:
                self.batch(batch)

    def _intrinsics(self, name: str, image: ImageFeatures) -> tuple[torch.Tensor, str]:
        """``K`` of an image at the resolution matched and where it comes from (:class:`ImageCameras`); the image
        goes into the ``--database`` / ``--hloc`` outputs on the way."""
        K, source = self.camera(name, image)
        if self.outputs is not None:
            self.outputs.add_image(name, image, K, source)
        return scale_intrinsics(K, *image.scale), source

    def _prepare(self, pair: Pair) -> Optional[PreparedPair]:
        try:
            (image0, seconds0), (image1, seconds1) = self.features.get(pair[0]), self.features.get(pair[1])
        except (MatchError, FileNotFoundError) as error:  # an unreadable or too small image: this pair fails
            self.failed.append((pair, str(error).removeprefix("kornia-fn match: ")))
            self._release(pair)
            return None
        begin = time.perf_counter()
        with torch.inference_mode():
            matches = match_features(self.args.features, image0.keypoints, image0.descriptors, image1.keypoints,
                                     image1.descriptors, self.lightglue, image0.hw, image1.hw)
        synchronize(self.device)
        (K0, source0), (K1, source1) = self._intrinsics(pair[0], image0), self._intrinsics(pair[1], image1)
        return PreparedPair(pair, {k: v.float() if v.is_floating_point() else v for k, v in matches.items()},
                            K0, K1, intrinsics_label(source0, source1), seconds0 + seconds1,
                            time.perf_counter() - begin, "approximate" not in (source0, source1))

    def _release(self, pair: Pair) -> None:
        self.features.release(pair)

    def batch(self, pairs: Sequence[Pair]) -> None:
        """One FNFilter pass over ``pairs``: their features and matches, the verdicts recorded and written in the
        pairs' order (the distributed path, ``training/collection.py``, calls it per batch of its rank); with
        ``--early-decision`` the pairs rejected before the network (:meth:`_before_network`) are left out of it."""
        self.features.prefetch((name for pair in pairs for name in pair), self.args.workers)
        prepared = [item for item in map(self._prepare, pairs) if item is not None]
        early = self._before_network(prepared) if prepared and self.args.early_decision else {}
        searched = [item for item in prepared if item.pair not in early]
        verdicts = self._network_verdicts(searched) if searched else {}
        if verdicts is None:  # FNFilter refused the batch: its pairs failed
            verdicts, prepared = {}, [item for item in prepared if item.pair in early]
        for item in prepared:
            if item.pair in early:
                support, seconds = early[item.pair]
                count = item.matches["idxs"].shape[0]
                self._record(item, _without_network(count), torch.ones(count, dtype=torch.bool), 0, 0.0, seconds,
                             False, 0.0, before_network=support)
            else:
                self._record(item, *verdicts[item.pair])
            self._release(item.pair)

    def _network_verdicts(self, prepared: Sequence[PreparedPair]) -> Optional[dict[Pair, tuple]]:
        """FNFilter on ``prepared`` and the decision: :meth:`_record`'s arguments after the item, per pair; ``None``
        when FNFilter refuses the batch (its pairs are failed and released)."""
        data = concat_matches([item.matches for item in prepared])
        K0 = torch.stack([item.K0 for item in prepared]).float().to(self.device)
        K1 = torch.stack([item.K1 for item in prepared]).float().to(self.device)
        begin = time.perf_counter()
        try:
            with torch.inference_mode(), _network_clock(_networks(self.fn), self.device) as network:
                with network_autocast(self.device, self.amp):
                    out = self.fn({**data, "K0": K0, "K1": K1})
                synchronize(self.device)
        except InputError as error:
            for item in prepared:
                self.failed.append((item.pair, str(error)))
                self._release(item.pair)
            return None
        total = time.perf_counter() - begin
        network_s = sum(network) / len(prepared)
        robust_s = max(total - sum(network), 0.0) / len(prepared)
        out = {key: value.cpu() if isinstance(value, torch.Tensor) else value for key, value in out.items()}
        batch_indexes = data["batch_indexes"].cpu()
        scores = verification_scores(out, batch_indexes, distinct=distinct_matches(data))
        verified, score = decide(scores, out["valid"])
        panoramic = panoramic_pairs(scores, out)
        return {item.pair: (out, batch_indexes == b, b, network_s, robust_s, bool(verified[b]), float(score[b]),
                            bool(panoramic[b])) for b, item in enumerate(prepared)}

    def _before_network(self, prepared: Sequence[PreparedPair]) -> dict[Pair, tuple[int, float]]:
        """``--early-decision``: the pairs whose distinctive matches hold no geometry of the distinctive inliers a
        verified pair needs (:func:`~kornia_fn.sfm.verification.distinct_support_of_matches`), with that support and
        the seconds of its search per pair: not verified, without FNFilter. A learned matcher's matches have no ratio
        test to decide by: none."""
        begin = time.perf_counter()
        support = distinct_support_of_matches([item.matches for item in prepared],
                                              torch.stack([item.K0 for item in prepared]),
                                              torch.stack([item.K1 for item in prepared]))
        if support is None:
            return {}
        seconds = (time.perf_counter() - begin) / len(prepared)
        bound = VerificationConfig().min_distinct_inliers
        return {item.pair: (found, seconds) for item, found in zip(prepared, support.tolist()) if found < bound}

    def _record(self, item: PreparedPair, out: Mapping[str, torch.Tensor], rows: torch.Tensor, b: int,
                network_s: float, robust_s: float, verified: bool, score: float, panoramic: bool = False,
                before_network: Optional[int] = None) -> None:
        name0, name1 = item.pair
        kp0, kp1 = item.matches["keypoints0"].cpu(), item.matches["keypoints1"].cpu()
        pair = {key: out[key][b] for key in ("valid", "E", "F", "R", "t", "no_parallax") if key in out}
        inliers = pair["inliers"] = out["inliers"][rows]
        idxs = item.matches["idxs"].cpu()
        if self.outputs is not None:  # the outputs first: the record is what says the pair is done
            result = PairResult(name0, name1, idxs, inliers, bool(pair["valid"]), verified, score, {}, pair["E"],
                                pair["F"], pair["R"], pair["t"], panoramic, before_network is not None)
            self.outputs.add_pair(result, out["weights"][rows], item.calibrated)
        if item.pair in self.recorded:  # computed for an output that lacked it; recorded already
            return
        timings = {"features_s": item.features_s, "matching_s": item.matching_s, "network_s": network_s,
                   "robust_s": robust_s}
        begin = time.perf_counter()
        record: dict[str, Any] = {"name0": name0, "name1": name1,
                                  "image_sha256": [self.hashes[name0], self.hashes[name1]], **pose_record(
            pair, kp0, kp1, item.K0, item.K1, item.intrinsics, self.truth[item.pair] if self.truth else None,
            self.args.ransac)}
        if self.args.ransac:  # the record's other values are a few lists: the time is OpenCV RANSAC's
            timings["ransac_s"] = time.perf_counter() - begin
        record["verified"] = verified
        record["verification_score"] = round(score, 4)
        if before_network is not None:  # rejected before FNFilter ran: the support of its distinctive matches
            record["before_network"] = {"distinct_support": before_network}
        if not self.args.no_inlier_indices:
            record["inlier_idxs"] = encode_indices(idxs[inliers])
        timings["total_s"] = sum(timings.values())
        record["timings"] = {key: round(value, 6) for key, value in timings.items()}
        if item.pair in self.pictures:
            path = self.pictures[item.pair]
            image0, _, _ = load_image(self.args.images / name0, self.args.max_size)
            image1, _, _ = load_image(self.args.images / name1, self.args.max_size)
            truth = self.truth[item.pair] if self.truth else None
            labels = None if truth is None else ground_truth_inliers(kp0, kp1, item.K0, item.K1, *truth)
            draw_matches(image0, image1, kp0.numpy(), kp1.numpy(), inliers.numpy(), path,
                         overwrite=self.replace_pictures, labels=labels, F=pair["F"],
                         epipolar_lines=self.args.epipolar_lines if bool(pair["valid"]) else 0,
                         title=picture_title(name0, name1, record.get("ground_truth")))
            record["picture"] = str(path)
        self.results.append(record)


def _without_network(num_matches: int) -> dict[str, torch.Tensor]:
    """The FNFilter output of one pair rejected before the network: no fit, no inliers, no weights."""
    nan = torch.full((1, 3, 3), torch.nan)
    return {"valid": torch.zeros(1, dtype=torch.bool), "E": nan, "F": nan.clone(), "R": nan.clone(),
            "t": torch.full((1, 3, 1), torch.nan), "no_parallax": torch.zeros(1, dtype=torch.bool),
            "inliers": torch.zeros(num_matches, dtype=torch.bool), "weights": torch.zeros(num_matches)}


def _median(values: Sequence[float]) -> Optional[float]:
    return float(statistics.median(values)) if values else None


def summarize(records: Sequence[Mapping[str, Any]], done: int, skipped: int, failed: int,
              wall_s: float) -> dict[str, Any]:
    """The summary of a run over the records of its pairs (those done now and those skipped).

    Args:
        records: the records of the run's pairs, from the results file.
        done: pairs computed in this run.
        skipped: pairs the results file held already.
        failed: pairs that failed in this run (not recorded).
        wall_s: the run's wall time in seconds.

    Returns:
        ``pairs``, ``done``, ``skipped``, ``failed``, ``valid``, ``verified`` (of ``verified_of``, the records with
        the decision: those of earlier versions lack it), ``before_network`` (the records rejected before the
        network, ``--early-decision``), ``median_inliers``, ``median_s_per_pair`` (the
        records' ``total_s``), ``median_features_s`` / ``median_network_s`` / ``median_robust_s``, ``wall_s`` and,
        when the records hold ground truth, the pose summary of :func:`kornia_fn.metrics.evaluate_poses` under
        ``poses`` (``mAP@5``, ``AUC@5``, ... as fractions) over the records with ground truth.

    Example:
        >>> record = {"num_inliers": 40, "valid": True, "timings": {"total_s": 0.5},
        ...           "ground_truth": {"pose_error_deg": 3.0}}
        >>> s = summarize([record, {**record, "ground_truth": {"pose_error_deg": 12.0}}], 2, 0, 0, 1.5)
        >>> s["median_inliers"], s["poses"]["mAP@5"], s["poses"]["mAP@20"]
        (40.0, 0.5, 0.75)
    """
    from kornia_fn.metrics import evaluate_poses

    def timing(key: str) -> Optional[float]:
        return _median([r["timings"][key] for r in records if key in r.get("timings", {})])

    summary: dict[str, Any] = {
        "pairs": done + skipped + failed, "done": done, "skipped": skipped, "failed": failed,
        "valid": sum(bool(r["valid"]) for r in records), "recorded": len(records),
        "verified": sum(bool(r.get("verified")) for r in records),
        "verified_of": sum("verified" in r for r in records),
        "before_network": sum("before_network" in r for r in records),
        "median_inliers": _median([r["num_inliers"] for r in records]),
        "median_s_per_pair": timing("total_s"), "median_features_s": timing("features_s"),
        "median_network_s": timing("network_s"), "median_robust_s": timing("robust_s"),
        "wall_s": wall_s,
    }
    errors = [r["ground_truth"]["pose_error_deg"] for r in records if r.get("ground_truth") is not None]
    if errors:
        summary["poses"] = evaluate_poses(torch.tensor(errors, dtype=torch.float64))
        summary["poses_of"] = len(errors)
    return summary


def format_summary(summary: Mapping[str, Any], results: Optional[Path] = None) -> str:
    """The summary of :func:`summarize` as a small two-column table (what ``kornia-fn match`` prints on stderr)."""
    def seconds(value: Optional[float]) -> str:
        return "-" if value is None else f"{value:.3f} s"

    rows = [
        ("pairs", f"{summary['pairs']}"),
        ("done", f"{summary['done']}"),
        ("skipped", f"{summary['skipped']} (in the results file already)"),
        ("failed", f"{summary['failed']}"),
        ("valid poses", f"{summary['valid']} of {summary['recorded']} recorded"),
        *([("verified pairs", f"{summary['verified']} of {summary['verified_of']} recorded with the decision")]
          if summary.get("verified_of") else []),
        *([("before the network", f"{summary['before_network']} rejected (--early-decision: their distinctive "
                                  "matches hold no geometry of 10)")] if summary.get("before_network") else []),
        ("median inliers", "-" if summary["median_inliers"] is None else f"{summary['median_inliers']:.0f}"),
        ("median time / pair", f"{seconds(summary['median_s_per_pair'])} (features "
                               f"{seconds(summary['median_features_s'])}, network "
                               f"{seconds(summary['median_network_s'])}, robust "
                               f"{seconds(summary['median_robust_s'])})"),
    ]
    if "poses" in summary:
        poses = summary["poses"]
        rows += [
            ("mAP@5 / 10 / 20", " / ".join(f"{100 * poses[f'mAP@{k}']:.1f}" for k in (5, 10, 20))
             + f" %  ({summary['poses_of']} pairs with ground truth)"),
            ("AUC@5 / 10 / 20", " / ".join(f"{100 * poses[f'AUC@{k}']:.1f}" for k in (5, 10, 20)) + " %"),
            ("median pose error", f"{poses['median_error']:.2f} deg"),
        ]
    rows.append(("wall time", f"{summary['wall_s']:.1f} s"))
    width = max(len(key) for key, _ in rows)
    title = "kornia-fn match summary" + (f" ({results})" if results is not None else "")
    return "\n".join([title] + [f"  {key:<{width}}  {value}" for key, value in rows])

