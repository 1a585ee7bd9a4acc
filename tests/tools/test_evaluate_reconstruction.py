"""kornia-fn evaluate-reconstruction's refusals: another scene's ground truth, too few baseline images, --json and
--work paths, ignored options, a damaged model. Models are written by hand from the temple's true cameras (no
reconstruction runs, COLMAP's baseline never starts)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import PAR, temple_folder, temple_image

pycolmap = pytest.importorskip("pycolmap")

from kornia_fn.io import read_middlebury_par  # noqa: E402
from kornia_fn.tools import evaluate_reconstruction  # noqa: E402

VIEWS = [temple_image(i) for i in (1, 2, 3, 4)]


def _write_model(folder: Path, cameras: dict, rename=lambda name: name) -> Path:
    """A COLMAP text model of ``cameras`` (no 3D points), images named ``rename(name)``."""
    folder.mkdir(parents=True)
    with open(folder / "cameras.txt", "w") as cams, open(folder / "images.txt", "w") as images:
        for i, (name, camera) in enumerate(cameras.items(), 1):
            K = camera.K.double()
            cams.write(f"{i} PINHOLE 640 480 {K[0, 0]:.9f} {K[1, 1]:.9f} {K[0, 2]:.9f} {K[1, 2]:.9f}\n")
            x, y, z, w = pycolmap.Rotation3d(camera.R.double().numpy()).quat
            t = camera.t.double().reshape(3).tolist()
            images.write(f"{i} {w} {x} {y} {z} {t[0]} {t[1]} {t[2]} {i} {rename(name)}\n\n")
    (folder / "points3D.txt").write_text("")
    return folder


@pytest.fixture
def model(tmp_path: Path) -> Path:
    truth = read_middlebury_par(PAR)
    return _write_model(tmp_path / "model", {name: truth[name] for name in VIEWS})


def _run(argv) -> int:
    return evaluate_reconstruction.main([str(a) for a in argv])


def test_a_true_model_scores_and_json_is_not_overwritten_unasked(model, tmp_path, capsys) -> None:
    out = tmp_path / "e.json"
    assert _run([model, "--gt", PAR, "--json", out]) == 0
    assert "4 / 16" in capsys.readouterr().out
    scores = json.loads(out.read_text())["model"]
    assert scores["registered"] == 4 and scores["median_rotation_error_deg"] < 1e-3
    out.write_text("mine\n")
    with pytest.raises(SystemExit, match=r"--json: .*e\.json exists; pass --overwrite"):
        _run([model, "--gt", PAR, "--json", out])
    assert out.read_text() == "mine\n"
    assert _run([model, "--gt", PAR, "--json", out, "--overwrite"]) == 0
    assert json.loads(out.read_text())["model"]["registered"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.json", "model"]  # no .partial file left
    with pytest.raises(SystemExit, match=r"--json: .* is a folder; give the path of the file to write"):
        _run([model, "--gt", PAR, "--json", tmp_path])
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SystemExit, match=r"--json: cannot write .*file/e\.json: .*file is a file, not a folder"):
        _run([model, "--gt", PAR, "--json", blocker / "e.json"])


def test_ground_truth_of_another_scene_is_refused(tmp_path) -> None:
    truth = read_middlebury_par(PAR)
    other = _write_model(tmp_path / "other", {name: truth[name] for name in VIEWS}, lambda name: f"dino_{name}")
    with pytest.raises(SystemExit, match=r"none of the model's 4 images are in --gt .*templeSR_par\.txt \(the model: "
                                         r"dino_templeSR0001\.jpg, dino_templeSR0002\.jpg, .*\(4 in all\); --gt: "
                                         r"templeSR0001\.jpg"):
        _run([other, "--gt", PAR])


def test_baseline_inputs_are_checked_before_colmap_runs(model, tmp_path, monkeypatch, capsys) -> None:
    import kornia_fn.sfm.mapping as mapping

    def no_colmap(*args, **kwargs):
        raise AssertionError("COLMAP ran before the inputs were checked")

    monkeypatch.setattr(mapping, "colmap_pipeline", no_colmap)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit, match=r"--images .*empty holds 0 image\(s\); the baseline needs at least 2"):
        _run([model, "--gt", PAR, "--baseline", "colmap", "--images", empty, "--work", tmp_path / "w"])
    images = temple_folder(tmp_path / "images", VIEWS[:2])
    work = tmp_path / "work"
    work.write_text("")
    with pytest.raises(SystemExit, match=r"--work .*work is a file; give a folder"):
        _run([model, "--gt", PAR, "--baseline", "colmap", "--images", images, "--work", work])
    assert _run([model, "--gt", PAR, "--images", images, "--work", work]) == 0
    err = capsys.readouterr().err
    assert "warning: --images and --work ignored: they are for --baseline colmap only" in err


def test_a_damaged_model_says_so(tmp_path) -> None:
    truth = read_middlebury_par(PAR)
    text = _write_model(tmp_path / "text", {name: truth[name] for name in VIEWS})
    binary = tmp_path / "binary"
    binary.mkdir()
    pycolmap.Reconstruction(str(text)).write(str(binary))
    for name in ("images.bin", "points3D.bin"):  # the damaged file is named, with the byte where it ends
        damaged = tmp_path / f"damaged_{name}"
        damaged.mkdir()
        for path in binary.iterdir():
            content = path.read_bytes()
            (damaged / path.name).write_bytes(content[: len(content) // 2] if path.name == name else content)
        with pytest.raises(SystemExit, match=rf"cannot read the COLMAP model .*: .*damaged_{name}/{name}, byte \d+: "
                                             r".*a truncated file"):
            _run([damaged, "--gt", PAR])


def test_picture_of_the_model_against_the_truth(model, tmp_path, capsys) -> None:
    import cv2

    from kornia_fn.sfm.pictures import CAMERA_COLOURS

    picture = tmp_path / "cameras.png"
    assert _run([model, "--gt", PAR, "--picture", picture]) == 0
    image = cv2.imread(str(picture))
    assert image is not None and image.shape[1] > 400
    drawing = image.astype(int)
    near = lambda colour: (np.abs(drawing - colour).max(axis=2) <= 30).sum()
    # 4 registered cameras on their true rings; the other 12 true views crossed out.
    assert near(CAMERA_COLOURS["estimated"]) > 4 * 50 and near(CAMERA_COLOURS["unregistered"]) > 12 * 10
    before = picture.read_bytes()
    with pytest.raises(SystemExit, match=r"--picture: .*cameras\.png exists; pass --overwrite"):
        _run([model, "--gt", PAR, "--picture", picture])
    assert picture.read_bytes() == before
    with pytest.raises(SystemExit, match="--picture: .*OpenCV cannot write pictures with extension '.xyz'"):
        _run([model, "--gt", PAR, "--picture", tmp_path / "cameras.xyz"])


def test_the_baseline_never_writes_where_the_evaluated_model_lies(model, tmp_path, monkeypatch, capsys) -> None:
    import kornia_fn.sfm.mapping as mapping

    monkeypatch.setattr(mapping, "colmap_pipeline", lambda *a, **k: pytest.fail("COLMAP ran"))
    images = temple_folder(tmp_path / "images", VIEWS[:2])
    project = tmp_path / "project"
    inside = _write_model(project / "sparse", {name: read_middlebury_par(PAR)[name] for name in VIEWS})
    before = {path.name: path.read_bytes() for path in inside.iterdir()}
    for flags in ([], ["--overwrite"]):  # the model is the baseline's own output folder: never, even with --overwrite
        with pytest.raises(SystemExit, match=r"--work .*project would hold the baseline's database\.db and sparse/ "
                                             r"where the model .* lies: give the baseline a folder of its own"):
            _run([inside, "--gt", PAR, "--baseline", "colmap", "--images", images, "--work", project, *flags])
    other = tmp_path / "other"
    _write_model(other / "sparse", {name: read_middlebury_par(PAR)[name] for name in VIEWS[:3]})
    with pytest.raises(SystemExit, match=r"--work .*other: .*sparse holds a model; pass --overwrite"):
        _run([model, "--gt", PAR, "--baseline", "colmap", "--images", images, "--work", other])
    assert {path.name: path.read_bytes() for path in inside.iterdir()} == before
    with pytest.raises(SystemExit) as usage:
        _run([model, "--gt", PAR, "--baseline", "colmap", "--images", images, "--work", tmp_path / "w",
              "--num-threads", "-7"])
    assert usage.value.code == 2 and "must be -1 (all cores) or a count from 1 to 4096" in capsys.readouterr().err


def test_centres_on_a_line_leave_the_aligned_scores_out(tmp_path, capsys) -> None:
    import torch

    from kornia_fn.io import CameraPose

    truth = read_middlebury_par(PAR)
    walk = {}
    for step, name in enumerate(VIEWS[:3]):  # the true rotations, the centres on the x axis: a straight walk
        camera = truth[name]
        centre = torch.tensor([float(step), 0.0, 0.0], dtype=camera.R.dtype)
        walk[name] = CameraPose(camera.K, camera.R, -camera.R @ centre)
    line = _write_model(tmp_path / "line", walk)
    assert _run([line, "--gt", PAR, "--json", tmp_path / "line.json"]) == 0
    scores = json.loads((tmp_path / "line.json").read_text())["model"]
    assert scores["registered"] == 3 and scores["median_rotation_error_deg"] is None
    assert scores["median_centre_error"] is None and scores["AUC@20"] >= 0  # the pairs' AUC needs no alignment
    assert "3 / 16" in capsys.readouterr().out
