"""The verification decision (kornia_fn.sfm.verification): its scores on validation data, and on the temple.

Validation (where the rule is chosen):
- synthetic pairs (kornia_fn.data.synthetic defaults, seed 5000) and as many synthetic *unrelated* pairs (image 0
  of pair i with image 1 of pair i + 1: matches between two different scenes);
- Strecha's fountain (real, 11 images, 55 pairs; related = the ground-truth views overlap,
  kornia_fn.sfm.evaluation.overlapping_pairs), plus unrelated real pairs: each image against the mirror image of
  another one (SIFT is not mirror-invariant, so its matches are those of two different scenes).
Test (report only, never tuned on): the temple's 120 pairs, related = overlapping ground-truth views.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/verification.py [--weights auto] [--max-iterations N|none] \
        [--rows ROWS.json]
    .venv/bin/python benchmarks/verification.py --from-rows ROWS.json   # the report alone, from saved scores
    for n in 250 500 1000 2000; do OMP_NUM_THREADS=1 .venv/bin/python benchmarks/verification.py \
        --num-features $n --rows rows-$n.json; done
    .venv/bin/python benchmarks/verification.py --scaling rows-*.json   # the threshold's law in the matches
    for a in 0 1.5 2 3 4; do OMP_NUM_THREADS=1 .venv/bin/python benchmarks/verification.py --screening \
        --screen-accept $a --rows rows-accept-$a.json; done          # reconstruct's screening, and its acceptance

FNFilter is ``kornia-fn reconstruct``'s (``kornia_fn.tools.common.load_filter``): the ``auto`` weights, its PoseLib
step on every network inlier, capped at ``kornia_fn.tools.common.SFM_MAX_ITERATIONS`` (``--max-iterations``). Prints, per score, the validation scores of
correct and wrong pairs; for the default score, the correct and wrong validation pairs kept at each threshold (the
default is the middle of the best ones); and the temple's precision / recall at the default rule
(kornia_fn.sfm.verification.VerificationConfig()); then the pose errors of the real pairs verified by it, beside the
full decision's. ``--screening`` adds ``reconstruct``'s screening searches (``SFM_SCREEN_ITERATIONS``) and
``--screen-accept A`` its acceptance of the pairs scoring at least A times their threshold there
(``GuidedRansacConfig.poselib_screen_accept``).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from kornia_fn.data.synthetic import SyntheticConfig, synthesize_pair
from kornia_fn.geometry import ground_truth_motion
from kornia_fn.io import read_colmap_model, read_image, read_middlebury_par, scale_intrinsics
from kornia_fn.metrics import pose_auc, pose_error
from kornia_fn.sfm.evaluation import overlapping_pairs
from kornia_fn.sfm.pairs import ImageEntry, filter_pairs
from kornia_fn.sfm.verification import VERIFICATION_SCORES, VerificationConfig, decide, score_thresholds
from kornia_fn.tools.common import SFM_MAX_ITERATIONS, SFM_SCREEN_ITERATIONS, load_filter, max_iterations_argument
from kornia_fn.tools.features import image_features

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
FOUNTAIN = DATA / "strecha-fountain-P11"
TEMPLE = DATA / "middlebury-temple-sparse-ring"
ALL = VerificationConfig(min_score=0.0, min_inliers=0, min_distinct_inliers=0)


def load_scene(folder: Path, cameras: dict, max_size: int, mirror: bool = False,
               num_features: int = 2000) -> dict[str, ImageEntry]:
    images = {}
    for name, camera in cameras.items():
        path = folder / name if (folder / name).is_file() else folder / "images" / name
        gray, sx, sy = read_image(path, max_size)
        K = scale_intrinsics(camera.K, sx, sy)
        keypoints, descriptors = image_features(gray, "opencv-sift", num_features)
        images[name] = ImageEntry(keypoints, descriptors, K, gray.shape[:2])
        if mirror:
            flipped = np.ascontiguousarray(gray[:, ::-1])
            Kf = K.clone()
            Kf[0, 2] = gray.shape[1] - 1 - K[0, 2]
            keypoints, descriptors = image_features(flipped, "opencv-sift", num_features)
            images["mirror:" + name] = ImageEntry(keypoints, descriptors, Kf, gray.shape[:2])
    return images


def scene_scores(fn, images, cameras, pairs):
    rows = []
    for result in filter_pairs(fn, images, pairs, ALL):
        row = dict(result.scores, valid=result.valid, pair=(result.name0, result.name1))
        if result.name0 in cameras and result.name1 in cameras:
            a, b = cameras[result.name0], cameras[result.name1]
            R, t = ground_truth_motion(a.R, a.t, b.R, b.t)
            row["error"] = float(pose_error(result.R[None].double(), result.t.reshape(1, 3).double(), R[None],
                                            t[None])[0])
        rows.append(row)
    return rows


def synthetic_scores(fn, count: int, num_matches: int = 2000) -> tuple[list, list]:
    config = SyntheticConfig(num_correspondences=num_matches)
    pairs = [synthesize_pair(config, 5000, i) for i in range(count + 1)]

    def K(p, i):
        f, cx, cy = p[f"f{i}s"][0], p[f"cx{i}s"][0], p[f"cy{i}s"][0]
        return torch.tensor([[f[0], 0, cx], [0, f[1], cy], [0, 0, 1]], dtype=torch.float32)

    def run(kp0, kp1, ratio, mutual, K0, K1):
        data = {"keypoints0": torch.as_tensor(kp0, dtype=torch.float32), "keypoints1": torch.as_tensor(kp1, dtype=torch.float32),
                "ratio": torch.as_tensor(ratio), "mutual": torch.as_tensor(mutual), "K0": K0, "K1": K1}
        with torch.inference_mode():
            out = fn(data)
        from kornia_fn.sfm.verification import distinct_matches, verification_scores
        scores = verification_scores({k: out[k] for k in ("weights", "inliers", "valid")},
                                     distinct=distinct_matches(data))
        return {k: float(v[0]) for k, v in scores.items()} | {"valid": bool(out["valid"])}

    related, unrelated = [], []
    for i in range(count):
        p, q = pairs[i], pairs[i + 1]
        related.append(run(p["keypoints0"], p["keypoints1"], p["ratios"], p["mutuals"], K(p, 1), K(p, 2)))
        n = min(len(p["keypoints0"]), len(q["keypoints1"]))
        unrelated.append(run(p["keypoints0"][:n], q["keypoints1"][:n], p["ratios"][:n], p["mutuals"][:n], K(p, 1),
                             K(q, 2)))
    return related, unrelated


def quantiles(values):
    values = sorted(values)
    if not values:
        return "-"
    q = lambda f: values[min(len(values) - 1, int(f * len(values)))]
    return f"min {values[0]:.1f} p05 {q(0.05):.1f} median {statistics.median(values):.1f} p95 {q(0.95):.1f} max {values[-1]:.1f}"


def compute(args) -> dict:
    """Every pair's scores: synthetic related / unrelated, the fountain (and its mirrored pairs), the temple."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    screening = args.screening or args.screen_accept > 0
    # the tools' own filter (kornia-fn reconstruct's, with --screening its screening)
    fn, _ = load_filter(args.weights, args.max_iterations, screen_iterations=SFM_SCREEN_ITERATIONS if screening else 0)
    fn.robust = dataclasses.replace(fn.robust, poselib_screen_accept=args.screen_accept)
    syn_pos, syn_neg = synthetic_scores(fn, args.synthetic, args.num_features)
    cameras = read_colmap_model(FOUNTAIN)
    images = load_scene(FOUNTAIN, cameras, args.max_size, mirror=True, num_features=args.num_features)
    names = sorted(cameras)
    sizes = {name: images[name].size for name in names}
    scaled = {name: cameras[name]._replace(K=images[name].K.double()) for name in names}
    related = overlapping_pairs(scaled, sizes)
    pairs = list(itertools.combinations(names, 2))
    rows = scene_scores(fn, images, cameras, pairs + [(a, "mirror:" + b) for a, b in pairs])
    dump = {"synthetic_related": syn_pos, "synthetic_unrelated": syn_neg,
            "fountain": [dict(r, overlap=tuple(r["pair"]) in related) for r in rows]}
    cameras = read_middlebury_par(TEMPLE / "templeSR_par.txt")
    images = load_scene(TEMPLE, cameras, args.max_size, num_features=args.num_features)
    names = sorted(cameras)
    related = overlapping_pairs(cameras, {name: images[name].size for name in names})
    rows = scene_scores(fn, images, cameras, list(itertools.combinations(names, 2)))
    dump["temple"] = [dict(r, overlap=tuple(r["pair"]) in related) for r in rows]
    return dump


def kept(row, config) -> bool:
    keys = (*VERIFICATION_SCORES, "num_matches", *(["distinct_inliers"] if "distinct_inliers" in row else []))
    return bool(decide({k: torch.tensor([row[k]]) for k in keys},
                       torch.tensor([row["valid"]]),
                       config)[0])


def report(dump: dict, config: VerificationConfig) -> None:
    syn_pos, syn_neg, fountain = dump["synthetic_related"], dump["synthetic_unrelated"], dump["fountain"]
    mirrored = [r for r in fountain if r["pair"][1].startswith("mirror:")]
    real = [r for r in fountain if r not in mirrored]
    print(f"validation: {len(syn_pos)} synthetic related, {len(syn_neg)} unrelated; fountain {len(real)} pairs "
          f"({sum(r['overlap'] for r in real)} overlapping), {len(mirrored)} mirrored")
    for score in VERIFICATION_SCORES:
        print(f"\n{score}:")
        for label, group in (("synthetic related", syn_pos), ("synthetic unrelated", syn_neg),
                             ("fountain, pose error < 5 deg", [r for r in real if r["error"] < 5]),
                             ("fountain, pose error >= 10 deg", [r for r in real if r["error"] >= 10]),
                             ("fountain mirrored", mirrored)):
            print(f"  {label:30s} {quantiles([r[score] for r in group])}")
    # The choice: correct pairs kept less wrong pairs kept, on validation only.
    good = syn_pos + [r for r in real if r["error"] < 5]
    bad = syn_neg + [r for r in real if r["error"] >= 10]
    print(f"\n{config.score} threshold: correct pairs kept (of {len(good)}), wrong pairs kept (of {len(bad)}), net")
    for threshold in (20, 25, 30, 35, 40, 45, 50, 55, 60):
        rule = dataclasses.replace(config, min_score=threshold)
        g, b = sum(kept(r, rule) for r in good), sum(kept(r, rule) for r in bad)
        print(f"  {threshold:4g}  {g:4d}  {b:4d}  {g - b:4d}")
    temple = dump["temple"]
    overlapping = [r for r in temple if r["overlap"]]
    chosen = [r for r in temple if kept(r, config)]
    tp = sum(r["overlap"] for r in chosen)
    correct = [r for r in overlapping if r["error"] < 5]
    print(f"\ntemple (test, {config}): {len(overlapping)} overlapping pairs of {len(temple)}; verified "
          f"{len(chosen)}: precision {tp / max(len(chosen), 1):.3f}, recall {tp / len(overlapping):.3f}; "
          f"non-overlapping rejected {1 - (len(chosen) - tp) / (len(temple) - len(overlapping)):.3f}; overlapping "
          f"pairs with pose error < 5 deg verified: {sum(kept(r, config) for r in correct)} of {len(correct)}; "
          f"verified pairs with pose error >= 5 deg: {sum(r['error'] >= 5 for r in chosen)}")
    print("\nthe verified real pairs' pose errors (deg): median, AUC@5 / 10 / 20 (%)")
    for label, rows in (("fountain (validation)", real), ("temple (test)", temple)):
        errors = torch.tensor([r["error"] for r in rows if kept(r, config)], dtype=torch.float64)
        auc = pose_auc(errors)
        print(f"  {label:22s} {len(errors)} pairs: {float(errors.median()):.3f}, "
              + " / ".join(f"{100 * value:.1f}" for value in auc.values()))


#: The laws of the threshold in the number of matches N compared by --scaling (c: the threshold at 2000).
LAWS = {"constant": lambda c, n: c,
        "square root": lambda c, n: float(score_thresholds(torch.tensor([n]), VerificationConfig(min_score=c))[0]),
        "linear": lambda c, n: c * n / 2000}


def _validation_groups(dump: dict) -> tuple[list, list]:
    """The correct (synthetic related, fountain < 5 deg) and wrong (synthetic unrelated, fountain >= 10 deg) pairs."""
    real = [r for r in dump["fountain"] if not r["pair"][1].startswith("mirror:")]
    return (dump["synthetic_related"] + [r for r in real if r["error"] < 5],
            dump["synthetic_unrelated"] + [r for r in real if r["error"] >= 10])


def _net(dump: dict, threshold) -> int:
    """Correct pairs kept less wrong pairs kept, a pair kept when its inlier_weight reaches threshold(its matches)."""
    good, bad = _validation_groups(dump)
    keep = lambda r: r["valid"] and r["inliers"] >= 15 and r["inlier_weight"] >= threshold(r["num_matches"])
    return sum(map(keep, good)) - sum(map(keep, bad))


def scaling_report(dumps: dict[str, dict]) -> None:
    """How the threshold should follow the matches per pair: rows of runs at several --num-features, pooled."""
    grid = [x / 2 for x in range(10, 121)]
    print("best constant threshold per run (validation):")
    for name, dump in dumps.items():
        nets = [(_net(dump, lambda n, t=t: t), t) for t in grid]
        best = max(nets)[0]
        chosen = [t for net, t in nets if net == best]
        print(f"  {name}: net {best} at {chosen[0]:g}-{chosen[-1]:g}")
    print("laws, pooled over the runs: the best c (threshold at 2000 matches), and c = 40:")
    for law, rule in LAWS.items():
        nets = [(sum(_net(d, lambda n, c=c: rule(c, n)) for d in dumps.values()), c) for c in grid]
        best = max(nets)[0]
        at40 = sum(_net(d, lambda n: rule(40.0, n)) for d in dumps.values())
        print(f"  {law:12s} best net {best} at c = {[c for net, c in nets if net == best]}; c = 40: net {at40}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="auto",
                        help="auto (the tools' default: the sift weights on SIFT's matches), any, sift or a checkpoint")
    parser.add_argument("--synthetic", type=int, default=100)
    parser.add_argument("--max-iterations", type=max_iterations_argument,
                        default=SFM_MAX_ITERATIONS,
                        help="the cap of FNFilter's PoseLib step (default: kornia-fn reconstruct's, "
                             f"{SFM_MAX_ITERATIONS}); 'none': PoseLib's own, 100,000")
    parser.add_argument("--max-size", type=int, default=1024)
    parser.add_argument("--num-features", type=int, default=2000,
                        help="SIFT keypoints per real image, and matches per synthetic pair")
    parser.add_argument("--screening", action="store_true",
                        help="with kornia-fn reconstruct's screening searches (default: every pair searched in full)")
    parser.add_argument("--screen-accept", type=float, default=0.0, metavar="A",
                        help="with the screening, accept a pair scoring at least A times its threshold there "
                             "(GuidedRansacConfig.poselib_screen_accept; 0: off)")
    parser.add_argument("--rows", type=Path, help="write every pair's scores to this JSON file")
    parser.add_argument("--from-rows", type=Path, help="report the scores of an earlier --rows file, computing nothing")
    parser.add_argument("--scaling", type=Path, nargs="+", metavar="ROWS.json",
                        help="compare the threshold's laws in the matches per pair on --rows files of runs at "
                             "several --num-features, computing nothing")
    args = parser.parse_args(argv)
    if args.scaling:
        scaling_report({str(path): json.loads(path.read_text()) for path in args.scaling})
        return 0
    if args.from_rows:
        dump = json.loads(args.from_rows.read_text())
    else:
        begin = time.perf_counter()
        dump = compute(args)
        print(f"[{time.perf_counter() - begin:.0f} s]")
        if args.rows:
            args.rows.write_text(json.dumps(dump, indent=0))
    report(dump, VerificationConfig())
    return 0


if __name__ == "__main__":
    sys.exit(main())
