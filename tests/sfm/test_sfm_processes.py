"""The processes of the tools' pair stage and SIGTERM: nothing outlives its parent, nothing skips its clean-up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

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
