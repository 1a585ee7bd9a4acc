"""How good the labels of ``kornia-fn label`` are: a scene's pairs against its true cameras.

Run ``kornia-fn label`` on a folder without ground truth first (no ``--max-size``: the truth's intrinsics must be
those of the image files), then::

    python benchmarks/experiments/label_quality.py OUT/scenes/SCENE --truth TRUTH [--json FILE]

``TRUTH`` is a COLMAP model folder or a Middlebury ``*_par.txt`` (anything ``kornia-fn reconstruct --calib``
reads). Prints, over the scene's pairs, the median / mean / largest rotation and translation errors of the model's
relative poses (degrees) and the share of matches whose label (squared symmetric epipolar distance < 1e-4) differs
between the model's cameras and the true ones (docs/data.md, "Labels from reconstructions").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from kornia_fn.tools.common import read_cameras
from kornia_fn.tools.label import label_quality


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene", type=Path, help="OUT/scenes/SCENE of a kornia-fn label run")
    parser.add_argument("--truth", type=Path, required=True, help="true cameras: a COLMAP model or a *_par.txt")
    parser.add_argument("--json", type=Path, help="also write every pair's numbers here")
    args = parser.parse_args()
    records = json.loads((args.scene / "pairs.json").read_text())
    settings = json.loads((args.scene.parents[1] / "label.json").read_text())["settings"]
    if settings["max_size"] is not None:
        raise SystemExit(f"{args.scene} was labelled with --max-size {settings['max_size']}: the truth's intrinsics "
                         "are of the image files as they are; label without --max-size")
    quality = label_quality(args.scene / "pairs.hdf5", records["pairs"], read_cameras(args.truth, "--truth"))
    print(f"{len(quality['pairs'])} pairs of {args.scene}")
    for key in ("rotation_deg", "translation_deg", "pose_deg", "label_flips"):
        values = quality[key]
        scale, unit = (100.0, "%") if key == "label_flips" else (1.0, " deg")
        print(f"{key:16s} median {values['median'] * scale:.3f}{unit}  mean {values['mean'] * scale:.3f}{unit}  "
              f"max {values['max'] * scale:.3f}{unit}")
    inliers = sum(row["inliers_model"] for row in quality["pairs"]), sum(row["inliers_truth"] for row in quality["pairs"])
    print(f"inlier labels    model {inliers[0]}, truth {inliers[1]}")
    if args.json is not None:
        args.json.write_text(json.dumps(quality, indent=1) + "\n")


if __name__ == "__main__":
    main()
