r"""COLMAP's mappers on a database: :func:`pycolmap.incremental_mapping` or :func:`pycolmap.global_mapping`.

:func:`run_mapper` runs one of :data:`MAPPERS` on a database written by
:class:`~kornia_fn.sfm.database.ColmapDatabase` (or COLMAP's own), keeps the largest model, writes it as a binary
COLMAP model, and :func:`model_summary` reports it (registered images, points, mean track length, mean reprojection
error). With ``fixed_intrinsics`` (true intrinsics given) bundle adjustment refines no focal length, principal
point or distortion. :func:`colmap_pipeline` is COLMAP's own pipeline end to end, the baseline.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Collection
from pathlib import Path
from typing import Any, Callable, Optional, Union

from .database import import_pycolmap

__all__ = ["FORWARD_MOTION_RETRY", "MAPPERS", "colmap_pipeline", "deregister_bogus_cameras", "model_summary", "run_mapper"]

PathLike = Union[str, os.PathLike]

#: The mappers: COLMAP's incremental one, and its global one (GLOMAP, in pycolmap 4).
MAPPERS = ("incremental", "global")

#: The incremental mapper's second try where its first makes no model. COLMAP's initial pair needs a translation
#: off the viewing direction (``init_max_forward_motion`` 0.95) and a triangulation angle (16 deg); its two
#: relaxations halve the inlier count and the angle (to 25 and 4 deg) but keep that bound, so a collection walked
#: towards its subject (lund: every pair's |t_z| / |t| >= 0.99) makes no model at all, with COLMAP's own matches
#: too. The second try lifts the bound and starts from 4 deg (docs/sfm.md, "Forward motion").
FORWARD_MOTION_RETRY = {"init_max_forward_motion": 1.0, "init_min_tri_angle": 4.0}


def _incremental_options(pycolmap: Any, fixed_intrinsics: bool, num_threads: int, seed: int,
                         refine_principal_point: bool = False) -> Any:
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = num_threads
    options.random_seed = seed
    options.ba_refine_principal_point = refine_principal_point
    if fixed_intrinsics:
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
    return options


def _global_options(pycolmap: Any, fixed_intrinsics: bool, num_threads: int, seed: int,
                    refine_principal_point: bool = False) -> Any:
    options = pycolmap.GlobalPipelineOptions()
    options.num_threads = num_threads
    options.random_seed = seed
    options.mapper.bundle_adjustment.refine_principal_point = refine_principal_point
    if fixed_intrinsics:
        ba = options.mapper.bundle_adjustment
        ba.refine_focal_length = False
        ba.refine_principal_point = False
        ba.refine_extra_params = False
    return options


def run_mapper(database: PathLike, images: PathLike, out: PathLike, mapper: str = "incremental",
               fixed_intrinsics: bool = True, num_threads: int = -1, seed: int = 0,
               image_names: Optional[Collection[str]] = None, refine_principal_point: bool = False,
               forward_motion_retry: bool = True, note: Optional[Callable[[str], None]] = None) -> Optional[Any]:
    r"""A reconstruction from a COLMAP database: the largest model, written to ``out`` as a binary model.

    Args:
        database: the database file.
        images: the image folder (the names in the database are relative to it).
        out: the model folder to write (``cameras.bin``, ``images.bin``, ``points3D.bin``); COLMAP's other models,
            if any, go to ``out/models/<index>``.
        mapper: one of :data:`MAPPERS`.
        fixed_intrinsics: keep the cameras' intrinsics as given in bundle adjustment.
        num_threads: COLMAP's threads (-1: all cores).
        seed: COLMAP's random seed (runs are then repeatable).
        image_names: map only these images of the database (and the pairs between them; COLMAP's
            ``image_names``); ``None``: every image.
        refine_principal_point: bundle adjustment also refines the principal points (not with
            ``fixed_intrinsics``): for cameras shared by many images (``--shared-cameras``); COLMAP's default, off,
            for a camera per image, whose principal point one image does not constrain.
        forward_motion_retry: where the incremental mapper makes no model, run it once more with the initial pair's
            bounds of :data:`FORWARD_MOTION_RETRY` (forward motion allowed, a smaller triangulation angle).
        note: called with a line for the user when the second try runs (COLMAP's own log says only that it
            failed to create a model).

    Returns:
        The largest :class:`pycolmap.Reconstruction`, or ``None`` when the mapper made no model (then ``out`` is
        removed if this left it empty). Its images whose refined camera COLMAP's own rule calls bogus are
        deregistered (:func:`deregister_bogus_cameras`).

    Raises:
        ValueError: an unknown mapper.
    """
    if mapper not in MAPPERS:
        raise ValueError(f"run_mapper: unknown mapper {mapper!r}; choose from {list(MAPPERS)}")
    pycolmap = import_pycolmap()
    out = Path(out)
    models = out / "models"
    if models.exists():
        shutil.rmtree(models)
    models.mkdir(parents=True)
    if mapper == "incremental":
        options = _incremental_options(pycolmap, fixed_intrinsics, num_threads, seed, refine_principal_point)
        options.image_names = sorted(image_names or ())
        reconstructions = pycolmap.incremental_mapping(str(database), str(images), str(models), options)
        if not reconstructions and forward_motion_retry:
            if note is not None:
                note(f"COLMAP's mapper found no initial pair: trying again with forward motion allowed and a "
                     f"{FORWARD_MOTION_RETRY['init_min_tri_angle']:g} deg triangulation angle")
            for name, value in FORWARD_MOTION_RETRY.items():
                setattr(options.mapper, name, value)
            reconstructions = pycolmap.incremental_mapping(str(database), str(images), str(models), options)
    else:
        options = _global_options(pycolmap, fixed_intrinsics, num_threads, seed, refine_principal_point)
        options.image_names = sorted(image_names or ())
        reconstructions = pycolmap.global_mapping(str(database), str(images), str(models), options)
    best = max(reconstructions.values(), key=lambda r: r.num_reg_images()) if reconstructions else None
    if best is not None:
        bogus = pycolmap.IncrementalPipelineOptions()  # COLMAP's own rule and thresholds, for either mapper
        deregister_bogus_cameras(best, database, bogus.min_focal_length_ratio, bogus.max_focal_length_ratio,
                                 bogus.max_extra_param)
    if best is None or best.num_reg_images() == 0:  # no model: nothing left in out (a rerun tells it by its absence)
        shutil.rmtree(models)
        if not any(out.iterdir()):
            out.rmdir()
        return None
    best.write_binary(str(out))
    if len(reconstructions) == 1:
        shutil.rmtree(models)
    return best


def deregister_bogus_cameras(reconstruction: Any, database: PathLike, min_focal_length_ratio: float = 0.1,
                             max_focal_length_ratio: float = 10.0, max_extra_param: float = 1.0) -> list[str]:
    """Deregisters the images of ``reconstruction`` whose camera has bogus parameters, in place.

    COLMAP's rule (``Camera::HasBogusParams``, with the incremental mapper's defaults): a focal length outside
    ``min_focal_length_ratio`` to ``max_focal_length_ratio`` times the larger image side (a negative one included),
    or an extra parameter above ``max_extra_param``. Its mapper deregisters such images during mapping but can end
    with one after the last bundle adjustment (a collection of guessed intrinsics: f = -569 px on a 1024 px image),
    and a model with it is no use for labels or poses. The camera, which no registered image uses then, gets back
    the parameters ``database`` holds for it (what the mapper started from), so that the model written holds no
    impossible camera.

    Returns:
        The names of the images deregistered.
    """
    bogus = []
    for image_id in list(reconstruction.reg_image_ids()):
        image = reconstruction.image(image_id)
        if reconstruction.cameras[image.camera_id].has_bogus_params(min_focal_length_ratio, max_focal_length_ratio,
                                                                     max_extra_param):
            bogus.append((image.name, image.camera_id))
            reconstruction.deregister_frame(image.frame_id)
    if bogus:
        db = import_pycolmap().Database.open(str(database))
        try:
            for _, camera_id in bogus:
                reconstruction.cameras[camera_id] = db.read_camera(camera_id)
        finally:
            db.close()
    return [name for name, _ in bogus]


def model_summary(reconstruction: Any, images: Optional[Collection[str]] = None) -> dict[str, Any]:
    """Registered images, points, mean track length and mean reprojection error (pixels) of a model.

    Args:
        reconstruction: a :class:`pycolmap.Reconstruction`, or ``None`` (no model: zeros).
        images: the names of the collection's images: ``registered`` counts those of them the model registered (a
            database may hold images removed from the folder since), of ``images`` in all; ``None``: every
            registered image, of an unknown total.
    """
    total = None if images is None else len(images)
    if reconstruction is None:
        return {"registered": 0, "images": total, "points": 0, "mean_track_length": 0.0,
                "mean_reprojection_error_px": None}
    registered = reconstruction.num_reg_images()
    if images is not None:
        wanted = set(images)
        registered = sum(reconstruction.image(image_id).name in wanted for image_id in reconstruction.reg_image_ids())
    return {
        "registered": registered,
        "images": total,
        "points": reconstruction.num_points3D(),
        "mean_track_length": reconstruction.compute_mean_track_length(),
        "mean_reprojection_error_px": reconstruction.compute_mean_reprojection_error(),
    }


def colmap_pipeline(images: PathLike, out: PathLike, cameras: Optional[dict] = None, mapper: str = "incremental",
                    num_threads: int = -1, seed: int = 0, overwrite: bool = False) -> tuple[Optional[Any], dict]:
    r"""COLMAP's own pipeline on a folder of images: its SIFT, exhaustive matching and geometric verification,
    then :func:`run_mapper`: the baseline of ``kornia-fn evaluate-reconstruction --baseline colmap``.

    Args:
        images: the image folder.
        out: the work folder: ``database.db`` and the model in ``sparse/``.
        cameras: true cameras by image name (:class:`kornia_fn.io.CameraPose`, intrinsics of the image files): each
            image's camera becomes PINHOLE with them, held fixed in bundle adjustment; ``None``: COLMAP's guess
            from EXIF or the image size, refined.
        mapper: one of :data:`MAPPERS`.
        num_threads: COLMAP's threads.
        seed: COLMAP's random seed.
        overwrite: replace an existing ``out/database.db``.

    Returns:
        The largest model (or ``None``) and the seconds per stage.

    Raises:
        OutputPathError: ``out/database.db`` exists and ``overwrite`` is False.
        KeyError: ``cameras`` lacks an image of the folder.
    """
    import time

    import numpy as np

    from kornia_fn.errors import OutputPathError

    from .database import COLMAP_PIXEL_OFFSET

    pycolmap = import_pycolmap()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    database = out / "database.db"
    if database.exists():
        if not overwrite:
            raise OutputPathError(f"the database {database} exists; pass --overwrite to replace it")
        database.unlink()
    seconds = {}
    begin = time.perf_counter()
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    pycolmap.extract_features(str(database), str(images), extraction_options=extraction, device=pycolmap.Device.cpu)
    if cameras is not None:
        db = pycolmap.Database.open(str(database))
        try:
            for image in db.read_all_images():
                camera = db.read_camera(image.camera_id)
                K = cameras[image.name].K.double().numpy()
                camera.model = pycolmap.CameraModelId.PINHOLE
                camera.params = np.array([K[0, 0], K[1, 1], K[0, 2] + COLMAP_PIXEL_OFFSET,
                                          K[1, 2] + COLMAP_PIXEL_OFFSET])
                camera.has_prior_focal_length = True
                db.update_camera(camera)
        finally:
            db.close()
    seconds["features"] = time.perf_counter() - begin
    begin = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    pycolmap.match_exhaustive(str(database), matching_options=matching, device=pycolmap.Device.cpu)
    seconds["matching_and_verification"] = time.perf_counter() - begin
    begin = time.perf_counter()
    model = run_mapper(database, images, out / "sparse", mapper, fixed_intrinsics=cameras is not None,
                       num_threads=num_threads, seed=seed)
    seconds["mapping"] = time.perf_counter() - begin
    seconds["total"] = sum(seconds.values())
    return model, seconds
