"""Two-view geometry of FN-Net, thin over :mod:`kornia.geometry.epipolar`.

Every function takes correspondences in *normalized camera coordinates* (pixels minus the principal point,
divided by the focal length) unless its name says pixels. ``x0`` are the points of the first image and ``x1``
those of the second; essential matrices follow Kornia's convention :math:`x_1^\top E x_0 = 0`.

This is the one place of the project where an essential matrix is fitted, scored or decomposed: the network,
the filter, the losses, the metrics and the benchmarks all call it.
"""

from __future__ import annotations

from typing import Optional

import torch
from kornia.core.check import KORNIA_CHECK_SHAPE
from kornia.geometry.conversions import normalize_points_with_intrinsics
from kornia.geometry.epipolar import (
    essential_from_Rt,
    find_fundamental,
    motion_from_essential,
    relative_camera_motion,
    symmetrical_epipolar_distance,
)

from .checks import check_eight_point_inputs
from .errors import InputError, InputTypeError

__all__ = [
    "LABEL_THRESHOLD",
    "MIN_CORRESPONDENCES",
    "NO_PARALLAX_THRESHOLDS",
    "cheirality_counts",
    "eight_point_is_degenerate",
    "essential_from_pose",
    "fit_rotation",
    "ground_truth_motion",
    "inlier_labels",
    "normalize_keypoints",
    "pose_from_essential",
    "rotation_explains",
    "symmetric_epipolar_distance",
    "unit_frobenius",
    "weighted_eight_point",
]

#: The eight-point algorithm needs at least this many correspondences.
MIN_CORRESPONDENCES = 8
#: OANet's label rule: an inlier has a squared symmetric epipolar distance (normalized coordinates) below this.
LABEL_THRESHOLD = 1e-4

#: Added to every weight of :func:`weighted_eight_point`, relative to the largest weight of the pair.
#: It keeps ``X^T W X`` of rank 8 when fewer than eight weights are positive (or all are zero), so the smallest
#: eigenvalue stays simple and ``eigh``'s gradient finite. At 1e-6, 40 gross outliers at the floor beside 40
#: exact inliers move the unit-norm E by about 2e-4 (tests/test_geometry.py).
WEIGHT_FLOOR = 1e-6

#: :func:`pose_from_essential` decomposes an ``E`` whose second singular value is above this share of its first.
ESSENTIAL_RANK_TOLERANCE = 1e-6

#: :func:`fit_rotation` refits its rotation this many times on the nearer half of the matches.
ROTATION_REFITS = 3
#: A fit's inliers that a rotation alone explains within this many inlier thresholds have no parallax: a static
#: camera's matches with noise of 0.5 px (std) lie a median 0.6 px from it, consecutive frames of a hand-held video
#: 1.6 px and more (their translation still measurable from a thousand matches), a validation pair at least 9 px.
NO_PARALLAX_THRESHOLDS = 1.0


def _check_bool_mask(mask: torch.Tensor, name: str, owner: str) -> None:
    if mask.dtype != torch.bool:
        raise InputTypeError(f"{owner}: {name} must be a bool mask (True for the correspondences used), got "
                             f"{mask.dtype}; pass {name}.bool() or {name} > 0")


def normalize_keypoints(keypoints: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    r"""Pixel keypoints ``(B, N, 2)`` to normalized camera coordinates with intrinsics ``K`` ``(B, 3, 3)``.

    Shape:
        - keypoints: :math:`(B, N, 2)`
        - K: :math:`(B, 3, 3)`
        - Output: :math:`(B, N, 2)`

    Example:
        >>> K = torch.tensor([[[100., 0., 320.], [0., 100., 240.], [0., 0., 1.]]])
        >>> normalize_keypoints(torch.tensor([[[420., 340.]]]), K)
        tensor([[[1., 1.]]])
    """
    KORNIA_CHECK_SHAPE(keypoints, ["B", "N", "2"])
    if K.shape != (keypoints.shape[0], 3, 3):
        raise InputError(f"normalize_keypoints: K must have shape (B, 3, 3) with B = {keypoints.shape[0]} (one per "
                         f"pair of keypoints), got {tuple(K.shape)}")
    if not torch.compiler.is_compiling() and not bool((K[:, 0, 0] != 0).all() and (K[:, 1, 1] != 0).all()):
        raise InputError("normalize_keypoints: K has a zero focal length (K[0, 0] or K[1, 1]): it is singular")
    return normalize_points_with_intrinsics(keypoints, K[:, None])


def essential_from_pose(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    r"""The unit-norm essential matrix :math:`[t]_\times R` of the motion :math:`X_1 = R X_0 + t`.

    Shape:
        - R: :math:`(B, 3, 3)`
        - t: :math:`(B, 3, 1)` or :math:`(B, 3)`
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> E = essential_from_pose(torch.eye(3)[None], torch.tensor([[1., 0., 0.]]))
        >>> E.shape
        torch.Size([1, 3, 3])
    """
    dtype = torch.promote_types(R.dtype, t.dtype)
    R, t = R.to(dtype), t.reshape(t.shape[0], 3, 1).to(dtype)
    eye = torch.eye(3, dtype=R.dtype, device=R.device).expand_as(R)
    zero = torch.zeros_like(t)
    E = essential_from_Rt(eye, zero, R, t)
    return unit_frobenius(E)


def ground_truth_motion(
    R_a: torch.Tensor, t_a: torch.Tensor, R_b: torch.Tensor, t_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The motion from camera ``a`` to camera ``b``, :math:`X_b = R X_a + t`, from their world-to-camera poses.

    :math:`R = R_b R_a^\top`, :math:`t = t_b - R t_a`, by :func:`kornia.geometry.epipolar.relative_camera_motion`.
    Its essential matrix :math:`[t]_\times R` (:func:`essential_from_pose`) satisfies :math:`x_b^\top E x_a = 0`:
    image ``a`` is image 0 and image ``b`` image 1 of FNFilter and OANet's files. This is the ground truth of a
    pair of calibrated images (the poses of :mod:`kornia_fn.io`'s readers); the robust step's ``relative_pose``
    estimates the motion from correspondences instead.

    Args:
        R_a: world-to-camera rotation of camera ``a``.
        t_a: world-to-camera translation of camera ``a``.
        R_b: world-to-camera rotation of camera ``b``.
        t_b: world-to-camera translation of camera ``b``.

    Returns:
        ``R`` and ``t``, with ``t`` in the layout of ``t_a`` (not normalized).

    Shape:
        - R_a, R_b: :math:`(*, 3, 3)`
        - t_a, t_b: :math:`(*, 3)` or :math:`(*, 3, 1)`
        - Output: :math:`(*, 3, 3)` and the shape of ``t_a``

    Example:
        >>> R, t = ground_truth_motion(torch.eye(3), torch.zeros(3), torch.eye(3), torch.tensor([1.0, 0.0, 0.0]))
        >>> R.tolist() == torch.eye(3).tolist(), t.tolist()
        (True, [1.0, 0.0, 0.0])
    """
    vector = t_a.shape[-1] == 3  # (*, 3) rather than (*, 3, 1)
    ta = t_a[..., None] if vector else t_a
    tb = t_b[..., None] if t_b.shape[-1] == 3 else t_b
    R, t = relative_camera_motion(R_a, ta, R_b.to(R_a.dtype), tb.to(ta.dtype))
    return R, (t[..., 0] if vector else t)


def unit_frobenius(M: torch.Tensor) -> torch.Tensor:
    r"""Every matrix of the batch divided by its Frobenius norm (an all-zero matrix stays zero).

    Essential and fundamental matrices are defined up to scale; this is the one scale the project uses.

    Shape:
        - M: :math:`(B, 3, 3)`
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> unit_frobenius(torch.full((1, 3, 3), 2.0)).flatten(1).norm(dim=1)
        tensor([1.])
    """
    return M / M.flatten(1).norm(dim=1).clamp_min(torch.finfo(M.dtype).tiny)[:, None, None]


def symmetric_epipolar_distance(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    r"""Squared symmetric epipolar distance of every correspondence under ``E``.

    OANet's residual and label rule (a correspondence is an inlier when this is below :data:`LABEL_THRESHOLD`,
    see :func:`inlier_labels`), computed by
    :func:`kornia.geometry.epipolar.symmetrical_epipolar_distance`. It does not depend on the scale of ``E``.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - E: :math:`(B, 3, 3)`
        - Output: :math:`(B, N)`

    Example:
        >>> E = essential_from_pose(torch.eye(3)[None], torch.tensor([[1., 0., 0.]]))
        >>> x0 = torch.tensor([[[0.1, 0.2]]])
        >>> symmetric_epipolar_distance(x0, x0 + torch.tensor([0.3, 0.0]), E)
        tensor([[0.]])
    """
    return symmetrical_epipolar_distance(x0, x1, E, squared=True)


def inlier_labels(ys: torch.Tensor, label_threshold: float = LABEL_THRESHOLD) -> torch.Tensor:
    r"""OANet's label rule: a correspondence is an inlier when its residual ``ys`` is below ``label_threshold``.

    Args:
        ys: squared symmetric epipolar distances under the ground truth (:func:`symmetric_epipolar_distance`).
        label_threshold: the rule's threshold (OANet: :data:`LABEL_THRESHOLD`).

    Returns:
        Boolean labels of the same shape as ``ys``.

    Example:
        >>> inlier_labels(torch.tensor([0.0, 5e-5, 2e-4]))
        tensor([ True,  True, False])
    """
    return ys < label_threshold


def weighted_eight_point(
    x0: torch.Tensor, x1: torch.Tensor, weights: torch.Tensor, mask: Optional[torch.Tensor] = None
) -> torch.Tensor:
    r"""Essential matrices from a weighted eight-point fit, unit Frobenius norm, differentiable.

    Solves :func:`kornia.geometry.epipolar.find_fundamental` with the weights on normalized coordinates (Hartley
    normalized, rank 2), in float64 whatever the input dtype so that Kornia's ``F[2, 2] = 1`` gauge cannot
    overflow, then rescales to unit Frobenius norm. Negative weights count as zero, masked-out correspondences
    have no effect at all, and every weight gets :data:`WEIGHT_FLOOR` times the pair's largest weight added,
    which keeps values and gradients finite when fewer than eight weights are positive or all are zero (the fit
    is then that of the floor: the unweighted eight-point of the valid correspondences). A pair with a NaN or
    infinite coordinate or weight among its valid correspondences gets an all-NaN ``E`` (the other pairs are
    unaffected, and no gradient flows from it). A pair with fewer than eight valid (``mask``) correspondences, or
    degenerate ones, has no unique fit: its ``E`` is finite but arbitrary, so that the stages after it stay finite;
    :func:`eight_point_is_degenerate` tells such pairs (FNFilter marks them not ``valid``).

    Args:
        x0: points of the first image.
        x1: points of the second image.
        weights: non-negative weight per correspondence.
        mask: ``True`` for the correspondences that exist (padding is ``False``); ``None`` means all.

    Raises:
        InputError: ``x0``, ``x1`` are not float ``(B, N, 2)`` with :math:`N \ge 8`, or ``weights`` / ``mask`` are
            not real / bool tensors ``(B, N)``.

    Shape:
        - x0, x1: :math:`(B, N, 2)`, :math:`N \ge 8`
        - weights, mask: :math:`(B, N)`
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> x0 = torch.rand(1, 16, 2)
        >>> weighted_eight_point(x0, x0 + 0.1, torch.ones(1, 16)).shape
        torch.Size([1, 3, 3])
    """
    check_eight_point_inputs(x0, x1, weights, mask, MIN_CORRESPONDENCES)
    dtype = x0.dtype
    given = torch.ones(weights.shape, dtype=torch.bool, device=weights.device) if mask is None else mask
    finite = torch.isfinite(x0).all(dim=-1) & torch.isfinite(x1).all(dim=-1) & torch.isfinite(weights)
    broken = (given & ~finite).any(dim=1)
    # A non-finite value would make eigh fail for the whole batch: fit without it, then mark its pair NaN.
    valid = given & finite
    w = torch.where(valid & (weights > 0), weights, torch.zeros_like(weights)).to(torch.float64)
    scale = w.amax(dim=1, keepdim=True).detach()
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    w = torch.where(valid, w + WEIGHT_FLOOR * scale, torch.zeros_like(w))
    # Padded rows get exact zero weight but must still be finite points: Kornia multiplies them by it.
    p0 = torch.where(valid[..., None], x0, torch.zeros_like(x0)).to(torch.float64)
    p1 = torch.where(valid[..., None], x1, torch.zeros_like(x1)).to(torch.float64)
    E = unit_frobenius(find_fundamental(p0, p1, w))
    return torch.where(broken[:, None, None], torch.full_like(E, float("nan")), E).to(dtype)


#: The support of an eight-point fit is degenerate when the second-smallest eigenvalue of its Hartley-normalized
#: :math:`A^\top A` is at most this share of the largest (a singular-value ratio of 1e-5): the null space then has
#: more than one dimension, so E is not determined (identical, collinear or too few distinct points).
DEGENERACY_TOLERANCE = 1e-10


def _hartley_normalized(x: torch.Tensor, w: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    mean = (x * w[..., None]).sum(dim=1) / count[:, None]
    centred = x - mean[:, None]
    spread = (centred.norm(dim=-1) * w).sum(dim=1) / count
    return centred * (2.0**0.5 / spread.clamp_min(1e-12))[:, None, None]


@torch.no_grad()
def eight_point_is_degenerate(x0: torch.Tensor, x1: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    r"""Whether the correspondences in ``support`` fail to determine an eight-point essential matrix.

    True for a pair with fewer than :data:`MIN_CORRESPONDENCES` supporting correspondences, a non-finite one
    among them, or a design matrix of rank below 8 (all points identical, collinear in both images, ...), judged
    in float64 on Hartley-normalized points with :data:`DEGENERACY_TOLERANCE`.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - support: :math:`(B, N)` bool
        - Output: :math:`(B,)` bool

    Example:
        >>> X = torch.rand(1, 30, 3) * 2 + torch.tensor([-1., -1., 4.])
        >>> R = torch.tensor([[0.98, 0., 0.199], [0., 1., 0.], [-0.199, 0., 0.98]])
        >>> Y = X @ R.T + torch.tensor([1., 0., 0.])
        >>> x0, x1 = X[..., :2] / X[..., 2:], Y[..., :2] / Y[..., 2:]
        >>> line = x0.clone(); line[..., 1] = 0.0
        >>> eight_point_is_degenerate(torch.cat([x0, line]), torch.cat([x1, line + 0.1]),
        ...                           torch.ones(2, 30, dtype=torch.bool)).tolist()
        [False, True]
    """
    KORNIA_CHECK_SHAPE(x0, ["B", "N", "2"])
    KORNIA_CHECK_SHAPE(support, ["B", "N"])
    _check_bool_mask(support, "support", "eight_point_is_degenerate")
    finite = torch.isfinite(x0).all(dim=-1) & torch.isfinite(x1).all(dim=-1)
    broken = (support & ~finite).any(dim=1)
    w = (support & finite).to(torch.float64)
    count = w.sum(dim=1)
    safe = count.clamp_min(1.0)
    p0 = _hartley_normalized(torch.where(finite[..., None], x0, 0.0).to(torch.float64), w, safe)
    p1 = _hartley_normalized(torch.where(finite[..., None], x1, 0.0).to(torch.float64), w, safe)
    (u0, v0), (u1, v1) = p0.unbind(-1), p1.unbind(-1)
    A = torch.stack([u1 * u0, u1 * v0, u1, v1 * u0, v1 * v0, v1, u0, v0, torch.ones_like(u0)], dim=-1)
    M = (A * w[..., None]).transpose(1, 2) @ A
    broken = broken | ~torch.isfinite(M).flatten(1).all(dim=1)
    eigenvalues = torch.linalg.eigvalsh(torch.where(broken[:, None, None], torch.eye(9, dtype=M.dtype, device=M.device), M))
    rank_deficient = eigenvalues[:, 1] <= DEGENERACY_TOLERANCE * eigenvalues[:, -1].clamp_min(1e-300)
    return broken | (count < MIN_CORRESPONDENCES) | rank_deficient


def fit_rotation(x0: torch.Tensor, x1: torch.Tensor, support: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The rotation :math:`R` that best moves the viewing rays of the supporting points of image 0 onto those of
    image 1 (orthogonal Procrustes, refitted :data:`ROTATION_REFITS` times on the half of the matches nearest the
    last fit), and every match's distance from it: between :math:`x_1` and the projection of :math:`R [x_0; 1]`.

    The motion of a camera turning on its centre (a static camera: :math:`R = I`); :func:`rotation_explains` judges
    it. Float64.

    Args:
        x0: normalized points of image 0.
        x1: normalized points of image 1.
        support: the correspondences the rotation is fitted to (a fit's inliers).

    Returns:
        ``R``, :math:`X_1 = R X_0`, and the distances (normalized; NaN for non-finite points). A pair with fewer
        than three supporting matches gets an arbitrary rotation.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - support: :math:`(B, N)` bool
        - Output: :math:`(B, 3, 3)`, :math:`(B, N)`

    Example:
        >>> x0 = torch.rand(1, 40, 2) - 0.5
        >>> R, distance = fit_rotation(x0, x0 + 1e-4, torch.ones(1, 40, dtype=torch.bool))
        >>> bool(torch.allclose(R, torch.eye(3, dtype=torch.float64), atol=1e-3)), bool(distance.max() < 1e-3)
        (True, True)
    """
    KORNIA_CHECK_SHAPE(x0, ["B", "N", "2"])
    KORNIA_CHECK_SHAPE(support, ["B", "N"])
    dtype = torch.float64
    finite = torch.isfinite(x0).all(dim=-1) & torch.isfinite(x1).all(dim=-1)
    support = support & finite
    rays0, rays1 = (torch.nn.functional.normalize(torch.cat([torch.where(finite[..., None], x, 0.0).to(dtype),
                                                              torch.ones_like(x[..., :1], dtype=dtype)], dim=-1),
                                                   dim=-1) for x in (x0, x1))
    used = support
    for refit in range(ROTATION_REFITS + 1):
        H = (rays1 * used[..., None]).transpose(1, 2) @ rays0
        U, _, Vh = torch.linalg.svd(H)
        flip = torch.ones(x0.shape[0], 3, dtype=dtype, device=x0.device)
        flip[:, 2] = torch.linalg.det(U @ Vh).sign()
        R = U @ torch.diag_embed(flip) @ Vh
        turned = rays0 @ R.transpose(1, 2)
        distance = (turned[..., :2] / turned[..., 2:] - x1.to(dtype)).norm(dim=-1)
        distance = torch.where(finite & torch.isfinite(distance), distance, torch.nan)
        if refit < ROTATION_REFITS:
            median = torch.where(support, distance, torch.nan).nanmedian(dim=1).values
            used = support & (distance <= median[:, None])  # the nearer half: a least-squares fit's outliers go
    return R, distance


def rotation_explains(x0: torch.Tensor, x1: torch.Tensor, support: torch.Tensor,
                      threshold: torch.Tensor | float) -> torch.Tensor:
    r"""Whether a rotation alone moves the supporting points of each pair to where they are seen: the median
    distance of the supporting matches from :func:`fit_rotation`'s rotation is at most ``threshold``.

    Such a pair has no parallax (a static camera, a camera turning on its centre, a far scene seen from nearly one
    place): every translation fits its epipolar constraint, so ``E`` and ``t`` are undetermined, though an epipolar
    fit finds its matches inliers. False for a pair with fewer than three supporting matches.

    Args:
        x0: normalized points of image 0.
        x1: normalized points of image 1.
        support: the correspondences judged (a fit's inliers).
        threshold: normalized distance (e.g. an inlier threshold in pixels over the focal length), one or per pair.

    Shape:
        - x0, x1: :math:`(B, N, 2)`
        - support: :math:`(B, N)` bool
        - threshold: float or :math:`(B,)`
        - Output: :math:`(B,)` bool

    Example:
        >>> x0 = torch.rand(2, 40, 2) - 0.5
        >>> c, s = 0.995, 0.0998  # a camera turned by 5.7 degrees about its y axis
        >>> R = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        >>> turned = torch.cat([x0[0], torch.ones(40, 1)], 1) @ R.T
        >>> x1 = torch.stack([turned[:, :2] / turned[:, 2:], x0[1] + 0.05 * torch.rand(40, 2)])  # and parallax
        >>> rotation_explains(x0, x1, torch.ones(2, 40, dtype=torch.bool), 1e-3).tolist()
        [True, False]
    """
    KORNIA_CHECK_SHAPE(x0, ["B", "N", "2"])
    KORNIA_CHECK_SHAPE(support, ["B", "N"])
    if x0.shape[1] == 0:
        return torch.zeros(x0.shape[0], dtype=torch.bool, device=x0.device)
    support = support & torch.isfinite(x0).all(dim=-1) & torch.isfinite(x1).all(dim=-1)
    _, distance = fit_rotation(x0, x1, support)
    median = torch.where(support, distance, torch.nan).nanmedian(dim=1).values
    threshold = torch.as_tensor(threshold, dtype=torch.float64, device=x0.device).expand(x0.shape[0])
    return (support.sum(dim=1) >= 3) & (median <= threshold)


def cheirality_counts(
    R: torch.Tensor, t: torch.Tensor, x0: torch.Tensor, x1: torch.Tensor, mask: Optional[torch.Tensor] = None
) -> torch.Tensor:
    r"""How many (masked) correspondences each motion :math:`X_1 = R X_0 + t` puts in front of both cameras.

    The depths come in closed form: with :math:`h_i = (x_i, 1)` and :math:`a = R h_0`, the depths
    :math:`z_0, z_1` of :math:`z_1 h_1 = z_0 a + t` in the least-squares sense along the epipolar plane are
    :math:`z_0 = -\langle h_1 \times t, h_1 \times a \rangle / \lVert h_1 \times a \rVert^2` and
    :math:`z_1 = \langle z_0 a + t, h_1 \rangle / \lVert h_1 \rVert^2`; a correspondence counts when both are
    positive (a correspondence parallel to the baseline, :math:`h_1 \times a = 0`, never does).

    Shape:
        - R: :math:`(B, S, 3, 3)`, t: :math:`(B, S, 3, 1)`: ``S`` candidate motions per pair
        - x0, x1: :math:`(B, N, 2)` normalized coordinates; mask: :math:`(B, N)` bool
        - Output: :math:`(B, S)` int64

    Example:
        >>> R, t = torch.eye(3)[None, None], torch.tensor([[[[-1.0], [0.0], [0.0]]]])  # camera 1 moved to x = +1
        >>> X = torch.tensor([[0.0, 0.0, 4.0], [0.5, 0.2, 2.0]])  # two points in front of camera 0
        >>> x0, x1 = X[:, :2] / X[:, 2:], (X + t[0, 0, :, 0])[:, :2] / X[:, 2:]
        >>> cheirality_counts(R, t, x0[None], x1[None]), cheirality_counts(R, -t, x0[None], x1[None])
        (tensor([[2]]), tensor([[0]]))
    """
    h0 = torch.cat([x0, torch.ones_like(x0[..., :1])], dim=-1)[:, None]  # (B, 1, N, 3)
    h1 = torch.cat([x1, torch.ones_like(x1[..., :1])], dim=-1)[:, None]
    a = h0 @ R.transpose(-1, -2)  # (B, S, N, 3)
    tt = t[..., 0][:, :, None].expand_as(a)
    h1_a, h1_t = torch.linalg.cross(h1.expand_as(a), a), torch.linalg.cross(h1.expand_as(a), tt)
    z0 = -(h1_t * h1_a).sum(dim=-1) / (h1_a * h1_a).sum(dim=-1)
    z1 = ((z0[..., None] * a + tt) * h1).sum(dim=-1) / (h1 * h1).sum(dim=-1)
    front = (z0 > 0) & (z1 > 0)  # a NaN depth (parallel to the baseline) compares False
    if mask is not None:
        front = front & mask[:, None]
    return front.sum(dim=-1)


def pose_from_essential(
    E: torch.Tensor, x0: torch.Tensor, x1: torch.Tensor, mask: Optional[torch.Tensor] = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Rotation, unit translation and cheirality count of ``E``, chosen on normalized correspondences.

    Of the four decompositions of ``E`` (:func:`kornia.geometry.epipolar.motion_from_essential`), keeps the one
    that puts most of the (masked) correspondences in front of both cameras (:func:`cheirality_counts`; the first
    of equal counts, as :func:`kornia.geometry.epipolar.motion_from_essential_choose_solution`, which triangulates
    with one SVD per point and candidate and is several times slower). The motion is :math:`X_1 = R X_0 + t`. Non-finite correspondences do not vote; a pair whose ``E``
    is not finite or not of rank 2 (zero, or its second singular value under :data:`ESSENTIAL_RANK_TOLERANCE` of the
    first) gets a NaN ``R`` and ``t`` and a count of 0.

    Shape:
        - E: :math:`(B, 3, 3)`
        - x0, x1: :math:`(B, N, 2)`
        - mask: :math:`(B, N)` bool
        - Output: ``R`` :math:`(B, 3, 3)`, ``t`` :math:`(B, 3, 1)`, ``count`` :math:`(B,)`

    Example:
        >>> E = essential_from_pose(torch.eye(3)[None], torch.tensor([[1., 0., 0.]]))
        >>> x0 = torch.rand(1, 10, 2)
        >>> R, t, count = pose_from_essential(E, x0, x0 + 0.1)
        >>> R.shape, t.shape, count.shape
        (torch.Size([1, 3, 3]), torch.Size([1, 3, 1]), torch.Size([1]))
    """
    x0, x1 = x0.to(E.dtype), x1.to(E.dtype)
    # Kornia's SVD fails for the whole batch on one non-finite E or point: decompose a stand-in E, vote with the
    # finite points only, and give a pair whose E is not finite a NaN pose.
    finite_E = torch.isfinite(E).flatten(1).all(dim=1)
    singular = torch.linalg.svdvals(torch.where(finite_E[:, None, None], E, 0.0).detach())
    finite_E = finite_E & (singular[:, 1] > ESSENTIAL_RANK_TOLERANCE * singular[:, 0])  # rank 2: a zero E has no pose
    finite_points = torch.isfinite(x0).all(dim=-1) & torch.isfinite(x1).all(dim=-1)
    stand_in = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=E.dtype, device=E.device)
    E = torch.where(finite_E[:, None, None], E, stand_in)
    x0, x1 = (torch.where(finite_points[..., None], x, torch.zeros_like(x)) for x in (x0, x1))
    if mask is not None:
        _check_bool_mask(mask, "mask", "pose_from_essential")
    vote = finite_points if mask is None else mask & finite_points
    Rs, ts = motion_from_essential(E)
    count, best = cheirality_counts(Rs, ts, x0, x1, vote).max(dim=1)
    index = torch.arange(E.shape[0], device=E.device)
    R, t = Rs[index, best], ts[index, best]
    nan = torch.tensor(float("nan"), dtype=E.dtype, device=E.device)
    R = torch.where(finite_E[:, None, None], R, nan)
    t = torch.where(finite_E[:, None, None], t, nan)
    return R, t, torch.where(finite_E, count, torch.zeros_like(count))
