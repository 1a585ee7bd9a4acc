"""Deployment of FN-Net's network: TorchScript of the whole network, ONNX of its stages.

TorchScript (:func:`to_torchscript`) traces the network end to end, the eight-point between the stages included.
ONNX has no SVD, so :func:`export_onnx` writes one graph per stage (coordinates, side channels and, after the
first stage, the previous stage's residual and weights in; logits and weights out) and :class:`OnnxFNNet` runs
them with onnxruntime, with the eight-point and the residuals in torch beside them, by the same functions as
:class:`~kornia_fn.model.FNNet`. ``onnx``, ``onnxscript`` and ``onnxruntime`` (the ``export`` extra) are imported
only here, and only when used.

The network takes keypoints already normalized by the intrinsics (:func:`kornia_fn.geometry.normalize_keypoints`)
as ``xs`` :math:`(B, N, 4)` = ``[x0, y0, x1, y1]`` and the side inputs in the order of the filter's
``side_info`` (stored in the exported files: :func:`side_info_of`). ``kornia-fn export-net`` (:mod:`kornia_fn.tools.export_net`) runs them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence, Union

import torch
from torch import nn

from .atomic import atomic_output, atomic_outputs, check_output_path
from .errors import InputError, InputTypeError, OutputPathError
from .filter import FNFilter
from .model import FNNet, previous_stage_channels, stage_essential

__all__ = [
    "FNNetTensors",
    "OnnxFNNet",
    "SIDE_INFO_KEY",
    "export_onnx",
    "save_torchscript",
    "side_info_of",
    "to_torchscript",
]

#: The metadata key (ONNX ``metadata_props``, TorchScript extra file) that names the side inputs, comma-separated.
SIDE_INFO_KEY = "kornia_fn.side_info"

Exportable = Union[FNFilter, FNNet]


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


def _network(model: Exportable, example_n: int) -> tuple[FNNet, tuple[str, ...]]:
    """The network of ``model`` (put in evaluation mode) and the names of its side inputs."""
    if isinstance(model, FNFilter):
        net, side_info = model.model, tuple(model.side_info)
    elif isinstance(model, FNNet):
        net, side_info = model, tuple(f"side{k}" for k in range(model.side_channels))
    else:
        raise InputTypeError(f"export: model must be an FNFilter or an FNNet, got {type(model).__name__}.")
    if example_n < 8:
        raise InputError(f"export: example_n must be >= 8 (the eight-point), got {example_n}.")
    return net.eval(), side_info


def _example(net: FNNet, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    parameter = next(net.parameters())
    g = torch.Generator().manual_seed(0)
    xs = torch.rand(1, n, 4, generator=g).to(parameter)
    side = torch.rand(1, n, net.side_channels, generator=g).to(parameter)
    return xs, side


def to_torchscript(model: Exportable, example_n: int = 64) -> torch.jit.ScriptModule:
    r"""Trace the network of ``model`` (in evaluation mode, without gradients) into a TorchScript module.

    The module is :class:`FNNetTensors`: ``(xs, side) -> (logits, weights)``; the trace keeps ``B`` and ``N``
    dynamic. Save it with :func:`save_torchscript` (or ``torch.jit.save``) and load it with ``torch.jit.load``,
    without kornia_fn.

    Args:
        model: an :class:`~kornia_fn.filter.FNFilter` (its network is traced) or an :class:`~kornia_fn.model.FNNet`.
        example_n: correspondences of the example input of the trace.

    Returns:
        The traced module.

    Shape:
        - xs: :math:`(B, N, 4)` normalized coordinates, side: :math:`(B, N, S)`
        - Output: logits :math:`(B, N)`, weights :math:`(B, N)`

    Example:
        >>> scripted = to_torchscript(FNNet(channels=8, clusters=4, depth=2, level2_blocks=1))
        >>> scripted(torch.rand(2, 30, 4), torch.rand(2, 30, 0))[0].shape
        torch.Size([2, 30])
    """
    net, _ = _network(model, example_n)
    with torch.no_grad():
        return torch.jit.trace(FNNetTensors(net), _example(net, example_n), check_trace=False)


def save_torchscript(
    model: Exportable, path: Union[str, Path], example_n: int = 64, overwrite: bool = False
) -> Path:
    """Write :func:`to_torchscript` of ``model`` to ``path``, with its side inputs' names (:func:`side_info_of`).

    The file is written through :mod:`kornia_fn.atomic`: whole or not at all, and an existing file is replaced only
    with ``overwrite=True``.

    Raises:
        OutputPathError: ``path`` exists (without ``overwrite``), is a folder or cannot be written; checked before
            the trace.

    Example:
        >>> import tempfile
        >>> net = FNNet(channels=8, clusters=4, depth=2, level2_blocks=1)
        >>> path = save_torchscript(net, tempfile.mkdtemp() + "/fn_net.pt")
        >>> torch.jit.load(str(path))(torch.rand(1, 20, 4), torch.rand(1, 20, 0))[1].shape
        torch.Size([1, 20])
    """
    path = Path(path)
    _, side_info = _network(model, example_n)
    with atomic_output(path, overwrite) as temporary:
        torch.jit.save(to_torchscript(model, example_n), str(temporary),
                       _extra_files={SIDE_INFO_KEY: ",".join(side_info)})
    return path


def _onnx_names(net: FNNet, index: int) -> list[str]:
    return ["xs"] + (["side"] if net.side_channels else []) + (["previous"] if index > 0 else [])


def _dynamic_shapes(names: list[str]) -> tuple:
    """Batch and N dynamic, in the structure of ``_StageGraph.forward(xs, *rest)``."""
    batch, n = torch.export.Dim("batch"), torch.export.Dim("N", min=8)
    dims = {"xs": {0: batch, 1: n}, "side": {0: batch, 1: n}, "previous": {0: batch, 2: n}}
    rest = tuple(dims[name] for name in names[1:])
    return (dims["xs"], rest) if rest else (dims["xs"],)


def export_onnx(
    model: Exportable, folder: Union[str, Path], example_n: int = 64, opset: Optional[int] = None,
    overwrite: bool = False,
) -> list[Path]:
    r"""Write one ONNX graph per stage of the network of ``model`` to ``folder``: ``stage0.onnx``, ``stage1.onnx``, ...

    Batch and ``N`` are dynamic. Stage ``k``'s inputs are ``xs`` :math:`(B, N, 4)`, ``side`` :math:`(B, N, S)`
    (only when :math:`S > 0`) and, for :math:`k > 0`, ``previous`` :math:`(B, 2, N)` from
    :func:`kornia_fn.model.previous_stage_channels`; its outputs ``logits`` and ``weights`` :math:`(B, N)`. Each
    graph names the side inputs in its metadata (:func:`side_info_of`). Run them with :class:`OnnxFNNet`.

    Args:
        model: an :class:`~kornia_fn.filter.FNFilter` or an :class:`~kornia_fn.model.FNNet` (put in evaluation
            mode).
        folder: output folder, created if missing.
        example_n: correspondences of the example input.
        opset: ONNX opset; ``None`` lets :func:`torch.onnx.export` choose.
        overwrite: allow replacing existing stage graphs in ``folder``.

    Returns:
        The paths of the stage graphs, in order. They are written through :mod:`kornia_fn.atomic`, all of them or
        none.

    Raises:
        OutputPathError: ``folder`` is a file, or a stage graph exists there (without ``overwrite``) or cannot be
            written; checked before any export.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputPathError(f"{folder} is a file; give the folder to write the stage graphs into")
    net, side_info = _network(model, example_n)
    targets = [check_output_path(folder / f"stage{index}.onnx", overwrite) for index in range(len(net.stages))]
    xs, side = _example(net, example_n)
    with torch.no_grad(), atomic_outputs(targets, overwrite) as temporaries:
        reference = net(xs, side)
        for index in range(len(net.stages)):
            args: tuple[torch.Tensor, ...] = (xs,) + ((side,) if net.side_channels else ())
            if index > 0:
                args += (previous_stage_channels(xs, reference["E"][index - 1], reference["weights"][index - 1]),)
            names = _onnx_names(net, index)
            program = torch.onnx.export(
                _StageGraph(net, index), args, input_names=names, output_names=["logits", "weights"],
                dynamic_shapes=_dynamic_shapes(names), opset_version=opset, dynamo=True, verbose=False,
            )
            _check_opset(program.model.opset_imports.get("", None), opset)
            program.model.metadata_props[SIDE_INFO_KEY] = ",".join(side_info)
            program.save(str(temporaries[index]))
    return targets


#: The oldest opset :func:`torch.onnx.export`'s dynamo exporter writes.
MIN_OPSET = 18


def _check_opset(written: Optional[int], asked: Optional[int]) -> None:
    """An opset asked for that the exporter did not write (it falls back to its own with a logged warning) is an
    error, before any file is kept."""
    if asked is not None and written is not None and written != asked:
        raise InputError(f"export_onnx: torch.onnx could not write opset {asked} (it wrote {written}); choose an opset "
                         f"from {MIN_OPSET} to the newest your onnx supports, or none for torch.onnx's choice")


def _stage_paths(graphs: Union[str, Path, Sequence[Union[str, Path]]]) -> list[Path]:
    if isinstance(graphs, (str, Path)) and Path(graphs).is_dir():
        paths, index = [], 0
        while (Path(graphs) / f"stage{index}.onnx").is_file():
            paths.append(Path(graphs) / f"stage{index}.onnx")
            index += 1
        if not paths:
            raise InputError(f"OnnxFNNet: no stage0.onnx in {graphs} (write the graphs with export_onnx).")
        return paths
    paths = [Path(graphs)] if isinstance(graphs, (str, Path)) else [Path(p) for p in graphs]
    if not paths:
        raise InputError("OnnxFNNet: graphs must name at least one stage graph.")
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise InputError(f"OnnxFNNet: no such stage graph {missing}.")
    return paths


class OnnxFNNet:
    r"""Runs the stage graphs of :func:`export_onnx` with onnxruntime; eight-point and residuals in torch.

    Args:
        graphs: the folder :func:`export_onnx` wrote, or the stage graphs in order.
        providers: onnxruntime execution providers (``None``: CPU).

    Returns:
        Calling it with ``xs`` :math:`(B, N, 4)` and ``side`` :math:`(B, N, S)` (float32 tensors) gives
        :class:`~kornia_fn.model.FNNet`'s dict of per-stage ``logits``, ``weights`` and ``E``. :attr:`side_info`
        names the side inputs, in order.
    """

    def __init__(
        self, graphs: Union[str, Path, Sequence[Union[str, Path]]], providers: Optional[list[str]] = None
    ) -> None:
        import onnxruntime

        self.sessions = [
            onnxruntime.InferenceSession(str(path), providers=providers or ["CPUExecutionProvider"])
            for path in _stage_paths(graphs)
        ]
        names = self.sessions[0].get_modelmeta().custom_metadata_map.get(SIDE_INFO_KEY, "")
        self.side_info: tuple[str, ...] = tuple(name for name in names.split(",") if name)

    def __call__(self, xs: torch.Tensor, side: Optional[torch.Tensor] = None) -> dict[str, list[torch.Tensor]]:
        if self.side_info and side is None:
            raise InputError(f"OnnxFNNet: these graphs take the side inputs {self.side_info}; pass side (B, N, S).")
        outputs: dict[str, list[torch.Tensor]] = {"logits": [], "weights": [], "E": []}
        for index, session in enumerate(self.sessions):
            names = [i.name for i in session.get_inputs()]
            feeds = {"xs": xs, "side": side}
            if index > 0:
                feeds["previous"] = previous_stage_channels(xs, outputs["E"][-1], outputs["weights"][-1])
            logits, weights = session.run(["logits", "weights"], {k: feeds[k].detach().cpu().numpy() for k in names})
            weights_t = torch.from_numpy(weights)
            outputs["logits"].append(torch.from_numpy(logits))
            outputs["weights"].append(weights_t)
            outputs["E"].append(stage_essential(xs, weights_t))
        return outputs


def side_info_of(path: Union[str, Path]) -> tuple[str, ...]:
    """The side inputs, in order, that an exported file takes: a TorchScript file or an ONNX stage graph / folder.

    Example:
        >>> import tempfile
        >>> fn = FNFilter(side_info=("ratio", "mutual"), channels=8, clusters=4, depth=2, level2_blocks=1)
        >>> side_info_of(save_torchscript(fn, tempfile.mkdtemp() + "/fn.pt"))
        ('ratio', 'mutual')
    """
    path = Path(path)
    if path.is_dir() or path.suffix == ".onnx":
        import onnx

        graph = _stage_paths(path)[0]
        props = {p.key: p.value for p in onnx.load(str(graph), load_external_data=False).metadata_props}
        names = props.get(SIDE_INFO_KEY, "")
    else:
        extra = {SIDE_INFO_KEY: ""}
        torch.jit.load(str(path), _extra_files=extra)
        names = extra[SIDE_INFO_KEY]
        names = names.decode() if isinstance(names, bytes) else names
    return tuple(name for name in names.split(",") if name)
