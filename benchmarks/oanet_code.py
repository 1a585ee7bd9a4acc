"""OANet's published network (https://github.com/zjhthu/OANet, MIT) from a checkout the user gives, for timing.

No OANet code is in this repository: :func:`load_oanet` imports ``core/oan.py`` from the user's checkout and
builds its ``OANet`` class with the published configuration (:data:`PUBLISHED_CONFIG`: ``core/config.py``'s
defaults, 128 channels, depth 12 = two stages of 6, 500 clusters, one iteration, no side channels) and random
weights, in evaluation mode::

    net = load_oanet("~/src/OANet").to(device)
    logits, e_hat = net({"xs": xs[:, None]})        # xs (B, N, 4) normalized [x0, y0, x1, y1]

``benchmarks/run.py --oanet-code PATH`` times it beside FN-Net (docs/performance.md).

Shims, applied in the loaded module only, never by editing the user's files:

- ``core/oan.py`` does ``from loss import batch_episym`` (a sibling module): ``core/`` is put at the front of
  ``sys.path`` while it is imported, and any modules of the same names already imported (``loss``, ``utils``, ...)
  are set aside and restored afterwards, so neither side sees the other's.
- ``batch_symeig`` (the eigenvectors of each pair's 9 x 9 matrix of the weighted eight-point) calls
  ``torch.symeig``, removed in torch 2.0, and moves its result back with ``.cuda()``, which fails on a CPU-only
  torch: it is replaced in the loaded module by the same loop (one matrix at a time, on the CPU, eigenvalues in
  ascending order, the upper triangle) with ``torch.linalg.eigh``, moving the result back to the input's device.
- ``OANBlock`` prints its width when built: that output is swallowed.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Union

import torch
from torch import nn

from kornia_fn.errors import InputError

__all__ = ["PUBLISHED_CONFIG", "load_oanet", "oan_file"]

#: ``core/config.py``'s defaults for the network (``use_ratio`` / ``use_mutual`` 0: no side channels).
PUBLISHED_CONFIG = {"net_channels": 128, "net_depth": 12, "clusters": 500, "iter_num": 1, "use_ratio": 0,
                    "use_mutual": 0}

_REPOSITORY = "https://github.com/zjhthu/OANet"


def oan_file(path: Union[str, Path]) -> Path:
    """``core/oan.py`` of the checkout at ``path`` (its root, its ``core`` folder or the file itself).

    Raises:
        InputError: the path does not exist, or holds no ``core/oan.py``.
    """
    given = Path(path).expanduser()
    if not given.exists():
        raise InputError(f"--oanet-code {given}: no such file or folder; give the root of a checkout of {_REPOSITORY} "
                         "(the folder that holds core/oan.py).")
    for candidate in (given / "core" / "oan.py", given / "oan.py", given):
        if candidate.is_file() and candidate.name == "oan.py":
            return candidate.resolve()
    raise InputError(f"--oanet-code {given}: it holds no core/oan.py (looked for {given / 'core' / 'oan.py'}); "
                     f"give the root of a checkout of {_REPOSITORY}.")


def _batch_symeig(X: torch.Tensor) -> torch.Tensor:
    """The published ``batch_symeig`` with ``torch.linalg.eigh`` for ``torch.symeig``, back on ``X``'s device."""
    matrices = X.cpu()
    vectors = torch.stack([torch.linalg.eigh(matrix, UPLO="U")[1] for matrix in matrices])
    return vectors.to(X.device)


@contextlib.contextmanager
def _sibling_imports(folder: Path):
    """``folder`` first on ``sys.path``, and its modules' names free in ``sys.modules``, only while inside."""
    names = {file.stem for file in folder.glob("*.py")}
    set_aside = {name: sys.modules.pop(name) for name in names if name in sys.modules}
    sys.path.insert(0, str(folder))
    try:
        yield
    finally:
        sys.path.remove(str(folder))
        for name in names:
            module = sys.modules.get(name)
            if module is not None and Path(getattr(module, "__file__", "") or "").parent == folder:
                del sys.modules[name]
        sys.modules.update(set_aside)


def _import(file: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location("oanet_published_oan", file)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    with _sibling_imports(file.parent):
        try:
            spec.loader.exec_module(module)
        except ImportError as error:
            missing = f" ({error.name}.py is not in {file.parent})" if error.name else ""
            raise InputError(f"--oanet-code: importing {file} failed: {error}{missing}. Give a complete checkout of "
                             f"{_REPOSITORY}.") from error
        except Exception as error:  # a syntax error or an older / newer torch API at import time
            raise InputError(f"--oanet-code: importing {file} failed: {type(error).__name__}: {error}") from error
    if not isinstance(getattr(module, "OANet", None), type):
        raise InputError(f"--oanet-code: {file} has no class OANet; give a checkout of {_REPOSITORY}.")
    if callable(getattr(module, "batch_symeig", None)):
        module.batch_symeig = _batch_symeig
    return module


def load_oanet(path: Union[str, Path], device: Union[str, torch.device] = "cpu") -> nn.Module:
    """OANet's published network from the checkout at ``path``: :data:`PUBLISHED_CONFIG`, random weights, eval mode.

    Args:
        path: the root of a checkout of zjhthu/OANet (or its ``core`` folder, or ``core/oan.py``).
        device: where the network goes.

    Returns:
        ``OANet(config)``; called on ``{"xs": (B, 1, N, 4)}`` it returns the logits and essential matrices per stage.

    Raises:
        InputError: ``path`` has no ``core/oan.py``, it does not import, has no ``OANet`` or does not take the
        published configuration; the message names the file.
    """
    file = oan_file(path)
    module = _import(file)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            net = module.OANet(SimpleNamespace(**PUBLISHED_CONFIG))
    except Exception as error:
        raise InputError(f"--oanet-code: {file}: OANet(config) with the published config {PUBLISHED_CONFIG} failed: "
                         f"{type(error).__name__}: {error}") from error
    return net.to(device).eval()
