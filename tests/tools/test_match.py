"""``kornia-fn match IMG0 IMG1`` (training/match.py) on two Middlebury temple images (Seitz et al., CVPR 2006).

A tiny random-weight checkpoint stands in for trained weights: the tests check the command's contract (JSON keys,
picture, warnings, errors), not the quality of the pose.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch

from kornia.geometry.conversions import rotation_matrix_to_quaternion

from kornia_fn.data.synthetic import make_two_view
from kornia_fn.geometry import ground_truth_motion
from kornia_fn.io import read_middlebury_par
from conftest import PAR, TEMPLE, temple_image

from kornia_fn.tools.cli import main as cli_main
from kornia_fn.tools.match import MatchError, main

IMG0, IMG1 = TEMPLE / temple_image(1), TEMPLE / temple_image(2)
pytestmark = pytest.mark.usefixtures("one_torch_thread")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
KEYS = {"image0", "image1", "features", "matcher", "weights", "mode", "intrinsics", "K0", "K1", "num_matches",
        "num_inliers", "valid", "verified", "verification_score", "no_parallax", "R", "t", "E", "F"}




@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoints) -> Path:
    return tiny_checkpoints(("ratio", "mutual"))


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
    # A valid PNG of both images side by side, under the legend's band (title, verdict, counts).
    assert picture.read_bytes()[:8] == PNG_SIGNATURE
    image = cv2.imread(str(picture))
    assert image.shape[1:] == (640, 3) and 240 + 20 < image.shape[0] < 240 + 160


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
    R, t = ground_truth_motion(a.R, a.t, b.R, b.t)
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
    with pytest.raises(SystemExit, match="--pretrained auto: this build ships no weights at .*missing.pt.*checkpoint"):
        main([str(IMG0), str(IMG1), "--calib", str(PAR)])  # the default: both shipped networks
    with pytest.raises(SystemExit, match="--pretrained any: this build ships no such weights.*Pass a checkpoint path"):
        main([str(IMG0), str(IMG1), "--calib", str(PAR), "--pretrained", "any"])


def test_the_tools_default_weights_are_both_networks_and_sift_matches_run_the_sift_weights() -> None:
    from kornia_fn.pretrained import PRETRAINED_WEIGHTS
    from kornia_fn.tools.common import AUTO_WEIGHTS, load_filter, weights_sha256

    fn, label = load_filter("auto")
    assert label == AUTO_WEIGHTS and load_filter("true")[1] == AUTO_WEIGHTS
    g = make_two_view(batch=1, n=200, dtype=torch.float32, seed=0, outliers=0.3)
    sift_like = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"],
                 "ratio": torch.rand(1, 200), "mutual": torch.ones(1, 200)}
    with torch.inference_mode():
        fn(sift_like)
        assert fn.last_weights == "sift"
        fn({k: v for k, v in sift_like.items() if k not in ("ratio", "mutual")})
        assert fn.last_weights == "any"
    # a resumed run tells the default from either single network
    digests = {weights_sha256(AUTO_WEIGHTS), *(weights_sha256(str(path)) for path in PRETRAINED_WEIGHTS.values())}
    assert len(digests) == 3 and weights_sha256("random") == "random"


def _no_matching(*args, **kwargs):
    raise AssertionError("features were computed before the arguments were checked")


def _picture(path: Path, height: int, width: int) -> Path:
    import cv2
    import numpy as np

    cv2.imwrite(str(path), (np.random.default_rng(0).random((height, width, 3)) * 255).astype(np.uint8))
    return path


@pytest.mark.parametrize("features", ["opencv-sift", "kornia-sift"])
def test_match_refuses_images_too_small_for_sift(tmp_path: Path, checkpoint: Path, features: str) -> None:
    for height, width in ((1, 1), (12, 40)):
        tiny = _picture(tmp_path / f"tiny{height}.png", height, width)
        with pytest.raises(MatchError, match=rf"image {re.escape(str(tiny))} is {width}x{height} pixels: kornia-fn "
                                             "match needs at least 16 pixels on each side"):
            main([str(tiny), str(tiny), "--features", features, "--pretrained", str(checkpoint)])
    with pytest.raises(MatchError, match=r"--max-size 8 shrinks image .* to 8x6 pixels.*raise --max-size"):
        main([str(IMG0), str(IMG1), "--max-size", "8", "--features", features, "--pretrained", str(checkpoint)])


def test_match_on_the_smallest_images_runs(checkpoint: Path, tmp_path: Path, capsys) -> None:
    smallest = _picture(tmp_path / "smallest.png", 16, 16)
    result, _ = _run([smallest, smallest, "--features", "kornia-sift", "--pretrained", checkpoint], capsys)
    assert result["num_matches"] < 8 and result["valid"] is False  # nothing to solve, but no crash


@pytest.mark.parametrize("value", ["0", "-3"])
def test_match_max_size_must_be_positive(value: str, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main([str(IMG0), str(IMG1), "--max-size", value])
    assert done.value.code == 2 and f"--max-size: must be at least 1, got {value}" in capsys.readouterr().err


def test_match_one_K_for_images_of_different_sizes(tmp_path: Path, checkpoint: Path, capsys) -> None:
    import cv2

    half = tmp_path / "half.jpg"
    cv2.imwrite(str(half), cv2.resize(cv2.imread(str(IMG1)), (320, 240)))
    for flag, other in (("--K0", "--K1"), ("--K1", "--K0")):
        with pytest.raises(MatchError, match=rf"different sizes \(640x480 and 320x240 pixels\): {flag} alone cannot "
                                             rf"describe both, pass {other} too"):
            main([str(IMG0), str(half), flag, "1520.4,1525.9,302.32,246.87", "--pretrained", str(checkpoint)])
    result, _ = _run([IMG0, half, "--K0", "1520.4,1525.9,302.32,246.87", "--K1", "760.2,763,151,123.4",
                      "--pretrained", checkpoint, "--num-features", "300"], capsys)
    assert result["K1"][0][0] == pytest.approx(760.2)


@pytest.mark.parametrize("calibration, message", [
    ({"K0": [[0, 0, 0], [0, 0, 0], [0, 0, 0]]}, r"calib\.json: K0 is singular or invalid: focal lengths"),
    ({"K0": [[1500, 0, 320], [0, 1500, 240], [0, 0, 1]], "K1": [[1500, 0, 320], [0, 1500, 240], [0, 0, 0]]},
     r"calib\.json: K1 must be pinhole intrinsics with last row \[0, 0, 1\]"),
    ({"K0": [[1500, 4, 320], [0, 1500, 240], [0, 0, 1]]}, r"calib\.json: K0 has a skew K\[0, 1\] of 4 px"),
    ({"K0": [[1500, 0, 320], [0, 1500, 240], [0, 0, 1]], "R": [[0] * 3] * 3, "t": [1, 0, 0]},
     r"calib\.json: the rotation R is not a rotation"),
    ({"K0": [[1500, 0, 320], [0, 1500, 240], [0, 0, 1]], "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 0]},
     r"calib\.json: the translation t is zero"),
    ({"K0": [[True, 0, 320], [0, 1500, 240], [0, 0, 1]]}, r"calib\.json: 'K0' must be a list of numbers"),
    ({"K0": [[10 ** 400, 0, 320], [0, 1500, 240], [0, 0, 1]]}, r"calib\.json: 'K0' must be a list of numbers"),
    ({"K0": [[1500, 0, 320], [0, 1500, 240], [0, 0, 1]], "t": [1, 0, 0]},
     r"calib\.json: 't' without 'R': the ground-truth motion needs both"),
])
def test_match_bad_json_calibration(tmp_path: Path, checkpoint: Path, calibration: dict, message: str) -> None:
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(calibration))
    with pytest.raises(MatchError, match=message):
        main([str(IMG0), str(IMG1), "--calib", str(path), "--pretrained", str(checkpoint)])


@pytest.mark.parametrize("value, message", [("nan,1500,320,240", "--K0 contains 1 NaN or inf value"),
                                            ("1500,inf,320,240", "--K0 contains 1 NaN or inf value"),
                                            ("0,1500,320,240", "--K0 is singular or invalid")])
def test_match_bad_K_flags(checkpoint: Path, value: str, message: str) -> None:
    with pytest.raises(MatchError, match=message):
        main([str(IMG0), str(IMG1), f"--K0={value}", "--pretrained", str(checkpoint)])


def test_match_errors_print_one_line_without_a_traceback(checkpoint: Path) -> None:
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "kornia_fn.tools.cli", "match", str(IMG0), str(IMG1),
                             "--K0=nan,1500,320,240", "--pretrained", str(checkpoint)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1 and result.stdout == ""
    assert result.stderr.strip() == "kornia-fn match: --K0 contains 1 NaN or inf value(s)."


def test_match_checks_the_picture_path_before_the_work(tmp_path: Path, checkpoint: Path, capsys,
                                                       monkeypatch) -> None:
    import kornia_fn.tools.match as match_tool

    monkeypatch.setattr(match_tool, "image_features", _no_matching)
    existing = tmp_path / "old.png"
    existing.write_bytes(b"old picture")
    for out, message in ((tmp_path / "x.xyz", r"OpenCV cannot write pictures with extension '\.xyz'"),
                         (existing, r"--out: .*old\.png exists; pass --overwrite"),
                         (tmp_path, "--out: .* is a folder")):
        with pytest.raises(MatchError, match=message):
            main([str(IMG0), str(IMG1), "--out", str(out), "--pretrained", str(checkpoint)])
    assert existing.read_bytes() == b"old picture" and sorted(p.name for p in tmp_path.iterdir()) == ["old.png"]
    monkeypatch.undo()
    result, _ = _run([IMG0, IMG1, "--out", existing, "--overwrite", "--pretrained", checkpoint, "--max-size", "240",
                      "--num-features", "300"], capsys)
    assert result["picture"] == str(existing) and existing.read_bytes()[:8] == PNG_SIGNATURE
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.png"]


def test_match_refuses_calibration_names_outside_the_image_folder(tmp_path: Path, checkpoint: Path) -> None:
    lines = PAR.read_text().splitlines()
    lines[1] = " ".join(["../" + lines[1].split()[0], *lines[1].split()[1:]])
    par = tmp_path / "escape_par.txt"
    par.write_text("\n".join(lines) + "\n")
    with pytest.raises(MatchError, match=rf"{re.escape(str(par))}, line 2: image name '\.\./templeSR0001\.jpg' "
                                         "leaves the image folder"):
        main([str(IMG0), str(IMG1), "--calib", str(par), "--pretrained", str(checkpoint)])


@pytest.mark.parametrize("collection", [False, True])
def test_match_downscales_to_1600_px_unless_lifted_with_a_warning(tmp_path: Path, collection: bool, capsys,
                                                                  monkeypatch) -> None:
    import kornia_fn.tools.match as match
    import kornia_fn.tools.match_collection as match_collection
    from kornia_fn.tools.common import DEFAULT_MAX_SIZE

    sizes: list = []

    def run(args, parser):  # the collection's settings and its image loader take args.max_size
        sizes.append(args.max_size)
        return 0

    def load_image(path, max_size):
        sizes.append(max_size)
        raise MatchError("stop")

    monkeypatch.setattr(match_collection, "run", run)
    monkeypatch.setattr(match, "load_image", load_image)
    for extra, expected in (([], 1600), (["--max-size", "none"], None), (["--max-size", "2000"], 2000),
                            (["--max-size", "800"], 800)):
        if collection:
            assert main(["--images", str(tmp_path), "--exhaustive", *extra]) == 0
        else:
            with pytest.raises(MatchError, match="stop"):
                main([str(IMG0), str(IMG1), *extra])
        err = capsys.readouterr().err
        assert sizes.pop() == expected and not sizes
        assert ("warning: --max-size" in err) == (expected is None or expected > DEFAULT_MAX_SIZE), err


def test_match_calib_that_is_a_binary_file_is_named(tmp_path: Path) -> None:
    binary = tmp_path / "calib_par.txt"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(MatchError, match=rf"^kornia-fn match: {re.escape(str(binary))}: not a text file \(byte 0 is not UTF-8\)"):
        main([str(IMG0), str(IMG1), "--calib", str(binary)])


def test_match_warns_when_both_images_are_one(tmp_path: Path, checkpoint: Path, capsys) -> None:
    copy = tmp_path / "copy.jpg"
    copy.write_bytes(IMG0.read_bytes())
    link = tmp_path / "link.jpg"
    link.symlink_to(IMG0)
    small = ["--pretrained", checkpoint, "--K0", "1500,1500,320,240", "--max-size", "240", "--num-features", "150"]
    for other, how in ((IMG0, "the same file"), (link, "the same file"), (copy, r"identical files \(the same bytes\)")):
        _, err = _run([IMG0, other, *small], capsys)
        assert re.search(rf"warning: .*{IMG0.name} and .*{other.name} are {how}: an image matched with itself", err)
    _, err = _run([IMG0, IMG1, *small], capsys)
    assert "matched with itself" not in err


@pytest.mark.parametrize("other, verified", [(2, True), (16, False)])  # 23 and 165 degrees apart
def test_match_json_and_summary_carry_the_verification_decision(other: int, verified: bool, capsys) -> None:
    """The shipped weights: a neighbour is verified with a good pose; a view from the far side is not, and the
    summary line says its pose is not to be trusted."""
    result, err = _run([IMG0, TEMPLE / temple_image(other), "--calib", PAR], capsys)
    assert result["valid"] is True and result["verified"] is verified
    last = err.strip().splitlines()[-1]
    if verified:
        assert result["verification_score"] >= 40.0 and result["ground_truth"]["pose_error_deg"] < 5.0
        assert last.startswith("kornia-fn match: verified: verification score")
    else:  # the line names the part of the rule the pair fails
        assert "NOT VERIFIED" in last and "do not trust this pose" in last
        if result["num_inliers"] < 15:
            assert f"{result['num_inliers']} robust inliers < 15" in last
        else:
            assert result["verification_score"] < 40.0 and "< 40.0 over" in last


def test_match_without_a_robust_step_has_no_verdict(capsys) -> None:
    result, err = _run([IMG0, IMG1, "--calib", PAR, "--pretrained", "false", "--num-features", "300"], capsys)
    assert result["verified"] is None and result["verification_score"] is None
    assert "no verification decision (no robust step: random weights)" in err.strip().splitlines()[-1]


def test_early_decision_accepts_only_on_given_intrinsics(checkpoint: Path, capsys, screen_settings) -> None:
    """--early-decision screens the pair in any case; it accepts early only on intrinsics the user gave (--calib,
    --K0/--K1), not on EXIF or guessed ones (docs/sfm.md, "No acceptance without --calib")."""
    from kornia_fn.tools.common import SFM_SCREEN_ACCEPT, SFM_SCREEN_ITERATIONS

    seen = screen_settings
    small = ["--pretrained", checkpoint, "--max-size", "320", "--num-features", "300", "--early-decision"]
    for given in (["--calib", PAR], ["--K0", "1520.4,1525.9,302.32,246.87"], []):
        _run([IMG0, IMG1, *given, *small], capsys)
    assert seen == [(SFM_SCREEN_ITERATIONS, SFM_SCREEN_ACCEPT)] * 2 + [(SFM_SCREEN_ITERATIONS, 0.0)]


def test_the_verdict_line_names_too_few_distinctive_inliers() -> None:
    from kornia_fn.sfm.verification import VerificationConfig
    from kornia_fn.tools.match import verdict_line

    out = {"valid": torch.tensor(True), "verified": torch.tensor(False), "inliers": torch.arange(2000) < 300,
           "verification_score": torch.tensor(120.0)}
    distinct = torch.arange(2000) % 50 == 0  # 6 of the 300 inliers
    line = verdict_line(out, VerificationConfig(), distinct=distinct)
    assert line.startswith("NOT VERIFIED: 6 of its 300 robust inliers pass the ratio test and the mutual check, < 10")
    invalid = {**out, "valid": torch.tensor(False), "inliers": torch.zeros(2000, dtype=torch.bool),
               "verification_score": torch.tensor(0.0)}
    assert "no valid fit (too few matches, degenerate ones, or no parallax" in verdict_line(invalid, VerificationConfig())
    turned = {**invalid, "no_parallax": torch.tensor(True), "inliers": torch.arange(2000) < 1400}
    assert verdict_line(turned, VerificationConfig()).startswith(
        "NOT VERIFIED: no parallax: a rotation alone explains 1400 matches")


def test_a_calibration_of_another_image_size_is_warned_of(tmp_path: Path, checkpoint: Path, capsys) -> None:
    import cv2

    half = tmp_path / "half"  # the temple's images downscaled since the calibration: its K is for 640 x 480
    half.mkdir()
    for image in (IMG0, IMG1):
        cv2.imwrite(str(half / image.name), cv2.resize(cv2.imread(str(image)), (320, 240)))
    _, err = _run([half / IMG0.name, half / IMG1.name, "--calib", PAR, "--pretrained", checkpoint], capsys)
    assert re.search(rf"kornia-fn match: warning: {re.escape(str(PAR))}: the principal point of 2 image\(s\) is far "
                     rf"from the image centre: .*{IMG0.name} \(principal point .* image 320x240\).* Is .* for another "
                     "image size", err), err
    assert main(["--images", str(half), "--exhaustive", "--calib", str(PAR), "--pretrained", str(checkpoint),
                 "--results", str(tmp_path / "r.jsonl"), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert err.count("kornia-fn match: warning: --calib: the principal point of 1 image(s) is far") == 2, err
    _, err = _run([IMG0, IMG1, "--calib", PAR, "--pretrained", checkpoint, "--max-size", "320"], capsys)
    assert "principal point" not in err  # the files' own size, loaded downscaled: as calibrated
