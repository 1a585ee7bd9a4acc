"""FNFilter at its boundary: every integer index dtype, 16-bit keypoints, degenerate and non-finite pairs, side
inputs that mean something else, and the named shipped weights."""

import copy

import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn import FNFilter, FNNet, fn_filter
from kornia_fn.errors import InputError, InputKeyError, InputTypeError
from kornia_fn.metrics import pose_error
from kornia_fn.pretrained import PRETRAINED_WEIGHTS, save_checkpoint


def views(g, **extra):
    return {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"], **extra}


@pytest.fixture
def fn():
    torch.manual_seed(0)
    return FNFilter(**TINY).eval()


def _flat(batch=2, n=30):
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, outliers=0.3)
    return {"keypoints0": g["kp0"].reshape(-1, 2), "keypoints1": g["kp1"].reshape(-1, 2),
            "batch_indexes": torch.arange(batch).repeat_interleave(n), "K0": g["K"], "K1": g["K"]}


@pytest.mark.parametrize("dtype", [torch.int32, torch.int16, torch.int8, torch.uint8])
def test_every_integer_dtype_of_batch_indexes_gives_the_int64_result(fn, dtype):
    data = _flat()
    reference = fn(data)
    out = fn({**data, "batch_indexes": data["batch_indexes"].to(dtype)})
    assert torch.equal(out["logits"], reference["logits"]) and torch.equal(out["valid"], reference["valid"])


def test_bool_batch_indexes_are_refused(fn):
    data = _flat()
    with pytest.raises(TypeError, match="batch_indexes must be an integer tensor.*torch.bool"):
        fn({**data, "batch_indexes": data["batch_indexes"].bool()})


def test_a_gap_in_batch_indexes_with_one_camera_is_an_error_and_with_batched_cameras_an_invalid_pair(fn):
    data = _flat(batch=2)
    data["batch_indexes"] = data["batch_indexes"] * 3  # pairs 0 and 3: 1 and 2 hold no match
    K = data["K0"][0]
    with pytest.raises(ValueError, match=r"pair\(s\) \[1, 2\] have no match"):
        fn({**data, "K0": K, "K1": K})
    out = fn({**data, "K0": K.expand(4, 3, 3), "K1": K.expand(4, 3, 3)})
    assert out["valid"].tolist() == [True, False, False, True]


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_16_bit_keypoints_run_and_come_back_in_their_dtype(fn, dtype):
    g = make_two_view(batch=2, n=50, dtype=torch.float32, outliers=0.3)
    reference = fn(views(g))
    out = fn({"keypoints0": g["kp0"].to(dtype), "keypoints1": g["kp1"].to(dtype), "K0": g["K"].to(dtype), "K1": g["K"].to(dtype)})
    assert out["logits"].dtype == out["E"].dtype == out["R"].dtype == dtype
    assert out["valid"].all()
    # 16-bit pixels are rounded (up to 0.25 px at 600 px): the logits move a little, not the result.
    assert (out["inliers"] == reference["inliers"]).float().mean() > 0.9


def test_identical_points_are_not_a_valid_pose(fn):
    g = make_two_view(batch=1, n=60, dtype=torch.float32)
    same = {"keypoints0": torch.full((60, 2), 100.0), "keypoints1": torch.full((60, 2), 120.0), "K0": g["K"][0], "K1": g["K"][0]}
    out = fn(same)
    assert not bool(out["valid"]) and torch.isnan(out["R"]).all() and torch.isnan(out["t"]).all()


def test_collinear_points_are_not_a_valid_pose(fn):
    u = torch.linspace(0, 600, 80)
    line = torch.stack([u, 0.5 * u + 10], dim=-1)
    K = make_two_view(batch=1)["K"][0].float()
    out = fn({"keypoints0": line, "keypoints1": line + 5.0, "K0": K, "K1": K})
    assert not bool(out["valid"]) and torch.isnan(out["E"]).all()
    g = make_two_view(batch=1, n=80, dtype=torch.float32)
    assert bool(fn(views(g))["valid"].all())  # the same filter on a real scene: valid


def test_a_network_with_nan_weights_reports_invalid_pairs(fn):
    with torch.no_grad():
        fn.model.stages[0].embed.weight.fill_(float("nan"))
    out = fn(views(make_two_view(batch=2, n=40, dtype=torch.float32)))
    assert not out["valid"].any() and torch.isnan(out["R"]).all()


def test_a_tiny_focal_length_never_reports_a_valid_non_finite_pose(fn):
    g = make_two_view(batch=1, n=40, dtype=torch.float32)
    K = g["K"].clone()
    K[:, 0, 0] = K[:, 1, 1] = 1e-30
    out = fn({**views(g), "K0": K, "K1": K})
    finite = all(bool(torch.isfinite(out[key]).all()) for key in ("logits", "E", "F", "R", "t"))
    assert finite or not out["valid"].any()


def test_side_inputs_out_of_their_range_are_refused():
    fn = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
    data = _flat()
    m = data["keypoints0"].shape[0]
    ok = {"ratio": torch.rand(m), "mutual": torch.ones(m)}
    assert fn({**data, **ok})["weights"].shape == (m,)
    with pytest.raises(ValueError, match="'ratio' must be Lowe's ratio"):
        fn({**data, **ok, "ratio": torch.rand(m) * 300})  # descriptor distances, not ratios
    with pytest.raises(ValueError, match="'mutual' must be 1 for a mutual"):
        fn({**data, **ok, "mutual": torch.full((m,), 2.0)})
    halves = torch.ones(m)
    halves[3] = 0.5  # within the range, yet no flag
    with pytest.raises(ValueError, match=r"'mutual' is a flag, 1 for a mutual .*1 value\(s\) between, e\.g\. 0\.5"):
        fn({**data, **ok, "mutual": halves})
    flags = torch.rand(m) < 0.5
    assert fn({**data, **ok, "mutual": flags})["weights"].shape == (m,)  # bool or 0. / 1.: flags
    assert fn({**data, **ok, "mutual": flags.double()})["weights"].shape == (m,)
    with pytest.raises(ValueError, match=r"'ratio' must be floating point, Lowe's ratio.*got torch\.int64"):
        fn({**data, **ok, "ratio": torch.zeros(m, dtype=torch.long)})  # in range, yet no ratio


def test_sift_side_inputs_are_checked_though_the_network_takes_none() -> None:
    """The verdict reads ``ratio`` and ``mutual`` (the distinctive matches) whatever network runs."""
    fn = FNFilter(**TINY).eval()
    data = _flat()
    m = data["keypoints0"].shape[0]
    assert fn({**data, "ratio": torch.rand(m), "mutual": torch.ones(m)})["weights"].shape == (m,)
    with pytest.raises(ValueError, match=r"side information 'ratio' must have shape \(%d,\) \(one per match\), "
                                         r"got \(%d,\)" % (m, m - 1)):
        fn({**data, "ratio": torch.rand(m - 1), "mutual": torch.ones(m - 1)})
    with pytest.raises(ValueError, match="'mutual' is a flag"):
        fn({**data, "ratio": torch.rand(m), "mutual": torch.full((m,), 0.5)})


def test_a_loftr_dict_on_sift_weights_names_the_problem_and_the_weights_to_use():
    fn = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
    data = _flat()
    with pytest.raises(KeyError, match=r"'confidence' is a matcher's confidence \(KF.LoFTR\); from KF.LocalFeatureMatcher .* "
                       r"1 - Lowe's ratio: pass data\['ratio'\] = 1 - data\['confidence'\].*pretrained='any'"):
        fn({**data, "confidence": torch.rand(data["keypoints0"].shape[0])})


def test_named_weights_and_bad_names():
    assert set(PRETRAINED_WEIGHTS) >= {"any", "sift"}
    with pytest.raises(ValueError, match=r"unknown pretrained weights 'superglue'.*\['any', 'sift'\]"):
        FNFilter(pretrained="superglue")
    for bad in (None, 0, 1.5):
        with pytest.raises(TypeError, match="pretrained must be False, True, a name"):
            FNFilter(pretrained=bad)


def test_sift_weights_come_back_in_eval_mode_and_leave_batchnorm_untouched():
    fn = FNFilter(pretrained="sift")
    assert not fn.training and fn.side_info == ("ratio", "mutual")
    before = {k: v.clone() for k, v in fn.state_dict().items()}
    data = _flat()
    m = data["keypoints0"].shape[0]
    fn({**data, "ratio": torch.rand(m), "mutual": torch.ones(m)})
    assert all(torch.equal(before[k], v) for k, v in fn.state_dict().items())


def test_checkpoints_with_non_finite_weights_or_no_bytes_are_refused(tmp_path):
    net = FNNet(**TINY)
    with torch.no_grad():
        net.stages[0].embed.weight[0, 0] = float("inf")
    path = tmp_path / "inf.pt"
    save_checkpoint(path, net)
    with pytest.raises(ValueError, match="NaN or inf weights in"):
        FNFilter(pretrained=path)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.pt is empty \(0 bytes\): the file is truncated"):
        FNFilter(pretrained=empty)


def test_a_keypoint_at_1e30_is_refused_and_one_far_outside_the_image_is_harmless():
    fn = FNFilter(pretrained="any")
    g = make_two_view(batch=1, n=200, dtype=torch.float32)
    far = g["kp0"][0].clone()
    far[0, 0] = 1e5  # 100,000 px: far outside the image, within the bound
    with torch.inference_mode():
        out = fn({"keypoints0": far, "keypoints1": g["kp1"][0], "K0": g["K"][0], "K1": g["K"][0]})
    error = pose_error(out["R"][None], out["t"][None], g["R"], g["t"])
    assert bool(out["valid"]) and float(error.max()) < 1.0
    far[0, 0] = 1e30  # its square overflows float32 in the network's context normalization: a wrong pose
    with pytest.raises(InputError, match=r"keypoints0 holds a coordinate of 1e\+30 px; keypoints must lie within "
                                         r"\+-1e\+06 px"):
        fn({"keypoints0": far, "keypoints1": g["kp1"][0], "K0": g["K"][0], "K1": g["K"][0]})
    data = _flat()
    data["keypoints1"][3, 1] = -2e6
    with pytest.raises(InputError, match=r"keypoints1 holds a coordinate of 2e\+06 px"):
        fn(data)


def test_a_misspelled_key_is_an_error_naming_both_keys():
    fn = FNFilter(**TINY).eval()
    data = _flat(batch=2)
    flat = {key: value for key, value in data.items() if key != "batch_indexes"}
    with pytest.raises(InputKeyError, match=r"unknown input key 'batch_index'; did you mean 'batch_indexes'\?"):
        fn({**flat, "batch_index": data["batch_indexes"]})  # read as one pair of 60 matches without the check
    with pytest.raises(InputKeyError, match=r"unknown input key 'k1'; did you mean 'K1'\?"):
        fn({**{key: value for key, value in data.items() if key != "K1"}, "k1": data["K1"]})
    sift = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
    m = data["keypoints0"].shape[0]
    with pytest.raises(InputKeyError, match=r"'ratios'; did you mean 'ratio'\?"):
        sift({**data, "ratios": torch.rand(m), "mutual": torch.ones(m)})
    # a matcher's other keys are not taken for misspellings
    others = {"scores": torch.rand(m), "lafs0": torch.zeros(m, 2, 3), "descriptors0": torch.zeros(m, 8),
              "image0": torch.zeros(1, 1, 8, 8), "matches0": torch.zeros(m)}
    assert fn({**data, **others})["weights"].shape == (m,)


@pytest.mark.parametrize("seed", range(8))
def test_identical_points_in_training_give_finite_gradients_and_leave_the_other_pair_untouched(seed):
    g = make_two_view(batch=1, n=60, dtype=torch.float32)
    torch.manual_seed(seed)
    fn = FNFilter(**TINY).train()
    alone = copy.deepcopy(fn)({"keypoints0": g["kp0"][0], "keypoints1": g["kp1"][0], "K0": g["K"][0], "K1": g["K"][0]})
    kp0 = torch.stack([torch.full((60, 2), 5.0), g["kp0"][0]]).requires_grad_()
    kp1 = torch.stack([torch.full((60, 2), 6.0), g["kp1"][0]]).requires_grad_()
    out = fn({"keypoints0": kp0, "keypoints1": kp1, "K0": g["K"][0], "K1": g["K"][0]})
    (out["logits"].sum() + out["weights"].sum()).backward()
    assert not bool(out["valid"][0])
    assert all(bool(torch.isfinite(p.grad).all()) for p in fn.model.parameters() if p.grad is not None)
    assert bool(torch.isfinite(kp0.grad).all()) and bool(torch.isfinite(kp1.grad).all())
    assert all(bool(torch.isfinite(b).all()) for b in fn.model.buffers())  # BatchNorm statistics stay finite
    # the degenerate pair is not run, so it leaves the other pair's BatchNorm statistics alone
    assert torch.allclose(out["logits"][1], alone["logits"]) and bool(out["valid"][1] == alone["valid"])


@pytest.mark.parametrize("threshold", [float("nan"), float("inf"), "0", True, None])
def test_a_bad_logit_threshold_is_refused_at_construction(threshold):
    with pytest.raises(InputError, match="logit_threshold must be a finite number"):
        FNFilter(logit_threshold=threshold, **TINY)


@pytest.mark.parametrize("arguments, message", [
    ({"channels": 0}, "channels must be an integer >= 1, got 0"),
    ({"clusters": -1}, "clusters must be an integer >= 1, got -1"),
    ({"channels": 16.0}, "channels must be an integer >= 1, got 16.0"),
])
def test_bad_network_sizes_are_refused_at_construction(arguments, message):
    with pytest.raises(InputError, match=f"FNFilter: {message}"):
        FNFilter(**{**TINY, **arguments})


def test_bad_pretrained_model_and_filter_arguments_name_the_problem():
    with pytest.raises(InputError, match="pretrained is an empty path ''"):
        FNFilter(pretrained="")
    with pytest.raises(InputTypeError, match="model must be a kornia_fn.FNNet, got str"):
        FNFilter(model="fn_net_any.pt")
    fn = FNFilter(**TINY)
    data = _flat()
    with pytest.raises(InputTypeError, match="fn_filter: model must be an FNFilter, got NoneType"):
        fn_filter(None, data)
    with pytest.raises(InputTypeError, match=r"got FNNet \(an FNNet: wrap it as FNFilter\(model=net\)\)"):
        fn_filter(fn.model, data)


def test_image_sizes_complex_side_inputs_and_meta_tensors_are_refused_at_the_boundary():
    fn = FNFilter(**TINY).eval()
    g = make_two_view(batch=1, n=40, dtype=torch.float32)
    pair = {"keypoints0": g["kp0"][0], "keypoints1": g["kp1"][0]}
    with pytest.raises(InputTypeError, match=r"image_size0 must hold \(width, height\) as numbers.*'640x480'"):
        fn({**pair, "image_size0": "640x480", "image_size1": (640, 480)})
    with pytest.raises(InputTypeError, match=r"hw1 must hold \(height, width\) as numbers"):
        fn({**pair, "hw0": (480, 640), "hw1": {"h": 480}})
    sift = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
    calibrated = {**pair, "K0": g["K"][0], "K1": g["K"][0], "mutual": torch.ones(40)}
    with pytest.raises(InputTypeError, match="side information 'ratio' must be real.*complex64"):
        sift({**calibrated, "ratio": torch.rand(40, dtype=torch.complex64)})
    with pytest.raises(InputTypeError, match="side information 'ratio' is a meta tensor"):
        sift({**calibrated, "ratio": torch.rand(40, device="meta")})
    with pytest.raises(InputTypeError, match="keypoints0 is a meta tensor"):
        fn({**calibrated, "keypoints0": torch.rand(40, 2, device="meta")})
