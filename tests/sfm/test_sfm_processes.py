"""The processes of the tools' pair stage and SIGTERM: nothing outlives its parent, nothing skips its clean-up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pycolmap = pytest.importorskip("pycolmap")

from kornia_fn.sfm.pairs import _die_with_parent  # noqa: E402


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_ends_when_its_parent_is_killed(tmp_path) -> None:
    """A pair-stage worker (its set-up: _die_with_parent) whose parent gets ``kill -9`` ends too, instead of waiting
    on its task queue for ever."""
    pid_file = tmp_path / "worker.pid"
    parent = os.fork()
    if parent == 0:  # the parent of the worker
        worker = os.fork()
        if worker == 0:
            _die_with_parent(os.getppid())
            pid_file.write_text(str(os.getpid()))
            time.sleep(60)
            os._exit(0)
        time.sleep(60)
        os._exit(0)
    deadline = time.monotonic() + 30
    while not pid_file.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.05)
    worker = int(pid_file.read_text())
    os.kill(parent, signal.SIGKILL)
    os.waitpid(parent, 0)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.02)
    else:
        os.kill(worker, signal.SIGKILL)
        pytest.fail("the worker outlived its parent")


def test_importing_pycolmap_keeps_the_sigterm_handler_python_set() -> None:
    """pycolmap's first import installs glog's failure handler for SIGTERM (a stack trace, then death without any
    ``finally``); import_pycolmap puts back the Python handler the tools set."""
    script = ("import os, signal, sys\n"
              "signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))\n"
              "from kornia_fn.sfm.database import import_pycolmap\n"
              "import_pycolmap()\n"
              "try:\n"
              "    os.kill(os.getpid(), signal.SIGTERM)\n"
              "    signal.pause()\n"
              "finally:\n"
              "    print('cleaned up', flush=True)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 143 and "cleaned up" in done.stdout, done.stderr[-500:]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_from_a_terminal_ends_the_pair_stage_at_once(tmp_path) -> None:
    """A terminal's Ctrl-C reaches every process of the group, and ``timeout`` sends one more: the workers leave it
    to the parent, which ends with 130 and without a worker's traceback (it hung in the pool's join)."""
    from conftest import PAR, temple_folder, temple_image

    images = temple_folder(tmp_path / "images", [temple_image(i) for i in range(1, 17)])  # 120 pairs: seconds
    out = tmp_path / "out"
    process = subprocess.Popen(
        # Python's Ctrl-C handler as in a terminal: a shell's background job (a CI's) starts with SIGINT ignored
        [sys.executable, "-c", "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                               "from kornia_fn.tools.cli import main; sys.argv[0] = 'kornia-fn'; main()",
         "reconstruct", "--images", str(images), "--exhaustive", "--calib", str(PAR), "--out", str(out),
         "--workers", "2", "--batch-size", "1", "--no-progress"],
        stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        children = Path(f"/proc/{process.pid}/task/{process.pid}/children")
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and process.poll() is None and len(children.read_text().split()) < 2:
            time.sleep(0.05)  # the pair stage's two workers
        assert process.poll() is None and len(children.read_text().split()) >= 2, "the pair stage never started"
        time.sleep(0.2)
        assert process.poll() is None, "the run ended before the interrupt"
        for _ in range(2):
            os.killpg(process.pid, signal.SIGINT)
            time.sleep(0.3)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode in (130, -signal.SIGINT), err[-800:]  # a shell says 130 for either
    assert "Traceback" not in err and "ForkPoolWorker" not in err and "interrupted" in err


def test_the_forked_pair_stage_freezes_the_collector_while_it_runs_and_leaves_a_callers_freeze(one_torch_thread
                                                                                                ) -> None:
    import gc

    import torch

    from kornia_fn import FNFilter
    from kornia_fn.sfm.pairs import ImageEntry, filter_pairs

    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    images = {name: ImageEntry(torch.rand(60, 2, generator=g) * 300, torch.rand(60, 8, generator=g), K, (240, 320))
              for name in "abc"}
    fn = FNFilter(pretrained="any")
    assert gc.get_freeze_count() == 0
    during = []
    for result in filter_pairs(fn, images, [("a", "b"), ("a", "c"), ("b", "c")], batch_size=1, processes=2):
        during.append(gc.get_freeze_count())
    assert len(during) == 3 and min(during) > 0  # the parent's objects out of the walks while the workers run
    assert gc.get_freeze_count() == 0  # and back in after
    gc.freeze()  # a caller's own freeze is its to undo
    try:
        frozen = gc.get_freeze_count()
        list(filter_pairs(fn, images, [("a", "b"), ("a", "c")], batch_size=1, processes=2))
        assert gc.get_freeze_count() >= frozen
    finally:
        gc.unfreeze()
