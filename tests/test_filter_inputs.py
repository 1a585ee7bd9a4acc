"""FNFilter at its boundary: every integer index dtype, 16-bit keypoints, degenerate and non-finite pairs, side
inputs that mean something else, and the named shipped weights."""

import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn import FNFilter, FNNet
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


def test_a_loftr_dict_on_sift_weights_names_the_problem_and_the_weights_to_use():
    fn = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
    data = _flat()
    with pytest.raises(KeyError, match=r"'confidence' is a matcher's confidence \(KF.LoFTR\), not 1 - Lowe's ratio.*pretrained='any'"):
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
