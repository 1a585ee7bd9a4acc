"""Time per pair of FNFilter's own pose against the network + PoseLib and the baselines, one thread, interleaved.

    OMP_NUM_THREADS=1 python benchmarks/pose_speed.py fountain.hdf5
    OMP_NUM_THREADS=1 python benchmarks/pose_speed.py --synthetic 50 --pairs 20
    OMP_NUM_THREADS=1 python benchmarks/pose_speed.py --synthetic 20 --inlier-ratio 0.1 --only default every MAGSAC
    OMP_NUM_THREADS=1 python benchmarks/pose_speed.py fountain.hdf5 --first-call
    python benchmarks/pose_speed.py fountain.hdf5 --pairs 16 --forward-threads

Per pair (benchmarks/real_pose.py's inputs: pixel keypoints, K0, K1, ratio, mutual) the methods run one after
the other, in alternating order, so that a change of the machine's load affects all alike (torch and OpenCV at one
thread): the default ``FNFilter`` (forward + its default robust step, on CPU PoseLib's LO-RANSAC on the network's
inliers, with the ``sift`` weights on their 100 of the highest weights at most 10,000 iterations,
``kornia_fn.filter.RANKED_SEARCH``, then two rounds of the refinement on every match near its model), the default before issue #33 (the search on every network
inlier at PoseLib's own cap, one round of the refinement), with ``--guided`` the same weights with ``robust="guided"``, the network alone (``FNFilter(robust=None)``: forward and
its weighted eight-point), the network + PoseLib (1 px) on its inliers, PoseLib on all matches, MAGSAC++ at OpenCV's
defaults and at the strong setting. Prints medians and their ratio to the default FNFilter's, and where each
FNFilter row's time goes: the search (``relative_pose_from_pixels``: PoseLib's sampling, scoring and local
optimization), the refinement (``near_model_support`` + ``refine_pose_from_pixels``) and the rest (the forward with
FNFilter's checks, normalization and outputs), timed inside each call. ``--synthetic P --inlier-ratio R`` generates P
synthetic validation pairs (seed 1000) whose share of true matches is R. ``--first-call`` instead times a fresh
process's first and second FNFilter call and profiles the first (cProfile, top entries). ``--forward-threads`` instead
times the forward (``FNFilter(robust=None)``) at 1 and 2 torch threads, pair by pair and the pairs as one batch,
interleaved.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Callable, Iterator, Optional

import torch

import kornia_fn.filter
from kornia_fn import FNFilter
from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling real_pose.py, from any working directory
from real_pose import OPENCV_DEFAULTS, VALIDATION_SEED, baseline, load_pairs, synthetic_validation  # noqa: E402

#: The functions of FNFilter's PoseLib step by stage (``kornia_fn.filter``'s names); the rest of a call is the forward.
STAGES = {"relative_pose_from_pixels": "search", "near_model_support": "refinement",
          "refine_pose_from_pixels": "refinement"}


@contextlib.contextmanager
def stage_clock() -> Iterator[dict[str, float]]:
    """Seconds spent in each of :data:`STAGES` by FNFilter while the context is open, summed per stage (the caller
    clears the dict between calls)."""
    seconds: dict[str, float] = defaultdict(float)
    originals = {name: getattr(kornia_fn.filter, name) for name in STAGES}

    def timed(name: str, function: Callable) -> Callable:
        def call(*args, **kwargs):
            begin = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                seconds[STAGES[name]] += time.perf_counter() - begin
        return call

    for name, function in originals.items():
        setattr(kornia_fn.filter, name, timed(name, function))
    try:
        yield seconds
    finally:
        for name, function in originals.items():
            setattr(kornia_fn.filter, name, function)


def synthetic_at_ratio(pairs: int, ratio: float, cache: Path) -> Path:
    """``pairs`` synthetic validation pairs (seed 1000) whose share of true matches is ``ratio``, generated once."""
    path = cache / f"synthetic-val-{pairs}-ratio{ratio:g}-seed{VALIDATION_SEED}.hdf5"
    if not path.exists():
        cache.mkdir(parents=True, exist_ok=True)
        config = SyntheticConfig(min_inlier_ratio=ratio, max_inlier_ratio=ratio)
        generate_synthetic_split(path, pairs, config, seed=VALIDATION_SEED, progress=False)
    return path


def _pretrained(weights: str):
    """``auto``: ``FNFilter(pretrained=True)``, both networks (these dicts carry ratio and mutual: ``sift`` runs)."""
    return True if weights == "auto" else weights


def timed_methods(weights: str, guided: bool = False) -> dict:
    pretrained = _pretrained(weights)
    fn, net_only = FNFilter(pretrained=pretrained), FNFilter(pretrained=pretrained, robust=None)
    before = FNFilter(pretrained=pretrained)
    before.robust = dataclasses.replace(before.robust, poselib_top_matches=None, poselib_max_iterations=None,
                                        poselib_refinement_rounds=1)
    no_rival = FNFilter(pretrained=pretrained)
    no_rival.robust = dataclasses.replace(no_rival.robust, poselib_rival_iterations=0)
    extra = {}
    if guided:
        guided_fn = FNFilter(pretrained=pretrained, robust="guided")
        extra[f"FNFilter {weights}, robust='guided'"] = lambda pair: guided_fn(pair)
    return {
        f"FNFilter {weights} (default: forward + robust='{fn.robust_rule}', "
        f"poselib_top_matches={fn.robust.poselib_top_matches!r})": lambda pair: fn(pair),
        f"FNFilter {weights}, without the rival search on every match (poselib_rival_iterations=0)":
            lambda pair: no_rival(pair),
        f"FNFilter {weights}, before issue #33 (search on every network inlier, PoseLib's own cap, one refinement)":
            lambda pair: before(pair),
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
    stages: dict[str, list[dict[str, float]]] = {name: [] for name in names if name.startswith("FNFilter")}
    with torch.inference_mode(), stage_clock() as clock:
        for name in names:  # one warm-up call each: first-call costs are reported by --first-call
            methods[name](pairs[0])
        for index, pair in enumerate(pairs):
            for name in names if index % 2 == 0 else names[::-1]:
                clock.clear()
                begin = time.perf_counter()
                methods[name](pair)
                seconds[name].append(time.perf_counter() - begin)
                if name in stages:
                    stages[name].append({"rest": seconds[name][-1] - sum(clock.values()), **clock})
    reference = statistics.median(seconds[names[0]])
    print(f"{len(pairs)} pairs, weights {weights!r}\n")
    print("| method | ms / pair (median) | 25-75 % | mean | ratio to the default FNFilter |")
    print("|---|---|---|---|---|")
    for name in names:
        q = statistics.quantiles(seconds[name], n=4)
        median = statistics.median(seconds[name])
        print(f"| {name} | {1000 * median:.1f} | {1000 * q[0]:.0f}-{1000 * q[2]:.0f} | "
              f"{1000 * statistics.mean(seconds[name]):.0f} | {median / reference:.2f} |")
    print("\nWhere the time goes (ms / pair, median and mean of each stage over the pairs; rest: the forward with "
          "FNFilter's checks and outputs)\n")
    print("| method | rest (forward) | search (PoseLib: sampling, scoring, LO) | refinement |\n|---|---|---|---|")
    for name, rows in stages.items():
        cells = []
        for stage in ("rest", "search", "refinement"):
            values = [row.get(stage, 0.0) for row in rows]
            cells.append(f"{1000 * statistics.median(values):.1f} / {1000 * statistics.mean(values):.1f}")
        print(f"| {name} | " + " | ".join(cells) + " |")


def _as_batch(pairs: list[dict]) -> dict:
    """The pairs as one matching dict (``batch_indexes``), the layout of matches of differing counts."""
    keys = ("keypoints0", "keypoints1", "ratio", "mutual")
    flat = {key: torch.cat([pair[key][0] for pair in pairs]) for key in keys}
    indexes = torch.cat([torch.full((pair["keypoints0"].shape[1],), i) for i, pair in enumerate(pairs)])
    return {**flat, "batch_indexes": indexes, "K0": torch.cat([pair["K0"] for pair in pairs]),
            "K1": torch.cat([pair["K1"] for pair in pairs])}


def forward_threads(pairs: list[dict], weights: str, rounds: int = 3) -> None:
    """The forward (``FNFilter(robust=None)``) at 1 and 2 torch threads, pair by pair and as one batch, interleaved."""
    net_only = FNFilter(pretrained=_pretrained(weights), robust=None)
    batch = _as_batch(pairs)
    runs = {(threads, batched): [] for threads in (1, 2) for batched in (False, True)}
    order = list(runs)
    with torch.inference_mode():
        net_only(pairs[0])
        for index in range(rounds):
            for threads, batched in order if index % 2 == 0 else order[::-1]:
                torch.set_num_threads(threads)
                begin = time.perf_counter()
                if batched:
                    net_only(batch)
                else:
                    for pair in pairs:
                        net_only(pair)
                runs[threads, batched].append((time.perf_counter() - begin) / len(pairs))
    torch.set_num_threads(1)
    reference = statistics.median(runs[1, False])
    print(f"forward ({weights!r}, robust=None), {len(pairs)} pairs, {rounds} interleaved rounds\n")
    print("| threads | layout | ms / pair (median of the rounds) | speed-up over 1 thread, pair by pair |")
    print("|---|---|---|---|")
    for (threads, batched), values in runs.items():
        median = statistics.median(values)
        layout = f"one batch of {len(pairs)}" if batched else "pair by pair"
        print(f"| {threads} | {layout} | {1000 * median:.1f} | {reference / median:.2f} |")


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
    parser.add_argument("--inlier-ratio", type=float, default=None, metavar="R",
                        help="with --synthetic: generated pairs whose share of true matches is R")
    parser.add_argument("--forward-threads", action="store_true",
                        help="time the forward at 1 and 2 threads, pair by pair and batched, instead")
    parser.add_argument("--only", nargs="+", default=(), metavar="WORD",
                        help="time only the methods whose name contains one of these words (e.g. default PoseLib)")
    args = parser.parse_args()
    if (args.path is None) == (args.synthetic is None):
        parser.error("give PATH or --synthetic PAIRS (one of them)")
    torch.set_num_threads(1)
    import cv2

    cv2.setNumThreads(1)
    if args.inlier_ratio is not None and args.synthetic is None:
        parser.error("--inlier-ratio needs --synthetic PAIRS")
    if args.path is not None:
        path = args.path
    elif args.inlier_ratio is not None:
        path = synthetic_at_ratio(args.synthetic, args.inlier_ratio, args.cache)
    else:
        path = synthetic_validation(args.synthetic, args.cache)
    pairs = load_pairs(path, args.pairs)
    if args.forward_threads:
        forward_threads(pairs, args.weights)
    elif args.first_call:
        first_call(pairs, args.weights)
    else:
        interleaved(pairs, args.weights, args.guided, tuple(args.only))


if __name__ == "__main__":
    main()
