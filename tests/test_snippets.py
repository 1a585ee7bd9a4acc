"""Every Python snippet of README.md and docs/*.md runs as written, from the repository root.

The ```python blocks of one page run in order in one namespace, as a reader pasting them into one session would.
Two changes, both of what only costs time or a network: Kornia's pretrained downloads (``pretrained="outdoor"`` /
``"indoor"``) become randomly initialized models (``pretrained=None``), the same code path offline, and
``torch.compile(x)`` becomes ``torch.compile(x, backend="eager")``: the same Dynamo capture of the graphs without
Inductor's C++ code generation, about 12 minutes on a 2-core CPU for the whole filter (issue #32), which
``tests/test_compile.py``'s slow test runs.
"""

import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
OFFLINE = [(re.compile(r'pretrained="(outdoor|indoor|indoor_new)"'), "pretrained=None"),
           (re.compile(r"torch\.compile\(((?:[^()\n]|\([^()\n]*\))+)\)"), r'torch.compile(\1, backend="eager")')]


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)


def offline(code: str) -> str:
    for pattern, replacement in OFFLINE:
        code = pattern.sub(replacement, code)
    return code


def test_offline_keeps_the_code_but_the_download_and_the_codegen() -> None:
    assert offline('fn = torch.compile(FNFilter(pretrained="any"))    # all\nnet = LightGlue(pretrained="outdoor")') == \
        'fn = torch.compile(FNFilter(pretrained="any"), backend="eager")    # all\nnet = LightGlue(pretrained=None)'


def test_the_pages_have_snippets() -> None:
    assert python_blocks(ROOT / "README.md"), "README.md lost its quick start"
    assert python_blocks(ROOT / "docs" / "tutorial.md")


def test_printed_outputs_name_no_folder_of_the_machine_they_ran_on() -> None:
    """The untagged blocks (what a command printed) hold no absolute path of one machine (issue #32: a model path in
    /tmp of the run that printed it); commands may name such folders, a reader's output would not."""
    machine = re.compile(r"(?<![\w.])/(tmp|home|root|work)/")
    found = []
    for page in PAGES:
        language = None  # None: outside a block; "": in an untagged one
        for line in page.read_text().splitlines():
            if line.startswith("```"):
                language = line[3:].strip() if language is None else None
            elif language == "" and machine.search(line):
                found.append((page.name, line))
    assert not found, found


#: Pages whose snippets take minutes (deployment.md: TorchScript, ONNX and torch.compile of the whole filter): run by
#: ``make test-slow`` / ``make test-all``.
SLOW_PAGES = {"deployment.md"}


@pytest.mark.parametrize("page", [pytest.param(p, marks=[pytest.mark.slow] if p.name in SLOW_PAGES else [])
                                  for p in PAGES if python_blocks(p)], ids=lambda p: p.name)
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
