"""Time per pair of FNFilter's own pose against the network + PoseLib and the baselines, one thread, interleaved.

    OMP_NUM_THREADS=1 python benchmarks/pose_speed.py fountain.hdf5
    OMP_NUM_THREADS=1 python benchmarks/pose_speed.py --synthetic 50 --pairs 20
    OMP_NUM_THREADS=1 python benchmarks/pose_speed.py fountain.hdf5 --first-call

Per pair (benchmarks/real_pose.py's inputs: pixel keypoints, K0, K1, ratio, mutual) the methods run one after
the other, in alternating order, so that a change of the machine's load affects all alike (torch and OpenCV at one
thread): the default ``FNFilter`` (forward + its default robust step, on CPU PoseLib on the network's inliers),
with ``--guided`` the same weights with ``robust="guided"``, the network alone (``FNFilter(robust=None)``: forward and
its weighted eight-point), the network + PoseLib (1 px) on its inliers, PoseLib on all matches, MAGSAC++ at OpenCV's
defaults and at the strong setting. Prints medians and their ratio to the default FNFilter's. ``--first-call``
instead times a fresh process's first and second FNFilter call and profiles the first (cProfile, top entries).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from kornia_fn import FNFilter

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling real_pose.py, from any working directory
from real_pose import OPENCV_DEFAULTS, baseline, load_pairs, synthetic_validation  # noqa: E402


def _pretrained(weights: str):
    """``auto``: ``FNFilter(pretrained=True)``, both networks (these dicts carry ratio and mutual: ``sift`` runs)."""
    return True if weights == "auto" else weights


def timed_methods(weights: str, guided: bool = False) -> dict:
    pretrained = _pretrained(weights)
    fn, net_only = FNFilter(pretrained=pretrained), FNFilter(pretrained=pretrained, robust=None)
    extra = {}
    if guided:
        guided_fn = FNFilter(pretrained=pretrained, robust="guided")
        extra[f"FNFilter {weights}, robust='guided'"] = lambda pair: guided_fn(pair)
    return {
        f"FNFilter {weights} (default: forward + robust='{fn.robust_rule}')": lambda pair: fn(pair),
        **extra,
        f"network alone ({weights}, forward + eight-point)": lambda pair: net_only(pair),
        f"network ({weights}) + PoseLib on its inliers": lambda pair: baseline(
            pair, "poselib", mask=net_only(pair)["network_inliers"]),
        "PoseLib all": lambda pair: baseline(pair, "poselib"),
        "MAGSAC++ all, OpenCV defaults": lambda pair: baseline(pair, "magsac", OPENCV_DEFAULTS),
        "MAGSAC++ all, strong": lambda pair: baseline(pair, "magsac"),
    }


def interleaved(pairs: list[dict], weights: str, guided: bool = False, only: tuple[str, ...] = ()) -> None:
    methods = timed_methods(weights, guided)
    if only:
        methods = {name: method for name, method in methods.items() if any(word in name for word in only)}
    names = list(methods)
    seconds = {name: [] for name in names}
    with torch.inference_mode():
        for name in names:  # one warm-up call each: first-call costs are reported by --first-call
            methods[name](pairs[0])
        for index, pair in enumerate(pairs):
            for name in names if index % 2 == 0 else names[::-1]:
                begin = time.perf_counter()
                methods[name](pair)
                seconds[name].append(time.perf_counter() - begin)
    reference = statistics.median(seconds[names[0]])
    print(f"{len(pairs)} pairs, weights {weights!r}\n")
    print("| method | ms / pair (median) | 25-75 % | ratio to the default FNFilter |")
    print("|---|---|---|---|")
    for name in names:
        q = statistics.quantiles(seconds[name], n=4)
        median = statistics.median(seconds[name])
        print(f"| {name} | {1000 * median:.1f} | {1000 * q[0]:.0f}-{1000 * q[2]:.0f} | {median / reference:.2f} |")


def first_call(pairs: list[dict], weights: str) -> None:
    import cProfile
    import io
    import pstats

    begin = time.perf_counter()
    fn = FNFilter(pretrained=_pretrained(weights))
    built = time.perf_counter() - begin
    profile = cProfile.Profile()
    with torch.inference_mode():
        calls = []
        for i in range(3):
            begin = time.perf_counter()
            if i == 0:
                profile.enable()
            fn(pairs[i % len(pairs)])
            if i == 0:
                profile.disable()
            calls.append(time.perf_counter() - begin)
    print(f"FNFilter(pretrained={weights!r}): built in {1000 * built:.0f} ms; calls 1-3: "
          + ", ".join(f"{1000 * s:.0f} ms" for s in calls) + " (call 1 under cProfile)\n")
    stream = io.StringIO()
    pstats.Stats(profile, stream=stream).sort_stats("cumulative").print_stats(25)
    print(stream.getvalue())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", nargs="?", type=Path, help="an OANet file (e.g. the fountain's `kornia-fn dump`)")
    parser.add_argument("--synthetic", type=int, default=None, metavar="PAIRS", help="the synthetic validation split")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "kornia_fn" / "benchmarks")
    parser.add_argument("--pairs", type=int, default=None, help="only the first pairs")
    parser.add_argument("--weights", default="auto", choices=("auto", "any", "sift"),
                        help="auto: FNFilter(pretrained=True), the default (runs sift on these SIFT matches)")
    parser.add_argument("--first-call", action="store_true", help="time and profile a fresh first call instead")
    parser.add_argument("--guided", action="store_true", help="also time robust='guided'")
    parser.add_argument("--only", nargs="+", default=(), metavar="WORD",
                        help="time only the methods whose name contains one of these words (e.g. default PoseLib)")
    args = parser.parse_args()
    if (args.path is None) == (args.synthetic is None):
        parser.error("give PATH or --synthetic PAIRS (one of them)")
    torch.set_num_threads(1)
    import cv2

    cv2.setNumThreads(1)
    pairs = load_pairs(args.path if args.path is not None else synthetic_validation(args.synthetic, args.cache),
                       args.pairs)
    if args.first_call:
        first_call(pairs, args.weights)
    else:
        interleaved(pairs, args.weights, args.guided, tuple(args.only))


if __name__ == "__main__":
    main()
