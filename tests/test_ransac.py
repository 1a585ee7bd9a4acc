"""Guided RANSAC: known geometry with outliers, weighted sampling, determinism, batching, padding, bad input."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from kornia.geometry.epipolar import sampson_epipolar_distance

from kornia_fn.errors import InputError
from kornia_fn.geometry import essential_from_pose
from kornia_fn.metrics import rotation_error, translation_error
from kornia_fn.ransac import (
    FundamentalRansacConfig,
    GuidedRansacConfig,
    guided_ransac,
    refine_pose,
    sampling_probabilities,
)
from kornia_fn.ransac._core import _draw_samples
from kornia_fn.ransac.refine import _sampson_residuals

THRESHOLD = 1e-3  # 0.6 px at the fixture's focal of 600

#: The plain search these tests were written for: one candidate, no Levenberg-Marquardt, the weights to the power
#: 8 with a 5 % uniform share (the keyword defaults guided_ransac had before GuidedRansacConfig held every default).
PLAIN = GuidedRansacConfig(uniform_share=0.05, sampling_power=8.0, refinement_iterations=0,
                           inlier_refinement_iterations=0, local_optimization_candidates=1,
                           candidate_refinement_iterations=0)


def _guided(x0, x1, weights, mask=None, *, threshold, generator=None, **options):
    """:func:`guided_ransac` with :data:`PLAIN` changed by ``options``."""
    return guided_ransac(x0, x1, weights, mask, threshold=threshold, config=replace(PLAIN, **options),
                         generator=generator)


def _weights_towards_inliers(g: dict, seed: int = 0) -> torch.Tensor:
    """Informative but imperfect weights: inliers in [0.6, 0.9], outliers in [0, 0.6]."""
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand(g["inlier"].shape, generator=gen, dtype=torch.float64)
    return torch.where(g["inlier"], 0.6 + 0.3 * u, 0.6 * u)


def _noisy(g: dict, sigma: float, seed: int = 1) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return g["x1"] + sigma * torch.randn(g["x1"].shape, generator=gen, dtype=g["x1"].dtype)


#: Noiseless: the linear local optimization is exact (a Cauchy refinement is not: an outlier within the threshold
#: pulls it by about 0.1 degree here). Noisy: the two refinements of FNFilter's robust step.
EXACT = {}
REFINED = {"local_optimization_rounds": 10, "refinement_iterations": 20, "inlier_refinement_iterations": 10}


@pytest.mark.parametrize("sigma, max_error_deg, options", [(0.0, 0.05, EXACT), (0.5 / 600, 2.0, REFINED)])
def test_recovers_known_geometry_with_outliers(two_view, sigma, max_error_deg, options):
    g = two_view(batch=3, n=200, seed=3, outliers=0.6)
    x1 = _noisy(g, sigma)
    out = _guided(g["x0"], x1, _weights_towards_inliers(g), threshold=THRESHOLD, num_hypotheses=32, **options)
    assert out.valid.all()
    assert (rotation_error(out.R, g["R"]) < max_error_deg).all()
    assert (translation_error(out.t, g["t"]) < max_error_deg).all()
    assert torch.allclose(out.E.flatten(1).norm(dim=1), torch.ones(3, dtype=out.E.dtype))
    # Most found inliers are true inliers, and nearly as many are found as the true model has within the threshold
    # (at 0.5 px of noise and a 0.6 px threshold that is about nine in ten of the true inliers).
    assert (out.inliers & ~g["inlier"]).sum() <= 0.05 * out.inliers.sum()
    E_true = essential_from_pose(g["R"], torch.nn.functional.normalize(g["t"][..., 0], dim=-1))
    within = sampson_epipolar_distance(g["x0"], x1, E_true) <= THRESHOLD**2
    assert out.num_inliers.sum() >= 0.95 * (within & g["inlier"]).sum()


@pytest.mark.parametrize("iterations", [0, 10])
def test_more_optimized_candidates_never_score_lower(two_view, iterations):
    """The best of four locally optimized candidates includes the one the single-candidate search optimizes."""
    g = two_view(batch=4, n=200, seed=6, outliers=0.7)
    x1, weights = _noisy(g, 1.0 / 600), _weights_towards_inliers(g)
    scores = [_guided(g["x0"], x1, weights, threshold=THRESHOLD, num_hypotheses=16,
                            local_optimization_candidates=k, candidate_refinement_iterations=iterations).score
              for k in (1, 4)]
    assert (scores[1] >= scores[0] - 1e-9).all()


def test_the_inlier_refinement_brings_the_pose_closer(two_view):
    """Weights that keep the outliers positive put them in the scoring set, which pulls the Cauchy refinement (about
    0.03 degrees on the third pair here); refitting on the correspondences near the model removes part of that."""
    g = two_view(batch=3, n=200, seed=3, outliers=0.6)
    errors = [rotation_error(_guided(g["x0"], g["x1"], _weights_towards_inliers(g), threshold=THRESHOLD,
                                           num_hypotheses=32, local_optimization_rounds=10, refinement_iterations=20,
                                           inlier_refinement_iterations=second).R, g["R"])
              for second in (0, 10)]
    assert errors[1].sum() < 0.8 * errors[0].sum()


def test_a_refinement_that_lowers_the_score_is_not_kept(two_view):
    from kornia_fn.ransac._core import _msac_score, _sampson, _unless_worse

    g = two_view(batch=2, n=100, seed=3, outliers=0.5)
    E_true = essential_from_pose(g["R"], torch.nn.functional.normalize(g["t"][..., 0], dim=-1))
    E_off = essential_from_pose(g["R"], torch.nn.functional.normalize(g["t"][..., 0] + 0.2, dim=-1))
    valid, thr2 = torch.ones(2, 100, dtype=torch.bool), torch.full((2,), THRESHOLD**2, dtype=torch.float64)
    # pair 0: the "refinement" moves away from the true model and is refused; pair 1: it moves towards it and is kept
    before, after = torch.stack([E_true[0], E_off[1]]), torch.stack([E_off[0], E_true[1]])
    score_before = _msac_score(_sampson(g["x0"], g["x1"], before[:, None]), valid, thr2)[:, 0]
    kept, _ = _unless_worse(g["x0"], g["x1"], before, score_before, after, valid, thr2)
    assert torch.equal(kept, E_true)
    assert (_msac_score(_sampson(g["x0"], g["x1"], kept[:, None]), valid, thr2)
            >= _msac_score(_sampson(g["x0"], g["x1"], before[:, None]), valid, thr2)).all()


def test_eight_point_solver_recovers_geometry(two_view):
    g = two_view(batch=2, n=200, seed=4, outliers=0.5)
    out = _guided(g["x0"], g["x1"], _weights_towards_inliers(g), threshold=THRESHOLD, solver="eight_point",
                        num_hypotheses=32)
    assert out.valid.all()
    assert (rotation_error(out.R, g["R"]) < 0.05).all()


def test_weights_that_point_at_inliers_beat_uniform_sampling(two_view):
    """At eight hypotheses and 70 % outliers a uniform minimal sample is rarely clean; a guided one usually is."""
    g = two_view(batch=8, n=200, seed=5, outliers=0.7)
    guided, uniform = 0, 0
    for seed in range(3):
        for weights, name in ((_weights_towards_inliers(g, seed), "guided"), (torch.ones_like(g["x0"][..., 0]), "uniform")):
            out = _guided(g["x0"], g["x1"], weights, threshold=THRESHOLD, num_hypotheses=8,
                                local_optimization_rounds=0, seed=seed)
            hits = int(((rotation_error(out.R, g["R"]) < 0.1) & out.valid).sum())
            guided, uniform = (guided + hits, uniform) if name == "guided" else (guided, uniform + hits)
    assert guided >= 18  # of 24
    assert uniform <= 6


def test_samples_follow_the_probabilities_without_replacement():
    valid = torch.ones(1, 6, dtype=torch.bool)
    valid[0, 5] = False
    probs = sampling_probabilities(torch.tensor([[0.9, 0.9, 0.1, 0.1, 0.0, 0.9]]), valid, uniform_share=0.01)
    index = _draw_samples(probs, 4000, 2, torch.Generator().manual_seed(0))[0]
    assert (index[:, 0] != index[:, 1]).all()
    assert not (index == 5).any()  # masked out
    counts = torch.bincount(index.flatten(), minlength=6)
    assert counts[0] > 3 * counts[2] and counts[1] > 3 * counts[3]
    assert counts[4] > 0  # the uniform share reaches a zero weight


def test_sharper_power_concentrates_the_samples():
    weights = torch.tensor([[0.99, 0.9, 0.9, 0.9, 0.9, 0.9]])
    valid = torch.ones(1, 6, dtype=torch.bool)
    flat = sampling_probabilities(weights, valid, 0.01, power=1.0)
    sharp = sampling_probabilities(weights, valid, 0.01, power=8.0)
    assert sharp[0, 0] > 1.5 * flat[0, 0]
    assert torch.allclose(sharp.sum(dim=1), torch.ones(1, dtype=sharp.dtype))


def test_same_seed_same_result_and_generator_is_used(two_view):
    g = two_view(batch=2, n=120, seed=6, outliers=0.5)
    w = _weights_towards_inliers(g)
    a = _guided(g["x0"], g["x1"], w, threshold=THRESHOLD, num_hypotheses=4, local_optimization_rounds=0)
    b = _guided(g["x0"], g["x1"], w, threshold=THRESHOLD, num_hypotheses=4, local_optimization_rounds=0)
    assert torch.equal(a.E, b.E) and torch.equal(a.inliers, b.inliers)
    c = _guided(g["x0"], g["x1"], w, threshold=THRESHOLD, num_hypotheses=4, local_optimization_rounds=0,
                      generator=torch.Generator().manual_seed(7))
    d = _guided(g["x0"], g["x1"], w, threshold=THRESHOLD, num_hypotheses=4, local_optimization_rounds=0,
                      generator=torch.Generator().manual_seed(7))
    assert torch.equal(c.E, d.E)


def test_batched_result_equals_per_pair_result(two_view):
    g = two_view(batch=3, n=150, seed=7, outliers=0.6)
    w = _weights_towards_inliers(g)
    thr = torch.tensor([1e-3, 2e-3, 1.5e-3], dtype=torch.float64)
    batched = _guided(g["x0"], g["x1"], w, threshold=thr, num_hypotheses=16)
    for i in range(3):
        single = _guided(g["x0"][i:i + 1], g["x1"][i:i + 1], w[i:i + 1], threshold=float(thr[i]),
                               num_hypotheses=16)
        assert torch.allclose(batched.E[i], single.E[0], atol=1e-9)
        assert torch.equal(batched.inliers[i], single.inliers[0])


def test_padding_has_no_effect(two_view):
    g = two_view(batch=1, n=150, seed=8, outliers=0.6)
    w = _weights_towards_inliers(g)
    plain = _guided(g["x0"], g["x1"], w, threshold=THRESHOLD, num_hypotheses=16)
    pad = 40
    junk = torch.full((1, pad, 2), float("nan"), dtype=torch.float64)
    x0, x1 = torch.cat([g["x0"], junk], 1), torch.cat([g["x1"], 5 + torch.zeros_like(junk)], 1)
    weights = torch.cat([w, torch.ones(1, pad, dtype=w.dtype)], 1)
    mask = torch.cat([torch.ones(1, 150, dtype=torch.bool), torch.zeros(1, pad, dtype=torch.bool)], 1)
    padded = _guided(x0, x1, weights, mask, threshold=THRESHOLD, num_hypotheses=16)
    assert torch.allclose(plain.E, padded.E, atol=1e-9)
    assert torch.equal(plain.inliers, padded.inliers[:, :150])
    assert not padded.inliers[:, 150:].any()


def test_too_few_correspondences_are_not_valid(two_view):
    g = two_view(batch=2, n=40, seed=9)
    mask = torch.ones(2, 40, dtype=torch.bool)
    mask[1, 4:] = False  # four correspondences: below the five-point's sample
    out = _guided(g["x0"], g["x1"], torch.ones(2, 40), mask, threshold=THRESHOLD, num_hypotheses=8)
    assert out.valid.tolist() == [True, False]
    assert out.E[1].isnan().all() and out.R[1].isnan().all() and out.t[1].isnan().all()
    assert not out.inliers[1].any() and out.num_inliers[1] == 0
    mask[1, :7] = True  # seven: enough for the five-point, not for the eight-point
    out8 = _guided(g["x0"], g["x1"], torch.ones(2, 40), mask, threshold=THRESHOLD, solver="eight_point")
    assert out8.valid.tolist() == [True, False]


def test_config_converts_pixels_with_the_focal(two_view):
    g = two_view(batch=2, n=120, seed=10, outliers=0.5)
    w = _weights_towards_inliers(g)
    config = GuidedRansacConfig(threshold_px=0.6, num_hypotheses=8)
    a = config(g["x0"], g["x1"], w, focal=600.0)
    b = guided_ransac(g["x0"], g["x1"], w, threshold=0.6 / 600.0, config=config)
    assert torch.equal(a.E, b.E)
    assert not torch.equal(a.E, guided_ransac(g["x0"], g["x1"], w, threshold=1.2 / 600.0, config=config).E)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(x0=torch.zeros(1, 10, 3)), "x0"),
        (dict(x0=torch.zeros(1, 10, 2, dtype=torch.int64)), "floating point"),
        (dict(x1=torch.zeros(1, 9, 2)), "x1"),
        (dict(weights=torch.zeros(1, 9)), "weights"),
        (dict(weights=torch.zeros(1, 10, dtype=torch.int64)), "weights"),
        (dict(mask=torch.ones(1, 10)), "mask"),
        (dict(mask=torch.ones(2, 10, dtype=torch.bool)), "mask"),
        (dict(threshold=-1e-3), "threshold"),
        (dict(threshold=0.0), "threshold"),
        (dict(threshold=torch.ones(3) * 1e-3), "threshold"),
        (dict(config=FundamentalRansacConfig()), "config must be a GuidedRansacConfig.*FundamentalRansacConfig"),
        (dict(config={"num_hypotheses": 8}), "config must be a GuidedRansacConfig.*dict"),
    ],
)
def test_bad_input_raises_a_clear_error(change, match):
    args = dict(x0=torch.zeros(1, 10, 2), x1=torch.zeros(1, 10, 2), weights=torch.ones(1, 10), mask=None,
                threshold=1e-3)
    args.update(change)
    with pytest.raises(InputError, match=match):
        guided_ransac(args.pop("x0"), args.pop("x1"), args.pop("weights"), args.pop("mask"), **args)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(threshold_px=0.0), "GuidedRansacConfig: threshold_px must be positive"),
        (dict(num_hypotheses=0), "num_hypotheses must be >= 1"),
        (dict(uniform_share=0.0), "uniform_share"),
        (dict(sampling_power=-1.0), "sampling_power"),
        (dict(solver="seven_point"), "solver"),
        (dict(local_optimization_rounds=-1), "local_optimization_rounds"),
        (dict(local_optimization_candidates=0), "local_optimization_candidates must be >= 1"),
        (dict(candidate_refinement_iterations=-1), "candidate_refinement_iterations must be >= 0"),
        (dict(inlier_refinement_iterations=-1), "inlier_refinement_iterations must be >= 0"),
        (dict(refinement_iterations=-2), "refinement_iterations must be >= 0"),
        (dict(noise_scales=0.0), "noise_scales must be positive"),
        (dict(inlier_refinement_factor=0.5), "inlier_refinement_factor must be finite and >= 1"),
        (dict(inlier_refinement_factor=float("inf")), "inlier_refinement_factor"),
        (dict(step_tolerance=-1.0), "step_tolerance must be >= 0"),
    ],
)
def test_a_bad_option_is_refused_when_the_config_is_made(change, match):
    with pytest.raises(InputError, match=match):
        GuidedRansacConfig(**change)
    with pytest.raises(InputError, match=match):
        replace(GuidedRansacConfig(), **change)


def test_the_config_is_the_only_source_of_defaults(two_view):
    """No config means GuidedRansacConfig(), FNFilter's robust step; a changed field changes the result."""
    g = two_view(batch=2, n=150, seed=11, outliers=0.5)
    w = _weights_towards_inliers(g)
    plain = guided_ransac(g["x0"], g["x1"], w, threshold=THRESHOLD)
    assert torch.equal(plain.E, guided_ransac(g["x0"], g["x1"], w, threshold=THRESHOLD, config=GuidedRansacConfig()).E)
    focal = GuidedRansacConfig().threshold_px / THRESHOLD
    assert torch.equal(plain.E, GuidedRansacConfig()(g["x0"], g["x1"], w, focal=focal).E)
    other = guided_ransac(g["x0"], g["x1"], w, threshold=THRESHOLD, config=GuidedRansacConfig(seed=5))
    assert not torch.equal(plain.E, other.E)


def _cauchy_cost(g: dict, x1: torch.Tensor, R: torch.Tensor, t: torch.Tensor, scale: float) -> torch.Tensor:
    from kornia_fn.geometry import essential_from_pose

    r = _sampson_residuals(g["x0"], x1, essential_from_pose(R, t))
    return (scale**2 * torch.log1p(r**2 / scale**2)).sum(dim=1)


def test_refine_pose_keeps_the_true_pose_on_exact_data(two_view):
    g = two_view(batch=2, n=60, seed=4)
    valid = torch.ones(2, 60, dtype=torch.bool)
    R, t = refine_pose(g["x0"], g["x1"], g["R"], g["t"], valid, torch.full((2,), THRESHOLD))
    assert rotation_error(R, g["R"]).max() < 1e-6 and translation_error(t, g["t"]).max() < 1e-6


def test_refine_pose_moves_a_perturbed_pose_back_and_never_raises_the_cost(two_view):
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    g = two_view(batch=3, n=300, seed=5)
    x1 = _noisy(g, 0.3 / 600)
    gen = torch.Generator().manual_seed(0)
    R0 = axis_angle_to_rotation_matrix(0.03 * torch.randn(3, 3, generator=gen, dtype=torch.float64)) @ g["R"]
    t0 = torch.nn.functional.normalize(g["t"][..., 0] + 0.05 * torch.randn(3, 3, generator=gen, dtype=torch.float64))
    valid = torch.ones(3, 300, dtype=torch.bool)
    R, t = refine_pose(g["x0"], x1, R0, t0[..., None], valid, torch.full((3,), THRESHOLD), iterations=30)
    assert (rotation_error(R0, g["R"]) > 1.0).all()  # the start is degrees away
    assert (rotation_error(R, g["R"]) < 0.2).all() and (translation_error(t, g["t"]) < 0.5).all()
    assert (_cauchy_cost(g, x1, R, t, THRESHOLD) <= _cauchy_cost(g, x1, R0, t0, THRESHOLD)).all()
    assert torch.allclose(t.norm(dim=1), torch.ones(3, 1, dtype=t.dtype))
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=R.dtype).expand(3, 3, 3), atol=1e-9)


def test_final_refinement_is_more_accurate_on_noisy_pairs(two_view):
    g = two_view(batch=4, n=300, seed=6, outliers=0.5)
    x1 = _noisy(g, 1.0 / 600)
    w = _weights_towards_inliers(g)
    common = dict(threshold=THRESHOLD, num_hypotheses=32, local_optimization_rounds=3)
    plain = _guided(g["x0"], x1, w, **common)
    refined = _guided(g["x0"], x1, w, refinement_iterations=30, **common)
    assert plain.valid.all() and refined.valid.all()
    error = (lambda out: rotation_error(out.R, g["R"]) + translation_error(out.t, g["t"]))
    assert error(refined).mean() < error(plain).mean()


def test_fundamental_mode_takes_the_sampling_of_the_e_config_and_its_own_hypothesis_count():
    e_config = GuidedRansacConfig(threshold_px=2.0, num_hypotheses=7, local_optimization_rounds=1, uniform_share=0.2,
                                  sampling_power=3.0, seed=4)
    f_config = FundamentalRansacConfig.like(e_config)
    assert (f_config.threshold_px, f_config.uniform_share, f_config.sampling_power, f_config.seed) == (2.0, 0.2, 3.0, 4)
    assert (f_config.num_hypotheses, f_config.local_optimization_rounds) == (512, 10)
    with pytest.raises(InputError, match="FundamentalRansacConfig: num_hypotheses must be >= 1"):
        FundamentalRansacConfig(num_hypotheses=0)
    with pytest.raises(InputError, match="local_optimization_rounds must be >= 0"):
        FundamentalRansacConfig(local_optimization_rounds=-1)
    with pytest.raises(InputError, match="FundamentalRansacConfig: threshold_px must be positive"):
        FundamentalRansacConfig(threshold_px=-1.0)


@pytest.mark.parametrize("seed", [1, 2])
def test_autocast_outside_does_not_change_the_result(two_view, seed):
    """The solvers and the ranking run in full precision whatever autocast the caller has switched on (without
    local optimization the result is the best-ranked candidate; bfloat16 products rank others first)."""
    g = two_view(batch=1, n=300, seed=seed, outliers=0.5)
    x0, x1, weights = g["x0"].float(), _noisy(g, 0.5 / 600).float(), _weights_towards_inliers(g).float()
    plain = _guided(x0, x1, weights, threshold=1 / 600, num_hypotheses=64, local_optimization_rounds=0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under = _guided(x0, x1, weights, threshold=1 / 600, num_hypotheses=64, local_optimization_rounds=0)
    assert torch.equal(plain.inliers, under.inliers) and torch.equal(plain.E, under.E)


def test_a_batch_of_no_pairs_gives_empty_results():
    from kornia_fn.ransac import guided_ransac_fundamental

    out = GuidedRansacConfig()(torch.zeros(0, 50, 2), torch.zeros(0, 50, 2), torch.ones(0, 50), focal=600.0)
    assert out.E.shape == (0, 3, 3) and out.inliers.shape == (0, 50) and out.valid.shape == (0,)
    f = guided_ransac_fundamental(torch.zeros(0, 50, 2), torch.zeros(0, 50, 2), torch.ones(0, 50))
    assert f.F.shape == (0, 3, 3) and f.valid.shape == (0,)


def test_refine_pose_ignores_non_finite_points_outside_valid(two_view):
    g = two_view(batch=1, n=60, seed=7)
    x1 = _noisy(g, 1.0 / 600)
    R, t = g["R"], g["t"] + 0.05
    valid = torch.ones(1, 60, dtype=torch.bool)
    valid[0, :5] = False
    scale = torch.full((1,), THRESHOLD, dtype=torch.float64)
    clean = refine_pose(g["x0"], x1, R, t, valid, scale)
    x0_nan = g["x0"].clone()
    x0_nan[0, :5] = float("nan")
    dirty = refine_pose(x0_nan, x1, R, t, valid, scale)
    assert torch.allclose(dirty[0], clean[0]) and torch.allclose(dirty[1], clean[1])
    assert not torch.allclose(dirty[0], R)  # it did move


def test_pose_jacobian_matches_finite_differences(two_view):
    from kornia_fn.geometry import essential_from_pose
    from kornia_fn.ransac.refine import _pose_jacobian, _retract

    g = two_view(batch=2, n=40, seed=7)
    x1 = _noisy(g, 2.0 / 600)
    R, t = g["R"], torch.nn.functional.normalize(g["t"][..., 0], dim=-1)
    homogeneous = (lambda x: torch.cat([x, torch.ones_like(x[..., :1])], dim=-1))
    r, J = _pose_jacobian(homogeneous(g["x0"]), homogeneous(x1), R, t)
    assert torch.allclose(r, _sampson_residuals(g["x0"], x1, essential_from_pose(R, t)), atol=1e-12)
    h = 1e-6
    for k in range(5):
        step = torch.zeros(2, 5, dtype=torch.float64)
        step[:, k] = h
        plus, minus = _retract(R, t, step), _retract(R, t, -step)
        numeric = (_sampson_residuals(g["x0"], x1, essential_from_pose(*plus))
                   - _sampson_residuals(g["x0"], x1, essential_from_pose(*minus))) / (2 * h)
        assert torch.allclose(J[..., k], numeric, rtol=1e-5, atol=1e-9), k


def _noisy_both(g: dict, sigma: float, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return tuple(x + sigma * torch.randn(x.shape, generator=gen, dtype=x.dtype) for x in (g["x0"], g["x1"]))


@pytest.mark.parametrize("share", [0.5, 1.0])
def test_noise_scale_recovers_the_keypoint_noise(two_view, share):
    """With the same noise in both images the Sampson distance is, to first order, that noise along one line."""
    from kornia_fn.ransac.refine import _noise_scale

    g = two_view(batch=2, n=2000, seed=5, outliers=0.5)
    x0, x1 = _noisy_both(g, share * THRESHOLD)
    E = essential_from_pose(g["R"], torch.nn.functional.normalize(g["t"][..., 0], dim=-1))
    thr = torch.full((2,), THRESHOLD, dtype=torch.float64)
    factor = GuidedRansacConfig().inlier_refinement_factor
    sigma = _noise_scale(x0, x1, E, torch.ones(2, 2000, dtype=torch.bool), thr, factor)
    assert ((sigma / (share * THRESHOLD) - 1).abs() < 0.1).all(), sigma


def test_support_follows_the_noise_between_one_and_three_thresholds(two_view):
    from kornia_fn.ransac.refine import _support_factor

    g = two_view(batch=1, n=1000, seed=5)
    E = essential_from_pose(g["R"], torch.nn.functional.normalize(g["t"][..., 0], dim=-1))
    thr, valid = torch.full((1,), THRESHOLD, dtype=torch.float64), torch.ones(1, 1000, dtype=torch.bool)
    config = GuidedRansacConfig()
    support = (lambda x0, x1, valid: float(_support_factor(x0, x1, E, valid, thr, config.noise_scales,
                                                           config.inlier_refinement_factor)))
    factors = [support(*_noisy_both(g, share * THRESHOLD), valid) for share in (0.1, 0.5, 2.0)]
    assert factors[0] == 1.0 and factors[2] == config.inlier_refinement_factor == 3.0
    assert 1.3 < factors[1] < 1.7  # three noise scales of half a threshold
    assert support(g["x0"], g["x1"], torch.zeros_like(valid)) == config.inlier_refinement_factor


def test_with_fine_keypoints_near_misses_stay_out_of_the_final_refinement(two_view):
    """Fine keypoints (0.1 threshold of noise) and, on one side of the image, near misses about two thresholds off
    that the network rejected: a fixed three-threshold support lets them bias the pose, the noise-scaled one not."""
    g = two_view(batch=3, n=400, seed=8)
    x0, x1 = _noisy_both(g, 0.1 * THRESHOLD)
    E = essential_from_pose(g["R"], torch.nn.functional.normalize(g["t"][..., 0], dim=-1))
    line = (E @ torch.cat([x0, torch.ones_like(x0[..., :1])], dim=-1).mT).mT[..., :2]
    miss = (x0[..., 0] > 0.2) & (torch.arange(400) % 2 == 0)
    x1 = torch.where(miss[..., None], x1 + 2.8 * THRESHOLD * torch.nn.functional.normalize(line, dim=-1), x1)
    weights = (~miss).to(torch.float64)
    options = dict(threshold=THRESHOLD, num_hypotheses=32, refinement_iterations=20, inlier_refinement_iterations=10)
    adaptive = rotation_error(_guided(x0, x1, weights, **options).R, g["R"])
    fixed = rotation_error(_guided(x0, x1, weights, noise_scales=float("inf"), **options).R, g["R"])  # 3 thresholds
    assert adaptive.sum() < 0.5 * fixed.sum(), (adaptive, fixed)


def test_msac_score_counts_correspondences_on_the_model_and_ranks_a_worse_model_lower():
    from kornia_fn.geometry import essential_from_pose
    from kornia_fn.ransac import msac_score

    torch.manual_seed(0)
    X = torch.rand(1, 50, 3) * torch.tensor([2.0, 2.0, 4.0]) + torch.tensor([-1.0, -1.0, 4.0])
    R, t = torch.eye(3)[None].double(), torch.tensor([[[0.3], [0.0], [0.0]]]).double()
    X = X.double()
    x0 = X[..., :2] / X[..., 2:]
    X1 = X @ R[0].T + t[..., 0]
    x1 = X1[..., :2] / X1[..., 2:]
    E = essential_from_pose(R, t)
    mask = torch.ones(1, 50, dtype=torch.bool)
    mask[0, :10] = False
    assert float(msac_score(x0, x1, E, mask, 1e-3)) == pytest.approx(40.0)
    worse = essential_from_pose(R, torch.tensor([[[0.3], [0.05], [0.0]]]).double())
    assert float(msac_score(x0, x1, worse, mask, 1e-3)) < 40.0
    assert float(msac_score(x0, x1, torch.full_like(E, float("nan")), None, 1e-3)) == 0.0
