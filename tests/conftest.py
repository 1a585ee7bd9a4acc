"""Shared fixtures: exact two-view geometry made on the fly, tiny networks."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

TINY = dict(channels=16, clusters=4, depth=2, level2_blocks=1)


def make_two_view(
    batch: int = 2, n: int = 64, dtype: torch.dtype = torch.float64, seed: int = 0, outliers: float = 0.0
) -> dict[str, torch.Tensor]:
    """Points in front of two cameras with motion X1 = R X0 + t; normalized and pixel coordinates."""
    g = torch.Generator().manual_seed(seed)
    R = axis_angle_to_rotation_matrix(torch.randn(batch, 3, generator=g, dtype=torch.float64) * 0.15)
    t = torch.nn.functional.normalize(torch.randn(batch, 3, 1, generator=g, dtype=torch.float64), dim=1)
    depth = 4 + 4 * torch.rand(batch, n, 1, generator=g, dtype=torch.float64)
    X0 = torch.cat([(torch.rand(batch, n, 2, generator=g, dtype=torch.float64) * 1.2 - 0.6) * depth, depth], -1)
    X1 = (R @ X0.mT + t).mT
    x0, x1 = X0[..., :2] / X0[..., 2:], X1[..., :2] / X1[..., 2:]
    is_outlier = torch.rand(batch, n, generator=g) < outliers
    x1 = torch.where(is_outlier[..., None], torch.rand(batch, n, 2, generator=g, dtype=torch.float64) - 0.5, x1)
    K = torch.tensor([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], dtype=torch.float64).expand(batch, 3, 3)
    kp0 = x0 * 600 + torch.tensor([320.0, 240.0], dtype=torch.float64)
    kp1 = x1 * 600 + torch.tensor([320.0, 240.0], dtype=torch.float64)
    cast = {k: v.to(dtype) for k, v in dict(R=R, t=t, x0=x0, x1=x1, K=K.contiguous(), kp0=kp0, kp1=kp1).items()}
    cast["inlier"] = ~is_outlier
    return cast


def rotation_angle_deg(R: torch.Tensor) -> torch.Tensor:
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.rad2deg(torch.acos(cos))


@pytest.fixture
def two_view():
    return make_two_view



#: The Middlebury temple sparse ring beside the checkout (Seitz, Curless, Diebel, Scharstein, Szeliski, CVPR 2006).
TEMPLE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "middlebury-temple-sparse-ring"
needs_temple = pytest.mark.skipif(not (TEMPLE / "templeSR_par.txt").is_file(),
                                  reason="Middlebury temple data not found in ../shared/data")


@pytest.fixture
def one_torch_thread():
    """Kornia's SIFT slows down tens of times when its threads compete with other processes on a small machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
