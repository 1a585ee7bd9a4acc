"""Tests of kornia_fn.ransac.external (the external estimators) on synthetic correspondences with known geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from kornia.geometry.epipolar import sampson_epipolar_distance

from kornia_fn.geometry import essential_from_pose, symmetric_epipolar_distance
from kornia_fn.metrics import rotation_error, translation_error
from kornia_fn.intrinsics import mean_focal
from kornia_fn.ransac import (
    DEFAULT_RETRIES,
    DEFAULT_THRESHOLD_PX,
    PAPER_PROTOCOL,
    POSE_METHODS,
    PROTOCOLS,
    RobustSettings,
    protocol_settings,
    relative_pose,
    relative_pose_from_pixels,
)


def paper(x0, x1, method="ransac", mask=None, **options):
    """:func:`relative_pose` under the paper protocol (normalized 1e-3, 1,000 iterations, 0.999)."""
    return relative_pose(x0, x1, method, mask, protocol="paper", **options)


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
    fit = paper(x0, x1)
    E_gt = essential_from_pose(R, t)
    sign = torch.sign((fit.E * E_gt).sum())
    torch.testing.assert_close(fit.E * sign, E_gt, atol=1e-6, rtol=0)
    assert fit.inliers.all() and fit.valid.all()
    R_hat, t_hat = fit.R, fit.t
    torch.testing.assert_close(R_hat, R, atol=1e-6, rtol=0)
    # The sign of t is fixed by the cheirality test: the signed directions agree.
    assert (t_hat[0, :, 0] @ t[0]).item() > 1 - 1e-9


@pytest.mark.parametrize("method", ["ransac", "usac", "magsac"])
def test_robust_pose_with_half_outliers(method):
    pairs = [make_pair(200, 0.5, seed=s, angle=a) for s, a in ((2, 15.0), (3, 25.0))]
    x0, x1, R, t, truth = batch(*pairs)
    E, R_hat, t_hat, inliers, ok, _ = paper(x0, x1, method)
    assert ok.all()
    assert (rotation_error(R_hat, R) < 1.0).all()
    assert (translation_error(t_hat, t) < 1.0).all()
    tp = (inliers & truth).sum(1).double()
    precision = tp / inliers.sum(1)
    recall = tp / truth.sum(1)
    assert (precision > 0.95).all(), precision
    assert (recall > 0.9).all(), recall
    E_gt = essential_from_pose(R, t)
    sign = torch.sign((E * E_gt).flatten(1).sum(1))[:, None, None]
    torch.testing.assert_close(E * sign, E_gt, atol=1e-3, rtol=0)
    torch.testing.assert_close(E.flatten(1).norm(dim=1), torch.ones(2, dtype=E.dtype))


def test_lmeds_with_few_outliers():
    x0, x1, R, t, _ = batch(make_pair(150, 0.3, seed=4))
    _, R_hat, t_hat, _, ok, _ = paper(x0, x1, "lmeds")
    assert ok.all() and rotation_error(R_hat, R).item() < 1.0 and translation_error(t_hat, t).item() < 1.0


def test_too_few_points_fail_without_exception():
    x0, x1, R, t, _ = batch(make_pair(50, 0.0, seed=5), make_pair(50, 0.0, seed=6))
    mask = torch.ones(2, 50, dtype=torch.bool)
    mask[1, 4:] = False  # four offered points
    E, _, _, inl, ok, _ = paper(x0, x1, mask=mask)
    assert ok.tolist() == [True, False]
    assert torch.isnan(E[1]).all() and torch.isfinite(E[0]).all()
    assert not inl[1].any()
    _, R_hat, t_hat, inl, ok, _ = paper(x0, x1, "magsac", mask)
    assert ok.tolist() == [True, False]
    assert torch.isnan(R_hat[1]).all() and torch.isnan(t_hat[1]).all() and not inl[1].any()
    assert rotation_error(R_hat, R)[1].item() == 180.0
    # Empty input.
    _, R_hat, t_hat, inl, ok, _ = paper(torch.zeros(1, 0, 2), torch.zeros(1, 0, 2))
    assert not ok.any() and inl.shape == (1, 0)


@pytest.mark.parametrize("method", ["ransac", "usac", "magsac"])
def test_determinism_and_batch_independence(method):
    pairs = [make_pair(200, 0.6, seed=7), make_pair(200, 0.6, seed=8)]
    x0, x1, *_ = batch(*pairs)
    a = paper(x0, x1, method, seed=3)
    b = paper(x0, x1, method, seed=3)
    for u, v in zip(a, b):
        torch.testing.assert_close(u, v, rtol=0, atol=0)
    # The second pair alone gives the same result as in the batch (the seed is set before every pair).
    c = paper(x0[1:], x1[1:], method, seed=3)
    for u, v in zip(a, c):
        torch.testing.assert_close(u[1:], v, rtol=0, atol=0)


def test_mask_respected_and_nan_points():
    x0, x1, R, t, truth = batch(make_pair(200, 0.4, seed=9))
    gen = torch.Generator().manual_seed(0)
    mask = torch.rand(1, 200, generator=gen) < 0.6
    x0 = x0.clone()
    x0[0, :3] = float("nan")  # non-finite points are never offered
    out = paper(x0, x1, mask=mask)
    assert out.valid.all()
    assert not (out.inliers & ~mask).any()
    assert not out.inliers[0, :3].any()
    assert rotation_error(out.R, R).item() < 1.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_and_device_round_trip(dtype):
    x0, x1, R, t, _ = batch(make_pair(100, 0.3, seed=10))
    E, R_hat, t_hat, inl, ok, _ = paper(x0.to(dtype), x1.to(dtype))
    assert E.dtype == R_hat.dtype == t_hat.dtype == dtype
    assert inl.dtype == ok.dtype == torch.bool
    assert E.device == x0.device and t_hat.shape == (1, 3, 1)
    assert rotation_error(R_hat.double(), R).item() < 1.0


@pytest.mark.parametrize("method", ["ransac", "magsac", "lmeds"])
def test_exactly_five_points(method):
    # With a minimal sample OpenCV stacks several solutions ((3k, 3)); the one with the most inliers is kept.
    x0, x1, R, t, _ = batch(make_pair(5, 0.0, seed=1))
    E, R_hat, t_hat, inl, ok, _ = paper(x0, x1, method)
    assert ok.all() and E.shape == (1, 3, 3) and inl.all() and rotation_error(R_hat, R).item() < 1.0 and translation_error(t_hat, t).item() < 1.0


def test_unknown_method_raises():
    x0, x1, *_ = batch(make_pair(20, 0.0))
    with pytest.raises(ValueError, match="unknown robust method 'nope'"):
        paper(x0, x1, "nope")


def test_kornia_ransac_baseline():
    x0, x1, R, t, truth = batch(make_pair(200, 0.5, seed=11), make_pair(200, 0.5, seed=12))
    mask = torch.ones(2, 200, dtype=torch.bool)
    E, R_hat, t_hat, inl, ok, _ = paper(x0, x1, "kornia", mask)
    assert ok.all()
    E_gt = essential_from_pose(R, t)
    sign = torch.sign((E * E_gt).flatten(1).sum(1))[:, None, None]
    torch.testing.assert_close(E * sign, E_gt, atol=1e-3, rtol=0)
    assert ((inl & truth).sum(1).double() / inl.sum(1) > 0.95).all()
    assert (rotation_error(R_hat, R) < 1.0).all() and (translation_error(t_hat, t) < 1.0).all()
    # Too few points -> failure, NaN.
    mask[1, 3:] = False
    _, R_hat, t_hat, inl, ok, _ = paper(x0, x1, "kornia", mask)
    assert ok.tolist() == [True, False] and torch.isnan(R_hat[1]).all() and not inl[1].any()


# ---------------------------------------------------------------------------------------------------------------
# relative_pose / relative_pose_from_pixels: PoseLib, the named protocols, thresholds in pixels, retries.

import cv2  # noqa: E402

from kornia_fn.geometry import normalize_keypoints  # noqa: E402

ALL_METHODS = ["poselib", "usac", "magsac", "ransac", "lmeds", "kornia"]


@pytest.fixture(params=ALL_METHODS)
def method(request):
    if request.param == "poselib":
        pytest.importorskip("poselib")
    return request.param


def camera(f: float) -> torch.Tensor:
    """A pinhole camera of focal ``f`` whose image (and principal point) scales with ``f``."""
    return torch.tensor([[f, 0.0, 0.64 * f], [0.0, f, 0.48 * f], [0.0, 0.0, 1.0]], dtype=torch.float64)


def sampson_px(kp0, kp1, R, t, K):
    """Sampson distance in pixels of pixel correspondences under the true motion (one camera ``K`` for both)."""
    E = essential_from_pose(R[None], t[None])
    F = torch.linalg.inv(K).T @ E[0] @ torch.linalg.inv(K)
    return sampson_epipolar_distance(kp0[None], kp1[None], F[None], squared=False)[0]


def make_pixel_pair(f, n=300, seed=0, noise_px=0.1, near_px=1.5, share_near=0.15, share_gross=0.4):
    """Pixel correspondences of a known motion: clean inliers (pixel noise ``noise_px``), near misses at a Sampson
    distance of about ``near_px`` pixels, gross outliers at 20-100 px. Everything that differs between focal
    lengths is the focal length: the scene, the pixel noise and the pixel offsets are drawn the same.

    Returns kp0, kp1 (N, 2) pixels, K (3, 3), R, unit t, kind (N,) int: 0 clean, 1 near miss, 2 gross.
    """
    x0, x1, R, t, _ = make_pair(n, 0.0, seed=seed)
    rng = np.random.default_rng(seed + 100)
    kind = torch.from_numpy(rng.choice(3, size=n, p=[1 - share_near - share_gross, share_near, share_gross]))
    K = camera(f)
    kp0 = x0 * f + K[:2, 2]
    kp1 = x1 * f + K[:2, 2]
    # Offsets along the epipolar line's normal in image 1 (pixels), scaled to the wanted Sampson distance.
    E = essential_from_pose(R[None], t[None])[0]
    line = torch.cat([x0, torch.ones(n, 1, dtype=x0.dtype)], 1) @ E.T
    normal = line[:, :2] / line[:, :2].norm(dim=1, keepdim=True)
    offset = torch.zeros(n, dtype=torch.float64)
    offset[kind == 1] = near_px
    offset[kind == 2] = torch.from_numpy(rng.uniform(20, 100, int((kind == 2).sum())))
    offset *= torch.from_numpy(rng.choice([-1.0, 1.0], size=n))
    kp1 = kp1 + normal * offset[:, None] * math.sqrt(2)  # Sampson ~ one-image offset / sqrt(2)
    noise = torch.from_numpy(rng.normal(0.0, noise_px, (2, n, 2)))
    return kp0 + noise[0], kp1 + noise[1], K, R, t, kind


def test_pixel_pair_helper_plants_what_it_says():
    kp0, kp1, K, R, t, kind = make_pixel_pair(800.0)
    d = sampson_px(kp0, kp1, R, t, K)
    assert d[kind == 0].max() < 0.5
    assert ((d[kind == 1] > 1.2) & (d[kind == 1] < 1.8)).all()
    assert d[kind == 2].min() > 10


def test_every_method_recovers_a_known_pose_with_outliers(method):
    kp0, kp1, K, R, t, kind = make_pixel_pair(800.0, seed=1)
    out = relative_pose_from_pixels(kp0[None], kp1[None], K[None], K[None], method)
    assert out.valid.item() and out.attempts.item() == 1
    assert rotation_error(out.R, R[None]).item() < 0.5
    assert translation_error(out.t, t[None]).item() < 1.0
    # E and (R, t) are the same motion, in x1^T E x0 = 0.
    E_rt = essential_from_pose(out.R, out.t)
    sign = torch.sign((out.E * E_rt).sum())
    torch.testing.assert_close(out.E * sign, E_rt, atol=1e-6, rtol=0)
    # Most inliers are the clean ones, and no gross outlier is kept.
    assert not (out.inliers[0] & (kind == 2)).any()
    assert (out.inliers[0] & (kind == 0)).sum() > 0.9 * (kind == 0).sum()


@pytest.mark.parametrize("name", [m for m in ALL_METHODS if m != "lmeds"])  # LMedS has no threshold
def test_pixel_threshold_gives_the_same_inliers_for_two_focal_lengths(name):
    if name == "poselib":
        pytest.importorskip("poselib")
    inliers = {}
    for f in (500.0, 2000.0):
        kp0, kp1, K, R, t, kind = make_pixel_pair(f, seed=2)
        for protocol in ("strong", "paper"):
            out = relative_pose_from_pixels(kp0[None], kp1[None], K[None], K[None], name, protocol=protocol)
            assert out.valid.item()
            inliers[f, protocol] = out.inliers[0]
    clean, near = kind == 0, kind == 1
    # 1 px at both focal lengths: (almost) the same set, the clean correspondences without the 1.5 px near misses.
    assert (inliers[500.0, "strong"] != inliers[2000.0, "strong"]).sum() <= 1
    for f in (500.0, 2000.0):
        assert inliers[f, "strong"][clean].float().mean() > 0.95
        assert inliers[f, "strong"][near].float().mean() < 0.2
    # The paper's fixed normalized 1e-3 is 0.5 px at f = 500 and 2 px at f = 2000: the near misses flip.
    assert inliers[2000.0, "paper"][near].float().mean() > 0.75
    assert inliers[500.0, "paper"][near].float().mean() < 0.2


def test_normalized_entry_point_with_focal_equals_the_pixel_one(method):
    kp0, kp1, K, R, t, _ = make_pixel_pair(1200.0, seed=3)
    Kb = K[None]
    by_pixels = relative_pose_from_pixels(kp0[None], kp1[None], Kb, Kb, method)
    x0, x1 = normalize_keypoints(kp0[None], Kb), normalize_keypoints(kp1[None], Kb)
    by_normalized = relative_pose(x0, x1, method, focal=mean_focal(Kb, Kb))
    if method == "poselib":  # pixels and PINHOLE cameras against identity cameras: the same problem up to rounding
        assert rotation_error(by_pixels.R, by_normalized.R).item() < 1e-3
        assert (by_pixels.inliers != by_normalized.inliers).sum() <= 2
    else:
        for a, b in zip(by_pixels, by_normalized):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_the_named_protocols_are_their_settings():
    x0, x1, *_ = batch(make_pair(200, 0.5, seed=2), make_pair(200, 0.6, seed=3))
    named = relative_pose(x0, x1, "ransac", protocol="paper")
    explicit = relative_pose(x0, x1, "ransac", protocol=RobustSettings(1e-3, "normalized", 0.999, 1000))
    for a, b in zip(named, explicit):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert protocol_settings("ransac", "paper") == PAPER_PROTOCOL == PROTOCOLS["paper"]["opencv"]
    assert (PAPER_PROTOCOL.threshold, PAPER_PROTOCOL.unit, PAPER_PROTOCOL.confidence,
            PAPER_PROTOCOL.max_iters) == (1e-3, "normalized", 0.999, 1000)
    assert protocol_settings("kornia", "paper").max_iters is None  # Kornia's own 10 batches of hypotheses
    assert protocol_settings("usac") == PROTOCOLS["strong"]["opencv"]
    strong = protocol_settings("magsac")
    assert (strong.threshold, strong.unit, strong.confidence, strong.max_iters) == (1.0, "px", 0.99999, 10_000)
    assert {s.threshold for s in PROTOCOLS["strong"].values()} == {DEFAULT_THRESHOLD_PX} == {1.0}


def test_poselib_conventions_match_opencv():
    pytest.importorskip("poselib")
    kp0, kp1, K, R, t, _ = make_pixel_pair(900.0, seed=4, noise_px=0.0, share_near=0.0, share_gross=0.0)
    outs = [relative_pose_from_pixels(kp0[None], kp1[None], K[None], K[None], m) for m in ("poselib", "usac")]
    for out in outs:
        torch.testing.assert_close(out.R[0], R, atol=1e-6, rtol=0)
        assert (out.t[0, :, 0] @ t).item() > 1 - 1e-9
    torch.testing.assert_close(outs[0].R, outs[1].R, atol=1e-6, rtol=0)
    E_gt = essential_from_pose(R[None], t[None])
    torch.testing.assert_close(outs[0].E, E_gt, atol=1e-6, rtol=0)


def _raise_once(monkeypatch, owner, name, error):
    """Patch ``owner.name`` to raise ``error`` on its first call (on every call once ``patched.always`` is set);
    ``calls`` collects the positional arguments of every call."""
    original = getattr(owner, name)
    calls = []

    def patched(*args, **kwargs):
        calls.append(args)
        if len(calls) == 1 or patched.always:
            raise error
        return original(*args, **kwargs)

    patched.always = False
    monkeypatch.setattr(owner, name, patched)
    return patched, calls


def _patch_estimator(monkeypatch, method):
    """The entry point of ``method``'s estimator, patched to raise once; its error type is what the method raises."""
    if method == "poselib":
        import poselib

        return _raise_once(monkeypatch, poselib, "estimate_relative_pose", RuntimeError("degenerate"))
    if method == "kornia":
        from kornia.geometry.ransac import RANSAC

        return _raise_once(monkeypatch, RANSAC, "forward", ValueError("degenerate"))
    return _raise_once(monkeypatch, cv2, "findEssentialMat", cv2.error("solvePoly"))


def test_an_estimator_error_is_retried_with_the_next_seed(monkeypatch, method):
    kp0, kp1, K, R, t, _ = make_pixel_pair(800.0, seed=5)
    reference = relative_pose_from_pixels(kp0[None], kp1[None], K[None], K[None], method, seed=8)
    patched, calls = _patch_estimator(monkeypatch, method)
    seeds = []
    set_seed = cv2.setRNGSeed
    monkeypatch.setattr(cv2, "setRNGSeed", lambda s: (seeds.append(s), set_seed(s)))
    out = relative_pose_from_pixels(kp0[None], kp1[None], K[None], K[None], method, seed=7)
    assert out.valid.item() and out.attempts.item() == 2 and len(calls) == 2
    assert rotation_error(out.R, R[None]).item() < 0.5
    if method == "poselib":
        assert [args[4]["seed"] for args in calls] == [7, 8]  # ransac_opt of each call
        torch.testing.assert_close(out.R, reference.R, rtol=0, atol=0)
    elif method != "kornia":
        assert seeds == [7, 8]
        # The second attempt is the run with seed 8.
        torch.testing.assert_close(out.R, reference.R, rtol=0, atol=0)


def test_an_estimator_that_always_fails_gives_a_counted_failed_pair(monkeypatch, method):
    good = make_pixel_pair(800.0, seed=6)
    patched, calls = _patch_estimator(monkeypatch, method)
    patched.always = True
    kp0, kp1, K = (torch.stack([good[i], good[i]]) for i in range(3))
    out = relative_pose_from_pixels(kp0, kp1, K, K, method, retries=2)
    assert out.valid.tolist() == [False, False] and out.attempts.tolist() == [3, 3] and len(calls) == 6
    assert torch.isnan(out.R).all() and torch.isnan(out.t).all() and torch.isnan(out.E).all()
    assert not out.inliers.any()
    assert int((~out.valid).sum()) == 2  # what a caller reports as the failed pairs of the method


def test_the_paper_protocol_retries_too(monkeypatch):
    x0, x1, R, t, _ = batch(make_pair(200, 0.5, seed=2))
    _, calls = _raise_once(monkeypatch, cv2, "findEssentialMat", cv2.error("solvePoly"))
    out = paper(x0, x1, "usac")
    assert out.valid.all() and len(calls) == 2 and rotation_error(out.R, R).item() < 1.0
    _, calls = _raise_once(monkeypatch, cv2, "findEssentialMat", cv2.error("solvePoly"))
    assert not paper(x0, x1, "usac", retries=0).valid.any() and len(calls) == 1


def test_unknown_method_and_protocol_list_the_known_ones():
    x0, x1, *_ = batch(make_pair(20, 0.0))
    with pytest.raises(ValueError, match="nope.*" + ", ".join(POSE_METHODS)):
        relative_pose(x0, x1, "nope", focal=500.0)
    with pytest.raises(ValueError, match="unknown protocol 'fast'.*strong, paper"):
        relative_pose(x0, x1, "usac", focal=500.0, protocol="fast")
    assert list(POSE_METHODS) == ALL_METHODS


def test_a_pixel_threshold_needs_the_focal_length():
    x0, x1, *_ = batch(make_pair(50, 0.0))
    with pytest.raises(Exception, match="focal"):
        relative_pose(x0, x1, "usac")
    with pytest.raises(Exception, match="focal must be positive"):
        relative_pose(x0, x1, "usac", focal=0.0)
    # A normalized threshold needs none.
    assert relative_pose(x0, x1, "usac", protocol="paper").valid.all()


def test_missing_poselib_names_the_package(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "poselib", None)
    x0, x1, *_ = batch(make_pair(50, 0.0))
    with pytest.raises(ImportError, match="`poselib` package"):
        relative_pose(x0, x1, "poselib", focal=500.0)


def test_too_few_points_fail_for_every_method_without_attempts(method):
    x0, x1, *_ = batch(make_pair(50, 0.0, seed=5), make_pair(50, 0.0, seed=6))
    mask = torch.ones(2, 50, dtype=torch.bool)
    mask[1, 4:] = False
    out = relative_pose(x0, x1, method, mask, focal=1000.0, retries=DEFAULT_RETRIES)
    assert out.valid.tolist() == [True, False] and out.attempts.tolist() == [1, 0]
    assert not (out.inliers & ~mask).any() and torch.isnan(out.R[1]).all()


def _stepped_pairs(seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Three pairs of 300 pixel matches (1 px noise, 20 % outliers) of a camera that stepped sideways, and K."""
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], dtype=torch.float64).expand(3, 3, 3)
    X = torch.rand(3, 300, 3, generator=g, dtype=torch.float64) * 4 + torch.tensor([-2.0, -2.0, 4.0],
                                                                                  dtype=torch.float64)
    project = lambda P: (P @ K[0].T)[..., :2] / P[..., 2:]  # noqa: E731
    kp1 = project(X + torch.tensor([0.5, 0.1, 0.0], dtype=torch.float64))
    kp1 = kp1 + torch.randn(3, 300, 2, generator=g, dtype=torch.float64)
    kp1[:, :60] = torch.rand(3, 60, 2, generator=g, dtype=torch.float64) * 600
    return project(X), kp1, K


def test_poselib_pairs_in_processes_give_the_results_of_one() -> None:
    from kornia_fn.ransac import relative_pose_from_pixels

    kp0, kp1, K = _stepped_pairs(1)
    mask = torch.ones(3, 300, dtype=torch.bool)
    mask[2, 4:] = False  # too few for the five-point solver: failed, not sent to a worker
    one = relative_pose_from_pixels(kp0, kp1, K, K, "poselib", mask, max_iters=500)
    two = relative_pose_from_pixels(kp0, kp1, K, K, "poselib", mask, max_iters=500, workers=2)
    assert one.valid.tolist() == two.valid.tolist() == [True, True, False]
    assert torch.equal(one.inliers, two.inliers) and torch.equal(one.attempts, two.attempts)
    assert torch.equal(one.R.nan_to_num(), two.R.nan_to_num()) and torch.equal(one.t.nan_to_num(), two.t.nan_to_num())
    with pytest.raises(Exception, match="workers > 1 runs PoseLib's pairs in processes; method 'usac'"):
        relative_pose_from_pixels(kp0, kp1, K, K, "usac", workers=2)
    with pytest.raises(Exception, match="workers must be an integer >= 1, got 0"):
        relative_pose_from_pixels(kp0, kp1, K, K, "poselib", workers=0)


def test_a_kept_pool_serves_every_call_of_its_block_and_ends_with_it() -> None:
    from kornia_fn.ransac import external, poselib_processes, relative_pose_from_pixels

    kp0, kp1, K = _stepped_pairs(2)
    one = relative_pose_from_pixels(kp0, kp1, K, K, "poselib", max_iters=500)
    assert one.valid.all()
    with poselib_processes(2):
        assert external._KEPT_POOLS[-1].pool is None  # started at the first call that needs it
        first = relative_pose_from_pixels(kp0, kp1, K, K, "poselib", max_iters=500, workers=2)
        pool = external._KEPT_POOLS[-1].pool
        second = relative_pose_from_pixels(kp0, kp1, K, K, "poselib", max_iters=500, workers=2)
        assert external._KEPT_POOLS[-1].pool is pool and pool is not None
        processes = list(pool._processes.values())
        assert processes and all(process.is_alive() for process in processes)
    assert not external._KEPT_POOLS and not any(process.is_alive() for process in processes)
    for out in (first, second):
        assert torch.equal(out.inliers, one.inliers) and torch.equal(out.R, one.R) and torch.equal(out.t, one.t)
    with pytest.raises(Exception, match="workers must be an integer >= 1, got 0"):
        with poselib_processes(0):
            pass
