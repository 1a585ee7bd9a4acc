"""``--features aliked`` / ``aliked-t16`` in the tools: Kornia's ALIKED, its weights from the torch hub cache only.

The weights are ALIKED's published files in ``../shared/weights`` (BSD 3-Clause), reached through a temporary
``TORCH_HOME`` whose ``hub/checkpoints`` links to them: nothing is downloaded. ALIKED is slow on a CPU, so the
tests run ALIKED-T16 on two or three temple views at 160 pixels with 100 keypoints.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import PAR, TEMPLE, temple_folder, temple_image

from kornia_fn import FNFilter
from kornia_fn.matching import (
    FEATURES,
    MissingWeightsError,
    aliked_checkpoint,
    load_aliked,
    match_features,
    mutual_nn_matches,
)
from kornia_fn.tools.features import FeatureCache, image_features

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SMALL = ["--features", "aliked-t16", "--max-size", "160", "--num-features", "100"]


def test_mutual_nn_matches_keep_only_mutual_pairs_and_their_similarity() -> None:
    # row 2 of image 0 has image 1's row 0 as nearest, but row 0's nearest is row 1: not mutual
    d0 = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.1, 1.0]])
    d1 = torch.tensor([[0.0, 5.0], [2.0, 0.0]])  # not normalised: the matcher normalises them
    kp0, kp1 = torch.arange(6.0).reshape(3, 2), 10 + torch.arange(4.0).reshape(2, 2)
    m = mutual_nn_matches(kp0, d0, kp1, d1)
    assert m["idxs"].tolist() == [[0, 1], [1, 0]]
    assert torch.equal(m["keypoints0"], kp0[[0, 1]]) and torch.equal(m["keypoints1"], kp1[[1, 0]])
    assert torch.allclose(m["similarity"], torch.ones(2))
    assert "ratio" not in m and "mutual" not in m
    empty = mutual_nn_matches(kp0, d0, torch.zeros(0, 2), torch.zeros(0, 2))
    assert empty["idxs"].shape == (0, 2) and empty["similarity"].shape == (0,)


def test_aliked_matches_run_the_any_weights_never_the_sift_network() -> None:
    g = torch.Generator().manual_seed(0)
    kps, descs = torch.rand(60, 2, generator=g) * 300, torch.randn(60, 16, generator=g)
    K = torch.tensor([[300.0, 0.0, 150.0], [0.0, 300.0, 150.0], [0.0, 0.0, 1.0]])
    fn = FNFilter(pretrained=True).eval()
    with torch.inference_mode():
        fn({**match_features("aliked", kps, descs, kps + 1, descs), "K0": K, "K1": K})
        assert fn.last_weights == "any"
        fn({**match_features("opencv-sift", kps, descs, kps + 1, descs), "K0": K, "K1": K})
        assert fn.last_weights == "sift"


def test_missing_weights_name_the_path_and_download_nothing(empty_hub, monkeypatch) -> None:
    def no_network(*args, **kwargs):
        raise AssertionError("tried to download")

    monkeypatch.setattr("urllib.request.urlopen", no_network)
    with pytest.raises(MissingWeightsError, match="TORCH_HOME") as error:
        load_aliked("aliked-n16")
    assert str(empty_hub / "aliked-n16.pth") in str(error.value)
    assert aliked_checkpoint("aliked-n16") == empty_hub / "aliked-n16.pth"
    empty_hub.mkdir(parents=True)
    (empty_hub / "aliked-t16.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(MissingWeightsError, match="cannot be read"):
        load_aliked("aliked-t16")


def test_the_tools_refuse_missing_weights_before_writing(empty_hub, tmp_path) -> None:
    from kornia_fn.tools.dump import main as dump_main
    from kornia_fn.tools.match import main

    images = temple_folder(tmp_path / "images", [temple_image(1), temple_image(2)])
    missing = "aliked-t16.pth does not exist"
    with pytest.raises(SystemExit, match=missing):
        main([str(images / temple_image(1)), str(images / temple_image(2)), *SMALL])
    results = tmp_path / "r.jsonl"
    with pytest.raises(SystemExit, match=missing):
        main(["--images", str(images), "--exhaustive", "--results", str(results), *SMALL, "--no-progress"])
    assert not results.exists()
    with pytest.raises(SystemExit, match=missing):
        dump_main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(tmp_path / "d.hdf5"), *SMALL])
    assert not (tmp_path / "d.hdf5").exists()


def test_features_are_aliked_descriptors_from_the_hub_cache(aliked_hub) -> None:
    import cv2

    gray = cv2.resize(cv2.imread(str(TEMPLE / temple_image(1)), cv2.IMREAD_GRAYSCALE), (160, 120))
    cache = FeatureCache(lambda name: (gray, (1.0, 1.0), gray.shape), "aliked-t16", 50)
    (entry, _), (again, seconds) = cache.get("a"), cache.get("a")
    assert again is entry and seconds == 0.0
    assert 0 < entry.keypoints.shape[0] <= 50 and entry.descriptors.shape[1] == 64  # T16: 64-D
    assert torch.allclose(entry.descriptors.norm(dim=1), torch.ones(entry.keypoints.shape[0]), atol=1e-4)
    assert bool((entry.keypoints >= 0).all()) and bool((entry.keypoints[:, 0] <= 159).all())
    keypoints, _ = image_features(gray, "aliked-t16", 50, detector=cache.detector)
    assert torch.equal(keypoints, entry.keypoints)
    assert "aliked" in FEATURES and "aliked-t16" in FEATURES


def test_match_two_images_and_a_collection_with_aliked(aliked_hub, tmp_path, capsys) -> None:
    from kornia_fn.tools.match import main

    images = temple_folder(tmp_path / "images", [temple_image(1), temple_image(2), temple_image(3)])
    assert main([str(images / temple_image(1)), str(images / temple_image(2)), "--calib", str(PAR), *SMALL]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["features"] == "aliked-t16" and 0 < out["num_matches"] <= 100
    assert out["ground_truth"]["rotation_error_deg"] < 10  # ALIKED matches give the pose, not noise
    results = tmp_path / "r.jsonl"
    argv = ["--images", str(images), "--exhaustive", "--calib", str(PAR), "--results", str(results), "--no-progress"]
    assert main([*argv, *SMALL]) == 0
    lines = results.read_text().splitlines()
    assert json.loads(lines[0])["settings"]["features"] == "aliked-t16" and len(lines) == 4
    before = results.read_bytes()
    with pytest.raises(SystemExit, match="features: 'aliked-t16' in the file, 'opencv-sift' now"):
        main([*argv, "--max-size", "160", "--num-features", "100"])  # SIFT is not mixed into ALIKED's file
    assert results.read_bytes() == before


def test_dump_with_aliked_writes_mutual_matches(aliked_hub, tmp_path, capsys) -> None:
    import h5py

    from kornia_fn.tools.dump import main as dump_main

    out = tmp_path / "d.hdf5"
    assert dump_main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--max-pairs", "1",
                      "--no-progress", *SMALL]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["features"] == "aliked-t16" and summary["pairs_written"] == 1
    with h5py.File(out, "r") as file:
        mutuals, ratios = file["mutuals"]["0"][()], file["ratios"]["0"][()]
    assert mutuals.shape[0] == summary["pairs"][0]["matches"] and (mutuals == 1).all()
    assert ((ratios > 0) & (ratios <= 1)).all()


def test_reconstruct_with_aliked_records_its_features_and_refuses_sift_on_rerun(aliked_hub, tmp_path,
                                                                                 capsys) -> None:
    pytest.importorskip("pycolmap")
    from kornia_fn.tools import reconstruct

    images = temple_folder(tmp_path / "images", [temple_image(3), temple_image(4)])
    out = tmp_path / "out"
    argv = ["--images", str(images), "--exhaustive", "--calib", str(PAR), "--out", str(out), "--no-progress",
            "--num-threads", "1", "--max-size", "160", "--num-features", "100"]
    reconstruct.main([*argv, "--features", "aliked-t16"])
    assert json.loads((out / "reconstruct.json").read_text())["settings"]["features"] == "aliked-t16"
    stored = torch.load(out / "features.pt", weights_only=False)
    assert {entry["descriptors"].shape[1] for entry in stored.values()} == {64}  # ALIKED-T16's, not SIFT's 128
    with pytest.raises(SystemExit, match="features: 'aliked-t16' stored, 'opencv-sift' now"):
        reconstruct.main(argv)
