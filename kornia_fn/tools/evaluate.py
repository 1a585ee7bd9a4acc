"""``kornia-fn evaluate``: checkpoints and robust estimators on the same OANet-format pairs, side by side.

Every method is scored by :mod:`kornia_fn.metrics` (the same code training logs with):

- a network checkpoint ``NAME=PATH`` gives two rows, each timed with its forward pass: ``NAME`` (pose from the network's E, cheirality on the top
  10 % of correspondences by logit, OANet's "without RANSAC") and ``NAME+RANSAC`` (OpenCV ``findEssentialMat``
  on the correspondences with logit > 0, then ``recoverPose``; method and threshold configurable);
- baselines on all matches: ``ransac`` and ``magsac`` (OpenCV), ``kornia-ransac`` (Kornia's RANSAC) and
  ``eight-point`` (unweighted).

Writes ``results.json``, ``results.md`` and ``pose_error_curve.png`` (the cumulative pose-error curve of every
method) into ``--out``, each atomically (:mod:`kornia_fn.atomic`) and only after every method ran; the three paths
are checked first, and existing files are replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import torch

from kornia_fn.atomic import atomic_outputs, check_output_path
from kornia_fn.data.collate import collate_pairs
from kornia_fn.data.oanet import OANetPairs, UnreadableFileError, data_side_info
from kornia_fn.errors import InputError
from kornia_fn.geometry import weighted_eight_point
from kornia_fn.io import progress as progress_bar
from kornia_fn.metrics import (
    FAILURE_ERROR,
    classification_metrics_per_pair,
    evaluate_poses,
    pose_error,
    pose_errors_from_essential,
    summarize_classification,
)
from kornia_fn.model import FNNet
from kornia_fn.pretrained import load_checkpoint
from kornia_fn.robust import ROBUST_METHODS, kornia_ransac_pose, robust_pose
from kornia_fn.tools import positive_int

__all__ = ["BASELINES", "REPORT_FILES", "evaluate_file", "main", "report_paths", "write_report"]

#: The files of a report, in its folder.
REPORT_FILES = ("results.json", "results.md", "pose_error_curve.png")

Batch = dict[str, torch.Tensor]
PoseMethod = Callable[[Batch], tuple[torch.Tensor, Optional[torch.Tensor]]]


def _robust_all(method: str, threshold: float) -> PoseMethod:
    def run(batch: Batch) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
        R, t, _, _ = robust_pose(batch["xs"][..., :2], batch["xs"][..., 2:], batch["mask"], method=method,
                                 threshold=threshold)
        return pose_error(R, t, batch["R"], batch["t"]), None

    return run


def _kornia_ransac(threshold: float) -> PoseMethod:
    def run(batch: Batch) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
        R, t, _, _ = kornia_ransac_pose(batch["xs"][..., :2], batch["xs"][..., 2:], batch["mask"], threshold=threshold)
        return pose_error(R, t, batch["R"], batch["t"]), None

    return run


def _eight_point(batch: Batch) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
    x0, x1, mask = batch["xs"][..., :2], batch["xs"][..., 2:], batch["mask"]
    E = weighted_eight_point(x0.double(), x1.double(), mask.double(), mask)
    return pose_errors_from_essential(E, x0, x1, batch["R"], batch["t"], mask=mask), None


#: Baselines on all matches, by name; each takes the RANSAC threshold.
BASELINES: dict[str, Callable[[float], PoseMethod]] = {
    "ransac": lambda thr: _robust_all("ransac", thr),
    "usac": lambda thr: _robust_all("usac", thr),
    "magsac": lambda thr: _robust_all("magsac", thr),
    "kornia-ransac": _kornia_ransac,
    "eight-point": lambda thr: _eight_point,
}


def _network_methods(name: str, net: FNNet, side_keys: Sequence[str], robust_method: str,
                     threshold: float, top_fraction: float) -> dict[str, PoseMethod]:
    """The two rows of a network: its own E, and RANSAC on its inliers; each row times its own forward pass."""

    def forward(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        side = batch["side"][..., [batch["side_names"].index(k) for k in side_keys]] if side_keys else None
        mask = None if bool(batch["mask"].all()) else batch["mask"]
        with torch.inference_mode():
            out = net(batch["xs"], side, mask)
        return out["logits"][-1], out["E"][-1]

    def own(batch: Batch) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
        logits, E = forward(batch)
        x0, x1 = batch["xs"][..., :2], batch["xs"][..., 2:]
        errors = pose_errors_from_essential(E, x0, x1, batch["R"], batch["t"], mask=batch["mask"],
                                            top_fraction=top_fraction, scores=logits)
        return errors, logits

    def with_ransac(batch: Batch) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
        logits, _ = forward(batch)
        x0, x1 = batch["xs"][..., :2], batch["xs"][..., 2:]
        R, t, _, _ = robust_pose(x0, x1, (logits > 0) & batch["mask"], method=robust_method, threshold=threshold)
        return pose_error(R, t, batch["R"], batch["t"]), logits

    return {name: own, f"{name}+{robust_method.upper()}": with_ransac}


def evaluate_file(
    path: Path,
    checkpoints: dict[str, Path],
    baselines: Sequence[str] = ("ransac", "magsac", "eight-point"),
    robust_method: str = "ransac",
    threshold: float = 1e-3,
    max_pairs: Optional[int] = None,
    batch_size: int = 8,
    top_fraction: float = 0.1,
    progress: bool = True,
) -> dict[str, dict]:
    """Scores every method on the pairs of one OANet-format file; returns ``{method: summary}`` plus errors.

    Raises:
        InputError: ``max_pairs`` or ``batch_size`` is below 1, the file holds no pair, or an unknown baseline.
        CorruptPairError: a pair of the file is unusable (named with its key).
    """
    if max_pairs is not None and max_pairs < 1:
        raise InputError(f"max_pairs must be at least 1 (or None for all pairs), got {max_pairs}")
    if batch_size < 1:
        raise InputError(f"batch_size must be at least 1, got {batch_size}")
    methods: dict[str, PoseMethod] = {}
    needed_side: list[str] = []
    for name, checkpoint in checkpoints.items():
        net, side_info = load_checkpoint(checkpoint)
        side_keys = data_side_info(side_info)
        needed_side += [k for k in side_keys if k not in needed_side]
        methods.update(_network_methods(name, net.eval(), side_keys, robust_method, threshold, top_fraction))
    for baseline in baselines:
        if baseline not in BASELINES:
            raise InputError(f"unknown baseline {baseline!r}; choose from {sorted(BASELINES)}")
        methods[baseline] = BASELINES[baseline](threshold)

    dataset = OANetPairs(path, side_info=tuple(needed_side), max_pairs=max_pairs)
    if not len(dataset):
        raise InputError(f"{path} holds no pair to evaluate")
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, collate_fn=collate_pairs)
    errors: dict[str, list[torch.Tensor]] = {m: [] for m in methods}
    classification: dict[str, list[dict[str, torch.Tensor]]] = {m: [] for m in methods}
    seconds: dict[str, list[float]] = {m: [] for m in methods}
    for batch in progress_bar(loader, len(loader), f"evaluating {path.name}", progress, unit="batch"):
        batch["side_names"] = list(needed_side)  # type: ignore[assignment]
        for name, method in methods.items():
            begin = time.perf_counter()
            err, logits = method(batch)
            seconds[name].append((time.perf_counter() - begin) / batch["xs"].shape[0])
            errors[name].append(err.cpu())
            if logits is not None:
                classification[name].append(classification_metrics_per_pair(logits, batch["ys"], batch["mask"]))
    results: dict[str, dict] = {}
    for name in methods:
        all_errors = torch.cat(errors[name])
        summary: dict = dict(evaluate_poses(all_errors))
        if classification[name]:
            per_pair = {k: torch.cat([c[k] for c in classification[name]]) for k in ("precision", "recall", "f_score")}
            summary.update({k: float(v) for k, v in summarize_classification(per_pair).items()})
        summary["ms_per_pair"] = 1000 * statistics.median(seconds[name])
        summary["errors"] = [round(float(e), 4) for e in all_errors]
        results[name] = summary
    return results


def report_paths(out: Path, overwrite: bool = False) -> list[Path]:
    """The files of a report in folder ``out`` (:data:`REPORT_FILES`), checked to be writable.

    Raises:
        OutputPathError: ``out`` is a file, or a report file exists and ``overwrite`` is False.

    Example:
        >>> import tempfile
        >>> [path.name for path in report_paths(Path(tempfile.mkdtemp()) / "report")]
        ['results.json', 'results.md', 'pose_error_curve.png']
    """
    return [check_output_path(out / name, overwrite) for name in REPORT_FILES]


def write_report(results: dict[str, dict], out: Path, title: str, overwrite: bool = False) -> None:
    """``results.json``, a Markdown table and the cumulative pose-error curve in ``out``, each atomically.

    Raises:
        OutputPathError: see :func:`report_paths` (checked before anything is written).
    """
    with atomic_outputs(report_paths(out, overwrite), overwrite) as (json_file, markdown_file, curve_file):
        json_file.write_text(json.dumps(results, indent=1))
        markdown_file.write_text(_markdown_table(results, title))
        plot_error_curves(results, curve_file, title)


def _markdown_table(results: dict[str, dict], title: str) -> str:
    columns = ["mAP@5", "mAP@10", "mAP@20", "AUC@5", "AUC@10", "AUC@20", "precision", "recall", "f_score", "ms_per_pair"]
    lines = [f"### {title}", "", "| method | pairs | " + " | ".join(columns) + " |",
             "| --- | --- | " + " | ".join("---" for _ in columns) + " |"]
    for name, summary in results.items():
        cells = []
        for column in columns:
            value = summary.get(column)
            if value is None:
                cells.append("")
            elif column == "ms_per_pair":
                cells.append(f"{value:.1f}")
            else:
                cells.append(f"{100 * value:.2f}")
        lines.append(f"| {name} | {len(summary['errors'])} | " + " | ".join(cells) + " |")
    lines += ["", "mAP, AUC, precision, recall and F-score in percent; ms_per_pair is the median time per pair."]
    return "\n".join(lines) + "\n"


def plot_error_curves(results: dict[str, dict], path: Path, title: str) -> None:
    """Share of pairs with pose error below x, for every method, on one plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    grid = torch.linspace(0, 30, 301)
    for name, summary in results.items():
        errors = torch.tensor(summary["errors"])
        ax.plot(grid, (errors[None] < grid[:, None]).float().mean(1) * 100, label=name)
    ax.set_xlabel("pose error (degrees): max(rotation, translation direction)")
    ax.set_ylabel("pairs below (%)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn evaluate``; prints the Markdown table and returns 0."""
    parser = argparse.ArgumentParser(prog="kornia-fn evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", type=Path, help="an OANet-format HDF5 file (e.g. a synthetic test split)")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                        help="a kornia_fn checkpoint ('shipped' for the packaged weights); repeatable")
    parser.add_argument("--baselines", default="ransac,magsac,eight-point",
                        help=f"comma-separated, from {','.join(BASELINES)}; '' for none")
    parser.add_argument("--robust-method", default="ransac", choices=sorted(ROBUST_METHODS),
                        help="OpenCV method of the NAME+METHOD rows, on the network's inliers (default ransac)")
    parser.add_argument("--threshold", type=float, default=1e-3, help="RANSAC threshold, normalized units")
    parser.add_argument("--max-pairs", type=positive_int, default=None, help="score only the first pairs of the file")
    parser.add_argument("--batch-size", type=positive_int, default=8, help="pairs per forward pass (default 8)")
    parser.add_argument("--out", type=Path, default=Path("runs/evaluate"),
                        help="folder of results.json, results.md and pose_error_curve.png (default runs/evaluate)")
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an existing report in --out")
    parser.add_argument("--title", default=None, help="title of the table and the plot (default: the file name)")
    args = parser.parse_args(argv)
    try:
        report_paths(args.out, args.overwrite)
    except InputError as error:
        parser.error(f"--out: {error}")
    from kornia_fn.pretrained import PRETRAINED_WEIGHTS, pretrained_path

    checkpoints = {}
    for item in args.checkpoint:
        name, _, path = item.partition("=")
        if not path:
            parser.error(f"--checkpoint takes NAME=PATH, got {item!r}")
        shipped = path in PRETRAINED_WEIGHTS or path == "shipped"
        checkpoints[name] = pretrained_path(True if path == "shipped" else path) if shipped else Path(path)
    if not args.data.is_file():
        parser.error(f"no data file at {args.data}")
    baselines = [b for b in args.baselines.split(",") if b]
    try:
        results = evaluate_file(args.data, checkpoints, baselines, args.robust_method, args.threshold,
                                args.max_pairs, args.batch_size)
        write_report(results, args.out, args.title or args.data.name, overwrite=args.overwrite)
    except (InputError, FileNotFoundError, UnreadableFileError) as error:  # a bad file, pair, checkpoint or baseline
        raise SystemExit(f"kornia-fn evaluate: {error}") from None
    print((args.out / "results.md").read_text())
    return 0
