"""Checkpoints of FNFilter: saving, loading (``weights_only=True``) and the weights shipped in the package."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Union

import torch

from ..model import FNNet

__all__ = ["SHIPPED_WEIGHTS", "load_checkpoint", "save_checkpoint"]

#: The checkpoint ``FNFilter(pretrained=True)`` loads.
SHIPPED_WEIGHTS = Path(__file__).with_name("fn_net_synthetic.pt")

FORMAT = "kornia_fn.checkpoint.v1"


def save_checkpoint(path: Union[str, Path], model: FNNet, side_info: tuple[str, ...] = (), half: bool = False, **meta: Any) -> None:
    """Write ``model``'s configuration and weights (optionally stored in float16) to ``path``."""
    state = {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone() for k, v in model.state_dict().items()}
    torch.save({"format": FORMAT, "config": dict(model.config), "side_info": list(side_info), "state_dict": state, "meta": meta}, path)


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"FNFilter checkpoint not found: {path}")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for a corrupt or foreign file
        raise ValueError(f"FNFilter checkpoint {path} could not be read ({type(error).__name__}: {error}).") from error
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != FORMAT:
        raise ValueError(
            f"FNFilter checkpoint {path} is not a kornia_fn checkpoint (expected format {FORMAT!r}); "
            "export a Lightning checkpoint with `kornia-fn export`."
        )
    for key in ("config", "state_dict"):
        if key not in checkpoint:
            raise ValueError(f"FNFilter checkpoint {path} has no {key!r} entry.")
    return checkpoint


def load_checkpoint(pretrained: Union[bool, str, Path]) -> tuple[FNNet, tuple[str, ...]]:
    """The network and side information of a checkpoint; ``True`` means :data:`SHIPPED_WEIGHTS`."""
    if pretrained is True:
        if not SHIPPED_WEIGHTS.is_file():
            raise FileNotFoundError(
                f"FNFilter(pretrained=True): no shipped weights at {SHIPPED_WEIGHTS}; "
                "train some with `kornia-fn fit` and pass the checkpoint path."
            )
        path = SHIPPED_WEIGHTS
    else:
        path = Path(pretrained)
    checkpoint = _read(path)
    try:
        model = FNNet(**checkpoint["config"])
    except TypeError as error:
        raise ValueError(f"FNFilter checkpoint {path} has an invalid config: {error}") from error
    state = {k: v.float() if v.is_floating_point() else v for k, v in checkpoint["state_dict"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as error:
        raise ValueError(f"FNFilter checkpoint {path} does not match its config: {error}") from error
    return model, tuple(checkpoint.get("side_info", ()))
