import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn import FNNet
from kornia_fn.export import export_onnx, to_torchscript


def _inputs(batch, n, side_channels, seed=0):
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, outliers=0.5, seed=seed)
    side = torch.rand(batch, n, side_channels, generator=torch.Generator().manual_seed(seed))
    return torch.cat([g["x0"], g["x1"]], -1), side


def _trained_net(side_channels=2, stages=2):
    """A tiny network whose batch norms have non-trivial running statistics."""
    torch.manual_seed(0)
    net = FNNet(side_channels=side_channels, stages=stages, **TINY).train()
    xs, side = _inputs(4, 120, side_channels, seed=5)
    for _ in range(3):
        net(xs * 2 + 0.5, side)
    return net.eval()


def test_torchscript_gives_the_eager_logits_at_other_sizes(tmp_path):
    net = _trained_net()
    path = tmp_path / "fn_net.pt"
    torch.jit.save(to_torchscript(net, example_n=64), str(path))
    loaded = torch.jit.load(str(path))
    for batch, n in ((2, 100), (1, 37)):
        xs, side = _inputs(batch, n, 2, seed=n)
        with torch.no_grad():
            reference = net(xs, side)
            logits, weights = loaded(xs, side)
        assert logits.shape == (batch, n)
        assert torch.allclose(logits, reference["logits"][-1], atol=1e-4, rtol=0)
        assert torch.allclose(weights, reference["weights"][-1], atol=1e-4, rtol=0)


@pytest.mark.parametrize("side_channels, stages", [(2, 2), (0, 1)])
def test_onnx_stages_give_the_eager_logits_at_other_sizes(tmp_path, side_channels, stages):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from kornia_fn.export import OnnxFNNet

    net = _trained_net(side_channels, stages)
    paths = export_onnx(net, tmp_path, example_n=64)
    assert [p.name for p in paths] == [f"stage{k}.onnx" for k in range(stages)]
    runner = OnnxFNNet(paths)
    xs, side = _inputs(3, 150, side_channels, seed=1)
    with torch.no_grad():
        reference = net(xs, side)
    exported = runner(xs, side if side_channels else None)
    for key in ("logits", "weights"):
        for a, b in zip(exported[key], reference[key]):
            assert a.shape == (3, 150)
            assert torch.allclose(a, b, atol=1e-4, rtol=0)
    E, E_ref = exported["E"][-1], reference["E"][-1]
    assert torch.minimum((E - E_ref).abs().amax((1, 2)), (E + E_ref).abs().amax((1, 2))).max() < 1e-3


def test_onnx_runner_asks_for_side_channels(tmp_path):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from kornia_fn.export import OnnxFNNet

    runner = OnnxFNNet(export_onnx(_trained_net(2, 1), tmp_path))
    with pytest.raises(ValueError, match="pass side"):
        runner(_inputs(1, 30, 2)[0])


def test_export_checks_its_arguments(tmp_path):
    with pytest.raises(ValueError, match="example_n must be >= 8"):
        to_torchscript(FNNet(**TINY), example_n=4)
    with pytest.raises(TypeError, match="net must be an FNNet"):
        export_onnx(torch.nn.Linear(2, 2), tmp_path)
