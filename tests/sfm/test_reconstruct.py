"""kornia-fn reconstruct and evaluate-reconstruction on three temple views; the indices kept end to end; errors."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import torch

pycolmap = pytest.importorskip("pycolmap")

from conftest import PAR, TEMPLE, temple_entries, temple_folder, temple_image  # noqa: E402
from kornia_fn import FNFilter  # noqa: E402
from kornia_fn.geometry import ground_truth_motion  # noqa: E402
from kornia_fn.io import read_image, read_middlebury_par, scale_intrinsics  # noqa: E402
from kornia_fn.matching import opencv_sift_features  # noqa: E402
from kornia_fn.geometry import essential_from_pose  # noqa: E402
from kornia_fn.sfm.database import ColmapDatabase  # noqa: E402
from kornia_fn.sfm.mapping import deregister_bogus_cameras  # noqa: E402
from kornia_fn.sfm.pairs import ImageEntry, filter_pairs  # noqa: E402
from kornia_fn.tools import evaluate_reconstruction, reconstruct  # noqa: E402

VIEWS = (3, 4, 5)  # 23, 23 and 46 degrees apart


@pytest.fixture
def three_views(tmp_path: Path) -> Path:
    return temple_folder(tmp_path / "images", [temple_image(index) for index in VIEWS], copy=True)


def test_fnfilter_inliers_map_back_to_keypoints_on_the_true_epipolar_geometry(one_torch_thread) -> None:
    """FNFilter's inliers, taken through ``idxs`` to the keypoints, satisfy the ground-truth E of the pair."""
    cameras = read_middlebury_par(PAR)
    names = [temple_image(3), temple_image(4)]
    images = temple_entries(names)
    result = next(filter_pairs(FNFilter(pretrained="any"), images, [tuple(names)]))
    assert result.idxs.shape == (images[names[0]].keypoints.shape[0], 2) and result.inliers.sum() > 50
    kept = result.idxs[result.inliers]
    a, b = cameras[names[0]], cameras[names[1]]
    R, t = ground_truth_motion(a.R, a.t, b.R, b.t)
    E = essential_from_pose(R[None], t[None, :, None])[0]
    F = torch.linalg.inv(b.K).T @ E @ torch.linalg.inv(a.K)

    def sampson(rows):
        u0 = torch.cat([images[names[0]].keypoints[rows[:, 0]].double(), torch.ones(len(rows), 1, dtype=torch.float64)], 1)
        u1 = torch.cat([images[names[1]].keypoints[rows[:, 1]].double(), torch.ones(len(rows), 1, dtype=torch.float64)], 1)
        Fu0, Ftu1 = u0 @ F.T, u1 @ F
        return (u1 * Fu0).sum(1) ** 2 / (Fu0[:, :2].pow(2).sum(1) + Ftu1[:, :2].pow(2).sum(1))

    assert float(sampson(kept).sqrt().median()) < 2.0  # pixels, ground truth: the rows are the right keypoints
    shuffled = torch.stack([kept[:, 0], kept[torch.randperm(len(kept)), 1]], 1)
    assert float(sampson(shuffled).sqrt().median()) > 10.0


def _slow_marked_batch(index: int):
    """A forked process's batch that leaves a file behind and takes a while (the test's stand-in)."""
    import os
    import time

    import kornia_fn.sfm.pairs as pairs_module

    (Path(os.environ["KORNIA_FN_TEST_MARKERS"]) / f"batch-{index}").touch()
    time.sleep(2.0)
    return pairs_module._packed(list(pairs_module._filter_batch(*pairs_module._FORKED["arguments"],
                                                                pairs_module._FORKED["batches"][index])))


def test_the_pair_stage_in_two_processes_gives_the_results_of_one(monkeypatch, tmp_path, one_torch_thread) -> None:
    import kornia_fn.sfm.pairs as pairs_module

    original_batch = pairs_module._batch_in_process

    cameras = read_middlebury_par(PAR)
    names = [temple_image(i) for i in (1, 2, 3, 4)]
    images = {}
    for name in names:
        gray, sx, sy = read_image(TEMPLE / name, 320)
        keypoints, descriptors = opencv_sift_features(gray, 300)
        images[name] = ImageEntry(keypoints, descriptors, scale_intrinsics(cameras[name].K, sx, sy), gray.shape[:2])
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    fn = FNFilter(pretrained="any")
    fn.robust = dataclasses.replace(fn.robust, poselib_max_iterations=2000, poselib_workers=2)
    one = list(filter_pairs(fn, images, pairs, batch_size=2))
    forked: list[int] = []
    original = pairs_module._in_processes

    def recorded(batches, processes, arguments):
        forked.append(processes)
        yield from original(batches, processes, arguments)

    monkeypatch.setattr(pairs_module, "_in_processes", recorded)
    two = list(filter_pairs(fn, images, pairs, batch_size=2, processes=2))
    assert forked == [2] and not pairs_module._FORKED
    assert [(r.name0, r.name1) for r in two] == pairs and fn.robust.poselib_workers == 2  # the caller's filter kept
    for a, b in zip(one, two):
        assert torch.equal(a.idxs, b.idxs) and torch.equal(a.inliers, b.inliers) and a.verified == b.verified
        assert not b.idxs.is_shared() and not b.E.is_shared()  # copied back as bytes, not through shared memory
        assert torch.allclose(a.R.nan_to_num(), b.R.nan_to_num(), atol=1e-5)
    import multiprocessing

    monkeypatch.setenv("KORNIA_FN_TEST_MARKERS", str(tmp_path))
    monkeypatch.setattr(pairs_module, "_batch_in_process", _slow_marked_batch)
    stopped = filter_pairs(fn, images, pairs, batch_size=1, processes=2)
    next(stopped)
    stopped.close()  # a caller that stops reading: the processes end, the batches left are not waited for
    assert not multiprocessing.active_children() and not pairs_module._FORKED
    assert len(list(tmp_path.glob("batch-*"))) < len(pairs)  # not every batch was started
    monkeypatch.setattr(pairs_module, "_batch_in_process", original_batch)
    with pytest.raises(KeyError, match="missing.png"):  # an error in a process reaches the caller
        list(filter_pairs(fn, images, [*pairs, (names[0], "missing.png")], batch_size=2, processes=2))
    assert not multiprocessing.active_children()


@pytest.mark.slow
def test_three_temple_views_are_reconstructed_and_evaluated(three_views: Path, tmp_path: Path, capsys, monkeypatch,
                                                            one_torch_thread) -> None:
    import kornia_fn.sfm.mapping as mapping

    out = tmp_path / "out"
    # the tools' 2000 features: at 1000 the 46-degree pair is marginal and flips with the weights (docs/sfm.md)
    code = reconstruct.main(["--images", str(three_views), "--exhaustive", "--calib", str(PAR), "--out", str(out),
                             "--no-progress", "--num-threads", "1", "--num-features", "2000"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["registered"] == 3 and summary["images"] == 3 and summary["points"] > 20
    assert summary["verified_pairs"] >= 2 and summary["pairs"] == 3
    assert "registered images      3 of 3" in capsys.readouterr().out
    counts = ColmapDatabase.counts(out / "database.db")
    assert counts["images"] == counts["cameras"] == 3 and counts["matched_pairs"] == 3
    assert counts["verified_pairs"] == summary["verified_pairs"]
    model = pycolmap.Reconstruction(str(out / "sparse"))
    assert model.num_reg_images() == 3
    for camera in model.cameras.values():  # --calib: the true intrinsics, held fixed (+0.5: COLMAP's pixel centres)
        assert camera.params[0] == pytest.approx(1520.4) and camera.params[2] == pytest.approx(302.82)
    database = out / "database.db"
    assert deregister_bogus_cameras(model, database) == [] and model.num_reg_images() == 3
    image = model.image(sorted(model.reg_image_ids())[0])
    camera = model.cameras[image.camera_id]
    camera.params = [-camera.params[0], *camera.params[1:]]  # what the mapper left on a collection: f < 0
    model.cameras[image.camera_id] = camera
    assert deregister_bogus_cameras(model, database) == [image.name]
    assert model.num_reg_images() == 2 and image.image_id not in set(model.reg_image_ids())
    assert model.cameras[image.camera_id].params[0] == pytest.approx(1520.4)  # the database's camera, not f < 0

    def every_camera_bogus(reconstruction, *args):
        for frame_id in list(reconstruction.reg_frame_ids()):
            reconstruction.deregister_frame(frame_id)

    monkeypatch.setattr(mapping, "deregister_bogus_cameras", every_camera_bogus)
    assert mapping.run_mapper(database, three_views, tmp_path / "empty", num_threads=1) is None
    assert not (tmp_path / "empty").exists()  # a model of no registered image is no model

    assert evaluate_reconstruction.main([str(out / "sparse"), "--gt", str(PAR), "--json", str(tmp_path / "e.json")]) == 0
    scores = json.loads((tmp_path / "e.json").read_text())["model"]
    assert scores["registered"] == 3 and scores["images"] == 16 and scores["pairs"] == 120
    assert scores["median_rotation_error_deg"] < 2.0 and scores["median_centre_error"] < 0.05
    assert 0 < scores["AUC@20"] <= 3 / 120  # 3 of the 120 true pairs can be right at most
    assert "3 / 16" in capsys.readouterr().out


def test_guessed_intrinsics_are_refined_with_one_focal_length(three_views: Path, tmp_path: Path, screen_settings,
                                                              one_torch_thread) -> None:
    """No --calib and no EXIF: the database's cameras are SIMPLE_PINHOLE at the guess (1.2 x 640 px), so the
    mapper refines one focal length per image (on PINHOLE it pulled fx and fy apart, to fx < 0 on a collection);
    the pairs are screened but none is accepted early (on guessed intrinsics an accepted pair keeps fewer inliers)."""
    from kornia_fn.tools.common import SFM_SCREEN_ITERATIONS

    out = tmp_path / "out"
    screens = screen_settings
    summary = reconstruct.run(reconstruct._parser().parse_args([
        "--images", str(three_views), "--exhaustive", "--out", str(out), "--no-progress", "--num-threads", "1",
        "--workers", "1", "--num-features", "1000", "--max-size", "400"]))
    assert screens == [(SFM_SCREEN_ITERATIONS, 0.0)]
    db = pycolmap.Database.open(str(out / "database.db"))
    try:
        cameras = db.read_all_cameras()
    finally:
        db.close()
    assert len(cameras) == 3
    for camera in cameras:
        assert camera.model_name == "SIMPLE_PINHOLE" and not camera.has_prior_focal_length
        assert camera.params.tolist() == pytest.approx([768.0, 320.0, 240.0])
    if summary["registered"]:
        assert {camera.model_name for camera in pycolmap.Reconstruction(str(out / "sparse")).cameras.values()} \
            == {"SIMPLE_PINHOLE"}


def test_shared_cameras_give_the_images_of_one_guess_one_camera(three_views: Path, tmp_path: Path, monkeypatch,
                                                                 one_torch_thread) -> None:
    out = tmp_path / "out"
    argv = ["--images", str(three_views), "--exhaustive", "--out", str(out), "--no-progress", "--num-threads", "1",
            "--workers", "1", "--num-features", "1000", "--max-size", "400"]
    import kornia_fn.sfm.mapping as mapping

    options, original = [], mapping._incremental_options
    monkeypatch.setattr(mapping, "_incremental_options", lambda *a: options.append(original(*a)) or options[-1])
    reconstruct.run(reconstruct._parser().parse_args([*argv, "--shared-cameras"]))
    assert [o.ba_refine_principal_point for o in options] == [True]  # one camera for many images: refined
    db = pycolmap.Database.open(str(out / "database.db"))
    try:
        assert db.num_cameras() == 1 and db.num_images() == 3 and db.num_frames() == 3
        assert db.read_all_cameras()[0].model_name == "SIMPLE_PINHOLE"
    finally:
        db.close()
    assert json.loads((out / "reconstruct.json").read_text())["settings"]["shared_cameras"] is True
    with pytest.raises(reconstruct.ReconstructError, match="shared_cameras: True stored, None now"):
        reconstruct.run(reconstruct._parser().parse_args(argv))  # a rerun without the flag is refused, naming it


def test_an_existing_database_is_refused_without_overwrite(three_views: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "database.db").write_bytes(b"old")
    with pytest.raises(SystemExit, match="--overwrite"):
        reconstruct.main(["--images", str(three_views), "--exhaustive", "--out", str(out), "--no-progress"])
    assert (out / "database.db").read_bytes() == b"old"


def test_usage_errors_name_the_problem(three_views: Path, tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="no folder"):
        reconstruct.main(["--images", str(tmp_path / "missing"), "--exhaustive", "--out", str(tmp_path / "o")])
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    shutil.copy(TEMPLE / temple_image(1), lonely)
    with pytest.raises(SystemExit, match="at least two"):
        reconstruct.main(["--images", str(lonely), "--exhaustive", "--out", str(tmp_path / "o")])
    for bad_score in ("nan", "-1", "inf"):  # before any work: NaN would verify no pair, silently
        with pytest.raises(SystemExit, match=f"--min-score must be a finite number >= 0, got {bad_score}"):
            reconstruct.main(["--images", str(three_views), "--exhaustive", "--out", str(tmp_path / "o"),
                              "--min-score", bad_score])
        assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit, match="lists no camera"):
        bad = tmp_path / "bad_par.txt"
        bad.write_text("1\nother.jpg 1 0 0 0 1 0 0 0 1 1 0 0 0 1 0 0 0 1 0 0 0\n")
        reconstruct.main(["--images", str(three_views), "--exhaustive", "--calib", str(bad), "--out",
                          str(tmp_path / "o"), "--no-progress"])
    with pytest.raises(SystemExit, match="no model folder"):
        evaluate_reconstruction.main([str(tmp_path / "nothing"), "--gt", str(PAR)])
    model = tmp_path / "model"
    model.mkdir()
    with pytest.raises(SystemExit, match="--images"):
        evaluate_reconstruction.main([str(model), "--gt", str(PAR), "--baseline", "colmap"])
    with pytest.raises(SystemExit, match="--gt: no file"):
        evaluate_reconstruction.main([str(model), "--gt", str(tmp_path / "none.txt")])


def _database_content(path: Path) -> dict:
    """Every image's camera and keypoints and every pair's matches and verified geometry, by image names."""
    import numpy as np

    db = pycolmap.Database.open(str(path))
    try:
        images = {image.image_id: image for image in db.read_all_images()}
        content = {}
        for image_id, image in images.items():
            camera = db.read_camera(image.camera_id)
            content[image.name] = (camera.model.name, camera.width, camera.height, np.round(camera.params, 6).tolist(),
                                   camera.has_prior_focal_length, db.read_keypoints(image_id)[:, :2].tolist())
        for a in images:
            for b in images:
                if a < b and db.exists_matches(a, b):
                    geometry = db.read_two_view_geometry(a, b) if db.exists_two_view_geometry(a, b) else None
                    content[images[a].name, images[b].name] = (
                        db.read_matches(a, b).tolist(),
                        None if geometry is None else (int(geometry.config), geometry.inlier_matches.tolist(),
                                                       np.round(geometry.F / np.linalg.norm(geometry.F), 5).tolist()))
        return content
    finally:
        db.close()


def test_match_database_and_reconstruct_write_the_same_database(three_views: Path, tmp_path: Path, capsys,
                                                                screen_settings, one_torch_thread) -> None:
    """The same images and settings give the same database through both routes (docs/sfm.md): one image loader
    (colour, downscaled, then gray), file pixels for cameras, keypoints and F, one prior-focal-length rule; with
    --calib both screen and accept early."""
    from kornia_fn.tools.common import SFM_SCREEN_ACCEPT, SFM_SCREEN_ITERATIONS
    from kornia_fn.tools.match import main as match

    screens = screen_settings

    settings = ["--num-features", "1000", "--max-size", "400", "--max-iterations", "10000", "--no-progress"]
    match(["--images", str(three_views), "--exhaustive", "--calib", str(PAR), "--results", str(tmp_path / "r.jsonl"),
           "--database", str(tmp_path / "match.db"), "--early-decision", *settings])  # reconstruct's screening
    reconstruct.run(reconstruct._parser().parse_args(["--images", str(three_views), "--exhaustive", "--calib", str(PAR),
                                                      "--out", str(tmp_path / "out"), "--num-threads", "1",
                                                      "--workers", "1", *settings]))
    assert screens == [(SFM_SCREEN_ITERATIONS, SFM_SCREEN_ACCEPT)] * 2
    by_match, by_reconstruct = _database_content(tmp_path / "match.db"), _database_content(tmp_path / "out" / "database.db")
    assert by_match.keys() == by_reconstruct.keys() and len(by_match) == 6
    for key in by_match:
        assert by_match[key] == by_reconstruct[key], key
    camera = by_match[temple_image(VIEWS[0])]
    assert camera[1:3] == (640, 480) and camera[3][0] == pytest.approx(1520.4)  # the file's pixels, not 400 x 300
    assert sum(value[1] is not None for key, value in by_match.items() if isinstance(key, tuple)) >= 2


def test_pairs_whose_distinctive_matches_fit_no_geometry_skip_the_network(one_torch_thread, monkeypatch) -> None:
    """Temple view 1 with 2 (23 deg apart) and with 3, 5, 7 (46 deg or more; SIFT 1000): the three wide pairs'
    distinctive matches support fewer than ``min_distinct_inliers`` (10), so the network never sees them, and
    the full decision rejects them too; the close pair's verdict and inliers are the same with or without."""
    from kornia_fn.sfm import verification
    from kornia_fn.tools.common import load_filter

    names = [temple_image(i) for i in (1, 2, 3, 5, 7)]
    images = temple_entries(names)
    asked = [(names[0], name) for name in names[1:]]
    fn, _ = load_filter("auto", 10_000)
    full = list(filter_pairs(fn, images, asked))
    seen = []
    forward = FNFilter.forward
    monkeypatch.setattr(FNFilter, "forward", lambda self, data: (seen.append(int(data["batch_indexes"].max()) + 1),
                                                                 forward(self, data))[1])
    early = list(filter_pairs(fn, images, asked, decide_before_network=True))
    assert seen == [1]  # one pair of the batch of four reached FNFilter
    assert [r.before_network for r in early] == [False, True, True, True]
    assert [r.verified for r in full] == [True, False, False, False] == [r.verified for r in early]
    assert torch.equal(full[0].inliers, early[0].inliers) and torch.equal(full[0].idxs, early[0].idxs)
    assert early[0].scores["distinct_support"] >= early[0].scores["distinct_inliers"] >= 100
    for result in early[1:]:
        assert result.scores["distinct_support"] < 10 and not result.valid and not result.inliers.any()
        assert torch.isnan(result.E).all() and torch.isnan(result.t).all() and result.idxs.shape[1] == 2
    # in forked processes, one batch each: the same verdicts; ALIKED-like matches (no ratio) all reach the network
    forked = list(filter_pairs(fn, images, asked, batch_size=2, processes=2, decide_before_network=True))
    assert [(r.before_network, r.verified) for r in forked] == [(r.before_network, r.verified) for r in early]
    monkeypatch.setattr(verification, "distinct_support", lambda *a, **k: pytest.fail("searched without ratios"))
    plain = {name: entry._replace(descriptors=entry.descriptors / entry.descriptors.norm(dim=1, keepdim=True))
             for name, entry in images.items()}
    seen.clear()
    learned = list(filter_pairs(fn, plain, asked[:2], features="aliked", decide_before_network=True))
    assert seen == [2] and not any(r.before_network for r in learned)
