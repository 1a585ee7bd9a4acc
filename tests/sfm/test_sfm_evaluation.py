"""Evaluation of a reconstruction: invariant to the model's similarity frame, unregistered images fail, overlap."""

from __future__ import annotations

import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from conftest import PAR
from kornia_fn.errors import InputError
from kornia_fn.io import CameraPose, read_middlebury_par
from kornia_fn.sfm.evaluation import align_similarity, evaluate_reconstruction, overlapping_pairs


def _moved(cameras, s=2.5, axis=(0.3, -1.0, 0.5), shift=(1.0, -2.0, 0.5)):
    """The same cameras in another frame: X' = s W X + c, so X_cam = R W^T (X' - c) / s + t (scaled by s)."""
    W = axis_angle_to_rotation_matrix(torch.tensor([axis], dtype=torch.float64))[0]
    c = torch.tensor(shift, dtype=torch.float64)
    return {name: CameraPose(cam.K, cam.R @ W.T, s * cam.t - cam.R @ W.T @ c) for name, cam in cameras.items()}


def test_a_model_in_another_similarity_frame_has_no_error_and_missing_images_fail() -> None:
    truth = read_middlebury_par(PAR)
    names = sorted(truth)[:12]
    estimated = _moved({name: truth[name] for name in names})
    result = evaluate_reconstruction(estimated, truth)
    assert result["registered"] == 12 and result["images"] == 16 and result["pairs"] == 120
    assert result["median_rotation_error_deg"] < 1e-6 and result["median_centre_error"] < 1e-9
    assert result["AUC@5"] == pytest.approx(66 / 120)  # the 66 pairs of registered images are exact, 54 fail
    # One camera turned by 10 degrees: its rotation error is 10, the others' stay 0.
    turn = axis_angle_to_rotation_matrix(torch.tensor([[0.0, 0.0, 10 * torch.pi / 180]], dtype=torch.float64))[0]
    wrong = dict(estimated)
    wrong[names[0]] = wrong[names[0]]._replace(R=turn @ wrong[names[0]].R)
    result = evaluate_reconstruction(wrong, truth)
    assert result["rotation_errors_deg"][names[0]] == pytest.approx(10.0, abs=1.5)  # the mean moves by ~10 / 12
    assert result["median_rotation_error_deg"] < 1.0


def test_the_similarity_is_recovered_and_collinear_points_are_refused() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(10, 3, generator=g, dtype=torch.float64)
    W = axis_angle_to_rotation_matrix(torch.tensor([[1.0, 0.2, -0.4]], dtype=torch.float64))[0]
    s, R, t = align_similarity(x, 0.7 * x @ W.T + torch.tensor([3.0, 0.0, -1.0], dtype=torch.float64))
    assert s == pytest.approx(0.7) and torch.allclose(R, W) and torch.allclose(t, torch.tensor([3.0, 0.0, -1.0],
                                                                                                dtype=torch.float64))
    line = torch.linspace(0, 1, 5, dtype=torch.float64)[:, None] * torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    with pytest.raises(InputError, match="line"):
        align_similarity(line, line)
    with pytest.raises(InputError, match="at least 3"):
        align_similarity(x[:2], x[:2])


def test_overlap_on_the_temple_ring() -> None:
    truth = read_middlebury_par(PAR)
    pairs = overlapping_pairs(truth, {name: (480, 640) for name in truth})
    assert len(pairs) == 34
    name = lambda i: f"templeSR{i:04d}.jpg"
    assert {(name(1), name(2)), (name(3), name(4)), (name(3), name(5)), (name(1), name(11))} <= pairs  # 23, 23, 46, 0 deg
    assert not {(name(1), name(5)), (name(2), name(6)), (name(1), name(3))} & pairs  # 123, 138, 77 deg
    # a camera that looks away from the scene overlaps with nothing
    away = dict(truth)
    away[name(2)] = away[name(2)]._replace(R=-away[name(2)].R * torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)[:, None])
    assert not any(name(2) in pair for pair in overlapping_pairs(away, {n: (480, 640) for n in away}))
