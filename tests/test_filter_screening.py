"""FNFilter's screening search (``GuidedRansacConfig.poselib_screen_*``): pairs that cannot reach the verification
threshold are decided after a cheap search (by default on the network's first stage, whose later stages then run on
the other pairs only), and every other pair is searched as without it."""

import dataclasses

import numpy as np
import pytest
import torch

from kornia_fn import FNFilter, InputError
from kornia_fn.data.synthetic import make_two_view
from kornia_fn.ransac import GuidedRansacConfig
from kornia_fn.sfm.verification import VerificationConfig, score_thresholds, verification_scores

N = 600


def _related_and_unrelated() -> dict[str, torch.Tensor]:
    """Pair 0: one geometry with 40 % outliers; pair 1: uniform random matches (unrelated views)."""
    g = make_two_view(batch=1, n=N, dtype=torch.float32, seed=3, outliers=0.4)
    noise = 0.5 * torch.randn(g["kp1"].shape, generator=torch.Generator().manual_seed(3))
    r = torch.Generator().manual_seed(7)
    random0, random1 = torch.rand(1, N, 2, generator=r) * 640, torch.rand(1, N, 2, generator=r) * 480
    K = g["K"].expand(2, 3, 3)
    return {"keypoints0": torch.cat([g["kp0"], random0]), "keypoints1": torch.cat([g["kp1"] + noise, random1]),
            "K0": K, "K1": K}


def _filter(screen_iterations: int, first_stage: bool = True) -> FNFilter:
    fn = FNFilter(pretrained="any")
    fn.robust = dataclasses.replace(fn.robust, poselib_max_iterations=2000, poselib_top_matches=None,
                                    poselib_rival_iterations=0, poselib_screen_iterations=screen_iterations,
                                    poselib_screen_first_stage=first_stage)
    return fn


def _forwards(monkeypatch) -> list[tuple[int, int, int]]:
    """(pairs, earlier stages given, stages out) of every FN-Net call."""
    from kornia_fn.model import FNNet

    calls, original = [], FNNet.forward

    def spy(self, xs, *args, **kwargs):
        out = original(self, xs, *args, **kwargs)
        earlier = kwargs.get("earlier")
        calls.append((xs.shape[0], 0 if earlier is None else len(earlier["logits"]), len(out["logits"])))
        return out

    monkeypatch.setattr(FNNet, "forward", spy)
    return calls


def _searches(monkeypatch) -> list[tuple[int, int]]:
    """(pairs, max_iters) of every PoseLib search FNFilter makes."""
    import kornia_fn.filter

    calls, original = [], kornia_fn.filter.relative_pose_from_pixels

    def spy(kp0, *args, **kwargs):
        calls.append((kp0.shape[0], kwargs["max_iters"]))
        return original(kp0, *args, **kwargs)

    monkeypatch.setattr(kornia_fn.filter, "relative_pose_from_pixels", spy)
    return calls


@pytest.mark.parametrize("first_stage", [False, True])
def test_an_unrelated_pair_is_decided_by_the_screening_and_a_related_one_searched_as_without_it(monkeypatch,
                                                                                                 first_stage):
    data = _related_and_unrelated()
    with torch.inference_mode():
        plain = _filter(0)(data)
        calls, forwards = _searches(monkeypatch), _forwards(monkeypatch)
        screened = _filter(300, first_stage)(data)
    if first_stage:  # both screened after stage 1; the related pair through stage 2, screened again, searched
        assert forwards == [(2, 0, 1), (1, 1, 2)] and calls == [(2, 300), (1, 300), (1, 2000)]
    else:  # both screened after both stages, only the related pair searched in full
        assert forwards == [(2, 0, 2)] and calls == [(2, 300), (1, 2000)]
    assert plain["verified"].tolist() == [True, False] == screened["verified"].tolist()
    for key in ("E", "R", "t", "inliers"):  # the searched pair: the very output of the full search
        assert torch.equal(screened[key][0], plain[key][0]), key
    # its logits through the later stages in a batch of its own: the floats of a batch's row can move in the last
    # digits with the batch's size
    torch.testing.assert_close(screened["logits"][0], plain["logits"][0], rtol=1e-5, atol=1e-5)
    # the decided pair: the screening's model, its inliers the network inliers near it, far below the threshold
    assert bool(screened["valid"][1]) and screened["inliers"][1].sum() < plain["inliers"][0].sum() / 10
    assert bool((screened["inliers"][1] <= screened["network_inliers"][1]).all())
    cut = 0.5 * score_thresholds(torch.tensor([float(N)]))
    assert float(screened["verification_score"][1]) < float(cut)


def test_the_screening_cut_follows_the_filters_verification_rule(monkeypatch):
    data = _related_and_unrelated()
    fn = _filter(300)
    fn.verification = VerificationConfig(min_score=0.0, min_inliers=0)  # every valid pair is verified
    calls = _searches(monkeypatch)
    with torch.inference_mode():
        out = fn(data)
    assert calls == [(2, 300), (2, 300), (2, 2000)]  # a threshold of 0 decides nothing early, after either stage
    assert out["verified"].all()


def test_a_pair_scoring_far_above_its_threshold_keeps_the_screenings_model_refined(monkeypatch):
    """poselib_screen_accept: the related pair scores far above twice its threshold in the screening, so it gets
    no full search: its pose is the screening's model after the full search's refinement, close to the full
    search's, and it is verified as without it."""
    data = _related_and_unrelated()
    with torch.inference_mode():
        plain = _filter(0)(data)
        fn = _filter(300)
        fn.robust = dataclasses.replace(fn.robust, poselib_screen_accept=2.0)
        calls, refinements = _searches(monkeypatch), _refinements(monkeypatch)
        accepted = fn(data)
    assert calls == [(2, 300), (1, 300)] and refinements == [1, 1]  # no full search; two rounds on the one pair
    assert accepted["verified"].tolist() == [True, False]
    from kornia_fn.metrics import rotation_error

    assert float(rotation_error(accepted["R"][:1], plain["R"][:1])[0]) < 0.05  # degrees
    both = (accepted["inliers"][0] & plain["inliers"][0]).sum()
    assert both >= 0.98 * plain["inliers"][0].sum()
    cut = 2.0 * score_thresholds(torch.tensor([float(N)]))
    assert float(accepted["verification_score"][0]) >= float(cut)
    # a bar the pair does not reach: searched in full, as without it
    fn.robust = dataclasses.replace(fn.robust, poselib_screen_accept=1e6)
    calls.clear()
    with torch.inference_mode():
        searched = fn(data)
    assert calls == [(2, 300), (1, 300), (1, 2000)] and torch.equal(searched["R"][0], plain["R"][0])


def _refinements(monkeypatch) -> list[int]:
    """The pairs of every refinement FNFilter's PoseLib step makes."""
    import kornia_fn.filter

    calls, original = [], kornia_fn.filter.refine_pose_from_pixels

    def spy(kp0, *args, **kwargs):
        calls.append(kp0.shape[0])
        return original(kp0, *args, **kwargs)

    monkeypatch.setattr(kornia_fn.filter, "refine_pose_from_pixels", spy)
    return calls


def test_with_gradients_on_the_network_runs_whole_and_its_logits_keep_their_gradient(monkeypatch):
    data = _related_and_unrelated()
    fn = _filter(300)
    forwards = _forwards(monkeypatch)
    out = fn(data)
    assert forwards == [(2, 0, 2)] and out["logits"].requires_grad


def test_a_pair_decided_after_the_first_stage_keeps_its_logits_and_skips_the_later_stages(monkeypatch):
    unrelated = {k: v[1:] for k, v in _related_and_unrelated().items()}
    fn = _filter(300)
    forwards = _forwards(monkeypatch)
    with torch.inference_mode():
        out = fn(unrelated)
        from kornia_fn.geometry import normalize_keypoints
        xs = torch.cat([normalize_keypoints(unrelated["keypoints0"], unrelated["K0"]),
                        normalize_keypoints(unrelated["keypoints1"], unrelated["K1"])], dim=-1)
        first = fn.model(xs, stages=1)["logits"][0]
    assert forwards[0] == (1, 0, 1) and len(forwards) == 2  # the filter's one call (stage 1), then ours
    assert torch.allclose(out["logits"], first) and not bool(out["verified"][0])


def test_with_every_pair_decided_no_full_search_runs(monkeypatch):
    data = _related_and_unrelated()
    unrelated = {k: v[1:] for k, v in data.items()}
    calls = _searches(monkeypatch)
    with torch.inference_mode():
        out = _filter(300)(unrelated)
    assert calls == [(1, 300)] and not bool(out["verified"][0])


def test_the_screening_settings_are_checked():
    with pytest.raises(InputError, match="poselib_screen_iterations must be >= 0, got -1"):
        GuidedRansacConfig(poselib_screen_iterations=-1)
    with pytest.raises(InputError, match="poselib_screen_iterations must be an integer, got 300.0"):
        GuidedRansacConfig(poselib_screen_iterations=300.0)
    with pytest.raises(InputError, match="poselib_screen_matches must be >= 8, got 5"):
        GuidedRansacConfig(poselib_screen_matches=5)
    with pytest.raises(InputError, match="poselib_screen_matches must be an integer, got True"):
        GuidedRansacConfig(poselib_screen_matches=True)
    for margin in (0.0, 1.5, float("nan"), "0.5"):
        with pytest.raises(InputError, match="poselib_screen_margin must be a number in"):
            GuidedRansacConfig(poselib_screen_margin=margin)
    with pytest.raises(InputError, match="poselib_screen_first_stage must be True or False, got 1"):
        GuidedRansacConfig(poselib_screen_first_stage=1)
    for accept in (0.5, -1.0, float("inf"), float("nan"), True, "2"):
        with pytest.raises(InputError, match="poselib_screen_accept must be 0 .off. or a finite number of at least 1"):
            GuidedRansacConfig(poselib_screen_accept=accept)
    assert GuidedRansacConfig().poselib_screen_accept == 0.0
    assert GuidedRansacConfig().poselib_screen_iterations == 0  # off unless asked for


def test_verification_scores_of_a_padded_batch_count_the_real_matches_only():
    weights = torch.tensor([[0.9, 0.8, 0.7, 0.6], [0.5, 0.5, 0.5, 0.5]])
    inliers = torch.tensor([[True, True, True, True], [True, False, True, True]])
    mask = torch.tensor([[True, True, False, False], [True, True, True, True]])
    scores = verification_scores({"weights": weights, "inliers": inliers, "valid": torch.ones(2, dtype=torch.bool)},
                                 mask=mask)
    assert np.allclose(scores["inlier_weight"].numpy(), [1.7, 1.5])
    assert scores["inliers"].tolist() == [2.0, 3.0] and scores["num_matches"].tolist() == [2.0, 4.0]
    assert np.allclose(scores["inlier_ratio"].numpy(), [1.0, 0.75])
    with pytest.raises(InputError, match="a mask .* is for the batched layout"):
        verification_scores({"weights": weights[0], "inliers": inliers[0], "valid": torch.ones(1, dtype=torch.bool)},
                            torch.zeros(4, dtype=torch.long), mask=mask[0])


def test_settings_set_between_calls_are_checked_and_a_screening_the_step_cannot_run_is_told() -> None:
    from kornia_fn.errors import InputTypeError

    data = _related_and_unrelated()
    fn = _filter(300)
    for robust in ("poselib", {"poselib_screen_iterations": 300}, None):
        fn.robust = robust
        with pytest.raises(InputTypeError, match="FNFilter: robust must stay a kornia_fn.ransac.GuidedRansacConfig"):
            fn(data)
    plain = FNFilter(pretrained="any", robust=None)
    plain.robust = GuidedRansacConfig()
    with pytest.raises(InputTypeError, match="built without a robust step"):
        plain(data)
    fn = _filter(300)
    fn.verification = {"min_score": 10}
    with pytest.raises(InputTypeError, match="verification must be a kornia_fn.sfm.verification.VerificationConfig"):
        fn(data)
    guided = FNFilter(pretrained="any", robust="guided")
    guided.robust = dataclasses.replace(guided.robust, poselib_screen_iterations=300)
    with pytest.warns(UserWarning, match="screens PoseLib's step only; this call runs the guided step"):
        out = guided(data)
    assert out["robust"] == "guided"
