"""kornia-fn reconstruct against hostile input: a user's files in OUT, changed images, damaged outputs, bad flags,
two runs at once, Ctrl-C, removed images, misplaced calibrations, images without keypoints."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

pycolmap = pytest.importorskip("pycolmap")

from conftest import TEMPLE, temple_folder, temple_image  # noqa: E402
from test_reconstruct_resume import VIEWS, _args  # noqa: E402
from kornia_fn.sfm import pairs  # noqa: E402
from kornia_fn.tools import reconstruct  # noqa: E402


def _run(*argv: str) -> dict:
    return reconstruct.run(reconstruct._parser().parse_args(list(argv)))


@pytest.fixture
def views(tmp_path: Path) -> Path:
    return temple_folder(tmp_path / "images", [temple_image(index) for index in VIEWS], copy=True)


@pytest.fixture
def done(views: Path, tmp_path: Path, one_torch_thread) -> Path:
    """An OUT of a finished run on the three views."""
    out = tmp_path / "out"
    assert _run(*_args(views, out))["registered"] >= 2
    return out


@pytest.mark.parametrize("what", ["sparse/0", "summary.json", "features.pt", "pairs.txt", "database.db"])
def test_1_outputs_without_a_state_file_are_refused_and_kept(views: Path, tmp_path: Path, what: str) -> None:
    out = tmp_path / "mine"
    path = out / what
    if what.startswith("sparse"):
        path.mkdir(parents=True)
        (path / "cameras.bin").write_bytes(b"my model")
    else:
        out.mkdir()
        path.write_bytes(b"mine")
    shown = what.split("/")[0] + ("/" if "/" in what else "")
    with pytest.raises(SystemExit, match=rf"holds {shown} but no reconstruct\.json.*--overwrite.*another --out"):
        _run(*_args(views, out))
    kept = path / "cameras.bin" if what.startswith("sparse") else path
    assert kept.read_bytes() in (b"my model", b"mine") and sorted(os.listdir(out)) == [what.split("/")[0]]


def test_2_an_image_replaced_under_its_name_is_refused(done: Path, views: Path) -> None:
    stored = torch.load(done / "features.pt", weights_only=True)
    assert all(len(entry["sha256"]) == 64 for entry in stored.values())
    shutil.copy(TEMPLE / temple_image(9), views / temple_image(4))
    with pytest.raises(SystemExit, match=rf"{temple_image(4)} of .* changed since .*'s run.*--overwrite"):
        _run(*_args(views, done))
    shutil.copy(TEMPLE / temple_image(4), views / temple_image(4))
    for entry in stored.values():  # a features file of an older version: no hashes, refused too
        del entry["sha256"]
    torch.save(stored, done / "features.pt")
    with pytest.raises(SystemExit, match=r"features\.pt holds no file hashes .*--overwrite"):
        _run(*_args(views, done))


@pytest.mark.parametrize("damage", ["points3D.bin", "images.bin"])
def test_3_a_damaged_model_is_made_again(done: Path, views: Path, capsys, monkeypatch, damage: str) -> None:
    path = done / "sparse" / damage
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    capsys.readouterr()
    read = pycolmap.Reconstruction  # a truncated points3D.bin: minutes and gigabytes in pycolmap's reader
    damaged = path.read_bytes()

    def read_unless_damaged(*a):  # the new model (cameras.png reads it) may be read, the damaged one never
        if path.exists() and path.read_bytes() == damaged:
            pytest.fail(f"read the damaged model {a}")
        return read(*a)

    monkeypatch.setattr(pycolmap, "Reconstruction", read_unless_damaged)
    again = _run(*_args(views, done))
    assert "is damaged and cannot be read" in capsys.readouterr().err and again["reused"]["model"] is False
    assert again["registered"] >= 2 and read(str(done / "sparse")).num_reg_images() >= 2
    state = json.loads((done / reconstruct.STATE_FILE).read_text())
    del state["model"]["sha256"]  # an older version's run: no hash to check the model against, mapped again
    (done / reconstruct.STATE_FILE).write_text(json.dumps(state))
    assert _run(*_args(views, done))["reused"]["model"] is False
    assert "an older version wrote no hash" in capsys.readouterr().err
    monkeypatch.undo()
    assert _run(*_args(views, done))["reused"]["model"] is True


@pytest.mark.parametrize("damage", ["junk", "truncated"])
def test_4_a_damaged_database_is_a_clear_error(done: Path, views: Path, monkeypatch, damage: str) -> None:
    database = done / "database.db"
    data = database.read_bytes()
    database.write_bytes(b"not a database at all" if damage == "junk" else data[:4096])
    monkeypatch.setattr(reconstruct, "load_images", lambda *a, **k: pytest.fail("features before the error"))
    with pytest.raises(reconstruct.ReconstructError, match=r"database\.db is not a COLMAP database .*damaged.*--overwrite"):
        _run(*_args(views, done))


def test_5_an_out_that_cannot_be_made(views: Path, tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit, match=r"cannot be made: .*file is a file, not a folder"):
        _run(*_args(views, tmp_path / "file" / "out"))
    with pytest.raises(SystemExit, match=r"--out /proc/nope.*cannot be made"):
        _run(*_args(views, Path("/proc/nope")))


@pytest.mark.parametrize("flags, message", [
    (["--num-threads", "-7"], "--num-threads: must be -1 (all cores) or a count from 1"),
    (["--num-threads", "0"], "--num-threads: must be -1"),
    (["--seed", "-1"], "--seed: must be from 0 to 2147483647"),
    (["--seed", str(2**31)], "--seed: must be from 0 to 2147483647"),
    (["--num-features", "99999999999"], "--num-features: must be at most 1,000,000"),
])
def test_6_numeric_flags_out_of_range_are_usage_errors(views: Path, tmp_path: Path, capsys, flags: list,
                                                       message: str) -> None:
    with pytest.raises(SystemExit) as exit_:
        reconstruct._parser().parse_args(["--images", str(views), "--exhaustive", "--out", str(tmp_path), *flags])
    assert exit_.value.code == 2 and message in capsys.readouterr().err
    args = reconstruct._parser().parse_args(["--images", "i", "--exhaustive", "--out", "o", "--num-threads", "-1",
                                             "--seed", str(2**31 - 1), "--num-features", "1000000"])
    assert (args.num_threads, args.seed, args.num_features) == (-1, 2**31 - 1, 1_000_000)


def test_7_a_second_run_on_the_same_out_is_refused(views: Path, tmp_path: Path) -> None:
    import fcntl

    out = tmp_path / "out"
    out.mkdir()
    fd = os.open(out / reconstruct.LOCK_FILE, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running kornia-fn reconstruct holds it
        with pytest.raises(SystemExit, match=r"another kornia-fn reconstruct is using .*out"):
            _run(*_args(views, out))
    finally:
        os.close(fd)
    assert not (out / "reconstruct.json").exists()


def test_8_ctrl_c_says_a_rerun_goes_on_and_returns_130(views: Path, tmp_path: Path, monkeypatch, capsys,
                                                       one_torch_thread) -> None:
    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt
        yield

    monkeypatch.setattr(pairs, "filter_pairs", interrupted)
    out = tmp_path / "out"
    assert reconstruct.main(_args(views, out)) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "a rerun with the same --out goes on" in err and "Traceback" not in err
    assert (out / "features.pt").is_file()
    monkeypatch.undo()
    assert _run(*_args(views, out))["reused"]["images"] == 3  # the rerun goes on from there
    assert reconstruct.main(_args(views, out)) == 0  # the lock was released


def test_9_a_removed_image_is_mapped_again_without_it(tmp_path: Path, capsys, one_torch_thread) -> None:
    images = temple_folder(tmp_path / "images", [temple_image(index) for index in (*VIEWS, 6)], copy=True)
    out = tmp_path / "out"
    first = _run(*_args(images, out))
    assert first["pairs"] == 6 and first["images"] == 4
    removed = temple_image(5)
    assert removed in _registered(out / "sparse")
    (images / removed).unlink()
    capsys.readouterr()
    again = _run(*_args(images, out))
    err = capsys.readouterr().err
    assert "pairs, more than the 3 asked for" in err  # the warning stays
    assert f"holds 1 image(s) that are not in this run ({removed}: removed from --images" in err
    assert again["pairs"] == 3 and again["verified_pairs"] <= 3 and again["images"] == 3
    assert again["reused"] == {"images": 3, "pairs": 3, "model": False}  # other images: mapped again
    # the three views (3 and 4, 23 degrees apart, and 6) make no model: the earlier one is kept, and said so
    assert again["model"] is None and again["registered"] == 0
    assert "the mapper made no model of these images and pairs; the earlier run's model in" in err
    assert removed in _registered(out / "sparse")
    assert _run(*_args(images, out))["reused"]["model"] is False  # not a model of these images: mapped again


def _registered(sparse: Path) -> set[str]:
    if not (sparse / "images.bin").is_file():
        return set()
    model = pycolmap.Reconstruction(str(sparse))
    return {model.image(image_id).name for image_id in model.reg_image_ids()}


def test_10_pretrained_errors_carry_the_reconstruct_prefix(views: Path, tmp_path: Path) -> None:
    with pytest.raises(reconstruct.ReconstructError) as error:
        _run(*_args(views, tmp_path / "out", "--pretrained", str(tmp_path / "none.pt")))
    assert str(error.value.code).startswith("kornia-fn reconstruct: --pretrained: no checkpoint at")
    assert not (tmp_path / "out").exists()


def test_11_a_colmap_models_file_says_pass_its_folder(views: Path, tmp_path: Path) -> None:
    model = tmp_path / "sparse"
    model.mkdir()
    for name in ("cameras.txt", "images.txt", "points3D.txt"):
        (model / name).write_text("")
    with pytest.raises(SystemExit, match=rf"kornia-fn reconstruct: --calib: .*cameras\.txt is a file of a COLMAP "
                                         rf"model: pass the model's folder, {model}"):
        _run(*_args(views, tmp_path / "out"), "--calib", str(model / "cameras.txt"))  # the last --calib counts


def test_12_a_calibration_of_another_size_and_no_op_flags_are_warned(tmp_path: Path, capsys,
                                                                     one_torch_thread) -> None:
    import cv2

    halved = tmp_path / "halved"
    halved.mkdir()
    for index in VIEWS:
        image = cv2.imread(str(TEMPLE / temple_image(index)))
        cv2.imwrite(str(halved / temple_image(index)), cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2)))
    _run(*_args(halved, tmp_path / "out", "--verifier", "colmap", "--min-score", "60", "--num-features", "300"))
    err = capsys.readouterr().err
    assert "Is --calib for another image size?" in err and temple_image(VIEWS[0]) in err and "image 320x240" in err
    assert "--verifier colmap: --min-score applies to --verifier fn only" in err
    _run("--images", str(halved), "--exhaustive", "--out", str(tmp_path / "uncalibrated"), "--num-features", "300",
         "--num-threads", "1", "--no-progress", "--verifier", "colmap")
    assert "another image size" not in capsys.readouterr().err  # no --calib: no such warning


def test_13_flat_and_identical_images_are_named(tmp_path: Path, capsys) -> None:
    import cv2

    images = tmp_path / "flat"
    images.mkdir()
    flat = np.full((120, 160), 128, np.uint8)
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(images / name), flat)
    cv2.imwrite(str(images / "c.png"), np.tile(np.arange(160, dtype=np.uint8), (120, 1)))
    summary = _run("--images", str(images), "--exhaustive", "--out", str(tmp_path / "out"), "--num-features", "300",
                   "--num-threads", "1", "--no-progress", "--verifier", "colmap")
    err = capsys.readouterr().err
    assert summary["registered"] == 0
    for name in ("a.png", "b.png", "c.png"):
        assert f"image {name} has " in err and "fewer than 50" in err
    assert "a.png, b.png are the same file (byte-identical)" in err


def test_14_a_damaged_features_file_says_so(done: Path, views: Path) -> None:
    (done / "features.pt").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(SystemExit, match=r"features\.pt is damaged or not a features file.*--overwrite"):
        _run(*_args(views, done))
    torch.save([1, 2, 3], done / "features.pt")
    with pytest.raises(SystemExit, match=r"features\.pt is damaged or not a features file"):
        _run(*_args(views, done))


def test_15_max_size_is_matchs_default_and_lifting_it_warns(views: Path, tmp_path: Path, capsys) -> None:
    from kornia_fn.tools.common import DEFAULT_MAX_SIZE

    assert reconstruct._parser().parse_args(_args(views, tmp_path / "o")).max_size == DEFAULT_MAX_SIZE == 1600
    reconstruct._check_usage(reconstruct._parser().parse_args(_args(views, tmp_path / "o")))
    assert "warning" not in capsys.readouterr().err
    for value, shown in (("none", "images are matched at full size"), ("4000", "images are matched at up to 4000 px")):
        args = reconstruct._parser().parse_args(_args(views, tmp_path / "o", "--max-size", value))
        reconstruct._check_usage(args)
        err = capsys.readouterr().err
        assert f"kornia-fn reconstruct: warning: --max-size {value}: {shown}" in err and "15.5 GB" in err
    assert reconstruct._parser().parse_args(_args(views, tmp_path / "o", "--max-size", "none")).max_size is None


def test_16_sift_in_two_threads_finds_what_one_finds_and_names_an_unreadable_image(views: Path) -> None:
    names = [temple_image(index) for index in VIEWS]
    one = reconstruct.load_images(views, names, None, "opencv-sift", 500, None, threads=1)
    two = reconstruct.load_images(views, names, None, "opencv-sift", 500, None, threads=2)
    assert list(two[0]) == names and two[1:] == one[1:]
    for name in names:
        for got, expected in zip(two[0][name], one[0][name]):
            assert torch.equal(torch.as_tensor(got), torch.as_tensor(expected))
    (views / names[1]).write_bytes(b"not a png")
    with pytest.raises(SystemExit, match=rf"{names[1]}"):
        reconstruct.load_images(views, names, None, "opencv-sift", 500, None, threads=2)
