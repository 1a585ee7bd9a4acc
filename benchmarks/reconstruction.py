"""Both verifiers of ``kornia-fn reconstruct`` on the shared scenes, beside COLMAP's own pipeline.

For each scene (the temple's 16 views, the fountain's 11), on the same images with the true intrinsics held fixed:
- ``fn``: ``kornia-fn reconstruct --verifier fn`` (OpenCV SIFT 2000, FNFilter's default weights, the default
  decision, its screening search first);
- ``fn-full``: the same with ``--no-early-decision`` (every pair searched in full);
- ``fn-1proc``: ``fn`` with ``--workers 1`` (the pair stage in one process, torch's threads and PoseLib in it);
- ``colmap-verify``: ``kornia-fn reconstruct --verifier colmap`` (the same features and matches, COLMAP's
  geometric verification);
- ``colmap``: COLMAP's own pipeline (its SIFT, exhaustive matching and verification; ``--baseline colmap``).
Each is scored by ``kornia-fn evaluate-reconstruction``'s numbers: registered images, median rotation error,
median centre error (% of the extent), relative-pose AUC@5/10/20 over all true pairs; and the seconds.

    .venv/bin/python benchmarks/reconstruction.py --work /tmp/recon --json /tmp/recon/results.json [--plots DIR]
    .venv/bin/python benchmarks/reconstruction.py --work /tmp/recon --json /tmp/recon/results.json --score-only

One run of each (the machine is shared); the table goes to stdout and to ``--json``. ``--pipelines fn colmap`` runs
only those rows.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from kornia_fn.io import read_colmap_model, read_middlebury_par
from kornia_fn.sfm.mapping import colmap_pipeline
from kornia_fn.tools import reconstruct
from kornia_fn.tools.evaluate_reconstruction import _score, format_table

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
SCENES = {
    "temple": (DATA / "middlebury-temple-sparse-ring", DATA / "middlebury-temple-sparse-ring" / "templeSR_par.txt"),
    "fountain": (DATA / "strecha-fountain-P11" / "images", DATA / "strecha-fountain-P11"),
}


def _images_only(folder: Path, work: Path) -> Path:
    """A folder of the scene's images alone (the temple's folder also holds its text files)."""
    from kornia_fn.collection import list_images

    out = work / "images"
    if not out.exists():
        out.mkdir(parents=True)
        for name in list_images(folder):
            (out / name).symlink_to(folder / name)
    return out


def plot_centres(models: dict, truth: dict, path: Path, title: str) -> None:
    """One panel per model, side by side: its cameras from above against the true ones after the similarity of
    kornia_fn.sfm.evaluation (kornia_fn.sfm.pictures.draw_model, what ``reconstruct --gt`` writes as
    OUT/cameras.png); a pipeline that made no model has no panel."""
    import numpy as np

    from kornia_fn.sfm.pictures import draw_model
    from kornia_fn.viz import PANEL_GAP, write_picture

    panels = [draw_model(model, None, truth, title=f"{title}: {label}", size=560).image
              for label, model in models.items() if model is not None]
    if not panels:
        return
    height = max(panel.shape[0] for panel in panels)
    gap = np.full((height, PANEL_GAP, 3), 255, dtype=np.uint8)
    row = []
    for panel in panels:
        row += [np.pad(panel, ((0, height - panel.shape[0]), (0, 0), (0, 0)), constant_values=255), gap]
    write_picture(np.concatenate(row[:-1], axis=1), path, overwrite=True)


MODELS = (("fn", "fn"), ("fn-full", "fn-full"), ("fn-1proc", "fn-1proc"), ("colmap-verify", "colmap"),
          ("colmap", "colmap-own"))
#: The ``kornia-fn reconstruct`` rows: name -> (its --out folder, its flags).
RECONSTRUCT_ROWS = {"fn": ("fn", ["--verifier", "fn"]), "fn-full": ("fn-full", ["--verifier", "fn", "--no-early-decision"]),
                    "fn-1proc": ("fn-1proc", ["--verifier", "fn", "--workers", "1"]),
                    "colmap-verify": ("colmap", ["--verifier", "colmap"])}
PIPELINES = ("fn", "fn-full", "fn-1proc", "colmap-verify", "colmap")


def _models(work: Path) -> dict:
    from kornia_fn.sfm.database import import_pycolmap

    pycolmap = import_pycolmap()

    return {name: (pycolmap.Reconstruction(str(work / folder / "sparse"))
                   if (work / folder / "sparse" / "images.bin").exists() else None)
            for name, folder in MODELS if (work / folder).is_dir()}  # the pipelines that ran


def _rescore(work: Path, truth: dict, old: dict) -> dict:
    rows = {}
    for name, model in _models(work).items():
        keep = {k: old[name][k] for k in ("seconds", "verified_pairs", "points") if k in old.get(name, {})}
        rows[name] = dict(_score(model, truth), **keep)
    return rows


def _plot(work: Path, truth: dict, folder: Path, scene: str) -> None:
    plot_centres(_models(work), truth, folder / f"sfm_{scene}_centres.png", scene)


def _print(scene: str, truth: dict, rows: dict) -> None:
    print(f"\n{scene} ({len(truth)} images)\n{format_table(rows)}")
    for name, row in rows.items():
        seconds = ", ".join(f"{k} {v:.1f}" for k, v in row.get("seconds", {}).items())
        print(f"  {name}: seconds {seconds}" + (f"; verified pairs {row['verified_pairs']}" if "verified_pairs" in row
                                               else "") + f"; points {row.get('points')}")
    sys.stdout.flush()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--scenes", nargs="+", choices=tuple(SCENES), default=list(SCENES))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--pipelines", nargs="+", choices=PIPELINES, default=["fn", "colmap-verify", "colmap"],
                        help="which rows to run (default: fn, colmap-verify, colmap)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--plots", type=Path, help="write the camera-centre pictures here (sfm_SCENE_centres.png)")
    parser.add_argument("--score-only", action="store_true",
                        help="score the models an earlier run left in --work again (times from its --json)")
    args = parser.parse_args(argv)
    results = {}
    for scene in args.scenes:
        folder, calib = SCENES[scene]
        truth = read_colmap_model(calib) if calib.is_dir() else read_middlebury_par(calib)
        work = args.work / scene
        images = _images_only(folder, work)
        if args.score_only:
            rows = _rescore(work, truth, json.loads(args.json.read_text())[scene] if args.json.exists() else {})
            results[scene] = rows
            _print(scene, truth, rows)
            if args.plots:
                _plot(work, truth, args.plots, scene)
            continue
        rows = {}
        for name in [name for name in RECONSTRUCT_ROWS if name in args.pipelines]:
            folder_name, flags = RECONSTRUCT_ROWS[name]
            out = work / folder_name
            if out.exists():
                shutil.rmtree(out)
            summary = reconstruct.run(reconstruct._parser().parse_args([
                "--images", str(images), "--exhaustive", "--calib", str(calib), "--out", str(out), *flags,
                "--no-progress", "--num-threads", str(args.threads)]))
            model = summary["model"]
            import pycolmap

            rows[name] = dict(
                _score(pycolmap.Reconstruction(model) if model else None, truth), seconds=summary["seconds"],
                verified_pairs=summary["verified_pairs"], points=summary["points"])
        if "colmap" in args.pipelines:
            cameras = {name: truth[name] for name in truth}
            model, seconds = colmap_pipeline(images, work / "colmap-own", cameras, num_threads=args.threads,
                                             overwrite=True)
            rows["colmap"] = dict(_score(model, truth), seconds=seconds,
                                  points=model.num_points3D() if model else 0)
        results[scene] = rows
        if args.plots:
            _plot(work, truth, args.plots, scene)
        _print(scene, truth, rows)
    if args.json and not args.score_only:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
