"""kornia-fn reconstruct reruns: what is done is skipped, a killed run resumes, other settings are refused."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

pycolmap = pytest.importorskip("pycolmap")

from conftest import PAR, TEMPLE, temple_folder, temple_image  # noqa: E402
from kornia_fn.sfm import mapping, pairs  # noqa: E402
from kornia_fn.tools import reconstruct  # noqa: E402

VIEWS = (3, 4, 5)
SMALL = ["--num-features", "1000", "--num-threads", "1", "--no-progress"]


def _args(images: Path, out: Path, *extra: str) -> list[str]:
    return ["--images", str(images), "--exhaustive", "--calib", str(PAR), "--out", str(out), *SMALL, *extra]


def _geometries(out: Path) -> dict:
    """Every pair's raw matches and verified inlier matches, by image names."""
    db = pycolmap.Database.open(str(out / "database.db"))
    try:
        names = {image.image_id: image.name for image in db.read_all_images()}
        result = {}
        for a in names:
            for b in names:
                if a < b and db.exists_matches(a, b):
                    inliers = (db.read_two_view_geometry(a, b).inlier_matches.tolist()
                               if db.exists_two_view_geometry(a, b) else None)
                    result[names[a], names[b]] = (db.read_matches(a, b).tolist(), inliers)
        return result
    finally:
        db.close()


@pytest.fixture
def views(tmp_path: Path) -> Path:
    return temple_folder(tmp_path / "images", [temple_image(index) for index in VIEWS], copy=True)


def _refuse(*_args, **_kwargs):
    raise AssertionError("a finished stage ran again")


def test_a_rerun_skips_every_finished_stage(views: Path, tmp_path: Path, monkeypatch, one_torch_thread) -> None:
    out = tmp_path / "out"
    first = reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    assert first["reused"] == {"images": 0, "pairs": 0, "model": False} and first["registered"] >= 2
    before = _geometries(out)
    with monkeypatch.context() as patch:
        patch.setattr(reconstruct, "load_images", _refuse)
        patch.setattr(pairs, "filter_pairs", _refuse)
        patch.setattr(mapping, "run_mapper", _refuse)
        again = reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    assert again["reused"] == {"images": 3, "pairs": 3, "model": True}
    assert {k: again[k] for k in ("verified_pairs", "registered", "points")} == \
        {k: first[k] for k in ("verified_pairs", "registered", "points")}
    assert _geometries(out) == before
    other_seed = reconstruct.run(reconstruct._parser().parse_args(_args(views, out, "--seed", "1")))
    assert other_seed["reused"] == {"images": 3, "pairs": 3, "model": False}  # another seed: mapped again
    assert json.loads((out / "reconstruct.json").read_text())["model"]["seed"] == 1


def test_a_killed_run_resumes_at_its_first_unwritten_pair(views: Path, tmp_path: Path, monkeypatch,
                                                          one_torch_thread) -> None:
    fresh = tmp_path / "fresh"
    reconstruct.run(reconstruct._parser().parse_args(_args(views, fresh)))
    out = tmp_path / "out"
    original = pairs.filter_pairs
    asked: list[list] = []

    def killed_after_one(fn, images, todo, *args, **kwargs):
        asked.append(list(todo))
        for done, result in enumerate(original(fn, images, todo, *args, **kwargs)):
            if done == 1:
                raise KeyboardInterrupt  # the second pair is never written
            yield result

    monkeypatch.setattr(pairs, "filter_pairs", killed_after_one)
    with pytest.raises(KeyboardInterrupt):
        reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    assert len(_geometries(out)) == 1 and not (out / "sparse").exists()
    db = pycolmap.Database.open(str(out / "database.db"))  # a run stopped between a pair's geometry and matches
    ids = {image.name: image.image_id for image in db.read_all_images()}
    stale = pycolmap.TwoViewGeometry()
    stale.inlier_matches = [[0, 0]] * 20
    db.write_two_view_geometry(ids[asked[0][1][0]], ids[asked[0][1][1]], stale)
    db.close()
    monkeypatch.setattr(pairs, "filter_pairs", lambda *a, **k: (asked.append(list(a[2])), original(*a, **k))[1])
    resumed = reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    assert len(asked[1]) == 2 and asked[1] == asked[0][1:]  # the two pairs not written, in order
    assert resumed["reused"] == {"images": 3, "pairs": 1, "model": False}
    assert _geometries(out) == _geometries(fresh)  # the same database as an uninterrupted run

    # a fourth image: its features and its three pairs only
    shutil.copy(TEMPLE / temple_image(6), views / temple_image(6))
    grown = reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    assert len(asked[2]) == 3 and all(temple_image(6) in pair for pair in asked[2])
    assert grown["reused"] == {"images": 3, "pairs": 3, "model": False} and grown["pairs"] == 6


def test_other_settings_are_refused_and_overwrite_starts_afresh(views: Path, tmp_path: Path, monkeypatch,
                                                                one_torch_thread) -> None:
    out = tmp_path / "out"
    caps, original = [], pairs.filter_pairs
    monkeypatch.setattr(pairs, "filter_pairs", lambda fn, *a, **k: (
        caps.append((fn.robust.poselib_max_iterations, fn.robust.poselib_workers, k["decide_before_network"])),
        original(fn, *a, **k))[1])
    reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    # COLMAP's own verification's cap and every core reach FNFilter's PoseLib step; the decision before the network
    assert caps == [(10_000, os.cpu_count() or 1, True)]
    with pytest.raises(SystemExit, match=r"other settings \(.*distinct_support: \[100, 2.0\] stored, None now"):
        reconstruct.run(reconstruct._parser().parse_args(_args(views, out, "--no-early-decision")))
    with pytest.raises(SystemExit, match=r"other settings \(min_score: 40.0 stored, 60.0 now\).*--overwrite"):
        reconstruct.run(reconstruct._parser().parse_args(_args(views, out, "--min-score", "60")))
    with pytest.raises(SystemExit, match=r"other settings \(max_iterations: 10000 stored, 500 now\)"):
        reconstruct.run(reconstruct._parser().parse_args(_args(views, out, "--max-iterations", "500")))
    state = json.loads((out / "reconstruct.json").read_text())
    del state["settings"]["max_iterations"]  # a run of before the flag: PoseLib's own cap
    (out / "reconstruct.json").write_text(json.dumps(state))
    with pytest.raises(SystemExit, match=r"max_iterations: None stored, 10000 now"):
        reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    resumed = reconstruct.run(reconstruct._parser().parse_args(_args(views, out, "--max-iterations", "none")))
    assert resumed["reused"] == {"images": 3, "pairs": 3, "model": True}
    with pytest.raises(SystemExit, match="verifier: 'fn' stored, 'colmap' now"):
        reconstruct.run(reconstruct._parser().parse_args(_args(views, out, "--verifier", "colmap")))
    (out / "reconstruct.json").write_text("{not json")
    with pytest.raises(SystemExit, match="reconstruct.json is damaged"):
        reconstruct.run(reconstruct._parser().parse_args(_args(views, out)))
    afresh = reconstruct.run(reconstruct._parser().parse_args(_args(views, out, "--min-score", "60", "--overwrite")))
    assert afresh["reused"] == {"images": 0, "pairs": 0, "model": False}
    assert json.loads((out / "reconstruct.json").read_text())["settings"]["min_score"] == 60.0


def test_the_screening_is_a_stored_setting_that_its_flag_turns_off(capsys) -> None:
    from kornia_fn.tools.common import SFM_SCREEN_ACCEPT, SFM_SCREEN_ITERATIONS

    base = ["--images", str(TEMPLE), "--exhaustive", "--out", "o"]
    on = reconstruct.settings_of(reconstruct.parse_arguments(base), "auto")
    off = reconstruct.settings_of(reconstruct.parse_arguments([*base, "--no-early-decision"]), "auto")
    assert on["screen_iterations"] == SFM_SCREEN_ITERATIONS and off["screen_iterations"] is None  # None: older files
    assert on["distinct_support"] == [100, 2.0] and off["distinct_support"] is None  # the decision before the network
    assert on["screen_accept"] is off["screen_accept"] is None  # no --calib: EXIF or guessed intrinsics, no acceptance
    calibrated = [*base, "--calib", str(PAR)]
    on = reconstruct.settings_of(reconstruct.parse_arguments(calibrated), "auto")
    off = reconstruct.settings_of(reconstruct.parse_arguments([*calibrated, "--no-early-decision"]), "auto")
    assert on["screen_accept"] == SFM_SCREEN_ACCEPT == 2.0 and off["screen_accept"] is None
    colmap = reconstruct.parse_arguments([*base, "--verifier", "colmap", "--no-early-decision"])
    assert reconstruct.settings_of(colmap, None)["screen_iterations"] is None
    assert reconstruct.settings_of(colmap, None)["screen_accept"] is None
    from kornia_fn.tools.common import SFM_DISTINCT_ITERATIONS

    # the search of the distinctive matches and their bound decide the database: stored (None for COLMAP's verifier)
    assert (on["distinct_iterations"], on["min_distinct_inliers"]) == (SFM_DISTINCT_ITERATIONS, 10)
    assert reconstruct.settings_of(colmap, None)["distinct_iterations"] is None
    reconstruct._warn_unused_flags(colmap)
    assert "--no-early-decision applies to --verifier fn only" in capsys.readouterr().err


def test_a_remap_replaces_the_model_only_once_it_is_made(tmp_path, capsys) -> None:
    """The mapper works beside OUT/sparse: no model, or a stop while mapping, leaves the earlier model as it was."""
    from kornia_fn.tools.reconstruct import _map_beside

    sparse = tmp_path / "sparse"
    sparse.mkdir()
    (sparse / "cameras.bin").write_text("the earlier model")

    def makes_none(folder):
        folder.mkdir()
        (folder / "models").mkdir()
        return None

    assert _map_beside(sparse, makes_none) is None
    assert (sparse / "cameras.bin").read_text() == "the earlier model" and not (tmp_path / ".sparse.new").exists()
    assert "the earlier run's model in" in capsys.readouterr().err

    def stopped(folder):
        folder.mkdir()
        (folder / "images.bin").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _map_beside(sparse, stopped)
    assert (sparse / "cameras.bin").read_text() == "the earlier model" and not (tmp_path / ".sparse.new").exists()

    def makes_one(folder):
        folder.mkdir()
        (folder / "cameras.bin").write_text("the new model")
        return "model"

    assert _map_beside(sparse, makes_one) == "model"
    assert (sparse / "cameras.bin").read_text() == "the new model" and not (tmp_path / ".sparse.new").exists()
