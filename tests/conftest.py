"""Shared fixtures: exact two-view geometry made on the fly, tiny networks, the temple images."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from kornia_fn.data.synthetic import make_two_view

TINY = dict(channels=16, clusters=4, depth=2, level2_blocks=1)


@pytest.fixture
def two_view():
    return make_two_view


#: The Middlebury temple sparse ring (Seitz, Curless, Diebel, Scharstein, Szeliski, CVPR 2006): a small copy in the
#: repository, see tests/data/temple/README.md.
TEMPLE = Path(__file__).resolve().parent / "data" / "temple"
PAR = TEMPLE / "templeSR_par.txt"


def temple_image(index: int) -> str:
    """The file name of view ``index`` (1 to 16) of the temple ring."""
    return f"templeSR{index:04d}.jpg"


@pytest.fixture
def one_torch_thread():
    """Kornia's SIFT slows down tens of times when its threads compete with other processes on a small machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def pytest_addoption(parser):
    parser.addoption("--skip-slow", action="store_true",
                     help="skip the tests marked slow (minutes each); `make test` and CI run them all")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: minutes on the 2-core machine; skipped only with --skip-slow")


def pytest_collection_modifyitems(config, items):
    if not config.getoption("--skip-slow"):
        return
    skip = pytest.mark.skip(reason="slow (minutes): --skip-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
