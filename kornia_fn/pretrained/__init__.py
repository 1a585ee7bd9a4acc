"""Checkpoints of FNFilter: saving, loading (``weights_only=True``) and the weights shipped in the package."""

from __future__ import annotations

import os
import pickle
import pickletools
import re
import zipfile
from pathlib import Path
from typing import Any, Union

import torch

from ..atomic import atomic_output
from ..checks import check_network_config
from ..errors import InputError, InputTypeError
from ..model import FNNet

__all__ = [
    "CheckpointContentError",
    "CheckpointReadError",
    "DEFAULT_WEIGHTS",
    "PRETRAINED_WEIGHTS",
    "load_checkpoint",
    "load_torch_file",
    "non_finite_entries",
    "pretrained_path",
    "save_checkpoint",
]

#: The weights shipped in the package, by name: ``FNFilter(pretrained=NAME)``. Each has a card beside it.
PRETRAINED_WEIGHTS = {
    "any": Path(__file__).with_name("fn_net_any.pt"),  # coordinates only: the output of every matcher
    "sift": Path(__file__).with_name("fn_net_sift.pt"),  # + SIFT's Lowe ratio and mutual-nearest flag
}

#: What ``FNFilter(pretrained=True)`` loads.
DEFAULT_WEIGHTS = "any"

FORMAT = "kornia_fn.checkpoint.v1"


def save_checkpoint(path: Union[str, Path], model: FNNet, side_info: tuple[str, ...] = (), half: bool = False,
                    overwrite: bool = False, **meta: Any) -> None:
    """Write ``model``'s configuration and weights (optionally stored in float16) to ``path``, atomically.

    Args:
        path: the checkpoint file.
        model: the network.
        side_info: the :class:`~kornia_fn.FNFilter` names of its side inputs, in order.
        half: store floating-point weights in float16.
        overwrite: replace an existing file at ``path``.
        **meta: free entries (plain data) stored under ``meta``.

    Raises:
        OutputPathError: ``path`` is a folder, or exists and ``overwrite`` is False.
    """
    state = {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone() for k, v in model.state_dict().items()}
    content = {"format": FORMAT, "config": dict(model.config), "side_info": list(side_info), "state_dict": state, "meta": meta}
    with atomic_output(path, overwrite) as temporary:
        torch.save(content, temporary)


class CheckpointReadError(InputError):
    """A checkpoint file that torch cannot load safely: empty or cut short (``truncated`` is True), refused because
    loading it would run code, or not a torch file at all. The message names the file; ``reason`` says what is
    wrong without it."""

    def __init__(self, path: Path, what: str, reason: str, truncated: bool) -> None:
        super().__init__(f"{what} {path} {reason}.")
        self.reason = reason
        self.truncated = truncated


class CheckpointContentError(InputError):
    """A file that loads but is not a usable FNFilter checkpoint: another format, a missing entry, a bad config,
    weights of the wrong dtype or shape, NaN or inf weights. The message names the file. An
    :class:`~kornia_fn.errors.InputError`, hence a ``ValueError``."""


def _pickle_globals(path: Path) -> list[str]:
    """The callables a plain (not zipped) pickle file names, read from its opcodes without running them; none for
    a file that is not one whole pickle."""
    try:
        with path.open("rb") as file:
            strings: list[str] = []
            names = []
            for opcode, argument, _ in pickletools.genops(file):
                if opcode.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE"):
                    strings.append(str(argument))
                elif opcode.name == "GLOBAL":
                    names.append(str(argument).replace(" ", "."))
                elif opcode.name == "STACK_GLOBAL" and len(strings) >= 2:
                    names.append(f"{strings[-2]}.{strings[-1]}")
            return names
    except Exception:  # not a pickle, or cut short: the caller says so
        return []


def _cut_short(path: Path) -> bool:
    """Whether ``path`` starts like torch's zip archive but lacks the archive's end: a truncated copy."""
    with path.open("rb") as file:
        head = file.read(4)
    return b"PK\x03\x04".startswith(head) and not zipfile.is_zipfile(path)


def _first_sentence(error: Exception) -> str:
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text.split('. ')[0].rstrip('.')}"


def _folder_reason(path: Path) -> str:
    """Why a folder is no checkpoint, naming the checkpoint files it holds."""
    try:
        files = sorted(entry.name for entry in path.iterdir() if entry.suffix in (".pt", ".ckpt") and entry.is_file())
    except OSError:
        files = []
    held = f"; it holds {', '.join(files[:5])}{' ...' if len(files) > 5 else ''}" if files else ""
    return f"is a folder, not a file: pass the checkpoint file itself (a .pt or .ckpt file){held}"


def load_torch_file(path: Path, what: str) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU, with errors that name the file and say what is wrong.

    Only tensors and plain data (dicts, lists, strings, numbers) are built: a file whose pickle would run code is
    refused, never executed.

    Args:
        path: the file.
        what: what the file should be, for the messages (e.g. ``"FNFilter checkpoint"``).

    Returns:
        The loaded content.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointReadError: ``path`` is a folder; the file is empty or truncated, would run code, or is not a
            torch file.

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "x.pt"
        >>> torch.save({"w": torch.ones(2)}, path)
        >>> load_torch_file(path, "test file")["w"].tolist()
        [1.0, 1.0]
    """
    if path.is_dir():
        raise CheckpointReadError(path, what, _folder_reason(path), truncated=False)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    if path.stat().st_size == 0:
        raise CheckpointReadError(path, what, "is empty (0 bytes): the file is truncated", truncated=True)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for a corrupt or foreign file
        cause = error
    forbidden = re.search(r"Unsupported global: GLOBAL (\S+)", str(cause))
    if isinstance(cause, pickle.UnpicklingError) and forbidden:
        raise CheckpointReadError(path, what, "could not be read safely and is refused: loading it would run code or "
                                  f"build objects other than tensors and plain data ({forbidden.group(1)})",
                                  truncated=False) from None
    called = _pickle_globals(path)
    if called:
        raise CheckpointReadError(path, what, "is refused: it is a pickle that would run code when loaded (it calls "
                                  f"{', '.join(sorted(set(called))[:3])}), not a torch file of tensors and plain data",
                                  truncated=False) from None
    if _cut_short(path):
        raise CheckpointReadError(path, what, "could not be read: the file is truncated (an interrupted copy or "
                                  f"download) ({_first_sentence(cause)})", truncated=True) from cause
    raise CheckpointReadError(path, what, "could not be read: it is not a torch file of tensors and plain data",
                              truncated=False) from cause


def _read(path: Path) -> dict[str, Any]:
    checkpoint = load_torch_file(path, "FNFilter checkpoint")
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != FORMAT:
        raise CheckpointContentError(
            f"FNFilter checkpoint {path} is not a kornia_fn checkpoint (expected format {FORMAT!r}); "
            "export a Lightning checkpoint with `kornia-fn export`."
        )
    for key in ("config", "state_dict"):
        if key not in checkpoint:
            raise CheckpointContentError(f"FNFilter checkpoint {path} has no {key!r} entry.")
    return checkpoint


def pretrained_path(pretrained: Union[bool, str, Path]) -> Path:
    """The file of ``pretrained``: ``True`` (:data:`DEFAULT_WEIGHTS`), a name of :data:`PRETRAINED_WEIGHTS` or a path.

    Example:
        >>> pretrained_path("sift").name
        'fn_net_sift.pt'
    """
    if pretrained is True:
        pretrained = DEFAULT_WEIGHTS
    if isinstance(pretrained, str) and pretrained in PRETRAINED_WEIGHTS:
        path = PRETRAINED_WEIGHTS[pretrained]
        if not path.is_file():
            raise FileNotFoundError(f"FNFilter(pretrained={pretrained!r}): the shipped weights {path} are missing from the package.")
        return path
    if isinstance(pretrained, bool) or not isinstance(pretrained, (str, os.PathLike)):
        raise InputTypeError(
            f"FNFilter: pretrained must be False, True, a name of the shipped weights {sorted(PRETRAINED_WEIGHTS)} "
            f"or a checkpoint path, got {pretrained!r}."
        )
    if not str(pretrained).strip():
        raise InputError(f"FNFilter: pretrained is an empty path {str(pretrained)!r}; pass a name of the shipped "
                         f"weights {sorted(PRETRAINED_WEIGHTS)} or a checkpoint path.")
    path = Path(pretrained)
    if not path.suffix and not path.exists():
        raise InputError(
            f"FNFilter: unknown pretrained weights {str(pretrained)!r}; the shipped ones are "
            f"{sorted(PRETRAINED_WEIGHTS)}, or pass a checkpoint path."
        )
    return path


def _checked_state(state: Any, model: FNNet, path: Path) -> dict[str, torch.Tensor]:
    """The checkpoint's state_dict in float32: tensors whose kind (floating point or integer) is the network's,
    all finite."""
    if not isinstance(state, dict) or not all(isinstance(value, torch.Tensor) for value in state.values()):
        raise CheckpointContentError(f"FNFilter checkpoint {path}: 'state_dict' must be a dict of tensors, got "
                                     f"{type(state).__name__}.")
    expected = model.state_dict()
    wrong = [f"{key} ({value.dtype}, the network's is {expected[key].dtype})" for key, value in state.items()
             if key in expected and value.is_floating_point() != expected[key].is_floating_point()]
    if wrong:
        raise CheckpointContentError(f"FNFilter checkpoint {path} holds weights of the wrong dtype: "
                                     f"{wrong[:3]}{' ...' if len(wrong) > 3 else ''}; loading them would cast them.")
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    bad = non_finite_entries(state)
    if bad:
        raise CheckpointContentError(
            f"FNFilter checkpoint {path} holds NaN or inf weights in {bad[:5]}{' ...' if len(bad) > 5 else ''}.")
    return state


def non_finite_entries(state: dict[str, torch.Tensor]) -> list[str]:
    """The names of a state dict's floating-point tensors that hold NaN or inf.

    Example:
        >>> non_finite_entries({"w": torch.ones(2), "b": torch.tensor([float("nan")]), "n": torch.tensor(3)})
        ['b']
    """
    return [key for key, value in state.items() if value.is_floating_point() and not bool(torch.isfinite(value).all())]


def load_checkpoint(pretrained: Union[bool, str, Path]) -> tuple[FNNet, tuple[str, ...]]:
    """The network and side information of a checkpoint named as :func:`pretrained_path` resolves it."""
    path = pretrained_path(pretrained)
    checkpoint = _read(path)
    config = checkpoint["config"]
    if not isinstance(config, dict):
        raise CheckpointContentError(f"FNFilter checkpoint {path}: 'config' must be a dict, got {type(config).__name__}.")
    check_network_config(config, f"FNFilter checkpoint {path}")
    try:
        model = FNNet(**config)
    except (TypeError, ValueError) as error:
        raise CheckpointContentError(f"FNFilter checkpoint {path} has an invalid config: {error}") from error
    state = _checked_state(checkpoint["state_dict"], model, path)
    try:
        model.load_state_dict(state)
    except RuntimeError as error:
        raise CheckpointContentError(f"FNFilter checkpoint {path} does not match its config: {error}") from error
    return model, tuple(checkpoint.get("side_info", ()))
