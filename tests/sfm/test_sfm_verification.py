"""The verification decision: scores per pair in both layouts, the rule, and synthetic related / unrelated pairs."""

from __future__ import annotations

import pytest
import torch

from kornia_fn import FNFilter
from kornia_fn.data.synthetic import SyntheticConfig, synthesize_pair
from kornia_fn.errors import InputError, InputKeyError
from kornia_fn.sfm.verification import VerificationConfig, decide, score_thresholds, verification_scores, verify_pairs


def test_scores_are_the_same_in_the_flat_and_the_batched_layout() -> None:
    g = torch.Generator().manual_seed(0)
    weights = torch.rand(3, 40, generator=g)
    inliers = torch.rand(3, 40, generator=g) > 0.6
    valid = torch.tensor([True, True, False])
    batched = verification_scores({"weights": weights, "inliers": inliers, "valid": valid})
    flat = verification_scores({"weights": weights.reshape(-1), "inliers": inliers.reshape(-1), "valid": valid},
                               torch.arange(3).repeat_interleave(40))
    for key in batched:
        assert torch.allclose(batched[key], flat[key]), key
    assert torch.allclose(batched["inlier_weight"], (weights * inliers).sum(1).double())
    assert batched["inliers"].tolist() == inliers.sum(1).double().tolist()
    assert torch.allclose(batched["inlier_ratio"], inliers.double().mean(1))


def test_the_rule_needs_a_valid_fit_the_score_and_the_inliers() -> None:
    scores = {"inlier_weight": torch.tensor([20.0, 20.0, 5.0, 20.0]), "inliers": torch.tensor([50.0, 50.0, 50.0, 10.0]),
              "inlier_ratio": torch.tensor([0.1, 0.1, 0.1, 0.1]), "num_matches": torch.full((4,), 2000.0)}
    verified, score = decide(scores, torch.tensor([True, False, True, True]), VerificationConfig(min_score=10.0))
    assert verified.tolist() == [True, False, False, False] and score.tolist() == [20.0, 20.0, 5.0, 20.0]
    verified, _ = decide(scores, torch.ones(4, dtype=torch.bool), VerificationConfig(score="inliers", min_score=40,
                                                                                        min_inliers=0))
    assert verified.tolist() == [True, True, True, False]


def test_fewer_matches_lower_the_threshold_by_the_square_root() -> None:
    matches = torch.tensor([2000.0, 1000.0, 500.0, 125.0, 4000.0, 0.0])
    assert torch.allclose(score_thresholds(matches), torch.tensor([40.0, 40 / 2**0.5, 20.0, 10.0, 40.0, 0.0],
                                                                  dtype=torch.float64))
    assert score_thresholds(matches, VerificationConfig(reference_matches=None)).tolist() == [40.0] * 6
    ratio = VerificationConfig(score="inlier_ratio", min_score=0.1)
    assert score_thresholds(matches, ratio).tolist() == [0.1] * 6  # a ratio is per match already
    # the same support verifies a pair of 500 matches, not one of 2000; min_inliers stays a count
    scores = {"inlier_weight": torch.tensor([25.0, 25.0, 25.0]), "inliers": torch.tensor([30.0, 30.0, 10.0]),
              "num_matches": torch.tensor([2000.0, 500.0, 500.0])}
    assert decide(scores, torch.ones(3, dtype=torch.bool))[0].tolist() == [False, True, False]


def test_bad_settings_and_outputs_are_refused() -> None:
    with pytest.raises(InputError, match="unknown score"):
        VerificationConfig(score="count")
    with pytest.raises(InputError, match="min_score"):
        VerificationConfig(min_score=-1.0)
    with pytest.raises(InputError, match="reference_matches must be >= 1"):
        VerificationConfig(reference_matches=0)
    with pytest.raises(InputKeyError, match=r"decide: the scores have no \['num_matches'\]"):
        decide({"inlier_weight": torch.ones(1), "inliers": torch.ones(1)}, torch.ones(1, dtype=torch.bool))
    with pytest.raises(InputKeyError, match="weights"):
        verify_pairs({"inliers": torch.ones(3, dtype=torch.bool), "valid": torch.tensor(True)})
    with pytest.raises(InputError, match="batch_indexes"):
        verification_scores({"weights": torch.ones(4), "inliers": torch.ones(4, dtype=torch.bool),
                             "valid": torch.ones(2, dtype=torch.bool)}, torch.zeros(3, dtype=torch.long))


def _run(fn, kp0, kp1, K0, K1):
    with torch.inference_mode():
        out = fn({"keypoints0": torch.as_tensor(kp0, dtype=torch.float32),
                  "keypoints1": torch.as_tensor(kp1, dtype=torch.float32), "K0": K0, "K1": K1})
    return verify_pairs(out)[0].item()


def _K(pair, i):
    f, cx, cy = pair[f"f{i}s"][0], pair[f"cx{i}s"][0], pair[f"cy{i}s"][0]
    return torch.tensor([[f[0], 0.0, cx], [0.0, f[1], cy], [0.0, 0.0, 1.0]], dtype=torch.float32)


def test_the_default_rule_keeps_related_and_rejects_unrelated_synthetic_pairs(one_torch_thread) -> None:
    """Unrelated = image 0 of one synthetic scene against image 1 of another (seed 7000: not the validation seed)."""
    torch.manual_seed(0)
    fn = FNFilter(pretrained="any")
    config = SyntheticConfig(min_inlier_ratio=0.1)  # related pairs with some support: the rule must keep them
    pairs = [synthesize_pair(config, 7000, i) for i in range(6)]
    related = [_run(fn, p["keypoints0"], p["keypoints1"], _K(p, 1), _K(p, 2)) for p in pairs[:5]]
    unrelated = [_run(fn, p["keypoints0"], q["keypoints1"], _K(p, 1), _K(q, 2)) for p, q in zip(pairs, pairs[1:])]
    assert sum(related) >= 4, related
    assert not any(unrelated), unrelated


def test_distinct_inliers_bound_the_decision_where_they_are_counted() -> None:
    from kornia_fn.sfm.verification import distinct_matches, verification_scores

    out = {"weights": torch.ones(2, 100), "inliers": torch.ones(2, 100, dtype=torch.bool),
           "valid": torch.tensor([True, True])}
    data = {"ratio": torch.full((2, 100), 0.5), "mutual": torch.ones(2, 100)}
    data["ratio"][1, 9:] = 0.9  # pair 1: 9 inliers pass the ratio test
    data["mutual"][0, 12:] = 0.0  # pair 0: 12 are mutual
    scores = verification_scores(out, distinct=distinct_matches(data))
    assert scores["distinct_inliers"].tolist() == [12.0, 9.0] and scores["inliers"].tolist() == [100.0, 100.0]
    assert decide(scores, out["valid"])[0].tolist() == [True, False]
    assert decide(scores, out["valid"], VerificationConfig(min_distinct_inliers=13))[0].tolist() == [False, False]
    assert decide(scores, out["valid"], VerificationConfig(min_distinct_inliers=0))[0].tolist() == [True, True]
    plain = verification_scores(out)  # no side inputs: not counted, not bounded
    assert "distinct_inliers" not in plain and decide(plain, out["valid"])[0].tolist() == [True, True]
    assert distinct_matches({"similarity": torch.ones(3)}) is None
    with pytest.raises(InputError, match="min_distinct_inliers must be >= 0"):
        VerificationConfig(min_distinct_inliers=-1)


def test_distinct_support_counts_the_matches_one_geometry_explains(two_view) -> None:
    from kornia_fn.sfm.verification import distinct_support

    g = two_view(batch=2, n=80, dtype=torch.float32, seed=3, outliers=0.5)
    distinct = torch.ones(2, 80, dtype=torch.bool)
    true = g["inlier"]
    support = distinct_support(g["kp0"], g["kp1"], g["K"], g["K"], distinct)
    # every true match fits the motion, and no more than a few random ones fall within 2 px of it
    assert (support >= true.sum(-1)).all() and (support <= true.sum(-1) + 5).all()
    only_random = distinct & ~true
    assert (distinct_support(g["kp0"], g["kp1"], g["K"], g["K"], only_random) < 10).all()
    few = torch.zeros(2, 80, dtype=torch.bool)
    few[0, :7], few[1, :3] = True, True  # under `enough`: not searched, the count itself (an upper bound)
    assert distinct_support(g["kp0"], g["kp1"], g["K"], g["K"], few, enough=10).tolist() == [7, 3]
    shifted = g["kp1"] + torch.tensor([40.0, 0.0])  # a geometry no motion of these points explains
    assert distinct_support(g["kp0"], shifted, g["K"], g["K"], true, enough=10)[0] <= true[0].sum()


def test_distinct_support_names_inputs_of_the_wrong_shape(two_view) -> None:
    from kornia_fn.sfm.verification import distinct_support

    g = two_view(batch=2, n=20, dtype=torch.float32)
    distinct = torch.ones(2, 20, dtype=torch.bool)
    with pytest.raises(InputError, match=r"distinct \(2, 19\)"):
        distinct_support(g["kp0"], g["kp1"], g["K"], g["K"], distinct[:, 1:])
    with pytest.raises(InputError, match=r"keypoints0 must be \(B, N, 2\)"):
        distinct_support(g["kp0"][0], g["kp1"][0], g["K"], g["K"], distinct)
    with pytest.raises(InputError, match=r"K0 \(1, 3, 3\)"):
        distinct_support(g["kp0"], g["kp1"], g["K"][:1], g["K"][:1], distinct)
    nan = g["kp1"].clone()
    nan[0, 3, 0] = float("nan")
    with pytest.raises(InputError, match="keypoints1"):
        distinct_support(g["kp0"], nan, g["K"], g["K"], distinct)
