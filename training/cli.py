"""Lightning's subcommands of ``kornia-fn`` (``fit``, ``validate``, ``test``, ``predict``): the shipped configs found
by name, then :class:`lightning.pytorch.cli.LightningCLI`. The ``kornia-fn`` command itself is
:mod:`kornia_fn.tools.cli`, which imports this module only for those subcommands.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Optional, Sequence

import lightning as L
import torch
from jsonargparse import ArgumentError, set_parsing_settings
from lightning.fabric.plugins import TorchCheckpointIO
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import BasePredictionWriter, ModelCheckpoint
from lightning.pytorch.cli import LightningCLI

from kornia_fn.errors import InputError
from kornia_fn.pretrained import load_torch_file
from kornia_fn_training.resumable import AtomicCheckpointIO

__all__ = [
    "ALLOW_ANY_CLASS_PATH",
    "ALLOWED_IMPORT_PATHS",
    "CONFIG_DIR",
    "keep_last_checkpoints_current",
    "lightning_main",
    "resolve_config",
    "shipped_configs",
]

#: What a config's ``class_path`` (or any value naming an import path: a callable, a type) may name, by prefix;
#: anything else is refused before its module is imported (jsonargparse's import-path policy), unless
#: :data:`ALLOW_ANY_CLASS_PATH` is given. A config is code: these are the modules the project trusts.
ALLOWED_IMPORT_PATHS = (
    "kornia_fn",
    "kornia_fn_training",
    "lightning.pytorch.callbacks",
    "lightning.pytorch.loggers",
    "torch.optim",  # torch.optim.lr_scheduler included
)

#: The flag of ``kornia-fn fit`` / ``validate`` / ``test`` / ``predict`` that lifts :data:`ALLOWED_IMPORT_PATHS`.
ALLOW_ANY_CLASS_PATH = "--allow-any-class-path"
#: The environment variable that carries :data:`ALLOW_ANY_CLASS_PATH` to the processes Lightning's DDP launcher
#: starts (they rerun the command line without the flag, with this process's environment).
ALLOW_ANY_CLASS_PATH_ENV = "KORNIA_FN_ALLOW_ANY_CLASS_PATH"

#: Values of ``--ckpt_path`` that Lightning resolves itself (not files).
_CKPT_PATH_NAMES = ("last", "best", "hpc", "registry")

#: The configs shipped inside the package (``training/configs`` in a checkout, ``kornia_fn_training/configs`` in a
#: wheel): ``-c NAME`` picks ``NAME.yaml`` here when no file ``NAME`` exists.
CONFIG_DIR = Path(__file__).resolve().with_name("configs")


def shipped_configs() -> dict[str, Path]:
    """The configs shipped in the package, by name (file name without ``.yaml``).

    Example:
        >>> sorted(shipped_configs())[:2]
        ['adapt', 'finetune']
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
    print(f"kornia-fn: -c {value}: {what} {value!r}; the shipped configs are {', '.join(shipped)} "
          f"(in {CONFIG_DIR}), or pass the path of a YAML file", file=sys.stderr)
    raise SystemExit(2)  # a usage error


def _with_configs_resolved(argv: list[str]) -> list[str]:
    """``argv`` with the value of every ``-c`` / ``--config`` replaced by :func:`resolve_config`'s file."""
    resolved = list(argv)
    for i, arg in enumerate(argv):
        if arg in ("-c", "--config") and i + 1 < len(argv):
            resolved[i + 1] = resolve_config(argv[i + 1])
        elif arg.startswith("--config="):
            resolved[i] = "--config=" + resolve_config(arg.split("=", 1)[1])
    return resolved


def _first_new_folder(folder: Path) -> Optional[Path]:
    """The topmost folder of ``folder`` and its parents that does not exist yet (``folder`` itself at most), or None
    where ``folder`` exists."""
    folder = folder.absolute()
    if folder.exists():
        return None
    while not folder.parent.exists():
        folder = folder.parent
    return folder


def _remove_unused_run_folders(folders: Sequence[Path]) -> None:
    """Removes ``folders`` (made by a run that failed before its first step) where they hold no checkpoint."""
    for folder in folders:
        if folder.is_dir() and not any(folder.rglob("*.ckpt")):
            shutil.rmtree(folder, ignore_errors=True)


def keep_last_checkpoints_current(trainer: L.Trainer) -> None:
    """Makes every ``last.ckpt`` of ``trainer`` the state of the last time its callback ran.

    Lightning (2.6) writes the ``last.ckpt`` of a ``ModelCheckpoint(monitor=..., save_last=True)`` at a validation
    only when it saves a top-k checkpoint, i.e. when the monitored metric improves: a run resumed or exported from it
    went back to its best step. Each such callback keeps writing its top-k checkpoints, and a second
    ``ModelCheckpoint`` beside it, run as often (its ``every_n_train_steps``, ``train_time_interval``,
    ``every_n_epochs``) but monitoring nothing, writes ``last.ckpt`` each time. One that keeps every checkpoint
    (``save_top_k=-1``) or monitors nothing writes it at each save already and is left as it is.
    """
    for callback in list(trainer.checkpoint_callbacks):
        if (isinstance(callback, ModelCheckpoint) and callback.save_last is True and callback.monitor is not None
                and callback.save_top_k != -1):
            callback.save_last = False
            trainer.callbacks.append(ModelCheckpoint(
                dirpath=callback.dirpath, filename=ModelCheckpoint.CHECKPOINT_NAME_LAST,
                enable_version_counter=callback._enable_version_counter, save_weights_only=callback.save_weights_only,
                every_n_train_steps=callback._every_n_train_steps, train_time_interval=callback._train_time_interval,
                every_n_epochs=callback._every_n_epochs, save_on_train_epoch_end=callback._save_on_train_epoch_end))


#: The file ``kornia-fn predict`` writes in the run's folder.
PREDICTIONS_FILE = "predictions.pt"


class PredictionFile(BasePredictionWriter):
    """``kornia-fn predict``'s output: ``RUN_FOLDER/predictions.pt`` (``predictions-rankR.pt``, each process's
    pairs, under DDP), a dict of the pairs in file order: ``index``
    :math:`(P,)`, ``E`` :math:`(P, 3, 3)` (the last stage's) and ``logits``, a list of :math:`(N_i,)` tensors (each
    pair's real correspondences), written atomically once the split is done."""

    def __init__(self) -> None:
        super().__init__(write_interval="epoch")
        self.path: Optional[Path] = None

    def write_on_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, predictions: Sequence[Any],
                           batch_indices: Optional[Sequence[Any]]) -> None:
        from kornia_fn.atomic import atomic_output

        batches = predictions[0] if predictions and isinstance(predictions[0], list) else predictions
        index = torch.cat([b["index"].cpu() for b in batches]).long()
        E = torch.cat([b["E"].detach().cpu() for b in batches])
        logits = [row[mask].detach().cpu() for b in batches for row, mask in zip(b["logits"], b["mask"].cpu())]
        order = torch.argsort(index)
        name = PREDICTIONS_FILE if trainer.world_size == 1 else f"predictions-rank{trainer.global_rank}.pt"
        self.path = Path(trainer.log_dir or trainer.default_root_dir) / name  # a process's share each, under DDP
        with atomic_output(self.path, overwrite=True) as partial:
            torch.save({"index": index[order], "E": E[order], "logits": [logits[i] for i in order.tolist()]}, partial)
        print(f"kornia-fn predict: {len(index)} pairs' logits and essential matrices in {self.path}", file=sys.stderr)


class _CLI(LightningCLI):
    def instantiate_trainer(self, **kwargs: Any) -> L.Trainer:
        trainer = super().instantiate_trainer(**kwargs)
        if self.subcommand == "predict":
            trainer.callbacks.append(PredictionFile())
        if type(trainer.strategy.checkpoint_io) is TorchCheckpointIO:  # not a plugin the config chose
            trainer.strategy.checkpoint_io = AtomicCheckpointIO()
        keep_last_checkpoints_current(trainer)
        interval = trainer.val_check_interval
        if isinstance(interval, (int, float)) and not isinstance(interval, bool) and interval <= 0:
            raise InputError(f"--trainer.val_check_interval must be > 0 (a share of an epoch, or a number of "
                             f"batches), got {interval!r}")
        # The loggers' folders (e.g. runs/yfcc/lightning_logs/version_3) this run makes, fixed now (the next
        # version), removed again where the run fails before its first step (missing data files, say)
        new = [_first_new_folder(Path(logger.log_dir)) for logger in trainer.loggers if logger.log_dir]
        self.new_log_folders = [folder for folder in new if folder is not None]
        return trainer

    def before_instantiate_classes(self) -> None:
        """``ckpt_path`` checked (:func:`_check_ckpt_path_name`, :func:`_check_ckpt_path`) once parsed, before any
        class is built: the command line's or a config file's."""
        config = self.config.get(self.subcommand) if self.subcommand else self.config
        value = config.get("ckpt_path") if config is not None else None
        self.resumed: Optional[tuple[str, dict]] = None  # the checkpoint file and its callbacks' state, read once
        if value is not None:
            _check_ckpt_path_name(["--ckpt_path", str(value)])
            if str(value) not in _CKPT_PATH_NAMES:
                content = _check_ckpt_path(str(value), self.subcommand or "fit")
                self.resumed = (str(value), content.get("callbacks") or {})

    def _parse_ckpt_path(self) -> None:
        """Lightning (2.6) replaces the model settings of the config and the command line by the hyper-parameters a
        ``--ckpt_path`` holds, silently: a test's ``--model.init_args.test_robust``, a resume's ``lr``. Here the config
        and the command line decide every setting, and the checkpoint gives the state (weights, optimizer, counters;
        a network of other settings than the config's is refused when its weights load)."""

    def after_fit(self) -> None:
        log_dir = self.trainer.log_dir  # a broadcast under DDP: every rank must ask, not only rank 0
        if self.trainer.is_global_zero and log_dir:
            callback = self.trainer.checkpoint_callback  # "best" only where it monitors a metric (adapt.yaml: none)
            best = getattr(callback, "best_model_path", "") if getattr(callback, "monitor", None) else ""
            note = f" (best: {best})" if best else ""
            earlier = self._resumed_best(callback) if best else None
            if earlier is not None:  # a resume's checkpoints are in a new folder: Lightning compares within it only
                note = (f" (best: {earlier[0]}, {callback.monitor} {earlier[1]:.4g}, of the run it resumed; this "
                        f"run's best: {best}, {float(callback.best_model_score):.4g})")
            print(f"kornia-fn fit: the run's checkpoints and metrics are in {log_dir}{note}", file=sys.stderr)

    def _resumed_best(self, callback: Any) -> Optional[tuple[str, float]]:
        """The best checkpoint of the run this one resumed (path, score), where it beats this run's best."""
        if getattr(self, "resumed", None) is None or callback.best_model_score is None:
            return None
        path, states = self.resumed
        for key, state in states.items():
            if f"'monitor': '{callback.monitor}'" in str(key) and state.get("best_model_score") is not None:
                score, now = float(state["best_model_score"]), float(callback.best_model_score)
                better = score > now if callback.mode == "max" else score < now
                return (str(state.get("best_model_path", path)), score) if better else None
        return None

    def _run_subcommand(self, subcommand: str) -> None:
        try:
            super()._run_subcommand(subcommand)
        except BaseException:
            if self.trainer.global_step == 0 and self.trainer.is_global_zero:
                _remove_unused_run_folders(self.new_log_folders)
            raise


@contextlib.contextmanager
def _import_policy(allow_any: bool) -> Iterator[None]:
    """While the CLI runs: every import path a value names is refused unless it is under
    :data:`ALLOWED_IMPORT_PATHS` (checked by jsonargparse before the import); the previous policy comes back after."""
    from jsonargparse import _common  # the policy is a process-wide setting with no public way to undo it

    saved = {key: _common.parsing_settings[key] for key in ("import_path_verdicts", "import_paths_enforced")}
    if not allow_any:
        set_parsing_settings(import_path_denylist=["*"], import_path_allowlist=list(ALLOWED_IMPORT_PATHS))
    try:
        yield
    finally:
        _common.parsing_settings.update(saved)


def _ckpt_path_values(argv: Sequence[str]) -> list[str]:
    """Every value of ``--ckpt_path`` in ``argv`` (``--ckpt_path X`` and ``--ckpt_path=X``)."""
    values = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == "--ckpt_path"]
    return values + [arg.split("=", 1)[1] for arg in argv if arg.startswith("--ckpt_path=")]


def _ckpt_paths(argv: Sequence[str]) -> list[str]:
    """The values of ``--ckpt_path`` in ``argv`` that name files."""
    return [value for value in _ckpt_path_values(argv)
            if value not in _CKPT_PATH_NAMES and value.lower() not in ("null", "none")]


def _check_ckpt_path_name(argv: Sequence[str]) -> None:
    """``--ckpt_path last`` / ``best`` refused: Lightning looks for them in this run's checkpoint folder, a new
    ``version_N`` that holds none yet, so a resume would start afresh and a test would run untrained weights."""
    for value in _ckpt_path_values(argv):
        if value in ("last", "best"):
            example = "last.ckpt" if value == "last" else "best-step=S.ckpt"
            raise InputError(f"--ckpt_path {value}: Lightning looks for it in this run's own new version folder, "
                             "which holds no checkpoint yet (fit would start from scratch, validate / test / predict "
                             f"would run untrained weights); pass the file, e.g. "
                             f"runs/NAME/lightning_logs/version_N/checkpoints/{example}")


#: What ``fit`` resumes from besides the weights: a checkpoint without them (``save_weights_only``, another
#: program's) cannot resume a run.
RESUME_KEYS = ("optimizer_states", "loops", "pytorch-lightning_version")


def _check_ckpt_path(path: str, command: str = "fit") -> dict:
    """A ``--ckpt_path`` read safely first (tensors and plain data only, :func:`kornia_fn.pretrained.load_torch_file`):
    a missing, empty, truncated, foreign or crafted file fails with one line naming it, and a crafted pickle never
    reaches Lightning's loader; weights with NaN or inf are refused, and so is, for ``fit``, a checkpoint that
    holds no training state to resume. Returns what it read."""
    from kornia_fn.pretrained import FORMAT

    content = load_torch_file(Path(path), "--ckpt_path checkpoint")
    if isinstance(content, dict) and content.get("format") == FORMAT:
        raise InputError(f"--ckpt_path {path}: FNFilter weights (kornia-fn export's, or shipped ones), not a "
                         "Lightning checkpoint of kornia-fn fit; to start from them pass --model.init_args.init_weights "
                         f"{path}")
    if not isinstance(content, dict) or not isinstance(content.get("state_dict"), dict):
        raise InputError(f"--ckpt_path {path}: not a checkpoint of kornia-fn fit (no 'state_dict' entry)")
    broken = [name for name, value in content["state_dict"].items()
              if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all())]
    if broken:
        raise InputError(f"--ckpt_path {path}: NaN or inf in its weights ({', '.join(broken[:3])}"
                         f"{f' and {len(broken) - 3} more' if len(broken) > 3 else ''}): a run from it would skip "
                         "every step")
    missing = [key for key in RESUME_KEYS if key not in content]
    if command == "fit" and missing:
        raise InputError(f"--ckpt_path {path}: weights without the training state fit resumes ({', '.join(missing)} "
                         "missing: a save_weights_only checkpoint, or another program's); to start a new run from its "
                         "weights, kornia-fn export it and pass --model.init_args.init_weights with the exported file")
    return content


def lightning_main(argv: Optional[Sequence[str]] = None) -> None:
    """``kornia-fn fit`` / ``validate`` / ``test`` / ``predict`` with ``argv`` (default: ``sys.argv[1:]``), every
    ``-c NAME`` resolved by :func:`resolve_config`.

    A config is code: the values naming an import path (``class_path``, callables) may name only
    :data:`ALLOWED_IMPORT_PATHS` unless ``argv`` holds :data:`ALLOW_ANY_CLASS_PATH`. A bad ``--ckpt_path`` (read
    first), a class path refused or not a class, a file or folder that cannot be read or written, and the project's
    own errors end the command with one line on stderr naming the culprit, exit status 2, not a traceback.

    Raises:
        SystemExit: status 2 with the one line above; Lightning's own exits (``--help``, a usage error) as they are.
    """
    explicit = argv is not None
    args = list(sys.argv[1:] if argv is None else argv)
    allow_any = ALLOW_ANY_CLASS_PATH in args or os.environ.get(ALLOW_ANY_CLASS_PATH_ENV) == "1"
    if allow_any and not explicit:  # the command line's processes only, never a caller's later calls
        os.environ[ALLOW_ANY_CLASS_PATH_ENV] = "1"
    args = [arg for arg in args if arg != ALLOW_ANY_CLASS_PATH]
    command = args[0] if args else "fit"
    try:
        resolved = _with_configs_resolved(args)
        if not explicit:  # LightningCLI reads sys.argv itself (and warns when given both)
            sys.argv[1:] = resolved
        with _import_policy(allow_any):
            _CLI(
                L.LightningModule,
                L.LightningDataModule,
                subclass_mode_model=True,
                subclass_mode_data=True,
                # a resume writes its config beside the run's own; a new run never over an earlier one's
                save_config_kwargs={"overwrite": command == "fit" and bool(_ckpt_paths(resolved))},
                args=resolved if explicit else None,
                auto_configure_optimizers=False,
                parser_kwargs={"exit_on_error": False},
            )
    except (InputError, OSError, pickle.UnpicklingError) as error:
        _exit(_one_line(command, error))
    except ArgumentError as error:
        _exit(_usage_error(command, error, resolved))
    except ValueError as error:  # a class of the config refused its arguments, wrapped by jsonargparse
        if "Does not validate against any of the Union subtypes" not in str(error):
            raise
        _exit(f"kornia-fn {command}: error: " + " ".join(_error_cause(str(error)))[:600])
    except MisconfigurationException as error:  # Lightning's: e.g. --trainer.accelerator gpu without one
        _exit(_one_line(command, error))
    except RuntimeError as error:  # a --ckpt_path of another network than the config's
        if "Aborting to avoid overwriting results of a previous run" in str(error):  # Lightning's SaveConfigCallback
            _exit(f"kornia-fn {command}: the run's folder holds an earlier run's config.yaml (and checkpoints): "
                  "choose another --trainer.default_root_dir (or a logger, or a new logger version), or resume that "
                  "run with --ckpt_path")
        if "Error(s) in loading state_dict" not in str(error):
            raise
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        _exit(f"kornia-fn {command}: --ckpt_path holds another network than the config builds (its settings, e.g. "
              f"--model.init_args.net.init_args.channels, must be the checkpoint's): {'; '.join(lines[1:3])[:400]}"
              + (f" ... ({len(lines) - 3} more)" if len(lines) > 3 else ""))
    finally:
        _end_process_group()


def _end_process_group() -> None:
    """Destroys the process group a DDP run left (Lightning keeps it): left to the interpreter's exit, gloo's threads
    were at times destroyed still running, and the process aborted ("terminate called without an active exception",
    status -6) after its run had finished."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def _exit(message: str) -> None:
    print(message, file=sys.stderr)
    raise SystemExit(2)


def _usage_error(command: str, error: ArgumentError, argv: Sequence[str]) -> str:
    """jsonargparse's parse error in a few lines; for a refused import path, one line saying how to lift it."""
    text = str(error)
    configs = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg in ("-c", "--config")]
    where = f" (configs: {', '.join(configs)})" if configs else ""
    for line in text.splitlines():
        if "is not allowed, denied by" in line:
            path = line.split("'")[1]
            return (f"kornia-fn {command}: a value names the import path {path!r}{where}, outside the modules a "
                    f"config may use {list(ALLOWED_IMPORT_PATHS)}; a config is code: pass {ALLOW_ANY_CLASS_PATH} "
                    "to run it if you trust it")
    return f"kornia-fn {command}: error{where}: " + " ".join(_error_cause(text))[:600]


#: jsonargparse's lines around the cause of an error in a class's arguments: the union it tried and the value given.
_UNION_NOISE = ("Does not validate against any of the Union subtypes", "Subtypes:", "Errors:", "Given value",
                "- Expected a <class 'NoneType'>")


def _error_cause(text: str) -> list[str]:
    """The lines of a jsonargparse error that name its cause: the key and what is wrong with its value (an unknown
    option, a value of the wrong type), without the union of classes it tried and the value repeated."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    cause = [line.removeprefix("- ") for line in lines if not any(noise in line for noise in _UNION_NOISE)]
    return cause or lines[:3]


def _one_line(command: str, error: BaseException) -> str:
    """``kornia-fn COMMAND: MESSAGE`` on one line, with the file of an OSError named."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    if lines and lines[0].startswith("Caught ") and len(lines) > 1:  # torch's message of a DataLoader worker's error
        lines = [lines[-1].split(": ", 1)[-1]]
    message = lines[0] if lines else type(error).__name__
    if isinstance(error, OSError) and error.filename and str(error.filename) not in message:
        message = f"{error.filename}: {message}"
    if not isinstance(error, InputError):
        message = f"{type(error).__name__}: {message}"
    return f"kornia-fn {command}: {message}"


if __name__ == "__main__":
    lightning_main()
