"""The ``kornia-fn`` command: it only dispatches, to one tool module per subcommand or to Lightning's CLI.

The tools need the library alone. Lightning's subcommands (``fit``, ``validate``, ``test``, ``predict``) run
:func:`kornia_fn_training.cli.lightning_main`, imported only for them: ``kornia-fn match`` never imports Lightning
or the training package, and ``kornia-fn fit`` without the ``train`` extra says so in one line (exit status 2).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from typing import Optional, Sequence

__all__ = ["LIGHTNING_SUBCOMMANDS", "TOOLS", "TRAIN_EXTRA_MODULES", "main", "usage"]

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
    "export": ("kornia_fn_training.export_weights", "a `kornia-fn fit` checkpoint to a checkpoint FNFilter loads"),
    "export-net": ("kornia_fn.tools.export_net", "FNFilter's network to TorchScript or ONNX (docs/deployment.md)"),
    "reconstruct": ("kornia_fn.tools.reconstruct", "a folder of images to a COLMAP model, FNFilter as the verifier"),
    "evaluate-reconstruction": ("kornia_fn.tools.evaluate_reconstruction",
                                "a COLMAP model against true cameras, beside COLMAP's own pipeline"),
    "label": ("kornia_fn.tools.label", "folders of photos to labelled training pairs through their reconstructions"),
}

#: The modules of the ``train`` extra that Lightning's subcommands need.
TRAIN_EXTRA_MODULES = ("lightning", "jsonargparse")


def usage() -> str:
    """The top-level help: every subcommand with one line.

    Example:
        >>> usage().splitlines()[0]
        'usage: kornia-fn SUBCOMMAND [options]   (kornia-fn SUBCOMMAND --help for its options)'
    """
    width = max(map(len, [*LIGHTNING_SUBCOMMANDS, *TOOLS]))
    lines = ["usage: kornia-fn SUBCOMMAND [options]   (kornia-fn SUBCOMMAND --help for its options)",
             "       kornia-fn --version", "",
             "training (Lightning, configured by -c CONFIG.yaml):"]
    lines += [f"  {name:<{width}}  {text}" for name, text in LIGHTNING_SUBCOMMANDS.items()]
    lines += ["", "tools:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in TOOLS.items()]
    return "\n".join(lines)


def _missing_train_extra() -> Optional[str]:
    """The first module of :data:`TRAIN_EXTRA_MODULES` that cannot be imported, or ``None``."""
    for name in TRAIN_EXTRA_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            return name
    return None


def _exit_on_sigterm() -> None:
    """SIGTERM (``kill``, ``timeout``, a job scheduler) ends a tool as Ctrl-C does, by an exception: ``finally``
    blocks run, so an atomic write (:mod:`kornia_fn.atomic`) leaves no ``.partial`` file and a lock is released;
    exit status 143 (128 + 15). Processes the tool forks get the default action back at once (a pool's workers die
    when their pool terminates them)."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    os.register_at_fork(after_in_child=lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL))


def _skip_the_last_collection() -> None:
    """Leave every object alive now out of the interpreter's garbage collections at exit (:func:`gc.freeze`): they
    walk the millions of objects torch's import made, half a second of every command on the development machine
    (``python -c "import torch"`` exits 0.54 s after its last line, 0.13 s after ``gc.freeze()``). Objects are
    still freed by their reference counts, and the tools close their files and databases themselves."""
    import gc

    gc.freeze()


def main(argv: Optional[Sequence[str]] = None) -> None:
    """Entry point of the ``kornia-fn`` console script.

    Raises:
        SystemExit: with the tool's exit status; 2 for ``fit`` (or another Lightning subcommand) without the
            ``train`` extra, after one line on stderr saying how to install it.
    """
    explicit = argv is not None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in TOOLS:
        if not explicit:  # the console script; a caller's own process keeps its handlers
            _exit_on_sigterm()
        module = importlib.import_module(TOOLS[argv[0]][0])
        try:
            status = module.main(argv[1:])
        finally:
            if not explicit:
                _skip_the_last_collection()
        raise SystemExit(status)
    if argv and argv[0] in ("-V", "--version"):
        from kornia_fn import __version__

        print(f"kornia-fn {__version__}")
        return
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    if argv[0] not in LIGHTNING_SUBCOMMANDS and not argv[0].startswith("-"):
        print(f"kornia-fn: unknown subcommand {argv[0]!r}\n\n{usage()}", file=sys.stderr)
        raise SystemExit(2)  # a usage error, as argparse's
    missing = _missing_train_extra()
    if missing is not None:
        print(f"kornia-fn {argv[0]}: the training subcommands need the train extra ({missing} is not installed): "
              "pip install 'kornia-fn[train]'", file=sys.stderr)
        raise SystemExit(2)
    from kornia_fn_training.cli import lightning_main

    lightning_main(argv if explicit else None)


if __name__ == "__main__":
    main()
