"""The distributions `python -m build` makes: what the wheel and the sdist hold (configs, shipped weights, no
top-level `training`), one version. The full install-and-run check in a fresh venv is .ci/check_dist.sh."""

from __future__ import annotations

import importlib.metadata
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

import kornia_fn

REPO = Path(__file__).resolve().parents[1]


def _setuptools_ok() -> bool:
    """Whether this interpreter has the setuptools pyproject.toml asks for, so the build needs no download."""
    try:
        major = int(importlib.metadata.version("setuptools").split(".")[0])
    except importlib.metadata.PackageNotFoundError:
        return False
    return major >= 77


@pytest.fixture(scope="module")
def dists(tmp_path_factory) -> dict[str, Path]:
    pytest.importorskip("build", reason="python -m build: pip install -e '.[dev]'")
    source = tmp_path_factory.mktemp("source")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for folder in ("kornia_fn", "training"):
        shutil.copytree(REPO / folder, source / folder, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    out = tmp_path_factory.mktemp("dist")
    isolation = ["--no-isolation"] if _setuptools_ok() else []
    done = subprocess.run([sys.executable, "-m", "build", *isolation, "--outdir", str(out), str(source)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "absent from the `packages` configuration" not in done.stdout + done.stderr  # a data folder unlisted
    version = kornia_fn.__version__
    return {"wheel": out / f"kornia_fn-{version}-py3-none-any.whl", "sdist": out / f"kornia_fn-{version}.tar.gz"}


def _shipped() -> list[str]:
    weights = sorted(p.name for p in (REPO / "kornia_fn" / "pretrained").iterdir() if p.suffix in (".pt", ".md"))
    configs = sorted(p.name for p in (REPO / "training" / "configs").glob("*.yaml"))
    assert {"fn_net_any.pt", "fn_net_sift.pt"} <= set(weights) and "synthetic.yaml" in configs
    return [f"kornia_fn/pretrained/{w}" for w in weights] + [f"kornia_fn_training/configs/{c}" for c in configs]


def test_wheel_holds_configs_weights_and_no_top_level_training(dists) -> None:
    with zipfile.ZipFile(dists["wheel"]) as wheel:
        names = set(wheel.namelist())
        info = f"kornia_fn-{kornia_fn.__version__}.dist-info"
        top_level = wheel.read(f"{info}/top_level.txt").decode().split()
        metadata = wheel.read(f"{info}/METADATA").decode()
        entry_points = wheel.read(f"{info}/entry_points.txt").decode()
        sizes = {entry.filename: entry.file_size for entry in wheel.infolist()}
    assert set(_shipped()) <= names
    for name in _shipped():
        source = REPO / name.replace("kornia_fn_training/", "training/")
        assert sizes[name] == source.stat().st_size, name  # the real file, not a Git LFS pointer or a stub
    assert {"kornia_fn/viz.py", "kornia_fn_training/cli.py", "kornia_fn/tools/cli.py", "kornia_fn/io/colmap.py"} <= names
    assert sorted(top_level) == ["kornia_fn", "kornia_fn_training"]
    assert not any(name.startswith(("training/", "tests/", "benchmarks/")) for name in names)
    assert f"\nVersion: {kornia_fn.__version__}\n" in metadata  # from kornia_fn.__version__, the one place
    for requirement in ("torch", "kornia", "h5py", "opencv-python-headless"):
        assert f"\nRequires-Dist: {requirement}" in metadata
    assert "\nRequires-Dist: poselib<3,>=2.0.5\n" in metadata  # core, not only an extra: FNFilter's CPU robust step
    assert "kornia-fn = kornia_fn.tools.cli:main" in entry_points


def test_sdist_holds_the_same_files_under_their_source_paths(dists) -> None:
    root = f"kornia_fn-{kornia_fn.__version__}"
    with tarfile.open(dists["sdist"]) as sdist:
        names = set(sdist.getnames())
    expected = {f"{root}/{name.replace('kornia_fn_training/', 'training/')}" for name in _shipped()}
    assert expected <= names and {f"{root}/pyproject.toml", f"{root}/README.md"} <= names


def test_pyproject_takes_the_version_from_the_package() -> None:
    text = (REPO / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in text and 'version = { attr = "kornia_fn.__version__" }' in text
    assert "\nversion =" not in text.split("[tool.setuptools.dynamic]")[0]  # no second, static version
    assert importlib.metadata.version("kornia-fn") == kornia_fn.__version__


def test_the_namespace_loads_torch_only_when_a_name_needs_it() -> None:
    """``import kornia_fn`` and the command's dispatcher leave torch unloaded (``kornia-fn --help`` in a blink);
    every name of ``__all__`` and every submodule still resolves, and a wrong name is an AttributeError."""
    code = (
        "import sys, kornia_fn, kornia_fn.errors, kornia_fn.tools.cli\n"
        "assert 'torch' not in sys.modules, 'torch loaded by the namespace'\n"
        "assert {'FNFilter', 'guided_ransac'} <= set(dir(kornia_fn))\n"
        "from kornia_fn import *\n"
        "assert all(name in globals() for name in kornia_fn.__all__)\n"
        "from kornia_fn.filter import FNFilter as direct\n"
        "assert kornia_fn.FNFilter is direct and kornia_fn.geometry.normalize_keypoints is normalize_keypoints\n"
        "try:\n    kornia_fn.no_such_name\nexcept AttributeError as error:\n    print(error)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "module 'kornia_fn' has no attribute 'no_such_name'"
