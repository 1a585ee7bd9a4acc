"""``kornia-fn export-net``: FNFilter's network to TorchScript or ONNX (:mod:`kornia_fn.deploy`)."""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Optional, Sequence

from kornia_fn.atomic import check_output_path
from kornia_fn.deploy import MIN_OPSET, export_onnx, save_torchscript
from kornia_fn.errors import InputError, OutputPathError
from kornia_fn.filter import FNFilter
from kornia_fn.tools import HelpFormatter, positive_int

__all__ = ["main"]


#: The largest ``--example-n``: the example only traces the graphs, which take any number of correspondences.
MAX_EXAMPLE_N = 100_000


def _example_n(text: str) -> int:
    """``--example-n``: 8 (the eight-point) to :data:`MAX_EXAMPLE_N` correspondences.

    Example:
        >>> _example_n("64")
        64
    """
    value = positive_int(text)
    if not 8 <= value <= MAX_EXAMPLE_N:
        raise argparse.ArgumentTypeError(f"must be from 8 (the eight-point) to {MAX_EXAMPLE_N:,}, got {value}")
    return value


def _opset(text: str) -> int:
    """``--opset``: an integer of at least :data:`~kornia_fn.deploy.MIN_OPSET` (torch.onnx's exporter writes no older).

    Example:
        >>> _opset("20")
        20
    """
    from kornia_fn.tools import parse_int

    value = parse_int(text, "an integer")
    if value < MIN_OPSET:
        raise argparse.ArgumentTypeError(f"must be at least {MIN_OPSET} (torch.onnx's exporter writes no older opset), "
                                         f"got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kornia-fn export-net", formatter_class=HelpFormatter,
        description="FNFilter's network (normalized keypoints and side inputs in, logits and weights out) to "
        "TorchScript or ONNX. See docs/deployment.md.",
    )
    parser.add_argument("legacy_weights", nargs="?", metavar="WEIGHTS",
                        help="deprecated: the weights as a first positional argument; use --pretrained")
    parser.add_argument("output", type=Path, help="the TorchScript file, or the folder of the ONNX stage graphs")
    parser.add_argument("--pretrained", default=None, metavar="NAME|PATH",
                        help="shipped weights by name ('any', 'sift') or a kornia_fn checkpoint path (default: any)")
    parser.add_argument("--format", choices=["onnx", "torchscript"], default="onnx", help="the output format")
    parser.add_argument("--example-n", type=_example_n, default=64,
                        help=f"correspondences of the example input, 8 to {MAX_EXAMPLE_N:,} (the graphs take any N)")
    parser.add_argument("--opset", type=_opset, default=None,
                        help=f"ONNX opset, {MIN_OPSET} or newer (default: torch.onnx's choice)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing file (or stage graphs)")
    return parser


def _check_output(args: argparse.Namespace) -> None:
    """The output checked before the weights are read: a TorchScript file, or a folder whose stage graphs
    (``stage*.onnx``: how many the weights have is not known yet) would be replaced only with ``--overwrite``."""
    if args.format == "torchscript":
        weights = args.pretrained or args.legacy_weights
        check_output_path(args.output, args.overwrite, inputs=[weights] if weights else ())
        return
    if args.output.exists() and not args.output.is_dir():
        raise OutputPathError(f"{args.output} is a file; give the folder to write the stage graphs into")
    for graph in sorted(args.output.glob("stage*.onnx")):
        check_output_path(graph, args.overwrite)
    check_output_path(args.output / "stage0.onnx", args.overwrite)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn export-net``; prints what it wrote as one JSON line, returns 0.

    An output that cannot be written (a folder for ``--format torchscript``, an existing file without
    ``--overwrite``, a read-only folder) is a usage error (exit status 2) before the weights are read; weights that
    cannot be used (a missing, truncated, crafted or foreign file, NaN weights) exit with one line naming the file.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if args.legacy_weights is not None:
        if args.pretrained is not None:
            parser.error("give the weights once: --pretrained NAME|PATH (the positional WEIGHTS is deprecated)")
        warnings.warn("kornia-fn export-net WEIGHTS OUTPUT is deprecated: use kornia-fn export-net OUTPUT "
                      "--pretrained WEIGHTS", FutureWarning, stacklevel=1)
    try:
        _check_output(args)
    except OutputPathError as error:
        parser.error(str(error))
    try:
        fn = FNFilter(pretrained=args.pretrained or args.legacy_weights or "any")
        if args.format == "torchscript":
            files = [save_torchscript(fn, args.output, args.example_n, args.overwrite)]
        else:
            files = export_onnx(fn, args.output, args.example_n, args.opset, args.overwrite)
    except (InputError, FileNotFoundError) as error:
        raise SystemExit(f"kornia-fn export-net: {error}") from None
    print(json.dumps({"format": args.format, "files": [str(p) for p in files], "side_info": list(fn.side_info),
                      "inputs": "xs (B, N, 4) keypoints normalized by K0, K1; side (B, N, S) in side_info order"}))
    return 0
