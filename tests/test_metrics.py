"""Tests of kornia_fn.metrics: hand-computed cases of every metric and of the pose-from-E path."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from kornia_fn.geometry import essential_from_pose
from kornia_fn.metrics import (
    FAILURE_ERROR,
    classification_metrics,
    classification_metrics_per_pair,
    epipolar_line_distance,
    evaluate_poses,
    oanet_map,
    pose_accuracy,
    pose_auc,
    pose_error,
    pose_errors_from_essential,
    rotation_error,
    translation_error,
)


def axis_angle(axis, degrees, dtype=torch.float64) -> torch.Tensor:
    """Rodrigues rotation (3, 3) about ``axis`` by ``degrees``."""
    k = torch.tensor(axis, dtype=torch.float64)
    k = k / k.norm()
    K = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=torch.float64)
    a = math.radians(degrees)
    return (torch.eye(3, dtype=torch.float64) + math.sin(a) * K + (1 - math.cos(a)) * K @ K).to(dtype)


# ----------------------------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rotation_error_known_angle_and_convention(dtype):
    R_gt = axis_angle([0.3, -1.0, 0.5], 37.0, dtype)[None]
    # R = R_gt Rz(10): the angle of R_gt^T R is exactly 10 whatever R_gt.
    R = R_gt @ axis_angle([0.0, 0.0, 1.0], 10.0, dtype)[None]
    err = rotation_error(R, R_gt)
    assert err.shape == (1,)
    assert err.item() == pytest.approx(10.0, abs=1e-4)
    assert rotation_error(R_gt, R_gt).item() == pytest.approx(0.0, abs=1e-3)
    # Batched, symmetric in its arguments.
    Rs = torch.stack([axis_angle([1, 2, 3], a, dtype) for a in (0.5, 45.0, 179.0)])
    eye = torch.eye(3, dtype=dtype).expand(3, 3, 3)
    expected = torch.tensor([0.5, 45.0, 179.0], dtype=dtype)
    torch.testing.assert_close(rotation_error(Rs, eye), expected, atol=1e-3, rtol=0)
    torch.testing.assert_close(rotation_error(eye, Rs), rotation_error(Rs, eye))


def test_rotation_error_failure():
    R = torch.eye(3).repeat(2, 1, 1)
    R[1, 0, 0] = float("nan")
    err = rotation_error(R, torch.eye(3).repeat(2, 1, 1))
    assert err.tolist() == [0.0, FAILURE_ERROR]
    R[1, 0, 0] = float("inf")
    assert rotation_error(R, torch.eye(3).repeat(2, 1, 1))[1].item() == FAILURE_ERROR


def test_translation_error_sign_free_and_cases():
    t_gt = torch.tensor([[1.0, 2.0, 3.0]]).repeat(4, 1)
    perp = torch.linalg.cross(t_gt[0], torch.tensor([0.0, 0.0, 1.0]))
    t = torch.stack([t_gt[0] * 5, -t_gt[0], perp, -perp * 0.01])
    err = translation_error(t, t_gt)
    torch.testing.assert_close(err, torch.tensor([0.0, 0.0, 90.0, 90.0]), atol=1e-4, rtol=0)
    # 30 degrees, and (B, 3, 1) shapes.
    t30 = torch.tensor([[math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0]])
    e30 = translation_error(t30[..., None], torch.tensor([[[1.0], [0.0], [0.0]]]))
    assert e30.item() == pytest.approx(30.0, abs=1e-4)
    # 150 degrees folds to 30.
    t150 = torch.tensor([[-math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0]])
    assert translation_error(t150, torch.tensor([[1.0, 0.0, 0.0]])).item() == pytest.approx(30.0, abs=1e-4)
    # Tiny angles keep their digits.
    tiny = torch.tensor([[1.0, 1e-7, 0.0]], dtype=torch.float64)
    assert translation_error(tiny, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)).item() == pytest.approx(
        math.degrees(1e-7), rel=1e-6
    )


def test_translation_error_failures_are_180():
    t_gt = torch.tensor([[1.0, 0.0, 0.0]]).repeat(3, 1)
    t = torch.tensor([[0.0, 0.0, 0.0], [float("nan"), 0.0, 1.0], [float("inf"), 0.0, 0.0]])
    assert translation_error(t, t_gt).tolist() == [FAILURE_ERROR] * 3


def test_pose_error_is_max_and_failure():
    R_gt = torch.eye(3).repeat(3, 1, 1)
    t_gt = torch.tensor([[1.0, 0.0, 0.0]]).repeat(3, 1)
    R = torch.stack([axis_angle([0, 1, 0], a, torch.float32) for a in (10.0, 3.0, 0.0)])
    t30 = [math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0]
    t = torch.tensor([[1.0, 0.0, 0.0], t30, [float("nan")] * 3])
    err = pose_error(R, t, R_gt, t_gt)
    torch.testing.assert_close(err, torch.tensor([10.0, 30.0, FAILURE_ERROR]), atol=1e-4, rtol=0)


# -------------------------------------------------------------------------------------------------------- summaries

ERRORS = torch.tensor([1.0, 7.0, 12.0, 18.0, 30.0])


def test_pose_accuracy_and_oanet_map_hand_case():
    acc = pose_accuracy(ERRORS)
    assert acc == pytest.approx({5: 0.2, 10: 0.4, 15: 0.6, 20: 0.8})
    m = oanet_map(ERRORS)
    assert m == pytest.approx({"mAP@5": 0.2, "mAP@10": 0.3, "mAP@20": 0.5})
    assert oanet_map(ERRORS, (15,)) == pytest.approx({"mAP@15": 0.4})


def test_accuracy_is_strict_and_nan_is_a_miss():
    assert pose_accuracy(torch.tensor([5.0, 4.999, float("nan"), 180.0]), (5,)) == {5: 0.25}
    with pytest.raises(ValueError):
        oanet_map(ERRORS, (7,))


def superglue_pose_auc(errors, thresholds):
    """SuperGlue's pose_auc (the reference definition), written out as an independent oracle."""
    errors = np.sort(np.asarray(errors, dtype=np.float64))
    recall = (np.arange(len(errors)) + 1) / len(errors)
    errors = np.r_[0.0, errors]
    recall = np.r_[0.0, recall]
    out = []
    for t in thresholds:
        last = np.searchsorted(errors, t)
        r = np.r_[recall[:last], recall[last - 1]]
        e = np.r_[errors[:last], t]
        out.append(np.trapezoid(r, x=e) / t)
    return out


def test_pose_auc_hand_case_and_superglue_oracle():
    # Sorted errors 1, 3, 6; recall 1/3, 2/3, 1. Area up to 5: 1/6 + 1 + 4/3 = 2.5 -> 0.5. Up to 10: 7 + 2/3 -> 23/30.
    auc = pose_auc(torch.tensor([6.0, 1.0, 3.0]), (5, 10))
    assert auc == pytest.approx({"AUC@5": 0.5, "AUC@10": 23 / 30})
    gen = torch.Generator().manual_seed(0)
    errs = torch.rand(200, generator=gen, dtype=torch.float64) * 30
    errs[::17] = FAILURE_ERROR
    ours = pose_auc(errs, (5, 10, 20))
    ref = superglue_pose_auc(errs.numpy(), (5, 10, 20))
    assert [ours["AUC@5"], ours["AUC@10"], ours["AUC@20"]] == pytest.approx(ref, abs=1e-12)
    # A NaN is a failure, not a NaN AUC.
    assert pose_auc(torch.tensor([1.0, 3.0, 6.0, float("nan")]), (5,))["AUC@5"] == pytest.approx(
        superglue_pose_auc([1.0, 3.0, 6.0, 180.0], (5,))[0]
    )


def test_evaluate_poses_flat_dict():
    res = evaluate_poses(ERRORS)
    expected = {
        "mAP@5": 0.2, "mAP@10": 0.3, "mAP@20": 0.5,
        "acc@5": 0.2, "acc@10": 0.4, "acc@15": 0.6, "acc@20": 0.8,
        "median_error": 12.0, "failure_rate": 0.0,
    }  # fmt: skip
    for k, v in expected.items():
        assert res[k] == pytest.approx(v), k
    assert set(res) == set(expected) | {"AUC@5", "AUC@10", "AUC@20"}
    assert all(isinstance(v, float) for v in res.values())
    assert evaluate_poses(torch.tensor([FAILURE_ERROR, 1.0]))["failure_rate"] == 0.5
    assert set(pose_auc(ERRORS, (5.0, 7.5))) == {"AUC@5", "AUC@7.5"}


# --------------------------------------------------------------------------------------------------- classification


def test_classification_hand_case_with_mask():
    # Pair 0: pred = [1, 1, 1, 0, 0, (pad)], gt = [1, 0, 1, 1, 0, (pad: gt and pred, must be ignored)].
    # TP = 2, FP = 1, FN = 1 -> P = 2/3, R = 2/3.
    # Pair 1: pred = [1, 0, 0, 0, 0, 0], gt = [1, 1, 1, 1, 0, 0] -> P = 1, R = 1/4.
    logits = torch.tensor([[2.0, 0.5, 1.0, -1.0, -3.0, 5.0], [1.0, -1.0, -1.0, -1.0, -1.0, -1.0]])
    ys = torch.tensor([[0.0, 1.0, 5e-5, 1e-5, 1e-4, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0, 1.0]])
    mask = torch.tensor([[True] * 5 + [False], [True] * 6])
    per = classification_metrics_per_pair(logits, ys, mask)
    torch.testing.assert_close(per["precision"], torch.tensor([2 / 3, 1.0]))
    torch.testing.assert_close(per["recall"], torch.tensor([2 / 3, 0.25]))
    torch.testing.assert_close(per["f_score"], torch.tensor([2 / 3, 0.4]))
    assert per["tp"].tolist() == [2, 1] and per["num_pred"].tolist() == [3, 1] and per["num_gt"].tolist() == [3, 4]
    m = classification_metrics(logits[..., None], ys[..., None], mask)  # (B, N, 1) is accepted too
    P, R = (2 / 3 + 1) / 2, (2 / 3 + 0.25) / 2
    assert m["precision"].item() == pytest.approx(P)
    assert m["recall"].item() == pytest.approx(R)
    assert m["f_score"].item() == pytest.approx(2 * P * R / (P + R))
    assert m["f_score_per_pair"].item() == pytest.approx((2 / 3 + 0.4) / 2)
    # Without the mask the padded entry is a TP of pair 0.
    assert classification_metrics_per_pair(logits, ys)["tp"].tolist() == [3, 1]


def test_classification_is_per_pair_not_pooled():
    # Pair 0: 1 prediction, correct (P = 1). Pair 1: 9 predictions, 1 correct (P = 1/9).
    # Per pair then averaged: 5/9. Pooled: 2/10.
    logits = torch.full((2, 10), -1.0)
    logits[0, 0] = 1.0
    logits[1, 1:] = 1.0
    ys = torch.ones(2, 10)
    ys[0, 0] = 0.0
    ys[1, 1] = 0.0
    m = classification_metrics(logits, ys)
    assert m["precision"].item() == pytest.approx(5 / 9)
    assert m["precision"].item() != pytest.approx(2 / 10)
    assert m["recall"].item() == pytest.approx(1.0)


def test_classification_edge_rules():
    # Pair 0: no predicted inliers -> precision 0 (recall 0). Pair 1: no ground-truth inliers -> recall 0.
    logits = torch.tensor([[-1.0, -1.0], [1.0, 1.0]])
    ys = torch.tensor([[0.0, 1.0], [1.0, 1.0]])
    per = classification_metrics_per_pair(logits, ys)
    assert per["precision"].tolist() == [0.0, 0.0]
    assert per["recall"].tolist() == [0.0, 0.0]
    assert per["f_score"].tolist() == [0.0, 0.0]
    assert not torch.isnan(classification_metrics(logits, ys)["f_score"])


def test_paper_f_score_is_harmonic_mean_of_averages():
    # The paper's OANet row: 54.55 / 86.67 / 66.96, reproduced by the "f_score" rule to the printed digits.
    P, R = 0.5455, 0.8667
    assert round(100 * 2 * P * R / (P + R), 2) == 66.96


# ------------------------------------------------------------------------------------------------ pose from E


def make_scene(n_good, n_bad=0, seed=0):
    """Noise-free correspondences of a motion; ``n_bad`` of them lie in front of camera 0 but behind camera 1."""
    gen = torch.Generator().manual_seed(seed)
    R = axis_angle([0.1, 1.0, 0.2], 12.0)
    t = torch.tensor([0.1, 0.05, -1.0], dtype=torch.float64)
    good = torch.cat([torch.rand(n_good, 2, generator=gen, dtype=torch.float64) * 2 - 1,
                      torch.rand(n_good, 1, generator=gen, dtype=torch.float64) * 2 + 4], dim=1)  # fmt: skip
    good[:, :2] *= good[:, 2:]
    bad = torch.cat([torch.rand(n_bad, 2, generator=gen, dtype=torch.float64) * 0.2 - 0.1,
                     torch.rand(n_bad, 1, generator=gen, dtype=torch.float64) * 0.3 + 0.3], dim=1)  # fmt: skip
    bad[:, :2] *= bad[:, 2:]
    X0 = torch.cat([good, bad])
    X1 = X0 @ R.T + t
    assert (X1[:n_good, 2] > 0).all() and (X1[n_good:, 2] < 0).all()
    x0, x1 = X0[:, :2] / X0[:, 2:], X1[:, :2] / X1[:, 2:]
    return x0[None], x1[None], R[None], t[None]


def test_pose_errors_from_gt_essential_is_zero():
    x0, x1, R, t = make_scene(50)
    E = essential_from_pose(R, t)
    for scale in (1.0, -3.0):
        err = pose_errors_from_essential(E * scale, x0, x1, R, t)
        assert err.shape == (1,) and err.item() < 1e-4
    err32 = pose_errors_from_essential(E.float(), x0.float(), x1.float(), R.float(), t.float()[..., None])
    assert err32.dtype == torch.float32 and err32.item() < 1e-2


def test_pose_errors_failures():
    x0, x1, R, t = make_scene(30)
    E = essential_from_pose(R, t).repeat(4, 1, 1)
    E[1, 0, 0] = float("nan")
    E[2] = 0.0
    E[3, 1, 1] = float("inf")
    err = pose_errors_from_essential(E, x0.repeat(4, 1, 1), x1.repeat(4, 1, 1), R.repeat(4, 1, 1), t.repeat(4, 1))
    assert err[0].item() < 1e-4
    assert err[1:].tolist() == [FAILURE_ERROR] * 3


def test_pose_errors_cheirality_set_mask_and_top_fraction():
    # 20 good points, 80 that vote for the twisted-pair decomposition: all of them -> wrong pose.
    x0, x1, R, t = make_scene(20, 80)
    E = essential_from_pose(R, t)
    assert pose_errors_from_essential(E, x0, x1, R, t).item() > 90
    good = torch.zeros(1, 100, dtype=torch.bool)
    good[:, :20] = True
    # mask: only the good ones are offered.
    assert pose_errors_from_essential(E, x0, x1, R, t, mask=good).item() < 1e-4
    # top 10 % by score: the 10 best-scored are good.
    scores = torch.where(good, 1.0, 0.0) + torch.linspace(0, 0.5, 100)[None]
    assert pose_errors_from_essential(E, x0, x1, R, t, top_fraction=0.1, scores=scores).item() < 1e-4
    # top 10 % of the 40 valid (the 20 good and 20 bad) = 4 points < 5: a failure, as in OANet.
    valid = torch.arange(100)[None] < 40
    err = pose_errors_from_essential(E, x0, x1, R, t, mask=valid, top_fraction=0.1, scores=scores)
    assert err.item() == FAILURE_ERROR
    assert pose_errors_from_essential(E, x0, x1, R, t, mask=valid, top_fraction=0.1, scores=scores, min_points=4) < 1e-4
    with pytest.raises(ValueError):
        pose_errors_from_essential(E, x0, x1, R, t, top_fraction=0.1)


def test_pose_errors_padding_with_nan_points():
    x0, x1, R, t = make_scene(30)
    x0 = torch.cat([x0, torch.full((1, 5, 2), float("nan"), dtype=x0.dtype)], dim=1)
    x1 = torch.cat([x1, torch.full((1, 5, 2), float("nan"), dtype=x1.dtype)], dim=1)
    mask = torch.arange(35)[None] < 30
    assert pose_errors_from_essential(essential_from_pose(R, t), x0, x1, R, t, mask=mask).item() < 1e-4


# ------------------------------------------------------------------------------------------- epipolar line distance


def test_epipolar_line_distance_is_the_mean_of_the_two_one_sided_distances():
    """F u0 = (0, -1, 2 y0): the line v = 2 y0 in image 1; F^T u1 = (0, 2, -v1): the line y = v1 / 2 in image 0. For
    y0 = 2, v1 = 7 the point of image 1 is 3 px off its line and the point of image 0 1.5 px: mean 2.25 (not the
    root of the summed squares, 3.35, nor either side alone)."""
    F = torch.tensor([[[0.0, 0, 0], [0, 0, -1], [0, 2, 0]]], dtype=torch.float64)
    kp0 = torch.tensor([[[5.0, 2.0], [1.0, 3.0]]], dtype=torch.float64)
    kp1 = torch.tensor([[[9.0, 7.0], [4.0, 6.0]]], dtype=torch.float64)
    distance = epipolar_line_distance(kp0, kp1, F)
    assert distance.shape == (1, 2)
    assert distance[0].tolist() == pytest.approx([2.25, 0.0], abs=1e-12)
    assert epipolar_line_distance(kp0, kp1, -1e-3 * F)[0].tolist() == pytest.approx([2.25, 0.0], abs=1e-12)


def test_epipolar_line_distance_at_the_epipole_is_infinite():
    """F = [e]x with e = (1, 1, 1): F u0 = e x u0 vanishes at u0 = (1, 1), whose epipolar line is undefined."""
    e = torch.tensor([1.0, 1.0, 1.0])
    F = torch.tensor([[[0.0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]]])
    kp0, kp1 = torch.tensor([[[1.0, 1.0], [2.0, 0.0]]]), torch.tensor([[[3.0, 0.0], [3.0, 0.0]]])
    distance = epipolar_line_distance(kp0, kp1, F)
    assert math.isinf(distance[0, 0].item()) and math.isfinite(distance[0, 1].item())


def test_pose_errors_of_one_unbatched_pair_and_negative_errors_are_refused() -> None:
    import math

    from kornia_fn.errors import InputError
    from kornia_fn.metrics import pose_accuracy, pose_auc, pose_error, rotation_error, translation_error

    c, s = math.cos(0.5), math.sin(0.5)
    Rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    with pytest.raises(InputError, match=r"rotation_error: R must have shape \(B, 3, 3\), got \(3, 3\); for one "
                                         r"pair add a batch dimension"):
        rotation_error(Rz, torch.eye(3))  # would be read as three pairs of 3-vectors
    with pytest.raises(InputError, match=r"translation_error: t must have shape \(B, 3\) or \(B, 3, 1\), got \(3,\)"):
        translation_error(torch.tensor([1.0, 0.0, 0.0]), torch.tensor([1.0, 0.0, 0.0]))
    with pytest.raises(InputError, match=r"R_gt must have shape \(B, 3, 3\) with B = 2, got \(3, 3, 3\)"):
        pose_error(Rz.expand(2, 3, 3), torch.ones(2, 3), torch.eye(3).expand(3, 3, 3), torch.ones(2, 3))
    assert rotation_error(Rz[None], torch.eye(3)[None]).tolist() == pytest.approx([math.degrees(0.5)])
    for metric in (pose_auc, pose_accuracy):
        with pytest.raises(InputError, match="never negative; got 1 negative, e.g. -5"):
            metric(torch.tensor([-5.0, 1.0]))
