import math

import torch
from conftest import make_two_view

from kornia_fn.geometry import essential_from_pose, symmetric_epipolar_distance
from kornia_fn.losses import FNNetLoss, classification_loss, essential_loss, virtual_correspondences


def test_classification_loss_is_balanced_per_pair():
    logits = torch.tensor([[0.0, 0.0, 0.0, 0.0]])
    labels = torch.tensor([[True, False, False, False]])
    assert math.isclose(float(classification_loss(logits, labels)), math.log(2), rel_tol=1e-6)
    logits = torch.tensor([[2.0, -1.0, -3.0, 5.0]])
    expected = 0.5 * math.log1p(math.exp(-2)) + 0.5 * (math.log1p(math.exp(-1)) + math.log1p(math.exp(-3)) + math.log1p(math.exp(5))) / 3
    assert math.isclose(float(classification_loss(logits, labels)), expected, rel_tol=1e-6)


def test_classification_loss_ignores_padding():
    logits, labels = torch.tensor([[2.0, -1.0, 9.0]]), torch.tensor([[True, False, False]])
    masked = classification_loss(logits, labels, torch.tensor([[True, True, False]]))
    assert torch.isclose(masked, classification_loss(logits[:, :2], labels[:, :2]))


def test_virtual_correspondences_are_exact():
    g = make_two_view(batch=3)
    x0, x1 = virtual_correspondences(g["R"], g["t"])
    assert x0.shape == (3, 100, 2)
    assert symmetric_epipolar_distance(x0, x1, essential_from_pose(g["R"], g["t"])).max() < 1e-20


def test_essential_loss_zero_at_truth_and_positive_elsewhere():
    g = make_two_view(batch=2)
    x0, x1 = virtual_correspondences(g["R"], g["t"])
    E = essential_from_pose(g["R"], g["t"])
    assert essential_loss(E, x0, x1) < 1e-12
    wrong = essential_from_pose(g["R"], torch.roll(g["t"], 1, dims=1))
    assert essential_loss(wrong, x0, x1) > 1e-4
    assert essential_loss(wrong, x0, x1, clamp=1e-6) <= 1e-6


def test_warmup_switches_the_essential_term_on():
    loss = FNNetLoss(essential_warmup_steps=10)
    g = make_two_view(batch=1)
    wrong = essential_from_pose(g["R"], torch.roll(g["t"], 1, dims=1)).float()
    out = {"logits": [torch.zeros(1, 5), torch.zeros(1, 5)], "E": [wrong, wrong]}
    ys = torch.tensor([[0.0, 1.0, 1.0, 0.0, 1.0]])
    before, parts_before = loss(out, ys, g["R"].float(), g["t"].float(), step=9)
    after, parts_after = loss(out, ys, g["R"].float(), g["t"].float(), step=10)
    assert parts_before["essential"] == 0 and parts_after["essential"] > 0
    assert torch.isclose(after - before, 0.5 * parts_after["essential"])
    assert torch.isclose(parts_before["classification"], torch.tensor(2 * math.log(2)))
