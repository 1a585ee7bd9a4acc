"""Pair throughput of ``kornia-fn match --images DIR --exhaustive`` on 1 and 2 processes.

    python benchmarks/collection_scaling.py                       # the temple ring: 16 images, 120 pairs
    python benchmarks/collection_scaling.py --images DIR --calib PAR --processes 1 2 4 --accelerator gpu

Each run starts afresh (``--overwrite``) in a temporary folder, one torch thread per process: ``1`` is the
ordinary one-process loop (no Lightning), ``N > 1`` is ``--devices N --strategy ddp`` (Lightning's
``Trainer.predict``, :mod:`kornia_fn_training.collection`). Reported per run: the command's wall time (process
start, Lightning's launch, features, pairs, merge), the run's own wall time from its summary (from the options
checked to the summary), pairs per second of each, and the 1-minute load average before and after (on a shared
machine, a busy neighbour slows a run down).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEMPLE = ROOT / "tests" / "data" / "temple"


def run(processes: int, args: argparse.Namespace, folder: Path) -> dict:
    """One fresh run of the collection on ``processes`` processes; its times and the load around it."""
    results = folder / f"results-{processes}.jsonl"
    command = [sys.executable, "-m", "kornia_fn.tools.cli", "match", "--images", str(args.images), "--exhaustive",
               "--results", str(results), "--overwrite", "--no-progress", "--pretrained", args.pretrained,
               "--batch-size", str(args.batch_size), "--max-size", str(args.max_size)]
    if args.calib is not None:
        command += ["--calib", str(args.calib)]
    if processes > 1:
        command += ["--devices", str(processes), "--strategy", "ddp", "--accelerator", args.accelerator]
    load_before = os.getloadavg()[0]
    begin = time.perf_counter()
    done = subprocess.run(command, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True)
    command_s = time.perf_counter() - begin
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    pairs = len(results.read_text().splitlines()) - 1
    run_s = float(re.search(r"wall time\s+([0-9.]+) s", done.stderr).group(1))
    return {"processes": processes, "pairs": pairs, "command_s": round(command_s, 2), "run_s": run_s,
            "pairs_per_s_command": round(pairs / command_s, 2), "pairs_per_s_run": round(pairs / run_s, 2),
            "load_before": load_before, "load_after": os.getloadavg()[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=Path, default=TEMPLE)
    parser.add_argument("--calib", type=Path, default=TEMPLE / "templeSR_par.txt")
    parser.add_argument("--pretrained", default="any")
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--accelerator", default="cpu")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--max-size", type=int, default=640)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for processes in args.processes:
            print(json.dumps(run(processes, args, Path(folder))), flush=True)


if __name__ == "__main__":
    main()
