"""Which SIFT keypoints a reconstruction gets, against COLMAP's own model of a collection (docs/sfm.md, "Repeated
texture"): the tools' OpenCV SIFT (the 2000 strongest responses, OANet's settings), OpenCV SIFT keeping the 2000
largest-scale keypoints (COLMAP's rule), and COLMAP's own extractor (pycolmap, its defaults at 2000).

    python benchmarks/experiments/repeated_texture.py --images ../shared/data/collections/kitchen/images \
        --work /tmp/repeated_texture                                    # COLMAP's own model: the reference
    python benchmarks/experiments/feature_choice.py --images ../shared/data/collections/kitchen/images \
        --reference /tmp/repeated_texture/colmap/sparse/0 --work /tmp/feature_choice [--reconstruct]
    python benchmarks/experiments/feature_choice.py --scene fountain --work /tmp/feature_choice_fountain \
        --reconstruct                                                   # a scene of true cameras (fountain, temple)

Per kind of keypoints, at the image sizes ``kornia-fn reconstruct`` loads: COLMAP's rule on its distinctive matches
(Lowe's ratio 0.8 and the mutual check; PoseLib's LO-RANSAC on E at 1 px, 10,000 iterations, a pair verified at 15
inliers) with the intrinsics ``reconstruct`` would use, its verified pairs and how many are wrong (the median Sampson
distance of their inliers under the reference's relative pose above 4 px). With ``--reconstruct``: ``kornia-fn
reconstruct`` (its defaults) on those keypoints (put into ``OUT/features.pt``, which it reads back as its own),
registered images and median rotation error against the reference (the true cameras of ``--scene``). A one-off
experiment of 2026-12-25, not a benchmark.
"""

from __future__ import annotations

import argparse
import itertools
import shutil
import sys
from pathlib import Path

import numpy as np
import poselib
import pycolmap
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from repeated_texture import median_sampson_px, pair_errors  # noqa: E402
from reconstruction import SCENES, _images_only  # noqa: E402

from kornia_fn.io import read_colmap_model, read_image, read_middlebury_par  # noqa: E402
from kornia_fn.matching import match_features  # noqa: E402
from kornia_fn.sfm.evaluation import evaluate_reconstruction, reconstruction_cameras  # noqa: E402
from kornia_fn.sfm.verification import distinct_matches  # noqa: E402
from kornia_fn.tools import reconstruct  # noqa: E402
from kornia_fn.tools.evaluate_reconstruction import _score  # noqa: E402

KINDS = ("opencv", "opencv-largest-scale", "colmap")


def keypoints(gray: np.ndarray, kind: str, num: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Keypoints (pixel centres at integers) and byte-valued descriptors of one image: ``colmap`` or
    ``opencv-largest-scale`` (OpenCV's default contrast threshold, 0.04, is COLMAP's peak threshold, 0.02 / 3)."""
    import cv2

    if kind == "colmap":
        options = pycolmap.FeatureExtractionOptions()
        options.sift.max_num_features = num
        found, desc = pycolmap.FeatureExtractor.create(options, pycolmap.Device.cpu).extract_from_uint8_array(
            np.ascontiguousarray(gray))
        xy = np.array([(k.x, k.y) for k in found], dtype=np.float32).reshape(-1, 2) - 0.5  # COLMAP: centres at 0.5
        return torch.from_numpy(xy), torch.from_numpy(np.asarray(desc.data).astype(np.float32))
    found, desc = cv2.SIFT_create(nfeatures=0, contrastThreshold=0.04).detectAndCompute(gray, None)
    order = np.argsort([-k.size for k in found], kind="stable")[:num]
    xy = np.array([found[i].pt for i in order], dtype=np.float32).reshape(-1, 2)
    return torch.from_numpy(xy), torch.from_numpy(desc[order].astype(np.float32))


def colmap_rule(features: dict, reference_errors) -> tuple[int, int]:
    """Verified pairs and wrong ones of COLMAP's rule on the distinctive matches (E at 1 px, 15 inliers)."""
    verified = wrong = 0
    for a, b in itertools.combinations(sorted(features), 2):
        A, B = features[a], features[b]
        m = match_features("opencv-sift", A["keypoints"], A["descriptors"], B["keypoints"], B["descriptors"])
        idx = m["idxs"][distinct_matches(m)].numpy()
        if len(idx) < 15:
            continue
        x0, x1 = A["keypoints"][idx[:, 0]].double().numpy(), B["keypoints"][idx[:, 1]].double().numpy()
        cameras = [{"model": "PINHOLE", "width": 0, "height": 0,
                    "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]}
                   for K in (A["K"], B["K"])]
        _, info = poselib.estimate_relative_pose(x0, x1, *cameras, {"max_epipolar_error": 1.0,
                                                                    "max_iterations": 10_000, "success_prob": 0.9999})
        inliers = np.asarray(info["inliers"], bool)
        if inliers.sum() < 15:
            continue
        verified += 1
        error = reference_errors(a, b, x0[inliers], x1[inliers])
        wrong += error is not None and error > 4.0
    return verified, wrong


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=Path, help="a collection, scored against --reference")
    parser.add_argument("--reference", type=Path, help="COLMAP's own model of --images (repeated_texture.py)")
    parser.add_argument("--scene", choices=tuple(SCENES), help="a scene of true cameras instead")
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--reconstruct", action="store_true")
    parser.add_argument("--num-features", type=int, default=2000)
    args = parser.parse_args()
    extra, truth, reference = [], None, None
    if args.scene:
        folder, calib = SCENES[args.scene]
        truth = read_colmap_model(calib) if calib.is_dir() else read_middlebury_par(calib)
        images, extra = _images_only(folder, args.work), ["--calib", str(calib)]
    else:
        images, reference = args.images, pycolmap.Reconstruction(str(args.reference))
        truth = reconstruction_cameras(reference)
    base = args.work / "opencv"  # the tools' own run: its features.pt says which sizes and intrinsics they use
    reconstruct.run(reconstruct._parser().parse_args(["--images", str(images), "--exhaustive", "--out", str(base),
                                                      "--overwrite", "--no-progress", *extra]))
    stored = torch.load(base / "features.pt", weights_only=False)
    print("| keypoints | COLMAP's rule: verified pairs | wrong | reconstruct: registered | median rotation error (deg) |")
    print("| --- | --- | --- | --- | --- |")
    for kind in KINDS:
        features = dict(stored)  # the tools' own keypoints for "opencv"
        for name, entry in stored.items() if kind != "opencv" else ():
            gray, _, _ = read_image(images / name, max(entry["size"]))
            kp, desc = keypoints(gray, kind, args.num_features)
            features[name] = {**entry, "keypoints": kp, "descriptors": desc}
        verified, wrong = colmap_rule(features, _reference_errors(reference) if reference else lambda *a: None)
        row = [kind, str(verified), str(wrong) if reference else "-", "-", "-"]
        if args.reconstruct:
            out = args.work / kind
            if kind != "opencv":
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir(parents=True)
                shutil.copy(base / "reconstruct.json", out / "reconstruct.json")
                torch.save(features, out / "features.pt")
                reconstruct.run(reconstruct._parser().parse_args(["--images", str(images), "--exhaustive", "--out",
                                                                  str(out), "--no-progress", *extra]))
            model = pycolmap.Reconstruction(str(out / "sparse")) if (out / "sparse" / "images.bin").exists() else None
            scores = (_score(model, truth) if args.scene else
                      evaluate_reconstruction(reconstruction_cameras(model), truth) if model else {"registered": 0})
            rotation = scores.get("median_rotation_error_deg")
            row[3:] = [str(scores["registered"]), "-" if rotation is None else f"{rotation:.3f}"]
            if reference:
                errors = pair_errors(out / "database.db", reference)
                row[1] += f" (reconstruct: {len(errors)}, {sum(e > 4 for e in errors)} wrong)"
        print("| " + " | ".join(row) + " |", flush=True)


def _reference_errors(reference):
    """The median Sampson distance (px) of a pair's inliers under the reference's relative pose (None: an image the
    reference did not register)."""
    registered = {image.name: image for image in reference.images.values() if image.has_pose}

    def errors(a: str, b: str, x0: np.ndarray, x1: np.ndarray):
        if a not in registered or b not in registered:
            return None
        return median_sampson_px(reference, registered[a], registered[b], x0 + 0.5, x1 + 0.5)  # COLMAP's pixels

    return errors


if __name__ == "__main__":
    main()
