"""Lightning's subcommands of ``kornia-fn`` (``fit``, ``validate``, ``test``, ``predict``): the shipped configs found
by name, then :class:`lightning.pytorch.cli.LightningCLI`. The ``kornia-fn`` command itself is
:mod:`kornia_fn.tools.cli`, which imports this module only for those subcommands.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Optional, Sequence

import lightning as L
from lightning.fabric.plugins import TorchCheckpointIO
from lightning.pytorch.cli import LightningCLI

from kornia_fn_training.resumable import AtomicCheckpointIO

__all__ = ["CONFIG_DIR", "lightning_main", "resolve_config", "shipped_configs"]

#: The configs shipped inside the package (``training/configs`` in a checkout, ``kornia_fn_training/configs`` in a
#: wheel): ``-c NAME`` picks ``NAME.yaml`` here when no file ``NAME`` exists.
CONFIG_DIR = Path(__file__).resolve().with_name("configs")


def shipped_configs() -> dict[str, Path]:
    """The configs shipped in the package, by name (file name without ``.yaml``).

    Example:
        >>> sorted(shipped_configs())[:2]
        ['finetune', 'shipped']
    """
    return {path.stem: path for path in sorted(CONFIG_DIR.glob("*.yaml"))}


def resolve_config(value: str) -> str:
    """The file of ``-c VALUE``: an existing path as given, else the shipped config named ``VALUE``.

    ``synthetic``, ``synthetic.yaml`` and, outside a checkout, ``training/configs/synthetic.yaml`` all name the
    shipped ``synthetic.yaml``; an existing file always wins, so a checkout's (or your own) file is read as is.

    Raises:
        SystemExit: no such file and no shipped config of that name; the message lists the shipped names.

    Example:
        >>> Path(resolve_config("synthetic")).name
        'synthetic.yaml'
    """
    path = Path(value)
    if path.is_file() or any(c in value for c in ":{\n"):  # a file, or an inline YAML string (jsonargparse's)
        return value
    shipped = shipped_configs()
    name = path.stem if path.suffix in (".yaml", ".yml") else path.name
    checkout_path = path.parent.as_posix() in (".", "training/configs")
    if checkout_path and name in shipped:
        return str(shipped[name])
    what = "no shipped config" if checkout_path and not path.suffix else "no config file"
    raise SystemExit(f"kornia-fn: -c {value}: {what} {value!r}; the shipped configs are {', '.join(shipped)} "
                     f"(in {CONFIG_DIR}), or pass the path of a YAML file")


def _with_configs_resolved(argv: list[str]) -> list[str]:
    """``argv`` with the value of every ``-c`` / ``--config`` replaced by :func:`resolve_config`'s file."""
    resolved = list(argv)
    for i, arg in enumerate(argv):
        if arg in ("-c", "--config") and i + 1 < len(argv):
            resolved[i + 1] = resolve_config(argv[i + 1])
        elif arg.startswith("--config="):
            resolved[i] = "--config=" + resolve_config(arg.split("=", 1)[1])
    return resolved


class _CLI(LightningCLI):
    def instantiate_trainer(self, **kwargs: Any) -> L.Trainer:
        trainer = super().instantiate_trainer(**kwargs)
        if type(trainer.strategy.checkpoint_io) is TorchCheckpointIO:  # not a plugin the config chose
            trainer.strategy.checkpoint_io = AtomicCheckpointIO()
        return trainer


def lightning_main(argv: Optional[Sequence[str]] = None) -> None:
    """``kornia-fn fit`` / ``validate`` / ``test`` / ``predict`` with ``argv`` (default: ``sys.argv[1:]``), every
    ``-c NAME`` resolved by :func:`resolve_config`."""
    explicit = argv is not None
    resolved = _with_configs_resolved(list(sys.argv[1:] if argv is None else argv))
    if not explicit:  # LightningCLI reads sys.argv itself (and warns when given both)
        sys.argv[1:] = resolved
    _CLI(
        L.LightningModule,
        L.LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        args=resolved if explicit else None,
        auto_configure_optimizers=False,
    )


if __name__ == "__main__":
    lightning_main()
