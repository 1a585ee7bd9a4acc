r"""Pose refinement: Levenberg-Marquardt on the relative pose with a Cauchy loss of the Sampson residuals.

:func:`refine_pose` is PoseLib's final refinement in torch, batched over pairs, on the five degrees of freedom of the
pose with a closed-form Jacobian. The guided RANSAC (:mod:`kornia_fn.ransac.essential`) runs it on its candidates, on
the scoring set and, last, on the correspondences near the model, whose radius follows the pair's noise
(:func:`_support_factor`: ``noise_scales`` robust noise scales, between 1 and ``inlier_refinement_factor``
thresholds, both fields of :class:`~kornia_fn.ransac.GuidedRansacConfig`).
"""

from __future__ import annotations

from typing import Optional

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, vector_to_skew_symmetric_matrix

from ..geometry import essential_from_pose, pose_from_essential
from ._core import _sampson, _with_identity

__all__ = ["STEP_TOLERANCE", "near_model_support", "refine_pose"]

#: Refinement stops once no pair's step moves its pose by more than this (radians, or unit-translation length).
STEP_TOLERANCE = 1e-8


def _sampson_residuals(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    r"""Signed Sampson residuals ``(B, M)``: :math:`x_1^\top E x_0` over the norm of its gradient in the four coordinates."""
    h0 = torch.cat([x0, torch.ones_like(x0[..., :1])], dim=-1)
    h1 = torch.cat([x1, torch.ones_like(x1[..., :1])], dim=-1)
    Ex0, Etx1 = h0 @ E.transpose(-1, -2), h1 @ E
    gradient2 = Ex0[..., 0] ** 2 + Ex0[..., 1] ** 2 + Etx1[..., 0] ** 2 + Etx1[..., 1] ** 2
    return (h1 * Ex0).sum(dim=-1) / gradient2.clamp_min(torch.finfo(E.dtype).tiny).sqrt()


def _tangent_basis(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors ``(B, 3)`` orthogonal to the unit translations ``t`` ``(B, 3)`` and to each other."""
    x_axis = torch.tensor([1.0, 0.0, 0.0], dtype=t.dtype, device=t.device).expand_as(t)
    y_axis = torch.tensor([0.0, 1.0, 0.0], dtype=t.dtype, device=t.device).expand_as(t)
    helper = torch.where(t[:, :1].abs() < 0.9, x_axis, y_axis)
    b1 = torch.nn.functional.normalize(torch.linalg.cross(t, helper), dim=-1)
    return b1, torch.linalg.cross(t, b1)


def _retract(R: torch.Tensor, t: torch.Tensor, step: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pose moved by ``step`` ``(B, 5)``: a rotation vector left of ``R``, two tangent steps of ``t`` on the sphere."""
    b1, b2 = _tangent_basis(t)
    moved = t + b1 * step[:, 3:4] + b2 * step[:, 4:5]
    return axis_angle_to_rotation_matrix(step[:, :3]) @ R, torch.nn.functional.normalize(moved, dim=-1)


def _pose_jacobian(
    h0: torch.Tensor, h1: torch.Tensor, R: torch.Tensor, t: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Sampson residuals ``(B, M)`` of :math:`E = [t]_\times R` and their Jacobian ``(B, M, 5)`` in the steps of
    :func:`_retract` (rotation vector, then the two tangent directions of ``t``), in closed form.

    ``h0``, ``h1`` are the homogeneous points ``(B, M, 3)``. With :math:`n = h_1^\top E h_0`, :math:`a = E h_0`,
    :math:`b = E^\top h_1` and :math:`g = a_1^2 + a_2^2 + b_1^2 + b_2^2`, the residual is :math:`r = n / \sqrt g`
    and, for each direction :math:`k` with :math:`\dot E_k` (:math:`[t]_\times [e_k]_\times R` for the rotation,
    :math:`[b_j]_\times R` for the translation), :math:`\partial_k r = h_1^\top \dot E_k h_0 / \sqrt g -
    n\,(a_{1:2}^\top (\dot E_k h_0)_{1:2} + b_{1:2}^\top (\dot E_k^\top h_1)_{1:2}) / g^{3/2}`. The residual
    does not depend on the scale of ``E``.
    """
    skew_t = vector_to_skew_symmetric_matrix(t)
    E = skew_t @ R
    axes = vector_to_skew_symmetric_matrix(torch.eye(3, dtype=E.dtype, device=E.device))  # [e_k]x, (3, 3, 3)
    b1, b2 = _tangent_basis(t)
    dE = torch.cat([skew_t[:, None] @ axes[None] @ R[:, None],
                    vector_to_skew_symmetric_matrix(torch.cat([b1, b2])).reshape(2, -1, 3, 3).transpose(0, 1)
                    @ R[:, None]], dim=1)  # (B, 5, 3, 3)
    # One product for E and the five directions: rows (B, 6, M, 3) of E h0 and E^T h1.
    stacked = torch.cat([E[:, None], dE], dim=1)
    a_all = h0[:, None] @ stacked.transpose(-1, -2)
    b_all = h1[:, None] @ stacked
    a, b, da, db = a_all[:, 0], b_all[:, 0], a_all[:, 1:], b_all[:, 1:]
    n = (h1 * a).sum(dim=-1)
    g = (a[..., :2].square().sum(dim=-1) + b[..., :2].square().sum(dim=-1)).clamp_min(torch.finfo(E.dtype).tiny)
    dn = (h1[:, None] * da).sum(dim=-1)
    dg = (a[:, None, :, :2] * da[..., :2]).sum(dim=-1) + (b[:, None, :, :2] * db[..., :2]).sum(dim=-1)
    inv_sqrt_g = g.rsqrt()
    r = n * inv_sqrt_g
    J = (dn - (r * inv_sqrt_g)[:, None] * dg) * inv_sqrt_g[:, None]
    return r, J.transpose(1, 2)


def refine_pose(
    x0: torch.Tensor,
    x1: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    valid: torch.Tensor,
    scale: torch.Tensor,
    iterations: int = 20,
    step_tolerance: float = STEP_TOLERANCE,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Levenberg-Marquardt on the relative pose: Cauchy loss of the Sampson residuals, batched over pairs.

    Minimizes :math:`\sum_i s^2 \log(1 + r_i^2 / s^2)` over the ``valid`` correspondences, with :math:`r_i` the
    signed Sampson residual under :math:`E = [t]_\times R` and the scale :math:`s` of each pair (the inlier
    threshold), on the five degrees of freedom of the pose (PoseLib's final refinement, in torch). The Jacobian is
    in closed form (:func:`_pose_jacobian`); each pair keeps only the steps that lower its cost and stops once its step is below
    :data:`STEP_TOLERANCE` (``step_tolerance``; so its result does not depend on the other pairs of the batch).

    Shape:
        - x0, x1: :math:`(B, M, 2)` normalized coordinates
        - R: :math:`(B, 3, 3)`, t: :math:`(B, 3, 1)` unit
        - valid: :math:`(B, M)` bool, scale: :math:`(B,)`
        - Output: ``R`` :math:`(B, 3, 3)`, ``t`` :math:`(B, 3, 1)`

    Example:
        >>> R, t = torch.eye(3, dtype=torch.float64)[None], torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64)
        >>> x0 = torch.rand(1, 20, 2, dtype=torch.float64)
        >>> x1 = x0 + torch.tensor([0.1, 0.0], dtype=torch.float64)  # a pure x translation
        >>> R2, t2 = refine_pose(x0, x1, R, t, torch.ones(1, 20, dtype=torch.bool), torch.tensor([1e-3]))
        >>> bool(torch.allclose(R2, R) and torch.allclose(t2, t))
        True
    """
    scale2 = scale.to(x0.dtype)[:, None] ** 2
    t = t.reshape(-1, 3)
    x0, x1 = (torch.where(valid[..., None], x, torch.zeros_like(x)) for x in (x0, x1))  # a NaN point would stall J
    damping = torch.full((R.shape[0],), 1e-3, dtype=x0.dtype, device=x0.device)

    h0 = torch.cat([x0, torch.ones_like(x0[..., :1])], dim=-1)
    h1 = torch.cat([x1, torch.ones_like(x1[..., :1])], dim=-1)

    def cost(r: torch.Tensor) -> torch.Tensor:
        return torch.where(valid, scale2 * torch.log1p(r**2 / scale2), torch.zeros_like(r)).sum(dim=-1)

    # Residuals and Jacobian come together at every trial pose: an accepted step has its Jacobian ready.
    r, J = _pose_jacobian(h0, h1, R, t)
    current = cost(r)
    active = torch.ones_like(current, dtype=torch.bool)
    for _ in range(int(iterations)):
        w = torch.where(valid, 1 / (1 + r**2 / scale2), torch.zeros_like(r))
        JtJ = (J * w[..., None]).transpose(1, 2) @ J
        gradient = (J * (w * r)[..., None]).sum(dim=1)
        diagonal = torch.diagonal(JtJ, dim1=-2, dim2=-1).clamp_min(1e-12)
        step = -torch.linalg.solve(JtJ + damping[:, None, None] * torch.diag_embed(diagonal), gradient[..., None])[..., 0]
        R_new, t_new = _retract(R, t, step)
        r_new, J_new = _pose_jacobian(h0, h1, R_new, t_new)
        new = cost(r_new)
        better = active & torch.isfinite(new) & (new < current)
        R = torch.where(better[:, None, None], R_new, R)
        t = torch.where(better[:, None], t_new, t)
        r = torch.where(better[:, None], r_new, r)
        J = torch.where(better[:, None, None], J_new, J)
        current = torch.where(better, new, current)
        damping = torch.where(better, damping / 10, damping * 10).clamp(1e-10, 1e10)
        # A pair stops on its own small step, so its result does not depend on the other pairs of the batch.
        active = active & ~(step.abs().amax(dim=1) < step_tolerance)
        if not bool(active.any()):
            break
    return R, t[..., None]


def _noise_scale(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, valid: torch.Tensor,
                 thr: torch.Tensor, factor: float) -> torch.Tensor:
    """Robust standard deviation ``(B,)`` of the Sampson distances under ``E`` of the ``valid`` correspondences
    within ``factor`` thresholds: 1.4826 times their median (NaN where there are none)."""
    E_safe, _ = _with_identity(E)
    d = _sampson(x0, x1, E_safe[:, None])[:, 0].sqrt()
    near = valid & (d <= factor * thr[:, None])
    return 1.4826 * torch.where(near, d, torch.full_like(d, float("nan"))).nanmedian(dim=1).values


def _support_factor(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, valid: torch.Tensor,
                    thr: torch.Tensor, noise_scales: float, most: float) -> torch.Tensor:
    """How many thresholds ``(B,)`` around ``E`` the final refinement fits: ``noise_scales`` noise scales
    (:func:`_noise_scale` within ``most`` thresholds), between 1 and ``most``. With fine keypoints the correspondences
    a few thresholds away are near misses that bias the fit; with coarse ones they are true matches."""
    factor = noise_scales * _noise_scale(x0, x1, E, valid, thr, most) / thr
    return torch.nan_to_num(factor, nan=most).clamp(1.0, most)


def _refined_essential(
    x0: torch.Tensor,
    x1: torch.Tensor,
    E: torch.Tensor,
    valid: torch.Tensor,
    thr: torch.Tensor,
    iterations: int,
    step_tolerance: float,
    support: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """``E`` refined by :func:`refine_pose` from its pose (cheirality on its inliers), ``E`` itself where that fails.

    The pose is fitted to the ``valid`` correspondences, or to ``support`` ``(B, N)`` (e.g.
    :func:`near_model_support`) where given."""
    thr2 = thr**2
    E_safe, finite = _with_identity(E)
    d2 = _sampson(x0, x1, E_safe[:, None])[:, 0]
    R, t, count = pose_from_essential(E_safe, x0, x1, mask=valid & (d2 <= thr2[:, None]))
    R, t = refine_pose(x0, x1, R, t, valid if support is None else support, thr, iterations, step_tolerance)
    refined = essential_from_pose(R, t)
    use = finite & (count > 0) & torch.isfinite(refined.flatten(1)).all(dim=1)
    return torch.where(use[:, None, None], refined, E)


def near_model_support(x0: torch.Tensor, x1: torch.Tensor, E: torch.Tensor, scoring: torch.Tensor,
                       valid: torch.Tensor, thr: torch.Tensor, noise_scales: float, most: float) -> torch.Tensor:
    r"""The correspondences a final refinement of ``E`` fits: the ``valid`` ones within :func:`_support_factor`
    thresholds of it (``noise_scales`` robust noise scales of the ``scoring`` set's Sampson distances, between 1 and
    ``most`` thresholds): the support of the guided step's last stage (:func:`~kornia_fn.ransac.guided_ransac`, step
    6) and of the final refinement of FNFilter's PoseLib step.

    Shape:
        - x0, x1: :math:`(B, N, 2)` normalized coordinates
        - E: :math:`(B, 3, 3)`; scoring, valid: :math:`(B, N)` bool; thr: :math:`(B,)` normalized
        - Output: :math:`(B, N)` bool

    Example:
        >>> x0 = torch.rand(1, 50, 2, dtype=torch.float64)
        >>> E = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]], dtype=torch.float64)
        >>> x1 = x0 + torch.tensor([0.1, 0.0], dtype=torch.float64)  # a pure x translation: E fits every match
        >>> ones = torch.ones(1, 50, dtype=torch.bool)
        >>> near_model_support(x0, x1, E, ones, ones, torch.tensor([1e-3]), 3.0, 3.0).all().item()
        True
    """
    within = _support_factor(x0, x1, E, scoring, thr, noise_scales, most)
    E_safe, _ = _with_identity(E)
    d2 = _sampson(x0, x1, E_safe[:, None])[:, 0]
    return valid & (d2 <= ((within * thr) ** 2)[:, None])
