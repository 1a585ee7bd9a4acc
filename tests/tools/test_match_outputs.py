"""``kornia-fn match --images``' outputs for structure from motion: the records' inlier indices, ``--database`` (a
COLMAP database that ``pycolmap.incremental_mapping`` reads as it is, resumable, refused when it exists) and
``--hloc`` (features.h5 / matches.h5).

Three temple views (tests/data/temple) at their 640 x 480 pixels with 1000 SIFT keypoints, as tests/sfm's
reconstruction; the shipped ``any`` weights where the decision must verify pairs, a tiny random network elsewhere.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

pycolmap = pytest.importorskip("pycolmap")

from conftest import PAR, temple_folder, temple_image  # noqa: E402
from kornia_fn import FNFilter  # noqa: E402
from kornia_fn.collection import decode_indices, encode_indices, read_results, record_inlier_idxs  # noqa: E402
from kornia_fn.errors import InputError  # noqa: E402
from kornia_fn.matching import matches_from_features  # noqa: E402
from kornia_fn.sfm.database import COLMAP_PIXEL_OFFSET, ColmapDatabase  # noqa: E402
from kornia_fn.sfm.hloc import names_to_pair, read_hloc_matches  # noqa: E402
from kornia_fn.tools.common import load_image  # noqa: E402
from kornia_fn.tools.features import image_features  # noqa: E402
from kornia_fn.tools.match import MatchError, main  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")
VIEWS = [temple_image(i) for i in (3, 4, 5)]  # 23, 23 and 46 degrees apart
SMALL = ["--max-size", "240", "--num-features", "150", "--no-progress"]
FULL = ["--max-size", "640", "--num-features", "1000", "--no-progress"]


@pytest.fixture
def images(tmp_path: Path) -> Path:
    return temple_folder(tmp_path / "images", VIEWS)


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoints) -> Path:
    return tiny_checkpoints()


def _run(argv: list) -> int:
    return main([str(a) for a in argv])


def _keypoints(path: Path, max_size: int, num_features: int) -> torch.Tensor:
    import cv2

    image, _, _ = load_image(path, max_size)
    return image_features(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), "opencv-sift", num_features)


def test_indices_encode_compactly_and_decode_back() -> None:
    idxs = np.array([[0, 3], [1999, 7], [12, 65535]])
    obj = encode_indices(idxs)
    assert obj["dtype"] == "uint16" and obj["count"] == 3 and len(obj["base64"]) == 16  # 12 bytes
    assert decode_indices(json.loads(json.dumps(obj))).tolist() == idxs.tolist()
    assert encode_indices([[70000, 1]])["dtype"] == "uint32"
    assert decode_indices(encode_indices(np.zeros((0, 2)))).shape == (0, 2)
    with pytest.raises(InputError, match="count"):
        decode_indices({**obj, "count": 4})
    assert record_inlier_idxs({"name0": "a", "name1": "b"}) is None  # a record of an earlier version


def test_the_records_inlier_indices_are_fnfilters_inliers_and_the_flag_drops_them(images, checkpoint, tmp_path,
                                                                                    capsys) -> None:
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    argv = ["--images", images, "--pairs", pairs, "--calib", PAR, "--pretrained", checkpoint, "--batch-size", "1",
            *SMALL]
    assert _run(argv + ["--results", tmp_path / "r.jsonl"]) == 0
    (record,) = read_results(tmp_path / "r.jsonl")[1]
    stored = record_inlier_idxs(record)
    assert stored.shape == (record["num_inliers"], 2) and record["num_inliers"] > 0
    assert isinstance(record["verified"], bool) and record["verification_score"] >= 0

    # The same pair by hand: the same keypoints, matches and FNFilter; its inlier rows are the stored indices.
    (kp0, d0), (kp1, d1) = (_keypoints(images / name, 240, 150) for name in VIEWS[:2])
    matches = matches_from_features(kp0, d0, kp1, d1)
    K0, K1 = torch.tensor(record["K0"])[None].float(), torch.tensor(record["K1"])[None].float()
    fn = FNFilter(pretrained=checkpoint).eval()
    with torch.inference_mode():
        out = fn({**{k: v.float() if v.is_floating_point() else v for k, v in matches.items()}, "K0": K0, "K1": K1})
    assert out["inliers"].sum() == record["num_inliers"]
    assert np.array_equal(stored, matches["idxs"][out["inliers"]].numpy())
    # ... and they are indices into each image's keypoints: the rows pick the matched keypoints.
    assert torch.equal(kp0[stored[:, 0]], matches["keypoints0"][out["inliers"]])
    assert torch.equal(kp1[stored[:, 1]], matches["keypoints1"][out["inliers"]])
    assert f"verified pairs      {int(record['verified'])} of 1 recorded" in capsys.readouterr().err

    assert _run(argv + ["--results", tmp_path / "plain.jsonl", "--no-inlier-indices"]) == 0
    (plain,) = read_results(tmp_path / "plain.jsonl")[1]
    assert "inlier_idxs" not in plain and record_inlier_idxs(plain) is None
    assert {k: v for k, v in plain.items() if k != "timings"} == {
        k: v for k, v in record.items() if k not in ("timings", "inlier_idxs")}


def test_database_is_mapped_by_pycolmap_and_holds_the_records_inliers(images, tmp_path, capsys) -> None:
    db, hloc = tmp_path / "db.db", tmp_path / "hloc"
    assert _run(["--images", images, "--exhaustive", "--calib", PAR, "--results", tmp_path / "r.jsonl",
                 "--database", db, "--hloc", hloc, *FULL]) == 0
    records = read_results(tmp_path / "r.jsonl")[1]
    verified = [r for r in records if r["verified"]]
    assert len(verified) >= 2  # neighbours 23 degrees apart
    counts = ColmapDatabase.counts(db)
    assert counts["images"] == counts["cameras"] == 3 and counts["matched_pairs"] == 3
    assert counts["verified_pairs"] == len(verified)
    assert counts["inlier_matches"] == sum(r["num_inliers"] for r in verified)
    assert counts["matches"] == sum(r["num_matches"] for r in records)

    database = pycolmap.Database.open(str(db))
    try:
        ids = {image.name: image.image_id for image in database.read_all_images()}
        for record in records:
            a, b = ids[record["name0"]], ids[record["name1"]]
            if record["verified"]:
                geometry = database.read_two_view_geometry(a, b)
                assert geometry.config == pycolmap.TwoViewGeometryConfiguration.CALIBRATED  # --calib
                assert np.array_equal(geometry.inlier_matches, record_inlier_idxs(record))
                assert np.allclose(geometry.cam2_from_cam1.rotation.matrix(), record["R"], atol=1e-5)
            else:
                assert not database.exists_two_view_geometry(a, b)
        camera = database.read_camera(database.read_image(ids[VIEWS[0]]).camera_id)
        assert (camera.width, camera.height) == (640, 480) and camera.params[0] == pytest.approx(1520.4)
        keypoints = database.read_keypoints(ids[VIEWS[0]])[:, :2] - COLMAP_PIXEL_OFFSET
    finally:
        database.close()

    # hloc's files: the same keypoints, and the verified inlier matches only.
    import h5py

    with h5py.File(hloc / "features.h5", "r") as features:
        assert np.allclose(features[VIEWS[0]]["keypoints"][()], keypoints, atol=1e-4)
        assert features[VIEWS[0]]["image_size"][()].tolist() == [640, 480]
    kp0, _ = _keypoints(images / VIEWS[0], 640, 1000)
    assert np.allclose(keypoints, kp0.numpy(), atol=1e-4)
    with h5py.File(hloc / "matches.h5", "r") as matches, h5py.File(hloc / "features.h5", "r") as features:
        for record in records:
            group = matches[names_to_pair(record["name0"], record["name1"])]
            assert group["matches0"].dtype == np.int32 and group["matching_scores0"].dtype == np.float32
            assert group["matches0"].shape == (features[record["name0"]]["keypoints"].shape[0],)
            assert bool(group.attrs["verified"]) == record["verified"]
    for record in records:
        pairs = read_hloc_matches(hloc / "matches.h5", record["name0"], record["name1"])
        expected = record_inlier_idxs(record) if record["verified"] else np.zeros((0, 2))
        assert np.array_equal(pairs, expected[np.argsort(expected[:, 0], kind="stable")])
        swapped = read_hloc_matches(hloc / "matches.h5", record["name1"], record["name0"])
        assert np.array_equal(swapped, pairs[:, ::-1])

    # COLMAP's mapper reads the database as it is: every image registered.
    models = tmp_path / "models"
    models.mkdir()
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = 1
    options.ba_refine_focal_length = options.ba_refine_principal_point = False
    reconstructions = pycolmap.incremental_mapping(str(db), str(images), str(models), options)
    assert max(r.num_reg_images() for r in reconstructions.values()) == 3


def test_an_existing_database_is_refused_then_resumed(images, checkpoint, tmp_path, capsys, monkeypatch) -> None:
    db, hloc, results = tmp_path / "db.db", tmp_path / "hloc", tmp_path / "r.jsonl"
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n{VIEWS[1]} {VIEWS[2]}\n")
    common = ["--images", images, "--calib", PAR, "--pretrained", checkpoint, "--database", db, "--hloc", hloc, *SMALL]
    assert _run(common + ["--pairs", pairs, "--results", results]) == 0
    first = ColmapDatabase.counts(db)
    assert first["images"] == 3 and first["matched_pairs"] == 2
    before = db.read_bytes()

    # Refused without --append / --overwrite, before any work: one line naming both flags; nothing written.
    with pytest.raises(MatchError, match=r"database .*db\.db exists; pass --overwrite to replace it or --append"):
        _run(common + ["--exhaustive", "--results", tmp_path / "new.jsonl"])
    assert db.read_bytes() == before and not (tmp_path / "new.jsonl").exists()
    with pytest.raises(MatchError, match=r"--hloc .* holds features\.h5 and matches\.h5 already; pass --overwrite"):
        _run([a for a in common if a not in ("--database", db)] + ["--exhaustive", "--results", tmp_path / "n.jsonl"])
    with pytest.raises(SystemExit):
        _run(common + ["--exhaustive", "--results", results, "--append", "--overwrite"])
    assert "exclude each other" in capsys.readouterr().err

    # --append: only the new pair is computed and added; the images it holds are kept, not added again.
    calls: list[int] = []
    forward = FNFilter.forward
    monkeypatch.setattr(FNFilter, "forward", lambda self, data: calls.append(int(data["K0"].shape[0])) or
                        forward(self, data))
    assert _run(common + ["--exhaustive", "--results", results, "--append"]) == 0
    assert calls == [1]
    second = ColmapDatabase.counts(db)
    assert second["images"] == 3 and second["keypoints"] == first["keypoints"] and second["matched_pairs"] == 3
    assert len(read_results(results)[1]) == 3
    assert "and" in capsys.readouterr().err  # "r.jsonl and db.db and hloc hold 2 of the 3 pairs already"

    # A rerun adds nothing and computes nothing.
    calls.clear()
    assert _run(common + ["--exhaustive", "--results", results, "--append"]) == 0
    assert calls == [] and ColmapDatabase.counts(db) == second
    assert re.search(r"hold 3 of the 3 pairs already", capsys.readouterr().err)

    # A database without the pairs of a finished results file: the pairs are computed for it, not recorded again.
    other = tmp_path / "other.db"
    assert _run(["--images", images, "--calib", PAR, "--pretrained", checkpoint, "--database", other, *SMALL,
                 "--exhaustive", "--results", results]) == 0
    assert ColmapDatabase.counts(other)["matched_pairs"] == 3 and len(read_results(results)[1]) == 3

    # Images of other keypoints in the database: refused, naming the image and the cause.
    with pytest.raises(MatchError, match=rf"image '{VIEWS[0]}' holds \d+ keypoints there, \d+ keypoints now .*"
                                         r"--num-features"):
        _run(["--images", images, "--calib", PAR, "--pretrained", checkpoint, "--database", db, "--append",
              "--max-size", "240", "--num-features", "100", "--no-progress", "--exhaustive", "--results",
              tmp_path / "fewer.jsonl"])
    assert ColmapDatabase.counts(db) == second

    # --overwrite replaces the database (and the results file).
    assert _run(common + ["--pairs", pairs, "--results", results, "--overwrite"]) == 0
    assert ColmapDatabase.counts(db) == first and len(read_results(results)[1]) == 2


def test_bad_database_paths_are_named(images, checkpoint, tmp_path) -> None:
    argv = ["--images", images, "--exhaustive", "--pretrained", checkpoint, "--results", tmp_path / "r.jsonl",
            *SMALL]
    with pytest.raises(MatchError, match="no folder"):
        _run(argv + ["--database", tmp_path / "missing" / "db.db"])
    with pytest.raises(MatchError, match="is a folder"):
        _run(argv + ["--database", tmp_path])
    (tmp_path / "junk.db").write_bytes(b"not sqlite" * 100)
    with pytest.raises(MatchError, match="is not a COLMAP database"):
        _run(argv + ["--database", tmp_path / "junk.db", "--append"])
    with pytest.raises(SystemExit):
        _run(argv + ["--append"])  # nothing to append to
    with pytest.raises(SystemExit):
        main([str(images / VIEWS[0]), str(images / VIEWS[1]), "--database", str(tmp_path / "db.db")])


def test_without_intrinsics_the_geometries_are_uncalibrated(images, tmp_path) -> None:
    """No --calib and no EXIF: approximate cameras without a prior focal length, UNCALIBRATED (F-only) pairs."""
    db = tmp_path / "db.db"
    assert _run(["--images", images, "--exhaustive", "--results", tmp_path / "r.jsonl", "--database", db, *FULL]) == 0
    records = read_results(tmp_path / "r.jsonl")[1]
    assert all(r["intrinsics"] == "approximate" for r in records) and any(r["verified"] for r in records)
    database = pycolmap.Database.open(str(db))
    try:
        ids = {image.name: image.image_id for image in database.read_all_images()}
        for camera in database.read_all_cameras():
            assert not camera.has_prior_focal_length and camera.params[0] == pytest.approx(1.2 * 640)
        for record in records:
            if record["verified"]:
                geometry = database.read_two_view_geometry(ids[record["name0"]], ids[record["name1"]])
                assert geometry.config == pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
    finally:
        database.close()


def test_downscaled_keypoints_and_f_go_to_the_image_files_pixels() -> None:
    from kornia_fn.io import scale_intrinsics
    from kornia_fn.tools.match_outputs import full_resolution, fundamental_of_files

    g = torch.Generator().manual_seed(0)
    scale0, scale1 = (0.5, 0.5), (0.25, 0.3)
    full0, full1 = torch.rand(20, 2, generator=g) * 1000, torch.rand(20, 2, generator=g) * 1000
    loaded0 = (full0.double() + 0.5) * torch.tensor(scale0, dtype=torch.float64) - 0.5
    loaded1 = (full1.double() + 0.5) * torch.tensor(scale1, dtype=torch.float64) - 0.5
    assert torch.allclose(full_resolution(loaded0.float(), scale0), full0, atol=1e-3)
    K = torch.tensor([[800.0, 0.0, 499.5], [0.0, 800.0, 499.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(scale_intrinsics(K, *scale0)[:2, 2], (K[:2, 2] + 0.5) * 0.5 - 0.5)  # the same alignment
    F_loaded = torch.randn(3, 3, generator=g, dtype=torch.float64)
    F_full = fundamental_of_files(F_loaded, scale0, scale1)

    def residual(F, u0, u1):
        ones = torch.ones(len(u0), 1, dtype=torch.float64)
        return torch.einsum("ni,ij,nj->n", torch.cat([u1.double(), ones], 1), F, torch.cat([u0.double(), ones], 1))

    assert torch.allclose(residual(F_full, full0, full1), residual(F_loaded, loaded0, loaded1), atol=1e-6)
