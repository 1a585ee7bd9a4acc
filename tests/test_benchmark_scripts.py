"""The lasting benchmark scripts still start: each answers ``--help`` (run in a child process: no benchmark script is
imported by the tests; what they measure is the library, tested by the other files)."""

import subprocess
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = ("run.py", "results.py", "baselines.py", "breakdown.py", "precision.py", "fundamental.py", "copies.py",
           "real_pose.py", "pose_speed.py", "pose_diagnosis.py", "collection_scaling.py", "reconstruction.py",
           "reconstruction_stages.py", "verification.py")

#: One interpreter for all (torch is imported once): each script runs as ``__main__`` with ``--help``.
CHILD = """
import runpy, sys
for script in sys.argv[1:]:
    sys.argv = [script, "--help"]
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as stop:
        if stop.code not in (0, None):
            raise
    else:
        raise SystemExit(script + ": --help did not stop")
    print("usage-seen", script, flush=True)
"""


def test_lasting_benchmark_scripts_answer_help():
    scripts = [str(BENCHMARKS / name) for name in SCRIPTS]
    done = subprocess.run([sys.executable, "-c", CHILD, *scripts], capture_output=True, text=True, timeout=300,
                          cwd=BENCHMARKS.parent)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    for script in scripts:
        assert f"usage-seen {script}" in done.stdout
    assert done.stdout.count("usage:") == len(SCRIPTS)
