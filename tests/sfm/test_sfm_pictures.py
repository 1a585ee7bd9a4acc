"""kornia_fn.sfm.pictures: the cameras from above where they are, the truth after the alignment, the legend above."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from kornia_fn.errors import InputError, OutputPathError
from kornia_fn.io import CameraPose
from kornia_fn.sfm.evaluation import camera_centre
from kornia_fn.sfm.pictures import CAMERA_COLOURS, camera_labels, draw_cameras
from kornia_fn.viz import LEGEND_BACKGROUND


def _look_at(centre: torch.Tensor, up: torch.Tensor) -> CameraPose:
    """A camera at ``centre`` looking at the origin, its image up (-y) along ``up``."""
    z = -centre / centre.norm()
    x = torch.linalg.cross(-up, z)  # x = y cross z with y = -up (image y points down)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])
    return CameraPose(torch.eye(3, dtype=torch.float64), R, -R @ centre)


def _ring(count: int = 8, radius: float = 5.0) -> dict[str, CameraPose]:
    """Upright cameras on a horizontal ring (world z up), looking at the origin."""
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    return {f"view{i:02d}.jpg": _look_at(torch.tensor([radius * math.cos(a), radius * math.sin(a), 0.0],
                                                      dtype=torch.float64), up)
            for i, a in enumerate(2 * math.pi * k / count for k in range(count))}


def _moved(cameras: dict[str, CameraPose], s: float, R: torch.Tensor, t: torch.Tensor) -> dict[str, CameraPose]:
    """The same cameras in another world, X' = s R X + t (what a reconstruction's arbitrary frame is)."""
    out = {}
    for name, camera in cameras.items():
        Rc = camera.R @ R.T
        out[name] = CameraPose(camera.K, Rc, -Rc @ (s * R @ camera_centre(camera) + t))
    return out


def _blue(image: np.ndarray, u: int, v: int) -> bool:
    patch = image[v - 2:v + 3, u - 2:u + 3].reshape(-1, 3).astype(int)
    return bool((np.abs(patch - CAMERA_COLOURS["estimated"]).max(axis=1) <= 30).any())


def test_ring_from_above_keeps_its_shape_and_order(tmp_path: Path) -> None:
    import cv2

    ring = _ring()
    points = np.random.default_rng(0).normal(0, 0.5, (300, 3))
    path = tmp_path / "cameras.png"
    picture = draw_cameras(ring, points, path, title="a ring")
    np.testing.assert_array_equal(cv2.imread(str(path)), picture.image)
    top = picture.legend_height
    assert top > 0 and (picture.image[:top].reshape(-1, 3) == LEGEND_BACKGROUND).all(axis=1).mean() > 0.7
    drawing = picture.image[top:]
    assert (drawing == 255).all(axis=2).mean() > 0.8  # white, mostly
    assert (np.abs(drawing.astype(int) - CAMERA_COLOURS["points"]).max(axis=2) == 0).sum() > 100  # the points
    uv = np.array([picture.estimated[name] for name in sorted(ring)], dtype=float)
    assert (uv[:, 1] >= top).all()  # every camera below the legend
    for u, v in uv.astype(int):
        assert _blue(picture.image, u, v)
    # From above a ring is a circle: equal distances to its centre, and (seen from above, not mirrored) the cameras
    # go round counter-clockwise as their angle grows, on screen where y points down: clockwise in (u, -v).
    middle = uv.mean(0)
    radii = np.linalg.norm(uv - middle, axis=1)
    assert radii.std() < 0.02 * radii.mean()
    angles = np.unwrap(np.arctan2(-(uv[:, 1] - middle[1]), uv[:, 0] - middle[0]))
    assert (np.diff(angles) > 0).all()


def test_truth_after_the_alignment_and_the_unregistered(tmp_path: Path) -> None:
    truth = _ring(10)
    c, s_ = math.cos(0.7), math.sin(0.7)
    R = torch.tensor([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    estimated = _moved({k: v for k, v in truth.items() if k != "view03.jpg"}, 0.3, R,
                       torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    picture = draw_cameras(estimated, None, truth=truth)
    assert picture.unregistered == ["view03.jpg"] and sorted(picture.true) == sorted(truth)
    for name, pixel in picture.estimated.items():  # aligned: each estimated centre on its true one
        assert np.hypot(*np.subtract(pixel, picture.true[name])) <= 1.5
    u, v = picture.true["view03.jpg"]
    patch = picture.image[v - 6:v + 7, u - 6:u + 7].reshape(-1, 3).astype(int)
    assert (np.abs(patch - CAMERA_COLOURS["unregistered"]).max(axis=1) <= 40).sum() > 10  # its red cross
    # An estimate off its true place shows so: the moved camera is drawn away from its ring.
    wrong = dict(estimated)
    wrong["view05.jpg"] = _moved({"x": truth["view00.jpg"]}, 0.3, R, torch.tensor([1.0, 2.0, 3.0],
                                                                                   dtype=torch.float64))["x"]
    off = draw_cameras(wrong, None, truth=truth)
    assert np.hypot(*np.subtract(off.estimated["view05.jpg"], off.true["view05.jpg"])) > 50


def test_labels_and_bad_input(tmp_path: Path) -> None:
    assert camera_labels(["templeSR0001.jpg", "templeSR0016.jpg"]) == {"templeSR0001.jpg": "0001",
                                                                       "templeSR0016.jpg": "0016"}
    assert camera_labels(["a.jpg"]) == {"a.jpg": "a"}
    with pytest.raises(InputError, match="no camera to draw"):
        draw_cameras({})
    with pytest.raises(InputError, match=r"points must have shape \(P, 3\)"):
        draw_cameras(_ring(), np.zeros((4, 2)))
    with pytest.raises(InputError, match="the alignment needs 3"):
        draw_cameras(dict(list(_ring().items())[:2]), truth=_ring())
    old = tmp_path / "old.png"
    old.write_bytes(b"keep me")
    with pytest.raises(OutputPathError, match="exists"):
        draw_cameras(_ring(), path=old)
    assert old.read_bytes() == b"keep me"
