"""Regenerates docs/results.md: the ablation's training curves and every method on the held-out test sets.

    python benchmarks/results.py --runs RUNS_DIR --synthetic-test FILE.hdf5 --temple FILE.hdf5

``RUNS_DIR`` holds one ``kornia-fn fit -c training/configs/shipped.yaml`` run per variant (sub-folders
``fn_quadratic``, ``fn_linear``, ``oanet``); the best checkpoint of each (by validation mAP@20) is exported and
evaluated with ``kornia_fn.tools.evaluate`` beside the SIFT practitioner's baseline (Lowe's ratio test at 0.8, without
and with the mutual check, then PoseLib), PoseLib, OpenCV RANSAC / USAC / MAGSAC++, Kornia's RANSAC and the eight-point, at the
strong settings and, in the ``-paper`` tables, under the paper's protocol.
Writes benchmarks/results/{synthetic,temple}/ and benchmarks/results/training_curves.png.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("fn_quadratic", "fn_linear", "oanet")


def best_checkpoint(run: Path) -> Path:
    candidates = sorted(run.rglob("best-step=*.ckpt"))
    if not candidates:
        raise FileNotFoundError(f"no best-step=*.ckpt under {run}")
    return candidates[-1]


def read_curves(run: Path) -> dict[str, list[tuple[int, float]]]:
    rows = list(csv.DictReader(next(run.rglob("metrics.csv")).open()))
    curves: dict[str, list[tuple[int, float]]] = {}
    for row in rows:
        for key in ("train/loss", "val/mAP@5", "val/mAP@20", "val/f_score"):
            if row.get(key):
                curves.setdefault(key, []).append((int(row["step"]), float(row[key])))
    return curves


def plot_curves(runs: dict[str, Path], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), dpi=110)
    for name, run in runs.items():
        curves = read_curves(run)
        for ax, key in zip(axes, ("train/loss", "val/mAP@5", "val/mAP@20")):
            steps, values = zip(*curves.get(key, [(0, float("nan"))]))
            ax.plot(steps, values, label=name)
            ax.set_title(key)
            ax.set_xlabel("step")
            ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, required=True)
    parser.add_argument("--synthetic-test", type=Path, required=True)
    parser.add_argument("--temple", type=Path, required=True)
    parser.add_argument("--max-pairs", type=int, default=None)
    parser.add_argument("--kornia-pairs", type=int, default=60, help="Kornia's RANSAC is slow on CPU: a subset")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args()
    from kornia_fn_training.export_weights import export_lightning_checkpoint
    from kornia_fn.tools.evaluate import evaluate_file, write_report

    runs = {v: args.runs / v for v in VARIANTS if (args.runs / v).is_dir()}
    args.out.mkdir(parents=True, exist_ok=True)
    plot_curves(runs, args.out / "training_curves.png")
    checkpoints = {}
    for name, run in runs.items():
        exported = args.out / f"{name}.pt"
        export_lightning_checkpoint(best_checkpoint(run), exported, half=True, overwrite=True)
        checkpoints[name] = exported
    summary = {}
    robust = ("ratio-poselib", "ratio-mutual-poselib", "poselib", "usac", "magsac", "ransac")
    for label, data, baselines, max_pairs, protocol in (
        ("synthetic", args.synthetic_test, (*robust, "eight-point"), args.max_pairs, "strong"),
        ("synthetic-paper", args.synthetic_test, robust, args.max_pairs, "paper"),
        ("synthetic-kornia-subset", args.synthetic_test, ("ratio-poselib", "poselib", "kornia"), args.kornia_pairs,
         "strong"),
        ("temple", args.temple, (*robust, "kornia", "eight-point"), None, "strong"),
        ("temple-paper", args.temple, robust, None, "paper"),
    ):
        results = evaluate_file(data, checkpoints if label != "synthetic-kornia-subset" else {}, baselines,
                                max_pairs=max_pairs, protocol=protocol)
        write_report(results, args.out / label, f"{label}: {data.name}", overwrite=True)
        summary[label] = {m: {k: v for k, v in r.items() if k != "errors"} for m, r in results.items()}
        print((args.out / label / "results.md").read_text())
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
