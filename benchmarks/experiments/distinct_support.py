"""The decision before the network: the search on a pair's distinctive matches that chose ``DISTINCT_SUPPORT_*``
(issue #31, 2026-12-25; docs/sfm.md, "Deciding before the network").

    OMP_NUM_THREADS=1 python benchmarks/experiments/distinct_support.py --rows support-rows.json
    python benchmarks/experiments/distinct_support.py --from-rows support-rows.json

A verified pair needs ``VerificationConfig.min_distinct_inliers`` (10) robust inliers among its distinctive matches
(Lowe's ratio test and the mutual check), so a pair whose distinctive matches alone support fewer under one
geometry cannot be verified. ``kornia_fn.sfm.verification.distinct_support`` finds such a support by PoseLib's
LO-RANSAC on those matches alone. For each (iterations, threshold) of the grid: how many pairs the full decision
verifies would be lost (support under 10) and how many of those it rejects would skip the network, on the validation
pairs (benchmarks/verification.py's: the fountain's 55 and its 55 mirrored ones, 100 synthetic related and 100
unrelated; where the rule is chosen) and on the temple's 120 (report only). The full decision is
``kornia-fn reconstruct``'s (``kornia_fn.tools.common.load_filter`` with its screening) without the search.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import verification as bench  # noqa: E402

from kornia_fn.data.synthetic import SyntheticConfig, synthesize_pair  # noqa: E402
from kornia_fn.io import read_colmap_model, read_middlebury_par  # noqa: E402
from kornia_fn.matching import match_features  # noqa: E402
from kornia_fn.sfm.pairs import filter_pairs  # noqa: E402
from kornia_fn.sfm.verification import (VerificationConfig, decide, distinct_matches, distinct_support,  # noqa: E402
                                        verification_scores)
from kornia_fn.tools.common import SFM_MAX_ITERATIONS, SFM_SCREEN_ITERATIONS, load_filter, screen_accept  # noqa: E402

ITERATIONS = (50, 100, 150, 200, 300)
THRESHOLDS_PX = (1.0, 1.5, 2.0)
SETS = ("fountain", "synthetic related", "synthetic unrelated", "temple")


def _supports(kp0, kp1, K0, K1, distinct) -> dict[str, int]:
    bound = VerificationConfig().min_distinct_inliers
    return {f"{iterations} {threshold}": int(distinct_support(kp0[None], kp1[None], K0[None], K1[None], distinct[None],
                                                             iterations, threshold, enough=bound)[0])
            for iterations in ITERATIONS for threshold in THRESHOLDS_PX}


def _scene_rows(fn, name: str, images: dict, pairs: list) -> list[dict]:
    rows = []
    for result in filter_pairs(fn, images, pairs):
        a, b = images[result.name0], images[result.name1]
        m = match_features("opencv-sift", a.keypoints, a.descriptors, b.keypoints, b.descriptors)
        rows.append({"set": name, "pair": [result.name0, result.name1], "verified": result.verified,
                     "support": _supports(m["keypoints0"], m["keypoints1"], a.K.float(), b.K.float(),
                                          distinct_matches(m))})
    return rows


def _synthetic_rows(fn, count: int) -> list[dict]:
    """benchmarks/verification.py's synthetic pairs (seed 5000): pair i, and image 0 of pair i with image 1 of i + 1."""
    pairs = [synthesize_pair(SyntheticConfig(num_correspondences=2000), 5000, i) for i in range(count + 1)]

    def K(p, i):
        f, cx, cy = p[f"f{i}s"][0], p[f"cx{i}s"][0], p[f"cy{i}s"][0]
        return torch.tensor([[f[0], 0, cx], [0, f[1], cy], [0, 0, 1]], dtype=torch.float32)

    rows = []
    for i in range(count):
        p = pairs[i]
        for name, q in (("synthetic related", p), ("synthetic unrelated", pairs[i + 1])):
            n = min(len(p["keypoints0"]), len(q["keypoints1"]))
            data = {"keypoints0": torch.as_tensor(p["keypoints0"][:n], dtype=torch.float32),
                    "keypoints1": torch.as_tensor(q["keypoints1"][:n], dtype=torch.float32),
                    "ratio": torch.as_tensor(p["ratios"][:n]), "mutual": torch.as_tensor(p["mutuals"][:n])}
            with torch.inference_mode():
                out = fn({**data, "K0": K(p, 1), "K1": K(q, 2)})
            distinct = distinct_matches(data)
            scores = verification_scores({k: out[k] for k in ("weights", "inliers", "valid")}, distinct=distinct)
            verified = bool(decide(scores, out["valid"].reshape(1))[0][0])
            rows.append({"set": name, "pair": [i, i + (name == "synthetic unrelated")], "verified": verified,
                         "support": _supports(data["keypoints0"], data["keypoints1"], K(p, 1), K(q, 2), distinct)})
    return rows


def compute(synthetic: int) -> list[dict]:
    torch.set_num_threads(1)
    fn, _ = load_filter("auto", SFM_MAX_ITERATIONS, 1, SFM_SCREEN_ITERATIONS, screen_accept(SFM_SCREEN_ITERATIONS, True))
    cameras = read_colmap_model(bench.FOUNTAIN)
    images = bench.load_scene(bench.FOUNTAIN, cameras, 1600, mirror=True)
    pairs = list(itertools.combinations(sorted(cameras), 2))
    rows = _scene_rows(fn, "fountain", images, pairs + [(a, "mirror:" + b) for a, b in pairs])
    rows += _synthetic_rows(fn, synthetic)
    cameras = read_middlebury_par(bench.TEMPLE / "templeSR_par.txt")
    images = bench.load_scene(bench.TEMPLE, cameras, 1600)
    return rows + _scene_rows(fn, "temple", images, list(itertools.combinations(sorted(cameras), 2)))


def report(rows: list[dict]) -> None:
    bound = VerificationConfig().min_distinct_inliers
    print("| iterations | threshold (px) | " + " | ".join(f"{name}: verified lost, others rejected" for name in SETS)
          + " |")
    print("| --- | --- | " + " | ".join("---" for _ in SETS) + " |")
    for iterations in ITERATIONS:
        for threshold in THRESHOLDS_PX:
            key, cells = f"{iterations} {threshold}", []
            for name in SETS:
                group = [r for r in rows if r["set"] == name]
                verified = [r for r in group if r["verified"]]
                others = [r for r in group if not r["verified"]]
                lost = sum(r["support"][key] < bound for r in verified)
                early = sum(r["support"][key] < bound for r in others)
                cells.append(f"{lost} of {len(verified)}, {early} of {len(others)}")
            print(f"| {iterations} | {threshold:g} | " + " | ".join(cells) + " |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=Path, help="write every pair's verdict and supports here")
    parser.add_argument("--from-rows", type=Path, help="the report alone, from saved rows")
    parser.add_argument("--synthetic", type=int, default=100, help="synthetic related (and unrelated) pairs")
    args = parser.parse_args(argv)
    rows = json.loads(args.from_rows.read_text()) if args.from_rows else compute(args.synthetic)
    if args.rows:
        args.rows.write_text(json.dumps(rows))
    report(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
