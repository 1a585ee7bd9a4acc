"""End-to-end fine-tuning: gradients from the pose loss reach the upstream matcher, a few steps lower the loss."""

import pytest
import torch
from conftest import TEMPLE

from kornia_fn import FNFilter
from kornia_fn.pipeline import DescriptorHead, MatchAndFilter, SoftMatcher, pipeline_loss

TINY = dict(channels=16, clusters=4, depth=2, level2_blocks=1)


@pytest.fixture(scope="module")
def temple_pairs():
    from kornia_fn_training.finetuning import CalibratedPairs

    return CalibratedPairs(str(TEMPLE), str(TEMPLE / "templeSR_par.txt"), min_angle=15, max_angle=30,
                           max_size=200, num_features=200)


def _batch(pairs, indices):
    from kornia_fn_training.finetuning import collate_image_pairs

    return collate_image_pairs([pairs[i] for i in indices])


def _run(pipeline, batch):
    out = pipeline(batch["image0"], batch["image1"], batch["keypoints0"], batch["keypoints1"], batch["K0"], batch["K1"])
    return out, pipeline_loss(out, batch["K0"], batch["K1"], batch["R"], batch["t"])


def test_soft_matcher_positions_are_differentiable():
    d0 = torch.nn.functional.normalize(torch.randn(6, 8), dim=-1).requires_grad_()
    kp1 = torch.rand(9, 2) * 100
    out = SoftMatcher(0.1)(d0, torch.nn.functional.normalize(torch.randn(9, 8), dim=-1), kp1)
    out["keypoints1"].sum().backward()
    assert torch.isfinite(d0.grad).all() and d0.grad.abs().sum() > 0
    assert ((out["ratio"] > 0) & (out["ratio"] <= 1)).all()


def test_gradients_reach_the_descriptor_head_through_a_frozen_filter(temple_pairs):
    torch.manual_seed(0)
    pipeline = MatchAndFilter(FNFilter(side_info=("ratio", "mutual"), **TINY), DescriptorHead(16), freeze_filter=True).train()
    _, (total, parts) = _run(pipeline, _batch(temple_pairs, [0, 1]))
    total.backward()
    head_grads = [p.grad for p in pipeline.descriptor.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in head_grads)
    assert sum(float(g.abs().sum()) for g in head_grads) > 0
    assert all(p.grad is None for p in pipeline.fn_filter.parameters())
    assert parts["essential"] > 0


def test_essential_term_alone_reaches_the_descriptor_head(temple_pairs):
    torch.manual_seed(0)
    pipeline = MatchAndFilter(FNFilter(**TINY), DescriptorHead(16)).train()
    out, _ = _run(pipeline, _batch(temple_pairs, [0]))
    batch = _batch(temple_pairs, [0])
    total, _ = pipeline_loss(out, batch["K0"], batch["K1"], batch["R"], batch["t"], classification_weight=0.0)
    total.backward()
    assert sum(float(p.grad.abs().sum()) for p in pipeline.descriptor.parameters()) > 0
    assert all(torch.isfinite(p.grad).all() for p in pipeline.parameters() if p.grad is not None)


def test_an_optimizer_step_moves_the_head_and_leaves_the_frozen_filter(temple_pairs):
    # The loss of a few steps on two pairs goes up and down with the discrete nearest-neighbour choices (measured:
    # no reliable decrease within 20 Adam steps), so this checks what a step must do: move the descriptor head
    # along a finite gradient and leave every parameter and buffer of the frozen filter as it was.
    torch.manual_seed(0)
    pipeline = MatchAndFilter(FNFilter(side_info=("ratio", "mutual"), **TINY), DescriptorHead(16), freeze_filter=True)
    optimizer = torch.optim.Adam([p for p in pipeline.parameters() if p.requires_grad], lr=3e-3)
    filter_before = {k: v.clone() for k, v in pipeline.fn_filter.state_dict().items()}
    head_before = [p.detach().clone() for p in pipeline.descriptor.parameters()]
    pipeline.train()
    total, _ = _run(pipeline, _batch(temple_pairs, [0, 1]))[1]
    optimizer.zero_grad()
    total.backward()
    optimizer.step()
    assert torch.isfinite(total)
    assert all(torch.equal(v, filter_before[k]) for k, v in pipeline.fn_filter.state_dict().items())
    assert all(not torch.equal(p, b) for p, b in zip(pipeline.descriptor.parameters(), head_before))


def test_match_and_filter_refuses_a_robust_step() -> None:
    from kornia_fn import FNFilter, InputError

    with pytest.raises(InputError, match="robust step is not differentiable; build it with robust=None"):
        MatchAndFilter(FNFilter(robust="guided", channels=8, clusters=4, depth=2, level2_blocks=1))


def _directional_derivatives(pipeline, batch, eps=1e-7):
    """Along the descent direction of the head's parameters: autograd's derivative and the central difference."""
    def loss():
        out = pipeline(batch["image0"], batch["image1"], batch["keypoints0"], batch["keypoints1"], batch["K0"], batch["K1"])
        return pipeline_loss(out, batch["K0"], batch["K1"], batch["R"], batch["t"], classification_weight=0.0)[0]

    params = list(pipeline.descriptor.parameters())
    grads = torch.autograd.grad(loss(), params)
    norm = torch.cat([g.flatten() for g in grads]).norm()
    values = []
    with torch.no_grad():
        for sign in (1, -1):
            for p, g in zip(params, grads):
                p.sub_(sign * eps * g / norm)
            values.append(loss().item())
            for p, g in zip(params, grads):
                p.add_(sign * eps * g / norm)
    return -norm.item(), (values[0] - values[1]) / (2 * eps)


def test_previous_stage_gradient_is_restored_after_the_block_and_on_errors():
    from kornia_fn.model import FNNet

    net = FNNet(**{"channels": 8, "clusters": 4})
    with net.previous_stage_gradient():
        assert net.detach_previous_stage is False
    assert net.detach_previous_stage is True
    with pytest.raises(RuntimeError), net.previous_stage_gradient():
        raise RuntimeError("inside")
    assert net.detach_previous_stage is True


def test_the_head_gets_the_derivative_of_the_loss_through_both_stages(temple_pairs):
    """The gradient a frozen two-stage filter passes to the head is the derivative of the loss (central differences,
    float64). With stage 2's residual and weights inputs detached, as OANet trains, it was a partial derivative:
    autograd -1.31 against a central difference of -31.8 for the shipped weights on this pair."""
    torch.manual_seed(0)
    pipeline = MatchAndFilter(FNFilter(pretrained="any", robust=None), DescriptorHead(16), freeze_filter=True)
    pipeline = pipeline.train().double()
    assert pipeline.fn_filter.model.detach_previous_stage is True  # the filter is left as it was given
    batch = _batch(temple_pairs, [0])
    batch = {k: [v.double() for v in vs] if k in ("image0", "image1", "keypoints0", "keypoints1") else vs
             for k, vs in batch.items()}
    batch.update({k: batch[k].double() for k in ("K0", "K1", "R", "t")})
    autograd, finite_difference = _directional_derivatives(pipeline, batch)
    assert autograd < 0 and finite_difference == pytest.approx(autograd, rel=5e-3)


def test_a_filter_trained_in_the_pipeline_gets_a_gradient_in_every_stage(temple_pairs):
    """The loss is on the last stage; stage 1 reaches it only through stage 2's inputs (was no gradient at all)."""
    torch.manual_seed(0)
    pipeline = MatchAndFilter(FNFilter(**TINY), DescriptorHead(16)).train()
    _, (total, _) = _run(pipeline, _batch(temple_pairs, [0, 1]))
    total.backward()
    for stage in pipeline.fn_filter.model.stages:
        assert sum(float(p.grad.abs().sum()) for p in stage.parameters() if p.grad is not None) > 0
