"""How much a score moves with the random seed alone: FNFilter's guided step and PoseLib over several seeds.

    kornia-fn dump --images ../shared/data/middlebury-temple-sparse-ring \
        --middlebury ../shared/data/middlebury-temple-sparse-ring/templeSR_par.txt --out temple.hdf5
    python benchmarks/experiments/seed_spread.py temple.hdf5 --seeds 10

On a few pairs (the temple has 13) a method's AUC@5 changes with its sampling seed by about as much as methods
differ. For every pair of an OANet file the shipped network runs once; then FNFilter's robust step (its defaults,
seeds 0, 1, ...), PoseLib on the network's inliers and PoseLib on all matches (1 px, its seeds 0, 1, ...) fit every
pair, and the mean, standard deviation, minimum and maximum of mAP@5 / AUC@5 over the seeds are printed (metrics of
kornia_fn.metrics). Seed 0 is what `kornia-fn evaluate` reports.
"""

from __future__ import annotations

import argparse
import statistics
from typing import Callable

import torch

from kornia_fn.metrics import evaluate_poses, pose_error
from kornia_fn.ransac import GuidedRansacConfig, relative_pose
from tune_guided import network_outputs

def _pose(result) -> tuple[torch.Tensor, torch.Tensor]:
    return result.R, result.t


Fit = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, int], tuple[torch.Tensor, torch.Tensor]]

METHODS: dict[str, Fit] = {
    "guided (FNFilter's robust step)": lambda xs, w, focal, seed: _pose(GuidedRansacConfig(seed=seed)(
        xs[..., :2], xs[..., 2:], w, None, focal=focal)),
    "PoseLib on the network's inliers": lambda xs, w, focal, seed: _pose(relative_pose(
        xs[..., :2], xs[..., 2:], "poselib", mask=w > 0, focal=focal, seed=seed)),
    "PoseLib on all matches": lambda xs, w, focal, seed: _pose(relative_pose(
        xs[..., :2], xs[..., 2:], "poselib", focal=focal, seed=seed)),
}


def spread(fit: Fit, data: list[tuple], seeds: int) -> dict[str, list[float]]:
    """mAP@5 and AUC@5 in percent of ``fit`` with every seed."""
    scores: dict[str, list[float]] = {"mAP@5": [], "AUC@5": []}
    for seed in range(seeds):
        errors = [pose_error(*fit(xs, w, focal, seed), R, t) for xs, w, R, t, focal in data]
        summary = evaluate_poses(torch.cat(errors))
        for key in scores:
            scores[key].append(100 * float(summary[key]))
    return scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", help="an OANet-format file (e.g. a `kornia-fn dump`)")
    parser.add_argument("--weights", default="any", help="shipped weights: any or sift (default any)")
    parser.add_argument("--seeds", type=int, default=10, help="seeds per method (default 10)")
    parser.add_argument("--max-pairs", type=int, default=None, help="only the first pairs")
    args = parser.parse_args()
    if args.seeds < 2:
        parser.error(f"--seeds must be at least 2 for a spread, got {args.seeds}")
    torch.set_num_threads(1)
    data = network_outputs(args.path, args.weights, args.max_pairs)
    print(f"{len(data)} pairs, weights {args.weights!r}, seeds 0-{args.seeds - 1}")
    print("| method | mAP@5 mean | AUC@5 mean | AUC@5 sd | AUC@5 min | AUC@5 max | AUC@5 seed 0 |")
    print("|---|---|---|---|---|---|---|")
    for name, fit in METHODS.items():
        scores = spread(fit, data, args.seeds)
        auc = scores["AUC@5"]
        print(f"| {name} | {statistics.mean(scores['mAP@5']):.1f} | {statistics.mean(auc):.1f} | "
              f"{statistics.stdev(auc):.2f} | {min(auc):.1f} | {max(auc):.1f} | {auc[0]:.1f} |", flush=True)


if __name__ == "__main__":
    main()
