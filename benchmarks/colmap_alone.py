"""COLMAP's own pipeline on a shared scene as a user of COLMAP alone runs it: pycolmap only (no torch, no kornia_fn),
its SIFT, exhaustive matching and verification, the incremental mapper, the true intrinsics held fixed.

    .venv/bin/python benchmarks/colmap_alone.py --scene temple --work /tmp/colmap_alone

The baseline command of ``benchmarks/reconstruction_wall.py`` (whole-process times); the same steps and options as
``kornia_fn.sfm.mapping.colmap_pipeline``, which ``benchmarks/reconstruction.py`` scores. Prints the registered
images and the seconds per stage.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np
import pycolmap

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
#: scene -> (image folder, its calibration: a Middlebury ``*_par.txt`` or a COLMAP text model's ``cameras.txt``)
SCENES = {"temple": (DATA / "middlebury-temple-sparse-ring", "templeSR_par.txt"),
          "fountain": (DATA / "strecha-fountain-P11" / "images", "../cameras.txt")}
#: COLMAP puts pixel centres at +0.5; the calibrations here have them at integers (kornia_fn.sfm.database).
PIXEL_OFFSET = 0.5


def _intrinsics(folder: Path, calibration: str) -> dict[str, tuple[float, float, float, float]]:
    """``{image name: (fx, fy, cx, cy)}`` with pixel centres at integers."""
    path = (folder / calibration).resolve()
    if path.name.endswith("_par.txt"):
        rows = [line.split() for line in path.read_text().splitlines()[1:] if line.strip()]
        return {row[0]: (float(row[1]), float(row[5]), float(row[3]), float(row[6])) for row in rows}
    cameras = {}
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            camera_id, model, _, _, *params = line.split()
            if model != "PINHOLE":
                raise ValueError(f"{path}: camera {camera_id} is {model}; this baseline reads PINHOLE cameras")
            cameras[camera_id] = tuple(float(p) - (PIXEL_OFFSET if i >= 2 else 0) for i, p in enumerate(params))
    images = {}
    lines = [line for line in (path.parent / "images.txt").read_text().splitlines()
             if line.strip() and not line.startswith("#")]
    for line in lines[::2]:
        fields = line.split()
        images[fields[9]] = cameras[fields[8]]
    return images


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=tuple(SCENES), default="temple")
    parser.add_argument("--work", type=Path, required=True, help="replaced on each run")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    folder, calibration = SCENES[args.scene]
    intrinsics = _intrinsics(folder, calibration)
    if args.work.exists():
        shutil.rmtree(args.work)
    images = args.work / "images"
    images.mkdir(parents=True)
    for name in intrinsics:
        (images / name).symlink_to((folder / name).resolve())
    database = args.work / "database.db"
    seconds = {}
    begin = time.perf_counter()
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = args.threads
    pycolmap.extract_features(str(database), str(images), extraction_options=extraction, device=pycolmap.Device.cpu)
    db = pycolmap.Database.open(str(database))
    for image in db.read_all_images():
        camera = db.read_camera(image.camera_id)
        fx, fy, cx, cy = intrinsics[image.name]
        camera.model = pycolmap.CameraModelId.PINHOLE
        camera.params = np.array([fx, fy, cx + PIXEL_OFFSET, cy + PIXEL_OFFSET])
        camera.has_prior_focal_length = True
        db.update_camera(camera)
    db.close()
    seconds["features"] = time.perf_counter() - begin
    begin = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = args.threads
    pycolmap.match_exhaustive(str(database), matching_options=matching, device=pycolmap.Device.cpu)
    seconds["matching_and_verification"] = time.perf_counter() - begin
    begin = time.perf_counter()
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads, options.random_seed = args.threads, 0
    options.ba_refine_focal_length = options.ba_refine_principal_point = options.ba_refine_extra_params = False
    (args.work / "sparse").mkdir()
    models = pycolmap.incremental_mapping(str(database), str(images), str(args.work / "sparse"), options)
    seconds["mapping"] = time.perf_counter() - begin
    registered = max((model.num_reg_images() for model in models.values()), default=0)
    print(f"{args.scene}: registered {registered} of {len(intrinsics)}; seconds "
          + ", ".join(f"{k} {v:.1f}" for k, v in seconds.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
