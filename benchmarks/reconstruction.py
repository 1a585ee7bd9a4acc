"""Both verifiers of ``kornia-fn reconstruct`` on the shared scenes, beside COLMAP's own pipeline.

For each scene (the temple's 16 views, the fountain's 11), on the same images with the true intrinsics held fixed:
- ``fn``: ``kornia-fn reconstruct --verifier fn`` (OpenCV SIFT 2000, FNFilter's default weights, the default
  decision);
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
    """Camera centres seen from above (the true centres' two main axes): true, and each model's aligned on them by
    the similarity of kornia_fn.sfm.evaluation; unregistered images marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from kornia_fn.sfm.evaluation import align_similarity, camera_centre, reconstruction_cameras

    names = sorted(truth)
    true = torch.stack([camera_centre(truth[name]) for name in names])
    mean = true.mean(0)
    axes = torch.linalg.svd(true - mean, full_matrices=False)[2][:2]  # the top view: drop the smallest axis
    flat = lambda x: ((x - mean) @ axes.T).numpy()
    t = flat(true)
    span = t.max(0) - t.min(0)
    height = 4.2 * min(1.0, float((span[1] + 0.2 * span.max()) / (span[0] + 0.2 * span.max())))  # no empty bands
    figure, panels = plt.subplots(1, len(models), figsize=(4.2 * len(models), height + 1.0), squeeze=False)
    for panel, (label, model) in zip(panels[0], models.items()):
        panel.scatter(t[:, 0], t[:, 1], s=40, facecolors="none", edgecolors="k", label="true")
        estimated = {}
        if model is not None:
            from kornia_fn.tools.evaluate_reconstruction import _by_truth_name

            estimated = _by_truth_name(reconstruction_cameras(model), truth)
        registered = [name for name in names if name in estimated]
        if len(registered) >= 3:
            est = torch.stack([camera_centre(estimated[name]) for name in registered])
            gt = torch.stack([camera_centre(truth[name]) for name in registered])
            s, R, tr = align_similarity(est, gt)
            e = flat(s * est @ R.T + tr)
            panel.scatter(e[:, 0], e[:, 1], marker="+", s=60, c="tab:blue", label="estimated")
        missing = [i for i, name in enumerate(names) if name not in registered]
        if missing:
            panel.scatter(t[missing, 0], t[missing, 1], marker="x", s=60, c="tab:red", label="unregistered")
        panel.set_title(f"{label}: {len(registered)} of {len(names)}")
        panel.margins(0.1)  # no marker on the frame
        panel.set_aspect("equal")
        panel.set_xticks([])
        panel.set_yticks([])
    handles = {}
    for panel in panels[0]:  # one legend for all panels, below them: it hides no camera
        handles.update(zip(*reversed(panel.get_legend_handles_labels())))
    figure.legend(handles.values(), handles.keys(), loc="lower center", ncol=len(handles), fontsize=8)
    figure.suptitle(title)
    figure.tight_layout(rect=(0, 0.06, 1, 1))
    figure.savefig(path, dpi=90)
    plt.close(figure)


MODELS = (("fn", "fn"), ("colmap-verify", "colmap"), ("colmap", "colmap-own"))


def _models(work: Path) -> dict:
    import pycolmap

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
    plot_centres(_models(work), truth, folder / f"sfm_{scene}_centres.png", f"{scene}: camera centres from above")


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
    parser.add_argument("--pipelines", nargs="+", choices=("fn", "colmap-verify", "colmap"),
                        default=["fn", "colmap-verify", "colmap"], help="which rows to run (default: all three)")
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
        for verifier in [v for v in ("fn", "colmap") if {"fn": "fn", "colmap": "colmap-verify"}[v] in args.pipelines]:
            out = work / verifier
            if out.exists():
                shutil.rmtree(out)
            summary = reconstruct.run(reconstruct._parser().parse_args([
                "--images", str(images), "--exhaustive", "--calib", str(calib), "--out", str(out),
                "--verifier", verifier, "--no-progress", "--num-threads", str(args.threads)]))
            model = summary["model"]
            import pycolmap

            rows["fn" if verifier == "fn" else "colmap-verify"] = dict(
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
