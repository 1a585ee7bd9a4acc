"""Fine-tuning on one collection of a user's own photos: ``kornia-fn fit -c adapt --data.images DIR``.

* :class:`AdaptDataModule` reconstructs the folder (or reads the user's COLMAP model) and labels its covisible
  pairs with :func:`kornia_fn.tools.label.label` (the same reconstruction, pairs and labels as
  ``kornia-fn label``, resumed on a rerun), holds out a seeded share of the registered *images*
  (:func:`split_images`) and writes the pairs of the training images (both in the training share) and the held-out
  pairs (at least one held-out image, :func:`split_pairs`) to two OANet files it then serves as train and val.
* :class:`HeldOutReport` prints the pose metrics of the held-out pairs before the first step and after the last
  (:func:`kornia_fn.evaluation.evaluate_pairs`, :func:`~kornia_fn.evaluation.summarize_pairs`: validation's
  implementation), one line per robust step.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import lightning as L
import numpy as np
import torch

from kornia_fn.errors import InputError
from kornia_fn.evaluation import OWN, ROBUST_STEPS, error_key, evaluate_pairs, failed_key, join_records, summarize_pairs
from kornia_fn_training.data import OANetDataModule, cache_root, json_digest

__all__ = ["AdaptDataModule", "HeldOutReport", "held_out_line", "split_images", "split_pairs"]

#: The files of a split folder (``WORK/split-DIGEST``).
TRAIN_FILE, HELD_OUT_FILE, SPLIT_FILE = "train.hdf5", "held_out.hdf5", "split.json"
#: Bump when the split's files change for unchanged settings (the split folder's name holds it).
SPLIT_FORMAT_VERSION = 1


def split_images(names: Sequence[str], holdout: float, seed: int = 0) -> tuple[list[str], list[str]]:
    """The registered images cut into a training share and a held-out share, by image (seeded).

    ``max(1, round(holdout * len(names)))`` images are held out, drawn by a permutation of the sorted names, so the
    split depends on the names and the seed only (not on their order).

    Args:
        names: the images (e.g. those a model registers).
        holdout: the share held out, in (0, 1).
        seed: the draw's seed.

    Returns:
        ``(train, held_out)``, each sorted.

    Raises:
        InputError: ``holdout`` is not in (0, 1), or fewer than 2 images would be left to train on.

    Example:
        >>> split_images(["a", "b", "c", "d"], 0.25, seed=0)
        (['a', 'b', 'd'], ['c'])
    """
    if not 0.0 < holdout < 1.0:
        raise InputError(f"holdout must be a share in (0, 1), got {holdout}")
    ordered = sorted(set(names))
    count = max(1, round(holdout * len(ordered)))
    if len(ordered) - count < 2:
        raise InputError(f"{len(ordered)} registered image(s): holding out {count} (holdout {holdout}) leaves "
                         f"{len(ordered) - count} to train on, fewer than 2; give more images or a smaller holdout")
    order = np.random.default_rng(seed).permutation(len(ordered))
    held = sorted(ordered[i] for i in order[:count])
    return [name for name in ordered if name not in held], held


def split_pairs(pairs: Sequence[Sequence[str]], held_out: Sequence[str]) -> tuple[list[int], list[int]]:
    """The indices of the training pairs (neither image held out) and of the held-out pairs (at least one held out).

    Every pair is in exactly one of the two, and no held-out image is in any training pair.

    Example:
        >>> split_pairs([("a", "b"), ("a", "c"), ("c", "b")], ["c"])
        ([0], [1, 2])
    """
    held = set(held_out)
    train = [i for i, pair in enumerate(pairs) if not held.intersection(pair)]
    return train, [i for i, pair in enumerate(pairs) if held.intersection(pair)]


def _copy_pairs(source: Path, indices: Sequence[int], out: Path) -> int:
    """Pairs ``indices`` of the OANet file ``source`` (every key, side information included) written to ``out``."""
    from kornia_fn.data.oanet import SIDE_INFO_KEYS, OANetPairs, write_oanet_hdf5

    pairs = OANetPairs(source, side_info=SIDE_INFO_KEYS)
    try:
        return write_oanet_hdf5(out, (pairs.read_raw(i) for i in indices), num_pairs=len(indices), overwrite=True)
    finally:
        pairs.close()


class AdaptDataModule(OANetDataModule):
    """One collection of photos, reconstructed and labelled, split by image into training and held-out pairs.

    :meth:`prepare_data` runs :func:`kornia_fn.tools.label.label` on ``images`` into ``WORK/label`` (``kornia-fn
    label``'s outputs, resumed on a rerun: the reconstruction, its covisible pairs, their SIFT matches labelled by
    the model's epipolar residuals), or reads ``model`` (not reconstructed); then holds out a seeded ``holdout``
    share of the registered images (:func:`split_images`) and writes ``WORK/split-DIGEST/train.hdf5`` (the pairs of
    two training images) and ``held_out.hdf5`` (the pairs with at least one held-out image), and ``split.json``
    (both image lists and pair lists). No held-out image is in any training pair. The files are read as
    :class:`~kornia_fn_training.data.OANetDataModule` reads them: train is ``train.hdf5``, val and test are the
    held-out pairs.

    ``WORK`` is ``work_dir``, else ``$KORNIA_FN_CACHE/adapt/SCENE-DIGEST`` (default ``~/.cache/kornia_fn``): the
    digest holds the image files' SHA-256, the model's files and the settings of the reconstruction, so a rerun on the
    same photos reuses the reconstruction and the pairs, and changed photos or settings make new ones.

    Args:
        images: the folder of photos (one scene).
        model: a COLMAP model (text or binary) of those photos: read, not reconstructed.
        holdout: the share of the registered images held out (at least one, two left to train on).
        work_dir: where the reconstruction, the pairs and the split go (default: the cache above).
        min_registered: refuse a model that registers fewer images.
        min_shared: a pair's least shared 3D points (``kornia-fn label --min-shared``).
        max_pairs: at most this many pairs (a seeded subset, before the split).
        min_train_pairs: refuse a split with fewer training pairs.
        min_held_out_pairs: refuse a split with fewer held-out pairs.
        verifier: the reconstruction's two-view verifier (``kornia-fn label --verifier``).
        features: the keypoints (``--features``; the side inputs ``ratios`` / ``mutuals`` come with them).
        num_features: keypoints per image.
        max_size: downscale images so that their larger side is at most this many pixels (``None``: as they are).
        split_seed: seed of the held-out draw.
        label_seed: seed of the reconstruction and of the ``max_pairs`` subset (``kornia-fn label --seed``).
        progress: progress bars while reconstructing and labelling.
        **loading: how the files are read, any argument of :class:`OANetDataModule` but ``root`` and its file names
            (``batch_size``, ``num_correspondences``, ``side_info``, ``seed``, ...).

    Raises:
        InputError: in :meth:`prepare_data`, the folder is missing or does not reconstruct, the model registers too
            few images, or either side of the split has too few pairs (the message names the numbers and what to
            change); at construction, a ``holdout`` outside (0, 1) or a loading argument that names the files.
    """

    def __init__(
        self,
        images: str,
        model: Optional[str] = None,
        holdout: float = 0.3,
        work_dir: Optional[str] = None,
        min_registered: int = 4,
        min_shared: int = 100,
        max_pairs: Optional[int] = None,
        min_train_pairs: int = 8,
        min_held_out_pairs: int = 4,
        verifier: str = "fn",
        features: str = "opencv-sift",
        num_features: int = 2000,
        max_size: Optional[int] = 1024,
        split_seed: int = 0,
        label_seed: int = 0,
        progress: bool = True,
        **loading: Any,
    ) -> None:
        named = sorted({"root", "train_file", "val_file", "test_file"} & set(loading))
        if named:
            raise InputError(f"AdaptDataModule: {named} are set by the module (the split's files); give work_dir")
        if not 0.0 < holdout < 1.0:
            raise InputError(f"AdaptDataModule: holdout must be a share in (0, 1), got {holdout}")
        super().__init__(root="", train_file=TRAIN_FILE, val_file=HELD_OUT_FILE, test_file=HELD_OUT_FILE, **loading)
        self.images = Path(os.path.expanduser(images))
        self.model = Path(os.path.expanduser(model)) if model is not None else None
        self.holdout = holdout
        self.work_dir_given = Path(os.path.expanduser(work_dir)) if work_dir is not None else None
        self.label_settings = {"verifier": verifier, "features": features, "num_features": num_features,
                               "max_size": max_size, "seed": label_seed}
        self.pair_settings = {"min_registered": min_registered, "min_shared": min_shared, "max_pairs": max_pairs}
        self.min_pairs = {"train": min_train_pairs, "held-out": min_held_out_pairs}
        self.split_seed = split_seed
        self.progress = progress
        self._work: Optional[Path] = None
        self.split: dict[str, Any] = {}

    # ------------------------------------------------------------------ where
    @property
    def work_dir(self) -> Path:
        """``work_dir``, else the cache folder of these photos, model and reconstruction settings (hashed once)."""
        if self._work is None:
            if self.work_dir_given is not None:
                self._work = self.work_dir_given
            else:
                from kornia_fn.collection import list_images
                from kornia_fn.tools.common import files_sha256
                from kornia_fn.tools.label import scene_names

                self._check_images()
                names = list_images(self.images)
                model = sorted(p for p in self.model.iterdir() if p.suffix in (".bin", ".txt")) if self.model else []
                key = {"images": names, "images_sha256": files_sha256([self.images / n for n in names]),
                       "model_sha256": files_sha256(model) if model else None, **self.label_settings}
                self._work = cache_root() / "adapt" / f"{scene_names([self.images])[0]}-{json_digest(key, 12)}"
        return self._work

    def _split_dir(self) -> Path:
        settings = {"version": SPLIT_FORMAT_VERSION, "holdout": self.holdout, "seed": self.split_seed,
                    **self.pair_settings}
        return self.work_dir / f"split-{json_digest(settings, 12)}"

    def split_path(self, split: str) -> Path:
        """Full path of the file of ``split`` (``"train"``; ``"val"`` and ``"test"`` are the held-out pairs)."""
        return self._split_dir() / self.files[split]

    def _check_images(self) -> None:
        if not self.images.is_dir():
            raise InputError(f"AdaptDataModule: --data.images {self.images}: no such folder")
        if self.model is not None and not self.model.is_dir():
            raise InputError(f"AdaptDataModule: --data.model {self.model}: no such folder (a COLMAP model folder)")

    # ------------------------------------------------------------------ making the files
    def _label(self) -> dict[str, Any]:
        """``kornia-fn label`` of the folder into ``WORK/label`` (resumed); the scene's summary."""
        from kornia_fn.tools import label

        settings = self.label_settings
        argv = ["--images", str(self.images), "--out", str(self.work_dir / "label"),
                "--verifier", settings["verifier"], "--features", settings["features"],
                "--num-features", str(settings["num_features"]), "--seed", str(settings["seed"]),
                "--min-registered", str(self.pair_settings["min_registered"]),
                "--min-shared", str(self.pair_settings["min_shared"])]
        for option, value in (("--max-size", settings["max_size"]), ("--max-pairs", self.pair_settings["max_pairs"])):
            argv += [option, str(value)] if value is not None else []
        argv += ["--model", str(self.model)] if self.model is not None else []
        argv += [] if self.progress else ["--no-progress"]
        try:
            summary = label.label(label.parse_arguments(argv), warn_without_val=False)
        except label.LabelError as error:  # label's refusals, in this module's words
            message = str(error.code).removeprefix("kornia-fn label: ")
            for option in ("min-registered", "min-shared"):
                message = message.replace(f"--{option}", f"--data.{option.replace('-', '_')}")
            message = message.replace("--model ", "the model ")  # label names the model it read, given or made
            raise InputError(f"AdaptDataModule: --data.images {self.images}: {message}") from None
        return next(iter(summary["scenes"].values()))

    def prepare_data(self) -> None:
        """Reconstructs (or reads the model), labels the covisible pairs, splits them by image and writes the train
        and held-out files (Lightning calls it on one process only); a rerun reuses what ``WORK`` holds."""
        from kornia_fn.tools.dump import colmap_model_pairs

        self._check_images()
        scene = self._label()
        poses, _, _ = colmap_model_pairs(Path(scene["model"]), "covisibility", self.pair_settings["min_shared"])
        try:
            train_images, held_images = split_images(list(poses), self.holdout, self.split_seed)
        except InputError as error:
            raise InputError(f"AdaptDataModule: --data.images {self.images}: {error} (--data.holdout)") from None
        records = json.loads((Path(scene["file"]).parent / "pairs.json").read_text())["pairs"]
        pairs = [record["pair"] for record in records]
        train, held = split_pairs(pairs, held_images)
        for side, indices in (("train", train), ("held-out", held)):
            if len(indices) < self.min_pairs[side]:
                raise InputError(
                    f"AdaptDataModule: --data.images {self.images}: {len(indices)} {side} pair(s) of {len(pairs)} "
                    f"(the model registers {len(poses)} images, {len(held_images)} held out, pairs sharing at least "
                    f"{self.pair_settings['min_shared']} 3D points), fewer than "
                    f"--data.min_{side.replace('-', '_')}_pairs {self.min_pairs[side]}: lower --data.min_shared, "
                    "change --data.holdout, or add photos of the scene")
        folder = self._split_dir()
        folder.mkdir(parents=True, exist_ok=True)
        source = Path(scene["file"])
        _copy_pairs(source, train, folder / TRAIN_FILE)
        _copy_pairs(source, held, folder / HELD_OUT_FILE)
        split = {"images": str(self.images.resolve()), "model": scene["model"], "holdout": self.holdout,
                 "seed": self.split_seed, "train_images": train_images, "held_out_images": held_images,
                 "train_pairs": [pairs[i] for i in train], "held_out_pairs": [pairs[i] for i in held]}
        (folder / SPLIT_FILE).write_text(json.dumps(split, indent=1) + "\n")

    def setup(self, stage: Optional[str] = None) -> None:
        """Opens the split's files (see :meth:`OANetDataModule.setup`) and reads ``split.json`` into :attr:`split`."""
        path = self._split_dir() / SPLIT_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no split (AdaptDataModule.prepare_data makes it)")
        self.split = json.loads(path.read_text())
        super().setup(stage)


def held_out_line(step: str, pairs: int, images: Sequence[str], before: Mapping[str, float],
                  after: Optional[Mapping[str, float]] = None) -> str:
    """The line that reports the held-out pairs' pose metrics (fractions in, percent out).

    Example:
        >>> held_out_line("own", 3, ["a.jpg"], {"mAP@5": 0.1, "AUC@5": 0.05}, {"mAP@5": 0.2, "AUC@5": 0.1})
        "held-out pairs (3, images a.jpg), the network's own E: before mAP@5 10.0 / AUC@5 5.0 -> after 20.0 / 10.0"
    """
    what = "the network's own E" if step == OWN else f"{step} on its inliers"
    line = (f"held-out pairs ({pairs}, images {', '.join(images)}), {what}: before mAP@5 {100 * before['mAP@5']:.1f} "
            f"/ AUC@5 {100 * before['AUC@5']:.1f}")
    if after is not None:
        line += f" -> after {100 * after['mAP@5']:.1f} / {100 * after['AUC@5']:.1f}"
    return line


class HeldOutReport(L.Callback):
    """The pose metrics of the validation pairs (:class:`AdaptDataModule`'s held-out pairs) before the first training
    step and after the last, printed as one line per robust step (:func:`held_out_line`) and logged under
    ``held_out/before/`` and ``held_out/after/`` (fractions).

    The evaluation is validation's (:func:`kornia_fn.evaluation.evaluate_pairs` over the whole split, then
    :func:`~kornia_fn.evaluation.summarize_pairs`), with the module's cheirality share and label threshold; "after" is
    the network as training left it (not a checkpoint chosen on these pairs). The "before" metrics are kept in the
    checkpoints, so a resumed run reports those of its first start.

    Args:
        steps: the robust steps (:data:`kornia_fn.evaluation.ROBUST_STEPS`): ``"own"`` (the network's E, what
            validation logs) and ``"poselib"`` (PoseLib on the network's inliers, FNFilter's robust step on the CPU).
        protocol: the robust steps' protocol (``"strong"``: 1 px; ``"paper"``).
    """

    def __init__(self, steps: Sequence[str] = (OWN, "poselib"), protocol: str = "strong") -> None:
        unknown = [step for step in steps if step not in ROBUST_STEPS]
        if unknown:
            raise InputError(f"HeldOutReport: unknown step {unknown[0]!r}; choose from {list(ROBUST_STEPS)}")
        self.steps = tuple(steps)
        self.protocol = protocol
        self.before: Optional[dict[str, dict[str, float]]] = None
        self.after: Optional[dict[str, dict[str, float]]] = None
        self.pairs = 0

    def evaluate(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict[str, dict[str, float]]:
        """The metrics of every step on the datamodule's validation pairs, the network in eval mode."""
        loader = trainer.datamodule.val_dataloader()
        was_training = pl_module.training
        pl_module.eval()
        records = []
        try:
            with torch.no_grad():
                for batch in loader:
                    if batch is None:
                        continue
                    records.append(evaluate_pairs(
                        pl_module.net, batch, self.steps, protocol=self.protocol,
                        top_fraction=pl_module.hparams.cheirality_top_fraction,
                        label_threshold=pl_module.loss.label_threshold))
        finally:
            pl_module.train(was_training)
        keys = ["index", *(key for step in self.steps for key in (error_key(step), failed_key(step)))]
        joined = join_records(records, keys)
        self.pairs = len(joined["index"])
        summary = summarize_pairs(joined, self.steps)
        return {step: {k: float(v) for k, v in values.items() if isinstance(v, (int, float))}
                for step, values in summary.items()}

    def _log(self, trainer: L.Trainer, when: str, metrics: Mapping[str, Mapping[str, float]]) -> None:
        values = {f"held_out/{when}/{step}_{k}": (v if math.isfinite(v) else 0.0)
                  for step, m in metrics.items() for k, v in m.items()}
        for logger in trainer.loggers:
            logger.log_metrics(values, step=trainer.global_step)

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.before is None:  # a resumed run keeps its first start's
            self.before = self.evaluate(trainer, pl_module)
            self._log(trainer, "before", self.before)
        if trainer.is_global_zero:
            for step in self.steps:
                pl_module.print(held_out_line(step, self.pairs, self._images(trainer), self.before[step]))

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.after = self.evaluate(trainer, pl_module)
        self._log(trainer, "after", self.after)
        if trainer.is_global_zero:
            for step in self.steps:
                pl_module.print(held_out_line(step, self.pairs, self._images(trainer), self.before[step],
                                              self.after[step]))

    @staticmethod
    def _images(trainer: L.Trainer) -> list[str]:
        return list(getattr(trainer.datamodule, "split", {}).get("held_out_images", ["?"]))

    def state_dict(self) -> dict[str, Any]:
        return {"before": self.before, "pairs": self.pairs}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.before, self.pairs = state_dict.get("before"), int(state_dict.get("pairs", 0))
