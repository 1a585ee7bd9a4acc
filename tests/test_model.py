import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn import FNNet
from kornia_fn.errors import InputError
from kornia_fn.layers import FilteringNoiseBlock, OAFilter


def _xs(n=60, batch=2, seed=0):
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, outliers=0.5, seed=seed)
    return torch.cat([g["x0"], g["x1"]], -1)


def test_default_shape_and_parameter_counts():
    assert sum(p.numel() for p in FNNet(level2="oa").parameters()) == 2_472_538  # OANet++: about 2.47 M
    fn = FNNet()
    assert fn.config["level2"] == "fn" and fn.config["stages"] == 2
    assert sum(p.numel() for p in fn.parameters()) == 1_364_434


def test_outputs_per_stage():
    net = FNNet(stages=2, **TINY).eval()
    out = net(_xs())
    assert [len(out[k]) for k in ("logits", "weights", "E")] == [2, 2, 2]
    assert out["logits"][-1].shape == (2, 60) and out["E"][-1].shape == (2, 3, 3)
    w = out["weights"][-1]
    assert (w >= 0).all() and (w < 1).all()
    assert torch.allclose(out["E"][-1].flatten(1).norm(dim=1), torch.ones(2), atol=1e-5)


@pytest.mark.parametrize("level2", ["fn", "oa"])
def test_permutation_equivariance(level2):
    torch.manual_seed(0)
    net = FNNet(level2=level2, **TINY).eval()
    xs = _xs(n=80, batch=1).double()
    net = net.double()
    perm = torch.randperm(80)
    with torch.no_grad():
        a, b = net(xs), net(xs[:, perm])
    assert torch.allclose(a["logits"][-1][:, perm], b["logits"][-1], atol=1e-9)
    Ea, Eb = a["E"][-1], b["E"][-1]
    assert torch.minimum((Ea - Eb).abs().max(), (Ea + Eb).abs().max()) < 1e-9


def test_padded_batch_equals_pairs_one_by_one():
    torch.manual_seed(0)
    net = FNNet(side_channels=1, **TINY).double()
    xa, xb = _xs(n=50, batch=1, seed=1).double(), _xs(n=30, batch=1, seed=2).double()
    sa, sb = torch.rand(1, 50, 1, dtype=torch.float64), torch.rand(1, 30, 1, dtype=torch.float64)
    xs = torch.zeros(2, 50, 4, dtype=torch.float64)
    side = torch.zeros(2, 50, 1, dtype=torch.float64)
    xs[0], xs[1, :30], side[0], side[1, :30] = xa[0], xb[0], sa[0], sb[0]
    xs[1, 30:] = 7.0
    mask = torch.arange(50)[None] < torch.tensor([[50], [30]])
    net.eval()
    with torch.no_grad():
        out = net(xs, side, mask)
        one_a, one_b = net(xa, sa), net(xb, sb)
    assert torch.allclose(out["logits"][-1][0], one_a["logits"][-1][0], atol=1e-9)
    assert torch.allclose(out["logits"][-1][1, :30], one_b["logits"][-1][0], atol=1e-9)
    assert (out["logits"][-1][1, 30:] == 0).all() and (out["weights"][-1][1, 30:] == 0).all()
    for k, E_one in ((0, one_a["E"][-1]), (1, one_b["E"][-1])):
        E = out["E"][-1][k]
        assert torch.minimum((E - E_one[0]).abs().max(), (E + E_one[0]).abs().max()) < 1e-9


def test_padding_values_do_not_matter_in_training():
    torch.manual_seed(0)
    net = FNNet(**TINY).double().train()
    xs = _xs(n=40, batch=2).double()
    mask = torch.arange(40)[None] < torch.tensor([[40], [25]])
    state = {k: v.clone() for k, v in net.state_dict().items()}
    a = net(xs, mask=mask)["logits"][-1]
    net.load_state_dict(state)
    xs2 = xs.clone()
    xs2[1, 25:] = torch.randn(15, 4, dtype=torch.float64) * 50
    b = net(xs2, mask=mask)["logits"][-1]
    assert torch.allclose(a, b, atol=1e-9)


def test_fn_and_oa_differ_only_in_level2():
    fn, oa = FNNet(level2="fn", **TINY), FNNet(level2="oa", **TINY)
    strip = lambda net: {k: v.shape for k, v in net.state_dict().items() if ".level2." not in k}
    assert strip(fn) == strip(oa)
    assert all(isinstance(m, FilteringNoiseBlock) for s in fn.stages for m in s.level2)
    assert all(isinstance(m, OAFilter) for s in oa.stages for m in s.level2)
    fn(_xs()), oa(_xs())


def test_gradients_reach_inputs_and_parameters():
    net = FNNet(**TINY).train()
    xs = _xs().requires_grad_()
    out = net(xs)
    (out["logits"][-1].sum() + out["E"][-1][:, 0, 1].sum()).backward()
    assert torch.isfinite(xs.grad).all() and xs.grad.abs().sum() > 0
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_bad_configuration_messages():
    with pytest.raises(InputError, match="depth must be an even number"):
        FNNet(depth=3)
    with pytest.raises(InputError, match="level2 must be 'fn' or 'oa'"):
        FNNet(level2="gnn")
    with pytest.raises(InputError, match="2 side channels"):
        FNNet(side_channels=2, **TINY)(_xs())


@pytest.mark.parametrize("level2", ["fn", "oa"])
@pytest.mark.parametrize("dtype, tolerance", [(torch.float64, 1e-9), (torch.float32, 1e-4)])
def test_fused_inference_equals_the_unfused_path(level2, dtype, tolerance):
    """Evaluation without gradients fuses CN + BN + ReLU; it gives the plain (training-path) logits and E."""
    torch.manual_seed(0)
    net = FNNet(side_channels=2, level2=level2, **TINY).to(dtype)
    net.train()
    xs, side = _xs(n=300, batch=4).to(dtype), torch.rand(4, 300, 2, dtype=dtype)
    for _ in range(3):  # give the batch norms non-trivial running statistics
        net(xs * 3 + 1, side)
    net.eval()
    with torch.no_grad():
        fused = net(xs, side)
    with torch.enable_grad():
        reference = net(xs, side)  # gradients enabled: the unfused path
    for a, b in zip(fused["logits"], reference["logits"]):
        assert a.dtype == dtype
        assert torch.allclose(a, b.detach(), rtol=tolerance, atol=tolerance)
    E, E_ref = fused["E"][-1], reference["E"][-1].detach()
    assert torch.minimum((E - E_ref).abs().amax((1, 2)), (E + E_ref).abs().amax((1, 2))).max() < 10 * tolerance


def test_one_config_builds_the_network_by_object_or_by_name():
    from kornia_fn.model import FNNetConfig, OrderAwareStage

    config = FNNetConfig(side_channels=2, channels=64, clusters=250)
    by_object, by_name = FNNet(config), FNNet(side_channels=2, channels=64, clusters=250)
    assert by_object.config == by_name.config == dict(config)
    assert list(by_object.state_dict()) == list(by_name.state_dict())
    assert sum(p.numel() for p in by_object.parameters()) == 348_138  # the shipped `sift` shape (its card)
    assert FNNet(config, channels=16, clusters=4).config == {**dict(config), "channels": 16, "clusters": 4}
    stage = OrderAwareStage(6, config)
    assert [name for name, _ in stage.named_parameters()] == [
        name.removeprefix("stages.0.") for name, _ in by_object.named_parameters() if name.startswith("stages.0.")]
    with pytest.raises(InputError, match=r"unknown setting\(s\) \['chanels'\]"):
        FNNet(chanels=16)
    with pytest.raises(InputError, match="config must be an FNNetConfig"):
        FNNet(2)
    with pytest.raises(InputError, match="stages must be >= 1"):
        FNNetConfig(stages=0)


def test_the_settings_are_in_the_signature_as_lightning_cli_reads_it():
    import inspect

    from kornia_fn.model import FNNetConfig

    ArgumentParser = pytest.importorskip("jsonargparse", reason="the train extra").ArgumentParser

    parameters = inspect.signature(FNNet).parameters
    assert list(parameters) == ["config", *FNNetConfig()]
    assert parameters["clusters"].default == 500 and parameters["level2"].kind is inspect.Parameter.KEYWORD_ONLY
    parser = ArgumentParser()
    parser.add_argument("--net", type=FNNet)
    settings = {"side_channels": 2, "channels": 16, "clusters": 4, "level2_blocks": 1}
    parsed = parser.parse_object({"net": {"class_path": "kornia_fn.FNNet", "init_args": settings}})
    assert parser.instantiate_classes(parsed).net.config == {**dict(FNNetConfig()), **settings}


def test_the_first_stage_alone_and_the_later_stages_from_it_are_the_whole_forward():
    torch.manual_seed(0)
    net = FNNet(**TINY).eval()
    xs, side = _xs(n=64, batch=3), None
    with torch.no_grad():
        whole = net(xs)
        first = net(xs, stages=1)
        rest = net(xs, side, None, earlier=first)
        rows = torch.tensor([False, True, True])
        some = net(xs[rows], earlier={key: [value[0][rows]] for key, value in first.items()})
    assert len(first["logits"]) == 1 and len(rest["logits"]) == len(whole["logits"]) == 2
    torch.testing.assert_close(first["logits"][0], whole["logits"][0])
    for key in ("logits", "weights", "E"):
        torch.testing.assert_close(rest[key][-1], whole[key][-1])
        torch.testing.assert_close(some[key][-1], whole[key][-1][rows], rtol=1e-5, atol=1e-5)
    assert rest["logits"][0] is first["logits"][0]  # the earlier stage is taken, not recomputed
    for stages, earlier in ((0, None), (3, None), (1, first)):
        with pytest.raises(InputError, match="FNNet: stages="):
            net(xs, stages=stages, earlier=earlier)
    for earlier in ({"logits": first["logits"]}, {**first, "E": []}, [first]):
        with pytest.raises(InputError, match="FNNet: earlier must be the outputs of a call with stages="):
            net(xs, earlier=earlier)
    for stages in ("1", 1.0, True):
        with pytest.raises(InputError, match="FNNet: stages must be an integer"):
            net(xs, stages=stages)
    # another input's first stage, bare tensors for lists, a malformed E: each named, none reaches torch's internals
    cases = {"earlier\\['logits'\\]\\[0\\] is \\(2, 64\\)": {key: [v[0][:2]] for key, v in first.items()},
             "logits: Tensor": {key: v[0] for key, v in first.items()},
             "earlier\\['E'\\]\\[0\\] is \\(3, 9\\)": {**first, "E": [first["E"][0].reshape(3, 9)]},
             "earlier\\['weights'\\]\\[0\\] is NoneType": {**first, "weights": [None]}}
    for message, earlier in cases.items():
        with pytest.raises(InputError, match=message):
            net(xs, earlier=earlier)
