"""Chooses the defaults of the guided RANSAC (kornia_fn.ransac.GuidedRansacConfig) on the synthetic validation split.

    python benchmarks/experiments/tune_guided.py --pairs 40 \
        --val ~/.cache/kornia_fn/synthetic/synthetic-val-100x2000-fe221b7f22.hdf5   # the run that chose the defaults
    python benchmarks/experiments/tune_guided.py --pairs 100 --grid refined --poselib \
        --val ~/.cache/kornia_fn/synthetic/synthetic-val-100x2000-fe221b7f22.hdf5   # the run that added the refinement
    python benchmarks/experiments/tune_guided.py --pairs 100 --grid inlier --seeds 2 \
        --val ~/.cache/kornia_fn/synthetic/synthetic-val-100x2000-fe221b7f22.hdf5   # the run that added the inlier step
    python benchmarks/experiments/tune_guided.py --pairs 100 --grid support --seeds 2 \
        --val ~/.cache/kornia_fn/synthetic/synthetic-val-100x2000-fe221b7f22.hdf5   # the run that chose noise_scales,
    python benchmarks/experiments/tune_guided.py --pairs 100 --grid support --seeds 2 --noise-px 0.2 0.6   # with this one
    python benchmarks/experiments/tune_guided.py --pairs 100 --weights sift

The validation split (seed 1000) is never trained on and never used for the reported tables. The network runs once
per pair (one torch thread); every setting then fits the same weights at 1 px over the pair's mean focal length and
is scored by kornia_fn.metrics (mAP@5, AUC@5) with its median time per pair.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from kornia_fn import FNFilter
from kornia_fn.data.oanet import OANetPairs, filter_side_info
from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split
from kornia_fn.metrics import evaluate_poses, pose_error
from kornia_fn.model import logits_to_weights
from kornia_fn.intrinsics import mean_focal
from kornia_fn.ransac import GuidedRansacConfig, relative_pose

#: (hypotheses, sampling power, local optimization rounds, uniform share, refinement iterations): the first grid
#: (without the final refinement) chose 512 / 1 / 10 / 1 %; the second grid added the refinement.
GRID = [(128, 8.0, 3, 0.05, 0), (128, 1.0, 3, 0.05, 0), (512, 1.0, 3, 0.05, 0), (512, 8.0, 3, 0.05, 0),
        (128, 1.0, 10, 0.05, 0), (512, 1.0, 10, 0.01, 0), (128, 2.0, 10, 0.01, 0), (256, 1.0, 10, 0.01, 0),
        (512, 1.0, 10, 0.05, 0), (1024, 1.0, 10, 0.01, 0), (512, 0.5, 10, 0.01, 0)]
#: (hypotheses, local optimization rounds, refinement iterations, inlier refinement iterations, optimized
#: candidates, their refinement iterations) at power 1, 1 %: the run that added the inlier refinement (the first five)
#: and the one that added several optimized candidates (the rest, two seeds).
INLIER_GRID = [(256, 10, 40, 0, 1, 0), (256, 10, 40, 10, 1, 0), (256, 3, 20, 10, 1, 0), (128, 10, 20, 10, 1, 0),
               (128, 3, 40, 10, 1, 0), (128, 3, 40, 10, 8, 0), (128, 3, 40, 10, 4, 10), (128, 3, 40, 10, 8, 10),
               (128, 3, 40, 10, 8, 20), (128, 3, 40, 10, 16, 10), (128, 3, 40, 10, 16, 5), (128, 3, 40, 10, 32, 5)]
#: GuidedRansacConfig.noise_scales: the final refinement's support in noise scales, between 1 and 3 thresholds (inf:
#: always 3 thresholds, the step before the support followed the noise).
SUPPORT_GRID = [float("inf"), 2.0, 2.5, 3.0]
REFINED_GRID = [(512, 1.0, 10, 0.01, 20), (512, 1.0, 10, 0.01, 40), (256, 1.0, 10, 0.01, 20), (256, 1.0, 10, 0.01, 40),
                (128, 1.0, 10, 0.01, 20), (128, 1.0, 10, 0.01, 40), (128, 1.0, 3, 0.01, 40), (128, 2.0, 10, 0.01, 40)]


def validation_split(path: str | None, pairs: int, noise_px: tuple[float, float] | None = None) -> str:
    """``path``, or a fresh synthetic validation split (seed 1000) of ``pairs`` pairs in a temporary folder, with
    the keypoint noise range ``noise_px`` (``SyntheticConfig.noise_sigma_range_px``) where given."""
    if path is None:
        import tempfile
        path = f"{tempfile.mkdtemp()}/val.hdf5"
        config = SyntheticConfig() if noise_px is None else SyntheticConfig(noise_sigma_range_px=tuple(noise_px))
        generate_synthetic_split(path, pairs, config, seed=1000, progress=False)
    return path


def network_outputs(path: str, weights: str, max_pairs: int | None) -> list[tuple]:
    """``(xs, weights, R, t, focal)`` of every pair, the shipped network run once per pair (float64 for the fits)."""
    fn = FNFilter(pretrained=weights)
    pairs = OANetPairs(path, side_info=("ratios", "mutuals"), max_pairs=max_pairs)
    names = filter_side_info(pairs.side_info)
    data = []
    with torch.inference_mode():
        for pair in pairs:
            side = pair["side"][None][..., [names.index(n) for n in fn.side_info]] if fn.side_info else None
            logits = fn.model(pair["xs"][None], side, None)["logits"][-1]
            focal = mean_focal(pair["K0"][None].double(), pair["K1"][None].double())
            data.append((pair["xs"][None].double(), logits_to_weights(logits).double(), pair["R"][None].double(),
                         pair["t"][None].double(), focal))
    return data


def _scores(config: GuidedRansacConfig, data: list) -> tuple[dict, list[float]]:
    """Summary (kornia_fn.metrics) and seconds per pair of ``config`` on the prepared pairs."""
    errors, seconds = [], []
    for xs, weights, R, t, focal in data:
        begin = time.perf_counter()
        fit = config(xs[..., :2], xs[..., 2:], weights, None, focal=focal)
        seconds.append(time.perf_counter() - begin)
        errors.append(pose_error(fit.R, fit.t, R, t))
    return evaluate_poses(torch.cat(errors)), seconds


def _support_grid(data: list, seeds: int) -> None:
    """The default config at every ``noise_scales`` of :data:`SUPPORT_GRID`."""
    print("| noise scales | mAP@5 | AUC@5 | ms / pair |")
    print("|---|---|---|---|")
    for scales in SUPPORT_GRID:
        runs = [_scores(GuidedRansacConfig(noise_scales=scales, seed=seed), data) for seed in range(seeds)]
        print(f"| {scales} | {100 * statistics.mean(r[0]['mAP@5'] for r in runs):.1f} | "
              f"{100 * statistics.mean(r[0]['AUC@5'] for r in runs):.1f} | "
              f"{1000 * statistics.median(s for r in runs for s in r[1]):.0f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=40, help="validation pairs (default 40)")
    parser.add_argument("--weights", default="any", help="shipped weights: any or sift")
    parser.add_argument("--val", default=None, help="an OANet file to tune on (default: a fresh seed-1000 split)")
    parser.add_argument("--grid", choices=["first", "refined", "inlier", "support", "all"], default="all",
                        help="which settings: the first grid, the one with the final refinement, the one with the "
                             "inlier refinement, all three, or the final refinement's support in noise scales")
    parser.add_argument("--noise-px", nargs=2, type=float, default=None, metavar=("LOW", "HIGH"),
                        help="keypoint noise range of the generated split in pixels (default SyntheticConfig's)")
    parser.add_argument("--seeds", type=int, default=1, help="sampling seeds per setting, results averaged (default 1)")
    parser.add_argument("--poselib", action="store_true",
                        help="also PoseLib on the network's inliers (the external post-processing to match)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = validation_split(args.val, args.pairs, args.noise_px)
    data = network_outputs(path, args.weights, args.pairs)
    if args.grid == "support":
        _support_grid(data, args.seeds)
        return
    inlier = [(h, 1.0, lo, 0.01, it, second, k, each) for h, lo, it, second, k, each in INLIER_GRID]
    grid = [(*setting, 0, 1, 0) for setting in GRID + REFINED_GRID]
    grid = {"first": grid[:len(GRID)], "refined": grid[len(GRID):], "inlier": inlier, "all": grid + inlier}[args.grid]
    print("| hypotheses | power | LO rounds | uniform | refinement | inlier refinement | candidates | their "
          "refinement | mAP@5 | AUC@5 | ms / pair |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    if args.poselib:
        errors, seconds = [], []
        for xs, weights, R, t, focal in data:
            begin = time.perf_counter()
            fit = relative_pose(xs[..., :2], xs[..., 2:], "poselib", mask=weights > 0, focal=focal)
            seconds.append(time.perf_counter() - begin)
            errors.append(pose_error(fit.R, fit.t, R, t))
        summary = evaluate_poses(torch.cat(errors))
        print(f"| PoseLib on the network's inliers | | | | | | | | {100 * summary['mAP@5']:.1f} | "
              f"{100 * summary['AUC@5']:.1f} | {1000 * statistics.median(seconds):.0f} |", flush=True)
    for hypotheses, power, rounds, share, refinement, second, candidates, each in grid:
        maps, aucs, seconds = [], [], []
        for seed in range(args.seeds):
            config = GuidedRansacConfig(num_hypotheses=hypotheses, sampling_power=power,
                                        local_optimization_rounds=rounds, uniform_share=share,
                                        refinement_iterations=refinement, inlier_refinement_iterations=second,
                                        local_optimization_candidates=candidates,
                                        candidate_refinement_iterations=each, seed=seed)
            summary, spent = _scores(config, data)
            seconds += spent
            maps.append(summary["mAP@5"])
            aucs.append(summary["AUC@5"])
        print(f"| {hypotheses} | {power} | {rounds} | {share} | {refinement} | {second} | {candidates} | {each} | {100 * statistics.mean(maps):.1f} | "
              f"{100 * statistics.mean(aucs):.1f} | {1000 * statistics.median(seconds):.0f} |", flush=True)


if __name__ == "__main__":
    main()
