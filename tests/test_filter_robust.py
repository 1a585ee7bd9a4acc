"""FNFilter's robust step: the guided RANSAC on the network's weights, and the plain eight-point beside it."""

import pytest
import torch
from kornia.geometry.epipolar import sampson_epipolar_distance

from kornia_fn import FNFilter, InputError
from kornia_fn.data.synthetic import make_two_view
from kornia_fn.metrics import pose_error
from kornia_fn.ransac import GuidedRansacConfig

TINY = dict(channels=8, clusters=4, depth=2, level2_blocks=1)


def _noisy_pairs(batch: int = 4, n: int = 1000, outliers: float = 0.6, seed: int = 3) -> dict[str, torch.Tensor]:
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, seed=seed, outliers=outliers)
    noise = 0.5 * torch.randn(g["kp1"].shape, generator=torch.Generator().manual_seed(seed))
    return {**g, "kp1": g["kp1"] + noise}


def test_the_robust_step_by_name() -> None:
    assert isinstance(FNFilter(pretrained="any").robust, GuidedRansacConfig)
    assert FNFilter(pretrained="any", robust=None).robust is None
    assert FNFilter(**TINY).robust is None  # an untrained network: the differentiable eight-point
    assert isinstance(FNFilter(robust="guided", **TINY).robust, GuidedRansacConfig)
    custom = GuidedRansacConfig(threshold_px=2.0, num_hypotheses=16)
    assert FNFilter(robust=custom, **TINY).robust is custom
    with pytest.raises(InputError, match=r"unknown robust='opencv'.*'auto', 'guided', None"):
        FNFilter(robust="opencv", **TINY)


def test_guided_pose_of_the_shipped_weights_on_known_geometry() -> None:
    g = _noisy_pairs()
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    with torch.inference_mode():
        guided = FNFilter(pretrained="any")(data)
        plain = FNFilter(pretrained="any", robust=None)(data)
    err = pose_error(guided["R"].double(), guided["t"].double(), g["R"].double(), g["t"].double())
    err_plain = pose_error(plain["R"].double(), plain["t"].double(), g["R"].double(), g["t"].double())
    assert guided["valid"].all() and err.max() < 1.0, err
    assert err.median() < err_plain.median()
    # The network's opinion is the same with or without the robust step; the robust inliers are the matches
    # within 1 px (Sampson, over the focal length 600) of the fitted E.
    assert torch.equal(guided["network_inliers"], plain["network_inliers"])
    assert torch.equal(plain["inliers"], plain["network_inliers"])
    x1 = (g["kp1"].double() - torch.tensor([320.0, 240.0], dtype=torch.float64)) / 600
    d = sampson_epipolar_distance(g["x0"].double(), x1, guided["E"].double(), squared=False)
    within = d <= 1.0 / 600 * (1 + 1e-3)
    assert bool((guided["inliers"] <= within).all())
    precision = (guided["inliers"] & g["inlier"]).sum(1) / guided["inliers"].sum(1)
    assert precision.min() > 0.95


def test_guided_step_with_batch_indexes_and_a_pair_too_small() -> None:
    g = _noisy_pairs(batch=2, n=300, outliers=0.3)
    keep = torch.ones(2, 300, dtype=torch.bool)
    keep[1, 6:] = False  # pair 1 keeps 6 matches: too few for any fit
    data = {"keypoints0": g["kp0"][keep], "keypoints1": g["kp1"][keep], "K0": g["K"], "K1": g["K"],
            "batch_indexes": keep.nonzero()[:, 0]}
    with torch.inference_mode():
        out = FNFilter(pretrained="any")(data)
    assert out["inliers"].shape == out["network_inliers"].shape == (306,)
    assert out["valid"].tolist() == [True, False]
    assert bool(out["R"][1].isnan().all()) and not bool(out["inliers"][300:].any())
    assert out["inliers"][:300].sum() > 150


def test_guided_step_leaves_the_network_differentiable() -> None:
    g = _noisy_pairs(batch=1, n=200, outliers=0.2)
    kp0 = g["kp0"].clone().requires_grad_()
    fn = FNFilter(robust=GuidedRansacConfig(num_hypotheses=16), **TINY)
    out = fn({"keypoints0": kp0, "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]})
    out["weights"].sum().backward()
    assert kp0.grad is not None and torch.isfinite(kp0.grad).all() and kp0.grad.abs().sum() > 0
