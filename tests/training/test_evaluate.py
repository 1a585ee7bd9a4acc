"""`kornia-fn evaluate`: methods side by side on one OANet-format file, reports written."""

import json

import pytest
import torch

from kornia_fn import FNNet
from kornia_fn.pretrained import save_checkpoint
from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split
from kornia_fn.tools.evaluate import evaluate_file, main


@pytest.fixture(scope="module")
def easy_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("eval") / "easy.hdf5"
    config = SyntheticConfig(num_correspondences=300, min_inlier_ratio=0.5, max_inlier_ratio=0.6)
    generate_synthetic_split(path, 6, config, seed=3, progress=False)
    return path


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, FNNet(side_channels=2, channels=16, clusters=4, depth=2, level2_blocks=1),
                    side_info=("ratio", "mutual"))
    return path


def test_methods_side_by_side(easy_file, tiny_checkpoint):
    results = evaluate_file(easy_file, {"tiny": tiny_checkpoint}, baselines=("poselib", "ransac", "magsac", "eight-point"),
                            post=("usac",), progress=False)
    assert list(results) == ["tiny", "tiny+guided", "tiny+usac", "poselib", "ransac", "magsac", "eight-point"]
    assert all(len(r["errors"]) == 6 for r in results.values())
    for method in ("poselib", "ransac", "magsac"):  # half the matches are right; 1 px on noise of about 1 px
        assert results[method]["mAP@5"] >= 0.5 and results[method]["failed"] == 0, method
    assert results["eight-point"]["mAP@5"] < results["ransac"]["mAP@5"]  # plain least squares on 40-50 % outliers
    assert "precision" in results["tiny"] and "precision" not in results["ransac"]


def test_the_paper_protocol_is_a_separate_setting(easy_file):
    strong = evaluate_file(easy_file, {}, baselines=("ransac",), protocol="strong", progress=False)
    paper = evaluate_file(easy_file, {}, baselines=("ransac",), protocol="paper", progress=False)
    assert strong["ransac"]["errors"] != paper["ransac"]["errors"]  # another threshold, iterations and confidence
    with pytest.raises(ValueError, match="unknown protocol 'loose'"):
        evaluate_file(easy_file, {}, baselines=("ransac",), protocol="loose", progress=False)


def test_cli_writes_reports(tmp_path, easy_file, tiny_checkpoint, capsys):
    assert main([str(easy_file), "--checkpoint", f"tiny={tiny_checkpoint}", "--baselines", "ransac",
                 "--post", "poselib", "--out", str(tmp_path)]) == 0
    assert "| tiny+poselib | 6 | " in capsys.readouterr().out
    data = json.loads((tmp_path / "results.json").read_text())
    assert set(data) == {"tiny", "tiny+guided", "tiny+poselib", "ransac"}
    assert (tmp_path / "pose_error_curve.png").read_bytes()[:4] == b"\x89PNG"


def test_bad_arguments(tmp_path, easy_file):
    with pytest.raises(ValueError, match="unknown baseline 'prosac'"):
        evaluate_file(easy_file, {}, baselines=("prosac",), progress=False)
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing.hdf5")])
    with pytest.raises(SystemExit):
        main([str(easy_file), "--checkpoint", "no-equals-sign"])
    with pytest.raises(SystemExit):
        main([str(easy_file), "--post", "opencv"])
