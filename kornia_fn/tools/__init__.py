"""The command-line tools of ``kornia-fn``, one module each, each with ``main(argv) -> int``.

- :mod:`~kornia_fn.tools.cli`: the ``kornia-fn`` command, which dispatches to the tools below (and, lazily, to
  Lightning's CLI for ``fit`` / ``validate`` / ``test`` / ``predict``).
- :mod:`~kornia_fn.tools.match`: two images in, FNFilter's relative pose out; or a folder of images with a pair
  list (:mod:`~kornia_fn.tools.match_collection`), one resumable results file out; what both share is in
  :mod:`~kornia_fn.tools.common`.
- :mod:`~kornia_fn.tools.dump`: calibrated images to an OANet-format HDF5 file.
- :mod:`~kornia_fn.tools.evaluate`: checkpoints and robust estimators side by side on one OANet-format file.
- :mod:`~kornia_fn.tools.demo`: FNFilter on fresh synthetic pairs.
- :mod:`~kornia_fn.tools.generate`: synthetic pairs in OANet's HDF5 layout.
- :mod:`~kornia_fn.tools.export_net`: the network to TorchScript or ONNX.

The helpers here are shared by the tools: :func:`positive_int` for ``argparse``, :class:`Stages` for progress
lines, and the ``--device`` / ``--precision`` options of ``match``, ``evaluate`` and ``demo`` (:func:`add_device_arguments`,
:func:`resolve_device`, :func:`autocast_dtype`, :func:`network_autocast`).
"""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
import time
from typing import TYPE_CHECKING, Any, ContextManager, Mapping, Optional

from kornia_fn.errors import InputError

if TYPE_CHECKING:  # torch is imported by the functions that need it, so `kornia-fn --help` stays quick
    import torch

__all__ = ["DEFAULT_MAX_SIZE", "DEFAULT_NUM_FEATURES", "DEVICES", "PERCENT_UNITS", "PRECISIONS", "HelpFormatter", "Stages", "add_device_arguments", "autocast_dtype",
           "device_and_precision", "in_percent", "max_size_argument", "network_autocast", "parse_int", "plain_text",
           "positive_int", "resolve_device"]

#: The choices of ``--device``: ``auto`` is ``cuda`` when a GPU is visible, else ``cpu``.
DEVICES = ("auto", "cpu", "cuda")
#: The choices of ``--precision``: float32, ``torch.autocast`` to bfloat16, ``torch.autocast`` to float16 (CUDA).
PRECISIONS = ("32", "bf16", "16")


#: The unit label of the summaries the tools write (JSON and tables alike): shares in percent.
PERCENT_UNITS = ("mAP@k, AUC@k, acc@k, failure_rate, precision, recall, f_score: percent; median_error, errors: "
                 "degrees; ms_per_pair: milliseconds")
_PERCENT_PREFIXES, _PERCENT_KEYS = ("mAP@", "AUC@", "acc@"), ("failure_rate", "precision", "recall", "f_score")


def in_percent(summary: "Mapping[str, Any]", digits: int = 2) -> dict:
    """A summary of :func:`kornia_fn.metrics.evaluate_poses` (and precision / recall) with its shares in percent,
    rounded to ``digits``, and a ``units`` entry (:data:`PERCENT_UNITS`); the other values as they are.

    Example:
        >>> out = in_percent({"mAP@5": 0.25, "recall": 0.5, "median_error": 3.2})
        >>> out["mAP@5"], out["recall"], out["median_error"], out["units"].split(":")[1]
        (25.0, 50.0, 3.2, ' percent; median_error, errors')
    """
    out = {key: round(100 * value, digits) if key.startswith(_PERCENT_PREFIXES) or key in _PERCENT_KEYS else value
           for key, value in summary.items()}
    return {**out, "units": PERCENT_UNITS}


#: reST roles (``:mod:`~a.b```), literals (````x````) and ``.. directive::`` lines of docstrings used as descriptions.
_REST_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")
_REST_LITERAL = re.compile(r"``([^`]+)``")
_REST_DIRECTIVE = re.compile(r"^\s*\.\. .*$\n?", re.MULTILINE)


def plain_text(text: str) -> str:
    """A docstring without its reST markup, for ``--help``: roles keep their target, literals their text.

    Example:
        >>> plain_text("uses :func:`~kornia_fn.ransac.guided_ransac` and ``--post``")
        'uses kornia_fn.ransac.guided_ransac and --post'
    """
    return _REST_LITERAL.sub(r"\1", _REST_ROLE.sub(r"\1", _REST_DIRECTIVE.sub("", text)))


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """The ``formatter_class`` of every tool: the description as written (without reST), each default shown.

    Options whose default is ``None`` or ``False`` (unset, a flag) show none; their help says what unset means.

    Example:
        >>> parser = argparse.ArgumentParser(prog="tool", description="runs ``x``", formatter_class=HelpFormatter)
        >>> _ = parser.add_argument("--pairs", type=int, default=8, help="pairs to run")
        >>> "pairs to run (default: 8)" in parser.format_help(), "runs x" in parser.format_help()
        (True, True)
    """

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return super()._fill_text(plain_text(text), width, indent)

    def _get_help_string(self, action: argparse.Action) -> Optional[str]:
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


class Stages:
    """A tool's progress on stderr: one line per stage, with the seconds since the tool started.

    Args:
        tool: the name the lines start with, e.g. ``"kornia-fn match"``.
        enabled: ``False`` prints nothing.

    Example:
        >>> stages = Stages("kornia-fn demo", enabled=False)
        >>> stages("generating pairs")
    """

    def __init__(self, tool: str, enabled: bool = True) -> None:
        self.tool, self.enabled, self.start = tool, enabled, time.perf_counter()

    def __call__(self, message: str) -> None:
        if self.enabled:
            print(f"{self.tool}: [{time.perf_counter() - self.start:5.1f} s] {message}", file=sys.stderr, flush=True)


def parse_int(text: str, expected: str) -> int:
    """``text`` as an integer for an ``argparse`` type; anything else is the usage error "expected ``expected``".

    Example:
        >>> parse_int("-1", "-1 or a count")
        -1
    """
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def positive_int(text: str) -> int:
    """An ``argparse`` type: an integer of at least 1 (``--pairs 0`` or ``-3`` is a usage error, before any work).

    Example:
        >>> positive_int("3")
        3
    """
    value = parse_int(text, "a positive integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


#: ``--max-size`` of ``kornia-fn match`` and ``reconstruct`` unless given: the larger image side in pixels, as matchers
#: are usually run (an 8000 x 8000 pair at full size took 3 min and 15.5 GB). ``--max-size none`` lifts it, with a
#: warning.
DEFAULT_MAX_SIZE = 1600
#: ``--num-features`` unless given: keypoints per image (OANet's SIFT 2000).
DEFAULT_NUM_FEATURES = 2000


def max_size_argument(text: str) -> Optional[int]:
    """An ``argparse`` type for ``--max-size``: a positive integer, or ``none`` (full size).

    Example:
        >>> max_size_argument("800"), max_size_argument("none")
        (800, None)
    """
    return None if text.strip().lower() in ("none", "full") else positive_int(text)


def seed_int(text: str) -> int:
    """An ``argparse`` type for a seed of NumPy's or torch's generators: an integer of at least 0.

    Example:
        >>> seed_int("0")
        0
    """
    value = parse_int(text, "an integer of at least 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {value}")
    return value


def add_device_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--device {auto,cpu,cuda}`` (default ``auto``) and ``--precision {32,bf16,16}`` (default ``32``)."""
    parser.add_argument("--device", choices=DEVICES, default="auto",
                        help="where the network (and FNFilter's guided RANSAC) runs: cpu, cuda, or auto "
                             "(cuda when a GPU is visible, else cpu)")
    parser.add_argument("--precision", choices=PRECISIONS, default="32",
                        help="the network's precision: 32 (float32), bf16 (torch.autocast to bfloat16) or "
                             "16 (autocast to float16, CUDA only); the geometry always runs in float32 or float64")


def _no_cuda_reason() -> str:
    import torch

    if torch.version.cuda is None:
        return f"this torch build ({torch.__version__}) has no CUDA support"
    return "no CUDA GPU is visible (check CUDA_VISIBLE_DEVICES and the driver)"


def resolve_device(name: str) -> "torch.device":
    """The device of ``--device``: ``auto`` picks ``cuda`` when available.

    Args:
        name: one of :data:`DEVICES`.

    Returns:
        A :class:`torch.device`.

    Raises:
        InputError: an unknown name, or ``cuda`` asked for where CUDA is not available (the message says why).

    Example:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    import torch

    if name not in DEVICES:
        raise InputError(f"--device: unknown device {name!r}; choose from {list(DEVICES)}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device cuda: CUDA is not available: {_no_cuda_reason()}; use --device cpu (or auto)")
    return torch.device(name)


def autocast_dtype(precision: str, device: "torch.device") -> Optional["torch.dtype"]:
    """The autocast dtype of ``--precision`` on ``device``; ``None`` for float32 (no autocast).

    Args:
        precision: one of :data:`PRECISIONS`.
        device: the device the network runs on.

    Returns:
        ``None``, ``torch.bfloat16`` or ``torch.float16``.

    Raises:
        InputError: an unknown precision, ``16`` on a CPU (float16 autocast is a CUDA feature here), or ``bf16`` on
            a GPU without bfloat16 support.

    Example:
        >>> import torch
        >>> autocast_dtype("bf16", torch.device("cpu"))
        torch.bfloat16
        >>> autocast_dtype("16", torch.device("cpu"))
        Traceback (most recent call last):
        ...
        kornia_fn.errors.InputError: --precision 16 (float16 autocast) needs --device cuda...
    """
    import torch

    if precision not in PRECISIONS:
        raise InputError(f"--precision: unknown precision {precision!r}; choose from {list(PRECISIONS)}")
    if precision == "32":
        return None
    if precision == "16":
        if device.type != "cuda":
            raise InputError(f"--precision 16 (float16 autocast) needs --device cuda, and the network runs on "
                             f"{device.type}; on a CPU use --precision bf16 or 32")
        return torch.float16
    if device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise InputError("--precision bf16: this GPU does not support bfloat16; use --precision 16 or 32")
    return torch.bfloat16


def device_and_precision(args: argparse.Namespace) -> tuple["torch.device", Optional["torch.dtype"]]:
    """The device and autocast dtype of the parsed ``--device`` / ``--precision`` (:func:`add_device_arguments`).

    Raises:
        InputError: CUDA asked for and not available, or a precision the device cannot run.
    """
    device = resolve_device(args.device)
    return device, autocast_dtype(args.precision, device)


def network_autocast(device: "torch.device", dtype: Optional["torch.dtype"]) -> ContextManager:
    """``torch.autocast(device.type, dtype)`` around a network call, or nothing for ``dtype=None`` (float32).

    FNFilter and FNNet run their geometry (eight-point, guided RANSAC, residuals) outside autocast themselves;
    put only the network call under this context.

    Example:
        >>> import torch
        >>> with network_autocast(torch.device("cpu"), None):
        ...     (torch.ones(2, 2) @ torch.ones(2, 2)).dtype
        torch.float32
    """
    if dtype is None:
        return contextlib.nullcontext()
    import torch

    return torch.autocast(device.type, dtype=dtype)
