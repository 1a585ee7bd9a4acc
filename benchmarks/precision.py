"""Mixed precision: does ``torch.autocast`` keep FNFilter's inliers? The shipped weights on the synthetic test split.

    python benchmarks/precision.py                       # 50 test pairs (seed 2000), bfloat16 and float16 autocast
    python benchmarks/precision.py --pairs 300 --weights sift --out benchmarks/results/precision.json

Each pair runs through ``FNFilter(pretrained=WEIGHTS)`` (pixels in, inliers out) once in float32 and once under
``torch.autocast(device, dtype)``; a match agrees when its inlier decision is the same. Pairs are the test split of
the shipped weights' training setup: ``kornia_fn.data.synthetic`` defaults, 2000 correspondences, seed 2000, read
back through :class:`kornia_fn.data.oanet.OANetPairs` as a user's file would be.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
import torch

#: The seed of the synthetic test split (train, validation, test: seed, seed + 1000, seed + 2000; docs/training.md).
TEST_SPLIT_SEED = 2000


def filter_inputs(pairs, side_info: tuple[str, ...]) -> list[dict[str, torch.Tensor]]:
    """The pairs of an :class:`~kornia_fn.data.oanet.OANetPairs` as FNFilter's input dicts: pixel keypoints, K and
    the side inputs ``side_info`` names."""
    from kornia.geometry.conversions import denormalize_points_with_intrinsics

    from kornia_fn.data.oanet import filter_side_info

    names = filter_side_info(pairs.side_info)
    inputs = []
    for pair in pairs:
        xs, K0, K1 = pair["xs"], pair["K0"], pair["K1"]
        data = {
            "keypoints0": denormalize_points_with_intrinsics(xs[:, :2], K0),
            "keypoints1": denormalize_points_with_intrinsics(xs[:, 2:], K1),
            "K0": K0,
            "K1": K1,
        }
        data.update({name: pair["side"][:, i] for i, name in enumerate(names) if name in side_info})
        inputs.append(data)
    return inputs


def inlier_agreement(fn, inputs: list[dict[str, torch.Tensor]], dtype: torch.dtype, device: str = "cpu") -> dict:
    """Share of matches whose inlier decision under ``torch.autocast(device, dtype)`` equals float32's.

    Returns:
        ``agreement`` (all matches), ``worst_pair_agreement``, ``max_logit_difference``, ``inliers_float32`` and
        ``inliers_autocast`` (totals), ``matches``, ``float32_s`` and ``autocast_s`` (summed forward times).
    """
    fn = fn.eval().to(device)
    warmup = {k: v.to(device) for k, v in inputs[0].items()}
    with torch.inference_mode(), torch.autocast(device, dtype=dtype):
        fn(warmup)
    same = total = kept32 = kept_low = 0
    worst, max_diff, time32, time_low = 1.0, 0.0, 0.0, 0.0
    for data in inputs:
        data = {k: v.to(device) for k, v in data.items()}
        with torch.inference_mode():
            begin = time.perf_counter()
            reference = fn(data)
            time32 += time.perf_counter() - begin
            begin = time.perf_counter()
            with torch.autocast(device, dtype=dtype):
                low = fn(data)
            time_low += time.perf_counter() - begin
        agree = reference["inliers"] == low["inliers"]
        same, total = same + int(agree.sum()), total + agree.numel()
        kept32, kept_low = kept32 + int(reference["inliers"].sum()), kept_low + int(low["inliers"].sum())
        worst = min(worst, float(agree.float().mean()))
        max_diff = max(max_diff, float((reference["logits"] - low["logits"].float()).abs().max()))
    return {"agreement": same / total, "worst_pair_agreement": worst, "max_logit_difference": max_diff,
            "inliers_float32": kept32, "inliers_autocast": kept_low, "matches": total, "float32_s": time32,
            "autocast_s": time_low}


def test_split_inputs(num_pairs: int, side_info: tuple[str, ...], folder: Path) -> list[dict[str, torch.Tensor]]:
    """The first ``num_pairs`` pairs of the synthetic test split, written to ``folder`` and read back."""
    from kornia_fn.data.oanet import OANetPairs
    from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split

    path = generate_synthetic_split(folder / "test.hdf5", num_pairs, SyntheticConfig(), seed=TEST_SPLIT_SEED,
                                    progress=False)
    return filter_inputs(OANetPairs(path), side_info)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=50)
    parser.add_argument("--weights", default="sift", help="shipped weights name or checkpoint path")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dtypes", default="bfloat16,float16")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from kornia_fn import FNFilter

    fn = FNFilter(pretrained=args.weights)
    with tempfile.TemporaryDirectory() as folder:
        inputs = test_split_inputs(args.pairs, fn.side_info, Path(folder))
    results = {"weights": args.weights, "pairs": args.pairs, "device": args.device, "torch": torch.__version__,
               "threads": torch.get_num_threads()}
    for name in args.dtypes.split(","):
        results[name] = inlier_agreement(fn, inputs, getattr(torch, name), args.device)
    print(json.dumps(results, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
