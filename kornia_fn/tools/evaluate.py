"""``kornia-fn evaluate``: checkpoints and robust estimators on the same OANet-format pairs, side by side.

Every method is scored by :mod:`kornia_fn.metrics` (the same code training logs with). Robust estimators run
under one named protocol of :mod:`kornia_fn.ransac.external` (``--protocol``): ``strong`` (the default: 1 px over each
pair's mean focal length, OpenCV at 10,000 iterations / confidence 0.99999, PoseLib's LO-RANSAC defaults) or
``paper`` (FN-Net's / OANet's: 1e-3 normalized, 1,000 iterations, confidence 0.999). A pair an estimator fails on
is retried with the next seed before it counts as failed, for every method alike; the table says how many failed.

- a network checkpoint ``NAME=PATH`` (or ``NAME=any`` / ``NAME=sift``, the shipped weights) gives the rows
  ``NAME`` (pose from the network's own E, cheirality on the top 10 % of correspondences by logit, OANet's
  "without RANSAC"), ``NAME+guided`` (FNFilter's default robust step, :func:`kornia_fn.ransac.guided_ransac`,
  at the protocol's threshold) and ``NAME+METHOD`` for every ``--post`` method on the network's inliers
  (logit > 0), each row one robust step of :func:`kornia_fn.evaluation.evaluate_pairs` (the evaluation the
  Lightning test step runs too), timed with its forward pass;
- baselines (``--baselines``), on all matches: the methods of :data:`kornia_fn.ransac.POSE_METHODS` (``poselib``,
  ``usac``, ``magsac``, ``ransac``, ``lmeds``, ``kornia``) and ``eight-point`` (unweighted); and the
  practitioner's SIFT baseline, PoseLib on the matches that pass Lowe's ratio test at
  :data:`kornia_fn.ransac.LOWE_RATIO` (0.8; :func:`kornia_fn.ransac.ratio_test_mask` of the file's ``ratios``):
  ``ratio-poselib``, and ``ratio-mutual-poselib`` with the mutual check too (the file's ``mutuals``).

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
from kornia_fn.data.oanet import OANetFormatError, OANetPairs, UnreadableFileError, data_side_info
from kornia_fn.errors import InputError
from kornia_fn.geometry import weighted_eight_point
from kornia_fn.progress import progress as progress_bar
from kornia_fn.evaluation import CLASSIFICATION_KEYS, OWN, error_key, evaluate_pairs, failed_key, summarize_pairs
from kornia_fn.metrics import pose_error, pose_errors_from_essential
from kornia_fn.model import FNNet
from kornia_fn.pretrained import load_checkpoint
from kornia_fn.intrinsics import mean_focal
from kornia_fn.ransac import POSE_METHODS, PROTOCOLS, ratio_test_mask, relative_pose
from kornia_fn.tools import (
    HelpFormatter,
    add_device_arguments,
    device_and_precision,
    in_percent,
    positive_int,
)

__all__ = ["BASELINES", "BASELINE_SIDE_INFO", "DEFAULT_BASELINES", "REPORT_FILES", "evaluate_file", "main",
           "report_paths", "write_report"]

#: The files of a report, in its folder.
REPORT_FILES = ("results.json", "results.md", "pose_error_curve.png")

Batch = dict[str, torch.Tensor]
#: A row of the table: pose errors ``(B,)``, the network's per-pair classification scores (or None) and the failed
#: pairs ``(B,)`` bool.
MethodResult = tuple[torch.Tensor, Optional[dict[str, torch.Tensor]], torch.Tensor]
PoseMethod = Callable[[Batch], MethodResult]

def _focal(batch: Batch) -> torch.Tensor:
    return mean_focal(batch["K0"].double(), batch["K1"].double())


def _robust(method: str, protocol: str, batch: Batch, mask: torch.Tensor) -> MethodResult:
    fit = relative_pose(batch["xs"][..., :2], batch["xs"][..., 2:], method, mask, focal=_focal(batch),
                        protocol=protocol)
    return pose_error(fit.R, fit.t, batch["R"], batch["t"]), None, ~fit.valid


def _robust_all(method: str, protocol: str) -> PoseMethod:
    return lambda batch: _robust(method, protocol, batch, batch["mask"])


def _eight_point(batch: Batch) -> MethodResult:
    x0, x1, mask = batch["xs"][..., :2], batch["xs"][..., 2:], batch["mask"]
    E = weighted_eight_point(x0.double(), x1.double(), mask.double(), mask)
    errors = pose_errors_from_essential(E, x0, x1, batch["R"], batch["t"], mask=mask)
    return errors, None, ~torch.isfinite(E).flatten(1).all(dim=1)


def _ratio_test(protocol: str, mutual: bool) -> PoseMethod:
    """PoseLib on the matches that pass Lowe's ratio test (and the mutual check): the classical SIFT baseline."""

    def run(batch: Batch) -> MethodResult:
        side, names = batch["side"], batch["side_names"]
        flags = side[..., names.index("mutuals")] if mutual else None
        return _robust("poselib", protocol, batch, ratio_test_mask(side[..., names.index("ratios")], flags,
                                                                   mask=batch["mask"]))

    return run


#: Baselines by name; each takes the protocol. The ``ratio-*`` ones run on the matches Lowe's ratio test keeps.
BASELINES: dict[str, Callable[[str], PoseMethod]] = {
    **{method: (lambda protocol, method=method: _robust_all(method, protocol)) for method in POSE_METHODS},
    "eight-point": lambda protocol: _eight_point,
    "ratio-poselib": lambda protocol: _ratio_test(protocol, mutual=False),
    "ratio-mutual-poselib": lambda protocol: _ratio_test(protocol, mutual=True),
}

#: The side information (OANet keys) a baseline reads from the file.
BASELINE_SIDE_INFO: dict[str, tuple[str, ...]] = {"ratio-poselib": ("ratios",),
                                                  "ratio-mutual-poselib": ("ratios", "mutuals")}

#: The baselines of ``kornia-fn evaluate`` and :func:`evaluate_file` unless told otherwise.
DEFAULT_BASELINES = ("ratio-poselib", "ratio-mutual-poselib", "poselib", "usac", "magsac", "ransac", "eight-point")


def _network_methods(name: str, net: FNNet, side_keys: Sequence[str], post: Sequence[str], protocol: str,
                     top_fraction: float, device: Optional[torch.device] = None,
                     amp: Optional[torch.dtype] = None) -> dict[str, PoseMethod]:
    """The rows of a network: its own E, the guided RANSAC and every ``post`` method on its inliers, each
    :func:`kornia_fn.evaluation.evaluate_pairs` of one robust step (the network runs on ``device``)."""
    net = net.to(torch.device("cpu") if device is None else device)

    def row(step: str) -> PoseMethod:
        def run(batch: Batch) -> MethodResult:
            side = batch["side"][..., [batch["side_names"].index(k) for k in side_keys]]
            records = evaluate_pairs(net, dict(batch, side=side), (step,), protocol=protocol, top_fraction=top_fraction,
                                     amp=amp)
            return records[error_key(step)], records, records[failed_key(step)]

        return run

    return {name: row(OWN), f"{name}+guided": row("guided"), **{f"{name}+{method}": row(method) for method in post}}


def _check_names(kind: str, names: Sequence[str], known: Sequence[str]) -> None:
    unknown = [name for name in names if name not in known]
    if unknown:
        raise InputError(f"unknown {kind} {unknown[0]!r}; choose from {sorted(known)}")


def evaluate_file(
    path: Path,
    checkpoints: dict[str, Path],
    baselines: Sequence[str] = DEFAULT_BASELINES,
    post: Sequence[str] = ("poselib", "usac"),
    protocol: str = "strong",
    max_pairs: Optional[int] = None,
    batch_size: int = 8,
    top_fraction: float = 0.1,
    progress: bool = True,
    device: Optional[torch.device] = None,
    amp: Optional[torch.dtype] = None,
) -> dict[str, dict]:
    """Scores every method on the pairs of one OANet-format file; returns ``{method: summary}`` plus errors.

    The networks and the guided RANSAC run on ``device`` (default: the CPU), the networks under
    ``torch.autocast(dtype=amp)`` when ``amp`` is given (:func:`kornia_fn.tools.autocast_dtype`); the geometry,
    the other estimators and the metrics stay in float32 / float64.

    Raises:
        InputError: ``max_pairs`` or ``batch_size`` is below 1, the file holds no pair, or an unknown protocol, baseline or
            post-processing method.
        CorruptPairError: a pair of the file is unusable (named with its key).
    """
    if max_pairs is not None and max_pairs < 1:
        raise InputError(f"max_pairs must be at least 1 (or None for all pairs), got {max_pairs}")
    if batch_size < 1:
        raise InputError(f"batch_size must be at least 1, got {batch_size}")
    _check_names("protocol", [protocol], PROTOCOLS)
    _check_names("baseline", baselines, BASELINES)
    _check_names("post-processing method", post, POSE_METHODS)
    methods: dict[str, PoseMethod] = {}
    needed_side: list[str] = []
    for name, checkpoint in checkpoints.items():
        net, side_info = load_checkpoint(checkpoint)
        side_keys = data_side_info(side_info)
        needed_side += [k for k in side_keys if k not in needed_side]
        methods.update(_network_methods(name, net.eval(), side_keys, post, protocol, top_fraction, device, amp))
    for baseline in baselines:
        methods[baseline] = BASELINES[baseline](protocol)
        needed_side += [k for k in BASELINE_SIDE_INFO.get(baseline, ()) if k not in needed_side]

    try:
        dataset = OANetPairs(path, side_info=tuple(needed_side), max_pairs=max_pairs)
    except OANetFormatError as error:
        readers = [b for b in baselines if b in BASELINE_SIDE_INFO]
        if not readers:
            raise
        raise OANetFormatError(f"{error}; baseline(s) {readers} read the file's {needed_side} (Lowe ratios, mutual "
                               f"flags): leave them out of --baselines for a file without them") from None
    if not len(dataset):
        raise InputError(f"{path} holds no pair to evaluate")
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, collate_fn=collate_pairs)
    errors: dict[str, list[torch.Tensor]] = {m: [] for m in methods}
    failed: dict[str, list[torch.Tensor]] = {m: [] for m in methods}
    classification: dict[str, list[dict[str, torch.Tensor]]] = {m: [] for m in methods}
    seconds: dict[str, list[float]] = {m: [] for m in methods}
    for batch in progress_bar(loader, len(loader), f"evaluating {path.name}", progress, unit="batch"):
        batch["side_names"] = list(needed_side)  # type: ignore[assignment]
        for name, method in methods.items():
            begin = time.perf_counter()
            err, per_pair, failures = method(batch)
            seconds[name].append((time.perf_counter() - begin) / batch["xs"].shape[0])
            errors[name].append(err.cpu())
            failed[name].append(failures.cpu())
            if per_pair is not None:
                classification[name].append({k: per_pair[k] for k in CLASSIFICATION_KEYS})
    results: dict[str, dict] = {}
    for name in methods:
        records = {error_key(name): torch.cat(errors[name]), failed_key(name): torch.cat(failed[name])}
        if classification[name]:
            records.update({k: torch.cat([c[k] for c in classification[name]]) for k in CLASSIFICATION_KEYS})
        summary = summarize_pairs(records)[name]
        summary["ms_per_pair"] = 1000 * statistics.median(seconds[name])
        summary["failed"] = summary.pop("failed")
        summary["errors"] = [round(float(e), 4) for e in records[error_key(name)]]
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

    ``results`` holds fractions (:func:`evaluate_file`); the JSON and the table hold percent, and each summary of
    the JSON says so in its ``units`` entry (:func:`kornia_fn.tools.in_percent`).

    Raises:
        OutputPathError: see :func:`report_paths` (checked before anything is written).
    """
    with atomic_outputs(report_paths(out, overwrite), overwrite) as (json_file, markdown_file, curve_file):
        json_file.write_text(json.dumps({name: in_percent(summary, 4) for name, summary in results.items()}, indent=1))
        markdown_file.write_text(_markdown_table(results, title))
        plot_error_curves(results, curve_file, title)


def _markdown_table(results: dict[str, dict], title: str) -> str:
    columns = ["mAP@5", "mAP@10", "mAP@20", "AUC@5", "AUC@10", "AUC@20", "precision", "recall", "f_score", "ms_per_pair"]
    lines = [f"### {title}", "", "| method | pairs | failed | " + " | ".join(columns) + " |",
             "| --- | --- | --- | " + " | ".join("---" for _ in columns) + " |"]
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
        lines.append(f"| {name} | {len(summary['errors'])} | {summary.get('failed', '')} | " + " | ".join(cells) + " |")
    lines += ["", "mAP, AUC, precision, recall and F-score in percent; failed: pairs without a pose after the retries; "
              "ms_per_pair is the median time per pair."]
    return "\n".join(lines) + "\n"


def plot_error_curves(results: dict[str, dict], path: Path, title: str) -> None:
    """Share of pairs with pose error below x, for every method, on one plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4), dpi=120)
    grid = torch.linspace(0, 30, 301)
    for name, summary in results.items():
        errors = torch.tensor(summary["errors"])
        ax.plot(grid, (errors[None] < grid[:, None]).float().mean(1) * 100, label=name)
    ax.set_xlabel("pose error (degrees): max(rotation, translation direction)")
    ax.set_ylabel("pairs below (%)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))  # outside the axes: it hides no curve
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn evaluate``; prints the Markdown table and returns 0."""
    parser = argparse.ArgumentParser(prog="kornia-fn evaluate", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("data", type=Path, help="an OANet-format HDF5 file (e.g. a synthetic test split)")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                        help="a kornia_fn checkpoint, or a name of the shipped weights (any, sift), under the "
                             "row name NAME; repeatable")
    parser.add_argument("--pretrained", action="append", default=[], metavar="NAME|PATH",
                        help="as --checkpoint, named by itself (any, sift) or by the file's stem; repeatable")
    parser.add_argument("--baselines", default=",".join(DEFAULT_BASELINES),
                        help=f"estimators on all matches (ratio-*: on the matches Lowe's ratio test at 0.8 keeps), "
                             f"comma-separated, from {','.join(BASELINES)}; '' for none")
    parser.add_argument("--post", default="poselib,usac",
                        help=f"estimators on each network's inliers (NAME+METHOD rows), from {','.join(POSE_METHODS)}")
    parser.add_argument("--protocol", default="strong", choices=sorted(PROTOCOLS),
                        help="robust settings: strong (1 px, 10k iterations, 0.99999) or paper (1e-3, 1k, 0.999)")
    parser.add_argument("--max-pairs", type=positive_int, default=None, help="score only the first pairs of the file")
    parser.add_argument("--batch-size", type=positive_int, default=8, help="pairs per forward pass")
    parser.add_argument("--out", type=Path, default=Path("runs/evaluate"),
                        help="folder of results.json, results.md and pose_error_curve.png")
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an existing report in --out")
    parser.add_argument("--title", default=None, help="title of the table and the plot (default: the file name)")
    add_device_arguments(parser)
    args = parser.parse_args(argv)
    try:
        device, amp = device_and_precision(args)
    except InputError as error:
        raise SystemExit(f"kornia-fn evaluate: {error}") from None
    try:
        report_paths(args.out, args.overwrite)
    except InputError as error:
        parser.error(f"--out: {error}")
    from kornia_fn.pretrained import PRETRAINED_WEIGHTS, pretrained_path

    checkpoints = {}
    labelled = [(item, "--checkpoint") for item in args.checkpoint]
    labelled += [(f"{item if item in PRETRAINED_WEIGHTS else Path(item).stem}={item}", "--pretrained")
                 for item in args.pretrained]
    for item, flag in labelled:
        name, _, path = item.partition("=")
        if not path:
            parser.error(f"--checkpoint takes NAME=PATH, got {item!r}")
        if name in checkpoints:
            parser.error(f"{flag}: two checkpoints named {name!r}; label them with --checkpoint NAME=PATH")
        shipped = path in PRETRAINED_WEIGHTS or path == "shipped"
        checkpoints[name] = pretrained_path(True if path == "shipped" else path) if shipped else Path(path)
    if not args.data.is_file():
        parser.error(f"no data file at {args.data}")
    baselines = [b for b in args.baselines.split(",") if b]
    post = [m for m in args.post.split(",") if m]
    for name in checkpoints:  # a row's name is the checkpoint's, NAME+guided, NAME+METHOD, or a baseline's
        if not name or "+" in name or name in baselines:
            why = "is empty" if not name else "holds '+', which joins a name to its robust step" if "+" in name \
                else "is also a baseline's (its rows would replace one another)"
            parser.error(f"--checkpoint name {name!r} {why}; give another NAME in NAME=PATH")
    if not checkpoints and not baselines:
        parser.error("nothing to evaluate: give --pretrained / --checkpoint or --baselines")
    if "poselib" in baselines + post:
        try:
            import poselib  # noqa: F401
        except ImportError:
            raise SystemExit("kornia-fn evaluate: method 'poselib' needs the `poselib` package (pip install "
                             "'kornia-fn[robust]'), or leave it out of --baselines and --post") from None
    try:
        results = evaluate_file(args.data, checkpoints, baselines, post, args.protocol, args.max_pairs,
                                args.batch_size, device=device, amp=amp)
        write_report(results, args.out, args.title or args.data.name, overwrite=args.overwrite)
    except (InputError, FileNotFoundError, UnreadableFileError) as error:  # a bad file, pair, checkpoint or name
        raise SystemExit(f"kornia-fn evaluate: {error}") from None
    print((args.out / "results.md").read_text())
    return 0
