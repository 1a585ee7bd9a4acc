"""``kornia-fn export``: a ``kornia-fn fit`` checkpoint to a ``kornia_fn`` checkpoint that
``FNFilter(pretrained=...)`` loads."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Optional, Sequence

import torch

from kornia_fn.data.oanet import filter_side_info
from kornia_fn.model import FNNet
from kornia_fn.pretrained import save_checkpoint

__all__ = ["export_lightning_checkpoint", "main"]

#: The prefix of the network's weights in :class:`kornia_fn_training.module.FNNetModule`'s state dict.
NET_PREFIX = "net."


def export_lightning_checkpoint(checkpoint: Path, output: Path, half: bool = False, **meta: Any) -> None:
    """Convert a ``kornia-fn fit`` checkpoint (the user's own, trusted file) into a ``kornia_fn`` checkpoint.

    The network is rebuilt from the configuration :class:`~kornia_fn_training.module.FNNetModule` stores in every
    checkpoint (``net_config``) and given the checkpoint's weights.

    Args:
        checkpoint: a checkpoint written by ``kornia-fn fit`` with an ``FNNetModule``.
        output: the ``kornia_fn`` checkpoint to write.
        half: store the weights in float16.
        **meta: more entries for the checkpoint's ``meta``.

    Raises:
        SystemExit: ``checkpoint`` is missing or was not written by an ``FNNetModule``.
    """
    if not checkpoint.is_file():
        raise SystemExit(f"kornia-fn export: no checkpoint at {checkpoint}")
    content = torch.load(checkpoint, map_location="cpu", weights_only=False)
    if "net_config" not in content:
        raise SystemExit(f"kornia-fn export: {checkpoint} was not written by FNNetModule (no 'net_config' entry)")
    net = FNNet(**content["net_config"])
    net.load_state_dict({k[len(NET_PREFIX):]: v for k, v in content["state_dict"].items() if k.startswith(NET_PREFIX)})
    hparams = json.loads(json.dumps(dict(content.get("hyper_parameters", {})), default=str))
    hparams["net"] = dict(content["net_config"])
    side_info = filter_side_info(content.get("hyper_parameters", {}).get("side_info", ()))
    save_checkpoint(output, net, side_info=side_info, half=half, source=str(checkpoint), hparams=hparams, **meta)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kornia-fn export", description=__doc__)
    parser.add_argument("checkpoint", type=Path, help="a checkpoint written by `kornia-fn fit`")
    parser.add_argument("output", type=Path, help="the kornia_fn checkpoint to write")
    parser.add_argument("--half", action="store_true", help="store the weights in float16")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn export``; returns 0."""
    args = _parser().parse_args(argv)
    export_lightning_checkpoint(args.checkpoint, args.output, half=args.half)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
