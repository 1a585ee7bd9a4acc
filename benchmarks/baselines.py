"""Robust baselines on all matches: PoseLib and OpenCV at the strong settings against the paper's protocol.

    python benchmarks/baselines.py                          # 100 test-split pairs of 2000 matches
    python benchmarks/baselines.py --pairs 10 --methods usac poselib --protocols strong

Every method of :func:`kornia_fn.ransac.relative_pose_from_pixels`, and the SIFT practitioner's baseline
(``ratio-poselib``: PoseLib on the matches whose synthetic Lowe ratio is at most 0.8; ``ratio-mutual-poselib``: and
mutual), runs on the same synthetic pairs (the project's generator, the test split's seed, pixel keypoints and
intrinsics), one pair per call, and is scored by
:mod:`kornia_fn.metrics` (mAP@5, AUC@5 of the pose error). Reported per method and protocol: the scores, the
median wall time per pair, the pairs that failed (``valid`` False after the retries) and the pairs that needed a
retry. With ``--threads 1`` (the default) torch and OpenCV run single-threaded, as PoseLib does.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any, Optional, Sequence

ROOT = Path(__file__).resolve().parents[1]

import numpy as np
import torch

from kornia_fn.metrics import evaluate_poses, pose_error
from kornia_fn.ransac import POSE_METHODS, PROTOCOLS, ratio_test_mask, relative_pose_from_pixels

#: The test split's seed (training.data.SPLIT_SEED_OFFSETS["test"] with the default seed 0).
TEST_SEED = 2000
DEFAULT_METHODS = ("ratio-poselib", "ratio-mutual-poselib", "poselib", "usac", "magsac", "ransac")
#: The practitioner's SIFT baseline: PoseLib on the matches that pass Lowe's ratio test (0.8), by name; value: mutual.
RATIO_METHODS = {"ratio-poselib": False, "ratio-mutual-poselib": True}


def _intrinsics(focal: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> torch.Tensor:
    fx, fy = np.asarray(focal, np.float64).reshape(-1)
    return torch.tensor([[fx, 0.0, float(cx[0])], [0.0, fy, float(cy[0])], [0.0, 0.0, 1.0]], dtype=torch.float64)


def synthetic_pairs(num_pairs: int, num_correspondences: int, seed: int) -> list[dict[str, torch.Tensor]]:
    """Pixel keypoints ``(1, N, 2)``, intrinsics ``(1, 3, 3)`` and the true motion of every synthetic pair."""
    from kornia_fn.data.synthetic import SyntheticConfig, iter_synthetic_pairs

    config = SyntheticConfig(num_correspondences=num_correspondences)
    pairs = []
    for pair in iter_synthetic_pairs(num_pairs, config, seed=seed):
        pairs.append({
            "kp0": torch.from_numpy(np.asarray(pair["keypoints0"], np.float64))[None],
            "kp1": torch.from_numpy(np.asarray(pair["keypoints1"], np.float64))[None],
            "K0": _intrinsics(pair["f1s"], pair["cx1s"], pair["cy1s"])[None],
            "K1": _intrinsics(pair["f2s"], pair["cx2s"], pair["cy2s"])[None],
            "R": torch.from_numpy(np.asarray(pair["Rs"], np.float64))[None],
            "t": torch.from_numpy(np.asarray(pair["ts"], np.float64))[None],
            "ratio": torch.from_numpy(np.asarray(pair["ratios"], np.float64))[None],
            "mutual": torch.from_numpy(np.asarray(pair["mutuals"], np.float64))[None],
        })
    return pairs


def run_method(pairs: Sequence[dict[str, torch.Tensor]], method: str, protocol: str) -> dict[str, Any]:
    """Scores, times and failures of one method under one protocol, pair by pair."""
    errors, times, failed, retried = [], [], 0, 0
    for pair in pairs:
        begin = time.perf_counter()
        mask = None
        if method in RATIO_METHODS:
            mask = ratio_test_mask(pair["ratio"], pair["mutual"] if RATIO_METHODS[method] else None)
        out = relative_pose_from_pixels(pair["kp0"], pair["kp1"], pair["K0"], pair["K1"],
                                        "poselib" if method in RATIO_METHODS else method, mask, protocol=protocol)
        times.append(time.perf_counter() - begin)
        errors.append(pose_error(out.R, out.t, pair["R"], pair["t"]))
        failed += int((~out.valid).sum())
        retried += int((out.attempts > 1).sum())
    scores = evaluate_poses(torch.cat(errors))
    return {"method": method, "protocol": protocol, "pairs": len(pairs), "mAP@5": scores["mAP@5"],
            "AUC@5": scores["AUC@5"], "mAP@20": scores["mAP@20"], "median_time_s": statistics.median(times),
            "failed_pairs": failed, "retried_pairs": retried}


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| method | protocol | mAP@5 | AUC@5 | mAP@20 | median time / pair | failed | retried |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['protocol']} | {100 * r['mAP@5']:.1f} | {100 * r['AUC@5']:.1f} | "
                     f"{100 * r['mAP@20']:.1f} | {1000 * r['median_time_s']:.1f} ms | {r['failed_pairs']} | "
                     f"{r['retried_pairs']} |")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--correspondences", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=TEST_SEED)
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=(*RATIO_METHODS, *POSE_METHODS))
    parser.add_argument("--protocols", nargs="+", default=["strong", "paper"], choices=sorted(PROTOCOLS))
    parser.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    import cv2

    cv2.setNumThreads(args.threads)
    pairs = synthetic_pairs(args.pairs, args.correspondences, args.seed)
    rows = []
    for protocol in args.protocols:
        for method in args.methods:
            rows.append(run_method(pairs, method, protocol))
            print(json.dumps(rows[-1]), flush=True)
    print(f"\n{len(pairs)} synthetic pairs (seed {args.seed}), {args.correspondences} matches each, all matches\n")
    print(markdown_table(rows))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"pairs": len(pairs), "seed": args.seed, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
