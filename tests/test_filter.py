import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn.metrics import rotation_angle

from kornia_fn import FNFilter, FNNet, fn_filter
from kornia_fn.pretrained import save_checkpoint


def views(kp0, kp1, K0, K1, **side):
    return {"keypoints0": kp0, "keypoints1": kp1, "K0": K0, "K1": K1, **side}


@pytest.fixture
def fn():
    torch.manual_seed(0)
    return FNFilter(**TINY).eval()


def test_tensor_input_shapes_and_dtypes(fn):
    g = make_two_view(batch=2, n=60, dtype=torch.float32, outliers=0.3)
    out = fn(views(g["kp0"], g["kp1"], g["K"], g["K"]))
    assert out["logits"].shape == out["weights"].shape == out["inliers"].shape == (2, 60)
    assert out["inliers"].dtype == torch.bool and out["weights"].dtype == torch.float32
    assert ((out["weights"] >= 0) & (out["weights"] < 1)).all()
    for key in ("E", "F", "R"):
        assert out[key].shape == (2, 3, 3)
    assert out["t"].shape == (2, 3, 1) and out["valid"].all()
    assert torch.equal(out["inliers"], out["logits"] > 0)


def test_float64_and_unbatched(fn):
    g = make_two_view(batch=1, n=40)
    fn = fn.double()
    out = fn(views(g["kp0"][0], g["kp1"][0], g["K"][0], g["K"][0]))
    assert out["weights"].shape == (40,) and out["E"].shape == (3, 3) and out["E"].dtype == torch.float64


def test_fundamental_matches_essential_in_pixels(fn):
    g = make_two_view(batch=2, n=50, outliers=0.5)
    out = fn.double()(views(g["kp0"], g["kp1"], g["K"], g["K"]))
    h = lambda p: torch.cat([p, torch.ones_like(p[..., :1])], -1)
    probe0, probe1 = torch.rand(2, 10, 2, dtype=torch.float64), torch.rand(2, 10, 2, dtype=torch.float64)
    pixels = lambda x: x * 600 + torch.tensor([320.0, 240.0], dtype=torch.float64)
    alg_F = (h(pixels(probe1)) @ out["F"] * h(pixels(probe0))).sum(-1)
    alg_E = (h(probe1) @ out["E"] * h(probe0)).sum(-1)
    ratio = alg_F / alg_E
    assert torch.allclose(ratio, ratio[:, :1].expand_as(ratio), rtol=1e-6)


def test_dict_with_pairs_of_different_lengths_equals_per_pair_calls(fn):
    fn = fn.double()
    a, b = make_two_view(batch=1, n=45, seed=1, outliers=0.4), make_two_view(batch=1, n=30, seed=2, outliers=0.4)
    kp0 = torch.cat([a["kp0"][0], b["kp0"][0]])
    kp1 = torch.cat([a["kp1"][0], b["kp1"][0]])
    batch_indexes = torch.cat([torch.zeros(45, dtype=torch.long), torch.ones(30, dtype=torch.long)])
    shuffle = torch.randperm(75)
    matches = {"keypoints0": kp0[shuffle], "keypoints1": kp1[shuffle], "batch_indexes": batch_indexes[shuffle],
               "confidence": torch.rand(75, dtype=torch.float64)}
    K = torch.stack([a["K"][0], b["K"][0]])
    out = fn({**matches, "K0": K, "K1": K})
    assert out["weights"].shape == (75,)
    for pair, g in ((0, a), (1, b)):
        single = fn(views(g["kp0"][0], g["kp1"][0], g["K"][0], g["K"][0]))
        sel = matches["batch_indexes"] == pair
        order = shuffle[sel] - (0 if pair == 0 else 45)
        assert torch.allclose(out["logits"][sel], single["logits"][order], atol=1e-9)
        E, E1 = out["E"][pair], single["E"]
        assert torch.minimum((E - E1).abs().max(), (E + E1).abs().max()) < 1e-9
        assert torch.allclose(out["R"][pair], single["R"], atol=1e-6)


def test_dict_side_information_from_confidence():
    fn = FNFilter(side_info=("confidence",), **TINY).eval()
    g = make_two_view(batch=1, n=20, dtype=torch.float32)
    matches = {"keypoints0": g["kp0"][0], "keypoints1": g["kp1"][0], "batch_indexes": torch.zeros(20, dtype=torch.long),
               "confidence": torch.rand(20)}
    assert fn({**matches, "K0": g["K"][0], "K1": g["K"][0]})["weights"].shape == (20,)
    del matches["confidence"]
    with pytest.raises(KeyError, match="has no \\['confidence'\\]"):
        fn({**matches, "K0": g["K"][0], "K1": g["K"][0]})


def test_exact_pose_with_oracle_weights():
    """The pose path (normalize, eight-point, cheirality) recovers the true motion when the weights are right."""
    g = make_two_view(batch=2, n=60)

    class Oracle(FNNet):
        def forward(self, xs, side=None, mask=None):
            logits = torch.full(xs.shape[:2], 5.0, dtype=xs.dtype)
            from kornia_fn.geometry import weighted_eight_point
            w = torch.tanh(logits)
            return {"logits": [logits], "weights": [w], "E": [weighted_eight_point(xs[..., :2], xs[..., 2:], w)]}

    fn = FNFilter(model=Oracle(**TINY)).double()
    out = fn(views(g["kp0"], g["kp1"], g["K"], g["K"]))
    assert rotation_angle(out["R"].mT @ g["R"]).max() < 1e-5
    assert (out["t"] - g["t"]).abs().max() < 1e-6


def test_gradients_flow_to_keypoints(fn):
    fn.train()
    g = make_two_view(batch=2, n=50, dtype=torch.float32, outliers=0.3)
    kp0, kp1 = g["kp0"].requires_grad_(), g["kp1"].requires_grad_()
    out = fn(views(kp0, kp1, g["K"], g["K"]))
    for key in ("logits", "weights", "E", "F", "R", "t"):
        grads = torch.autograd.grad(out[key].sum(), (kp0, kp1), retain_graph=True, allow_unused=True)
        assert all(gr is not None and torch.isfinite(gr).all() for gr in grads), key
        assert sum(gr.abs().sum() for gr in grads) > 0, key


def test_too_few_correspondences_marks_the_pair_invalid(fn):
    a, b = make_two_view(batch=1, n=30, seed=1), make_two_view(batch=1, n=5, seed=2)
    matches = {"keypoints0": torch.cat([a["kp0"][0], b["kp0"][0]]).float(),
               "keypoints1": torch.cat([a["kp1"][0], b["kp1"][0]]).float(),
               "batch_indexes": torch.tensor([0] * 30 + [1] * 5)}
    out = fn({**matches, "K0": a["K"][0].float(), "K1": a["K"][0].float()})
    assert out["valid"].tolist() == [True, False]
    assert torch.isnan(out["E"][1]).all() and torch.isfinite(out["E"][0]).all()
    assert (out["weights"][30:] == 0).all() and not out["inliers"][30:].any()


def test_functional_form_matches_module(fn):
    g = make_two_view(batch=1, n=40, dtype=torch.float32)
    a = fn_filter(fn, views(g["kp0"], g["kp1"], g["K"], g["K"]))
    with torch.no_grad():
        b = fn(views(g["kp0"], g["kp1"], g["K"], g["K"]))
    assert torch.equal(a["logits"], b["logits"])


def test_checkpoint_round_trip(tmp_path, fn):
    path = tmp_path / "fn.pt"
    save_checkpoint(path, fn.model, side_info=())
    loaded = FNFilter(pretrained=path).eval()
    g = make_two_view(batch=1, n=40, dtype=torch.float32)
    assert torch.equal(fn(views(g["kp0"], g["kp1"], g["K"], g["K"]))["logits"], loaded(views(g["kp0"], g["kp1"], g["K"], g["K"]))["logits"])


def test_bad_checkpoints(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        FNFilter(pretrained=tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="could not be read"):
        FNFilter(pretrained=corrupt)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.ones(2)}, foreign)
    with pytest.raises(ValueError, match="not a kornia_fn checkpoint"):
        FNFilter(pretrained=foreign)
    mismatched = tmp_path / "mismatched.pt"
    save_checkpoint(mismatched, FNNet(**TINY))
    ckpt = torch.load(mismatched, weights_only=True)
    ckpt["config"]["channels"] = 32
    torch.save(ckpt, mismatched)
    with pytest.raises(ValueError, match="does not match its config"):
        FNFilter(pretrained=mismatched)


def _inputs():
    g = make_two_view(batch=2, n=20, dtype=torch.float32)
    return g["kp0"], g["kp1"], g["K"], g["K"]


@pytest.mark.parametrize(
    "mutate, error, message",
    [
        (lambda a, b, K0, K1: (a.clone().index_put_((torch.tensor([0]), torch.tensor([3])), torch.tensor(float("nan"))), b, K0, K1), ValueError, "keypoints0 contains 2 NaN or inf"),
        (lambda a, b, K0, K1: (a, b.clone().fill_(float("inf")), K0, K1), ValueError, "keypoints1 contains"),
        (lambda a, b, K0, K1: (a, b[:, :10], K0, K1), ValueError, "must have the same shape"),
        (lambda a, b, K0, K1: (a[..., :1], b[..., :1], K0, K1), ValueError, r"shape \(B, N, 2\) or \(N, 2\)"),
        (lambda a, b, K0, K1: (a.long(), b.long(), K0, K1), TypeError, "floating-point"),
        (lambda a, b, K0, K1: (a, b, torch.zeros(2, 3, 3), K1), ValueError, "K0 is singular"),
        (lambda a, b, K0, K1: (a, b, K0, K1[:1]), ValueError, "K1 holds 1 cameras for 2 pairs"),
        (lambda a, b, K0, K1: (a, b, K0[:, :2], K1), ValueError, r"K0 must have shape \(B, 3, 3\)"),
    ],
)
def test_bad_tensor_inputs(fn, mutate, error, message):
    a, b, K0, K1 = _inputs()
    if "NaN" in message:
        a = a.clone()
        a[0, 3] = float("nan")
        with pytest.raises(error, match=message):
            fn(views(a, b, K0, K1))
        return
    with pytest.raises(error, match=message):
        fn(views(*mutate(a, b, K0, K1)))


def test_bad_dict_inputs(fn):
    a, b, K, _ = _inputs()
    matches = {"keypoints0": a.reshape(-1, 2), "keypoints1": b.reshape(-1, 2), "batch_indexes": torch.arange(40) // 20}
    with pytest.raises(ValueError, match=r"unbatched keypoints \(N, 2\) take unbatched intrinsics"):
        fn({**{k: v for k, v in matches.items() if k != "batch_indexes"}, "K0": K, "K1": K})
    with pytest.raises(ValueError, match=r"batch_indexes must lie in \[0, 2\)"):
        fn({**{**matches, "batch_indexes": matches["batch_indexes"] + 1}, "K0": K, "K1": K})
    with pytest.raises(TypeError, match="integer tensor"):
        fn({**{**matches, "batch_indexes": matches["batch_indexes"].float()}, "K0": K, "K1": K})
    with pytest.raises(KeyError, match=r"has no \['K0', 'K1'\].*mode='fundamental'"):
        FNFilter(mode="essential", **TINY)(matches)
    assert fn(matches)["mode"] == "fundamental"  # mode="auto": no intrinsics, the fundamental matrix
    with pytest.raises(TypeError, match="takes one dict"):
        fn(a)
    with pytest.raises(ValueError, match=r"side information 'ratio' must have shape \(40,\)"):
        FNFilter(side_info=("ratio",), **TINY)({**matches, "K0": K, "K1": K, "ratio": torch.ones(39)})


def test_side_info_must_match_the_network():
    with pytest.raises(ValueError, match="unknown side_info"):
        FNFilter(side_info=("score",), **TINY)
    with pytest.raises(ValueError, match="network takes 0 side channels"):
        FNFilter(side_info=("ratio",), model=FNNet(**TINY))


def test_float64_keypoints_with_a_float32_network(fn):
    g = make_two_view(batch=1, n=40)
    out = fn(views(g["kp0"], g["kp1"], g["K"], g["K"]))
    assert out["E"].dtype == torch.float64 and out["weights"].dtype == torch.float64
    single = fn(views(g["kp0"].float(), g["kp1"].float(), g["K"].float(), g["K"].float()))
    assert torch.allclose(out["logits"].float(), single["logits"], atol=1e-4)
