"""FNFilter's robust step: PoseLib on the network's inliers (the CPU default), the guided RANSAC on the network's
weights, and the plain eight-point beside them."""

import dataclasses
import sys

import numpy as np
import pytest
import torch
from kornia.geometry.epipolar import sampson_epipolar_distance

from kornia_fn import FNFilter, InputError
from kornia_fn.data.synthetic import make_two_view
from kornia_fn.filter import RANKED_SEARCH, _higher_scoring, _robust_step
from kornia_fn.metrics import pose_error
from kornia_fn.geometry import essential_from_pose, normalize_keypoints
from kornia_fn.ransac import (
    GuidedRansacConfig,
    RobustPose,
    near_model_support,
    refine_pose_from_pixels,
    relative_pose_from_pixels,
)

TINY = dict(channels=8, clusters=4, depth=2, level2_blocks=1)


def _noisy_pairs(batch: int = 4, n: int = 1000, outliers: float = 0.6, seed: int = 3) -> dict[str, torch.Tensor]:
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, seed=seed, outliers=outliers)
    noise = 0.5 * torch.randn(g["kp1"].shape, generator=torch.Generator().manual_seed(seed))
    return {**g, "kp1": g["kp1"] + noise}


def _data(g: dict) -> dict:
    return {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}


def test_the_robust_step_by_name() -> None:
    fn = FNFilter(pretrained="any")
    assert isinstance(fn.robust, GuidedRansacConfig) and fn.robust_rule == "auto"
    assert fn.last_robust is None  # nothing ran yet
    plain = FNFilter(pretrained="any", robust=None)
    assert plain.robust is None and plain.robust_rule is None
    assert FNFilter(**TINY).robust is None  # an untrained network: the differentiable eight-point
    assert FNFilter(robust="guided", **TINY).robust_rule == "guided"
    assert FNFilter(robust="poselib", **TINY).robust_rule == "poselib"
    custom = GuidedRansacConfig(threshold_px=2.0, num_hypotheses=16)
    assert FNFilter(robust=custom, **TINY).robust is custom and FNFilter(robust=custom, **TINY).robust_rule == "guided"
    with pytest.raises(InputError, match=r"unknown robust='opencv'.*'auto', 'guided', 'poselib', None"):
        FNFilter(robust="opencv", **TINY)


def test_auto_is_poselib_on_cpu_and_guided_on_cuda() -> None:
    assert _robust_step("auto", torch.device("cpu")) == "poselib"
    assert _robust_step("auto", torch.device("cuda")) == "guided"
    assert _robust_step("guided", torch.device("cpu")) == "guided"
    assert _robust_step(None, torch.device("cpu")) is None


def _top(logits: torch.Tensor, offered: torch.Tensor, k) -> torch.Tensor:
    """The offered matches of the ``k`` highest logits per pair (all for ``k`` None)."""
    if k is None:
        return offered
    best = torch.where(offered, logits, -torch.inf).topk(min(k, offered.shape[1]), dim=1).indices
    return offered & torch.zeros_like(offered).scatter(1, best, True)


def _poselib_then_refined(g: dict, offered: torch.Tensor, config: GuidedRansacConfig, searched=None, max_iters=None):
    """The default CPU step written out: PoseLib (at ``max_iters``) on the ``searched`` matches (the offered ones),
    then the config's rounds of PoseLib's refinement on every match within the noise-scaled radius of the previous
    model."""
    K = g["K"].expand(offered.shape[0], 3, 3)
    lib = relative_pose_from_pixels(g["kp0"], g["kp1"], K, K, "poselib", offered if searched is None else searched,
                                    max_iters=max_iters)
    x0, x1 = (normalize_keypoints(k.double(), K.double()) for k in (g["kp0"], g["kp1"]))
    thr = torch.full((offered.shape[0],), config.threshold_px / 600, dtype=torch.float64)
    R, t, E = lib.R, lib.t, lib.E.double()
    for _ in range(config.poselib_refinement_rounds):
        near = near_model_support(x0, x1, E, offered, torch.ones_like(offered), thr, config.noise_scales,
                                  config.inlier_refinement_factor)
        R, t = refine_pose_from_pixels(g["kp0"], g["kp1"], K, K, R, t, near)
        E = essential_from_pose(R.double(), t.double())
    return lib, R, t, near


def test_default_pose_on_cpu_is_poselib_on_the_network_inliers_then_refined_near_the_model() -> None:
    g = _noisy_pairs(batch=2, n=600, outliers=0.6)
    fn = FNFilter(pretrained="any")
    fn.robust = dataclasses.replace(fn.robust, poselib_rival_iterations=0)  # the rival search: its own tests below
    with torch.inference_mode():
        out = fn(_data(g))
    assert out["robust"] == fn.last_robust == "poselib"
    assert out["valid"].all()
    lib, R, t, near = _poselib_then_refined(g, out["network_inliers"], fn.robust)  # any: every inlier searched
    assert torch.allclose(out["R"], R.float(), atol=1e-6) and torch.allclose(out["t"], t.float(), atol=1e-6)
    assert not torch.allclose(out["R"], lib.R, atol=1e-6)  # the refinement moved PoseLib's model
    assert (near.sum(1) >= (near & out["network_inliers"]).sum(1)).all() and near.sum() > 300
    assert bool((out["inliers"] <= out["network_inliers"]).all()) and out["inliers"].sum() > 300
    err = pose_error(out["R"].double(), out["t"].double(), g["R"].double(), g["t"].double())
    assert err.max() < 1.0, err
    # F is E in pixels: the inliers' pixel epipolar residuals under F are within the threshold
    u0 = torch.cat([g["kp0"], torch.ones(2, 600, 1)], dim=-1).double()
    u1 = torch.cat([g["kp1"], torch.ones(2, 600, 1)], dim=-1).double()
    d = sampson_epipolar_distance(u0, u1, out["F"].double(), squared=False)
    assert bool((d[out["inliers"]] < 1.01).all())
    assert bool((d[out["network_inliers"] & ~out["inliers"]] > 0.99).all())


def test_without_the_final_refinement_the_default_is_poselib_alone() -> None:
    g = _noisy_pairs(batch=2, n=600, outliers=0.6)
    fn = FNFilter(pretrained="any")
    fn.robust = GuidedRansacConfig(inlier_refinement_iterations=0, poselib_rival_iterations=0)
    with torch.inference_mode():
        out = fn(_data(g))
    K = g["K"].expand(2, 3, 3)
    lib = relative_pose_from_pixels(g["kp0"], g["kp1"], K, K, "poselib", out["network_inliers"])
    assert torch.allclose(out["R"], lib.R, atol=1e-6) and torch.equal(out["inliers"], lib.inliers)


def test_the_refinement_near_the_model_fits_noisy_keypoints_better_than_the_1px_inliers() -> None:
    # keypoints noisier than the 1 px threshold: PoseLib's inliers are a biased few, the noise-scaled radius fits more
    g = make_two_view(batch=8, n=500, dtype=torch.float64, seed=5, outliers=0.3)
    g = {**g, "kp1": g["kp1"] + 1.5 * torch.randn(g["kp1"].shape, generator=torch.Generator().manual_seed(5),
                                                    dtype=torch.float64)}
    offered = torch.ones(8, 500, dtype=torch.bool)
    lib, R, t, near = _poselib_then_refined(g, offered, GuidedRansacConfig())
    assert (near.sum(1) > lib.inliers.sum(1)).all()
    before = pose_error(lib.R.double(), lib.t.double(), g["R"], g["t"])
    after = pose_error(R, t, g["R"], g["t"])
    assert after.median() < before.median(), (before, after)


def _spy_on_poselib(monkeypatch) -> list[tuple[dict, dict, np.ndarray]]:
    """Every ``poselib.estimate_relative_pose`` call's options, returned info and first keypoints, in order."""
    import poselib

    calls, original = [], poselib.estimate_relative_pose

    def estimate(kp0, kp1, camera0, camera1, options, *rest):
        pose, info = original(kp0, kp1, camera0, camera1, options, *rest)
        calls.append((dict(options), dict(info), np.array(kp0)))
        return pose, info

    monkeypatch.setattr(poselib, "estimate_relative_pose", estimate)
    return calls


def test_the_poselib_step_stops_at_its_iteration_cap(monkeypatch) -> None:
    # unrelated views: uniform random matches fit no geometry, so PoseLib runs to whatever cap it is given
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]]).expand(2, 3, 3)
    data = {"keypoints0": torch.rand(2, 400, 2, generator=g) * 600, "keypoints1": torch.rand(2, 400, 2, generator=g) * 600,
            "K0": K, "K1": K}
    fn = FNFilter(robust="poselib", logit_threshold=1e9, **TINY).eval()  # every match offered
    fn.robust = GuidedRansacConfig(poselib_rival_iterations=0)  # searched once
    calls = _spy_on_poselib(monkeypatch)
    with torch.inference_mode():
        fn(data)
    assert len(calls) == 2 and all("max_iterations" not in options for options, *_ in calls)
    uncapped = [info["iterations"] for _, info, _ in calls]
    assert min(uncapped) > 10_000, uncapped  # PoseLib's own cap is 100,000
    calls.clear()
    fn.robust = GuidedRansacConfig(poselib_top_matches=100, poselib_rival_iterations=0)  # stops at 10,000
    with torch.inference_mode():
        fn(data)
    assert [options["max_iterations"] for options, *_ in calls] == [10_000, 10_000]
    assert all(info["iterations"] == 10_000 for _, info, _ in calls)
    calls.clear()
    fn.robust = GuidedRansacConfig(poselib_max_iterations=300, poselib_rival_iterations=0)
    with torch.inference_mode():
        fn(data)
    assert [options["max_iterations"] for options, *_ in calls] == [300, 300]
    assert all(info["iterations"] <= 300 for _, info, _ in calls)


def test_a_capped_poselib_step_still_finds_a_clear_geometry() -> None:
    g = _noisy_pairs(batch=2, n=600, outliers=0.5)
    fn = FNFilter(pretrained="any")
    fn.robust = GuidedRansacConfig(poselib_max_iterations=1000)
    with torch.inference_mode():
        out = fn(_data(g))
    assert out["valid"].all() and (out["inliers"].sum(1) > 200).all()
    assert pose_error(out["R"].double(), out["t"].double(), g["R"].double(), g["t"].double()).max() < 1.0


def test_the_search_gets_the_top_weighted_inliers_and_the_inliers_come_from_all_offered(monkeypatch) -> None:
    g = _noisy_pairs(batch=2, n=600, outliers=0.6)
    fn = FNFilter(pretrained="any")
    fn.robust = GuidedRansacConfig(poselib_top_matches=60, poselib_rival_iterations=0)
    calls = _spy_on_poselib(monkeypatch)
    with torch.inference_mode():
        out = fn(_data(g))
    offered = out["network_inliers"]
    assert (offered.sum(1) > 200).all() and len(calls) == 2
    for i, (_, _, kp0) in enumerate(calls):  # PoseLib saw the 60 of the highest logits, in the matches' order
        assert np.array_equal(kp0, g["kp0"][i][_top(out["logits"], offered, 60)[i]].double().numpy())
    lib, R, t, near = _poselib_then_refined(g, offered, fn.robust, _top(out["logits"], offered, 60), 10_000)
    assert torch.allclose(out["R"], R.float(), atol=1e-6) and torch.allclose(out["t"], t.float(), atol=1e-6)
    assert (lib.inliers.sum(1) <= 60).all() and (out["inliers"].sum(1) > 200).all()
    assert bool((out["inliers"] <= offered).all())
    assert pose_error(out["R"].double(), out["t"].double(), g["R"].double(), g["t"].double()).max() < 1.0
    fn.robust = GuidedRansacConfig(poselib_top_matches=60, inlier_refinement_iterations=0, poselib_rival_iterations=0)
    with torch.inference_mode():
        unrefined = fn(_data(g))  # no refinement: PoseLib's model, its inliers among all offered matches
    assert torch.allclose(unrefined["R"], lib.R, atol=1e-6) and (unrefined["inliers"].sum(1) > 200).all()


def test_auto_searches_the_top_100_of_the_sift_weights_and_every_inlier_of_any(monkeypatch) -> None:
    g = _noisy_pairs(batch=1, n=1000, outliers=0.5)
    side = {"ratio": torch.full((1, 1000), 0.7), "mutual": torch.ones(1, 1000, dtype=torch.bool)}
    fn = FNFilter(pretrained=True)
    assert fn.robust.poselib_top_matches == "auto" and RANKED_SEARCH == {"sift": 100}
    fn.robust = dataclasses.replace(fn.robust, poselib_rival_iterations=0)
    calls = _spy_on_poselib(monkeypatch)
    with torch.inference_mode():
        sift = fn({**_data(g), **side})
        assert fn.last_weights == "sift"
        plain = fn(_data(g))
        assert fn.last_weights == "any"
    (sift_options, _, sift_kp0), (any_options, _, any_kp0) = calls
    top = _top(sift["logits"], sift["network_inliers"], 100)[0]
    assert sift["network_inliers"].sum() > 300 and np.array_equal(sift_kp0, g["kp0"][0][top].double().numpy())
    assert sift_options["max_iterations"] == 10_000 and sift["inliers"].sum() > 300
    assert len(any_kp0) == int(plain["network_inliers"].sum()) and "max_iterations" not in any_options
    for out in (sift, plain):
        assert pose_error(out["R"].double(), out["t"].double(), g["R"].double(), g["t"].double()).max() < 1.0


def test_a_rival_search_on_every_match_wins_where_the_network_keeps_too_few_true_ones(monkeypatch) -> None:
    """Clean matches of which the network's threshold offers only its top 20: the search on them is beaten by
    PoseLib on every match (capped at poselib_rival_iterations), whose model is then refined on every match."""
    g = make_two_view(batch=1, n=400, dtype=torch.float32, seed=4, outliers=0.0)
    g = {**g, "kp1": g["kp1"] + 0.3 * torch.randn(g["kp1"].shape, generator=torch.Generator().manual_seed(4))}
    fn = FNFilter(pretrained="any")
    with torch.inference_mode():
        logits = fn(_data(g))["logits"]
    fn.logit_threshold = float(logits.topk(21, dim=1).values[0, -1])  # 20 matches offered
    calls = _spy_on_poselib(monkeypatch)
    with torch.inference_mode():
        out = fn(_data(g))
    assert int(out["network_inliers"].sum()) == 20
    assert [len(kp0) for *_, kp0 in calls] == [20, 400] and calls[1][0]["max_iterations"] == 1_000
    assert out["inliers"].sum() > 300 and pose_error(out["R"].double(), out["t"].double(), g["R"].double(),
                                                     g["t"].double()).max() < 0.5
    fn.robust = dataclasses.replace(fn.robust, poselib_rival_iterations=0)
    with torch.inference_mode():
        alone = fn(_data(g))
    assert bool((alone["inliers"] <= alone["network_inliers"]).all())


def test_the_rival_model_is_taken_only_where_it_scores_higher() -> None:
    x0 = torch.rand(2, 50, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    E_true = essential_from_pose(torch.eye(3, dtype=torch.float64)[None], torch.tensor([[[1.0], [0.0], [0.0]]],
                                                                                     dtype=torch.float64))[0]
    x1 = x0.clone()  # pure x translation: every match lies on its epipolar line
    wrong = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)  # t = y
    def pose(E, valid):
        return RobustPose(E, torch.eye(3).expand(2, 3, 3).double(), torch.zeros(2, 3, 1).double(),
                          torch.zeros(2, 50, dtype=torch.bool), valid, torch.ones(2, dtype=torch.long))
    fit = pose(torch.stack([E_true, wrong]), torch.tensor([True, False]))
    rival = pose(torch.stack([wrong, E_true]), torch.tensor([True, True]))
    chosen, taken = _higher_scoring(fit, rival, x0, x1, torch.ones(2, 50, dtype=torch.bool), torch.full((2,), 1e-3))
    assert taken.tolist() == [False, True]  # pair 0: the fit scores higher; pair 1: the fit failed
    assert torch.equal(chosen.E[0], E_true) and torch.equal(chosen.E[1], E_true) and chosen.valid.all()
    with pytest.raises(InputError, match="poselib_rival_iterations"):
        GuidedRansacConfig(poselib_rival_iterations=-1)


def test_the_top_matches_of_the_search_must_be_a_count_of_at_least_eight() -> None:
    with pytest.raises(InputError, match="poselib_top_matches must be >= 8, got 7"):
        GuidedRansacConfig(poselib_top_matches=7)
    with pytest.raises(InputError, match="poselib_top_matches must be an integer, 'auto' or None, got 100.0"):
        GuidedRansacConfig(poselib_top_matches=100.0)
    with pytest.raises(InputError, match="poselib_top_max_iterations must be >= 1, got 0"):
        GuidedRansacConfig(poselib_top_max_iterations=0)
    with pytest.raises(InputError, match="poselib_refinement_rounds must be >= 1, got 0"):
        GuidedRansacConfig(poselib_refinement_rounds=0)


def test_the_iteration_cap_and_the_workers_must_be_positive() -> None:
    with pytest.raises(InputError, match="poselib_max_iterations must be >= 1, got 0"):
        GuidedRansacConfig(poselib_max_iterations=0)
    with pytest.raises(InputError, match="poselib_workers must be >= 1, got 0"):
        GuidedRansacConfig(poselib_workers=0)
    with pytest.raises(InputError, match="poselib_workers must be an integer, got 2.0"):
        GuidedRansacConfig(poselib_workers=2.0)


@pytest.mark.parametrize("top", [None, 60])
def test_poselib_in_two_processes_gives_the_same_output(top) -> None:
    g = _noisy_pairs(batch=4, n=400, outliers=0.7)
    fn = FNFilter(pretrained="any")
    fn.robust = GuidedRansacConfig(poselib_top_matches=top)
    with torch.inference_mode():
        in_one = fn(_data(g))
        fn.robust = GuidedRansacConfig(poselib_top_matches=top, poselib_workers=2)
        in_two = fn(_data(g))
    for key in ("R", "t", "E", "inliers", "valid"):
        assert torch.equal(in_two[key], in_one[key]), key
    assert in_two["valid"].all()


def test_poselib_offers_every_match_when_the_network_keeps_too_few() -> None:
    g = _noisy_pairs(batch=1, n=300, outliers=0.1)
    fn = FNFilter(robust="poselib", logit_threshold=1e9, **TINY).eval()  # no network inlier at all
    with torch.inference_mode():
        out = fn(_data(g))
    assert not out["network_inliers"].any() and out["valid"].all()
    assert out["inliers"].sum() > 200
    assert pose_error(out["R"].double(), out["t"].double(), g["R"].double(), g["t"].double()).max() < 1.0


def test_without_poselib_auto_runs_the_guided_step(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "poselib", None)  # `import poselib` raises ImportError
    g = _noisy_pairs(batch=1, n=400, outliers=0.5)
    fn = FNFilter(pretrained="any")
    with torch.inference_mode():
        out = fn(_data(g))
        guided = FNFilter(pretrained="any", robust="guided")(_data(g))
    assert out["robust"] == fn.last_robust == "guided"
    assert torch.equal(out["R"], guided["R"]) and torch.equal(out["inliers"], guided["inliers"])
    with pytest.raises(ImportError, match=r"robust='poselib'.*pip install 'poselib"):
        FNFilter(pretrained="any", robust="poselib")


def test_guided_pose_of_the_shipped_weights_on_known_geometry() -> None:
    g = _noisy_pairs()
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    with torch.inference_mode():
        guided = FNFilter(pretrained="any", robust="guided")(data)
        plain = FNFilter(pretrained="any", robust=None)(data)
    assert guided["robust"] == "guided" and plain["robust"] == "none"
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
    for robust in ("guided", "poselib"):
        with torch.inference_mode():
            out = FNFilter(pretrained="any", robust=robust)(data)
        assert out["inliers"].shape == out["network_inliers"].shape == (306,)
        assert out["robust"] == robust and out["valid"].tolist() == [True, False]
        assert bool(out["R"][1].isnan().all()) and not bool(out["inliers"][300:].any())
        assert out["inliers"][:300].sum() > 150


def test_guided_step_leaves_the_network_differentiable() -> None:
    torch.manual_seed(0)  # a random network whose weights are not all 0 (relu of tanh), whatever ran before
    g = _noisy_pairs(batch=1, n=200, outliers=0.2)
    kp0 = g["kp0"].clone().requires_grad_()
    fn = FNFilter(robust=GuidedRansacConfig(num_hypotheses=16), **TINY)
    out = fn({"keypoints0": kp0, "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]})
    out["weights"].sum().backward()
    assert kp0.grad is not None and torch.isfinite(kp0.grad).all() and kp0.grad.abs().sum() > 0
