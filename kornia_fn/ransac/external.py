r"""Robust relative pose: PoseLib's LO-RANSAC, OpenCV's RANSAC / USAC / MAGSAC++ / LMedS and Kornia's RANSAC.

One entry point names the estimator by string: :func:`relative_pose` (normalized coordinates and the pairs' focal
lengths) and :func:`relative_pose_from_pixels` (pixel keypoints and intrinsics) dispatch to the methods of
:data:`POSE_METHODS` and return a :class:`RobustPose` (``E``, ``R``, ``t``, ``inliers``, ``valid``, ``attempts``).
Their settings come from a named protocol (:data:`PROTOCOLS`):

- ``"strong"`` (the default, the honest baseline): the inlier threshold is **1 pixel**, converted per pair by its
  focal length where an estimator works in normalized coordinates; OpenCV runs 10,000 iterations at confidence
  0.99999; PoseLib keeps its own LO-RANSAC defaults (``success_prob`` 0.9999, up to 100,000 iterations); Kornia
  runs at confidence 0.99999 with its default 10 batches of hypotheses.
- ``"paper"`` (FN-Net's / OANet's "with RANSAC" protocol, :data:`PAPER_PROTOCOL`): a fixed threshold of ``1e-3``
  in normalized units, confidence 0.999 and 1,000 iterations, for every method (Kornia: its own 10 batches).

Conventions (checked numerically against :func:`kornia_fn.geometry.essential_from_pose` in the tests): ``x0`` are
the points of the first image and go to OpenCV as ``points1`` (PoseLib's ``points2D_1``), ``x1`` as ``points2``;
``E`` satisfies :math:`x_1^\top E x_0 = 0`, Kornia's convention, and the pose is the motion
:math:`X_1 = R X_0 + t` with unit ``t``, the convention of :mod:`kornia_fn.geometry` (PoseLib's ``CameraPose`` of
the second camera is that motion). Thresholds are on the Sampson distance.

The practitioner's SIFT baseline offers an estimator only the matches that pass Lowe's ratio test at
:data:`LOWE_RATIO` (0.8), optionally also the mutual check: :func:`ratio_test_mask`.

Failures: a pair with fewer than :data:`MIN_POINTS` usable correspondences fails at once. Otherwise an estimator
error (OpenCV 5.1's five-point solver raises ``cv2.error`` from ``solvePoly`` on some degenerate samples) or an
estimate without a model is retried with the next seed, up to ``retries`` more times, for every method alike.
A pair that still fails has ``valid`` (``success``) ``False``, NaN matrices and no inliers; nothing raises.

OpenCV and PoseLib are imported inside the functions only: importing this module needs torch, kornia and numpy
alone. Every function works pair by pair (OpenCV and PoseLib on the CPU) and returns tensors on the input's
device and in its floating dtype.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
from collections.abc import Iterator
from typing import Any, Callable, NamedTuple, Optional, Union

import numpy as np
import torch
from kornia.core.check import KORNIA_CHECK, KORNIA_CHECK_SHAPE
from kornia.geometry.epipolar import sampson_epipolar_distance

from ..checks import check_intrinsics, check_rotation, check_translation
from ..errors import InputError
from ..geometry import (NO_PARALLAX_THRESHOLDS, essential_from_pose, normalize_keypoints, pose_from_essential,
                        rotation_explains)
from ..intrinsics import mean_focal
from ._core import DEFAULT_THRESHOLD_PX

__all__ = [
    "DEFAULT_RETRIES",
    "LOWE_RATIO",
    "MIN_POINTS",
    "PAPER_PROTOCOL",
    "POSE_METHODS",
    "PROTOCOLS",
    "ROBUST_METHODS",
    "RobustPose",
    "RobustSettings",
    "poselib_available",
    "poselib_processes",
    "protocol_settings",
    "ratio_test_mask",
    "refine_pose_from_pixels",
    "relative_pose",
    "relative_pose_from_pixels",
]

#: The five-point solver needs at least this many correspondences; fewer gives a failed pair.
MIN_POINTS = 5

#: Lowe's ratio test's threshold (the practitioner's default): :func:`ratio_test_mask` keeps a ratio at most this.
LOWE_RATIO = 0.8

#: Extra attempts, each with the next seed, before a pair counts as failed.
DEFAULT_RETRIES = 3

#: The OpenCV ``method`` names of :func:`relative_pose`, and the OpenCV flag each stands for.
ROBUST_METHODS = {"ransac": "RANSAC", "usac": "USAC_DEFAULT", "magsac": "USAC_MAGSAC", "lmeds": "LMEDS"}

#: The ``method`` names of :func:`relative_pose`: PoseLib's LO-RANSAC, the OpenCV methods, Kornia's RANSAC.
POSE_METHODS = ("poselib", "usac", "magsac", "ransac", "lmeds", "kornia")


@dataclasses.dataclass(frozen=True)
class RobustSettings:
    """The settings of one robust estimator.

    Args:
        threshold: inlier threshold on the Sampson distance, in ``unit``.
        unit: ``"px"`` (pixels: divided by the pair's focal length for estimators in normalized coordinates) or
            ``"normalized"`` (normalized camera units for every pair).
        confidence: RANSAC confidence (OpenCV's ``prob``, PoseLib's ``success_prob``, Kornia's ``confidence``);
            ``None`` keeps the estimator's own default.
        max_iters: iteration cap (OpenCV's ``maxIters``, PoseLib's ``max_iterations``, Kornia's ``max_iter``,
            which counts batches of hypotheses); ``None`` keeps the estimator's own default.
    """

    threshold: float
    unit: str = "px"
    confidence: Optional[float] = None
    max_iters: Optional[int] = None

    def __post_init__(self) -> None:
        KORNIA_CHECK(self.unit in ("px", "normalized"), f"unit must be 'px' or 'normalized', got {self.unit!r}")
        KORNIA_CHECK(np.isfinite(self.threshold) and self.threshold > 0,
                     f"threshold must be positive and finite, got {self.threshold}")
        KORNIA_CHECK(self.confidence is None or 0 < self.confidence < 1,
                     f"confidence must lie in (0, 1), got {self.confidence}")
        KORNIA_CHECK(self.max_iters is None or self.max_iters >= 1, f"max_iters must be >= 1, got {self.max_iters}")


#: FN-Net's / OANet's "with RANSAC" protocol: 1e-3 in normalized units, confidence 0.999, 1,000 iterations.
PAPER_PROTOCOL = RobustSettings(1e-3, "normalized", 0.999, 1000)

#: Settings by protocol and estimator family (``"opencv"``, ``"poselib"``, ``"kornia"``); see the module docstring.
PROTOCOLS: dict[str, dict[str, RobustSettings]] = {
    "strong": {
        "opencv": RobustSettings(DEFAULT_THRESHOLD_PX, "px", 0.99999, 10_000),
        "poselib": RobustSettings(DEFAULT_THRESHOLD_PX, "px"),
        "kornia": RobustSettings(DEFAULT_THRESHOLD_PX, "px", 0.99999),
    },
    "paper": {"opencv": PAPER_PROTOCOL, "poselib": PAPER_PROTOCOL,
              "kornia": dataclasses.replace(PAPER_PROTOCOL, max_iters=None)},
}


class RobustPose(NamedTuple):
    r"""What :func:`relative_pose` returns for a batch of ``B`` pairs of ``N`` correspondences.

    Attributes:
        E: :math:`(B, 3, 3)` essential matrices, :math:`x_1^\top E x_0 = 0`, unit Frobenius norm (NaN if failed).
        R: :math:`(B, 3, 3)` rotations of the motion :math:`X_1 = R X_0 + t` (NaN if failed).
        t: :math:`(B, 3, 1)` unit translations (NaN if failed).
        inliers: :math:`(B, N)` bool, the estimator's inliers (never outside the offered mask; none if failed).
        valid: :math:`(B,)` bool, ``False`` for a failed pair.
        attempts: :math:`(B,)` int64, estimator calls made (0 with too few points; above 1 after a retry).
    """

    E: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    inliers: torch.Tensor
    valid: torch.Tensor
    attempts: torch.Tensor


def _family(method: str) -> str:
    return method if method in ("poselib", "kornia") else "opencv"


def _check_method(method: str) -> None:
    if method not in POSE_METHODS:
        raise ValueError(f"unknown robust method {method!r}; known methods: {', '.join(POSE_METHODS)}")


def protocol_settings(method: str, protocol: Union[str, RobustSettings] = "strong") -> RobustSettings:
    """The :class:`RobustSettings` a named protocol gives a method (a :class:`RobustSettings` passes through).

    Args:
        method: one of :data:`POSE_METHODS`.
        protocol: ``"strong"`` or ``"paper"`` (:data:`PROTOCOLS`), or explicit settings.

    Returns:
        The settings.

    Example:
        >>> protocol_settings("usac")
        RobustSettings(threshold=1.0, unit='px', confidence=0.99999, max_iters=10000)
        >>> protocol_settings("poselib", "paper").threshold
        0.001
    """
    _check_method(method)
    if isinstance(protocol, RobustSettings):
        return protocol
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; known protocols: {', '.join(PROTOCOLS)}")
    return PROTOCOLS[protocol][_family(method)]


def _import(name: str, needs: str) -> Any:
    """The optional module ``name``, or an ImportError that says what needs it and how to install it."""
    try:
        return importlib.import_module(name)
    except ImportError as error:
        raise ImportError(f"{needs} (pip install {_INSTALL[name]}, or kornia-fn[robust])") from error


#: The pip requirement of each optional module.
_INSTALL = {"cv2": "opencv-python-headless", "poselib": "'poselib>=2.0.5,<3'"}


def _import_cv2() -> Any:
    return _import("cv2", "the OpenCV methods need the `opencv-python-headless` package")


def _import_poselib() -> Any:
    return _import("poselib", "method 'poselib' needs the `poselib` package")


def poselib_available() -> bool:
    """Whether PoseLib imports: FNFilter's ``robust="auto"`` runs it on CPU, else the guided step.

    Example:
        >>> isinstance(poselib_available(), bool)
        True
    """
    try:
        importlib.import_module("poselib")
    except ImportError:
        return False
    return True


def _cv2_method(method: str) -> int:
    cv2 = _import_cv2()
    KORNIA_CHECK(method in ROBUST_METHODS, f"method must be one of {sorted(ROBUST_METHODS)}, got {method!r}")
    return int(getattr(cv2, ROBUST_METHODS[method]))


def _attempt_seeds(seed: Optional[int], retries: int) -> Iterator[Optional[int]]:
    """The seed of every attempt: ``seed``, ``seed + 1``, ...; ``None`` every time without a seed."""
    KORNIA_CHECK(retries >= 0, f"retries must be >= 0, got {retries}")
    for attempt in range(retries + 1):
        yield None if seed is None else int(seed) + attempt


def _with_retries(solve: Callable[[Optional[int]], Optional[tuple]], seed: Optional[int],
                  retries: int) -> tuple[Optional[tuple], int]:
    """The first result of ``solve(seed)`` that is not ``None``, over the attempts' seeds, and the calls made."""
    attempts = 0
    for attempt_seed in _attempt_seeds(seed, retries):
        attempts += 1
        result = solve(attempt_seed)
        if result is not None:
            return result, attempts
    return None, attempts


def _check_inputs(x0: torch.Tensor, x1: torch.Tensor, mask: Optional[torch.Tensor]) -> torch.Tensor:
    """Validate shapes; return the ``(B, N)`` bool mask of offered, finite correspondences (on the CPU)."""
    KORNIA_CHECK_SHAPE(x0, ["B", "N", "2"])
    KORNIA_CHECK_SHAPE(x1, ["B", "N", "2"])
    KORNIA_CHECK(x0.shape == x1.shape, f"x0 and x1 must have the same shape, got {x0.shape} and {x1.shape}")
    offered = torch.ones(x0.shape[:2], dtype=torch.bool) if mask is None else mask.detach().cpu().to(torch.bool)
    KORNIA_CHECK(offered.shape == x0.shape[:2], f"mask must be (B, N) = {tuple(x0.shape[:2])}, got {offered.shape}")
    finite = torch.isfinite(x0.detach().cpu()).all(-1) & torch.isfinite(x1.detach().cpu()).all(-1)
    return offered & finite


def _out_dtype(x: torch.Tensor) -> torch.dtype:
    return x.dtype if x.is_floating_point() else torch.get_default_dtype()


def _best_of_stacked(E_stack: np.ndarray, p0: np.ndarray, p1: np.ndarray, threshold: float) -> np.ndarray:
    """The 3x3 solution of a ``(3k, 3)`` stack with the most Sampson inliers (OpenCV stacks up to 10 solutions)."""
    Es = torch.from_numpy(E_stack.reshape(-1, 3, 3).copy())
    k = Es.shape[0]
    if k == 1:
        return E_stack.reshape(3, 3)
    a = torch.from_numpy(p0)[None].expand(k, -1, -1)
    b = torch.from_numpy(p1)[None].expand(k, -1, -1)
    counts = (sampson_epipolar_distance(a, b, Es, squared=True) <= threshold**2).sum(dim=1)
    return Es[int(torch.argmax(counts))].numpy()


def _find_essential_np(
    p0: np.ndarray,
    p1: np.ndarray,
    method: int,
    threshold: float,
    confidence: float,
    max_iters: int,
    seed: Optional[int],
) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    """One pair through ``cv2.findEssentialMat``: ``(E (3, 3), inliers (n,) bool)`` or ``(None, None)``."""
    cv2 = _import_cv2()

    if p0.shape[0] < MIN_POINTS:
        return None, None
    if seed is not None:
        cv2.setRNGSeed(int(seed))
    try:
        E, inl = cv2.findEssentialMat(
            p0, p1, np.eye(3), method=method, prob=confidence, threshold=threshold, maxIters=int(max_iters)
        )
    except cv2.error:
        return None, None
    if E is None or E.size == 0 or E.shape[0] % 3 != 0 or not np.isfinite(E).all():
        return None, None
    if E.shape[0] > 3:
        E = _best_of_stacked(E, p0, p1, threshold)
        inl = (
            sampson_epipolar_distance(torch.from_numpy(p0)[None], torch.from_numpy(p1)[None], torch.from_numpy(E)[None])
            <= threshold**2
        )[0].numpy()
    else:
        inl = np.ones(p0.shape[0], dtype=bool) if inl is None else inl.reshape(-1) > 0
    norm = np.linalg.norm(E)
    if not norm > 0:
        return None, None
    return E / norm, inl


def _offered_pairs(
    x0: torch.Tensor, x1: torch.Tensor, mask: Optional[torch.Tensor]
) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Per pair: its index, the indices of its offered correspondences and their float64 points ``(M, 2)``."""
    offered = _check_inputs(x0, x1, mask)
    a = x0.detach().cpu().to(torch.float64).numpy()
    b = x1.detach().cpu().to(torch.float64).numpy()
    for i in range(x0.shape[0]):
        idx = np.flatnonzero(offered[i].numpy())
        yield i, idx, np.ascontiguousarray(a[i, idx]), np.ascontiguousarray(b[i, idx])


def _to_torch(like: torch.Tensor, *arrays: np.ndarray, floating: bool = True) -> tuple[torch.Tensor, ...]:
    """Numpy results as tensors on ``like``'s device (floating ones in its output dtype)."""
    dtype = _out_dtype(like) if floating else None
    return tuple(torch.from_numpy(a).to(device=like.device, dtype=dtype) for a in arrays)


def _recover_pose_np(
    E: np.ndarray, p0: np.ndarray, p1: np.ndarray, inl: np.ndarray
) -> Optional[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``cv2.recoverPose`` on the estimator's inliers: ``(R, t (3, 1), inliers passing cheirality)`` or ``None``."""
    cv2 = _import_cv2()
    cv_mask = inl.astype(np.uint8).reshape(-1, 1)
    try:
        n, R, t, cv_mask = cv2.recoverPose(E, p0, p1, np.eye(3), mask=cv_mask)
    except cv2.error:
        return None
    if n <= 0 or not (np.isfinite(R).all() and np.isfinite(t).all()):
        return None
    return R, t.reshape(3, 1), cv_mask.reshape(-1) > 0


class _Pair(NamedTuple):
    """One pair's offered correspondences: normalized points, the points PoseLib gets and its cameras."""

    p0: np.ndarray  # (M, 2) normalized, float64
    p1: np.ndarray
    kp0: np.ndarray  # (M, 2) pixels (or the normalized points, with identity cameras)
    kp1: np.ndarray
    camera0: dict
    camera1: dict
    focal: float  # pixels per normalized unit of the cameras above: PoseLib's threshold is ``threshold * focal``


#: A solved pair: ``E`` (3, 3), ``R`` (3, 3), ``t`` (3, 1), inliers (M,) bool.
_Solution = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _solve_opencv(flag: int, pair: _Pair, threshold: float, settings: RobustSettings,
                  seed: Optional[int]) -> Optional[_Solution]:
    # None: findEssentialMat's own defaults
    confidence = 0.999 if settings.confidence is None else settings.confidence
    max_iters = 1000 if settings.max_iters is None else settings.max_iters
    E, inl = _find_essential_np(pair.p0, pair.p1, flag, threshold, confidence, max_iters, seed)
    if E is None:
        return None
    pose = _recover_pose_np(E, pair.p0, pair.p1, inl)
    return None if pose is None else (E, *pose)


def _poselib_options(threshold_px: float, settings: RobustSettings, seed: Optional[int]) -> dict:
    options: dict[str, Any] = {"max_epipolar_error": float(threshold_px)}
    if seed is not None:
        options["seed"] = int(seed)
    if settings.confidence is not None:
        options["success_prob"] = float(settings.confidence)
    if settings.max_iters is not None:
        options["max_iterations"] = int(settings.max_iters)
        options["min_iterations"] = min(1000, int(settings.max_iters))  # PoseLib's default minimum is 1000
    return options


def _solve_poselib(pair: _Pair, threshold: float, settings: RobustSettings,
                   seed: Optional[int]) -> Optional[_Solution]:
    poselib = _import_poselib()
    options = _poselib_options(threshold * pair.focal, settings, seed)
    try:
        pose, info = poselib.estimate_relative_pose(pair.kp0, pair.kp1, pair.camera0, pair.camera1, options, {})
    except RuntimeError:
        return None
    inl = np.asarray(info["inliers"], dtype=bool).reshape(-1)
    R, t = np.asarray(pose.R, np.float64), np.asarray(pose.t, np.float64).reshape(3, 1)
    norm = np.linalg.norm(t)
    if inl.sum() < MIN_POINTS or not (np.isfinite(R).all() and np.isfinite(t).all() and norm > 0):
        return None
    t = t / norm
    E = essential_from_pose(torch.from_numpy(R)[None], torch.from_numpy(t)[None])[0].numpy()
    return E, R, t, inl


def _kornia_estimator(threshold: float, settings: RobustSettings, seed: Optional[int]) -> Any:
    from kornia.geometry.ransac import RANSAC

    options: dict[str, Any] = {}
    if settings.confidence is not None:
        options["confidence"] = settings.confidence
    if settings.max_iters is not None:
        options["max_iter"] = settings.max_iters
    return RANSAC("essential", inl_th=threshold, seed=seed, **options)


def _kornia_essential_pair(
    estimator: Any, p0: torch.Tensor, p1: torch.Tensor
) -> Optional[tuple[torch.Tensor, torch.Tensor]]:
    """Kornia's RANSAC on one pair: ``(unit-norm E, inliers)`` or ``None`` for its "no model" result."""
    try:
        E, inl = estimator(p0, p1)
    except ValueError:
        return None
    norm = E.norm()
    if not bool(torch.isfinite(E).all()) or not bool(norm > 0):
        return None
    return E / norm, inl


def _solve_kornia(device: torch.device, dtype: torch.dtype, pair: _Pair, threshold: float,
                  settings: RobustSettings, seed: Optional[int]) -> Optional[_Solution]:
    p0 = torch.from_numpy(pair.p0).to(device=device, dtype=dtype)
    p1 = torch.from_numpy(pair.p1).to(device=device, dtype=dtype)
    found = _kornia_essential_pair(_kornia_estimator(threshold, settings, seed), p0, p1)
    if found is None:
        return None
    E, inl = found
    R, t, count = pose_from_essential(E[None], p0[None], p1[None], mask=inl[None])
    if int(count[0]) <= 0:
        return None
    as_np = [v.detach().cpu().double().numpy() for v in (E, R[0], t[0])]
    return as_np[0], as_np[1], as_np[2], inl.cpu().numpy()


def _solver(method: str, device: torch.device, dtype: torch.dtype) -> Callable[..., Optional[_Solution]]:
    """``solve(pair, normalized threshold, settings, seed)`` of a method."""
    if method == "poselib":
        _import_poselib()  # fail early, with the package's name
        return _solve_poselib
    if method == "kornia":
        return lambda *args: _solve_kornia(device, dtype, *args)
    flag = _cv2_method(method)
    return lambda *args: _solve_opencv(flag, *args)


def _pinhole(K: np.ndarray) -> dict:
    """PoseLib's ``PINHOLE`` camera dict of the intrinsics ``K`` (3, 3): ``[fx, fy, cx, cy]``."""
    return {"model": "PINHOLE", "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}


def _pose_pairs(x0: torch.Tensor, x1: torch.Tensor, mask: Optional[torch.Tensor], focal: np.ndarray,
                pixels: Optional[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
                ) -> Iterator[tuple[int, np.ndarray, _Pair]]:
    """Per pair: its index, its offered indices and its :class:`_Pair` (identity cameras without ``pixels``)."""
    identity = {"model": "PINHOLE", "params": [1.0, 1.0, 0.0, 0.0]}
    for i, idx, p0, p1 in _offered_pairs(x0, x1, mask):
        if pixels is None:
            yield i, idx, _Pair(p0, p1, p0, p1, identity, identity, 1.0)
            continue
        kp0, kp1, K0, K1 = pixels
        cameras = [_pinhole(K[i]) for K in (K0, K1)]
        yield i, idx, _Pair(p0, p1, np.ascontiguousarray(kp0[i, idx]), np.ascontiguousarray(kp1[i, idx]),
                            *cameras, float(focal[i]))


def _process_pool(workers: int):
    """A pool of ``workers`` processes, forked where the platform has ``fork`` (nothing to import in them)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method))


class _KeptPool:
    """The pool of a :func:`poselib_processes` block, started at its first use."""

    def __init__(self, workers: int) -> None:
        self.workers, self.pool = workers, None

    def get(self):
        if self.pool is None:
            self.pool = _process_pool(self.workers)
        return self.pool


#: The open :func:`poselib_processes` blocks, innermost last.
_KEPT_POOLS: list[_KeptPool] = []


@contextlib.contextmanager
def poselib_processes(workers: int) -> Iterator[None]:
    r"""One pool of ``workers`` processes for every PoseLib call in the block that runs in ``workers`` processes,
    instead of a pool per call.

    Starting a pool costs tens of milliseconds in a process that holds a network (60-70 ms on the 2-core machine,
    2026-12-24), more than a call on a few easy pairs takes; a tool that makes many calls (``kornia-fn match``'s
    pair stage) keeps one. The processes start at the first such call and end with the block, so that none outlives it
    holding a copy of the caller's open files (a forked child keeps the file locks it inherited). The results are
    those of a pool per call.

    Args:
        workers: the pool's processes, at least 1 (1: no pool, nothing changes).

    Example:
        >>> K = torch.tensor([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]]).expand(2, 3, 3)
        >>> with poselib_processes(2):
        ...     out = relative_pose_from_pixels(torch.rand(2, 4, 2), torch.rand(2, 4, 2), K, K, "poselib", workers=2)
        >>> out.valid.tolist()  # four matches are too few: failed pairs, without a process started
        [False, False]
    """
    _check_workers(workers, "poselib")
    kept = _KeptPool(workers)
    _KEPT_POOLS.append(kept)
    try:
        yield
    finally:
        _KEPT_POOLS.remove(kept)
        if kept.pool is not None:
            kept.pool.shutdown(wait=True, cancel_futures=True)


def _in_processes(jobs: list[tuple], workers: int) -> list[tuple[Optional[_Solution], int]]:
    """:func:`_solve_poselib_job` of every job in the pool of the innermost :func:`poselib_processes` block of
    ``workers`` processes, or else in a pool of this call's, of at most ``workers`` processes, that ends with it (so
    that none outlives the call holding a copy of the caller's open files)."""
    kept = next((pool for pool in reversed(_KEPT_POOLS) if pool.workers == workers), None)
    if kept is not None:
        return list(kept.get().map(_solve_poselib_job, jobs))
    with _process_pool(min(workers, len(jobs))) as pool:
        return list(pool.map(_solve_poselib_job, jobs))


def _solve_poselib_job(job: tuple) -> tuple[Optional[_Solution], int]:
    """One pair's PoseLib estimate with its retries, in a worker process."""
    pair, threshold, settings, seed, retries = job
    return _with_retries(lambda s: _solve_poselib(pair, threshold, settings, s), seed, retries)


def _check_workers(workers: int, method: str) -> None:
    KORNIA_CHECK(isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1,
                 f"workers must be an integer >= 1, got {workers!r}")
    KORNIA_CHECK(workers == 1 or method == "poselib",
                 f"workers > 1 runs PoseLib's pairs in processes; method {method!r} runs in this process (OpenCV "
                 "releases the GIL: use threads around it), so pass workers=1")


def _relative_pose_normalized(
    x0: torch.Tensor,
    x1: torch.Tensor,
    mask: Optional[torch.Tensor],
    method: str,
    settings: RobustSettings,
    focal: np.ndarray,
    pixels: Optional[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    seed: Optional[int],
    retries: int,
    workers: int = 1,
    check_parallax: bool = True,
) -> RobustPose:
    """The batch loop of every method: per pair, the normalized threshold, the solver and its retries (PoseLib's
    pairs in ``workers`` processes when more than one); with ``check_parallax`` a pair without parallax made
    invalid."""
    solve = _solver(method, x0.device, _out_dtype(x0))
    B, N = x0.shape[:2]
    E_out, R_out = np.full((B, 3, 3), np.nan), np.full((B, 3, 3), np.nan)
    t_out = np.full((B, 3, 1), np.nan)
    inl_out = np.zeros((B, N), dtype=bool)
    ok = np.zeros(B, dtype=bool)
    attempts = np.zeros(B, dtype=np.int64)
    jobs = []
    for i, idx, pair in _pose_pairs(x0, x1, mask, focal, pixels):
        if len(idx) >= MIN_POINTS:
            jobs.append((i, idx, pair, settings.threshold / focal[i] if settings.unit == "px" else settings.threshold))
    if workers > 1 and len(jobs) > 1:
        results = _in_processes([(pair, threshold, settings, seed, retries) for _, _, pair, threshold in jobs],
                                workers)
    else:
        results = (_with_retries(lambda s: solve(pair, threshold, settings, s), seed, retries)
                   for _, _, pair, threshold in jobs)
    thresholds = np.full(B, np.nan)
    for (i, idx, _, threshold), (found, calls) in zip(jobs, results):
        attempts[i] = calls
        if found is None:
            continue
        E_out[i], R_out[i], t_out[i], ok[i] = found[0], found[1], found[2], True
        inl_out[i, idx[found[3]]] = True
        thresholds[i] = threshold
    pose = RobustPose(*_to_torch(x0, E_out, R_out, t_out), *_to_torch(x0, inl_out, ok, attempts, floating=False))
    if not check_parallax:
        return pose
    return _without_parallax_invalid(x0, x1, pose, torch.from_numpy(thresholds).to(x0.device))


def _without_parallax_invalid(x0: torch.Tensor, x1: torch.Tensor, pose: RobustPose,
                              threshold: torch.Tensor) -> RobustPose:
    """``pose`` with the pairs whose inliers a rotation alone explains within :data:`~kornia_fn.geometry.NO_PARALLAX_THRESHOLDS`
    inlier thresholds (:func:`~kornia_fn.geometry.rotation_explains`: no parallax, ``t`` undetermined) made invalid,
    as a failed fit."""
    flat = pose.valid & rotation_explains(x0, x1, pose.inliers, NO_PARALLAX_THRESHOLDS * threshold)
    if not bool(flat.any()):
        return pose
    nan = torch.full_like(pose.E, float("nan"))
    return pose._replace(E=torch.where(flat[:, None, None], nan, pose.E), R=torch.where(flat[:, None, None], nan, pose.R),
                         t=torch.where(flat[:, None, None], torch.full_like(pose.t, float("nan")), pose.t),
                         inliers=pose.inliers & ~flat[:, None], valid=pose.valid & ~flat)


def _focal_per_pair(focal: Union[float, torch.Tensor, None], batch: int, settings: RobustSettings) -> np.ndarray:
    if focal is None:
        KORNIA_CHECK(settings.unit == "normalized",
                     "focal (pixels, per pair) is needed to convert a threshold in pixels; pass focal=mean_focal(K0, "
                     "K1), use relative_pose_from_pixels, or a protocol with a normalized threshold ('paper')")
        return np.ones(batch)
    values = torch.as_tensor(focal, dtype=torch.float64).detach().cpu().reshape(-1)
    values = values.expand(batch) if values.numel() == 1 else values
    KORNIA_CHECK(values.shape == (batch,), f"focal must be a number or have shape ({batch},), got {tuple(values.shape)}")
    KORNIA_CHECK(bool(torch.isfinite(values).all() & (values > 0).all()), "focal must be positive and finite")
    return values.numpy().copy()


def _settings(method: str, protocol: Union[str, RobustSettings], threshold: Optional[float],
              confidence: Optional[float], max_iters: Optional[int]) -> RobustSettings:
    settings = protocol_settings(method, protocol)
    overrides = {k: v for k, v in (("threshold", threshold), ("confidence", confidence), ("max_iters", max_iters))
                 if v is not None}
    return dataclasses.replace(settings, **overrides)


def relative_pose(
    x0: torch.Tensor,
    x1: torch.Tensor,
    method: str,
    mask: Optional[torch.Tensor] = None,
    *,
    focal: Union[float, torch.Tensor, None] = None,
    protocol: Union[str, RobustSettings] = "strong",
    threshold: Optional[float] = None,
    confidence: Optional[float] = None,
    max_iters: Optional[int] = None,
    seed: Optional[int] = 0,
    retries: int = DEFAULT_RETRIES,
    workers: int = 1,
) -> RobustPose:
    r"""Robust relative pose of every pair from normalized coordinates, by a method named in :data:`POSE_METHODS`.

    ``"poselib"`` is PoseLib's LO-RANSAC (``poselib.estimate_relative_pose``, five-point samples, local optimization
    and a final refinement; here with identity ``PINHOLE`` cameras, so its pixel threshold is the normalized one);
    ``"usac"``, ``"magsac"``, ``"ransac"`` and ``"lmeds"`` are ``cv2.findEssentialMat`` in normalized coordinates
    (identity camera; of OpenCV's stacked solutions the one with the most Sampson inliers) + ``cv2.recoverPose`` on
    its inliers, whose output mask (the inliers that pass the cheirality test, OANet's updated mask) is ``inliers``;
    ``"kornia"`` is Kornia's ``RANSAC("essential")`` + :func:`kornia_fn.geometry.pose_from_essential`. With a
    ``seed``, OpenCV's RNG is seeded before every pair, so a pair's result does not depend on its batch.
    ``protocol`` names the settings (:data:`PROTOCOLS`: ``"strong"``, the default, or ``"paper"``); ``threshold``,
    ``confidence`` and ``max_iters`` override single fields, the threshold in the protocol's unit. A pixel threshold
    is divided by ``focal`` per pair. Failed estimates are retried with the next seeds (``retries`` times) before the
    pair counts as failed (``valid`` False, NaN pose).

    Args:
        x0: points of the first image, normalized coordinates.
        x1: points of the second image.
        method: one of :data:`POSE_METHODS`.
        mask: ``True`` for the correspondences offered; ``None`` offers all.
        focal: focal length in pixels of every pair (:func:`kornia_fn.intrinsics.mean_focal`), a number or
            :math:`(B,)`; needed for a threshold in pixels.
        protocol: ``"strong"``, ``"paper"`` or explicit :class:`RobustSettings`.
        threshold: overrides the protocol's threshold (in its unit).
        confidence: overrides the protocol's confidence.
        max_iters: overrides the protocol's iteration cap.
        seed: seed of the first attempt of every pair (later attempts use ``seed + 1``, ...); ``None`` leaves
            OpenCV's and Kornia's RNG alone (PoseLib then uses its own default seed).
        retries: extra attempts of a pair whose estimate failed.
        workers: ``"poselib"`` only: run the pairs in this many processes (PoseLib holds Python's GIL, so threads
            cannot); the results are the same as in one. The processes are this call's.

    Returns:
        A :class:`RobustPose`.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: see :class:`RobustPose`

    Example:
        >>> out = relative_pose(torch.rand(2, 4, 2), torch.rand(2, 4, 2), "kornia", focal=500.0)  # too few points
        >>> out.R.shape, out.valid.tolist(), out.attempts.tolist()
        (torch.Size([2, 3, 3]), [False, False], [0, 0])
    """
    _check_method(method)
    _check_workers(workers, method)
    settings = _settings(method, protocol, threshold, confidence, max_iters)
    focal_np = _focal_per_pair(focal, x0.shape[0], settings)
    return _relative_pose_normalized(x0, x1, mask, method, settings, focal_np, None, seed, retries, workers)


def relative_pose_from_pixels(
    keypoints0: torch.Tensor,
    keypoints1: torch.Tensor,
    K0: torch.Tensor,
    K1: torch.Tensor,
    method: str,
    mask: Optional[torch.Tensor] = None,
    *,
    protocol: Union[str, RobustSettings] = "strong",
    threshold: Optional[float] = None,
    confidence: Optional[float] = None,
    max_iters: Optional[int] = None,
    seed: Optional[int] = 0,
    retries: int = DEFAULT_RETRIES,
    workers: int = 1,
    check_parallax: bool = True,
) -> RobustPose:
    r"""Robust relative pose of every pair from pixel keypoints and intrinsics (:func:`relative_pose`'s methods).

    PoseLib gets the pixels and the cameras as ``PINHOLE`` dicts (``[fx, fy, cx, cy]`` of ``K0`` / ``K1``) and the
    threshold in pixels; the other methods get :func:`kornia_fn.geometry.normalize_keypoints` and the threshold
    divided by :func:`kornia_fn.intrinsics.mean_focal` (PoseLib scales its threshold the same way internally). Everything else is
    :func:`relative_pose`.

    Args:
        keypoints0: pixel keypoints of the first image.
        keypoints1: pixel keypoints of the second image.
        K0: intrinsics of the first camera.
        K1: intrinsics of the second camera.
        method: one of :data:`POSE_METHODS`.
        mask: ``True`` for the correspondences offered; ``None`` offers all.
        protocol: ``"strong"``, ``"paper"`` or explicit :class:`RobustSettings`.
        threshold: overrides the protocol's threshold (in its unit).
        confidence: overrides the protocol's confidence.
        max_iters: overrides the protocol's iteration cap.
        seed: seed of the first attempt of every pair.
        retries: extra attempts of a pair whose estimate failed.
        workers: ``"poselib"`` only: the pairs in this many processes (:func:`relative_pose`).
        check_parallax: a pair whose inliers a rotation alone explains is not valid (:func:`relative_pose`); off
            for a caller that judges its final fit itself (FNFilter, once, not after each of its searches).

    Returns:
        A :class:`RobustPose` (in normalized-coordinate conventions: ``E`` is essential, not fundamental).

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`
        - K0, K1: :math:`(B, 3, 3)`
        - mask: :math:`(B, N)` bool
        - Output: see :class:`RobustPose`

    Example:
        >>> K = torch.tensor([[[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]]])
        >>> out = relative_pose_from_pixels(torch.rand(1, 3, 2), torch.rand(1, 3, 2), K, K, "usac")
        >>> out.valid.item(), out.t.shape
        (False, torch.Size([1, 3, 1]))
    """
    _check_method(method)
    _check_workers(workers, method)
    KORNIA_CHECK_SHAPE(keypoints0, ["B", "N", "2"])
    KORNIA_CHECK_SHAPE(K0, ["B", "3", "3"])
    KORNIA_CHECK(K0.shape == K1.shape and K0.shape[0] == keypoints0.shape[0],
                 f"K0 and K1 must be (B, 3, 3) with B = {keypoints0.shape[0]}, got {K0.shape} and {K1.shape}")
    check_intrinsics(K0, "K0")
    check_intrinsics(K1, "K1")
    settings = _settings(method, protocol, threshold, confidence, max_iters)
    K0d, K1d = K0.detach().to(torch.float64), K1.detach().to(torch.float64)
    x0 = normalize_keypoints(keypoints0.detach().to(torch.float64), K0d.to(keypoints0.device))
    x1 = normalize_keypoints(keypoints1.detach().to(torch.float64), K1d.to(keypoints1.device))
    focal = mean_focal(K0d, K1d).cpu().numpy()
    pixels = tuple(v.cpu().numpy() for v in (keypoints0.detach().to(torch.float64),
                                             keypoints1.detach().to(torch.float64), K0d, K1d))
    out = _relative_pose_normalized(x0, x1, mask, method, settings, focal, pixels, seed, retries, workers,
                                    check_parallax)
    dtype = _out_dtype(keypoints0)
    return out._replace(E=out.E.to(dtype), R=out.R.to(dtype), t=out.t.to(dtype))



def refine_pose_from_pixels(
    keypoints0: torch.Tensor,
    keypoints1: torch.Tensor,
    K0: torch.Tensor,
    K1: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    support: torch.Tensor,
    *,
    loss_scale_px: float = DEFAULT_THRESHOLD_PX,
    max_iters: int = 100,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""PoseLib's pose refinement (``poselib.refine_relative_pose``: Levenberg-Marquardt on the Sampson error with a
    Cauchy loss of scale ``loss_scale_px`` pixels) of every pair's pose on its ``support`` correspondences.

    A pair with a non-finite pose or fewer than :data:`MIN_POINTS` supporting correspondences keeps its pose. The
    translations come back with unit norm.

    Args:
        keypoints0: pixel keypoints of the first image.
        keypoints1: pixel keypoints of the second image.
        K0: intrinsics of the first camera.
        K1: intrinsics of the second camera.
        R: rotations of the motion :math:`X_1 = R X_0 + t`.
        t: translations.
        support: ``True`` for the correspondences the refinement fits.
        loss_scale_px: the Cauchy loss's scale, in pixels.
        max_iters: Levenberg-Marquardt iterations at most.

    Shape:
        - keypoints0, keypoints1: :math:`(B, N, 2)`
        - K0, K1, R: :math:`(B, 3, 3)`; t: :math:`(B, 3, 1)`; support: :math:`(B, N)` bool
        - Output: ``R`` :math:`(B, 3, 3)`, ``t`` :math:`(B, 3, 1)`, float64

    Example:
        >>> K = torch.tensor([[[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]]], dtype=torch.float64)
        >>> R, t = torch.eye(3, dtype=torch.float64)[None], torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64)
        >>> kp0 = torch.rand(1, 30, 2, dtype=torch.float64) * 400
        >>> R2, t2 = refine_pose_from_pixels(kp0, kp0 + 5.0, K, K, R, t, torch.zeros(1, 30, dtype=torch.bool))
        >>> bool(torch.equal(R2, R) and torch.equal(t2, t))  # no support: the pose is kept
        True
    """
    _check_refinement_inputs(keypoints0, keypoints1, K0, K1, R, t, support)
    poselib = _import_poselib()
    R_out = R.detach().to(torch.float64).cpu().numpy().copy()
    t_out = t.detach().to(torch.float64).cpu().numpy().reshape(-1, 3, 1).copy()
    kp0, kp1, K0n, K1n = (v.detach().to(torch.float64).cpu().numpy() for v in (keypoints0, keypoints1, K0, K1))
    chosen = support.detach().cpu().numpy()
    options = {"loss_type": "CAUCHY", "loss_scale": float(loss_scale_px), "max_iterations": int(max_iters)}
    for i in range(R_out.shape[0]):
        idx = np.flatnonzero(chosen[i])
        if idx.size < MIN_POINTS or not (np.isfinite(R_out[i]).all() and np.isfinite(t_out[i]).all()):
            continue
        pose = poselib.CameraPose()
        pose.R, pose.t = R_out[i], t_out[i, :, 0]
        cameras = [_pinhole(K[i]) for K in (K0n, K1n)]
        refined, _ = poselib.refine_relative_pose(np.ascontiguousarray(kp0[i, idx]), np.ascontiguousarray(kp1[i, idx]),
                                                  pose, *cameras, options)
        R_new, t_new = np.asarray(refined.R, np.float64), np.asarray(refined.t, np.float64).reshape(3, 1)
        norm = np.linalg.norm(t_new)
        if np.isfinite(R_new).all() and np.isfinite(t_new).all() and norm > 0:
            R_out[i], t_out[i] = R_new, t_new / norm
    return torch.from_numpy(R_out).to(R.device), torch.from_numpy(t_out).to(R.device)


def _check_refinement_inputs(keypoints0: torch.Tensor, keypoints1: torch.Tensor, K0: torch.Tensor, K1: torch.Tensor,
                             R: torch.Tensor, t: torch.Tensor, support: torch.Tensor) -> None:
    """:func:`refine_pose_from_pixels`' shapes, one batch, pinhole intrinsics, and rotations and translations that
    are ones where they are finite (a non-finite pose is a pair without one, kept)."""
    KORNIA_CHECK_SHAPE(keypoints0, ["B", "N", "2"])
    KORNIA_CHECK_SHAPE(support, ["B", "N"])
    B = keypoints0.shape[0]
    for name, value, shapes in (("keypoints1", keypoints1, [tuple(keypoints0.shape)]), ("K0", K0, [(B, 3, 3)]),
                                ("K1", K1, [(B, 3, 3)]), ("R", R, [(B, 3, 3)]), ("t", t, [(B, 3, 1), (B, 3)]),
                                ("support", support, [tuple(keypoints0.shape[:2])])):
        if tuple(value.shape) not in shapes:
            raise InputError(f"refine_pose_from_pixels: {name} must have shape "
                             f"{' or '.join(str(shape) for shape in shapes)} (B = {B} pairs), got {tuple(value.shape)}")
    check_intrinsics(K0, "K0")
    check_intrinsics(K1, "K1")
    posed = torch.isfinite(R).flatten(1).all(dim=1) & torch.isfinite(t).flatten(1).all(dim=1)
    if bool(posed.any()):
        check_rotation(R[posed], "R")
        check_translation(t[posed], "t")


def ratio_test_mask(
    ratio: torch.Tensor,
    mutual: Optional[torch.Tensor] = None,
    max_ratio: float = LOWE_RATIO,
    mask: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    r"""Lowe's ratio test (and the mutual check): the matches the classical SIFT baseline offers its estimator.

    A match is kept where its ratio (nearest over second-nearest descriptor distance, as
    :func:`kornia_fn.matching.match_nn_ratio` and OANet's ``ratios`` give it) is at most ``max_ratio``, where it is a
    mutual nearest neighbour if ``mutual`` is given, and where ``mask`` is True. The mask goes to an estimator as its
    offered set, e.g. ``relative_pose(x0, x1, "poselib", ratio_test_mask(ratio))``: the practitioner's baseline.

    Args:
        ratio: Lowe ratios in [0, 1].
        mutual: mutual-nearest flags (bool, or 0. / 1. as OANet's ``mutuals``); ``None`` skips the mutual check.
        max_ratio: the test's threshold, in (0, 1].
        mask: ``True`` for the matches that exist; ``None`` for all.

    Returns:
        The kept matches, bool, ``ratio``'s shape.

    Raises:
        InputError: ``max_ratio`` outside (0, 1], ratios not finite or outside [0, 1], mutual flags that are not
            0 / 1, or a ``mutual`` / ``mask`` of another shape than ``ratio``.

    Example:
        >>> ratio_test_mask(torch.tensor([0.5, 0.8, 0.81, 0.3]), torch.tensor([1., 1., 1., 0.]))
        tensor([ True,  True, False, False])
    """
    if not 0 < max_ratio <= 1:
        raise InputError(f"ratio_test_mask: max_ratio must lie in (0, 1], got {max_ratio}")
    if not (torch.is_floating_point(ratio) and bool(torch.isfinite(ratio).all())
            and bool(((ratio >= 0) & (ratio <= 1)).all())):
        raise InputError("ratio_test_mask: ratio must hold finite Lowe ratios in [0, 1] (nearest over second-nearest "
                         "distance); a matcher's confidence or distance is not one")
    kept = ratio <= max_ratio
    for name, values in (("mutual", mutual), ("mask", mask)):
        if values is None:
            continue
        if values.shape != ratio.shape:
            raise InputError(f"ratio_test_mask: {name} must have ratio's shape {tuple(ratio.shape)}, got "
                             f"{tuple(values.shape)}")
        if values.dtype != torch.bool and not bool(((values == 0) | (values == 1)).all()):
            raise InputError(f"ratio_test_mask: {name} must hold flags (bool, or 0 / 1)")
        kept = kept & values.to(device=ratio.device).bool()
    return kept
