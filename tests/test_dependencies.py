"""What pyproject.toml declares: every module the core CLI imports, ranges (not pins) in the extras."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

PROJECT = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]


def _names(requirements: list[str]) -> set[str]:
    return {re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower() for requirement in requirements}


def test_core_dependencies_cover_what_the_cli_imports() -> None:
    # Pillow: EXIF focal lengths of `kornia-fn match`; tqdm: the tools' progress bars
    assert {"torch", "kornia", "numpy", "h5py", "opencv-python-headless", "pillow", "tqdm"} <= _names(
        PROJECT["dependencies"])


def test_extras_use_ranges_not_exact_pins() -> None:
    extras = PROJECT["optional-dependencies"]
    for name, requirements in extras.items():
        for requirement in requirements:
            assert "==" not in requirement, f"{name}: {requirement} pins an exact version"
    pinned = {"poselib", "onnx", "onnxscript", "onnxruntime", "hypothesis", "build"}
    for requirement in extras["dev"]:
        if _names([requirement]) & pinned:
            assert ">=" in requirement and "<" in requirement, requirement  # tested lower bound, next major above
