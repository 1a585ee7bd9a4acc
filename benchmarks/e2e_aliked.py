"""ALIKED + FNFilter on held-out real pairs before and after end-to-end fine-tuning of ALIKED's descriptor.

    TORCH_HOME=... OMP_NUM_THREADS=1 python benchmarks/e2e_aliked.py \\
        runs/finetune_aliked/lightning_logs/version_0/checkpoints/last.ckpt
    TORCH_HOME=... OMP_NUM_THREADS=1 python benchmarks/e2e_aliked.py CKPT --scene temple   # a report, never tuned on
    TORCH_HOME=... OMP_NUM_THREADS=1 python benchmarks/e2e_aliked.py CKPT --images DIR --calibration MODEL  # any scene

``CKPT`` is a checkpoint of ``kornia-fn fit -c training/configs/finetune_aliked.yaml`` (``FinetuneModule`` with an
ALIKED ``descriptor``). The scene's every pair (the fountain: 11 laser-calibrated views, 55 pairs, as ``kornia-fn
dump --min-angle 0 --max-angle 180`` selects them; the temple: Middlebury's ring) gets ALIKED's keypoints at
``--max-size`` (800 as the project's fountain ALIKED file; at most ``--num-features``), computed once (the frozen
detector) and described twice: ``before``, by the pretrained descriptor (ALIKED's own, to 1e-6), and ``after``, by
the checkpoint's. Both are matched by hard mutual nearest neighbours (:func:`kornia_fn.matching.mutual_nn_matches`,
as the tools match ALIKED) and each gets three rows: PoseLib (1 px) on all mutual matches, ``FNFilter(pretrained=
"any")`` with its default robust step (PoseLib on the network's inliers) and with ``robust=None`` (its own weighted
eight-point, what the fine-tuning differentiates). The ``after`` filters carry the checkpoint's filter weights (the
shipped ``any`` ones where the filter was frozen). Scores: mAP@5 and AUC@5/10/20 of :func:`kornia_fn.metrics.
evaluate_poses`, one torch thread.

Beside them, what the gradient sees: matches per pair, the share of matches the ground truth labels inliers (squared
symmetric epipolar distance below :data:`kornia_fn.geometry.LABEL_THRESHOLD`, the rule of ``pipeline_loss``) and,
at the checkpoint's soft-matcher temperature, the share of mutual matches whose soft expected position lies more than
2 px from the hard partner, the median of that distance, and the training objective on these pairs (the mean
``pipeline_loss`` of the soft matches through the eight-point filter with the checkpoint's loss weights and soft
matcher, as ``fit`` computes it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from kornia_fn import FNFilter
from kornia_fn.geometry import LABEL_THRESHOLD, essential_from_pose, normalize_keypoints, symmetric_epipolar_distance
from kornia_fn.matching import load_aliked, mutual_nn_matches
from kornia_fn.metrics import evaluate_poses, pose_error
from kornia_fn.pipeline import ALIKEDDescriptorHead, MatchAndFilter, SoftMatcher, pipeline_loss
from kornia_fn.ransac import relative_pose_from_pixels
from kornia_fn_training.finetuning import CalibratedPairs

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
#: The held-out scenes: image folder and calibration (the fountain: validation; the temple: test, a report only).
SCENES = {
    "fountain": (SHARED / "strecha-fountain-P11" / "images", SHARED / "strecha-fountain-P11"),
    "temple": (SHARED / "middlebury-temple-sparse-ring", SHARED / "middlebury-temple-sparse-ring" / "templeSR_par.txt"),
}
#: A soft position this far from the hard partner, pixels, counts as "far" in the diagnostics.
FAR_PX = 2.0


def load_checkpoint_parts(path: Path) -> tuple[ALIKEDDescriptorHead, dict[str, torch.Tensor], dict]:
    """The checkpoint's ALIKED descriptor head, its filter network's state dict and its hyper-parameters."""
    checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    hparams = dict(checkpoint["hyper_parameters"])
    if hparams.get("descriptor", "head") == "head":
        raise SystemExit(f"{path}: not an ALIKED fine-tuning checkpoint (descriptor: head)")
    state = checkpoint["state_dict"]
    head = ALIKEDDescriptorHead(load_aliked(hparams["descriptor"]))
    head.load_state_dict({k[len("pipeline.descriptor."):]: v for k, v in state.items()
                          if k.startswith("pipeline.descriptor.")})
    filter_state = {k[len("pipeline.fn_filter.model."):]: v for k, v in state.items()
                    if k.startswith("pipeline.fn_filter.model.")}
    return head.eval(), filter_state, hparams


def filters(filter_state: dict[str, torch.Tensor] | None) -> dict[str, FNFilter]:
    """``FNFilter(pretrained="any")`` with the default robust step and with ``robust=None``, with ``filter_state``'s
    network weights when given."""
    out = {"FNFilter any + PoseLib": FNFilter(pretrained="any"),
           "FNFilter any, eight-point": FNFilter(pretrained="any", robust=None)}
    for fn in out.values():
        if filter_state:
            fn.model.load_state_dict(filter_state)
        fn.eval()
    return out


def evaluate(pairs: CalibratedPairs, head: ALIKEDDescriptorHead, fns: dict[str, FNFilter], temperature: float,
             loss_weights: tuple[float, float] = (1.0, 0.1), mutual_only: bool = True
             ) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """Pose errors per row over every pair, and the diagnostics of the matches."""
    rows = ["PoseLib all mutual", *fns]
    errors: dict[str, list[torch.Tensor]] = {row: [] for row in rows}
    counts, inliers, far, distances, losses = [], [], [], [], []
    soft_matcher = SoftMatcher(temperature, mutual_only=True)
    pipeline = MatchAndFilter(fns["FNFilter any, eight-point"], head, SoftMatcher(temperature, mutual_only),
                              freeze_filter=True).eval()
    with torch.inference_mode():
        descriptors = {name: head(*pairs.view(name)[::2]) for name in pairs.cameras}
        for index in range(len(pairs)):
            item = pairs[index]
            a, b = item["names"]
            kp0, kp1, K0, K1 = item["keypoints0"], item["keypoints1"], item["K0"][None], item["K1"][None]
            m = mutual_nn_matches(kp0, descriptors[a], kp1, descriptors[b])
            R, t = item["R"][None].double(), item["t"][None].double()
            fit = relative_pose_from_pixels(m["keypoints0"][None].double(), m["keypoints1"][None].double(),
                                            K0.double(), K1.double(), "poselib")
            errors["PoseLib all mutual"].append(pose_error(fit.R.double(), fit.t.double(), R, t))
            for row, fn in fns.items():
                out = fn({"keypoints0": m["keypoints0"], "keypoints1": m["keypoints1"],
                          "batch_indexes": m["batch_indexes"], "K0": K0, "K1": K1})
                errors[row].append(pose_error(out["R"].double(), out["t"].double(), R, t))
            x0 = normalize_keypoints(m["keypoints0"][None].double(), K0.double())
            x1 = normalize_keypoints(m["keypoints1"][None].double(), K1.double())
            residual = symmetric_epipolar_distance(x0, x1, essential_from_pose(R, t))[0]
            counts.append(len(residual))
            inliers.append(float((residual < LABEL_THRESHOLD).double().mean()) if len(residual) else 0.0)
            soft = soft_matcher(descriptors[a], descriptors[b], kp1)
            hard = kp1[(descriptors[a][soft["index0"]] @ descriptors[b].T).argmax(dim=1)]
            distance = (soft["keypoints1"] - hard).norm(dim=1)
            distances.append(distance)
            far.append(float((distance > FAR_PX).double().mean()) if len(distance) else 0.0)
            out = pipeline([pairs.view(a)[0]], [pairs.view(b)[0]], [kp0], [kp1], K0, K1)
            losses.append(float(pipeline_loss(out, K0, K1, item["R"][None], item["t"][None], *loss_weights)[0]))
    distance = torch.cat(distances)
    diagnostics = {"matches": sum(counts) / len(counts), "inlier share": sum(inliers) / len(inliers),
                   f"soft > {FAR_PX:g} px": sum(far) / len(far),
                   "median soft-hard px": float(distance.median()) if distance.numel() else float("nan"),
                   "training loss": sum(losses) / len(losses)}
    return {row: torch.cat(e) for row, e in errors.items()}, diagnostics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path, help="a FinetuneModule checkpoint with an ALIKED descriptor")
    parser.add_argument("--scene", choices=sorted(SCENES), default="fountain")
    parser.add_argument("--images", default=None, help="another scene's image folder instead (with --calibration)")
    parser.add_argument("--calibration", default=None, help="its COLMAP model or Middlebury par file")
    parser.add_argument("--max-size", type=int, default=800, help="longest image side (train at the same)")
    parser.add_argument("--num-features", type=int, default=2000, help="ALIKED's keypoints per image, at most")
    parser.add_argument("--temperature", type=float, default=None,
                        help="the diagnostics' soft-matcher temperature (default: the checkpoint's)")
    parser.add_argument("--cache-dir", default=None, help="keep ALIKED's samples of the images here (as fit does)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    head, filter_state, hparams = load_checkpoint_parts(args.checkpoint)
    if (args.images is None) != (args.calibration is None):
        parser.error("give --images and --calibration together")
    images, calibration = (args.images, args.calibration) if args.images else SCENES[args.scene]
    scene = Path(images).name if args.images else args.scene
    pairs = CalibratedPairs(str(images), str(calibration), min_angle=0, max_angle=180, max_size=args.max_size,
                            num_features=args.num_features, features=hparams["descriptor"], cache_dir=args.cache_dir)
    temperature = args.temperature if args.temperature is not None else hparams.get("temperature", 0.05)
    pretrained = ALIKEDDescriptorHead(load_aliked(hparams["descriptor"])).eval()
    weights = (hparams.get("essential_weight", 1.0), hparams.get("classification_weight", 0.1))
    mutual_only = hparams.get("mutual_only", False)
    results = {"before": evaluate(pairs, pretrained, filters(None), temperature, weights, mutual_only),
               "after": evaluate(pairs, head, filters(filter_state), temperature, weights, mutual_only)}
    print(f"{scene}: {len(pairs)} pairs, {hparams['descriptor']} at --max-size {args.max_size}, at most "
          f"{args.num_features} keypoints; checkpoint {args.checkpoint}\n")
    print("| descriptor | method | pairs | mAP@5 | AUC@5 | AUC@10 | AUC@20 |\n|---|---|---|---|---|---|---|")
    for when, (errors, _) in results.items():
        for row, e in errors.items():
            s = evaluate_poses(e)
            print(f"| {when} | {row} | {e.numel()} | " + " | ".join(
                f"{100 * s[k]:.1f}" for k in ("mAP@5", "AUC@5", "AUC@10", "AUC@20")) + " |")
    keys = list(results["before"][1])
    print(f"\nmutual matches (soft matcher at temperature {temperature:g})\n")
    print("| descriptor | " + " | ".join(keys) + " |\n" + "|---" * (len(keys) + 1) + "|")
    for when, (_, diagnostics) in results.items():
        print(f"| {when} | " + " | ".join(f"{diagnostics[k]:.3f}" for k in keys) + " |")


if __name__ == "__main__":
    main()
