"""A COLMAP calibration states the image size its cameras belong to: images resized since get their K scaled to
the files, in every tool (a pose from the calibrated K on a resized image was 11 degrees off, and verified)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest
import torch

from conftest import PAR, TEMPLE, temple_image, temple_model
from kornia_fn.io import read_colmap_model, scale_intrinsics
from kornia_fn.tools import reconstruct
from kornia_fn.tools.common import in_file_pixels
from kornia_fn.tools.match import main as match_main

pytestmark = pytest.mark.usefixtures("one_torch_thread")
NAMES = [temple_image(3), temple_image(4), temple_image(5)]
SCALE = 0.75  # the model's 640 x 480 against files of 480 x 360


@pytest.fixture
def resized(tmp_path: Path) -> tuple[Path, Path]:
    model = temple_model(tmp_path / "model", NAMES)
    folder = tmp_path / "images"
    folder.mkdir()
    for name in NAMES:
        cv2.imwrite(str(folder / name), cv2.resize(cv2.imread(str(TEMPLE / name)), (480, 360)))
    return folder, model


def _scaled(K: torch.Tensor) -> torch.Tensor:
    return scale_intrinsics(K, SCALE, SCALE)  # pixel centres aligned, as the tools' own downscaling


def test_in_file_pixels_scales_a_colmap_camera_and_leaves_a_par_file_alone(resized) -> None:
    _, model = resized
    K = read_colmap_model(model)[NAMES[0]].K
    assert torch.allclose(in_file_pixels(K, model, NAMES[0], (360, 480)), _scaled(K))
    assert torch.equal(in_file_pixels(K, model, NAMES[0], (480, 640)), K)
    assert torch.equal(in_file_pixels(K, PAR, NAMES[0], (360, 480)), K)  # a par file states no size


def test_match_and_reconstruct_use_the_files_pixels(resized, tmp_path, capsys) -> None:
    folder, model = resized
    K = {name: camera.K for name, camera in read_colmap_model(model).items()}
    assert match_main([str(folder / NAMES[0]), str(folder / NAMES[1]), "--calib", str(model), "--num-features",
                       "300"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert torch.allclose(torch.tensor(record["K0"], dtype=torch.float64), _scaled(K[NAMES[0]]), atol=1e-3)

    results = tmp_path / "r.jsonl"
    assert match_main(["--images", str(folder), "--exhaustive", "--calib", str(model), "--results", str(results),
                       "--num-features", "300", "--no-progress"]) == 0
    first = json.loads(results.read_text().splitlines()[1])
    assert torch.allclose(torch.tensor(first["K0"], dtype=torch.float64), _scaled(K[first["name0"]]), atol=1e-3)

    cameras = reconstruct.read_calibration(model, NAMES)
    images, _, _ = reconstruct.load_images(folder, NAMES, cameras, "opencv-sift", 300, None, calibration=model)
    assert torch.allclose(images[NAMES[2]].K, _scaled(K[NAMES[2]]), atol=1e-6)
