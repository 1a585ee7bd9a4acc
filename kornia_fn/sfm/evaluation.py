r"""A reconstruction against ground-truth cameras, and which ground-truth views overlap.

- :func:`overlapping_pairs`: the pairs whose ground-truth views overlap (the positives of the verification
  decision). Two views overlap when the angle between their optical axes is at most ``max_angle_deg`` (60 by
  default) and the scene centre (:func:`scene_centre`) lies in front of both cameras and inside both images.
- :func:`align_similarity`: the similarity :math:`y = s R x + t` that best maps one set of points on another
  (Umeyama, least squares).
- :func:`evaluate_reconstruction`: registered images of total; camera-centre errors after a similarity alignment
  of the estimated centres on the true ones (relative to the scene's extent, the largest distance between two true
  camera centres) and rotation errors after the best rotation of the estimated orientations on the true ones (the
  chordal mean: three views of a ring have nearly collinear centres, whose rotation is ill-determined); and the relative-pose AUC@5/10/20 over *all* pairs of
  ground-truth images, an unregistered image counting as a failed pose (:data:`kornia_fn.metrics.FAILURE_ERROR`),
  as ETH3D and the Image Matching Challenge report it. Pose errors and AUC are :mod:`kornia_fn.metrics`'.

Cameras are :class:`kornia_fn.io.CameraPose` (world to camera, :math:`X_{cam} = R X + t`), by image name.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import PurePath
from typing import Any, Optional

import torch

from kornia_fn.errors import InputError
from kornia_fn.geometry import ground_truth_motion
from kornia_fn.io import CameraPose
from kornia_fn.metrics import FAILURE_ERROR, pose_auc, pose_error, rotation_error

__all__ = ["DEFAULT_OVERLAP_ANGLE_DEG", "ZERO_BASELINE", "align_similarity", "by_truth_name", "camera_centre",
           "centre_alignment", "evaluate_reconstruction", "overlapping_pairs", "reconstruction_cameras", "scene_centre"]

#: :func:`overlapping_pairs`: two views overlap when their optical axes are at most this many degrees apart.
DEFAULT_OVERLAP_ANGLE_DEG = 60.0
#: Two true centres closer than this times the scene's extent are one (the temple's views 1 and 11): the pair's
#: relative pose is a rotation, scored by its rotation error alone (a translation direction is undefined).
ZERO_BASELINE = 1e-9


def camera_centre(camera: CameraPose) -> torch.Tensor:
    r"""The centre :math:`-R^\top t` of a world-to-camera pose, float64 :math:`(3,)`.

    Example:
        >>> camera_centre(CameraPose(torch.eye(3), torch.eye(3), torch.tensor([1.0, 0.0, 0.0]))).tolist()
        [-1.0, 0.0, 0.0]
    """
    R, t = camera.R.to(torch.float64), camera.t.to(torch.float64).reshape(3)
    return -R.T @ t


def _axis(camera: CameraPose) -> torch.Tensor:
    """The optical axis (the camera's +z) in world coordinates."""
    return camera.R.to(torch.float64)[2]


def scene_centre(cameras: Mapping[str, CameraPose]) -> torch.Tensor:
    r"""The point nearest, in least squares, to every camera's optical axis: where the cameras look.

    Args:
        cameras: at least two cameras whose axes are not all parallel.

    Returns:
        :math:`(3,)` float64.

    Raises:
        InputError: fewer than two cameras, or parallel axes (no single point they look at).

    Example:
        >>> look = lambda c: CameraPose(torch.eye(3), *_look_at(torch.tensor(c), torch.zeros(3)))
        >>> scene_centre({"a": look([0.0, 0.0, -5.0]), "b": look([5.0, 0.0, 0.0])}).abs().max().item() < 1e-9
        True
    """
    if len(cameras) < 2:
        raise InputError(f"scene_centre: needs at least two cameras, got {len(cameras)}")
    A = torch.zeros(3, 3, dtype=torch.float64)
    b = torch.zeros(3, dtype=torch.float64)
    for camera in cameras.values():
        d, c = _axis(camera), camera_centre(camera)
        P = torch.eye(3, dtype=torch.float64) - torch.outer(d, d)  # the distance to the axis is |P (x - c)|
        A, b = A + P, b + P @ c
    if torch.linalg.matrix_rank(A) < 3:
        raise InputError("scene_centre: the cameras' optical axes are parallel; they look at no single point")
    return torch.linalg.solve(A, b)


def _look_at(centre: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-to-camera ``(R, t)`` of a camera at ``centre`` looking at ``target`` (for the examples and tests)."""
    z = (target - centre).to(torch.float64)
    z = z / z.norm()
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    if torch.cross(z, up, dim=0).norm() < 1e-6:
        up = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    x = torch.cross(up, z, dim=0)
    x = x / x.norm()
    R = torch.stack([x, torch.cross(z, x, dim=0), z])
    return R, -R @ centre.to(torch.float64)


def _sees(camera: CameraPose, point: torch.Tensor, size: tuple[int, int]) -> bool:
    x = camera.R.to(torch.float64) @ point + camera.t.to(torch.float64).reshape(3)
    if x[2] <= 0:
        return False
    u = camera.K.to(torch.float64) @ (x / x[2])
    height, width = size
    return bool(-0.5 <= u[0] <= width - 0.5 and -0.5 <= u[1] <= height - 0.5)


def overlapping_pairs(
    cameras: Mapping[str, CameraPose],
    sizes: Mapping[str, tuple[int, int]],
    max_angle_deg: float = DEFAULT_OVERLAP_ANGLE_DEG,
    centre: Optional[torch.Tensor] = None,
) -> set[tuple[str, str]]:
    r"""The pairs of ground-truth views that overlap: optical axes at most ``max_angle_deg`` apart, and the scene
    centre in front of both cameras and inside both images.

    Args:
        cameras: the true cameras, by image name.
        sizes: ``(height, width)`` of each image, the size ``K`` belongs to.
        max_angle_deg: the largest angle between the optical axes.
        centre: the scene centre (e.g. a bounding box's); default :func:`scene_centre`.

    Returns:
        ``{(name0, name1)}`` with ``name0 < name1``.

    Example:
        >>> K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        >>> ring = {f"{i}": CameraPose(K, *_look_at(torch.tensor([5 * math.cos(a), 0.0, 5 * math.sin(a)]),
        ...                                         torch.zeros(3)))
        ...         for i, a in enumerate([0.0, 0.5, 2.0])}
        >>> sorted(overlapping_pairs(ring, {name: (100, 100) for name in ring}))
        [('0', '1')]
    """
    centre = scene_centre(cameras) if centre is None else centre.to(torch.float64)
    seen = {name: _sees(camera, centre, sizes[name]) for name, camera in cameras.items()}
    out = set()
    for name0, name1 in itertools.combinations(sorted(cameras), 2):
        if not (seen[name0] and seen[name1]):
            continue
        cosine = float(_axis(cameras[name0]) @ _axis(cameras[name1]))
        if math.degrees(math.acos(max(-1.0, min(1.0, cosine)))) <= max_angle_deg:
            out.add((name0, name1))
    return out



class CollinearPointsError(InputError):
    """:func:`align_similarity`'s points lie on one line (or in one spot): no rotation is determined."""


def align_similarity(source: torch.Tensor, target: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor]:
    r"""The similarity :math:`y = s R x + t` that maps ``source`` on ``target`` in least squares (Umeyama 1991).

    Args:
        source: points, at least 3 not on one line.
        target: their true positions.

    Returns:
        ``s``, ``R`` :math:`(3, 3)` (a rotation, determinant +1) and ``t`` :math:`(3,)`, float64.

    Raises:
        InputError: fewer than 3 points, different counts, or points on a line (no unique rotation).

    Shape:
        - source, target: :math:`(N, 3)`

    Example:
        >>> x = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        >>> s, R, t = align_similarity(x, 2 * x + 1)
        >>> round(s, 6), torch.allclose(R, torch.eye(3, dtype=torch.float64)), t.round(decimals=6).tolist()
        (2.0, True, [1.0, 1.0, 1.0])
    """
    source, target = source.to(torch.float64), target.to(torch.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3:
        raise InputError(f"align_similarity: source {tuple(source.shape)} and target {tuple(target.shape)} must both "
                         "be (N, 3)")
    if source.shape[0] < 3:
        raise InputError(f"align_similarity: needs at least 3 points, got {source.shape[0]}")
    mu_x, mu_y = source.mean(0), target.mean(0)
    x, y = source - mu_x, target - mu_y
    covariance = y.T @ x / source.shape[0]
    U, D, Vh = torch.linalg.svd(covariance)
    if D[1] <= 1e-12 * max(float(D[0]), 1e-300):
        raise CollinearPointsError("align_similarity: the points lie on a line; the rotation about it is not "
                                   "determined")
    S = torch.eye(3, dtype=torch.float64)
    if torch.det(U) * torch.det(Vh) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vh
    variance = (x ** 2).sum() / source.shape[0]
    s = float((D * S.diagonal()).sum() / variance)
    return s, R, mu_y - s * R @ mu_x


def _median(values: Sequence[float]) -> Optional[float]:
    return statistics.median(values) if values else None


def centre_alignment(
    estimated: Mapping[str, CameraPose], truth: Mapping[str, CameraPose],
) -> Optional[tuple[float, torch.Tensor, torch.Tensor]]:
    r"""The similarity :math:`y = s R x + t` of the estimated centres of the images ``truth`` names on their true
    ones (:func:`align_similarity`), or ``None`` with fewer than 3 such images or with centres on one line (estimated
    or true: a straight walk, one spot; no similarity is determined), so that the scores that need it are missing.

    Example:
        >>> truth = {f"{i}": CameraPose(torch.eye(3), torch.eye(3), torch.tensor([float(i), i * i, 1.0]))
        ...          for i in range(4)}
        >>> moved = {k: CameraPose(c.K, c.R, 2 * c.t) for k, c in truth.items()}  # the same cameras, twice as far
        >>> round(centre_alignment(moved, truth)[0], 6), centre_alignment({"0": truth["0"]}, truth)
        (0.5, None)
    """
    registered = [name for name in sorted(truth) if name in estimated]
    if len(registered) < 3:
        return None
    est = torch.stack([camera_centre(estimated[name]) for name in registered])
    gt = torch.stack([camera_centre(truth[name]) for name in registered])
    try:
        return align_similarity(est, gt)
    except CollinearPointsError:
        return None


def by_truth_name(estimated: Mapping[str, Any], truth: Mapping[str, Any]) -> dict[str, Any]:
    """The estimated cameras renamed to the ground truth's names: exactly, else by file name, else by stem (a
    ``.jpg`` copy of ``.png`` originals); the others left out.

    Example:
        >>> by_truth_name({"images/a.jpg": 1, "b.jpg": 2, "c.jpg": 3}, {"a.jpg": 0, "b.png": 0})
        {'a.jpg': 1, 'b.png': 2}
    """
    keys: dict[str, str] = {}
    for name in truth:
        keys.setdefault(name, name)
        keys.setdefault(PurePath(name).name, name)
        keys.setdefault(PurePath(name).stem, name)
    out = {}
    for name, camera in estimated.items():
        for key in (name, PurePath(name).name, PurePath(name).stem):
            if key in keys:
                out[keys[key]] = camera
                break
    return out


def evaluate_reconstruction(
    estimated: Mapping[str, CameraPose],
    truth: Mapping[str, CameraPose],
    thresholds: Sequence[float] = (5, 10, 20),
) -> dict[str, Any]:
    r"""A reconstruction's cameras against the true ones.

    Args:
        estimated: the registered images' world-to-camera poses (``K`` unused), by name.
        truth: every ground-truth image's pose, by name; ``estimated`` images not in it are ignored.
        thresholds: the AUC thresholds in degrees.

    Returns:
        ``registered`` and ``images`` (of ``truth``); ``rotation_errors_deg`` (after the best rotation of the
        orientations) and ``centre_errors`` (after the similarity alignment of the centres, as a fraction of
        ``extent``, the largest distance between two true centres) by image, their medians ``median_rotation_error_deg`` and ``median_centre_error`` (None
        with fewer than 3 registered images, where no similarity is determined); ``AUC@k`` of the relative-pose
        errors (:func:`kornia_fn.metrics.pose_error`) over all ``images * (images - 1) / 2`` true pairs, a pair
        with an unregistered image failing at :data:`kornia_fn.metrics.FAILURE_ERROR` (a true pair of one centre,
        :data:`ZERO_BASELINE`, scored by its rotation error); ``pairs``.

    Example:
        >>> truth = {f"{i}": CameraPose(torch.eye(3), *_look_at(torch.tensor([5 * math.cos(a), 1.0 * i,
        ...          5 * math.sin(a)]), torch.zeros(3))) for i, a in enumerate([0.0, 0.4, 0.8, 1.2])}
        >>> result = evaluate_reconstruction({k: v for k, v in truth.items() if k != "3"}, truth)
        >>> result["registered"], result["median_rotation_error_deg"] < 1e-6, round(result["AUC@5"], 3)
        (3, True, 0.5)
    """
    names = sorted(truth)
    registered = [name for name in names if name in estimated]
    rotation_errors: dict[str, float] = {}
    centre_errors: dict[str, float] = {}
    true_centres = torch.stack([camera_centre(truth[name]) for name in names])
    extent = float(torch.cdist(true_centres, true_centres).max()) if len(names) > 1 else 0.0
    alignment = centre_alignment(estimated, truth)
    if alignment is not None:
        est = torch.stack([camera_centre(estimated[name]) for name in registered])
        gt = torch.stack([camera_centre(truth[name]) for name in registered])
        s, R_align, t_align = alignment
        aligned_centres = s * est @ R_align.T + t_align
        R_est = torch.stack([estimated[name].R.to(torch.float64) for name in registered])
        R_gt = torch.stack([truth[name].R.to(torch.float64) for name in registered])
        # The world rotation of the orientations, R_est_i W^T ~ R_gt_i: the chordal mean of R_gt_i^T R_est_i (the
        # centres' rotation is ill-determined when they are nearly collinear, as three views of a ring).
        U, _, Vh = torch.linalg.svd((R_gt.transpose(1, 2) @ R_est).sum(0))
        S = torch.diag(torch.tensor([1.0, 1.0, float(torch.det(U @ Vh))], dtype=torch.float64))
        W = U @ S @ Vh
        rotation_errors = dict(zip(registered, rotation_error(R_est @ W.T, R_gt).tolist()))
        centre_errors = dict(zip(registered, ((aligned_centres - gt).norm(dim=1) / max(extent, 1e-300)).tolist()))
    errors = []
    for name0, name1 in itertools.combinations(names, 2):
        if name0 in estimated and name1 in estimated:
            a, b = estimated[name0], estimated[name1]
            R, t = ground_truth_motion(a.R.to(torch.float64), a.t.to(torch.float64), b.R.to(torch.float64),
                                 b.t.to(torch.float64))
            a, b = truth[name0], truth[name1]
            R_gt, t_gt = ground_truth_motion(a.R.to(torch.float64), a.t.to(torch.float64), b.R.to(torch.float64),
                                       b.t.to(torch.float64))
            if float(t_gt.norm()) <= ZERO_BASELINE * max(extent, 1e-300):  # one centre: a rotation, no direction
                errors.append(float(rotation_error(R[None], R_gt[None])[0]))
            else:
                errors.append(float(pose_error(R[None], t[None], R_gt[None], t_gt[None])[0]))
        else:
            errors.append(FAILURE_ERROR)
    return {
        "registered": len(registered),
        "images": len(names),
        "median_rotation_error_deg": _median(list(rotation_errors.values())),
        "median_centre_error": _median(list(centre_errors.values())),
        **pose_auc(torch.tensor(errors, dtype=torch.float64), thresholds),
        "pairs": len(errors),
        "extent": extent,
        "rotation_errors_deg": rotation_errors,
        "centre_errors": centre_errors,
    }


def reconstruction_cameras(model: Any) -> dict[str, CameraPose]:
    """The registered images of a :class:`pycolmap.Reconstruction` (or a model folder) as ``{name: CameraPose}``.

    ``K`` is each camera's calibration matrix in COLMAP's pixel convention; ``R``, ``t`` world to camera.

    Raises:
        FileNotFoundError: a folder that holds no model.
        CalibrationFormatError: a folder whose images or points file is truncated or damaged (naming it).
    """
    if not hasattr(model, "reg_image_ids"):
        from kornia_fn.io.colmap import check_colmap_model

        from .database import import_pycolmap

        check_colmap_model(model)
        model = import_pycolmap().Reconstruction(str(model))
    out = {}
    for image_id in model.reg_image_ids():
        image = model.image(image_id)
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        matrix = torch.as_tensor(pose.matrix(), dtype=torch.float64)
        K = torch.as_tensor(model.camera(image.camera_id).calibration_matrix(), dtype=torch.float64)
        out[image.name] = CameraPose(K, matrix[:, :3], matrix[:, 3])
    return out
