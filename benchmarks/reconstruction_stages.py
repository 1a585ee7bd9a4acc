"""Where ``kornia-fn reconstruct``'s time goes, stage by stage, on one shared scene.

Runs ``kornia_fn.tools.reconstruct.run`` (``--verifier fn``, exhaustive pairs, the true intrinsics) with timers
wrapped around its parts: SIFT (``features``), matching (``matching``: ``kornia_fn.matching.match_features``), the
search of the distinctive matches before the network (``before_network``:
``kornia_fn.sfm.verification.distinct_support_of_matches``), FN-Net's forward
(``network``: every ``FNNet.forward``, the second stage's of the pairs the first screening leaves included), the
robust step (``robust``: the screenings, PoseLib's LO-RANSAC and its refinement, with the seconds and iterations
of every ``poselib.estimate_relative_pose`` call), the rest of FNFilter (``fnfilter_other``: input preparation,
outputs), the database writes (``database``) and COLMAP's mapper (``mapping``). Then per pair: the network's total
weight, the verified decision, whether the true views overlap, PoseLib's iterations and seconds.

    .venv/bin/python benchmarks/reconstruction_stages.py --scene temple --work /tmp/stages \
        [--batch-size 8] [--torch-threads 2] [--json /tmp/stages/temple.json]

The pair stage runs in this process (``--workers 1``), so that its calls are timed here: ``--extra --workers N``
is refused (reconstruct's default runs the batches in forked processes, which these timers do not see). One run;
the machine is shared, so compare runs made side by side and state the load (``uptime``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reconstruction import SCENES, _images_only  # noqa: E402

from kornia_fn import filter as filter_module  # noqa: E402
from kornia_fn import model as model_module  # noqa: E402
from kornia_fn.sfm import database as database_module  # noqa: E402
from kornia_fn.sfm import pairs as pairs_module  # noqa: E402
from kornia_fn.tools import reconstruct  # noqa: E402

SECONDS: dict[str, float] = defaultdict(float)
CALLS: list[dict] = []
TOTALS: list[float] = []  # the network's weights summed over each pair's matches, in order


_OPEN: list[str] = []  # the timed stages the running call is inside


def _timed(owner, name: str, stage: str) -> None:
    original = getattr(owner, name)

    def wrapper(*args, **kwargs):
        begin = time.perf_counter()
        _OPEN.append(stage)
        try:
            return original(*args, **kwargs)
        finally:
            _OPEN.pop()
            seconds = time.perf_counter() - begin
            SECONDS[stage] += seconds
            for outer in set(_OPEN):  # counted in the outer stage too: taken out of it below
                SECONDS[f"{stage} in {outer}"] += seconds

    setattr(owner, name, wrapper)


def _instrument() -> None:
    import poselib

    _timed(pairs_module, "match_features", "matching")
    _timed(pairs_module, "distinct_support_of_matches", "before_network")
    _timed(filter_module.FNFilter, "forward", "fnfilter")
    _timed(model_module.FNNet, "forward", "network")
    _timed(filter_module.FNFilter, "_fit_essential", "robust")
    _timed(poselib, "refine_relative_pose", "poselib_refine")
    for name in ("add_image", "add_matches", "add_two_view_geometry"):
        _timed(database_module.ColmapDatabase, name, "database")
    forward = filter_module.FNFilter.forward

    def forward_recorded(self, data):
        out = forward(self, data)
        index = data["batch_indexes"].long()
        total = torch.zeros(int(out["valid"].shape[0]), dtype=torch.float64).index_add_(0, index, out["weights"].double())
        TOTALS.extend(total.tolist())
        return out

    filter_module.FNFilter.forward = forward_recorded
    estimate = poselib.estimate_relative_pose

    def estimate_timed(kp0, *args, **kwargs):
        begin = time.perf_counter()
        pose, info = estimate(kp0, *args, **kwargs)
        CALLS.append({"offered": len(kp0), "iterations": int(info["iterations"]),
                      "seconds": time.perf_counter() - begin})
        return pose, info

    poselib.estimate_relative_pose = estimate_timed


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=tuple(SCENES), default="temple")
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--torch-threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--num-threads", type=int, default=2, help="COLMAP's threads")
    parser.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more reconstruct arguments")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if "--workers" in args.extra:
        parser.error("--extra --workers: the stages are timed in this process; the pair stage runs with --workers 1")
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    _instrument()
    folder, calib = SCENES[args.scene]
    work = args.work / args.scene
    images = _images_only(folder, work)
    out = work / "fn"
    if out.exists():
        shutil.rmtree(out)
    results = []
    filter_pairs = pairs_module.filter_pairs

    def recorded(*a, **k):
        for result in filter_pairs(*a, **k):
            results.append(result)
            yield result

    pairs_module.filter_pairs = recorded
    begin = time.perf_counter()
    summary = reconstruct.run(reconstruct._parser().parse_args([
        "--images", str(images), "--exhaustive", "--calib", str(calib), "--out", str(out), "--no-progress",
        "--num-threads", str(args.num_threads), "--batch-size", str(args.batch_size), "--workers", "1",
        *args.extra]))
    wall = time.perf_counter() - begin
    stages = {"features": summary["seconds"]["features"], "matching": SECONDS["matching"],
              "before_network": SECONDS["before_network"], "network": SECONDS["network"], "robust": SECONDS["robust"] - SECONDS["network in robust"],
              "fnfilter_other": SECONDS["fnfilter"] - SECONDS["network"] - SECONDS["robust"]
              + SECONDS["network in robust"],
              "database": SECONDS["database"], "mapping": summary["seconds"]["mapping"], "wall": wall}
    poselib_seconds = sum(c["seconds"] for c in CALLS)
    print(f"{args.scene}: {summary['pairs']} pairs, {summary['verified_pairs']} verified, registered "
          f"{summary['registered']} of {summary['images']}; torch threads {torch.get_num_threads()}, batch "
          f"{args.batch_size}; load {os.getloadavg()}")
    print("  " + ", ".join(f"{k} {v:.1f} s" for k, v in stages.items()))
    print(f"  poselib LO-RANSAC {poselib_seconds:.1f} s in {len(CALLS)} calls (the searches before the network "
          f"included), refinement "
          f"{SECONDS['poselib_refine']:.1f} s")
    per_pair = []
    if len(CALLS) == len(results):  # one LO-RANSAC call per pair (no retry): calls and pairs line up
        from kornia_fn.io import read_colmap_model, read_middlebury_par
        from kornia_fn.sfm.evaluation import overlapping_pairs

        truth = read_colmap_model(calib) if calib.is_dir() else read_middlebury_par(calib)
        from kornia_fn.io import read_image

        sizes = {n: read_image(images / n)[0].shape[:2] for n in truth if (images / n).exists()}
        overlap = overlapping_pairs({n: truth[n] for n in sizes}, sizes)
        for result, call, total in zip(results, CALLS, TOTALS):
            per_pair.append({"pair": [result.name0, result.name1], "verified": result.verified,
                             "overlap": (result.name0, result.name1) in overlap, "score": result.score,
                             "total_weight": total, **call})
        cap = reconstruct._parser().parse_args([  # the run's cap: reconstruct's default unless --extra gives one
            "--images", ".", "--exhaustive", "--out", ".", *args.extra]).max_iterations
        for label, group in (("overlapping", [p for p in per_pair if p["overlap"]]),
                             ("non-overlapping", [p for p in per_pair if not p["overlap"]])):
            if group:
                print(f"  {label:16s} {len(group):3d} pairs: poselib {sum(p['seconds'] for p in group):6.1f} s, "
                      f"iterations median {statistics.median(p['iterations'] for p in group):.0f}, "
                      f"max {max(p['iterations'] for p in group)}, at the cap ({cap}): "
                      f"{sum(p['iterations'] >= cap for p in group)}; total weight < 40: "
                      f"{sum(p['total_weight'] < 40 for p in group)}, median {statistics.median(p['total_weight'] for p in group):.1f}")
    else:
        print(f"  ({len(CALLS)} LO-RANSAC calls for {len(results)} pairs: not matched per pair)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": summary, "stages": stages, "pairs": per_pair,
                                         "calls": CALLS}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
