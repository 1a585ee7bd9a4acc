"""Why FNFilter's guided step loses to PoseLib on the same network inliers: per pair, scores, errors, variants.

    kornia-fn dump --images ../shared/data/strecha-fountain-P11/images --colmap ../shared/data/strecha-fountain-P11 \
        --min-angle 0 --max-angle 180 --out fountain.hdf5
    OMP_NUM_THREADS=1 python benchmarks/pose_diagnosis.py fountain.hdf5 --weights sift
    OMP_NUM_THREADS=1 python benchmarks/pose_diagnosis.py --synthetic 50 --weights any --summary-only

For every pair (the fountain's `kornia-fn dump`, or the synthetic validation split of benchmarks/real_pose.py) the
shipped network runs once (FNFilter with ``robust="guided"``, the torch robust step). Per pair: the MSAC score at 1 px (sum of max(0, 1 -
d^2 / tau^2) over the Sampson distances d, tau = 1 px over the mean focal) of the guided model, of PoseLib's model on
the same network inliers and of the ground truth, on the network's inliers and on all matches; the rotation and
translation errors of both; the network's inliers and their precision against the ground truth (the file's labels,
symmetric epipolar distance under the true E; and the share within 1 px Sampson of it); the median triangulation
angle of the true inliers and the share of them a homography explains at 2 px (low parallax, near-planar). Then the
whole set's mAP@5 / AUC@5 for variants of the guided step (GuidedRansacConfig fields), of the threshold, and with
PoseLib's own refinement (``poselib.refine_relative_pose``, 1 px Cauchy) started from the guided model.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
from pathlib import Path

import numpy as np
import torch
from kornia.geometry.epipolar import sampson_epipolar_distance

from kornia_fn import FNFilter
from kornia_fn.geometry import essential_from_pose
from kornia_fn.metrics import evaluate_poses, pose_error, rotation_error, translation_error
from kornia_fn.intrinsics import mean_focal
from kornia_fn.ransac import GuidedRansacConfig, msac_score

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling real_pose.py, from any working directory
from real_pose import baseline, load_pairs, synthetic_validation  # noqa: E402

#: Variants of the default robust step: GuidedRansacConfig fields that change.
VARIANTS = {
    "default": {},
    "512 hypotheses": {"num_hypotheses": 512},
    "2048 hypotheses": {"num_hypotheses": 2048},
    "16 candidates": {"local_optimization_candidates": 16},
    "10 LO rounds": {"local_optimization_rounds": 10},
    "2048 hyp., 16 cand., 10 rounds": {"num_hypotheses": 2048, "local_optimization_candidates": 16,
                                       "local_optimization_rounds": 10},
    "threshold 0.5 px": {"threshold_px": 0.5},
    "threshold 2 px": {"threshold_px": 2.0},
    "no refinements": {"refinement_iterations": 0, "inlier_refinement_iterations": 0,
                       "candidate_refinement_iterations": 0},
    "no final inlier refinement": {"inlier_refinement_iterations": 0},
}


def msac(pair: dict, R: torch.Tensor, t: torch.Tensor, mask: torch.Tensor, threshold_px: float = 1.0) -> float:
    """The guided RANSAC's MSAC score (:func:`kornia_fn.ransac.msac_score`) of a pose on the ``mask`` correspondences
    at ``threshold_px`` over the pair's mean focal length."""
    tau = threshold_px / mean_focal(pair["K0"].double(), pair["K1"].double())
    E = essential_from_pose(R.double(), t.double().reshape(-1, 3, 1))
    return float(msac_score(pair["xs"][..., :2], pair["xs"][..., 2:], E, mask, tau)[0])


def within_px(pair: dict, mask: torch.Tensor, px: float = 1.0) -> float:
    """Share of the ``mask`` correspondences within ``px`` (Sampson) of the true model."""
    tau = px / float(mean_focal(pair["K0"].double(), pair["K1"].double()))
    E = essential_from_pose(pair["R"], pair["t"])
    d2 = sampson_epipolar_distance(pair["xs"][..., :2], pair["xs"][..., 2:], E)
    return float(((d2 <= tau**2) & mask).sum() / mask.sum().clamp_min(1))


def geometry(pair: dict) -> tuple[float, float]:
    """Median triangulation angle (degrees) of the true inliers, and the share of them a homography fits at 2 px."""
    import cv2

    labels = pair["labels"][0]
    x0, x1 = pair["xs"][0, labels, :2], pair["xs"][0, labels, 2:]
    if x0.shape[0] < 8:
        return float("nan"), float("nan")
    R, t = pair["R"][0], pair["t"][0, :, 0]
    # Directions of both rays in camera 0's frame; camera 1's centre is -R^T t there.
    d0 = torch.nn.functional.normalize(torch.cat([x0, torch.ones_like(x0[:, :1])], 1), dim=1)
    d1 = torch.nn.functional.normalize(torch.cat([x1, torch.ones_like(x1[:, :1])], 1) @ R, dim=1)
    angle = torch.rad2deg(torch.arccos((d0 * d1).sum(1).clamp(-1, 1)))
    kp0 = pair["keypoints0"][0, labels].double().numpy()
    kp1 = pair["keypoints1"][0, labels].double().numpy()
    _, inl = cv2.findHomography(kp0, kp1, cv2.RANSAC, 2.0, maxIters=10000, confidence=0.9999)
    return float(angle.median()), float(inl.mean()) if inl is not None else float("nan")


def poselib_refined(pair: dict, R: torch.Tensor, t: torch.Tensor, mask: torch.Tensor) -> tuple:
    """``poselib.refine_relative_pose`` (Cauchy, 1 px) of the pose on the ``mask`` pixel correspondences."""
    import poselib

    K0, K1 = pair["K0"][0].double().numpy(), pair["K1"][0].double().numpy()
    cams = [{"model": "PINHOLE", "width": 0, "height": 0, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
            for K in (K0, K1)]
    m = mask[0].numpy()
    kp0 = pair["keypoints0"][0].double().numpy()[m]
    kp1 = pair["keypoints1"][0].double().numpy()[m]
    pose = poselib.CameraPose()
    pose.R, pose.t = R[0].double().numpy(), t[0].double().numpy().reshape(3)
    refined, _ = poselib.refine_relative_pose(kp0, kp1, pose, *cams, {"loss_type": "CAUCHY", "loss_scale": 1.0})
    return torch.from_numpy(np.array(refined.R))[None], torch.from_numpy(np.array(refined.t))[None, :, None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", nargs="?", type=Path, help="an OANet file (e.g. the fountain's `kornia-fn dump`)")
    parser.add_argument("--synthetic", type=int, default=None, metavar="PAIRS", help="the synthetic validation split")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "kornia_fn" / "benchmarks")
    parser.add_argument("--weights", default="sift", choices=("any", "sift"))
    parser.add_argument("--summary-only", action="store_true", help="only the variants' table")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME",
                        help="which of VARIANTS to run (default all; 'default' always runs)")
    args = parser.parse_args()
    if (args.path is None) == (args.synthetic is None):
        parser.error("give PATH or --synthetic PAIRS (one of them)")
    variants = {name: VARIANTS[name] for name in VARIANTS if name == "default" or name in args.variants}
    torch.set_num_threads(1)
    import cv2

    cv2.setNumThreads(1)
    pairs = load_pairs(args.path if args.path is not None else synthetic_validation(args.synthetic, args.cache))
    fn = FNFilter(pretrained=args.weights, robust="guided")
    errors = {name: [] for name in [*variants, "guided + PoseLib refinement", "PoseLib on the inliers"]}
    rows = []
    with torch.inference_mode():
        for pair in pairs:
            out = fn(pair)
            net, every = out["network_inliers"], torch.ones_like(out["network_inliers"])
            focal = mean_focal(pair["K0"].double(), pair["K1"].double())
            weights = out["weights"].double()
            for name, change in variants.items():
                config = dataclasses.replace(GuidedRansacConfig(), **change)
                fit = out if not change else config(pair["xs"][..., :2], pair["xs"][..., 2:], weights, focal=focal)
                errors[name].append(pose_error(fit["R"] if not change else fit.R, fit["t"] if not change else fit.t,
                                               pair["R"], pair["t"]))
            ours = (out["R"].double(), out["t"].double())
            lib = baseline(pair, "poselib", mask=net)
            refined = poselib_refined(pair, *ours, net)
            errors["guided + PoseLib refinement"].append(pose_error(*refined, pair["R"], pair["t"]))
            errors["PoseLib on the inliers"].append(pose_error(lib.R, lib.t, pair["R"], pair["t"]))
            if args.summary_only:
                continue
            truth = (pair["R"], pair["t"])
            angle, planar = geometry(pair)
            rows.append({
                "pair": pair["index"],
                "net inl.": int(net.sum()), "precision": 100 * float((net & pair["labels"]).sum() / net.sum()),
                "within 1 px": 100 * within_px(pair, net),
                "guided R / t": (float(rotation_error(ours[0], truth[0])), float(translation_error(ours[1], truth[1]))),
                "PoseLib R / t": (float(rotation_error(lib.R, truth[0])), float(translation_error(lib.t, truth[1]))),
                "MSAC inl. guided / PoseLib / GT": [msac(pair, *m, net) for m in (ours, (lib.R, lib.t), truth)],
                "MSAC all guided / PoseLib / GT": [msac(pair, *m, every) for m in (ours, (lib.R, lib.t), truth)],
                "tri. angle": angle, "H share": 100 * planar,
            })
    if rows:
        print(f"{len(pairs)} pairs, weights {args.weights!r}; R / t errors in degrees, MSAC at 1 px\n")
        print("| " + " | ".join(rows[0]) + " | guided loses |")
        print("|---" * (len(rows[0]) + 1) + "|")
        for row, g, p in zip(rows, errors["default"], errors["PoseLib on the inliers"]):
            cells = []
            for value in row.values():
                if isinstance(value, (tuple, list)):
                    cells.append(" / ".join(f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}" for v in value))
                else:
                    cells.append(f"{value:.1f}" if isinstance(value, float) else str(value))
            print("| " + " | ".join(cells) + f" | {'yes' if float(g) > float(p) else ''} |")
        print()
    print("| robust step on the network's inliers | mAP@5 | AUC@5 | AUC@10 | median error (deg) |")
    print("|---|---|---|---|---|")
    for name, e in errors.items():
        e = torch.cat(e)
        s = evaluate_poses(e)
        print(f"| {name} | {100 * float(s['mAP@5']):.1f} | {100 * float(s['AUC@5']):.1f} | "
              f"{100 * float(s['AUC@10']):.1f} | {statistics.median(e.tolist()):.2f} |")


if __name__ == "__main__":
    main()
