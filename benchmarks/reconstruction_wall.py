"""Whole-command time of ``kornia-fn reconstruct`` against COLMAP alone, as a user times them: each command a fresh
process (imports, weights and all), the two alternating, the ratio taken pair by pair.

    .venv/bin/python benchmarks/reconstruction_wall.py --scene temple --runs 5 --work /tmp/wall

A: ``kornia-fn reconstruct --images IMAGES --exhaustive --calib CALIB --out WORK/fn --overwrite --no-progress``
(today's defaults); B: ``benchmarks/colmap_alone.py`` (pycolmap only: COLMAP's SIFT, matching, verification and
incremental mapper, the true intrinsics fixed). One warm-up run of each, then ``--runs`` pairs A, B (the order
alternating pair by pair). Prints the median and range of each command's wall seconds and of the ratio A / B, the
machine, its load before and after. The machine is shared: quote the medians and the ratio of one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from reconstruction import SCENES, _images_only  # noqa: E402


def _commands(scene: str, work: Path) -> dict[str, list[str]]:
    folder, calibration = SCENES[scene]
    images = _images_only(folder, work)
    fn = [str(Path(sys.executable).with_name("kornia-fn")), "reconstruct", "--images", str(images), "--exhaustive",
          "--calib", str(calibration), "--out", str(work / "fn"), "--overwrite", "--no-progress"]
    colmap = [sys.executable, str(ROOT / "benchmarks" / "colmap_alone.py"), "--scene", scene, "--work",
              str(work / "colmap")]
    return {"kornia-fn reconstruct": fn, "COLMAP alone": colmap}


def _wall(command: list[str]) -> float:
    begin = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - begin
    if done.returncode:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=tuple(SCENES), default="temple")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--work", type=Path, required=True)
    args = parser.parse_args(argv)
    commands = _commands(args.scene, args.work)
    load_before = os.getloadavg()
    for command in commands.values():
        _wall(command)  # warm-up: file caches, the first import
    times: dict[str, list[float]] = {name: [] for name in commands}
    for run in range(args.runs):
        for name in (list(commands) if run % 2 == 0 else list(reversed(commands))):
            times[name].append(_wall(commands[name]))
    (fn, fn_times), (_, colmap_times) = times.items()
    ratios = [a / b for a, b in zip(fn_times, colmap_times)]
    print(f"{args.scene}, {args.runs} pairs after a warm-up each; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}; load {load_before} before, "
          f"{os.getloadavg()} after")
    for name, values in times.items():
        print(f"  {name:22s} wall median {statistics.median(values):.2f} s (min {min(values):.2f}, max "
              f"{max(values):.2f})")
    print(f"  ratio {fn} / COLMAP alone: median {statistics.median(ratios):.2f} (min {min(ratios):.2f}, max "
          f"{max(ratios):.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
