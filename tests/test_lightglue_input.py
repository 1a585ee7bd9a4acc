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


@pytest.fixture(scope="module")
def lightglue_raw():
    """KF.LightGlue's own output dict beside the keypoints it was given: ``matches`` / ``scores`` lists, one per pair."""
    import kornia.feature as KF

    torch.manual_seed(1)
    glue = KF.LightGlue(features=None, input_dim=64, descriptor_dim=64, n_layers=1, num_heads=2,
                        filter_threshold=0.0, depth_confidence=-1, width_confidence=-1).eval()
    kp0, kp1 = torch.rand(2, 200, 2) * 400, torch.rand(2, 220, 2) * 400
    size = torch.tensor([[640, 480], [640, 480]])
    with torch.inference_mode():
        out = glue({"image0": {"keypoints": kp0, "descriptors": torch.randn(2, 200, 64), "image_size": size},
                    "image1": {"keypoints": kp1, "descriptors": torch.randn(2, 220, 64), "image_size": size}})
    return {**out, "keypoints0": kp0, "keypoints1": kp1}


K_PIXELS = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def test_raw_lightglue_output_equals_the_hand_indexed_matches(lightglue_raw):
    fn = FNFilter(pretrained="any", robust=None)
    raw = {**lightglue_raw, "K0": K_PIXELS, "K1": K_PIXELS}
    kp0, kp1, matches = lightglue_raw["keypoints0"], lightglue_raw["keypoints1"], lightglue_raw["matches"]
    assert [m.shape[0] for m in matches] != [0, 0]
    glued = {"keypoints0": torch.cat([kp0[b, m[:, 0]] for b, m in enumerate(matches)]),
             "keypoints1": torch.cat([kp1[b, m[:, 1]] for b, m in enumerate(matches)]),
             "batch_indexes": torch.cat([torch.full((len(m),), b) for b, m in enumerate(matches)]),
             "K0": K_PIXELS, "K1": K_PIXELS}
    with torch.inference_mode():
        out, expected = fn(raw), fn(glued)
    assert out["weights"].shape == (sum(len(m) for m in matches),)  # one value per match, in the matches' order
    torch.testing.assert_close(out["weights"], expected["weights"])
    torch.testing.assert_close(out["E"], expected["E"], equal_nan=True)
    # one pair, its keypoints (N, 2) and its index pairs (M, 2): the unbatched layout
    one = {"keypoints0": kp0[1], "keypoints1": kp1[1], "matches": matches[1], "K0": K_PIXELS, "K1": K_PIXELS}
    with torch.inference_mode():
        single = fn(one)
    assert single["weights"].shape == (len(matches[1]),)
    # one pair against the same pair padded in a batch of two: other matrix shapes, other float32 sums
    torch.testing.assert_close(single["weights"], expected["weights"][glued["batch_indexes"] == 1], atol=1e-4, rtol=1e-4)


def test_bad_index_matches_are_named(lightglue_raw):
    fn = FNFilter(pretrained="any")
    kp0, kp1 = lightglue_raw["keypoints0"][0], lightglue_raw["keypoints1"][0]
    base = {"keypoints0": kp0, "keypoints1": kp1, "K0": K_PIXELS, "K1": K_PIXELS}
    with pytest.raises(InputError, match=r"matches\[:, 1\] indexes keypoints1, which holds 220"):
        fn({**base, "matches": torch.tensor([[0, 0], [1, 220]])})
    with pytest.raises(InputError, match="integer indexes"):
        fn({**base, "matches": torch.tensor([[0.0, 0.0]])})
    with pytest.raises(InputError, match="not both"):
        fn({**base, "matches": torch.tensor([[0, 0]]), "batch_indexes": torch.tensor([0])})
    with pytest.raises(InputError, match="1 pairs for keypoints of 2 pairs"):
        fn({**base, "keypoints0": lightglue_raw["keypoints0"], "keypoints1": lightglue_raw["keypoints1"],
            "matches": [torch.tensor([[0, 0]])]})


def test_lightglue_scores_passed_as_ratio_are_refused(lightglue_matches):
    K = K_PIXELS
    data = {**lightglue_matches, "K0": K, "K1": K, "mutual": torch.ones_like(lightglue_matches["scores"])}
    with pytest.raises(InputError, match="LightGlue gives no Lowe ratio"):
        FNFilter(pretrained="sift")({**data, "ratio": lightglue_matches["scores"]})
    with pytest.raises(InputError, match=r"'ratio' must be Lowe's ratio.*got values in \[0, 7"):  # distances
        data.pop("scores")
        FNFilter(pretrained="sift")({**data, "ratio": torch.linspace(0, 7, len(data["mutual"]))})


def test_numpy_arrays_are_converted_and_tensors_come_back(lightglue_matches):
    fn = FNFilter(pretrained="any", robust=None)
    data = {"keypoints0": lightglue_matches["keypoints0"].double(), "keypoints1": lightglue_matches["keypoints1"].double(),
            "K0": K_PIXELS.double(), "K1": K_PIXELS.double()}
    with torch.inference_mode():
        expected = fn(data)
        out = fn({key: value.numpy() for key, value in data.items()})
    assert isinstance(out["weights"], torch.Tensor) and out["weights"].dtype == torch.float64
    torch.testing.assert_close(out["weights"], expected["weights"])
    torch.testing.assert_close(out["R"], expected["R"])


def test_descriptor_matcher_confidence_is_one_minus_the_ratio_for_sift():
    import kornia.feature as KF

    from kornia_fn.matching import match_nn_ratio

    torch.manual_seed(2)
    desc0, desc1 = torch.randn(300, 128), torch.randn(320, 128)
    dists, idxs = KF.DescriptorMatcher("snn", th=1.0)(desc0, desc1)
    confidence = 1 - dists[:, 0]  # what KF.LocalFeatureMatcher returns as 'confidence'
    _, ours_ratio, ours_mutual = match_nn_ratio(desc0, desc1)
    torch.testing.assert_close(1 - confidence, ours_ratio[idxs[:, 0]], atol=1e-5, rtol=0)
    kp0, kp1 = torch.rand(300, 2) * 480, torch.rand(320, 2) * 480
    data = {"keypoints0": kp0[idxs[:, 0]], "keypoints1": kp1[idxs[:, 1]], "K0": K_PIXELS, "K1": K_PIXELS,
            "confidence": confidence}
    with pytest.raises(InputError, match=r"data\['ratio'\] = 1 - data\['confidence'\]"):
        FNFilter(pretrained="sift")(data)
    data["ratio"] = 1 - data["confidence"]  # the documented line
    data["mutual"] = ours_mutual[idxs[:, 0]].float()
    with torch.inference_mode():
        assert FNFilter(pretrained="sift")(data)["weights"].shape == (len(idxs),)
