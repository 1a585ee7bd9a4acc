"""The ``kornia-fn`` command.

- ``kornia-fn fit | validate | test | predict -c CONFIG``: Lightning's CLI (:class:`lightning.pytorch.cli.LightningCLI`)
  on :class:`training.module.FNNetModule` (or :class:`training.finetune.FinetuneModule`) and the datamodules of
  :mod:`training.data` (or :class:`training.finetune.ImagePairsDataModule`), named by ``class_path`` in the config.
- ``kornia-fn generate``: write synthetic pairs in OANet's HDF5 layout.
- ``kornia-fn export``: a Lightning checkpoint to a ``kornia_fn`` checkpoint that ``FNFilter(pretrained=...)`` loads.
- ``kornia-fn match IMG0 IMG1``: two images in, FNFilter's relative pose out (JSON; ``--out`` draws the inliers).
- ``kornia-fn dump``: a folder of calibrated images (Middlebury ``*_par.txt`` or COLMAP text) to OANet's HDF5.
- ``kornia-fn evaluate``: checkpoints and robust estimators side by side on one OANet-format file.
- ``kornia-fn demo``: run FNFilter on synthetic pairs and print what it found.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable, Optional, Sequence

__all__ = ["main"]


def _lightning_cli(argv: Optional[Sequence[str]]) -> None:
    import lightning as L
    from lightning.pytorch.cli import LightningCLI

    import training.data  # noqa: F401  (the classes the configs name)
    import training.finetune  # noqa: F401
    import training.module  # noqa: F401

    LightningCLI(
        L.LightningModule,
        L.LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        args=None if argv is None else list(argv),
        auto_configure_optimizers=False,
    )


def _generate(argv: Sequence[str]) -> None:
    from training.synthetic import main as synthetic_main

    raise SystemExit(synthetic_main(list(argv)))


def _export(argv: Sequence[str]) -> None:
    parser = argparse.ArgumentParser(prog="kornia-fn export", description=_export.__doc__)
    parser.add_argument("checkpoint", type=Path, help="a checkpoint written by `kornia-fn fit`")
    parser.add_argument("output", type=Path, help="the kornia_fn checkpoint to write")
    parser.add_argument("--half", action="store_true", help="store the weights in float16")
    args = parser.parse_args(argv)
    export_lightning_checkpoint(args.checkpoint, args.output, half=args.half)
    print(f"wrote {args.output}")


def export_lightning_checkpoint(checkpoint: Path, output: Path, half: bool = False, **meta: object) -> None:
    """Convert a ``kornia-fn fit`` checkpoint (the user's own, trusted file) into a ``kornia_fn`` checkpoint."""
    from kornia_fn.pretrained import save_checkpoint
    from training.module import FNNetModule

    if not checkpoint.is_file():
        raise SystemExit(f"kornia-fn export: no checkpoint at {checkpoint}")
    module = FNNetModule.load_from_checkpoint(checkpoint, map_location="cpu", weights_only=False)
    hparams = json.loads(json.dumps(dict(module.hparams), default=str))
    save_checkpoint(output, module.net, side_info=module.filter_side_info(), half=half,
                    source=str(checkpoint), hparams=hparams, **meta)


def _demo(argv: Sequence[str]) -> None:
    """Run FNFilter on fresh synthetic pairs: its pose alone and with RANSAC on its inliers, beside RANSAC on all."""
    parser = argparse.ArgumentParser(prog="kornia-fn demo", description=_demo.__doc__)
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--correspondences", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--pretrained", default="true", help="'true' (shipped weights), 'false' or a checkpoint path")
    args = parser.parse_args(argv)
    import torch

    from kornia_fn import FNFilter
    from kornia_fn.metrics import evaluate_poses, pose_error
    from kornia_fn.pretrained import SHIPPED_WEIGHTS
    from kornia_fn.robust import robust_pose
    import tempfile

    from kornia.geometry.conversions import denormalize_points_with_intrinsics

    from training.data import OANetPairs
    from training.synthetic import SyntheticConfig, generate_synthetic_split

    pretrained: object = {"true": True, "false": False}.get(args.pretrained.lower(), args.pretrained)
    if pretrained is True and not SHIPPED_WEIGHTS.is_file():
        print("no shipped weights in this build: running with random weights", file=sys.stderr)
        pretrained = False
    fn = FNFilter(pretrained=pretrained, **({} if pretrained else {"side_info": ("ratio", "mutual")})).eval()
    rows = []
    errors_fn, errors_fn_ransac, errors_ransac = [], [], []
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "demo.hdf5"
        generate_synthetic_split(path, args.pairs, SyntheticConfig(num_correspondences=args.correspondences),
                                 seed=args.seed, progress=False)
        for pair in OANetPairs(path):
            xs, K0, K1 = pair["xs"][None], pair["K0"][None], pair["K1"][None]
            kp0 = denormalize_points_with_intrinsics(xs[..., :2], K0[:, None])
            kp1 = denormalize_points_with_intrinsics(xs[..., 2:], K1[:, None])
            side = {"ratio": pair["side"][None, :, 0], "mutual": pair["side"][None, :, 1]}
            with torch.inference_mode():
                out = fn(kp0, kp1, K0, K1, **{k: v for k, v in side.items() if k in fn.side_info})
            R_gt, t_gt, labels = pair["R"][None], pair["t"][None], pair["labels"]
            err_fn = pose_error(out["R"], out["t"], R_gt, t_gt)
            R, t, _, _ = robust_pose(xs[..., :2], xs[..., 2:], method="ransac")
            err_ransac = pose_error(R, t, R_gt, t_gt)
            R, t, _, _ = robust_pose(xs[..., :2], xs[..., 2:], out["inliers"], method="ransac")
            err_fn_ransac = pose_error(R, t, R_gt, t_gt)
            errors_fn.append(err_fn)
            errors_fn_ransac.append(err_fn_ransac)
            errors_ransac.append(err_ransac)
            inliers = out["inliers"][0]
            rows.append({
                "pair": len(rows), "matches": int(labels.numel()), "true_inliers": int(labels.sum()),
                "kept": int(inliers.sum()), "kept_true": int((inliers & labels).sum()),
                "pose_error_fn_deg": round(float(err_fn), 2),
                "pose_error_fn_ransac_deg": round(float(err_fn_ransac), 2),
                "pose_error_ransac_all_deg": round(float(err_ransac), 2),
            })
    for row in rows:
        print(json.dumps(row))
    summary = {
        "weights": str(SHIPPED_WEIGHTS if pretrained is True else pretrained),
        "fn_net": {k: round(v, 3) for k, v in evaluate_poses(torch.cat(errors_fn)).items()},
        "fn_net+ransac": {k: round(v, 3) for k, v in evaluate_poses(torch.cat(errors_fn_ransac)).items()},
        "ransac_all_matches": {k: round(v, 3) for k, v in evaluate_poses(torch.cat(errors_ransac)).items()},
    }
    print(json.dumps(summary, indent=2))


def _evaluate(argv: Sequence[str]) -> None:
    from training.evaluate import main as evaluate_main

    raise SystemExit(evaluate_main(list(argv)))


def _match(argv: Sequence[str]) -> None:
    from training.match import main as match_main

    raise SystemExit(match_main(list(argv)))


def _dump(argv: Sequence[str]) -> None:
    from training.dump import main as dump_main

    raise SystemExit(dump_main(list(argv)))


TOOLS: dict[str, Callable[[Sequence[str]], None]] = {
    "match": _match,
    "dump": _dump,
    "generate": _generate,
    "export": _export,
    "demo": _demo,
    "evaluate": _evaluate,
}


def main(argv: Optional[Sequence[str]] = None) -> None:
    """Entry point of the ``kornia-fn`` console script."""
    explicit = argv is not None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in TOOLS:
        TOOLS[argv[0]](argv[1:])
        return
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        if not argv:
            return
    _lightning_cli(argv if explicit else None)


if __name__ == "__main__":
    main()
