"""The `any` weights' PoseLib step: iteration caps and ranked searches on one OANet file (issue #33, 2026-12-24).

    OMP_NUM_THREADS=1 python benchmarks/experiments/any_search.py fountain.hdf5
    OMP_NUM_THREADS=1 python benchmarks/experiments/any_search.py --synthetic 30
    OMP_NUM_THREADS=1 python benchmarks/experiments/any_search.py fountain.hdf5 --accept --only today accepted

Per pair, ``FNFilter(pretrained="any")`` with each variant of its PoseLib step (``GuidedRansacConfig``'s
``poselib_max_iterations``, ``poselib_top_matches``, ``poselib_top_max_iterations``), one after the other on the
same pair (one torch thread). The inputs are keypoints and intrinsics only, as a user without side inputs gives them.
Prints mAP@5 / AUC@5 / AUC@10 of each variant and the median / mean ms of its search (PoseLib's LO-RANSAC) and of the
whole call.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pose_speed import stage_clock  # noqa: E402
from real_pose import load_pairs, synthetic_validation  # noqa: E402

from kornia_fn import FNFilter  # noqa: E402
from kornia_fn.metrics import evaluate_poses, pose_error  # noqa: E402

#: variant name -> GuidedRansacConfig fields.
VARIANTS = {
    "every inlier, PoseLib's own cap (today)": {},
    "every inlier, cap 10,000": {"poselib_max_iterations": 10_000},
    "every inlier, cap 5,000": {"poselib_max_iterations": 5_000},
    "every inlier, cap 2,000": {"poselib_max_iterations": 2_000},
    "top 500, cap 10,000": {"poselib_top_matches": 500},
    "top 300, cap 5,000": {"poselib_top_matches": 300, "poselib_top_max_iterations": 5_000},
}
#: ``--accept``: the screening's early acceptance (``poselib_screen_accept``) without its rejection (a margin that
#: decides no pair: a pose is asked of every pair), one screening after the last stage.
_ACCEPT_ONLY = {"poselib_screen_iterations": 300, "poselib_screen_margin": 1e-9, "poselib_screen_first_stage": False}
ACCEPT_VARIANTS = {
    "accepted at 2 x the verification threshold": {**_ACCEPT_ONLY, "poselib_screen_accept": 2.0},
    "accepted at 1.5 x": {**_ACCEPT_ONLY, "poselib_screen_accept": 1.5},
    "accepted at 1 x": {**_ACCEPT_ONLY, "poselib_screen_accept": 1.0},
}
#: ``--prosac``: PoseLib's PROSAC (``progressive_sampling``) on every inlier ordered by the network's weight (the
#: pair's matches are sorted by a first forward's weights, so the search sees the best first), by cap.
PROSAC_VARIANTS = {
    "PROSAC, every inlier best first, cap 10,000": {"poselib_max_iterations": 10_000},
    "PROSAC, every inlier best first, cap 20,000": {"poselib_max_iterations": 20_000},
    "PROSAC, every inlier best first, PoseLib's own cap": {},
}


def _progressive_options(original):
    def options(*args, **kwargs):
        return {**original(*args, **kwargs), "progressive_sampling": True}
    return options


def _best_first(pair: dict, ranker: FNFilter) -> dict:
    """The pair's matches sorted by the network's weight, highest first."""
    order = ranker(pair)["weights"][0].argsort(descending=True)
    return {key: value[:, order] if key.startswith("keypoints") else value for key, value in pair.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", nargs="?", type=Path)
    parser.add_argument("--synthetic", type=int, default=None, metavar="PAIRS")
    parser.add_argument("--pairs", type=int, default=None)
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "kornia_fn" / "benchmarks")
    parser.add_argument("--prosac", action="store_true", help="also PROSAC on the inliers best first")
    parser.add_argument("--accept", action="store_true", help="also the screening's early acceptance")
    parser.add_argument("--only", nargs="+", default=(), metavar="WORD",
                        help="only the variants whose name contains one of these words")
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = synthetic_validation(args.synthetic, args.cache) if args.synthetic else args.path
    pairs = load_pairs(path, args.pairs)
    filters = {}
    variants = {**VARIANTS, **(PROSAC_VARIANTS if args.prosac else {}), **(ACCEPT_VARIANTS if args.accept else {})}
    if args.only:
        variants = {name: fields for name, fields in variants.items() if any(word in name for word in args.only)}
    ranker = FNFilter(pretrained="any", robust=None)
    import kornia_fn.ransac.external as external
    plain_options = external._poselib_options
    for name, fields in variants.items():
        fn = FNFilter(pretrained="any")
        fn.robust = dataclasses.replace(fn.robust, **fields)
        filters[name] = fn
    errors = {name: [] for name in filters}
    search_ms = {name: [] for name in filters}
    call_ms = {name: [] for name in filters}
    with torch.inference_mode(), stage_clock() as clock:
        for index, pair in enumerate(pairs):
            inputs = {key: pair[key] for key in ("keypoints0", "keypoints1", "K0", "K1")}
            ranked = _best_first(inputs, ranker) if args.prosac else inputs
            for name in filters if index % 2 == 0 else list(filters)[::-1]:
                prosac = name in PROSAC_VARIANTS
                external._poselib_options = _progressive_options(plain_options) if prosac else plain_options
                clock.clear()
                begin = time.perf_counter()
                out = filters[name](ranked if prosac else inputs)
                call_ms[name].append(1000 * (time.perf_counter() - begin))
                search_ms[name].append(1000 * clock.get("search", 0.0))
                errors[name].append(pose_error(out["R"].double(), out["t"].double(), pair["R"], pair["t"]))
    print(f"{path.name}: {len(pairs)} pairs, FNFilter(pretrained='any') on keypoints + K, one thread")
    print("| variant | mAP@5 / AUC@5 / AUC@10 | search ms, median / mean | call ms, median / mean |")
    print("| --- | --- | --- | --- |")
    for name in filters:
        m = evaluate_poses(torch.cat(errors[name]))
        print(f"| {name} | {100 * m['mAP@5']:.1f} / {100 * m['AUC@5']:.1f} / {100 * m['AUC@10']:.1f} | "
              f"{statistics.median(search_ms[name]):.0f} / {statistics.mean(search_ms[name]):.0f} | "
              f"{statistics.median(call_ms[name]):.0f} / {statistics.mean(call_ms[name]):.0f} |")


if __name__ == "__main__":
    main()
