"""``kornia-fn dump`` (training/dump.py) on the Middlebury temple ring (Seitz et al., CVPR 2006).

Two or three pairs at half size are dumped, read back with the training reader (``OANetPairs``), and checked against
the known geometry: OANet's keys and shapes, unit translations, the rotation of ``ground_truth_motion``, labels that agree
with the stored coordinates, and a meaningful inlier share.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from kornia.geometry.conversions import rotation_matrix_to_quaternion

from kornia_fn.geometry import essential_from_pose, ground_truth_motion, symmetric_epipolar_distance
from kornia_fn.io import (
    read_colmap_images,
    read_colmap_model,
    read_middlebury_par,
    scale_intrinsics,
)
from conftest import PAR, TEMPLE, temple_image

from kornia_fn.collection import select_pairs_by_covisibility, select_pairs_by_rotation
from kornia_fn.data.oanet import OANET_KEYS, OANetPairs
from kornia_fn.tools.dump import main
from kornia_fn_training.data import OANetDataModule

pytestmark = pytest.mark.usefixtures("one_torch_thread")




def _run(argv: list[str], capsys) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_rotation_pairs_of_the_temple() -> None:
    cams = read_middlebury_par(PAR)
    pairs = select_pairs_by_rotation(cams, 5, 40)
    assert len(pairs) == 13 and all(5 <= p.angle_deg <= 40 for p in pairs)
    # Views 1 and 11 are the same camera (longitude -180 = 180): no baseline, not a pair.
    assert (temple_image(1), temple_image(11)) not in {(p.name0, p.name1) for p in pairs}
    assert sum(abs(p.angle_deg - 23.0) < 0.5 for p in pairs) == 12


def test_dump_middlebury_reads_back_with_the_known_geometry(tmp_path: Path, capsys) -> None:
    out = tmp_path / "temple.hdf5"
    summary = _run(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--max-pairs", "3",
                    "--max-size", "320", "--no-progress"], capsys)
    assert summary["pairs_written"] == 3 and summary["pairs_skipped"] == []
    with h5py.File(out, "r") as file:  # OANet's exact layout: one group per key, datasets "0", "1", ...
        assert sorted(file.keys()) == sorted(OANET_KEYS)
        n = file["xs"]["0"].shape[1]
        shapes = {key: file[key]["0"].shape for key in OANET_KEYS}
        assert all(file[key]["0"].dtype == np.float32 for key in OANET_KEYS)
        assert sorted(file["xs"].keys()) == ["0", "1", "2"]
    assert shapes == {"xs": (1, n, 4), "ys": (n, 1), "Rs": (3, 3), "ts": (3, 1), "ratios": (n,), "mutuals": (n,),
                      "cx1s": (1,), "cy1s": (1,), "cx2s": (1,), "cy2s": (1,), "f1s": (1, 2), "f2s": (1, 2)}
    cams = read_middlebury_par(PAR)
    pairs = OANetPairs(out, side_info=("ratios", "mutuals"))
    assert len(pairs) == 3
    for item, record in zip(pairs, summary["pairs"]):
        a, b = (cams[name] for name in record["pair"])
        R, t = ground_truth_motion(a.R, a.t, b.R, b.t)
        torch.testing.assert_close(item["R"].double(), R, atol=1e-6, rtol=0)
        torch.testing.assert_close(item["t"].double()[:, 0], t / t.norm(), atol=1e-6, rtol=0)
        assert item["t"].norm().item() == pytest.approx(1.0, abs=1e-6)
        # Intrinsics of the half-size images.
        assert item["K0"][0, 0].item() == pytest.approx(a.K[0, 0].item() / 2, rel=1e-5)
        # Labels agree with the stored coordinates and the stored pose.
        xs = item["xs"].double()[None]
        ys = symmetric_epipolar_distance(xs[..., :2], xs[..., 2:], essential_from_pose(item["R"].double()[None],
                                                                                          item["t"].double()[None]))
        torch.testing.assert_close(item["ys"].double(), ys[0], atol=1e-6, rtol=1e-3)
        share = float(item["labels"].double().mean())
        assert share > 0.05 and share == pytest.approx(record["inlier_ratio"], abs=1e-3)
        ratio, mutual = item["side"][:, 0], item["side"][:, 1]
        assert bool(((ratio >= 0) & (ratio <= 1)).all()) and set(mutual.unique().tolist()) <= {0.0, 1.0}
    # It trains unchanged: the data module of `kornia-fn fit` batches it.
    dm = OANetDataModule(root=str(tmp_path), train_file=out.name, val_file=out.name, test_file=out.name,
                         batch_size=2)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["xs"].shape[0] == 2 and batch["xs"].shape[-1] == 4


def _colmap_from_par(folder: Path, names: list[str], scale: float = 1.0) -> None:
    """The temple's cameras as a COLMAP text model, with made-up 3D point ids: neighbours share more points.

    ``scale`` writes the cameras as calibrated on images ``scale`` times the size of the files.
    """
    cams = read_middlebury_par(PAR)
    folder.mkdir()
    cameras, images = [], ["# Image list with two lines of data per image:"]
    for i, name in enumerate(names, 1):
        K, R, t = cams[name]
        K = scale_intrinsics(K, scale, scale)
        cameras.append(f"{i} PINHOLE {round(640 * scale)} {round(480 * scale)} {K[0, 0]:.6f} {K[1, 1]:.6f} "
                       f"{K[0, 2]:.6f} {K[1, 2]:.6f}")
        q = rotation_matrix_to_quaternion(R).tolist()
        images.append(f"{i} {' '.join(f'{v:.17g}' for v in q + t.tolist())} {i} {name}")
        ids = range(100 * i, 100 * i + 300)  # image i shares 200 points with i + 1, 100 with i + 2
        images.append(" ".join(f"1.0 2.0 {p}" for p in ids) + " 5.0 5.0 -1")
    (folder / "cameras.txt").write_text("\n".join(cameras) + "\n")
    (folder / "images.txt").write_text("\n".join(images) + "\n")


def test_dump_colmap_covisibility_with_kornia_sift(tmp_path: Path, capsys) -> None:
    names = [temple_image(1), temple_image(2), temple_image(3)]
    _colmap_from_par(tmp_path / "sparse", names, scale=2.0)  # calibrated at 1280 x 960, files are 640 x 480
    pairs = select_pairs_by_covisibility(read_colmap_images(tmp_path / "sparse" / "images.txt"),
                                         read_colmap_model(tmp_path / "sparse"), min_shared=150)
    assert [(p.name0, p.name1, p.shared_points) for p in pairs] == [
        (names[0], names[1], 200), (names[1], names[2], 200)]
    out = tmp_path / "colmap.hdf5"
    summary = _run(["--images", str(TEMPLE), "--colmap", str(tmp_path / "sparse"), "--out", str(out),
                    "--pairs-by", "covisibility", "--min-shared", "150", "--max-pairs", "1",
                    "--features", "kornia-sift", "--num-features", "500", "--max-size", "320", "--no-progress"],
                   capsys)
    assert summary["pairs_written"] == 1 and summary["features"] == "kornia-sift"
    record = summary["pairs"][0]
    assert record["shared_points"] == 200 and record["matches"] <= 500
    item = OANetPairs(out)[0]
    cams = read_middlebury_par(PAR)
    a, b = (cams[name] for name in record["pair"])
    torch.testing.assert_close(item["R"].double(), ground_truth_motion(a.R, a.t, b.R, b.t)[0], atol=1e-5, rtol=0)
    # K follows the calibration's size (1280) down to the dumped size (320): a quarter.
    torch.testing.assert_close(item["K0"].double(), scale_intrinsics(a.K, 0.5, 0.5), atol=1e-3, rtol=1e-5)
    assert float(item["labels"].double().mean()) > 0.05


def test_dump_errors(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as error:
        main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(tmp_path / "x.hdf5"),
              "--pairs-by", "covisibility"])
    assert error.value.code == 2 and "needs a COLMAP model" in capsys.readouterr().err
    # No pair in the angle range: a message, exit status 1, no file.
    assert main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(tmp_path / "x.hdf5"),
                 "--min-angle", "10", "--max-angle", "20"]) == 1
    assert "no pair matches the selection" in capsys.readouterr().err and not (tmp_path / "x.hdf5").exists()
    # Images missing from the folder: named before any work is done, in one line.
    with pytest.raises(SystemExit, match=rf"^kornia-fn dump: .* not in {re.escape(str(tmp_path))}: .*{temple_image(1)}"):
        main(["--images", str(tmp_path), "--middlebury", str(PAR), "--out", str(tmp_path / "x.hdf5")])


def _binary(path: Path) -> Path:
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe binary")
    return path


@pytest.mark.parametrize("args, code, message", [
    (["--middlebury", "nope_par.txt"], 1, r"calibration file not found: .*nope_par\.txt"),
    (["--middlebury", "binary_par.txt"], 1, r"binary_par\.txt: not a text file \(byte 0 is not UTF-8\)"),
    (["--middlebury", "nan_par.txt"], 1, r"nan_par\.txt, line 2: K of templeSR0001\.png contains 1 NaN"),
    (["--colmap", "no_model"], 1, r"no_model"),
    (["--colmap", "half_model"], 1, r"half_model"),
    (["--colmap", "binary_model"], 1, r"binary_model/cameras\.txt: not a text file"),
    (["--middlebury", str(PAR), "--min-angle", "50", "--max-angle", "10"], 2, r"--min-angle 50\.0 is above --max-angle 10"),
    (["--middlebury", str(PAR), "--min-angle", "60"], 2,
     r"--min-angle 60\.0 is above --max-angle 40\.0 \(--max-angle defaults to 40\.0 with --pairs-by rotation\)"),
    (["--middlebury", str(PAR), "--min-angle", "nan"], 2, r"--min-angle: an angle in degrees between 0 and 180, got nan"),
    (["--middlebury", str(PAR), "--max-angle", "-5"], 2, r"--max-angle: an angle in degrees between 0 and 180, got -5"),
])
def test_dump_bad_inputs_are_one_line_naming_the_file(tmp_path: Path, monkeypatch, capsys, args, code, message):
    monkeypatch.chdir(tmp_path)
    _binary(tmp_path / "binary_par.txt")
    lines = PAR.read_text().splitlines()
    fields = lines[1].split()
    fields[0], fields[1] = "templeSR0001.png", "nan"
    (tmp_path / "nan_par.txt").write_text("\n".join([lines[0], " ".join(fields), *lines[2:]]) + "\n")
    (tmp_path / "half_model").mkdir()
    (tmp_path / "half_model" / "cameras.txt").write_text("")
    (tmp_path / "binary_model").mkdir()
    _binary(tmp_path / "binary_model" / "cameras.txt")
    (tmp_path / "binary_model" / "images.txt").write_text("")
    with pytest.raises(SystemExit) as exit_:
        main(["--images", str(TEMPLE), "--out", str(tmp_path / "x.hdf5"), *args])
    text = str(exit_.value.code) if code == 1 else capsys.readouterr().err.strip().splitlines()[-1]
    assert (1 if isinstance(exit_.value.code, str) else exit_.value.code) == code
    assert len(text.splitlines()) == 1 and re.search(message, text), text
    assert not (tmp_path / "x.hdf5").exists()


def test_dump_trains_with_kornia_fn_fit_unchanged(tmp_path: Path, capsys, monkeypatch) -> None:
    """`kornia-fn fit` on a dumped file: the tiny config, only the data module pointed at the dump."""
    from kornia_fn.tools.cli import main as cli_main

    out = tmp_path / "temple.hdf5"
    _run(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--max-pairs", "4",
          "--max-size", "320", "--no-progress"], capsys)
    config = Path(__file__).resolve().parents[2] / "training" / "configs" / "tiny.yaml"
    monkeypatch.chdir(tmp_path)  # the tiny config logs to runs/tiny relative to the working folder
    cli_main(["fit", "-c", str(config), "--data", "kornia_fn_training.data.OANetDataModule", "--data.root", str(tmp_path),
              "--data.train_file", out.name, "--data.val_file", out.name, "--data.test_file", out.name,
              "--data.batch_size", "2", "--data.num_correspondences", "256", "--trainer.max_steps", "2",
              "--trainer.val_check_interval", "2"])
    assert list(tmp_path.glob("runs/tiny/**/last.ckpt"))


def _no_features(*args, **kwargs):
    raise AssertionError("features were computed before the output path was checked")


def test_dump_checks_out_before_any_feature(tmp_path: Path, capsys, monkeypatch) -> None:
    from kornia_fn.tools.features import FeatureCache

    monkeypatch.setattr(FeatureCache, "get", _no_features)
    existing = tmp_path / "old.hdf5"
    existing.write_bytes(b"old content")
    for out, message in ((tmp_path, "is a folder"), (existing, "old.hdf5 exists; pass --overwrite")):
        with pytest.raises(SystemExit) as error:
            main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--no-progress"])
        err = capsys.readouterr().err
        assert error.value.code == 2 and f"--out: {out}" in err and message in err
    assert existing.read_bytes() == b"old content"
    with pytest.raises(SystemExit) as error:
        main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(existing), "--max-size", "0"])
    assert error.value.code == 2 and "--max-size: must be at least 1, got 0" in capsys.readouterr().err


def test_dump_that_would_write_no_pair_fails_and_keeps_the_old_file(tmp_path: Path, capsys) -> None:
    out = tmp_path / "temple.hdf5"
    _run(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--max-pairs", "1",
          "--max-size", "320", "--no-progress"], capsys)
    before = out.read_bytes()
    # Three keypoints per image cannot give the eight matches a pair needs: every pair is skipped.
    with pytest.raises(SystemExit, match=r"none of the 2 pair\(s\) has enough matches to be written .*matches \(< 8\)"
                                         r".*temple\.hdf5 is not written \(an existing file is left as it was\)"):
        main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--max-pairs", "2",
              "--max-size", "320", "--num-features", "3", "--no-progress", "--overwrite"])
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["temple.hdf5"]
    summary = _run(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--max-pairs", "2",
                    "--max-size", "320", "--no-progress", "--overwrite"], capsys)
    assert summary["pairs_written"] == 2 and len(OANetPairs(out)) == 2


@pytest.mark.parametrize("name", ["../templeSR0001.jpg", "/etc/templeSR0001.jpg", "sub/../../templeSR0001.jpg"])
def test_dump_refuses_image_names_outside_the_folder(tmp_path: Path, name: str, monkeypatch) -> None:
    from kornia_fn.tools.features import FeatureCache

    monkeypatch.setattr(FeatureCache, "get", _no_features)
    lines = PAR.read_text().splitlines()
    lines[1] = " ".join([name, *lines[1].split()[1:]])
    par = tmp_path / "escape_par.txt"
    par.write_text("\n".join(lines) + "\n")
    with pytest.raises(SystemExit, match=rf"kornia-fn dump: {re.escape(str(par))}, line 2: image name "
                                         rf"{re.escape(repr(name))} leaves the image folder"):
        main(["--images", str(TEMPLE), "--middlebury", str(par), "--out", str(tmp_path / "x.hdf5")])
    assert not (tmp_path / "x.hdf5").exists()


def test_dump_never_writes_over_its_calibration_or_an_image(tmp_path, capsys) -> None:
    import shutil

    folder = tmp_path / "images"
    folder.mkdir()
    for index in (1, 2):
        shutil.copy(TEMPLE / temple_image(index), folder / temple_image(index))
    calib = folder / "templeSR_par.txt"
    shutil.copy(PAR, calib)
    before = calib.read_bytes()
    for out in (calib, folder / temple_image(1)):
        with pytest.raises(SystemExit) as done:
            main(["--images", str(folder), "--middlebury", str(calib), "--out", str(out), "--overwrite"])
        assert done.value.code == 2 and "is the input" in capsys.readouterr().err
    assert calib.read_bytes() == before


def test_a_two_image_json_calibration_is_named_for_a_collection(tmp_path, capsys) -> None:
    from kornia_fn.tools import reconstruct

    calib = tmp_path / "k.json"
    calib.write_text('{"K0": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}')
    with pytest.raises(SystemExit) as done:
        main(["--images", str(TEMPLE), "--middlebury", str(calib), "--out", str(tmp_path / "d.hdf5")])
    assert done.value.code == 2 and "is a JSON calibration, which describes two images" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="is a JSON calibration, which describes two images"):
        reconstruct.main(["--images", str(TEMPLE), "--exhaustive", "--calib", str(calib), "--out",
                          str(tmp_path / "o"), "--no-progress"])
    assert not (tmp_path / "o").exists() and not (tmp_path / "d.hdf5").exists()
