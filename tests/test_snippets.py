"""Every Python snippet of README.md and docs/*.md runs as written, from the repository root.

The ```python blocks of one page run in order in one namespace, as a reader pasting them into one session would.
Offline, the only change: Kornia's pretrained downloads (``pretrained="outdoor"`` / ``"indoor"``) become randomly
initialized models (``pretrained=None``), which exercises the same code path without a network connection.
"""

import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
OFFLINE = [(re.compile(r'pretrained="(outdoor|indoor|indoor_new)"'), "pretrained=None")]


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)


def offline(code: str) -> str:
    for pattern, replacement in OFFLINE:
        code = pattern.sub(replacement, code)
    return code


def test_the_pages_have_snippets() -> None:
    assert python_blocks(ROOT / "README.md"), "README.md lost its quick start"
    assert python_blocks(ROOT / "docs" / "tutorial.md")


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p)], ids=lambda p: p.name)
def test_snippets_run(page: Path, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("KORNIA_FN_CACHE", str(tmp_path / "cache"))
    torch.manual_seed(0)
    namespace: dict = {"__name__": "__snippet__"}
    for number, block in enumerate(python_blocks(page), 1):
        try:
            exec(compile(offline(block), f"{page.name}, python block {number}", "exec"), namespace)
        except Exception as error:  # name the block, keep the traceback
            raise AssertionError(f"{page.name}: python block {number} fails: {type(error).__name__}: {error}") from error
