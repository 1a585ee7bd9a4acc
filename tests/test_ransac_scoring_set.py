"""The guided robust step on perfect matches of which only a few have a positive weight (issue #20: 12 and 20
perfect inliers gave ``valid=False`` while 8, 9, 10 and 16 gave True).

With 5 to 7 positive weights the scoring set was those points alone: every solution of the five-point fits its
5 points, a spurious one could win, and its support (fewer than 8) failed FNFilter's soundness check. The scoring
set is now the positive weights only from 8 of them on (``kornia_fn.ransac._core._scoring_set``).
"""

from __future__ import annotations

import math

import pytest
import torch

from kornia_fn import FNFilter
from kornia_fn.ransac import GuidedRansacConfig


def _perfect(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` exact correspondences of a sideways motion, in pixels, and their intrinsics."""
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 3, generator=g, dtype=torch.float64) * 4 - torch.tensor([2.0, 2.0, -4.0], dtype=torch.float64)
    K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=torch.float64)
    a = 0.1
    R = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    t = torch.tensor([-1.0, 0.1, 0.05], dtype=torch.float64)
    x0, x1 = X @ K.T, (X @ R.T + t) @ K.T
    return (x0[:, :2] / x0[:, 2:]).float(), (x1[:, :2] / x1[:, 2:]).float(), K.float()


@pytest.mark.parametrize("n", [8, 12, 16, 20])
@pytest.mark.parametrize("positive", [0, 3, 5, 6, 7, 8])
def test_a_few_positive_weights_among_perfect_matches_give_the_true_model(n: int, positive: int) -> None:
    """Below 8 positive weights every valid match scores (and all ``n`` are inliers); from 8 on the positive ones
    do, and are the inliers."""
    if positive > n:
        pytest.skip("more positive weights than matches")
    x0, x1, K = _perfect(n, seed=n)
    weights = torch.zeros(1, n)
    weights[0, :positive] = torch.linspace(1.0, 0.5, positive)
    focal = torch.tensor([500.0])
    from kornia_fn.geometry import normalize_keypoints

    n0, n1 = normalize_keypoints(x0[None], K[None]), normalize_keypoints(x1[None], K[None])
    fit = GuidedRansacConfig()(n0, n1, weights, torch.ones(1, n, dtype=torch.bool), focal=focal)
    assert bool(fit.valid[0]) and int(fit.inliers.sum()) == (n if positive < 8 else positive)


@pytest.mark.parametrize("n", [8, 9, 10, 12, 16, 20])
def test_fnfilter_gives_a_valid_pose_for_few_perfect_matches(n: int) -> None:
    torch.set_num_threads(1)
    fn = FNFilter(pretrained="any").eval()
    for seed in range(4):
        x0, x1, K = _perfect(n, seed)
        with torch.no_grad():
            out = fn({"keypoints0": x0, "keypoints1": x1, "K0": K, "K1": K})
        assert bool(out["valid"]), (n, seed)
        assert int(out["inliers"].sum()) >= 8
