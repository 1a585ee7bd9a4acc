"""Camera readers (kornia_fn/io.py): Middlebury par files, COLMAP text models, relative poses.

The real-data tests read the Middlebury temple sparse ring (Seitz, Curless, Diebel, Scharstein, Szeliski, "A
Comparison and Evaluation of Multi-View Stereo Reconstruction Algorithms", CVPR 2006) from ``tests/data/temple``.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from kornia.geometry.conversions import rotation_matrix_to_quaternion

from conftest import PAR, TEMPLE, temple_image

from kornia_fn.metrics import rotation_angle
from kornia_fn.errors import InputError
from kornia_fn.geometry import ground_truth_motion
from kornia_fn.io import (
    CalibrationFormatError,
    image_file,
    read_colmap_cameras,
    read_colmap_images,
    read_colmap_model,
    read_image,
    read_middlebury_par,
    scale_intrinsics,
)



def angle_deg(R: torch.Tensor) -> float:
    return float(rotation_angle(R[None])[0])


def test_temple_par_file() -> None:
    cams = read_middlebury_par(PAR)
    assert len(cams) == 16
    assert list(cams)[0] == temple_image(1)
    eye = torch.eye(3, dtype=torch.float64)
    for name, (K, R, t) in cams.items():
        assert K.dtype == R.dtype == t.dtype == torch.float64
        assert K.shape == R.shape == (3, 3) and t.shape == (3,)
        torch.testing.assert_close(R @ R.T, eye, atol=1e-6, rtol=0)
        assert abs(float(torch.linalg.det(R)) - 1) < 1e-6
        # Pinhole K: upper triangular, positive focals, principal point inside the 640 x 480 image.
        assert K[2].tolist() == [0.0, 0.0, 1.0] and K[1, 0] == 0 and K[0, 1] == 0
        assert 1000 < K[0, 0] < 2000 and 1000 < K[1, 1] < 2000
        assert 0 < K[0, 2] < 640 and 0 < K[1, 2] < 480
    K, R, t = cams[temple_image(1)]
    assert K[0, 0].item() == pytest.approx(1520.4) and K[1, 2].item() == pytest.approx(246.87)
    assert t.tolist() == pytest.approx([-0.0726637729648, 0.0223360353405, 0.614604845959])


def test_a_par_file_saved_with_a_byte_order_mark_reads_as_without(tmp_path: Path) -> None:
    bom = tmp_path / "bom_par.txt"
    bom.write_bytes(b"\xef\xbb\xbf" + PAR.read_bytes())
    with_bom, plain = read_middlebury_par(bom), read_middlebury_par(PAR)
    assert list(with_bom) == list(plain)
    assert all(torch.equal(a, b) for name in plain for a, b in zip(with_bom[name], plain[name]))


def test_temple_neighbours_are_23_degrees_apart() -> None:
    cams = read_middlebury_par(PAR)
    a, b = cams[temple_image(1)], cams[temple_image(2)]
    R, t = ground_truth_motion(a.R, a.t, b.R, b.t)
    assert angle_deg(R) == pytest.approx(23.0, abs=0.5)
    # The object (bounding box centre from the README) sits in front of both cameras.
    X = torch.tensor([-0.0224, 0.1018, 0.0251], dtype=torch.float64)
    assert (a.R @ X + a.t)[2] > 0 and (b.R @ X + b.t)[2] > 0


def test_ground_truth_motion_formula_and_layouts() -> None:
    g = torch.Generator().manual_seed(0)
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    Ra, Rb = axis_angle_to_rotation_matrix(torch.randn(2, 3, generator=g, dtype=torch.float64))
    ta, tb = torch.randn(2, 3, generator=g, dtype=torch.float64)
    R, t = ground_truth_motion(Ra, ta, Rb, tb)
    torch.testing.assert_close(R, Rb @ Ra.T)
    torch.testing.assert_close(t, tb - R @ ta)
    # X_b = R X_a + t for a world point seen by both.
    X = torch.randn(3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(Rb @ X + tb, R @ (Ra @ X + ta) + t)
    # Column and batched layouts.
    R2, t2 = ground_truth_motion(Ra, ta[:, None], Rb, tb[:, None])
    assert t2.shape == (3, 1)
    torch.testing.assert_close(t2[:, 0], t)
    R3, t3 = ground_truth_motion(Ra[None].expand(4, 3, 3), ta.expand(4, 3), Rb[None].expand(4, 3, 3), tb.expand(4, 3))
    assert R3.shape == (4, 3, 3) and t3.shape == (4, 3)
    torch.testing.assert_close(R3[2], R2)


def test_scale_intrinsics_aligns_pixel_centres() -> None:
    K = torch.tensor([[1520.4, 0.0, 302.32], [0.0, 1525.9, 246.87], [0.0, 0.0, 1.0]], dtype=torch.float64)
    half = scale_intrinsics(K, 0.5, 0.5)
    assert half[0, 0].item() == pytest.approx(760.2) and half[1, 1].item() == pytest.approx(762.95)
    assert half[0, 2].item() == pytest.approx((302.32 + 0.5) / 2 - 0.5)
    torch.testing.assert_close(scale_intrinsics(half, 2.0, 2.0), K)
    assert scale_intrinsics(K[None], 0.5, 0.25).shape == (1, 3, 3)


def _write(path: Path, text: "str | bytes") -> Path:
    path.write_bytes(text) if isinstance(text, bytes) else path.write_text(text)
    return path


#: A valid camera line of a par file after its name: K, R = identity, t.
_CAMERA = "500 0 320 0 500 240 0 0 1 1 0 0 0 1 0 0 0 1 0.1 0 0"


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("2\na.png " + _CAMERA + "\nb.png 1 2 3\n", r"x_par\.txt, line 3: expected 22 fields"),
        ("1\na.png " + " ".join(["1"] * 20) + " oops\n", r"x_par\.txt, line 2: K, R and t must be numbers"),
        ("3\na.png " + _CAMERA + "\n", r"x_par\.txt, line 1: the file announces 3 images but lists 1"),
        ("two\n", r"x_par\.txt, line 1: the number of images must be an integer"),
        ("", r"x_par\.txt: empty file"),
        ("2\na.png " + _CAMERA + "\na.png " + _CAMERA + "\n", r"x_par\.txt, line 3: image 'a.png' appears twice"),
        # the cameras themselves: the checks kornia-fn match applies (kornia_fn.checks), here in the reader
        ("1\na.png " + _CAMERA.replace("500 0 320", "nan 0 320", 1) + "\n",
         r"x_par\.txt, line 2: K of a\.png contains 1 NaN"),
        ("1\na.png " + _CAMERA.replace("500 0 320", "-500 0 320", 1) + "\n",
         r"x_par\.txt, line 2: K of a\.png is singular or invalid: focal lengths"),
        ("1\na.png " + _CAMERA.replace("0 0 1 1 0 0", "0 0 5 1 0 0", 1) + "\n",
         r"x_par\.txt, line 2: K of a\.png must be pinhole intrinsics with last row \[0, 0, 1\]"),
        ("1\na.png " + _CAMERA.replace("1 0 0 0 1 0 0 0 1", "2 0 0 0 1 0 0 0 1", 1) + "\n",
         r"x_par\.txt, line 2: R of a\.png is not a rotation"),
        ("1\na.png " + _CAMERA.replace("0.1 0 0", "inf 0 0", 1) + "\n",
         r"x_par\.txt, line 2: t of a\.png = \[inf, 0\.0, 0\.0\] is not finite"),
        (b"\xff\xd8\xff\xe0 binary", r"x_par\.txt: not a text file \(byte 0 is not UTF-8\)"),
    ],
)
def test_middlebury_malformed_lines_name_file_and_line(tmp_path: Path, text: str, pattern: str) -> None:
    path = _write(tmp_path / "x_par.txt", text)
    with pytest.raises(CalibrationFormatError, match=pattern):
        read_middlebury_par(path)


def test_missing_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope_par.txt"):
        read_middlebury_par(tmp_path / "nope_par.txt")
    (tmp_path / "images.bin").write_bytes(b"")
    _write(tmp_path / "cameras.txt", "")
    # half a text model and half a binary one: neither is complete, and the message lists what it found
    with pytest.raises(FileNotFoundError, match=r"neither a text model .*found \['cameras.txt', 'images.bin'\]"):
        read_colmap_model(tmp_path)


CAMERAS = """# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
1 PINHOLE 640 480 500 510 320 240
2 SIMPLE_PINHOLE 800 600 700 400 300
3 SIMPLE_RADIAL 800 600 700 400 300 0.0
4 OPENCV 1024 768 900 910 512 384 0 0 0 0
"""

# 90 degrees about z: q = (cos 45, 0, 0, sin 45).
IMAGES = """# Image list with two lines of data per image:
#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME
#   POINTS2D[] as (X, Y, POINT3D_ID)
# Number of images: 3
1 1 0 0 0 0 0 0 1 a.jpg
10.0 20.0 1 30.0 40.0 2 50.0 60.0 -1
2 0.7071067811865476 0 0 0.7071067811865476 1 2 3 2 sub dir/b.jpg

3 1 0 0 0 0 0 1 4 c.jpg
1 1 2 5 5 3 7 7 -1
"""


def test_colmap_text_model(tmp_path: Path) -> None:
    _write(tmp_path / "cameras.txt", CAMERAS)
    _write(tmp_path / "images.txt", IMAGES)
    cams = read_colmap_cameras(tmp_path / "cameras.txt")
    assert sorted(cams) == [1, 2, 3, 4]
    assert cams[1].K.tolist() == [[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]]
    assert cams[2].K[1, 1].item() == 700.0 and (cams[2].width, cams[2].height) == (800, 600)
    assert cams[4].K[0].tolist() == [900.0, 0.0, 512.0] and cams[4].model == "OPENCV"
    images = read_colmap_images(tmp_path / "images.txt")
    assert list(images) == ["a.jpg", "sub dir/b.jpg", "c.jpg"]
    b = images["sub dir/b.jpg"]
    assert (b.image_id, b.camera_id) == (2, 2)
    torch.testing.assert_close(b.R, torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                                                 dtype=torch.float64), atol=1e-12, rtol=0)
    assert b.t.tolist() == [1.0, 2.0, 3.0] and b.point3d_ids == frozenset()
    assert images["a.jpg"].point3d_ids == {1, 2} and images["c.jpg"].point3d_ids == {2, 3}
    poses = read_colmap_model(tmp_path)
    assert poses["c.jpg"].K[0, 0].item() == 900.0 and poses["a.jpg"].K[1, 1].item() == 510.0
    assert poses["c.jpg"].t.tolist() == [0.0, 0.0, 1.0]


def test_colmap_distortion_warns(tmp_path: Path) -> None:
    path = _write(tmp_path / "cameras.txt", "7 RADIAL 640 480 500 320 240 0.1 -0.01\n")
    with pytest.warns(UserWarning, match=r"distortion of camera\(s\) \[7\] is ignored"):
        cams = read_colmap_cameras(path)
    assert cams[7].K[0, 0].item() == 500.0 and cams[7].params == (500.0, 320.0, 240.0, 0.1, -0.01)


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("1 PINHOLE 640 480 500 500 320\n", r"cameras\.txt, line 1: camera 1: model PINHOLE takes 4 parameters"),
        ("# c\n1 FISHEYE 640 480 500 320 240 0\n",
         r"cameras\.txt, line 2: camera 1: camera model 'FISHEYE' is not supported"),
        ("1 PINHOLE 640\n", r"cameras\.txt, line 1: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS\[\]'"),
        ("x PINHOLE 640 480 1 1 1 1\n", r"cameras\.txt, line 1: CAMERA_ID must be an integer"),
        ("1 PINHOLE 640 480 1 1 a 1\n", r"cameras\.txt, line 1: the camera parameters must be numbers"),
    ],
)
def test_colmap_cameras_malformed(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(CalibrationFormatError, match=pattern):
        read_colmap_cameras(_write(tmp_path / "cameras.txt", text))


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("# h\n1 1 0 0 0 0 0 0 1\n\n", r"images\.txt, line 2: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'"),
        ("1 1 0 0 zero 0 0 0 1 a.jpg\n\n", r"images\.txt, line 1: QW QX QY QZ TX TY TZ must be numbers"),
        ("1 0 0 0 0 0 0 0 1 a.jpg\n\n",
         r"images\.txt, line 1: image 'a\.jpg': the quaternion QW QX QY QZ = \[0\.0, 0\.0, 0\.0, 0\.0\] is zero"),
        ("1 1 0 0 0 0 0 0 1 a.jpg\n1 2 3 4\n", r"images\.txt, line 2: the points line of image 'a.jpg'"),
        ("1 1 0 0 0 0 0 0 1 a.jpg\n1 2 x\n", r"images\.txt, line 2: POINT3D_ID must be an integer"),
    ],
)
def test_colmap_images_malformed(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(CalibrationFormatError, match=pattern):
        read_colmap_images(_write(tmp_path / "images.txt", text))


def test_colmap_unknown_camera_id(tmp_path: Path) -> None:
    _write(tmp_path / "cameras.txt", "1 PINHOLE 640 480 500 500 320 240\n")
    _write(tmp_path / "images.txt", "1 1 0 0 0 0 0 0 9 a.jpg\n\n")
    with pytest.raises(CalibrationFormatError, match=re.escape("uses camera 9")):
        read_colmap_model(tmp_path)


def test_colmap_model_of_the_temple_matches_the_par_file(tmp_path: Path) -> None:
    """The same cameras written as a COLMAP model read back to the same K, R, t."""
    cams = read_middlebury_par(PAR)
    names = list(cams)[:4]
    camera_lines, image_lines = [], []
    for i, name in enumerate(names, 1):
        K, R, t = cams[name]
        camera_lines.append(f"{i} PINHOLE 640 480 {K[0, 0]:.10f} {K[1, 1]:.10f} {K[0, 2]:.10f} {K[1, 2]:.10f}")
        q = rotation_matrix_to_quaternion(R).tolist()
        image_lines += [f"{i} {' '.join(f'{v:.17g}' for v in q + t.tolist())} {i} {name}", ""]
    _write(tmp_path / "cameras.txt", "\n".join(camera_lines) + "\n")
    _write(tmp_path / "images.txt", "\n".join(image_lines) + "\n")
    poses = read_colmap_model(tmp_path)
    assert list(poses) == names
    for name in names:
        for got, want in zip(poses[name], cams[name]):
            torch.testing.assert_close(got, want, atol=1e-9, rtol=0)


ESCAPING_NAMES = ["../a.png", "/tmp/a.png", "sub/../../a.png", "..\\a.png", "C:\\images\\a.png", "\\\\server\\a.png"]


@pytest.mark.parametrize("name", ESCAPING_NAMES)
def test_image_names_that_leave_the_folder_are_refused(tmp_path: Path, name: str) -> None:
    par = _write(tmp_path / "x_par.txt", "2\nok.png " + _CAMERA + f"\n{name} " + _CAMERA + "\n")
    with pytest.raises(CalibrationFormatError, match=re.escape(f"x_par.txt, line 3: image name {name!r} leaves the "
                                                               "image folder")):
        read_middlebury_par(par)
    images = _write(tmp_path / "images.txt", f"1 1 0 0 0 0 0 0 1 ok.png\n\n2 1 0 0 0 0 0 0 1 {name}\n\n")
    with pytest.raises(CalibrationFormatError, match=re.escape(f"images.txt, line 3: image name {name!r} leaves")):
        read_colmap_images(images)
    with pytest.raises(CalibrationFormatError, match=re.escape(f"the pairs: image name {name!r} leaves")):
        image_file(tmp_path, name, "the pairs")


@pytest.mark.parametrize("name", ["a.png", "sub/b.png", "seq/01/c..d.png", "..hidden.png"])
def test_image_names_inside_the_folder_are_kept(tmp_path: Path, name: str) -> None:
    par = _write(tmp_path / "x_par.txt", f"1\n{name} " + _CAMERA + "\n")
    assert list(read_middlebury_par(par)) == [name]
    assert image_file(tmp_path, name, "the pairs") == tmp_path / name
    assert issubclass(CalibrationFormatError, InputError)


def test_read_image_keeps_opencv_for_the_reasons_it_gives(tmp_path: Path) -> None:
    """read_image stays on OpenCV (the comment in kornia_fn/io.py): kornia.io.load_image reads the same colours of a
    JPEG, but no BMP, and its grayscale is not OpenCV's, the one OpenCV SIFT and OANet's dumps see."""
    import cv2
    import kornia as K
    import numpy as np

    jpeg = TEMPLE / temple_image(1)
    colour, _, _ = read_image(jpeg, color=True)
    rgb = K.io.load_image(jpeg, K.io.ImageLoadType.RGB8).permute(1, 2, 0).numpy()
    assert np.abs(colour[..., ::-1].astype(int) - rgb).mean() < 0.5  # the same decode
    gray, _, _ = read_image(jpeg)
    kornia_gray = K.io.load_image(jpeg, K.io.ImageLoadType.GRAY8)[0].numpy()
    difference = np.abs(gray.astype(int) - kornia_gray)
    assert gray.shape == kornia_gray.shape and 0 < difference.max() <= 8  # another grayscale conversion
    bmp = tmp_path / "view.bmp"
    assert cv2.imwrite(str(bmp), colour)
    assert read_image(bmp)[0].shape == gray.shape
    with pytest.raises(ValueError, match="Unsupported file format"):
        K.io.load_image(bmp, K.io.ImageLoadType.GRAY8)


def test_a_truncated_jpeg_is_refused_and_a_whole_one_read(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    picture = (np.random.default_rng(0).random((120, 160)) * 255).astype(np.uint8)
    for name, flags in (("plain.jpg", []), ("progressive.jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])):
        assert cv2.imwrite(str(tmp_path / name), picture, flags)
        data = (tmp_path / name).read_bytes()
        (tmp_path / f"tail_{name}").write_bytes(data + b"\0extra")  # data after the end marker is allowed
        for kept in (name, f"tail_{name}"):
            assert read_image(tmp_path / kept)[0].shape == (120, 160)
        (tmp_path / f"cut_{name}").write_bytes(data[: len(data) * 2 // 3])
        assert cv2.imread(str(tmp_path / f"cut_{name}"), cv2.IMREAD_GRAYSCALE) is not None  # OpenCV decodes part
        with pytest.raises(FileNotFoundError, match=rf"cut_{name}: the JPEG is truncated"):
            read_image(tmp_path / f"cut_{name}")
