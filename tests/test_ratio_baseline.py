"""The practitioner's SIFT baseline: Lowe's ratio test (and the mutual check), then PoseLib on the matches kept."""

import numpy as np
import pytest
import torch

from kornia_fn.data.oanet import OANetFormatError, write_oanet_hdf5
from kornia_fn.data.synthetic import make_two_view
from kornia_fn.errors import InputError
from kornia_fn.ransac import LOWE_RATIO, ratio_test_mask
from kornia_fn.tools import evaluate as evaluate_tool
from kornia_fn.tools.evaluate import DEFAULT_BASELINES, evaluate_file, main

pytest.importorskip("poselib")

#: Matches per group of a :func:`decoy_pair`: the true motion, a decoy that fails the ratio test, one that is not
#: mutual (each decoy outnumbers the true matches, so an estimator offered it finds the decoy's motion).
TRUE, FAILS_RATIO, NOT_MUTUAL = 150, 300, 300


def test_ratio_test_mask_keeps_ratios_up_to_the_threshold():
    ratio = torch.tensor([[0.2, 0.8, 0.8001, 1.0, 0.5]])
    assert ratio_test_mask(ratio).tolist() == [[True, True, False, False, True]]
    assert ratio_test_mask(ratio, max_ratio=0.5).tolist() == [[True, False, False, False, True]]
    mutual = torch.tensor([[1.0, 0.0, 1.0, 1.0, 1.0]])
    assert ratio_test_mask(ratio, mutual).tolist() == [[True, False, False, False, True]]
    mask = torch.tensor([[True, True, True, True, False]])
    assert ratio_test_mask(ratio, mutual.bool(), mask=mask).tolist() == [[True, False, False, False, False]]
    assert LOWE_RATIO == 0.8


@pytest.mark.parametrize("ratio, options, message", [
    (torch.tensor([0.5, float("nan")]), {}, "finite Lowe ratios in \\[0, 1\\]"),
    (torch.tensor([0.5, 3.2]), {}, "a matcher's confidence or distance is not one"),
    (torch.tensor([1, 0]), {}, "finite Lowe ratios"),
    (torch.tensor([0.5, 0.7]), {"max_ratio": 0.0}, "max_ratio must lie in \\(0, 1\\], got 0.0"),
    (torch.tensor([0.5, 0.7]), {"mutual": torch.tensor([1.0])}, "mutual must have ratio's shape \\(2,\\)"),
    (torch.tensor([0.5, 0.7]), {"mutual": torch.tensor([0.3, 1.0])}, "mutual must hold flags"),
])
def test_ratio_test_mask_refuses_bad_input(ratio, options, message):
    with pytest.raises(InputError, match=message):
        ratio_test_mask(ratio, **options)


def decoy_pair(seed: int) -> dict[str, np.ndarray]:
    """A pair in OANet's layout whose true matches pass Lowe's ratio test and the mutual check, and two larger groups
    of matches of other motions: one with ratios above 0.8, one with ratios below but not mutual."""
    true = make_two_view(batch=1, n=TRUE, seed=seed)
    decoys = [make_two_view(batch=1, n=n, seed=seed + 100 * k) for k, n in ((1, FAILS_RATIO), (2, NOT_MUTUAL))]
    rng = np.random.default_rng(seed)
    x0 = torch.cat([g["x0"][0] for g in (true, *decoys)]).numpy()
    x1 = torch.cat([g["x1"][0] for g in (true, *decoys)]).numpy()
    ratios = np.concatenate([rng.uniform(0.3, 0.8, TRUE), rng.uniform(0.801, 1.0, FAILS_RATIO),
                             rng.uniform(0.3, 0.8, NOT_MUTUAL)])
    mutuals = np.concatenate([np.ones(TRUE), rng.random(FAILS_RATIO) < 0.5, np.zeros(NOT_MUTUAL)])
    n = len(ratios)
    f = np.array([[600.0, 600.0]])
    return {"xs": np.concatenate([x0, x1], 1)[None].astype(np.float32),
            "ys": np.concatenate([np.zeros(TRUE), np.ones(n - TRUE)])[:, None].astype(np.float32),
            "Rs": true["R"][0].numpy(), "ts": true["t"][0].numpy(), "ratios": ratios.astype(np.float32),
            "mutuals": mutuals.astype(np.float32), "cx1s": np.array([320.0]), "cy1s": np.array([240.0]),
            "cx2s": np.array([320.0]), "cy2s": np.array([240.0]), "f1s": f, "f2s": f}


@pytest.fixture(scope="module")
def decoy_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("ratio") / "decoys.hdf5"
    write_oanet_hdf5(path, [decoy_pair(seed) for seed in range(3)])
    return path


def test_the_ratio_test_recovers_the_geometry_its_matches_carry(decoy_file):
    results = evaluate_file(decoy_file, {}, baselines=("poselib", "ratio-poselib", "ratio-mutual-poselib"),
                            progress=False)
    assert min(results["poselib"]["errors"]) > 5  # all matches: the largest group's (wrong) motion
    assert min(results["ratio-poselib"]["errors"]) > 5  # ratios only: the non-mutual decoy still outnumbers
    assert max(results["ratio-mutual-poselib"]["errors"]) < 0.1  # noise-free true matches, nothing else
    assert results["ratio-mutual-poselib"]["failed"] == 0


def test_no_match_above_the_ratio_reaches_poselib(decoy_file, monkeypatch):
    offered = []
    real = evaluate_tool.relative_pose

    def spy(x0, x1, method, mask=None, **options):
        offered.append((method, mask.clone()))
        return real(x0, x1, method, mask, **options)

    monkeypatch.setattr(evaluate_tool, "relative_pose", spy)
    evaluate_file(decoy_file, {}, baselines=("ratio-poselib", "ratio-mutual-poselib"), batch_size=2, progress=False)
    assert [method for method, _ in offered] == ["poselib"] * 4  # 2 batches x 2 baselines
    n = TRUE + FAILS_RATIO + NOT_MUTUAL
    expected_ratio = torch.zeros(n, dtype=torch.bool)
    expected_ratio[:TRUE] = True
    expected_ratio[TRUE + FAILS_RATIO:] = True
    expected_mutual = torch.zeros(n, dtype=torch.bool)
    expected_mutual[:TRUE] = True
    for (_, ratio_mask), (_, mutual_mask) in zip(offered[0::2], offered[1::2]):
        assert torch.equal(ratio_mask, expected_ratio.expand_as(ratio_mask))
        assert torch.equal(mutual_mask, expected_mutual.expand_as(mutual_mask))


def test_evaluate_lists_the_ratio_baseline_by_default(tmp_path, decoy_file, capsys):
    assert DEFAULT_BASELINES[:2] == ("ratio-poselib", "ratio-mutual-poselib")
    assert main([str(decoy_file), "--baselines", "ratio-poselib,ratio-mutual-poselib,poselib", "--post", "",
                 "--out", str(tmp_path / "report")]) == 0
    table = capsys.readouterr().out
    assert "| ratio-poselib | 3 | 0 | " in table and "| ratio-mutual-poselib | 3 | 0 | 100.00 |" in table
    help_text = evaluate_tool.__doc__
    assert "ratio-poselib" in help_text and "ratio-mutual-poselib" in help_text


def test_a_file_without_ratios_names_the_baseline(tmp_path):
    path = tmp_path / "no_ratios.hdf5"
    keys = [k for k in decoy_pair(0) if k not in ("ratios", "mutuals")]
    write_oanet_hdf5(path, [decoy_pair(0)], keys=keys)
    with pytest.raises(OANetFormatError, match=r"missing key 'ratios'.*baseline\(s\) \['ratio-poselib'\]"):
        evaluate_file(path, {}, baselines=("ratio-poselib",), progress=False)
    assert evaluate_file(path, {}, baselines=("eight-point",), progress=False)["eight-point"]["failed"] == 0
