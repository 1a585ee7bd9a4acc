"""Scores for deciding a pair before the robust step, from the network's weights alone (issue #31, 2026-12-24).

    OMP_NUM_THREADS=1 python benchmarks/experiments/early_rejection.py --rows early-rows.json
    python benchmarks/experiments/early_rejection.py --from-rows early-rows.json

Runs benchmarks/verification.py's pairs (synthetic related / unrelated, the fountain and its mirrored pairs: the
validation; the temple: report only) through its FNFilter, the tools' (``kornia_fn.tools.common.load_filter``:
every network inlier searched, PoseLib capped at ``SFM_MAX_ITERATIONS``), and records, beside the verification
scores, candidate early scores of each pair: the count of matches whose network weight is at least 0.3 / 0.5 / 0.7 /
0.9 and the sum of the weights at least 0.5. For each candidate: the highest threshold that keeps every validation
pair the full decision verifies (with the square-root law of the verification threshold in the matches), and how
many of the pairs it does not verify it would reject before the robust step, on validation and on the temple.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import verification as bench  # noqa: E402

import kornia_fn.filter  # noqa: E402
import kornia_fn.sfm.pairs  # noqa: E402
from kornia.geometry.epipolar import sampson_epipolar_distance  # noqa: E402
from kornia_fn.intrinsics import mean_focal  # noqa: E402
from kornia_fn.model import logits_to_weights  # noqa: E402
from kornia_fn.ransac import ratio_test_mask  # noqa: E402
from kornia_fn.sfm.verification import VerificationConfig, score_thresholds  # noqa: E402

LEVELS = (0.3, 0.5, 0.7, 0.9)
#: Pixel radii of the support of the network's own E (its weighted eight-point, computed before any robust step).
RADII_PX = (1.0, 2.0, 4.0)
CANDIDATES = ([f"weights >= {level}" for level in LEVELS] + ["weight sum >= 0.5"]
              + [f"weights >= 0.5 within {r:g} px of the network's E" for r in RADII_PX]
              + [f"weight sum within {r:g} px of the network's E" for r in RADII_PX]
              + ["ratio test (0.8) + mutual survivors", "ratio test (0.8) survivors"])
#: The last FNFilter call's network-E scores per pair (filled by the wrapped _fit_essential).
_NETWORK_E: dict[str, torch.Tensor] = {}


def _wrap_fit_essential(original):
    def fit(self, batch, net, step):
        num_pairs = batch.mask.shape[0]
        weights = logits_to_weights(net.logits).to(torch.float64)
        mask = batch.mask[net.run]
        focal = mean_focal(batch.K0[net.run], batch.K1[net.run]).to(torch.float64)
        distance = sampson_epipolar_distance(net.x0.double(), net.x1.double(), net.E.double())  # squared
        _NETWORK_E.clear()
        if batch.side is not None and self.side_model_info == ("ratio", "mutual"):
            ratio, mutual = batch.side[net.run].unbind(-1)
            for name, kept in (("ratio test (0.8) + mutual survivors", ratio_test_mask(ratio, mutual)),
                               ("ratio test (0.8) survivors", ratio_test_mask(ratio))):
                value = (kept & mask).sum(-1)
                _NETWORK_E[name] = torch.zeros(num_pairs, dtype=torch.float64).index_put(
                    (net.run.cpu(),), value.to(torch.float64).cpu())
        for radius in RADII_PX:
            near = mask & (distance <= ((radius / focal) ** 2)[:, None])
            confident = (near & (weights >= 0.5)).sum(-1).to(torch.float64)
            total = torch.where(near, weights, 0.0).sum(-1)
            for name, value in ((f"weights >= 0.5 within {radius:g} px of the network's E", confident),
                                (f"weight sum within {radius:g} px of the network's E", total)):
                _NETWORK_E[name] = torch.zeros(num_pairs, dtype=torch.float64).index_put((net.run.cpu(),),
                                                                                         value.cpu())
        return original(self, batch, net, step)
    return fit


def _candidates(out, batch_indexes) -> dict[str, torch.Tensor]:
    weights = out["weights"].to(torch.float64)
    num_pairs = out["valid"].reshape(-1).shape[0]

    def per_pair(values):
        if batch_indexes is None:
            return values.reshape(num_pairs, -1).sum(-1)
        return torch.zeros(num_pairs, dtype=torch.float64).index_add_(0, batch_indexes.long(), values)

    scores = {f"weights >= {level}": per_pair((weights >= level).to(torch.float64)) for level in LEVELS}
    scores["weight sum >= 0.5"] = per_pair(torch.where(weights >= 0.5, weights, 0.0))
    return {**scores, **_NETWORK_E}


def _patched(original):
    def scores(out, batch_indexes=None):
        return {**original(out, batch_indexes), **_candidates(out, batch_indexes)}
    return scores


@contextlib.contextmanager
def candidate_scores():
    """benchmarks/verification.py's scores with the candidates added, while the block runs: FNFilter's forward keeps
    each call's network-E and side-input scores, and ``verification_scores`` (as kornia_fn.sfm.pairs and the
    synthetic rows call it) returns them beside its own."""
    import kornia_fn.sfm.verification as verification

    fit, pairs_scores, own_scores = (kornia_fn.filter.FNFilter._fit_essential,
                                     kornia_fn.sfm.pairs.verification_scores, verification.verification_scores)
    kornia_fn.filter.FNFilter._fit_essential = _wrap_fit_essential(fit)
    kornia_fn.sfm.pairs.verification_scores = _patched(pairs_scores)
    verification.verification_scores = _patched(own_scores)
    try:
        yield
    finally:
        kornia_fn.filter.FNFilter._fit_essential = fit
        kornia_fn.sfm.pairs.verification_scores = pairs_scores
        verification.verification_scores = own_scores


def _normalized(row, name) -> float:
    """The candidate over its pair's sqrt(N / 2000) (the law of the verification threshold)."""
    scale = float(score_thresholds(torch.tensor([row["num_matches"]]), VerificationConfig(min_score=1.0))[0])
    return row[name] / max(scale, 1e-12)


def report(dump: dict) -> None:
    rule = VerificationConfig()
    validation = dump["synthetic_related"] + dump["synthetic_unrelated"] + dump["fountain"]
    kept = [r for r in validation if bench.kept(r, rule)]
    rejected = [r for r in validation if not bench.kept(r, rule)]
    temple = dump["temple"]
    t_kept = [r for r in temple if bench.kept(r, rule)]
    t_rejected = [r for r in temple if not bench.kept(r, rule)]
    print(f"validation: {len(kept)} pairs verified by the full decision, {len(rejected)} not; temple {len(t_kept)} / "
          f"{len(t_rejected)}")
    print("| candidate (per sqrt(N / 2000)) | lowest of the verified, validation | threshold (90 % of it) | "
          "validation not-verified rejected early | temple verified lost | temple not-verified rejected early |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in CANDIDATES:
        if not all(name in r for r in kept + rejected + t_kept + t_rejected):
            continue
        lowest = min(_normalized(r, name) for r in kept)
        threshold = 0.9 * lowest
        early = sum(_normalized(r, name) < threshold for r in rejected)
        lost = sum(_normalized(r, name) < threshold for r in t_kept)
        t_early = sum(_normalized(r, name) < threshold for r in t_rejected)
        print(f"| {name} | {lowest:.1f} | {threshold:.1f} | {early} of {len(rejected)} | {lost} of {len(t_kept)} | "
              f"{t_early} of {len(t_rejected)} |")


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
        with candidate_scores():
            dump = bench.compute(args)
        if args.rows:
            args.rows.write_text(json.dumps(dump, default=list))
    report(dump)


if __name__ == "__main__":
    main()
