"""One set of rules for COLMAP records, text or binary: each bad record is refused by both readers with the same
words, naming the file and the line (text) or the byte offset (binary) of the record."""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path

import pytest

from kornia_fn.io import (
    COLMAP_MODEL_IDS,
    CalibrationFormatError,
    read_colmap_cameras,
    read_colmap_cameras_binary,
    read_colmap_images,
    read_colmap_images_binary,
    read_colmap_model,
)

MODEL_IDS = {name: model_id for model_id, (name, _) in COLMAP_MODEL_IDS.items()}
NAN, INF = math.nan, math.inf
PINHOLE = (1, "PINHOLE", 640, 480, (500.0, 510.0, 320.0, 240.0))
IDENTITY = (1, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, "a.jpg")


def write_cameras(folder: Path, binary: bool, cameras: list) -> tuple[Path, list[str]]:
    """``cameras.txt`` or ``cameras.bin`` with ``cameras``, and where each record stands ("line 1", "byte 8")."""
    if not binary:
        path = folder / "cameras.txt"
        path.write_text("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n" + "".join(
            f"{cid} {model} {w} {h} {' '.join(map(repr, params))}\n" for cid, model, w, h, params in cameras))
        return path, [f"line {i}" for i in range(2, 2 + len(cameras))]
    data, places = struct.pack("<Q", len(cameras)), []
    for cid, model, w, h, params in cameras:
        places.append(f"byte {len(data)}")
        data += struct.pack(f"<iiQQ{len(params)}d", cid, MODEL_IDS[model], w, h, *params)
    path = folder / "cameras.bin"
    path.write_bytes(data)
    return path, places


def write_images(folder: Path, binary: bool, images: list) -> tuple[Path, list[str]]:
    """``images.txt`` or ``images.bin`` with ``images`` (no 2D points), and where each record stands."""
    if not binary:
        path = folder / "images.txt"
        path.write_text("".join(f"{iid} {' '.join(map(repr, (*q, *t)))} {cid} {name}\n\n"
                                for iid, q, t, cid, name in images))
        return path, [f"line {1 + 2 * i}" for i in range(len(images))]
    data, places = struct.pack("<Q", len(images)), []
    for iid, q, t, cid, name in images:
        places.append(f"byte {len(data)}")
        data += struct.pack("<i4d3di", iid, *q, *t, cid) + name.encode() + b"\x00" + struct.pack("<Q", 0)
    path = folder / "images.bin"
    path.write_bytes(data)
    return path, places


def _refusal(read, path: Path) -> tuple[str, str]:
    """The place (``line N`` / ``byte N``) and the words of the error ``read(path)`` raises."""
    with pytest.raises(CalibrationFormatError) as error:
        read(path)
    found = re.fullmatch(rf"{re.escape(str(path))}, ((?:line|byte) \d+): (.*)", str(error.value))
    assert found, str(error.value)
    return found[1], found[2]


def _both(tmp_path: Path, write, readers, records: list) -> list[tuple[list[str], str, str]]:
    """Each format's record places, and the place and words of its refusal."""
    out = []
    for binary, read in zip((False, True), readers):
        folder = tmp_path / ("bin" if binary else "txt")
        folder.mkdir(exist_ok=True)
        path, places = write(folder, binary, records)
        out.append((places, *_refusal(read, path)))
    return out


CAMERA_RULES = [
    ([(1, "FULL_OPENCV", 640, 480, (500.0, 500.0, 320.0, 240.0) + (0.0,) * 8)],
     "camera 1: camera model 'FULL_OPENCV' is not supported; use one of"),
    ([(3, "PINHOLE", 0, 480, (500.0, 510.0, 320.0, 240.0))], "camera 3: the image size 0 x 480 must be positive"),
    ([(1, "PINHOLE", 640, 480, (500.0, NAN, 320.0, 240.0))],
     "camera 1: the parameters [500.0, nan, 320.0, 240.0] must be finite"),
    ([(1, "SIMPLE_RADIAL", 640, 480, (500.0, INF, 240.0, 0.0))],
     "camera 1: the parameters [500.0, inf, 240.0, 0.0] must be finite"),
    ([(1, "PINHOLE", 640, 480, (500.0, 0.0, 320.0, 240.0))],
     "camera 1: the focal length must be positive, got fx = 500.0, fy = 0.0"),
    ([(1, "SIMPLE_PINHOLE", 640, 480, (-500.0, 320.0, 240.0))],
     "camera 1: the focal length must be positive, got f = -500.0"),
    ([PINHOLE, (2, "SIMPLE_PINHOLE", 800, 600, (700.0, 400.0, 300.0)), PINHOLE],
     "camera id 1 appears twice (first at {0})"),
]


@pytest.mark.parametrize("cameras, words", CAMERA_RULES)
def test_both_camera_readers_refuse_with_the_same_words(tmp_path: Path, cameras: list, words: str) -> None:
    refusals = _both(tmp_path, write_cameras, (read_colmap_cameras, read_colmap_cameras_binary), cameras)
    for places, place, message in refusals:
        assert place == places[-1]  # the bad record (the last one written)
        assert message.startswith(words.format(*places)), message
    (_, _, text), (_, _, binary) = refusals
    assert re.sub(r"(line|byte) \d+", "HERE", text) == re.sub(r"(line|byte) \d+", "HERE", binary)


def test_the_binary_layout_fixes_the_parameter_count_the_text_one_is_checked(tmp_path: Path) -> None:
    path, _ = write_cameras(tmp_path, False, [(5, "PINHOLE", 640, 480, (500.0, 510.0, 320.0))])
    assert _refusal(read_colmap_cameras, path) == (
        "line 2", "camera 5: model PINHOLE takes 4 parameters ('fx', 'fy', 'cx', 'cy'), got 3")


IMAGE_RULES = [
    ([(1, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, "../x.jpg")],
     "image name '../x.jpg' leaves the image folder"),
    ([(1, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, "a.jpg")],
     "image 'a.jpg': the quaternion QW QX QY QZ = [0.0, 0.0, 0.0, 0.0] is zero or not finite"),
    ([(1, (1.0, NAN, 0.0, 0.0), (0.0, 0.0, 0.0), 1, "a.jpg")],
     "image 'a.jpg': the quaternion QW QX QY QZ = [1.0, nan, 0.0, 0.0] is zero or not finite"),
    ([(1, (1.0, 0.0, 0.0, 0.0), (0.0, -INF, 0.0), 1, "a.jpg")],
     "image 'a.jpg': the translation TX TY TZ = [0.0, -inf, 0.0] is not finite"),
    ([IDENTITY, (1, (1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1, "b.jpg")],
     "image id 1 appears twice (first at {0}, image 'a.jpg')"),
    ([IDENTITY, (2, (1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1, "a.jpg")],
     "image 'a.jpg' appears twice (first at {0})"),
]


@pytest.mark.parametrize("images, words", IMAGE_RULES)
def test_both_image_readers_refuse_with_the_same_words(tmp_path: Path, images: list, words: str) -> None:
    refusals = _both(tmp_path, write_images, (read_colmap_images, read_colmap_images_binary), images)
    for places, place, message in refusals:
        assert place == places[-1]
        assert message.startswith(words.format(*places)), message
    (_, _, text), (_, _, binary) = refusals
    assert re.sub(r"(line|byte) \d+", "HERE", text) == re.sub(r"(line|byte) \d+", "HERE", binary)


@pytest.mark.parametrize("binary", [False, True])
def test_a_model_folder_surfaces_the_rules(tmp_path: Path, binary: bool) -> None:
    """read_colmap_model (what the tools read) refuses a duplicate camera id of either format; a good model reads."""
    write_images(tmp_path, binary, [IDENTITY])
    write_cameras(tmp_path, binary, [PINHOLE])
    assert read_colmap_model(tmp_path)["a.jpg"].K[1, 1].item() == 510.0
    write_cameras(tmp_path, binary, [PINHOLE, PINHOLE])
    suffix = "bin" if binary else "txt"
    with pytest.raises(CalibrationFormatError,
                       match=rf"cameras\.{suffix}, (line 3|byte 64): camera id 1 appears twice \(first at"):
        read_colmap_model(tmp_path)
