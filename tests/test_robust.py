"""Tests of kornia_fn.robust on synthetic correspondences with known geometry and outliers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from kornia_fn.geometry import essential_from_pose, symmetric_epipolar_distance
from kornia_fn.metrics import rotation_error, translation_error
from kornia_fn.robust import kornia_ransac_essential, kornia_ransac_pose, robust_essential, robust_pose


def axis_angle(axis, degrees) -> torch.Tensor:
    k = torch.tensor(axis, dtype=torch.float64)
    k = k / k.norm()
    K = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=torch.float64)
    a = math.radians(degrees)
    return torch.eye(3, dtype=torch.float64) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def make_pair(n=200, outlier_ratio=0.5, seed=0, angle=15.0, t=(1.0, 0.2, 0.1)):
    """Noise-free inliers of a known motion, shuffled with uniform outliers in [-1, 1]^2 (normalized coordinates).

    Returns x0, x1 (N, 2) float64, R (3, 3), unit t (3,), is_inlier (N,) bool.
    """
    rng = np.random.default_rng(seed)
    R = axis_angle([0.2, 1.0, 0.1], angle)
    t = torch.tensor(t, dtype=torch.float64)
    t = t / t.norm()
    n_out = int(round(n * outlier_ratio))
    n_in = n - n_out
    X0 = np.c_[rng.uniform(-0.8, 0.8, (n_in, 2)), rng.uniform(4, 8, n_in)]
    X0[:, :2] *= X0[:, 2:]
    X1 = X0 @ R.numpy().T + t.numpy()
    x0 = np.r_[X0[:, :2] / X0[:, 2:], rng.uniform(-1, 1, (n_out, 2))]
    x1 = np.r_[X1[:, :2] / X1[:, 2:], rng.uniform(-1, 1, (n_out, 2))]
    is_in = np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]
    # Uniform "outliers" that happen to fit the geometry are inliers for scoring.
    E = essential_from_pose(R[None], t[None])
    d = symmetric_epipolar_distance(torch.from_numpy(x0)[None], torch.from_numpy(x1)[None], E)[0].numpy()
    is_in |= d < 1e-8
    perm = rng.permutation(n)
    return torch.from_numpy(x0[perm]), torch.from_numpy(x1[perm]), R, t, torch.from_numpy(is_in[perm])


def batch(*pairs):
    x0 = torch.stack([p[0] for p in pairs])
    x1 = torch.stack([p[1] for p in pairs])
    R = torch.stack([p[2] for p in pairs])
    t = torch.stack([p[3] for p in pairs])
    inl = torch.stack([p[4] for p in pairs])
    return x0, x1, R, t, inl


def test_opencv_conventions_match_geometry():
    """cv2: points1 = image 0, E with x1^T E x0 = 0 equals essential_from_pose, recoverPose gives X1 = R X0 + t."""
    x0, x1, R, t, _ = batch(make_pair(100, 0.0, seed=1))
    E, inliers, ok = robust_essential(x0, x1)
    E_gt = essential_from_pose(R, t)
    sign = torch.sign((E * E_gt).sum())
    torch.testing.assert_close(E * sign, E_gt, atol=1e-6, rtol=0)
    assert inliers.all() and ok.all()
    R_hat, t_hat, _, ok = robust_pose(x0, x1)
    torch.testing.assert_close(R_hat, R, atol=1e-6, rtol=0)
    # The sign of t is fixed by the cheirality test: the signed directions agree.
    assert (t_hat[0, :, 0] @ t[0]).item() > 1 - 1e-9


@pytest.mark.parametrize("method", ["ransac", "usac", "magsac"])
def test_robust_pose_with_half_outliers(method):
    pairs = [make_pair(200, 0.5, seed=s, angle=a) for s, a in ((2, 15.0), (3, 25.0))]
    x0, x1, R, t, truth = batch(*pairs)
    R_hat, t_hat, inliers, ok = robust_pose(x0, x1, method=method)
    assert ok.all()
    assert (rotation_error(R_hat, R) < 1.0).all()
    assert (translation_error(t_hat, t) < 1.0).all()
    tp = (inliers & truth).sum(1).double()
    precision = tp / inliers.sum(1)
    recall = tp / truth.sum(1)
    assert (precision > 0.95).all(), precision
    assert (recall > 0.9).all(), recall
    E, e_inl, ok = robust_essential(x0, x1, method=method)
    E_gt = essential_from_pose(R, t)
    sign = torch.sign((E * E_gt).flatten(1).sum(1))[:, None, None]
    torch.testing.assert_close(E * sign, E_gt, atol=1e-3, rtol=0)
    torch.testing.assert_close(E.flatten(1).norm(dim=1), torch.ones(2, dtype=E.dtype))
    # recoverPose's inliers are a subset of the estimator's.
    assert not (inliers & ~e_inl).any()


def test_lmeds_with_few_outliers():
    x0, x1, R, t, _ = batch(make_pair(150, 0.3, seed=4))
    R_hat, t_hat, _, ok = robust_pose(x0, x1, method="lmeds")
    assert ok.all() and rotation_error(R_hat, R).item() < 1.0 and translation_error(t_hat, t).item() < 1.0


def test_too_few_points_fail_without_exception():
    x0, x1, R, t, _ = batch(make_pair(50, 0.0, seed=5), make_pair(50, 0.0, seed=6))
    mask = torch.ones(2, 50, dtype=torch.bool)
    mask[1, 4:] = False  # four offered points
    E, inl, ok = robust_essential(x0, x1, mask=mask)
    assert ok.tolist() == [True, False]
    assert torch.isnan(E[1]).all() and torch.isfinite(E[0]).all()
    assert not inl[1].any()
    R_hat, t_hat, inl, ok = robust_pose(x0, x1, mask=mask, method="magsac")
    assert ok.tolist() == [True, False]
    assert torch.isnan(R_hat[1]).all() and torch.isnan(t_hat[1]).all() and not inl[1].any()
    assert rotation_error(R_hat, R)[1].item() == 180.0
    # Empty input.
    R_hat, t_hat, inl, ok = robust_pose(torch.zeros(1, 0, 2), torch.zeros(1, 0, 2))
    assert not ok.any() and inl.shape == (1, 0)


@pytest.mark.parametrize("method", ["ransac", "usac", "magsac"])
def test_determinism_and_batch_independence(method):
    pairs = [make_pair(200, 0.6, seed=7), make_pair(200, 0.6, seed=8)]
    x0, x1, *_ = batch(*pairs)
    a = robust_pose(x0, x1, method=method, seed=3)
    b = robust_pose(x0, x1, method=method, seed=3)
    for u, v in zip(a, b):
        torch.testing.assert_close(u, v, rtol=0, atol=0)
    # The second pair alone gives the same result as in the batch (the seed is set before every pair).
    c = robust_pose(x0[1:], x1[1:], method=method, seed=3)
    for u, v in zip(a, c):
        torch.testing.assert_close(u[1:], v, rtol=0, atol=0)


def test_mask_respected_and_nan_points():
    x0, x1, R, t, truth = batch(make_pair(200, 0.4, seed=9))
    gen = torch.Generator().manual_seed(0)
    mask = torch.rand(1, 200, generator=gen) < 0.6
    x0 = x0.clone()
    x0[0, :3] = float("nan")  # non-finite points are never offered
    for fn in (robust_essential, robust_pose):
        out = fn(x0, x1, mask=mask, method="ransac")
        inliers, ok = out[-2], out[-1]
        assert ok.all()
        assert not (inliers & ~mask).any()
        assert not inliers[0, :3].any()
    R_hat, t_hat, _, _ = robust_pose(x0, x1, mask=mask)
    assert rotation_error(R_hat, R).item() < 1.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_and_device_round_trip(dtype):
    x0, x1, R, t, _ = batch(make_pair(100, 0.3, seed=10))
    E, inl, ok = robust_essential(x0.to(dtype), x1.to(dtype))
    R_hat, t_hat, inl2, ok2 = robust_pose(x0.to(dtype), x1.to(dtype))
    assert E.dtype == R_hat.dtype == t_hat.dtype == dtype
    assert inl.dtype == ok.dtype == inl2.dtype == ok2.dtype == torch.bool
    assert E.device == x0.device and t_hat.shape == (1, 3, 1)
    assert rotation_error(R_hat.double(), R).item() < 1.0


@pytest.mark.parametrize("method", ["ransac", "magsac", "lmeds"])
def test_exactly_five_points(method):
    # With a minimal sample OpenCV stacks several solutions ((3k, 3)); the one with the most inliers is kept.
    x0, x1, R, t, _ = batch(make_pair(5, 0.0, seed=1))
    E, inl, ok = robust_essential(x0, x1, method=method)
    assert ok.all() and E.shape == (1, 3, 3) and inl.all()
    R_hat, t_hat, _, ok = robust_pose(x0, x1, method=method)
    assert ok.all() and rotation_error(R_hat, R).item() < 1.0 and translation_error(t_hat, t).item() < 1.0


def test_unknown_method_raises():
    x0, x1, *_ = batch(make_pair(20, 0.0))
    with pytest.raises(Exception):
        robust_essential(x0, x1, method="nope")


def test_kornia_ransac_baseline():
    x0, x1, R, t, truth = batch(make_pair(200, 0.5, seed=11), make_pair(200, 0.5, seed=12))
    mask = torch.ones(2, 200, dtype=torch.bool)
    E, inl, ok = kornia_ransac_essential(x0, x1, mask=mask)
    assert ok.all()
    E_gt = essential_from_pose(R, t)
    sign = torch.sign((E * E_gt).flatten(1).sum(1))[:, None, None]
    torch.testing.assert_close(E * sign, E_gt, atol=1e-3, rtol=0)
    assert ((inl & truth).sum(1).double() / inl.sum(1) > 0.95).all()
    R_hat, t_hat, inl, ok = kornia_ransac_pose(x0, x1)
    assert ok.all()
    assert (rotation_error(R_hat, R) < 1.0).all() and (translation_error(t_hat, t) < 1.0).all()
    # Too few points -> failure, NaN.
    mask[1, 3:] = False
    R_hat, t_hat, inl, ok = kornia_ransac_pose(x0, x1, mask=mask)
    assert ok.tolist() == [True, False] and torch.isnan(R_hat[1]).all() and not inl[1].any()
