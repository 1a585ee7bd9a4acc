"""The ``kornia-fn`` command: it only dispatches, to Lightning's CLI or to one tool module per subcommand."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

__all__ = ["CONFIG_DIR", "LIGHTNING_SUBCOMMANDS", "TOOLS", "main", "resolve_config", "shipped_configs", "usage"]

#: The configs shipped inside the package (``training/configs`` in a checkout, ``kornia_fn_training/configs`` in a
#: wheel): ``-c NAME`` picks ``NAME.yaml`` here when no file ``NAME`` exists.
CONFIG_DIR = Path(__file__).resolve().with_name("configs")

#: Lightning's subcommands (:class:`lightning.pytorch.cli.LightningCLI`), each with ``-c CONFIG``.
LIGHTNING_SUBCOMMANDS: dict[str, str] = {
    "fit": "train a model (-c synthetic, shipped, shipped_any, yfcc, finetune: a shipped config, or a YAML path)",
    "validate": "run one validation loop of a model on its data module",
    "test": "score a model on the test split (pose mAP / AUC, precision, recall)",
    "predict": "logits and essential matrices of the test split",
}

#: The tools: subcommand -> (module with ``main(argv) -> int``, one-line description).
TOOLS: dict[str, tuple[str, str]] = {
    "match": ("kornia_fn.tools.match", "two images (or --images DIR + a pair list) in, FNFilter's poses out"),
    "dump": ("kornia_fn.tools.dump", "calibrated images (Middlebury or COLMAP) to an OANet-format HDF5 file"),
    "evaluate": ("kornia_fn.tools.evaluate", "checkpoints and robust estimators side by side on one OANet file"),
    "demo": ("kornia_fn.tools.demo", "FNFilter on fresh synthetic pairs, beside RANSAC"),
    "generate": ("kornia_fn.tools.generate", "synthetic pairs in OANet's HDF5 layout, with their statistics"),
    "export": ("kornia_fn_training.export", "a `kornia-fn fit` checkpoint to a checkpoint FNFilter loads"),
    "export-net": ("kornia_fn.tools.export_net", "FNFilter's network to TorchScript or ONNX (docs/deployment.md)"),
    "reconstruct": ("kornia_fn.tools.reconstruct", "a folder of images to a COLMAP model, FNFilter as the verifier"),
    "evaluate-reconstruction": ("kornia_fn.tools.evaluate_reconstruction",
                                "a COLMAP model against true cameras, beside COLMAP's own pipeline"),
}


def usage() -> str:
    """The top-level help: every subcommand with one line."""
    width = max(map(len, [*LIGHTNING_SUBCOMMANDS, *TOOLS]))
    lines = ["usage: kornia-fn SUBCOMMAND [options]   (kornia-fn SUBCOMMAND --help for its options)", "",
             "training (Lightning, configured by -c CONFIG.yaml):"]
    lines += [f"  {name:<{width}}  {text}" for name, text in LIGHTNING_SUBCOMMANDS.items()]
    lines += ["", "tools:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in TOOLS.items()]
    return "\n".join(lines)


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


def _lightning_cli(argv: Optional[Sequence[str]]) -> None:
    import lightning as L
    from lightning.fabric.plugins import TorchCheckpointIO
    from lightning.pytorch.cli import LightningCLI

    from kornia_fn_training.resumable import AtomicCheckpointIO

    class CLI(LightningCLI):
        def instantiate_trainer(self, **kwargs: Any) -> L.Trainer:
            trainer = super().instantiate_trainer(**kwargs)
            if type(trainer.strategy.checkpoint_io) is TorchCheckpointIO:  # not a plugin the config chose
                trainer.strategy.checkpoint_io = AtomicCheckpointIO()
            return trainer

    CLI(
        L.LightningModule,
        L.LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        args=None if argv is None else list(argv),
        auto_configure_optimizers=False,
    )


def main(argv: Optional[Sequence[str]] = None) -> None:
    """Entry point of the ``kornia-fn`` console script."""
    explicit = argv is not None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in TOOLS:
        module = importlib.import_module(TOOLS[argv[0]][0])
        raise SystemExit(module.main(argv[1:]))
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    if argv[0] not in LIGHTNING_SUBCOMMANDS and not argv[0].startswith("-"):
        raise SystemExit(f"kornia-fn: unknown subcommand {argv[0]!r}\n\n{usage()}")
    resolved = _with_configs_resolved(argv)
    if not explicit:  # LightningCLI reads sys.argv itself (and warns when given both)
        sys.argv[1:] = resolved
    _lightning_cli(resolved if explicit else None)


if __name__ == "__main__":
    main()
