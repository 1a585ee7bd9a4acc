"""``kornia-fn label`` on temple views (Seitz et al., CVPR 2006): models to a train / val split, labels checked
against the true cameras, the resume, the refusals, a folder that does not reconstruct."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from conftest import PAR, TEMPLE, temple_folder, temple_image, temple_model
from kornia_fn.data.oanet import OANetPairs
from kornia_fn.io import CameraPose, read_middlebury_par
from kornia_fn.tools.label import label_quality, main

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FAST = ["--num-features", "300", "--no-progress"]


@pytest.fixture
def two_scenes(tmp_path: Path) -> dict[str, tuple[Path, Path]]:
    """Scenes ``a`` (views 1-3) and ``b`` (views 5-6): image folders ``a/images``, ``b/b`` and their models."""
    scenes = {}
    for name, views in (("a", (1, 2, 3)), ("b", (5, 6))):
        names = [temple_image(v) for v in views]
        (tmp_path / name).mkdir()
        folder = temple_folder(tmp_path / name / "images" if name == "a" else tmp_path / name / name, names)
        scenes[name] = (folder, temple_model(tmp_path / "models" / name, names))
    return scenes


def _argv(scenes: dict[str, tuple[Path, Path]], out: Path, *extra: str) -> list[str]:
    return ["--images", *(str(f) for f, _ in scenes.values()), "--model", *(str(m) for _, m in scenes.values()),
            "--out", str(out), "--min-registered", "2", "--min-shared", "150", *FAST, *extra]


def test_models_to_a_split_by_scene_with_the_true_labels(two_scenes, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(_argv(two_scenes, out, "--val", "b")) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary == json.loads((out / "summary.json").read_text())
    a, b = summary["scenes"]["a"], summary["scenes"]["b"]  # 'a' named after the parent of its images/ folder
    assert (a["split"], b["split"]) == ("train", "val")
    assert (a["registered"], a["selected_pairs"], b["selected_pairs"]) == (3, 2, 1)  # 1-2, 2-3 share 200; 1-3 100 (< 150)
    assert summary["train"]["pairs"] == a["pairs"] == 2 and summary["val"]["pairs"] == b["pairs"] == 1
    train, val = OANetPairs(out / "train.hdf5"), OANetPairs(out / "val.hdf5")
    assert (len(train), len(val)) == (2, 1)
    # The split files hold the scenes' pairs as written: val's pair is scene b's.
    scene_b = OANetPairs(b["file"])
    for key in ("xs", "ys", "Rs"):
        np.testing.assert_array_equal(val.read_raw(0)[key], scene_b.read_raw(0)[key])
    # The model is the truth here: every pose exact and every label the true one.
    records = json.loads((out / "scenes" / "a" / "pairs.json").read_text())["pairs"]
    quality = label_quality(out / "scenes" / "a" / "pairs.hdf5", records, read_middlebury_par(PAR))
    assert quality["rotation_deg"]["max"] < 1e-2 and quality["translation_deg"]["max"] < 1e-2
    assert quality["label_flips"]["max"] < 0.005 and all(row["inliers_truth"] > 20 for row in quality["pairs"])
    # `kornia-fn fit`'s data module reads the split as it reads OANet's dumps.
    pytest.importorskip("lightning")
    from kornia_fn_training.data import OANetDataModule

    data = OANetDataModule(str(out), train_file="train.hdf5", val_file="val.hdf5", batch_size=2)
    data.setup("fit")
    batch = next(iter(data.train_dataloader()))
    assert batch["xs"].shape[0] == 2 and batch["side"].shape[-1] == 2


def test_label_quality_sees_a_wrong_camera(two_scenes, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(_argv({"a": two_scenes["a"]}, out)) == 0
    truth = read_middlebury_par(PAR)
    moved = temple_image(2)  # the true camera 2 turned by 2 degrees: its two pairs' labels are off
    K, R, t = truth[moved]
    turn = axis_angle_to_rotation_matrix(torch.tensor([[0.0, math.radians(2.0), 0.0]], dtype=R.dtype))[0]
    truth[moved] = CameraPose(K, turn @ R, t)
    records = json.loads((out / "scenes" / "a" / "pairs.json").read_text())["pairs"]
    quality = label_quality(out / "scenes" / "a" / "pairs.hdf5", records, truth)
    assert all(abs(row["rotation_deg"] - 2.0) < 0.01 for row in quality["pairs"])
    assert quality["label_flips"]["median"] > 0.02  # the exact cameras: < 0.005


def test_rerun_reuses_the_scenes_and_adds_new_folders(two_scenes, tmp_path: Path, monkeypatch, capsys) -> None:
    out = tmp_path / "out"
    assert main(_argv({"a": two_scenes["a"]}, out)) == 0
    assert not (out / "val.hdf5").exists()  # one scene: no validation file
    assert "no validation scene" in capsys.readouterr().err
    stamp = (out / "scenes" / "a" / "pairs.hdf5").stat().st_mtime_ns
    dumped = []
    from kornia_fn.tools import dump as dump_module

    real_dump = dump_module.dump

    def counting_dump(image_dir, *args, **kwargs):
        dumped.append(Path(image_dir).name)
        return real_dump(image_dir, *args, **kwargs)

    monkeypatch.setattr(dump_module, "dump", counting_dump)
    assert main(_argv(two_scenes, out, "--val", "b")) == 0
    assert dumped == ["b"]  # scene a's pairs are reused, b's made
    assert (out / "scenes" / "a" / "pairs.hdf5").stat().st_mtime_ns == stamp
    assert len(OANetPairs(out / "train.hdf5")) == 2 and len(OANetPairs(out / "val.hdf5")) == 1
    # A changed model makes the scene's pairs again.
    images = two_scenes["a"][1] / "images.txt"
    images.write_text(images.read_text().replace(" 2.0 399", " 2.0 9999"))
    assert main(_argv(two_scenes, out, "--val", "b")) == 0
    assert dumped == ["b", "images"]  # scene a's folder is a/images
    assert main(_argv(two_scenes, out, "--val", "b", "--max-pairs", "1")) == 0  # other pairs: made again
    assert dumped == ["b", "images", "images", "b"] and len(OANetPairs(out / "train.hdf5")) == 1
    (out / "scenes" / "b" / "pairs.json").write_text("{")  # damaged (a disk full, say): made again
    assert main(_argv(two_scenes, out, "--val", "b", "--max-pairs", "1")) == 0
    assert dumped[4:] == ["b"]


def test_refusals_name_the_problem(two_scenes, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"

    def refused(argv: list[str], pattern: str) -> None:
        with pytest.raises(SystemExit, match=pattern):
            main(argv)

    refused(_argv(two_scenes, out, "--val", "c"), r"--val \['c'\]: no such scene")
    refused(_argv(two_scenes, out, "--val", "a", "b"), "none is left for the training file")
    refused(["--images", str(two_scenes["a"][0]), "--model", "m1", "m2", "--out", str(out)], "2 model\\(s\\) for 1")
    refused(["--images", str(tmp_path / "nope"), "--out", str(out)], "no folder")
    (tmp_path / "other").mkdir()
    twin = temple_folder(tmp_path / "other" / "a", [temple_image(9)])
    refused(["--images", str(two_scenes["a"][0]), str(twin), "--out", str(out)], "are both scene 'a'")
    refused(_argv({"b": two_scenes["b"]}, out, "--min-registered", "3"),
            r"registers 2 image\(s\).*fewer than --min-registered 3")
    refused(_argv({"a": two_scenes["a"]}, out, "--min-shared", "500"), "no pair .* shares --min-shared 500")
    assert main(_argv({"a": two_scenes["a"]}, out)) == 0
    refused(_argv({"a": two_scenes["a"]}, out, "--num-features", "200"), r"num_features: 300 stored, 200 now")
    assert main(_argv({"a": two_scenes["a"]}, out, "--num-features", "200", "--overwrite")) == 0
    from kornia_fn.tools.label import LOCK_FILE
    from kornia_fn.tools.reconstruct_folder import locked

    with locked(out, LOCK_FILE):  # another run holds OUT
        refused(_argv({"a": two_scenes["a"]}, out), "another kornia-fn label is using")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "train.hdf5").write_text("the user's own")
    refused(_argv({"a": two_scenes["a"]}, mine), r"holds train.hdf5 but no label.json")
    assert (mine / "train.hdf5").read_text() == "the user's own"
    capsys.readouterr()


def test_skip_refused_leaves_a_scene_out(two_scenes, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(_argv(two_scenes, out, "--min-registered", "3", "--skip-refused")) == 0  # b registers 2
    summary = json.loads(capsys.readouterr().out)
    assert list(summary["scenes"]) == ["a"] and "fewer than --min-registered 3" in summary["left_out"]["b"]
    assert summary["scenes"]["a"]["split"] == "train" and summary["val"]["file"] is None  # the default val: of kept
    with pytest.raises(SystemExit, match="no training scene is left"):
        main(_argv({"b": two_scenes["b"]}, out, "--min-registered", "3", "--skip-refused"))


def test_a_reconstructed_model_that_cannot_be_read_is_a_refusal_skip_refused_skips(two_scenes, tmp_path: Path,
                                                                                    monkeypatch, capsys) -> None:
    """The mapper can leave a camera of negative focal length (a kitchen collection did): the scene is refused by
    name, and --skip-refused goes on with the others instead of ending the run."""
    import shutil

    import kornia_fn.tools.label as label_module

    (folder_a, model_a), (folder_b, model_b) = two_scenes["a"], two_scenes["b"]
    broken = tmp_path / "broken"
    shutil.copytree(model_a, broken)
    lines = (broken / "cameras.txt").read_text().splitlines()
    fields = lines[0].split()
    lines[0] = " ".join(fields[:4] + ["-542203.6"] + fields[5:])
    (broken / "cameras.txt").write_text("\n".join(lines) + "\n")
    made = {folder_a: broken, folder_b: model_b}

    def reconstructed(args, folder, out):
        return made[folder], {"pairs": 3, "verified_pairs": 3, "registered": 3, "images": 3, "points": 300,
                              "mean_reprojection_error_px": 0.5, "model": str(made[folder])}

    monkeypatch.setattr(label_module, "_reconstruct", reconstructed)
    argv = ["--images", str(folder_a), str(folder_b), "--min-registered", "2", "--min-shared", "150", *FAST]
    with pytest.raises(SystemExit, match=r"scene 'a': the model reconstructed from .* cannot be used \(.*focal length "
                                         r"must be positive.*leave the folder out"):
        main([*argv, "--out", str(tmp_path / "stopped")])
    assert main([*argv, "--out", str(tmp_path / "out"), "--skip-refused"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert list(summary["scenes"]) == ["b"] and "cannot be used" in summary["left_out"]["a"]


def test_a_folder_that_does_not_reconstruct_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("pycolmap")
    import cv2

    folder = tmp_path / "noise"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):  # unrelated noise: no pair verifies, the mapper makes no model
        cv2.imwrite(str(folder / f"{i}.png"), rng.integers(0, 255, (120, 160), dtype=np.uint8))
    with pytest.raises(SystemExit, match=r"scene 'noise': .* does not reconstruct \(COLMAP's mapper made no model"):
        main(["--images", str(folder), "--out", str(tmp_path / "out"), "--verifier", "colmap", *FAST])
    assert (tmp_path / "out" / "scenes" / "noise" / "reconstruct" / "reconstruct.json").is_file()  # resumable


def test_a_fresh_start_never_removes_the_photos_it_labels(two_scenes, tmp_path: Path) -> None:
    out = tmp_path / "proj"
    (out / "scenes").mkdir(parents=True)
    photos = temple_folder(out / "scenes" / "castle", [temple_image(v) for v in (1, 2, 3)])
    (out / "summary.json").write_text("notes")
    for extra in ((), ("--overwrite",)):
        with pytest.raises(SystemExit, match=r"--images .*castle lies inside .*scenes, which a fresh start of .* "
                                             r"removes: move the folder out of OUT" if extra else "no label.json"):
            main(["--images", str(photos), "--out", str(out), *FAST, *extra])
        assert sorted(p.name for p in photos.iterdir()) == [temple_image(v) for v in (1, 2, 3)]


def test_bad_seeds_and_sizes_are_usage_errors_and_a_run_that_finished_no_scene_does_not_block(
        two_scenes, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    for flags in (["--seed", "-1"], ["--seed", "99999999999"], ["--max-size", "8"]):
        with pytest.raises(SystemExit) as exit_info:
            main(_argv(two_scenes, out, *flags))
        assert exit_info.value.code == 2 and not out.exists(), flags
    with pytest.raises(SystemExit, match="fewer than --min-registered 3"):  # refused: no scene finished
        main(_argv({"b": two_scenes["b"]}, out, "--min-registered", "3", "--num-features", "200"))
    assert main(_argv({"b": two_scenes["b"]}, out)) == 0  # other settings, but nothing of the first run to keep
    assert "finished no scene: starting afresh" in capsys.readouterr().err


def test_a_damaged_pairs_file_is_made_again(two_scenes, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(_argv({"a": two_scenes["a"]}, out)) == 0
    pairs = out / "scenes" / "a" / "pairs.hdf5"
    expected = len(OANetPairs(pairs))
    pairs.write_bytes(pairs.read_bytes()[:3000])  # cut short: HDF5 cannot open it
    assert main(_argv({"a": two_scenes["a"]}, out)) == 0
    assert len(OANetPairs(pairs)) == expected
    capsys.readouterr()
