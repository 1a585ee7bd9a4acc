"""``kornia-fn demo``: FNFilter on fresh synthetic pairs, its pose alone and with RANSAC on its inliers, beside
RANSAC on all matches."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any, Optional, Sequence

import torch

from kornia_fn.errors import InputError
from kornia_fn.tools import (
    PERCENT_UNITS,
    HelpFormatter,
    Stages,
    add_device_arguments,
    device_and_precision,
    in_percent,
    network_autocast,
    positive_int,
    seed_int,
)

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kornia-fn demo", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--pairs", type=positive_int, default=8, help="synthetic pairs to run on")
    parser.add_argument("--correspondences", type=positive_int, default=2000, help="correspondences per pair")
    parser.add_argument("--seed", type=seed_int, default=12345, help="seed of the synthetic pairs")
    parser.add_argument("--pretrained", default="any",
                        help="a name of the shipped weights ('any', 'sift'; 'true' = 'any'), 'false' or a checkpoint path")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_device_arguments(parser)
    return parser


def _rounded(errors: list[torch.Tensor]) -> dict[str, Any]:
    from kornia_fn.metrics import evaluate_poses

    summary = in_percent(evaluate_poses(torch.cat(errors)))
    return {key: round(value, 2) if key == "median_error" else value for key, value in summary.items() if key != "units"}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn demo``; prints one JSON line per pair and a summary, returns 0."""
    from kornia.geometry.conversions import denormalize_points_with_intrinsics

    from kornia_fn import FNFilter
    from kornia_fn.data.oanet import OANetPairs, filter_side_info
    from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split
    from kornia_fn.metrics import pose_error
    from kornia_fn.pretrained import DEFAULT_WEIGHTS, PRETRAINED_WEIGHTS
    from kornia_fn.progress import progress
    from kornia_fn.ransac import relative_pose as robust_relative_pose

    args = _parser().parse_args(argv)
    try:
        device, amp = device_and_precision(args)
    except InputError as error:
        raise SystemExit(f"kornia-fn demo: {error}") from None
    stages = Stages("kornia-fn demo", enabled=not args.quiet)
    pretrained: Any = {"true": DEFAULT_WEIGHTS, "false": False}.get(args.pretrained.lower(), args.pretrained)
    if pretrained in PRETRAINED_WEIGHTS and not PRETRAINED_WEIGHTS[pretrained].is_file():
        print(f"no shipped weights {pretrained!r} in this build: running with random weights", file=sys.stderr)
        pretrained = False
    stages(f"loading FNFilter (pretrained={pretrained!r})")
    try:
        fn = FNFilter(pretrained=pretrained).eval().to(device)
    except (InputError, FileNotFoundError) as error:  # a missing, truncated, crafted or foreign file, NaN weights
        raise SystemExit(f"kornia-fn demo: {error}") from None
    rows = []
    errors_fn, errors_fn_ransac, errors_ransac = [], [], []
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "demo.hdf5"
        stages(f"generating {args.pairs} synthetic pairs of {args.correspondences} matches")
        try:
            generate_synthetic_split(path, args.pairs, SyntheticConfig(num_correspondences=args.correspondences),
                                     seed=args.seed, progress=False)
        except MemoryError:
            raise SystemExit(f"kornia-fn demo: not enough memory for pairs of {args.correspondences:,} "
                             "correspondences; ask for fewer (--correspondences)") from None
        pairs = OANetPairs(path)
        names = filter_side_info(pairs.side_info)
        stages("FNFilter, RANSAC on its inliers and RANSAC on all matches, pair by pair")
        for pair in progress(pairs, len(pairs), "kornia-fn demo", enabled=not args.quiet):
            xs, K0, K1 = pair["xs"][None], pair["K0"][None], pair["K1"][None]
            kp0 = denormalize_points_with_intrinsics(xs[..., :2], K0[:, None])
            kp1 = denormalize_points_with_intrinsics(xs[..., 2:], K1[:, None])
            side = {name: pair["side"][None, :, i] for i, name in enumerate(names) if name in fn.side_info}
            data = {"keypoints0": kp0, "keypoints1": kp1, "K0": K0, "K1": K1, **side}
            with torch.inference_mode(), network_autocast(device, amp):  # FNFilter keeps its geometry out of autocast
                out = fn({key: value.to(device) for key, value in data.items()})
            out = {key: value.cpu() if isinstance(value, torch.Tensor) else value for key, value in out.items()}
            R_gt, t_gt, labels = pair["R"][None], pair["t"][None], pair["labels"]
            err_fn = pose_error(out["R"], out["t"], R_gt, t_gt)
            fit = robust_relative_pose(xs[..., :2], xs[..., 2:], "ransac", protocol="paper")
            err_ransac = pose_error(fit.R, fit.t, R_gt, t_gt)
            fit = robust_relative_pose(xs[..., :2], xs[..., 2:], "ransac", out["inliers"], protocol="paper")
            err_fn_ransac = pose_error(fit.R, fit.t, R_gt, t_gt)
            errors_fn.append(err_fn)
            errors_fn_ransac.append(err_fn_ransac)
            errors_ransac.append(err_ransac)
            inliers = out["inliers"][0]
            rows.append({
                "pair": len(rows), "matches": int(labels.numel()), "true_inliers": int(labels.sum()),
                "kept": int(inliers.sum()), "kept_true": int((inliers & labels).sum()),
                "pose_error_fn_deg": round(float(err_fn), 2),
                "pose_error_fn_ransac_deg": round(float(err_fn_ransac), 2),
                "pose_error_ransac_all_deg": round(float(err_ransac), 2),
            })
        pairs.close()
    for row in rows:
        print(json.dumps(row))
    summary = {
        "weights": str(PRETRAINED_WEIGHTS[pretrained] if pretrained in PRETRAINED_WEIGHTS else pretrained),
        "device": str(device),
        "precision": args.precision,
        "fn_net": _rounded(errors_fn),
        "fn_net+ransac": _rounded(errors_fn_ransac),
        "ransac_all_matches": _rounded(errors_ransac),
        "units": PERCENT_UNITS,
    }
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
