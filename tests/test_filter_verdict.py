"""FNFilter's verification decision (``verified``, ``verification_score``): kornia_fn.sfm.verification's rule on
each pair's own matches, in every layout, batched; absent without a robust step."""

import math

import pytest
import torch

from kornia_fn import FNFilter, fn_filter
from kornia_fn.data.synthetic import make_two_view
from kornia_fn.errors import InputTypeError
from kornia_fn.sfm.verification import VerificationConfig, verify_pairs

TINY = dict(channels=8, clusters=4, depth=2, level2_blocks=1)


def _flat_pairs(sizes: tuple[int, ...] = (300, 80)) -> dict[str, torch.Tensor]:
    """Related pairs of ``sizes`` matches (30% outliers), concatenated as a matching dict."""
    g = make_two_view(batch=len(sizes), n=max(sizes), dtype=torch.float32, seed=5, outliers=0.3)
    keep = torch.arange(max(sizes))[None] < torch.tensor(sizes)[:, None]
    return {"keypoints0": g["kp0"][keep], "keypoints1": g["kp1"][keep], "K0": g["K"], "K1": g["K"],
            "batch_indexes": keep.nonzero()[:, 0]}


def test_the_verdict_is_the_rule_of_verify_pairs_on_each_pairs_own_matches() -> None:
    data = _flat_pairs()
    fn = FNFilter(pretrained="any", robust="guided")
    with torch.inference_mode():
        out = fn(data)
    assert out["verified"].shape == out["verification_score"].shape == (2,) and out["verified"].dtype == torch.bool
    rows = data["batch_indexes"]
    by_hand = torch.stack([(out["weights"] * out["inliers"])[rows == b].sum() for b in range(2)])
    torch.testing.assert_close(out["verification_score"], by_hand)
    expected, _ = verify_pairs(out, fn.verification, rows)
    assert out["verified"].tolist() == expected.tolist() == [True, True]
    # A threshold that the small pair passes only with its own 80 matches (a padded count of 300 would fail it).
    score = float(out["verification_score"][1])
    strict = VerificationConfig(min_score=0.99 * score / math.sqrt(80 / 2000), min_inliers=0)
    assert strict.min_score * math.sqrt(300 / 2000) > score
    fn.verification = strict
    with torch.inference_mode():
        again = fn(data)
    torch.testing.assert_close(again["verification_score"], out["verification_score"])
    assert bool(again["verified"][1])


def test_the_verdict_in_the_batched_and_unbatched_layouts() -> None:
    g = make_two_view(batch=2, n=200, dtype=torch.float32, seed=1, outliers=0.3)
    unrelated = torch.rand(200, 2, generator=torch.Generator().manual_seed(0)) * 480
    kp1 = torch.stack([g["kp1"][0], unrelated])
    fn = FNFilter(pretrained="any", robust="guided")
    with torch.inference_mode():
        batched = fn({"keypoints0": g["kp0"], "keypoints1": kp1, "K0": g["K"], "K1": g["K"]})
        one = fn({"keypoints0": g["kp0"][0], "keypoints1": kp1[0], "K0": g["K"][0], "K1": g["K"][0]})
    assert batched["verified"].tolist() == [True, False]  # a related pair, random matches
    assert batched["verification_score"][1] < 40.0 <= batched["verification_score"][0]
    assert one["verified"].shape == one["verification_score"].shape == () and bool(one["verified"])


def test_the_fundamental_mode_verifies_on_the_fundamental_fit() -> None:
    data = {k: v for k, v in _flat_pairs().items() if k not in ("K0", "K1")}
    with torch.inference_mode():
        out = FNFilter(pretrained="any")(data)
    assert out["mode"] == "fundamental" and out["robust"] == "guided" and out["verified"].tolist() == [True, True]


def test_without_a_robust_step_there_is_no_verdict_and_fn_filter_carries_it() -> None:
    data = _flat_pairs()
    with torch.inference_mode():
        plain = FNFilter(pretrained="any", robust=None)(data)
    assert plain["robust"] == "none" and not {"verified", "verification_score"} & set(plain)
    assert "verified" not in FNFilter(**TINY)(data)  # random weights: no robust step by default
    out = fn_filter(FNFilter(pretrained="any", robust="guided"), data)
    assert out["verified"].tolist() == [True, True]


def test_the_verification_rule_must_be_a_config() -> None:
    with pytest.raises(InputTypeError, match="verification must be a kornia_fn.sfm.verification.VerificationConfig"):
        FNFilter(verification={"min_score": 10})


def test_a_pair_whose_inliers_are_not_distinctive_is_not_verified() -> None:
    """With SIFT's side inputs a verified pair needs min_distinct_inliers robust inliers that pass Lowe's ratio test
    and the mutual check (a repeated pattern's wrong matches agree with one geometry but are not distinctive); the
    same pair with distinctive matches, or without the side inputs, is verified."""
    from kornia_fn.sfm.verification import distinct_matches, verification_scores

    g = make_two_view(batch=1, n=300, dtype=torch.float32, seed=5, outliers=0.3)
    base = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    distinctive = torch.arange(300)[None] < 9  # 9 distinctive matches: one fewer than the default bound of 10
    ratio = torch.where(distinctive, 0.5, 0.95).float()
    sift = {**base, "ratio": ratio, "mutual": torch.ones(1, 300)}
    fn = FNFilter(pretrained=True, robust="guided")
    with torch.inference_mode():
        ambiguous = fn(sift)
        clear = fn({**sift, "ratio": torch.full((1, 300), 0.5)})
        learned = fn(base)  # no ratio / mutual: a learned matcher's matches, no such bound
    assert fn.verification.min_distinct_inliers == 10
    assert fn.last_weights == "any" and bool(learned["verified"][0])
    assert not bool(ambiguous["verified"][0]) and bool(clear["verified"][0])
    scores = verification_scores(ambiguous, distinct=distinct_matches(sift))
    assert 0 < scores["distinct_inliers"][0] <= 9 and scores["inliers"][0] >= 15
    fn.verification = VerificationConfig(min_distinct_inliers=0)  # off
    with torch.inference_mode():
        assert bool(fn(sift)["verified"][0])


@pytest.mark.parametrize("robust", ["poselib", "guided"])
def test_a_camera_without_parallax_gives_no_valid_pose_nor_a_verdict(robust: str) -> None:
    """A static camera (the same points again, 0.3 px noise) or one turning on its centre: every translation fits
    the epipolar constraint, so a fit's t is arbitrary; beside them a pair that moved keeps its pose."""
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    g = torch.Generator().manual_seed(0)
    moved = make_two_view(batch=1, n=300, dtype=torch.float32, seed=5, outliers=0.3)
    K = moved["K"][0]
    kp0 = torch.rand(300, 2, generator=g) * 2 * K[:2, 2]
    R = axis_angle_to_rotation_matrix(torch.tensor([[0.05, 0.15, 0.0]]))[0]
    rays = torch.cat([kp0, torch.ones(300, 1)], dim=1) @ (K @ R @ torch.linalg.inv(K)).T
    noise = lambda: 0.3 * torch.randn(300, 2, generator=g)  # noqa: E731
    kp1 = torch.stack([kp0 + noise(), rays[:, :2] / rays[:, 2:] + noise(), moved["kp1"][0]])
    kp0 = torch.stack([kp0, kp0, moved["kp0"][0]])
    fn = FNFilter(pretrained="any", robust=robust)
    with torch.inference_mode():
        out = fn({"keypoints0": kp0, "keypoints1": kp1, "K0": K.expand(3, 3, 3), "K1": K.expand(3, 3, 3)})
    assert out["valid"].tolist() == [False, False, True] and out["verified"].tolist() == [False, False, True]
    assert torch.isnan(out["t"][:2]).all() and torch.isfinite(out["t"][2]).all()
    assert torch.isnan(out["E"][:2]).all() and torch.isnan(out["F"][:2]).all()
    assert out["no_parallax"].tolist() == [True, True, False]
    assert torch.allclose(out["R"][0], torch.eye(3), atol=2e-3) and torch.allclose(out["R"][1], R, atol=2e-3)
    assert (out["inliers"][:2].sum(dim=1) >= 250).all()  # the matches the rotation explains (0.3 px noise, 1 px)


@pytest.mark.parametrize("method", ["poselib", "kornia", "usac"])
def test_the_robust_estimators_give_no_pose_without_parallax(method: str) -> None:
    from kornia_fn.ransac import relative_pose_from_pixels

    K = torch.tensor([[[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]])
    g = torch.Generator().manual_seed(1)
    kp = torch.rand(1, 200, 2, generator=g) * torch.tensor([640.0, 480.0])
    out = relative_pose_from_pixels(kp, kp + 0.2 * torch.randn(1, 200, 2, generator=g), K, K, method)
    assert out.valid.tolist() == [False] and torch.isnan(out.t).all() and not out.inliers.any()
