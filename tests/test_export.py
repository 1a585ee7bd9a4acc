"""Export: TorchScript and ONNX give the eager network's logits (1e-4) at sizes other than the example's."""

import contextlib
import importlib.util
import io
import json

import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn import FNFilter, FNNet
from kornia_fn.errors import InputError, InputTypeError
from kornia_fn.deploy import export_onnx, save_torchscript, side_info_of, to_torchscript
from kornia_fn.tools.export_net import main
from kornia_fn.pretrained import save_checkpoint

needs_onnx = pytest.mark.skipif(
    any(importlib.util.find_spec(name) is None for name in ("onnx", "onnxscript", "onnxruntime")),
    reason="the `export` extra (onnx, onnxscript, onnxruntime) is not installed",
)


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
    fn = FNFilter(side_info=("ratio", "mutual"), model=_trained_net())
    path = save_torchscript(fn, tmp_path / "fn_net.pt", example_n=64)
    loaded = torch.jit.load(str(path))
    assert side_info_of(path) == ("ratio", "mutual")
    for batch, n in ((2, 100), (1, 37)):
        xs, side = _inputs(batch, n, 2, seed=n)
        with torch.no_grad():
            reference = fn.model(xs, side)
            logits, weights = loaded(xs, side)
        assert logits.shape == (batch, n)
        assert torch.allclose(logits, reference["logits"][-1], atol=1e-4, rtol=0)
        assert torch.allclose(weights, reference["weights"][-1], atol=1e-4, rtol=0)


@pytest.fixture(scope="module")
def exported_graphs(tmp_path_factory):
    """`kornia-fn export-net` of a checkpoint with side inputs and two stages: (folder, its JSON line, the filter)."""
    folder = tmp_path_factory.mktemp("export")
    checkpoint = folder / "tiny.pt"
    save_checkpoint(checkpoint, _trained_net(2, 2), side_info=("ratio", "mutual"))
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main([str(checkpoint), str(folder / "graphs")]) == 0
    return folder / "graphs", json.loads(printed.getvalue()), FNFilter(pretrained=checkpoint)


def _assert_same_outputs(exported, reference, shape):
    for key in ("logits", "weights"):
        for a, b in zip(exported[key], reference[key], strict=True):
            assert a.shape == shape
            assert torch.allclose(a, b, atol=1e-4, rtol=0)
    E, E_ref = exported["E"][-1], reference["E"][-1]
    assert torch.minimum((E - E_ref).abs().amax((1, 2)), (E + E_ref).abs().amax((1, 2))).max() < 1e-3


@needs_onnx
def test_onnx_stages_give_the_eager_logits_at_other_sizes(exported_graphs):
    from kornia_fn.deploy import OnnxFNNet

    folder, printed, fn = exported_graphs
    assert printed["files"] == [str(folder / "stage0.onnx"), str(folder / "stage1.onnx")]
    assert printed["side_info"] == ["ratio", "mutual"] and side_info_of(folder) == ("ratio", "mutual")
    runner = OnnxFNNet(folder)
    for batch, n in ((3, 150), (1, 2000)):
        xs, side = _inputs(batch, n, 2, seed=n)
        with torch.no_grad():
            reference = fn.model(xs, side)
        _assert_same_outputs(runner(xs, side), reference, (batch, n))


@needs_onnx
def test_onnx_without_side_inputs(tmp_path):
    from kornia_fn.deploy import OnnxFNNet

    net = _trained_net(0, 1)
    assert [p.name for p in export_onnx(net, tmp_path, example_n=64)] == ["stage0.onnx"]
    xs, _ = _inputs(2, 75, 0, seed=2)
    with torch.no_grad():
        reference = net(xs)
    runner = OnnxFNNet(tmp_path / "stage0.onnx")
    assert runner.side_info == ()
    _assert_same_outputs(runner(xs), reference, (2, 75))


@needs_onnx
def test_onnx_runner_asks_for_side_inputs_and_graphs(exported_graphs, tmp_path):
    from kornia_fn.deploy import OnnxFNNet

    runner = OnnxFNNet(exported_graphs[0])
    assert runner.side_info == ("ratio", "mutual")
    with pytest.raises(InputError, match=r"side inputs \('ratio', 'mutual'\); pass side"):
        runner(_inputs(1, 30, 2)[0])
    with pytest.raises(InputError, match="no such stage graph"):
        OnnxFNNet(tmp_path / "missing.onnx")
    with pytest.raises(InputError, match="no stage0.onnx in"):
        OnnxFNNet(tmp_path)


def test_export_checks_its_arguments(tmp_path):
    with pytest.raises(InputError, match="example_n must be >= 8"):
        to_torchscript(FNNet(**TINY), example_n=4)
    with pytest.raises(InputTypeError, match="model must be an FNFilter or an FNNet, got Linear"):
        export_onnx(torch.nn.Linear(2, 2), tmp_path)


def test_export_net_command_writes_torchscript(tmp_path, capsys):
    checkpoint = tmp_path / "tiny.pt"
    save_checkpoint(checkpoint, _trained_net(2, 2), side_info=("ratio", "mutual"))
    output = tmp_path / "fn_net.pt"
    assert main([str(checkpoint), str(output), "--format", "torchscript"]) == 0
    assert json.loads(capsys.readouterr().out)["files"] == [str(output)]
    assert side_info_of(output) == ("ratio", "mutual")
    xs, side = _inputs(2, 90, 2, seed=9)
    with torch.no_grad():
        reference = FNFilter(pretrained=checkpoint).model(xs, side)["logits"][-1]
    assert torch.allclose(torch.jit.load(str(output))(xs, side)[0], reference, atol=1e-4, rtol=0)


def _shipped_inputs(tmp_path, pairs):
    """Normalized coordinates and side inputs of synthetic test pairs, as the shipped weights see them."""
    from kornia_fn.data.oanet import OANetPairs
    from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split

    path = generate_synthetic_split(tmp_path / "test.hdf5", pairs, SyntheticConfig(), seed=2000, progress=False)
    data = OANetPairs(path, side_info=("ratios", "mutuals"))
    return [(data[i]["xs"][None], data[i]["side"][None]) for i in range(pairs)]


def test_torchscript_of_the_shipped_weights_gives_their_logits(tmp_path):
    fn = FNFilter(pretrained="sift")
    loaded = torch.jit.load(str(save_torchscript(fn, tmp_path / "fn_net_sift.pt")))
    for xs, side in _shipped_inputs(tmp_path, 2):
        with torch.no_grad():
            reference = fn.model(xs, side)["logits"][-1]
        assert torch.allclose(loaded(xs, side)[0], reference, atol=1e-4, rtol=0)


@needs_onnx
@pytest.mark.slow
def test_onnx_of_the_shipped_weights_gives_their_logits(tmp_path):
    """2e-4, not 1e-4: on real pairs float32 itself is ~1e-4 from the float64 network (torch's as well as onnxruntime's,
    whose instance norm accumulates in float32 where torch's CPU kernel uses float64); docs/deployment.md."""
    import copy

    from kornia_fn.deploy import OnnxFNNet

    fn = FNFilter(pretrained="sift")
    runner = OnnxFNNet(export_onnx(fn, tmp_path / "graphs"))
    float64 = copy.deepcopy(fn.model).double()
    for xs, side in _shipped_inputs(tmp_path, 2):
        with torch.no_grad():
            reference = fn.model(xs, side)["logits"][-1]
            exact = float64(xs.double(), side.double())["logits"][-1]
        logits = runner(xs, side)["logits"][-1]
        assert torch.allclose(logits, reference, atol=2e-4, rtol=0)
        assert torch.allclose(logits.double(), exact, atol=2e-4, rtol=0)
