"""``kornia-fn match`` without a calibration: EXIF focal lengths, ``--mode fundamental`` and ``--mode auto``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from conftest import TEMPLE, PAR, temple_image
from kornia_fn.tools.match import MatchError, main

IMG0, IMG1 = TEMPLE / temple_image(1), TEMPLE / temple_image(2)
pytestmark = pytest.mark.usefixtures("one_torch_thread")
FAST = ["--max-size", "320", "--features", "kornia-sift", "--num-features", "300"]


def _run(argv, capsys) -> tuple[dict, str]:
    assert main([str(a) for a in argv]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def _with_exif(source: Path, target: Path, f35: float) -> Path:
    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = f35  # FocalLengthIn35mmFilm
    Image.open(source).convert("RGB").save(target, exif=exif)
    return target


def test_exif_focal_length_is_used(tmp_path: Path, capsys) -> None:
    a, b = _with_exif(IMG0, tmp_path / "a.jpg", 50), _with_exif(IMG1, tmp_path / "b.jpg", 50)
    result, err = _run([a, b, *FAST], capsys)
    assert result["intrinsics"] == "exif" and result["mode"] == "essential" and "warning" not in err
    # 50 mm over the 35 mm frame's diagonal (43.27 mm) x the image's (800 px at full size), halved by --max-size 320
    assert result["K0"][0][0] == pytest.approx(50 / 43.2666 * 800 / 2, rel=1e-3)
    result, err = _run([a, IMG1, *FAST], capsys)  # image 1 has no EXIF: guessed, with the warning
    assert result["intrinsics"] == "exif (image0), approximate (image1)" and "approximate intrinsics" in err


def test_mode_fundamental(capsys) -> None:
    result, err = _run([IMG0, IMG1, "--mode", "fundamental", *FAST], capsys)
    assert result["mode"] == "fundamental" and result["intrinsics"] == "none" and "warning" not in err
    assert {"F", "num_inliers", "valid"} <= set(result) and not {"E", "R", "t", "K0"} & set(result)
    assert len(result["F"]) == 3 and result["valid"] is True
    assert isinstance(result["verified"], bool) and result["verification_score"] >= 0  # the rule on F's inliers
    last = err.strip().splitlines()[-1]
    assert last.startswith("kornia-fn match: verified") if result["verified"] else "do not trust this F" in last


def test_mode_auto_without_calibration_nor_exif_runs_fundamental(tmp_path: Path, capsys) -> None:
    result, err = _run([IMG0, IMG1, "--mode", "auto", *FAST], capsys)
    assert result["mode"] == "fundamental" and "warning" not in err
    a, b = _with_exif(IMG0, tmp_path / "a.jpg", 40), _with_exif(IMG1, tmp_path / "b.jpg", 40)
    result, _ = _run([a, b, "--mode", "auto", *FAST], capsys)
    assert result["mode"] == "essential" and result["intrinsics"] == "exif"
    result, _ = _run([IMG0, IMG1, "--mode", "auto", "--calib", PAR, *FAST], capsys)
    assert result["mode"] == "essential" and result["intrinsics"] == str(PAR)


def test_mode_fundamental_refuses_intrinsics() -> None:
    with pytest.raises(MatchError, match="--mode fundamental uses no intrinsics"):
        main([str(IMG0), str(IMG1), "--mode", "fundamental", "--calib", str(PAR)])


def test_mode_auto_in_fundamental_mode_says_it_skips_ransac(capsys) -> None:
    result, err = _run([IMG0, IMG1, "--mode", "auto", "--ransac", *FAST], capsys)
    assert result["mode"] == "fundamental" and "ransac" not in result and "K0" not in result
    assert "--ransac skipped: --mode auto runs in fundamental mode here" in err


def test_mode_auto_in_fundamental_mode_says_it_does_not_compare_gt(tmp_path: Path, capsys) -> None:
    picture = tmp_path / "m.png"
    result, err = _run([IMG0, IMG1, "--mode", "auto", "--gt", PAR, "--out", picture, *FAST], capsys)
    assert result["mode"] == "fundamental" and "ground_truth" not in result and picture.exists()
    assert f"--gt {PAR} not compared: --mode auto runs in fundamental mode here" in err
    assert "colours: ground truth" not in err
