"""A cheap first search as the early decision (issue #31, 2026-12-24): how low can a pair's screening score be
and still belong to a pair the full decision verifies?

    OMP_NUM_THREADS=1 python benchmarks/experiments/screening.py --rows screen-rows.json
    python benchmarks/experiments/screening.py --from-rows screen-rows.json

Runs benchmarks/verification.py's pairs (validation: synthetic related / unrelated, the fountain and its mirrored
pairs; report only: the temple) through the tools' FNFilter (every network inlier searched, PoseLib capped at
``SFM_MAX_ITERATIONS``). Beside each pair's full decision it records a screening score per candidate search: PoseLib's
LO-RANSAC on the network inliers of the ``top`` highest weights (``all``: every network inlier) capped at ``cap``
iterations, no refinement, then the sum of the network weights over the network inliers within the 1 px threshold
of that model (the default ``inlier_weight`` score), and the seconds of that search; the weights, inliers and ranks
are those of the network's ``last`` stage, or of its ``first`` (FNFilter's screening before the later stages,
``GuidedRansacConfig.poselib_screen_first_stage``). Reported per candidate: the lowest screening score, over its
pair's verification threshold, of a pair the full decision verifies (validation), and at the chosen cut
(``MARGIN``, 0.5 of the threshold) the pairs that the full decision verifies lost and the others decided by the
screening alone, on the validation pairs and on the temple.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import verification as bench  # noqa: E402

import kornia_fn.filter  # noqa: E402
import kornia_fn.model  # noqa: E402
import kornia_fn.sfm.pairs  # noqa: E402
from kornia.geometry.epipolar import sampson_epipolar_distance  # noqa: E402
from kornia_fn.intrinsics import mean_focal  # noqa: E402
from kornia_fn.model import logits_to_weights  # noqa: E402
from kornia_fn.ransac import relative_pose_from_pixels  # noqa: E402
from kornia_fn.sfm.verification import VerificationConfig, score_thresholds  # noqa: E402

#: (the stage whose weights rank and score, top matches, iteration cap)
SEARCHES = ([("last", top, cap) for top in (100, 200, None) for cap in (100, 300, 1000)]
            + [("first", 100, 300), ("first", 200, 300), ("first", 100, 1000)])
#: The chosen cut, a share of the pair's verification threshold (GuidedRansacConfig.poselib_screen_margin).
MARGIN = 0.5
_FIRST_STAGE: dict[str, torch.Tensor] = {}
_SCREEN: dict[str, torch.Tensor] = {}
SECONDS: dict[str, float] = {}


def _name(stage, top, cap) -> str:
    return f"{stage} stage, top {top or 'all'}, cap {cap}"


def _wrap_fit_essential(original):
    def fit(self, batch, net, step):
        num_pairs = batch.mask.shape[0]
        mask = batch.mask[net.run]
        final_logits = net.logits
        kp0, kp1 = batch.keypoints0[net.run], batch.keypoints1[net.run]
        K0, K1 = batch.K0[net.run], batch.K1[net.run]
        thr = self.robust.threshold_px / mean_focal(K0, K1).to(torch.float64)
        x0, x1 = net.x0.double(), net.x1.double()
        _SCREEN.clear()
        for stage, top, cap in SEARCHES:
            logits = final_logits if stage == "last" else _FIRST_STAGE["logits"].to(final_logits.dtype)
            weights = logits_to_weights(logits).to(torch.float64)
            offered = (logits > self.logit_threshold) & mask
            searched = offered if top is None else kornia_fn.filter._top_ranked(logits, offered, top)
            begin = time.perf_counter()
            pose = relative_pose_from_pixels(kp0, kp1, K0, K1, "poselib", searched, threshold=self.robust.threshold_px,
                                             max_iters=cap)
            SECONDS[_name(stage, top, cap)] = SECONDS.get(_name(stage, top, cap), 0.0) + time.perf_counter() - begin
            E = torch.where(pose.valid[:, None, None], pose.E.to(torch.float64), torch.nan)
            near = offered & pose.valid[:, None] & (sampson_epipolar_distance(x0, x1, E) <= (thr ** 2)[:, None])
            score = torch.where(near, weights, 0.0).sum(-1)
            _SCREEN[_name(stage, top, cap)] = torch.zeros(num_pairs, dtype=torch.float64).index_put((net.run.cpu(),),
                                                                                             score.cpu())
        begin = time.perf_counter()
        try:
            return original(self, batch, net, step)
        finally:
            SECONDS["full"] = SECONDS.get("full", 0.0) + time.perf_counter() - begin
    return fit


def _patched(original):
    def scores(out, batch_indexes=None):
        return {**original(out, batch_indexes), **_SCREEN}
    return scores


@contextlib.contextmanager
def screening_scores():
    import kornia_fn.sfm.verification as verification

    fit, pairs_scores, own_scores = (kornia_fn.filter.FNFilter._fit_essential,
                                     kornia_fn.sfm.pairs.verification_scores, verification.verification_scores)
    kornia_fn.filter.FNFilter._fit_essential = _wrap_fit_essential(fit)
    forward = kornia_fn.model.FNNet.forward

    def keep_first_stage(self, xs, *args, **kwargs):
        out = forward(self, xs, *args, **kwargs)
        _FIRST_STAGE["logits"] = out["logits"][0]
        return out

    kornia_fn.model.FNNet.forward = keep_first_stage
    kornia_fn.sfm.pairs.verification_scores = _patched(pairs_scores)
    verification.verification_scores = _patched(own_scores)
    try:
        yield
    finally:
        kornia_fn.filter.FNFilter._fit_essential = fit
        kornia_fn.model.FNNet.forward = forward
        kornia_fn.sfm.pairs.verification_scores = pairs_scores
        verification.verification_scores = own_scores


def _relative(row, name) -> float:
    """The screening score over its pair's verification threshold."""
    return row[name] / float(score_thresholds(torch.tensor([row["num_matches"]]), VerificationConfig())[0])


def report(dump: dict) -> None:
    rule = VerificationConfig()
    validation = dump["synthetic_related"] + dump["synthetic_unrelated"] + dump["fountain"]
    kept = [r for r in validation if bench.kept(r, rule)]
    rejected = [r for r in validation if not bench.kept(r, rule)]
    temple = dump["temple"]
    t_kept = [r for r in temple if bench.kept(r, rule)]
    t_rejected = [r for r in temple if not bench.kept(r, rule)]
    print(f"validation: {len(kept)} verified by the full decision, {len(rejected)} not; temple {len(t_kept)} / "
          f"{len(t_rejected)}")
    print(f"| screening search | lowest verified (validation, x threshold) | validation verified lost / not-verified "
          f"decided at {MARGIN} x | temple (report) verified lost / not-verified decided | seconds |")
    print("| --- | --- | --- | --- | --- |")
    for stage, top, cap in SEARCHES:
        name = _name(stage, top, cap)
        lowest = min(_relative(r, name) for r in kept)
        cells = [sum(_relative(r, name) < MARGIN for r in group) for group in (kept, rejected, t_kept, t_rejected)]
        seconds = dump.get("seconds", {}).get(name, float("nan"))
        print(f"| {name} | {lowest:.2f} | {cells[0]} / {cells[1]} of {len(kept)} / {len(rejected)} | {cells[2]} / "
              f"{cells[3]} of {len(t_kept)} / {len(t_rejected)} | {seconds:.1f} |")
    first, last = _name("first", 100, 300), _name("last", 100, 300)  # FNFilter's: after the first stage, then the last
    both = [sum(min(_relative(r, first), _relative(r, last)) < MARGIN for r in group)
            for group in (kept, rejected, t_kept, t_rejected)]
    print(f"| FNFilter's two screenings (first stage, then last; top 100, cap 300) | | {both[0]} / {both[1]} of "
          f"{len(kept)} / {len(rejected)} | {both[2]} / {both[3]} of {len(t_kept)} / {len(t_rejected)} | |")
    print(f"full search (every network inlier, refinement): {dump.get('seconds', {}).get('full', float('nan')):.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic", type=int, default=100)
    parser.add_argument("--max-size", type=int, default=1024)
    parser.add_argument("--num-features", type=int, default=2000)
    parser.add_argument("--rows", type=Path)
    parser.add_argument("--from-rows", type=Path)
    args = parser.parse_args()
    if args.from_rows:
        dump = json.loads(args.from_rows.read_text())
    else:
        from kornia_fn.tools.common import SFM_MAX_ITERATIONS
        args.weights, args.max_iterations = "auto", SFM_MAX_ITERATIONS
        with screening_scores():
            dump = bench.compute(args)
        dump["seconds"] = SECONDS
        if args.rows:
            args.rows.write_text(json.dumps(dump, default=list))
    report(dump)


if __name__ == "__main__":
    main()
