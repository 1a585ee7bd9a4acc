"""Kornia / OpenCV matches to FNFilter (kornia_fn/matching.py), checked on random LoFTR and on real images.

The real images are the Middlebury temple sparse ring (Seitz, Curless, Diebel, Scharstein, Szeliski, CVPR 2006)
from ``tests/data/temple``: SIFT nearest-neighbour matches on a neighbouring pair, labelled by the ground-truth
epipolar geometry, must hold a meaningful share of inliers. That checks the reader, the normalization with ``K``
(downscaled), the keypoint coordinates and the pose conventions together.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
import kornia.feature as KF

from kornia_fn import FNFilter, InputError
from kornia_fn.geometry import essential_from_pose, normalize_keypoints, symmetric_epipolar_distance
from kornia_fn.geometry import ground_truth_motion
from kornia_fn.io import read_middlebury_par, scale_intrinsics
from kornia_fn.matching import (
    approximate_intrinsics,
    concat_matches,
    descriptor_distances,
    match_nn_ratio,
    matches_from_descriptor_matcher,
    matches_from_features,
    mutual_nn_matches,
    opencv_sift_matches,
    sift_features,
    sift_matches,
)
from kornia_fn.metrics import pose_error, rotation_error
from conftest import TEMPLE
from kornia_fn.ransac import relative_pose as robust_relative_pose

TINY = dict(channels=16, clusters=4, depth=2, level2_blocks=1)
SCALE = 0.5  # 640 x 480 -> 320 x 240 keeps the tests fast


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# --- nearest neighbours, ratio, mutual ------------------------------------------------------------------------------


def test_match_nn_ratio_against_brute_force() -> None:
    g = torch.Generator().manual_seed(0)
    d0, d1 = torch.rand(40, 16, generator=g), torch.rand(55, 16, generator=g)
    idxs, ratio, mutual = match_nn_ratio(d0, d1)
    assert idxs.shape == (40, 2) and ratio.shape == mutual.shape == (40,) and mutual.dtype == torch.bool
    assert idxs[:, 0].tolist() == list(range(40))  # every keypoint of image 0, nothing filtered
    for i in range(40):
        dist = ((d0[i] - d1) ** 2).sum(1).sqrt()
        order = dist.argsort()
        assert idxs[i, 1] == order[0]
        assert ratio[i].item() == pytest.approx((dist[order[0]] / dist[order[1]]).item(), rel=1e-4)
        back = ((d1[order[0]] - d0) ** 2).sum(1).argmin()
        assert bool(mutual[i]) == (back.item() == i)
    # Mutual NN agree with Kornia's own mutual matcher.
    _, mnn = KF.match_mnn(d0, d1)
    assert sorted(map(tuple, idxs[mutual].tolist())) == sorted(map(tuple, mnn.tolist()))


def test_descriptor_distances_of_byte_descriptors_are_exact_and_cdists() -> None:
    """OpenCV SIFT's descriptors are whole numbers in [0, 255] (norm about 512): the integer route gives exactly
    torch.cdist's values there, and the square roots of the exact squared distances for any byte values."""
    g = torch.Generator().manual_seed(3)
    for n0, n1, dim in ((26, 1, 1), (1, 40, 3), (300, 257, 128)):
        raw0, raw1 = torch.rand(n0, dim, generator=g), torch.rand(n1, dim, generator=g)
        sift0 = (raw0 / raw0.norm(dim=1, keepdim=True) * 512).round().clamp(max=255)
        sift1 = (raw1 / raw1.norm(dim=1, keepdim=True) * 512).round().clamp(max=255)
        assert torch.equal(descriptor_distances(sift0, sift1), torch.cdist(sift0[None], sift1[None])[0])
        byte0 = torch.randint(0, 256, (n0, dim), generator=g).float()
        byte1 = torch.randint(0, 256, (n1, dim), generator=g).float()
        squared = ((byte0.long()[:, None] - byte1.long()[None]) ** 2).sum(-1)  # by hand, in int64
        assert torch.equal(descriptor_distances(byte0, byte1), squared.float().sqrt())
    # Other descriptors (fractions, negatives, above 255) go through torch.cdist itself.
    for d0, d1 in ((torch.rand(20, 8, generator=g), torch.rand(9, 8, generator=g)),
                   (torch.randint(0, 300, (20, 8), generator=g).float(), torch.randint(0, 3, (9, 8)).float() - 1)):
        assert torch.equal(descriptor_distances(d0, d1), torch.cdist(d0[None], d1[None])[0])
    with pytest.raises(InputError, match=r"descriptor_distances: descriptors of 8 \(desc0\) and 4 \(desc1\)"):
        descriptor_distances(torch.rand(3, 8), torch.rand(3, 4))
    with pytest.raises(InputError, match="match_nn_ratio: desc1 must be a real-valued tensor of descriptors, got"):
        match_nn_ratio(torch.rand(3, 8), torch.rand(3, 8) > 0.5)
    with pytest.raises(InputError, match="desc0 must be a real-valued tensor of descriptors, got ndarray"):
        match_nn_ratio(np.zeros((3, 8)), torch.rand(3, 8))


def test_uint8_descriptors_match_as_their_float_values() -> None:
    """COLMAP keeps SIFT descriptors as uint8: they match as the same whole numbers in float32 would."""
    g = torch.Generator().manual_seed(4)
    d0 = torch.randint(0, 256, (60, 128), generator=g, dtype=torch.uint8)
    d1 = torch.randint(0, 256, (70, 128), generator=g, dtype=torch.uint8)
    for got, expected in zip(match_nn_ratio(d0, d1), match_nn_ratio(d0.float(), d1.float())):
        assert torch.equal(got, expected)
    assert descriptor_distances(d0, d1).dtype == torch.float32


def test_match_nn_ratio_edge_cases() -> None:
    idxs, ratio, mutual = match_nn_ratio(torch.rand(0, 8), torch.rand(5, 8))
    assert idxs.shape == (0, 2) and ratio.shape == (0,) and mutual.shape == (0,)
    idxs, ratio, mutual = match_nn_ratio(torch.rand(3, 8), torch.rand(1, 8))
    assert idxs[:, 1].tolist() == [0, 0, 0] and ratio.tolist() == [1.0, 1.0, 1.0]
    d = torch.rand(4, 8)
    _, ratio, mutual = match_nn_ratio(d, d)
    assert bool(mutual.all()) and float(ratio.max()) < 1e-3


def test_matches_from_descriptor_matcher_snn_and_smnn() -> None:
    g = torch.Generator().manual_seed(1)
    centers0, centers1 = torch.rand(1, 30, 2, generator=g) * 100, torch.rand(1, 35, 2, generator=g) * 100
    lafs0 = KF.laf_from_center_scale_ori(centers0, torch.ones(1, 30, 1, 1))
    lafs1 = KF.laf_from_center_scale_ori(centers1, torch.ones(1, 35, 1, 1))
    d0, d1 = torch.rand(30, 8, generator=g), torch.rand(35, 8, generator=g)
    dists, idxs = KF.DescriptorMatcher("snn", 0.95)(d0, d1)
    m = matches_from_descriptor_matcher(lafs0, lafs1, idxs, dists)
    assert set(m) == {"keypoints0", "keypoints1", "batch_indexes", "ratio"}
    torch.testing.assert_close(m["keypoints0"], centers0[0, idxs[:, 0]])
    torch.testing.assert_close(m["keypoints1"], centers1[0, idxs[:, 1]])
    torch.testing.assert_close(m["ratio"], dists[:, 0])
    assert m["batch_indexes"].dtype == torch.long and not bool(m["batch_indexes"].any())
    dists, idxs = KF.match_smnn(d0, d1, 0.99)
    m = matches_from_descriptor_matcher(lafs0, lafs1, idxs, dists, mutual=True)
    assert m["mutual"].tolist() == [1.0] * idxs.shape[0]
    with pytest.raises(Exception, match="outside the LAFs"):
        matches_from_descriptor_matcher(lafs0, lafs1, torch.tensor([[0, 99]]))


def test_concat_matches_and_fnfilter_batch_contract() -> None:
    g = torch.Generator().manual_seed(2)

    def pair(n: int) -> dict[str, torch.Tensor]:
        return matches_from_features(torch.rand(n, 2, generator=g) * 300, torch.rand(n, 16, generator=g),
                                     torch.rand(n + 3, 2, generator=g) * 300, torch.rand(n + 3, 16, generator=g))

    a, b, c = pair(60), pair(5), pair(40)
    batch = concat_matches([a, b, c])
    assert batch["batch_indexes"].tolist() == [0] * 60 + [1] * 5 + [2] * 40
    fn = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
    with torch.no_grad():  # every match supports the fit, so a pair is valid exactly when it has 8 matches
        for stage in fn.model.stages:
            stage.head.bias.fill_(5.0)
    K = approximate_intrinsics(240, 320)
    with torch.inference_mode():
        out = fn({**batch, "K0": K.expand(3, 3, 3), "K1": K.expand(3, 3, 3)})
        alone = fn({"keypoints0": a["keypoints0"], "keypoints1": a["keypoints1"], "K0": K, "K1": K,
                    "ratio": a["ratio"], "mutual": a["mutual"]})
    assert out["weights"].shape == out["inliers"].shape == (105,)
    assert out["valid"].tolist() == [True, False, True]  # 5 matches: too few for the eight-point
    assert not bool(out["weights"][60:65].any()) and not bool(out["inliers"][60:65].any())
    assert bool(out["E"][1].isnan().all()) and bool(out["E"][[0, 2]].isfinite().all())
    torch.testing.assert_close(out["logits"][:60], alone["logits"], atol=1e-4, rtol=1e-3)  # padding: float32 rounding
    with pytest.raises(KeyError, match="has no \\['mutual'\\]"):
        fn({**{k: v for k, v in batch.items() if k != "mutual"}, "K0": K.expand(3, 3, 3), "K1": K.expand(3, 3, 3)})


def test_approximate_intrinsics() -> None:
    K = approximate_intrinsics(480, 640)
    assert K[0, 0] == K[1, 1] == pytest.approx(1.2 * 640)
    assert (K[0, 2].item(), K[1, 2].item()) == (319.5, 239.5)
    K = approximate_intrinsics(1000, 750, fov_deg=60.0, dtype=torch.float64)
    assert K.dtype == torch.float64 and K[0, 0].item() == pytest.approx(500 / math.tan(math.radians(30)))
    for bad, message in ((dict(height=0, width=5), "image size must be positive"),
                         (dict(height=math.nan, width=5), "image size must be positive, got nan x 5"),
                         (dict(height=5, width=5, fov_deg=180.0), "fov_deg must lie in"),
                         (dict(height=5, width=5, focal_factor=0), "focal_factor must be positive"),
                         (dict(height=5, width=5, focal_factor=math.inf), "focal_factor must be positive and finite"),
                         (dict(height=5, width=5, focal_factor=math.nan), "focal_factor must be positive and finite"),
                         (dict(height=5, width=6, dtype=torch.long), "dtype must be floating point")):
        with pytest.raises(ValueError, match=message):
            approximate_intrinsics(**bad)


# --- LoFTR (random weights, offline) -> FNFilter ---------------------------------------------------------------------


def test_loftr_random_weights_through_fnfilter() -> None:
    """A LoFTR matching dict over two image pairs goes through FNFilter; outputs align with batch_indexes."""
    torch.manual_seed(0)
    config = copy.deepcopy(KF.loftr.loftr.default_cfg)
    config["match_coarse"]["thr"] = 0.0  # random weights are never confident: keep every mutual coarse match
    loftr = KF.LoFTR(pretrained=None, config=config).eval()
    image = torch.rand(1, 1, 120, 160)
    with torch.inference_mode():
        # Pair 0: an image with itself (many matches); pair 1: with another random image.
        matches = loftr({"image0": torch.cat([image, image]), "image1": torch.cat([image, torch.rand(1, 1, 120, 160)])})
    assert {"keypoints0", "keypoints1", "confidence", "batch_indexes"} <= set(matches)
    counts = torch.bincount(matches["batch_indexes"], minlength=2)
    assert counts[0] >= 8
    # Keep at most 5 matches of pair 1, so that its pair is certainly too small.
    keep = (matches["batch_indexes"] == 0) | (torch.cumsum(matches["batch_indexes"] == 1, 0) <= 5)
    matches = {k: v[keep] for k, v in matches.items()}
    K = approximate_intrinsics(120, 160)
    fn = FNFilter(side_info=("confidence",), **TINY).eval()
    with torch.inference_mode():
        out = fn({**matches, "K0": K.expand(2, 3, 3), "K1": K.expand(2, 3, 3)})  # confidence is read from the dict
        pair0 = matches["batch_indexes"] == 0
        alone = fn({"keypoints0": matches["keypoints0"][pair0], "keypoints1": matches["keypoints1"][pair0], "K0": K,
                    "K1": K, "confidence": matches["confidence"][pair0]})
    m = matches["keypoints0"].shape[0]
    assert out["logits"].shape == out["weights"].shape == out["inliers"].shape == (m,)
    assert out["E"].shape == (2, 3, 3) and out["R"].shape == (2, 3, 3) and out["t"].shape == (2, 3, 1)
    assert out["valid"].tolist() == [True, False]
    assert not bool(out["weights"][~pair0].any()) and not bool(out["inliers"][~pair0].any())
    torch.testing.assert_close(out["logits"][pair0], alone["logits"], atol=1e-4, rtol=1e-3)
    assert bool(((out["weights"] >= 0) & (out["weights"] < 1)).all())


# --- SIFT on the real temple -----------------------------------------------------------------------------------------


def _temple_pair():
    """The first neighbouring pair (relative rotation about 23 degrees) of the par file, at half size."""
    import cv2

    cams = read_middlebury_par(TEMPLE / "templeSR_par.txt")
    names = list(cams)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            R, t = ground_truth_motion(cams[a].R, cams[a].t, cams[b].R, cams[b].t)
            angle = float(rotation_error(R[None], torch.eye(3, dtype=R.dtype)[None]))
            if 15 < angle < 30:
                images = [cv2.resize(cv2.imread(str(TEMPLE / n), cv2.IMREAD_GRAYSCALE), None, fx=SCALE, fy=SCALE,
                                     interpolation=cv2.INTER_AREA) for n in (a, b)]
                Ks = [scale_intrinsics(cams[n].K, SCALE, SCALE) for n in (a, b)]
                return images, Ks, R, t, angle
    raise AssertionError("no neighbouring pair in the par file")


def _labels(matches, Ks, R, t):
    x0 = normalize_keypoints(matches["keypoints0"].double()[None], Ks[0][None])
    x1 = normalize_keypoints(matches["keypoints1"].double()[None], Ks[1][None])
    E = essential_from_pose(R[None], t[None])
    ys = symmetric_epipolar_distance(x0, x1, E)[0]
    # Baseline: the same keypoints with their partners shuffled (wrong matches, right geometry).
    perm = torch.randperm(x1.shape[1], generator=torch.Generator().manual_seed(0))
    ys_shuffled = symmetric_epipolar_distance(x0, x1[:, perm], E)[0]
    return x0, x1, ys, ys_shuffled


@pytest.mark.parametrize("features", ["opencv", "kornia"])
def test_sift_on_temple_neighbours_hits_the_ground_truth_geometry(features: str) -> None:
    images, Ks, R, t, angle = _temple_pair()
    assert 20 < angle < 26
    if features == "opencv":
        matches = opencv_sift_matches(images[0], images[1], num_features=2000)
    else:
        tensors = [torch.from_numpy(image).float()[None, None] / 255.0 for image in images]
        with torch.inference_mode():
            matches = sift_matches(tensors[0], tensors[1], num_features=2000)
    n = matches["keypoints0"].shape[0]
    assert n > 200
    assert set(matches) == {"keypoints0", "keypoints1", "batch_indexes", "ratio", "mutual", "idxs"}
    assert matches["ratio"].shape == matches["mutual"].shape == (n,)
    assert bool(((matches["ratio"] >= 0) & (matches["ratio"] <= 1)).all())
    assert set(matches["mutual"].unique().tolist()) <= {0.0, 1.0}
    x0, x1, ys, ys_shuffled = _labels(matches, Ks, R, t)
    share = float((ys < 1e-4).double().mean())
    share_shuffled = float((ys_shuffled < 1e-4).double().mean())
    # Measured: ~21 % (OpenCV) and ~33 % (Kornia) of all NN matches; shuffled partners ~3 %.
    assert share > 0.05 and share > 3 * share_shuffled, (share, share_shuffled)
    # Ratio and mutual are informative: the matches they keep are much cleaner.
    good = (matches["ratio"] < 0.8) & (matches["mutual"] > 0)
    assert float((ys[good] < 1e-4).double().mean()) > max(0.5, share)
    # RANSAC on those recovers the ground-truth pose: coordinates, normalization and conventions agree.
    fit = robust_relative_pose(x0, x1, "ransac", good[None], protocol="paper")
    assert bool(fit.valid[0])
    assert float(pose_error(fit.R, fit.t, R[None], t[None].reshape(1, 3))[0]) < 5.0


def test_sift_features_reuse_one_module_and_fnfilter_one_liner() -> None:
    images, Ks, R, t, _ = _temple_pair()
    feature = KF.SIFTFeature(300, descriptor_backend="pyramid")
    tensors = [torch.from_numpy(image).float()[None, None] / 255.0 for image in images]
    with torch.inference_mode():
        kp, desc = sift_features(tensors[0], feature=feature)
        matches = sift_matches(tensors[0], tensors[1], feature=feature)
        fn = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
        out = fn({**matches, "K0": Ks[0].float(), "K1": Ks[1].float()})
    assert kp.shape[0] == desc.shape[0] <= 300 and bool((kp >= 0).all())
    torch.testing.assert_close(matches["keypoints0"], kp)
    assert out["weights"].shape == (kp.shape[0],) and out["valid"].tolist() == [True]


def test_opencv_sift_matches_accepts_bgr_and_float() -> None:
    rng = np.random.default_rng(0)
    gray = (rng.random((96, 128)) * 255).astype(np.uint8)
    bgr = np.repeat(gray[..., None], 3, axis=2)
    a = opencv_sift_matches(gray, gray[:, ::-1].copy(), num_features=100)
    b = opencv_sift_matches(bgr, bgr[:, ::-1].copy(), num_features=100)
    c = opencv_sift_matches(gray / 255.0, gray[:, ::-1] / 255.0, num_features=100)
    torch.testing.assert_close(a["keypoints0"], b["keypoints0"])
    assert a["keypoints0"].shape == c["keypoints0"].shape
    assert a["keypoints0"].dtype == torch.float32 and a["batch_indexes"].dtype == torch.long
    with pytest.raises(ValueError, match="image"):
        opencv_sift_matches(np.zeros((2, 3, 5, 5)), gray)


def test_match_nn_ratio_equals_kornias_matchers() -> None:
    """match_nn_ratio is Kornia's match_nn / match_snn(th=1) / match_mnn on one distance matrix: same results."""
    g = torch.Generator().manual_seed(1)
    for n0, n1 in ((30, 45), (300, 200)):  # below and above kornia's 25-row switch to squared distances
        d0, d1 = torch.rand(n0, 32, generator=g), torch.rand(n1, 32, generator=g)
        idxs, ratio, mutual = match_nn_ratio(d0, d1)
        _, nn = KF.match_nn(d0, d1)
        snn_ratio, snn = KF.match_snn(d0, d1, th=1.0)
        _, mnn = KF.match_mnn(d0, d1)
        assert torch.equal(idxs, nn) and torch.equal(snn, nn)  # every row has a ratio here
        torch.testing.assert_close(ratio, snn_ratio[:, 0], rtol=1e-6, atol=0)
        assert sorted(map(tuple, idxs[mutual].tolist())) == sorted(map(tuple, mnn.tolist())) and len(mnn) > 0


# 1300 rows: the float route's column minima run over row blocks; 300 x 1500: the byte route's keys too (whole
# numbers take it, halves the float route)
@pytest.mark.parametrize("n0, n1", [(40, 30), (1300, 60), (300, 1500)])
@pytest.mark.parametrize("step", [1.0, 0.5])
def test_match_nn_ratio_with_ties_and_duplicates_equals_kornias_matchers(n0, n1, step) -> None:
    """Descriptors of few distinct values: duplicates in both images, tied nearest neighbours, distances 0 / 0.
    Ties go to the lower index, as in match_nn / match_mnn; a row whose two nearest are at 0 keeps ratio 1."""
    g = torch.Generator().manual_seed(2)
    d0 = torch.randint(0, 3, (n0, 2), generator=g).float() * step
    d1 = torch.randint(0, 3, (n1, 2), generator=g).float() * step
    idxs, ratio, mutual = match_nn_ratio(d0, d1)
    _, nn = KF.match_nn(d0, d1)
    snn_ratio, snn = KF.match_snn(d0, d1, th=1.0)
    _, mnn = KF.match_mnn(d0, d1)
    assert torch.equal(idxs, nn)
    expected = torch.ones(n0)
    expected[snn[:, 0]] = snn_ratio[:, 0]
    assert torch.equal(ratio, expected)
    assert sorted(map(tuple, idxs[mutual].tolist())) == sorted(map(tuple, mnn.tolist()))
    # The facts behind it, by hand: each row's match is the first column at its smallest distance, each mutual
    # pair's row the first row at its column's smallest distance (each column once), and a row with an exact
    # duplicate twice in image 1 (0 / 0) has ratio 1.
    dist = torch.cdist(d0, d1)
    assert torch.equal(idxs[:, 1], (dist == dist.min(dim=1, keepdim=True).values).float().argmax(dim=1))
    first_row = (dist == dist.min(dim=0, keepdim=True).values).float().argmax(dim=0)
    assert torch.equal(first_row[idxs[mutual, 1]], idxs[mutual, 0])
    assert idxs[mutual, 1].unique().numel() == int(mutual.sum())
    assert not bool((first_row[idxs[~mutual, 1]] == idxs[~mutual, 0]).any())
    doubled = (dist == 0).sum(dim=1) >= 2
    assert bool(doubled.any()) and bool((ratio[doubled] == 1).all())


@pytest.mark.parametrize("n0, n1", [(300, 1), (300, 2), (2100, 70)])
def test_match_nn_ratio_of_byte_descriptors_equals_kornias_matchers(n0, n1) -> None:
    """OpenCV-SIFT-like descriptors (whole numbers in [0, 255]) take the keyed integer route: the matches, ratios
    and mutual flags of Kornia's matchers on torch.cdist's matrix, with one or two columns and over many blocks."""
    g = torch.Generator().manual_seed(3)
    d0, d1 = torch.randint(0, 256, (n0, 128), generator=g).float(), torch.randint(0, 256, (n1, 128), generator=g).float()
    d0[5] = d1[0]  # a distance 0
    idxs, ratio, mutual = match_nn_ratio(d0, d1)
    dist = torch.cdist(d0[None], d1[None])[0]
    _, nn = KF.match_nn(d0, d1, dist)
    _, mnn = KF.match_mnn(d0, d1, dist)
    assert torch.equal(idxs, nn) and idxs[5, 1] == 0
    assert sorted(map(tuple, idxs[mutual].tolist())) == sorted(map(tuple, mnn.tolist()))
    if n1 == 1:
        assert torch.equal(ratio, torch.ones(n0))
    else:
        snn_ratio, _ = KF.match_snn(d0, d1, th=1.0, dm=dist)
        assert torch.equal(ratio, snn_ratio[:, 0]) and ratio[5] == 0


def test_match_nn_ratio_refuses_non_finite_descriptors() -> None:
    d = torch.rand(6, 8)
    bad = d.clone()
    bad[[1, 4], 2] = float("nan")
    with pytest.raises(ValueError, match=r"desc1 holds NaN or infinite values in row\(s\) \[1, 4\] of 6"):
        match_nn_ratio(d, bad)
    bad[1, 2] = float("inf")
    with pytest.raises(ValueError, match=r"desc0 holds NaN or infinite values in row\(s\) \[1, 4\]"):
        match_nn_ratio(bad, d)


def test_half_precision_descriptors_match_as_float32_and_overflowing_distances_are_refused() -> None:
    """SIFT's squared norms (about 512^2) overflow float16: the distances are computed in float32, the matches
    those of the float32 descriptors; distances that overflow float32 itself are an error, never inf / NaN."""
    g = torch.Generator().manual_seed(0)
    d0, d1 = torch.randint(0, 256, (300, 128), generator=g).float(), torch.randint(0, 256, (310, 128), generator=g).float()
    idxs, ratio, mutual = match_nn_ratio(d0, d1)
    for dtype in (torch.float16, torch.bfloat16):
        half = match_nn_ratio(d0.to(dtype), d1.to(dtype))
        assert torch.equal(half[0], idxs) and torch.equal(half[2], mutual)
        torch.testing.assert_close(half[1], ratio)
        distances = descriptor_distances(d0.to(dtype), d1.to(dtype))
        assert distances.dtype == torch.float32 and bool(torch.isfinite(distances).all())
    for function in (match_nn_ratio, descriptor_distances):
        with pytest.raises(InputError, match="distances overflow torch.float32"):
            function(d0 * 1e20, d1)


def test_the_matchers_name_bad_keypoints_and_descriptors() -> None:
    kp0, kp1, d0, d1 = torch.rand(50, 2) * 100, torch.rand(40, 2) * 100, torch.rand(50, 16), torch.rand(40, 16)
    for matcher in (matches_from_features, mutual_nn_matches):
        name = matcher.__name__
        cases = {f"{name}: keypoints0 must be a floating-point tensor": (kp0.long(), d0, kp1, d1),
                 f"{name}: keypoints1 must be \\(N, 2\\) pixel positions": (kp0, d0, torch.rand(40, 3), d1),
                 f"{name}: 49 keypoints0 but 50 descriptors0": (kp0[:49], d0, kp1, d1),
                 f"{name}: descriptors of 16 \\(descriptors0\\) and 8 \\(descriptors1\\)": (kp0, d0, kp1, d1[:, :8]),
                 f"{name}: descriptors0 must be \\(N, D\\)": (kp0, d0[:, None], kp1, d1),
                 f"{name}: descriptors1 must be a real-valued tensor of descriptors, got torch.complex64":
                     (kp0, d0, kp1, d1.to(torch.complex64)),
                 f"{name}: descriptors0 must be a real-valued tensor of descriptors, got ndarray":
                     (kp0, d0.numpy(), kp1, d1)}
        for message, arguments in cases.items():
            with pytest.raises(InputError, match=message):
                matcher(*arguments)
    with pytest.raises(InputError, match="match_nn_ratio: desc0 must be \\(N, D\\)"):
        match_nn_ratio(torch.rand(5), torch.rand(4, 5))


def test_byte_valued_descriptors_that_need_a_gradient_keep_it() -> None:
    g = torch.Generator().manual_seed(1)
    d0 = torch.randint(0, 256, (40, 8), generator=g).float().requires_grad_()
    d1 = torch.randint(0, 256, (30, 8), generator=g).float()
    distances = descriptor_distances(d0, d1)
    assert distances.requires_grad
    distances.sum().backward()
    assert d0.grad is not None and bool(torch.isfinite(d0.grad).all())
    with torch.no_grad():
        torch.testing.assert_close(descriptor_distances(d0, d1), distances.detach())
