"""COLMAP binary models (round trip against the text model, errors naming the file) and EXIF intrinsics."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
import torch
from PIL import Image

from kornia_fn.io import (
    CalibrationFormatError,
    exif_intrinsics,
    read_colmap_cameras_binary,
    read_colmap_images_binary,
    read_colmap_model,
)

# Two cameras and two images, written once as text and once in COLMAP's binary layout.
CAMERAS = [(1, "PINHOLE", 1, 640, 480, (500.0, 510.0, 320.0, 240.0)),
           (4, "SIMPLE_PINHOLE", 0, 800, 600, (700.0, 400.0, 300.0))]
IMAGES = [(1, (0.9, 0.1, -0.2, 0.3), (0.5, -1.0, 2.0), 1, "seq/a.jpg", [(10.0, 20.0, 7), (30.0, 40.0, -1)]),
          (2, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 4, "b.jpg", [])]


def write_binary_model(folder: Path, cameras=CAMERAS, images=IMAGES) -> None:
    data = struct.pack("<Q", len(cameras))
    for camera_id, _, model_id, width, height, params in cameras:
        data += struct.pack(f"<iiQQ{len(params)}d", camera_id, model_id, width, height, *params)
    (folder / "cameras.bin").write_bytes(data)
    data = struct.pack("<Q", len(images))
    for image_id, q, t, camera_id, name, points in images:
        data += struct.pack("<i4d3di", image_id, *q, *t, camera_id) + name.encode() + b"\x00"
        data += struct.pack("<Q", len(points)) + b"".join(struct.pack("<ddq", *p) for p in points)
    (folder / "images.bin").write_bytes(data)


def write_text_model(folder: Path) -> None:
    (folder / "cameras.txt").write_text("".join(
        f"{cid} {model} {w} {h} {' '.join(map(str, params))}\n" for cid, model, _, w, h, params in CAMERAS))
    (folder / "images.txt").write_text("".join(
        f"{iid} {' '.join(map(str, q))} {' '.join(map(str, t))} {cid} {name}\n"
        + " ".join(f"{x} {y} {pid}" for x, y, pid in points) + "\n"
        for iid, q, t, cid, name, points in IMAGES))


def test_binary_model_equals_text_model(tmp_path):
    (tmp_path / "bin").mkdir()
    (tmp_path / "txt").mkdir()
    write_binary_model(tmp_path / "bin")
    write_text_model(tmp_path / "txt")
    from_bin, from_txt = read_colmap_model(tmp_path / "bin"), read_colmap_model(tmp_path / "txt")
    assert list(from_bin) == list(from_txt) == ["seq/a.jpg", "b.jpg"]
    for name in from_bin:
        for a, b in zip(from_bin[name], from_txt[name]):
            torch.testing.assert_close(a, b)
    assert from_bin["b.jpg"].K[0].tolist() == [700.0, 0.0, 400.0]
    images = read_colmap_images_binary(tmp_path / "bin" / "images.bin")
    assert images["seq/a.jpg"].point3d_ids == frozenset({7}) and images["b.jpg"].camera_id == 4
    cameras = read_colmap_cameras_binary(tmp_path / "bin" / "cameras.bin")
    assert (cameras[1].model, cameras[1].width, cameras[1].height) == ("PINHOLE", 640, 480)


def test_text_model_wins_when_both_exist(tmp_path):
    write_text_model(tmp_path)
    write_binary_model(tmp_path, images=[(9, (1.0, 0, 0, 0), (0, 0, 0), 1, "other.jpg", [])])
    assert list(read_colmap_model(tmp_path)) == ["seq/a.jpg", "b.jpg"]


def test_missing_model_names_folder(tmp_path):
    (tmp_path / "cameras.bin").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match=r"neither a text model .* found \['cameras.bin'\]"):
        read_colmap_model(tmp_path)


def test_truncated_file(tmp_path):
    write_binary_model(tmp_path)
    path = tmp_path / "images.bin"
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(CalibrationFormatError, match=r"images\.bin, byte \d+: the file ends inside .*truncated"):
        read_colmap_images_binary(path)
    cameras = tmp_path / "cameras.bin"
    cameras.write_bytes(cameras.read_bytes()[:30])
    with pytest.raises(CalibrationFormatError, match=r"cameras\.bin, byte \d+: .*cameras\.bin format"):
        read_colmap_model(tmp_path)


def test_unknown_and_unsupported_model_ids(tmp_path):
    write_binary_model(tmp_path, cameras=[(1, "?", 42, 640, 480, (1.0, 2.0, 3.0))])
    with pytest.raises(CalibrationFormatError, match=r"cameras\.bin, byte 8: camera 1 has the unknown model id 42"):
        read_colmap_cameras_binary(tmp_path / "cameras.bin")
    write_binary_model(tmp_path, cameras=[(1, "?", 5, 640, 480, (1.0,) * 8)])
    with pytest.raises(CalibrationFormatError,
                       match=r"cameras\.bin, byte 8: camera 1: camera model 'OPENCV_FISHEYE' is not supported"):
        read_colmap_cameras_binary(tmp_path / "cameras.bin")


def test_other_format_is_refused(tmp_path):
    text = tmp_path / "cameras.bin"
    text.write_text("# Camera list with one line of data per camera:\n1 PINHOLE 640 480 500 500 320 240\n")
    with pytest.raises(CalibrationFormatError, match=r"cameras\.bin, byte 8: the file announces \d+ cameras .*looks like text"):
        read_colmap_cameras_binary(text)
    write_binary_model(tmp_path)
    path = tmp_path / "cameras.bin"
    path.write_bytes(path.read_bytes() + b"\x00" * 12)  # e.g. a newer layout with more fields
    with pytest.raises(CalibrationFormatError, match=r"12 bytes left after the last record: another format or version"):
        read_colmap_cameras_binary(path)


def test_image_name_leaving_folder(tmp_path):
    write_binary_model(tmp_path, images=[(1, (1.0, 0, 0, 0), (0, 0, 0), 1, "../x.jpg", [])])
    with pytest.raises(CalibrationFormatError, match=r"images\.bin, byte \d+: image name '\.\./x\.jpg' leaves"):
        read_colmap_images_binary(tmp_path / "images.bin")


# ----------------------------------------------------------------------------- EXIF
def _jpeg(path: Path, size=(320, 240), **tags) -> Path:
    exif = Image.Exif()
    ifd = exif.get_ifd(0x8769)
    for tag, value in tags.items():
        ifd[int(tag, 16)] = value
    Image.new("RGB", size, (90, 120, 150)).save(path, exif=exif)
    return path


def test_exif_35mm_focal(tmp_path):
    path = _jpeg(tmp_path / "a.jpg", **{"0xA405": 28})
    K = exif_intrinsics(path, 320, 240)
    f = 28 * 400 / 43.27  # the diagonal (400 px) over the 35 mm frame's (43.27 mm, as COLMAP rounds it)
    torch.testing.assert_close(K, torch.tensor([[f, 0, 160.0], [0, f, 120.0], [0, 0, 1.0]], dtype=torch.float64))
    # a downscaled copy of the same photo: the focal follows the size given
    assert exif_intrinsics(path, 160, 120)[0, 0].item() == pytest.approx(f / 2)


#: pycolmap.infer_camera_from_image's focal length (px) for FocalLengthIn35mmFilm = 27 mm, by image size: its
#: diagonal definition (COLMAP's ``Bitmap::ExifFocalLength``), 27 / 43.27 of the image diagonal.
COLMAP_F35_27 = {(640, 480): 499.19, (4000, 3000): 3119.94, (3000, 4000): 3119.94}


@pytest.mark.parametrize("size", sorted(COLMAP_F35_27))
def test_exif_35mm_focal_matches_colmap(tmp_path, size):
    width, height = size
    path = _jpeg(tmp_path / "c.jpg", size=(64, 48) if width > height else (48, 64), **{"0xA405": 27})
    K = exif_intrinsics(path, width, height)
    assert K[0, 0].item() == pytest.approx(COLMAP_F35_27[size], abs=0.01) and K[1, 1] == K[0, 0]
    assert (K[0, 2].item(), K[1, 2].item()) == (width / 2, height / 2)  # COLMAP's principal point
    try:
        import pycolmap
    except ImportError:
        return
    camera = pycolmap.infer_camera_from_image(str(path))  # on the 64 x 48 file itself
    assert exif_intrinsics(path, camera.width, camera.height)[0, 0].item() == pytest.approx(camera.focal_length,
                                                                                           rel=1e-6)


def test_exif_focal_plane_resolution(tmp_path):
    # 4.2 mm lens, 1000 px per cm on the sensor, sensor 4000 px wide, image saved at 320 px.
    path = _jpeg(tmp_path / "b.jpg", **{"0x920A": 4.2, "0xA20E": 1000.0, "0xA210": 3, "0xA002": 4000, "0xA003": 3000})
    assert exif_intrinsics(path, 320, 240)[0, 0].item() == pytest.approx(4.2 * 100.0 * 320 / 4000)


def test_exif_missing_or_useless(tmp_path):
    assert exif_intrinsics(_jpeg(tmp_path / "none.jpg"), 320, 240) is None
    assert exif_intrinsics(_jpeg(tmp_path / "mm.jpg", **{"0x920A": 4.2}), 320, 240) is None  # no sensor size
    assert exif_intrinsics(_jpeg(tmp_path / "zero.jpg", **{"0xA405": 0}), 320, 240) is None
    Image.new("L", (40, 30)).save(tmp_path / "c.png")
    assert exif_intrinsics(tmp_path / "c.png", 40, 30) is None
    (tmp_path / "junk.jpg").write_bytes(b"not an image")
    assert exif_intrinsics(tmp_path / "junk.jpg", 40, 30) is None
    with pytest.raises(FileNotFoundError, match="no image file"):
        exif_intrinsics(tmp_path / "absent.jpg", 40, 30)
