"""``kornia-fn match --images ... --database DB --hloc DIR --devices 2 --strategy ddp`` on two CPU processes (gloo):
the ranks spool each pair's verdict, process 0 writes the database and the hloc files at the end, and both hold
what a one-process run writes (cameras, images, keypoints, matches, two-view geometries); a run killed midway is
completed by a rerun with ``--append``.

Four pairs of four temple views at 480 pixels with 500 SIFT keypoints and the shipped weights: most of the pairs
are verified, so the geometries are compared too; with batches of one pair each process has two (a rank killed
after its first leaves one undone). The runs go through ``tests/training/test_collection_ddp.py``'s module, which
kills a rank after its first batch when ``KILL_RANK`` is set.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pycolmap = pytest.importorskip("pycolmap")

from conftest import PAR, temple_folder, temple_image  # noqa: E402
from kornia_fn.collection import read_results  # noqa: E402
from kornia_fn.sfm.database import ColmapDatabase  # noqa: E402
from kornia_fn.tools.match import MatchError, main  # noqa: E402
from tests.training.test_collection_ddp import _match_ddp  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CONFIG = pycolmap.TwoViewGeometryConfiguration
VIEWS = [temple_image(i) for i in (2, 3, 4, 5)]
PAIRS = [(3, 4), (4, 5), (3, 5), (2, 3)]  # neighbours and second neighbours on the ring: most are verified
SIZE = ["--max-size", "480", "--num-features", "500", "--no-progress", "--batch-size", "1"]
DDP = ["--devices", "2", "--strategy", "ddp", "--accelerator", "cpu"]  # what _match_ddp adds


def _database(path: Path) -> dict:
    """Everything a database holds, by image name: cameras, image ids, keypoints, matches, geometries."""
    db = pycolmap.Database.open(str(path))
    try:
        images = {image.name: image for image in db.read_all_images()}
        names = {image.image_id: name for name, image in images.items()}
        cameras = {}
        for name, image in images.items():
            camera = db.read_camera(image.camera_id)
            cameras[name] = (camera.model_name, camera.width, camera.height, camera.params.tolist(),
                             camera.has_prior_focal_length)
        keypoints = {name: db.read_keypoints(image.image_id).tolist() for name, image in images.items()}
        pair_ids, matches = db.read_all_matches()
        pairs = {}
        for pair_id, rows in zip(pair_ids, matches):
            a, b = (names[i] for i in pycolmap.pair_id_to_image_pair(pair_id))
            pairs[a, b] = rows.tolist()
        geometries = {}
        for pair_id, geometry in zip(*db.read_two_view_geometries()):
            a, b = (names[i] for i in pycolmap.pair_id_to_image_pair(pair_id))
            pose = geometry.cam2_from_cam1  # E and the pose are None in an UNCALIBRATED geometry
            geometries[a, b] = (int(geometry.config), geometry.inlier_matches.tolist(), geometry.F.tolist(),
                                None if geometry.E is None else geometry.E.tolist(),
                                None if pose is None else (pose.rotation.quat.tolist(), pose.translation.tolist()))
        return {"ids": {name: image.image_id for name, image in images.items()}, "cameras": cameras,
                "keypoints": keypoints, "matches": pairs, "geometries": geometries}
    finally:
        db.close()


def _hloc(folder: Path) -> dict:
    """Every dataset and attribute of an hloc folder's two files."""
    import h5py

    content = {}
    for file_name in ("features.h5", "matches.h5"):
        def visit(key: str, item) -> None:
            values = item[()].tolist() if isinstance(item, h5py.Dataset) else None
            content[file_name, key] = (values, dict(item.attrs))

        with h5py.File(folder / file_name, "r") as file:
            file.visititems(visit)
    return content


@pytest.fixture
def images(tmp_path: Path) -> list[str]:
    """``--images DIR --pairs PAIRS.txt``."""
    (tmp_path / "pairs.txt").write_text("".join(f"{temple_image(a)} {temple_image(b)}\n" for a, b in PAIRS))
    return ["--images", str(temple_folder(tmp_path / "images", VIEWS)), "--pairs", str(tmp_path / "pairs.txt")]


def _one_process(images: list[str], folder: Path, *extra: str) -> tuple[dict, dict]:
    """The database and hloc files of a one-process run."""
    assert main([*images, *extra, "--results", str(folder / "alone.jsonl"), "--database", str(folder / "alone.db"),
                 "--hloc", str(folder / "alone-hloc"), *SIZE]) == 0
    return _database(folder / "alone.db"), _hloc(folder / "alone-hloc")


def test_two_processes_write_the_database_and_hloc_files_of_one(images, tmp_path) -> None:
    """--calib: CALIBRATED geometries; --no-inlier-indices: the outputs need nothing of the records."""
    calib = ["--calib", str(PAR)]
    alone, alone_hloc = _one_process(images, tmp_path, *calib)
    kinds = [g[0] for g in alone["geometries"].values()]
    assert kinds and set(kinds) == {int(CONFIG.CALIBRATED)}

    db, hloc = tmp_path / "spread.db", tmp_path / "spread-hloc"
    spread = _match_ddp([*images, *calib, "--results", str(tmp_path / "spread.jsonl"),
                         "--database", str(db), "--hloc", str(hloc), "--no-inlier-indices", *SIZE])
    assert spread.returncode == 0, spread.stderr[-3000:]
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in spread.stderr
    assert f"wrote 4 pair(s) into {db} and {hloc}" in spread.stderr
    assert _database(db) == alone and _hloc(hloc) == alone_hloc
    assert not (tmp_path / "spread.jsonl.parts").exists()
    assert all("inlier_idxs" not in record for record in read_results(tmp_path / "spread.jsonl")[1])

    # The outputs exist now: refused on every process count without --append / --overwrite, before any work.
    for flags in ([], DDP):
        with pytest.raises(MatchError, match=r"database .*spread\.db exists; pass --overwrite .* or --append"):
            main([*images, *calib, "--results", str(tmp_path / "other.jsonl"), "--database", str(db),
                  *SIZE, *flags])
    assert not (tmp_path / "other.jsonl").exists()


def test_a_killed_run_is_completed_by_a_rerun_with_append(images, tmp_path, capsys) -> None:
    """No --calib: approximate cameras (no prior focal length), UNCALIBRATED geometries."""
    alone, alone_hloc = _one_process(images, tmp_path)
    kinds = [g[0] for g in alone["geometries"].values()]
    assert kinds and set(kinds) == {int(CONFIG.UNCALIBRATED)}
    assert not any(camera[4] for camera in alone["cameras"].values())

    results, db, hloc = tmp_path / "spread.jsonl", tmp_path / "spread.db", tmp_path / "spread-hloc"
    parts = tmp_path / "spread.jsonl.parts"
    argv = [*images, "--results", str(results), "--database", str(db), "--hloc", str(hloc), *SIZE]
    killed = _match_ddp(argv, KILL_RANK="1")
    assert killed.returncode != 0, killed.stderr[-3000:]
    # Rank 1 spooled and recorded its first pair and died before its second; every record's pair is spooled.
    spooled = len(list((parts / "outputs").glob("*.pt")))
    kept = sum(len(read_results(part)[1]) for part in parts.glob("rank-*.jsonl"))
    assert 1 <= kept <= spooled < 4, killed.stderr[-3000:]
    # Process 0 wrote the images before the pair stage; the pairs come at the end.
    assert ColmapDatabase.counts(db)["images"] == 4 and ColmapDatabase.counts(db)["matched_pairs"] == 0

    with pytest.raises(MatchError, match=r"database .*spread\.db exists; pass --overwrite .* or --append"):
        main([*argv, *DDP])
    resumed = _match_ddp([*argv, "--append"])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"merged {kept} record(s)" in resumed.stderr
    assert f"hold {kept} of the 4 pairs already: skipping them, {4 - kept} to go" in resumed.stderr
    assert "wrote 4 pair(s) into" in resumed.stderr  # the pairs the killed run spooled, then the new ones
    assert _database(db) == alone and _hloc(hloc) == alone_hloc
    assert len(read_results(results)[1]) == 4 and not parts.exists()

    # Everything is held now: a rerun with --append computes and writes nothing (one process in the Trainer).
    capsys.readouterr()
    assert main([*argv, "--append", "--devices", "1", "--accelerator", "cpu"]) == 0
    assert "hold 4 of the 4 pairs already: skipping them, 0 to go" in capsys.readouterr().err
    assert _database(db) == alone and _hloc(hloc) == alone_hloc
