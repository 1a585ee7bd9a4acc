"""The COLMAP database: what pycolmap reads back, the half-pixel convention, refusing an existing file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

pycolmap = pytest.importorskip("pycolmap")

from conftest import PAR, temple_entries, temple_image  # noqa: E402
from kornia_fn import FNFilter  # noqa: E402
from kornia_fn.errors import InputError, OutputPathError  # noqa: E402
from kornia_fn.io import read_middlebury_par  # noqa: E402
from kornia_fn.sfm.pairs import filter_pairs  # noqa: E402
from kornia_fn.sfm.database import (COLMAP_PIXEL_OFFSET, ColmapDatabase, _fundamental_to_colmap,  # noqa: E402
                                    camera_parameters)

K = torch.tensor([[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _rotation(angle: float) -> torch.Tensor:
    c, s = np.cos(angle), np.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)


def test_what_is_written_is_what_pycolmap_reads_back(tmp_path: Path) -> None:
    g = torch.Generator().manual_seed(0)
    kp0, kp1 = torch.rand(40, 2, generator=g) * 600, torch.rand(30, 2, generator=g) * 400
    idxs = torch.stack([torch.arange(40), torch.randint(0, 30, (40,), generator=g)], 1)
    R, t = _rotation(0.3), torch.tensor([[0.6], [0.0], [0.8]], dtype=torch.float64)
    E = torch.randn(3, 3, generator=g, dtype=torch.float64)
    F = torch.randn(3, 3, generator=g, dtype=torch.float64)
    with ColmapDatabase(tmp_path / "db.db") as db:
        a = db.add_image("a.jpg", K, (480, 640), kp0)
        b = db.add_image("sub/b.jpg", K * 0.5, (240, 320), kp1)
        db.add_matches(a, b, idxs)
        db.add_two_view_geometry(a, b, idxs[:20], F, E, R, t)
    assert ColmapDatabase.counts(tmp_path / "db.db") == {
        "cameras": 2, "images": 2, "keypoints": 70, "matched_pairs": 1, "matches": 40, "verified_pairs": 1,
        "inlier_matches": 20}
    db = pycolmap.Database.open(str(tmp_path / "db.db"))
    try:
        image_a, image_b = db.read_image_with_name("a.jpg"), db.read_image_with_name("sub/b.jpg")
        camera = db.read_camera(image_a.camera_id)
        assert camera.model_name == "PINHOLE" and (camera.width, camera.height) == (640, 480)
        assert np.allclose(camera.params, [500.0, 510.0, 320.0, 240.0])  # principal point + 0.5
        assert np.allclose(db.read_keypoints(image_a.image_id)[:, :2], kp0.numpy() + COLMAP_PIXEL_OFFSET, atol=1e-4)
        assert db.num_rigs() == 2 and db.num_frames() == 2
        assert np.array_equal(db.read_matches(image_a.image_id, image_b.image_id), idxs.numpy())
        geometry = db.read_two_view_geometry(image_a.image_id, image_b.image_id)
        assert geometry.config == pycolmap.TwoViewGeometryConfiguration.CALIBRATED
        assert np.array_equal(geometry.inlier_matches, idxs[:20].numpy())
        assert np.allclose(geometry.cam2_from_cam1.rotation.matrix(), R.numpy())
        assert np.allclose(geometry.cam2_from_cam1.translation, t.numpy()[:, 0])
        assert np.allclose(geometry.E, E.numpy())
    finally:
        db.close()


def test_intrinsics_the_mapper_refines_get_one_focal_length(tmp_path: Path) -> None:
    """EXIF or guessed intrinsics are SIMPLE_PINHOLE (f = mean of fx, fy), so bundle adjustment cannot pull fx and fy
    apart; a calibration stays PINHOLE; a resumed run must give the same camera model."""
    assert camera_parameters(K, refined=True)[0] == "SIMPLE_PINHOLE"
    assert np.allclose(camera_parameters(K, refined=True)[1], [505.0, 320.0, 240.0])
    assert np.allclose(camera_parameters(K.numpy(), refined=False)[1], [500.0, 510.0, 320.0, 240.0])
    keypoints = torch.rand(20, 2, generator=torch.Generator().manual_seed(0)) * 400
    with ColmapDatabase(tmp_path / "db.db") as db:
        guessed = db.add_image("a.jpg", K, (480, 640), keypoints, prior_focal_length=False, refined=True)
        calibrated = db.add_image("b.jpg", K, (480, 640), keypoints)
    db = pycolmap.Database.open(str(tmp_path / "db.db"))
    try:
        camera = db.read_camera(db.read_image(guessed).camera_id)
        assert camera.model_name == "SIMPLE_PINHOLE" and np.allclose(camera.params, [505.0, 320.0, 240.0])
        assert not camera.has_prior_focal_length
        assert db.read_camera(db.read_image(calibrated).camera_id).model_name == "PINHOLE"
    finally:
        db.close()
    with ColmapDatabase(tmp_path / "db.db", append=True) as db:
        assert db.check_image("a.jpg", K, (480, 640), keypoints, refined=True) == guessed
        with pytest.raises(InputError, match="has camera SIMPLE_PINHOLE .* there, PINHOLE .* now"):
            db.check_image("a.jpg", K, (480, 640), keypoints)
        with pytest.raises(InputError, match="has camera PINHOLE .* there, SIMPLE_PINHOLE .* now"):
            db.check_image("b.jpg", K, (480, 640), keypoints, refined=True)


def test_images_of_one_camera_share_it_when_asked(tmp_path: Path) -> None:
    """``shared``: images of the same camera model, size and parameters get one camera and rig (COLMAP's
    single_camera), each its own frame; another size or focal length another camera; pycolmap maps from it."""
    keypoints = torch.rand(20, 2, generator=torch.Generator().manual_seed(1)) * 400
    with ColmapDatabase(tmp_path / "db.db") as db:
        ids = [db.add_image(f"{i}.jpg", K, (480, 640), keypoints, prior_focal_length=False, refined=True, shared=True)
               for i in range(3)]
        other = db.add_image("wide.jpg", K * 0.5, (480, 640), keypoints, prior_focal_length=False, refined=True,
                             shared=True)
        alone = db.add_image("alone.jpg", K, (480, 640), keypoints, prior_focal_length=False, refined=True)
    db = pycolmap.Database.open(str(tmp_path / "db.db"))
    try:
        cameras = [db.read_image(i).camera_id for i in (*ids, other, alone)]
        assert cameras[0] == cameras[1] == cameras[2] and len(set(cameras)) == 3
        assert db.num_cameras() == 3 and db.num_rigs() == 3 and db.num_frames() == 5
        frames = {frame.frame_id: frame.rig_id for frame in db.read_all_frames()}
        assert len({frames[db.read_image(i).frame_id] for i in ids}) == 1
    finally:
        db.close()


def test_an_uncalibrated_geometry_holds_f_only(tmp_path: Path) -> None:
    with ColmapDatabase(tmp_path / "db.db") as db:
        a = db.add_image("a.jpg", K, (480, 640), torch.rand(20, 2) * 400)
        b = db.add_image("b.jpg", K, (480, 640), torch.rand(20, 2) * 400)
        db.add_two_view_geometry(a, b, torch.stack([torch.arange(16)] * 2, 1), torch.eye(3))
    db = pycolmap.Database.open(str(tmp_path / "db.db"))
    try:
        assert db.read_two_view_geometry(1, 2).config == pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
    finally:
        db.close()


def test_the_fundamental_matrix_follows_the_half_pixel_shift() -> None:
    g = torch.Generator().manual_seed(1)
    x0 = torch.cat([torch.rand(10, 2, generator=g, dtype=torch.float64) - 0.5, torch.ones(10, 1, dtype=torch.float64)], 1)
    R, t = _rotation(0.2), torch.tensor([1.0, 0.1, 0.2], dtype=torch.float64)
    x1 = (x0 * 4.0) @ R.T + t  # points at depth 4 seen by camera 1
    x1 = x1 / x1[:, 2:]
    tx = torch.tensor([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]], dtype=torch.float64)
    F = torch.linalg.inv(K).T @ (tx @ R) @ torch.linalg.inv(K)
    u0, u1 = x0 @ K.T, x1 @ K.T
    assert (torch.einsum("ni,ij,nj->n", u1, F, u0).abs() / F.norm()).max() < 1e-9
    F_colmap = torch.from_numpy(_fundamental_to_colmap(F.numpy()))
    shift = torch.tensor([COLMAP_PIXEL_OFFSET, COLMAP_PIXEL_OFFSET, 0.0], dtype=torch.float64)
    residual = torch.einsum("ni,ij,nj->n", u1 + shift, F_colmap, u0 + shift).abs()
    assert residual.max() < 1e-9
    assert torch.einsum("ni,ij,nj->n", u1, F_colmap, u0).abs().max() > 1e-6  # the shift matters


def test_an_existing_database_or_a_bad_path_is_refused(tmp_path: Path) -> None:
    (tmp_path / "db.db").write_bytes(b"old")
    with pytest.raises(OutputPathError, match="--overwrite"):
        ColmapDatabase(tmp_path / "db.db")
    assert (tmp_path / "db.db").read_bytes() == b"old"
    with ColmapDatabase(tmp_path / "db.db", overwrite=True) as db:
        db.add_image("a.jpg", K, (480, 640), torch.zeros(3, 2))
    assert ColmapDatabase.counts(tmp_path / "db.db")["images"] == 1
    with pytest.raises(OutputPathError, match="folder"):
        ColmapDatabase(tmp_path)
    with pytest.raises(OutputPathError, match="no folder"):
        ColmapDatabase(tmp_path / "missing" / "db.db")


def test_matches_outside_the_keypoints_are_refused(tmp_path: Path) -> None:
    from kornia_fn.errors import InputError

    with ColmapDatabase(tmp_path / "db.db") as db:
        a = db.add_image("a.jpg", K, (480, 640), torch.zeros(3, 2))
        b = db.add_image("b.jpg", K, (480, 640), torch.zeros(5, 2))
        with pytest.raises(InputError, match="outside the keypoints"):
            db.add_matches(a, b, torch.tensor([[0, 4], [3, 0]]))


def test_append_keeps_what_the_file_holds_and_a_killed_transaction_writes_nothing(tmp_path: Path) -> None:
    import subprocess
    import sys

    pairs = torch.stack([torch.arange(5), torch.arange(5)], 1)
    with ColmapDatabase(tmp_path / "db.db") as db:
        a = db.add_image("a.jpg", K, (480, 640), torch.rand(10, 2) * 400)
        b = db.add_image("b.jpg", K, (480, 640), torch.rand(7, 2) * 400)
        db.add_matches(a, b, pairs)
        c = db.add_image("c.jpg", K, (480, 640), torch.rand(6, 2) * 400)
    killed = (f"import os, torch; from kornia_fn.sfm.database import ColmapDatabase\n"
              f"db = ColmapDatabase({str(tmp_path / 'db.db')!r}, append=True)\n"
              f"with db.transaction():\n"
              f"    db.add_matches({a}, {c}, torch.stack([torch.arange(5), torch.arange(5)], 1))\n"
              f"    os._exit(9)  # killed before the pair's geometry\n")
    assert subprocess.run([sys.executable, "-c", killed]).returncode == 9
    with ColmapDatabase(tmp_path / "db.db", append=True) as db:
        assert db.image_ids() == {"a.jpg": a, "b.jpg": b, "c.jpg": c} and db.num_keypoints == {a: 10, b: 7, c: 6}
        assert db.has_pair(a, b) and db.has_pair(b, a) and not db.has_pair(a, c)
        with pytest.raises(InputError, match="outside the keypoints"):  # the file's keypoint counts are checked
            db.add_matches(b, c, torch.tensor([[7, 0]]))
    counts = ColmapDatabase.counts(tmp_path / "db.db")
    assert counts["images"] == 3 and counts["matched_pairs"] == 1 and counts["verified_pairs"] == 0


def test_a_pair_from_one_spot_goes_into_the_database_as_panoramic(tmp_path, one_torch_thread) -> None:
    """Temple views 1 and 11 have one true camera: no pose (t undetermined), but the matches the rotation explains
    go into the database as COLMAP's PANORAMIC geometry, whose homography maps the stored keypoints."""
    cameras = read_middlebury_par(PAR)
    names = [temple_image(1), temple_image(11)]
    images = temple_entries(names)
    result = next(filter_pairs(FNFilter(pretrained=True), images, [tuple(names)]))
    assert result.panoramic and not result.verified and not result.valid
    assert int(result.inliers.sum()) > 300 and torch.isnan(result.t).all()
    assert torch.allclose(result.R.double(), torch.eye(3, dtype=torch.float64), atol=5e-3)  # one camera: R = I

    with ColmapDatabase(tmp_path / "db.db") as db:
        ids = [db.add_image(name, cameras[name].K, (480, 640), images[name].keypoints) for name in names]
        db.add_pair(*ids, result)
    database = pycolmap.Database.open(str(tmp_path / "db.db"))
    try:
        geometry = database.read_two_view_geometry(*ids)
        u0, u1 = (database.read_keypoints(i)[:, :2].astype(np.float64) for i in ids)
    finally:
        database.close()
    assert geometry.config == pycolmap.TwoViewGeometryConfiguration.PANORAMIC
    inliers = geometry.inlier_matches
    assert len(inliers) == int(result.inliers.sum())
    mapped = np.c_[u0[inliers[:, 0]], np.ones(len(inliers))] @ geometry.H.T
    distance = np.linalg.norm(mapped[:, :2] / mapped[:, 2:] - u1[inliers[:, 1]], axis=1)
    assert np.median(distance) < 1.0  # pixels: the homography of the stored cameras and keypoints
