"""kornia_fn.tools.early_features: a fresh reconstruct run's OpenCV SIFT begun before torch's import."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import pytest
import torch

from conftest import PAR, temple_folder, temple_image
from kornia_fn.tools import early_features
from kornia_fn.tools.features import image_features
from kornia_fn.tools.match_collection import image_loader
from kornia_fn.tools.reconstruct_folder import FEATURES_FILE

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def three_views(tmp_path: Path) -> Path:
    return temple_folder(tmp_path / "images", [temple_image(index) for index in (3, 4, 5)], copy=True)


def _argv(images: Path, out: Path, *extra: str) -> list[str]:
    return ["--images", str(images), "--exhaustive", "--calib", str(PAR), "--out", str(out), *extra]


def _no_early_thread() -> bool:
    return not any(thread.name.startswith("kornia-fn-early-sift") for thread in threading.enumerate())


def test_the_early_features_are_the_runs_own(three_views: Path, tmp_path: Path) -> None:
    """Each image taken is what the run computes itself: the same gray image, scale, keypoints and descriptors;
    once closed no thread is left (the pair stage forks) and OpenCV has its threads back."""
    threads = cv2.getNumThreads()
    names = sorted(os.listdir(three_views))
    with early_features.start(_argv(three_views, tmp_path / "out", "--max-size", "500")) as early:
        assert early.settings.max_size == 500 and early.settings.num_features == 2000
        for name in names:
            early._futures[name].result()  # a take cancels the images not begun (the run computes them)
        taken = {name: early.take(three_views, name, 500, 2000) for name in names}
    assert _no_early_thread() and cv2.getNumThreads() == threads
    load = image_loader(three_views, 500)
    for name, done in taken.items():
        gray, scale, _ = load(name)
        keypoints, descriptors = image_features(gray, "opencv-sift", 2000)
        assert done is not None and done.size == gray.shape and done.scale == scale
        assert torch.equal(torch.from_numpy(done.keypoints), keypoints)
        assert torch.equal(torch.from_numpy(done.descriptors), descriptors)


def test_an_image_of_other_settings_or_changed_since_is_not_taken(three_views: Path, tmp_path: Path) -> None:
    names = sorted(os.listdir(three_views))
    early = early_features.start(_argv(three_views, tmp_path / "out"))
    try:
        for name in names:
            early._futures[name].result()  # read and described (a take cancels the images not begun)
        path = three_views / names[0]
        os.utime(path, ns=(os.stat(path).st_atime_ns, os.stat(path).st_mtime_ns + 10**9))  # rewritten since
        assert early.take(three_views, names[0], 1600, 2000) is None
        assert early.take(three_views, names[1], 1000, 2000) is None  # another --max-size than the hint's
        assert early.take(three_views, names[1], 1600, 2000) is None  # asked for once: gone
        assert early.take(tmp_path, names[2], 1600, 2000) is None  # another folder
    finally:
        early.close()
    assert _no_early_thread()


def test_an_unreadable_image_is_left_for_the_run_to_report(three_views: Path, tmp_path: Path) -> None:
    bad = three_views / "broken.png"
    bad.write_bytes(b"not a png")
    with early_features.start(_argv(three_views, tmp_path / "out")) as early:
        for future in early._futures.values():
            future.exception()
        assert early.take(three_views, "broken.png", 1600, 2000) is None
        assert early.take(three_views, temple_image(3), 1600, 2000) is not None


def test_nothing_is_begun_that_the_run_may_not_compute(three_views: Path, tmp_path: Path) -> None:
    """--pairs, other features, a resumed OUT (features.pt there, no --overwrite), a line it cannot read, --help:
    no early work; --overwrite of such an OUT: the run computes every image again, so it begins."""
    out = tmp_path / "out"
    out.mkdir()
    (out / FEATURES_FILE).write_bytes(b"")
    pairs = ["--images", str(three_views), "--pairs", str(tmp_path / "p.txt"), "--out", str(tmp_path / "o")]
    refused = [pairs, _argv(three_views, tmp_path / "o", "--features", "kornia-sift"), _argv(three_views, out),
               _argv(three_views, tmp_path / "o", "--num-features", "many"),
               _argv(three_views, tmp_path / "o", "--help"), _argv(tmp_path / "missing", tmp_path / "o"),
               ["--exhaustive", "--out", str(tmp_path / "o")]]
    for argv in refused:
        assert early_features.start(argv) is None, argv
    with early_features.start(_argv(three_views, out, "--overwrite")) as early:
        assert early is not None
    assert _no_early_thread()


def test_reading_and_describing_the_images_imports_no_torch(three_views: Path, tmp_path: Path) -> None:
    """The command's module, the image reader and OpenCV's SIFT load without torch, so the early work runs while
    torch is imported; kornia_fn.io's names still resolve on first use."""
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "import kornia_fn.tools.reconstruct\n"
        "from kornia_fn.tools import early_features\n"
        f"early = early_features.start({_argv(three_views, tmp_path / 'out')!r})\n"
        f"done = early.take(Path({str(three_views)!r}), {temple_image(3)!r}, 1600, 2000)\n"
        "early.close()\n"
        "assert done is not None and done.keypoints.shape[0] > 100, done\n"
        "assert 'torch' not in sys.modules, 'torch loaded'\n"
        "from kornia_fn.io import read_middlebury_par, colmap\n"
        "assert callable(read_middlebury_par) and callable(colmap.read_colmap_model)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode == 0, done.stderr


def test_reconstruct_takes_the_early_features_and_a_rerun_begins_none(three_views: Path, tmp_path: Path, monkeypatch,
                                                                       one_torch_thread) -> None:
    """``kornia-fn reconstruct``'s own path: the images described early reach OUT/features.pt as the run would
    compute them; a rerun on the same OUT (its features stored) begins no early work; no thread is left behind."""
    from kornia_fn.tools import reconstruct

    pytest.importorskip("pycolmap")
    taken, started, take, start = [], [], early_features.EarlyFeatures.take, early_features.start

    def recorded_take(self, folder, name, max_size, num_features):
        done = take(self, folder, name, max_size, num_features)
        taken.append(name if done is not None else None)
        return done

    def recorded_start(argv):
        started.append(start(argv))
        return started[-1]

    monkeypatch.setattr(early_features.EarlyFeatures, "take", recorded_take)
    monkeypatch.setattr(early_features, "start", recorded_start)
    out = tmp_path / "out"
    argv = _argv(three_views, out, "--no-progress", "--num-features", "300", "--max-size", "320", "--num-threads", "1")
    reconstruct.main(argv)
    assert started[0] is not None and len(taken) == 3 and any(taken)
    assert _no_early_thread()
    stored = torch.load(out / FEATURES_FILE, weights_only=True)
    load = image_loader(three_views, 320)
    for name in filter(None, taken):
        keypoints, descriptors = image_features(load(name)[0], "opencv-sift", 300)
        assert torch.equal(stored[name]["keypoints"], keypoints)
        assert torch.equal(stored[name]["descriptors"], descriptors)
    reconstruct.main(argv)
    assert started[1] is None and len(taken) == 3
