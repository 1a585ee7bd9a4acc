"""The command-line tools of ``kornia-fn``, one module each, each with ``main(argv) -> int``.

- :mod:`~kornia_fn.tools.match`: two images in, FNFilter's relative pose out.
- :mod:`~kornia_fn.tools.dump`: calibrated images to an OANet-format HDF5 file.
- :mod:`~kornia_fn.tools.evaluate`: checkpoints and robust estimators side by side on one OANet-format file.
- :mod:`~kornia_fn.tools.demo`: FNFilter on fresh synthetic pairs.
- :mod:`~kornia_fn.tools.generate`: synthetic pairs in OANet's HDF5 layout.
- :mod:`~kornia_fn.tools.export_net`: the network to TorchScript or ONNX.
"""

import argparse
import sys
import time

__all__ = ["Stages", "positive_int"]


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


def positive_int(text: str) -> int:
    """An ``argparse`` type: an integer of at least 1 (``--pairs 0`` or ``-3`` is a usage error, before any work).

    Example:
        >>> positive_int("3")
        3
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value
