"""PoseLib variants on the network inliers of FNFilter(pretrained=True), per OANet file (issue #22, 2026-12-17).

    OMP_NUM_THREADS=1 python benchmarks/experiments/poselib_variants.py fountain.hdf5 [--pairs P] [--ranked]

Per pair, the same forward's network inliers (every match where there are fewer than 8) go to PoseLib's LO-RANSAC
(1 px) as FNFilter calls it, and to variants: PROSAC (``progressive_sampling``) on the inliers or on all matches
ordered by the network's weight; iteration caps; ``success_prob`` 0.999; and PoseLib followed by
``poselib.refine_relative_pose`` on the inliers or on all matches within a noise-scaled radius (``near_all``: the one
FNFilter's default ran after issue #22, through ``kornia_fn.ransac.near_model_support``) or a fixed 2 / 3 px. Issue
#33's rows (``--ranked 1``: only these, PoseLib and the refined PoseLib; ``--ranked 2``: only the second round) use the
network's ranking: LO-RANSAC on the top-weighted inliers (``top K``, with an iteration cap), PROSAC on the inliers best
first with a cap, each followed by one or two rounds of that refinement (``x2``: the second from the refined model);
``top 100 cap 10000 + refine x2`` is FNFilter's default since. Prints mAP@5, AUC@5, AUC@10 and the median / mean ms of
each (not interleaved: the search's time, for the choice; benchmarks/pose_speed.py times the default). Pairs from
``benchmarks/real_pose.py``'s loader.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import poselib
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from real_pose import load_pairs  # noqa: E402

from kornia_fn import FNFilter  # noqa: E402
from kornia_fn.metrics import evaluate_poses, pose_error  # noqa: E402

SEARCH = {"poselib": {}, "cap 10k": {"max_iterations": 10_000}, "cap 5k": {"max_iterations": 5_000},
          "success 0.999": {"success_prob": 0.999}}


def camera(K: torch.Tensor) -> dict:
    K = K[0].double().numpy()
    return {"model": "PINHOLE", "width": 2000, "height": 2000, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}


def sampson_px(x: np.ndarray, R: np.ndarray, t: np.ndarray, focal: float) -> np.ndarray:
    """Sampson distances in pixels of normalized correspondences ``x`` (N, 4) under ``[t]x R``."""
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    h0, h1 = np.c_[x[:, :2], np.ones(len(x))], np.c_[x[:, 2:], np.ones(len(x))]
    Ex0, Etx1 = h0 @ E.T, h1 @ E
    g = Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2
    return np.abs((h1 * Ex0).sum(1)) / np.sqrt(np.maximum(g, 1e-300)) * focal


#: Issue #33's ranked searches: the network's order in the search, each followed by the default's refinement on
#: every match near its model. ``top K``: LO-RANSAC on the K highest-weighted inliers; ``PROSAC cap C``: the inliers
#: best first, progressive sampling, at most C iterations.
RANKED = {**{f"top {k}": (k, {}) for k in (50, 100, 200, 400)},
          **{f"PROSAC cap {c}": (None, {"progressive_sampling": True, "max_iterations": c}) for c in (2000, 5000)},
          "top 200 PROSAC": (200, {"progressive_sampling": True})}
#: The second round (``--ranked 2``): caps on the top-K search, and a second refinement from the refined model.
RANKED_2 = {**{f"top {k} cap {c}": (k, {"max_iterations": c}) for k in (100, 150) for c in (10_000,)},
            "top 150": (150, {})}
#: The third round (``--ranked 3``), after ``any``'s top 100 lost 20 mAP@5 points on the synthetic split: larger
#: searches, a fraction ``f`` meaning the top ``max(100, f * inliers)``.
RANKED_3 = {**{f"top {k} cap 10000": (k, {"max_iterations": 10_000}) for k in (100, 200, 300)},
            **{f"top max(100, {f:g} of the inliers) cap 10000": (f, {"max_iterations": 10_000}) for f in (0.5, 0.25)}}


def refine_near(kp0, kp1, x, inl, R, t, c0, c1, focal):
    """The default's refinement of ``(R, t)``: every match within 3 robust noise scales of the inliers' Sampson
    distances (between 1 and 3 px), PoseLib's ``refine_relative_pose`` at a 1 px Cauchy scale; ``(R, t, seconds)``."""
    begin = time.perf_counter()
    d = sampson_px(x, np.asarray(R), np.asarray(t), focal)
    near = inl & (d <= 3.0)
    radius = float(np.clip(3.0 * 1.4826 * np.median(d[near]), 1.0, 3.0)) if near.any() else 3.0
    pose = poselib.CameraPose()
    pose.R, pose.t = np.asarray(R), np.asarray(t)
    support = d <= radius
    refined, _ = poselib.refine_relative_pose(kp0[support], kp1[support], pose, c0, c1, {"loss_scale": 1.0})
    return refined.R, refined.t, time.perf_counter() - begin


def variants(pair: dict, out: dict, ranked_only: int = 0) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """``{name: (R, t, seconds)}`` of one pair."""
    w = out["weights"][0].double().numpy()
    inl = out["network_inliers"][0].numpy().copy()
    if inl.sum() < 8:
        inl[:] = True
    kp0, kp1 = pair["keypoints0"][0].double().numpy(), pair["keypoints1"][0].double().numpy()
    c0, c1 = camera(pair["K0"]), camera(pair["K1"])
    focal = 0.5 * (c0["params"][0] + c1["params"][0])
    order = np.argsort(-w, kind="stable")
    runs = {name: (kp0[inl], kp1[inl], options) for name, options in SEARCH.items() if not ranked_only or not options}
    if ranked_only in (2, 3):
        runs = {}
    if not ranked_only:
        runs["PROSAC on the inliers"] = (kp0[order][inl[order]], kp1[order][inl[order]], {"progressive_sampling": True})
        runs["PROSAC on all"] = (kp0[order], kp1[order], {"progressive_sampling": True})
    results = {}
    for name, (a, b, options) in runs.items():
        begin = time.perf_counter()
        pose, _ = poselib.estimate_relative_pose(a, b, c0, c1, {"max_epipolar_error": 1.0, **options}, {})
        results[name] = (pose.R, pose.t, time.perf_counter() - begin)
    x_all = pair["xs"][0].numpy()
    if ranked_only in (2, 3):
        return ranked(kp0, kp1, x_all, inl, order, c0, c1, focal, RANKED_2 if ranked_only == 2 else RANKED_3,
                      rounds=(1, 2) if ranked_only == 2 else (2,))
    base_R, base_t, base_s = results["poselib"]
    x = pair["xs"][0].numpy()
    d = sampson_px(x, np.asarray(base_R), np.asarray(base_t), focal)
    near = inl & (d <= 3.0)
    radius = float(np.clip(3.0 * 1.4826 * np.median(d[near]), 1.0, 3.0)) if near.any() else 3.0
    pose = poselib.CameraPose()
    pose.R, pose.t = np.asarray(base_R), np.asarray(base_t)
    supports = (("+ refine, inliers near", inl & (d <= radius)), ("+ refine, all near", d <= radius),
                ("+ refine, inliers 3 px", inl & (d <= 3.0)), ("+ refine, inliers 2 px", inl & (d <= 2.0)))
    for name, support in supports[1:2] if ranked_only else supports:
        begin = time.perf_counter()
        refined, _ = poselib.refine_relative_pose(kp0[support], kp1[support], pose, c0, c1, {"loss_scale": 1.0})
        results[name] = (refined.R, refined.t, base_s + time.perf_counter() - begin)
    return {**results, **ranked(kp0, kp1, x_all, inl, order, c0, c1, focal, RANKED)}


def ranked(kp0, kp1, x, inl, order, c0, c1, focal, searches: dict, rounds=(1,)) -> dict:
    """The ``searches`` on the top-weighted inliers, each followed by ``rounds`` of :func:`refine_near`."""
    results = {}
    for name, (k, options) in searches.items():
        top = order[inl[order]][:k if isinstance(k, int) else max(100, int(k * inl.sum()))]
        begin = time.perf_counter()
        pose, _ = poselib.estimate_relative_pose(kp0[top], kp1[top], c0, c1, {"max_epipolar_error": 1.0, **options},
                                                 {})
        R, t, spent = pose.R, pose.t, time.perf_counter() - begin
        for round_ in range(1, max(rounds) + 1):
            R, t, s = refine_near(kp0, kp1, x, inl, R, t, c0, c1, focal)
            spent += s
            if round_ in rounds:
                results[f"{name} + refine x{round_}, all near"] = (R, t, spent)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, help="an OANet file")
    parser.add_argument("--pairs", type=int, default=None, help="only the first pairs")
    parser.add_argument("--ranked", type=int, default=0, choices=(0, 1, 2, 3),
                        help="1: only PoseLib, the default and issue #33's ranked rows; 2, 3: only its second, third "
                             "round")
    parser.add_argument("--weights", default="auto", choices=("auto", "any", "sift"),
                        help="auto: FNFilter(pretrained=True) (sift on these SIFT matches)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    pairs = load_pairs(args.path, args.pairs)
    fn = FNFilter(pretrained=True if args.weights == "auto" else args.weights, robust=None)
    errors: dict[str, list] = {}
    seconds: dict[str, list] = {}
    for pair in pairs:
        with torch.inference_mode():
            out = fn(pair)
        for name, (R, t, s) in variants(pair, out, args.ranked).items():
            R = torch.tensor(np.asarray(R))[None]
            t = torch.tensor(np.asarray(t)).reshape(1, 3, 1)
            errors.setdefault(name, []).append(pose_error(R, t, pair["R"], pair["t"]))
            seconds.setdefault(name, []).append(s)
    print("| variant | mAP@5 | AUC@5 | AUC@10 | ms median | ms mean |\n|---|---|---|---|---|---|")
    for name, e in errors.items():
        scores = evaluate_poses(torch.cat(e))
        print(f"| {name} | {100 * float(scores['mAP@5']):.1f} | {100 * float(scores['AUC@5']):.1f} | "
              f"{100 * float(scores['AUC@10']):.1f} | {1000 * np.median(seconds[name]):.1f} | "
              f"{1000 * np.mean(seconds[name]):.1f} |")


if __name__ == "__main__":
    main()
