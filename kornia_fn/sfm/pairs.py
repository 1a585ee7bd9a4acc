r"""Putative matches of image pairs through :class:`~kornia_fn.filter.FNFilter` in batches, then the decision.

One pair's journey: the two images' keypoints and descriptors (:class:`ImageEntry`), every keypoint of image 0
matched to its nearest neighbour in image 1 (:func:`kornia_fn.matching.matches_from_features`; for ALIKED the mutual
nearest neighbours, :func:`kornia_fn.matching.mutual_nn_matches`, or LightGlue's matches,
:func:`kornia_fn.matching.lightglue_matches`; all keep the match indices ``idxs`` into both keypoint sets), FNFilter
on a batch of such pairs (its per-match outputs are aligned with the rows of ``idxs``), and
:func:`~kornia_fn.sfm.verification.verify_pairs`. The result (:class:`PairResult`) carries everything a COLMAP
database needs: raw matches, inlier matches, E, F, R, t.
"""

from __future__ import annotations

import dataclasses
import pickle
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any, Callable, NamedTuple, Optional

import torch

from kornia_fn.matching import concat_matches, match_features

from .verification import (VerificationConfig, decide, distinct_matches, distinct_support_of_matches,
                           panoramic_pairs, verification_scores)

__all__ = ["ImageEntry", "PairResult", "filter_pairs"]


class ImageEntry(NamedTuple):
    """One image of a collection, at the resolution its keypoints were found at.

    Attributes:
        keypoints: :math:`(N, 2)` pixels (pixel centres at integers).
        descriptors: :math:`(N, D)`.
        K: :math:`(3, 3)` pixel intrinsics at that resolution.
        size: ``(height, width)`` at that resolution.
    """

    keypoints: torch.Tensor
    descriptors: torch.Tensor
    K: torch.Tensor
    size: tuple[int, int]


class PairResult(NamedTuple):
    """FNFilter's verdict on one pair.

    Attributes:
        name0: image 0.
        name1: image 1.
        idxs: :math:`(M, 2)` int64 raw matches ``[index in image 0's keypoints, index in image 1's]``.
        inliers: :math:`(M,)` bool, the robust fit's inliers, aligned with ``idxs``.
        valid: FNFilter's ``valid`` (a fit ran).
        verified: the decision of :func:`~kornia_fn.sfm.verification.verify_pairs`.
        score: the score that decides it.
        scores: every score of :func:`~kornia_fn.sfm.verification.verification_scores` (floats).
        E: :math:`(3, 3)` essential matrix (NaN when not valid).
        F: :math:`(3, 3)` fundamental matrix in pixels.
        R: :math:`(3, 3)`, with ``t`` :math:`(3, 1)`: :math:`X_1 = R X_0 + t`.
        t: :math:`(3, 1)`.
        panoramic: no parallax (FNFilter's ``no_parallax``: ``R`` is the rotation, ``t`` NaN) and the matches the
            rotation explains, its ``inliers``, pass the decision
            (:func:`~kornia_fn.sfm.verification.panoramic_pairs`): COLMAP's PANORAMIC pair; ``verified`` is False.
        before_network: rejected before FNFilter ran (:func:`filter_pairs`' ``decide_before_network``): its
            distinctive matches' support (``scores["distinct_support"]``) is under ``min_distinct_inliers``; no
            inliers, ``valid`` False, the matrices NaN.
    """

    name0: str
    name1: str
    idxs: torch.Tensor
    inliers: torch.Tensor
    valid: bool
    verified: bool
    score: float
    scores: dict[str, float]
    E: torch.Tensor
    F: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    panoramic: bool = False
    before_network: bool = False


def _batches(pairs: Iterable[tuple[str, str]], size: int) -> Iterator[list[tuple[str, str]]]:
    batch: list[tuple[str, str]] = []
    for pair in pairs:
        batch.append(pair)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def filter_pairs(
    fn: torch.nn.Module,
    images: Mapping[str, ImageEntry],
    pairs: Sequence[tuple[str, str]],
    config: VerificationConfig = VerificationConfig(),
    batch_size: int = 8,
    device: Optional[torch.device] = None,
    features: str = "opencv-sift",
    lightglue: Optional[torch.nn.Module] = None,
    processes: int = 1,
    decide_before_network: bool = False,
) -> Iterator[PairResult]:
    r"""Matches, FNFilter and the verification decision of each pair, ``batch_size`` pairs per forward pass.

    Args:
        fn: an :class:`~kornia_fn.filter.FNFilter` (in eval mode) with a robust step.
        images: the images by name.
        pairs: ``(name0, name1)`` pairs of names in ``images``.
        config: the verification rule.
        batch_size: pairs per FNFilter call.
        device: where FNFilter runs (default: the CPU).
        features: the ``--features`` the keypoints are of: it picks the matcher
            (:func:`kornia_fn.matching.match_features`).
        lightglue: LightGlue's network (:func:`kornia_fn.matching.load_lightglue`) to match ALIKED features with,
            the images' ``size`` its image sizes; ``None``: the features' own matching.
        processes: on the CPU, the batches in this many forked processes, each with its share of torch's threads
            and its own PoseLib step (one process: ``fn``'s ``poselib_workers``); a pair's result is the one
            process's but for the network's float rounding at another thread count. Where the platform cannot
            fork, or on another device, one process.
        decide_before_network: reject, before FNFilter runs, a pair whose distinctive matches (SIFT's ``ratio`` and
            ``mutual``: :func:`~kornia_fn.sfm.verification.distinct_matches`) support fewer than
            ``config.min_distinct_inliers`` (:func:`~kornia_fn.sfm.verification.distinct_support`): the decision
            could not verify it. Matches without those side inputs (ALIKED's, LightGlue's) all go to FNFilter.

    Yields:
        One :class:`PairResult` per pair, in order, on the CPU.

    Example:
        >>> from kornia_fn import FNFilter
        >>> g = torch.Generator().manual_seed(0)
        >>> K = torch.tensor([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
        >>> entry = lambda: ImageEntry(torch.rand(50, 2, generator=g) * 300, torch.rand(50, 8, generator=g), K,
        ...                            (240, 320))
        >>> images = {"a": entry(), "b": entry()}
        >>> fn = FNFilter(pretrained="any")
        >>> result = next(filter_pairs(fn, images, [("a", "b")]))
        >>> result.idxs.shape, result.inliers.shape, result.verified
        (torch.Size([50, 2]), torch.Size([50]), False)
    """
    device = torch.device("cpu") if device is None else device
    batches = list(_batches(pairs, batch_size))
    arguments = (fn, images, config, device, features, lightglue, decide_before_network)
    if processes > 1 and len(batches) > 1 and device.type == "cpu" and _can_fork():
        yield from _in_processes(batches, processes, arguments)
        return
    for batch in batches:
        yield from _filter_batch(*arguments, batch)


def _filter_batch(fn: torch.nn.Module, images: Mapping[str, ImageEntry], config: VerificationConfig,
                  device: torch.device, features: str, lightglue: Optional[torch.nn.Module],
                  decide_before_network: bool, batch: Sequence[tuple[str, str]]) -> Iterator[PairResult]:
    """:func:`filter_pairs` on one batch."""
    matches = []
    for name0, name1 in batch:
        a, b = images[name0], images[name1]
        m = match_features(features, a.keypoints, a.descriptors, b.keypoints, b.descriptors, lightglue, a.size,
                           b.size)
        matches.append({k: v.float() if v.is_floating_point() else v for k, v in m.items()})
    support = None
    if decide_before_network:
        K0 = torch.stack([images[name0].K for name0, _ in batch])
        K1 = torch.stack([images[name1].K for _, name1 in batch])
        support = distinct_support_of_matches(matches, K0, K1, config)
    rejected = [False] * len(batch) if support is None else (support < config.min_distinct_inliers).tolist()
    searched = [b for b, no in enumerate(rejected) if not no]
    verdicts = (dict(zip(searched, _network_verdicts(fn, images, config, device, [batch[b] for b in searched],
                                                     [matches[b] for b in searched])))
                if searched else {})
    for b, (name0, name1) in enumerate(batch):
        if b in verdicts:
            result = verdicts[b]
            yield result if support is None else result._replace(
                scores={**result.scores, "distinct_support": float(support[b])})
        else:
            yield _rejected_before_network(name0, name1, matches[b]["idxs"].cpu(), float(support[b]))


def _rejected_before_network(name0: str, name1: str, idxs: torch.Tensor, support: float) -> PairResult:
    """The result of a pair that FNFilter never saw: its raw matches, no inliers, no geometry."""
    nan = torch.full((3, 3), torch.nan)
    scores = {"inlier_weight": 0.0, "inliers": 0.0, "inlier_ratio": 0.0, "num_matches": float(idxs.shape[0]),
              "distinct_inliers": 0.0, "distinct_support": support}
    return PairResult(name0, name1, idxs, torch.zeros(idxs.shape[0], dtype=torch.bool), False, False, 0.0, scores,
                      nan, nan.clone(), nan.clone(), torch.full((3, 1), torch.nan), before_network=True)


def _network_verdicts(fn: torch.nn.Module, images: Mapping[str, ImageEntry], config: VerificationConfig,
                      device: torch.device, batch: Sequence[tuple[str, str]],
                      matches: Sequence[Mapping[str, torch.Tensor]]) -> Iterator[PairResult]:
    """FNFilter on the pairs ``batch`` (their ``matches``) and the decision."""
    data = {k: v.to(device) for k, v in concat_matches(matches).items()}
    K0 = torch.stack([images[name0].K for name0, _ in batch]).float().to(device)
    K1 = torch.stack([images[name1].K for _, name1 in batch]).float().to(device)
    with torch.inference_mode():
        out = fn({**data, "K0": K0, "K1": K1})
    out = {k: v.cpu() for k, v in out.items() if isinstance(v, torch.Tensor)}
    batch_indexes = data["batch_indexes"].cpu()
    scores = verification_scores(out, batch_indexes, distinct=distinct_matches(data))
    valid = out["valid"]
    verified, score = decide(scores, valid, config)
    panoramic = panoramic_pairs(scores, out, config)
    for b, (name0, name1) in enumerate(batch):
        rows = batch_indexes == b
        yield PairResult(
            name0, name1, matches[b]["idxs"].cpu(), out["inliers"][rows], bool(valid[b]), bool(verified[b]),
            float(score[b]), {k: float(v[b]) for k, v in scores.items()},
            out["E"][b], out["F"][b], out["R"][b], out["t"][b], bool(panoramic[b]))


def _can_fork() -> bool:
    import multiprocessing

    return "fork" in multiprocessing.get_all_start_methods()


#: What the forked processes of :func:`_in_processes` read: the batches and :func:`_filter_batch`'s arguments.
_FORKED: dict[str, Any] = {}


def _die_with_parent(parent: int) -> None:
    """End this forked process when its parent does (Linux's ``PR_SET_PDEATHSIG``; elsewhere nothing): a pool
    whose parent was killed (``kill -9``, a C library's own signal handler) would block on its task queue for
    ever."""
    import ctypes
    import os
    import signal
    import sys

    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            return
        if os.getppid() != parent:  # the parent died before the call
            os._exit(1)


def _start_process(threads: int, parent: int) -> None:
    """A forked process's set-up: its share of torch's threads, its PoseLib step in itself, its end with its
    parent's; Ctrl-C is the parent's to handle (a terminal sends it to the whole group: each worker printed its
    traceback), SIGTERM (the parent's ``terminate``) ends it at once."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent(parent)
    torch.set_num_threads(threads)
    fn = _FORKED["arguments"][0]
    if getattr(fn, "robust", None) is not None:
        fn.robust = dataclasses.replace(fn.robust, poselib_workers=1)


def _packed(results: list[PairResult]) -> bytes:
    """A forked process's results as plain pickle bytes: the pool's own pickler (torch's reductions) would send every
    tensor's storage through shared memory and a file descriptor handed over a socket, which the parent receives one
    at a time."""
    return pickle.dumps(results, protocol=pickle.HIGHEST_PROTOCOL)


def _batch_in_process(index: int) -> bytes:
    return _packed(list(_filter_batch(*_FORKED["arguments"], _FORKED["batches"][index])))


def _in_processes(batches: list[list[tuple[str, str]]], processes: int, arguments: tuple) -> Iterator[PairResult]:
    """Every batch's results, in order, computed in ``processes`` forked processes. They inherit the images and the
    filter (nothing is pickled but the results) and end with the call: on an error, Ctrl-C or a caller that stops
    reading, at once (``multiprocessing.Pool.terminate``; a ``ProcessPoolExecutor`` whose workers were terminated
    hung its shutdown now and then, its manager thread busy)."""
    import gc
    import multiprocessing
    import os

    threads = max(1, torch.get_num_threads() // processes)
    _FORKED.update(batches=batches, arguments=arguments)
    # What is alive now (torch's millions of objects, the images) leaves the collector's walks, the forked processes'
    # too: Python's advice before a fork (their pages stay shared, their collections short). A caller's own freeze
    # is left as it was.
    thaw = gc.get_freeze_count() == 0
    gc.freeze()
    try:
        pool = multiprocessing.get_context("fork").Pool(min(processes, len(batches)), initializer=_start_process,
                                                       initargs=(threads, os.getpid()))
    except BaseException:
        if thaw:
            gc.unfreeze()
        _FORKED.clear()
        raise
    try:
        for packed in pool.imap(_batch_in_process, range(len(batches))):
            yield from pickle.loads(packed)
    except BaseException:  # the batches not done are not waited for
        _despite_interrupts(pool.terminate)
        raise
    else:
        pool.close()
    finally:
        _despite_interrupts(pool.join)
        _FORKED.clear()
        if thaw:
            gc.unfreeze()


def _despite_interrupts(step: Callable[[], None]) -> None:
    """``step()`` run to its end however many Ctrl-C come meanwhile (``timeout`` and a terminal each send one):
    a pool's ``terminate`` cut short by the second hung its ``join`` for ever."""
    while True:
        try:
            step()
            return
        except KeyboardInterrupt:
            continue
