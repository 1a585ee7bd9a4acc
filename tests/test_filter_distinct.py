"""FNFilter's search of the distinctive matches (``GuidedRansacConfig.poselib_distinct_iterations``): where the
network's inliers agree with a wrong geometry (a repeated pattern's matches), the model of the matches that pass
Lowe's ratio test and the mutual check replaces it where it scores higher on them."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import kornia_fn.filter
from kornia_fn import FNFilter
from kornia_fn.data.synthetic import make_two_view
from kornia_fn.geometry import essential_from_pose
from kornia_fn.metrics import rotation_error
from kornia_fn.ransac import GuidedRansacConfig, RobustPose


def _pair() -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """One geometry, 30 % outliers; the first 120 matches distinctive (ratio 0.5, mutual), the others not."""
    g = make_two_view(batch=1, n=400, dtype=torch.float32, seed=11, outliers=0.3)
    distinct = torch.arange(400)[None] < 120
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"],
            "ratio": torch.where(distinct, 0.5, 0.9), "mutual": distinct.float()}
    return data, g


def _filter(distinct_iterations: int) -> FNFilter:
    fn = FNFilter(pretrained=True)
    fn.robust = dataclasses.replace(fn.robust, poselib_top_matches=None, poselib_rival_iterations=0,
                                    poselib_distinct_iterations=distinct_iterations)
    return fn


def _wrong_first_search(monkeypatch, wrong: RobustPose) -> list[torch.Tensor]:
    """The search of the network's inliers (the first) returns ``wrong``; the masks of every search are kept."""
    masks, original = [], kornia_fn.filter.relative_pose_from_pixels

    def search(kp0, kp1, K0, K1, method, mask, **kwargs):
        masks.append(mask)
        fit = original(kp0, kp1, K0, K1, method, mask, **kwargs)
        return wrong._replace(inliers=fit.inliers) if len(masks) == 1 else fit

    monkeypatch.setattr(kornia_fn.filter, "relative_pose_from_pixels", search)
    return masks


def test_the_distinctive_matches_model_replaces_a_wrong_one(monkeypatch) -> None:
    data, g = _pair()
    other = make_two_view(batch=1, n=8, dtype=torch.float64, seed=99)  # another motion: a wrong geometry
    wrong = RobustPose(essential_from_pose(other["R"], other["t"]), other["R"], other["t"],
                       torch.zeros(1, 400, dtype=torch.bool), torch.tensor([True]), torch.tensor([1]))
    with torch.inference_mode():
        masks = _wrong_first_search(monkeypatch, wrong)
        searched = _filter(1000)(data)
        assert len(masks) == 2 and masks[1].sum() <= 120  # the second search: the distinctive matches only
        masks.clear()
        alone = _filter(0)(data)
    assert len(masks) == 1
    assert float(rotation_error(searched["R"].double(), g["R"])[0]) < 1.0  # degrees: the distinctive model
    assert float(rotation_error(alone["R"].double(), g["R"])[0]) > 5.0  # the wrong one, refined, stays wrong


def test_a_right_model_of_the_network_is_kept() -> None:
    data, _ = _pair()
    with torch.inference_mode():
        with_search, without = _filter(1000)(data), _filter(0)(data)
    torch.testing.assert_close(with_search["R"], without["R"])
    assert torch.equal(with_search["inliers"], without["inliers"])


def test_inputs_without_sift_side_inputs_search_no_distinctive_matches(monkeypatch) -> None:
    data, _ = _pair()
    calls = []
    original = kornia_fn.filter.relative_pose_from_pixels
    monkeypatch.setattr(kornia_fn.filter, "relative_pose_from_pixels",
                        lambda *a, **k: calls.append(1) or original(*a, **k))
    keypoints_only = {key: data[key] for key in ("keypoints0", "keypoints1", "K0", "K1")}
    with torch.inference_mode():
        _filter(1000)(keypoints_only)
    assert len(calls) == 1


def test_the_setting_is_checked() -> None:
    from kornia_fn.errors import InputError

    with pytest.raises(InputError, match="poselib_distinct_iterations"):
        GuidedRansacConfig(poselib_distinct_iterations=-1)
    with pytest.raises(InputError, match="poselib_screen_matches must be at most 2\\*\\*62"):
        GuidedRansacConfig(poselib_screen_matches=2**70)  # overflowed torch's int64 in the screening
    assert GuidedRansacConfig().poselib_distinct_iterations == 0
