"""kornia_fn.checks: rotations and translations (the intrinsics and keypoints are tested through FNFilter)."""

from __future__ import annotations

import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from kornia_fn.checks import check_rotation, check_translation
from kornia_fn.errors import InputError, InputTypeError


def test_rotations_pass_in_every_layout_and_dtype() -> None:
    R = axis_angle_to_rotation_matrix(torch.randn(4, 3, generator=torch.Generator().manual_seed(0)))
    check_rotation(R, "R")
    check_rotation(R[0].float(), "R")
    check_rotation(R[0].half().float(), "R")  # float16 rounding stays within the tolerance


@pytest.mark.parametrize("matrix, message", [
    (torch.zeros(3, 3), "det R is 0"),
    (2 * torch.eye(3), "differs from the identity by 3"),
    (torch.diag(torch.tensor([1.0, 1.0, -1.0])), "det R is -1"),  # a reflection
    (torch.stack([torch.eye(3), torch.zeros(3, 3)]), r"det R is \[1.0, 0.0\]"),
])
def test_matrices_that_are_not_rotations(matrix: torch.Tensor, message: str) -> None:
    with pytest.raises(InputError, match=f"'Rs' of pair 3 is not a rotation: .*{message}"):
        check_rotation(matrix, "'Rs' of pair 3")


def test_rotation_shape_dtype_and_finiteness() -> None:
    with pytest.raises(InputError, match=r"must have shape \(3, 3\) or \(B, 3, 3\), got \(3, 4\)"):
        check_rotation(torch.zeros(3, 4), "R")
    with pytest.raises(InputTypeError, match="floating-point"):
        check_rotation(torch.eye(3, dtype=torch.int64), "R")
    nan = torch.eye(3)
    nan[0, 0] = float("nan")
    with pytest.raises(InputError, match="R contains 1 NaN or inf"):
        check_rotation(nan, "R")


def test_translations() -> None:
    for t in (torch.tensor([0.0, 0.0, 1e-20]), torch.ones(3, 1), torch.ones(2, 3), torch.ones(2, 3, 1)):
        check_translation(t, "t")
    with pytest.raises(InputError, match="t is zero: a translation without length has no direction"):
        check_translation(torch.zeros(3, 1), "t")
    with pytest.raises(InputError, match="t is zero"):
        check_translation(torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]), "t")
    with pytest.raises(InputError, match=r"must have shape \(3,\)"):
        check_translation(torch.ones(4), "t")
    with pytest.raises(InputError, match="contains 1 NaN"):
        check_translation(torch.tensor([0.0, float("inf"), 1.0]), "t")
