"""ALIKED's descriptor in the end-to-end pipeline: it reproduces ALIKED's descriptors, the pose loss reaches its two
trained layers and nothing frozen, a step moves only them. ALIKED-T16 with random weights (nothing to download) on
two small temple views."""

import kornia.feature as KF
import pytest
import torch
from conftest import TEMPLE

from kornia_fn import FNFilter, InputError
from kornia_fn.matching import mutual_nn_matches
from kornia_fn.pipeline import ALIKEDDescriptorHead, DescriptorHead, MatchAndFilter, SoftMatcher, pipeline_loss

TINY = dict(channels=16, clusters=4, depth=2, level2_blocks=1)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def temple_pairs():
    from kornia_fn_training.finetuning import CalibratedPairs

    return CalibratedPairs(str(TEMPLE), str(TEMPLE / "templeSR_par.txt"), min_angle=15, max_angle=30,
                           max_size=160, num_features=100)


def _aliked(seed: int = 0) -> KF.ALIKED:
    torch.manual_seed(seed)
    return KF.ALIKED("aliked-t16", max_num_keypoints=100).eval()


def _pipeline(**kwargs) -> MatchAndFilter:
    torch.manual_seed(0)
    return MatchAndFilter(FNFilter(**TINY), ALIKEDDescriptorHead(_aliked()), SoftMatcher(0.05, mutual_only=True),
                          freeze_filter=True, **kwargs)


def _loss(pipeline, pairs, indices=(0, 1)):
    from kornia_fn_training.finetuning import collate_image_pairs

    batch = collate_image_pairs([pairs[i] for i in indices])
    out = pipeline(batch["image0"], batch["image1"], batch["keypoints0"], batch["keypoints1"], batch["K0"], batch["K1"])
    return pipeline_loss(out, batch["K0"], batch["K1"], batch["R"], batch["t"])[0], out


def test_the_head_reproduces_alikeds_descriptors_from_its_samples(temple_pairs):
    aliked = _aliked()
    image = temple_pairs.view(temple_pairs.pairs[0][0])[0]
    with torch.no_grad():
        found = aliked(image)[0]
        head = ALIKEDDescriptorHead(_aliked())
        samples = head.samples(image, found.keypoints)
        described = head(samples, found.keypoints)
    assert samples.shape == (len(found.keypoints), 16, 64) and len(found.keypoints) > 10
    torch.testing.assert_close(described, found.descriptors, atol=1e-5, rtol=0)
    torch.testing.assert_close(head(image, found.keypoints), described)  # from the image: the same
    assert [name for name, p in head.named_parameters() if p.requires_grad] == ["sf_conv", "agg_weights"]


def test_gradients_reach_the_trained_layers_and_nothing_frozen(temple_pairs):
    pipeline = _pipeline().train()
    total, out = _loss(pipeline, temple_pairs)
    total.backward()
    head = pipeline.descriptor
    for p in (head.sf_conv, head.agg_weights):
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0
    assert all(p.grad is None for p in head.backbone.parameters())
    assert all(p.grad is None for p in pipeline.fn_filter.parameters())
    assert not head.backbone.training and not pipeline.fn_filter.training  # frozen batch norms stay put
    # mutual_only: the filter saw the hard mutual nearest neighbours only
    assert len(out["keypoints0"]) < sum(len(temple_pairs[i]["keypoints0"]) for i in (0, 1))


def test_a_step_moves_the_trained_layers_only(temple_pairs):
    pipeline = _pipeline()
    optimizer = torch.optim.Adam([p for p in pipeline.parameters() if p.requires_grad], lr=1e-3)
    assert {id(p) for group in optimizer.param_groups for p in group["params"]} == \
        {id(pipeline.descriptor.sf_conv), id(pipeline.descriptor.agg_weights)}
    frozen = {k: v.clone() for k, v in pipeline.state_dict().items() if not k.endswith(("sf_conv", "agg_weights"))}
    trained = [pipeline.descriptor.sf_conv.detach().clone(), pipeline.descriptor.agg_weights.detach().clone()]
    pipeline.train()
    total, _ = _loss(pipeline, temple_pairs)
    optimizer.zero_grad()
    total.backward()
    optimizer.step()
    state = pipeline.state_dict()
    assert all(torch.equal(state[k], v) for k, v in frozen.items())
    assert not torch.equal(pipeline.descriptor.sf_conv, trained[0])
    assert not torch.equal(pipeline.descriptor.agg_weights, trained[1])


def test_mutual_only_keeps_the_mutual_nearest_neighbours():
    torch.manual_seed(0)
    d0 = torch.nn.functional.normalize(torch.randn(30, 8), dim=-1)
    d1 = torch.nn.functional.normalize(torch.randn(25, 8), dim=-1)
    kp0, kp1 = torch.rand(30, 2) * 100, torch.rand(25, 2) * 100
    soft = SoftMatcher(1e-3, mutual_only=True)(d0, d1, kp1)
    hard = mutual_nn_matches(kp0, d0, kp1, d1)
    assert soft["index0"].tolist() == hard["idxs"][:, 0].tolist() and bool((soft["mutual"] == 1).all())
    torch.testing.assert_close(soft["keypoints1"], hard["keypoints1"], atol=1e-3, rtol=0)
    assert SoftMatcher(0.05)(d0, d1, kp1)["index0"].tolist() == list(range(30))


def test_bad_inputs_are_named():
    head = ALIKEDDescriptorHead(_aliked())
    with pytest.raises(InputError, match=r"samples must be \(N, 16, 64\)"):
        head(torch.rand(5, 16, 128), torch.rand(5, 2))
    with pytest.raises(InputError, match="3 cached samples for 4 keypoints"):
        head(torch.rand(3, 16, 64), torch.rand(4, 2))
    with pytest.raises(InputError, match=r"keypoints must be \(N, 2\)"):
        head(torch.rand(1, 1, 32, 32), torch.rand(4, 3))
    with pytest.raises(InputError, match="needs a kornia.feature.ALIKED"):
        ALIKEDDescriptorHead(torch.nn.Linear(2, 2))
    with pytest.raises(InputError, match=r"DescriptorHead: the image must be \(1, 1, H, W\) gray, got \(5, 16, 64\)"):
        DescriptorHead(8)(torch.rand(5, 16, 64), torch.rand(5, 2))
    with pytest.raises(InputError, match="temperature must be positive"):
        SoftMatcher(0.0)
