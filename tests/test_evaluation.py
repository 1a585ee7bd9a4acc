"""kornia_fn.evaluation: a network and a robust step on normalized or pixel inputs, per-pair records, and metrics
computed once over all pairs (what kornia-fn evaluate, the Lightning test step and DDP's gather use)."""

import pytest
import torch

from kornia_fn import FNNet
from kornia_fn.data.collate import collate_pairs
from kornia_fn.data.oanet import OANetPairs
from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split
from kornia_fn.errors import InputError, InputKeyError
from kornia_fn.evaluation import error_key, evaluate_pairs, join_records, network_poses, summarize_pairs
from kornia_fn.metrics import evaluate_poses, pose_error


@pytest.fixture(scope="module")
def easy_batch(tmp_path_factory):
    """Six pairs of 300 correspondences, half of them inliers."""
    path = tmp_path_factory.mktemp("evaluation") / "easy.hdf5"
    config = SyntheticConfig(num_correspondences=300, min_inlier_ratio=0.5, max_inlier_ratio=0.6)
    generate_synthetic_split(path, 6, config, seed=3, progress=False)
    return collate_pairs([pair for pair in OANetPairs(path)])


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return FNNet(side_channels=2, channels=16, clusters=4, depth=2, level2_blocks=1).eval()


def test_network_poses_takes_pixels_or_normalized_points_alike(easy_batch, net):
    b = easy_batch
    K0, K1 = b["K0"].double(), b["K1"].double()
    x0, x1 = b["xs"][..., :2].double(), b["xs"][..., 2:].double()
    pixels0 = x0 @ K0[:, :2, :2].transpose(1, 2) + K0[:, None, :2, 2]
    pixels1 = x1 @ K1[:, :2, :2].transpose(1, 2) + K1[:, None, :2, 2]
    normalized = network_poses(net, x0, x1, b["side"], b["mask"], K0=K0, K1=K1)
    from_pixels = network_poses(net, pixels0, pixels1, b["side"], b["mask"], K0=K0, K1=K1, pixels=True)
    torch.testing.assert_close(from_pixels.logits, normalized.logits, rtol=0, atol=1e-5)
    assert torch.equal(from_pixels.valid, normalized.valid) and bool(normalized.valid.all())
    errors = pose_error(from_pixels.R, from_pixels.t, b["R"].double(), b["t"].double())
    torch.testing.assert_close(errors, pose_error(normalized.R, normalized.t, b["R"].double(), b["t"].double()),
                               rtol=0, atol=1e-3)
    # The records of evaluate_pairs are those poses' errors: one evaluation, two entry points.
    records = evaluate_pairs(net, b, ("guided",))
    torch.testing.assert_close(records[error_key("guided")], errors.to(records[error_key("guided")]), rtol=0,
                               atol=1e-3)


def test_metrics_over_joined_records_count_every_pair_once(easy_batch, net):
    steps = ("own", "guided", "ransac")
    whole = evaluate_pairs(net, easy_batch, steps, protocol="paper")
    halves = [evaluate_pairs(net, {k: v[part] for k, v in easy_batch.items()}, steps, protocol="paper")
              for part in (slice(0, 1), slice(1, 6))]
    joined = join_records(halves[::-1])  # in any order
    assert torch.equal(joined["index"], torch.arange(6)) and list(joined) == list(whole)
    for key in whole:  # a pair's records do not depend on the other pairs of its batch (but for float32 rounding)
        torch.testing.assert_close(joined[key], whole[key], rtol=1e-4, atol=1e-6, msg=lambda m: f"{key}: {m}")
    summary = summarize_pairs(joined)
    assert list(summary) == list(steps)
    for step in steps:
        assert summary[step] == pytest.approx(summarize_pairs(whole)[step], abs=1e-6)
        assert summary[step]["mAP@5"] == evaluate_poses(whole[error_key(step)])["mAP@5"]
    # The mean of the two halves' metrics would weigh the lone pair of the first half five times too much.
    means = [summarize_pairs(h)["guided"]["AUC@20"] for h in halves]
    assert summary["guided"]["AUC@20"] == pytest.approx((means[0] + 5 * means[1]) / 6, abs=1e-6)
    assert summary["guided"]["AUC@20"] != pytest.approx(sum(means) / 2, abs=1e-2)


def test_evaluation_names_bad_input(easy_batch, net):
    b = easy_batch
    x0, x1 = b["xs"][..., :2], b["xs"][..., 2:]
    with pytest.raises(InputError, match="unknown robust step 'prosac'"):
        network_poses(net, x0, x1, b["side"], robust="prosac", protocol="paper")
    with pytest.raises(InputError, match="unknown robust step 'own'"):  # network_poses always has a robust step
        network_poses(net, x0, x1, b["side"], robust="own", protocol="paper")
    with pytest.raises(InputError, match="thresholds in pixels: pass K0 and K1"):
        network_poses(net, x0, x1, b["side"])
    with pytest.raises(InputError, match="pixels=True needs K0 and K1"):
        network_poses(net, x0, x1, b["side"], pixels=True, protocol="paper")
    with pytest.raises(InputError, match=r"side must have shape \(6, 300, 2\)"):
        network_poses(net, x0, x1, b["side"][..., :1], protocol="paper")
    with pytest.raises(InputError, match="points1 must have shape"):
        network_poses(net, x0, x1[0], b["side"], protocol="paper")
    with pytest.raises(InputError, match=r"K1 must have shape \(6, 3, 3\)"):
        network_poses(net, x0, x1, b["side"], K0=b["K0"], K1=b["K1"][:2])
    with pytest.raises(InputError, match="unknown protocol 'loose'"):
        evaluate_pairs(net, b, protocol="loose")
    without_K = {k: v for k, v in b.items() if k not in ("K0", "K1")}
    with pytest.raises(InputKeyError, match=r"the batch lacks \['K0', 'K1'\]"):
        evaluate_pairs(net, without_K, ("own", "guided"))
    assert set(evaluate_pairs(net, without_K, ("own",))) >= {"error:own", "failed:own"}  # no threshold, no K
    with pytest.raises(InputKeyError, match="no errors of step 'guided'"):
        summarize_pairs(evaluate_pairs(net, without_K, ("own",)), ["guided"])


def test_joined_records_count_a_repeated_pair_once_and_take_empty_shares():
    first = {"index": torch.tensor([3, 0]), "error:own": torch.tensor([30.0, 1.0])}
    repeated = {"index": torch.tensor([1, 3]), "error:own": torch.tensor([2.0, 30.0])}  # a padding sampler's copy
    empty = {"index": torch.zeros(0, dtype=torch.long), "error:own": torch.zeros(0)}
    joined = join_records([first, empty, repeated])
    assert joined["index"].tolist() == [0, 1, 3] and joined["error:own"].tolist() == [1.0, 2.0, 30.0]
    assert join_records([empty], ["error:own"])["error:own"].numel() == 0
    assert set(join_records([], ["error:own"])) == {"index", "error:own"}
    with pytest.raises(InputKeyError, match=r"a share lacks \['error:guided'\]"):
        join_records([first], ["error:guided"])
