"""LightGlue's output (randomly initialized, no download) through FNFilter, as the README promises for every matcher."""

import pytest
import torch

from kornia_fn import FNFilter, InputError


@pytest.fixture(scope="module")
def lightglue_matches():
    import kornia.feature as KF

    torch.manual_seed(0)
    glue = KF.LightGlue(features=None, input_dim=64, descriptor_dim=64, n_layers=1, num_heads=2,
                        filter_threshold=0.0, depth_confidence=-1, width_confidence=-1).eval()
    kp0, kp1 = torch.rand(1, 300, 2) * 400, torch.rand(1, 300, 2) * 400
    size = torch.tensor([[640, 480]])
    with torch.inference_mode():
        out = glue({"image0": {"keypoints": kp0, "descriptors": torch.randn(1, 300, 64), "image_size": size},
                    "image1": {"keypoints": kp1, "descriptors": torch.randn(1, 300, 64), "image_size": size}})
    pairs = out["matches"][0]
    return {"keypoints0": kp0[0, pairs[:, 0]], "keypoints1": kp1[0, pairs[:, 1]], "scores": out["scores"][0]}


def test_lightglue_matches_run_through_the_any_weights(lightglue_matches):
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    with torch.inference_mode():
        out = FNFilter(pretrained="any")({**lightglue_matches, "K0": K, "K1": K})
    n = lightglue_matches["keypoints0"].shape[0]
    assert n >= 8 and out["weights"].shape == (n,) and out["inliers"].shape == (n,)  # flat input, flat output
    assert out["E"].shape == (3, 3) and out["valid"].dtype == torch.bool


def test_lightglue_scores_are_not_taken_as_lowe_ratios(lightglue_matches):
    K = torch.eye(3) * 500
    K[2, 2] = 1
    with pytest.raises(InputError, match="pretrained='any'"):
        FNFilter(pretrained="sift")({**lightglue_matches, "K0": K, "K1": K})
