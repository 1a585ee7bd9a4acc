"""Shared fixtures: exact two-view geometry made on the fly, tiny networks, OANet files written by hand, the temple
images."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from kornia_fn.data.synthetic import make_two_view

TINY = dict(channels=16, clusters=4, depth=2, level2_blocks=1)


@pytest.fixture
def two_view():
    return make_two_view


@pytest.fixture(scope="session")
def tiny_checkpoints(tmp_path_factory):
    """``make(side_info=())``: the path of a saved tiny FN-Net (``TINY``, seed 0) with those side inputs, made once
    per side inputs and session."""
    from kornia_fn import FNNet
    from kornia_fn.pretrained import save_checkpoint

    made: dict[tuple[str, ...], Path] = {}

    def make(side_info: tuple[str, ...] = ()) -> Path:
        side_info = tuple(side_info)
        if side_info not in made:
            path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
            torch.manual_seed(0)
            save_checkpoint(path, FNNet(side_channels=len(side_info), **TINY), side_info=side_info)
            made[side_info] = path
        return made[side_info]

    return make


#: Correspondences per pair of :func:`known_pairs`.
SIZES = (5, 7, 3)


def known_pairs(sizes=SIZES) -> list[dict[str, np.ndarray]]:
    """Pairs of known values in OANet's shapes; ``ys`` straddles the 1e-4 label threshold."""
    rng = np.random.default_rng(123)
    pairs = []
    for i, n in enumerate(sizes):
        ys = np.resize(np.array([0.0, 0.5e-4, 0.99e-4, 1.01e-4, 3e-3], np.float32), n)
        pairs.append({
            "xs": rng.normal(size=(1, n, 4)).astype(np.float32),
            "ys": ys.reshape(n, 1),
            "Rs": np.linalg.qr(rng.normal(size=(3, 3)))[0].astype(np.float32),
            "ts": rng.normal(size=(3, 1)).astype(np.float32),
            "ratios": rng.uniform(0.3, 1.0, size=n).astype(np.float32),
            "mutuals": (rng.random(n) < 0.5).astype(np.float32),
            "cx1s": np.array([300.0 + i], np.float32),
            "cy1s": np.array([200.0 + i], np.float32),
            "cx2s": np.array([310.0 + i], np.float32),
            "cy2s": np.array([210.0 + i], np.float32),
            "f1s": np.array([[1000.0 + i, 1001.0 + i]], np.float32),
            "f2s": np.array([[900.0 + i, 902.0 + i]], np.float32),
        })
    return pairs


def write_raw(path: Path, pairs: list[dict[str, np.ndarray]], skip_keys=()) -> Path:
    """OANet's layout written by hand: one group per key, one dataset per pair named "0", "1", ..."""
    with h5py.File(path, "w") as file:
        for key in pairs[0]:
            if key in skip_keys:
                continue
            group = file.create_group(key)
            for i, pair in enumerate(pairs):
                group.create_dataset(str(i), data=pair[key])
    return path


#: The Middlebury temple sparse ring (Seitz, Curless, Diebel, Scharstein, Szeliski, CVPR 2006): a small copy in the
#: repository, see tests/data/temple/README.md.
TEMPLE = Path(__file__).resolve().parent / "data" / "temple"
PAR = TEMPLE / "templeSR_par.txt"

#: ALIKED's published weights (BSD 3-Clause) beside the worktree: ``../shared/weights``.
ALIKED_WEIGHTS = Path(__file__).resolve().parents[1].parent / "shared" / "weights"


@pytest.fixture
def empty_hub(tmp_path, monkeypatch) -> Path:
    """A torch hub cache without ALIKED's weights."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    return tmp_path / "torch" / "hub" / "checkpoints"


@pytest.fixture
def aliked_hub(empty_hub) -> Path:
    """A torch hub cache holding ALIKED's weights (links to ../shared/weights): nothing is downloaded."""
    if not (ALIKED_WEIGHTS / "aliked-t16.pth").is_file():
        pytest.skip(f"ALIKED's weights are not in {ALIKED_WEIGHTS} (../shared/weights of the worktree)")
    empty_hub.mkdir(parents=True)
    for name in ("aliked-n16.pth", "aliked-t16.pth"):
        (empty_hub / name).symlink_to(ALIKED_WEIGHTS / name)
    return empty_hub


def temple_image(index: int) -> str:
    """The file name of view ``index`` (1 to 16) of the temple ring."""
    return f"templeSR{index:04d}.jpg"


def temple_folder(folder: Path, names, copy: bool = False) -> Path:
    """``folder`` made and holding the temple views ``names`` (file names), as links to the fixture or copies."""
    folder.mkdir()
    for name in names:
        if copy:
            shutil.copy(TEMPLE / name, folder / name)
        else:
            (folder / name).symlink_to(TEMPLE / name)
    return folder


def temple_entries(names, num_features: int = 1000) -> dict:
    """OpenCV SIFT of the temple views ``names`` with their true intrinsics: ``filter_pairs``' images."""
    from kornia_fn.io import read_image, read_middlebury_par
    from kornia_fn.matching import opencv_sift_features
    from kornia_fn.sfm.pairs import ImageEntry

    cameras = read_middlebury_par(PAR)
    entries = {}
    for name in names:
        keypoints, descriptors = opencv_sift_features(read_image(TEMPLE / name)[0], num_features)
        entries[name] = ImageEntry(keypoints, descriptors, cameras[name].K, (480, 640))
    return entries


def temple_model(folder: Path, names: list[str]) -> Path:
    """The temple's true cameras of ``names`` as a COLMAP text model in ``folder``; made-up 3D points: the i-th
    image of ``names`` sees points 100 i to 100 i + 299, so neighbours in the list share 200, the next but one 100."""
    from kornia.geometry.conversions import rotation_matrix_to_quaternion

    from kornia_fn.io import read_middlebury_par

    cams = read_middlebury_par(PAR)
    folder.mkdir(parents=True)
    cameras, images = [], []
    for i, name in enumerate(names, 1):
        K, R, t = cams[name]
        cameras.append(f"{i} PINHOLE 640 480 {K[0, 0]:.6f} {K[1, 1]:.6f} {K[0, 2]:.6f} {K[1, 2]:.6f}")
        q = rotation_matrix_to_quaternion(R).tolist()
        images.append(f"{i} {' '.join(f'{v:.17g}' for v in q + t.tolist())} {i} {name}")
        images.append(" ".join(f"1.0 2.0 {p}" for p in range(100 * i, 100 * i + 300)))
    (folder / "cameras.txt").write_text("\n".join(cameras) + "\n")
    (folder / "images.txt").write_text("\n".join(images) + "\n")
    return folder


@pytest.fixture
def one_torch_thread():
    """Kornia's SIFT slows down tens of times when its threads compete with other processes on a small machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def screen_settings(monkeypatch) -> list[tuple[int, float]]:
    """The screening iterations and acceptance of every FNFilter call in this process, in order."""
    from kornia_fn import FNFilter

    seen, forward = [], FNFilter.forward

    def recording(self, data):
        seen.append((self.robust.poselib_screen_iterations, self.robust.poselib_screen_accept))
        return forward(self, data)

    monkeypatch.setattr(FNFilter, "forward", recording)
    return seen


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: minutes on the 2-core machine; `make test` deselects them "
                                       "(-m 'not slow'), `make test-slow` runs them alone, `make test-all` and CI both")
