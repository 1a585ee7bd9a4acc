import pytest
import torch

from kornia_fn.layers import (
    DiffPool,
    DiffUnpool,
    FilteringNoiseBlock,
    MaskedBatchNorm,
    PointwiseConv,
    OAFilter,
    PointCN,
    Shrinkage,
    context_norm,
    soft_threshold,
)


@pytest.mark.parametrize("form", ["linear", "quadratic"])
def test_soft_threshold_dead_zone_and_continuity(form):
    tau = torch.tensor(0.7, dtype=torch.float64)
    x = torch.linspace(-0.7, 0.7, 101, dtype=torch.float64)
    assert soft_threshold(x, tau, form).abs().max() == 0
    eps = 1e-9
    edge = torch.tensor([0.7 + eps, -0.7 - eps], dtype=torch.float64)
    assert soft_threshold(edge, tau, form).abs().max() < 1e-8
    big = torch.tensor([2.7], dtype=torch.float64)
    assert torch.allclose(soft_threshold(big, tau, form), torch.tensor([2.0 if form == "linear" else 4.0], dtype=torch.float64))
    scale = torch.tensor(4.0, dtype=torch.float64)
    expected = 2.0 if form == "linear" else 1.0
    assert torch.allclose(soft_threshold(big, tau, form, scale), torch.tensor([expected], dtype=torch.float64))
    assert torch.equal(soft_threshold(-x, tau, form), -soft_threshold(x, tau, form))


@pytest.mark.parametrize("form", ["linear", "quadratic"])
def test_soft_threshold_gradcheck(form):
    x = torch.tensor([-2.0, -1.3, -0.2, 0.3, 1.1, 2.5], dtype=torch.float64, requires_grad=True)
    tau = torch.tensor([0.5, 0.4, 0.9, 0.1, 0.6, 0.2], dtype=torch.float64, requires_grad=True)
    scale = torch.tensor([1.5, 0.7, 2.0, 1.0, 0.9, 3.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b, s: soft_threshold(a, b, form, s), (x, tau, scale))


@pytest.mark.parametrize("form", ["linear", "quadratic"])
def test_soft_threshold_is_homogeneous_so_stacked_blocks_cannot_explode(form):
    """Scaling features, threshold and scale together scales the output by the same factor."""
    x, tau, scale = torch.randn(50, dtype=torch.float64), torch.rand(50, dtype=torch.float64), torch.rand(50, dtype=torch.float64) + 0.5
    assert torch.allclose(soft_threshold(10 * x, 10 * tau, form, 10 * scale), 10 * soft_threshold(x, tau, form, scale))


def test_soft_threshold_rejects_unknown_form():
    with pytest.raises(ValueError, match="form must be 'linear' or 'quadratic'"):
        soft_threshold(torch.ones(2), torch.tensor(0.1), "cubic")
    with pytest.raises(ValueError, match="form must be"):
        Shrinkage(4, form="hard")


def test_shrinkage_threshold_is_below_mean_abs():
    m = Shrinkage(8).eval()
    x = torch.randn(3, 8, 20)
    tau = m.threshold(x)
    mean_abs = x.abs().mean(-1, keepdim=True)
    assert (tau > 0).all() and (tau < mean_abs).all()
    out = m(x)
    assert ((x.abs() <= tau) <= (out == 0)).all()


def test_shrinkage_trains_on_a_single_pair():
    m = Shrinkage(8).train()
    out = m(torch.randn(1, 8, 20))
    out.sum().backward()
    assert torch.isfinite(m.fc1.weight.grad).all()


def test_context_norm_masked_equals_unpadded():
    x = torch.randn(1, 4, 30)
    padded = torch.cat([x, torch.randn(1, 4, 10) * 100], -1)
    mask = torch.arange(40)[None] < 30
    y = context_norm(padded, mask)
    assert torch.allclose(y[..., :30], context_norm(x), atol=1e-5)
    assert (y[..., 30:] == 0).all()


def test_masked_batchnorm_ignores_padding_in_training():
    torch.manual_seed(0)
    bn_a, bn_b = MaskedBatchNorm(4), MaskedBatchNorm(4)
    a, b = torch.randn(1, 4, 30), torch.randn(1, 4, 20)
    full = torch.cat([a, b], -1)
    padded = torch.zeros(2, 4, 30)
    padded[0], padded[1, :, :20] = a[0], b[0]
    padded[1, :, 20:] = 1e3
    mask = torch.zeros(2, 30, dtype=torch.bool)
    mask[0], mask[1, :20] = True, True
    y_full = bn_a(full[:, :, :].reshape(1, 4, 50))
    y_pad = bn_b(padded, mask)
    assert torch.allclose(y_pad[0], y_full[0, :, :30], atol=1e-5)
    assert torch.allclose(y_pad[1, :, :20], y_full[0, :, 30:], atol=1e-5)
    assert torch.allclose(bn_a.running_mean, bn_b.running_mean, atol=1e-6)
    assert torch.allclose(bn_a.running_var, bn_b.running_var, atol=1e-5)


@pytest.mark.parametrize(
    "layer, shape",
    [
        (PointCN(8, 16), (2, 16, 30)),
        (DiffPool(8, 5), (2, 8, 5)),
        (OAFilter(8, 30), (2, 8, 30)),
        (FilteringNoiseBlock(8), (2, 8, 30)),
    ],
)
def test_shapes(layer, shape):
    assert layer(torch.randn(2, 8, 30)).shape == shape


def test_pool_invariant_unpool_equivariant_to_permutation():
    torch.manual_seed(0)
    pool, unpool = DiffPool(8, 5).eval(), DiffUnpool(8, 5).eval()
    x = torch.randn(2, 8, 40)
    perm = torch.randperm(40)
    pooled = pool(x)
    assert torch.allclose(pooled, pool(x[..., perm]), atol=1e-5)
    assert torch.allclose(unpool(x, pooled)[..., perm], unpool(x[..., perm], pooled), atol=1e-5)


def test_pointwise_conv_equals_conv1d():
    conv = PointwiseConv(6, 9).double()
    x = torch.randn(3, 6, 40, dtype=torch.float64)
    reference = torch.nn.functional.conv1d(x, conv.weight[:, :, None], conv.bias)
    assert torch.allclose(conv(x), reference, atol=1e-12)


def test_context_norm_fast_path_equals_masked_path():
    x = torch.randn(3, 5, 40, dtype=torch.float64)
    assert torch.allclose(context_norm(x), context_norm(x, torch.ones(3, 40, dtype=torch.bool)), atol=1e-12)


def _plain_norm_relu_conv(unit, x):
    """The unit written out with PyTorch's own layers: instance norm, batch norm (running statistics), ReLU, Conv1d."""
    bn = unit.bn
    y = torch.nn.functional.instance_norm(x, eps=1e-3)
    y = torch.nn.functional.batch_norm(y, bn.running_mean, bn.running_var, bn.weight, bn.bias, eps=bn.eps)
    return torch.nn.functional.conv1d(torch.relu(y), unit.conv.weight[:, :, None], unit.conv.bias)


def _unit_with_running_statistics(dtype=torch.float64):
    torch.manual_seed(0)
    unit = PointCN(6, 6).unit1.to(dtype)
    bn = unit.bn
    with torch.no_grad():
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-0.5, 0.5)
    return unit.eval()


@pytest.mark.parametrize("offset", [0.0, 1e3])
def test_fused_inference_unit_equals_the_plain_layers_in_float64(offset):
    """The fused CN + BN + ReLU of inference against PyTorch's layers, both in float64: equal to 1e-10."""
    unit = _unit_with_running_statistics()
    x = torch.randn(3, 6, 500, dtype=torch.float64) * 2 + offset
    with torch.no_grad():
        fused = unit(x)
    assert torch.allclose(fused, _plain_norm_relu_conv(unit, x), atol=1e-10, rtol=0)


@pytest.mark.parametrize("offset", [0.0, 1e3])
def test_fused_inference_unit_in_float32_is_within_1e4_of_float64(offset):
    """float32 input, features with a large mean included (a one-pass variance would lose them): 1e-4 of float64."""
    unit = _unit_with_running_statistics()
    x = torch.randn(3, 6, 2000, dtype=torch.float64) * 2 + offset
    with torch.no_grad():
        reference = _plain_norm_relu_conv(unit, x)
        fused = unit.float()(x.float())
    assert fused.dtype == torch.float32
    assert torch.allclose(fused.double(), reference, atol=1e-4, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_masked_statistics_of_16_bit_features_do_not_overflow(dtype):
    """Sums over 2000 features of size 300 and their squares overflow float16: statistics are taken in float32."""
    torch.manual_seed(0)
    x = (torch.randn(2, 4, 2000, dtype=torch.float64) * 30 + 300).to(dtype)
    mask = torch.ones(2, 2000, dtype=torch.bool)
    mask[1, 1500:] = False
    reference = context_norm(x.double(), mask)  # the same (rounded) features, in float64
    y = context_norm(x, mask)
    assert y.dtype == dtype
    assert torch.allclose(y.double(), reference, atol=0.02, rtol=0)  # the output's own rounding
    bn = MaskedBatchNorm(4).train()
    z = bn(x, mask)
    assert z.dtype == dtype and torch.isfinite(z).all()
    assert torch.allclose(bn.running_mean, torch.full((4,), 30.0), rtol=0.01)  # 0.1 x the mean of ~300


def test_16_bit_input_keeps_its_dtype_through_the_layers():
    torch.manual_seed(0)
    x = torch.randn(2, 8, 40)
    for dtype in (torch.float16, torch.bfloat16):
        for layer in (PointCN(8, 16).eval(), DiffPool(8, 5).eval(), FilteringNoiseBlock(8).eval(), OAFilter(8, 40).eval()):
            with torch.no_grad():
                out = layer(x.to(dtype))
            assert out.dtype == dtype and torch.isfinite(out).all()
