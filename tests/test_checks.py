"""kornia_fn.checks: rotations, translations, the intrinsics' skew (the rest of the intrinsics and the keypoints are
tested through FNFilter)."""

from __future__ import annotations

import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from kornia_fn.checks import MAX_SKEW_PX, check_intrinsics, check_rotation, check_translation
from kornia_fn.errors import InputError, InputTypeError
from kornia_fn.geometry import normalize_keypoints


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


def _skewed(skew: float, below: float = 0.0) -> torch.Tensor:
    return torch.tensor([[500.0, skew, 320.0], [below, 480.0, 240.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_a_skew_is_refused_with_the_way_around_it() -> None:
    check_intrinsics(_skewed(0.0), "K0")
    check_intrinsics(_skewed(MAX_SKEW_PX / 2)[None].expand(2, 3, 3), "K0")  # rounding noise is zero
    check_intrinsics(torch.zeros(0, 3, 3), "K0")  # a batch of no pairs has no skew (amax of nothing raised)
    with pytest.raises(InputError, match=r"K1 has a skew K\[0, 1\] of 3 px; .*fx, fy, cx, cy only.*K' K\^-1"):
        check_intrinsics(torch.stack([_skewed(0.0), _skewed(3.0)]), "K1")
    with pytest.raises(InputError, match=r"K0 has K\[1, 0\] = 2; pinhole intrinsics are upper triangular"):
        check_intrinsics(_skewed(0.0, below=2.0), "K0")
    # The way the message gives: keypoints through K' K^-1 normalized by K' are K^-1 of the pixels, exactly.
    K, pixels = _skewed(3.0), torch.tensor([[[100.0, 50.0], [600.0, 400.0]]], dtype=torch.float64)
    unskewed = K.clone()
    unskewed[0, 1] = 0
    homogeneous = torch.cat([pixels[0], torch.ones(2, 1, dtype=K.dtype)], 1).T
    truth = (torch.linalg.inv(K) @ homogeneous)[:2].T
    mapped = (unskewed @ torch.linalg.inv(K) @ homogeneous)[:2].T
    torch.testing.assert_close(normalize_keypoints(mapped[None], unskewed[None])[0], truth)
    assert not torch.allclose(normalize_keypoints(pixels, K[None])[0], truth)  # what ignoring the skew gave


def test_fnfilter_refuses_skewed_intrinsics() -> None:
    from kornia_fn import FNFilter

    fn = FNFilter(channels=8, clusters=4, depth=2, level2_blocks=0).eval()
    data = {"keypoints0": torch.rand(20, 2) * 400, "keypoints1": torch.rand(20, 2) * 400,
            "K0": _skewed(0.0).float(), "K1": _skewed(3.0).float()}
    with pytest.raises(InputError, match=r"K1 has a skew K\[0, 1\] of 3 px"):
        fn(data)
