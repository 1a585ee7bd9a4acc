"""Reduced precision: 16-bit inputs run in their dtype, autocast keeps the inliers of float32."""

import functools

import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn import FNFilter, FNNet

def _xs(batch, n, seed, outliers=0.6):
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, outliers=outliers, seed=seed)
    return torch.cat([g["x0"], g["x1"]], -1), g


@functools.lru_cache(maxsize=1)
def _trained_small_net():
    """A tiny FN-Net trained for 40 steps on exact pairs with 60 % outliers: its logits are decisive, unlike random ones."""
    torch.manual_seed(0)
    net = FNNet(**TINY)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
    for step in range(40):
        xs, g = _xs(4, 200, seed=100 + step)
        logits = net(xs)["logits"]
        loss = sum(torch.nn.functional.binary_cross_entropy_with_logits(l, g["inlier"].float()) for l in logits)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return net.eval()


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_autocast_keeps_99_percent_of_the_inliers_of_a_small_trained_net(dtype):
    fn = FNFilter(model=_trained_small_net()).eval()
    g = make_two_view(batch=8, n=500, dtype=torch.float32, outliers=0.6, seed=1)
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    with torch.inference_mode():
        reference = fn(data)
        with torch.autocast("cpu", dtype=dtype):
            low = fn(data)
    assert (reference["inliers"] == g["inlier"]).float().mean() > 0.9  # the net learned something
    assert (low["inliers"] == reference["inliers"]).float().mean() >= 0.99
    for key in ("E", "F", "R", "t"):  # the geometry runs outside autocast, in the keypoints' dtype
        assert low[key].dtype == torch.float32 and torch.isfinite(low[key]).all()
    assert torch.allclose(low["R"], reference["R"], atol=1e-2)


def test_autocast_bfloat16_keeps_99_percent_of_the_shipped_weights_inliers(tmp_path):
    """Measured on 50 pairs in docs/performance.md (benchmarks/precision.py); here 3 pairs of the synthetic test split
    (seed 2000), read back from the file as a user's pairs would be."""
    from kornia.geometry.conversions import denormalize_points_with_intrinsics

    from kornia_fn.data.oanet import OANetPairs, filter_side_info
    from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split

    fn = FNFilter(pretrained="sift", robust="guided").eval()  # the torch step: what autocast reaches
    pairs = OANetPairs(generate_synthetic_split(tmp_path / "test.hdf5", 3, SyntheticConfig(), seed=2000,
                                                progress=False))
    names = filter_side_info(pairs.side_info)
    same = total = inliers = 0
    for pair in pairs:
        data = {"keypoints0": denormalize_points_with_intrinsics(pair["xs"][:, :2], pair["K0"]),
                "keypoints1": denormalize_points_with_intrinsics(pair["xs"][:, 2:], pair["K1"]),
                "K0": pair["K0"], "K1": pair["K1"]}
        data.update({name: pair["side"][:, i] for i, name in enumerate(names) if name in fn.side_info})
        with torch.inference_mode():
            reference = fn(data)["inliers"]
            with torch.autocast("cpu", dtype=torch.bfloat16):
                low = fn(data)["inliers"]
        same, total = same + int((low == reference).sum()), total + reference.numel()
        inliers += int(reference.sum())
    assert total == 3 * 2000 and inliers > 0
    assert same / total >= 0.99


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_16_bit_input_runs_in_its_dtype(dtype):
    torch.manual_seed(0)
    net = FNNet(side_channels=1, **TINY).eval()
    xs, _ = _xs(2, 300, seed=0)
    side = torch.rand(2, 300, 1)
    with torch.no_grad():
        reference = net(xs, side)["logits"][-1]
        out = net(xs.to(dtype), side.to(dtype))
    assert out["logits"][-1].dtype == dtype and out["weights"][-1].dtype == dtype
    assert out["E"][-1].dtype == torch.float32 and torch.isfinite(out["E"][-1]).all()
    assert torch.isfinite(out["logits"][-1]).all()
    assert (out["logits"][-1].float() - reference).abs().median() < 0.05


def test_16_bit_training_forward_with_padding_is_finite():
    """Masked statistics in float32: float16 sums over 2000 correspondences of size ~100 would overflow."""
    torch.manual_seed(0)
    net = FNNet(**TINY).train()
    xs, _ = _xs(2, 2000, seed=3)
    mask = torch.ones(2, 2000, dtype=torch.bool)
    mask[1, 1200:] = False
    state = {k: v.clone() for k, v in net.state_dict().items()}
    reference = net(xs * 100, mask=mask)["logits"][0]  # stage 1: stage 2 sees residuals clamped to float16's range
    for dtype in (torch.float16, torch.bfloat16):
        net.load_state_dict(state)
        logits = net((xs * 100).to(dtype), mask=mask)["logits"][0]
        assert torch.isfinite(logits).all()
        assert (logits.float() - reference).abs()[mask].median() < 0.02 * reference.abs()[mask].median()


def test_bfloat16_training_step_has_finite_gradients():
    torch.manual_seed(0)
    net = FNNet(**TINY).train()
    xs, g = _xs(4, 500, seed=4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits = net(xs)["logits"]
    labels = g["inlier"].float()
    sum(torch.nn.functional.binary_cross_entropy_with_logits(l.float(), labels) for l in logits).backward()
    grads = [p.grad for p in net.parameters()]
    assert all(grad is not None and torch.isfinite(grad).all() for grad in grads)
