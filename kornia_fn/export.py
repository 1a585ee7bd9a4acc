"""Deployment of :class:`~kornia_fn.model.FNNet`: TorchScript of the whole network, ONNX of its stages.

TorchScript (:func:`to_torchscript`) traces the network end to end, the eight-point between the stages included.
ONNX has no SVD, so :func:`export_onnx` writes one graph per stage (coordinates, side channels and, after the
first stage, the previous stage's residual and weights in; logits and weights out) and :class:`OnnxFNNet` runs
them with onnxruntime, with the eight-point and the residuals in torch beside them, by the same functions as
:class:`~kornia_fn.model.FNNet`. ``onnx`` and ``onnxruntime`` (the ``export`` extra) are imported only here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import torch
from torch import nn

from .model import FNNet, previous_stage_channels, stage_essential

__all__ = ["FNNetTensors", "OnnxFNNet", "export_onnx", "to_torchscript"]


class FNNetTensors(nn.Module):
    r"""FNNet with tensors in and out: the last stage's logits and weights.

    Args:
        net: the network; use it in evaluation mode.

    Shape:
        - xs: :math:`(B, N, 4)`, side: :math:`(B, N, S)` (pass :math:`(B, N, 0)` when :math:`S = 0`)
        - Output: logits :math:`(B, N)`, weights :math:`(B, N)`

    Example:
        >>> net = FNNetTensors(FNNet(channels=8, clusters=4, depth=2, level2_blocks=1).eval())
        >>> logits, weights = net(torch.rand(1, 20, 4), torch.rand(1, 20, 0))
        >>> logits.shape
        torch.Size([1, 20])
    """

    def __init__(self, net: FNNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, xs: torch.Tensor, side: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(xs, side)
        return out["logits"][-1], out["weights"][-1]


class _StageGraph(nn.Module):
    """One stage of an FNNet as an ONNX graph: ``xs[, side][, previous]`` in, logits and weights out."""

    def __init__(self, net: FNNet, index: int) -> None:
        super().__init__()
        self.net = net
        self.index = index

    def forward(self, xs: torch.Tensor, *rest: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        side = rest[0] if self.net.side_channels else None
        previous = rest[-1] if self.index > 0 else None
        return self.net.run_stage(self.index, self.net.features(xs, side), previous)


def _check_example(net: FNNet, n: int) -> None:
    if not isinstance(net, FNNet):
        raise TypeError(f"export: net must be an FNNet, got {type(net).__name__}.")
    if n < 8:
        raise ValueError(f"export: example_n must be >= 8 (the eight-point), got {n}.")


def _example(net: FNNet, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    parameter = next(net.parameters())
    g = torch.Generator().manual_seed(0)
    xs = torch.rand(1, n, 4, generator=g).to(parameter)
    side = torch.rand(1, n, net.side_channels, generator=g).to(parameter)
    return xs, side


def to_torchscript(net: FNNet, example_n: int = 64) -> torch.jit.ScriptModule:
    r"""Trace ``net`` (in evaluation mode, without gradients) into a TorchScript module of :class:`FNNetTensors`.

    The trace keeps ``B`` and ``N`` dynamic. Save it with ``torch.jit.save`` and load it without kornia_fn.

    Args:
        net: the network.
        example_n: correspondences of the example input of the trace.

    Returns:
        The traced module: ``(xs, side) -> (logits, weights)``.

    Example:
        >>> scripted = to_torchscript(FNNet(channels=8, clusters=4, depth=2, level2_blocks=1))
        >>> scripted(torch.rand(2, 30, 4), torch.rand(2, 30, 0))[0].shape
        torch.Size([2, 30])
    """
    _check_example(net, example_n)
    wrapper = FNNetTensors(net.eval())
    with torch.no_grad():
        return torch.jit.trace(wrapper, _example(net, example_n), check_trace=False)


def _onnx_names(net: FNNet, index: int) -> list[str]:
    return ["xs"] + (["side"] if net.side_channels else []) + (["previous"] if index > 0 else [])


def _dynamic_shapes(names: list[str]) -> tuple:
    """Batch and N dynamic, in the structure of ``_StageGraph.forward(xs, *rest)``."""
    batch, n = torch.export.Dim("batch"), torch.export.Dim("N", min=8)
    dims = {"xs": {0: batch, 1: n}, "side": {0: batch, 1: n}, "previous": {0: batch, 2: n}}
    rest = tuple(dims[name] for name in names[1:])
    return (dims["xs"], rest) if rest else (dims["xs"],)


def export_onnx(net: FNNet, folder: Union[str, Path], example_n: int = 64, opset: Optional[int] = None) -> list[Path]:
    r"""Write one ONNX graph per stage of ``net`` to ``folder`` (``stage0.onnx``, ``stage1.onnx``, ...).

    Batch and ``N`` are dynamic. Stage ``k``'s inputs are ``xs`` :math:`(B, N, 4)`, ``side`` :math:`(B, N, S)`
    (only when :math:`S > 0`) and, for :math:`k > 0`, ``previous`` :math:`(B, 2, N)` from
    :func:`kornia_fn.model.previous_stage_channels`; its outputs ``logits`` and ``weights`` :math:`(B, N)`.
    Run them with :class:`OnnxFNNet`.

    Args:
        net: the network (put in evaluation mode).
        folder: output folder, created if missing.
        example_n: correspondences of the example input.
        opset: ONNX opset; ``None`` lets :func:`torch.onnx.export` choose.

    Returns:
        The paths of the stage graphs, in order.
    """
    _check_example(net, example_n)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    net.eval()
    xs, side = _example(net, example_n)
    paths = []
    with torch.no_grad():
        reference = net(xs, side)
        for index in range(len(net.stages)):
            args: tuple[torch.Tensor, ...] = (xs,) + ((side,) if net.side_channels else ())
            if index > 0:
                args += (previous_stage_channels(xs, reference["E"][index - 1], reference["weights"][index - 1]),)
            names = _onnx_names(net, index)
            path = folder / f"stage{index}.onnx"
            torch.onnx.export(
                _StageGraph(net, index), args, str(path), input_names=names, output_names=["logits", "weights"],
                dynamic_shapes=_dynamic_shapes(names), opset_version=opset, dynamo=True,
            )
            paths.append(path)
    return paths


class OnnxFNNet:
    r"""Runs the stage graphs of :func:`export_onnx` with onnxruntime; eight-point and residuals in torch.

    Args:
        paths: the stage graphs, in order.
        providers: onnxruntime execution providers (``None``: CPU).

    Returns:
        Calling it with ``xs`` :math:`(B, N, 4)` and ``side`` :math:`(B, N, S)` (float32 tensors) gives
        :class:`~kornia_fn.model.FNNet`'s dict of per-stage ``logits``, ``weights`` and ``E``.
    """

    def __init__(self, paths: list[Union[str, Path]], providers: Optional[list[str]] = None) -> None:
        import onnxruntime

        if not paths:
            raise ValueError("OnnxFNNet: paths must name at least one stage graph.")
        self.sessions = [
            onnxruntime.InferenceSession(str(path), providers=providers or ["CPUExecutionProvider"]) for path in paths
        ]

    def __call__(self, xs: torch.Tensor, side: Optional[torch.Tensor] = None) -> dict[str, list[torch.Tensor]]:
        outputs: dict[str, list[torch.Tensor]] = {"logits": [], "weights": [], "E": []}
        for index, session in enumerate(self.sessions):
            names = [i.name for i in session.get_inputs()]
            feeds = {"xs": xs, "side": side}
            if index > 0:
                feeds["previous"] = previous_stage_channels(xs, outputs["E"][-1], outputs["weights"][-1])
            if "side" in names and side is None:
                raise ValueError("OnnxFNNet: these graphs take side channels; pass side.")
            logits, weights = session.run(["logits", "weights"], {k: feeds[k].detach().cpu().numpy() for k in names})
            weights_t = torch.from_numpy(weights)
            outputs["logits"].append(torch.from_numpy(logits))
            outputs["weights"].append(weights_t)
            outputs["E"].append(stage_essential(xs, weights_t))
        return outputs
