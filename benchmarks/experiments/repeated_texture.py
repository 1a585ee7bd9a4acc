"""A collection without ground truth scored against COLMAP's own model of it (docs/sfm.md, "Repeated texture").

    python benchmarks/experiments/repeated_texture.py --images ../shared/data/collections/kitchen/images \
        --work /tmp/repeated_texture

Runs COLMAP's own pipeline (pycolmap: its SIFT, exhaustive matching, verification, the incremental mapper; EXIF or
guessed intrinsics, refined) at its default number of features, whose model is the reference, and at
``--colmap-features`` (2,000: the count of ``kornia-fn reconstruct``'s SIFT), then ``kornia-fn reconstruct`` with
its defaults (``--extra``: more of its arguments). Per pipeline: the verified pairs, how many of them are wrong (the
median Sampson distance of their inlier matches under the reference's relative pose above ``--wrong-px``), the
registered images and their median rotation error against the reference after the similarity alignment
(:func:`kornia_fn.sfm.evaluation.evaluate_reconstruction`). A pair whose image the reference did not register is not
scored. A one-off experiment of 2026-12-25, not a benchmark: the reference is COLMAP's, not the truth.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
import pycolmap

from kornia_fn.sfm.evaluation import evaluate_reconstruction, reconstruction_cameras
from kornia_fn.tools import reconstruct


def colmap_own(images: Path, work: Path, features: int | None) -> Path:
    """COLMAP's own pipeline into ``work``; returns the folder of its largest model."""
    shutil.rmtree(work, ignore_errors=True)
    (work / "sparse").mkdir(parents=True)
    extraction = pycolmap.FeatureExtractionOptions()
    if features is not None:
        extraction.sift.max_num_features = features
    database = work / "database.db"
    pycolmap.extract_features(str(database), str(images), extraction_options=extraction, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(str(database), device=pycolmap.Device.cpu)
    models = pycolmap.incremental_mapping(str(database), str(images), str(work / "sparse"),
                                          pycolmap.IncrementalPipelineOptions())
    best = max(models, key=lambda index: models[index].num_reg_images())
    return work / "sparse" / str(best)


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _pose(image) -> tuple[np.ndarray, np.ndarray]:
    pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    return pose.rotation.matrix(), pose.translation


def pair_errors(database: Path, reference) -> list[float]:
    """Per verified pair of ``database`` whose images ``reference`` registered: the median Sampson distance (pixels)
    of its inlier matches under the reference's relative pose."""
    registered = {image.name: image for image in reference.images.values() if image.has_pose}
    db = pycolmap.Database.open(str(database))
    try:
        names = {image.image_id: image.name for image in db.read_all_images()}
        errors = []
        for a in names:
            for b in names:
                if a >= b or not db.exists_two_view_geometry(a, b):
                    continue
                matches = db.read_two_view_geometry(a, b).inlier_matches
                if not len(matches) or names[a] not in registered or names[b] not in registered:
                    continue
                errors.append(median_sampson_px(reference, registered[names[a]], registered[names[b]],
                                                db.read_keypoints(a)[matches[:, 0], :2],
                                                db.read_keypoints(b)[matches[:, 1], :2]))
        return errors
    finally:
        db.close()


def median_sampson_px(reference, image_a, image_b, x_a: np.ndarray, x_b: np.ndarray) -> float:
    """The median Sampson distance (pixels) of matches ``x_a`` -> ``x_b`` (COLMAP's pixels: centres at 0.5) under
    the relative pose of two images of ``reference``."""
    camera_a, camera_b = reference.cameras[image_a.camera_id], reference.cameras[image_b.camera_id]
    h_a = np.c_[camera_a.cam_from_img(x_a), np.ones(len(x_a))]
    h_b = np.c_[camera_b.cam_from_img(x_b), np.ones(len(x_b))]
    (R_a, t_a), (R_b, t_b) = _pose(image_a), _pose(image_b)
    R = R_b @ R_a.T
    t = t_b - R @ t_a
    E = _skew(t / np.linalg.norm(t)) @ R
    Ex, Etx = h_a @ E.T, h_b @ E
    sampson = np.sqrt(np.sum(h_b * Ex, 1) ** 2 / (Ex[:, 0] ** 2 + Ex[:, 1] ** 2 + Etx[:, 0] ** 2 + Etx[:, 1] ** 2))
    return float(np.median(sampson) * 0.5 * (camera_a.mean_focal_length() + camera_b.mean_focal_length()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=Path, required=True)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--colmap-features", type=int, default=2000)
    parser.add_argument("--wrong-px", type=float, default=4.0)
    parser.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more kornia-fn reconstruct arguments")
    args = parser.parse_args()
    reference_folder = colmap_own(args.images, args.work / "colmap", None)
    reference = pycolmap.Reconstruction(str(reference_folder))
    runs = {"COLMAP's own (the reference)": (args.work / "colmap" / "database.db", reference_folder),
            f"COLMAP at {args.colmap_features} features": (
                args.work / "colmap_limited" / "database.db",
                colmap_own(args.images, args.work / "colmap_limited", args.colmap_features))}
    out = args.work / "fn"
    reconstruct.run(reconstruct._parser().parse_args(["--images", str(args.images), "--exhaustive", "--out", str(out),
                                                      "--overwrite", "--no-progress", *args.extra]))
    runs["kornia-fn reconstruct"] = (out / "database.db", out / "sparse")
    truth = reconstruction_cameras(reference)
    print(f"{args.images}: {len(truth)} images in the reference; a pair is wrong above {args.wrong_px} px")
    print("| pipeline | verified pairs | wrong | registered | median rotation error (deg) against the reference |")
    print("| --- | --- | --- | --- | --- |")
    for name, (database, model) in runs.items():
        errors = pair_errors(database, reference)
        scores = {"registered": 0, "median_rotation_error_deg": None}
        if (model / "images.bin").exists():  # kornia-fn reconstruct leaves no model folder when it made none
            scores = evaluate_reconstruction(reconstruction_cameras(pycolmap.Reconstruction(str(model))), truth)
        rotation = scores["median_rotation_error_deg"]
        print(f"| {name} | {len(errors)} | {sum(e > args.wrong_px for e in errors)} | {scores['registered']} | "
              f"{'-' if rotation is None else f'{rotation:.3f}'} |")


if __name__ == "__main__":
    main()
