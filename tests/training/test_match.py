"""``kornia-fn match IMG0 IMG1`` (training/match.py) on two Middlebury temple images (Seitz et al., CVPR 2006).

A tiny random-weight checkpoint stands in for trained weights: the tests check the command's contract (JSON keys,
picture, warnings, errors), not the quality of the pose.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from kornia.geometry.conversions import rotation_matrix_to_quaternion

from kornia_fn import FNNet
from kornia_fn.io import read_middlebury_par, relative_pose
from kornia_fn.pretrained import save_checkpoint
from conftest import PAR, TEMPLE, temple_image

from kornia_fn.tools.match import main
from kornia_fn_training.cli import main as cli_main

IMG0, IMG1 = TEMPLE / temple_image(1), TEMPLE / temple_image(2)
pytestmark = pytest.mark.usefixtures("one_torch_thread")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
KEYS = {"image0", "image1", "features", "weights", "intrinsics", "K0", "K1", "num_matches", "num_inliers", "valid",
        "R", "t", "E", "F"}




@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    torch.manual_seed(0)
    save_checkpoint(path, FNNet(side_channels=2, channels=16, clusters=4, depth=2, level2_blocks=1),
                    side_info=("ratio", "mutual"))
    return path


def _run(argv: list[str], capsys) -> tuple[dict, str]:
    assert main([str(a) for a in argv]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def test_match_with_par_calibration_ransac_and_picture(tmp_path: Path, checkpoint: Path, capsys) -> None:
    import cv2

    picture = tmp_path / "pics" / "matches.png"
    result, err = _run([IMG0, IMG1, "--calib", PAR, "--pretrained", checkpoint, "--max-size", "320", "--ransac",
                        "--out", picture], capsys)
    assert KEYS | {"ground_truth", "ransac", "picture"} == set(result)
    assert "warning" not in err
    assert 100 < result["num_matches"] <= 2100 and 0 <= result["num_inliers"] <= result["num_matches"]
    assert result["valid"] is True and result["weights"] == str(checkpoint)
    R = torch.tensor(result["R"], dtype=torch.float64)
    assert R.shape == (3, 3) and len(result["t"]) == 3
    torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-4, rtol=0)
    assert torch.tensor(result["E"]).shape == (3, 3)
    # Intrinsics follow the downscale (640 -> 320).
    assert result["K0"][0][0] == pytest.approx(1520.4 / 2, rel=1e-4)
    gt = result["ground_truth"]
    assert set(gt) == {"rotation_error_deg", "translation_error_deg", "pose_error_deg"}
    assert gt["pose_error_deg"] == max(gt["rotation_error_deg"], gt["translation_error_deg"])
    assert {"success", "num_inliers", "R", "t"} <= set(result["ransac"])
    assert result["ransac"]["num_inliers"] <= result["num_inliers"]
    # A valid PNG of both images side by side.
    assert picture.read_bytes()[:8] == PNG_SIGNATURE
    image = cv2.imread(str(picture))
    assert image.shape == (240, 640, 3)


def test_match_without_intrinsics_warns_and_guesses(checkpoint: Path, capsys) -> None:
    result, err = _run([IMG0, IMG1, "--pretrained", checkpoint, "--max-size", "320", "--features", "kornia-sift",
                        "--num-features", "300"], capsys)
    assert "warning" in err and "approximate intrinsics" in err
    assert result["intrinsics"] == "approximate" and result["features"] == "kornia-sift"
    assert result["K0"][0][0] == pytest.approx(1.2 * 320, rel=1e-3) and "ground_truth" not in result
    assert result["num_matches"] <= 300


def test_match_with_K_flags_and_json_calibration(tmp_path: Path, checkpoint: Path, capsys) -> None:
    cams = read_middlebury_par(PAR)
    a, b = cams[IMG0.name], cams[IMG1.name]
    result, err = _run([IMG0, IMG1, "--K0", "1520.4,1525.9,302.32,246.87", "--pretrained", checkpoint,
                        "--max-size", "320", "--gt", PAR], capsys)
    assert result["K1"] == result["K0"] and "ground_truth" in result and "warning" not in err
    R, t = relative_pose(a.R, a.t, b.R, b.t)
    calib = tmp_path / "calib.json"
    calib.write_text(json.dumps({"K0": a.K.tolist(), "K1": b.K.tolist(), "R": R.tolist(), "t": t.tolist()}))
    with_json, _ = _run([IMG0, IMG1, "--calib", calib, "--pretrained", checkpoint, "--max-size", "320"], capsys)
    assert with_json["ground_truth"] == result["ground_truth"]  # same K, same matches, same network
    assert with_json["R"] == result["R"]


def test_match_with_a_colmap_calibration_finds_images_by_path(tmp_path: Path, checkpoint: Path, capsys) -> None:
    cams = read_middlebury_par(PAR)
    model = tmp_path / "sparse"
    model.mkdir()
    lines, cameras = [], []
    for i, name in enumerate((IMG0.name, IMG1.name), 1):
        K, R, t = cams[name]
        cameras.append(f"{i} PINHOLE 640 480 {K[0, 0]} {K[1, 1]} {K[0, 2]} {K[1, 2]}")
        q = rotation_matrix_to_quaternion(R).tolist()
        lines += [f"{i} {' '.join(f'{v:.17g}' for v in q + t.tolist())} {i} {TEMPLE.name}/{name}", ""]
    (model / "cameras.txt").write_text("\n".join(cameras) + "\n")
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    by_colmap, _ = _run([IMG0, IMG1, "--calib", model, "--pretrained", checkpoint, "--max-size", "240",
                         "--num-features", "300"], capsys)
    by_par, _ = _run([IMG0, IMG1, "--calib", PAR, "--pretrained", checkpoint, "--max-size", "240",
                      "--num-features", "300"], capsys)
    assert sum(by_colmap["K0"], []) == pytest.approx(sum(by_par["K0"], [])) and "ground_truth" in by_colmap
    assert by_colmap["ground_truth"] == pytest.approx(by_par["ground_truth"], abs=1e-3)


def test_match_through_the_cli(checkpoint: Path, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        cli_main(["match", str(IMG0), str(IMG1), "--calib", str(PAR), "--pretrained", str(checkpoint),
                  "--max-size", "240", "--num-features", "300"])
    assert done.value.code == 0
    assert KEYS <= set(json.loads(capsys.readouterr().out))


def test_match_errors(tmp_path: Path, checkpoint: Path) -> None:
    missing = tmp_path / "nope.png"
    with pytest.raises(SystemExit, match=f"no image file {missing}"):
        main([str(missing), str(IMG1), "--pretrained", str(checkpoint)])
    not_an_image = tmp_path / "text.png"
    not_an_image.write_text("hello")
    with pytest.raises(SystemExit, match="cannot read image .*text.png"):
        main([str(not_an_image), str(IMG1), "--pretrained", str(checkpoint)])
    with pytest.raises(SystemExit, match="no checkpoint at .*missing.pt"):
        main([str(IMG0), str(IMG1), "--pretrained", str(tmp_path / "missing.pt")])
    with pytest.raises(SystemExit, match="--K0 must be 'fx,fy,cx,cy'"):
        main([str(IMG0), str(IMG1), "--K0", "1,2,3", "--pretrained", str(checkpoint)])
    other = tmp_path / "other.png"
    other.write_bytes(IMG0.read_bytes())
    with pytest.raises(SystemExit, match="does not list image 'other.png'"):
        main([str(other), str(IMG1), "--calib", str(PAR), "--pretrained", str(checkpoint)])
    with pytest.raises(SystemExit, match="either --calib or --K0"):
        main([str(IMG0), str(IMG1), "--calib", str(PAR), "--K0", "1,1,1,1"])


def test_match_pretrained_true_without_shipped_weights_suggests_a_checkpoint(tmp_path, monkeypatch) -> None:
    import kornia_fn.pretrained

    monkeypatch.setitem(kornia_fn.pretrained.PRETRAINED_WEIGHTS, "any", tmp_path / "missing.pt")
    with pytest.raises(SystemExit, match="--pretrained any: this build ships no such weights.*Pass a checkpoint path"):
        main([str(IMG0), str(IMG1), "--calib", str(PAR)])
