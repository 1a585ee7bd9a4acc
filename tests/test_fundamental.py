"""Fundamental-matrix mode: known synthetic geometry, equivariance to image scaling, errors, gradients, metric."""

from __future__ import annotations

import math

import pytest
import torch

from kornia_fn import FNFilter
from kornia_fn.errors import InputError
from kornia_fn.intrinsics import extent_intrinsics, image_size_intrinsics, intrinsics_matrix
from kornia_fn.ransac import FundamentalRansacConfig, guided_ransac_fundamental
from kornia_fn.geometry import essential_from_pose
from kornia_fn.metrics import epipolar_line_distance, fundamental_error

TINY = dict(channels=16, clusters=4, level2_blocks=1, depth=2)
SIZE = (640.0, 480.0)


def scene(n: int = 120, seed: int = 0):
    """Noiseless matches of a known two-view geometry, in pixels, and the true F (unit norm)."""
    g = torch.Generator().manual_seed(seed)
    K0 = torch.tensor([[800.0, 0, 330], [0, 780, 250], [0, 0, 1]], dtype=torch.float64)
    K1 = torch.tensor([[700.0, 0, 310], [0, 700, 235], [0, 0, 1]], dtype=torch.float64)
    a = 0.2
    R = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    t = torch.tensor([1.0, 0.1, 0.2], dtype=torch.float64)
    X = torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor([4, 3, 4.0]) + torch.tensor([-2, -1.5, 5.0])
    Y = X @ R.T + t
    u0, u1 = ((P / P[:, 2:]) @ K.T for P, K in ((X, K0), (Y, K1)))
    E = essential_from_pose(R[None], t[None])[0]
    F = torch.linalg.inv(K1).T @ E @ torch.linalg.inv(K0)
    return u0[:, :2], u1[:, :2], F / F.norm()


def same_up_to_scale(F: torch.Tensor, G: torch.Tensor) -> float:
    F, G = F / F.norm(), G / G.norm()
    return float(torch.minimum((F - G).norm(), (F + G).norm()))


@pytest.fixture(scope="module")
def shipped():
    return FNFilter(pretrained="any")


@pytest.mark.parametrize("sizes", [{"image_size0": SIZE, "image_size1": SIZE}, {"hw0": SIZE[::-1], "hw1": SIZE[::-1]}, {}])
def test_recovers_known_fundamental_matrix(shipped, sizes):
    u0, u1, F_gt = scene()
    out = shipped({"keypoints0": u0, "keypoints1": u1, **sizes})
    assert out["mode"] == "fundamental" and bool(out["valid"])
    assert not {"E", "R", "t"} & set(out)
    assert same_up_to_scale(out["F"], F_gt) < 1e-6
    assert int(out["inliers"].sum()) >= 8


def test_guided_ransac_fundamental_rejects_outliers():
    u0, u1, F_gt = scene(150)
    g = torch.Generator().manual_seed(1)
    outliers = torch.rand(100, 2, generator=g, dtype=torch.float64) * torch.tensor(SIZE, dtype=torch.float64)
    kp0, kp1 = torch.cat([u0, outliers]), torch.cat([u1, outliers.flip(0)])
    fit = guided_ransac_fundamental(kp0[None], kp1[None], torch.ones(1, 250, dtype=torch.float64))
    assert bool(fit.valid[0]) and same_up_to_scale(fit.F[0], F_gt) < 1e-6
    assert fit.inliers[0, :150].all() and fit.inliers[0, 150:].float().mean() < 0.05


def test_equivariant_to_image_scaling():
    """Resizing both images by s (pixel centres aligned) changes nothing but the pixel frame of F."""
    torch.manual_seed(0)
    fn = FNFilter(robust=None, **TINY).eval().double()
    u0, u1, _ = scene(64)
    u1 = u1 + torch.randn_like(u1) * 2  # some noise, so that the network's F is not exact
    s = 2.5
    A = torch.tensor([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1]], dtype=torch.float64)
    scaled = lambda u: (u + 0.5) * s - 0.5  # noqa: E731
    for sizes in ({"image_size0": SIZE, "image_size1": SIZE}, {}):
        big = {k: tuple(v * s for v in value) for k, value in sizes.items()}
        with torch.no_grad():
            out = fn({"keypoints0": u0, "keypoints1": u1, **sizes})
            out_big = fn({"keypoints0": scaled(u0), "keypoints1": scaled(u1), **big})
        torch.testing.assert_close(out_big["weights"], out["weights"])
        A_inv = torch.linalg.inv(A)
        assert same_up_to_scale(out_big["F"], A_inv.T @ out["F"] @ A_inv) < 1e-8


def test_mode_selection_and_errors(shipped):
    u0, u1, _ = scene(40)
    K = torch.eye(3, dtype=torch.float64) * 700
    K[2, 2] = 1
    data = {"keypoints0": u0, "keypoints1": u1}
    assert shipped({**data, "K0": K, "K1": K})["mode"] == "essential"
    with pytest.raises(KeyError, match=r"FNFilter\(mode='essential'\): the input dict has no \['K0', 'K1'\]"):
        FNFilter(mode="essential", **TINY)(data)
    with pytest.raises(KeyError, match=r"has no \['K1'\]"):  # one camera only: neither mode
        shipped({**data, "K0": K})
    fmode = FNFilter(pretrained="any", mode="fundamental")
    out = fmode({**data, "K0": K, "K1": K})
    assert out["mode"] == "fundamental" and "E" not in out
    with pytest.raises(InputError, match="unknown mode='pose'"):
        FNFilter(mode="pose")
    with pytest.raises(InputError, match="image_size0/1 .* or as hw0/hw1 .* not both"):
        shipped({**data, "image_size0": SIZE, "image_size1": SIZE, "hw0": SIZE})
    with pytest.raises(KeyError, match="has image_size0 but no image_size1"):
        shipped({**data, "image_size0": SIZE})
    with pytest.raises(InputError, match="image_size1 must be positive"):
        shipped({**data, "image_size0": SIZE, "image_size1": (0, 480)})
    with pytest.raises(InputError, match=r"shape \(2,\) or \(B, 2\)"):
        shipped({**data, "image_size0": SIZE, "image_size1": (640, 480, 3)})


def test_flat_layout_matches_batched(shipped):
    pairs = [scene(60, seed) for seed in (0, 1)]
    kp0 = torch.stack([p[0] for p in pairs])
    kp1 = torch.stack([p[1] for p in pairs])
    sizes = torch.tensor([SIZE, (800.0, 600.0)], dtype=torch.float64)
    batched = shipped({"keypoints0": kp0, "keypoints1": kp1, "image_size0": sizes, "image_size1": sizes})
    flat = shipped({"keypoints0": kp0.reshape(-1, 2), "keypoints1": kp1.reshape(-1, 2),
                    "batch_indexes": torch.arange(120) // 60, "image_size0": sizes, "image_size1": sizes})
    torch.testing.assert_close(flat["F"], batched["F"])
    torch.testing.assert_close(flat["weights"], batched["weights"].reshape(-1))
    for (_, _, F_gt), F in zip(pairs, flat["F"]):
        assert same_up_to_scale(F, F_gt) < 1e-6


F_MODE_KEYS = {"logits", "weights", "F", "inliers", "network_inliers", "valid", "mode", "robust"}


@pytest.mark.parametrize("robust", [None, "guided"])
def test_fundamental_outputs_are_the_documented_keys_and_a_short_pair_is_nan(robust):
    torch.manual_seed(0)
    fn = FNFilter(robust=robust, **TINY).eval().double()
    u0, u1, _ = scene(60)
    kp0, kp1 = torch.stack([u0, u0]), torch.stack([u1, u1])
    mask_short = {"keypoints0": torch.cat([u0, u0[:5]]), "keypoints1": torch.cat([u1, u1[:5]]),
                  "batch_indexes": torch.tensor([0] * 60 + [1] * 5), "image_size0": SIZE, "image_size1": SIZE}
    with torch.no_grad():
        batched = fn({"keypoints0": kp0, "keypoints1": kp1, "image_size0": SIZE, "image_size1": SIZE})
        flat = fn(mask_short)
    for out in (batched, flat):
        verdict = {"verified", "verification_score"} if robust else set()  # the verdict needs a robust fit
        assert set(out) == F_MODE_KEYS | verdict and out["F"].shape == (2, 3, 3) and out["mode"] == "fundamental"
    assert batched["valid"].tolist() == [True, True] and torch.isfinite(batched["F"]).all()
    torch.testing.assert_close(batched["F"][0], batched["F"][1])
    # Pair 1 of the flat input has 5 matches: not run, F NaN, weights 0; pair 0 is the batched pair's result.
    assert flat["valid"].tolist() == [True, False] and torch.isnan(flat["F"][1]).all()
    assert not flat["weights"][60:].any() and not flat["inliers"][60:].any()
    torch.testing.assert_close(flat["F"][0], batched["F"][0])
    torch.testing.assert_close(flat["weights"][:60], batched["weights"][0])


@pytest.mark.parametrize("sizes", [{"image_size0": SIZE, "image_size1": SIZE},
                                   {"hw0": torch.tensor(SIZE[::-1]), "hw1": torch.tensor(SIZE[::-1])},
                                   {"image_size0": torch.tensor(SIZE), "image_size1": torch.ones(0, 2)}])
def test_zero_pairs_with_one_image_size_give_empty_outputs(sizes):
    """B = 0 (e.g. a dump with no pair left): a (2,) size is every pair's, so zero pairs give empty outputs, as
    with (3, 3) intrinsics; a (0, 2) size too."""
    fn = FNFilter(**TINY).eval()
    none = torch.zeros(0, 50, 2)
    out = fn({"keypoints0": none, "keypoints1": none, **sizes})
    assert set(out) == F_MODE_KEYS
    assert out["F"].shape == (0, 3, 3) and out["weights"].shape == (0, 50) and out["inliers"].shape == (0, 50)
    assert out["valid"].shape == (0,) and out["inliers"].dtype == torch.bool
    K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    calibrated = fn({"keypoints0": none, "keypoints1": none, "K0": K, "K1": K})
    assert calibrated["F"].shape == out["F"].shape and calibrated["weights"].shape == out["weights"].shape


def test_a_matcher_dict_without_matches_and_one_image_size_is_one_invalid_pair():
    """A LoFTR dict with zero matches: one pair (like (3, 3) intrinsics), not run; (0, 2) sizes state zero pairs."""
    fn = FNFilter(**TINY).eval()
    none = {"keypoints0": torch.zeros(0, 2), "keypoints1": torch.zeros(0, 2),
            "batch_indexes": torch.zeros(0, dtype=torch.long)}
    out = fn({**none, "image_size0": torch.tensor(SIZE), "image_size1": torch.tensor(SIZE)})
    assert set(out) == F_MODE_KEYS and out["weights"].shape == (0,) and out["valid"].tolist() == [False]
    assert out["F"].shape == (1, 3, 3) and torch.isnan(out["F"]).all()
    out = fn({**none, "image_size0": torch.ones(0, 2), "image_size1": torch.ones(0, 2)})
    assert out["F"].shape == (0, 3, 3) and out["valid"].shape == (0,) and out["weights"].shape == (0,)


def test_gradients_flow_through_fundamental_eight_point():
    torch.manual_seed(0)
    fn = FNFilter(robust=None, mode="fundamental", **TINY).double()
    u0, u1, F_gt = scene(48)
    kp0 = (u0 + torch.randn_like(u0)).requires_grad_()
    out = fn({"keypoints0": kp0, "keypoints1": u1, "image_size0": SIZE, "image_size1": SIZE})
    loss = epipolar_line_distance(kp0[None], u1[None], out["F"][None]).mean()
    loss.backward()
    assert torch.isfinite(kp0.grad).all() and kp0.grad.abs().sum() > 0
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in fn.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in fn.parameters())


def test_pseudo_intrinsics():
    K = image_size_intrinsics(torch.tensor([[640.0, 480.0], [480.0, 640.0]]))
    assert K[:, 0, 0].tolist() == [768.0, 768.0] and K[1, :2, 2].tolist() == [239.5, 319.5]
    kp = torch.tensor([[[10.0, 20.0], [110.0, 70.0], [1e9, 1e9]]])
    K = extent_intrinsics(kp, torch.tensor([[True, True, False]]))
    assert K[0, :2, 2].tolist() == [60.0, 45.0] and K[0, 0, 0].item() == pytest.approx(120.0)


def test_intrinsics_matrix_places_focal_and_principal_point():
    fx, fy = torch.tensor([500.0, 700.0], dtype=torch.float64), torch.tensor([510.0, 710.0], dtype=torch.float64)
    K = intrinsics_matrix(fx, fy, torch.tensor([320.0, 330.0], dtype=torch.float64), torch.tensor(240.0))
    expected = torch.tensor([[[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]],
                             [[700.0, 0.0, 330.0], [0.0, 710.0, 240.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    assert K.dtype == torch.float64 and torch.equal(K, expected)


def test_fundamental_config_runs_the_estimator_with_its_settings():
    u0, u1, _ = scene(150)
    g = torch.Generator().manual_seed(2)
    outliers = torch.rand(100, 2, generator=g, dtype=torch.float64) * torch.tensor(SIZE, dtype=torch.float64)
    kp0, kp1 = torch.cat([u0, outliers])[None], torch.cat([u1, outliers.flip(0)])[None]
    weights = torch.ones(1, 250, dtype=torch.float64)
    config = FundamentalRansacConfig(threshold_px=3.0, num_hypotheses=64)
    by_call = config(kp0, kp1, weights)
    assert torch.equal(by_call.F, guided_ransac_fundamental(kp0, kp1, weights, config=config).F)
    assert by_call.num_inliers[0] >= guided_ransac_fundamental(kp0, kp1, weights).num_inliers[0]  # 3 px against 1 px
    with pytest.raises(InputError, match="config must be a FundamentalRansacConfig"):
        guided_ransac_fundamental(kp0, kp1, weights, config={"num_hypotheses": 64})


def test_fundamental_error_metric():
    u0, u1, F_gt = scene(80)
    noisy0 = u0 + torch.randn_like(u0)
    assert fundamental_error(F_gt[None], F_gt[None], noisy0[None], u1[None]).item() < 1e-6
    # Matches of a horizontal motion (rows match, v1 = v0), measured under an F that wants v1 = v0 + 3: 3 px.
    rows = torch.tensor([[0.0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=torch.float64)
    shifted = torch.tensor([[0.0, 0, 0], [0, 0, 1], [0, -1, -3]], dtype=torch.float64)
    kp0 = torch.rand(1, 30, 2, dtype=torch.float64) * 100
    kp1 = kp0 + torch.tensor([5.0, 0.7], dtype=torch.float64)  # off the true geometry by 0.7 px: corrected first
    assert fundamental_error(shifted[None], rows[None], kp0, kp1).item() == pytest.approx(3.0)
    assert fundamental_error(rows[None], rows[None], kp0, kp1).item() == pytest.approx(0.0, abs=1e-9)
    nan = torch.full((1, 3, 3), float("nan"), dtype=torch.float64)
    assert fundamental_error(nan, F_gt[None], u0[None], u1[None]).item() == float("inf")
    assert fundamental_error(F_gt[None], F_gt[None], u0[None], u1[None],
                             torch.zeros(1, 80, dtype=torch.bool)).item() == float("inf")
