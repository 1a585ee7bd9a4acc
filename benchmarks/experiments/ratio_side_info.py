"""What Lowe's ratio test (0.8) and the mutual check keep of an OANet file's matches (labelled inliers / outliers).

    python benchmarks/experiments/ratio_side_info.py FILE.hdf5 [FILE.hdf5 ...] [--max-pairs 100] [--ratio 0.8]

For each file: the share of labelled inliers and of outliers that :func:`kornia_fn.ransac.ratio_test_mask` keeps,
without and with the mutual check, the median share of inliers per pair before and after, and the matches kept per
pair. Answers whether a file's ``ratios`` / ``mutuals`` are meaningful side information (issue #29).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch

from kornia_fn.data.oanet import OANetPairs
from kornia_fn.ransac import LOWE_RATIO, ratio_test_mask


def summarize(path: Path, max_pairs: int, ratio: float) -> str:
    """One line: the inliers and outliers the ratio test keeps (and with the mutual check) on ``path``'s pairs."""
    kept = {"ratio": torch.zeros(2), "ratio+mutual": torch.zeros(2)}
    totals, shares = torch.zeros(2), {"all": [], "ratio": [], "ratio+mutual": []}
    for pair in OANetPairs(path, side_info=("ratios", "mutuals"), max_pairs=max_pairs):
        labels = pair["labels"].bool()
        masks = {"ratio": ratio_test_mask(pair["side"][:, 0], max_ratio=ratio),
                 "ratio+mutual": ratio_test_mask(pair["side"][:, 0], pair["side"][:, 1], max_ratio=ratio)}
        totals += torch.tensor([labels.sum(), (~labels).sum()])
        shares["all"].append(float(labels.float().mean()))
        for name, mask in masks.items():
            kept[name] += torch.tensor([(labels & mask).sum(), (~labels & mask).sum()])
            shares[name].append(float(labels[mask].float().mean()) if mask.any() else 0.0)
    pairs = len(shares["all"])
    parts = [f"{path.name}: {pairs} pairs, ratio <= {ratio:g}"]
    for name, (inliers, outliers) in kept.items():
        parts.append(f"{name} keeps {100 * inliers / totals[0]:.1f} % of inliers, {100 * outliers / totals[1]:.1f} % "
                     f"of outliers, {(inliers + outliers) / pairs:.0f} matches per pair")
    parts.append("median inlier share " + ", ".join(f"{name} {100 * statistics.median(v):.1f} %"
                                                   for name, v in shares.items()))
    return "; ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", type=Path, help="OANet files with ratios and mutuals")
    parser.add_argument("--max-pairs", type=int, default=100)
    parser.add_argument("--ratio", type=float, default=LOWE_RATIO)
    args = parser.parse_args()
    for path in args.paths:
        print(summarize(path, args.max_pairs, args.ratio))


if __name__ == "__main__":
    main()
