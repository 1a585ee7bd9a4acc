"""``kornia-fn export``: a ``kornia-fn fit`` checkpoint to a ``kornia_fn`` checkpoint that
``FNFilter(pretrained=...)`` loads.

The checkpoint is loaded with ``torch.load(..., weights_only=True)``: only tensors and plain data are built, so a
file whose pickle would run code is refused, never executed. The network is rebuilt from the configuration the
fit module stored in the checkpoint, then given its weights:

- :class:`~kornia_fn_training.module.FNNetModule`: the FN-Net itself (``net_config``, weights under ``net.``);
- :class:`~kornia_fn_training.finetuning.FinetuneModule`: the FN-Net of its filter (``net_config`` and
  ``filter_side_info``, weights under ``pipeline.fn_filter.model.``; a checkpoint from before these entries is
  rebuilt from its hyper-parameters ``filter_checkpoint`` / ``filter_kwargs``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Optional, Sequence, Union

from kornia_fn.atomic import check_output_path
from kornia_fn.data.oanet import filter_side_info
from kornia_fn.errors import InputError
from kornia_fn.model import FNNet
from kornia_fn.pretrained import CheckpointReadError, load_torch_file, non_finite_entries, save_checkpoint
from kornia_fn.tools import HelpFormatter

__all__ = ["export_lightning_checkpoint", "main"]

#: The prefix of the network's weights in :class:`kornia_fn_training.module.FNNetModule`'s state dict.
NET_PREFIX = "net."
#: The prefix of the filter's network in :class:`kornia_fn_training.finetuning.FinetuneModule`'s state dict.
FINETUNE_NET_PREFIX = "pipeline.fn_filter.model."


def _not_a_fit_checkpoint(path: Path, reason: str) -> InputError:
    return InputError(f"not a kornia-fn fit checkpoint: {path} ({reason})")


def _read_fit_checkpoint(path: Path) -> dict[str, Any]:
    try:
        content = load_torch_file(path, "kornia-fn fit checkpoint")
    except CheckpointReadError as error:
        if error.truncated:
            raise
        raise _not_a_fit_checkpoint(path, error.reason) from None
    if not isinstance(content, dict) or not isinstance(content.get("state_dict"), dict):
        raise _not_a_fit_checkpoint(path, "no Lightning 'state_dict'")
    if content.get("format") is not None:
        raise _not_a_fit_checkpoint(path, f"it is a {content['format']!r} file, already exported")
    return content


def _finetune_network(content: dict[str, Any]) -> tuple[dict[str, Any], tuple[str, ...]]:
    """The FN-Net configuration and side information of a FinetuneModule checkpoint."""
    if "net_config" in content:
        return dict(content["net_config"]), tuple(content.get("filter_side_info", ()))
    from kornia_fn_training.finetuning import build_filter

    hparams = content.get("hyper_parameters", {})
    fn = build_filter(hparams.get("filter_checkpoint"), hparams.get("filter_kwargs"))
    return dict(fn.model.config), tuple(fn.side_info)


def _network(content: dict[str, Any], path: Path) -> tuple[dict[str, Any], str, tuple[str, ...]]:
    """``(FNNet config, prefix of its weights, FNFilter side information)`` of a fit checkpoint."""
    keys = content["state_dict"].keys()
    if any(key.startswith(FINETUNE_NET_PREFIX) for key in keys):
        config, side_info = _finetune_network(content)
        return config, FINETUNE_NET_PREFIX, side_info
    if "net_config" in content and any(key.startswith(NET_PREFIX) for key in keys):
        side_info = filter_side_info(content.get("hyper_parameters", {}).get("side_info", ()))
        return dict(content["net_config"]), NET_PREFIX, side_info
    raise _not_a_fit_checkpoint(path, "written by neither FNNetModule nor FinetuneModule: no 'net_config' entry "
                                      "and no FN-Net weights")


def export_lightning_checkpoint(checkpoint: Union[str, Path], output: Union[str, Path], half: bool = False, overwrite: bool = False,
                                **meta: Any) -> None:
    """Convert a ``kornia-fn fit`` checkpoint into a ``kornia_fn`` checkpoint, atomically.

    Args:
        checkpoint: a checkpoint written by ``kornia-fn fit`` with an ``FNNetModule`` or a ``FinetuneModule``.
        output: the ``kornia_fn`` checkpoint to write.
        half: store the weights in float16.
        overwrite: replace an existing file at ``output``.
        **meta: more entries for the checkpoint's ``meta``.

    Raises:
        OutputPathError: ``output`` is a folder, is ``checkpoint`` (under any spelling: a symlink, a hard link), or
            exists and ``overwrite`` is False (checked first).
        FileNotFoundError: no file at ``checkpoint``.
        CheckpointReadError: ``checkpoint`` is empty or truncated.
        InputError: ``checkpoint`` is not a ``kornia-fn fit`` checkpoint (a foreign file, one whose pickle would
            run code, an already exported one) or its weights do not fit its configuration.
    """
    checkpoint, output = Path(checkpoint), Path(output)  # str paths as well
    check_output_path(output, overwrite, inputs=[checkpoint])
    content = _read_fit_checkpoint(checkpoint)
    config, prefix, side_info = _network(content, checkpoint)
    try:
        net = FNNet(**config)
        net.load_state_dict({k[len(prefix):]: v for k, v in content["state_dict"].items() if k.startswith(prefix)})
    except (TypeError, RuntimeError) as error:
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        detail = "; ".join(lines[:3]) + (f"; ... ({len(lines) - 3} more)" if len(lines) > 3 else "")
        raise InputError(f"{checkpoint}: the stored configuration does not fit the weights ({detail})") from None
    bad = non_finite_entries(net.state_dict())
    if bad:
        raise InputError(f"{checkpoint}: NaN or inf in {bad[:5]}{' ...' if len(bad) > 5 else ''} (a diverged run): "
                         "export a checkpoint from before it")
    hparams = json.loads(json.dumps(dict(content.get("hyper_parameters", {})), default=str))
    hparams["net"] = config
    save_checkpoint(output, net, side_info=side_info, half=half, overwrite=overwrite, source=str(checkpoint),
                    hparams=hparams, **meta)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kornia-fn export", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("checkpoint", type=Path, help="a checkpoint written by `kornia-fn fit`")
    parser.add_argument("output", type=Path, help="the kornia_fn checkpoint to write")
    parser.add_argument("--half", action="store_true", help="store the weights in float16")
    parser.add_argument("--overwrite", action="store_true", help="replace OUTPUT if it exists")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn export``; returns 0, or exits with the error's message."""
    args = _parser().parse_args(argv)
    try:
        export_lightning_checkpoint(args.checkpoint, args.output, half=args.half, overwrite=args.overwrite)
    except (InputError, FileNotFoundError) as error:
        raise SystemExit(f"kornia-fn export: {error}") from None
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
