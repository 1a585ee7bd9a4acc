r"""Pictures of two-view matches (OpenCV): inliers and outliers with their counts in a legend, colours from the
ground truth when the cameras are known, the network's inliers beside the robust fit's, epipolar lines.

- :func:`draw_matches`: both images side by side, a line per match (random subsamples, so the picture stays
  readable), a legend in a band above the images (it hides none of them) with the count of every category (all
  matches, not only those drawn), and any ``notes`` the caller adds (a line of text each).
  Without ``labels`` the categories are the given inliers and outliers; with ground-truth ``labels`` they are
  true inliers kept, outliers kept, true inliers rejected, outliers rejected.
- :func:`ground_truth_inliers`: those labels, by the project's one rule (:func:`kornia_fn.geometry.inlier_labels`:
  squared symmetric epipolar distance under the true ``E`` below :data:`~kornia_fn.geometry.LABEL_THRESHOLD`).
- :func:`draw_comparison`: two :func:`draw_matches` panels, one above the other: FNFilter's ``network_inliers``
  (the network's own opinion) and its ``inliers`` (the robust fit's).
- :func:`legend_band`: that band, for any picture (the cameras of :mod:`kornia_fn.sfm.pictures` too).
- :func:`write_picture`: an atomic write (:mod:`kornia_fn.atomic`) in any format OpenCV writes.

Each drawing returns a :class:`MatchPicture` whose ``counts`` are the numbers written in its legend.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Sequence
from typing import Any, Optional, Union

import numpy as np
import torch

from .atomic import atomic_output, check_output_path
from .errors import InputError, OutputPathError
from .geometry import LABEL_THRESHOLD, essential_from_pose, inlier_labels, normalize_keypoints
from .geometry import symmetric_epipolar_distance

__all__ = [
    "COLOURS",
    "DEFAULT_EPIPOLAR_LINES",
    "EPIPOLAR_COLOUR",
    "EPIPOLAR_OPACITY",
    "LEGEND_BACKGROUND",
    "MAX_INLIERS_DRAWN",
    "MAX_OUTLIERS_DRAWN",
    "PANEL_GAP",
    "ComparisonPicture",
    "MatchPicture",
    "check_picture_path",
    "draw_comparison",
    "draw_matches",
    "ground_truth_inliers",
    "legend_band",
    "write_picture",
]

PathLike = Union[str, os.PathLike]

#: Outlier (rejected) lines drawn at most per category, a random subsample, so the inliers stay visible.
MAX_OUTLIERS_DRAWN = 100
#: Inlier (kept) lines drawn at most per category.
MAX_INLIERS_DRAWN = 150
#: Rows of white between the two panels of :func:`draw_comparison`.
PANEL_GAP = 6

#: BGR colour of each category of :func:`draw_matches`.
COLOURS: dict[str, tuple[int, int, int]] = {
    "inliers": (0, 200, 0),                 # green
    "outliers": (0, 0, 255),                # red
    "true inliers kept": (0, 200, 0),       # green: right
    "outliers kept": (0, 0, 255),           # red: wrong, the pose suffers
    "true inliers rejected": (0, 200, 255),  # orange: lost, harmless to the pose
    "outliers rejected": (150, 150, 150),    # grey: right
}
#: BGR colour of the epipolar lines and their legend swatch: magenta, none of the categories' colours.
EPIPOLAR_COLOUR = (255, 0, 255)
#: Opacity of the epipolar lines over the picture: the matches and the image show through them.
EPIPOLAR_OPACITY = 0.6
#: Epipolar lines drawn when asked for without a count (``kornia-fn match --epipolar-lines``): a few, so that the
#: matches stay the picture's subject.
DEFAULT_EPIPOLAR_LINES = 5
#: BGR colour of the legend's band: dark, so that its white text reads whatever the images are.
LEGEND_BACKGROUND = (40, 40, 40)


@dataclass
class MatchPicture:
    """A picture of matches and what its legend says.

    Attributes:
        image: :math:`(L + H, W, 3)` uint8 BGR: the legend's band, then the images.
        counts: legend entry -> number of matches in it (all of them, drawn or not).
        drawn: legend entry -> indices of the matches drawn for it.
        epipolar: indices of the matches whose epipolar lines are drawn.
        legend_height: :math:`L`, the rows of the legend's band above the images (image pixel ``(u, v)`` is at
            ``image[legend_height + v, u]``).
    """

    image: np.ndarray
    counts: dict[str, int]
    drawn: dict[str, np.ndarray] = field(default_factory=dict)
    epipolar: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    legend_height: int = 0


@dataclass
class ComparisonPicture:
    """:func:`draw_comparison`'s picture and its two panels (``network`` above, ``robust`` below)."""

    image: np.ndarray
    network: MatchPicture
    robust: MatchPicture


def _numpy(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array, got {type(x).__name__}") from None


def _points(x: Any, name: str) -> np.ndarray:
    array = _numpy(x, name).astype(np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise InputError(f"{name} must have shape (N, 2) (pixel keypoints), got {tuple(array.shape)}")
    if not np.isfinite(array).all():
        raise InputError(f"{name} contains NaN or inf")
    return array


def _mask(x: Any, name: str, n: int) -> np.ndarray:
    array = _numpy(x, name)
    if array.shape != (n,):
        raise InputError(f"{name} must have shape ({n},) (one flag per match), got {tuple(array.shape)}")
    return array.astype(bool)


def _bgr(image: Any, name: str) -> np.ndarray:
    import cv2

    array = _numpy(image, name)
    if array.dtype != np.uint8 or not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] in (1, 3))):
        raise InputError(f"{name} must be a uint8 image (H, W) or (H, W, 3), got {array.dtype} {tuple(array.shape)}")
    return cv2.cvtColor(array, cv2.COLOR_GRAY2BGR) if array.ndim == 2 or array.shape[2] == 1 else array


def ground_truth_inliers(
    kp0: torch.Tensor, kp1: torch.Tensor, K0: torch.Tensor, K1: torch.Tensor, R: torch.Tensor, t: torch.Tensor,
    label_threshold: float = LABEL_THRESHOLD,
) -> torch.Tensor:
    r"""Which matches are true inliers under the true motion :math:`X_1 = R X_0 + t`: the project's label rule.

    The keypoints are normalized by ``K0``, ``K1`` (:func:`kornia_fn.geometry.normalize_keypoints`), their squared
    symmetric epipolar distance under :math:`E = [t]_\times R` (:func:`kornia_fn.geometry.symmetric_epipolar_distance`)
    is compared with ``label_threshold`` (:func:`kornia_fn.geometry.inlier_labels`): the labels of the training data.

    Args:
        kp0: pixel keypoints in image 0.
        kp1: their matches in image 1.
        K0: intrinsics of image 0 (pixels of the keypoints).
        K1: intrinsics of image 1.
        R: true rotation.
        t: true translation.
        label_threshold: the rule's threshold (normalized coordinates, squared).

    Returns:
        :math:`(N,)` bool.

    Shape:
        - kp0, kp1: :math:`(N, 2)`
        - K0, K1, R: :math:`(3, 3)`
        - t: :math:`(3,)` or :math:`(3, 1)`

    Example:
        >>> K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
        >>> kp0 = torch.tensor([[50.0, 50.0], [60.0, 40.0]])
        >>> kp1 = torch.tensor([[80.0, 50.0], [90.0, 70.0]])   # the second is 30 px off its epipolar line
        >>> ground_truth_inliers(kp0, kp1, K, K, torch.eye(3), torch.tensor([1.0, 0.0, 0.0])).tolist()
        [True, False]
    """
    kp0, kp1 = (torch.as_tensor(k, dtype=torch.float64) for k in (kp0, kp1))
    K0, K1, R, t = (torch.as_tensor(m, dtype=torch.float64) for m in (K0, K1, R, t))
    x0 = normalize_keypoints(kp0[None], K0[None])
    x1 = normalize_keypoints(kp1[None], K1[None])
    distance = symmetric_epipolar_distance(x0, x1, essential_from_pose(R[None], t.reshape(1, 3)))
    return inlier_labels(distance[0], label_threshold)


def check_picture_path(path: PathLike, overwrite: bool = False, inputs: Sequence[PathLike] = ()) -> Path:
    """Fails before the work when ``path`` cannot take a picture: :func:`kornia_fn.atomic.check_output_path` (never
    one of ``inputs``, e.g. the images it draws), and an extension OpenCV does not write (e.g. ``.xyz``).

    Raises:
        OutputPathError: the path is a folder, one of ``inputs``, exists (without ``overwrite``), or has an extension
            OpenCV cannot write.
    """
    import cv2

    path = check_output_path(path, overwrite, inputs=inputs)
    if not cv2.haveImageWriter(str(path)):
        raise OutputPathError(f"{path}: OpenCV cannot write pictures with extension {path.suffix or '(none)'!r}; "
                              "use e.g. .png or .jpg")
    return path


def write_picture(image: np.ndarray, path: PathLike, overwrite: bool = False) -> Path:
    """Writes ``image`` (uint8 BGR) to ``path`` atomically (:func:`kornia_fn.atomic.atomic_output`).

    Raises:
        OutputPathError: see :func:`check_picture_path`, or OpenCV fails to write the file.
    """
    import cv2

    path = check_picture_path(path, overwrite)
    with atomic_output(path, overwrite) as temporary:
        if not cv2.imwrite(str(temporary), image):
            raise OutputPathError(f"cannot write picture {path}")
    return path


def _text_scale(height: int) -> tuple[float, int]:
    """OpenCV font scale and line height (pixels) for a picture ``height`` pixels high."""
    scale = float(np.clip(height / 700.0, 0.35, 1.0))
    return scale, int(round(30 * scale)) + 2


def legend_band(
    width: int, entries: Sequence[tuple[str, Optional[tuple[int, int, int]]]], title: Optional[str] = None,
    notes: Sequence[str] = (), scale_height: int = 480,
) -> np.ndarray:
    """A dark band ``width`` pixels wide: ``title`` and each of ``notes`` on rows of their own (wrapped at spaces),
    then the entries (a colour swatch and its text; no swatch for colour ``None``) side by side, wrapped onto more
    rows as needed.

    Args:
        width: the band's width (the picture's).
        entries: ``(text, BGR colour or None)`` pairs.
        title: the first row.
        notes: more rows of text after the title (e.g. a verification verdict).
        scale_height: the height of the picture the band goes with: its text size follows it.

    Returns:
        :math:`(L, \\text{width}, 3)` uint8 BGR in :data:`LEGEND_BACKGROUND` with white text.

    Example:
        >>> legend_band(300, [("inliers: 5", (0, 200, 0)), ("outliers: 2", (0, 0, 255))], title="a pair").shape
        (50, 300, 3)
    """
    import cv2

    scale, line = _text_scale(scale_height)
    font, swatch, pad = cv2.FONT_HERSHEY_SIMPLEX, int(3 * line / 2), 4
    rows: list[list[tuple[str, Optional[tuple[int, int, int]]]]] = []
    for text in (title, *notes):  # a row each, wrapped at spaces where wider than the band
        line_text = ""
        for word in (text or "").split(" "):
            longer = f"{line_text} {word}" if line_text else word
            if line_text and cv2.getTextSize(longer, font, scale, 1)[0][0] > width - 2 * pad:
                rows.append([(line_text, None)])
                longer = word
            line_text = longer
        if line_text:
            rows.append([(line_text, None)])
    x = width
    for text, colour in entries:
        size = cv2.getTextSize(text, font, scale, 1)[0][0] + (0 if colour is None else swatch) + 4 * pad
        if x + size > width and (x > pad or not rows):  # a new row, unless this one is empty
            rows.append([])
            x = pad
        rows[-1].append((text, colour))
        x += size
    band = np.empty((line * len(rows) + pad, width, 3), dtype=np.uint8)
    band[:] = LEGEND_BACKGROUND
    for row, items in enumerate(rows):
        y, x = pad + line * row + int(0.75 * line), pad
        for text, colour in items:
            if colour is not None:
                cv2.line(band, (x, y - line // 3), (x + swatch - pad, y - line // 3), colour, max(2, line // 8))
                x += swatch
            cv2.putText(band, text, (x, y), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
            x += cv2.getTextSize(text, font, scale, 1)[0][0] + 4 * pad
    return band


def _epipolar_segment(line: np.ndarray, width: int, height: int) -> Optional[tuple[tuple[int, int], tuple[int, int]]]:
    """The part of the line ``a x + b y + c = 0`` inside a ``width`` x ``height`` image, or ``None``."""
    import cv2

    a, b, c = line
    far = 4.0 * (width + height)
    if abs(b) >= abs(a):
        p, q = (-far, -(c - a * far) / b), (far, -(c + a * far) / b)
    else:
        p, q = (-(c - b * far) / a, -far), (-(c + b * far) / a, far)
    inside, p, q = cv2.clipLine((0, 0, width, height), tuple(int(round(v)) for v in p), tuple(int(round(v)) for v in q))
    return (p, q) if inside else None


def draw_matches(
    image0: np.ndarray, image1: np.ndarray, kp0: Any, kp1: Any, inliers: Any, path: Optional[PathLike] = None,
    max_outliers: int = MAX_OUTLIERS_DRAWN, seed: int = 0, max_inliers: int = MAX_INLIERS_DRAWN,
    overwrite: bool = False, *, labels: Optional[Any] = None, title: Optional[str] = None, F: Optional[Any] = None,
    epipolar_lines: int = 0, notes: Sequence[str] = (),
) -> MatchPicture:
    r"""Both images side by side, a line per match coloured by category, and above them a legend with the counts.

    Without ``labels``: ``inliers`` green, the other matches (``outliers``) red. With ground-truth ``labels``
    (:func:`ground_truth_inliers`): ``true inliers kept`` green, ``outliers kept`` red, ``true inliers rejected``
    orange, ``outliers rejected`` grey (see :data:`COLOURS`). Each category is subsampled at random to at most
    ``max_inliers`` (kept) or ``max_outliers`` (rejected) lines; the legend counts every match and says how many
    are drawn where fewer are. With ``F`` and ``epipolar_lines > 0``, the epipolar lines of that many kept matches
    (``F x0`` in image 1, ``F^T x1`` in image 0), in :data:`EPIPOLAR_COLOUR` like their legend swatch, at
    :data:`EPIPOLAR_OPACITY`. The legend (:func:`legend_band`) is a band above the images: ``title``, ``notes``, the
    counts; the images start ``legend_height`` rows down.

    Args:
        image0: uint8 BGR or grayscale image 0.
        image1: image 1.
        kp0: pixel keypoints in image 0 (numpy or torch).
        kp1: their matches in image 1.
        inliers: one bool per match: kept (inlier) or rejected.
        path: when given, the picture is written there (:func:`write_picture`).
        max_outliers: rejected lines drawn at most per category.
        seed: seed of the subsamples.
        max_inliers: kept lines drawn at most per category.
        overwrite: replace an existing file at ``path``.
        labels: one bool per match, true inlier or not; colours the matches by the ground truth.
        title: the legend's first line.
        F: the fundamental matrix in pixels, :math:`x_1^\top F x_0 = 0`, for the epipolar lines.
        epipolar_lines: how many kept matches get their epipolar lines (needs ``F``).
        notes: more lines of text in the legend, after the title (e.g. the verification's verdict).

    Returns:
        The :class:`MatchPicture`: the image, the legend's counts, the indices drawn.

    Raises:
        InputError: the keypoints, masks or images have the wrong shape or type, or ``epipolar_lines`` without ``F``.
        OutputPathError: ``path`` cannot take the picture (checked before drawing) or OpenCV fails to write it.

    Shape:
        - kp0, kp1: :math:`(N, 2)`
        - inliers, labels: :math:`(N,)`
        - F: :math:`(3, 3)`
        - Output image: :math:`(L + \max(H_0, H_1), W_0 + W_1, 3)`, :math:`L` = ``legend_height``

    Example:
        >>> import numpy as np
        >>> image = np.zeros((60, 80), dtype=np.uint8)
        >>> kp = np.array([[10.0, 10.0], [20.0, 30.0], [40.0, 50.0]])
        >>> picture = draw_matches(image, image, kp, kp, np.array([True, True, False]))
        >>> picture.image.shape[0] - picture.legend_height, picture.image.shape[1:], picture.counts
        (60, (160, 3), {'outliers': 1, 'inliers': 2})
    """
    import cv2

    if path is not None:
        check_picture_path(path, overwrite)
    a, b = _bgr(image0, "image0"), _bgr(image1, "image1")
    p0, p1 = _points(kp0, "kp0"), _points(kp1, "kp1")
    if len(p0) != len(p1):
        raise InputError(f"kp0 and kp1 must have one row per match, got {len(p0)} and {len(p1)}")
    kept = _mask(inliers, "inliers", len(p0))
    if epipolar_lines < 0:
        raise InputError(f"epipolar_lines must be at least 0, got {epipolar_lines}")
    if epipolar_lines and F is None:
        raise InputError("epipolar_lines needs F, the fundamental matrix in pixels")
    if labels is None:
        categories = {"outliers": ~kept, "inliers": kept}
    else:
        truth = _mask(labels, "labels", len(p0))
        categories = {"outliers rejected": ~kept & ~truth, "true inliers rejected": ~kept & truth,
                      "outliers kept": kept & ~truth, "true inliers kept": kept & truth}

    height = max(a.shape[0], b.shape[0])
    canvas = np.zeros((height, a.shape[1] + b.shape[1], 3), dtype=np.uint8)
    canvas[: a.shape[0], : a.shape[1]] = a
    canvas[: b.shape[0], a.shape[1]:] = b
    offset = np.array([a.shape[1], 0.0])
    rng = np.random.default_rng(seed)
    radius = max(2, round(height / 240))
    counts, drawn, entries = {}, {}, []
    for name, members in categories.items():
        indices = np.flatnonzero(members)
        limit = max_inliers if name in ("inliers", "outliers kept", "true inliers kept") else max_outliers
        chosen = np.sort(rng.choice(indices, limit, replace=False)) if indices.size > limit else indices
        counts[name], drawn[name] = int(indices.size), chosen
        colour = COLOURS[name]
        for i in chosen:
            p = tuple(int(round(v)) for v in p0[i])
            q = tuple(int(round(v)) for v in p1[i] + offset)
            cv2.line(canvas, p, q, colour, 1, cv2.LINE_AA)
            cv2.circle(canvas, p, radius, colour, -1, cv2.LINE_AA)
            cv2.circle(canvas, q, radius, colour, -1, cv2.LINE_AA)
        shown = f" ({chosen.size} drawn)" if chosen.size < indices.size else ""
        entries.append((f"{name}: {indices.size}{shown}", colour))

    epipolar = np.zeros(0, dtype=np.int64)
    if epipolar_lines:
        F_np = _numpy(F, "F").astype(np.float64)
        if F_np.shape != (3, 3):
            raise InputError(f"F must have shape (3, 3), got {tuple(F_np.shape)}")
        candidates = np.flatnonzero(kept)
        if np.isfinite(F_np).all() and candidates.size:
            epipolar = np.sort(rng.choice(candidates, min(epipolar_lines, candidates.size), replace=False))
        colour, layer = EPIPOLAR_COLOUR, canvas.copy()
        for i in epipolar:
            x0, x1 = np.append(p0[i], 1.0), np.append(p1[i], 1.0)
            for line, (w, h), shift, point in ((F_np @ x0, b.shape[1::-1], a.shape[1], p1[i]),
                                                (F_np.T @ x1, a.shape[1::-1], 0, p0[i])):
                segment = _epipolar_segment(line, w, h)
                if segment is not None:
                    (u0, v0), (u1, v1) = segment
                    cv2.line(layer, (u0 + shift, v0), (u1 + shift, v1), colour, 1, cv2.LINE_AA)
                cv2.circle(layer, (int(round(point[0])) + shift, int(round(point[1]))), radius + 2, colour, 1,
                           cv2.LINE_AA)
        canvas = cv2.addWeighted(layer, EPIPOLAR_OPACITY, canvas, 1.0 - EPIPOLAR_OPACITY, 0.0)
        if len(epipolar):
            entries.append((f"epipolar lines of {len(epipolar)} kept matches", EPIPOLAR_COLOUR))
    band = legend_band(canvas.shape[1], entries, title, notes, scale_height=height)
    image = np.concatenate([band, canvas], axis=0)
    picture = MatchPicture(image, counts, drawn, epipolar, legend_height=band.shape[0])
    if path is not None:
        write_picture(image, path, overwrite)
    return picture


def draw_comparison(
    image0: np.ndarray, image1: np.ndarray, kp0: Any, kp1: Any, network_inliers: Any, inliers: Any,
    path: Optional[PathLike] = None, overwrite: bool = False, *, labels: Optional[Any] = None,
    network_title: str = "network inliers (FNFilter network_inliers)",
    robust_title: str = "robust inliers (FNFilter inliers)", **options: Any,
) -> ComparisonPicture:
    r"""The network's inliers above the robust fit's: two :func:`draw_matches` panels of the same matches.

    Args:
        image0: uint8 BGR or grayscale image 0.
        image1: image 1.
        kp0: pixel keypoints in image 0.
        kp1: their matches in image 1.
        network_inliers: FNFilter's ``network_inliers`` (``logits > logit_threshold``).
        inliers: FNFilter's ``inliers`` (the robust fit's).
        path: when given, the picture is written there (:func:`write_picture`).
        overwrite: replace an existing file at ``path``.
        labels: ground-truth inliers, to colour both panels by the truth (:func:`ground_truth_inliers`).
        network_title: the upper panel's legend title.
        robust_title: the lower panel's legend title.
        **options: more arguments of :func:`draw_matches` (``max_outliers``, ``seed``, ``F``, ...), for both panels.

    Returns:
        The :class:`ComparisonPicture`: the image and both panels (with their counts).

    Shape:
        - Output image: :math:`(H_n + \text{PANEL_GAP} + H_r, W_0 + W_1, 3)`, the two panels' heights (legend band
          and images each)

    Example:
        >>> import numpy as np
        >>> image = np.zeros((60, 80), dtype=np.uint8)
        >>> kp = np.array([[10.0, 10.0], [20.0, 30.0], [40.0, 50.0]])
        >>> both = draw_comparison(image, image, kp, kp, np.array([True, True, True]), np.array([True, False, True]))
        >>> both.image.shape[0] == both.network.image.shape[0] + PANEL_GAP + both.robust.image.shape[0]
        True
        >>> both.network.counts["inliers"], both.robust.counts["inliers"]
        (3, 2)
    """
    if path is not None:
        check_picture_path(path, overwrite)
    network = draw_matches(image0, image1, kp0, kp1, network_inliers, labels=labels, title=network_title, **options)
    robust = draw_matches(image0, image1, kp0, kp1, inliers, labels=labels, title=robust_title, **options)
    gap = np.full((PANEL_GAP, network.image.shape[1], 3), 255, dtype=np.uint8)
    image = np.concatenate([network.image, gap, robust.image], axis=0)
    if path is not None:
        write_picture(image, path, overwrite)
    return ComparisonPicture(image, network, robust)
