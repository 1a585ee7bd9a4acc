"""The uncalibrated (fundamental-matrix) mode against OpenCV's MAGSAC++ on F, by the epipolar error in pixels.

    python benchmarks/fundamental.py --synthetic 40                      # synthetic validation split (seed 1000)
    kornia-fn dump --images ../shared/data/middlebury-temple-sparse-ring \\
        --middlebury ../shared/data/middlebury-temple-sparse-ring/templeSR_par.txt --out /tmp/temple.hdf5
    python benchmarks/fundamental.py --hdf5 /tmp/temple.hdf5 --image-size 640 480   # the temple pairs

Every method gets the same matches (pixel keypoints) and is scored by :func:`kornia_fn.metrics.fundamental_error`:
the ground-truth inliers of the pair (OANet's label rule on ``ys``, the true geometry) are moved onto the true F
and the error is the median distance, in pixels, of those exact correspondences to their epipolar lines under the
estimated F. Methods:

- ``fn_F``: ``FNFilter(pretrained="any")`` in fundamental mode (no intrinsics, the image sizes), guided RANSAC on F;
- ``fn_F_own``: the same network, its own weighted eight-point on F (``robust=None``);
- ``fn_E_approx``: essential mode with the approximate intrinsics (1.2 x the larger side), what ``kornia-fn match``
  does without calibration; F = K^-T E K^-1;
- ``fn_E_true``: essential mode with the true intrinsics (a calibrated reference, not an uncalibrated method);
- ``fn_F_weights_true_K``: a diagnostic, the F mode's guided RANSAC on F fed the weights the network gives with the
  true intrinsics: it separates the network's input shift (image-size instead of K normalization) from the cost of
  estimating F (7 degrees of freedom) instead of E (5);
- ``magsac``: ``cv2.findFundamentalMat(kp0, kp1, cv2.USAC_MAGSAC, 1.0, 0.99999, 10000)`` on all matches.

Also reported: the network's inlier precision / recall (``network_inliers`` against the labels,
:func:`kornia_fn.metrics.classification_metrics_per_pair`) in F mode and in essential mode with the true K, which
measures what the image-size normalization does to the network's input distribution (it was trained on coordinates
normalized by the true intrinsics).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Optional

ROOT = Path(__file__).resolve().parents[1]

import numpy as np
import torch

from kornia_fn import FNFilter
from kornia_fn.ransac import guided_ransac_fundamental, protocol_settings
from kornia_fn.geometry import LABEL_THRESHOLD, essential_from_pose
from kornia_fn.matching import approximate_intrinsics
from kornia_fn.metrics import classification_metrics_per_pair, fundamental_error

#: The validation split's seed (training.data.SPLIT_SEED_OFFSETS["val"] with the default seed 0).
VAL_SEED = 1000
METHODS = ("fn_F", "fn_F_own", "fn_E_approx", "fn_E_true", "fn_F_weights_true_K", "magsac")
THRESHOLDS_PX = (1.0, 2.0, 5.0)


def _K(focal: Any, cx: Any, cy: Any) -> torch.Tensor:
    fx, fy = np.asarray(focal, np.float64).reshape(-1)
    return torch.tensor([[fx, 0.0, float(np.asarray(cx).reshape(-1)[0])], [0.0, fy, float(np.asarray(cy).reshape(-1)[0])],
                         [0.0, 0.0, 1.0]], dtype=torch.float64)


def synthetic_pairs(num_pairs: int, seed: int) -> list[dict[str, torch.Tensor]]:
    from kornia_fn.data.synthetic import iter_synthetic_pairs

    pairs = []
    for pair in iter_synthetic_pairs(num_pairs, seed=seed):
        pairs.append({
            "kp0": torch.from_numpy(np.asarray(pair["keypoints0"], np.float64)),
            "kp1": torch.from_numpy(np.asarray(pair["keypoints1"], np.float64)),
            "size0": torch.tensor(np.asarray(pair["image_size0"], np.float64)),
            "size1": torch.tensor(np.asarray(pair["image_size1"], np.float64)),
            "K0": _K(pair["f1s"], pair["cx1s"], pair["cy1s"]),
            "K1": _K(pair["f2s"], pair["cx2s"], pair["cy2s"]),
            "R": torch.from_numpy(np.asarray(pair["Rs"], np.float64)),
            "t": torch.from_numpy(np.asarray(pair["ts"], np.float64)).reshape(3),
            "ys": torch.from_numpy(np.asarray(pair["ys"], np.float64)).reshape(-1),
        })
    return pairs


def hdf5_pairs(path: Path, image_size: Optional[tuple[float, float]]) -> list[dict[str, torch.Tensor]]:
    """Pairs of an OANet-format file (e.g. ``kornia-fn dump``): pixels back from the normalized ``xs`` and K."""
    from kornia_fn.data.oanet import OANetPairs

    data = OANetPairs(path)
    pairs = []
    for index in range(len(data)):
        pair = data[index]
        xs = pair["xs"].to(torch.float64)
        K0, K1 = pair["K0"].to(torch.float64), pair["K1"].to(torch.float64)
        kp0 = xs[:, :2] @ K0[:2, :2].T + K0[:2, 2]
        kp1 = xs[:, 2:] @ K1[:2, :2].T + K1[:2, 2]
        size = None if image_size is None else torch.tensor(image_size, dtype=torch.float64)
        pairs.append({"kp0": kp0, "kp1": kp1, "size0": size, "size1": size, "K0": K0, "K1": K1,
                      "R": pair["R"].to(torch.float64), "t": pair["t"].to(torch.float64).reshape(3),
                      "ys": pair["ys"].to(torch.float64).reshape(-1)})
    return pairs


def true_fundamental(pair: dict[str, torch.Tensor]) -> torch.Tensor:
    E = essential_from_pose(pair["R"][None], pair["t"][None])[0]
    F = torch.linalg.inv(pair["K1"]).T @ E @ torch.linalg.inv(pair["K0"])
    return F / F.norm()


def _magsac(kp0: torch.Tensor, kp1: torch.Tensor) -> torch.Tensor:
    import cv2

    strong = protocol_settings("magsac")  # 1 px, 0.99999, 10,000 iterations
    F, _ = cv2.findFundamentalMat(kp0.numpy(), kp1.numpy(), cv2.USAC_MAGSAC, strong.threshold, strong.confidence,
                                  strong.max_iters)
    if F is None or F.shape != (3, 3):  # OpenCV returns None, or several stacked solutions of a 7-point fit
        return torch.full((3, 3), float("nan"), dtype=torch.float64)
    return torch.from_numpy(F)


def run(pairs: list[dict[str, torch.Tensor]], methods: tuple[str, ...]) -> dict[str, Any]:
    import cv2

    cv2.setNumThreads(1)
    fn_guided = FNFilter(pretrained="any")
    fn_own = FNFilter(pretrained="any", robust=None)
    errors: dict[str, list[float]] = {m: [] for m in methods}
    times: dict[str, list[float]] = {m: [] for m in methods}
    classification: dict[str, list[dict[str, float]]] = {"F_mode": [], "E_mode_true_K": []}
    num_gt_inliers = []
    for pair in pairs:
        kp0, kp1 = pair["kp0"].float(), pair["kp1"].float()
        labels = pair["ys"] < LABEL_THRESHOLD
        num_gt_inliers.append(int(labels.sum()))
        sizes = {} if pair["size0"] is None else {"image_size0": pair["size0"], "image_size1": pair["size1"]}
        height, width = (480, 640) if pair["size0"] is None else (int(pair["size0"][1]), int(pair["size0"][0]))
        K_approx = approximate_intrinsics(height, width, dtype=torch.float32)
        F_gt = true_fundamental(pair)
        for method in methods:
            start = time.perf_counter()
            with torch.inference_mode():
                if method == "fn_F":
                    out = fn_guided({"keypoints0": kp0, "keypoints1": kp1, **sizes})
                    classification["F_mode"].append(
                        {k: float(v[0]) for k, v in classification_metrics_per_pair(
                            out["logits"][None], pair["ys"][None]).items()})
                elif method == "fn_F_own":
                    out = fn_own({"keypoints0": kp0, "keypoints1": kp1, **sizes})
                elif method == "fn_E_approx":
                    out = fn_guided({"keypoints0": kp0, "keypoints1": kp1, "K0": K_approx, "K1": K_approx})
                elif method == "fn_E_true":
                    out = fn_guided({"keypoints0": kp0, "keypoints1": kp1, "K0": pair["K0"].float(),
                                     "K1": pair["K1"].float()})
                    classification["E_mode_true_K"].append(
                        {k: float(v[0]) for k, v in classification_metrics_per_pair(
                            out["logits"][None], pair["ys"][None]).items()})
                elif method == "fn_F_weights_true_K":
                    weights = fn_own({"keypoints0": kp0, "keypoints1": kp1, "K0": pair["K0"].float(),
                                      "K1": pair["K1"].float()})["weights"]
                    fit = guided_ransac_fundamental(kp0[None], kp1[None], weights[None])
                    out = {"F": fit.F[0]}
                else:
                    out = {"F": _magsac(pair["kp0"], pair["kp1"])}
            times[method].append(time.perf_counter() - start)
            F = out["F"].to(torch.float64)
            error = fundamental_error(F[None], F_gt[None], pair["kp0"][None], pair["kp1"][None], labels[None])
            errors[method].append(float(error[0]))
    summary: dict[str, Any] = {"pairs": len(pairs), "median_gt_inliers": statistics.median(num_gt_inliers)}
    for method in methods:
        values = torch.tensor(errors[method], dtype=torch.float64)
        summary[method] = {
            "median_error_px": round(float(values.median()), 3),
            **{f"pairs_below_{thr:g}px": round(float((values < thr).double().mean()), 3) for thr in THRESHOLDS_PX},
            "failed": int((~torch.isfinite(values)).sum()),
            "median_time_s": round(statistics.median(times[method]), 4),
        }
    for name, rows in classification.items():
        if rows:
            summary[f"network_inliers_{name}"] = {
                key: round(statistics.mean(row[key] for row in rows), 3) for key in ("precision", "recall", "f_score")}
    summary["per_pair_error_px"] = {m: [round(e, 3) for e in errors[m]] for m in methods}
    return summary


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--synthetic", type=int, metavar="PAIRS", help="this many pairs of the synthetic val split")
    source.add_argument("--hdf5", type=Path, help="an OANet-format file, e.g. from kornia-fn dump")
    parser.add_argument("--seed", type=int, default=VAL_SEED, help="synthetic split seed (default: validation)")
    parser.add_argument("--image-size", type=float, nargs=2, metavar=("W", "H"),
                        help="image size of the --hdf5 pairs (the file does not store it); default: keypoint extent")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--out", type=Path, help="also write the JSON summary here")
    parser.add_argument("--focal-factor", type=float,
                        help="an experiment: F mode's normalization focal as a multiple of the larger image side "
                             "(kornia_fn.intrinsics.NORMALIZATION_FOCAL_FACTOR, default 1.2)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.focal_factor is not None:
        import kornia_fn.intrinsics

        kornia_fn.intrinsics.NORMALIZATION_FOCAL_FACTOR = args.focal_factor
    if args.synthetic is not None:
        pairs = synthetic_pairs(args.synthetic, args.seed)
    else:
        pairs = hdf5_pairs(args.hdf5, tuple(args.image_size) if args.image_size else None)
    summary = run(pairs, tuple(args.methods))
    text = json.dumps(summary, indent=1)
    print(text)
    if args.out is not None:
        from kornia_fn.atomic import atomic_output

        with atomic_output(args.out, overwrite=True) as temporary:
            temporary.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
