"""FNFilter's robust step against OpenCV MAGSAC++ on all matches: time per pair, interleaved, one torch thread.

    python benchmarks/experiments/guided_speed.py --pairs 40 --val ~/.cache/kornia_fn/synthetic/synthetic-val-100x2000-fe221b7f22.hdf5

For every pair of an OANet file (default: a fresh seed-1000 validation split) the shipped ``any`` network's forward plus
:class:`kornia_fn.ransac.GuidedRansacConfig` (its defaults, and the previous default) and ``cv2.findEssentialMat(USAC_MAGSAC, 1 px, 0.99999, 10,000)`` on all matches
(:func:`kornia_fn.ransac.relative_pose`) run one after the other, in alternating order, so that a change of the
machine's load affects all alike. Prints the median time per pair, its ratio to MAGSAC++'s, mAP@5 and AUC@5.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from kornia_fn import FNFilter
from kornia_fn.data.oanet import OANetPairs
from kornia_fn.metrics import evaluate_poses, pose_error
from kornia_fn.model import logits_to_weights
from kornia_fn.intrinsics import mean_focal
from kornia_fn.ransac import GuidedRansacConfig, relative_pose
from tune_guided import validation_split

SETTINGS = {
    "forward + guided (default)": GuidedRansacConfig(),
    "forward + guided (previous default: 256 hypotheses, 10 rounds, one candidate, no inlier refinement)":
        GuidedRansacConfig(num_hypotheses=256, local_optimization_rounds=10, inlier_refinement_iterations=0,
                           local_optimization_candidates=1, candidate_refinement_iterations=0),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=40, help="pairs (default 40)")
    parser.add_argument("--val", default=None, help="an OANet file (default: a fresh seed-1000 split)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = validation_split(args.val, args.pairs)
    fn = FNFilter(pretrained="any")
    names = list(SETTINGS) + ["MAGSAC++ on all matches"]
    seconds = {name: [] for name in names}
    errors = {name: [] for name in names}
    with torch.inference_mode():
        warm = next(iter(OANetPairs(path, side_info=(), max_pairs=1)))["xs"][None]
        for config in SETTINGS.values():  # first calls pay for allocations and kernel selection
            config(warm[..., :2].double(), warm[..., 2:].double(), torch.ones(warm.shape[:2], dtype=torch.float64),
                   focal=1000.0)
        for index, pair in enumerate(OANetPairs(path, side_info=(), max_pairs=args.pairs)):
            xs = pair["xs"][None]
            x0, x1 = xs[..., :2].double(), xs[..., 2:].double()
            focal = mean_focal(pair["K0"][None].double(), pair["K1"][None].double())
            for name in names if index % 2 == 0 else names[::-1]:
                begin = time.perf_counter()
                if name in SETTINGS:
                    weights = logits_to_weights(fn.model(xs, None, None)["logits"][-1]).double()
                    fit = SETTINGS[name](x0, x1, weights, None, focal=focal)
                else:
                    fit = relative_pose(x0, x1, "magsac", focal=focal)
                seconds[name].append(time.perf_counter() - begin)
                errors[name].append(pose_error(fit.R, fit.t, pair["R"][None].double(), pair["t"][None].double()))
    reference = statistics.median(seconds[names[-1]])
    print("| method | ms / pair (median) | ratio to MAGSAC++ | mAP@5 | AUC@5 |")
    print("|---|---|---|---|---|")
    for name in names:
        summary = evaluate_poses(torch.cat(errors[name]))
        median = statistics.median(seconds[name])
        print(f"| {name} | {1000 * median:.1f} | {median / reference:.2f} | {100 * summary['mAP@5']:.1f} | "
              f"{100 * summary['AUC@5']:.1f} |")


if __name__ == "__main__":
    main()
