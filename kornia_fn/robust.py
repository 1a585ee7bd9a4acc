r"""Robust essential-matrix post-processing: OpenCV's RANSAC / MAGSAC++ / LMedS, and Kornia's RANSAC baseline.

This is the "with RANSAC" half of OANet's evaluation protocol: keep the correspondences the network calls inliers
(``logit > 0``), fit an essential matrix robustly with ``cv2.findEssentialMat`` in **normalized** camera coordinates
(identity camera matrix, threshold ``1e-3``), and decompose it with ``cv2.recoverPose``.

Conventions (checked numerically against :func:`kornia_fn.geometry.essential_from_pose` in the tests): ``x0`` are
the points of the first image and go to OpenCV as ``points1``, ``x1`` as ``points2``; OpenCV's ``E`` then satisfies
:math:`x_1^\top E x_0 = 0`, Kornia's convention, and ``cv2.recoverPose`` returns the motion :math:`X_1 = R X_0 + t`
with unit ``t``, the convention of :mod:`kornia_fn.geometry`. The threshold is on the Sampson distance in
normalized units for both OpenCV and Kornia.

OpenCV is imported inside the functions only: importing this module needs torch, kornia and numpy alone. Every
function works pair by pair on the CPU (OpenCV has no batched or GPU path) and returns tensors on the input's device
and in its floating dtype. A failed pair (fewer than five usable correspondences, or no model found) has
``success = False``, NaN matrices and no inliers; it never raises.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Optional

import numpy as np
import torch
from kornia.core.check import KORNIA_CHECK, KORNIA_CHECK_SHAPE
from kornia.geometry.epipolar import sampson_epipolar_distance

from .geometry import pose_from_essential

__all__ = [
    "MIN_POINTS",
    "ROBUST_METHODS",
    "kornia_ransac_essential",
    "kornia_ransac_pose",
    "robust_essential",
    "robust_pose",
]

#: The five-point solver needs at least this many correspondences; fewer gives a failed pair.
MIN_POINTS = 5

#: The ``method`` names :func:`robust_essential` accepts, and the OpenCV flag each stands for.
ROBUST_METHODS = {"ransac": "RANSAC", "usac": "USAC_DEFAULT", "magsac": "USAC_MAGSAC", "lmeds": "LMEDS"}


def _cv2_method(method: str) -> int:
    import cv2

    KORNIA_CHECK(method in ROBUST_METHODS, f"method must be one of {sorted(ROBUST_METHODS)}, got {method!r}")
    return int(getattr(cv2, ROBUST_METHODS[method]))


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
    import cv2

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


def robust_essential(
    x0: torch.Tensor,
    x1: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    method: str = "ransac",
    threshold: float = 1e-3,
    confidence: float = 0.999,
    max_iters: int = 1000,
    seed: Optional[int] = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Robust essential matrix of every pair by ``cv2.findEssentialMat`` in normalized coordinates.

    Each pair is solved on its own, with only the correspondences ``mask`` offers (e.g. FN-Net's ``logit > 0``,
    padding excluded; non-finite points are never offered), an identity camera matrix, ``prob=confidence``,
    ``threshold`` (Sampson distance, normalized units; 1e-3 is the paper's protocol) and ``maxIters=max_iters``.
    With a ``seed``, ``cv2.setRNGSeed(seed)`` is called before *every* pair, so a pair's result does not depend on
    the batch it is in. When OpenCV returns several stacked solutions (``(3k, 3)``, which happens for a minimal
    sample), the one with the most Sampson inliers is kept and the inliers are recounted for it.

    Args:
        x0: points of the first image (``points1`` of OpenCV), normalized coordinates.
        x1: points of the second image (``points2``).
        mask: ``True`` for the correspondences offered to the estimator; ``None`` offers all.
        method: ``"ransac"`` (``cv2.RANSAC``), ``"usac"`` (OpenCV's USAC RANSAC with local optimization,
            ``cv2.USAC_DEFAULT``), ``"magsac"`` (MAGSAC++, ``cv2.USAC_MAGSAC``) or ``"lmeds"`` (``cv2.LMEDS``, which
            ignores ``threshold``).
        threshold: inlier threshold on the Sampson distance, normalized units.
        confidence: RANSAC confidence (OpenCV's ``prob``).
        max_iters: iteration cap (OpenCV's ``maxIters``; its default is 1000).
        seed: OpenCV RNG seed set before every pair; ``None`` leaves OpenCV's RNG alone.

    Returns:
        ``E`` :math:`x_1^\top E x_0 = 0`, unit Frobenius norm (NaN for a failed pair); ``inliers``, the estimator's
        inliers in the full ``(B, N)`` layout (never outside ``mask``; all False for a failed pair); ``success``.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: ``E`` :math:`(B, 3, 3)`, ``inliers`` :math:`(B, N)` bool, ``success`` :math:`(B,)` bool

    Example:
        >>> x0 = torch.rand(1, 3, 2)
        >>> E, inliers, success = robust_essential(x0, x0 + 0.1)  # three points: too few
        >>> E.shape, inliers.any().item(), success.item()
        (torch.Size([1, 3, 3]), False, False)
    """
    cv_method = _cv2_method(method)
    B, N = x0.shape[:2]
    E_out = np.full((B, 3, 3), np.nan)
    inl_out = np.zeros((B, N), dtype=bool)
    ok = np.zeros(B, dtype=bool)
    for i, idx, p0, p1 in _offered_pairs(x0, x1, mask):
        E, inl = _find_essential_np(p0, p1, cv_method, threshold, confidence, max_iters, seed)
        if E is None:
            continue
        E_out[i], ok[i] = E, True
        inl_out[i, idx[inl]] = True
    return _to_torch(x0, E_out) + _to_torch(x0, inl_out, ok, floating=False)


def robust_pose(
    x0: torch.Tensor,
    x1: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    method: str = "ransac",
    threshold: float = 1e-3,
    confidence: float = 0.999,
    max_iters: int = 1000,
    seed: Optional[int] = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Robust relative pose of every pair: :func:`robust_essential`, then ``cv2.recoverPose`` on its inliers.

    ``cv2.recoverPose(E, points1, points2, eye(3), mask=inliers)`` picks the decomposition of ``E`` that puts the
    most estimator inliers in front of both cameras (OANet's "with RANSAC" protocol). The returned ``inliers`` are
    recoverPose's output mask: the estimator's inliers that also pass that cheirality test (OANet's updated mask).
    A pair fails (``success = False``, NaN ``R`` and ``t``, no inliers) when :func:`robust_essential` fails or no
    inlier passes the cheirality test.

    Args:
        x0: points of the first image, normalized coordinates.
        x1: points of the second image.
        mask: ``True`` for the correspondences offered; ``None`` offers all.
        method: ``"ransac"``, ``"magsac"`` or ``"lmeds"``, as in :func:`robust_essential`.
        threshold: inlier threshold on the Sampson distance, normalized units.
        confidence: RANSAC confidence.
        max_iters: iteration cap.
        seed: OpenCV RNG seed set before every pair; ``None`` leaves it alone.

    Returns:
        ``R`` and unit ``t`` of the motion :math:`X_1 = R X_0 + t`, ``inliers`` in the ``(B, N)`` layout, and
        ``success``.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: ``R`` :math:`(B, 3, 3)`, ``t`` :math:`(B, 3, 1)`, ``inliers`` :math:`(B, N)` bool,
          ``success`` :math:`(B,)` bool

    Example:
        >>> R, t, inliers, success = robust_pose(torch.rand(2, 4, 2), torch.rand(2, 4, 2))  # too few points
        >>> R.shape, t.shape, success.tolist(), bool(t.isnan().all())
        (torch.Size([2, 3, 3]), torch.Size([2, 3, 1]), [False, False], True)
    """
    import cv2

    cv_method = _cv2_method(method)
    B, N = x0.shape[:2]
    R_out = np.full((B, 3, 3), np.nan)
    t_out = np.full((B, 3, 1), np.nan)
    inl_out = np.zeros((B, N), dtype=bool)
    ok = np.zeros(B, dtype=bool)
    for i, idx, p0, p1 in _offered_pairs(x0, x1, mask):
        E, inl = _find_essential_np(p0, p1, cv_method, threshold, confidence, max_iters, seed)
        if E is None:
            continue
        cv_mask = inl.astype(np.uint8).reshape(-1, 1)
        try:
            n, R, t, cv_mask = cv2.recoverPose(E, p0, p1, np.eye(3), mask=cv_mask)
        except cv2.error:
            continue
        if n <= 0 or not (np.isfinite(R).all() and np.isfinite(t).all()):
            continue
        R_out[i], t_out[i], ok[i] = R, t.reshape(3, 1), True
        inl_out[i, idx[cv_mask.reshape(-1) > 0]] = True
    return _to_torch(x0, R_out, t_out) + _to_torch(x0, inl_out, ok, floating=False)


def kornia_ransac_essential(
    x0: torch.Tensor,
    x1: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    threshold: float = 1e-3,
    confidence: float = 0.999,
    max_iter: int = 10,
    seed: Optional[int] = 0,
    **ransac_kwargs,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Robust essential matrix of every pair by Kornia's own ``RANSAC(model_type="essential")`` (a baseline).

    Kornia 0.9.2's :class:`kornia.geometry.ransac.RANSAC` has an essential model (five-point samples, MSAC score,
    Levenberg-Marquardt refinement on the essential manifold) on camera-normalized points, with ``inl_th`` the
    Sampson distance in those units, as OpenCV's threshold. ``kp1`` is ``x0``, so :math:`x_1^\top E x_0 = 0`. It runs
    on the input's device, one pair at a time (it estimates one model per call). A pair fails when fewer than
    :data:`MIN_POINTS` correspondences are offered or Kornia returns its all-zero "no model" result.

    Args:
        x0: points of the first image, normalized coordinates.
        x1: points of the second image.
        mask: ``True`` for the correspondences offered; ``None`` offers all.
        threshold: Kornia's ``inl_th``.
        confidence: Kornia's ``confidence``.
        max_iter: Kornia's ``max_iter`` (batches of hypotheses).
        seed: Kornia's ``seed`` (a private generator, reset every call); ``None`` uses the global RNG.
        **ransac_kwargs: further arguments of :class:`kornia.geometry.ransac.RANSAC`.

    Returns:
        ``E`` (unit Frobenius norm, NaN on failure), ``inliers`` in the ``(B, N)`` layout, ``success``.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: ``E`` :math:`(B, 3, 3)`, ``inliers`` :math:`(B, N)` bool, ``success`` :math:`(B,)` bool

    Example:
        >>> E, inliers, success = kornia_ransac_essential(torch.rand(1, 4, 2), torch.rand(1, 4, 2))
        >>> E.shape, success.item()
        (torch.Size([1, 3, 3]), False)
    """
    from kornia.geometry.ransac import RANSAC

    offered = _check_inputs(x0, x1, mask).to(x0.device)
    B, N = x0.shape[:2]
    dt = _out_dtype(x0)
    estimator = RANSAC(
        "essential", inl_th=threshold, confidence=confidence, max_iter=max_iter, seed=seed, **ransac_kwargs
    )
    E_out = torch.full((B, 3, 3), float("nan"), dtype=dt, device=x0.device)
    inl_out = torch.zeros(B, N, dtype=torch.bool, device=x0.device)
    ok = torch.zeros(B, dtype=torch.bool, device=x0.device)
    for i in range(B):
        idx = torch.nonzero(offered[i]).flatten()
        if idx.numel() < MIN_POINTS:
            continue
        try:
            E, inl = estimator(x0[i, idx].detach().to(dt), x1[i, idx].detach().to(dt))
        except ValueError:
            continue
        norm = E.norm()
        if not bool(torch.isfinite(E).all()) or not bool(norm > 0):
            continue
        E_out[i], ok[i] = E / norm, True
        inl_out[i, idx[inl]] = True
    return E_out, inl_out, ok


def kornia_ransac_pose(
    x0: torch.Tensor,
    x1: torch.Tensor,
    mask: Optional[torch.Tensor] = None,
    threshold: float = 1e-3,
    confidence: float = 0.999,
    max_iter: int = 10,
    seed: Optional[int] = 0,
    **ransac_kwargs,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Pose of every pair from :func:`kornia_ransac_essential`, decomposed by ``pose_from_essential``.

    The cheirality check runs on the RANSAC inliers. A failed pair has NaN ``R`` and ``t`` and ``success = False``;
    so does a pair where no inlier passes the cheirality test.

    Args:
        x0: points of the first image, normalized coordinates.
        x1: points of the second image.
        mask: ``True`` for the correspondences offered; ``None`` offers all.
        threshold: Kornia's ``inl_th``.
        confidence: Kornia's ``confidence``.
        max_iter: Kornia's ``max_iter``.
        seed: Kornia's ``seed``.
        **ransac_kwargs: further arguments of :class:`kornia.geometry.ransac.RANSAC`.

    Returns:
        ``R``, unit ``t`` (:math:`X_1 = R X_0 + t`), ``inliers`` (the RANSAC inliers), ``success``.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: ``R`` :math:`(B, 3, 3)`, ``t`` :math:`(B, 3, 1)`, ``inliers`` :math:`(B, N)`, ``success`` :math:`(B,)`

    Example:
        >>> R, t, inliers, success = kornia_ransac_pose(torch.rand(1, 4, 2), torch.rand(1, 4, 2))
        >>> R.shape, t.shape, success.item()
        (torch.Size([1, 3, 3]), torch.Size([1, 3, 1]), False)
    """
    E, inliers, ok = kornia_ransac_essential(x0, x1, mask, threshold, confidence, max_iter, seed, **ransac_kwargs)
    B = E.shape[0]
    dt = E.dtype
    eye = torch.eye(3, dtype=dt, device=E.device).expand(B, 3, 3)
    # Failed pairs get a harmless stand-in so the decomposition cannot fail; they are overwritten below.
    E_safe = torch.where(ok[:, None, None], torch.nan_to_num(E), eye)
    p0 = torch.where(inliers[..., None], x0.to(dt), torch.zeros_like(x0, dtype=dt))
    p1 = torch.where(inliers[..., None], x1.to(dt), torch.zeros_like(x1, dtype=dt))
    R, t, count = pose_from_essential(E_safe, p0, p1, mask=inliers)
    ok = ok & (count > 0)
    nan = torch.tensor(float("nan"), dtype=dt, device=E.device)
    return torch.where(ok[:, None, None], R, nan), torch.where(ok[:, None, None], t, nan), inliers & ok[:, None], ok
