"""run_mapper on a collection walked towards its subject: COLMAP's initial pair needs the second try."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

pycolmap = pytest.importorskip("pycolmap")

from kornia_fn.geometry import essential_from_pose  # noqa: E402
from kornia_fn.sfm.database import ColmapDatabase  # noqa: E402
from kornia_fn.sfm.mapping import FORWARD_MOTION_RETRY, run_mapper  # noqa: E402

SIZE = (480, 640)  # (H, W)
K = torch.tensor([[320.0, 0.0, 320.0], [0.0, 320.0, 240.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _forward_walk(tmp_path: Path, views: int = 5, step: float = 0.8, points: int = 400) -> Path:
    """A database of ``views`` cameras, each ``step`` further along its (shared) viewing direction, every pair
    verified with its true geometry and every point seen in every view (0.3 px noise)."""
    generator = torch.Generator().manual_seed(0)
    X = torch.rand(points, 3, generator=generator, dtype=torch.float64)
    X = X * torch.tensor([12.0, 8.0, 8.0], dtype=torch.float64) + torch.tensor([-6.0, -4.0, 8.0], dtype=torch.float64)
    centres = [torch.tensor([0.0, 0.0, k * step], dtype=torch.float64) for k in range(views)]
    projections = []
    for c in centres:
        x = (X - c) @ K.T
        projections.append(x[:, :2] / x[:, 2:] + 0.3 * torch.randn(points, 2, generator=generator, dtype=torch.float64))
    seen = torch.stack([((uv >= 0) & (uv < torch.tensor([SIZE[1], SIZE[0]]))).all(dim=1) for uv in projections]).all(0)
    keypoints = [uv[seen].float() for uv in projections]
    points = int(seen.sum())
    assert points > 100
    path = tmp_path / "walk.db"
    R = torch.eye(3, dtype=torch.float64)
    with ColmapDatabase(path) as db:
        ids = [db.add_image(f"{k}.jpg", K.float(), SIZE, kp) for k, kp in enumerate(keypoints)]
        for i in range(views):
            for j in range(i + 1, views):
                t = centres[i] - centres[j]  # X_j = X_i + (c_i - c_j)
                E = essential_from_pose(R[None], t[None])[0]
                F = torch.linalg.inv(K).T @ E @ torch.linalg.inv(K)
                idxs = torch.arange(points)[:, None].expand(points, 2)
                result = SimpleNamespace(idxs=idxs, inliers=torch.ones(points, dtype=torch.bool), verified=True,
                                         F=F, E=E, R=R, t=t)
                db.add_pair(ids[i], ids[j], result)
    return path


def test_a_walk_towards_the_subject_is_mapped_by_the_second_try(tmp_path: Path) -> None:
    database = _forward_walk(tmp_path)
    (tmp_path / "images").mkdir()
    assert run_mapper(database, tmp_path / "images", tmp_path / "first", num_threads=1,
                      forward_motion_retry=False) is None  # COLMAP's bounds: no initial pair
    notes = []
    model = run_mapper(database, tmp_path / "images", tmp_path / "second", num_threads=1, note=notes.append)
    assert model is not None and model.num_reg_images() == 5
    assert len(notes) == 1 and "no initial pair" in notes[0] and "forward motion" in notes[0]
    centres = np.stack([model.image(i).projection_center() for i in sorted(model.reg_image_ids())])
    steps = np.diff(centres[np.argsort([model.image(i).name for i in sorted(model.reg_image_ids())])], axis=0)
    directions = steps / np.linalg.norm(steps, axis=1, keepdims=True)
    assert np.abs(directions @ directions[0]).min() > 0.999  # the centres on one line, as walked


def test_the_second_try_only_relaxes_bounds_colmap_has() -> None:
    options = pycolmap.IncrementalPipelineOptions().mapper
    for name, value in FORWARD_MOTION_RETRY.items():
        assert getattr(options, name) != value  # a relaxation of COLMAP's default, not a no-op
        setattr(options, name, value)
        assert getattr(options, name) == pytest.approx(value)
