"""FNFilter's own pose against PoseLib on its inliers and the baselines on all matches, per pair and in total.

    kornia-fn dump --images ../shared/data/strecha-fountain-P11/images --colmap ../shared/data/strecha-fountain-P11 \
        --min-angle 0 --max-angle 180 --out fountain.hdf5
    OMP_NUM_THREADS=1 python benchmarks/real_pose.py fountain.hdf5
    OMP_NUM_THREADS=1 python benchmarks/real_pose.py --synthetic 30 --cache ~/.cache/kornia_fn/benchmarks
    OMP_NUM_THREADS=1 python benchmarks/real_pose.py fountain.hdf5 --no-baselines --totals-only
    OMP_NUM_THREADS=1 python benchmarks/real_pose.py fountain.hdf5 --no-baselines --totals-only --candidate ft=fn.pt

Every pair of an OANet file (OpenCV SIFT 2000, nearest neighbour, Lowe ratio and mutual flag kept, as `kornia-fn
dump` writes them), or of the synthetic validation split (seed 1000, generated once into ``--cache``), goes through
``FNFilter`` as a user calls it (pixel keypoints, ``K0``, ``K1``, ``ratio``, ``mutual``; the default robust step):
``pretrained=True`` (both shipped networks; this dict carries ``ratio`` and ``mutual``, so the ``sift`` weights
run), ``"any"`` and ``"sift"``. Rows: each filter's own pose; PoseLib (1 px) on the same forward's network inliers;
with ``--guided``, ``any`` and ``sift`` with ``robust="guided"``; the practitioner's SIFT baseline, PoseLib on the
matches Lowe's ratio test keeps (0.8, or each of ``--ratios``), without and with the mutual check; PoseLib on all
matches; OpenCV MAGSAC++ at its
defaults (1 px, confidence 0.999, 1,000 iterations) and at the strong setting (1 px, 0.99999, 10,000); beside them
the paper's protocol (1e-3 normalized, 0.999, 1,000): RANSAC on the default filter's inliers, RANSAC and MAGSAC++ on
all matches. Prints the
weights and robust step each filter ran, the pose error per pair (degrees), mAP / AUC at 5, 10, 20 degrees and the
failed pairs per method (kornia_fn.metrics), one torch and OpenCV thread. ``--candidate NAME=PATH`` adds a weights
file (``kornia-fn export``'s) as it would run shipped in place of the shipped weights of its side inputs (a
fine-tuning candidate): ``pretrained=True`` with its ``sift`` network replaced for a file with ratio and mutual,
``pretrained="any"`` with its network replaced for one of coordinates only; same robust step, same ranked search.
With ``--candidate-search-all`` each candidate also runs as ``NAME/all``: PoseLib searching every network inlier
(``poselib_top_matches=None``, as the ``kornia-fn`` tools run) instead of the ranked search.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Callable, Optional

import torch

from kornia_fn import FNFilter
from kornia_fn.data.augment import roll_views
from kornia_fn.data.oanet import OANetPairs
from kornia_fn.errors import InputError
from kornia_fn.data.synthetic import generate_synthetic_split
from kornia_fn.metrics import evaluate_poses, pose_error, rotation_angle
from kornia_fn.pretrained import load_checkpoint
from kornia_fn.ransac import LOWE_RATIO, RobustSettings, ratio_test_mask, relative_pose_from_pixels

#: OpenCV's own defaults of findEssentialMat (threshold 1 px, prob 0.999, maxIters 1000).
OPENCV_DEFAULTS = RobustSettings(1.0, "px", 0.999, 1000)
#: The synthetic validation split's seed (the one tune_guided.py and guided_speed.py use).
VALIDATION_SEED = 1000
#: The filters by row name and their ``pretrained``: the default (both networks) and each shipped one.
WEIGHTS = {"default": True, "any": "any", "sift": "sift"}


def synthetic_validation(pairs: int, cache: Path) -> Path:
    """The first ``pairs`` pairs of the synthetic validation split, generated into ``cache`` once."""
    path = cache / f"synthetic-val-{pairs}-seed{VALIDATION_SEED}.hdf5"
    if not path.exists():
        cache.mkdir(parents=True, exist_ok=True)
        generate_synthetic_split(path, pairs, seed=VALIDATION_SEED, progress=False)
    return path


def candidate_filter(path: Path) -> FNFilter:
    """The default filter with the weights file at ``path`` in place of the shipped weights of the same side inputs.

    Args:
        path: a weights file of ``kornia-fn export`` (or :func:`kornia_fn.pretrained.save_checkpoint`).

    Returns:
        ``FNFilter(pretrained=True)`` with its ``sift`` network's weights replaced (a file with side inputs ratio and
        mutual), or ``FNFilter(pretrained="any")`` with its network's replaced (coordinates only): the filter a user
        would get with the file shipped, so the same robust step and ranked search run.

    Raises:
        InputError: the file's side inputs or network settings are not those of a shipped network.
    """
    model, side_info = load_checkpoint(path)
    fn = FNFilter(pretrained=True)
    if tuple(side_info) == tuple(fn.side_model_info):
        target = fn.side_model
    elif not side_info:
        fn = FNFilter(pretrained="any")
        target = fn.model
    else:
        raise InputError(f"--candidate {path}: side inputs {list(side_info)} are neither the sift weights' "
                         f"{list(fn.side_model_info)} nor none (any)")
    differences = [key for key, value in dict(model.config).items() if dict(target.config).get(key) != value]
    if differences:
        raise InputError(f"--candidate {path}: network settings {differences} differ from the shipped weights' "
                         "of the same side inputs; fine-tune the shipped network's shape")
    target.load_state_dict(model.state_dict())
    return fn.eval()


def load_pairs(path: Path, max_pairs: Optional[int] = None, roll_deg: float = 0.0,
               roll0_deg: float = 0.0) -> list[dict[str, torch.Tensor]]:
    """Every pair as FNFilter's input dict (float32 pixel keypoints ``(1, N, 2)``, ``K0``, ``K1`` ``(1, 3, 3)``,
    ``ratio``, ``mutual`` ``(1, N)``) plus the ground truth ``R``, ``t``, the normalized ``xs`` (float64) and the
    inlier ``labels``; with ``roll_deg`` (``roll0_deg``), camera 1 (camera 0) rolled about its optical axis by that
    angle (its image turned about the principal point; :func:`kornia_fn.data.augment.roll_views`)."""
    pairs = []
    for pair in OANetPairs(path, side_info=("ratios", "mutuals"), max_pairs=max_pairs):
        K0, K1 = pair["K0"].double(), pair["K1"].double()
        xs = pair["xs"].double()
        if roll_deg or roll0_deg:
            xs, R, t = roll_views(xs[None], pair["R"][None].double(), pair["t"][None].double(),
                                  torch.tensor([math.radians(roll0_deg)], dtype=torch.float64),
                                  torch.tensor([math.radians(roll_deg)], dtype=torch.float64))
            pair = {**pair, "R": R[0], "t": t[0]}
            xs = xs[0]
        kp0 = xs[:, :2] @ K0[:2, :2].T + K0[:2, 2]
        kp1 = xs[:, 2:] @ K1[:2, :2].T + K1[:2, 2]
        pairs.append({"keypoints0": kp0[None].float(), "keypoints1": kp1[None].float(), "K0": K0[None].float(),
                      "K1": K1[None].float(), "ratio": pair["side"][None, :, 0], "mutual": pair["side"][None, :, 1],
                      "R": pair["R"][None].double(), "t": pair["t"][None].double(), "xs": xs[None],
                      "labels": pair["labels"][None], "index": pair["index"]})
    return pairs


def baseline(pair: dict, method: str, protocol="strong", mask: Optional[torch.Tensor] = None, **options):
    """A :func:`kornia_fn.ransac.relative_pose_from_pixels` fit of one pair (float64 pixels)."""
    return relative_pose_from_pixels(pair["keypoints0"].double(), pair["keypoints1"].double(), pair["K0"].double(),
                                     pair["K1"].double(), method, mask, protocol=protocol, **options)


def ratio_rows(ratios: tuple[float, ...] = (LOWE_RATIO,)) -> dict[str, Callable[[dict, dict], tuple]]:
    """The classical SIFT baseline by row name: PoseLib on the matches Lowe's ratio test keeps at each ratio, without
    and with the mutual check (:func:`kornia_fn.ransac.ratio_test_mask`)."""
    rows: dict[str, Callable[[dict, dict], tuple]] = {}
    for ratio in ratios:
        rows[f"ratio {ratio:g} + PoseLib"] = lambda pair, out, ratio=ratio: _pose(
            baseline(pair, "poselib", mask=ratio_test_mask(pair["ratio"], max_ratio=ratio)))
        rows[f"ratio {ratio:g} + mutual + PoseLib"] = lambda pair, out, ratio=ratio: _pose(
            baseline(pair, "poselib", mask=ratio_test_mask(pair["ratio"], pair["mutual"], max_ratio=ratio)))
    return rows


def methods(filters: dict[str, FNFilter], baselines: bool = True, ratios: tuple[float, ...] = (LOWE_RATIO,)
            ) -> dict[str, Callable[[dict, dict], tuple]]:
    """``fit(pair, forwards) -> (R, t, valid)`` by row name; ``forwards[name]`` is that filter's output on the pair."""
    rows: dict[str, Callable[[dict, dict], tuple]] = {}
    for name in filters:
        rows[f"FNFilter {name} (own pose)"] = lambda pair, out, name=name: (out[name]["R"], out[name]["t"],
                                                                             out[name]["valid"])
        if filters[name].robust_rule != "guided":
            rows[f"{name} inliers + PoseLib"] = lambda pair, out, name=name: _pose(
                baseline(pair, "poselib", mask=out[name]["network_inliers"]))
    if not baselines:
        return rows
    rows.update(ratio_rows(ratios))
    rows["PoseLib all"] = lambda pair, out: _pose(baseline(pair, "poselib"))
    rows["MAGSAC++ all, OpenCV defaults"] = lambda pair, out: _pose(baseline(pair, "magsac", OPENCV_DEFAULTS))
    rows["MAGSAC++ all, strong"] = lambda pair, out: _pose(baseline(pair, "magsac"))
    # the paper's protocol (1e-3 normalized, 1,000 iterations, 0.999), beside the strong rows: OANet's RANSAC on the
    # default filter's inliers, and RANSAC / MAGSAC++ on all matches
    rows["default inliers + RANSAC, paper protocol"] = lambda pair, out: _pose(
        baseline(pair, "ransac", "paper", mask=out["default"]["network_inliers"]))
    rows["RANSAC all, paper protocol"] = lambda pair, out: _pose(baseline(pair, "ransac", "paper"))
    rows["MAGSAC++ all, paper protocol"] = lambda pair, out: _pose(baseline(pair, "magsac", "paper"))
    return rows


def _pose(fit) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return fit.R, fit.t, fit.valid


def run(pairs: list[dict], filters: dict[str, FNFilter], baselines: bool = True,
        ratios: tuple[float, ...] = (LOWE_RATIO,)) -> tuple[dict[str, torch.Tensor], dict[str, int], dict[str, list]]:
    """Pose errors ``(P,)`` in degrees and failed pairs per row and, per filter, the forward outputs of every pair."""
    rows = methods(filters, baselines, ratios)
    errors: dict[str, list[torch.Tensor]] = {name: [] for name in rows}
    failed = dict.fromkeys(rows, 0)
    outputs: dict[str, list] = {name: [] for name in filters}
    with torch.inference_mode():
        for pair in pairs:
            out = {name: fn(pair) for name, fn in filters.items()}
            for name in filters:
                outputs[name].append(out[name])
            for name, fit in rows.items():
                R, t, valid = fit(pair, out)
                errors[name].append(pose_error(R.double(), t.double(), pair["R"], pair["t"]))
                failed[name] += int((~valid).sum())
    return {name: torch.cat(e) for name, e in errors.items()}, failed, outputs


def totals_table(errors: dict[str, torch.Tensor], failed: dict[str, int]) -> str:
    lines = ["| method | pairs | failed | mAP@5 | mAP@10 | mAP@20 | AUC@5 | AUC@10 | AUC@20 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, e in errors.items():
        s = evaluate_poses(e)
        scores = " | ".join(f"{100 * float(s[k]):.1f}" for k in ("mAP@5", "mAP@10", "mAP@20", "AUC@5", "AUC@10",
                                                                   "AUC@20"))
        lines.append(f"| {name} | {e.numel()} | {failed[name]} | {scores} |")
    return "\n".join(lines)


def per_pair_table(errors: dict[str, torch.Tensor], pairs: list[dict]) -> str:
    names = list(errors)
    lines = ["| pair | rotation | inlier ratio | " + " | ".join(names) + " |", "|---" * (len(names) + 3) + "|"]
    for i, pair in enumerate(pairs):
        ratio = float(pair["labels"].double().mean())
        lines.append(f"| {pair['index']} | {float(rotation_angle(pair['R'])[0]):.0f} | {100 * ratio:.0f} % | "
                     + " | ".join(f"{float(errors[n][i]):.2f}" for n in names) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", nargs="?", type=Path, help="an OANet file (e.g. the fountain's `kornia-fn dump`)")
    parser.add_argument("--synthetic", type=int, default=None, metavar="PAIRS",
                        help="use the first PAIRS pairs of the synthetic validation split instead")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "kornia_fn" / "benchmarks", help="where the split is kept")
    parser.add_argument("--max-pairs", type=int, default=None, help="only the first pairs of PATH")
    parser.add_argument("--roll", type=float, default=0.0, metavar="DEG",
                        help="camera 1 rolled about its optical axis by DEG degrees (its image turned)")
    parser.add_argument("--roll0", type=float, default=0.0, metavar="DEG",
                        help="camera 0 rolled by DEG degrees (with --roll the same: both images turned alike, "
                             "as portrait photos or a ring shot with the camera on its side)")
    parser.add_argument("--totals-only", action="store_true", help="no per-pair table")
    parser.add_argument("--no-baselines", action="store_true", help="only the rows of the network's inliers")
    parser.add_argument("--guided", action="store_true", help="also any / sift with robust='guided'")
    parser.add_argument("--ratios", type=float, nargs="+", default=[LOWE_RATIO], metavar="RATIO",
                        help="Lowe ratios of the ratio-test + PoseLib rows (each without and with the mutual check)")
    parser.add_argument("--candidate", nargs="+", default=[], metavar="NAME=PATH",
                        help="also these weights files, each as it would run shipped (candidate_filter)")
    parser.add_argument("--candidate-search-all", action="store_true",
                        help="also each candidate with PoseLib searching every network inlier (row NAME/all)")
    args = parser.parse_args()
    if (args.path is None) == (args.synthetic is None):
        parser.error("give PATH or --synthetic PAIRS (one of them)")
    torch.set_num_threads(1)
    import cv2

    cv2.setNumThreads(1)
    path = args.path if args.path is not None else synthetic_validation(args.synthetic, args.cache)
    pairs = load_pairs(path, args.max_pairs, args.roll, args.roll0)
    filters = {name: FNFilter(pretrained=pretrained) for name, pretrained in WEIGHTS.items()}
    for spec in args.candidate:
        name, sep, file = spec.partition("=")
        if not sep or not name or not file or name in filters:
            parser.error(f"--candidate {spec!r}: give NAME=PATH, a name not in {sorted(filters)}")
        filters[name] = candidate_filter(Path(file))
        if args.candidate_search_all:
            filters[f"{name}/all"] = candidate_filter(Path(file))
            filters[f"{name}/all"].robust = dataclasses.replace(filters[name].robust, poselib_top_matches=None)
    if args.guided:
        filters.update({f"{name} guided": FNFilter(pretrained=name, robust="guided") for name in ("any", "sift")})
    errors, failed, _ = run(pairs, filters, not args.no_baselines, tuple(args.ratios))
    ran = {name: (fn.last_weights, fn.last_robust) for name, fn in filters.items()}
    rolled = "".join(f", camera {i} rolled {deg:g} deg" for i, deg in ((0, args.roll0), (1, args.roll)) if deg)
    print(f"{path.name}: {len(pairs)} pairs{rolled}; weights and robust step each filter ran: {ran}\n")
    if not args.totals_only:
        print("pose error per pair (degrees; rotation: the true one; inlier ratio: share of matches the file labels "
              "inliers)\n")
        print(per_pair_table(errors, pairs) + "\n")
    print(totals_table(errors, failed))


if __name__ == "__main__":
    main()
