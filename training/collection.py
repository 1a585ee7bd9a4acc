"""The pair stage of ``kornia-fn match --images DIR ... --results FILE`` over devices and nodes: Lightning's
``Trainer.predict`` loop.

``kornia-fn match`` comes here (:func:`match_distributed`) when ``--devices``, ``--num-nodes``, ``--strategy`` or
``--accelerator`` is given; Lightning starts and connects the processes (``ddp``: it runs the same command once
per local rank, or torchrun / SLURM start them). Every process runs the same checks first; then, on the Trainer's
processes:

1. process 0 opens the results file (:class:`kornia_fn.collection.ResultsFile`: its settings check, its lock against
   a second run, its dropped half line), merges the part files a killed run left (:func:`merge_parts`), opens
   ``--database`` / ``--hloc`` (``match_outputs.MatchOutputs``, as one process does) and broadcasts the pending
   pairs (those the results file lacks, or an output and the spool of step 4); an error there (other settings, a
   locked file, existing pictures) is raised on every process;
2. each image of a pending pair gets its features once: process ``r`` of ``W`` computes images ``r::W`` (sorted
   names) into the feature folder beside the results (:class:`DiskFeatureCache`, each file written atomically),
   then a barrier, and every process reads the features of its pairs from there; with outputs, process 0 then
   adds the images to them in the one-process order (:func:`add_images`; an image an output holds with other
   keypoints is refused on every process);
3. the pending pairs are cut into the batches of one process (``--batch-size``) and batch ``k`` goes to process
   ``k % W`` (:class:`kornia_fn_training.data.ShardedBatchSampler`): no pair twice, none lost; a process without a
   batch of its own (fewer batches than processes) runs none;
4. each process appends its records to its part file ``RESULTS.parts/rank-R.jsonl`` (a ``ResultsFile`` of the same
   settings, fsynced per record), exactly as the one-process loop does (:mod:`kornia_fn.tools.match_collection`);
   with outputs, each pair's verdict goes first into the spool ``RESULTS.parts/outputs/`` (:class:`OutputSpool`,
   one file per pair: the exact raw matches, inliers, weights and geometry the one-process loop writes);
5. at the end the failures are gathered and process 0 merges the part files into the results file; after the
   pair stage it writes the spooled pairs the outputs lack into them (in the run's pair order), removes the parts
   folder, and prints the summary.

A ``kill -9`` of any process ends the job (Lightning's launcher kills the others); the records already in the part
files and the spooled pairs survive, and a rerun of the same command (any number of processes; ``--append`` once
the outputs exist, as for one process) merges them, writes the spooled pairs and does only the missing pairs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import lightning as L
import torch
from torch.utils.data import DataLoader

from kornia_fn.atomic import atomic_output
from kornia_fn.collection import ResultsFile
from kornia_fn.errors import InputError
from kornia_fn.sfm.pairs import PairResult
from kornia_fn.tools import match_collection, match_outputs
from kornia_fn.tools.common import ImageHashes, MatchError
from kornia_fn.tools.features import FeatureCache, ImageFeatures, Loader
from kornia_fn_training.data import ShardedBatchSampler

__all__ = ["CollectionModule", "DiskFeatureCache", "OutputSpool", "match_distributed", "merge_parts", "parts_folder"]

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


def _file_of(folder: Path, key: str) -> Path:
    """The file of ``key`` (an image name, a pair) in ``folder``: named by its SHA-256, so any name makes a file name."""
    return folder / f"{hashlib.sha256(key.encode('utf-8')).hexdigest()[:40]}.pt"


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
        return _file_of(self.folder, name)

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
        self._keep(name, entry)
        return entry, time.perf_counter() - begin

    def prefetch(self, names: Iterable[str], threads: int) -> None:
        """:meth:`FeatureCache.prefetch` of the images without a file yet (:meth:`get` reads the others)."""
        super().prefetch([name for name in names if not self.path(name).is_file()], threads)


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


class OutputSpool:
    """What the ranks of a run with ``--database`` / ``--hloc`` hand to process 0: one file per computed pair in
    ``folder``, written atomically, that process 0 writes into the outputs at the end (:meth:`write_into`).

    The ranks' :class:`~kornia_fn.tools.match_collection.PairJob` calls it where the one-process loop calls its
    ``MatchOutputs``: :meth:`add_pair` keeps exactly what ``MatchOutputs.add_pair`` is given (the pair's raw matches,
    FNFilter's inliers, weights and geometry, the decision), before the record is written. The images are not
    spooled: process 0 adds them before the pair stage (:meth:`CollectionModule.setup`), from the feature folder.

    Args:
        folder: the spool folder (made on the first pair).
        names: the outputs' names (``--database`` and ``--hloc`` paths), for the messages.

    Example:
        >>> import tempfile
        >>> spool = OutputSpool(Path(tempfile.mkdtemp()), ["db.db"])
        >>> result = PairResult("a.jpg", "b.jpg", torch.tensor([[0, 1], [2, 3]]), torch.tensor([True, False]), True,
        ...                     True, 40.0, {}, torch.eye(3), torch.eye(3), torch.eye(3), torch.zeros(3, 1))
        >>> spool.add_pair(result, torch.tensor([0.75, 0.25]), calibrated=True)
        >>> spool.has_pair(("a.jpg", "b.jpg")), spool.has_pair(("b.jpg", "a.jpg"))
        (True, False)
        >>> again, weights, calibrated = spool.read(("a.jpg", "b.jpg"))
        >>> again.idxs.tolist(), again.score, weights.tolist(), calibrated
        ([[0, 1], [2, 3]], 40.0, [0.75, 0.25], True)
    """

    def __init__(self, folder: Path, names: Sequence[str]) -> None:
        self.folder = Path(folder)
        self.names = list(names)

    def path(self, pair: Pair) -> Path:
        """The file of ``pair`` (in its order)."""
        return _file_of(self.folder, json.dumps(list(pair)))

    def has_pair(self, pair: Pair) -> bool:
        """Whether a rank has spooled ``pair``."""
        return self.path(pair).is_file()

    def add_image(self, name: str, image: ImageFeatures, K: torch.Tensor, source: str) -> None:
        """Nothing: process 0 writes the images of the pending pairs before the pair stage (see the class)."""

    def add_pair(self, result: PairResult, weights: torch.Tensor, calibrated: bool) -> None:
        """One pair's verdict (what ``MatchOutputs.add_pair`` takes) into its file."""
        saved = {"names": [result.name0, result.name1], "idxs": result.idxs.cpu().to(torch.int32),
                 "inliers": result.inliers.cpu(), "valid": bool(result.valid), "verified": bool(result.verified),
                 "score": float(result.score), "weights": weights.cpu(), "calibrated": bool(calibrated),
                 **{key: getattr(result, key).cpu() for key in ("E", "F", "R", "t")}}
        with atomic_output(self.path((result.name0, result.name1)), overwrite=True) as temporary:
            torch.save(saved, temporary)

    def read(self, pair: Pair) -> tuple[PairResult, torch.Tensor, bool]:
        """The spooled ``pair``: its :class:`~kornia_fn.sfm.pairs.PairResult`, FNFilter's weights and whether
        both images' intrinsics are known, as :meth:`add_pair` was given them."""
        saved = torch.load(self.path(pair), weights_only=True)
        result = PairResult(*saved["names"], saved["idxs"].long(), saved["inliers"], saved["valid"],
                            saved["verified"], saved["score"], {}, saved["E"], saved["F"], saved["R"], saved["t"])
        return result, saved["weights"], saved["calibrated"]

    def write_into(self, outputs: Any, pairs: Sequence[Pair], features: FeatureCache,
                   camera: match_collection.ImageCameras) -> int:
        """The spooled ``pairs`` that ``outputs`` (a ``match_outputs.MatchOutputs``) lacks, written into it in the
        order of ``pairs``, each image added (or checked) before its first pair; returns how many were written.

        Raises:
            InputError: an output holds an image of other keypoints or camera (``MatchOutputs.add_image``).
            MatchError: an image's features are neither in the feature folder nor computable from its file.
        """
        written = 0
        for pair in pairs:
            if not self.has_pair(pair) or outputs.has_pair(pair):
                continue
            for name in pair:
                if name not in outputs.images:  # a pair spooled by a killed run: its images are in the feature folder
                    try:
                        image, _ = features.get(name)
                    except FileNotFoundError as error:
                        raise MatchError(f"the spooled pair '{pair[0]} {pair[1]}': {error}") from None
                    outputs.add_image(name, image, *camera(name, image))
            outputs.add_pair(*self.read(pair))
            written += 1
        return written


def add_images(outputs: Any, pairs: Sequence[Pair], features: FeatureCache,
               camera: match_collection.ImageCameras) -> None:
    """The images of ``pairs`` into ``outputs`` (a ``match_outputs.MatchOutputs``: each output that holds one checks
    it), in the order the one-process loop adds them: pair by pair, both images of a pair whose features load.

    Raises:
        InputError: an output holds an image of other keypoints or camera (``MatchOutputs.add_image``).
    """
    for pair in pairs:
        if all(name in outputs.images for name in pair):
            continue
        try:
            images = [features.get(name)[0] for name in pair]
        except (MatchError, FileNotFoundError):  # an unreadable image: the pair fails in the pair stage
            continue
        for name, image in zip(pair, images):
            outputs.add_image(name, image, *camera(name, image))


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
        outputs = [str(path) for path in (args.database, args.hloc) if path is not None]
        self.spool = OutputSpool(self.parts / "outputs", outputs) if outputs else None  # --database / --hloc
        self.outputs: Optional[match_outputs.MatchOutputs] = None  # process 0's, written from the spool at the end
        self.camera = match_collection.ImageCameras(args, cameras)
        self.pending: list[Pair] = []
        self.failed: list[tuple[Pair, str]] = []
        self.all_failed: list[tuple[Pair, str]] = []

    def _open_results(self) -> dict[str, Any]:
        """Process 0: the results file opened, left-over parts merged, the outputs opened; the pending pairs (those
        the results file lacks, or an output and the spool) and their pictures."""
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
        done = self.results.done
        pending = self.results.pending(self.pairs)
        if self.spool is not None:
            names = sorted({name for pair in self.pairs for name in pair})
            self.outputs = match_outputs.MatchOutputs(args, ImageHashes(args.images, names))
            pending = [pair for pair in self.pairs if pair not in done
                       or not (self.outputs.has_pair(pair) or self.spool.has_pair(pair))]
        skipped = len(self.pairs) - len(pending)
        if skipped:
            holders = " and ".join([str(args.results), *(self.spool.names if self.spool is not None else [])])
            print(f"kornia-fn match: {holders} {'hold' if self.spool is not None else 'holds'} {skipped} of the "
                  f"{len(self.pairs)} pairs already: skipping them, {len(pending)} to go (--overwrite starts afresh)",
                  file=sys.stderr)
        recorded = [pair for pair in pending if pair in done]  # pending for an output only
        pictures = match_collection.picture_paths(args, [pair for pair in pending if pair not in done],
                                                   self.results.created)
        if pending:
            self.parts.mkdir(parents=True, exist_ok=True)
        replace_pictures = args.overwrite or not self.results.created
        return {"pending": pending, "recorded": recorded, "pictures": pictures, "replace_pictures": replace_pictures}

    def _from_process_zero(self, work: Callable[[], Any]) -> Any:
        """``work()`` on process 0, its value on every process; an input error there is raised on every process,
        so that none waits for the others."""
        state: Any = None
        if self.trainer.global_rank == 0:
            try:
                state = work()
            except (InputError, MatchError) as error:
                state = MatchError(str(error).removeprefix("kornia-fn match: "))
        state = self.trainer.strategy.broadcast(state, src=0)
        if isinstance(state, MatchError):
            self.close()
            raise state
        return state

    def _feature_cache(self, device: torch.device) -> DiskFeatureCache:
        """The features of this run's feature settings (their folder in the parts folder), kept on ``device``."""
        args = self.args
        folder = self.parts / ("features-" + hashlib.sha256(json.dumps(
            [args.features, args.num_features, args.max_size]).encode()).hexdigest()[:16])
        return DiskFeatureCache(folder, match_collection.image_loader(args.images, args.max_size), args.features,
                                args.num_features, device)

    def setup(self, stage: str) -> None:
        state = self._from_process_zero(self._open_results)
        self.pending = state["pending"]
        if not self.pending:
            return
        args, rank, world = self.args, self.trainer.global_rank, self.trainer.world_size
        cache = self._feature_cache(self.trainer.strategy.root_device)
        for name in sorted({name for pair in self.pending for name in pair})[rank::world]:
            try:
                cache.get(name)
            except (MatchError, FileNotFoundError):  # its pairs fail in the pair stage, which names the reason
                pass
        self.trainer.strategy.barrier("features")
        if self.spool is not None:  # the images first, as the one-process loop adds them (and checks held ones)
            self._from_process_zero(lambda: add_images(self.outputs, self.pending, cache, self.camera))
        self.part = ResultsFile(self.parts / f"rank-{rank}.jsonl", self.settings, overwrite=True, info=self.info)
        self.job = match_collection.PairJob(args, self.fn, self.trainer.strategy.root_device, self.amp, self.cameras,
                                         self.truth, self.part, state["pictures"], self.failed, self.spool)
        self.job.replace_pictures = state["replace_pictures"]
        self.job.recorded = set(state["recorded"])
        self.job.camera = self.camera
        self.job.features = cache

    def predict_dataloader(self) -> DataLoader:
        sampler = ShardedBatchSampler(len(self.pending), self.args.batch_size)
        return DataLoader(range(len(self.pending)), batch_sampler=sampler, collate_fn=list)

    def predict_step(self, batch: list[int], batch_idx: int) -> None:
        if self.trainer.global_rank * self.args.batch_size >= len(self.pending):
            return  # the repeated batch of a process without one of its own (ShardedBatchSampler)
        self.job.batch([self.pending[index] for index in batch])

    def on_predict_end(self) -> None:
        self.part.close()
        self.all_failed = [item for failed in _gather(self.failed) for item in failed]  # also a barrier
        if self.results is not None:
            merge_parts(self.results, self.parts)
        self.trainer.strategy.barrier("merged")

    def finish(self) -> None:
        """Process 0, after the pair stage (the other processes may have ended): the spooled pairs into
        ``--database`` / ``--hloc`` (those of a killed run too), then the parts folder removed."""
        if self.outputs is not None and self.spool is not None and self.spool.folder.is_dir():
            written = self.spool.write_into(self.outputs, self.pairs, self._feature_cache(torch.device("cpu")),
                                           self.camera)
            if written:
                print(f"kornia-fn match: wrote {written} pair(s) into {' and '.join(self.spool.names)}",
                      file=sys.stderr)
        shutil.rmtree(self.parts, ignore_errors=True)

    def close(self) -> None:
        """Process 0's results file and outputs closed (nothing to do elsewhere)."""
        if self.results is not None:
            self.results.close()
        if self.outputs is not None:
            self.outputs.close()


def match_distributed(args: argparse.Namespace, fn: torch.nn.Module, amp: Optional[torch.dtype],
                      pairs: Sequence[Pair], settings: Mapping[str, Any], info: Mapping[str, Any],
                      cameras: Optional[Mapping[str, Any]], truth: Optional[Mapping[Pair, tuple]],
                      began: float) -> int:
    """The collection's pair stage on ``--devices`` x ``--num-nodes`` processes (``--strategy``, ``--accelerator``:
    Lightning's names and defaults); process 0 then writes ``--database`` / ``--hloc``, prints the summary and
    returns 0, or 1 if pairs failed; the other processes return 0 (a non-zero exit of a process started by
    Lightning ends the whole job)."""
    trainer = L.Trainer(accelerator=args.accelerator or "auto", devices=args.devices or "auto",
                        num_nodes=args.num_nodes or 1, strategy=args.strategy or "auto", logger=False,
                        enable_checkpointing=False, enable_model_summary=False, use_distributed_sampler=False,
                        enable_progress_bar=not args.no_progress)
    module = CollectionModule(args, fn, amp, pairs, settings, info, cameras, truth)
    try:
        trainer.predict(module, return_predictions=False)
        if trainer.global_rank == 0:
            module.finish()
    finally:
        module.close()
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
