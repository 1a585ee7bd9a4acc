"""The ``kornia-fn`` command: it only dispatches, to Lightning's CLI or to one tool module per subcommand."""

from __future__ import annotations

import importlib
import sys
from typing import Any, Optional, Sequence

__all__ = ["LIGHTNING_SUBCOMMANDS", "TOOLS", "main", "usage"]

#: Lightning's subcommands (:class:`lightning.pytorch.cli.LightningCLI`), each with ``-c CONFIG``.
LIGHTNING_SUBCOMMANDS: dict[str, str] = {
    "fit": "train a model (-c training/configs/synthetic.yaml, shipped.yaml, yfcc.yaml, finetune.yaml)",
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
    "export-net": ("kornia_fn.export", "FNFilter's network to TorchScript or ONNX (docs/deployment.md)"),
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
    _lightning_cli(argv if explicit else None)


if __name__ == "__main__":
    main()
