r"""A picture of a reconstruction's cameras seen from above (OpenCV): centres, viewing directions, the sparse points.

:func:`draw_cameras` draws each registered camera as a dot at its centre with a short line along its viewing
direction, labelled by its image name (the names' common prefix and the extension left out), over the sparse
points in grey. "Above" is the normal of the centres' plane, on the side of the cameras' mean image up (the
image's :math:`-y` axis, in world coordinates): a ring of upright cameras is seen from above; cameras turned 90
degrees (the temple's) may be seen from below, mirrored. The picture's axes are the centres' two main directions.

With ``truth`` (ground-truth poses by the same names), the picture is in the truth's frame: the true centres as
rings, the estimated cameras and points moved onto them by the similarity of the centres
(:func:`kornia_fn.sfm.evaluation.centre_alignment`, the one :func:`~kornia_fn.sfm.evaluation.evaluate_reconstruction`
scores), a line from each estimated centre to its true one, and the unregistered true cameras crossed out.

:func:`draw_model` draws a COLMAP model so, its scores against the truth in the legend: ``kornia-fn reconstruct``
writes it as ``OUT/cameras.png`` (``--gt`` for the truth), ``kornia-fn evaluate-reconstruction --picture``, and
benchmarks/reconstruction.py draws the centre pictures of docs/sfm.md with it.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch

from kornia_fn.errors import InputError
from kornia_fn.io import CameraPose
from kornia_fn.viz import check_picture_path, legend_band, write_picture

from .evaluation import camera_centre, centre_alignment

__all__ = ["CAMERA_COLOURS", "CameraPicture", "camera_labels", "draw_cameras", "draw_model"]

PathLike = Union[str, os.PathLike]

#: BGR colours of :func:`draw_cameras`.
CAMERA_COLOURS: dict[str, tuple[int, int, int]] = {
    "estimated": (200, 110, 20),   # blue: the registered cameras
    "true": (0, 160, 0),           # green rings
    "unregistered": (0, 0, 220),   # red crosses
    "points": (160, 160, 160),     # grey
    "error": (0, 150, 255),        # orange: estimated centre to true centre
}
#: Pixels of white around the drawing (a label fits right of a camera on the edge).
MARGIN = 56


@dataclass
class CameraPicture:
    """:func:`draw_cameras`' picture and where it put each camera.

    Attributes:
        image: :math:`(L + H, W, 3)` uint8 BGR: the legend's band (``legend_height`` rows), then the drawing.
        estimated: image name -> pixel ``(u, v)`` of its estimated centre in ``image`` (band included).
        true: image name -> pixel of its true centre (with ``truth``).
        unregistered: the true images the reconstruction lacks (with ``truth``).
        legend_height: the rows of the legend's band.
    """

    image: np.ndarray
    estimated: dict[str, tuple[int, int]]
    true: dict[str, tuple[int, int]] = field(default_factory=dict)
    unregistered: list[str] = field(default_factory=list)
    legend_height: int = 0


def camera_labels(names: Sequence[str]) -> dict[str, str]:
    """Short labels of image names: the file stems without their common prefix, numbers kept whole
    (``templeSR0001.jpg`` -> ``0001``); the whole stem where that leaves nothing.

    Example:
        >>> camera_labels(["templeSR0001.jpg", "templeSR0012.jpg"])
        {'templeSR0001.jpg': '0001', 'templeSR0012.jpg': '0012'}
    """
    stems = {name: Path(name).stem for name in names}
    prefix = os.path.commonprefix(list(stems.values())) if len(stems) > 1 else ""
    prefix = re.sub(r"\d+$", "", prefix)  # a number is kept whole: 0001, not 01
    return {name: stem[len(prefix):] or stem for name, stem in stems.items()}


def _top_view(cameras: Mapping[str, CameraPose], centres: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean of ``centres`` and the two axes (rows of :math:`(2, 3)`) of the view from above, right and down.

    "Up" is the normal of the centres' plane (their least main direction); for centres on a line (or fewer than
    three), the normal of the plane of that line and the mean viewing direction. Its sign follows the cameras' mean
    image up (:math:`-y`), so that a ring of upright cameras is seen from above, not mirrored from below.
    """
    mean = centres.mean(0)
    rotations = torch.stack([camera.R.to(torch.float64) for camera in cameras.values()])
    spread = torch.zeros(3, dtype=torch.float64)
    directions = torch.eye(3, dtype=torch.float64)
    if len(centres) > 1:
        _, spread, directions = torch.linalg.svd(centres - mean, full_matrices=True)
        spread = torch.cat([spread, torch.zeros(3 - len(spread), dtype=torch.float64)])
    if len(centres) >= 3 and spread[1] > 0.1 * spread[0]:
        up = directions[2]
    else:
        line = directions[0] if spread[0] > 0 else rotations[0, 0]
        up = torch.linalg.cross(line, rotations[:, 2].mean(0))
        if float(up.norm()) < 1e-9:
            up = -rotations[0, 1]
    up = up / up.norm()
    if float(up @ -rotations[:, 1].mean(0)) < 0:
        up = -up
    right = directions[0] if len(centres) > 1 and spread[0] > 0 else rotations[0, 0]
    right = right - (right @ up) * up
    if float(right.norm()) < 1e-9:
        right = torch.linalg.svd(up[None], full_matrices=True)[2][1]
    right = right / right.norm()
    down = torch.linalg.cross(-up, right)  # right x down = the viewing direction (-up): no mirror image
    return mean, torch.stack([right, down])


def draw_cameras(
    cameras: Mapping[str, CameraPose], points: Optional[Any] = None, path: Optional[PathLike] = None,
    truth: Optional[Mapping[str, CameraPose]] = None, *, title: Optional[str] = None, notes: Sequence[str] = (),
    size: int = 800, overwrite: bool = False,
) -> CameraPicture:
    r"""The cameras from above: centres, viewing directions, labels, the sparse points faintly; with ``truth``
    against the true cameras after the similarity alignment of the centres.

    Args:
        cameras: the registered images' world-to-camera poses (``K`` unused), by name (with ``truth``: by the
            truth's names, :func:`kornia_fn.sfm.evaluation.by_truth_name`).
        points: :math:`(P, 3)` sparse points in the cameras' world (numpy or torch), or ``None``.
        path: when given, the picture is written there (:func:`kornia_fn.viz.write_picture`).
        truth: ground-truth poses by name; needs 3 or more of ``cameras`` among them to align.
        title: the legend's first line.
        notes: more lines of text in the legend (e.g. the scores).
        size: the drawing's larger side in pixels.
        overwrite: replace an existing file at ``path``.

    Returns:
        The :class:`CameraPicture`.

    Raises:
        InputError: no camera, ``points`` not :math:`(P, 3)`, or ``truth`` naming fewer than 3 of ``cameras``.
        OutputPathError: ``path`` cannot take the picture.

    Example:
        >>> ring = {f"{i}.jpg": CameraPose(torch.eye(3), torch.eye(3), torch.tensor([float(i), 0.0, 5.0]))
        ...         for i in range(3)}
        >>> picture = draw_cameras(ring, title="three cameras")
        >>> sorted(picture.estimated), picture.image.shape[1]
        (['0.jpg', '1.jpg', '2.jpg'], 912)
    """
    import cv2

    if path is not None:
        check_picture_path(path, overwrite)
    if not cameras:
        raise InputError("draw_cameras: no camera to draw (the reconstruction registered no image)")
    names = sorted(cameras)
    centres = torch.stack([camera_centre(cameras[name]) for name in names])
    axes_of = {name: cameras[name].R.to(torch.float64)[2] for name in names}
    cloud = torch.zeros(0, 3, dtype=torch.float64)
    if points is not None:
        cloud = torch.as_tensor(np.asarray(points), dtype=torch.float64)
        if cloud.ndim != 2 or cloud.shape[1] != 3:
            raise InputError(f"draw_cameras: points must have shape (P, 3), got {tuple(cloud.shape)}")
        cloud = cloud[torch.isfinite(cloud).all(1)]
    frame, true_names, true_centres = cameras, [], torch.zeros(0, 3, dtype=torch.float64)
    if truth is not None:
        alignment = centre_alignment(cameras, truth)
        if alignment is None:
            raise InputError(f"draw_cameras: truth names {sum(name in truth for name in names)} of the cameras; "
                             "the alignment needs 3")
        s, R, t = alignment
        centres, cloud = s * centres @ R.T + t, s * cloud @ R.T + t
        axes_of = {name: R @ axis for name, axis in axes_of.items()}
        frame, true_names = truth, sorted(truth)
        true_centres = torch.stack([camera_centre(truth[name]) for name in true_names])
    everything = torch.cat([centres, true_centres])
    mean, axes = _top_view(frame, true_centres if truth is not None else centres)
    flat = lambda x: ((x - mean) @ axes.T).numpy()
    drawn = flat(everything)
    low, high = drawn.min(0), drawn.max(0)
    if len(cloud):  # the points inside the cameras' span grown by as much each side: a far stray point shrinks nothing
        span = np.maximum(high - low, 1e-9)
        xy = flat(cloud)
        cloud_xy = xy[((xy >= low - span) & (xy <= high + span)).all(1)]
        if len(cloud_xy):
            low = np.minimum(low, np.quantile(cloud_xy, 0.01, 0))
            high = np.maximum(high, np.quantile(cloud_xy, 0.99, 0))
    else:
        cloud_xy = np.zeros((0, 2))
    span = np.maximum(high - low, 1e-9 + 1e-3 * max(float((high - low).max()), 1e-9))
    scale = size / float(span.max())
    width, height = (np.ceil(span * scale).astype(int) + 2 * MARGIN).tolist()
    pixel = lambda xy: tuple(int(round(v)) for v in (np.asarray(xy) - low) * scale + MARGIN)
    canvas = np.full((height, width, 3), 255, dtype=np.uint8)
    uv = np.round((cloud_xy - low) * scale + MARGIN).astype(np.int64)
    uv = uv[((uv >= 0) & (uv < [width, height])).all(1)]
    canvas[uv[:, 1], uv[:, 0]] = CAMERA_COLOURS["points"]

    font, text_scale = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    labels = camera_labels(true_names or names)
    arrow = 0.06 * size
    estimated, true, entries = {}, {}, []
    if truth is not None:
        for name, xy in zip(true_names, flat(true_centres)):
            true[name] = pixel(xy)
            cv2.circle(canvas, true[name], 9, CAMERA_COLOURS["true"], 1, cv2.LINE_AA)
        entries.append(("true", CAMERA_COLOURS["true"]))
    for name, xy in zip(names, flat(centres)):
        p = estimated[name] = pixel(xy)
        direction = (axes @ axes_of[name]).numpy()
        if np.hypot(*direction) > 1e-6:
            q = tuple(int(round(c)) for c in np.asarray(p) + arrow * direction / np.hypot(*direction))
            cv2.line(canvas, p, q, CAMERA_COLOURS["estimated"], 2, cv2.LINE_AA)
        if name in true:
            cv2.line(canvas, p, true[name], CAMERA_COLOURS["error"], 1, cv2.LINE_AA)
        cv2.circle(canvas, p, 5, CAMERA_COLOURS["estimated"], -1, cv2.LINE_AA)
    entries.append((f"registered: {len(names)}" + (f" of {len(true_names)}" if truth is not None else ""),
                    CAMERA_COLOURS["estimated"]))
    unregistered = [name for name in true_names if name not in cameras]
    for name in unregistered:
        u, v = true[name]
        for du in (-7, 7):
            cv2.line(canvas, (u - du, v - 7), (u + du, v + 7), CAMERA_COLOURS["unregistered"], 2, cv2.LINE_AA)
    if unregistered:
        entries.append((f"unregistered: {len(unregistered)}", CAMERA_COLOURS["unregistered"]))
    if len(cloud_xy):
        entries.append((f"points: {len(cloud)}", CAMERA_COLOURS["points"]))
    at: dict[tuple[int, int], list[str]] = {}  # cameras within 4 px of one another share one label: "0001/0011"
    for name, label in labels.items():
        u, v = true.get(name, estimated.get(name))
        key = next((k for k in at if abs(k[0] - u) <= 4 and abs(k[1] - v) <= 4), (u, v))
        at.setdefault(key, []).append(label)
    for (u, v), texts in at.items():  # labels last: on top of every line
        cv2.putText(canvas, "/".join(texts), (u + 10, v - 8), font, text_scale, (60, 60, 60), 1, cv2.LINE_AA)

    band = legend_band(width, entries, title, notes)
    image = np.concatenate([band, canvas], axis=0)
    shift = lambda p: (p[0], p[1] + band.shape[0])
    picture = CameraPicture(image, {k: shift(p) for k, p in estimated.items()}, {k: shift(p) for k, p in true.items()},
                            unregistered, band.shape[0])
    if path is not None:
        write_picture(image, path, overwrite)
    return picture


def draw_model(
    model: Any, path: Optional[PathLike] = None, truth: Optional[Mapping[str, CameraPose]] = None, *,
    title: Optional[str] = None, size: int = 800, overwrite: bool = False,
) -> CameraPicture:
    """:func:`draw_cameras` of a COLMAP model: its registered cameras and points; with ``truth`` (matched by name,
    file name or stem, :func:`~kornia_fn.sfm.evaluation.by_truth_name`) against it, the median centre and rotation
    errors of :func:`~kornia_fn.sfm.evaluation.evaluate_reconstruction` in the legend. A model with fewer than 3
    images in ``truth`` is drawn without it, the legend saying so.

    Args:
        model: a :class:`pycolmap.Reconstruction` (or a model folder).
        path: when given, the picture is written there.
        truth: ground-truth poses by name.
        title: the legend's first line.
        size: the drawing's larger side in pixels.
        overwrite: replace an existing file at ``path``.

    Raises:
        InputError: the model registered no image.
        OutputPathError: ``path`` cannot take the picture.
    """
    from .evaluation import by_truth_name, evaluate_reconstruction, reconstruction_cameras

    if path is not None:
        check_picture_path(path, overwrite)
    if not hasattr(model, "reg_image_ids"):
        from .database import import_pycolmap

        model = import_pycolmap().Reconstruction(str(model))
    cameras = reconstruction_cameras(model)
    points = np.array([point.xyz for point in model.points3D.values()], dtype=np.float64).reshape(-1, 3)
    notes, against = [], None
    if truth is not None:
        estimated = by_truth_name(cameras, truth)
        if len(estimated) >= 3:
            scores = evaluate_reconstruction(estimated, truth)
            notes = [f"median centre error {100 * scores['median_centre_error']:.2f} % of the extent, median "
                     f"rotation error {scores['median_rotation_error_deg']:.2f} deg (after the similarity alignment)"]
            cameras, against = estimated, truth
        else:
            notes = [f"{len(estimated)} registered images in the ground truth: too few to align (3), drawn without it"]
    return draw_cameras(cameras, points, path, against, title=title, notes=notes, size=size, overwrite=overwrite)
