"""The pair stage of ``kornia-fn match --images DIR ... --results FILE`` over devices and nodes: Lightning's
``Trainer.predict`` loop.

``kornia-fn match`` comes here (:func:`match_distributed`) when ``--devices``, ``--num-nodes``, ``--strategy`` or
``--accelerator`` is given; Lightning starts and connects the processes (``ddp``: it runs the same command once
per local rank, or torchrun / SLURM start them). Every process runs the same checks first; then, on the Trainer's
processes:

1. process 0 opens the results file (:class:`kornia_fn.collection.ResultsFile`: its settings check, its lock against
   a second run, its dropped half line), merges the part files a killed run left (:func:`merge_parts`) and
   broadcasts the pending pairs; an error there (other settings, a locked file, existing pictures) is raised on
   every process;
2. each image of a pending pair gets its features once: process ``r`` of ``W`` computes images ``r::W`` (sorted
   names) into the feature folder beside the results (:class:`DiskFeatureCache`, each file written atomically),
   then a barrier, and every process reads the features of its pairs from there;
3. the pending pairs are cut into the batches of one process (``--batch-size``) and batch ``k`` goes to process
   ``k % W`` (:class:`kornia_fn_training.data.ShardedBatchSampler`): no pair twice, none lost; a process without a
   batch of its own (fewer batches than processes) runs none;
4. each process appends its records to its part file ``RESULTS.parts/rank-R.jsonl`` (a ``ResultsFile`` of the same
   settings, fsynced per record), exactly as the one-process loop does (:mod:`kornia_fn.tools.match_collection`);
5. at the end the failures are gathered, process 0 merges the part files into the results file and removes the
   parts folder, and prints the summary.

A ``kill -9`` of any process ends the job (Lightning's launcher kills the others); the records already in the part
files survive, and a rerun of the same command (any number of processes) merges them and does only the missing
pairs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import lightning as L
import torch
from torch.utils.data import DataLoader

from kornia_fn.atomic import atomic_output
from kornia_fn.collection import ResultsFile
from kornia_fn.errors import InputError
from kornia_fn.tools import match_collection
from kornia_fn.tools.common import MatchError
from kornia_fn.tools.features import FeatureCache, ImageFeatures, Loader
from kornia_fn_training.data import ShardedBatchSampler

__all__ = ["CollectionModule", "DiskFeatureCache", "match_distributed", "merge_parts", "parts_folder"]

Pair = tuple[str, str]

#: Images whose features a process keeps in memory (the rest are read again from the feature folder).
MEMORY_IMAGES = 64


def parts_folder(results: Path) -> Path:
    """Where a distributed run keeps its part files and features: ``RESULTS.jsonl.parts`` beside the results.

    Example:
        >>> parts_folder(Path("out/r.jsonl")).as_posix()
        'out/r.jsonl.parts'
    """
    return results.with_name(results.name + ".parts")


class DiskFeatureCache(FeatureCache):
    """A :class:`~kornia_fn.tools.features.FeatureCache` backed by one file per image in ``folder``, which the
    processes of a run share.

    :meth:`get` reads an image's file when it exists, else computes the features and writes the file atomically
    (:func:`kornia_fn.atomic.atomic_output`: a reader sees a whole file or none). Files are named by the image
    name; the folder must belong to one set of feature settings (:func:`match_distributed` names it by them).

    Args:
        folder: the feature folder.
        load: how the tool reads an image (:data:`~kornia_fn.tools.features.Loader`).
        features: ``"opencv-sift"`` or ``"kornia-sift"``.
        num_features: keypoints per image.
        device: where the features are kept.

    Example:
        >>> import tempfile
        >>> import numpy as np
        >>> gray = (np.random.default_rng(0).random((64, 64)) * 255).astype(np.uint8)
        >>> folder = Path(tempfile.mkdtemp())
        >>> first, _ = DiskFeatureCache(folder, lambda name: (gray, (1.0, 1.0), (64, 64)), "opencv-sift", 20).get("a")
        >>> again, _ = DiskFeatureCache(folder, None, "opencv-sift", 20).get("a")  # read back: no loader needed
        >>> torch.equal(first.keypoints, again.keypoints), again.size
        (True, (64, 64))
    """

    def __init__(self, folder: Path, load: Loader, features: str, num_features: int,
                 device: torch.device | str = "cpu") -> None:
        super().__init__(load, features, num_features, device, uses=None, max_images=MEMORY_IMAGES)
        self.folder = Path(folder)

    def path(self, name: str) -> Path:
        """The file of image ``name``."""
        return self.folder / f"{hashlib.sha256(name.encode('utf-8')).hexdigest()[:40]}.pt"

    def get(self, name: str) -> tuple[ImageFeatures, float]:
        """The features of ``name`` and the seconds spent reading or computing them now (0 when in memory)."""
        path = self.path(name)
        if name in self._cache or not path.is_file():
            entry, seconds = super().get(name)
            if seconds and not path.is_file():
                saved = {"name": name, "keypoints": entry.keypoints.cpu(), "descriptors": entry.descriptors.cpu(),
                         "scale": list(entry.scale), "size": list(entry.size)}
                with atomic_output(path, overwrite=True) as temporary:
                    torch.save(saved, temporary)
            return entry, seconds
        begin = time.perf_counter()
        saved = torch.load(path, weights_only=True)
        entry = ImageFeatures(saved["keypoints"].to(self.device), saved["descriptors"].to(self.device),
                              tuple(saved["scale"]), tuple(saved["size"]))
        self._cache[name] = entry
        if len(self._cache) > MEMORY_IMAGES:
            self._cache.popitem(last=False)
        return entry, time.perf_counter() - begin


def merge_parts(results: ResultsFile, folder: Path) -> int:
    """Appends the records of the part files ``folder/rank-*.jsonl`` that ``results`` does not hold yet, then
    deletes the parts; returns the number of records added.

    A part file's half-written last line is dropped (as :class:`~kornia_fn.collection.ResultsFile` does), a part
    of other settings or one that another process is writing is refused (``ResultsFileError``). A merge cut short
    is merged again: the records appended already are skipped.
    """
    added = 0
    for path in sorted(folder.glob("rank-*.jsonl")):
        with ResultsFile(path, results.settings) as part:
            for pair, record in part.done.items():
                if pair not in results.done:
                    results.append(record)
                    added += 1
        path.unlink()
    return added


def _gather(obj: Any) -> list[Any]:
    """``obj`` of every process (one list entry each)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        gathered: list[Any] = [None] * torch.distributed.get_world_size()
        torch.distributed.all_gather_object(gathered, obj)
        return gathered
    return [obj]


class CollectionModule(L.LightningModule):
    """FNFilter on a collection's pending pairs, each process its share (see the module's docstring).

    Args:
        args: the options of ``kornia-fn match``.
        fn: the FNFilter.
        amp: the network's autocast dtype (``--precision``), or ``None``.
        pairs: every pair of the run, in order.
        settings: the results file's settings; info: its info.
        cameras: the calibration's cameras, or ``None``; truth: the ground-truth motion of each pair, or ``None``.
    """

    def __init__(self, args: argparse.Namespace, fn: torch.nn.Module, amp: Optional[torch.dtype],
                 pairs: Sequence[Pair], settings: Mapping[str, Any], info: Mapping[str, Any],
                 cameras: Optional[Mapping[str, Any]], truth: Optional[Mapping[Pair, tuple]]) -> None:
        super().__init__()
        self.args, self.fn, self.amp, self.pairs = args, fn, amp, list(pairs)
        self.settings, self.info, self.cameras, self.truth = settings, info, cameras, truth
        self.parts = parts_folder(args.results)
        self.results: Optional[ResultsFile] = None  # process 0's, open (and locked) for the whole run
        self.failed: list[tuple[Pair, str]] = []
        self.all_failed: list[tuple[Pair, str]] = []

    def _open_results(self) -> dict[str, Any]:
        """Process 0: the results file opened, left-over parts merged, the pending pairs and their pictures."""
        args = self.args
        self.results = ResultsFile(args.results, self.settings, overwrite=args.overwrite, info=self.info)
        if self.results.dropped is not None:
            print(f"kornia-fn match: {args.results}: {self.results.dropped} (a run was killed while writing it): "
                  "dropped, its pair is redone", file=sys.stderr)
        if self.results.created:  # parts of a results file that is gone or started afresh belong to nothing
            shutil.rmtree(self.parts, ignore_errors=True)
        elif self.parts.is_dir():
            merged = merge_parts(self.results, self.parts)
            if merged:
                print(f"kornia-fn match: merged {merged} record(s) of a killed run's part files "
                      f"({self.parts}) into {args.results}", file=sys.stderr)
        pending = self.results.pending(self.pairs)
        skipped = len(self.pairs) - len(pending)
        if skipped:
            print(f"kornia-fn match: {args.results} holds {skipped} of the {len(self.pairs)} pairs already: skipping "
                  f"them, {len(pending)} to go (--overwrite starts afresh)", file=sys.stderr)
        pictures = match_collection._picture_paths(args, pending, self.results.created)
        if pending:
            self.parts.mkdir(parents=True, exist_ok=True)
        else:  # all done: Lightning runs no predict loop (nor its end hooks) over empty loaders
            shutil.rmtree(self.parts, ignore_errors=True)
        replace_pictures = args.overwrite or not self.results.created
        return {"pending": pending, "pictures": pictures, "replace_pictures": replace_pictures}

    def setup(self, stage: str) -> None:
        state: Any = None
        if self.trainer.global_rank == 0:
            try:
                state = self._open_results()
            except (InputError, MatchError) as error:  # raised on every process, so that none waits for the others
                state = MatchError(str(error).removeprefix("kornia-fn match: "))
        state = self.trainer.strategy.broadcast(state, src=0)
        if isinstance(state, MatchError):
            if self.results is not None:
                self.results.close()
            raise state
        self.pending: list[Pair] = state["pending"]
        if not self.pending:
            return
        args, rank, world = self.args, self.trainer.global_rank, self.trainer.world_size
        features = self.parts / ("features-" + hashlib.sha256(json.dumps(
            [args.features, args.num_features, args.max_size]).encode()).hexdigest()[:16])
        cache = DiskFeatureCache(features, match_collection._loader(args.images, args.max_size), args.features,
                                 args.num_features, self.trainer.strategy.root_device)
        for name in sorted({name for pair in self.pending for name in pair})[rank::world]:
            try:
                cache.get(name)
            except (MatchError, FileNotFoundError):  # its pairs fail in the pair stage, which names the reason
                pass
        self.trainer.strategy.barrier("features")
        self.part = ResultsFile(self.parts / f"rank-{rank}.jsonl", self.settings, overwrite=True, info=self.info)
        self.job = match_collection._Job(args, self.fn, self.trainer.strategy.root_device, self.amp, self.cameras,
                                         self.truth, self.part, state["pictures"], self.failed)
        self.job.replace_pictures = state["replace_pictures"]
        self.job.features = cache

    def predict_dataloader(self) -> DataLoader:
        sampler = ShardedBatchSampler(len(self.pending), self.args.batch_size)
        return DataLoader(range(len(self.pending)), batch_sampler=sampler, collate_fn=list)

    def predict_step(self, batch: list[int], batch_idx: int) -> None:
        if self.trainer.global_rank * self.args.batch_size >= len(self.pending):
            return  # the repeated batch of a process without one of its own (ShardedBatchSampler)
        self.job._batch([self.pending[index] for index in batch])

    def on_predict_end(self) -> None:
        self.part.close()
        self.all_failed = [item for failed in _gather(self.failed) for item in failed]  # also a barrier
        if self.results is not None:
            merge_parts(self.results, self.parts)
            shutil.rmtree(self.parts, ignore_errors=True)
        self.trainer.strategy.barrier("merged")


def match_distributed(args: argparse.Namespace, fn: torch.nn.Module, amp: Optional[torch.dtype],
                      pairs: Sequence[Pair], settings: Mapping[str, Any], info: Mapping[str, Any],
                      cameras: Optional[Mapping[str, Any]], truth: Optional[Mapping[Pair, tuple]],
                      began: float) -> int:
    """The collection's pair stage on ``--devices`` x ``--num-nodes`` processes (``--strategy``, ``--accelerator``:
    Lightning's names and defaults); process 0 prints the summary and returns 0, or 1 if pairs failed; the other
    processes return 0 (a non-zero exit of a process started by Lightning ends the whole job)."""
    trainer = L.Trainer(accelerator=args.accelerator or "auto", devices=args.devices or "auto",
                        num_nodes=args.num_nodes or 1, strategy=args.strategy or "auto", logger=False,
                        enable_checkpointing=False, enable_model_summary=False, use_distributed_sampler=False,
                        enable_progress_bar=not args.no_progress)
    module = CollectionModule(args, fn, amp, pairs, settings, info, cameras, truth)
    try:
        trainer.predict(module, return_predictions=False)
    finally:
        if module.results is not None:
            module.results.close()
    if trainer.global_rank != 0:
        return 0
    results = module.results
    failed = module.all_failed
    records = [results.done[pair] for pair in pairs if pair in results.done]
    skipped = len(pairs) - len(module.pending)
    summary = match_collection.summarize(records, done=len(module.pending) - len(failed), skipped=skipped,
                                         failed=len(failed), wall_s=time.perf_counter() - began)
    if failed:
        reasons = "; ".join(f"{a} {b}: {reason}" for (a, b), reason in failed[:5])
        print(f"kornia-fn match: {len(failed)} pair(s) failed and are not recorded (a rerun retries them): {reasons}"
              + (" ..." if len(failed) > 5 else ""), file=sys.stderr)
    print(match_collection.format_summary(summary, args.results), file=sys.stderr)
    return 1 if failed else 0
