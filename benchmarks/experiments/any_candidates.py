"""Keypoints-only candidates for the `any` weights on the validation data (issue #30, 2026-12-24).

    OMP_NUM_THREADS=1 python benchmarks/experiments/any_candidates.py --fountain fountain.hdf5 \
        --aliked fountain_aliked.hdf5 NAME=WEIGHTS [NAME=WEIGHTS ...] [--poselib]

Per file (the fountain's SIFT dump, its ALIKED dump, the synthetic validation split's first 30 pairs), each weights
file as ``FNFilter(pretrained=WEIGHTS)`` on keypoints and intrinsics only (its CPU default robust step), and with
``--poselib`` PoseLib on all matches (1 px); prints mAP@5 / AUC@5. ``NAME=any`` runs the shipped file. Chose the
stage-2 step of the shipped `any` weights (kornia_fn/pretrained/fn_net_any.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from real_pose import baseline, load_pairs, synthetic_validation  # noqa: E402

from kornia_fn import FNFilter  # noqa: E402
from kornia_fn.metrics import evaluate_poses, pose_error  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("weights", nargs="+", metavar="NAME=WEIGHTS")
    parser.add_argument("--fountain", type=Path, required=True, help="the fountain's `kornia-fn dump` (SIFT)")
    parser.add_argument("--aliked", type=Path, help="the fountain's `kornia-fn dump --features aliked --max-size 800`")
    parser.add_argument("--synthetic", type=int, default=30)
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "kornia_fn" / "benchmarks")
    parser.add_argument("--poselib", action="store_true", help="also PoseLib on all matches")
    args = parser.parse_args()
    torch.set_num_threads(1)
    files = {"fountain, SIFT": args.fountain, "fountain, ALIKED": args.aliked,
             "synthetic val": synthetic_validation(args.synthetic, args.cache)}
    filters = {name: FNFilter(pretrained=w) for name, w in (spec.split("=", 1) for spec in args.weights)}
    for label, path in files.items():
        if path is None:
            continue
        pairs = load_pairs(path)
        errors = {name: [] for name in [*filters, *(["PoseLib all"] if args.poselib else [])]}
        with torch.inference_mode():
            for pair in pairs:
                inputs = {key: pair[key] for key in ("keypoints0", "keypoints1", "K0", "K1")}
                for name, fn in filters.items():
                    out = fn(inputs)
                    errors[name].append(pose_error(out["R"].double(), out["t"].double(), pair["R"], pair["t"]))
                if args.poselib:
                    fit = baseline(pair, "poselib")
                    errors["PoseLib all"].append(pose_error(fit.R.double(), fit.t.double(), pair["R"], pair["t"]))
        summary = {name: evaluate_poses(torch.cat(e)) for name, e in errors.items()}
        print(f"{label} ({len(pairs)} pairs): " + "; ".join(
            f"{name} {100 * m['mAP@5']:.1f} / {100 * m['AUC@5']:.1f}" for name, m in summary.items()), flush=True)


if __name__ == "__main__":
    main()
