import pytest
import torch
from conftest import make_two_view

from kornia_fn.geometry import (
    essential_from_pose,
    normalize_keypoints,
    pose_from_essential,
    symmetric_epipolar_distance,
    weighted_eight_point,
)


def _same_up_to_sign(A, B):
    return torch.minimum((A - B).flatten(1).abs().amax(1), (A + B).flatten(1).abs().amax(1))


def test_exact_geometry_float64():
    g = make_two_view(batch=3, n=50)
    E_true = essential_from_pose(g["R"], g["t"])
    E = weighted_eight_point(g["x0"], g["x1"], torch.ones(3, 50, dtype=torch.float64))
    assert _same_up_to_sign(E, E_true).max() < 1e-6
    R, t, count = pose_from_essential(E, g["x0"], g["x1"])
    assert (R - g["R"]).abs().max() < 1e-6
    assert (t - g["t"]).abs().max() < 1e-6
    assert (count == 50).all()
    assert symmetric_epipolar_distance(g["x0"], g["x1"], E_true).max() < 1e-20


def test_normalize_keypoints_inverts_intrinsics():
    g = make_two_view(batch=2, n=10)
    assert torch.allclose(normalize_keypoints(g["kp0"], g["K"]), g["x0"])


def test_weights_select_inliers():
    g = make_two_view(batch=2, n=80, outliers=0.5)
    w = g["inlier"].double()
    E = weighted_eight_point(g["x0"], g["x1"], w)
    assert _same_up_to_sign(E, essential_from_pose(g["R"], g["t"])).max() < 1e-3


def test_masked_entries_have_no_effect():
    g = make_two_view(batch=1, n=40)
    w = torch.rand(1, 40, dtype=torch.float64)
    E = weighted_eight_point(g["x0"], g["x1"], w)
    pad = lambda x, v: torch.cat([x, torch.full((1, 10) + x.shape[2:], v, dtype=x.dtype)], 1)
    mask = torch.cat([torch.ones(1, 40, dtype=torch.bool), torch.zeros(1, 10, dtype=torch.bool)], 1)
    E_pad = weighted_eight_point(pad(g["x0"], 1e6), pad(g["x1"], -3.0), pad(w, 5.0), mask)
    assert torch.allclose(E, E_pad, atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("positive", [0, 1, 5, 7, 8, 64])
def test_eight_point_finite_values_and_gradients(dtype, positive):
    g = make_two_view(batch=2, n=64, dtype=dtype, outliers=0.3)
    x0, x1 = g["x0"].clone().requires_grad_(), g["x1"].clone().requires_grad_()
    w = torch.zeros(2, 64, dtype=dtype)
    w[:, :positive] = torch.rand(2, positive, dtype=dtype)
    w.requires_grad_()
    E = weighted_eight_point(x0, x1, w)
    loss = symmetric_epipolar_distance(x0, x1, E).clamp(max=0.1).mean() + E.square().sum() * 0 + E[:, 0, 1].sum()
    loss.backward()
    assert E.dtype == dtype and torch.isfinite(E).all()
    for grad in (x0.grad, x1.grad, w.grad):
        assert torch.isfinite(grad).all()


def test_eight_point_gradcheck():
    g = make_two_view(batch=1, n=12, outliers=0.2, seed=3)
    w = torch.rand(1, 12, dtype=torch.float64) + 0.1

    def f(x0, x1, w):
        E = weighted_eight_point(x0, x1, w)
        return E * E[:, :1, :1].sign()  # fix the sign gauge

    assert torch.autograd.gradcheck(f, (g["x0"].requires_grad_(), g["x1"].requires_grad_(), w.requires_grad_()))


def _turned(x0: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    rays = torch.cat([x0, torch.ones_like(x0[..., :1])], dim=-1) @ R.transpose(-1, -2)
    return rays[..., :2] / rays[..., 2:]


def test_rotation_explains_a_turning_camera_not_one_that_moves() -> None:
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    from kornia_fn.geometry import rotation_explains

    g = torch.Generator().manual_seed(3)
    X = torch.rand(1, 200, 3, generator=g, dtype=torch.float64) * torch.tensor([4.0, 3.0, 4.0], dtype=torch.float64) \
        + torch.tensor([-2.0, -1.5, 4.0], dtype=torch.float64)
    R = axis_angle_to_rotation_matrix(torch.tensor([[0.05, 0.3, -0.02]], dtype=torch.float64))
    x0 = X[..., :2] / X[..., 2:]
    noise = 0.3 / 500 * torch.randn(1, 200, 2, generator=g, dtype=torch.float64)  # 0.3 px at f = 500
    turned = _turned(x0, R) + noise
    moved = X @ R.transpose(1, 2) + torch.tensor([0.3, 0.0, 0.05], dtype=torch.float64)
    moved = moved[..., :2] / moved[..., 2:] + noise
    x0s, x1s = torch.cat([x0, x0, x0]), torch.cat([turned, x0 + noise, moved])
    support = torch.ones(3, 200, dtype=torch.bool)
    assert rotation_explains(x0s, x1s, support, 1.0 / 500).tolist() == [True, True, False]
    # a quarter of the support wrong (an epipolar fit's chance inliers): the trimmed refits still find the rotation
    wrong = x1s.clone()
    wrong[:, :50] = torch.rand(3, 50, 2, generator=g, dtype=torch.float64) - 0.5
    assert rotation_explains(x0s, wrong, support, 1.0 / 500).tolist() == [True, True, False]
    few = torch.zeros(3, 200, dtype=torch.bool)
    few[:, :2] = True
    assert not rotation_explains(x0s, x1s, few, 1.0 / 500).any()  # two matches decide nothing
    # per pair: the noise (0.3 px) is above a threshold of 0.01 px; 0.5 (normalized, 250 px) explains all three
    assert rotation_explains(x0s, x1s, support, torch.tensor([0.01 / 500, 0.01 / 500, 0.5])).tolist() == [False, False, True]


def test_geometry_helpers_name_a_wrong_intrinsics_shape_a_zero_focal_and_a_mask_that_is_not_bool() -> None:
    from kornia_fn.errors import InputError, InputTypeError
    from kornia_fn.geometry import eight_point_is_degenerate, normalize_keypoints, pose_from_essential

    kp = torch.rand(2, 10, 2)
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    with pytest.raises(InputError, match=r"K must have shape \(B, 3, 3\) with B = 2 .*got \(3, 3\)"):
        normalize_keypoints(kp, K)
    with pytest.raises(InputError, match="zero focal length"):
        normalize_keypoints(kp, torch.zeros(2, 3, 3))
    assert normalize_keypoints(kp, K.expand(2, 3, 3)).shape == (2, 10, 2)
    with pytest.raises(InputTypeError, match="eight_point_is_degenerate: support must be a bool mask"):
        eight_point_is_degenerate(kp, kp, torch.ones(2, 10))
    with pytest.raises(InputTypeError, match="pose_from_essential: mask must be a bool mask"):
        pose_from_essential(torch.eye(3).expand(2, 3, 3), kp, kp, torch.ones(2, 10))


def test_essential_from_pose_promotes_mixed_dtypes() -> None:
    from kornia_fn.geometry import essential_from_pose

    R, t = torch.eye(3, dtype=torch.float64)[None], torch.tensor([[1.0, 0.0, 0.0]])
    E = essential_from_pose(R, t)
    assert E.dtype == torch.float64
    torch.testing.assert_close(E, essential_from_pose(R, t.double()))


def test_a_zero_or_rank_one_essential_matrix_has_no_pose() -> None:
    from kornia_fn.geometry import essential_from_pose, pose_from_essential

    x0 = torch.rand(3, 50, 2)
    good = essential_from_pose(torch.eye(3)[None], torch.tensor([[1.0, 0.0, 0.0]]))[0]
    rank_one = torch.zeros(3, 3)
    rank_one[0, 0] = 1.0
    R, t, count = pose_from_essential(torch.stack([torch.zeros(3, 3), rank_one, good]), x0, x0 + 0.1)
    assert torch.isnan(R[:2]).all() and torch.isnan(t[:2]).all() and count[:2].tolist() == [0, 0]
    assert torch.isfinite(R[2]).all() and torch.isfinite(t[2]).all() and count[2] > 0
