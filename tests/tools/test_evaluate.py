"""`kornia-fn evaluate`: methods side by side on one OANet-format file, reports written."""

import json
import re

import numpy as np
import pytest
import torch

from kornia_fn.errors import InputError
from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split
from kornia_fn.tools.evaluate import evaluate_file, main


@pytest.fixture(scope="module")
def easy_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("eval") / "easy.hdf5"
    config = SyntheticConfig(num_correspondences=300, min_inlier_ratio=0.5, max_inlier_ratio=0.6)
    generate_synthetic_split(path, 6, config, seed=3, progress=False)
    return path


@pytest.fixture(scope="module")
def tiny_checkpoint(tiny_checkpoints):
    return tiny_checkpoints(("ratio", "mutual"))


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


def _empty_oanet_file(path):
    import h5py

    from kornia_fn.data.oanet import OANET_KEYS

    with h5py.File(path, "w") as file:
        for key in OANET_KEYS:
            file.create_group(key)
    return path


def test_no_pair_to_evaluate(tmp_path, easy_file, capsys):
    empty = _empty_oanet_file(tmp_path / "empty.hdf5")
    with pytest.raises(InputError, match=r"empty\.hdf5 holds no pair to evaluate"):
        evaluate_file(empty, {}, baselines=("ransac",), progress=False)
    with pytest.raises(SystemExit, match=r"kornia-fn evaluate: .*empty\.hdf5 holds no pair to evaluate"):
        main([str(empty), "--baselines", "ransac", "--out", str(tmp_path / "report")])
    with pytest.raises(InputError, match="max_pairs must be at least 1"):
        evaluate_file(easy_file, {}, baselines=("ransac",), max_pairs=0, progress=False)
    with pytest.raises(SystemExit) as done:
        main([str(easy_file), "--max-pairs", "0", "--out", str(tmp_path / "report")])
    assert done.value.code == 2 and "--max-pairs: must be at least 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "report").exists()


def test_a_corrupt_pair_is_named(tmp_path):
    import h5py

    path = tmp_path / "corrupt.hdf5"
    generate_synthetic_split(path, 3, SyntheticConfig(num_correspondences=50), progress=False)
    with h5py.File(path, "r+") as file:
        del file["Rs"]["1"]
        file["Rs"].create_dataset("1", data=np.zeros((3, 3), np.float32))
    with pytest.raises(SystemExit, match=r"kornia-fn evaluate: .*corrupt\.hdf5: pair 1, key 'Rs': the matrix is not "
                                         "a rotation"):
        main([str(path), "--baselines", "eight-point", "--out", str(tmp_path / "report")])


def test_the_report_is_checked_first_and_replaced_only_with_overwrite(tmp_path, easy_file, capsys, monkeypatch):
    import kornia_fn.tools.evaluate as evaluate_tool

    out = tmp_path / "report"
    assert main([str(easy_file), "--baselines", "eight-point", "--out", str(out)]) == 0
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert sorted(before) == sorted(evaluate_tool.REPORT_FILES)

    def no_work(*args, **kwargs):
        raise AssertionError("evaluated before the report paths were checked")

    monkeypatch.setattr(evaluate_tool, "evaluate_file", no_work)
    for target, message in ((out, r"results\.json exists; pass --overwrite"),
                            (tmp_path / "report" / "results.md", r"results\.md is a file, not a folder")):
        with pytest.raises(SystemExit) as done:
            main([str(easy_file), "--baselines", "eight-point", "--out", str(target)])
        assert done.value.code == 2 and re.search(message, capsys.readouterr().err)
    monkeypatch.undo()
    assert main([str(easy_file), "--baselines", "ransac", "--out", str(out), "--overwrite"]) == 0
    assert set(json.loads((out / "results.json").read_text())) == {"ransac"}
    assert sorted(p.name for p in out.iterdir()) == sorted(before)


def test_a_failed_plot_writes_no_report(tmp_path, easy_file, monkeypatch):
    import kornia_fn.tools.evaluate as evaluate_tool

    def broken_plot(*args, **kwargs):
        raise RuntimeError("the plot failed")

    monkeypatch.setattr(evaluate_tool, "plot_error_curves", broken_plot)
    results = evaluate_file(easy_file, {}, baselines=("eight-point",), progress=False)
    with pytest.raises(RuntimeError, match="the plot failed"):
        evaluate_tool.write_report(results, tmp_path / "report", "t")
    assert not (tmp_path / "report").exists()


def test_bfloat16_autocast_runs_the_networks_and_keeps_the_geometry_in_float32(easy_file, tiny_checkpoint):
    full = evaluate_file(easy_file, {"tiny": tiny_checkpoint}, baselines=(), post=(), max_pairs=3, progress=False)
    low = evaluate_file(easy_file, {"tiny": tiny_checkpoint}, baselines=(), post=(), max_pairs=3, progress=False,
                        device=torch.device("cpu"), amp=torch.bfloat16)
    assert list(low) == ["tiny", "tiny+guided"] and all(len(r["errors"]) == 3 for r in low.values())
    assert all(np.isfinite(r["errors"]).all() for r in low.values())
    assert low["tiny"]["errors"] != full["tiny"]["errors"]  # the network did run in bfloat16


def test_nothing_to_evaluate_is_a_usage_error_and_writes_no_report(easy_file, tmp_path, capsys):
    out = tmp_path / "report"
    with pytest.raises(SystemExit) as exit_info:
        main([str(easy_file), "--baselines", "", "--out", str(out)])
    assert exit_info.value.code == 2 and "nothing to evaluate" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("item, why", [("poselib=any", "is also a baseline's"), ("=any", "is empty"),
                                       ("a+b=any", "holds '\\+'")])
def test_a_checkpoint_name_that_would_collide_with_a_row_is_refused(easy_file, tmp_path, capsys, item, why):
    out = tmp_path / "report"
    with pytest.raises(SystemExit) as exit_info:
        main([str(easy_file), "--checkpoint", item, "--baselines", "poselib", "--out", str(out)])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and re.search(rf"--checkpoint name .* {why}", err), err
    assert not out.exists()
