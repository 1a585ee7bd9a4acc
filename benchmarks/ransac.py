"""Guided RANSAC (kornia_fn.ransac) against Kornia's and OpenCV's robust estimators, on synthetic pairs.

    python benchmarks/ransac.py                          # tune on the val seed, report on the test seed
    python benchmarks/ransac.py --pairs 20 --tune-pairs 10 --quick   # smoke test

Pairs come from the project's synthetic generator (N = 2000, YFCC-like): the settings of the guided RANSAC
(hypotheses, local optimization rounds, solver, pixel threshold) are chosen on the validation seed (1000, never
trained on), the table is made on the test seed (2000). The network is the shipped ``FNFilter(pretrained="any")``
(``--weights sift``: Lowe ratio + mutual flag as side inputs). Every row uses a 1 px threshold divided by the pair's mean focal length,
except the tuned guided rows; OpenCV runs 10,000 iterations at confidence 0.99999. A failed pair (no pose,
e.g. OpenCV's ``solvePoly`` error) is retried with two other seeds, for every method alike, before it counts as a
failure. Times are per pair (batch of one), median, on CPU with one thread for torch and OpenCV alike; network rows
add the forward pass. Writes ``benchmarks/results/ransac.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

from kornia_fn.metrics import evaluate_poses, pose_error, pose_errors_from_essential
from kornia_fn.model import logits_to_weights
from kornia_fn.ransac import guided_ransac
from kornia_fn.robust import kornia_ransac_pose, robust_pose

OPENCV = dict(confidence=0.99999, max_iters=10_000)
RETRY_SEEDS = (0, 1, 2)
SIDE_KEYS = {"ratio": "ratios", "mutual": "mutuals"}


def synthetic_pairs(num_pairs: int, seed: int, num_correspondences: int = 2000):
    """The project's synthetic generator (the one line to change when it moves)."""
    from kornia_fn.data.synthetic import SyntheticConfig, iter_synthetic_pairs

    return iter_synthetic_pairs(num_pairs, SyntheticConfig(num_correspondences=num_correspondences), seed=seed)


def load_pairs(num_pairs: int, seed: int, side_info: tuple[str, ...]) -> list[dict[str, torch.Tensor]]:
    """Pairs as batch-of-one tensors: normalized points, side inputs, ground truth, 1 px threshold."""
    pairs = []
    for p in synthetic_pairs(num_pairs, seed):
        xs = torch.from_numpy(np.asarray(p["xs"], np.float32).reshape(1, -1, 4))
        side = torch.stack([torch.from_numpy(np.asarray(p[SIDE_KEYS[k]], np.float32).reshape(-1)) for k in side_info],
                           -1)[None]
        focal = (float(np.mean(p["f1s"])) + float(np.mean(p["f2s"]))) / 2
        pairs.append(dict(xs=xs, side=side, R=torch.from_numpy(np.asarray(p["Rs"], np.float64)).reshape(1, 3, 3),
                          t=torch.from_numpy(np.asarray(p["ts"], np.float64)).reshape(1, 3, 1), focal=focal))
    return pairs


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    begin = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - begin


def run_network(net: torch.nn.Module, pairs: list[dict]) -> None:
    """Adds the network's logits, own E and forward time to every pair (after one warm-up call)."""
    with torch.inference_mode():
        net(pairs[0]["xs"], pairs[0]["side"])
        for p in pairs:
            out, p["forward_s"] = timed(lambda: net(p["xs"], p["side"]))
            p["logits"], p["E_own"] = out["logits"][-1], out["E"][-1]


def with_retries(solve: Callable[[int], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]):
    """``solve(seed) -> (R, t, ok)``, retried with the next seed while it fails; time of all tries."""
    begin = time.perf_counter()
    for seed in RETRY_SEEDS:
        R, t, ok = solve(seed)
        if bool(ok.all()):
            break
    return R, t, time.perf_counter() - begin


def guided_solver(p: dict, options: dict) -> Callable[[int], tuple]:
    x0, x1 = p["xs"][..., :2], p["xs"][..., 2:]
    threshold = options.get("threshold_px", 1.0) / p["focal"]
    kwargs = {k: v for k, v in options.items() if k != "threshold_px"}

    def solve(seed: int):
        out = guided_ransac(x0, x1, logits_to_weights(p["logits"]), threshold=threshold, seed=seed, **kwargs)
        return out.R, out.t, out.valid

    return solve


def external_solver(p: dict, method: str, on_inliers: bool) -> Callable[[int], tuple]:
    x0, x1 = p["xs"][..., :2], p["xs"][..., 2:]
    mask = p["logits"] > 0 if on_inliers else None
    threshold = 1.0 / p["focal"]

    def solve(seed: int):
        if method == "kornia":
            R, t, _, ok = kornia_ransac_pose(x0, x1, mask, threshold=threshold, confidence=0.99999, seed=seed)
        else:
            R, t, _, ok = robust_pose(x0, x1, mask, method=method, threshold=threshold, seed=seed, **OPENCV)
        return R, t, ok

    return solve


def evaluate_rows(pairs: list[dict], rows: dict[str, tuple[Callable[[dict], Callable[[int], tuple]], bool]]) -> dict:
    """Pose summaries, failures and median time per pair of every row (``uses_network`` adds the forward)."""
    results = {}
    for name, (make_solver, uses_network) in rows.items():
        errors, times, failures = [], [], 0
        for p in pairs:
            R, t, seconds = with_retries(make_solver(p))
            err = pose_error(R.to(torch.float64), t.to(torch.float64), p["R"], p["t"])
            failures += int(not bool(torch.isfinite(R).all()))
            errors.append(float(err[0]))
            times.append(seconds + (p["forward_s"] if uses_network else 0.0))
        summary = evaluate_poses(torch.tensor(errors))
        summary.update(failures=failures, pairs=len(pairs), ms_per_pair=1000 * statistics.median(times))
        results[name] = summary
        print(f"  {name}: mAP@5 {100 * summary['mAP@5']:.2f}, {summary['ms_per_pair']:.1f} ms", file=sys.stderr)
    return results


def own_row(pairs: list[dict]) -> dict:
    """The network's own weighted eight-point (its last stage's E), the pose chosen on all correspondences."""
    errors = torch.cat([pose_errors_from_essential(p["E_own"], p["xs"][..., :2], p["xs"][..., 2:], p["R"], p["t"])
                        for p in pairs])
    summary = evaluate_poses(errors)
    summary.update(failures=int((errors >= 180).sum()), pairs=len(pairs),
                   ms_per_pair=1000 * statistics.median(p["forward_s"] for p in pairs))
    return summary


def tune(pairs: list[dict], grid: dict[str, list]) -> tuple[dict, list[dict]]:
    """Every combination of ``grid`` on the tuning pairs; the best mAP@5 (one decimal), then the fastest."""
    trials = []
    for values in itertools.product(*grid.values()):
        options = dict(zip(grid, values))
        res = evaluate_rows(pairs, {json.dumps(options): (lambda p, o=options: guided_solver(p, o), True)})
        trials.append({"options": options, **next(iter(res.values()))})
    best = max(trials, key=lambda r: (round(100 * r["mAP@5"], 1), round(100 * r["mAP@10"], 1), -r["ms_per_pair"]))
    return best["options"], trials


def markdown(results: dict[str, dict]) -> str:
    lines = ["| method | pairs | mAP@5 | mAP@10 | mAP@20 | AUC@5 | failures | ms / pair |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in results.items():
        lines.append(f"| {name} | {r['pairs']} | {100 * r['mAP@5']:.2f} | {100 * r['mAP@10']:.2f} | "
                     f"{100 * r['mAP@20']:.2f} | {100 * r['AUC@5']:.2f} | {r['failures']} | {r['ms_per_pair']:.1f} |")
    return "\n".join(lines)


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=80, help="test pairs (seed --seed)")
    parser.add_argument("--seed", type=int, default=2000, help="test split seed (the project's test split)")
    parser.add_argument("--tune-pairs", type=int, default=40, help="tuning pairs (seed --tune-seed); 0: no tuning")
    parser.add_argument("--tune-seed", type=int, default=1000, help="validation split seed")
    parser.add_argument("--quick", action="store_true", help="a small tuning grid and no OpenCV rows on all matches")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--weights", default="any", help="shipped weights of the network rows: 'any' or 'sift'")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "ransac.json")
    args = parser.parse_args(argv)

    import cv2

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    from kornia_fn import FNFilter

    filt = FNFilter(pretrained=args.weights)
    net, side_info = filt.model, tuple(filt.side_info)

    default = dict(num_hypotheses=128, local_optimization_rounds=3, solver="five_point", sampling_power=8.0,
                   threshold_px=1.0)
    grid = (dict(num_hypotheses=[32, 64], local_optimization_rounds=[3], solver=["five_point"], threshold_px=[1.0])
            if args.quick else
            dict(num_hypotheses=[64, 128, 256], local_optimization_rounds=[3], solver=["five_point"],
                 sampling_power=[4.0, 8.0, 16.0], threshold_px=[1.0]))
    trials: list[dict] = []
    chosen = default
    if args.tune_pairs > 0:
        print(f"tuning on {args.tune_pairs} pairs of seed {args.tune_seed}", file=sys.stderr)
        tune_pairs = load_pairs(args.tune_pairs, args.tune_seed, side_info)
        run_network(net, tune_pairs)
        chosen, trials = tune(tune_pairs, grid)
        print(f"chosen: {chosen}", file=sys.stderr)

    print(f"testing on {args.pairs} pairs of seed {args.seed}", file=sys.stderr)
    pairs = load_pairs(args.pairs, args.seed, side_info)
    run_network(net, pairs)
    rows: dict[str, tuple[Callable, bool]] = {
        "FN-Net + guided RANSAC (tuned)": (lambda p: guided_solver(p, chosen), True),
        "FN-Net + guided RANSAC (default)": (lambda p: guided_solver(p, default), True),
        "FN-Net + Kornia RANSAC on inliers": (lambda p: external_solver(p, "kornia", True), True),
    }
    for method, label in (("magsac", "MAGSAC++"), ("usac", "USAC"), ("ransac", "RANSAC")):
        rows[f"FN-Net + OpenCV {label} on inliers"] = (lambda p, m=method: external_solver(p, m, True), True)
    if not args.quick:
        for method, label in (("magsac", "MAGSAC++"), ("ransac", "RANSAC")):
            rows[f"OpenCV {label} on all"] = (lambda p, m=method: external_solver(p, m, False), False)
    results = {"FN-Net (own weighted eight-point)": own_row(pairs)}
    results.update(evaluate_rows(pairs, rows))

    table = markdown(results)
    print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "test": {"pairs": args.pairs, "seed": args.seed}, "tune": {"pairs": args.tune_pairs, "seed": args.tune_seed},
        "threads": args.threads, "opencv": OPENCV, "chosen": chosen, "default": default, "results": results,
        "tuning": trials, "table": table,
    }, indent=1))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
